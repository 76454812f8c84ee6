//! Dynamic batching in the in-process pipeline against the real exported test model
//! (`tests/data/tiny-padenet.onnx`, see `tests/inference_engine.rs`): concurrent callers share
//! network calls, each gets the answer for its own image, and a caller who left takes no seat.
//! Network calls are counted by `panodepth_batch_size`, the histogram the service exports (frames
//! computed as its sum, calls as its count); the tests here read it from one process-wide
//! recorder, one test at a time.

use std::path::Path;
use std::sync::{Mutex, MutexGuard, OnceLock, PoisonError};

use image::RgbImage;
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};
use panodepth::inference::batcher::BATCH_SIZE_METRIC;
use panodepth::inference::{Device, Engine, EngineConfig};
use panodepth::pipeline::{Mode, Pipeline, PipelineConfig, Rig};
use panocore::pair::StereoPair;

#[path = "../crates/panodepth-cli/tests/service_support/scrape.rs"]
mod scrape;

fn engine(sessions: usize) -> Engine {
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tiny-padenet.onnx");
    Engine::load(&model, &EngineConfig { device: Device::Auto, sessions, intra_threads: 1 }).expect("tiny model loads")
}

fn noise_image(w: u32, h: u32, seed: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        let v = (x.wrapping_mul(73856093) ^ y.wrapping_mul(19349663) ^ seed.wrapping_mul(83492791)) % 251;
        image::Rgb([v as u8, (v * 3 % 251) as u8, (v * 7 % 251) as u8])
    })
}

/// The process's metrics recorder, installed by the first caller; held by one test at a time, so
/// that the network calls a test counts are its own.
fn recorder() -> MutexGuard<'static, PrometheusHandle> {
    static RECORDER: OnceLock<Mutex<PrometheusHandle>> = OnceLock::new();
    RECORDER
        .get_or_init(|| {
            let handle = PrometheusBuilder::new()
                .set_buckets_for_metric(Matcher::Full(BATCH_SIZE_METRIC.into()), &[1.0, 2.0, 4.0, 8.0])
                .unwrap()
                .install_recorder()
                .expect("installing the metrics recorder");
            Mutex::new(handle)
        })
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
}

/// `(frames, calls)`: the sum and count of `panodepth_batch_size` so far.
fn batch_totals(metrics: &PrometheusHandle) -> (f64, f64) {
    let scrape = metrics.render();
    let get = |name: &str| scrape::metric(&scrape, name).unwrap_or(0.0);
    (get(&format!("{BATCH_SIZE_METRIC}_sum")), get(&format!("{BATCH_SIZE_METRIC}_count")))
}

/// Frames computed and network calls made since `before`.
fn batch_delta(metrics: &PrometheusHandle, before: (f64, f64)) -> (f64, f64) {
    let now = batch_totals(metrics);
    (now.0 - before.0, now.1 - before.1)
}

