//! Proto ↔ images and tensors, with every check done **before** anything large is allocated:
//! image sizes come from the raw fields or the PNG/JPEG header (decompression bombs are refused
//! before decoding), the pair must match and be 2:1, the rig must make sense.

use std::io::Cursor;
use std::path::Path;

use bytes::Bytes;
use image::{ImageReader, RgbImage};
use panocore::raster::Plane;

use super::error::ServiceError;
use super::proto;
use crate::pipeline::{Estimate, Mode, Rig, StageTimings};
use panocore::fusion::Scale;
use panocore::rig::{MAX_ROTATION_DEG, Rotation, VERTICAL};
use panocore::geometry::{Equirect, Vec3};
use panocore::sgm::SgmParams;

/// Where one image's pixels are, once its size has been checked.
#[derive(Debug, Clone)]
pub enum Pixels {
    Encoded(Bytes),
    Raw(Bytes),
}

/// A checked image: its size is known and within limits; decoding is left for a worker thread.
#[derive(Debug, Clone)]
pub struct CheckedImage {
    pub which: &'static str,
    pub width: u32,
    pub height: u32,
    pub pixels: Pixels,
}

/// Which optional outputs to return, and at what size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outputs {
    pub network_depth: bool,
    pub sgm_depth: bool,
    pub confidence: bool,
    /// `None`: the input size.
    pub size: Option<(usize, usize)>,
}

/// A request that passed every check that does not need decoding.
#[derive(Debug, Clone)]
pub struct CheckedRequest {
    pub request_id: String,
    pub top: CheckedImage,
    pub bottom: CheckedImage,
    pub rig: Rig,
    pub mode: Mode,
    pub outputs: Outputs,
}

/// Longest `request_id` accepted, in bytes.
pub const MAX_REQUEST_ID_BYTES: usize = 128;

/// The smallest panorama height accepted (its width is twice that): SGM's 9×7 census window
/// needs a few columns and rows to itself, and smaller panoramas hold no depth worth computing.
pub const MIN_HEIGHT: u32 = 8;

/// Checks `request_id`: at most [`MAX_REQUEST_ID_BYTES`] bytes of printable ASCII (space to `~`),
/// so that it can name the request in log lines and answers without forging either.
///
/// # Errors
/// [`ServiceError::InvalidArgument`] saying what is wrong (the id itself is not repeated).
pub fn check_request_id(id: &str) -> Result<(), ServiceError> {
    if id.len() > MAX_REQUEST_ID_BYTES {
        return Err(ServiceError::invalid(format!(
            "request_id is {} bytes long: it must be at most {MAX_REQUEST_ID_BYTES} bytes of printable ASCII",
            id.len()
        )));
    }
    if let Some(i) = id.bytes().position(|b| !(b' '..=b'~').contains(&b)) {
        return Err(ServiceError::invalid(format!(
            "request_id has byte 0x{:02x} at offset {i}: it must be printable ASCII (space to '~'), at most \
             {MAX_REQUEST_ID_BYTES} bytes",
            id.as_bytes()[i]
        )));
    }
    Ok(())
}

/// Text from or about a client made safe for a log line: control characters (newlines, terminal
/// escape sequences) and any non-ASCII character other than the few the service's own messages
/// use are written as Rust escapes (`\n`, `\u{1b}`), so a line can be neither split nor
/// recoloured, nor reordered by bidirectional controls.
pub fn escape_for_log(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        if c == ' ' || c.is_ascii_graphic() || matches!(c, '×' | '·' | '≤' | '…') {
            out.push(c);
        } else {
            out.extend(c.escape_default());
        }
    }
    out
}

/// What a request's rig takes from the server's `--rig` where it leaves a field out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigDefaults {
    pub top_rotation: Rotation,
    pub baseline_direction: Vec3,
}

impl RigDefaults {
    /// No `--rig`: an aligned rig with a vertical baseline.
    pub const ALIGNED: Self = Self { top_rotation: Rotation::IDENTITY, baseline_direction: VERTICAL };

