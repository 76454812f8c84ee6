//! `panodepth bench fusion`: every fusion method on the same network and SGM outputs, scored and
//! timed side by side.
//!
//! For each sample the pipeline runs once (network and SGM); then each method fuses the same
//! maps: the paper's median scaling, a membrane of SGM alone (no network), the network under a
//! grid of local median scales, and the anchored solve (the default). With `--data` (3D60 layout,
//! exact depth) it prints the seven metrics' Abs Rel and δ1 over all pixels, SGM's valid pixels
//! and the holes, and the error on SGM's gross outliers (> 25 % off); with `--real` (folders of
//! `<set>/top/<name>.png` + `<set>/bottom/<name>.png`) the reprojection ratio per pair.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use panocore::pair::StereoPair;
use panocore::dataset::Dataset;
use panocore::fusion::{self, AnchoredParams, FusionParams};
use panocore::stats::{median, process_cpu_ns};
use panocore::geometry::{Equirect, VerticalRig};
use panocore::metrics::{self, MetricOptions, MetricsAggregate};
use panocore::raster::{Plane, RgbImage};
use panocore::rectify::Rectification;
use panocore::sgm::luma;

use super::estimate::ModelArgs;
use crate::evaluation;
use panodepth::pipeline::{Estimate, MatchedGrey, Mode, Pipeline, Rig};

#[derive(clap::Args, Debug)]
pub struct FusionBenchArgs {
    /// Synthetic or 3D60 data set (folder with split.txt) scored against its exact depth.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Folder of real pairs (`<set>/top/<name>.png`, `<set>/bottom/<name>.png`), scored by
    /// reprojection (|latitude| < 60°).
    #[arg(long)]
    real: Option<PathBuf>,
    /// Baseline of the real pairs, metres.
    #[arg(long, default_value_t = 0.2)]
    real_baseline: f64,
    /// Score at most this many samples of `--data`.
    #[arg(long)]
    max_samples: Option<usize>,
    /// Only the methods whose names start with one of these (comma-separated), e.g. `anchored`.
    #[arg(long)]
    only: Option<String>,
    /// Timed runs of each method per sample (the median is reported).
    #[arg(long, default_value_t = 3)]
    repeat: usize,
    #[command(flatten)]
    anchored: AnchoredArgs,
    #[command(flatten)]
    model: ModelArgs,
}

/// The anchored solve's parameters, to explore them (defaults = the service's).
#[derive(clap::Args, Debug)]
pub struct AnchoredArgs {
    #[arg(long, default_value_t = AnchoredParams::default().solve_width)]
    solve_width: usize,
    #[arg(long, default_value_t = AnchoredParams::default().robust_width)]
    robust_width: usize,
    #[arg(long, default_value_t = AnchoredParams::default().smoothness)]
    smoothness: f64,
    #[arg(long, default_value_t = AnchoredParams::default().robust_smoothness)]
    robust_smoothness: f64,
    #[arg(long, default_value_t = AnchoredParams::default().edge_contrast)]
    edge_contrast: f64,
    #[arg(long, default_value_t = AnchoredParams::default().robust_scale)]
    robust_scale: f64,
    #[arg(long, default_value_t = AnchoredParams::default().outlier_log)]
    outlier_log: f64,
    #[arg(long, default_value_t = AnchoredParams::default().reach_px)]
    reach_px: f64,
    #[arg(long, default_value_t = AnchoredParams::default().sgm_noise_log)]
    sgm_noise_log: f64,
    #[arg(long, default_value_t = AnchoredParams::default().disparity_noise_px)]
    disparity_noise_px: f64,
    #[arg(long, default_value_t = AnchoredParams::default().weak_confidence)]
    weak_confidence: f64,
    /// Follow the floor's and the ceiling's planes in the polar caps (`--planar-caps false`: the network's shape there)
    #[arg(long, default_value_t = AnchoredParams::default().planar_caps, action = clap::ArgAction::Set)]
    planar_caps: bool,
}

