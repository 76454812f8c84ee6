//! `panodepth` — the command-line entry point: parse, dispatch, report errors.
//!
//! The subcommands (`cli`), data-set evaluation and the depth file writers live here, over the
//! service library `panodepth` and the computation in `panocore`.

mod cli;
mod evaluation;
mod output;

use clap::Parser;

/// jemalloc rather than the system allocator: see the comment on `tikv-jemallocator` in this
/// package's Cargo.toml (per-request buffers of ~1 MB would otherwise page-fault in on every call).
#[cfg(all(unix, not(target_env = "musl")))]
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

fn main() -> std::process::ExitCode {
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