    pub fn of(rig: &Rig) -> Self {
        Self { top_rotation: rig.top_rotation(), baseline_direction: rig.baseline_direction() }
    }
}

/// Checks a request against the limits. A request without `rig.top_rotation` or
/// `rig.baseline_direction` gets the server's (`defaults`, from `--rig`).
///
/// # Errors
/// [`ServiceError::InvalidArgument`] naming the field to fix.
pub fn check_request(req: proto::EstimateRequest, max_pixels: usize, defaults: RigDefaults) -> Result<CheckedRequest, ServiceError> {
    check_request_id(&req.request_id)?;
    let top = check_image(req.top, "top", max_pixels)?;
    let bottom = check_image(req.bottom, "bottom", max_pixels)?;
    if (top.width, top.height) != (bottom.width, bottom.height) {
        return Err(ServiceError::invalid(format!(
            "top image is {}×{} but bottom image is {}×{}: the pair must have the same size",
            top.width, top.height, bottom.width, bottom.height
        )));
    }
    if bottom.width != 2 * bottom.height {
        return Err(ServiceError::invalid(format!(
            "images are {}×{}: equirectangular panoramas must be exactly twice as wide as high (width = 2·height)",
            bottom.width, bottom.height
        )));
    }
    if bottom.height < MIN_HEIGHT {
        return Err(ServiceError::invalid(format!(
            "images are {}×{}: the smallest panorama accepted is {}×{MIN_HEIGHT}",
            bottom.width,
            bottom.height,
            2 * MIN_HEIGHT
        )));
    }
    let rig = check_rig(req.rig, defaults)?;
    let mode = match proto::Mode::try_from(req.mode) {
        Ok(proto::Mode::Unspecified | proto::Mode::Fused) => Mode::Fused,
        Ok(proto::Mode::Network) => Mode::Network,
        Ok(proto::Mode::Sgm) => Mode::Sgm,
        Ok(proto::Mode::Median) => Mode::Median,
        Err(_) => {
            return Err(ServiceError::invalid(format!(
                "mode = {} is not a Mode (use MODE_FUSED, MODE_NETWORK, MODE_SGM or MODE_MEDIAN)",
                req.mode
            )));
        }
    };
    if mode != Mode::Network {
        check_disparities(bottom.width, bottom.height, &rig)?;
    }
    let size = match (req.output_width, req.output_height) {
        (0, 0) => None,
        (0, _) | (_, 0) => {
            return Err(ServiceError::invalid(format!(
                "output_width = {} and output_height = {}: give both or neither",
                req.output_width, req.output_height
            )));
        }
        (w, h) => {
            if u64::from(w) * u64::from(h) > max_pixels as u64 {
                return Err(ServiceError::invalid(format!(
                    "output size {w}×{h} exceeds the server limit of {max_pixels} pixels"
                )));
            }
            Some((w as usize, h as usize))
        }
    };
    let outputs = Outputs {
        network_depth: req.return_network_depth,
        sgm_depth: req.return_sgm_depth,
        confidence: req.return_confidence,
        size,
    };
    Ok(CheckedRequest {
        request_id: req.request_id,
        top,
        bottom,
        rig,
        mode,
        outputs,
    })
}

