//! `panodepth eval`: the paper's seven metrics per result (network, SGM, fused) over a data set
//! in 3D60 layout; `panodepth eval-reprojection`: the no-ground-truth check for real pairs.

use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};
use panocore::pair::StereoPair;
use panocore::dataset::Dataset;
use panocore::metrics::MetricOptions;

use crate::evaluation::{self, EvalMode, EvalOptions};
use super::estimate::ModelArgs;
use panodepth::pipeline::{Mode, Rig};

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Data set folder with split.txt (e.g. `panodepth synth` output), or a split file.
    #[arg(long)]
    data: PathBuf,
    /// Which results to score.
    #[arg(long, default_value_t = EvalMode::All, value_parser = super::choice_parser::<EvalMode>())]
    mode: EvalMode,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Ground truth above this is left out (metres; the paper: 20).
    #[arg(long, default_value_t = 20.0)]
    max_depth: f32,
    /// Scale each prediction by median(gt)/median(pred) first.
    #[arg(long)]
    median_scaling: bool,
    /// Score at most this many samples.
    #[arg(long)]
    max_samples: Option<usize>,
    /// Nearest depth SGM must resolve, metres.
    #[arg(long, default_value_t = Rig::DEFAULT_MIN_DEPTH_M)]
    min_depth: f64,
    #[command(flatten)]
    model: ModelArgs,
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    let data = if args.data.is_dir() { Dataset::open_dir(&args.data)? } else { Dataset::open(&args.data, None)? };
    let pipeline = args.model.pipeline()?;
    let opts = EvalOptions {
        mode: args.mode,
        metrics: MetricOptions { max_depth_m: args.max_depth, median_scaling: args.median_scaling, ..MetricOptions::default() },
        max_samples: args.max_samples,
        min_depth_m: args.min_depth,
    };
    let bar = if args.json { ProgressBar::hidden() } else { ProgressBar::new(0) };
    bar.set_style(ProgressStyle::with_template("{bar:30} {pos}/{len} samples · ETA {eta}").expect("valid template"));
    let report = evaluation::evaluate_dataset(&pipeline, &data, &opts, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    if args.json {
        println!("{}", report.to_json());
    } else {
        println!("{}", report.to_table());
    }
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct ReprojectionArgs {
    #[command(flatten)]
    pair: super::estimate::PairArgs,
    /// Which depth to test.
    #[arg(long, default_value_t = Mode::Fused, value_parser = super::choice_parser::<Mode>())]
    mode: Mode,
    /// Only rows with |latitude| below this many degrees are compared.
    #[arg(long, default_value_t = 60.0)]
    max_latitude: f64,
    #[command(flatten)]
    model: ModelArgs,
}

pub fn run_reprojection(args: ReprojectionArgs) -> anyhow::Result<()> {
    let (top, bottom, rig) = args.pair.load()?;
    let pipeline = args.model.pipeline()?;
    let est = pipeline.estimate(StereoPair::new(&top, &bottom)?, &rig, args.mode)?;
    // The depth is in the bottom camera's grid and orientation; the top image is turned into it.
    let size = panocore::geometry::Equirect::new(bottom.width() as usize, bottom.height() as usize)?;
    let top = panocore::rectify::Rectifier::new(size, rig.top_rotation()).rgb(&top);
    let r = evaluation::reprojection_error(&top, &bottom, &est.depth_m, rig.top_centre(), args.max_latitude)?;
    println!(
        "depth_error={:.4} constant_error={:.4} (constant {:.2} m) pixels={}",
        r.depth_error, r.constant_error, r.constant_depth_m, r.pixels
    );
    println!("ratio={:.3}", r.ratio());
    Ok(())
}
