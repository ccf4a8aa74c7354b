//! The `fpmem` command-line tool; see `fpmem --help`.

/// mimalloc in place of the system allocator (feature `mimalloc`): CubeCL's device thread frees
/// what the calling thread allocated, which glibc's allocator serialises on its arena locks.
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    std::process::exit(fpmem::cli::main());
}
