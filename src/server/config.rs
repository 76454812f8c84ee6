//! Configuration of `panodepth serve`: every option is a flag and a `PANODEPTH_*` environment
//! variable (flags win), validated once at start-up. Names carry their unit.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::bail;

use crate::inference::Device;

// Flags only with the `clap` feature (the binary's), and in this crate's unit tests, which build
// a server's state from parsed flags so that they get `serve`'s defaults.
#[derive(Debug, Clone)]
#[cfg_attr(any(test, feature = "clap"), derive(clap::Args))]
pub struct ServeArgs {
    /// gRPC listen address (port 0 picks a free port; the chosen address is logged).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_LISTEN", default_value = "127.0.0.1:50051"))]
    pub listen: SocketAddr,
    /// Also serve on this Unix domain socket, for clients on the same machine (they connect with
    /// `--server unix:PATH`): no TCP/IP stack between robot and server. A stale socket file left by
    /// a server that is gone is replaced; one that a live server answers on is an error.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_LISTEN_UNIX"))]
    pub listen_unix: Option<PathBuf>,
    /// Prometheus scrape endpoint (`/metrics`).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_METRICS_LISTEN", default_value = "127.0.0.1:9090"))]
    pub metrics_listen: Option<SocketAddr>,
    /// ONNX model exported by `panodepth-train export`.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_MODEL", default_value = crate::DEFAULT_MODEL))]
    pub model: PathBuf,
    /// Execution provider for the network.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_DEVICE", default_value_t = Device::Auto, value_parser = crate::choice::choice_parser::<Device>()))]
    pub device: Device,
    /// ONNX Runtime sessions = requests computed at once (each also runs SGM concurrently).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_SESSIONS", default_value_t = 1))]
    pub sessions: usize,
    /// ONNX Runtime intra-op threads per session.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_INTRA_THREADS", default_value_t = 1))]
    pub intra_threads: usize,
    /// Threads of the SGM pool (shared by all requests).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_SGM_THREADS", default_value_t = 1))]
    pub sgm_threads: usize,
    /// rig.json (from `panodepth calibrate`): its top-camera rotation is used for requests whose
    /// rig has no `top_rotation` (requests always carry their own baseline).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_RIG"))]
    pub rig: Option<PathBuf>,
    /// SGM disparity search: `pyramid` (coarse to fine, per-pixel bands) or `full` (every pixel over the whole range).
    #[cfg_attr(any(test, feature = "clap"), arg(long = "search", env = "PANODEPTH_SGM_SEARCH", default_value_t = panocore::sgm::SgmParams::default().search, value_parser = clap::builder::TypedValueParser::map(clap::builder::PossibleValuesParser::new(["pyramid", "full"]), |s| s.parse::<panocore::sgm::Search>().unwrap())))]
    pub sgm_search: panocore::sgm::Search,
    /// Largest image accepted, in pixels per image; checked from the header before decoding.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_MAX_PIXELS", default_value_t = 4096 * 2048))]
    pub max_pixels: usize,
    /// Largest request message accepted, in bytes (two raw 4096×2048 RGB8 images are 48 MiB).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_MAX_MESSAGE_BYTES", default_value_t = 64 << 20))]
    pub max_message_bytes: usize,
    /// Requests admitted at once (computing + queued); one more gets RESOURCE_EXHAUSTED at once.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_MAX_IN_FLIGHT", default_value_t = 16))]
    pub max_in_flight: usize,
    /// Most frames of one stream computed ahead of the one being answered (answers stay in order).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_STREAM_WINDOW", default_value_t = 2))]
    pub stream_window: usize,
    /// Per-frame deadline in streams, milliseconds: a frame not done by then is answered with a
    /// DEADLINE_EXCEEDED frame error so one slow frame cannot stall the stream. 0 = none.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_STREAM_FRAME_TIMEOUT_MS", default_value_t = 10_000))]
    pub stream_frame_timeout_ms: u64,
    /// Dynamic batching: most requests per network call (1 = off). With B > 1, B × --sessions
    /// requests compute at once so that batches can fill. See README (measured on CPU).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_BATCH_MAX", default_value_t = 1))]
    pub batch_max: usize,
    /// Dynamic batching: longest wait for a batch to fill, milliseconds.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_BATCH_WAIT_MS", default_value_t = 2))]
    pub batch_wait_ms: u64,
    /// Largest HTTP/2 frame this server accepts, in bytes (16384 … 16777215). HTTP/2's default of
    /// 16 KiB cuts a request of two raw 512×256 panoramas (0.8 MB) into ~50 DATA frames, each
    /// read and handled on its own; with 1 MiB it arrives in one.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_HTTP2_MAX_FRAME_BYTES", default_value_t = super::HTTP2_MAX_FRAME_BYTES))]
    pub http2_max_frame_bytes: u32,
    /// Bytes of SGM workspace kept between requests (idle matchers, reused by later requests of the
    /// same size and rig), e.g. `384MiB`, `1GB`, `0`. Beyond it the least recently used are freed;
    /// a workspace larger than the budget is freed after its request (and the next such request
    /// allocates it again: keep the budget above a steady stream's workspace). See README § Memory.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_SGM_WORKSPACE_BUDGET", default_value = "384MiB", value_parser = parse_bytes))]
    pub sgm_workspace_budget: u64,
    /// Largest peak memory one request may need, in bytes (e.g. `2GiB`): its SGM workspace
    /// (pixels × disparities) plus its per-pixel buffers, estimated before decoding. A request over
    /// it is INVALID_ARGUMENT naming what to change. See README § Memory.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_MAX_REQUEST_MEMORY", default_value = "2GiB", value_parser = parse_bytes))]
    pub max_request_memory: u64,
    /// Most client connections open at once (TCP and Unix socket each); further clients wait in the
    /// listen backlog until one closes.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_MAX_CONNECTIONS", default_value_t = 256))]
    pub max_connections: usize,
    /// Most concurrent HTTP/2 streams (calls) per connection (SETTINGS_MAX_CONCURRENT_STREAMS).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_HTTP2_MAX_CONCURRENT_STREAMS", default_value_t = 64))]
    pub http2_max_concurrent_streams: u32,
    /// Seconds a new connection has to complete its TLS handshake (with TLS) or to send the HTTP/2
    /// connection preface (without); slower ones are closed.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_HANDSHAKE_TIMEOUT_S", default_value_t = 10.0))]
    pub handshake_timeout_s: f64,
    /// Seconds a connection may stay open with no call in progress before the server closes it
    /// (0 = never). Keepalive pings do not count as calls; an open stream or health Watch does.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_IDLE_TIMEOUT_S", default_value_t = 300.0))]
    pub idle_timeout_s: f64,
    /// Seconds between HTTP/2 keepalive pings the server sends on every connection (0 = none).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_HTTP2_KEEPALIVE_INTERVAL_S", default_value_t = 60.0))]
    pub http2_keepalive_interval_s: f64,
    /// Seconds a keepalive ping may go unanswered before its connection is closed.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_HTTP2_KEEPALIVE_TIMEOUT_S", default_value_t = 20.0))]
    pub http2_keepalive_timeout_s: f64,
    /// File holding a bearer token: every DepthEstimation call must then carry
    /// `authorization: Bearer <token>` (else UNAUTHENTICATED). Health and reflection stay open.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_AUTH_TOKEN_FILE"))]
    pub auth_token_file: Option<PathBuf>,
    /// On SIGTERM/SIGINT, longest wait for in-flight calls to finish, seconds.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_DRAIN_TIMEOUT_S", default_value_t = 30.0))]
    pub drain_timeout_s: f64,
    /// PEM server certificate (TLS on when given with --tls-key).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_TLS_CERT"))]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_TLS_KEY"))]
    pub tls_key: Option<PathBuf>,
    /// PEM CA that client certificates must chain to (mutual TLS).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_TLS_CLIENT_CA"))]
    pub tls_client_ca: Option<PathBuf>,
    /// Logs as JSON lines (one object per event, request spans included).
    #[cfg_attr(any(test, feature = "clap"), arg(long, env = "PANODEPTH_LOG_JSON"))]
    pub log_json: bool,
}

