//! Benchmark of [`panocore::sgm::Sgm::compute`] on a synthetic room at 1024×512, D = 64, on a
//! 2-thread pool (the service's budget), 8 and 4 paths.
//!
//! * `cargo bench -p panocore --bench sgm` — Criterion;
//! * `cargo bench -p panocore --bench sgm -- --quick [--height 512] [--threads 2] [--calls 30]` —
//!   a quick table instead: per configuration (8/4 paths × every instruction-set level this CPU
//!   has, or `--isa avx512|avx2|portable`), the median and minimum wall time of `--calls` calls,
//!   the CPU time of all threads per call, and the median of each stage. On a shared machine the
//!   minimum and the CPU time are the steadier figures.

use std::time::Instant;

use criterion::{Criterion, criterion_group};
use panocore::geometry::{Equirect, VerticalRig};
use panocore::raster::Plane;
use panocore::sgm::{Isa, Paths, Sgm, SgmParams, SgmTimings, luma};
use panocore::synth::{Preset, Scene, render_view};

fn pair(height: usize) -> (Plane<u8>, Plane<u8>, VerticalRig) {
    let size = Equirect::with_height(height);
    let rig = VerticalRig::new(0.26);
    let scene = Scene::generate_for_baseline(Preset::Standard, 2024, 0, rig.baseline_m);
    let bottom = luma(&render_view(&scene, size, [0.0; 3]).color);
    let top = luma(&render_view(&scene, size, rig.top_centre()).color);
    (top, bottom, rig)
}

fn bench(c: &mut Criterion) {
    let (top, bottom, rig) = pair(512);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let mut group = c.benchmark_group("sgm_1024x512_d64_2threads");
    group.sample_size(20);
    for (name, paths) in [("8paths", Paths::Eight), ("4paths", Paths::Four)] {
        let mut sgm = Sgm::new(SgmParams { num_disparities: 64, paths, ..SgmParams::default() });
        group.bench_function(name, |b| b.iter(|| sgm.compute(&pool, &top, &bottom, rig.baseline_m).unwrap()));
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
    let isas: Vec<Isa> = match arg(args, "--isa", String::new()).as_str() {
        "avx512" => vec![Isa::Avx512],
        "avx2" => vec![Isa::Avx2],
        "portable" => vec![Isa::Portable],
        _ => Isa::available(),
    };
    let (top, bottom, rig) = pair(height);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    println!("{}×{height}, D = {d}, {threads} thread(s), {calls} calls (ms)", 2 * height);
    println!(
        "{:<18} {:>8} {:>8} {:>8} | {:>7} {:>8} {:>8} {:>7} {:>7} {:>7} {:>7}",
        "config", "median", "min", "cpu", "census", "phase1", "phase2", "consist", "filter", "median", "output"
    );
    for isa in isas {
        for paths in [Paths::Eight, Paths::Four] {
            let mut sgm = Sgm::new(SgmParams { num_disparities: d, paths, ..SgmParams::default() }).with_isa(isa);
            sgm.compute(&pool, &top, &bottom, rig.baseline_m).unwrap();
            let mut wall = Vec::new();
            let mut stages: Vec<SgmTimings> = Vec::new();
            let cpu0 = panocore::cpu_time::process_cpu_ns();
            for _ in 0..calls {
                let t = Instant::now();
                let out = sgm.compute(&pool, &top, &bottom, rig.baseline_m).unwrap();
                wall.push(t.elapsed().as_secs_f64() * 1e3);
                stages.push(out.timings);
            }
            let cpu = (panocore::cpu_time::process_cpu_ns() - cpu0) as f64 / calls as f64 / 1e6;
            let med = |mut v: Vec<f64>| {
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            };
            let st = |f: fn(&SgmTimings) -> f64| med(stages.iter().map(f).collect());
            let min = wall.iter().copied().fold(f64::INFINITY, f64::min);
            println!(
                "{:<18} {:>8.2} {:>8.2} {:>8.2} | {:>7.2} {:>8.2} {:>8.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2}",
                format!("{:?} {:?}", sgm.isa(), paths),
                med(wall),
                min,
                cpu,
                st(|t| t.census_ms),
                st(|t| t.sweep_store_ms),
                st(|t| t.sweep_finish_ms),
                st(|t| t.consistency_ms),
                st(|t| t.filter_ms),
                st(|t| t.median_ms),
                st(|t| t.output_ms),
            );
        }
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
