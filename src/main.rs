//! `panodepth` — the command-line entry point. Each subcommand lives in its own module under
//! `cli/`; this file only parses arguments and dispatches.

mod cli;
mod output;

use clap::Parser;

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
