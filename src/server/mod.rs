//! The gRPC depth service (`panodepth serve`).
//!
//! | module | what it holds |
//! |---|---|
//! | [`proto`] | the generated `panodepth.v1` messages, client and server, and the descriptor set |
//! | [`codec`] | the gRPC codec: prost's, with each message's buffer sized once before encoding |
//! | [`config`] | `ServeArgs`: every flag (and `PANODEPTH_*` environment variable) of `serve` |
//! | [`error`] | `ServiceError`, mapped to gRPC status codes in its one `From` impl |
//! | [`convert`] | request validation (sizes before allocation), decoding, tensor encoding |
//! | [`health`] | `grpc.health.v1` whose Watch streams end when the drain starts |
//! | [`limits`] | admission (`--max-in-flight`), the worker queue, cancellation of abandoned work |
//! | [`edge`] | around each call: bearer token, DEADLINE_EXCEEDED at the deadline, `--max-message-bytes` as INVALID_ARGUMENT, counting calls refused before their handler |
//! | [`connections`] | accepting: `--max-connections`, back-off on failed accepts, the preface timeout |
//! | [`metrics`] | Prometheus series names and the exporter on `--metrics-listen` |
//! | [`service`] | the `DepthEstimation` implementation (unary, stream, model info) |
//! | [`shutdown`] | SIGTERM / SIGINT as a future |
//! | [`unix_socket`] | `--listen-unix`: binding the socket file (stale ones replaced), the client's connector |
//! | [`client`] | a small client used by `estimate --server`, `health` and `bench load` |
//!
//! [`run`] is handed its listener and its shutdown signal (as in mini-redis), so tests bind
//! `127.0.0.1:0` and drive it; the `serve` subcommand only parses flags and calls it.

pub mod client;
pub mod codec;
pub mod config;
pub mod connections;
pub mod convert;
pub mod error;
pub mod health;
pub mod limits;
pub mod edge;
pub mod metrics;
pub mod service;
pub mod shutdown;
pub mod unix_socket;

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use tokio::net::TcpListener;
use tonic::transport::{Certificate, Identity, Server, ServerTlsConfig};
use tonic_health::ServingStatus;

/// HTTP/2 flow-control windows of the server and of the project's client (see `run`).
pub const HTTP2_STREAM_WINDOW: u32 = 8 << 20;
pub const HTTP2_CONNECTION_WINDOW: u32 = 32 << 20;
/// Largest HTTP/2 frame the server and the project's client accept (HTTP/2's default: 16 KiB).
pub const HTTP2_MAX_FRAME_BYTES: u32 = 1 << 20;

pub use config::ServeArgs;
pub use error::ServiceError;

use crate::inference::{Engine, EngineConfig};
use crate::pipeline::{Pipeline, PipelineConfig};

/// The generated `panodepth.v1` API.
pub mod proto {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("panodepth.v1");

    /// The encoded `FileDescriptorSet` of `depth.proto`, served by reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("panodepth_descriptor");
}

/// The fully qualified service name, as health checks and reflection list it.
pub const SERVICE_NAME: &str = "panodepth.v1.DepthEstimation";

