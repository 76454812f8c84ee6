//! A small client of the service: `estimate --server`, `health` and `bench load` use it, and so
//! do the integration tests.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use image::RgbImage;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::{Interceptor, interceptor::InterceptedService};
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

use super::proto::{self, depth_estimation_client::DepthEstimationClient};
use crate::pipeline::{Mode, Rig};

/// The generated client on a tonic channel, sending the bearer token when it has one.
pub type DepthClient = DepthEstimationClient<InterceptedService<Channel, BearerToken>>;

/// Adds `authorization: Bearer <token>` to every call (a server with `--auth-token-file`).
#[derive(Clone, Debug, Default)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl BearerToken {
    /// The token in `path` (surrounding whitespace and a final newline are not part of it).
    ///
    /// # Errors
    /// The file cannot be read, or the token is empty or not printable ASCII.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading --auth-token-file {}", path.display()))?;
        let token = text.trim();
        anyhow::ensure!(
            !token.is_empty() && token.bytes().all(|b| b.is_ascii_graphic()),
            "--auth-token-file {}: the token must be one word of printable ASCII",
            path.display()
        );
        Ok(Self(Some(format!("Bearer {token}").parse().context("the token is not a valid header value")?)))
    }
}

impl Interceptor for BearerToken {
    fn call(&mut self, mut request: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(value) = &self.0 {
            request.metadata_mut().insert("authorization", value.clone());
        }
        Ok(request)
    }
}

/// Largest response accepted: a 4096×2048 float32 map is 32 MiB, four of them 128 MiB.
const MAX_RESPONSE_BYTES: usize = 256 << 20;

/// How a client talks TLS to an `https://` server (flags of `estimate --server` and `bench load`).
#[derive(Debug, Clone, Default)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct ClientTls {
    /// PEM CA certificate(s) the server's certificate must chain to (needed for https://: this
    /// build carries no system roots).
    #[cfg_attr(feature = "clap", arg(long = "tls-ca", env = "PANODEPTH_CLIENT_TLS_CA"))]
    pub ca: Option<PathBuf>,
    /// PEM client certificate, for a server with --tls-client-ca (mutual TLS).
    #[cfg_attr(feature = "clap", arg(long = "tls-cert", env = "PANODEPTH_CLIENT_TLS_CERT", requires = "key"))]
    pub cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[cfg_attr(feature = "clap", arg(long = "tls-key", env = "PANODEPTH_CLIENT_TLS_KEY", requires = "cert"))]
    pub key: Option<PathBuf>,
    /// Name to verify the server's certificate against (default: the host of the URL).
    #[cfg_attr(feature = "clap", arg(long = "tls-domain"))]
    pub domain: Option<String>,
    /// File holding the bearer token of a server started with --auth-token-file; sent with every
    /// depth call (over TLS, or a trusted network: the token travels as plain metadata).
    #[cfg_attr(feature = "clap", arg(long = "auth-token-file", env = "PANODEPTH_CLIENT_AUTH_TOKEN_FILE"))]
    pub auth_token_file: Option<PathBuf>,
}

impl ClientTls {
    /// No TLS option given.
    pub fn is_empty(&self) -> bool {
        self.ca.is_none() && self.cert.is_none() && self.key.is_none() && self.domain.is_none()
    }

    /// No connection option given at all (TLS or token).
    pub fn is_default(&self) -> bool {
        self.is_empty() && self.auth_token_file.is_none()
    }

    /// The tonic TLS configuration, or `None` for a plaintext `http://` URL.
    ///
    /// # Errors
    /// TLS options with an `http://` URL, an `https://` URL without `--tls-ca`, a certificate
    /// without its key (or the reverse), or a file that cannot be read.
    pub fn config(&self, url: &str) -> anyhow::Result<Option<ClientTlsConfig>> {
        let https = url.starts_with("https://");
        if !https {
            if !self.is_empty() {
                bail!("TLS options were given but `{url}` is not an https:// URL");
            }
            return Ok(None);
        }
        let read = |p: &Path| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
        let ca = self.ca.as_ref().with_context(|| {
            format!("`{url}` is https://: give the CA that signed the server's certificate with --tls-ca (this build has no system roots)")
        })?;
        let mut tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(ca)?));
        match (&self.cert, &self.key) {
            (Some(cert), Some(key)) => tls = tls.identity(Identity::from_pem(read(cert)?, read(key)?)),
            (None, None) => {}
            _ => bail!("--tls-cert and --tls-key go together: give both or neither"),
        }
        if let Some(domain) = &self.domain {
            tls = tls.domain_name(domain.clone());
        }
        Ok(Some(tls))
    }
}

