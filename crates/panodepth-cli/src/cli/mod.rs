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

pub use panodepth::choice::choice_parser;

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

#[cfg(test)]
mod tests {
    use panodepth::choice::Choice;
    use panodepth::inference::Device;
    use panodepth::pipeline::Mode;

    use crate::evaluation::EvalMode;

    fn round_trips<
        T: Choice + std::fmt::Debug + std::str::FromStr<Err = String> + std::fmt::Display,
    >() {
        for &v in T::ALL {
            assert_eq!(v.to_string().parse::<T>(), Ok(v));
            assert!(!v.help().is_empty());
        }
        let err = "no-such-value".parse::<T>().unwrap_err();
        assert!(
            err.contains("no-such-value") && T::ALL.iter().all(|v| err.contains(v.name())),
            "{err}"
        );
    }

    #[test]
    fn every_choice_round_trips_through_its_name_and_unknown_names_list_the_choices() {
        round_trips::<Mode>();
        round_trips::<EvalMode>();
        round_trips::<Device>();
        assert_eq!(Mode::default().name(), "fused");
        assert_eq!(Mode::ALL.len(), 4);
        assert_eq!(EvalMode::ALL.len(), 5);
    }
}
