//! The `panodepth.v1.DepthEstimation` service.
//!
//! Every call follows the same path: check the request (sizes from headers, rig, limits — cheap,
//! on the executor) → admit it or refuse at once (`RESOURCE_EXHAUSTED`) → wait for a worker slot
//! (async, no thread held) → decode, run the pipeline and encode on one of the **compute
//! threads**, one per worker slot (the pipeline drives ONNX Runtime there and SGM on its own rayon
//! pool) → answer. Work whose caller left or whose deadline passed is skipped at the next stage
//! boundary.
//!
//! Why fixed compute threads rather than tokio's `spawn_blocking`: the blocking pool handed
//! consecutive requests to whichever of its threads was idle, two of them in turn at
//! concurrency 1, and the scheduler then often woke the SGM thread on the same core as the thread
//! driving the network: about one request in six ran its SGM ~8 ms (25 %) slower. With one
//! long-lived thread per slot the two threads keep to their own cores, as in-process.

use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use futures::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};
use tracing::Instrument;

use super::config::ServeArgs;
use super::convert::{self, CheckedRequest, RigDefaults};
use super::edge::CallEdge;
use super::error::ServiceError;
use super::limits::{self, Limits};
use super::metrics;
use super::proto;
use anyhow::Context;
use panocore::pair::StereoPair;
use panocore::rig::{Rig, RigFile};

use crate::cancel::Cancel;
use crate::pipeline::{Estimate, Mode, Pipeline};

/// What all calls share.
pub struct ServiceState {
    pipeline: OnceLock<Arc<Pipeline>>,
    limits: Limits,
    /// One thread per worker slot (`--sessions` × `--batch-max`): a request holding a slot never
    /// waits here.
    compute_threads: rayon::ThreadPool,
    draining: AtomicBool,
    next_id: AtomicU64,
    max_pixels: usize,
    /// The top camera's rotation and the baseline's direction for requests that give none (`--rig`).
    rig_defaults: RigDefaults,
    max_message_bytes: usize,
    max_request_memory: u64,
    stream_window: usize,
    stream_frame_timeout: Option<Duration>,
    info_limits: proto::Limits,
}

impl ServiceState {
    /// # Errors
    /// The compute threads could not be started.
    pub fn new(args: &ServeArgs) -> anyhow::Result<Self> {
        let compute_threads = rayon::ThreadPoolBuilder::new()
            .num_threads(args.workers())
            .thread_name(|i| format!("compute-{i}"))
            // A panic in a request is answered as INTERNAL (the dropped sender), not an abort.
            .panic_handler(|panic| {
                let what = panic.downcast_ref::<&str>().copied().or_else(|| panic.downcast_ref::<String>().map(String::as_str));
                tracing::error!(panic = what.unwrap_or("(not a string)"), "a request's computation panicked");
            })
            .build()?;
        // The file's baseline is the rig's, but each request brings its own: only the orientation
        // and the baseline's direction are defaults.
        let rig_defaults = match &args.rig {
            Some(path) => RigDefaults::of(&RigFile::read(path)?.rig(Rig::DEFAULT_MIN_DEPTH_M).with_context(|| format!("--rig {}", path.display()))?),
            None => RigDefaults::ALIGNED,
        };
        Ok(Self {
            rig_defaults,
            pipeline: OnceLock::new(),
            limits: Limits::new(args.max_in_flight, args.workers()),
            compute_threads,
            draining: AtomicBool::new(false),
            next_id: AtomicU64::new(1),
            max_pixels: args.max_pixels,
            max_message_bytes: args.max_message_bytes,
            max_request_memory: args.max_request_memory,
            stream_window: args.stream_window,
            stream_frame_timeout: (args.stream_frame_timeout_ms > 0).then(|| Duration::from_millis(args.stream_frame_timeout_ms)),
            info_limits: proto::Limits {
                max_pixels: args.max_pixels as u64,
                max_message_bytes: args.max_message_bytes as u64,
                max_in_flight: args.max_in_flight as u32,
                batch_max: args.batch_max as u32,
                batch_wait_ms: args.batch_wait_ms as u32,
                stream_frame_timeout_ms: args.stream_frame_timeout_ms as u32,
            },
        })
    }

    pub fn set_pipeline(&self, pipeline: Pipeline) {
        if self.pipeline.set(Arc::new(pipeline)).is_err() {
            tracing::warn!("pipeline set twice; keeping the first");
        }
    }

