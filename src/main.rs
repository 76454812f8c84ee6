//! `panodepth` — the command-line entry point: parse, dispatch, report errors.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = panodepth::cli::Cli::parse();
    match panodepth::cli::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