/// The request's rig as a checked [`Rig`]; `rig.min_depth_m = 0` takes the default.
fn check_rig(rig: Option<proto::Rig>, defaults: RigDefaults) -> Result<Rig, ServiceError> {
    let rig = rig.ok_or_else(|| ServiceError::invalid("rig is missing: set rig.baseline_m (metres between the camera centres)"))?;
    let min_depth_m = if rig.min_depth_m == 0.0 { Rig::DEFAULT_MIN_DEPTH_M } else { f64::from(rig.min_depth_m) };
    let checked = Rig::new(f64::from(rig.baseline_m), min_depth_m).map_err(|e| {
        let hint = if rig.min_depth_m == 0.0 { String::new() } else { format!(" (or 0 for the default {} m)", Rig::DEFAULT_MIN_DEPTH_M) };
        // `Rig::new`'s message names the field (`baseline_m = …`); the request's is under `rig.`.
        let what = match e {
            panocore::Error::InvalidInput(message) => message,
            other => other.to_string(),
        };
        ServiceError::invalid(format!("rig.{what}{hint}"))
    })?;
    let rotation = match rig.top_rotation {
        Some(r) => Rotation::new(r.yaw_deg, r.pitch_deg, r.roll_deg).map_err(|_| {
            ServiceError::invalid(format!(
                "rig.top_rotation = (yaw_deg {}, pitch_deg {}, roll_deg {}): each must be a finite angle within ±{MAX_ROTATION_DEG}°",
                r.yaw_deg, r.pitch_deg, r.roll_deg
            ))
        })?,
        None => defaults.top_rotation,
    };
    let direction = rig.baseline_direction.map_or(defaults.baseline_direction, |d| [d.x, d.y, d.z]);
    checked.with_top_rotation(rotation).with_baseline_direction(direction).map_err(|e| match e {
        panocore::Error::InvalidInput(message) => ServiceError::invalid(format!("rig.{message}")),
        other => ServiceError::invalid(other.to_string()),
    })
}

/// Bytes a request holds per pixel of its panorama, besides SGM's workspace: the request message
/// and the two decoded RGB8 images (12), SGM's grey images (the top one kept through fusion, for
/// its photometric check; for a tilted baseline also its unrectified copy) and output planes (disparity,
/// confidence, depth, validity, the weak matches' disparity and depth: ~32), the network's input-size inverse depth and the outputs
/// (depth, network depth, SGM depth, confidence: 16 as planes, 16 more as encoded tensors),
/// fusion's per-pixel planes (its anchors, 12, and its answer and confidence, 8: its solves run
/// on grids of a few thousand cells, its caps' fit on a sample of 1 row in 64, under 1), and for
/// a turned top camera the rectified grey pair, its filter's u16 rows, the sampling map and the
/// bottom image's make-up weights (~15), for a tilted baseline also the bottom image's map and
/// the top image's weights, the map back and SGM's planes read back (~40 more): about 174, the
/// rest headroom for what is not counted plane by plane
/// (the allocator's size classes and per-thread caches, the encoders' and decoders' buffers).
pub const PER_PIXEL_BYTES: u64 = 216;

/// A request's estimated peak memory in bytes (see README § Memory): [`peak_bytes`] of its
/// bottom image's size, rig and mode.
pub fn request_peak_bytes(req: &CheckedRequest) -> (u64, u64, usize) {
    peak_bytes(req.bottom.width as usize, req.bottom.height as usize, &req.rig, req.mode)
}

/// The estimated peak memory of a `w × h` request with `rig` in `mode`: [`PER_PIXEL_BYTES`] per
/// pixel, SGM's workspace (from `W·H·D`, zero in network-only mode), and `D`.
pub fn peak_bytes(w: usize, h: usize, rig: &Rig, mode: Mode) -> (u64, u64, usize) {
    let per_pixel = PER_PIXEL_BYTES * (w * h) as u64;
    if mode == Mode::Network {
        return (per_pixel, 0, 0);
    }
    let Ok(size) = Equirect::new(w, h) else { return (per_pixel, 0, 0) };
    let d = SgmParams::disparities_for_min_depth(size, rig.baseline_m(), rig.min_depth_m());
    (per_pixel, panocore::sgm::workspace_bytes(w, h, d) as u64, d)
}

