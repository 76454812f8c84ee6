//! `serve --listen-unix PATH` against the real binary: the same service on a Unix socket beside
//! the TCP one (clients say `unix:PATH`): health, an answer byte-identical to the TCP answer to the
//! same request, `panodepth health --server unix:…`; the socket file is removed on SIGTERM; a live
//! socket is not stolen by a second server; TLS with a Unix socket is refused at start-up.

mod service_support;

use std::process::Command;
use std::time::Duration;

use panodepth::pipeline::Mode;
use panodepth::server::client;
use service_support::{Server, pair, request};
use tonic_health::pb::health_check_response::ServingStatus;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unix_socket_serves_the_same_answers_and_goes_away_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let sock = dir.path().join("panodepth.sock");
    let sock_s = sock.to_str().unwrap().to_owned();
    let mut server = Server::start_serving(&["--listen-unix", &sock_s]).await;
    let unix_url = format!("unix:{sock_s}");

    let status = client::health(&unix_url, panodepth::server::SERVICE_NAME).await.unwrap();
    assert_eq!(status, ServingStatus::Serving);

    let room = pair(3);
    let over_tcp = client::connect(&server.url).await.unwrap().estimate(request("t", &room, Mode::Fused)).await.unwrap().into_inner();
    let over_unix = client::connect(&unix_url).await.unwrap().estimate(request("u", &room, Mode::Fused)).await.unwrap().into_inner();
    assert_eq!(over_unix.request_id, "u");
    let (a, b) = (over_tcp.depth.unwrap(), over_unix.depth.unwrap());
    assert_eq!(a.shape, b.shape);
    assert!(!b.data.is_empty() && a.data == b.data, "the Unix-socket answer differs from the TCP one");
    assert_eq!(over_tcp.sgm_depth.unwrap().data, over_unix.sgm_depth.unwrap().data);

    // The CLI's clients take the same URL.
    let health = Command::new(env!("CARGO_BIN_EXE_panodepth")).args(["health", "--server", &unix_url]).output().unwrap();
    assert!(health.status.success(), "health over the socket: {}", String::from_utf8_lossy(&health.stderr));

    // A second server does not take over a socket that a live one answers on.
    let second = Command::new(env!("CARGO_BIN_EXE_panodepth"))
        .args(["serve", "--listen", "127.0.0.1:0", "--metrics-listen", "127.0.0.1:0", "--listen-unix", &sock_s, "--model"])
        .arg(service_support::model_path())
        .output()
        .unwrap();
    assert!(!second.status.success());
    assert!(String::from_utf8_lossy(&second.stderr).contains("a running server answers there"), "{}", String::from_utf8_lossy(&second.stderr));

    server.sigterm();
    assert_eq!(server.wait_exit(Duration::from_secs(30)), Some(0), "log:\n{}", server.log_text());
    assert!(!sock.exists(), "the socket file outlived the server");
    let err = client::connect(&unix_url).await.unwrap_err();
    assert!(format!("{err:#}").contains("is `panodepth serve --listen-unix"), "{err:#}");
}

#[test]
fn tls_on_a_unix_socket_is_refused_at_start_up() {
    let out = Command::new(env!("CARGO_BIN_EXE_panodepth"))
        .args(["serve", "--listen", "127.0.0.1:0", "--listen-unix", "/tmp/never.sock", "--tls-cert", "c.pem", "--tls-key", "k.pem"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--listen-unix with TLS"), "{err}");
}
