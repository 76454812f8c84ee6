//! `panodepth bench …`: benchmarks that print figures.
//!
//! `bench sgm` renders synthetic rooms (standard preset), writes the pairs as PNGs to a temporary
//! folder, then, for each `--max-disparity`, interleaves rounds of this crate's SGM (each
//! `--search` and `--paths`, on a pool of `--threads` threads) and of
//! `scripts/opencv_sgbm.py` (OpenCV `StereoSGBM` in modes HH, SGBM_3WAY and SGBM, timed inside the
//! Python process with `time.perf_counter`, same D, block size 5), and prints a table of times,
//! ratios to OpenCV HH and SGBM_3WAY, bad-pixel rates (> 1 row off the exact disparity) and
//! coverage on the non-polar pixels; with several D, how each configuration's time grows; with
//! `--record FILE`, one dated Markdown row per configuration added to FILE's SGM speed table.

use std::collections::HashMap;
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, bail};
use panocore::metrics::DisparityScore;
use panocore::pair::StereoPair;
use panocore::rig::Rig;
use panocore::geometry::{Equirect, VerticalRig};
use panocore::raster::Plane;
use clap::builder::TypedValueParser;
use panocore::stats::median;
use panocore::sgm::{Paths, Search, Sgm, SgmParams, SgmTimings, Stat, luma};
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
    // Both defaults are in the repository, two folders above this package.
    /// Python with numpy and opencv-python-headless (see scripts/setup-bench-venv.sh).
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/../../.venvs/bench/bin/python"))]
    pub python: PathBuf,
    /// The OpenCV side of the benchmark.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scripts/opencv_sgbm.py"))]
    pub script: PathBuf,
    /// Image width (height = width / 2).
    #[arg(long, default_value_t = 1024)]
    pub width: usize,
    /// Numbers of disparities D (multiples of 16, for OpenCV), comma-separated: each gets its
    /// own table, and the last line compares their times.
    #[arg(long, value_delimiter = ',', default_value = "64")]
    pub max_disparity: Vec<usize>,
    /// Our searches to run (comma-separated: pyramid, full).
    #[arg(long, value_delimiter = ',', default_value = "pyramid,full", value_parser = clap::builder::PossibleValuesParser::new(["pyramid", "full"]).map(|s| s.parse::<Search>().unwrap()))]
    pub search: Vec<Search>,
    /// Our aggregation paths to run (comma-separated: 8, 4).
    #[arg(long, value_delimiter = ',', default_value = "8", value_parser = clap::builder::PossibleValuesParser::new(["8", "4"]).map(|s| s.parse::<u8>().unwrap()))]
    pub paths: Vec<u8>,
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
    /// Add one dated Markdown row per configuration (date, commit, CPU, command, figures) to the
    /// SGM speed table of this file (e.g. docs/performance.md; the table is made if missing).
    #[arg(long)]
    pub record: Option<PathBuf>,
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

struct Pair {
    top: Plane<u8>,
    bottom: Plane<u8>,
    gt: Plane<f32>,
}