    pub fn start_draining(&self) {
        self.draining.store(true, Ordering::Relaxed);
    }

    pub fn in_flight(&self) -> usize {
        self.limits.in_flight()
    }

    fn pipeline(&self) -> Result<Arc<Pipeline>, ServiceError> {
        if self.draining.load(Ordering::Relaxed) {
            return Err(ServiceError::Unavailable("the server is shutting down: retry on another instance".into()));
        }
        self.pipeline
            .get()
            .cloned()
            .ok_or_else(|| ServiceError::Unavailable("the model is still loading (health is NOT_SERVING): retry shortly".into()))
    }

    /// One request, from proto to proto.
    async fn estimate_one(
        self: &Arc<Self>,
        req: proto::EstimateRequest,
        deadline: Option<Instant>,
    ) -> Result<proto::EstimateResponse, ServiceError> {
        let pipeline = self.pipeline()?;
        let mut req = req;
        // Checked before it names the request's log span: the id is the one client text the log
        // carries verbatim.
        convert::check_request_id(&req.request_id).inspect_err(|e| tracing::info!(error = %e, "rejected"))?;
        if req.request_id.is_empty() {
            req.request_id = format!("srv-{}", self.next_id.fetch_add(1, Ordering::Relaxed));
        }
        let span = tracing::info_span!("request", request_id = %req.request_id);
        let checked = convert::check_request(req, self.max_pixels, self.rig_defaults)
            .and_then(|checked| convert::check_request_memory(&checked, self.max_request_memory).map(|()| checked))
            .inspect_err(|e| {
                tracing::info!(parent: &span, error = %convert::escape_for_log(&e.to_string()), "rejected");
            })?;
        let admission = self.limits.admit()?;
        metrics::in_flight(self.limits.in_flight());

        let t_queue = Instant::now();
        let worker = self.limits.worker().instrument(span.clone()).await;
        let queue_ms = t_queue.elapsed().as_secs_f64() * 1e3;
        metrics::queue_wait(queue_ms / 1e3);
        if deadline.is_some_and(|d| Instant::now() >= d) {
            return Err(ServiceError::DeadlineExceeded(format!(
                "the deadline passed while the request waited {queue_ms:.0} ms for a worker; it was not computed"
            )));
        }

        let (cancel, guard) = Cancel::on_drop(deadline);
        let state = self.clone();
        let (answer, answered) = tokio::sync::oneshot::channel();
        self.compute_threads.spawn(move || {
            let _slots = (admission, worker);
            let _enter = span.enter();
            let result = compute(&pipeline, checked, state.max_pixels, &cancel, queue_ms);
            drop(_slots);
            metrics::in_flight(state.limits.in_flight());
            metrics::sgm_workspace(pipeline.idle_sgm_workspace_bytes());
            // The caller may have left; its answer is then dropped here.
            let _ = answer.send(result);
        });
        let result = answered.await.map_err(|_| ServiceError::Internal("the request's computation failed (panicked): see the server's log".into()))?;
        guard.disarm();
        result
    }
}

/// The blocking part: decode, pipeline, encode.
fn compute(
    pipeline: &Pipeline,
    req: CheckedRequest,
    max_pixels: usize,
    cancel: &Cancel,
    queue_ms: f64,
) -> Result<proto::EstimateResponse, ServiceError> {
    let t_all = Instant::now();
    cancel.check("decoding")?;
    let top = convert::decode(&req.top, max_pixels)?;
    let bottom = convert::decode(&req.bottom, max_pixels)?;
    let decode_ms = t_all.elapsed().as_secs_f64() * 1e3;
    cancel.check("the pipeline")?;
    let est = pipeline.estimate_cancellable(StereoPair::new(&top, &bottom).map_err(crate::pipeline::Error::from)?, &req.rig, req.mode, cancel)?;

    let t_encode = Instant::now();
    let model_version = pipeline.engine().contract().model_version.clone();
    let mut response = convert::response(req.request_id, &est, req.outputs, model_version);
    let encode_ms = t_encode.elapsed().as_secs_f64() * 1e3;
    let total_ms = t_all.elapsed().as_secs_f64() * 1e3;
    response.timings = Some(convert::timings(&est.timings, decode_ms, queue_ms, encode_ms, total_ms));
    record_estimate(&est, req.mode, decode_ms, encode_ms, total_ms, queue_ms);
    Ok(response)
}

