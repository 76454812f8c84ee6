//! The inference engine and the fused pipeline against a real exported model
//! (`tests/data/tiny-padenet.onnx`: random weights, the real export path and contract,
//! native 128×64; made by `panodepth-train export --config tiny.json --random-init --seed 7
//! --native-width 128 --name padenet-tiny-test --model-version 0.0.0-test`).

use std::path::{Path, PathBuf};

use image::RgbImage;
use panocore::pair::StereoPair;
use panocore::geometry::{Equirect, VerticalRig};
use panocore::synth::{self, Preset};
use panodepth::inference::{Device, Engine, EngineConfig, ExecutionProvider};
use panodepth::pipeline::{Mode, Pipeline, PipelineConfig, Rig};

fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tiny-padenet.onnx")
}

fn engine(sessions: usize) -> Engine {
    Engine::load(&model(), &EngineConfig { device: Device::Auto, sessions, intra_threads: 1 }).expect("tiny model loads")
}

fn noise_image(w: u32, h: u32, seed: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        let v = (x.wrapping_mul(73856093) ^ y.wrapping_mul(19349663) ^ seed.wrapping_mul(83492791)) % 251;
        image::Rgb([v as u8, (v * 3 % 251) as u8, (v * 7 % 251) as u8])
    })
}

#[test]
fn loads_the_contract_and_falls_back_to_cpu_without_a_gpu() {
    let e = engine(1);
    let c = e.contract();
    assert_eq!((c.native_width, c.native_height), (128, 64));
    assert_eq!(c.model_name, "padenet-tiny-test");
    assert_eq!(c.model_version, "0.0.0-test");
    assert_eq!(c.output_name, "inverse_depth");
    // These machines have no GPU: auto must end on CPU, and say so.
    assert_eq!(e.provider(), ExecutionProvider::Cpu);
    e.warm_up().unwrap();
}

#[test]
fn a_batch_equals_its_frames_run_alone() {
    let e = engine(2);
    let (a, b) = (noise_image(128, 64, 1), noise_image(256, 128, 2));
    let batch = e.infer(&[&a, &b]).unwrap();
    let alone_a = e.infer(&[&a]).unwrap().remove(0);
    let alone_b = e.infer(&[&b]).unwrap().remove(0);
    assert_eq!(batch.len(), 2);
    for (x, y) in [(&batch[0], &alone_a), (&batch[1], &alone_b)] {
        assert_eq!((x.width(), x.height()), (128, 64), "output at native size");
        let worst = x.data().iter().zip(y.data()).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "batched vs alone differ by {worst}");
        let max_inv = e.contract().max_inverse_depth_per_m;
        assert!(x.data().iter().all(|q| *q > 0.0 && *q < max_inv), "inverse depth out of (0, max)");
    }
    // Different inputs give different outputs (the network is really run).
    assert!(batch[0].data() != batch[1].data());
}

#[test]
fn bad_models_are_refused_with_a_reason() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = EngineConfig::default();
    let missing = dir.path().join("nope.onnx");
    let err = format!("{:#}", anyhow::Error::from(Engine::load(&missing, &cfg).err().unwrap()));
    assert!(err.contains("nope.onnx"), "{err}");

    let corrupt = dir.path().join("corrupt.onnx");
    std::fs::write(&corrupt, b"this is not a protobuf model at all").unwrap();
    let err = format!("{:#}", anyhow::Error::from(Engine::load(&corrupt, &cfg).err().unwrap()));
    assert!(err.contains("corrupt.onnx"), "{err}");

    // Same graph, contract key renamed (same length, so the protobuf stays valid).
    let mut bytes = std::fs::read(model()).unwrap();
    let key = b"panodepth.contract_version";
    let at = bytes.windows(key.len()).position(|w| w == key).expect("contract key present");
    bytes[at + key.len() - 1] = b'X';
    let renamed = dir.path().join("no-contract.onnx");
    std::fs::write(&renamed, &bytes).unwrap();
    let err = format!("{:#}", anyhow::Error::from(Engine::load(&renamed, &cfg).err().unwrap()));
    assert!(err.contains("panodepth.contract_version") && err.contains("not a panodepth model"), "{err}");
}