/// Refuses a request whose estimated peak memory exceeds `--max-request-memory`.
///
/// # Errors
/// [`ServiceError::InvalidArgument`] naming the flag, the estimate's parts and what to change.
pub fn check_request_memory(req: &CheckedRequest, max_bytes: u64) -> Result<(), ServiceError> {
    let (per_pixel, sgm, d) = request_peak_bytes(req);
    if per_pixel + sgm <= max_bytes {
        return Ok(());
    }
    let mib = |b: u64| b.div_ceil(1 << 20);
    let what = if sgm > 0 {
        format!("{} MiB of SGM workspace for a search of D = {d} disparity rows + {} MiB of per-pixel buffers", mib(sgm), mib(per_pixel))
    } else {
        format!("{} MiB of per-pixel buffers", mib(per_pixel))
    };
    Err(ServiceError::invalid(format!(
        "a {}×{} request in this mode needs about {} MiB at its peak ({what}), more than the server's \
         --max-request-memory of {} MiB: send a smaller panorama{}",
        req.bottom.width,
        req.bottom.height,
        mib(per_pixel + sgm),
        max_bytes >> 20,
        if sgm > 0 { ", or a larger rig.min_depth_m (fewer disparities), or ask for MODE_NETWORK" } else { "" }
    )))
}

/// SGM's disparity search for this rig and size must stay below the image height: a nearer
/// `min_depth_m` or a wider baseline needs more rows of search than the panorama has.
fn check_disparities(width: u32, height: u32, rig: &Rig) -> Result<(), ServiceError> {
    let Ok(size) = Equirect::new(width as usize, height as usize) else { return Ok(()) };
    let (baseline_m, min_depth_m) = (rig.baseline_m(), rig.min_depth_m());
    let d = |min_depth_m: f64| SgmParams::disparities_for_min_depth(size, baseline_m, min_depth_m);
    let limit = size.height() - 1;
    let needed = d(min_depth_m);
    if needed <= limit {
        return Ok(());
    }
    // D falls as min_depth_m grows (the search depends on min_depth_m / baseline_m only), so the
    // smallest accepted min_depth_m is found by bisection, and the largest baseline by scaling.
    let (mut lo, mut hi) = (min_depth_m, min_depth_m.max(baseline_m));
    while d(hi) > limit {
        hi *= 2.0;
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if d(mid) > limit { lo = mid } else { hi = mid }
    }
    let max_baseline = baseline_m * min_depth_m / hi;
    Err(ServiceError::invalid(format!(
        "rig.min_depth_m = {} m with rig.baseline_m = {} m needs SGM to search {needed} rows of disparity, but a \
         {width}×{height} panorama allows at most {limit}: raise rig.min_depth_m to at least {} m, or (if the rig \
         is really narrower) lower rig.baseline_m to at most {} m, or send a larger panorama",
        metres(min_depth_m),
        metres(baseline_m),
        metres(round_sig(hi, true)),
        metres(round_sig(max_baseline, false)),
    )))
}

/// `x` rounded to 3 significant digits, up or down (so the advice given is on the right side).
fn round_sig(x: f64, up: bool) -> f64 {
    if !(x.is_finite() && x > 0.0) {
        return x;
    }
    let scale = 10f64.powi(2 - x.log10().floor() as i32);
    if up { (x * scale).ceil() / scale } else { (x * scale).floor() / scale }
}

fn metres(x: f64) -> String {
    if (1e-3..1e6).contains(&x.abs()) { format!("{}", (x * 1e6).round() / 1e6) } else { format!("{x:e}") }
}

