//! Equirectangular images and the geometry of two 360° cameras on one vertical axis.
//!
//! # Conventions (used by every module of the project)
//! * An equirectangular image has width `W = 2·H`. Column `x` maps to longitude
//!   `φ = (x + 0.5)·2π/W − π` and row `y` to latitude `θ = π/2 − (y + 0.5)·π/H`, so row 0 looks
//!   (almost) straight up and the image centre looks along `+X`.
//! * World frame: right-handed, `+Z` up. A ray at (φ, θ) has direction
//!   `(cos θ·cos φ, cos θ·sin φ, sin θ)`.
//! * The rig: the **bottom camera is the reference** (3D60's `Left_Down`) and sits at the origin; the
//!   top camera (`Up`) is `B` metres above it, at `(0, 0, B)`. Every per-pixel output of the project
//!   (depth, disparity, confidence) lives in the bottom camera's pixel grid, and *depth* means the
//!   radial distance from the bottom camera's centre, in metres.
//! * Angular disparity `d = θ_bottom − θ_top` (radians, ≥ 0 for points in front of both cameras):
//!   seen from the higher camera a point is lower, so it appears at a larger row in the top image.
//!
//! # Exact triangulation and the paper's small-angle form
//! The bottom camera, the top camera and the point form a triangle with the baseline `B` as one side
//! and the disparity `d` as the angle at the point. The angle at the top camera is `π/2 + θ_top` and
//! the angle at the bottom camera is `π/2 − θ_bottom`; the law of sines gives
//!
//! ```text
//! ρ_bottom = B·cos θ_top    / sin d
//! ρ_top    = B·cos θ_bottom / sin d
//! ```
//!
//! The paper writes `depth = B·cos(lat)/disparity`: this is the small-angle form (`sin d ≈ d`, and the
//! latitude of either camera used for `cos`). Its relative error is about `d·tan θ` from using the
//! wrong camera's latitude plus `d²/6` from `sin d ≈ d`: at 3D60's B = 0.26 m and 1 m depth this is
//! 2 % at the equator, 11 % at 30° and 22 % at 60° latitude (at 3 m: 0.2 %, and 7 % at 60°), which
//! is why the project always uses the exact
//! law of sines ([`depth_from_disparity`]); [`small_angle_depth`] exists only for comparison.

use std::f64::consts::PI;

/// A 3-vector in the world frame (metres, or a unit direction).
pub type Vec3 = [f64; 3];

/// Size of an equirectangular image; validated to satisfy `W = 2·H`, `H > 0`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Equirect {
    width: usize,
    height: usize,
}

/// Why a size is not a valid equirectangular size.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum GeometryError {
    #[error("image is {width}×{height}: an equirectangular panorama must have width = 2 × height and a non-zero size")]
    NotEquirect { width: usize, height: usize },
}

impl Equirect {
    /// # Errors
    /// [`GeometryError::NotEquirect`] unless `width == 2·height` and `height > 0`.
    pub fn new(width: usize, height: usize) -> Result<Self, GeometryError> {
        if height == 0 || width != 2 * height {
            return Err(GeometryError::NotEquirect { width, height });
        }
        Ok(Self { width, height })
    }

