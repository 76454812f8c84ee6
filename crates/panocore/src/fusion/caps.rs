//! Planar caps: the floor and the ceiling where SGM cannot see.
//!
//! Towards the poles a vertical rig's parallax vanishes, so SGM leaves the polar caps (beyond
//! ±70° by default) without a match and the answer there is an extrapolation. Indoors what lies
//! there is nearly always the floor below and the ceiling above: planes, which SGM does see at
//! their rim. The network's shape, aligned to anchors it cannot reach, is a poor guide there
//! (the caps are where equirectangular images are most distorted); the plane through the rim is
//! a far better one wherever the rim is a plane.
//!
//! A plane `{X : p·X = 1}` has the inverse depth `p·r` along the ray `r`, linear in `p`. Each
//! hemisphere's plane is fitted to SGM's points `X_i = d_i r_i` with `|latitude| ≥ 50°` by
//! reweighted least squares from the level plane at their median height,
//! `min Σ w_i (p·X_i − 1)²` (`p·X_i − 1` is the point's residual in log-depth, to first order),
//! `w_i` its confidence times `cos φ` (its share of the sphere), reweighted by a Cauchy weight of
//! that residual on a shrinking scale so that furniture and walls in the rim lose their votes. A
//! plane is used only when most of its points agree with it (median |residual| ≤
//! [`MAX_MEDIAN_RESIDUAL`]), it is within [`MAX_TILT_DEG`] of level and it lies in front of the
//! camera over its whole cap. The fused answer off SGM's kept pixels then moves, in inverse
//! depth, from the solve's to the plane's between [`BLEND_FROM_DEG`] and [`BLEND_TO_DEG`]; SGM's
//! own pixels keep their answer. Where the rim is not a plane (a cluttered room, a wall beside
//! the camera) the solve's answer is kept.
//!
//! The fit reads whole rows (every column), so the caps turn with the image: the fusion of a
//! panorama rotated in longitude is the rotated fusion.

use crate::geometry::{Equirect, direction, dot};
use crate::rig::{det3, solve3};

/// SGM's points poleward of this latitude are the rim the plane is fitted to.
const RIM_FROM_DEG: f64 = 50.0;

/// The answer is the solve's up to this latitude and moves linearly to the plane's...
const BLEND_FROM_DEG: f64 = 60.0;
/// ...reached here, where SGM's polar limit starts by default.
const BLEND_TO_DEG: f64 = 70.0;

/// A plane is used when half of its rim's points lie within this of it, in log-depth: a few
/// times SGM's noise there.
const MAX_MEDIAN_RESIDUAL: f64 = 0.05;

/// A floor or ceiling is within this of level in the camera's frame: a steeper "plane" is a
/// fit to something else (a ramp, a wall, a few points on one side of the rim).
const MAX_TILT_DEG: f64 = 25.0;

/// A plane needs SGM's points on at least this fraction of its rim's pixels.
const MIN_RIM_COVERAGE: f64 = 0.05;

/// The Cauchy scales (log-depth) of the reweighted fits.
const CAUCHY_SCHEDULE: [f64; 3] = [0.2, 0.1, 0.05];

/// The rim is read every this many rows per 256 rows of image: a few thousand points per
/// hemisphere at any size.
const ROWS_PER_SAMPLE_AT_256: usize = 4;

/// The two caps' planes (`None` where the rim is not a plane).
#[derive(Clone, Debug, Default)]
pub(crate) struct Caps {
    /// `[north, south]`: the plane `p` with `p·X = 1` in the bottom camera's frame (x towards
    /// longitude 0, z up), metres⁻¹.
    planes: [Option<[f64; 3]>; 2],
    cos_lon: Vec<f32>,
    sin_lon: Vec<f32>,
}

