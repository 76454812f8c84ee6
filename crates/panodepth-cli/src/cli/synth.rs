//! `panodepth synth`: render synthetic stereo rooms with exact depth in the 3D60 layout.

use std::path::PathBuf;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use panocore::rig::Rotation;
use panocore::synth::{self, Preset, SynthOptions};

use super::rig_args::{parse_direction, parse_rotation};

#[derive(clap::Args, Debug)]
pub struct SynthArgs {
    /// Output folder (created if needed): 9 files per sample, split.txt and rig.json.
    #[arg(long)]
    out: PathBuf,
    /// Number of samples (indices 0..count).
    #[arg(long)]
    count: usize,
    /// Seed of the room stream; the same seed gives byte-identical files.
    #[arg(long)]
    seed: u64,
    /// Panorama width in pixels (even, 8..=8192); the height is width / 2.
    #[arg(long, default_value_t = 512)]
    width: usize,
    /// Rig baseline in metres (Left_Down–Up and Left_Down–Right); default: the preset's
    /// (standard 0.26, shifted 0.20).
    #[arg(long, allow_negative_numbers = true)]
    baseline: Option<f64>,
    /// Scene distribution: `standard` (training) or `shifted` (other domain).
    #[arg(long, default_value = "standard", value_parser = parse_preset)]
    preset: Preset,
    /// Apply a small per-camera gain and noise (off: views agree photometrically).
    #[arg(long)]
    sensor_noise: bool,
    /// Render the top (`Up`) camera turned by YAW,PITCH,ROLL degrees (its frame → the rig's; see
    /// `panodepth calibrate`). Depth is unchanged; rig.json records the rotation.
    #[arg(long, value_parser = parse_rotation, allow_negative_numbers = true)]
    top_rotation: Option<Rotation>,
    /// Render the top camera along X,Y,Z from the bottom one (any length; within 30° of +Z up,
    /// e.g. 0,0.05,1 for a baseline tilted 2.9° towards longitude 90°) instead of straight above
    /// it. rig.json records the unit vector.
    #[arg(long, value_parser = parse_direction, allow_negative_numbers = true)]
    baseline_direction: Option<[f64; 3]>,
}

fn parse_preset(s: &str) -> Result<Preset, String> {
    s.parse().map_err(|e: panocore::Error| e.to_string())
}

pub fn run(args: SynthArgs) -> anyhow::Result<()> {
    let mut opts = SynthOptions::new(&args.out, args.count, args.seed, args.width, args.baseline, args.preset)?;
    opts.sensor_noise = args.sensor_noise;
    opts.top_rotation = args.top_rotation.unwrap_or(Rotation::IDENTITY);
    opts.baseline_direction = args.baseline_direction.unwrap_or(panocore::rig::VERTICAL);
    let bar = ProgressBar::new(opts.count as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} rendering {pos}/{len} rooms [{bar:30}] {elapsed_precise} (eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    synth::write_dataset(&opts, |done| bar.set_position(done as u64))
        .with_context(|| format!("writing synthetic rooms to {}", opts.out.display()))?;
    bar.finish_and_clear();
    eprintln!(
        "wrote {} {} samples ({}×{}, baseline {} m) to {}",
        opts.count,
        opts.preset,
        opts.size.width(),
        opts.size.height(),
        opts.baseline_m,
        opts.out.display()
    );
    Ok(())
}