impl AnchoredArgs {
    fn params(&self) -> AnchoredParams {
        AnchoredParams {
            solve_width: self.solve_width,
            robust_width: self.robust_width,
            smoothness: self.smoothness,
            robust_smoothness: self.robust_smoothness,
            edge_contrast: self.edge_contrast,
            robust_scale: self.robust_scale,
            outlier_log: self.outlier_log,
            use_network: true,
            reach_px: self.reach_px,
            sgm_noise_log: self.sgm_noise_log,
            disparity_noise_px: self.disparity_noise_px,
            weak_confidence: self.weak_confidence,
            planar_caps: self.planar_caps,
        }
    }
}

const METHODS: [&str; 4] = ["median", "membrane (SGM only)", "local grid 16×8", "anchored"];

/// Runs one method on one estimate's maps; `None` when it cannot anchor.
fn fuse(method: usize, est: &Estimate, disparity: &Disparities, images: Images<'_>, params: &FusionParams) -> anyhow::Result<Option<Vec<f32>>> {
    let net = est.network_depth_m.as_ref().context("network depth")?;
    let sgm = est.sgm_depth_m.as_ref().context("SGM depth")?;
    let conf = est.confidence.as_ref().context("SGM confidence")?;
    let weak = est.sgm_weak_depth_m.as_ref().context("SGM weak matches")?;
    let size = Equirect::new(net.width(), net.height())?;
    let inv: Vec<f32> = net.data().iter().map(|d| 1.0 / d).collect();
    let maps = fusion::SgmMaps { depth_m: sgm.data(), disparity_rad: &disparity.strong, confidence: conf.data(), weak_depth_m: weak.data(), weak_disparity_rad: &disparity.weak, top: images.top };
    let r = match method {
        0 => fusion::median_scale(&inv, sgm.data(), conf.data(), params).map(|s| fusion::fused_depth(&inv, s.scale)),
        1 => {
            let mut p = *params;
            p.anchored.use_network = false;
            fusion::anchored_fusion(size, &inv, &maps, images.bottom, &p).map(|a| a.depth_m)
        }
        2 => fusion::local_grid::local_grid_fusion(size, &inv, sgm.data(), conf.data(), 16, 8, params),
        _ => fusion::anchored_fusion(size, &inv, &maps, images.bottom, params).map(|a| a.depth_m),
    };
    match r {
        Ok(d) => Ok(Some(d)),
        Err(panocore::Error::NoMetricAnchor { .. }) => Ok(None),
        Err(e) => Err(e.into()),
    }
}

/// The grey images fusion reads: the bottom one (its edge guide) and the top camera's (its
/// photometric check).
#[derive(Clone, Copy)]
struct Images<'a> {
    bottom: &'a [u8],
    top: Option<fusion::TopView<'a>>,
}

impl<'a> Images<'a> {
    /// What the pipeline hands fusion for `rig` ([`MatchedGrey::top_view`]), `top` the top
    /// camera's grey image made into the pair SGM matched.
    fn of(bottom: &'a Plane<u8>, top: &'a MatchedGrey, rig: &Rig) -> Self {
        Self { bottom: bottom.data(), top: Some(top.top_view(rig)) }
    }
}

/// The grey images SGM matched for `rig`, as the pipeline makes them.
fn matched_grey(top: &RgbImage, bottom: &Plane<u8>, rig: &Rig) -> anyhow::Result<MatchedGrey> {
    let size = Equirect::new(bottom.width(), bottom.height())?;
    Ok(MatchedGrey::new(&Rectification::new(size, rig), luma(top), bottom))
}

/// SGM's angular disparities, of its answer and of its weak matches.
struct Disparities {
    strong: Vec<f32>,
    weak: Vec<f32>,
}

impl Disparities {
    fn of(est: &Estimate, rig: &Rig) -> anyhow::Result<Self> {
        let plane = |p: &Option<Plane<f32>>| p.as_ref().map(|p| sgm_disparity(p, rig)).context("SGM's maps");
        Ok(Self { strong: plane(&est.sgm_depth_m)?, weak: plane(&est.sgm_weak_depth_m)? })
    }
}

