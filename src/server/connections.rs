//! Accepting connections without letting clients exhaust the server.
//!
//! * **A cap** (`--max-connections`): a connection holds a permit from accept to close; with every
//!   permit taken the server stops calling `accept`, so further clients wait in the kernel's listen
//!   backlog (and time out there) instead of costing a descriptor and a task each.
//! * **Accept failures back off.** tonic's accept loop retries a failed `accept` at once, and
//!   `EMFILE` (no file descriptor left) fails again at once: the loop spun a core while the
//!   descriptors were taken. Here a failed accept waits (10 ms, doubling up to 1 s, reset by a
//!   success) and is logged at most once per 10 s with the number of failures in between.
//! * **A preface timeout** (`--handshake-timeout-s`): a connection that has not sent the 24 bytes
//!   of the HTTP/2 connection preface (or, with TLS, of its handshake) in that time is closed, so
//!   idle and half-open sockets do not hold permits. The TLS handshake itself is bounded by
//!   tonic's handshake timeout, set to the same value.
//! * **An idle timeout** (`--idle-timeout-s`): an established connection with no call open for that
//!   long is closed (its reads end), so clients that connect and then sit silent cannot keep
//!   permits for ever. Keepalive pings do not count as activity — a ping proves the peer is alive,
//!   not that it still wants the connection. Calls are counted per connection by [`CallTracker`],
//!   a layer that finds the connection's [`Activity`] in the request's extensions (tonic puts
//!   each connection's `connect_info` there) and holds it until the response body ends; a health
//!   Watch or a long stream therefore keeps its connection open however long it runs.

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use futures::Stream;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tonic::body::Body;
use tonic::codegen::http;
use tonic::transport::server::{Connected, TcpConnectInfo, UdsConnectInfo};

/// Bytes of the HTTP/2 client connection preface (RFC 9113 §3.4).
const PREFACE_BYTES: usize = 24;
const FIRST_BACKOFF: Duration = Duration::from_millis(10);
const MAX_BACKOFF: Duration = Duration::from_secs(1);
const LOG_EVERY: Duration = Duration::from_secs(10);

/// A listener the server accepts from (TCP or Unix socket).
pub trait Listener: Send + 'static {
    type Io: AsyncRead + AsyncWrite + Connected + Unpin + Send + 'static;
    fn poll_accept(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<Self::Io>>;
}

impl Listener for tokio::net::TcpListener {
    type Io = tokio::net::TcpStream;
    fn poll_accept(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<Self::Io>> {
        tokio::net::TcpListener::poll_accept(self, cx).map_ok(|(stream, _)| {
            // Replies go out at once: without TCP_NODELAY, Nagle's algorithm holds a reply's last
            // small frame until the client's delayed ACK.
            let _ = stream.set_nodelay(true);
            stream
        })
    }
}

impl Listener for tokio::net::UnixListener {
    type Io = tokio::net::UnixStream;
    fn poll_accept(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<Self::Io>> {
        tokio::net::UnixListener::poll_accept(self, cx).map_ok(|(stream, _)| stream)
    }
}

/// The limits every accepted connection is held to.
#[derive(Debug, Clone)]
pub struct ConnectionLimits {
    pub max_connections: usize,
    pub preface_timeout: Duration,
    /// `None`: connections without calls stay open.
    pub idle_timeout: Option<Duration>,
}

/// The accepted connections of `listener`, within `limits` (never yields an error: failures are
/// retried after a back-off, see the module docs).
pub fn incoming<L: Listener>(listener: L, limits: ConnectionLimits, permits: Arc<Semaphore>) -> impl Stream<Item = io::Result<Limited<L::Io>>> {
    /// The listener, the connection permits and limits, and the back-off after failed accepts.
    struct Acceptor<L> {
        listener: L,
        permits: Arc<Semaphore>,
        limits: ConnectionLimits,
        backoff: Duration,
        failures: u64,
        last_log: Option<Instant>,
    }
    let acceptor = Acceptor { listener, permits, limits, backoff: FIRST_BACKOFF, failures: 0, last_log: None };
    futures::stream::unfold(acceptor, |mut acceptor| async move {
        let permit = acceptor.permits.clone().acquire_owned().await.ok()?;
        loop {
            match std::future::poll_fn(|cx| acceptor.listener.poll_accept(cx)).await {
                Ok(io) => {
                    acceptor.backoff = FIRST_BACKOFF;
                    super::metrics::connection_opened();
                    return Some((Ok(Limited::new(io, permit, &acceptor.limits)), acceptor));
                }
                Err(err) => {
                    acceptor.failures += 1;
                    super::metrics::accept_failed();
                    if acceptor.last_log.is_none_or(|t| t.elapsed() >= LOG_EVERY) {
                        tracing::warn!(error = %err, failures = acceptor.failures, retry_ms = acceptor.backoff.as_millis() as u64,
                            "accepting a connection failed (out of file descriptors? see ulimit -n and --max-connections); backing off");
                        acceptor.last_log = Some(Instant::now());
                        acceptor.failures = 0;
                    }
                    tokio::time::sleep(acceptor.backoff).await;
                    acceptor.backoff = (acceptor.backoff * 2).min(MAX_BACKOFF);
                }
            }
        }
    })
}

/// The calls of one connection, shared by its [`Limited`] stream and the [`CallTracker`] layer.
#[derive(Debug, Clone)]
pub struct Activity(Arc<ActivityState>);

#[derive(Debug)]
struct ActivityState {
    /// Calls open on the connection (from the request to the end of its response body).
    open: AtomicUsize,
    /// When the last call ended, in milliseconds after `epoch`.
    last_end_ms: AtomicU64,
    epoch: Instant,
}

impl Activity {
    fn new() -> Self {
        Self(Arc::new(ActivityState { open: AtomicUsize::new(0), last_end_ms: AtomicU64::new(0), epoch: Instant::now() }))
    }

