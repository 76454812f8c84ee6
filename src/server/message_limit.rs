//! `--max-message-bytes` as `INVALID_ARGUMENT`.
//!
//! tonic enforces the limit while decoding — from the length prefix, before the body is
//! buffered, which is what protects memory — but answers `OUT_OF_RANGE` with a terse message, and
//! before any handler runs. This wrapper around the generated server rewrites exactly that
//! status (unary calls answer it as trailers-only headers) into `INVALID_ARGUMENT` saying what to
//! change, so all request-validation failures share one code.

use std::convert::Infallible;

use tonic::body::Body;
use tonic::codegen::http::{self, HeaderValue};
use tonic::codegen::{BoxFuture, Context, Poll, Service};
use tonic::server::NamedService;

#[derive(Clone, Debug)]
pub struct MessageLimit<S> {
    inner: S,
    limit_bytes: usize,
}

impl<S> MessageLimit<S> {
    pub fn new(inner: S, limit_bytes: usize) -> Self {
        Self { inner, limit_bytes }
    }
}

impl<S: NamedService> NamedService for MessageLimit<S> {
    const NAME: &'static str = S::NAME;
}

impl<S> Service<http::Request<Body>> for MessageLimit<S>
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

    fn call(&mut self, request: http::Request<Body>) -> Self::Future {
        let limit = self.limit_bytes;
        let response = self.inner.call(request);
        Box::pin(async move {
            let mut response = response.await?;
            rewrite(response.headers_mut(), limit);
            Ok(response)
        })
    }
}

fn rewrite(headers: &mut http::HeaderMap, limit: usize) {
    let is_out_of_range = headers.get("grpc-status").is_some_and(|v| v == "11");
    let message = headers.get("grpc-message").and_then(|v| v.to_str().ok()).map(|m| m.replace("%20", " "));
    let Some(message) = message.filter(|m| is_out_of_range && m.contains("decoded message length too large")) else { return };
    let found = message.split("found ").nth(1).and_then(|s| s.split(' ').next()).unwrap_or("?").to_owned();
    let text = format!(
        "the request message is {found} bytes, more than the server limit of {limit} bytes (--max-message-bytes): \
         send PNG/JPEG instead of raw pixels, smaller images, or raise the limit"
    );
    // grpc-message is percent-encoded; this text is printable ASCII apart from its spaces.
    if let Ok(value) = HeaderValue::from_str(&text.replace(' ', "%20")) {
        headers.insert("grpc-status", HeaderValue::from_static("3"));
        headers.insert("grpc-message", value);
    }
}
