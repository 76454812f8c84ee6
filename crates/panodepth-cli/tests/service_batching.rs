//! Dynamic batching against the real binary (`--batch-max 4`): concurrent requests share network
//! calls (seen in `panodepth_batch_size`), each caller gets the answer for its own images (equal to
//! the unbatched in-process pipeline's), and a caller whose deadline passed takes no seat.

mod service_support;

use std::time::Duration;

use panocore::pair::StereoPair;
use panocore::raster::Plane;
use panodepth::inference::{Device, Engine, EngineConfig};
use panodepth::pipeline::{Mode, Pipeline, PipelineConfig, Rig};
use panodepth::server::convert::plane_from_tensor;
use panodepth::server::{client, proto};
use service_support::scrape::metric;
use service_support::{Server, pair, request};
use tonic::Code;

type Room = (image::RgbImage, image::RgbImage, f64);

fn worst_difference(a: &Plane<f32>, b: &Plane<f32>) -> f32 {
    assert_eq!((a.width(), a.height()), (b.width(), b.height()));
    a.data().iter().zip(b.data()).map(|(p, q)| if p.is_nan() && q.is_nan() { 0.0 } else { (p - q).abs() }).fold(0.0f32, f32::max)
}

/// `(sum, count)` of `panodepth_batch_size`: inputs computed and network calls made (0 before
/// the first network call).
fn batch_totals(server: &Server) -> (f64, f64) {
    let scrape = server.scrape();
    let get = |name| metric(&scrape, name).unwrap_or(0.0);
    (get("panodepth_batch_size_sum"), get("panodepth_batch_size_count"))
}

