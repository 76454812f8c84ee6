//! `panodepth-train`: PADENet tooling (weights, ONNX export, cost). Thin: parse, dispatch.

mod cli;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    cli::run(cli::Cli::parse())
}