/// SGM's angular disparity, recovered exactly from its depth (the estimate keeps only depth).
fn sgm_disparity(sgm: &Plane<f32>, rig: &Rig) -> Vec<f32> {
    let size = Equirect::new(sgm.width(), sgm.height()).expect("an estimate's size");
    let geometry = VerticalRig::new(rig.baseline_m());
    let w = sgm.width();
    sgm.data()
        .iter()
        .enumerate()
        .map(|(i, &d)| if d.is_finite() { geometry.disparity_from_depth(size.latitude((i / w) as f64), f64::from(d)) as f32 } else { f32::NAN })
        .collect()
}

/// Wall and CPU milliseconds of one call.
#[derive(Clone, Copy)]
struct Cost {
    wall_ms: f64,
    cpu_ms: f64,
}

/// Times `repeat` runs of a method; returns the last result and the run of median wall time.
fn timed(method: usize, est: &Estimate, disparity: &Disparities, images: Images<'_>, params: &FusionParams, repeat: usize) -> anyhow::Result<(Option<Vec<f32>>, Cost)> {
    let mut costs = Vec::new();
    let mut out = None;
    for _ in 0..repeat.max(1) {
        let (t, cpu) = (Instant::now(), process_cpu_ns());
        out = fuse(method, est, disparity, images, params)?;
        costs.push(Cost { wall_ms: t.elapsed().as_secs_f64() * 1e3, cpu_ms: (process_cpu_ns() - cpu) as f64 / 1e6 });
    }
    Ok((out, median_cost(&costs)))
}

/// Medians of wall and of CPU time, each on its own.
fn median_cost(costs: &[Cost]) -> Cost {
    let over = |f: fn(&Cost) -> f64| median(&mut costs.iter().map(f).collect::<Vec<f64>>());
    Cost { wall_ms: over(|c| c.wall_ms), cpu_ms: over(|c| c.cpu_ms) }
}

pub fn run(args: FusionBenchArgs) -> anyhow::Result<()> {
    let pipeline = args.model.pipeline()?;
    let params = FusionParams { anchored: args.anchored.params(), ..FusionParams::default() };
    if let Some(dir) = &args.data {
        bench_dataset(&pipeline, dir, &args, &params)?;
    }
    if let Some(dir) = &args.real {
        bench_real(&pipeline, dir, &args, &params)?;
    }
    Ok(())
}

#[derive(Default)]
struct Tally {
    all: MetricsAggregate,
    on_sgm: MetricsAggregate,
    on_holes: MetricsAggregate,
    /// Holes beyond ±70° latitude (floor and ceiling caps), and the other holes.
    on_caps: MetricsAggregate,
    on_other_holes: MetricsAggregate,
    /// Sum of |pred/gt − 1| and count over SGM's gross outliers.
    outlier_err: f64,
    outliers: usize,
    costs: Vec<Cost>,
}

fn selected(args: &FusionBenchArgs, method: usize) -> bool {
    args.only.as_ref().is_none_or(|only| only.split(',').any(|o| METHODS[method].starts_with(o.trim())))
}

