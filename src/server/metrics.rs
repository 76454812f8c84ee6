//! Prometheus series (`metrics` facade + `metrics-exporter-prometheus` on `--metrics-listen`).
//!
//! | series | type | labels |
//! |---|---|---|
//! | `panodepth_requests_total` | counter | `method`, `code` (gRPC code name) |
//! | `panodepth_stream_frames_total` | counter | `code` |
//! | `panodepth_requests_in_flight` | gauge | |
//! | `panodepth_queue_wait_seconds` | histogram | |
//! | `panodepth_stage_duration_seconds` | histogram | `stage` = decode, network, sgm, fusion, encode, total |
//! | `panodepth_request_duration_seconds` | histogram | `method` |
//! | `panodepth_batch_size` | histogram | requests per network call |
//! | `panodepth_sgm_valid_fraction` | histogram | |
//! | `panodepth_execution_provider_info` | gauge (1) | `provider` |
//! | `panodepth_model_info` | gauge (1) | `name`, `version`, `native_width`, `native_height` |
//! | `panodepth_connections_open` | gauge | |
//! | `panodepth_accept_failures_total` | counter | |
//! | `panodepth_connections_idle_closed_total` | counter | connections closed by `--idle-timeout-s` |
//! | `panodepth_sgm_workspace_bytes` | gauge | SGM workspace kept between requests |
//! | `panodepth_sgm_coverage_low_total` | counter | requests whose SGM valid fraction fell below half the usual |
//! | `panodepth_fusion_unanchored_total` | counter | fused requests SGM could not anchor |

use std::net::SocketAddr;

use anyhow::Context;
use metrics::{counter, describe_counter, describe_gauge, describe_histogram, gauge, histogram};
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder};

use crate::inference::Engine;
use crate::pipeline::StageTimings;

pub const REQUESTS_TOTAL: &str = "panodepth_requests_total";
pub const STREAM_FRAMES_TOTAL: &str = "panodepth_stream_frames_total";
pub const IN_FLIGHT: &str = "panodepth_requests_in_flight";
pub const QUEUE_WAIT_SECONDS: &str = "panodepth_queue_wait_seconds";
pub const STAGE_SECONDS: &str = "panodepth_stage_duration_seconds";
pub const REQUEST_SECONDS: &str = "panodepth_request_duration_seconds";
/// Recorded per network call by the pipeline (1) or its batcher (the batch's size).
pub const BATCH_SIZE: &str = crate::inference::batcher::BATCH_SIZE_METRIC;
pub const SGM_VALID_FRACTION: &str = "panodepth_sgm_valid_fraction";
pub const PROVIDER_INFO: &str = "panodepth_execution_provider_info";
pub const MODEL_INFO: &str = "panodepth_model_info";
pub const CONNECTIONS_OPEN: &str = "panodepth_connections_open";
pub const ACCEPT_FAILURES_TOTAL: &str = "panodepth_accept_failures_total";
pub const CONNECTIONS_IDLE_CLOSED_TOTAL: &str = "panodepth_connections_idle_closed_total";
pub const SGM_WORKSPACE_BYTES: &str = "panodepth_sgm_workspace_bytes";
pub const SGM_KERNEL_MISMATCH_TOTAL: &str = "panodepth_sgm_kernel_mismatch_total";

/// Installs the global recorder and serves `/metrics` on `addr` (on the current runtime).
///
/// # Errors
/// The address cannot be bound, or a recorder is already installed in this process.
pub fn install(addr: SocketAddr) -> anyhow::Result<()> {
    const SECONDS: &[f64] = &[0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0];
    PrometheusBuilder::new()
        .with_http_listener(addr)
        .set_buckets_for_metric(Matcher::Suffix("_seconds".into()), SECONDS)?
        .set_buckets_for_metric(Matcher::Full(BATCH_SIZE.into()), &[1.0, 2.0, 4.0, 8.0, 16.0, 32.0])?
        .set_buckets_for_metric(Matcher::Full(SGM_VALID_FRACTION.into()), &[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])?
        .install()
        .with_context(|| format!("starting the metrics endpoint on {addr}"))
}

