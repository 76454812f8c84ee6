//! `--baseline` or `--rig rig.json`: how every command that matches a pair is told its rig.

use std::path::PathBuf;

use anyhow::Context;
use panocore::rig::{Rig, RigFile, Rotation};

#[derive(clap::Args, Debug, Clone)]
pub struct RigArgs {
    /// Vertical baseline of an aligned rig, metres.
    #[arg(long, required_unless_present = "rig", conflicts_with = "rig", allow_negative_numbers = true)]
    pub baseline: Option<f64>,
    /// rig.json with the baseline, the top camera's rotation and the baseline's direction (written
    /// by `panodepth calibrate` or `panodepth synth`), instead of --baseline.
    #[arg(long)]
    pub rig: Option<PathBuf>,
}

impl RigArgs {
    /// The checked rig, with `min_depth_m` from the command line.
    ///
    /// # Errors
    /// An unreadable or invalid rig file, a baseline or minimum depth that is not a positive
    /// number of metres (the message names the flag or file).
    pub fn rig(&self, min_depth_m: f64) -> anyhow::Result<Rig> {
        match (&self.rig, self.baseline) {
            (Some(path), _) => RigFile::read(path)?.rig(min_depth_m).with_context(|| format!("--rig {}", path.display())),
            (None, Some(b)) => Rig::new(b, min_depth_m).context("--baseline / --min-depth"),
            (None, None) => anyhow::bail!("give --baseline (metres) or --rig rig.json"),
        }
    }
}

/// `YAW,PITCH,ROLL` degrees as a flag's value (`--top-rotation`).
pub fn parse_rotation(s: &str) -> Result<Rotation, String> {
    Rotation::parse(s).map_err(|e| e.to_string())
}

/// `X,Y,Z` as a flag's value (`--baseline-direction`): the unit baseline direction.
pub fn parse_direction(s: &str) -> Result<[f64; 3], String> {
    panocore::rig::parse_baseline_direction(s).map_err(|e| e.to_string())
}
