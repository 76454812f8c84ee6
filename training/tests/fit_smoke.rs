//! Training end to end on tiny synthetic rooms (CI's smoke training): every regimen takes real
//! steps and lowers its loss; an interrupted run resumes where it stopped, matching an
//! uninterrupted one; and a network trained for a few steps, exported to ONNX and run in ONNX
//! Runtime, is *more* accurate after SGM fusion than alone on rooms rendered at another scale.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use burn::config::Config;
use burn::tensor::Device;
use ort::session::Session;
use ort::value::TensorRef;
use prost::Message;

use panocore::dataset::Dataset;
use panocore::geometry::Equirect;
use panocore::metrics::{self, MetricOptions};
use panocore::raster::Plane;
use panocore::sgm::{self, Sgm, SgmParams};
use panocore::synth::{Preset, SynthOptions, write_dataset};
use panodepth_train::export::{self, ExportOptions};
use panodepth_train::fit::{self, AugmentConfig, Backend, FitConfig, Regimen, steady::SteadyRule};
use panodepth_train::model::PadeNetConfig;

const WIDTH: usize = 128;

/// Renders `count` rooms once per (preset, seed) into a shared temp folder.
fn rooms(name: &str, preset: Preset, seed: u64, count: usize) -> PathBuf {
    static ROOT: OnceLock<tempfile::TempDir> = OnceLock::new();
    // The tests run in parallel and share the sets: one writes a set while the others wait, or
    // one would read rooms another is still writing.
    static WRITING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let dir = ROOT.get_or_init(|| tempfile::tempdir().unwrap()).path().join(name);
    let _writing = WRITING.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if !dir.join("split.txt").exists() {
        let opts = SynthOptions::new(&dir, count, seed, WIDTH, None, preset).unwrap();
        write_dataset(&opts, |_| ()).unwrap();
    }
    dir
}

fn tiny() -> PadeNetConfig {
    PadeNetConfig::new([4, 8, 8, 16, 16], [1, 1, 1, 1, 1], 8, 8, 8, 16, [16, 8, 8, 8])
}

fn config(data: &Path, regimen: Regimen, epochs: usize, batches: usize) -> FitConfig {
    FitConfig {
        data: data.to_owned(),
        val: None,
        val_fraction: 0.2,
        regimen,
        epochs,
        batch_size: 2,
        learning_rate: 1e-3,
        width: WIDTH,
        seed: 5,
        max_batches_per_epoch: Some(batches),
        max_val_samples: Some(2),
        checkpoint_every: 3,
        steady: SteadyRule { window: 2, tolerance: 0.05, max_fraction: 0.5 },
        augment: AugmentConfig { roll: true, flip: true, jitter: 0.1 },
        model: tiny(),
        backend: Backend::Flex,
        init_weights: None,
    }
}

