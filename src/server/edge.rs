//! The edge of the `DepthEstimation` service: what happens to a call before (and around) its
//! handler. A wrapper around the generated server that
//!
//! * checks the bearer token (`--auth-token-file`) first, in constant time: `UNAUTHENTICATED`;
//! * answers a call whose `grpc-timeout` passes as `DEADLINE_EXCEEDED`. tonic's own timeout
//!   (outside every service) answers `CANCELLED "Timeout expired"`, which tells the client the
//!   opposite of what happened; this one fires first, a little before it (see [`DEADLINE_MARGIN`]);
//! * rewrites tonic's `OUT_OF_RANGE` for a message over `--max-message-bytes` into
//!   `INVALID_ARGUMENT` saying what to change, so that every request-validation failure shares one
//!   code. tonic enforces the limit from the length prefix, before the body is buffered — which is
//!   what protects memory — and before any handler runs;
//! * counts every call that the handler never recorded (refused here, or by tonic's decoding
//!   before the handler ran: oversized or malformed messages) under its real code in
//!   `panodepth_requests_total`. The handler marks its calls through the [`CallEdge`] extension.

use std::convert::Infallible;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use subtle::ConstantTimeEq;
use tonic::body::Body;
use tonic::codegen::http::{self, HeaderValue};
use tonic::codegen::{BoxFuture, Context, Poll, Service};
use tonic::server::NamedService;

use super::{limits, metrics};

/// How much earlier than the client's deadline this layer answers DEADLINE_EXCEEDED. tonic's
/// timeout starts its clock a moment before this layer sees the call and wins a tie, and tokio's
/// timers round up to whole milliseconds: two milliseconds keep this answer first.
pub const DEADLINE_MARGIN: Duration = Duration::from_millis(2);

/// Shared by this layer and the call's handler (a request extension).
#[derive(Debug, Clone, Default)]
pub struct CallEdge(Arc<Flags>);

#[derive(Debug, Default)]
struct Flags {
    /// The handler recorded the call's outcome (this layer must not count it again).
    recorded: AtomicBool,
    /// This layer answered DEADLINE_EXCEEDED and dropped the handler.
    timed_out: AtomicBool,
}

impl CallEdge {
    /// The handler has counted the call.
    pub fn mark_recorded(&self) {
        self.0.recorded.store(true, Ordering::Relaxed);
    }
    /// Whether this layer ended the call at its deadline.
    pub fn timed_out(&self) -> bool {
        self.0.timed_out.load(Ordering::Relaxed)
    }
}

#[derive(Clone, Debug)]
pub struct Edge<S> {
    inner: S,
    limit_bytes: usize,
    token: Option<Arc<[u8]>>,
}

impl<S> Edge<S> {
    /// `token`: the bearer token every call must carry (`authorization: Bearer <token>`), if any.
    pub fn new(inner: S, limit_bytes: usize, token: Option<Arc<[u8]>>) -> Self {
        Self { inner, limit_bytes, token }
    }
}

impl<S: NamedService> NamedService for Edge<S> {
    const NAME: &'static str = S::NAME;
}

/// The method's name as a `'static` label (unknown paths share one label: they are unbounded).
fn method_label(path: &str) -> &'static str {
    match path.rsplit('/').next() {
        Some("Estimate") => "Estimate",
        Some("EstimateStream") => "EstimateStream",
        Some("GetModelInfo") => "GetModelInfo",
        _ => "unknown",
    }
}

/// Whether `authorization` carries exactly `Bearer <token>`; the comparison takes the same time
/// wherever the first wrong byte is (only the length can be learnt from timing).
fn authorised(headers: &http::HeaderMap, token: &[u8]) -> bool {
    let given = headers.get(http::header::AUTHORIZATION).map(HeaderValue::as_bytes).unwrap_or_default();
    let presented = given.strip_prefix(b"Bearer ").unwrap_or_default();
    bool::from(presented.ct_eq(token))
}

