//! Rectification: resampling the top panorama into the frame the matcher expects, where the top
//! camera has the bottom camera's orientation and the epipolar lines are image columns again.
//!
//! The rectified top image at the direction `v` (bottom camera's frame) is the raw top image at
//! `Rᵀ·v`, `R` the rig's [`Rotation`] (top frame → bottom frame). The mapping is the exact
//! spherical rotation; the sampling is bilinear, wraps in longitude at the seam and clamps at the
//! poles. Only the top image moves, so every output stays in the bottom camera's own grid.
//!
//! A rotation about the vertical axis alone (yaw) keeps rows: it is a shift of every row by the
//! same fraction of a column, done without trigonometry, so whole columns are copied exactly. With
//! pitch or roll every pixel has its own source. The identity changes nothing (the input is copied
//! bit for bit), and so does a rotation that moves no pixel by [`NEGLIGIBLE_PX`].
//!
//! Sampling between pixels blurs: a bilinear sample a fraction `f` past a pixel is a two-tap
//! kernel of variance `f·(1 − f)` along that axis, and `f` varies over the image. The census of a
//! blurred image no longer matches the census of a sharp one where texture is fine, so
//! [`Rectification::grey_pair`] gives each pixel of the less blurred image the three-tap kernel
//! `[a, 1 − 2a, a]` (variance `2a`) that makes up the difference, per pixel and per axis. Both
//! images then carry the same blur everywhere and no more: the sharpness that SGM's accuracy
//! depends on is kept wherever the resampling did not take it.
//!
//! A tilted baseline ([`crate::rig`]) bends the epipolar curves of both images, so
//! [`Rectification`] also turns the bottom image, into the frame whose +Z is the baseline (the
//! smallest rotation from the bottom camera's frame, [`baseline_frame`]). SGM then matches in that
//! frame, and its maps are brought back to the bottom camera's own grid by each pixel's nearest
//! value ([`crate::sgm::Sgm::compute_rectified`]): depth is a distance from the bottom camera's centre,
//! which the rotation does not change, and nearest values mix no depths across an edge.

use std::f32::consts::PI;

use rayon::prelude::*;

use crate::geometry::{Equirect, Vec3, cross, norm};
use crate::raster::{Plane, RgbImage};
use crate::rig::{Mat3, Rig, Rotation, VERTICAL, apply_transpose, axis_angle, mat_mul, transpose};

/// A rotation that moves no pixel by more than this (pixels) is not resampled, and pitch and roll
/// that together move none by more are treated as zero (the yaw alone is a shift of rows): the
/// resampling and the filter of [`Rectification::grey_pair`] would cost SGM more than a tenth of a pixel of
/// misalignment does (a disparity bias of 0.1 row, under 0.5 % of depth at the disparities SGM
/// keeps).
pub const NEGLIGIBLE_PX: f64 = 0.1;

