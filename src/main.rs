//! The `fpmem` command-line tool; see `fpmem --help`.

/// mimalloc in place of the system allocator (feature `mimalloc`, which `cuda` turns on): CubeCL's
/// device thread frees what the calling thread allocated, which glibc's allocator serialises on
/// its arena locks; on an H200 the CUDA learning steps were 7–15 % faster with it (BENCHMARKS.md,
/// 2026-12-24).
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    std::process::exit(fpmem::cli::main());
}
