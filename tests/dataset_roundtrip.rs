//! What `panocore::synth::write_dataset` writes reads back, through `Dataset`, as exactly the
//! arrays the renderer produced (colour byte for byte, depth and normals bit for bit), with the
//! baseline taken from `rig.json`.

use panocore::dataset::{self, Dataset, INVALID_GRAY, Kind, View};
use panocore::synth::{self, Preset, SCENE_NAME, Scene, SynthOptions};

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn synth_output_reads_back_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("synth");
    // A baseline other than 3D60's, so the test sees whether rig.json was read.
    let opts = SynthOptions::new(&out, 2, 7, 64, Some(0.31), Preset::Standard).unwrap();
    let progress = std::cell::RefCell::new(Vec::new());
    synth::write_dataset(&opts, |done| progress.borrow_mut().push(done)).unwrap();
    assert_eq!(*progress.borrow(), [1, 2]);

    let ds = Dataset::open_dir(&out).unwrap();
    assert_eq!(ds.len(), 2);
    assert_eq!(ds.baseline_m(), 0.31);
    for i in 0..ds.len() {
        let scene = Scene::generate_for_baseline(opts.preset, opts.seed, i, opts.baseline_m);
        let views = synth::render_sample(&scene, opts.size, opts.baseline_m);
        let [ld, right, up] = &views;

        for kind in Kind::ALL {
            for view in View::ALL {
                assert_eq!(ds.sample_files(i).path(kind, view), out.join(dataset::file_name(i, SCENE_NAME, kind, view)));
            }
        }
        let s = ds.load(i).unwrap();
        assert_eq!(s.name, format!("{i}_{SCENE_NAME}"));
        assert_eq!(s.size(), opts.size);
        assert!(s.top == up.color, "sample {i}: top must be the Up render");
        assert!(s.bottom == ld.color, "sample {i}: bottom must be the Left_Down render");
        assert_eq!(bits(s.depth_m.data()), bits(ld.depth.data()), "sample {i}: Left_Down depth");

        // The mask, computed here from the renders rather than by the reader's own function.
        let expected: Vec<bool> = ld
            .color
            .pixels()
            .zip(ld.depth.data())
            .map(|(c, &d)| d.is_finite() && d > 0.0 && c.0 != INVALID_GRAY)
            .collect();
        assert_eq!(s.valid.data(), expected.as_slice());
        // Closed rooms: nearly every pixel has a finite depth, so a mask that drops them is wrong.
        let valid = expected.iter().filter(|v| **v).count();
        assert!(valid * 10 > expected.len() * 9, "sample {i}: only {valid} of {} valid", expected.len());

        for (view, render) in View::ALL.into_iter().zip([ld, right, up]) {
            assert!(ds.load_color(i, view).unwrap() == render.color, "sample {i} {view:?} colour");
            assert_eq!(bits(ds.load_depth(i, view).unwrap().data()), bits(render.depth.data()), "sample {i} {view:?} depth");
            let normals = ds.load_normal(i, view).unwrap();
            let flat = |n: &[[f32; 3]]| n.iter().flat_map(|v| v.map(f32::to_bits)).collect::<Vec<_>>();
            assert_eq!(flat(normals.data()), flat(render.normal.data()), "sample {i} {view:?} normals");
        }
    }
}
