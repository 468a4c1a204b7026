use std::process::ExitCode;

// mimalloc keeps freed memory for reuse instead of handing each large buffer back to the
// kernel: a season re-touches ~40 MB of fresh pages per frame pair under glibc's malloc.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    haulm::cli::main()
}