/// Connects to `url` (`http://host:port`, or `unix:PATH` for a server's `--listen-unix` socket).
///
/// # Errors
/// An unparsable URL or a server that cannot be reached within 5 s.
pub async fn connect(url: &str) -> anyhow::Result<DepthClient> {
    connect_with(url, &ClientTls::default()).await
}

/// Connects to `url`, over TLS when it is `https://` (see [`ClientTls`]).
///
/// # Errors
/// As [`connect`], and bad TLS options or a failed handshake (untrusted or missing certificate).
pub async fn connect_with(url: &str, tls: &ClientTls) -> anyhow::Result<DepthClient> {
    let token = tls.auth_token_file.as_deref().map(BearerToken::read).transpose()?.unwrap_or_default();
    Ok(client_with_token(channel_with(url, tls).await?, token))
}

/// The depth client on `channel` without a token, with the response size limit every caller
/// here uses.
pub fn client_on(channel: Channel) -> DepthClient {
    client_with_token(channel, BearerToken::default())
}

/// The depth client on `channel`, sending `token` with every call.
pub fn client_with_token(channel: Channel, token: BearerToken) -> DepthClient {
    DepthEstimationClient::with_interceptor(channel, token)
        .max_decoding_message_size(MAX_RESPONSE_BYTES)
        .max_encoding_message_size(MAX_RESPONSE_BYTES)
}

/// An HTTP/2 channel to `url`.
///
/// # Errors
/// As [`connect`].
pub async fn channel(url: &str) -> anyhow::Result<Channel> {
    channel_with(url, &ClientTls::default()).await
}

/// An HTTP/2 channel to `url`, over TLS when it is `https://`.
///
/// # Errors
/// As [`connect_with`].
pub async fn channel_with(url: &str, tls: &ClientTls) -> anyhow::Result<Channel> {
    channel_framed(url, tls, super::HTTP2_MAX_FRAME_BYTES).await
}

/// As [`channel_with`], accepting HTTP/2 frames of up to `max_frame_bytes` (16384 … 16777215)
/// from the server (`bench load --http2-max-frame-bytes` compares settings).
///
/// # Errors
/// As [`connect_with`].
pub async fn channel_framed(url: &str, tls: &ClientTls, max_frame_bytes: u32) -> anyhow::Result<Channel> {
    let unix = super::unix_socket::path_of(url);
    let target = if unix.is_some() { "http://localhost" } else { url };
    let mut endpoint = Endpoint::from_shared(target.to_owned())
        .with_context(|| format!("`{url}` is not a server URL (use http://HOST:PORT, https://HOST:PORT or unix:PATH)"))?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true)
        .initial_stream_window_size(super::HTTP2_STREAM_WINDOW)
        .initial_connection_window_size(super::HTTP2_CONNECTION_WINDOW)
        .max_frame_size(max_frame_bytes);
    if let Some(path) = unix {
        if !tls.is_empty() {
            bail!("TLS options were given but `{url}` is a Unix socket (its file permissions guard it; no TLS there)");
        }
        return super::unix_socket::channel(endpoint, path).await;
    }
    if let Some(config) = tls.config(url)? {
        endpoint = endpoint.tls_config(config).context("configuring TLS")?;
    }
    endpoint.connect().await.with_context(|| format!("connecting to {url}"))
}

/// The health of `service` (`""` = the whole server) as the server reports it.
///
/// # Errors
/// The server cannot be reached or does not implement `grpc.health.v1`.
pub async fn health(url: &str, service: &str) -> anyhow::Result<ServingStatus> {
    health_with(url, service, &ClientTls::default()).await
}