/// Help texts (shown by the exporter as `# HELP`).
pub fn describe() {
    describe_counter!(REQUESTS_TOTAL, "Finished gRPC calls by method and status code.");
    describe_counter!(STREAM_FRAMES_TOTAL, "Frames answered on EstimateStream by status code.");
    describe_gauge!(IN_FLIGHT, "Requests admitted and not yet finished (computing or queued).");
    describe_histogram!(QUEUE_WAIT_SECONDS, metrics::Unit::Seconds, "Time an admitted request waited for a worker.");
    describe_histogram!(STAGE_SECONDS, metrics::Unit::Seconds, "Wall time per pipeline stage.");
    describe_histogram!(REQUEST_SECONDS, metrics::Unit::Seconds, "Handler wall time per call.");
    describe_histogram!(BATCH_SIZE, "Requests per network (ONNX Runtime) call.");
    describe_histogram!(SGM_VALID_FRACTION, "Fraction of pixels SGM marked valid, per request.");
    describe_gauge!(PROVIDER_INFO, "Execution provider the network runs on (value 1).");
    describe_gauge!(MODEL_INFO, "The model being served (value 1).");
    describe_gauge!(CONNECTIONS_OPEN, "Client connections open (TCP and Unix socket).");
    describe_counter!(ACCEPT_FAILURES_TOTAL, "Failed accept calls (each followed by a back-off).");
    describe_counter!(CONNECTIONS_IDLE_CLOSED_TOTAL, "Connections closed after --idle-timeout-s without a call.");
    describe_gauge!(SGM_WORKSPACE_BYTES, "Bytes of SGM workspace kept between requests (within --sgm-workspace-budget).");
    describe_counter!(
        crate::coverage::COVERAGE_LOW_METRIC,
        "Requests whose SGM valid fraction fell below half its recent usual level (the rig may have moved)."
    );
    describe_counter!(crate::pipeline::UNANCHORED_METRIC, "Fused requests SGM could not anchor (answered at the network's training scale).");
    describe_counter!(SGM_KERNEL_MISMATCH_TOTAL, "Start-up checks where this CPU's SGM kernels disagreed with the portable ones (SGM then runs the portable kernels).");
}

/// Runs the SGM kernels' start-up check (`panocore::sgm::kernel_check`, which logs a mismatch)
/// and counts a mismatch.
pub fn sgm_kernel_check() {
    let check = panocore::sgm::kernel_check();
    counter!(SGM_KERNEL_MISMATCH_TOTAL).increment(u64::from(check.mismatch.is_some()));
    tracing::info!(detected = ?check.detected, running = ?check.isa, "SGM kernel check");
}

pub fn model_loaded(engine: &Engine) {
    let c = engine.contract();
    gauge!(PROVIDER_INFO, "provider" => engine.provider().name()).set(1.0);
    gauge!(MODEL_INFO, "name" => c.model_name.clone(), "version" => c.model_version.clone(),
        "native_width" => c.native_width.to_string(), "native_height" => c.native_height.to_string())
    .set(1.0);
}

pub fn call_finished(method: &'static str, code: tonic::Code, seconds: f64) {
    counter!(REQUESTS_TOTAL, "method" => method, "code" => code_name(code)).increment(1);
    histogram!(REQUEST_SECONDS, "method" => method).record(seconds);
}

pub fn frame_finished(code: tonic::Code) {
    counter!(STREAM_FRAMES_TOTAL, "code" => code_name(code)).increment(1);
}

pub fn connection_opened() {
    gauge!(CONNECTIONS_OPEN).increment(1.0);
}

pub fn connection_closed() {
    gauge!(CONNECTIONS_OPEN).decrement(1.0);
}

pub fn sgm_workspace(bytes: usize) {
    gauge!(SGM_WORKSPACE_BYTES).set(bytes as f64);
}

pub fn connection_idle_closed() {
    counter!(CONNECTIONS_IDLE_CLOSED_TOTAL).increment(1);
}

pub fn accept_failed() {
    counter!(ACCEPT_FAILURES_TOTAL).increment(1);
}

pub fn in_flight(n: usize) {
    gauge!(IN_FLIGHT).set(n as f64);
}

pub fn queue_wait(seconds: f64) {
    histogram!(QUEUE_WAIT_SECONDS).record(seconds);
}

pub fn stages(decode_ms: f64, t: &StageTimings, ran_network: bool, ran_sgm: bool, encode_ms: f64, total_ms: f64) {
    let stage = |name: &'static str, ms: f64| histogram!(STAGE_SECONDS, "stage" => name).record(ms / 1e3);
    stage("decode", decode_ms);
    if ran_network {
        stage("network", t.network_ms);
    }
    if ran_sgm {
        stage("sgm", t.sgm_ms);
    }
    stage("fusion", t.fusion_ms);
    stage("encode", encode_ms);
    stage("total", total_ms);
}

pub fn sgm_valid_fraction(fraction: f32) {
    histogram!(SGM_VALID_FRACTION).record(f64::from(fraction));
}

/// Upper-case gRPC code names, as grpcurl and the gRPC spec print them.
pub fn code_name(code: tonic::Code) -> &'static str {
    use tonic::Code::*;
    match code {
        Ok => "OK",
        Cancelled => "CANCELLED",
        Unknown => "UNKNOWN",
        InvalidArgument => "INVALID_ARGUMENT",
        DeadlineExceeded => "DEADLINE_EXCEEDED",
        NotFound => "NOT_FOUND",
        AlreadyExists => "ALREADY_EXISTS",
        PermissionDenied => "PERMISSION_DENIED",
        ResourceExhausted => "RESOURCE_EXHAUSTED",
        FailedPrecondition => "FAILED_PRECONDITION",
        Aborted => "ABORTED",
        OutOfRange => "OUT_OF_RANGE",
        Unimplemented => "UNIMPLEMENTED",
        Internal => "INTERNAL",
        Unavailable => "UNAVAILABLE",
        DataLoss => "DATA_LOSS",
        Unauthenticated => "UNAUTHENTICATED",
    }
}
