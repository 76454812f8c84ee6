//! Criterion benchmark of [`panocore::sgm::Sgm::compute`] on a synthetic room at 1024×512, D = 64,
//! on a 2-thread pool (the service's budget), 8 and 4 paths. `cargo bench -p panocore --bench sgm`.

use criterion::{Criterion, criterion_group, criterion_main};
use panocore::geometry::{Equirect, VerticalRig};
use panocore::sgm::{Paths, Sgm, SgmParams, luma};
use panocore::synth::{Preset, Scene, render_view};

fn bench(c: &mut Criterion) {
    let size = Equirect::with_height(512);
    let rig = VerticalRig::new(0.26);
    let scene = Scene::generate_for_baseline(Preset::Standard, 2024, 0, rig.baseline_m);
    let bottom = luma(&render_view(&scene, size, [0.0; 3]).color);
    let top = luma(&render_view(&scene, size, rig.top_centre()).color);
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
criterion_main!(benches);