/// A synthetic room: top and bottom colour and the exact bottom depth.
fn room(height: usize, seed: u64) -> (RgbImage, RgbImage, Vec<f32>) {
    let size = Equirect::with_height(height);
    let scene = synth::Scene::generate(Preset::Standard, seed, 0);
    let b = Preset::Standard.default_baseline_m();
    let bottom = synth::render_view(&scene, size, [0.0, 0.0, 0.0]);
    let top = synth::render_view(&scene, size, VerticalRig::new(b).top_centre());
    (top.color, bottom.color, bottom.depth.into_vec())
}

#[test]
fn median_mode_takes_sgm_scale_and_the_network_shape() {
    let pipeline = Pipeline::new(engine(1), PipelineConfig { sgm_threads: 2, ..PipelineConfig::default() }).unwrap();
    let (top, bottom, truth) = room(256, 11);
    let rig = Rig::new(Preset::Standard.default_baseline_m(), Rig::DEFAULT_MIN_DEPTH_M).unwrap();
    let fused = pipeline.estimate(StereoPair::new(&top, &bottom).unwrap(), &rig, Mode::Median).unwrap();
    let net = fused.network_depth_m.as_ref().unwrap();
    let sgm = fused.sgm_depth_m.as_ref().unwrap();
    let s = fused.scale.unwrap();
    assert_eq!((fused.depth_m.width(), fused.depth_m.height()), (512, 256));
    assert!(fused.sgm_valid_fraction > 0.3, "SGM valid on {}", fused.sgm_valid_fraction);
    // Fused = network / scale, pixel by pixel.
    for (f, n) in fused.depth_m.data().iter().zip(net.data()) {
        assert!((f * s.scale - n).abs() <= 1e-4 * n.abs().max(1.0), "{f} * {} != {n}", s.scale);
    }
    // After fusion the median inverse depth over SGM's voting pixels equals SGM's (the rule),
    // and SGM itself is metric: its median inverse depth is close to the truth's.
    let mut sgm_inv: Vec<f32> = sgm.data().iter().zip(&truth).filter(|(d, _)| d.is_finite()).map(|(d, _)| 1.0 / d).collect();
    let mut true_inv: Vec<f32> = sgm.data().iter().zip(&truth).filter(|(d, _)| d.is_finite()).map(|(_, t)| 1.0 / t).collect();
    let (m_sgm, m_true) = (panocore::stats::median(&mut sgm_inv), panocore::stats::median(&mut true_inv));
    assert!((m_sgm / m_true - 1.0).abs() < 0.05, "SGM median {m_sgm} vs truth {m_true}");
    assert!((s.median_network_inv * s.scale / s.median_sgm_inv - 1.0).abs() < 1e-5);

    let network_only = pipeline.estimate(StereoPair::new(&top, &bottom).unwrap(), &rig, Mode::Network).unwrap();
    assert!(network_only.sgm_depth_m.is_none() && network_only.scale.is_none());
    assert_eq!(network_only.depth_m.data(), net.data());
    let sgm_only = pipeline.estimate(StereoPair::new(&top, &bottom).unwrap(), &rig, Mode::Sgm).unwrap();
    assert!(sgm_only.network_depth_m.is_none());
    let same = sgm_only.depth_m.data().iter().zip(sgm.data()).all(|(a, b)| a == b || (a.is_nan() && b.is_nan()));
    assert!(same, "SGM mode and median mode's SGM differ");
}

/// Mean |pred/truth − 1| over the pixels where `keep` holds and the truth is finite.
fn abs_rel(pred: &[f32], truth: &[f32], keep: impl Fn(usize) -> bool) -> f64 {
    let picked: Vec<f64> = (0..truth.len()).filter(|&i| keep(i) && truth[i].is_finite()).map(|i| f64::from((pred[i] / truth[i] - 1.0).abs())).collect();
    picked.iter().sum::<f64>() / picked.len().max(1) as f64
}