/// The metrics and log lines of one computed request.
fn record_estimate(est: &Estimate, mode: Mode, decode_ms: f64, encode_ms: f64, total_ms: f64, queue_ms: f64) {
    let t = est.timings;
    let (ran_network, ran_sgm) = (mode != Mode::Sgm, mode != Mode::Network);
    metrics::stages(decode_ms, &t, ran_network, ran_sgm, encode_ms, total_ms);
    if ran_sgm {
        metrics::sgm_valid_fraction(est.sgm_valid_fraction);
    }
    tracing::info!(decode_ms, network_ms = t.network_ms, sgm_ms = t.sgm_ms, fusion_ms = t.fusion_ms, encode_ms, total_ms, queue_ms,
        sgm_valid_fraction = est.sgm_valid_fraction, "estimated");
    if est.coverage.low {
        tracing::warn!(sgm_valid_fraction = est.sgm_valid_fraction, usual = est.coverage.usual,
            "SGM found far fewer pixels than usual: the rig may have moved (recalibrate with panodepth calibrate)");
    }
}

/// Records a call's outcome when it ends — also when the handler is dropped before it answers:
/// DEADLINE_EXCEEDED when the call's deadline passed (the edge answered it so), else CANCELLED
/// (the client left).
struct CallRecord {
    method: &'static str,
    start: Instant,
    code: Option<tonic::Code>,
    deadline: Option<Instant>,
    edge: Option<CallEdge>,
}

impl CallRecord {
    fn new<T>(method: &'static str, request: &Request<T>) -> Self {
        let start = Instant::now();
        let edge = request.extensions().get::<CallEdge>().cloned();
        if let Some(edge) = &edge {
            edge.mark_recorded();
        }
        Self { method, start, code: None, deadline: limits::deadline(request.metadata(), start), edge }
    }
}

impl Drop for CallRecord {
    fn drop(&mut self) {
        let code = self.code.unwrap_or_else(|| {
            let timed_out = self.edge.as_ref().is_some_and(CallEdge::timed_out) || self.deadline.is_some_and(|d| Instant::now() >= d);
            if timed_out { tonic::Code::DeadlineExceeded } else { tonic::Code::Cancelled }
        });
        metrics::call_finished(self.method, code, self.start.elapsed().as_secs_f64());
    }
}

/// The answers of one `EstimateStream` call, recording the call when they end: OK when the client
/// closed its side and every answer went out, the status that ended the stream when one did (a
/// frame that could not be decoded), CANCELLED/DEADLINE_EXCEEDED when the stream was dropped
/// (client gone).
struct RecordedStream<S> {
    inner: S,
    record: Option<CallRecord>,
}

impl<S: Stream<Item = Result<proto::EstimateResponse, Status>> + Unpin> Stream for RecordedStream<S> {
    type Item = S::Item;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut std::task::Context<'_>) -> std::task::Poll<Option<Self::Item>> {
        let next = std::task::ready!(self.inner.poll_next_unpin(cx));
        let ended = match &next {
            None => Some(tonic::Code::Ok),
            Some(Err(status)) => Some(status.code()),
            Some(Ok(_)) => None,
        };
        if let Some(code) = ended
            && let Some(mut record) = self.record.take()
        {
            record.code = Some(code);
        }
        std::task::Poll::Ready(next)
    }
}

/// The tonic service object.
pub struct DepthService {
    state: Arc<ServiceState>,
}

impl DepthService {
    pub fn new(state: Arc<ServiceState>) -> Self {
        Self { state }
    }
}

type ResponseStream = Pin<Box<dyn Stream<Item = Result<proto::EstimateResponse, Status>> + Send>>;

#[tonic::async_trait]
impl proto::depth_estimation_server::DepthEstimation for DepthService {
    async fn estimate(&self, request: Request<proto::EstimateRequest>) -> Result<Response<proto::EstimateResponse>, Status> {
        let mut record = CallRecord::new("Estimate", &request);
        let deadline = record.deadline;
        let result = self.state.estimate_one(request.into_inner(), deadline).await;
        record.code = Some(result.as_ref().map_or_else(ServiceError::code, |_| tonic::Code::Ok));
        result.map(Response::new).map_err(Status::from)
    }

