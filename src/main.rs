//! The `fpmem` command-line tool; see `fpmem --help`.

fn main() {
    std::process::exit(fpmem::cli::main());
}
