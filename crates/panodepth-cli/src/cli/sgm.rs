//! `panodepth sgm`: semi-global matching of one vertical pair; writes disparity (radians), depth
//! (metres), confidence (.npy, H×W float32, NaN where invalid) and a colourised depth PNG, all in
//! the bottom camera's grid, and prints `sgm_ms_median=<ms>` as its last line (the median wall time
//! of `--repeat` matchings; decoding and file output excluded).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::builder::TypedValueParser;
use panocore::pair::StereoPair;
use panocore::rectify::Rectification;
use panocore::sgm::{Paths, Search, Sgm, SgmParams, luma};

use crate::output::{write_depth_png, write_npy};

/// Largest image the command decodes (pixels), checked from the header before decoding.
const MAX_PIXELS: usize = 64 << 20;

#[derive(clap::Args, Debug)]
pub struct SgmArgs {
    /// Top camera image (PNG/JPEG, equirectangular, W = 2·H).
    #[arg(long)]
    pub top: PathBuf,
    /// Bottom (reference) camera image, same size as the top one.
    #[arg(long)]
    pub bottom: PathBuf,
    /// The rig: --baseline metres (3D60: 0.26) or --rig rig.json (a turned top camera is
    /// rectified first).
    #[command(flatten)]
    pub rig: super::rig_args::RigArgs,
    /// Number of disparity candidates D (rows 0..D); default: from --min-depth.
    #[arg(long, conflicts_with = "min_depth")]
    pub max_disparity: Option<usize>,
    /// Nearest depth to resolve, metres (sets D = max_disparity_rows(min_depth) + 1). Default 0.5.
    #[arg(long)]
    pub min_depth: Option<f64>,
    /// Aggregation paths: 8 or 4.
    #[arg(long, default_value_t = 8, value_parser = clap::builder::PossibleValuesParser::new(["8", "4"]).map(|s| s.parse::<u8>().unwrap()))]
    pub paths: u8,
    /// SGM disparity search: `pyramid` (coarse to fine, per-pixel bands) or `full` (every pixel over the whole range).
    #[arg(long, default_value_t = SgmParams::default().search, value_parser = clap::builder::PossibleValuesParser::new(["pyramid", "full"]).map(|s| s.parse::<Search>().unwrap()))]
    pub search: Search,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Match this many times and report the median time.
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: SgmArgs) -> anyhow::Result<()> {
    if args.repeat == 0 {
        bail!("--repeat must be at least 1");
    }
    let top = panocore::io::read_rgb(&args.top, MAX_PIXELS)?;
    let bottom = panocore::io::read_rgb(&args.bottom, MAX_PIXELS)?;
    // The pair is checked once here (same size, 2:1); every step after relies on it.
    let pair = StereoPair::new(top, bottom).with_context(|| format!("{} and {}", args.top.display(), args.bottom.display()))?;
    let size = pair.size();
    let (top, bottom) = pair.into_parts();
    let rig = args.rig.rig(args.min_depth.unwrap_or(panocore::rig::Rig::DEFAULT_MIN_DEPTH_M))?;
    let num_disparities = match args.max_disparity {
        Some(d) => d,
        None => SgmParams::disparities_for_min_depth(size, rig.baseline_m(), rig.min_depth_m()),
    };
    let params = SgmParams {
        num_disparities,
        paths: if args.paths == 4 { Paths::Four } else { Paths::Eight },
        search: args.search,
        ..SgmParams::default()
    };
    let threads = args.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads == 0 {
        bail!("--threads must be at least 1");
    }
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().context("starting the thread pool")?;
    let t_rectify = Instant::now();
    let rectification = Rectification::new(size, &rig);
    let (top, bottom) = pool.install(|| rectification.grey_pair(luma(&top), luma(&bottom)));
    let rectify_ms = t_rectify.elapsed().as_secs_f64() * 1e3;

    let mut sgm = Sgm::new(params);
    let mut times = Vec::with_capacity(args.repeat);
    let mut out = None;
    for _ in 0..args.repeat {
        let t = Instant::now();
        let o = sgm.compute_rectified(&pool, StereoPair::new(&top, &bottom)?, &rig, &rectification)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        out = Some(o);
    }
    let out = out.expect("repeat ≥ 1");
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];

    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    write_npy(&args.out.join("disparity.npy"), &out.disparity_rad)?;
    write_npy(&args.out.join("depth.npy"), &out.depth_m)?;
    write_npy(&args.out.join("confidence.npy"), &out.confidence)?;
    write_depth_png(&args.out.join("depth.png"), &out.depth_m)?;
    let valid = out.valid.data().iter().filter(|&&v| v).count() as f64 / out.valid.data().len() as f64;
    println!(
        "{}×{} D={} paths={} search={} threads={threads} valid={:.1}% stages (ms, last run): {}",
        size.width(),
        size.height(),
        sgm.params().num_disparities,
        args.paths,
        args.search,
        valid * 100.0,
        out.timings
    );
    if !rectification.is_identity() {
        println!("rectify_ms={rectify_ms:.2}");
    }
    println!("sgm_ms_median={median:.3}");
    Ok(())
}