impl Caps {
    /// Fits both caps' planes to SGM's valid pixels (`depth_m` NaN where invalid).
    pub(crate) fn fit(size: Equirect, depth_m: &[f32], confidence: &[f32]) -> Self {
        let w = size.width();
        let (cos_lon, sin_lon) = (0..w)
            .map(|x| {
                let lon = size.longitude(x as f64);
                (lon.cos() as f32, lon.sin() as f32)
            })
            .unzip();
        let mut caps = Self { planes: [None, None], cos_lon, sin_lon };
        let (north, south) = rayon::join(
            || caps.fit_one(size, depth_m, confidence, true),
            || caps.fit_one(size, depth_m, confidence, false),
        );
        caps.planes = [north, south];
        caps
    }

    /// The plane of the northern (or southern) cap, from its rim's rows.
    fn fit_one(&self, size: Equirect, depth_m: &[f32], confidence: &[f32], north: bool) -> Option<[f64; 3]> {
        let (w, h) = (size.width(), size.height());
        let stride = (h * ROWS_PER_SAMPLE_AT_256 / 256).max(1);
        let rows = (0..h).step_by(stride).filter(|&y| {
            let lat = size.latitude(y as f64);
            (if north { lat } else { -lat }) >= RIM_FROM_DEG.to_radians()
        });
        // Each point: X (metres) and its weight. Its ray comes from the longitude tables rather
        // than `geometry::direction`: thousands of points, two fewer sines each.
        let mut points: Vec<([f64; 3], f64)> = Vec::new();
        let mut rim_pixels = 0usize;
        for y in rows {
            let lat = size.latitude(y as f64);
            let (cos_lat, sin_lat) = (lat.cos(), lat.sin());
            rim_pixels += w;
            for x in 0..w {
                let (d, c) = (depth_m[y * w + x], confidence[y * w + x]);
                if d.is_finite() && d > 0.0 && c > 0.0 {
                    let (d, c) = (f64::from(d), f64::from(c.min(1.0)));
                    let r = [
                        cos_lat * f64::from(self.cos_lon[x]),
                        cos_lat * f64::from(self.sin_lon[x]),
                        sin_lat,
                    ];
                    points.push((r.map(|v| v * d), c * cos_lat));
                }
            }
        }
        if (points.len() as f64) < MIN_RIM_COVERAGE * rim_pixels as f64 || points.len() < 16 {
            return None;
        }
        // `p·X − 1`: the log-depth residual to first order, without a logarithm per point.
        let residual = |p: &[f64; 3], x: &[f64; 3]| dot(*p, *x) - 1.0;
        // Start from the level plane at the points' median height: a plain least-squares start
        // is dragged by the furniture and walls it should outvote. The reweighted fits find the
        // tilt.
        let mut inverse_heights: Vec<f64> = points.iter().map(|(x, _)| 1.0 / x[2]).collect();
        let middle = inverse_heights.len() / 2;
        let (_, &mut level, _) = inverse_heights.select_nth_unstable_by(middle, f64::total_cmp);
        let mut plane = [0.0, 0.0, level];
        for tau in CAUCHY_SCHEDULE {
            let inv_tau2 = 1.0 / (tau * tau);
            plane = least_squares(points.iter().map(|&(x, w)| {
                let r = residual(&plane, &x);
                (x, w / (1.0 + r * r * inv_tau2))
            }))?;
        }
        let norm = dot(plane, plane).sqrt();
        if !(plane[2].abs() >= MAX_TILT_DEG.to_radians().cos() * norm) {
            return None;
        }
        // The median residual is within the limit when half of the points are.
        let within = points.iter().filter(|(x, _)| residual(&plane, x).abs() <= MAX_MEDIAN_RESIDUAL).count();
        if 2 * within < points.len() {
            return None;
        }
        // In front of the camera over the whole blend zone: `p·r` is linear in `r`, so if it is
        // positive at the pole and on the zone's rim circle, the great circle where it changes
        // sign does not cross the zone.
        let (rim_lat, pole_z) = if north { (BLEND_FROM_DEG.to_radians(), 1.0) } else { (-BLEND_FROM_DEG.to_radians(), -1.0) };
        let in_front = plane[2] * pole_z > 0.0 && (0..w).all(|x| dot(plane, direction(size.longitude(x as f64), rim_lat)) > 0.0);
        in_front.then_some(plane)
    }