/// The largest displacement, in pixels, that `rotation` causes anywhere in an image of `size`: its
/// angle (about its own axis) in pixels of the equator.
pub fn moves_pixels_by(size: Equirect, rotation: Rotation) -> f64 {
    let m = rotation.matrix();
    let cos = ((m[0][0] + m[1][1] + m[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0);
    cos.acos() / size.rad_per_px()
}

/// Where each pixel of the rectified image samples the raw one, for one size and rotation.
pub struct Rectifier {
    size: Equirect,
    rotation: Rotation,
    map: Map,
}

enum Map {
    Identity,
    /// Every row shifted by `shift` columns (source column = x + shift).
    Yaw { shift: f32 },
    /// The bilinear source of every rectified pixel, row-major.
    General(Vec<Tap>),
}

impl Rectifier {
    pub fn new(size: Equirect, rotation: Rotation) -> Self {
        let map = if moves_pixels_by(size, rotation) < NEGLIGIBLE_PX {
            Map::Identity
        } else if moves_pixels_by(size, Rotation { yaw_deg: 0.0, ..rotation }) < NEGLIGIBLE_PX {
            // Pitch and roll too small to matter: the exact shift of a yaw alone, sharp and cheap.
            // Rᵀ turns longitudes by −yaw: the source column is yaw·W/360 to the left.
            Map::Yaw { shift: (-rotation.yaw_deg * size.width() as f64 / 360.0) as f32 }
        } else {
            Map::General(general_map(size, rotation))
        };
        Self { size, rotation, map }
    }

    pub fn is_identity(&self) -> bool {
        matches!(self.map, Map::Identity)
    }

    /// Whether this rectifier is the one for `size` and `rotation` (a cached one can be reused).
    pub fn is_for(&self, size: Equirect, rotation: Rotation) -> bool {
        self.size == size && self.rotation == rotation
    }

    /// Bytes held by the sampling map (0 unless the rotation has pitch or roll).
    pub fn bytes(&self) -> usize {
        match &self.map {
            Map::General(map) => std::mem::size_of_val(map.as_slice()),
            Map::Identity | Map::Yaw { .. } => 0,
        }
    }

    /// The rectified grey image.
    ///
    /// # Panics
    /// If `image` is not this rectifier's size (a programming error: callers check pairs first).
    pub fn grey(&self, image: &Plane<u8>) -> Plane<u8> {
        assert_eq!((image.width(), image.height()), (self.size.width(), self.size.height()), "rectifier size");
        Plane::from_vec(self.size.width(), self.size.height(), self.resample::<1>(image.data()))
    }

    /// The rectified colour image.
    ///
    /// # Panics
    /// If `image` is not this rectifier's size.
    pub fn rgb(&self, image: &RgbImage) -> RgbImage {
        assert_eq!((image.width() as usize, image.height() as usize), (self.size.width(), self.size.height()), "rectifier size");
        let data = self.resample::<3>(image.as_raw());
        RgbImage::from_raw(image.width(), image.height(), data).expect("buffer matches the size")
    }

    /// Each pixel's nearest source pixel (row-major indices), for maps whose values must not be
    /// mixed (depths across an edge, validity).
    fn nearest_sources(&self) -> Vec<u32> {
        let (w, h) = (self.size.width(), self.size.height());
        match &self.map {
            Map::Identity => (0..(w * h) as u32).collect(),
            Map::Yaw { shift } => {
                let (k, q) = split_256(*shift);
                let k = k + i64::from(q >= 128);
                (0..w * h).map(|i| (i / w * w + (i as i64 % w as i64 + k).rem_euclid(w as i64) as usize) as u32).collect()
            }
            Map::General(map) => map.par_iter().map(|tap| tap.nearest(w) as u32).collect(),
        }
    }

    fn resample<const C: usize>(&self, src: &[u8]) -> Vec<u8> {
        let (w, h) = (self.size.width(), self.size.height());
        // Written whole below, so not zeroed first (a pass of its own).
        let mut out: Vec<u8> = Vec::with_capacity(w * h * C);
        let spare = &mut out.spare_capacity_mut()[..w * h * C];
        match &self.map {
            Map::Identity => spare.iter_mut().zip(src).for_each(|(o, &v)| {
                o.write(v);
            }),
            Map::Yaw { shift } => {
                // One shift and one pair of weights for every pixel: each row is copied once
                // around its ring (from the first tap's column), then blended with its neighbour
                // in place of a gather.
                let (k, q) = split_256(*shift);
                let start = k.rem_euclid(w as i64) as usize;
                let (q, p) = (u16::from(q), 256 - u16::from(q));
                spare.par_chunks_mut(w * C).zip(src.par_chunks(w * C)).for_each(|(row, line)| {
                    // Columns `start, start + 1, …` around the ring, and its first again.
                    let mut ext = Vec::with_capacity((w + 1) * C);
                    ext.extend_from_slice(&line[start * C..]);
                    ext.extend_from_slice(&line[..start * C]);
                    ext.extend_from_within(..C);
                    for (at, px) in row.iter_mut().enumerate() {
                        px.write(((p * u16::from(ext[at]) + q * u16::from(ext[at + C]) + 128) >> 8) as u8);
                    }
                });
            }
            Map::General(map) => spare.par_chunks_mut(w * C).zip(map.par_chunks(w)).for_each(|(row, taps)| {
                for (px, tap) in row.chunks_exact_mut(C).zip(taps) {
                    tap.sample::<C>(src, w, px);
                }
            }),
        }
        // SAFETY: every arm writes every byte of every row above.
        unsafe { out.set_len(w * h * C) };
        out
    }
}

/// The source pixel of every rectified pixel under a general rotation.
fn general_map(size: Equirect, rotation: Rotation) -> Vec<Tap> {
    let (w, h) = (size.width(), size.height());
    let m = rotation.matrix();
    let columns: Vec<(f64, f64)> = (0..w).map(|x| size.longitude(x as f64).sin_cos()).collect();
    let mut map = vec![Tap { at: 0, fx: 0, fy: 0, wrap: false, clamp: false }; w * h];
    let (col_per_rad, row_per_rad) = (w as f32 / (2.0 * PI), h as f32 / PI);
    map.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let (sl, cl) = size.latitude(y as f64).sin_cos();
        // Rᵀ·v is linear in (cos φ, sin φ) along a row: two vectors per row, then one multiply-add
        // per pixel and component.
        let a = apply_transpose(&m, [cl, 0.0, 0.0]);
        let b = apply_transpose(&m, [0.0, cl, 0.0]);
        let c = apply_transpose(&m, [0.0, 0.0, sl]);
        for (out, &(so, co)) in row.iter_mut().zip(&columns) {
            let s = [0, 1, 2].map(|i| (a[i] * co + b[i] * so + c[i]) as f32);
            let lon = atan2(s[1], s[0]);
            let lat = atan2(s[2], (s[0] * s[0] + s[1] * s[1]).sqrt());
            *out = Tap::new(w, h, (lon + PI) * col_per_rad - 0.5, (PI / 2.0 - lat) * row_per_rad - 0.5);
        }
    });
    map
}

/// A continuous coordinate as the pixel before it and the fraction past that pixel in 1/256, a
/// fraction that rounds to 256 moving to the next pixel.
fn split_256(v: f32) -> (i64, u8) {
    let f = v.floor();
    let q = ((v - f) * 256.0).round() as i64;
    if q == 256 { (f as i64 + 1, 0) } else { (f as i64, q as u8) }
}

/// One rectified pixel's bilinear source, found once per rotation: the index of the upper-left
/// source pixel, the fractions towards the right and lower ones in 1/256, and whether the right
/// one wraps to column 0 (the seam) or the lower one is the same row (clamped at a pole).
#[derive(Clone, Copy, Debug)]
struct Tap {
    at: u32,
    fx: u8,
    fy: u8,
    wrap: bool,
    clamp: bool,
}