fn bench_dataset(pipeline: &Pipeline, dir: &Path, args: &FusionBenchArgs, params: &FusionParams) -> anyhow::Result<()> {
    let data = if dir.is_dir() { Dataset::open_dir(dir)? } else { Dataset::open(dir, None)? };
    let n = args.max_samples.map_or(data.len(), |m| m.min(data.len()));
    let rig = data.rig_at(Rig::DEFAULT_MIN_DEPTH_M)?;
    let opts = MetricOptions::default();
    let mut tallies: Vec<Tally> = (0..=METHODS.len()).map(|_| Tally::default()).collect();
    let (mut sgm_outlier_err, mut sgm_outliers) = (0.0, 0usize);
    for i in 0..n {
        let s = data.load(i)?;
        let est = pipeline.estimate(StereoPair::new(&s.top, &s.bottom)?, &rig, Mode::Fused).with_context(|| format!("sample {}", s.name))?;
        let guide = luma(&s.bottom);
        let top_grey = matched_grey(&s.top, &guide, &rig)?;
        let images = Images::of(&guide, &top_grey, &rig);
        let sgm = est.sgm_depth_m.as_ref().context("SGM depth")?;
        let disparity = Disparities::of(&est, &rig)?;
        let (w, h) = (sgm.width(), sgm.height());
        let sgm_valid: Vec<bool> = sgm.data().iter().map(|d| d.is_finite()).collect();
        let mask = |on_sgm: bool| Plane::from_vec(w, h, s.valid.data().iter().zip(&sgm_valid).map(|(v, sv)| *v && *sv == on_sgm).collect());
        let (m_sgm, m_holes) = (mask(true), mask(false));
        let size = Equirect::new(w, h)?;
        let cap = |y: usize| size.latitude(y as f64).abs() > 70f64.to_radians();
        let split = |in_cap: bool| Plane::from_vec(w, h, m_holes.data().iter().enumerate().map(|(p, &m)| m && cap(p / w) == in_cap).collect());
        let (m_caps, m_other) = (split(true), split(false));
        let gross: Vec<usize> = (0..w * h)
            .filter(|&p| sgm_valid[p] && s.valid.data()[p] && (sgm.data()[p] / s.depth_m.data()[p] - 1.0).abs() > 0.25)
            .collect();
        sgm_outliers += gross.len();
        sgm_outlier_err += gross.iter().map(|&p| f64::from((sgm.data()[p] / s.depth_m.data()[p] - 1.0).abs())).sum::<f64>();
        // The last tally is SGM alone on its own pixels.
        tallies[METHODS.len()].on_sgm.add(&metrics::compute(sgm, &s.depth_m, Some(&m_sgm), &opts)?);
        for (m, tally) in tallies.iter_mut().enumerate().take(METHODS.len()) {
            if !selected(args, m) {
                continue;
            }
            let (out, cost) = timed(m, &est, &disparity, images, params, args.repeat)?;
            // A method that cannot anchor answers with the network at its own scale.
            let depth = Plane::from_vec(w, h, out.unwrap_or_else(|| est.network_depth_m.clone().expect("network").into_vec()));
            tally.all.add(&metrics::compute(&depth, &s.depth_m, Some(&s.valid), &opts)?);
            tally.on_sgm.add(&metrics::compute(&depth, &s.depth_m, Some(&m_sgm), &opts)?);
            tally.on_holes.add(&metrics::compute(&depth, &s.depth_m, Some(&m_holes), &opts)?);
            tally.on_caps.add(&metrics::compute(&depth, &s.depth_m, Some(&m_caps), &opts)?);
            tally.on_other_holes.add(&metrics::compute(&depth, &s.depth_m, Some(&m_other), &opts)?);
            tally.outliers += gross.len();
            tally.outlier_err += gross.iter().map(|&p| f64::from((depth.data()[p] / s.depth_m.data()[p] - 1.0).abs())).sum::<f64>();
            tally.costs.push(cost);
        }
        eprint!("\r{}/{n}", i + 1);
    }
    eprintln!();
    println!("{} samples of {}, {} timed runs per method\n", n, dir.display(), args.repeat);
    println!("| method | Abs Rel | δ1 | on SGM Abs Rel | on holes Abs Rel | on holes δ1 | caps Abs Rel | other holes Abs Rel | SGM gross outliers: mean error | fusion ms | fusion CPU ms |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for (m, t) in tallies.iter_mut().enumerate().take(METHODS.len()) {
        if !selected(args, m) {
            continue;
        }
        let (all, on, holes) = (t.all.mean().context("scored")?, t.on_sgm.mean().context("scored")?, t.on_holes.mean().context("scored")?);
        let cost = median_cost(&mut t.costs);
        println!(
            "| {} | {:.4} | {:.1} % | {:.4} | {:.4} | {:.1} % | {:.4} | {:.4} | {:.3} | {:.2} | {:.2} |",
            METHODS[m],
            all.abs_rel,
            100.0 * all.delta1,
            on.abs_rel,
            holes.abs_rel,
            100.0 * holes.delta1,
            t.on_caps.mean().map_or(f64::NAN, |m| m.abs_rel),
            t.on_other_holes.mean().map_or(f64::NAN, |m| m.abs_rel),
            t.outlier_err / t.outliers.max(1) as f64,
            cost.wall_ms,
            cost.cpu_ms
        );
    }
    let sgm = tallies[METHODS.len()].on_sgm.mean().context("scored")?;
    println!(
        "| SGM alone (its valid pixels) | — | — | {:.4} | — | — | — | — | {:.3} ({} px) | — | — |",
        sgm.abs_rel,
        sgm_outlier_err / sgm_outliers.max(1) as f64,
        sgm_outliers
    );
    Ok(())
}

