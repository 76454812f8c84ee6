//! Render time of the synthetic rig: one 512×256 trinocular sample (3 views × 2×2 anti-aliased
//! colour + depth + normals), single-threaded and on the default rayon pool; and scene generation.
//!
//! `cargo bench -p panocore --bench synth`

use criterion::{Criterion, criterion_group, criterion_main};
use panocore::geometry::Equirect;
use panocore::synth::{Preset, Scene, render_sample};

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

criterion_group!(benches, bench);
criterion_main!(benches);
