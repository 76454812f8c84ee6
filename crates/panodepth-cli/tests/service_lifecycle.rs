//! The service's life cycle against the real binary: health NOT_SERVING → SERVING → NOT_SERVING
//! while draining, SIGTERM under load loses no accepted call and exits 0, a full queue answers
//! RESOURCE_EXHAUSTED at once, an expired deadline is not computed.

mod service_support;

use std::time::{Duration, Instant};

use panodepth::pipeline::Mode;
use panodepth::server::client;
use service_support::{Server, pair, request};
use tonic::Code;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

const SERVICE: &str = panodepth::server::SERVICE_NAME;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_transitions_and_sigterm_under_load_loses_no_accepted_call() {
    let mut server = Server::start_loading_slowly(Duration::from_millis(1500), &["--max-in-flight", "64"]);
    // Loading: the health service answers, but NOT_SERVING; Estimate is UNAVAILABLE.
    assert_eq!(client::health(&server.url, SERVICE).await.unwrap(), ServingStatus::NotServing);
    assert_eq!(client::health(&server.url, "").await.unwrap(), ServingStatus::NotServing);
    let room = pair(1);
    let mut c = client::connect(&server.url).await.unwrap();
    let status = c.estimate(request("early", &room, Mode::Sgm)).await.unwrap_err();
    assert_eq!(status.code(), Code::Unavailable, "{status:?}");
    server.wait_serving().await;

    // A watcher sees the drain.
    let mut health = HealthClient::new(client::channel(&server.url).await.unwrap());
    let mut watch = health.watch(HealthCheckRequest { service: SERVICE.into() }).await.unwrap().into_inner();
    assert_eq!(watch.message().await.unwrap().unwrap().status, ServingStatus::Serving as i32);

    // Eight fused calls, admitted (they queue behind one worker), then SIGTERM.
    let calls: Vec<_> = (0..8)
        .map(|i| {
            let (mut c, req) = (c.clone(), request(&format!("load-{i}"), &room, Mode::Fused));
            tokio::spawn(async move { c.estimate(req).await })
        })
        .collect();
    tokio::time::sleep(Duration::from_millis(300)).await;
    server.sigterm();
    let drained = watch.message().await.unwrap().unwrap().status;
    assert_eq!(drained, ServingStatus::NotServing as i32, "health while draining");
    drop(watch);
    for (i, call) in calls.into_iter().enumerate() {
        let response = call.await.unwrap().unwrap_or_else(|s| panic!("accepted call {i} lost: {s:?}\n{}", server.log_text()));
        assert_eq!(response.into_inner().request_id, format!("load-{i}"));
    }
    assert_eq!(server.wait_exit(Duration::from_secs(20)), Some(0), "exit code; log:\n{}", server.log_text());
    // After exit, nothing listens.
    assert!(client::health(&server.url, SERVICE).await.is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_queue_is_resource_exhausted_at_once_and_deadlines_are_honoured() {
    let server = Server::start_serving(&["--max-in-flight", "2"]).await;
    let c = client::connect(&server.url).await.unwrap();
    let room = pair(2);
    let calls: Vec<_> = (0..6)
        .map(|i| {
            let (mut c, req) = (c.clone(), request(&format!("q-{i}"), &room, Mode::Fused));
            tokio::spawn(async move {
                let t = Instant::now();
                let r = c.estimate(req).await;
                (r.map(|_| ()), t.elapsed())
            })
        })
        .collect();
    let mut ok = 0;
    let mut exhausted = Vec::new();
    let mut slowest_ok = Duration::ZERO;
    for call in calls {
        match call.await.unwrap() {
            (Ok(()), t) => {
                ok += 1;
                slowest_ok = slowest_ok.max(t);
            }
            (Err(s), t) => {
                assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
                assert!(s.message().contains("--max-in-flight"), "{}", s.message());
                exhausted.push(t);
            }
        }
    }
    assert!(ok >= 2, "the two admitted calls succeed (ok = {ok})");
    assert!(!exhausted.is_empty(), "six calls against two slots: some must be refused");
    for t in &exhausted {
        assert!(*t < slowest_ok, "refusal took {t:?}, as long as computing ({slowest_ok:?}): not at once");
    }

    // Deadlines: with the worker busy, a call allowed 1 ms is not computed.
    let mut busy = c.clone();
    let hog = tokio::spawn({
        let req = request("hog", &room, Mode::Fused);
        async move { busy.estimate(req).await }
    });
    tokio::time::sleep(Duration::from_millis(20)).await;
    let mut hurried = tonic::Request::new(request("hurried", &room, Mode::Fused));
    hurried.set_timeout(Duration::from_millis(1));
    let status = c.clone().estimate(hurried).await.unwrap_err();
    assert!(matches!(status.code(), Code::DeadlineExceeded | Code::Cancelled), "{status:?}");
    hog.await.unwrap().unwrap();
    // The server still serves and counted the refusals.
    c.clone().estimate(request("after", &room, Mode::Sgm)).await.unwrap();
    let metrics = server.scrape();
    assert!(metrics.contains("panodepth_requests_total{method=\"Estimate\",code=\"RESOURCE_EXHAUSTED\"}"), "{metrics}");
}