    /// When the connection became idle (no call open since), or `None` while a call is open.
    fn idle_since(&self) -> Option<Instant> {
        (self.0.open.load(Ordering::Acquire) == 0)
            .then(|| self.0.epoch + Duration::from_millis(self.0.last_end_ms.load(Ordering::Acquire)))
    }

    fn call_started(&self) -> CallGuard {
        self.0.open.fetch_add(1, Ordering::AcqRel);
        CallGuard(self.clone())
    }
}

/// One open call; its drop marks the end of the call.
#[derive(Debug)]
struct CallGuard(Activity);

impl Drop for CallGuard {
    fn drop(&mut self) {
        let state = &self.0.0;
        // The end time first: a reader that sees no call open also sees when the last one ended.
        state.last_end_ms.fetch_max(state.epoch.elapsed().as_millis() as u64, Ordering::AcqRel);
        state.open.fetch_sub(1, Ordering::AcqRel);
    }
}

/// What an accepted connection reports to tonic (which puts it into every request's extensions):
/// the transport's own info (a client's address) and the connection's [`Activity`].
#[derive(Debug, Clone)]
pub struct LimitedInfo<C> {
    pub transport: C,
    activity: Activity,
}

/// An accepted connection: holds its permit until it is closed, fails its reads once the preface
/// timeout passes before [`PREFACE_BYTES`] have arrived, and ends its reads once it has had no
/// call open for the idle timeout.
pub struct Limited<T> {
    inner: T,
    _permit: OwnedSemaphorePermit,
    read: usize,
    preface_deadline: Option<Pin<Box<tokio::time::Sleep>>>,
    activity: Activity,
    /// The idle timeout and its timer (`None`: connections without calls stay open).
    idle: Option<(Duration, Pin<Box<tokio::time::Sleep>>)>,
}

impl<T> Limited<T> {
    fn new(inner: T, permit: OwnedSemaphorePermit, limits: &ConnectionLimits) -> Self {
        Self {
            inner,
            _permit: permit,
            read: 0,
            preface_deadline: Some(Box::pin(tokio::time::sleep(limits.preface_timeout))),
            activity: Activity::new(),
            idle: limits.idle_timeout.map(|t| (t, Box::pin(tokio::time::sleep(t)))),
        }
    }