/// Sends one request per room at once and returns the responses in room order.
async fn concurrent(c: &client::DepthClient, rooms: &[Room], mode: Mode, tag: &str) -> Vec<proto::EstimateResponse> {
    let calls: Vec<_> = rooms
        .iter()
        .enumerate()
        .map(|(i, room)| {
            let (mut c, req) = (c.clone(), request(&format!("{tag}-{i}"), room, mode));
            tokio::spawn(async move { c.estimate(req).await })
        })
        .collect();
    let mut out = Vec::new();
    for (i, call) in calls.into_iter().enumerate() {
        let r = call.await.unwrap().unwrap_or_else(|s| panic!("{tag}-{i}: {s:?}")).into_inner();
        assert_eq!(r.request_id, format!("{tag}-{i}"));
        out.push(r);
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_requests_share_network_batches_and_each_gets_its_own_answer() {
    // A long batch wait: batches close when they hold 4, so the test is not slowed by it, and a
    // batch holding only a caller who left would wait the whole second.
    let server = Server::start_serving(&["--batch-max", "4", "--batch-wait-ms", "1000", "--max-in-flight", "32"]).await;
    let c = client::connect(&server.url).await.unwrap();
    let info = c.clone().get_model_info(proto::GetModelInfoRequest {}).await.unwrap().into_inner();
    assert_eq!(info.limits.unwrap().batch_max, 4);

    let engine = Engine::load(&service_support::model_path(), &EngineConfig { device: Device::Cpu, sessions: 1, intra_threads: 1 }).unwrap();
    let alone = Pipeline::new(engine, PipelineConfig::default()).unwrap();
    let rig = |p: &Room| Rig::new(p.2, Rig::DEFAULT_MIN_DEPTH_M).unwrap();
    let rooms: Vec<Room> = (0..8).map(|i| pair(20 + i)).collect();
    let want: Vec<_> = rooms.iter().map(|r| alone.estimate(StereoPair::new(&r.0, &r.1).unwrap(), &rig(r), Mode::Network).unwrap().depth_m).collect();

    // --- eight different rooms at once: batched, and each answer is its own room's.
    let (sum0, count0) = batch_totals(&server);
    let got = concurrent(&c, &rooms, Mode::Network, "net").await;
    for (i, r) in got.iter().enumerate() {
        let depth = plane_from_tensor(r.depth.as_ref().unwrap()).unwrap();
        let worst = worst_difference(&depth, &want[i]);
        assert!(worst < 1e-3, "room {i}: batched service vs unbatched in-process differ by {worst} m");
        // …and not another room's (the rooms' answers differ by far more than batching changes).
        for (j, other) in want.iter().enumerate().filter(|(j, _)| *j != i) {
            let apart = worst_difference(&depth, other);
            assert!(apart > 10.0 * worst.max(1e-6), "room {i} was answered with room {j}'s depth ({apart} vs own {worst})");
        }
    }
    let (sum1, count1) = batch_totals(&server);
    assert_eq!(sum1 - sum0, 8.0, "every request's frame is computed once");
    assert!(count1 - count0 < 8.0, "8 concurrent requests made {} network calls: not batched", count1 - count0);

    // --- fused: SGM per request beside the batched network; same answers as in-process.
    let fused = concurrent(&c, &rooms[..4], Mode::Fused, "fused").await;
    for (i, r) in fused.iter().enumerate() {
        let room = &rooms[i];
        let w = alone.estimate(StereoPair::new(&room.0, &room.1).unwrap(), &rig(room), Mode::Fused).unwrap();
        let sgm = plane_from_tensor(r.sgm_depth.as_ref().unwrap()).unwrap();
        assert!(worst_difference(&sgm, w.sgm_depth_m.as_ref().unwrap()) < 1e-4, "fused room {i}: SGM differs");
        let net = plane_from_tensor(r.network_depth.as_ref().unwrap()).unwrap();
        assert!(worst_difference(&net, w.network_depth_m.as_ref().unwrap()) < 1e-3, "fused room {i}: network differs");
        assert!((r.scale - w.scale.unwrap().scale).abs() <= 1e-3 * w.scale.unwrap().scale.abs(), "fused room {i}: scale");
    }

    // --- a lone caller whose deadline passes while its batch waits to fill is not computed…
    let (sum2, count2) = batch_totals(&server);
    let mut hurried = tonic::Request::new(request("hurried", &rooms[0], Mode::Network));
    hurried.set_timeout(Duration::from_millis(100));
    let status = c.clone().estimate(hurried).await.unwrap_err();
    assert!(matches!(status.code(), Code::DeadlineExceeded | Code::Cancelled), "{status:?}");
    tokio::time::sleep(Duration::from_millis(200)).await;
    // …and holds no seat: four callers after it fill one batch of four by themselves.
    let again = concurrent(&c, &rooms[4..], Mode::Network, "after").await;
    for (i, r) in again.iter().enumerate() {
        let depth = plane_from_tensor(r.depth.as_ref().unwrap()).unwrap();
        assert!(worst_difference(&depth, &want[4 + i]) < 1e-3);
    }
    let (sum3, count3) = batch_totals(&server);
    assert_eq!(sum3 - sum2, 4.0, "the hurried request was computed");
    assert_eq!(count3 - count2, 1.0, "four callers after the one who left did not share one batch");
    assert!(server.log_text().contains("dynamic batching on"), "{}", server.log_text());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batch_max_one_runs_one_network_call_per_request() {
    let server = Server::start_serving(&["--batch-max", "1", "--sessions", "2"]).await;
    let c = client::connect(&server.url).await.unwrap();
    let rooms: Vec<Room> = (0..4).map(|i| pair(40 + i)).collect();
    let (sum0, count0) = batch_totals(&server);
    let got = concurrent(&c, &rooms, Mode::Network, "one").await;
    assert_eq!(got.len(), 4);
    let (sum1, count1) = batch_totals(&server);
    assert_eq!((sum1 - sum0, count1 - count0), (4.0, 4.0), "batch_max 1 must run every request alone");
    assert!(!server.log_text().contains("dynamic batching on"));
}

#[test]
fn batch_flags_are_checked() {
    for (flags, needle) in [(&["--batch-max", "0"][..], "--batch-max"), (&["--batch-max", "1000"][..], "--batch-max"), (&["--batch-wait-ms", "5000"][..], "--batch-wait-ms")] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_panodepth"))
            .args(["serve", "--listen", "127.0.0.1:0", "--metrics-listen", "127.0.0.1:0", "--model"])
            .arg(service_support::model_path())
            .args(flags)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && stderr.contains(needle), "{flags:?}: {stderr}");
    }
}
