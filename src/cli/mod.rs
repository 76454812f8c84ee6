//! Subcommands of the `panodepth` binary, one module each.

mod bench;
mod bench_fusion;
mod bench_pipeline;
mod bench_load;
mod bench_soak;
mod calibrate;
mod estimate;
mod eval;
mod health;
mod rig_args;
mod serve;
mod sgm;
mod synth;

use clap::{Parser, Subcommand};

use crate::choice::Choice;

#[derive(Parser, Debug)]
#[command(name = "panodepth", version, about = "Dense metric depth from a vertical pair of 360° cameras")]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Render synthetic stereo rooms with exact depth, in the 3D60 layout.
    Synth(synth::SynthArgs),
    /// Semi-global matching on one vertical stereo pair.
    Sgm(sgm::SgmArgs),
    /// Estimates the top camera's rotation from image pairs and writes rig.json.
    Calibrate(calibrate::CalibrateArgs),
    /// Depth for one stereo pair, in-process: network + SGM + fusion.
    Estimate(estimate::EstimateArgs),
    /// The paper's seven metrics of network, SGM and fused depth over a data set (3D60 layout).
    Eval(Box<eval::EvalArgs>),
    /// Photometric error of rebuilding the bottom view from the top one through the estimated
    /// depth, against a constant depth (a check for real pairs without ground truth).
    EvalReprojection(Box<eval::ReprojectionArgs>),
    /// Benchmarks that print figures (SGM against OpenCV, …).
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// The gRPC depth service (health, reflection, Prometheus metrics, graceful shutdown).
    Serve(Box<serve::ServeArgs>),
    /// Asks a server's health service; exits 0 only when it is SERVING.
    Health(health::HealthArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Synth(args) => synth::run(args),
        Command::Sgm(args) => sgm::run(args),
        Command::Calibrate(args) => calibrate::run(args),
        Command::Bench(cmd) => bench::run(cmd),
        Command::Estimate(args) => estimate::run(args),
        Command::Eval(args) => eval::run(*args),
        Command::EvalReprojection(args) => eval::run_reprojection(*args),
        Command::Serve(args) => serve::run(*args),
        Command::Health(args) => health::run(args),
    }
}

/// The values of a [`Choice`] as clap's possible values, each with its help (the library's types
/// know nothing of clap).
pub fn choice_parser<T: Choice>() -> impl clap::builder::TypedValueParser<Value = T> {
    use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
    PossibleValuesParser::new(T::ALL.iter().map(|v| PossibleValue::new(v.name()).help(v.help())))
        .map(|name| crate::choice::parse::<T>(&name).expect("a listed name"))
}