fn bench_sgm(a: SgmBenchArgs) -> anyhow::Result<()> {
    if a.width == 0 || a.width % 2 != 0 {
        bail!("--width {} must be even and positive (height = width / 2)", a.width);
    }
    if a.max_disparity.is_empty() || a.max_disparity.iter().any(|&d| d == 0 || d % 16 != 0) {
        bail!("--max-disparity {:?} must be positive multiples of 16 (OpenCV's numDisparities)", a.max_disparity);
    }
    if a.pairs == 0 || a.repeat == 0 || a.rounds == 0 || a.threads == 0 || a.search.is_empty() || a.paths.is_empty() {
        bail!("--pairs, --repeat, --rounds, --threads, --search and --paths must not be zero or empty");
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
    let mut recorded = Vec::new();
    // Per configuration name, its time at each D.
    let mut by_d: Vec<(String, Vec<(usize, f64)>)> = Vec::new();
    for &d in &a.max_disparity {
        let rows = bench_one_d(&a, d, size, rig, baseline, &pairs, &pool, &dir)?;
        for r in rows.iter().filter(|r| r.ours) {
            match by_d.iter_mut().find(|(n, _)| *n == r.name) {
                Some((_, v)) => v.push((d, r.ms)),
                None => by_d.push((r.name.clone(), vec![(d, r.ms)])),
            }
        }
        recorded.push((d, rows));
    }
    if a.max_disparity.len() > 1 {
        for (name, v) in &by_d {
            let (d0, t0) = v[0];
            let ratios: Vec<String> = v[1..].iter().map(|(d, t)| format!("D = {d}: {:.2}× D = {d0}", t / t0)).collect();
            println!("{name}: {}", ratios.join(", "));
        }
    }
    if let Some(path) = &a.record {
        record_rows(path, &a, size, &recorded)?;
        eprintln!("added {} rows to the SGM speed table of {}", recorded.iter().map(|(_, r)| r.iter().filter(|r| r.ours).count()).sum::<usize>(), path.display());
    }
    if a.keep.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}

/// One row of a table: a matcher, its time (mean over pairs of the median) and its accuracy.
struct Row {
    name: String,
    ours: bool,
    ms: f64,
    score: DisparityScore,
    /// Our rows: `ms` over OpenCV HH's and SGBM_3WAY's in the same run.
    vs_hh: Option<f64>,
    vs_3way: Option<f64>,
}

/// Our configurations and OpenCV's modes at one D, interleaved round by round; prints the table.
#[allow(clippy::too_many_arguments)]
fn bench_one_d(a: &SgmBenchArgs, d: usize, size: Equirect, rig: VerticalRig, baseline: f64, pairs: &[Pair], pool: &rayon::ThreadPool, dir: &std::path::Path) -> anyhow::Result<Vec<Row>> {
    let params = SgmParams { num_disparities: d, ..SgmParams::default() };
    let polar = params.polar_limit_deg;
    // Each configuration with its own reusable workspace.
    let mut ours: Vec<Ours> = a
        .search
        .iter()
        .flat_map(|&search| a.paths.iter().map(move |&p| (search, if p == 4 { Paths::Four } else { Paths::Eight })))
        .map(|(search, paths)| Ours {
            sgm: Sgm::new(SgmParams { paths, search, ..params.clone() }),
            ms: vec![Vec::new(); a.pairs],
            stages: Vec::new(),
            disp: vec![Vec::new(); a.pairs],
        })
        .collect();
    let modes: Vec<String> = a.modes.split(',').map(str::to_owned).collect();
    let mut cv_ms: Vec<Vec<Vec<f64>>> = vec![vec![Vec::new(); a.pairs]; modes.len()];
    let sgm_rig = Rig::new(baseline, Rig::DEFAULT_MIN_DEPTH_M)?;
    for round in 0..a.rounds {
        for o in ours.iter_mut() {
            eprintln!("D = {d}, round {}/{}: ours ({}) …", round + 1, a.rounds, o.name());
            for (i, p) in pairs.iter().enumerate() {
                let pair = StereoPair::new(&p.top, &p.bottom)?;
                o.sgm.compute(pool, pair, &sgm_rig)?; // warm-up (workspace, caches)
                for _ in 0..a.repeat {
                    let t = Instant::now();
                    let out = o.sgm.compute(pool, pair, &sgm_rig)?;
                    o.ms[i].push(t.elapsed().as_secs_f64() * 1e3);
                    o.stages.push(out.timings);
                    if o.disp[i].is_empty() {
                        o.disp[i] = out.disparity_rad.data().iter().map(|&r| size.disparity_rows(r as f64) as f32).collect();
                    }
                }
            }
        }
        eprintln!("D = {d}, round {}/{}: OpenCV …", round + 1, a.rounds);
        let output = Command::new(&a.python)
            .arg(&a.script)
            .args(["--pairs-dir", &dir.to_string_lossy(), "--out-dir", &dir.to_string_lossy()])
            .args(["--pairs", &a.pairs.to_string(), "--num-disparities", &d.to_string()])
            .args(["--block-size", "5", "--repeat", &a.repeat.to_string(), "--threads", &a.threads.to_string()])
            .args(["--modes", &a.modes])
            .output()
            .with_context(|| format!("running {}", a.python.display()))?;
        if !output.status.success() {
            bail!("{} failed:\n{}", a.script.display(), String::from_utf8_lossy(&output.stderr));
        }
        let stdout = String::from_utf8_lossy(&output.stdout);
        let line = stdout.lines().last().context("OpenCV script printed nothing")?;
        // `{"MODE": [ms per pair, …], …}`
        let timings: HashMap<String, Vec<f64>> =
            serde_json::from_str(line).with_context(|| format!("the OpenCV script's last line is not its timings: {line}"))?;
        for (m, mode) in modes.iter().enumerate() {
            let per_pair = timings.get(mode).cloned().with_context(|| format!("no timings for {mode} in {line}"))?;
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
    let mut rows: Vec<Row> = Vec::new();
    for o in ours.iter_mut() {
        let mut s = DisparityScore::default();
        for (i, p) in pairs.iter().enumerate() {
            s.add(DisparityScore::of(size, rig, &p.gt, &o.disp[i], polar));
        }
        rows.push(Row { name: o.name(), ours: true, ms: mean_of_medians(&mut o.ms), score: s, vs_hh: None, vs_3way: None });
    }
    for (m, mode) in modes.iter().enumerate() {
        let mut s = DisparityScore::default();
        for (i, p) in pairs.iter().enumerate() {
            let path = dir.join(format!("{mode}_{i}.npy"));
            let dm: ndarray::Array2<f32> = ndarray_npy::read_npy(&path).with_context(|| format!("reading {}", path.display()))?;
            if dm.dim() != (size.height(), size.width()) {
                bail!("{} is {:?}, expected {}×{}", path.display(), dm.dim(), size.height(), size.width());
            }
            let v: Vec<f32> = dm.iter().copied().collect();
            s.add(DisparityScore::of(size, rig, &p.gt, &v, polar));
        }
        rows.push(Row { name: format!("OpenCV {mode}"), ours: false, ms: mean_of_medians(&mut cv_ms[m]), score: s, vs_hh: None, vs_3way: None });
    }
    let cv = |m: &str| rows.iter().find(|r| r.name == format!("OpenCV {m}")).map(|r| r.ms);
    let (hh, three) = (cv("HH"), cv("SGBM_3WAY"));
    for r in rows.iter_mut().filter(|r| r.ours) {
        r.vs_hh = hh.map(|t| r.ms / t);
        r.vs_3way = three.map(|t| r.ms / t);
    }

    let pct = |n: usize, d: usize| 100.0 * n as f64 / d.max(1) as f64;
    println!(
        "SGM benchmark: {} pairs {}×{}, D = {d}, {} thread(s), {} rounds × {} repeats, {:?}; times = mean over pairs of the median; bad = |d − d_gt| > 1 row on valid non-polar pixels (|lat| ≤ {polar}°)",
        a.pairs,
        size.width(),
        size.height(),
        a.threads,
        a.rounds,
        a.repeat,
        ours[0].sgm.isa(),
    );
    let ratio = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.3}"));
    println!("{:<30} {:>10} {:>8} {:>10} {:>9} {:>10} {:>9}", "method", "ms", "×HH", "×3WAY", "bad %", "coverage %", "AbsRel");
    for r in &rows {
        println!(
            "{:<30} {:>10.2} {:>8} {:>10} {:>9.2} {:>10.1} {:>9.4}",
            r.name,
            r.ms,
            ratio(r.vs_hh),
            ratio(r.vs_3way),
            pct(r.score.bad, r.score.valid),
            pct(r.score.valid, r.score.evaluated),
            r.score.abs_rel()
        );
    }
    for o in &ours {
        if let Some(mean) = SgmTimings::per_stage(&o.stages, Stat::Mean) {
            println!("{} stages (mean ms): {mean}", o.name());
        }
    }
    Ok(rows)
}

/// The header of the table `--record` writes to.
const RECORD_HEADER: &str = "| date | commit | CPU | W × H | D | method | ms | × HH (HH ms) | × 3WAY (3WAY ms) | bad (OpenCV's) | coverage | command |";

/// `text` with `rows` added at the end of the table headed by [`RECORD_HEADER`] (its last row
/// before the first line that is not a table row), or as a new table at the end of `text`.
fn with_rows(text: &str, rows: &[String]) -> String {
    let lines: Vec<&str> = text.lines().collect();
    let Some(header) = lines.iter().position(|l| l.trim_end() == RECORD_HEADER) else {
        let gap = if text.is_empty() || text.ends_with("\n\n") { "" } else if text.ends_with('\n') { "\n" } else { "\n\n" };
        let separator = "|---".repeat(RECORD_HEADER.matches(" | ").count() + 1) + "|";
        return format!("{text}{gap}{RECORD_HEADER}\n{separator}\n{}\n", rows.join("\n"));
    };
    let end = lines[header..].iter().position(|l| !l.starts_with('|')).map_or(lines.len(), |k| header + k);
    let mut out: Vec<&str> = lines[..end].to_vec();
    out.extend(rows.iter().map(String::as_str));
    out.extend(&lines[end..]);
    out.join("\n") + "\n"
}

/// Adds one Markdown row per configuration of every D to the SGM speed table of `path` (see
/// [`with_rows`]): date, commit, CPU, the command line, and the figures.
fn record_rows(path: &std::path::Path, a: &SgmBenchArgs, size: Equirect, recorded: &[(usize, Vec<Row>)]) -> anyhow::Result<()> {
    use std::fmt::Write;
    let commit = Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map_or("unknown".to_owned(), |o| String::from_utf8_lossy(&o.stdout).trim().to_owned());
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split(':').nth(1)).map(|m| m.trim().to_owned()))
        .unwrap_or_else(|| "unknown CPU".to_owned());
    let cpu = format!("{cpu} ({:?}), {} thread(s)", panocore::sgm::Isa::detect(), a.threads);
    let command = std::env::args().map(|s| s.rsplit('/').next().unwrap_or(&s).to_owned()).collect::<Vec<_>>().join(" ");
    let date = utc_date();
    let mut rows_out = Vec::new();
    let pct = |n: usize, d: usize| 100.0 * n as f64 / d.max(1) as f64;
    let find = |rows: &[Row], name: &str| rows.iter().find(|r| r.name == name).map_or(f64::NAN, |r| r.ms);
    for (d, rows) in recorded {
        let (hh, three) = (find(rows, "OpenCV HH"), find(rows, "OpenCV SGBM_3WAY"));
        let cv_bad = |name: &str| rows.iter().find(|r| r.name == name).map_or(f64::NAN, |r| pct(r.score.bad, r.score.valid));
        for r in rows.iter().filter(|r| r.ours) {
            let mut row = String::new();
            write!(
                row,
                "| {date} | {commit} | {cpu} | {}×{} | {d} | {} | {:.1} ms | {:.3} ({hh:.1} ms) | {:.3} ({three:.1} ms) | {:.2} % (HH {:.2} %, 3WAY {:.2} %) | {:.1} % | `{command}` |",
                size.width(),
                size.height(),
                r.name,
                r.ms,
                r.ms / hh,
                r.ms / three,
                pct(r.score.bad, r.score.valid),
                cv_bad("OpenCV HH"),
                cv_bad("OpenCV SGBM_3WAY"),
                pct(r.score.valid, r.score.evaluated),
            )?;
            rows_out.push(row);
        }
    }
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    std::fs::write(path, with_rows(&text, &rows_out)).with_context(|| format!("writing {}", path.display()))
}