fn check_image(image: Option<proto::Image>, which: &'static str, max_pixels: usize) -> Result<CheckedImage, ServiceError> {
    let missing = || ServiceError::invalid(format!("{which} image is missing: set {which}.encoded (PNG/JPEG bytes) or {which}.raw"));
    let data = image.and_then(|i| i.data).ok_or_else(missing)?;
    let (width, height, pixels) = match data {
        proto::image::Data::Raw(raw) => {
            check_pixels(which, raw.width, raw.height, max_pixels)?;
            let want = u64::from(raw.width) * u64::from(raw.height) * 3;
            if raw.rgb8.len() as u64 != want {
                return Err(ServiceError::invalid(format!(
                    "{which}.raw.rgb8 holds {} bytes but {}×{} RGB8 needs width·height·3 = {want}",
                    raw.rgb8.len(),
                    raw.width,
                    raw.height
                )));
            }
            (raw.width, raw.height, Pixels::Raw(raw.rgb8))
        }
        proto::image::Data::Encoded(bytes) => {
            if bytes.is_empty() {
                return Err(missing());
            }
            // Only the header is parsed here: the size is known before a pixel is allocated.
            let (w, h) = ImageReader::new(Cursor::new(&bytes[..]))
                .with_guessed_format()
                .ok()
                .filter(|r| r.format().is_some())
                .ok_or_else(|| ServiceError::invalid(format!("{which}.encoded is not a PNG or JPEG image")))?
                .into_dimensions()
                .map_err(|e| ServiceError::invalid(format!("{which}.encoded has an unreadable header: {e}")))?;
            check_pixels(which, w, h, max_pixels)?;
            (w, h, Pixels::Encoded(bytes))
        }
    };
    Ok(CheckedImage { which, width, height, pixels })
}

fn check_pixels(which: &str, width: u32, height: u32, max_pixels: usize) -> Result<(), ServiceError> {
    if width == 0 || height == 0 {
        return Err(ServiceError::invalid(format!("{which} image is {width}×{height}: it has no pixels")));
    }
    let pixels = u64::from(width) * u64::from(height);
    if pixels > max_pixels as u64 {
        return Err(ServiceError::invalid(format!(
            "{which} image is {width}×{height} = {pixels} pixels, more than the server limit of {max_pixels} \
             (--max-pixels): send a smaller panorama"
        )));
    }
    Ok(())
}

/// Decodes a checked image (CPU work: call it on a worker thread).
///
/// # Errors
/// [`ServiceError::InvalidArgument`] when the bytes do not decode (truncated, corrupt).
pub fn decode(image: &CheckedImage, max_pixels: usize) -> Result<RgbImage, ServiceError> {
    match &image.pixels {
        Pixels::Raw(bytes) => RgbImage::from_raw(image.width, image.height, bytes.to_vec())
            .ok_or_else(|| ServiceError::Internal(format!("{} raw image: size checked but buffer refused", image.which))),
        Pixels::Encoded(bytes) => {
            let origin = format!("{}.encoded", image.which);
            let decoded = panocore::io::read_rgb_bytes(bytes, max_pixels, Path::new(&origin))
                .map_err(|e| ServiceError::invalid(e.to_string()))?;
            if decoded.dimensions() != (image.width, image.height) {
                return Err(ServiceError::invalid(format!(
                    "{origin}: header said {}×{} but the image decoded to {}×{}",
                    image.width,
                    image.height,
                    decoded.width(),
                    decoded.height()
                )));
            }
            Ok(decoded)
        }
    }
}

/// A depth (or confidence) map as a float32 little-endian row-major tensor `[height, width]`,
/// resampled to `size` by nearest neighbour (depth edges are not blended; NaN stays NaN).
pub fn tensor(plane: &Plane<f32>, unit: &str, size: Option<(usize, usize)>) -> proto::Tensor {
    let (w, h) = size.unwrap_or((plane.width(), plane.height()));
    let mut data = Vec::with_capacity(w * h * 4);
    if (w, h) == (plane.width(), plane.height()) {
        extend_le(&mut data, plane.data());
    } else {
        let (sw, sh) = (plane.width(), plane.height());
        for y in 0..h {
            // Pixel centres map to pixel centres: (y + 0.5) · sh / h − 0.5, rounded.
            let sy = ((y * sh * 2 + sh) / (2 * h)).min(sh - 1);
            let row = plane.row(sy);
            for x in 0..w {
                let sx = ((x * sw * 2 + sw) / (2 * w)).min(sw - 1);
                data.extend_from_slice(&row[sx].to_le_bytes());
            }
        }
    }
    proto::Tensor { shape: vec![h as u32, w as u32], data: data.into(), unit: unit.to_owned() }
}

