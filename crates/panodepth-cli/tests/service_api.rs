//! The service's API against the real binary on a loopback port: unary results equal the
//! in-process pipeline's, streaming keeps order over 50 frames, every bad input is
//! INVALID_ARGUMENT (and the server keeps serving), model info, reflection, metrics.

mod service_support;

use bytes::Bytes;
use panodepth::inference::{Device, Engine, EngineConfig};
use panodepth::pipeline::{Mode, Pipeline, PipelineConfig, Rig};
use panodepth::server::convert::plane_from_tensor;
use panodepth::server::{client, proto};
use service_support::{Server, pair, png_bytes, png_claiming, request};
use tonic::Code;
use panocore::pair::StereoPair;

/// One server for the whole file (each test would otherwise load the model again).
const FLAGS: &[&str] = &["--max-pixels", "200000", "--max-message-bytes", "1000000", "--stream-window", "3"];

fn in_process() -> Pipeline {
    let engine = Engine::load(&service_support::model_path(), &EngineConfig { device: Device::Cpu, sessions: 1, intra_threads: 1 }).unwrap();
    Pipeline::new(engine, PipelineConfig::default()).unwrap()
}

fn assert_same(a: &panocore::raster::Plane<f32>, b: &panocore::raster::Plane<f32>, what: &str) {
    assert_eq!((a.width(), a.height()), (b.width(), b.height()), "{what}: size");
    for (i, (x, y)) in a.data().iter().zip(b.data()).enumerate() {
        assert!(x.to_bits() == y.to_bits() || (x - y).abs() <= 1e-5 * y.abs().max(1.0), "{what}[{i}]: service {x} vs in-process {y}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_end_to_end() {
    let server = Server::start_serving(FLAGS).await;
    let mut c = client::connect(&server.url).await.unwrap();
    let room1 = pair(1);
    let room2 = pair(2);
    let pipeline = in_process();
    let rig = |p: &(image::RgbImage, image::RgbImage, f64)| Rig::new(p.2, Rig::DEFAULT_MIN_DEPTH_M).unwrap();

    // --- unary, every mode: the service answers exactly what the in-process pipeline computes.
    for mode in [Mode::Fused, Mode::Network, Mode::Sgm] {
        let r = c.estimate(request("u1", &room1, mode)).await.unwrap().into_inner();
        let want = pipeline.estimate(StereoPair::new(&room1.0, &room1.1).unwrap(), &rig(&room1), mode).unwrap();
        assert_eq!(r.request_id, "u1");
        let depth = r.depth.as_ref().unwrap();
        assert_eq!((depth.shape.clone(), depth.unit.as_str()), (vec![64, 128], "m"));
        assert_same(&plane_from_tensor(depth).unwrap(), &want.depth_m, &format!("{mode:?} depth"));
        if mode != Mode::Network {
            assert_same(&plane_from_tensor(r.sgm_depth.as_ref().unwrap()).unwrap(), want.sgm_depth_m.as_ref().unwrap(), "sgm depth");
            assert_eq!(r.confidence.as_ref().unwrap().unit, "1");
            assert!((r.sgm_valid_fraction - want.sgm_valid_fraction).abs() < 1e-6);
            assert!(r.sgm_valid_fraction > 0.0);
        } else {
            assert!(r.sgm_depth.is_none() && r.confidence.is_none());
        }
        if mode == Mode::Fused {
            let s = want.scale.unwrap();
            assert!((r.scale - s.scale).abs() <= 1e-6 * s.scale.abs() && r.scale_support as usize == s.support);
            assert!(r.median_network > 0.0 && r.median_sgm > 0.0);
        }
        let t = r.timings.unwrap();
        assert!(t.total_ms > 0.0 && t.total_ms >= t.decode_ms, "timings {t:?}");
        assert!(!r.model_version.is_empty());
    }

    // --- output size: nearest resampling to 64×32, and an encoded (PNG) request decodes the same.
    let mut req = request("small", &room1, Mode::Sgm);
    req.output_width = 64;
    req.output_height = 32;
    req.top = Some(proto::Image { data: Some(proto::image::Data::Encoded(png_bytes(&room1.0).into())) });
    let r = c.estimate(req).await.unwrap().into_inner();
    assert_eq!(r.depth.as_ref().unwrap().shape, vec![32, 64]);
    let full = plane_from_tensor(c.estimate(request("f", &room1, Mode::Sgm)).await.unwrap().into_inner().depth.as_ref().unwrap()).unwrap();
    let small = plane_from_tensor(r.depth.as_ref().unwrap()).unwrap();
    for (y, x) in [(0usize, 0usize), (10, 20), (31, 63)] {
        let (a, b) = (*small.get(x, y), *full.get(2 * x + 1, 2 * y + 1));
        assert!(a.to_bits() == b.to_bits(), "resampled ({x},{y}) = {a}, source {b}");
    }

    // --- a tilted baseline per request: matched through it as in process, far better than taken
    // as vertical, and against the exact depth about as well as a vertical rig of the same room.
    let size = panocore::geometry::Equirect::new(256, 128).unwrap();
    let scene = panocore::synth::Scene::generate(panocore::synth::Preset::Standard, 33, 0);
    let tilted_rig = Rig::new(0.26, Rig::DEFAULT_MIN_DEPTH_M).unwrap().with_baseline_direction([0.07, -0.05, 1.0]).unwrap();
    let bottom = panocore::synth::render_view(&scene, size, [0.0; 3]);
    let top = panocore::synth::render_view(&scene, size, tilted_rig.top_centre()).color;
    let tilted = c.estimate(client::request("tilted", &top, &bottom.color, &tilted_rig, Mode::Sgm)).await.unwrap().into_inner();
    let as_vertical = c.estimate(client::request("vertical", &top, &bottom.color, &tilted_rig.aligned(), Mode::Sgm)).await.unwrap().into_inner();
    assert!(tilted.sgm_valid_fraction > 1.3 * as_vertical.sgm_valid_fraction, "tilted {} vs as vertical {}", tilted.sgm_valid_fraction, as_vertical.sgm_valid_fraction);
    let sgm_depth = plane_from_tensor(tilted.sgm_depth.as_ref().unwrap()).unwrap();
    let want = pipeline.estimate(StereoPair::new(&top, &bottom.color).unwrap(), &tilted_rig, Mode::Sgm).unwrap();
    assert_same(&sgm_depth, want.sgm_depth_m.as_ref().unwrap(), "tilted sgm depth");
    let abs_rel = |depth: &panocore::raster::Plane<f32>| {
        let (err, n) = depth.data().iter().zip(bottom.depth.data()).filter(|(d, g)| d.is_finite() && g.is_finite() && **g > 0.0).fold((0.0, 0), |(e, n), (d, g)| (e + f64::from((d - g).abs() / g), n + 1));
        assert!(n > 1000, "{n} px");
        err / f64::from(n)
    };
    let vertical_top = panocore::synth::render_view(&scene, size, [0.0, 0.0, 0.26]).color;
    let vertical = c.estimate(client::request("vertical rig", &vertical_top, &bottom.color, &tilted_rig.aligned(), Mode::Sgm)).await.unwrap().into_inner();
    let (tilted_error, vertical_error) = (abs_rel(&sgm_depth), abs_rel(&plane_from_tensor(vertical.sgm_depth.as_ref().unwrap()).unwrap()));
    assert!(tilted_error < 1.6 * vertical_error, "tilted Abs Rel {tilted_error} against a vertical rig's {vertical_error}");

    // --- streaming: 50 frames, two rooms interleaved, answered in order with the right depth.
    let want1 = plane_from_tensor(c.estimate(request("w1", &room1, Mode::Sgm)).await.unwrap().into_inner().depth.as_ref().unwrap()).unwrap();
    let want2 = plane_from_tensor(c.estimate(request("w2", &room2, Mode::Sgm)).await.unwrap().into_inner().depth.as_ref().unwrap()).unwrap();
    let frames: Vec<_> =
        (0..50).map(|i| request(&format!("frame-{i}"), if i % 2 == 0 { &room1 } else { &room2 }, Mode::Sgm)).collect();
    let mut answers = c.estimate_stream(futures::stream::iter(frames)).await.unwrap().into_inner();
    let mut n = 0;
    while let Some(r) = answers.message().await.unwrap() {
        assert_eq!(r.request_id, format!("frame-{n}"), "out of order");
        assert!(r.error.is_none(), "frame {n}: {:?}", r.error);
        assert_same(&plane_from_tensor(r.depth.as_ref().unwrap()).unwrap(), if n % 2 == 0 { &want1 } else { &want2 }, "stream frame");
        n += 1;
    }
    assert_eq!(n, 50);

    // --- a bad frame in a stream is answered in place; the stream goes on.
    let mut bad = request("bad", &room1, Mode::Sgm);
    bad.rig = Some(proto::Rig { baseline_m: -1.0, min_depth_m: 0.0, top_rotation: None, baseline_direction: None });
    let frames = vec![request("a", &room1, Mode::Sgm), bad, request("c", &room2, Mode::Sgm)];
    let mut answers = c.estimate_stream(futures::stream::iter(frames)).await.unwrap().into_inner();
    let mut got = Vec::new();
    while let Some(r) = answers.message().await.unwrap() {
        got.push((r.request_id.clone(), r.error.as_ref().map(|e| e.code), r.depth.is_some()));
    }
    assert_eq!(got, vec![("a".into(), None, true), ("bad".into(), Some(Code::InvalidArgument as i32), false), ("c".into(), None, true)]);

    // --- every bad input: INVALID_ARGUMENT naming what to fix.
    let raw = |w: u32, h: u32, len: usize| proto::Image {
        data: Some(proto::image::Data::Raw(proto::RawImage { width: w, height: h, rgb8: Bytes::from(vec![0u8; len]) })),
    };
    let cases: Vec<(&str, Box<dyn Fn(&mut proto::EstimateRequest)>, &str)> = vec![
        ("bomb", Box::new(|r| r.bottom = Some(proto::Image { data: Some(proto::image::Data::Encoded(png_claiming(100_000, 50_000).into())) })), "100000×50000"),
        ("sizes differ", Box::new(move |r| r.top = Some(raw(64, 32, 64 * 32 * 3))), "same size"),
        ("not 2:1", Box::new(move |r| { r.top = Some(raw(90, 60, 90 * 60 * 3)); r.bottom = Some(raw(90, 60, 90 * 60 * 3)); }), "twice as wide"),
        ("raw length", Box::new(move |r| r.top = Some(raw(128, 64, 100))), "width·height·3"),
        ("baseline nan", Box::new(|r| r.rig = Some(proto::Rig { baseline_m: f32::NAN, min_depth_m: 0.0, top_rotation: None, baseline_direction: None })), "baseline_m"),
        ("baseline zero", Box::new(|r| r.rig = Some(proto::Rig { baseline_m: 0.0, min_depth_m: 0.0, top_rotation: None, baseline_direction: None })), "baseline_m"),
        ("no rig", Box::new(|r| r.rig = None), "rig"),
        ("rotation out of range", Box::new(|r| {
            let rot = proto::Rotation { yaw_deg: 0.0, pitch_deg: 95.0, roll_deg: 0.0 };
            r.rig.as_mut().unwrap().top_rotation = Some(rot);
        }), "rig.top_rotation"),
        ("rotation nan", Box::new(|r| {
            let rot = proto::Rotation { yaw_deg: f64::NAN, pitch_deg: 0.0, roll_deg: 0.0 };
            r.rig.as_mut().unwrap().top_rotation = Some(rot);
        }), "yaw_deg"),
        ("baseline direction", Box::new(|r| {
            r.rig.as_mut().unwrap().baseline_direction = Some(proto::Direction { x: 1.0, y: 0.0, z: 1.0 });
        }), "rig.baseline_direction"),
        ("no top", Box::new(|r| r.top = None), "top image is missing"),
        ("garbage", Box::new(|r| r.top = Some(proto::Image { data: Some(proto::image::Data::Encoded(Bytes::from_static(b"not an image"))) })), "PNG or JPEG"),
        ("truncated png", Box::new(move |r| {
            let mut png = png_bytes(&pair(3).0);
            png.truncate(png.len() / 2);
            r.top = Some(proto::Image { data: Some(proto::image::Data::Encoded(png.into())) });
        }), "top"),
        ("mode", Box::new(|r| r.mode = 42), "mode"),
        ("half output size", Box::new(|r| r.output_width = 64), "both or neither"),
        ("output too big", Box::new(|r| { r.output_width = 100_000; r.output_height = 50_000; }), "output size"),
        ("too many pixels", Box::new(move |r| { r.top = Some(raw(700, 350, 700 * 350 * 3)); }), "limit"),
    ];
    for (name, mutate, needle) in &cases {
        let mut req = request(name, &room1, Mode::Fused);
        mutate(&mut req);
        let status = c.estimate(req).await.expect_err(name);
        assert_eq!(status.code(), Code::InvalidArgument, "{name}: {status:?}");
        assert!(status.message().contains(needle), "{name}: message `{}` lacks `{needle}`", status.message());
    }
    // A message over --max-message-bytes is refused before it is buffered.
    let mut huge = request("huge", &room1, Mode::Sgm);
    huge.top = Some(raw(1024, 512, 1024 * 512 * 3));
    let status = c.estimate(huge).await.expect_err("oversized message");
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(status.message().contains("--max-message-bytes"), "{}", status.message());
    // …and the server keeps serving.
    c.estimate(request("after", &room1, Mode::Sgm)).await.expect("a good request after the bad ones");

    // --- model info.
    let info = c.get_model_info(proto::GetModelInfoRequest {}).await.unwrap().into_inner();
    let contract = pipeline.engine().contract();
    assert_eq!((info.model_name.as_str(), info.native_width, info.native_height), (contract.model_name.as_str(), contract.native_width as u32, contract.native_height as u32));
    assert_eq!(info.execution_provider, "cpu");
    assert_eq!(info.limits.unwrap().max_pixels, 200_000);

    // --- reflection lists the service (what grpcurl uses without the .proto).
    use tonic_reflection::pb::v1::{ServerReflectionRequest, server_reflection_client::ServerReflectionClient, server_reflection_request::MessageRequest, server_reflection_response::MessageResponse};
    let mut reflection = ServerReflectionClient::new(client::channel(&server.url).await.unwrap());
    let ask = ServerReflectionRequest { host: String::new(), message_request: Some(MessageRequest::ListServices(String::new())) };
    let mut replies = reflection.server_reflection_info(futures::stream::iter([ask])).await.unwrap().into_inner();
    let Some(MessageResponse::ListServicesResponse(list)) = replies.message().await.unwrap().unwrap().message_response else { panic!("no service list") };
    let names: Vec<_> = list.service.iter().map(|s| s.name.as_str()).collect();
    assert!(names.contains(&"panodepth.v1.DepthEstimation") && names.contains(&"grpc.health.v1.Health"), "{names:?}");

    // --- metrics after the calls above.
    let metrics = server.scrape();
    for series in [
        "panodepth_requests_total{method=\"Estimate\",code=\"OK\"}",
        "panodepth_requests_total{method=\"Estimate\",code=\"INVALID_ARGUMENT\"}",
        "panodepth_requests_total{method=\"EstimateStream\",code=\"OK\"}",
        "panodepth_stream_frames_total{code=\"OK\"} 52",
        "panodepth_stream_frames_total{code=\"INVALID_ARGUMENT\"} 1",
        "panodepth_stage_duration_seconds_bucket{stage=\"network\"",
        "panodepth_stage_duration_seconds_bucket{stage=\"sgm\"",
        "panodepth_stage_duration_seconds_bucket{stage=\"decode\"",
        "panodepth_stage_duration_seconds_bucket{stage=\"fusion\"",
        "panodepth_stage_duration_seconds_bucket{stage=\"total\"",
        "panodepth_queue_wait_seconds_count",
        "panodepth_batch_size_bucket",
        "panodepth_sgm_valid_fraction_bucket",
        "panodepth_requests_in_flight 0",
        "panodepth_execution_provider_info{provider=\"cpu\"} 1",
        "panodepth_model_info{",
    ] {
        assert!(metrics.contains(series), "metrics lack `{series}`:\n{metrics}");
    }
}