/// Today's date (UTC) as `YYYY-MM-DD`.
fn utc_date() -> String {
    let days = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs() / 86_400) as i64;
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}")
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

impl Ours {
    fn name(&self) -> String {
        let p = self.sgm.params();
        let paths = match p.paths {
            Paths::Eight => 8,
            Paths::Four => 4,
        };
        format!("panodepth {paths}-path {}{}", p.search, if self.sgm.uses_u8_paths() && p.search == Search::Full { " (u8)" } else { "" })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recorded_rows_join_their_table_not_the_end_of_the_file() {
        let separator = "|---".repeat(12) + "|";
        let text = format!("# Performance\n\n## SGM speed\n\n{RECORD_HEADER}\n{separator}\n| old |\n\nA paragraph.\n\n| other | table |\n");
        let out = with_rows(&text, &["| new 1 |".to_owned(), "| new 2 |".to_owned()]);
        assert_eq!(out, format!("# Performance\n\n## SGM speed\n\n{RECORD_HEADER}\n{separator}\n| old |\n| new 1 |\n| new 2 |\n\nA paragraph.\n\n| other | table |\n"));
        // A file without the table gets it, with its header, at the end.
        let out = with_rows("# Performance\n", &["| new |".to_owned()]);
        assert_eq!(out, format!("# Performance\n\n{RECORD_HEADER}\n{separator}\n| new |\n"));
        assert_eq!(with_rows("", &["| new |".to_owned()]), format!("{RECORD_HEADER}\n{separator}\n| new |\n"));
    }
}
