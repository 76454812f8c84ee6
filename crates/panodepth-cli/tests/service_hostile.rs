//! A hostile client's corpus against the real binary on loopback: lying and truncated JPEGs,
//! forged and oversized request ids, malformed protobuf bodies, expired deadlines, rigs whose
//! disparity search does not fit, requests over the memory bound, idle and half-open sockets,
//! connections left idle after their calls, descriptor exhaustion, a health watch held open across SIGTERM, reflection v1alpha, bearer
//! tokens. Each is answered with the right code and a message naming what to change, counted
//! under that code, and the server keeps serving. Resource checks use generous bounds: they catch
//! leaks and spins, not speed.

mod service_support;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use bytes::{Buf, BufMut, Bytes};
use image::RgbImage;
use panodepth::pipeline::Mode;
use panodepth::server::{client, proto};
use prost::Message;
use service_support::scrape::metric;
use service_support::{Server, pair, request};
use tonic::Code;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};

const FLAGS: &[&str] = &["--max-pixels", "200000", "--max-message-bytes", "1000000"];

fn jpeg(image: &RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    image.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Jpeg).unwrap();
    out
}

fn encoded(bytes: Vec<u8>) -> Option<proto::Image> {
    Some(proto::Image { data: Some(proto::image::Data::Encoded(bytes.into())) })
}

