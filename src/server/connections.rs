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

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use futures::Stream;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tonic::transport::server::Connected;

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
}

/// The accepted connections of `listener`, within `limits` (never yields an error: failures are
/// retried after a back-off, see the module docs).
pub fn incoming<L: Listener>(listener: L, limits: ConnectionLimits, permits: Arc<Semaphore>) -> impl Stream<Item = io::Result<Limited<L::Io>>> {
    struct State<L> {
        listener: L,
        permits: Arc<Semaphore>,
        limits: ConnectionLimits,
        backoff: Duration,
        failures: u64,
        last_log: Option<Instant>,
    }
    let state = State { listener, permits, limits, backoff: FIRST_BACKOFF, failures: 0, last_log: None };
    futures::stream::unfold(state, |mut st| async move {
        let permit = st.permits.clone().acquire_owned().await.ok()?;
        loop {
            match std::future::poll_fn(|cx| st.listener.poll_accept(cx)).await {
                Ok(io) => {
                    st.backoff = FIRST_BACKOFF;
                    super::metrics::connection_opened();
                    return Some((Ok(Limited::new(io, permit, st.limits.preface_timeout)), st));
                }
                Err(err) => {
                    st.failures += 1;
                    super::metrics::accept_failed();
                    if st.last_log.is_none_or(|t| t.elapsed() >= LOG_EVERY) {
                        tracing::warn!(error = %err, failures = st.failures, retry_ms = st.backoff.as_millis() as u64,
                            "accepting a connection failed (out of file descriptors? see ulimit -n and --max-connections); backing off");
                        st.last_log = Some(Instant::now());
                        st.failures = 0;
                    }
                    tokio::time::sleep(st.backoff).await;
                    st.backoff = (st.backoff * 2).min(MAX_BACKOFF);
                }
            }
        }
    })
}

/// An accepted connection: holds its permit until it is closed, and fails its reads once the
/// preface timeout passes before [`PREFACE_BYTES`] have arrived.
pub struct Limited<T> {
    inner: T,
    _permit: OwnedSemaphorePermit,
    read: usize,
    preface_deadline: Option<Pin<Box<tokio::time::Sleep>>>,
}

impl<T> Limited<T> {
    fn new(inner: T, permit: OwnedSemaphorePermit, preface_timeout: Duration) -> Self {
        Self { inner, _permit: permit, read: 0, preface_deadline: Some(Box::pin(tokio::time::sleep(preface_timeout))) }
    }
}

impl<T> Drop for Limited<T> {
    fn drop(&mut self) {
        super::metrics::connection_closed();
    }
}

impl<T: Connected> Connected for Limited<T> {
    type ConnectInfo = T::ConnectInfo;
    fn connect_info(&self) -> Self::ConnectInfo {
        self.inner.connect_info()
    }
}

impl<T: AsyncRead + Unpin> AsyncRead for Limited<T> {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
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
