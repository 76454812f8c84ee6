//! Benchmark of [`panocore::sgm::Sgm::compute`] on a synthetic room at 1024×512, D = 64, on a
//! 2-thread pool (the service's budget), 8 and 4 paths.
//!
//! * `cargo bench -p panocore --bench sgm` — Criterion;
//! * `cargo bench -p panocore --bench sgm -- --quick [--height 512] [--threads 2] [--calls 30]` —
//!   a quick table instead: per configuration (8/4 paths × every instruction-set level this CPU
//!   has, or `--isa avx512|avx2|portable`, `--only TEXT` to keep those whose name contains it, `--save-pairs DIR` to write the pair as
//!   PNG for `scripts/opencv_sgbm.py`, `--stages min` for stage minima instead of medians, `--warmup K` for `K` seam warm-up columns
//!   instead of a full lap; on AVX-512 with VBMI both the `u8`-lane kernel and the
//!   `u16` one), the median and minimum wall time of `--calls` calls, the CPU time of all threads
//!   per call, and the median of each stage. The configurations take turns call by call, so
//!   that they share the machine's load alike; on a shared machine the minimum and the CPU time
//!   are the steadier figures.

/// The service's allocator (see `crates/panodepth-cli/src/main.rs`), so that both SGM benchmarks time what it runs:
/// where buffers land changes the sweeps' speed (see `sgm::buffers::Placed`).
#[cfg(all(unix, not(target_env = "musl")))]
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

use std::time::Instant;

use criterion::{Criterion, criterion_group};
use panocore::geometry::{Equirect, VerticalRig};
use panocore::pair::StereoPair;
use panocore::raster::Plane;
use panocore::rig::Rig;
use panocore::sgm::{Isa, Paths, Sgm, SgmParams, SgmTimings, Stat, luma};
use panocore::synth::{Preset, Scene, render_view};

fn pair(height: usize) -> (Plane<u8>, Plane<u8>, VerticalRig) {
    pair_saved(height, None)
}

/// The benchmark's pair; with `save`, also written as `pair_0_{top,bottom}.png` there (the
/// layout `scripts/opencv_sgbm.py --pairs-dir` reads).
fn pair_saved(height: usize, save: Option<&std::path::Path>) -> (Plane<u8>, Plane<u8>, VerticalRig) {
    let size = Equirect::with_height(height);
    let rig = VerticalRig::new(0.26);
    let scene = Scene::generate_for_baseline(Preset::Standard, 2024, 0, rig.baseline_m);
    let bottom_rgb = render_view(&scene, size, [0.0; 3]).color;
    let top_rgb = render_view(&scene, size, rig.top_centre()).color;
    if let Some(dir) = save {
        panocore::io::write_png(&dir.join("pair_0_top.png"), &top_rgb).unwrap();
        panocore::io::write_png(&dir.join("pair_0_bottom.png"), &bottom_rgb).unwrap();
    }
    (luma(&top_rgb), luma(&bottom_rgb), rig)
}

fn bench(c: &mut Criterion) {
    let (top, bottom, rig) = pair(512);
    let (stereo, sgm_rig) = (StereoPair::new(&top, &bottom).unwrap(), Rig::new(rig.baseline_m, Rig::DEFAULT_MIN_DEPTH_M).unwrap());
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let mut group = c.benchmark_group("sgm_1024x512_d64_2threads");
    group.sample_size(20);
    for (name, paths) in [("8paths", Paths::Eight), ("4paths", Paths::Four)] {
        let mut sgm = Sgm::new(SgmParams { num_disparities: 64, paths, ..SgmParams::default() });
        group.bench_function(name, |b| b.iter(|| sgm.compute(&pool, stereo, &sgm_rig).unwrap()));
    }
    group.finish();
}

criterion_group!(benches, bench);


fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn quick(args: &[String]) {
    let height = arg(args, "--height", 512usize);
    let threads = arg(args, "--threads", 2usize);
    let calls = arg(args, "--calls", 30usize).max(1);
    let d = arg(args, "--max-disparity", 64usize);
    // `--warmup K`: the horizontal paths' warm-up columns before the seam (default: a full lap).
    let warmup: Option<usize> = args.iter().position(|a| a == "--warmup").and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok());
    let isas: Vec<Isa> = match arg(args, "--isa", String::new()).as_str() {
        "avx512" => vec![Isa::Avx512],
        "avx2" => vec![Isa::Avx2],
        "portable" => vec![Isa::Portable],
        _ => Isa::available(),
    };
    // `--save-pairs DIR`: also write the pair as PNG for OpenCV.
    let save = arg(args, "--save-pairs", String::new());
    let (top, bottom, rig) = pair_saved(height, (!save.is_empty()).then(|| std::path::Path::new(&save)));
    let (stereo, sgm_rig) = (StereoPair::new(&top, &bottom).unwrap(), Rig::new(rig.baseline_m, Rig::DEFAULT_MIN_DEPTH_M).unwrap());
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    println!("{}×{height}, D = {d}, {threads} thread(s), {calls} calls per configuration, interleaved (ms)", 2 * height);
    println!(
        "{:<22} {:>8} {:>8} {:>8} | {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7}",
        "config", "median", "min", "cpu", "census", "phase1", "phase2", "consist", "filter", "median", "smooth", "output"
    );
    // Every configuration: per level and path count, the `u8`-lane AVX-512 kernel where it runs
    // and the `u16` one beside it.
    let mut configs = Vec::new();
    for &isa in &isas {
        for paths in [Paths::Eight, Paths::Four] {
            let sgm = Sgm::new(SgmParams { num_disparities: d, paths, seam_warmup_px: warmup, ..SgmParams::default() }).with_isa(isa);
            if sgm.uses_u8_paths() {
                configs.push((format!("{:?}/u8 {:?}", sgm.isa(), paths), sgm));
                let wide = Sgm::new(SgmParams { num_disparities: d, paths, seam_warmup_px: warmup, ..SgmParams::default() }).with_isa(isa).with_u8_paths(false);
                configs.push((format!("{:?}/u16 {:?}", wide.isa(), paths), wide));
            } else {
                configs.push((format!("{:?} {:?}", sgm.isa(), paths), sgm));
            }
        }
    }
    // `--only TEXT`: the configurations whose name contains it (e.g. `u8`, `u16 Eight`).
    let only = arg(args, "--only", String::new());
    configs.retain(|(name, _)| name.contains(&only));
    let mut wall = vec![Vec::new(); configs.len()];
    let mut stages: Vec<Vec<SgmTimings>> = vec![Vec::new(); configs.len()];
    let mut cpu = vec![0u64; configs.len()];
    for (_, sgm) in &mut configs {
        sgm.compute(&pool, stereo, &sgm_rig).unwrap();
    }
    // Round-robin, so that the configurations share whatever else the machine is doing.
    for _ in 0..calls {
        for (k, (_, sgm)) in configs.iter_mut().enumerate() {
            let cpu0 = panocore::stats::process_cpu_ns();
            let t = Instant::now();
            let out = sgm.compute(&pool, stereo, &sgm_rig).unwrap();
            wall[k].push(t.elapsed().as_secs_f64() * 1e3);
            cpu[k] += panocore::stats::process_cpu_ns() - cpu0;
            stages[k].push(out.timings);
        }
    }
    let med = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    // `--stages min`: each stage's minimum over the calls instead of its median (on a shared
    // machine the least disturbed figure).
    let stat = if arg(args, "--stages", String::new()) == "min" { Stat::Min } else { Stat::Median };
    for (k, (name, _)) in configs.iter().enumerate() {
        let min = wall[k].iter().copied().fold(f64::INFINITY, f64::min);
        print!("{:<22} {:>8.2} {:>8.2} {:>8.2} |", name, med(wall[k].clone()), min, cpu[k] as f64 / calls as f64 / 1e6);
        // Every stage but the total, in the header's order.
        let st = SgmTimings::per_stage(&stages[k], stat).unwrap().stages();
        for ms in &st[..st.len() - 1] {
            print!(" {ms:>7.2}");
        }
        println!();
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "--quick") {
        quick(&args);
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