    /// The plane of row `y`'s cap and its share of the answer there, or `None` where the answer
    /// is the solve's.
    pub(crate) fn row(&self, size: Equirect, y: usize) -> Option<CapRow<'_>> {
        let lat = size.latitude(y as f64);
        let share = ((lat.abs().to_degrees() - BLEND_FROM_DEG) / (BLEND_TO_DEG - BLEND_FROM_DEG)).clamp(0.0, 1.0);
        let plane = self.planes[usize::from(lat < 0.0)]?;
        (share > 0.0).then(|| CapRow {
            share: share as f32,
            horizontal: [plane[0] * lat.cos(), plane[1] * lat.cos()].map(|v| v as f32),
            vertical: (plane[2] * lat.sin()) as f32,
            cos_lon: &self.cos_lon,
            sin_lon: &self.sin_lon,
        })
    }

    /// How many caps have a plane (0–2).
    #[cfg(test)]
    pub(crate) fn planes(&self) -> usize {
        self.planes.iter().flatten().count()
    }
}

/// One row of a cap with a plane.
pub(crate) struct CapRow<'a> {
    /// The plane's share of the answer, in `(0, 1]`.
    share: f32,
    /// `p_x cos φ`, `p_y cos φ`, and `p_z sin φ`: the plane's inverse depth at column `x` is
    /// `horizontal · (cos λ_x, sin λ_x) + vertical`.
    horizontal: [f32; 2],
    vertical: f32,
    cos_lon: &'a [f32],
    sin_lon: &'a [f32],
}

impl CapRow<'_> {
    /// Moves this row's depths (metres) towards the plane's, in inverse depth, at the columns
    /// `x` where `hole(x)`.
    pub(crate) fn mix(&self, depth_m: &mut [f32], hole: impl Fn(usize) -> bool) {
        let keep = 1.0 - self.share;
        for (x, ((d, &c), &s)) in depth_m.iter_mut().zip(self.cos_lon).zip(self.sin_lon).enumerate() {
            if hole(x) {
                let plane = (self.horizontal[0] * c + self.horizontal[1] * s + self.vertical).max(MIN_INV_DEPTH);
                *d = 1.0 / (keep / *d + self.share * plane);
            }
        }
    }
}

/// The smallest inverse depth a plane gives (1/m): a plane seen at grazing incidence is far,
/// not infinitely far.
const MIN_INV_DEPTH: f32 = 1e-3;