impl Tap {
    fn new(w: usize, h: usize, x: f32, y: f32) -> Self {
        let (xi, fx) = split_256(x);
        let (yi, fy) = split_256(y);
        let x0 = xi.rem_euclid(w as i64) as usize;
        let (y0, fy, clamp) = if yi < 0 {
            (0, 0, false)
        } else if yi >= h as i64 - 1 {
            (h - 1, 0, true)
        } else {
            (yi as usize, fy, false)
        };
        Self { at: (y0 * w + x0) as u32, fx, fy, wrap: x0 + 1 == w, clamp }
    }

    /// The index of the source pixel nearest the sample.
    fn nearest(&self, w: usize) -> usize {
        let at = self.at as usize;
        let right = if self.wrap { at + 1 - w } else { at + 1 };
        let at = if self.fx >= 128 { right } else { at };
        if self.fy >= 128 && !self.clamp { at + w } else { at }
    }

    /// The sample, in integer arithmetic (weights out of 256 per axis, rounded once).
    #[inline]
    fn sample<const C: usize>(&self, src: &[u8], w: usize, out: &mut [std::mem::MaybeUninit<u8>]) {
        let at = self.at as usize;
        let right = if self.wrap { at + 1 - w } else { at + 1 };
        let down = if self.clamp { 0 } else { w };
        let (fx, fy) = (u32::from(self.fx), u32::from(self.fy));
        for c in 0..C {
            let v = |i: usize| u32::from(src[i * C + c]);
            let upper = v(at) * (256 - fx) + v(right) * fx;
            let lower = v(at + down) * (256 - fx) + v(right + down) * fx;
            out[c].write(((upper * (256 - fy) + lower * fy + (1 << 15)) >> 16) as u8);
        }
    }
}

/// `atan2` to about 1e-6 rad (2e-4 of a pixel at 1024 wide), without the libm call: an odd
/// least-squares polynomial of `atan` on [0, 1] and the octant folds.
#[inline]
fn atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let (num, den) = if ay > ax { (ax, ay) } else { (ay, ax) };
    if den == 0.0 {
        return 0.0;
    }
    let t = num / den;
    let t2 = t * t;
    let mut r = t
        * (0.999_996_85
            + t2 * (-0.333_179_52
                + t2 * (0.198_057_38 + t2 * (-0.132_105_28 + t2 * (0.079_049_32 + t2 * (-0.033_022_91 + t2 * 0.006_602_4))))));
    if ay > ax {
        r = PI / 2.0 - r;
    }
    if x < 0.0 {
        r = PI - r;
    }
    if y < 0.0 { -r } else { r }
}

impl Rectifier {
    /// Each rectified pixel's sampling fractions (columns, rows) in 1/256: how far between pixels
    /// its bilinear sample fell, which sets how much it was blurred.
    fn fractions(&self) -> Fractions<'_> {
        match &self.map {
            Map::Identity => Fractions::Whole,
            Map::Yaw { shift } => Fractions::Constant([split_256(*shift).1, 0]),
            Map::General(map) => Fractions::PerPixel(map),
        }
    }
}

/// Where between pixels a rectified image's samples fell (see [`Rectifier::fractions`]).
#[derive(Clone, Copy)]
enum Fractions<'a> {
    /// On pixels: the image is not resampled.
    Whole,
    /// The same for every pixel (a yaw).
    Constant([u8; 2]),
    PerPixel(&'a [Tap]),
}

impl Fractions<'_> {
    #[inline]
    fn at(self, i: usize) -> [u8; 2] {
        match self {
            Self::Whole => [0, 0],
            Self::Constant(f) => f,
            Self::PerPixel(map) => [map[i].fx, map[i].fy],
        }
    }
}

/// Per pixel of an image sampled at the fractions `own`, the weights (1/256, along rows and along
/// columns) of the kernels that bring it up to the blur of the fractions `other`
/// ([`make_up_weight`]); `None` where no pixel needs any.
fn make_up_weights(size: Equirect, own: Fractions<'_>, other: Fractions<'_>) -> Option<Vec<[u8; 2]>> {
    if matches!(other, Fractions::Whole) || size.width() < 3 {
        return None;
    }
    let weights: Vec<[u8; 2]> = (0..size.pixels())
        .into_par_iter()
        .map(|i| {
            let (a, b) = (own.at(i), other.at(i));
            [0, 1].map(|axis| make_up_weight(a[axis], b[axis]) as u8)
        })
        .collect();
    weights.iter().any(|&w| w != [0, 0]).then_some(weights)
}

/// The weight `a`, in 1/256, of the kernel `[a, 1 − 2a, a]` that brings a sample at fraction
/// `own` (1/256) up to the blur of one at `other`: a bilinear sample at fraction `f` has variance
/// `f·(1 − f)`, the kernel `2a`, and variances add. 0 where `own` is already the more blurred;
/// at most 32 (⅛, half-way against a whole pixel).
#[inline]
fn make_up_weight(own: u8, other: u8) -> u32 {
    let variance = |q: u8| u32::from(q) * (256 - u32::from(q));
    // Variances in 1/65536 px²; a = Δ/2 px² is Δ/512 in 1/256, rounded.
    (variance(other).saturating_sub(variance(own)) + 256) / 512
}

/// The rotation from the rectified frame, whose +Z is the baseline, to the bottom camera's frame:
/// the smallest rotation taking +Z to the unit vector `direction` (the identity for a vertical
/// baseline), so that the rectified images keep the bottom camera's longitudes as far as they can.
pub fn baseline_frame(direction: Vec3) -> Mat3 {
    let axis = cross(VERTICAL, direction);
    let sin = norm(axis);
    if sin == 0.0 {
        return axis_angle([0.0; 3]);
    }
    let angle = sin.atan2(direction[2]);
    axis_angle(axis.map(|c| c * angle / sin))
}