/// The count of `panodepth_requests_total{method,code}` in a scrape (0 when absent).
fn calls(scrape: &str, method: &str, code: &str) -> f64 {
    let series = format!("panodepth_requests_total{{method=\"{method}\",code=\"{code}\"}} ");
    scrape.lines().find_map(|l| l.strip_prefix(&series)?.trim().parse().ok()).unwrap_or(0.0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lying_and_truncated_jpegs_are_invalid_argument() {
    let server = Server::start_serving(FLAGS).await;
    let mut c = client::connect(&server.url).await.unwrap();
    let room = pair(1);
    let good = jpeg(&room.1);
    // Cut anywhere, from 10 % to the last byte: refused before decoding.
    for percent in [10.0, 50.0, 90.0, 99.0, 99.9] {
        let cut = ((good.len() as f64 * percent / 100.0) as usize).min(good.len() - 1);
        let mut req = request("cut", &room, Mode::Sgm);
        req.bottom = encoded(good[..cut].to_vec());
        let status = c.estimate(req).await.expect_err("a truncated JPEG was answered");
        assert_eq!(status.code(), Code::InvalidArgument, "cut at {percent} %: {status:?}");
        // A cut inside the header tables cannot even be sized; a cut in the scan data is named.
        let m = status.message();
        assert!(m.contains("bottom.encoded") && (m.contains("truncated JPEG") || (percent < 20.0 && m.contains("header"))), "{percent} %: {m}");
    }
    // The same scan under a frame header that claims 4× the size (within --max-pixels).
    let mut lying = good.clone();
    let sof = lying.windows(2).position(|w| w == [0xFF, 0xC0]).expect("a baseline JPEG");
    // SOF0: length (2 bytes), precision (1), then height and width (2 each): 256 and 512.
    lying[sof + 5..sof + 9].copy_from_slice(&[0x01, 0x00, 0x02, 0x00]);
    let mut req = request("lying", &room, Mode::Sgm);
    req.bottom = encoded(lying.clone());
    req.top = encoded(lying);
    let status = c.estimate(req).await.expect_err("a JPEG whose header lies about its size was computed");
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(status.message().contains("512×256"), "{}", status.message());
    // A complete JPEG of a large blank image is tiny and valid.
    let blank = jpeg(&RgbImage::new(512, 256));
    assert!(blank.len() < 20_000, "{} bytes", blank.len());
    let mut req = request("blank", &room, Mode::Network);
    req.top = encoded(blank.clone());
    req.bottom = encoded(blank);
    let r = c.estimate(req).await.expect("a small complete JPEG of a blank panorama").into_inner();
    assert_eq!(r.depth.unwrap().shape, vec![256, 512]);
    // And a real complete JPEG pair is served.
    let mut req = request("whole", &room, Mode::Sgm);
    req.top = encoded(jpeg(&room.0));
    req.bottom = encoded(good);
    c.estimate(req).await.expect("a complete JPEG pair");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn request_ids_are_bounded_and_cannot_forge_log_lines() {
    let server = Server::start_serving(FLAGS).await;
    let mut c = client::connect(&server.url).await.unwrap();
    let room = pair(2);
    let forged = "x\n2026-01-01T00:00:00Z ERROR FORGED line\x1b[31m";
    for (id, needle) in [(forged.to_owned(), "printable ASCII"), ("y".repeat(129), "129 bytes"), ("é".into(), "0xc3")] {
        let status = c.estimate(request(&id, &room, Mode::Sgm)).await.expect_err("a bad request_id was accepted");
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(status.message().contains("request_id") && status.message().contains(needle), "{}", status.message());
    }
    // 128 bytes of printable ASCII are fine, and echoed.
    let longest: String = (0..128).map(|i| char::from(b' ' + (i % 95) as u8)).collect();
    let r = c.estimate(request(&longest, &room, Mode::Sgm)).await.expect("128 printable bytes").into_inner();
    assert_eq!(r.request_id, longest);
    // In a stream, the frame is answered in place, without echoing the id.
    let frames = vec![request(forged, &room, Mode::Sgm), request("fine", &room, Mode::Sgm)];
    let mut answers = c.estimate_stream(futures::stream::iter(frames)).await.unwrap().into_inner();
    let first = answers.message().await.unwrap().unwrap();
    assert_eq!((first.request_id.as_str(), first.error.map(|e| e.code)), ("", Some(Code::InvalidArgument as i32)));
    assert_eq!(answers.message().await.unwrap().unwrap().request_id, "fine");
    // A message that is not text-safe never reaches the log verbatim.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let log = server.log_text();
    assert!(!log.contains('\x1b'), "an escape sequence reached the log:\n{log}");
    assert!(!log.lines().any(|l| l.starts_with("2026-01-01T00:00:00Z ERROR FORGED")), "a forged line:\n{log}");
    assert!(!log.contains(&"y".repeat(129)), "an oversized id reached the log");
}

/// Sends bytes as they are (and hands back the answer's bytes): a client that does not use the
/// generated code.
#[derive(Debug, Clone, Copy, Default)]
struct RawCodec;

impl Codec for RawCodec {
    type Encode = Bytes;
    type Decode = Bytes;
    type Encoder = RawCodec;
    type Decoder = RawCodec;
    fn encoder(&mut self) -> Self::Encoder {
        RawCodec
    }
    fn decoder(&mut self) -> Self::Decoder {
        RawCodec
    }
}

impl Encoder for RawCodec {
    type Item = Bytes;
    type Error = tonic::Status;
    fn encode(&mut self, item: Bytes, buf: &mut EncodeBuf<'_>) -> Result<(), tonic::Status> {
        buf.put_slice(&item);
        Ok(())
    }
}

impl Decoder for RawCodec {
    type Item = Bytes;
    type Error = tonic::Status;
    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<Bytes>, tonic::Status> {
        Ok(Some(buf.copy_to_bytes(buf.remaining())))
    }
}

/// One unary gRPC call over a bare HTTP/2 connection with a `grpc-timeout` header: the status code
/// and message the server answered with.
async fn h2_call(addr: &str, path: &str, message: &[u8], timeout: &str) -> (i32, String) {
    use tonic::codegen::http;
    let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
    let (mut h2, connection) = h2::client::handshake(tcp).await.unwrap();
    tokio::spawn(connection);
    let req = http::Request::post(format!("http://{addr}{path}"))
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .header("grpc-timeout", timeout)
        .body(())
        .unwrap();
    let (response, mut send) = h2.send_request(req, false).unwrap();
    let mut framed = bytes::BytesMut::with_capacity(5 + message.len());
    framed.put_u8(0);
    framed.put_u32(message.len() as u32);
    framed.put_slice(message);
    // The server may answer (a passed deadline) and close the stream before the body is sent:
    // then sending fails, and its answer is still there to read.
    let _ = send.send_data(framed.freeze(), true);
    let (parts, mut body) = response.await.unwrap().into_parts();
    let status_of = |headers: &http::HeaderMap| {
        let code = headers.get("grpc-status")?.to_str().ok()?.parse().ok()?;
        let message = headers.get("grpc-message").and_then(|m| m.to_str().ok()).unwrap_or_default().replace("%20", " ");
        Some((code, message))
    };
    if let Some(status) = status_of(&parts.headers) {
        return status;
    }
    while let Some(chunk) = body.data().await {
        let _ = body.flow_control().release_capacity(chunk.map(|c| c.len()).unwrap_or(0));
    }
    let trailers = body.trailers().await.unwrap().expect("trailers");
    status_of(&trailers).expect("grpc-status in the trailers")
}

const ESTIMATE: &str = "/panodepth.v1.DepthEstimation/Estimate";
const ESTIMATE_STREAM: &str = "/panodepth.v1.DepthEstimation/EstimateStream";

async fn raw_grpc(url: &str) -> tonic::client::Grpc<tonic::transport::Channel> {
    let mut grpc = tonic::client::Grpc::new(client::channel(url).await.unwrap());
    grpc.ready().await.unwrap();
    grpc
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_messages_oversized_frames_and_deadlines_get_their_real_codes() {
    let server = Server::start_serving(FLAGS).await;
    let room = pair(3);
    let mut grpc = raw_grpc(&server.url).await;
    let path = |p: &'static str| tonic::codegen::http::uri::PathAndQuery::from_static(p);
    // Random bytes, a request_id that is not UTF-8, a wrong wire type for request_id.
    let bodies: [&[u8]; 3] = [&[0xff, 0xff, 0xff, 0xff, 0x0f, 0x01, 0x02], &[0x0a, 0x02, 0xff, 0xfe], &[0x08, 0x01]];
    for body in bodies {
        grpc.ready().await.unwrap();
        let status = grpc.unary(tonic::Request::new(Bytes::from_static(body)), path(ESTIMATE), RawCodec).await.expect_err("garbage served");
        assert_eq!(status.code(), Code::InvalidArgument, "{body:?}: {status:?}");
        assert!(status.message().contains("not a valid protobuf"), "{}", status.message());
    }
    // A stream: one good frame, then a malformed one, which ends the stream as INVALID_ARGUMENT
    // after the good frame's answer went out.
    let good = Bytes::from(request("good", &room, Mode::Sgm).encode_to_vec());
    grpc.ready().await.unwrap();
    let frames = futures::stream::iter([good.clone(), Bytes::from_static(&[0x0a, 0x02, 0xff, 0xfe])]);
    let mut answers = grpc.streaming(tonic::Request::new(frames), path(ESTIMATE_STREAM), RawCodec).await.unwrap().into_inner();
    let first = proto::EstimateResponse::decode(answers.message().await.unwrap().unwrap()).unwrap();
    assert_eq!((first.request_id.as_str(), first.error.is_none()), ("good", true));
    let end = answers.message().await.expect_err("the stream went on after a malformed frame");
    assert_eq!(end.code(), Code::InvalidArgument, "{end:?}");
    // An oversized frame in a stream: INVALID_ARGUMENT naming the flag (not OUT_OF_RANGE).
    let mut c = client::connect(&server.url).await.unwrap();
    let mut huge = request("huge", &room, Mode::Sgm);
    huge.top = Some(panodepth::server::convert::raw_image(&RgbImage::new(1024, 512)));
    let frames = vec![request("before", &room, Mode::Sgm), huge];
    let mut answers = c.estimate_stream(futures::stream::iter(frames)).await.unwrap().into_inner();
    assert_eq!(answers.message().await.unwrap().unwrap().request_id, "before");
    let end = answers.message().await.expect_err("an oversized frame was decoded");
    assert_eq!(end.code(), Code::InvalidArgument, "{end:?}");
    assert!(end.message().contains("--max-message-bytes"), "{}", end.message());

    // Expired deadlines: DEADLINE_EXCEEDED, never CANCELLED "Timeout expired". Sent over bare
    // HTTP/2: tonic's client arms its own timer from `grpc-timeout` and may answer its caller
    // (CANCELLED) before the server's answer arrives; this tests the server's answer.
    // A 512×256 pair: tens of milliseconds of SGM, so no call can finish inside its 1–3 ms.
    let big = client::synthetic_pair(512, 3).unwrap();
    for i in 0..30 {
        let body = request(&format!("d{i}"), &big, Mode::Sgm).encode_to_vec();
        let (code, message) = h2_call(server.addr(), ESTIMATE, &body, &format!("{}m", 1 + i % 3)).await;
        assert_eq!(code, Code::DeadlineExceeded as i32, "call {i}: code {code}: {message}");
    }
    // …also when the deadline passes while the call waits behind others: six calls that each
    // take `one` alone, then one whose deadline is half of that (timed on this machine, so that
    // the call is still queued when it passes however fast the machine is).
    let t = Instant::now();
    c.estimate(request("alone", &big, Mode::Sgm)).await.unwrap();
    let one = t.elapsed();
    let hogs: Vec<_> = (0..6)
        .map(|i| {
            let (mut c, req) = (c.clone(), request(&format!("hog{i}"), &big, Mode::Sgm));
            tokio::spawn(async move { c.estimate(req).await })
        })
        .collect();
    tokio::time::sleep(one / 4).await;
    let deadline = format!("{}m", (one.as_millis() / 2).max(2));
    let (code, message) = h2_call(server.addr(), ESTIMATE, &request("queued", &room, Mode::Fused).encode_to_vec(), &deadline).await;
    assert_eq!(code, Code::DeadlineExceeded as i32, "deadline {deadline} (one call alone {one:?}): {message}");
    for hog in hogs {
        hog.await.unwrap().unwrap();
    }
    c.estimate(request("after", &room, Mode::Sgm)).await.expect("the server still serves");

    // Every refusal above is counted under its real code.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let scrape = server.scrape();
    assert_eq!(calls(&scrape, "Estimate", "INVALID_ARGUMENT"), 3.0, "{scrape}");
    assert_eq!(calls(&scrape, "Estimate", "DEADLINE_EXCEEDED"), 31.0, "{scrape}");
    assert_eq!(calls(&scrape, "Estimate", "CANCELLED"), 0.0, "{scrape}");
    assert_eq!(calls(&scrape, "EstimateStream", "INVALID_ARGUMENT"), 2.0, "{scrape}");
    assert_eq!(calls(&scrape, "EstimateStream", "CANCELLED"), 0.0, "{scrape}");
}

/// The number after `needle` in `text` (e.g. "at least 0.123 m").
fn number_after(text: &str, needle: &str) -> f32 {
    let rest = text.split(needle).nth(1).unwrap_or_else(|| panic!("`{needle}` not in `{text}`"));
    rest.trim_start().split(|c: char| !(c.is_ascii_digit() || c == '.' || c == 'e' || c == '-')).next().unwrap().parse().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn messages_name_the_field_and_the_range_that_is_accepted() {
    let server = Server::start_serving(&["--max-pixels", "200000", "--max-message-bytes", "1000000", "--max-request-memory", "40MiB"]).await;
    let mut c = client::connect(&server.url).await.unwrap();
    let room = pair(4);
    // A minimum depth too near for a 128×64 panorama: the message says how near is allowed…
    let mut near = request("near", &room, Mode::Sgm);
    near.rig = Some(proto::Rig { baseline_m: room.2 as f32, min_depth_m: 0.05, top_rotation: None, baseline_direction: None });
    let status = c.estimate(near.clone()).await.expect_err("D ≥ H was accepted");
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    let m = status.message();
    assert!(m.contains("rig.min_depth_m") && m.contains("128×64") && !m.contains("D = "), "{m}");
    // …and that advice is right: the suggested value is accepted.
    near.rig = Some(proto::Rig { baseline_m: room.2 as f32, min_depth_m: number_after(m, "at least"), top_rotation: None, baseline_direction: None });
    c.estimate(near).await.expect("the minimum depth the message suggested");
    // The same for an absurd baseline.
    let mut wide = request("wide", &room, Mode::Sgm);
    wide.rig = Some(proto::Rig { baseline_m: 1e30, min_depth_m: 0.0, top_rotation: None, baseline_direction: None });
    let m = c.estimate(wide).await.unwrap_err().message().to_owned();
    assert!(m.contains("rig.baseline_m") && m.contains("at most"), "{m}");
    // Network-only requests need no disparity search.
    let mut net = request("net", &room, Mode::Network);
    net.rig = Some(proto::Rig { baseline_m: room.2 as f32, min_depth_m: 0.05, top_rotation: None, baseline_direction: None });
    c.estimate(net).await.expect("network mode has no disparity limit");
    // Too small to match: the smallest size accepted is named.
    let tiny = RgbImage::new(2, 1);
    let mut req = request("tiny", &room, Mode::Sgm);
    req.top = Some(panodepth::server::convert::raw_image(&tiny));
    req.bottom = Some(panodepth::server::convert::raw_image(&tiny));
    let m = c.estimate(req).await.unwrap_err().message().to_owned();
    assert!(m.contains("smallest panorama accepted is 16×8"), "{m}");
    // Peak memory over --max-request-memory (40 MiB): a 512×256 SGM request is refused before
    // decoding, naming the flag and what to change; network-only at that size fits.
    let big = client::synthetic_pair(512, 5).unwrap();
    let status = c.estimate(request("big", &big, Mode::Sgm)).await.expect_err("over the memory bound");
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(status.message().contains("--max-request-memory") && status.message().contains("rig.min_depth_m"), "{}", status.message());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_rigs_at_512x256_keep_sgm_workspaces_within_the_budget() {
    let server = Server::start_serving(&["--sgm-workspace-budget", "128MiB"]).await;
    let mut c = client::connect(&server.url).await.unwrap();
    let room = client::synthetic_pair(512, 6).unwrap();
    let budget = 128u64 << 20;
    let mut after_first = 0;
    let mut peak = 0;
    // 2 m down to 0.2 m: twenty distinct disparity ranges, so twenty distinct workspaces.
    for i in 0..20 {
        let min_depth_m = 2.0 * 0.1f32.powf(i as f32 / 19.0);
        let mut req = request(&format!("rig-{i}"), &room, Mode::Sgm);
        req.rig = Some(proto::Rig { baseline_m: room.2 as f32, min_depth_m, top_rotation: None, baseline_direction: None });
        c.estimate(req).await.unwrap_or_else(|s| panic!("min_depth_m {min_depth_m}: {s:?}"));
        let rss = server.rss_bytes();
        if i == 0 {
            after_first = rss;
        }
        peak = peak.max(rss);
        let kept = metric(&server.scrape(), "panodepth_sgm_workspace_bytes").unwrap();
        assert!(kept as u64 <= budget, "{kept} bytes of idle SGM workspace, over the 128 MiB budget");
    }
    let last = server.rss_bytes();
    eprintln!("RSS after the first request {} MB, after 20 {} MB, peak {} MB", after_first >> 20, last >> 20, peak >> 20);
    assert!(last < after_first + (200 << 20), "RSS grew from {} MB to {} MB over 20 rigs", after_first >> 20, last >> 20);
}

/// RSS sampled every 20 ms from another thread until `stop`; returns the peak.
fn sample_peak_rss(pid: u32, stop: std::sync::Arc<std::sync::atomic::AtomicBool>) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let mut peak = 0;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
            let kb: u64 = status.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.split_whitespace().next()?.parse().ok()).unwrap_or(0);
            peak = peak.max(kb * 1024);
            std::thread::sleep(Duration::from_millis(20));
        }
        peak
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_largest_default_request_peaks_inside_the_model_and_leaves_no_residue() {
    let server = Server::start_serving(&[]).await;
    let mut c = client::connect(&server.url).await.unwrap();
    // 2048×1024 at the default minimum depth: the largest SGM request the default
    // --max-request-memory (2 GiB) admits for a 0.26 m rig (4096×2048 needs far more). Noise is
    // as costly to match as a room and needs no rendering.
    let noise = RgbImage::from_fn(2048, 1024, |x, y| {
        let v = (x.wrapping_mul(2_654_435_761) ^ y.wrapping_mul(40_503)).wrapping_mul(2_246_822_519) >> 24;
        image::Rgb([v as u8, (v >> 1) as u8, (v >> 3) as u8])
    });
    let room = (noise.clone(), noise, 0.26);
    let req = request("largest", &room, Mode::Sgm);
    let checked = panodepth::server::convert::check_request(req.clone(), 4096 * 2048, panodepth::server::convert::RigDefaults::ALIGNED).unwrap();
    let (per_pixel, sgm, _) = panodepth::server::convert::request_peak_bytes(&checked);
    assert!(per_pixel + sgm <= 2 << 30 && sgm > 0, "the model says {} MiB", (per_pixel + sgm) >> 20);
    let before = server.rss_bytes();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sampler = sample_peak_rss(server.child.id(), stop.clone());
    c.estimate(req).await.expect("the largest request the defaults admit");
    tokio::time::sleep(Duration::from_secs(10)).await;
    let after = server.rss_bytes();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let peak = sampler.join().unwrap();
    eprintln!("RSS before {} MB, peak {} MB, 10 s after {} MB; model {} MiB", before >> 20, peak >> 20, after >> 20, (per_pixel + sgm) >> 20);
    assert!(peak <= before + per_pixel + sgm, "peak RSS {} MB is outside the model ({} MB + {} MiB)", peak >> 20, before >> 20, (per_pixel + sgm) >> 20);
    assert!(after < before + (200 << 20), "RSS {} MB 10 s after the answer, {} MB before it", after >> 20, before >> 20);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_sockets_are_capped_and_closed_and_clients_are_served_after() {
    let server = Server::start_serving(&["--max-connections", "4", "--handshake-timeout-s", "1"]).await;
    // Six sockets that never send the HTTP/2 preface: four hold the connection permits, two wait
    // in the backlog; each is closed a second after it is accepted.
    let mut idle: Vec<TcpStream> = (0..6).map(|_| TcpStream::connect(server.addr()).unwrap()).collect();
    let t = Instant::now();
    let mut c = client::connect(&server.url).await.unwrap();
    c.estimate(request("patient", &pair(7), Mode::Sgm)).await.expect("served once the idle sockets were closed");
    assert!(t.elapsed() < Duration::from_secs(15), "took {:?}", t.elapsed());
    for socket in &mut idle {
        socket.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut buf = [0u8; 64];
        // The server closes the socket (end of file or a reset), after sending its SETTINGS at most.
        let closed = loop {
            match socket.read(&mut buf) {
                Ok(0) => break true,
                Ok(_) => continue,
                Err(e) => break !matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut),
            }
        };
        assert!(closed, "an idle socket stayed open");
    }
}

/// Reads `socket` until the server closes it (end of file or a reset), or `limit` passes.
fn closed_within(socket: &mut TcpStream, limit: Duration) -> bool {
    socket.set_read_timeout(Some(limit)).unwrap();
    let mut buf = [0u8; 64];
    loop {
        match socket.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e) => return !matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_without_calls_are_closed_after_the_idle_timeout_and_open_calls_keep_theirs() {
    use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    let server = Server::start_serving(&["--idle-timeout-s", "1", "--http2-keepalive-interval-s", "0.2"]).await;
    // A health Watch on its own connection: a call open longer than the idle timeout.
    let mut health = HealthClient::new(client::channel(&server.url).await.unwrap());
    let mut watch = health.watch(HealthCheckRequest { service: panodepth::server::SERVICE_NAME.into() }).await.unwrap().into_inner();
    assert_eq!(watch.message().await.unwrap().unwrap().status, 1);
    // A connection that completes the HTTP/2 preface and its SETTINGS, answers nothing after
    // (the server's keepalive pings go unanswered too, but their timeout is 20 s), and never calls.
    let mut idle = TcpStream::connect(server.addr()).unwrap();
    idle.write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\0\0\0\x04\0\0\0\0\0").unwrap();
    let t = Instant::now();
    assert!(closed_within(&mut idle, Duration::from_secs(10)), "an idle connection stayed open 10 s");
    let waited = t.elapsed();
    assert!(waited >= Duration::from_millis(900) && waited < Duration::from_secs(5), "closed after {waited:?} (timeout 1 s)");
    // A connection that made a call is closed a timeout after the call's end, not before.
    let mut c = client::connect(&server.url).await.unwrap();
    c.estimate(request("then-idle", &pair(9), Mode::Sgm)).await.expect("served");
    // The Watch outlived the timeout and still hears the server: its stream has not ended.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let pending = tokio::time::timeout(Duration::from_millis(300), watch.message()).await;
    assert!(pending.is_err(), "the open Watch ended: {pending:?}");
    let closed = metric(&server.scrape(), "panodepth_connections_idle_closed_total").unwrap_or(0.0);
    assert!(closed >= 2.0, "idle closes counted: {closed} (the raw socket and the finished client)");
    // A closed idle connection costs its client nothing: the next call reconnects.
    c.estimate(request("after-idle-close", &pair(9), Mode::Sgm)).await.expect("served after the idle close");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn descriptor_exhaustion_does_not_spin_and_clients_are_served_after() {
    let server = Server::start_wrapped(&["prlimit", "--nofile=128:128", "--"], &["--handshake-timeout-s", "60"]);
    server.wait_serving().await;
    let idle: Vec<TcpStream> = (0..200).filter_map(|_| TcpStream::connect(server.addr()).ok()).collect();
    assert!(idle.len() >= 150, "only {} sockets connected", idle.len());
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (cpu0, t0) = (server.cpu_seconds(), Instant::now());
    tokio::time::sleep(Duration::from_secs(3)).await;
    let per_second = (server.cpu_seconds() - cpu0) / t0.elapsed().as_secs_f64();
    assert!(per_second < 0.2, "the server used {per_second:.2} CPU-s per second with its descriptors exhausted");
    assert!(server.log_text().contains("accepting a connection failed"), "no log line for the failing accepts:\n{}", server.log_text());
    drop(idle);
    let mut c = client::connect(&server.url).await.unwrap();
    c.estimate(request("after-exhaustion", &pair(8), Mode::Sgm)).await.expect("served once sockets were freed");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_health_watch_does_not_hold_the_drain() {
    use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    let mut server = Server::start_serving(&[]).await;
    let mut health = HealthClient::new(client::channel(&server.url).await.unwrap());
    let mut watch = health.watch(HealthCheckRequest { service: panodepth::server::SERVICE_NAME.into() }).await.unwrap().into_inner();
    assert_eq!(watch.message().await.unwrap().unwrap().status, 1);
    let t = Instant::now();
    server.sigterm();
    // The watcher hears NOT_SERVING, then its stream ends.
    assert_eq!(watch.message().await.unwrap().unwrap().status, 2);
    assert!(watch.message().await.unwrap_or(None).is_none());
    assert_eq!(server.wait_exit(Duration::from_secs(10)), Some(0));
    assert!(t.elapsed() < Duration::from_secs(2), "exit took {:?} with a watch open", t.elapsed());
    assert!(!server.log_text().contains("drain timeout"), "{}", server.log_text());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_v1alpha_and_bearer_tokens() {
    let dir = tempfile::tempdir().unwrap();
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, "s3cret-token\n").unwrap();
    let server = Server::start_serving(&["--auth-token-file", token_file.to_str().unwrap()]).await;
    let channel = client::channel(&server.url).await.unwrap();

    // v1alpha reflection (what grpcio-reflection's Python client speaks), open without a token.
    use tonic_reflection::pb::v1alpha::{
        ServerReflectionRequest, server_reflection_client::ServerReflectionClient, server_reflection_request::MessageRequest,
        server_reflection_response::MessageResponse,
    };
    let mut reflection = ServerReflectionClient::new(channel.clone());
    let ask = ServerReflectionRequest { host: String::new(), message_request: Some(MessageRequest::ListServices(String::new())) };
    let mut replies = reflection.server_reflection_info(futures::stream::iter([ask])).await.unwrap().into_inner();
    let Some(MessageResponse::ListServicesResponse(list)) = replies.message().await.unwrap().unwrap().message_response else { panic!("no list") };
    assert!(list.service.iter().any(|s| s.name == panodepth::server::SERVICE_NAME), "{list:?}");

    // Without the token, or with a wrong one: UNAUTHENTICATED, saying what to send.
    let room = pair(9);
    let mut anonymous = client::client_on(channel.clone());
    let status = anonymous.estimate(request("anon", &room, Mode::Sgm)).await.unwrap_err();
    assert_eq!(status.code(), Code::Unauthenticated, "{status:?}");
    assert!(status.message().contains("authorization: Bearer"), "{}", status.message());
    for token in ["Bearer wrong", "Bearer s3cret-toke", "s3cret-token"] {
        let mut req = tonic::Request::new(request("bad", &room, Mode::Sgm));
        req.metadata_mut().insert("authorization", token.parse().unwrap());
        assert_eq!(anonymous.estimate(req).await.unwrap_err().code(), Code::Unauthenticated, "{token}");
    }
    // With it: served. Health stays open (load balancers probe it without credentials).
    let mut req = tonic::Request::new(request("ok", &room, Mode::Sgm));
    req.metadata_mut().insert("authorization", "Bearer s3cret-token".parse().unwrap());
    anonymous.estimate(req).await.expect("the right token");
    // The project's own client sends the token from the same kind of file (`--auth-token-file`).
    let with_file = client::ClientTls { auth_token_file: Some(token_file.clone()), ..client::ClientTls::default() };
    let mut own = client::connect_with(&server.url, &with_file).await.unwrap();
    own.estimate(request("own", &room, Mode::Sgm)).await.expect("the token from --auth-token-file");
    assert!(client::health(&server.url, panodepth::server::SERVICE_NAME).await.is_ok());
    let scrape = server.scrape();
    assert_eq!(calls(&scrape, "Estimate", "UNAUTHENTICATED"), 4.0, "{scrape}");
}