/// The answer for one estimate: its depth, the optional maps `outputs` asks for (at its size),
/// the fusion's scale (zeros when there is none) and SGM's coverage. The caller adds the
/// [`timings`], which include the time this takes.
pub fn response(request_id: String, est: &Estimate, outputs: Outputs, model_version: String) -> proto::EstimateResponse {
    let size = outputs.size;
    let want = |on: bool, plane: &Option<Plane<f32>>, unit: &str| {
        if on { plane.as_ref().map(|p| tensor(p, unit, size)) } else { None }
    };
    let scale = est.scale.unwrap_or(Scale { scale: 0.0, median_network_inv: 0.0, median_sgm_inv: 0.0, support: 0 });
    proto::EstimateResponse {
        request_id,
        depth: Some(tensor(&est.depth_m, "m", size)),
        network_depth: want(outputs.network_depth, &est.network_depth_m, "m"),
        sgm_depth: want(outputs.sgm_depth, &est.sgm_depth_m, "m"),
        confidence: want(outputs.confidence, &est.confidence, "1"),
        fused_confidence: want(outputs.confidence, &est.fused_confidence, "1"),
        anchored: est.anchored,
        scale: scale.scale,
        median_network: scale.median_network_inv,
        median_sgm: scale.median_sgm_inv,
        scale_support: scale.support as u32,
        sgm_valid_fraction: est.sgm_valid_fraction,
        sgm_coverage_low: est.coverage.low,
        sgm_usual_valid_fraction: est.coverage.usual,
        timings: None,
        model_version,
        error: None,
    }
}

/// A response's timings: the pipeline's stages and the service's own (milliseconds).
pub fn timings(pipeline: &StageTimings, decode_ms: f64, queue_ms: f64, encode_ms: f64, total_ms: f64) -> proto::Timings {
    proto::Timings {
        decode_ms,
        network_ms: pipeline.network_ms,
        sgm_ms: pipeline.sgm_ms,
        fusion_ms: pipeline.fusion_ms,
        total_ms,
        queue_ms,
        encode_ms,
        rectify_ms: pipeline.rectify_ms,
    }
}

/// Reads a tensor back into a plane (clients and tests).
///
/// # Errors
/// A shape that is not `[height, width]` or a byte length that does not match it.
pub fn plane_from_tensor(t: &proto::Tensor) -> anyhow::Result<Plane<f32>> {
    let [h, w] = t.shape[..] else { anyhow::bail!("tensor shape {:?} is not [height, width]", t.shape) };
    let (w, h) = (w as usize, h as usize);
    if t.data.len() != w * h * 4 {
        anyhow::bail!("tensor data holds {} bytes, shape {:?} needs {}", t.data.len(), t.shape, w * h * 4);
    }
    Ok(Plane::from_vec(w, h, f32s_from_le(&t.data)))
}

/// Appends `values` as little-endian bytes: one copy on little-endian machines (the tensor
/// format's byte order is the native one there), a per-value swap elsewhere.
fn extend_le(data: &mut Vec<u8>, values: &[f32]) {
    if cfg!(target_endian = "little") {
        data.extend_from_slice(bytemuck::cast_slice(values));
    } else {
        values.iter().for_each(|v| data.extend_from_slice(&v.to_le_bytes()));
    }
}

