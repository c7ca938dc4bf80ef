//! The `torquelab` command line.

mod cli;

/// mimalloc instead of the system allocator: a study builds and drops each run's model,
/// controller and workspace (dozens of small buffers a run), and glibc's malloc and free were
/// about 4% of a worker thread's time there (docs/performance.md, "Studies in shards").
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    cli::main()
}
