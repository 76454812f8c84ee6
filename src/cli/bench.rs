//! `panodepth bench …`: benchmarks that print figures.
//!
//! `bench sgm` renders synthetic rooms (standard preset), writes the pairs as PNGs to a temporary
//! folder, then interleaves rounds of this crate's SGM (on a pool of `--threads` threads) and of
//! `scripts/opencv_sgbm.py` (OpenCV `StereoSGBM` in modes HH, SGBM_3WAY and SGBM, timed inside the
//! Python process with `time.perf_counter`, same D, block size 5), and prints a table of times,
//! ratios, bad-pixel rates (> 1 row off the exact disparity) and coverage on the non-polar pixels.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, bail};
use panocore::geometry::{Equirect, VerticalRig};
use panocore::raster::Plane;
use panocore::sgm::{Paths, Sgm, SgmParams, SgmTimings, Stat, luma};
use panocore::synth::{Preset, Scene, render_view};

#[derive(clap::Subcommand, Debug)]
pub enum BenchCommand {
    /// This SGM against OpenCV's StereoSGBM (HH, SGBM_3WAY, SGBM) on synthetic rooms.
    Sgm(SgmBenchArgs),
    /// Network, SGM and fused pipeline side by side: do network and SGM overlap?
    Pipeline(super::bench_pipeline::PipelineBenchArgs),
    /// Every fusion method on the same network and SGM outputs: accuracy (all, SGM-valid, holes) and time.
    Fusion(Box<super::bench_fusion::FusionBenchArgs>),
    /// Closed-loop load on a running server: throughput and latency percentiles.
    Load(super::bench_load::LoadArgs),
    /// Long mixed load (sizes, rigs, modes, streams) on a running server: RSS drift and peak.
    Soak(super::bench_soak::SoakArgs),
}

#[derive(clap::Args, Debug)]
pub struct SgmBenchArgs {
    /// Python with numpy and opencv-python-headless (see scripts/setup-bench-venv.sh).
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/.venvs/bench/bin/python"))]
    pub python: PathBuf,
    /// The OpenCV side of the benchmark.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/opencv_sgbm.py"))]
    pub script: PathBuf,
    /// Image width (height = width / 2).
    #[arg(long, default_value_t = 1024)]
    pub width: usize,
    /// Number of disparities D (a multiple of 16, for OpenCV).
    #[arg(long, default_value_t = 64)]
    pub max_disparity: usize,
    /// Rooms to render.
    #[arg(long, default_value_t = 3)]
    pub pairs: usize,
    /// Timed matchings per pair and round.
    #[arg(long, default_value_t = 10)]
    pub repeat: usize,
    /// Interleaved rounds (ours 8-path, ours 4-path, then OpenCV, per round).
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Threads for both matchers.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Scene stream.
    #[arg(long, default_value_t = 2024)]
    pub seed: u64,
    /// OpenCV modes to run (comma-separated).
    #[arg(long, default_value = "HH,SGBM_3WAY,SGBM")]
    pub modes: String,
    /// Keep the PNGs and disparities in this folder instead of a temporary one.
    #[arg(long)]
    pub keep: Option<PathBuf>,
}

pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Sgm(args) => bench_sgm(args),
        BenchCommand::Pipeline(args) => super::bench_pipeline::run(args),
        BenchCommand::Load(args) => super::bench_load::run(args),
        BenchCommand::Fusion(args) => super::bench_fusion::run(*args),
        BenchCommand::Soak(args) => super::bench_soak::run(args),
    }
}

/// Accuracy of a disparity map (rows, NaN invalid) on the non-polar pixels with finite truth.
#[derive(Default, Clone, Copy)]
struct Score {
    evaluated: usize,
    valid: usize,
    bad: usize,
    abs_rel: f64,
}

impl Score {
    fn add(&mut self, other: Score) {
        self.evaluated += other.evaluated;
        self.valid += other.valid;
        self.bad += other.bad;
        self.abs_rel += other.abs_rel;
    }
}

fn score(size: Equirect, rig: VerticalRig, gt_depth: &Plane<f32>, disp_rows: &[f32], polar_limit_deg: f64) -> Score {
    let mut s = Score::default();
    let (w, h) = (size.width(), size.height());
    for y in 0..h {
        let lat = size.latitude(y as f64);
        if lat.abs() > polar_limit_deg.to_radians() {
            continue;
        }
        for x in 0..w {
            let g = *gt_depth.get(x, y) as f64;
            if !(g.is_finite() && g > 0.0) {
                continue;
            }
            s.evaluated += 1;
            let d = disp_rows[y * w + x] as f64;
            if !d.is_finite() {
                continue;
            }
            let gd = size.disparity_rows(rig.disparity_from_depth(lat, g));
            s.valid += 1;
            if (d - gd).abs() > 1.0 {
                s.bad += 1;
            }
            let z = rig.depth_from_disparity(lat, size.disparity_rad(d));
            s.abs_rel += if z.is_finite() { ((z - g).abs() / g).min(1.0) } else { 1.0 };
        }
    }
    s
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() { f64::NAN } else { v[v.len() / 2] }
}