/// Serves on `listener` until `shutdown` resolves, then drains.
///
/// Order of events: bind (done by the caller) → health NOT_SERVING → load the model, check its
/// contract, warm every session (on a blocking thread) → SERVING → … → `shutdown` resolves →
/// NOT_SERVING → stop accepting, finish in-flight calls for at most `--drain-timeout-s` → return.
///
/// # Errors
/// The model cannot be loaded (missing file, wrong contract, no ONNX Runtime), the TLS files cannot
/// be read, or the metrics listener cannot bind. A drain that times out is logged, not an error.
pub async fn run(listener: TcpListener, args: ServeArgs, shutdown: impl Future<Output = ()> + Send + 'static) -> anyhow::Result<()> {
    args.validate()?;
    if let Some(addr) = args.metrics_listen {
        metrics::install(addr)?;
        tracing::info!(%addr, "metrics listening");
    }
    metrics::describe();

    let (health, health_service, health_drain) = health::health_reporter();
    health.set_service_status("", ServingStatus::NotServing).await;
    health.set_service_status(SERVICE_NAME, ServingStatus::NotServing).await;

    // Both reflection protocols: grpcurl speaks v1, older tools (grpcio-reflection's Python
    // client among them) only v1alpha.
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_v1 = reflection().build_v1().context("building the reflection service")?;
    let reflection_v1alpha = reflection().build_v1alpha().context("building the reflection service (v1alpha)")?;
    let token = read_token(&args)?;

    let state = Arc::new(service::ServiceState::new(&args).context("starting the compute threads")?);
    let depth_service = edge::Edge::new(
        proto::depth_estimation_server::DepthEstimationServer::from_arc(Arc::new(service::DepthService::new(state.clone())))
            .max_decoding_message_size(args.max_message_bytes)
            .max_encoding_message_size(usize::MAX),
        args.max_message_bytes,
        token,
    );

    // A request carries two raw panoramas (~0.8 MB at 512×256) and the answer up to four float
    // maps: HTTP/2's default 64 KiB flow-control window would stall each one for round trips of
    // window updates. The windows are credit, not buffers, and messages stay bounded by
    // --max-message-bytes. Frames of up to --http2-max-frame-bytes (1 MiB) let such a message
    // travel as one or a few DATA frames instead of ~50 of 16 KiB, each costing a read, a
    // dispatch and a copy on its own.
    // Keepalive pings find peers that vanished without closing (half-open connections); the
    // stream cap bounds what one connection can ask for at once.
    let seconds = |s: f64| (s > 0.0).then(|| Duration::from_secs_f64(s));
    let handshake_timeout = Duration::from_secs_f64(args.handshake_timeout_s);
    let mut builder = Server::builder()
        .layer(connections::CallTracker)
        .initial_stream_window_size(HTTP2_STREAM_WINDOW)
        .initial_connection_window_size(HTTP2_CONNECTION_WINDOW)
        .max_frame_size(args.http2_max_frame_bytes)
        .max_concurrent_streams(args.http2_max_concurrent_streams)
        .http2_keepalive_interval(seconds(args.http2_keepalive_interval_s))
        .http2_keepalive_timeout(seconds(args.http2_keepalive_timeout_s));
    if let Some(tls) = tls_config(&args)? {
        builder = builder.tls_config(tls.timeout(handshake_timeout)).context("configuring TLS")?;
    }
    let local = listener.local_addr().context("reading the listen address")?;
    let connection_limits = connections::ConnectionLimits {
        max_connections: args.max_connections,
        preface_timeout: handshake_timeout,
        idle_timeout: seconds(args.idle_timeout_s),
    };
    let incoming = connections::incoming(listener, connection_limits.clone(), Arc::new(tokio::sync::Semaphore::new(args.max_connections)));
    // One stop signal for every listener: a watch channel whose receivers resolve on the send.
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(());
    let stopped = |mut rx: tokio::sync::watch::Receiver<()>| async move {
        let _ = rx.changed().await;
    };
    let router = builder
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(depth_service);
    // Bound before the TCP server starts, so that a bad path fails start-up rather than a task.
    // `_socket_file` removes the file when `run` returns, however it returns.
    let (unix, _socket_file) = args.listen_unix.as_deref().map(unix_socket::bind).transpose()?.unzip();
    let mut servers = Vec::new();
    if let (Some(listener), Some(path)) = (unix, &args.listen_unix) {
        tracing::info!(path = %path.display(), "listening on a Unix socket");
        let incoming = connections::incoming(listener, connection_limits.clone(), Arc::new(tokio::sync::Semaphore::new(args.max_connections)));
        servers.push(tokio::spawn(router.clone().serve_with_incoming_shutdown(incoming, stopped(stop_rx.clone()))));
    }
    servers.push(tokio::spawn(router.serve_with_incoming_shutdown(incoming, stopped(stop_rx))));
    let server = futures::future::join_all(servers);
    tracing::info!(addr = %local, "listening");

    // Load and warm the model off the executor; health stays NOT_SERVING meanwhile.
    let loader = {
        let args = args.clone();
        tokio::task::spawn_blocking(move || load_pipeline(&args))
    };
    tokio::pin!(shutdown);
    let loaded = tokio::select! {
        loaded = loader => Some(loaded.context("model loader panicked")?),
        () = &mut shutdown => None,
    };
    if let Some(loaded) = loaded {
        match loaded {
            Ok(pipeline) => {
                state.set_pipeline(pipeline);
                health.set_service_status("", ServingStatus::Serving).await;
                health.set_service_status(SERVICE_NAME, ServingStatus::Serving).await;
                tracing::info!("serving");
                shutdown.await;
            }
            Err(err) => {
                let _ = health_drain.send(true);
                let _ = stop_tx.send(());
                let _ = server.await;
                return Err(err);
            }
        }
    }

    tracing::info!(in_flight = state.in_flight(), "shutting down: draining");
    health.set_service_status("", ServingStatus::NotServing).await;
    health.set_service_status(SERVICE_NAME, ServingStatus::NotServing).await;
    state.start_draining();
    // Watch streams end now (after delivering NOT_SERVING), so they do not hold the drain.
    let _ = health_drain.send(true);
    let _ = stop_tx.send(());
    let drain = Duration::from_secs_f64(args.drain_timeout_s);
    match tokio::time::timeout(drain, server).await {
        Ok(results) => {
            for result in results {
                match result {
                    Ok(Ok(())) => {}
                    Ok(Err(err)) => return Err(anyhow::anyhow!("server error: {err}")),
                    Err(join) => return Err(anyhow::anyhow!("server task failed: {join}")),
                }
            }
            tracing::info!("drained; bye");
        }
        Err(_) => tracing::warn!(in_flight = state.in_flight(), drain_timeout_s = args.drain_timeout_s,
            "drain timeout: exiting with calls still in flight"),
    }
    Ok(())
}