/// As [`health`], over TLS when `url` is `https://`.
///
/// # Errors
/// As [`health`], and as [`connect_with`].
pub async fn health_with(url: &str, service: &str, tls: &ClientTls) -> anyhow::Result<ServingStatus> {
    let mut client = HealthClient::new(channel_with(url, tls).await.map_err(|e| explain_tls(e, url, tls))?);
    let response = client
        .check(HealthCheckRequest { service: service.to_owned() })
        .await
        .map_err(|s| explain_tls(anyhow::Error::new(s), url, tls))
        .with_context(|| format!("health check of {url}"))?;
    Ok(ServingStatus::try_from(response.into_inner().status).unwrap_or(ServingStatus::Unknown))
}

/// Adds what the client cannot see to a failed TLS connection: under TLS 1.3 a server that
/// wants a client certificate refuses an anonymous client only after the client's side of the
/// handshake is done, so tonic reports a closed or cancelled connection (or rustls a
/// `CertificateRequired` alert) rather than a certificate problem.
fn explain_tls(err: anyhow::Error, url: &str, tls: &ClientTls) -> anyhow::Error {
    if !url.starts_with("https://") || tls.cert.is_some() {
        return err;
    }
    let text = format!("{err:?}").to_ascii_lowercase();
    let closed = ["certificaterequired", "certificate required", "connection closed", "cancel", "broken pipe", "reset", "unexpected eof", "alert"];
    if closed.iter().any(|needle| text.contains(needle)) {
        return err.context(format!(
            "{url} closed the TLS connection: it most likely wants a client certificate (mutual TLS): \
             give --tls-cert and --tls-key (a certificate signed by the CA of the server's --tls-client-ca)"
        ));
    }
    err
}

/// Proto enum for a pipeline mode.
pub fn proto_mode(mode: Mode) -> proto::Mode {
    match mode {
        Mode::Fused => proto::Mode::Fused,
        Mode::Network => proto::Mode::Network,
        Mode::Sgm => proto::Mode::Sgm,
        Mode::Median => proto::Mode::Median,
    }
}

/// A request with raw RGB8 images and every optional output asked for.
pub fn request(request_id: &str, top: &RgbImage, bottom: &RgbImage, rig: &Rig, mode: Mode) -> proto::EstimateRequest {
    proto::EstimateRequest {
        request_id: request_id.to_owned(),
        top: Some(super::convert::raw_image(top)),
        bottom: Some(super::convert::raw_image(bottom)),
        rig: Some(proto::Rig {
            baseline_m: rig.baseline_m() as f32,
            min_depth_m: rig.min_depth_m() as f32,
            // An aligned rig sends none, so the server's own --rig rotation applies.
            top_rotation: Some(rig.top_rotation()).filter(|r| !r.is_identity()).map(|r| proto::Rotation {
                yaw_deg: r.yaw_deg,
                pitch_deg: r.pitch_deg,
                roll_deg: r.roll_deg,
            }),
            // Likewise a vertical baseline, so the server's --rig direction applies.
            baseline_direction: Some(rig.baseline_direction()).filter(|_| !rig.is_vertical()).map(|[x, y, z]| proto::Direction { x, y, z }),
        }),
        mode: proto_mode(mode) as i32,
        return_network_depth: mode != Mode::Sgm,
        return_sgm_depth: mode != Mode::Network,
        return_confidence: mode != Mode::Network,
        output_width: 0,
        output_height: 0,
    }
}