/// `argmin_p Σ w (p·x − 1)²`: the 3×3 normal equations; `None` when they are singular (the
/// points do not span a plane).
fn least_squares(points: impl Iterator<Item = ([f64; 3], f64)>) -> Option<[f64; 3]> {
    let (mut a, mut b) = ([[0.0f64; 3]; 3], [0.0f64; 3]);
    for (x, w) in points {
        for i in 0..3 {
            b[i] += w * x[i];
            for j in 0..3 {
                a[i][j] += w * x[i] * x[j];
            }
        }
    }
    let d = det3(&a);
    if !(d.abs() > 1e-12 * (a[0][0] * a[1][1] * a[2][2]).abs()) || !d.is_finite() {
        return None;
    }
    solve3(&a, &b)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The exact depth of a floor 1.4 m below the camera and a ceiling 1.1 m above, with a
    /// box standing in part of the floor's rim: both planes are recovered, the box is outvoted.
    #[test]
    fn the_floor_and_ceiling_planes_are_recovered_through_clutter() {
        let size = Equirect::new(256, 128).unwrap();
        let (w, h) = (size.width(), size.height());
        let mut depth = vec![f32::NAN; w * h];
        let confidence = vec![1.0f32; w * h];
        for y in 0..h {
            let lat = size.latitude(y as f64);
            if lat.abs().to_degrees() > 70.0 {
                continue; // beyond SGM's polar limit
            }
            for x in 0..w {
                let plane_depth = if lat > 0.0 { 1.1 / lat.sin() } else { 1.4 / -lat.sin() };
                let boxed = lat < 0.0 && x < w / 6;
                depth[y * w + x] = if boxed { 0.8 } else { plane_depth.min(30.0) as f32 };
            }
        }
        let caps = Caps::fit(size, &depth, &confidence);
        let [north, south] = caps.planes;
        let (north, south) = (north.expect("the ceiling"), south.expect("the floor"));
        for (p, want) in [(north, [0.0, 0.0, 1.0 / 1.1]), (south, [0.0, 0.0, -1.0 / 1.4])] {
            for k in 0..3 {
                assert!((p[k] - want[k]).abs() < 2e-3, "{p:?} vs {want:?}");
            }
        }
        // The cap's inverse depth at the pole row, fully the plane's.
        let y = h - 1;
        let row = caps.row(size, y).expect("the pole row is in the cap");
        let mut depth = vec![2.0f32; w];
        row.mix(&mut depth, |x| x % 2 == 0);
        let want = (1.4 / -size.latitude(y as f64).sin()) as f32;
        for (x, &d) in depth.iter().enumerate() {
            let want = if x % 2 == 0 { want } else { 2.0 };
            assert!((d - want).abs() < 1e-3 * want, "column {x}: {d} vs {want}");
        }
        // Rows outside the blend zone keep the network's shape.
        assert!(caps.row(size, h / 2).is_none());
    }

    /// A plane tilted 40° fits its rim exactly, but no floor is that steep: no plane.
    #[test]
    fn a_steep_plane_is_not_a_floor() {
        let size = Equirect::new(256, 128).unwrap();
        let (w, h) = (size.width(), size.height());
        let tilt = 40f64.to_radians();
        let p = [tilt.sin() / 1.4, 0.0, -tilt.cos() / 1.4];
        let mut depth = vec![f32::NAN; w * h];
        for y in 0..h {
            let lat = size.latitude(y as f64);
            for x in 0..w {
                let lon = size.longitude(x as f64);
                let inv = p[0] * lat.cos() * lon.cos() + p[2] * lat.sin();
                if lat < 0.0 && lat.abs().to_degrees() <= 70.0 && inv > 0.0 {
                    depth[y * w + x] = (1.0 / inv) as f32;
                }
            }
        }
        let caps = Caps::fit(size, &depth, &vec![1.0; w * h]);
        assert_eq!(caps.planes(), 0);
        // The same plane, level, is a floor.
        let level: Vec<f32> = (0..w * h)
            .map(|i| {
                let lat = size.latitude((i / w) as f64);
                if lat < 0.0 && lat.abs().to_degrees() <= 70.0 { (1.4 / -lat.sin()) as f32 } else { f32::NAN }
            })
            .collect();
        assert_eq!(Caps::fit(size, &level, &vec![1.0; w * h]).planes(), 1);
    }

    /// A rim that is no plane (a random scatter of depths) gives no plane, and the cap keeps
    /// the network's shape.
    #[test]
    fn a_rim_that_is_no_plane_keeps_the_network() {
        let size = Equirect::new(256, 128).unwrap();
        let n = size.pixels();
        let mut state = 12345u32;
        let depth: Vec<f32> = (0..n)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                1.0 + 4.0 * (state >> 8) as f32 / (1u32 << 24) as f32
            })
            .collect();
        let caps = Caps::fit(size, &depth, &vec![1.0; n]);
        assert_eq!(caps.planes(), 0);
        assert!(caps.row(size, 0).is_none());
    }
}