/// A byte count: a plain number, or one with a unit (`512MiB`, `2 GiB`, `1.5GB`, `64k`).
///
/// # Errors
/// Text that `bytesize` cannot read, naming the accepted forms.
pub fn parse_bytes(text: &str) -> Result<u64, String> {
    text.trim()
        .parse::<bytesize::ByteSize>()
        .map(|b| b.as_u64())
        .map_err(|e| format!("`{text}` is not a byte count ({e}): write e.g. 268435456, 256MiB or 2GB"))
}

/// Largest `--batch-max` accepted.
pub const MAX_BATCH: usize = 64;
/// HTTP/2's bounds on SETTINGS_MAX_FRAME_SIZE (RFC 9113 §6.5.2).
pub const HTTP2_MIN_FRAME_BYTES: u32 = 1 << 14;
pub const HTTP2_MAX_FRAME_LIMIT: u32 = (1 << 24) - 1;
/// Largest `--batch-wait-ms` accepted.
pub const MAX_BATCH_WAIT_MS: u64 = 1000;
/// Longest duration any seconds flag accepts (a day): beyond it a value is a typo.
pub const MAX_SECONDS: f64 = 86_400.0;

impl ServeArgs {
    /// Requests computed at once: one per session, times the batch size so batches can fill.
    pub fn workers(&self) -> usize {
        self.sessions.saturating_mul(self.batch_max)
    }