fn bench_real(pipeline: &Pipeline, dir: &Path, args: &FusionBenchArgs, params: &FusionParams) -> anyhow::Result<()> {
    let mut pairs = Vec::new();
    for set in std::fs::read_dir(dir).with_context(|| dir.display().to_string())? {
        let set = set?.path();
        let Ok(tops) = std::fs::read_dir(set.join("top")) else { continue };
        for top in tops {
            let top = top?.path();
            let bottom = set.join("bottom").join(top.file_name().context("file name")?);
            if bottom.is_file() {
                pairs.push((top, bottom));
            }
        }
    }
    pairs.sort();
    println!("\n| pair | SGM (its pixels) | {} | anchored, SGM's pixels | anchored, holes |", METHODS.join(" | "));
    println!("|---|---|{}---|---|", "---|".repeat(METHODS.len()));
    let rig = Rig::new(args.real_baseline, Rig::DEFAULT_MIN_DEPTH_M)?;
    let mut sums = vec![0.0; METHODS.len()];
    for (top_path, bottom_path) in &pairs {
        let top = panocore::io::read_rgb(top_path, 1 << 26)?;
        let bottom = panocore::io::read_rgb(bottom_path, 1 << 26)?;
        let est = pipeline.estimate(StereoPair::new(&top, &bottom)?, &rig, Mode::Fused)?;
        let guide = luma(&bottom);
        let top_grey = matched_grey(&top, &guide, &rig)?;
        let images = Images::of(&guide, &top_grey, &rig);
        let sgm = est.sgm_depth_m.as_ref().context("SGM depth")?;
        let disparity = Disparities::of(&est, &rig)?;
        let ratio = |d: &Plane<f32>| evaluation::reprojection_error(&top, &bottom, d, rig.top_centre(), 60.0).map(|r| r.ratio());
        let name = format!(
            "{}/{}",
            top_path.parent().and_then(Path::parent).and_then(Path::file_name).map_or(String::new(), |s| s.to_string_lossy().into_owned()),
            top_path.file_stem().map_or(String::new(), |s| s.to_string_lossy().into_owned())
        );
        let mut row = format!("| {name} | {:.3} |", ratio(sgm)?);
        let mut split = String::new();
        for (m, sum) in sums.iter_mut().enumerate() {
            let (out, _) = timed(m, &est, &disparity, images, params, 1)?;
            let depth = Plane::from_vec(sgm.width(), sgm.height(), out.unwrap_or_else(|| est.network_depth_m.clone().expect("network").into_vec()));
            let r = ratio(&depth)?;
            *sum += r;
            row.push_str(&format!(" {r:.3} |"));
            if m + 1 == METHODS.len() {
                // Where the default's error sits: on SGM's pixels and on the holes, each scored
                // on its own.
                let part = |on_sgm: bool| {
                    let masked = depth.data().iter().zip(sgm.data()).map(|(&d, &s)| if s.is_finite() == on_sgm { d } else { f32::NAN }).collect();
                    ratio(&Plane::from_vec(sgm.width(), sgm.height(), masked))
                };
                split.push_str(&format!(" {:.3} | {:.3} |", part(true)?, part(false)?));
            }
        }
        println!("{row}{split}");
    }
    let means: Vec<String> = sums.iter().map(|s| format!("{:.3}", s / pairs.len().max(1) as f64)).collect();
    println!("| mean | — | {} |", means.join(" | "));
    Ok(())
}