/// Everything that takes one rig's pair into the frame SGM matches in, and SGM's maps back: the
/// top image's rectifier and, for a tilted baseline, the bottom image's and the way back.
pub struct Rectification {
    size: Equirect,
    /// The orientation it was made for: the top camera's rotation and the baseline's direction
    /// (a rig's baseline and nearest depth do not enter it).
    top_rotation: Rotation,
    baseline_direction: Vec3,
    top: Rectifier,
    /// `None` for a vertical baseline: the bottom image and SGM's maps stay where they are.
    tilt: Option<Tilt>,
    /// The top and the bottom image's make-up weights ([`make_up_weights`]), found once.
    make_up: [Option<Vec<[u8; 2]>>; 2],
}

struct Tilt {
    bottom: Rectifier,
    /// Each bottom-grid pixel's nearest pixel of the rectified frame (SGM's maps back).
    back: Vec<u32>,
}

impl Rectification {
    /// The rectification of `rig`'s images of `size`. With `B` the [`baseline_frame`] and `R` the
    /// top camera's rotation, the rectified bottom image at the direction `v` is the raw one at
    /// `B·v`, and the rectified top image is the raw one at `Rᵀ·B·v`.
    pub fn new(size: Equirect, rig: &Rig) -> Self {
        let r = rig.top_rotation();
        let b = baseline_frame(rig.baseline_direction());
        let tilt = (moves_pixels_by(size, Rotation::from_matrix(&b)) >= NEGLIGIBLE_PX).then(|| Tilt {
            bottom: Rectifier::new(size, Rotation::from_matrix(&transpose(&b))),
            back: Rectifier::new(size, Rotation::from_matrix(&b)).nearest_sources(),
        });
        let top = match tilt {
            // The rectifier of rotation `M` samples the raw image at `Mᵀ·v`: `M = Bᵀ·R`.
            Some(_) => Rectifier::new(size, Rotation::from_matrix(&mat_mul(&transpose(&b), &r.matrix()))),
            None => Rectifier::new(size, r),
        };
        let (t, b) = (top.fractions(), tilt.as_ref().map_or(Fractions::Whole, |t| t.bottom.fractions()));
        let make_up = [make_up_weights(size, t, b), make_up_weights(size, b, t)];
        Self { size, top_rotation: r, baseline_direction: rig.baseline_direction(), top, tilt, make_up }
    }

    /// Nothing is resampled: the rig is aligned (or too nearly so to matter).
    pub fn is_identity(&self) -> bool {
        self.top.is_identity() && self.tilt.is_none()
    }

    /// Whether the baseline is tilted enough for both images to be resampled.
    pub fn is_tilted(&self) -> bool {
        self.tilt.is_some()
    }

    /// Whether this is the rectification of `rig`'s orientation at `size` (a cached one can be
    /// reused for any rig of that orientation).
    pub fn is_for(&self, size: Equirect, rig: &Rig) -> bool {
        self.size == size && self.top_rotation == rig.top_rotation() && self.baseline_direction == rig.baseline_direction()
    }

    /// Bytes held by the sampling maps and the make-up weights.
    pub fn bytes(&self) -> usize {
        let make_up: usize = self.make_up.iter().flatten().map(|w| std::mem::size_of_val(w.as_slice())).sum();
        self.top.bytes() + self.tilt.as_ref().map_or(0, |t| t.bottom.bytes() + std::mem::size_of_val(t.back.as_slice())) + make_up
    }

    /// The grey pair SGM matches: both images in the rectified frame, and each pixel of the less
    /// blurred image given the blur the other's resampling put there (see the module docs), so
    /// their censuses agree where texture is fine. An aligned rig returns the images unchanged,
    /// bit for bit.
    pub fn grey_pair(&self, top: Plane<u8>, bottom: Plane<u8>) -> (Plane<u8>, Plane<u8>) {
        if self.is_identity() {
            return (top, bottom);
        }
        let (top, bottom) = match &self.tilt {
            Some(t) => rayon::join(|| self.top.grey(&top), || t.bottom.grey(&bottom)),
            None => (self.top.grey(&top), bottom),
        };
        let [t, b] = &self.make_up;
        rayon::join(|| make_up(top, t.as_deref()), || make_up(bottom, b.as_deref()))
    }

    /// For a tilted baseline, each bottom-grid pixel's nearest pixel of the rectified frame
    /// (row-major indices): where [`crate::sgm::Sgm::compute_rectified`] reads its maps.
    pub(crate) fn bottom_grid_sources(&self) -> Option<&[u32]> {
        self.tilt.as_ref().map(|t| t.back.as_slice())
    }
}