    /// Checks values that clap's types cannot.
    ///
    /// # Errors
    /// A zero count or a non-finite/negative duration, naming the flag.
    pub fn validate(&self) -> anyhow::Result<()> {
        for (flag, value) in [
            ("--sessions", self.sessions),
            ("--intra-threads", self.intra_threads),
            ("--sgm-threads", self.sgm_threads),
            ("--max-pixels", self.max_pixels),
            ("--max-message-bytes", self.max_message_bytes),
            ("--max-in-flight", self.max_in_flight),
            ("--stream-window", self.stream_window),
            ("--batch-max", self.batch_max),
            ("--max-connections", self.max_connections),
            ("--http2-max-concurrent-streams", self.http2_max_concurrent_streams as usize),
        ] {
            if value == 0 {
                bail!("{flag} must be at least 1");
            }
        }
        if !(HTTP2_MIN_FRAME_BYTES..=HTTP2_MAX_FRAME_LIMIT).contains(&self.http2_max_frame_bytes) {
            bail!(
                "--http2-max-frame-bytes {} is outside HTTP/2's range {HTTP2_MIN_FRAME_BYTES} … {HTTP2_MAX_FRAME_LIMIT}",
                self.http2_max_frame_bytes
            );
        }
        for (flag, value) in [
            ("--drain-timeout-s", self.drain_timeout_s),
            ("--idle-timeout-s", self.idle_timeout_s),
            ("--http2-keepalive-interval-s", self.http2_keepalive_interval_s),
            ("--http2-keepalive-timeout-s", self.http2_keepalive_timeout_s),
        ] {
            if !(value.is_finite() && (0.0..=MAX_SECONDS).contains(&value)) {
                bail!("{flag} {value} must be a number of seconds from 0 to {MAX_SECONDS}");
            }
        }
        if !(self.handshake_timeout_s.is_finite() && self.handshake_timeout_s > 0.0 && self.handshake_timeout_s <= MAX_SECONDS) {
            bail!("--handshake-timeout-s {} must be a number of seconds above 0 and at most {MAX_SECONDS}", self.handshake_timeout_s);
        }
        if self.listen_unix.is_some() && (self.tls_cert.is_some() || self.tls_key.is_some()) {
            bail!("--listen-unix with TLS: a Unix socket is guarded by its file permissions and is served without TLS; drop --listen-unix or the TLS flags");
        }
        if self.batch_max > MAX_BATCH {
            bail!("--batch-max {} is over {MAX_BATCH}: a batch that large only adds memory and latency", self.batch_max);
        }
        if self.batch_wait_ms > MAX_BATCH_WAIT_MS {
            bail!("--batch-wait-ms {} is over {MAX_BATCH_WAIT_MS}: batching should cost milliseconds, not seconds", self.batch_wait_ms);
        }
        Ok(())
    }
}