    type EstimateStreamStream = ResponseStream;

    async fn estimate_stream(
        &self,
        request: Request<Streaming<proto::EstimateRequest>>,
    ) -> Result<Response<Self::EstimateStreamStream>, Status> {
        let mut record = CallRecord::new("EstimateStream", &request);
        let state = self.state.clone();
        if let Err(err) = state.pipeline() {
            record.code = Some(err.code());
            return Err(err.into());
        }
        let window = state.stream_window;
        let frame_timeout = state.stream_frame_timeout;
        let limit = state.max_message_bytes;
        let frames = request.into_inner().map(move |message| {
            let state = state.clone();
            async move {
                // A frame that cannot be decoded (over --max-message-bytes, not a valid message)
                // ends the stream with its status: tonic's decoder stops at the first such frame,
                // since the frames after an unread one cannot be found in the byte stream.
                let req = message.map_err(|status| {
                    let status = super::edge::rewrite_status(status, limit);
                    metrics::frame_finished(status.code());
                    status
                })?;
                // An invalid id is not echoed back (it may be up to --max-message-bytes long).
                let request_id = if convert::check_request_id(&req.request_id).is_ok() { req.request_id.clone() } else { String::new() };
                let work = state.estimate_one(req, frame_timeout.map(|t| Instant::now() + t));
                let result = match frame_timeout {
                    Some(limit) => tokio::time::timeout(limit, work).await.unwrap_or_else(|_| {
                        Err(ServiceError::DeadlineExceeded(format!(
                            "frame not done within the per-frame deadline of {} ms (--stream-frame-timeout-ms)",
                            limit.as_millis()
                        )))
                    }),
                    None => work.await,
                };
                Ok(match result {
                    Ok(response) => {
                        metrics::frame_finished(tonic::Code::Ok);
                        response
                    }
                    Err(err) => {
                        metrics::frame_finished(err.code());
                        proto::EstimateResponse {
                            request_id,
                            error: Some(proto::FrameError { code: err.code() as i32, message: err.to_string() }),
                            ..Default::default()
                        }
                    }
                })
            }
        });
        // `buffered` computes up to `window` frames ahead and yields answers in arrival order.
        let ordered = frames.buffered(window);
        // The call is recorded when the response stream ends (or is dropped with the connection).
        Ok(Response::new(Box::pin(RecordedStream { inner: Box::pin(ordered), record: Some(record) })))
    }

    async fn get_model_info(&self, request: Request<proto::GetModelInfoRequest>) -> Result<Response<proto::ModelInfo>, Status> {
        let mut record = CallRecord::new("GetModelInfo", &request);
        let pipeline = self.state.pipeline().inspect_err(|e| record.code = Some(e.code())).map_err(Status::from)?;
        let engine = pipeline.engine();
        let c = engine.contract();
        record.code = Some(tonic::Code::Ok);
        Ok(Response::new(proto::ModelInfo {
            model_name: c.model_name.clone(),
            model_version: c.model_version.clone(),
            native_width: c.native_width as u32,
            native_height: c.native_height as u32,
            execution_provider: engine.provider().name().to_owned(),
            training_baseline_m: c.training_baseline_m,
            limits: Some(self.state.info_limits.clone()),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        serve: ServeArgs,
    }

    /// One compute thread per worker slot, so an admitted request never queues for a thread, and
    /// a request runs on one of them (not on tokio's blocking pool).
    #[test]
    fn one_compute_thread_per_worker_slot() {
        let cli = Cli::parse_from(["serve", "--sessions", "2", "--batch-max", "3"]);
        let state = ServiceState::new(&cli.serve).unwrap();
        assert_eq!(state.compute_threads.current_num_threads(), 6);
        let name = state.compute_threads.install(|| std::thread::current().name().map(str::to_owned));
        assert!(name.as_deref().is_some_and(|n| n.starts_with("compute-")), "ran on {name:?}");
    }

    /// `serve` and the library's pipeline keep the same workspace budget by default.
    #[test]
    fn the_default_workspace_budget_is_the_pipelines() {
        let cli = Cli::parse_from(["serve"]);
        assert_eq!(cli.serve.sgm_workspace_budget, crate::pipeline::DEFAULT_SGM_WORKSPACE_BUDGET as u64);
    }
}