/// Little-endian bytes (any alignment, length a multiple of 4) to floats. One loop for every
/// byte order: on little-endian machines LLVM turns it into a plain copy. It fills a vector made
/// with its exact capacity rather than a zeroed one (as `bytemuck::pod_collect_to_vec` does):
/// for a tensor this size jemalloc zeroes a reused block by handing its pages back to the kernel,
/// which the client then faults in again.
fn f32s_from_le(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

/// Raw RGB8 image message (clients and tests).
pub fn raw_image(image: &RgbImage) -> proto::Image {
    proto::Image {
        data: Some(proto::image::Data::Raw(proto::RawImage {
            width: image.width(),
            height: image.height(),
            rgb8: Bytes::copy_from_slice(image.as_raw()),
        })),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_resampling_keeps_values_and_nan() {
        let plane = Plane::from_vec(4, 2, vec![1.0, 2.0, 3.0, f32::NAN, 5.0, 6.0, 7.0, 8.0]);
        let t = tensor(&plane, "m", Some((2, 1)));
        assert_eq!(t.shape, vec![1, 2]);
        let back = plane_from_tensor(&t).unwrap();
        // Output centre x=0.5 of 2 ↦ source 1.0 → column 1 (row 0 or 1: y 0.5·2 = 1 → row 1).
        assert_eq!(back.data(), &[6.0, 8.0]);
        let same_tensor = tensor(&plane, "m", None);
        // The wire format is little-endian float32, whatever the machine.
        assert_eq!(&same_tensor.data[..8], &[0, 0, 0x80, 0x3f, 0, 0, 0, 0x40]);
        let same = plane_from_tensor(&same_tensor).unwrap();
        assert!(same.data()[3].is_nan());
        assert_eq!(&same.data()[..3], &[1.0, 2.0, 3.0]);
    }

    #[test]
    fn a_request_rotation_wins_over_the_server_default_and_none_means_the_default() {
        let default = RigDefaults { top_rotation: Rotation::new(1.5, -0.5, 0.25).unwrap(), ..RigDefaults::ALIGNED };
        let rig = |top_rotation| Some(proto::Rig { baseline_m: 0.2, min_depth_m: 0.0, top_rotation, baseline_direction: None });
        let checked = check_rig(rig(None), default).unwrap();
        assert_eq!(checked.top_rotation(), default.top_rotation);
        assert_eq!(checked.min_depth_m(), Rig::DEFAULT_MIN_DEPTH_M);
        let own = proto::Rotation { yaw_deg: 0.0, pitch_deg: 0.0, roll_deg: 0.0 };
        assert!(check_rig(rig(Some(own)), default).unwrap().top_rotation().is_identity());
        let err = check_rig(rig(Some(proto::Rotation { yaw_deg: 0.0, pitch_deg: 0.0, roll_deg: -31.0 })), default).unwrap_err();
        assert!(err.to_string().contains("rig.top_rotation"), "{err}");
        let err = check_rig(Some(proto::Rig { baseline_m: 0.2, min_depth_m: -1.0, top_rotation: None, baseline_direction: None }), default).unwrap_err();
        assert!(err.to_string().contains("rig.min_depth_m"), "{err}");
    }

    #[test]
    fn a_request_baseline_direction_wins_over_the_server_default_and_is_checked() {
        let tilted = RigDefaults { baseline_direction: [0.0, 0.05, 1.0], ..RigDefaults::ALIGNED };
        let rig = |baseline_direction| Some(proto::Rig { baseline_m: 0.2, min_depth_m: 0.0, top_rotation: None, baseline_direction });
        let from_server = check_rig(rig(None), tilted).unwrap().baseline_direction();
        assert!((from_server[1] - 0.05 / 1.0025f64.sqrt()).abs() < 1e-12, "{from_server:?}");
        assert!(check_rig(rig(Some(proto::Direction { x: 0.0, y: 0.0, z: 1.0 })), tilted).unwrap().is_vertical());
        assert!(check_rig(rig(None), RigDefaults::ALIGNED).unwrap().is_vertical());
        for (x, y, z) in [(0.0, 0.0, 0.0), (1.0, 0.0, 1.0), (f64::NAN, 0.0, 1.0)] {
            let err = check_rig(rig(Some(proto::Direction { x, y, z })), tilted).unwrap_err();
            assert!(err.to_string().contains("rig.baseline_direction"), "{err}");
        }
    }
}