/// Loads the engine, builds the pipeline and warms every session (blocking).
fn load_pipeline(args: &ServeArgs) -> anyhow::Result<Pipeline> {
    let engine = Engine::load(&args.model, &EngineConfig { device: args.device, sessions: args.sessions, intra_threads: args.intra_threads })?;
    engine.warm_up_batch(args.batch_max).context("warming up the model")?;
    metrics::model_loaded(&engine);
    metrics::sgm_kernel_check();
    let pipeline = Pipeline::new(
        engine,
        PipelineConfig {
            sgm_threads: args.sgm_threads,
            sgm: panocore::sgm::SgmParams { search: args.sgm_search, ..Default::default() },
            batch_max: args.batch_max,
            batch_wait: Duration::from_millis(args.batch_wait_ms),
            sgm_workspace_budget: usize::try_from(args.sgm_workspace_budget).unwrap_or(usize::MAX),
            ..PipelineConfig::default()
        },
    )?;
    if args.batch_max > 1 {
        tracing::info!(batch_max = args.batch_max, batch_wait_ms = args.batch_wait_ms, workers = args.workers(), "dynamic batching on");
    }
    Ok(pipeline)
}

/// The bearer token of `--auth-token-file` (surrounding whitespace and the final newline dropped).
fn read_token(args: &ServeArgs) -> anyhow::Result<Option<Arc<[u8]>>> {
    let Some(path) = &args.auth_token_file else { return Ok(None) };
    let text = std::fs::read_to_string(path).with_context(|| format!("reading --auth-token-file {}", path.display()))?;
    let token = text.trim();
    if token.is_empty() {
        anyhow::bail!("--auth-token-file {} is empty: put the token on its first line", path.display());
    }
    if !token.bytes().all(|b| b.is_ascii_graphic()) {
        anyhow::bail!("--auth-token-file {}: the token must be printable ASCII without spaces (it travels in an HTTP header)", path.display());
    }
    Ok(Some(Arc::from(token.as_bytes())))
}

fn tls_config(args: &ServeArgs) -> anyhow::Result<Option<ServerTlsConfig>> {
    let (cert, key) = match (&args.tls_cert, &args.tls_key) {
        (None, None) => {
            if args.tls_client_ca.is_some() {
                anyhow::bail!("--tls-client-ca needs --tls-cert and --tls-key (mTLS is TLS plus client certificates)");
            }
            return Ok(None);
        }
        (Some(c), Some(k)) => (c, k),
        _ => anyhow::bail!("--tls-cert and --tls-key go together: give both or neither"),
    };
    let read = |p: &std::path::Path| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
    let mut tls = ServerTlsConfig::new().identity(Identity::from_pem(read(cert)?, read(key)?));
    if let Some(ca) = &args.tls_client_ca {
        tls = tls.client_ca_root(Certificate::from_pem(read(ca)?));
    }
    Ok(Some(tls))
}