/// A rendered synthetic stereo pair (`panocore::synth`, exact geometry) for load tests and
/// benchmarks that are given no images: `(top, bottom, baseline_m)`.
///
/// # Errors
/// An invalid width (see `SynthOptions::new`) or a rendering/I/O failure in the scratch folder.
pub fn synthetic_pair(width: usize, seed: u64) -> anyhow::Result<(RgbImage, RgbImage, f64)> {
    use panocore::synth::{Preset, SynthOptions, write_dataset};
    // A scratch folder per call: two threads rendering the same pair must not share (and delete) one.
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("panodepth-pair-{}-{call}-{width}-{seed}", std::process::id()));
    let opts = SynthOptions::new(&dir, 1, seed, width, None, Preset::Standard)?;
    write_dataset(&opts, |_| {})?;
    let find = |view: &str| -> anyhow::Result<RgbImage> {
        let entry = std::fs::read_dir(&dir)?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .find(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.contains("_color_") && n.contains(view)))
            .with_context(|| format!("no {view} colour image rendered in {}", dir.display()))?;
        Ok(panocore::io::read_rgb(&entry, panocore::io::DEFAULT_MAX_PIXELS)?)
    };
    let pair = (find("_Up_")?, find("_Left_Down_")?, opts.baseline_m);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(pair)
}

/// `estimate --server`: one pair through a remote server, answered as the in-process
/// [`crate::pipeline::Estimate`] so the caller writes the same files.
///
/// # Errors
/// The server cannot be reached, refuses the request (its status message says why), or answers
/// with tensors that do not match their shapes.
pub fn estimate_blocking(url: &str, top: &RgbImage, bottom: &RgbImage, rig: &Rig, mode: Mode) -> anyhow::Result<crate::pipeline::Estimate> {
    estimate_blocking_with(url, &ClientTls::default(), top, bottom, rig, mode)
}

/// As [`estimate_blocking`], over TLS when `url` is `https://`.
///
/// # Errors
/// As [`estimate_blocking`] and [`connect_with`].
pub fn estimate_blocking_with(
    url: &str,
    tls: &ClientTls,
    top: &RgbImage,
    bottom: &RgbImage,
    rig: &Rig,
    mode: Mode,
) -> anyhow::Result<crate::pipeline::Estimate> {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let response = runtime.block_on(async {
        let mut client = connect_with(url, tls).await.map_err(|e| explain_tls(e, url, tls))?;
        let response = client.estimate(request("", top, bottom, rig, mode)).await.map_err(|s| {
            let transport = matches!(s.code(), tonic::Code::Unavailable | tonic::Code::Cancelled | tonic::Code::Unknown);
            let refused = anyhow::anyhow!("the server refused the request ({:?}): {}", s.code(), s.message());
            if transport { explain_tls(refused.context(format!("{s:?}")), url, tls) } else { refused }
        })?;
        anyhow::Ok(response.into_inner())
    })?;
    estimate_from_response(&response, mode)
}

/// Converts a response back into planes and the pipeline's summary types.
///
/// # Errors
/// A missing depth tensor or a tensor whose bytes do not match its shape.
pub fn estimate_from_response(r: &proto::EstimateResponse, mode: Mode) -> anyhow::Result<crate::pipeline::Estimate> {
    use super::convert::plane_from_tensor;
    let depth = r.depth.as_ref().context("the response has no depth tensor")?;
    let optional = |t: &Option<proto::Tensor>| t.as_ref().map(plane_from_tensor).transpose();
    let t = r.timings.clone().unwrap_or_default();
    Ok(crate::pipeline::Estimate {
        depth_m: plane_from_tensor(depth)?,
        network_depth_m: optional(&r.network_depth)?,
        sgm_depth_m: optional(&r.sgm_depth)?,
        // The service does not send SGM's weak matches.
        sgm_weak_depth_m: None,
        confidence: optional(&r.confidence)?,
        fused_confidence: optional(&r.fused_confidence)?,
        anchored: r.anchored,
        scale: (matches!(mode, Mode::Fused | Mode::Median) && r.scale_support > 0).then_some(panocore::fusion::Scale {
            scale: r.scale,
            median_network_inv: r.median_network,
            median_sgm_inv: r.median_sgm,
            support: r.scale_support as usize,
        }),
        sgm_valid_fraction: r.sgm_valid_fraction,
        coverage: crate::coverage::CoverageCheck { usual: r.sgm_usual_valid_fraction, low: r.sgm_coverage_low },
        timings: crate::pipeline::StageTimings { network_ms: t.network_ms, sgm_ms: t.sgm_ms, rectify_ms: t.rectify_ms, fusion_ms: t.fusion_ms, total_ms: t.total_ms },
    })
}
