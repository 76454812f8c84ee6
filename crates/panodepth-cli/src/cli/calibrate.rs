//! `panodepth calibrate`: the top camera's rotation (and, on request, the baseline's direction)
//! from one or more ordinary image pairs (`panocore::calibrate`), written as `rig.json` for `--rig`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use panocore::pair::StereoPair;
use panocore::calibrate::{Calibration, Unknowns, calibrate};
use panocore::geometry::Equirect;
use panocore::raster::Plane;
use panocore::rectify::Rectification;
use panocore::rig::{Rig, RigFile};
use panocore::sgm::{Sgm, SgmParams, luma};

/// Largest image read (pixels), checked from the header before decoding.
const MAX_PIXELS: usize = 8192 * 4096;

/// A standard error above this (degrees, any axis) is reported as a weak calibration.
const WEAK_STD_DEG: f64 = 0.05;

#[derive(clap::Args, Debug)]
pub struct CalibrateArgs {
    /// Top (`Up`) panorama; repeat with --bottom for more pairs (same rig, any scenes).
    #[arg(long, required = true)]
    top: Vec<PathBuf>,
    /// Bottom (`Left_Down`) panorama of the same pair, in the order of --top.
    #[arg(long, required = true)]
    bottom: Vec<PathBuf>,
    /// Vertical baseline, metres.
    #[arg(long, allow_negative_numbers = true)]
    baseline: f64,
    /// Nearest depth in the scenes, metres (sizes the disparity search).
    #[arg(long, default_value_t = Rig::DEFAULT_MIN_DEPTH_M)]
    min_depth: f64,
    /// Also estimate the baseline's direction (a baseline that is not exactly vertical; 2 DoF
    /// more, so give pairs with both near and far texture), written as `baseline_direction`.
    #[arg(long)]
    estimate_baseline_direction: bool,
    /// Where to write rig.json.
    #[arg(long)]
    out: PathBuf,
}

/// What `rig.json` holds after a calibration: the rig ([`RigFile`]) and how far to trust it.
#[derive(serde::Serialize)]
struct CalibratedRig {
    #[serde(flatten)]
    rig: RigFile,
    residual_deg: f64,
    std_deg: [f64; 3],
    #[serde(skip_serializing_if = "Option::is_none")]
    direction_std_deg: Option<f64>,
    matches: usize,
    inliers: usize,
    pairs: usize,
}

pub fn run(args: CalibrateArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.top.len() == args.bottom.len(),
        "{} --top but {} --bottom: give one --bottom for every --top",
        args.top.len(),
        args.bottom.len()
    );
    let rig = Rig::new(args.baseline, args.min_depth).context("--baseline / --min-depth")?;
    let mut pairs = Vec::with_capacity(args.top.len());
    for (t, b) in args.top.iter().zip(&args.bottom) {
        let top = panocore::io::read_rgb(t, MAX_PIXELS)?;
        let bottom = panocore::io::read_rgb(b, MAX_PIXELS)?;
        pairs.push((luma(&top), luma(&bottom)));
    }
    let t = Instant::now();
    let unknowns = if args.estimate_baseline_direction { Unknowns::RotationAndBaselineDirection } else { Unknowns::Rotation };
    let c = calibrate(&pairs, &rig, unknowns)?;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    let rig = rig.with_top_rotation(c.rotation).with_baseline_direction(c.baseline_direction).context("the estimated baseline direction")?;
    let [y, p, r] = c.rotation.degrees();
    println!("top_rotation_deg: yaw {y:+.3} pitch {p:+.3} roll {r:+.3}");
    if let Some(std) = c.direction_std_deg {
        let [dx, dy, dz] = c.baseline_direction;
        let tilt = panocore::rig::tilt_deg(c.baseline_direction);
        println!("baseline_direction: [{dx:.5}, {dy:.5}, {dz:.5}], {tilt:.3}° from vertical, std {std:.3}°");
    }
    println!(
        "std_deg: yaw {:.3} pitch {:.3} roll {:.3}; residual {:.4}°; {} of {} matches kept; {ms:.0} ms",
        c.std_deg[0], c.std_deg[1], c.std_deg[2], c.residual_deg, c.inliers, c.matches
    );
    for (i, (top, bottom)) in pairs.iter().enumerate() {
        let (before, after) = valid_fractions(top, bottom, &rig)?;
        println!("pair {}: SGM valid {:.1} % as aligned, {:.1} % rectified", i + 1, 100.0 * before, 100.0 * after);
    }
    if c.std_deg.iter().chain(&c.direction_std_deg).any(|s| *s > WEAK_STD_DEG) || c.inlier_fraction() < 0.5 {
        println!("confidence: low (an axis or the baseline's direction is uncertain by more than {WEAK_STD_DEG}°, or most matches disagreed): add pairs with texture above and below the horizon");
    } else {
        println!("confidence: high");
    }
    write(&args.out, &c, &rig, pairs.len())
}

fn write(path: &std::path::Path, c: &Calibration, rig: &Rig, pairs: usize) -> anyhow::Result<()> {
    let file = CalibratedRig {
        rig: RigFile::of(rig),
        residual_deg: c.residual_deg,
        std_deg: c.std_deg,
        direction_std_deg: c.direction_std_deg,
        matches: c.matches,
        inliers: c.inliers,
        pairs,
    };
    let text = serde_json::to_string_pretty(&file)? + "\n";
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}

/// SGM's valid fraction on a pair as given and after rectification with the found rotation.
fn valid_fractions(top: &Plane<u8>, bottom: &Plane<u8>, rig: &Rig) -> anyhow::Result<(f64, f64)> {
    let size = Equirect::new(bottom.width(), bottom.height())?;
    let params = SgmParams { num_disparities: SgmParams::disparities_for_min_depth(size, rig.baseline_m(), rig.min_depth_m()), ..SgmParams::default() };
    let pool = rayon::ThreadPoolBuilder::new().build()?;
    let mut sgm = Sgm::new(params);
    let out = sgm.compute(&pool, StereoPair::new(top, bottom)?, &rig.aligned())?;
    let before = out.valid.data().iter().filter(|v| **v).count() as f64 / size.pixels() as f64;
    let (top, bottom) = pool.install(|| Rectification::new(size, rig).grey_pair(top.clone(), bottom.clone()));
    let out = sgm.compute(&pool, StereoPair::new(&top, &bottom)?, &rig.aligned())?;
    let after = out.valid.data().iter().filter(|v| **v).count() as f64 / size.pixels() as f64;
    Ok((before, after))
}