fn step_losses(run: &Path) -> Vec<(String, f64)> {
    std::fs::read_to_string(run.join("steps.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[2].to_string(), f[3].parse().unwrap())
        })
        .collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn every_regimen_trains_and_the_fused_one_switches() {
    let data = rooms("train", Preset::Standard, 1, 10);
    for regimen in [Regimen::Supervised, Regimen::Unsupervised, Regimen::Fused] {
        let run = tempfile::tempdir().unwrap();
        // Without augmentation every epoch sees the same 8 images, so the epoch means of the
        // loss compare like with like.
        let cfg = FitConfig { augment: AugmentConfig { roll: false, flip: false, jitter: 0.0 }, ..config(&data, regimen, 3, 4) };
        let summary = fit::fit(&cfg, run.path(), false).unwrap();
        assert_eq!(summary.steps, 12, "{regimen:?}");
        let losses = step_losses(run.path());
        assert_eq!(losses.len(), 12);
        let phases: Vec<&str> = losses.iter().map(|(p, _)| p.as_str()).collect();
        match regimen {
            Regimen::Supervised => assert!(phases.iter().all(|p| *p == "supervised")),
            Regimen::Unsupervised => assert!(phases.iter().all(|p| *p == "unsupervised")),
            Regimen::Fused => {
                let switch = summary.switched_at_step.expect("fused must switch");
                assert!(switch <= 6, "switch at {switch} (cap is half of 12)");
                assert_eq!(phases[0], "unsupervised");
                assert_eq!(phases[11], "supervised");
            }
        }
        if regimen != Regimen::Fused {
            let v: Vec<f64> = losses.iter().map(|(_, l)| *l).collect();
            assert!(mean(&v[8..]) < mean(&v[..4]), "{regimen:?} loss did not fall: {v:?}");
        }
        assert!(summary.best_weights.is_file());
        let epochs = std::fs::read_to_string(run.path().join("epochs.csv")).unwrap();
        assert_eq!(epochs.lines().count(), 4, "header + 3 epochs:\n{epochs}");
    }
}

#[test]
fn an_interrupted_run_resumes_to_the_same_result() {
    let data = rooms("train", Preset::Standard, 1, 10);
    let cfg = config(&data, Regimen::Supervised, 2, 4);
    let whole = tempfile::tempdir().unwrap();
    let full = fit::fit(&cfg, whole.path(), false).unwrap();

    // Killed after step 4; the last checkpoint is from step 3 (checkpoint_every = 3), so the
    // resumed run must drop step 4 from the log and redo it.
    let broken = tempfile::tempdir().unwrap();
    fit::fit_until(&cfg, broken.path(), 4).unwrap();
    assert_eq!(step_losses(broken.path()).len(), 4);
    let resumed = fit::fit(&cfg, broken.path(), false).unwrap();
    assert_eq!(resumed.steps, full.steps);
    let (a, b) = (step_losses(whole.path()), step_losses(broken.path()));
    assert_eq!(a.len(), b.len(), "the resumed log has each step once");
    for (i, ((_, x), (_, y))) in a.iter().zip(&b).enumerate() {
        assert!((x - y).abs() <= 1e-4 * x.abs().max(1e-3), "step {}: {x} vs {y}", i + 1);
    }
    let (ma, mb) = (full.best.unwrap().1, resumed.best.unwrap().1);
    assert!((ma.raw.abs_rel - mb.raw.abs_rel).abs() < 1e-4, "{ma:?} vs {mb:?}");

    // A finished one-epoch run extended to two epochs continues exactly as the two-epoch run.
    let extended = tempfile::tempdir().unwrap();
    fit::fit(&FitConfig { epochs: 1, ..cfg.clone() }, extended.path(), false).unwrap();
    assert_eq!(step_losses(extended.path()).len(), 4);
    fit::fit(&cfg, extended.path(), false).unwrap();
    let c = step_losses(extended.path());
    assert_eq!(a.len(), c.len());
    for (i, ((_, x), (_, y))) in a.iter().zip(&c).enumerate() {
        assert!((x - y).abs() <= 1e-4 * x.abs().max(1e-3), "extended, step {}: {x} vs {y}", i + 1);
    }

    // A different configuration in the same folder is refused, not silently mixed.
    let mut other = cfg.clone();
    other.learning_rate = 5e-4;
    let err = fit::fit(&other, broken.path(), false).unwrap_err().to_string();
    assert!(err.contains("different configuration"), "{err}");
}

/// ONNX Runtime allows one environment per process.
fn environment() -> &'static ort::environment::Environment {
    static ENV: OnceLock<ort::environment::Environment> = OnceLock::new();
    ENV.get_or_init(|| ort::init().build().expect("ONNX Runtime (run scripts/fetch-onnxruntime.sh)"))
}

fn abs_rel(pred: &[f32], gt: &Plane<f32>, valid: &Plane<bool>) -> f64 {
    let pred = Plane::from_vec(gt.width(), gt.height(), pred.to_vec());
    metrics::compute(&pred, gt, Some(valid), &MetricOptions::default()).unwrap().abs_rel
}