#[test]
fn fused_mode_beats_both_of_its_inputs() {
    let pipeline = Pipeline::new(engine(1), PipelineConfig { sgm_threads: 2, ..PipelineConfig::default() }).unwrap();
    let rig = Rig::new(Preset::Standard.default_baseline_m(), Rig::DEFAULT_MIN_DEPTH_M).unwrap();
    for (height, seed) in [(128, 3), (256, 11), (512, 4)] {
        let (top, bottom, truth) = room(height, seed);
        let fused = pipeline.estimate(StereoPair::new(&top, &bottom).unwrap(), &rig, Mode::Fused).unwrap();
        let median = pipeline.estimate(StereoPair::new(&top, &bottom).unwrap(), &rig, Mode::Median).unwrap();
        let sgm = fused.sgm_depth_m.as_ref().unwrap().data();
        assert!(fused.anchored);
        assert!(fused.depth_m.data().iter().all(|d| d.is_finite() && *d > 0.0), "{height}: fused depth has holes");
        let conf = fused.fused_confidence.as_ref().unwrap().data();
        assert!(conf.iter().all(|c| (0.0..=1.0).contains(c)));
        let on_sgm = |i: usize| sgm[i].is_finite();
        let (f_all, m_all) = (abs_rel(fused.depth_m.data(), &truth, |_| true), abs_rel(median.depth_m.data(), &truth, |_| true));
        let (f_sgm, s_sgm) = (abs_rel(fused.depth_m.data(), &truth, on_sgm), abs_rel(sgm, &truth, on_sgm));
        let (f_holes, m_holes) = (abs_rel(fused.depth_m.data(), &truth, |i| !on_sgm(i)), abs_rel(median.depth_m.data(), &truth, |i| !on_sgm(i)));
        assert!(f_all < 0.6 * m_all, "{height}: fused {f_all:.4}, median rule {m_all:.4}");
        assert!(f_sgm <= 1.05 * s_sgm, "{height}: on SGM's pixels fused {f_sgm:.4}, SGM {s_sgm:.4}");
        assert!(f_holes <= 0.75 * m_holes, "{height}: in the holes fused {f_holes:.4}, median rule {m_holes:.4}");
        // Confidence means something: the confident half of the pixels is the more accurate.
        let mut order: Vec<usize> = (0..truth.len()).filter(|&i| truth[i].is_finite()).collect();
        order.sort_by(|&a, &b| conf[b].total_cmp(&conf[a]));
        let (hi, lo) = order.split_at(order.len() / 2);
        let err = |set: &[usize]| set.iter().map(|&i| f64::from((fused.depth_m.data()[i] / truth[i] - 1.0).abs())).sum::<f64>() / set.len() as f64;
        assert!(err(hi) < err(lo), "{height}: confident half {:.4}, other half {:.4}", err(hi), err(lo));
    }
}

#[test]
fn a_pair_sgm_cannot_anchor_falls_back_to_the_network_in_fused_mode_only() {
    let pipeline = Pipeline::new(engine(1), PipelineConfig::default()).unwrap();
    let rig = Rig::new(0.26, 0.5).unwrap();
    // A blank wall: nothing for SGM to match.
    let blank = RgbImage::from_pixel(256, 128, image::Rgb([90, 90, 90]));
    let fused = pipeline.estimate(StereoPair::new(&blank, &blank).unwrap(), &rig, Mode::Fused).unwrap();
    assert!(!fused.anchored && fused.scale.is_none());
    assert_eq!(fused.depth_m.data(), fused.network_depth_m.as_ref().unwrap().data(), "not the network's own depth");
    assert!(fused.depth_m.data().iter().all(|d| d.is_finite() && *d > 0.0));
    assert!(fused.fused_confidence.as_ref().unwrap().data().iter().all(|c| *c == 0.0));
    let err = pipeline.estimate(StereoPair::new(&blank, &blank).unwrap(), &rig, Mode::Median).unwrap_err();
    assert!(format!("{err:#}").contains("confident pixels"), "{err:#}");
}

#[test]
fn bad_pairs_are_errors() {
    // A pair or rig that breaks its rules cannot be built, so it never reaches the pipeline.
    let a = noise_image(128, 64, 1);
    let err = StereoPair::new(&a, &noise_image(256, 128, 1)).unwrap_err().to_string();
    assert!(err.contains("same size"), "{err}");
    let err = StereoPair::new(&noise_image(100, 64, 1), &noise_image(100, 64, 1)).unwrap_err().to_string();
    assert!(err.contains("width = 2 × height"), "{err}");
    assert!(Rig::new(-1.0, 0.5).unwrap_err().to_string().contains("baseline"));
    assert!(Rig::new(0.26, f64::NAN).unwrap_err().to_string().contains("min_depth"));
}