struct Pair {
    top: Plane<u8>,
    bottom: Plane<u8>,
    gt: Plane<f32>,
}

fn bench_sgm(a: SgmBenchArgs) -> anyhow::Result<()> {
    if a.width == 0 || a.width % 2 != 0 {
        bail!("--width {} must be even and positive (height = width / 2)", a.width);
    }
    if a.max_disparity == 0 || a.max_disparity % 16 != 0 {
        bail!("--max-disparity {} must be a positive multiple of 16 (OpenCV's numDisparities)", a.max_disparity);
    }
    if a.pairs == 0 || a.repeat == 0 || a.rounds == 0 || a.threads == 0 {
        bail!("--pairs, --repeat, --rounds and --threads must be at least 1");
    }
    if !a.python.exists() {
        bail!("{} not found: run scripts/setup-bench-venv.sh or pass --python", a.python.display());
    }
    if !a.script.exists() {
        bail!("{} not found: pass --script", a.script.display());
    }
    let size = Equirect::new(a.width, a.width / 2)?;
    let preset = Preset::Standard;
    let baseline = preset.default_baseline_m();
    let rig = VerticalRig::new(baseline);
    let dir = match &a.keep {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!("panodepth-bench-sgm-{}", std::process::id())),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;

    eprintln!("rendering {} rooms at {}×{} …", a.pairs, size.width(), size.height());
    let mut pairs = Vec::new();
    for i in 0..a.pairs {
        let scene = Scene::generate_for_baseline(preset, a.seed, i, baseline);
        let bottom = render_view(&scene, size, [0.0, 0.0, 0.0]);
        let top = render_view(&scene, size, rig.top_centre());
        panocore::io::write_png(&dir.join(format!("pair_{i}_top.png")), &top.color)?;
        panocore::io::write_png(&dir.join(format!("pair_{i}_bottom.png")), &bottom.color)?;
        pairs.push(Pair { top: luma(&top.color), bottom: luma(&bottom.color), gt: bottom.depth });
    }

    let pool = rayon::ThreadPoolBuilder::new().num_threads(a.threads).build()?;
    let params = SgmParams { num_disparities: a.max_disparity, ..SgmParams::default() };
    let polar = params.polar_limit_deg;
    // Ours with 8 and with 4 paths, each with its own reusable workspace.
    let mut ours = [Paths::Eight, Paths::Four].map(|paths| Ours {
        sgm: Sgm::new(SgmParams { paths, ..params.clone() }),
        ms: vec![Vec::new(); a.pairs],
        stages: Vec::new(),
        disp: vec![Vec::new(); a.pairs],
    });
    let modes: Vec<String> = a.modes.split(',').map(str::to_owned).collect();
    let mut cv_ms: Vec<Vec<Vec<f64>>> = vec![vec![Vec::new(); a.pairs]; modes.len()];
    for round in 0..a.rounds {
        for o in ours.iter_mut() {
            eprintln!("round {}/{}: ours ({:?} paths) …", round + 1, a.rounds, o.sgm.params().paths);
            for (i, p) in pairs.iter().enumerate() {
                o.sgm.compute(&pool, &p.top, &p.bottom, baseline)?; // warm-up (workspace, caches)
                for _ in 0..a.repeat {
                    let t = Instant::now();
                    let out = o.sgm.compute(&pool, &p.top, &p.bottom, baseline)?;
                    o.ms[i].push(t.elapsed().as_secs_f64() * 1e3);
                    o.stages.push(out.timings);
                    if o.disp[i].is_empty() {
                        o.disp[i] = out.disparity_rad.data().iter().map(|&r| size.disparity_rows(r as f64) as f32).collect();
                    }
                }
            }
        }
        eprintln!("round {}/{}: OpenCV …", round + 1, a.rounds);
        let output = Command::new(&a.python)
            .arg(&a.script)
            .args(["--pairs-dir", &dir.to_string_lossy(), "--out-dir", &dir.to_string_lossy()])
            .args(["--pairs", &a.pairs.to_string(), "--num-disparities", &a.max_disparity.to_string()])
            .args(["--block-size", "5", "--repeat", &a.repeat.to_string(), "--threads", &a.threads.to_string()])
            .args(["--modes", &a.modes])
            .output()
            .with_context(|| format!("running {}", a.python.display()))?;
        if !output.status.success() {
            bail!("{} failed:\n{}", a.script.display(), String::from_utf8_lossy(&output.stderr));
        }
        let stdout = String::from_utf8_lossy(&output.stdout);
        let line = stdout.lines().last().context("OpenCV script printed nothing")?;
        for (m, mode) in modes.iter().enumerate() {
            let per_pair = json_list(line, mode).with_context(|| format!("no timings for {mode} in {line}"))?;
            if per_pair.len() != a.pairs {
                bail!("{mode}: {} timings for {} pairs in {line}", per_pair.len(), a.pairs);
            }
            for (i, v) in per_pair.into_iter().enumerate() {
                cv_ms[m][i].push(v);
            }
        }
    }

    // Times: per pair the median over rounds × repeats, then the mean over pairs.
    let mean_of_medians = |v: &mut [Vec<f64>]| v.iter_mut().map(|v| median(v)).sum::<f64>() / a.pairs as f64;
    let mut rows: Vec<(String, f64, Score)> = Vec::new();
    for o in ours.iter_mut() {
        let mut s = Score::default();
        for (i, p) in pairs.iter().enumerate() {
            s.add(score(size, rig, &p.gt, &o.disp[i], polar));
        }
        let name = match o.sgm.params().paths {
            Paths::Eight => "panodepth SGM 8-path",
            Paths::Four => "panodepth SGM 4-path",
        };
        rows.push((name.to_owned(), mean_of_medians(&mut o.ms), s));
    }
    for (m, mode) in modes.iter().enumerate() {
        let mut s = Score::default();
        for (i, p) in pairs.iter().enumerate() {
            let path = dir.join(format!("{mode}_{i}.npy"));
            let d: ndarray::Array2<f32> = ndarray_npy::read_npy(&path).with_context(|| format!("reading {}", path.display()))?;
            if d.dim() != (size.height(), size.width()) {
                bail!("{} is {:?}, expected {}×{}", path.display(), d.dim(), size.height(), size.width());
            }
            let v: Vec<f32> = d.iter().copied().collect();
            s.add(score(size, rig, &p.gt, &v, polar));
        }
        rows.push((format!("OpenCV {mode}"), mean_of_medians(&mut cv_ms[m]), s));
    }

    let pct = |n: usize, d: usize| 100.0 * n as f64 / d.max(1) as f64;
    println!(
        "SGM benchmark: {} pairs {}×{}, D = {}, {} thread(s), {} rounds × {} repeats, {:?} with {} path lanes; times = mean over pairs of the median; bad = |d − d_gt| > 1 row on valid non-polar pixels (|lat| ≤ {polar}°)",
        a.pairs,
        size.width(),
        size.height(),
        a.max_disparity,
        a.threads,
        a.rounds,
        a.repeat,
        ours[0].sgm.isa(),
        if ours[0].sgm.uses_u8_paths() { "u8" } else { "u16" }
    );
    let (t8, t4) = (rows[0].1, rows[1].1);
    println!("{:<22} {:>10} {:>12} {:>12} {:>9} {:>10} {:>9}", "method", "ms", "8-path/this", "4-path/this", "bad %", "coverage %", "AbsRel");
    for (name, ms, s) in &rows {
        println!(
            "{:<22} {:>10.2} {:>12.3} {:>12.3} {:>9.2} {:>10.1} {:>9.4}",
            name,
            ms,
            t8 / ms,
            t4 / ms,
            pct(s.bad, s.valid),
            pct(s.valid, s.evaluated),
            s.abs_rel / s.valid.max(1) as f64
        );
    }
    for o in &ours {
        if let Some(mean) = SgmTimings::per_stage(&o.stages, Stat::Mean) {
            println!("{:?}-path stages (mean ms): {mean}", o.sgm.params().paths);
        }
    }
    // The targets (#3), where the modes were run.
    let bad = |s: &Score| pct(s.bad, s.valid);
    let find = |m: &str| rows.iter().find(|r| r.0 == format!("OpenCV {m}"));
    for (m, limit) in [("HH", 0.15), ("SGBM_3WAY", 0.6)] {
        if let Some((_, ms, s)) = find(m) {
            let (r, lower) = (t8 / ms, bad(&rows[0].2) < bad(s));
            println!(
                "target 8-path ≤ {limit} × {m}: {r:.3} {}; bad {:.2} % vs {:.2} % {}",
                if r <= limit { "met" } else { "NOT met" },
                bad(&rows[0].2),
                bad(s),
                if lower { "(lower: met)" } else { "(NOT lower)" }
            );
        }
    }
    if a.keep.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}

/// One of our configurations: its matcher and what it measured.
struct Ours {
    sgm: Sgm,
    /// Per pair, every timed call (ms).
    ms: Vec<Vec<f64>>,
    stages: Vec<SgmTimings>,
    /// Per pair, the disparity in rows of the first call (NaN invalid).
    disp: Vec<Vec<f32>>,
}

/// The numbers of `"key": [a, b, …]` in a one-line JSON object (the script's output).
fn json_list(line: &str, key: &str) -> Option<Vec<f64>> {
    let start = line.find(&format!("\"{key}\""))?;
    let rest = &line[start..];
    let open = rest.find('[')?;
    let close = rest.find(']')?;
    rest[open + 1..close].split(',').map(|s| s.trim().parse().ok()).collect()
}