#[test]
fn fusion_fixes_the_scale_of_a_briefly_trained_network_on_rooms_of_another_scale() {
    let _ = environment();
    let data = rooms("train", Preset::Standard, 1, 10);
    let run = tempfile::tempdir().unwrap();
    let cfg = config(&data, Regimen::Supervised, 2, 4);
    fit::fit(&cfg, run.path(), false).unwrap();

    // Export the best weights and load them into ONNX Runtime, as the service does.
    let device = Device::flex();
    let cfg_model = PadeNetConfig::load(run.path().join("best.bpk.config.json")).unwrap();
    let net = cfg_model.init(&device, 0).unwrap().load_weights(&run.path().join("best.bpk")).unwrap();
    let mut options = ExportOptions::new("smoke");
    options.native_size_hw = [WIDTH / 2, WIDTH];
    let bytes = export::to_onnx(&net, &cfg_model, &options).unwrap().encode_to_vec();
    let mut session = Session::builder(environment()).unwrap().commit_from_memory(&bytes).unwrap();

    // Unseen rooms (another seed), scaled by k. Scaling a scene and its rig by k leaves every
    // image unchanged and multiplies every depth by k, so the scaled rooms are the rendered rooms
    // with depth × k, seen by a rig of baseline × k: exact ground truth, and images from which a
    // monocular network cannot tell the scale (the point of the paper's fusion). One smaller and
    // one larger scale, so a fusion that rescales the wrong way fails one of them.
    let test = Dataset::open_dir(&rooms("test", Preset::Standard, 9, 3)).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    for k in [0.4f32, 6.0] {
        let baseline_m = test.baseline_m() * f64::from(k);
        let (mut net_err, mut fused_err) = (0.0, 0.0);
        for i in 0..test.len() {
            let s = test.load(i).unwrap();
            let size = Equirect::new(s.depth_m.width(), s.depth_m.height()).unwrap();
            let (w, h) = (size.width(), size.height());
            let gt = Plane::from_vec(w, h, s.depth_m.data().iter().map(|d| d * k).collect());
            let mut input = vec![0f32; 3 * w * h];
            for (j, p) in s.bottom.pixels().enumerate() {
                for c in 0..3 {
                    input[c * w * h + j] = f32::from(p.0[c]) / 255.0;
                }
            }
            let outputs =
                session.run(ort::inputs![TensorRef::from_array_view(([1usize, 3, h, w], &input[..])).unwrap()]).unwrap();
            let (_, inv) = outputs[0].try_extract_tensor::<f32>().unwrap();
            let inv = inv.to_vec();

            let mut params = SgmParams::default();
            params.num_disparities = SgmParams::disparities_for_min_depth(size, baseline_m, 0.3 * f64::from(k));
            let out = Sgm::new(params).compute(&pool, panocore::pair::StereoPair::new(&sgm::luma(&s.top), &sgm::luma(&s.bottom)).unwrap(), &panocore::rig::Rig::new(baseline_m, panocore::rig::Rig::DEFAULT_MIN_DEPTH_M).unwrap()).unwrap();
            let scale =
                panocore::fusion::median_scale(&inv, out.depth_m.data(), out.confidence.data(), &Default::default()).unwrap();
            net_err += abs_rel(&panocore::fusion::fused_depth(&inv, 1.0), &gt, &s.valid);
            fused_err += abs_rel(&panocore::fusion::fused_depth(&inv, scale.scale), &gt, &s.valid);
        }
        let n = test.len() as f64;
        let (net_err, fused_err) = (net_err / n, fused_err / n);
        eprintln!("abs_rel on rooms scaled ×{k}: network alone {net_err:.3}, fused with SGM {fused_err:.3}");
        // A briefly trained network is nearly a constant map, so even the right scale leaves a
        // large error; what fusion must do is find that scale from the stereo pair alone.
        assert!(fused_err < 0.8 * net_err, "×{k}: fusion must help clearly: network {net_err:.3}, fused {fused_err:.3}");
    }
}