    /// Whether the idle timeout has passed with no call open. Otherwise the deadline is moved to
    /// the earliest moment it could pass, and its timer registered with `cx`: the connection's
    /// task is woken then and reads again.
    fn idle_expired(&mut self, cx: &mut Context<'_>) -> bool {
        let Some((timeout, deadline)) = self.idle.as_mut() else { return false };
        let timeout = *timeout;
        loop {
            if deadline.as_mut().poll(cx).is_pending() {
                return false;
            }
            let next = match self.activity.idle_since() {
                Some(since) if since + timeout <= Instant::now() => return true,
                Some(since) => since + timeout,
                // A call is open: look again a timeout from now (it may have ended by then).
                None => Instant::now() + timeout,
            };
            deadline.as_mut().reset(next.into());
        }
    }
}

impl<T> Drop for Limited<T> {
    fn drop(&mut self) {
        super::metrics::connection_closed();
    }
}

impl<T: Connected> Connected for Limited<T> {
    type ConnectInfo = LimitedInfo<T::ConnectInfo>;
    fn connect_info(&self) -> Self::ConnectInfo {
        LimitedInfo { transport: self.inner.connect_info(), activity: self.activity.clone() }
    }
}

impl<T: AsyncRead + Unpin> AsyncRead for Limited<T> {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        if self.idle_expired(cx) {
            // End of stream: the HTTP/2 connection ends as if the client had closed it. No call is
            // open, so nothing is cut short.
            super::metrics::connection_idle_closed();
            return Poll::Ready(Ok(()));
        }
        let before = buf.filled().len();
        let polled = Pin::new(&mut self.inner).poll_read(cx, buf);
        if let Poll::Ready(Ok(())) = polled {
            self.read += buf.filled().len() - before;
        }
        if self.read >= PREFACE_BYTES {
            self.preface_deadline = None;
        } else if let Some(deadline) = self.preface_deadline.as_mut()
            && deadline.as_mut().poll(cx).is_ready()
        {
            return Poll::Ready(Err(io::Error::new(io::ErrorKind::TimedOut, "no HTTP/2 preface within --handshake-timeout-s")));
        }
        polled
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for Limited<T> {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
    fn poll_write_vectored(mut self: Pin<&mut Self>, cx: &mut Context<'_>, bufs: &[io::IoSlice<'_>]) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
}

/// The layer (`Server::layer`) that counts each connection's open calls for the idle timeout: a
/// call counts from its request until its response body is dropped (a stream's end).
#[derive(Debug, Clone, Copy, Default)]
pub struct CallTracker;

impl<S> tower::Layer<S> for CallTracker {
    type Service = Tracked<S>;
    fn layer(&self, inner: S) -> Self::Service {
        Tracked(inner)
    }
}

#[derive(Debug, Clone)]
pub struct Tracked<S>(S);

/// The connection's activity from the request's extensions (TCP or Unix socket; under TLS tonic
/// inserts the inner connection's info as well).
fn activity_of<B>(request: &http::Request<B>) -> Option<&Activity> {
    let ext = request.extensions();
    ext.get::<LimitedInfo<TcpConnectInfo>>()
        .map(|i| &i.activity)
        .or_else(|| ext.get::<LimitedInfo<UdsConnectInfo>>().map(|i| &i.activity))
}

impl<S, ReqBody> tower::Service<http::Request<ReqBody>> for Tracked<S>
where
    S: tower::Service<http::Request<ReqBody>, Response = http::Response<Body>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<Body>;
    type Error = S::Error;
    type Future = futures::future::BoxFuture<'static, Result<Self::Response, Self::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.0.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<ReqBody>) -> Self::Future {
        let guard = activity_of(&request).map(Activity::call_started);
        let response = self.0.call(request);
        Box::pin(async move {
            let response = response.await?;
            Ok(match guard {
                Some(guard) => response.map(|body| Body::new(GuardedBody { inner: body, _guard: guard })),
                None => response,
            })
        })
    }
}

/// A response body that holds its call's [`CallGuard`] until it is dropped.
struct GuardedBody {
    inner: Body,
    _guard: CallGuard,
}

impl http_body::Body for GuardedBody {
    type Data = bytes::Bytes;
    type Error = tonic::Status;
    fn poll_frame(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<http_body::Frame<Self::Data>, Self::Error>>> {
        Pin::new(&mut self.inner).poll_frame(cx)
    }
    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }
    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_connection_is_idle_only_with_no_call_open_and_since_the_last_one_ended() {
        let activity = Activity::new();
        let idle_at_start = activity.idle_since().expect("idle before any call");
        let first = activity.call_started();
        let second = activity.call_started();
        assert!(activity.idle_since().is_none(), "two calls open");
        std::thread::sleep(Duration::from_millis(5));
        drop(first);
        assert!(activity.idle_since().is_none(), "one call still open");
        drop(second);
        let since = activity.idle_since().expect("idle once both calls ended");
        assert!(since >= idle_at_start + Duration::from_millis(5), "idle since the last call ended, not since the start");
    }

    #[test]
    fn the_activity_is_found_for_tcp_and_unix_connections() {
        let activity = Activity::new();
        let tcp = LimitedInfo { transport: TcpConnectInfo { local_addr: None, remote_addr: None }, activity: activity.clone() };
        let mut request = http::Request::new(());
        assert!(activity_of(&request).is_none());
        request.extensions_mut().insert(tcp);
        let _call = activity_of(&request).expect("tcp").call_started();
        assert!(activity.idle_since().is_none(), "the call was counted on the connection's activity");
        let unix = LimitedInfo { transport: UdsConnectInfo { peer_addr: None, peer_cred: None }, activity: Activity::new() };
        let mut request = http::Request::new(());
        request.extensions_mut().insert(unix);
        assert!(activity_of(&request).is_some(), "unix");
    }
}