    /// The size for a given height (`W = 2·H`). Panics on zero: callers pass constants.
    pub fn with_height(height: usize) -> Self {
        Self::new(2 * height, height).expect("height must be > 0")
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn pixels(&self) -> usize {
        self.width * self.height
    }

    /// Angular size of one row (and one column): `π/H` radians.
    pub fn rad_per_px(&self) -> f64 {
        PI / self.height as f64
    }

    /// Longitude of (continuous) column `x`, pixel centres at `x + 0.5`.
    pub fn longitude(&self, x: f64) -> f64 {
        (x + 0.5) * 2.0 * PI / self.width as f64 - PI
    }

    /// Latitude of (continuous) row `y`.
    pub fn latitude(&self, y: f64) -> f64 {
        PI / 2.0 - (y + 0.5) * PI / self.height as f64
    }

    /// Continuous column of a longitude, in `[−0.5, W − 0.5)` for φ in `[−π, π)`.
    pub fn column(&self, lon: f64) -> f64 {
        (lon + PI) * self.width as f64 / (2.0 * PI) - 0.5
    }

    /// Continuous row of a latitude.
    pub fn row(&self, lat: f64) -> f64 {
        (PI / 2.0 - lat) * self.height as f64 / PI - 0.5
    }

    /// Unit ray through (continuous) pixel `(x, y)`.
    pub fn ray(&self, x: f64, y: f64) -> Vec3 {
        direction(self.longitude(x), self.latitude(y))
    }

    /// Continuous pixel `(x, y)` seen along direction `v` (need not be unit length; must be non-zero).
    /// `x` is wrapped into `[−0.5, W − 0.5)`.
    pub fn pixel(&self, v: Vec3) -> (f64, f64) {
        let (lon, lat) = lon_lat(v);
        (self.column(lon), self.row(lat))
    }

    /// Angular disparity of a disparity measured in rows.
    pub fn disparity_rad(&self, rows: f64) -> f64 {
        rows * self.rad_per_px()
    }

    /// Disparity in rows of an angular disparity.
    pub fn disparity_rows(&self, rad: f64) -> f64 {
        rad / self.rad_per_px()
    }
}

/// Unit direction of longitude/latitude.
pub fn direction(lon: f64, lat: f64) -> Vec3 {
    let (sl, cl) = lat.sin_cos();
    let (so, co) = lon.sin_cos();
    [cl * co, cl * so, sl]
}

/// Longitude in `[−π, π)` and latitude in `[−π/2, π/2]` of a non-zero vector.
pub fn lon_lat(v: Vec3) -> (f64, f64) {
    let horizontal = v[0].hypot(v[1]);
    let mut lon = v[1].atan2(v[0]);
    if lon >= PI {
        lon -= 2.0 * PI;
    }
    (lon, v[2].atan2(horizontal))
}

/// A vertical stereo rig: the top camera `baseline_m` metres above the bottom (reference) camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VerticalRig {
    pub baseline_m: f64,
}

impl VerticalRig {
    /// 3D60's vertical baseline (`Left_Down` ↔ `Up`).
    pub const BASELINE_3D60_M: f64 = 0.26;

    pub fn new(baseline_m: f64) -> Self {
        Self { baseline_m }
    }

    /// Centre of the top camera in the bottom camera's frame.
    pub fn top_centre(&self) -> Vec3 {
        [0.0, 0.0, self.baseline_m]
    }

    /// Latitude under which the top camera sees the point that the bottom camera sees at latitude
    /// `lat_bottom` and radial distance `depth_bottom_m`.
    pub fn top_latitude(&self, lat_bottom: f64, depth_bottom_m: f64) -> f64 {
        let horizontal = depth_bottom_m * lat_bottom.cos();
        let vertical = depth_bottom_m * lat_bottom.sin() - self.baseline_m;
        vertical.atan2(horizontal)
    }

    /// Exact angular disparity `θ_bottom − θ_top` of a point at bottom latitude `lat_bottom` and
    /// bottom radial distance `depth_bottom_m`.
    pub fn disparity_from_depth(&self, lat_bottom: f64, depth_bottom_m: f64) -> f64 {
        lat_bottom - self.top_latitude(lat_bottom, depth_bottom_m)
    }

    /// Exact radial distance from the **bottom** camera (law of sines) for a point seen at bottom
    /// latitude `lat_bottom` with angular disparity `disparity` (radians). Returns `+∞` for
    /// `disparity ≤ 0` (no parallax: at or beyond infinity) and NaN for a disparity that no point in
    /// front of both cameras can have (`θ_top = θ_bottom − d < −π/2`).
    pub fn depth_from_disparity(&self, lat_bottom: f64, disparity: f64) -> f64 {
        depth_from_disparity(self.baseline_m, lat_bottom, disparity)
    }

    /// Exact radial distance from the **top** camera: `ρ_top = B·cos θ_bottom / sin d`.
    pub fn top_depth_from_disparity(&self, lat_bottom: f64, disparity: f64) -> f64 {
        if disparity <= 0.0 {
            return f64::INFINITY;
        }
        self.baseline_m * lat_bottom.cos() / disparity.sin()
    }