impl<S> Service<http::Request<Body>> for Edge<S>
where
    S: Service<http::Request<Body>, Response = http::Response<Body>, Error = Infallible>,
    S::Future: Send + 'static,
{
    type Response = http::Response<Body>;
    type Error = Infallible;
    type Future = BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut request: http::Request<Body>) -> Self::Future {
        let start = Instant::now();
        let method = method_label(request.uri().path());
        if let Some(token) = &self.token
            && !authorised(request.headers(), token)
        {
            metrics::call_finished(method, tonic::Code::Unauthenticated, start.elapsed().as_secs_f64());
            let status = tonic::Status::unauthenticated(
                "this server wants a bearer token: send the metadata `authorization: Bearer <token>` with the token \
                 in the server's --auth-token-file",
            );
            return Box::pin(async move { Ok(status.into_http()) });
        }
        let limit = self.limit_bytes;
        let timeout = request.headers().get("grpc-timeout").and_then(|v| limits::parse_timeout(v.to_str().ok()?));
        let deadline = timeout
            .and_then(|t| start.checked_add(t.saturating_sub(DEADLINE_MARGIN)))
            .map(tokio::time::Instant::from_std);
        let edge = CallEdge::default();
        request.extensions_mut().insert(edge.clone());
        let mut response = Box::pin(self.inner.call(request));
        Box::pin(async move {
            let answered = match deadline {
                None => response.await,
                Some(deadline) => match tokio::time::timeout_at(deadline, &mut response).await {
                    Ok(answered) => answered,
                    Err(_) => {
                        edge.0.timed_out.store(true, Ordering::Relaxed);
                        // Dropping the handler records the call (as DEADLINE_EXCEEDED, from the
                        // flag just set) and cancels its work at the next stage boundary.
                        drop(response);
                        let status = tonic::Status::deadline_exceeded(format!(
                            "the call's deadline ({} ms, grpc-timeout) passed before it was answered",
                            timeout.unwrap_or_default().as_millis()
                        ));
                        Ok(status.into_http())
                    }
                },
            };
            let mut answered = answered?;
            rewrite(answered.headers_mut(), limit);
            if !edge.0.recorded.load(Ordering::Relaxed)
                && let Some(code) = answered.headers().get("grpc-status").and_then(|v| v.to_str().ok()?.parse::<i32>().ok())
            {
                metrics::call_finished(method, tonic::Code::from_i32(code), start.elapsed().as_secs_f64());
            }
            Ok(answered)
        })
    }
}

/// The text of an over-limit message's status.
pub fn too_large_message(found: &str, limit: usize) -> String {
    format!(
        "the request message is {found} bytes, more than the server limit of {limit} bytes (--max-message-bytes): \
         send PNG/JPEG instead of raw pixels, smaller images, or raise the limit"
    )
}

/// tonic's over-limit status as INVALID_ARGUMENT naming the flag (streams see it as a message
/// error, unary calls as trailers-only headers, rewritten by [`Edge`]); other statuses unchanged.
pub fn rewrite_status(status: tonic::Status, limit: usize) -> tonic::Status {
    if status.code() == tonic::Code::OutOfRange && status.message().contains("decoded message length too large") {
        let found = status.message().split("found ").nth(1).and_then(|s| s.split(' ').next()).unwrap_or("?");
        return tonic::Status::invalid_argument(too_large_message(found, limit));
    }
    status
}

fn rewrite(headers: &mut http::HeaderMap, limit: usize) {
    let is_out_of_range = headers.get("grpc-status").is_some_and(|v| v == "11");
    let message = headers.get("grpc-message").and_then(|v| v.to_str().ok()).map(|m| m.replace("%20", " "));
    let Some(message) = message.filter(|m| is_out_of_range && m.contains("decoded message length too large")) else { return };
    let rewritten = rewrite_status(tonic::Status::out_of_range(message), limit);
    // grpc-message is percent-encoded; this text is printable ASCII apart from its spaces.
    if let Ok(value) = HeaderValue::from_str(&rewritten.message().replace(' ', "%20")) {
        headers.insert("grpc-status", HeaderValue::from_static("3"));
        headers.insert("grpc-message", value);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_token_must_match_exactly() {
        let mut headers = http::HeaderMap::new();
        assert!(!authorised(&headers, b"s3cret"));
        for (value, ok) in [("Bearer s3cret", true), ("Bearer s3cre", false), ("Bearer s3cret2", false), ("s3cret", false), ("Basic s3cret", false)] {
            headers.insert(http::header::AUTHORIZATION, HeaderValue::from_static(value));
            assert_eq!(authorised(&headers, b"s3cret"), ok, "{value}");
        }
    }

    #[test]
    fn over_limit_statuses_become_invalid_argument() {
        let s = rewrite_status(tonic::Status::out_of_range("Error, decoded message length too large: found 123 bytes, the limit is: 10 bytes"), 10);
        assert_eq!(s.code(), tonic::Code::InvalidArgument);
        assert!(s.message().contains("123 bytes") && s.message().contains("--max-message-bytes"), "{}", s.message());
        assert_eq!(rewrite_status(tonic::Status::out_of_range("other"), 10).code(), tonic::Code::OutOfRange);
    }
}