/// `p` given per pixel the kernels `[a, 1 − 2a, a]` of `weights` (1/256; see
/// [`make_up_weights`]): along rows (wrapping at the seam), then along columns (clamped at the
/// poles). Unchanged without weights.
fn make_up(p: Plane<u8>, weights: Option<&[[u8; 2]]>) -> Plane<u8> {
    let Some(weights) = weights else { return p };
    let (w, h) = (p.width(), p.height());
    let src = p.data();
    // Fixed point, weights out of 256: rows hold 256 × the row-filtered value (≤ 65 280, a u16);
    // a column sum is ≤ 256 × that (a u32), rounded back by a shift of 16.
    // Both planes are written whole, so they are not zeroed first (a pass of its own).
    let mut rows: Vec<u16> = Vec::with_capacity(w * h);
    rows.spare_capacity_mut()[..w * h].par_chunks_mut(w).zip(src.par_chunks(w)).zip(weights.par_chunks(w)).for_each(|((out, line), wts)| {
        let at = |x: usize| u32::from(line[x]);
        let tap = |x: usize, left: u32, right: u32| {
            let a = u32::from(wts[x][0]);
            (a * (left + right) + (256 - 2 * a) * at(x)) as u16
        };
        out[0].write(tap(0, at(w - 1), at(1)));
        for x in 1..w - 1 {
            out[x].write(tap(x, at(x - 1), at(x + 1)));
        }
        out[w - 1].write(tap(w - 1, at(w - 2), at(0)));
    });
    // SAFETY: every row of `w · h` was written above.
    unsafe { rows.set_len(w * h) };
    let mut out: Vec<u8> = Vec::with_capacity(w * h);
    out.spare_capacity_mut()[..w * h].par_chunks_mut(w).zip(weights.par_chunks(w)).enumerate().for_each(|(y, (line, wts))| {
        let up = &rows[y.saturating_sub(1) * w..][..w];
        let down = &rows[(y + 1).min(h - 1) * w..][..w];
        let here = &rows[y * w..][..w];
        for ((((o, u), d), c), wt) in line.iter_mut().zip(up).zip(down).zip(here).zip(wts) {
            let a = u32::from(wt[1]);
            o.write(((a * (u32::from(*u) + u32::from(*d)) + (256 - 2 * a) * u32::from(*c) + (1 << 15)) >> 16) as u8);
        }
    });
    // SAFETY: every row of `w · h` was written above.
    unsafe { out.set_len(w * h) };
    Plane::from_vec(w, h, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Vec3, dot};
    use crate::rig::apply;

    /// A smooth function of direction, so cubic sampling is accurate and any error in the
    /// mapping itself shows.
    fn pattern(v: Vec3) -> f64 {
        let a = [0.6, -0.3, 0.74];
        127.5 + 90.0 * dot(v, a) + 30.0 * (3.0 * v[0]).sin() * v[1]
    }

    fn render(size: Equirect, f: impl Fn(Vec3) -> f64) -> Plane<u8> {
        let (w, h) = (size.width(), size.height());
        let data = (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).map(|(x, y)| f(size.ray(x as f64, y as f64)).round().clamp(0.0, 255.0) as u8).collect();
        Plane::from_vec(w, h, data)
    }

    fn mean_abs(a: &Plane<u8>, b: &Plane<u8>, rows: std::ops::Range<usize>) -> f64 {
        let w = a.width();
        let n = rows.len() * w;
        rows.flat_map(|y| (0..w).map(move |x| (x, y))).map(|(x, y)| (f64::from(*a.get(x, y)) - f64::from(*b.get(x, y))).abs()).sum::<f64>() / n as f64
    }

    #[test]
    fn atan2_matches_the_library_everywhere() {
        let mut worst = 0.0f32;
        for i in 0..2000 {
            let a = i as f32 * 0.0031 - 3.1;
            for r in [1e-3f32, 0.7, 5.0] {
                let (y, x) = (r * a.sin(), r * a.cos());
                worst = worst.max((atan2(y, x) - y.atan2(x)).abs());
            }
        }
        assert!(worst < 2e-6, "{worst}");
    }

    #[test]
    fn the_identity_changes_nothing() {
        let size = Equirect::new(64, 32).unwrap();
        let img = render(size, pattern);
        assert_eq!(Rectifier::new(size, Rotation::IDENTITY).grey(&img), img);
    }

    #[test]
    fn rectified_image_is_the_raw_image_seen_through_the_rotation() {
        // The raw top image of a camera turned by R shows, at its own direction u, the scene at R·u.
        // Rectified, it must show the scene at v itself, as the bottom camera's frame does.
        let size = Equirect::new(256, 128).unwrap();
        for rot in [Rotation::new(2.5, -1.5, 3.0).unwrap(), Rotation::new(-3.0, 0.0, 0.0).unwrap(), Rotation::new(0.0, 3.0, 0.0).unwrap()] {
            let m = rot.matrix();
            let raw = render(size, |u| pattern(apply(&m, u)));
            let truth = render(size, pattern);
            let rectified = Rectifier::new(size, rot).grey(&raw);
            let err = mean_abs(&rectified, &truth, 4..124);
            assert!(err < 0.6, "{rot:?}: mean error {err} grey levels");
        }
    }

    #[test]
    fn rotating_and_rotating_back_is_the_identity_up_to_sampling() {
        let size = Equirect::new(256, 128).unwrap();
        let img = render(size, pattern);
        let rot = Rotation::new(2.0, 1.0, -2.5).unwrap();
        let turned = Rectifier::new(size, rot).grey(&img);
        // The inverse of Rz·Ry·Rx as angles: read back from the transposed matrix.
        let m = rot.matrix();
        let inverse = Rotation::from_matrix(&transpose(&m));
        let back = Rectifier::new(size, inverse).grey(&turned);
        let err = mean_abs(&back, &img, 4..124);
        assert!(err < 0.7, "mean error {err} grey levels");
        // A wrong inverse (the same rotation again) is far off: the test can fail.
        let wrong = Rectifier::new(size, rot).grey(&turned);
        assert!(mean_abs(&wrong, &img, 4..124) > 3.0 * err.max(0.3));
    }

    #[test]
    fn yaw_shift_agrees_with_the_general_map_and_wraps_at_the_seam() {
        let size = Equirect::new(128, 64).unwrap();
        let img = render(size, pattern);
        let yaw = Rotation::new(7.3, 0.0, 0.0).unwrap();
        let fast = Rectifier::new(size, yaw).grey(&img);
        let general = Rectifier { size, rotation: yaw, map: Map::General(general_map(size, yaw)) }.grey(&img);
        let differing = fast.data().iter().zip(general.data()).filter(|(a, b)| a.abs_diff(**b) > 1).count();
        assert_eq!(differing, 0);
        // Whole columns: an exact copy shifted, including across the seam.
        let one = Rectifier::new(size, Rotation::new(360.0 / 128.0 * 3.0, 0.0, 0.0).unwrap()).grey(&img);
        for y in 0..64 {
            for x in 0..128 {
                assert_eq!(*one.get(x, y), *img.get((x + 128 - 3) % 128, y));
            }
        }
    }

    #[test]
    fn the_bottom_image_is_blurred_only_as_far_as_the_top_image_was_resampled() {
        let size = Equirect::new(128, 64).unwrap();
        let (top, bottom) = (render(size, pattern), render(size, |v| pattern([v[1], v[2], v[0]])));
        let rig = |yaw: f64| Rig::new(0.2, 0.5).unwrap().with_top_rotation(Rotation::new(yaw, 0.0, 0.0).unwrap());
        // Identity: both unchanged, bit for bit.
        let same = Rectification::new(size, &rig(0.0)).grey_pair(top.clone(), bottom.clone());
        assert_eq!(same, (top.clone(), bottom.clone()));
        // Whole columns: an exact shift, and the bottom image is not filtered.
        let whole = Rectifier::new(size, Rotation::new(360.0 / 128.0 * 5.0, 0.0, 0.0).unwrap());
        let (t, b) = Rectification::new(size, &rig(360.0 / 128.0 * 5.0)).grey_pair(top.clone(), bottom.clone());
        assert_eq!(b, bottom);
        assert_eq!(t, whole.grey(&top));
        // Half a column: the top image is the mean of two columns (variance ¼ along rows), the
        // bottom image gets [⅛, ¾, ⅛] along rows (variance ¼) and nothing along columns.
        let (t, b) = Rectification::new(size, &rig(360.0 / 128.0 * 2.5)).grey_pair(top.clone(), bottom.clone());
        let at = |p: &Plane<u8>, x: i64, y: usize| f64::from(*p.get(x.rem_euclid(128) as usize, y));
        for (x, y) in [(0, 0), (5, 17), (127, 40), (64, 63)] {
            let xi = x as i64;
            // The source column of x is x − 2.5 (the scene turns by −yaw in the raw image).
            let expected_top = (at(&top, xi - 3, y) + at(&top, xi - 2, y)) / 2.0;
            assert!((f64::from(*t.get(x, y)) - expected_top).abs() <= 0.5 + 1e-9, "top ({x}, {y})");
            let expected_bottom = (at(&bottom, xi - 1, y) + 6.0 * at(&bottom, xi, y) + at(&bottom, xi + 1, y)) / 8.0;
            assert!((f64::from(*b.get(x, y)) - expected_bottom).abs() <= 0.5 + 1e-9, "bottom ({x}, {y})");
        }
    }

    /// With pitch and roll each bottom pixel gets, along each axis, the variance that the top
    /// image's bilinear sample has there: `f·(1 − f)` for the fraction `f` of its source, found
    /// here from the rotation in double precision.
    #[test]
    fn each_bottom_pixel_gets_the_blur_of_its_top_sample() {
        let size = Equirect::new(128, 64).unwrap();
        let (top, bottom) = (render(size, pattern), render(size, |v| pattern([v[1], v[2], v[0]])));
        let rot = Rotation::new(0.7, 2.0, -1.5).unwrap();
        let rig = Rig::new(0.2, 0.5).unwrap().with_top_rotation(rot);
        let (_, b) = Rectification::new(size, &rig).grey_pair(top, bottom.clone());
        let m = rot.matrix();
        let at = |x: i64, y: i64| f64::from(*bottom.get(x.rem_euclid(128) as usize, y.clamp(0, 63) as usize));
        let mut checked = 0;
        for (x, y) in [(3usize, 20usize), (40, 31), (77, 12), (100, 45), (127, 33), (64, 50)] {
            let (lon, lat) = crate::geometry::lon_lat(apply_transpose(&m, size.ray(x as f64, y as f64)));
            let frac = |v: f64| v - v.floor();
            let (fx, fy) = (frac(size.column(lon)), frac(size.row(lat)));
            let (ax, ay) = (fx * (1.0 - fx) / 2.0, fy * (1.0 - fy) / 2.0);
            let row = |dy: i64| ax * (at(x as i64 - 1, y as i64 + dy) + at(x as i64 + 1, y as i64 + dy)) + (1.0 - 2.0 * ax) * at(x as i64, y as i64 + dy);
            let expected = ay * (row(-1) + row(1)) + (1.0 - 2.0 * ay) * row(0);
            // Weights in 1/256: within a grey level of the exact kernel.
            assert!((f64::from(*b.get(x, y)) - expected).abs() <= 1.0, "({x}, {y}): {} against {expected:.2}", b.get(x, y));
            checked += usize::from(ax > 0.02 || ay > 0.02);
        }
        assert!(checked >= 3, "the pixels checked must be blurred");
    }

    /// A scene at infinity (no parallax) seen by a turned top camera: rectified, the top image is
    /// the bottom image up to the resampling's blur, and the bottom image given that blur agrees
    /// with it better than the sharp one does.
    #[test]
    fn the_made_up_blur_brings_the_pair_together() {
        let size = Equirect::new(256, 128).unwrap();
        // Fine texture: a few pixels per period, where the bilinear blur shows.
        let fine = |v: Vec3| 127.5 + 60.0 * (40.0 * v[0] + 13.0 * v[2]).sin() + 40.0 * (31.0 * v[1] - 17.0 * v[2]).cos();
        let rot = Rotation::new(1.3, -2.2, 1.7).unwrap();
        let m = rot.matrix();
        let raw_top = render(size, |u| fine(apply(&m, u)));
        let bottom = render(size, fine);
        let rig = Rig::new(0.2, 0.5).unwrap().with_top_rotation(rot);
        let (t, b) = Rectification::new(size, &rig).grey_pair(raw_top, bottom.clone());
        let (sharp, made_up) = (mean_abs(&t, &bottom, 8..120), mean_abs(&t, &b, 8..120));
        eprintln!("rectified top against the bottom image: sharp {sharp:.3}, made up {made_up:.3} grey levels");
        assert!(made_up < 0.5 * sharp, "made up {made_up} against sharp {sharp}");
    }

    #[test]
    fn a_rotation_under_a_tenth_of_a_pixel_is_left_alone() {
        let size = Equirect::new(1024, 512).unwrap();
        // 0.03° about any axis is 0.085 px at 1024 wide; 0.04° is 0.114 px.
        assert!(Rectifier::new(size, Rotation::new(0.0, 0.03, 0.0).unwrap()).is_identity());
        assert!(Rectifier::new(size, Rotation::new(0.02, -0.015, 0.01).unwrap()).is_identity());
        assert!(!Rectifier::new(size, Rotation::new(0.0, 0.0, 0.04).unwrap()).is_identity());
        assert!((moves_pixels_by(size, Rotation::new(1.0, 0.0, 0.0).unwrap()) - 1024.0 / 360.0).abs() < 1e-9);
        // Pitch and roll that small with a real yaw: the yaw's exact row shift.
        let yaw = Rectifier::new(size, Rotation::new(1.0, 0.02, -0.01).unwrap());
        assert!(matches!(yaw.map, Map::Yaw { .. }));
        // At half the width the same angle is half as many pixels.
        assert!(Rectifier::new(Equirect::new(512, 256).unwrap(), Rotation::new(0.0, 0.0, 0.04).unwrap()).is_identity());
    }

    #[test]
    fn the_baseline_frame_takes_up_to_the_baseline_by_the_smallest_rotation() {
        assert_eq!(baseline_frame(VERTICAL), axis_angle([0.0; 3]));
        let d = crate::rig::baseline_direction([0.05, -0.08, 1.0]).unwrap();
        let b = baseline_frame(d);
        let up = apply(&b, VERTICAL);
        assert!((0..3).all(|i| (up[i] - d[i]).abs() < 1e-12), "{up:?} vs {d:?}");
        // A rotation (orthonormal, det 1) about an axis in the horizontal plane: the horizontal
        // direction across that axis is the one that tilts, the axis itself stays.
        let bt = transpose(&b);
        let id = mat_mul(&b, &bt);
        assert!((0..3).all(|i| (0..3).all(|j| (id[i][j] - f64::from(u8::from(i == j))).abs() < 1e-12)));
        assert!((crate::rig::det3(&b) - 1.0).abs() < 1e-12);
        let axis = crate::geometry::normalize(cross(VERTICAL, d));
        let kept = apply(&b, axis);
        assert!((0..3).all(|i| (kept[i] - axis[i]).abs() < 1e-12));
    }

    #[test]
    fn a_vertical_aligned_rig_resamples_nothing_and_maps_come_back_unchanged() {
        let size = Equirect::new(64, 32).unwrap();
        let rig = Rig::new(0.2, 0.5).unwrap();
        let r = Rectification::new(size, &rig);
        assert!(r.is_identity() && !r.is_tilted() && r.bytes() == 0);
        let (top, bottom) = (render(size, pattern), render(size, |v| pattern([v[1], v[2], v[0]])));
        assert_eq!(r.grey_pair(top.clone(), bottom.clone()), (top, bottom));
        assert!(r.bottom_grid_sources().is_none());
        // A tilt under a tenth of a pixel is no tilt.
        let tiny = rig.with_baseline_direction([1e-5, 0.0, 1.0]).unwrap();
        assert!(Rectification::new(size, &tiny).is_identity());
    }

    /// The nearest-value map back from the rectified frame takes each pixel to the rectified
    /// pixel nearest its own direction: a map of every pixel's direction, turned into the
    /// baseline's frame and back, reads each pixel's own direction to within a pixel.
    #[test]
    fn maps_come_back_to_the_bottom_grid_by_their_nearest_pixel() {
        let size = Equirect::new(256, 128).unwrap();
        let rig = Rig::new(0.2, 0.5).unwrap().with_baseline_direction([0.06, 0.03, 1.0]).unwrap();
        let r = Rectification::new(size, &rig);
        assert!(r.is_tilted() && !r.is_identity());
        let b = baseline_frame(rig.baseline_direction());
        // The rectified frame's map of its pixels' directions in the bottom camera's frame.
        let (w, h) = (size.width(), size.height());
        let sources = r.bottom_grid_sources().expect("a tilted baseline's map back");
        let px = size.rad_per_px();
        for y in 4..h - 4 {
            for x in 0..w {
                // The source pixel's direction in the rectified frame, in the bottom camera's.
                let s = sources[y * w + x] as usize;
                let v = apply(&b, size.ray((s % w) as f64, (s / w) as f64));
                let angle = dot(v, size.ray(x as f64, y as f64)).clamp(-1.0, 1.0).acos();
                assert!(angle <= 0.75 * px, "({x}, {y}): {:.2} px away", angle / px);
            }
        }
    }

    /// A rectification depends on the rig's orientation only, so one made (and cached) for one rig
    /// serves another of the same orientation: the depth must come from the rig matched, not from
    /// the one the rectification was made for.
    #[test]
    fn a_rectification_serves_every_rig_of_its_orientation() {
        use crate::sgm::{Sgm, SgmParams, luma};
        use crate::synth::{Preset, Scene, render_view};
        let size = Equirect::new(256, 128).unwrap();
        let short = Rig::new(0.26, 0.5).unwrap().with_baseline_direction([0.04, -0.035, 1.0]).unwrap();
        let long = Rig::new(0.52, 0.5).unwrap().with_baseline_direction([0.04, -0.035, 1.0]).unwrap();
        let r = Rectification::new(size, &short);
        assert!(r.is_tilted() && r.is_for(size, &long));
        let scene = Scene::generate(Preset::Standard, 31, 0);
        let (top, bottom) = (render_view(&scene, size, short.top_centre()), render_view(&scene, size, [0.0; 3]));
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let (t, b) = pool.install(|| r.grey_pair(luma(&top.color), luma(&bottom.color)));
        let params = SgmParams { num_disparities: SgmParams::disparities_for_min_depth(size, 0.26, 0.5), ..SgmParams::default() };
        let depth = |rig: &Rig| Sgm::new(params.clone()).compute_rectified(&pool, crate::pair::StereoPair::new(&t, &b).unwrap(), rig, &r).unwrap().depth_m;
        let (near, far) = (depth(&short), depth(&long));
        let mut valid = 0;
        for (n, f) in near.data().iter().zip(far.data()) {
            if n.is_finite() {
                valid += 1;
                assert!((f / n - 2.0).abs() < 1e-5, "{f} against {n}: the depth of twice the baseline");
            }
        }
        assert!(valid > 1000, "{valid} valid pixels");
    }

    /// A baseline tilted by 3° bends the epipolar curves off the columns: SGM on the images as
    /// they are loses most of its matches, and through the rectification it matches as on a
    /// vertical rig, its depth back in the bottom camera's grid against the exact depth.
    #[test]
    fn a_tilted_baseline_is_matched_in_its_own_frame() {
        use crate::sgm::{Sgm, SgmParams, luma};
        use crate::synth::{Preset, Scene, render_view};
        let size = Equirect::new(512, 256).unwrap();
        let baseline = 0.26;
        let scene = Scene::generate(Preset::Standard, 31, 0);
        let bottom = render_view(&scene, size, [0.0; 3]);
        let vertical = Rig::new(baseline, 0.5).unwrap();
        let tilted = vertical.with_baseline_direction([0.04, -0.035, 1.0]).unwrap();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let params = SgmParams { num_disparities: SgmParams::disparities_for_min_depth(size, baseline, 0.5), ..SgmParams::default() };
        // Abs Rel and coverage of the valid pixels within 60° of the horizon.
        let score = |rig: &Rig, rectify: bool| {
            let top = render_view(&scene, size, rig.top_centre());
            // Taken as vertical: matched through the vertical rig's (empty) rectification.
            let matched = if rectify { rig } else { &vertical };
            let r = Rectification::new(size, matched);
            let (t, b) = pool.install(|| r.grey_pair(luma(&top.color), luma(&bottom.color)));
            let out = Sgm::new(params.clone()).compute_rectified(&pool, crate::pair::StereoPair::new(&t, &b).unwrap(), matched, &r).unwrap();
            let (mut err, mut valid, mut n) = (0.0, 0, 0);
            for y in size.height() / 6..size.height() * 5 / 6 {
                for x in 0..size.width() {
                    let (d, g) = (f64::from(*out.depth_m.get(x, y)), f64::from(*bottom.depth.get(x, y)));
                    n += 1;
                    if d.is_finite() && g.is_finite() && g > 0.0 {
                        valid += 1;
                        err += (d - g).abs() / g;
                    }
                }
            }
            (err / valid.max(1) as f64, valid as f64 / n as f64)
        };
        let (reference, reference_cov) = score(&vertical, true);
        let (as_vertical, as_vertical_cov) = score(&tilted, false);
        let (rectified, rectified_cov) = score(&tilted, true);
        eprintln!("vertical {reference:.4} ({reference_cov:.3}), tilted as vertical {as_vertical:.4} ({as_vertical_cov:.3}), rectified {rectified:.4} ({rectified_cov:.3})");
        assert!(reference < 0.03, "{reference}");
        assert!(as_vertical_cov < 0.75 * reference_cov || as_vertical > 2.0 * reference, "a tilted baseline taken as vertical: {as_vertical} ({as_vertical_cov})");
        assert!(rectified < 1.3 * reference && rectified < 0.03, "rectified Abs Rel {rectified} against {reference}");
        assert!(rectified_cov > 0.8 * reference_cov, "rectified coverage {rectified_cov} against {reference_cov}");
    }
}