    /// The largest disparity, in whole rows, that a point at least `min_depth_m` from the bottom
    /// camera can have anywhere in an image of size `size` — the disparity search range a matcher
    /// needs (`D = max_disparity_rows + 1` candidates `0..=max`).
    ///
    /// The disparity of a fixed distance peaks slightly below the horizon (where the baseline is seen
    /// broadside), so every row is scanned rather than assuming the equator.
    pub fn max_disparity_rows(&self, size: Equirect, min_depth_m: f64) -> usize {
        let max_rad = (0..size.height())
            .map(|y| self.disparity_from_depth(size.latitude(y as f64), min_depth_m))
            .fold(0.0f64, f64::max);
        size.disparity_rows(max_rad).ceil() as usize
    }
}

/// `ρ_bottom = B·cos(θ_bottom − d) / sin d` (see [`VerticalRig::depth_from_disparity`]).
pub fn depth_from_disparity(baseline_m: f64, lat_bottom: f64, disparity: f64) -> f64 {
    if disparity <= 0.0 {
        return f64::INFINITY;
    }
    let lat_top = lat_bottom - disparity;
    if lat_top < -PI / 2.0 || disparity >= PI {
        return f64::NAN;
    }
    baseline_m * lat_top.cos() / disparity.sin()
}

/// The paper's small-angle form `B·cos θ_bottom / d` (for comparison only; see the module docs).
pub fn small_angle_depth(baseline_m: f64, lat_bottom: f64, disparity: f64) -> f64 {
    baseline_m * lat_bottom.cos() / disparity
}

/// Inverse depth (1/m) of a distance; `0` for `+∞`.
pub fn inverse_depth(depth_m: f64) -> f64 {
    1.0 / depth_m
}

/// Distance (m) of an inverse depth; `+∞` for `0`.
pub fn depth_from_inverse(inverse_depth_per_m: f64) -> f64 {
    1.0 / inverse_depth_per_m
}

/// Back-projects a radial depth map (bottom camera grid, row-major `H×W`, metres) to 3-D points in
/// the bottom camera's frame. Pixels whose depth is not finite and positive are skipped; the result
/// pairs each point with its pixel index.
pub fn back_project(size: Equirect, depth_m: &[f32]) -> Vec<(usize, Vec3)> {
    assert_eq!(depth_m.len(), size.pixels(), "depth map does not match the image size");
    depth_m
        .iter()
        .enumerate()
        .filter(|(_, d)| d.is_finite() && **d > 0.0)
        .map(|(i, &d)| {
            let (x, y) = (i % size.width(), i / size.width());
            let r = size.ray(x as f64, y as f64);
            (i, [r[0] * d as f64, r[1] * d as f64, r[2] * d as f64])
        })
        .collect()
}

pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
pub fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}
pub fn normalize(a: Vec3) -> Vec3 {
    scale(a, 1.0 / norm(a))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Brute-force triangulation, independent of the law of sines: the closest point between the
    /// bottom ray and the top ray (both in the same vertical half-plane).
    fn intersect_rays(rig: VerticalRig, lon: f64, lat_bottom: f64, lat_top: f64) -> f64 {
        let d1 = direction(lon, lat_bottom);
        let d2 = direction(lon, lat_top);
        let o2 = rig.top_centre();
        // Solve o1 + s·d1 ≈ o2 + t·d2 in the least-squares sense.
        let w0 = sub([0.0; 3], o2);
        let (a, b, c) = (dot(d1, d1), dot(d1, d2), dot(d2, d2));
        let (d, e) = (dot(d1, w0), dot(d2, w0));
        let denom = a * c - b * b;
        (b * e - c * d) / denom
    }

    #[test]
    fn rejects_non_equirect_sizes() {
        assert!(Equirect::new(512, 256).is_ok());
        assert_eq!(Equirect::new(500, 256), Err(GeometryError::NotEquirect { width: 500, height: 256 }));
        assert!(Equirect::new(0, 0).is_err());
    }

    #[test]
    fn pixel_centres_follow_the_convention() {
        let e = Equirect::with_height(256);
        assert!((e.latitude(0.0) - (PI / 2.0 - 0.5 * PI / 256.0)).abs() < 1e-15);
        assert!((e.longitude(0.0) - (-PI + PI / 512.0)).abs() < 1e-15);
        // The image centre (between columns 255 and 256) looks along +X.
        let r = e.ray(255.5, 127.5);
        assert!((r[0] - 1.0).abs() < 1e-12 && r[1].abs() < 1e-12 && r[2].abs() < 1e-12);
        // Row 0 looks up.
        assert!(e.ray(10.0, 0.0)[2] > 0.99);
    }

    #[test]
    fn small_angle_form_is_off_away_from_the_equator() {
        let rig = VerticalRig::new(0.26);
        let lat = 60f64.to_radians();
        let d = rig.disparity_from_depth(lat, 1.0);
        let exact = rig.depth_from_disparity(lat, d);
        let approx = small_angle_depth(0.26, lat, d);
        assert!((exact - 1.0).abs() < 1e-12);
        assert!((approx - 0.782).abs() < 1e-3, "small-angle form should be 22 % short at 60°: {approx}");
    }

    #[test]
    fn max_disparity_covers_the_minimum_depth() {
        let rig = VerticalRig::new(0.26);
        let e = Equirect::with_height(256);
        let rows = rig.max_disparity_rows(e, 0.5);
        // At the horizon, d ≈ B/ρ = 0.52 rad ≈ 42.4 rows at 256 rows per π.
        assert!((42..=45).contains(&rows), "{rows}");
        for y in 0..256 {
            let d = rig.disparity_from_depth(e.latitude(y as f64), 0.5);
            assert!(e.disparity_rows(d) <= rows as f64);
        }
    }

    #[test]
    fn back_projection_uses_the_pixel_ray() {
        let e = Equirect::with_height(4);
        let mut depth = vec![f32::INFINITY; e.pixels()];
        depth[3 * 8 + 5] = 2.0;
        let pts = back_project(e, &depth);
        assert_eq!(pts.len(), 1);
        let (i, p) = pts[0];
        assert_eq!(i, 29);
        assert!((norm(p) - 2.0).abs() < 1e-9);
        let (x, y) = e.pixel(p);
        assert!((x - 5.0).abs() < 1e-9 && (y - 3.0).abs() < 1e-9);
    }

    proptest! {
        #[test]
        fn pixel_ray_round_trip(x in 0.0f64..1023.0, y in 0.0f64..511.0) {
            let e = Equirect::with_height(512);
            let (x2, y2) = e.pixel(e.ray(x, y));
            prop_assert!((x - x2).abs() < 1e-7, "{x} vs {x2}");
            prop_assert!((y - y2).abs() < 1e-7, "{y} vs {y2}");
        }

        #[test]
        fn depth_disparity_round_trip(lat in -1.45f64..1.45, depth in 0.3f64..50.0, b in 0.05f64..1.0) {
            let rig = VerticalRig::new(b);
            let d = rig.disparity_from_depth(lat, depth);
            prop_assert!(d > 0.0);
            let back = rig.depth_from_disparity(lat, d);
            prop_assert!((back - depth).abs() / depth < 1e-9, "{depth} -> {d} -> {back}");
            prop_assert!((depth_from_inverse(inverse_depth(depth)) - depth).abs() < 1e-12);
        }

        #[test]
        fn law_of_sines_matches_ray_intersection(
            lon in -3.1f64..3.1, lat in -1.4f64..1.4, depth in 0.4f64..30.0, b in 0.1f64..0.5,
        ) {
            let rig = VerticalRig::new(b);
            let point = scale(direction(lon, lat), depth);
            // The top camera's view of the point, computed from the 3-D point itself.
            let (lon_t, lat_t) = lon_lat(sub(point, rig.top_centre()));
            prop_assert!(((lon_t - lon + PI).rem_euclid(2.0 * PI) - PI).abs() < 1e-9);
            let disparity = lat - lat_t;
            let exact = rig.depth_from_disparity(lat, disparity);
            let brute = intersect_rays(rig, lon, lat, lat_t);
            prop_assert!((exact - depth).abs() / depth < 1e-8);
            prop_assert!((brute - depth).abs() / depth < 1e-6, "brute {brute} vs {depth}");
            let top = rig.top_depth_from_disparity(lat, disparity);
            prop_assert!((top - norm(sub(point, rig.top_centre()))).abs() / top < 1e-8);
        }
    }
}
