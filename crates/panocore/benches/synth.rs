//! Render time of the synthetic rig: one 512×256 trinocular sample (3 views × anti-aliased
//! colour + depth + normals), single-threaded and on the default rayon pool; and scene generation.
//!
//! `cargo bench -p panocore --bench synth`
//!
//! For profilers (callgrind, perf) the binary also has a one-shot mode that runs exactly what
//! `panodepth synth` does — scene generation, rendering and writing the PNG/EXR files — for
//! `SYNTH_ONCE=N` samples of 512×256 (seed `SYNTH_SEED`, default 1) into a temporary folder (or
//! `SYNTH_OUT=DIR`, to keep the files), and prints the wall time per sample. Run it with
//! `RAYON_NUM_THREADS=1` to measure one core.

use criterion::{Criterion, criterion_group};
use panocore::geometry::Equirect;
use panocore::synth::{Preset, Scene, SynthOptions, render_sample, write_dataset};

fn bench(c: &mut Criterion) {
    let size = Equirect::with_height(256);
    let mut group = c.benchmark_group("synth");
    group.sample_size(10);
    for preset in Preset::ALL {
        let scene = Scene::generate(preset, 1, 0);
        let b = scene.baseline_m;
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
        group.bench_function(format!("render_sample_512x256_{preset}_1thread"), |bch| {
            bch.iter(|| one.install(|| render_sample(&scene, size, b)))
        });
        group.bench_function(format!("render_sample_512x256_{preset}_pool{}", rayon::current_num_threads()), |bch| {
            bch.iter(|| render_sample(&scene, size, b))
        });
    }
    group.bench_function("generate_standard", |bch| {
        let mut i = 0;
        bch.iter(|| {
            i += 1;
            Scene::generate(Preset::Standard, 1, i)
        })
    });
    group.finish();
}

/// The one-shot mode (see the module docs): `count` full samples written to a temporary folder,
/// or to `SYNTH_OUT` if set (to compare the files of two builds).
fn once(count: usize) {
    let seed = std::env::var("SYNTH_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(1);
    let dir = tempfile::tempdir().expect("temporary folder");
    let out = std::env::var_os("SYNTH_OUT").map_or_else(|| dir.path().to_path_buf(), std::path::PathBuf::from);
    let opts = SynthOptions::new(out, count, seed, 512, None, Preset::Standard).expect("options");
    let start = std::time::Instant::now();
    write_dataset(&opts, |_| {}).expect("write");
    let per = start.elapsed().as_secs_f64() / count as f64;
    println!("{count} samples of 512x256 (seed {seed}): {per:.3} s wall per sample");
}

criterion_group!(benches, bench);

fn main() {
    if let Some(count) = std::env::var("SYNTH_ONCE").ok().and_then(|s| s.parse().ok()) {
        once(count);
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