/// Runs `pairs` through `pipeline` from one thread each, all released at once.
fn concurrent_estimates(pipeline: &Pipeline, pairs: &[(RgbImage, RgbImage)], rig: &Rig, mode: Mode) -> Vec<panodepth::pipeline::Estimate> {
    let barrier = std::sync::Barrier::new(pairs.len());
    std::thread::scope(|s| {
        let handles: Vec<_> = pairs
            .iter()
            .map(|(top, bottom)| {
                let barrier = &barrier;
                s.spawn(move || {
                    barrier.wait();
                    pipeline.estimate(StereoPair::new(top, bottom).unwrap(), rig, mode).unwrap()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

fn worst_difference(a: &panocore::raster::Plane<f32>, b: &panocore::raster::Plane<f32>) -> f32 {
    assert_eq!((a.width(), a.height()), (b.width(), b.height()));
    a.data().iter().zip(b.data()).map(|(p, q)| if p.is_nan() && q.is_nan() { 0.0 } else { (p - q).abs() }).fold(0.0f32, f32::max)
}

#[test]
fn dynamic_batching_groups_concurrent_requests_and_answers_each_with_its_own_image() {
    // Different images (and two input sizes: everything is resized to the native size first).
    let pairs: Vec<(RgbImage, RgbImage)> = (0..4u32)
        .map(|i| {
            let (w, h) = if i % 2 == 0 { (128, 64) } else { (256, 128) };
            (noise_image(w, h, 10 + i), noise_image(w, h, 20 + i))
        })
        .collect();
    let metrics = recorder();
    let rig = Rig::new(0.26, Rig::DEFAULT_MIN_DEPTH_M).unwrap();
    let alone = Pipeline::new(engine(1), PipelineConfig::default()).unwrap();
    assert_eq!(alone.batch_max(), 1);
    let want: Vec<_> = pairs.iter().map(|(t, b)| alone.estimate(StereoPair::new(t, b).unwrap(), &rig, Mode::Network).unwrap()).collect();
    // batch_max = 1 with concurrent callers answers exactly as before, one network call each:
    // the unbatched pipeline.
    let before = batch_totals(&metrics);
    for (got, want) in concurrent_estimates(&alone, &pairs, &rig, Mode::Network).iter().zip(&want) {
        assert_eq!(got.depth_m.data(), want.depth_m.data());
    }
    assert_eq!(batch_delta(&metrics, before), (4.0, 4.0), "batch_max 1 is the unbatched pipeline");

    // A long wait: a batch closes as soon as it holds 4, so this is not slowed by it.
    let config = PipelineConfig { batch_max: 4, batch_wait: std::time::Duration::from_secs(5), ..PipelineConfig::default() };
    let batched = Pipeline::new(engine(1), config).unwrap();
    assert_eq!(batched.batch_max(), 4);
    let before = batch_totals(&metrics);
    let got = concurrent_estimates(&batched, &pairs, &rig, Mode::Network);
    let (frames, calls) = batch_delta(&metrics, before);
    assert_eq!(frames, 4.0, "{frames} frames in {calls} network calls");
    assert!(calls < 4.0, "concurrent requests were not batched: {frames} frames in {calls} network calls");
    for (i, (got, expected)) in got.iter().zip(&want).enumerate() {
        let worst = worst_difference(&got.depth_m, &expected.depth_m);
        assert!(worst < 1e-4, "request {i}: batched vs alone differ by {worst} m");
        // …and it is not some other request's answer.
        for (j, other) in want.iter().enumerate().filter(|(j, o)| *j != i && o.depth_m.width() == got.depth_m.width()) {
            assert!(worst_difference(&got.depth_m, &other.depth_m) > 1e-3, "request {i} got request {j}'s depth");
        }
    }
    // Fused mode through the batcher: SGM runs per request beside the batched network.
    let fused_alone: Vec<_> = pairs.iter().map(|(t, b)| alone.estimate(StereoPair::new(t, b).unwrap(), &rig, Mode::Fused)).collect();
    let fused = std::thread::scope(|s| {
        let (batched, rig) = (&batched, &rig);
        let hs: Vec<_> = pairs.iter().map(|(t, b)| s.spawn(move || batched.estimate(StereoPair::new(t, b).unwrap(), rig, Mode::Fused))).collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect::<Vec<_>>()
    });
    for (got, want) in fused.iter().zip(&fused_alone) {
        match (got, want) {
            (Ok(g), Ok(w)) => {
                assert!(worst_difference(g.sgm_depth_m.as_ref().unwrap(), w.sgm_depth_m.as_ref().unwrap()) == 0.0);
                assert!(worst_difference(g.network_depth_m.as_ref().unwrap(), w.network_depth_m.as_ref().unwrap()) < 1e-4);
            }
            (Err(g), Err(w)) => assert_eq!(g.to_string(), w.to_string()),
            (g, w) => panic!("batched {:?} vs alone {:?}", g.as_ref().err(), w.as_ref().err()),
        }
    }
}

#[test]
fn a_cancelled_caller_is_not_computed() {
    let config = PipelineConfig { batch_max: 2, batch_wait: std::time::Duration::from_millis(1), ..PipelineConfig::default() };
    let metrics = recorder();
    let pipeline = Pipeline::new(engine(1), config).unwrap();
    let img = noise_image(128, 64, 3);
    let rig = Rig::new(0.26, Rig::DEFAULT_MIN_DEPTH_M).unwrap();
    let cancel = panodepth::cancel::Cancel::at(std::time::Instant::now());
    let before = batch_totals(&metrics);
    let err = pipeline.estimate_cancellable(StereoPair::new(&img, &img).unwrap(), &rig, Mode::Network, &cancel).unwrap_err();
    assert!(matches!(err, panodepth::pipeline::Error::Cancelled), "{err:#}");
    assert_eq!(batch_delta(&metrics, before).0, 0.0);
    // The pipeline still serves.
    pipeline.estimate(StereoPair::new(&img, &img).unwrap(), &rig, Mode::Network).unwrap();
    assert_eq!(batch_delta(&metrics, before).0, 1.0);
}
