//! Self-calibration: the top camera's rotation relative to the bottom one (and, on request, the
//! baseline's direction), from ordinary image pairs (no target).
//!
//! For an aligned vertical rig the epipolar plane of a point contains the vertical axis, so the
//! point has the same longitude in both panoramas (only its latitude changes, by the disparity).
//! With the top camera turned by `R`, a raw top direction `u` matched to the bottom direction `v`
//! satisfies `n(v) · R·u = 0`, `n(v)` the unit normal of `v`'s vertical plane. Each match gives
//! one such equation whatever its depth; `R` is the robust least-squares solution.
//!
//! Coarse to fine, on a pyramid of grey images (about 256, 512, … columns):
//! 1. at the coarsest level, sample directions in the bottom image that have texture, and find
//!    each one's best zero-mean normalised cross-correlation in the raw top image over a window
//!    wide enough for ±[`SEARCH_DEG`] of rotation and tall enough for every disparity; keep
//!    distinct peaks only, refined to sub-pixel by a parabola;
//! 2. fit `R` by Gauss–Newton on the rotation, reweighted with a Cauchy weight (outliers from
//!    repeated textures or occlusions fall away);
//! 3. on each finer level, rectify the top image with the current `R`, follow every kept match
//!    (its disparity ×2 ± a few rows, the column ± 2) and refit; the finest level twice.
//!
//! The answer carries the residual (RMS angle of the kept matches off their epipolar planes) and
//! each axis's standard error from the fit's covariance: the measure of how far to trust it.
//!
//! **The baseline's direction** ([`Unknowns::RotationAndBaselineDirection`]): with the top
//! camera's centre along a unit `t` instead of +Z, the epipolar plane of `v` contains `t`, so the
//! constraint is `n(t, v)·R·u = 0` with `n(t, v)` the unit normal of `t × v`; each Gauss–Newton
//! iteration then also steps `t` in its tangent plane. A far point constrains only `R`; `t` is
//! seen in the parallax of near ones. In a room nearness follows latitude (floor and ceiling are
//! near, walls farther), so a tilt and a pitch or roll move the matches much alike: the standard
//! errors come from a jackknife that refits both, and several pairs pin `t` far better than one.

use rayon::prelude::*;

use crate::geometry::{Equirect, Vec3, cross, dot, norm, normalize};
use crate::raster::Plane;
use crate::rectify::Rectifier;
use crate::rig::{Mat3, Rig, Rotation, VERTICAL, apply, apply_transpose, axis_angle, invert3, mat_mul, solve3, transpose};
use crate::{Error, Result};

/// Largest rotation per axis the coarse search covers, degrees.
pub const SEARCH_DEG: f64 = 4.0;

/// Matches are sampled within this latitude: nearer the poles columns crowd and the panorama
/// distorts the patches too much to correlate.
const MAX_LATITUDE_DEG: f64 = 65.0;

/// A correlation peak below this is no match.
const MIN_ZNCC: f32 = 0.8;

/// The best peak must beat every position outside its 3×3 neighbourhood by this much (repeated
/// textures have several peaks of the same height).
const PEAK_MARGIN: f32 = 0.04;

/// Least grey-level standard deviation of a bottom patch worth matching.
const MIN_TEXTURE: f32 = 4.0;

/// Coarsest pyramid level's width (or the image's own width when smaller).
const COARSE_WIDTH: usize = 256;

/// The rotation found and how far to trust it.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    pub rotation: Rotation,
    /// RMS angle of the kept matches off their epipolar planes, degrees.
    pub residual_deg: f64,
    /// One standard error per axis (about the bottom frame's Z, Y, X: yaw, pitch, roll), degrees.
    pub std_deg: [f64; 3],
    /// Matches found at the finest level, and how many the robust fit kept.
    pub matches: usize,
    pub inliers: usize,
    /// The baseline's unit direction in the bottom camera's frame: +Z unless it was estimated
    /// ([`Unknowns::RotationAndBaselineDirection`]).
    pub baseline_direction: Vec3,
    /// The direction's standard error (the angle it is uncertain by), degrees, when estimated.
    pub direction_std_deg: Option<f64>,
}

/// What [`calibrate`] estimates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unknowns {
    /// The top camera's rotation; the baseline is taken as vertical.
    Rotation,
    /// The rotation and the baseline's direction (2 DoF more): the epipolar plane of a match
    /// then contains the baseline, not the vertical axis.
    RotationAndBaselineDirection,
}

impl Calibration {
    /// Kept matches / matches.
    pub fn inlier_fraction(&self) -> f64 {
        self.inliers as f64 / self.matches.max(1) as f64
    }
}

/// One stereo pair's grey images at every pyramid level, finest first.
struct Pyramid {
    top: Vec<Plane<u8>>,
    bottom: Vec<Plane<u8>>,
}

impl Pyramid {
    fn new(top: &Plane<u8>, bottom: &Plane<u8>) -> Self {
        let (mut t, mut b) = (vec![top.clone()], vec![bottom.clone()]);
        while t.last().expect("one level").width() / 2 >= COARSE_WIDTH && t.last().expect("one level").height() % 2 == 0 {
            t.push(halve(t.last().expect("one level")));
            b.push(halve(b.last().expect("one level")));
        }
        Self { top: t, bottom: b }
    }
}

/// 2×2 box average.
fn halve(p: &Plane<u8>) -> Plane<u8> {
    let (w, h) = (p.width() / 2, p.height() / 2);
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let s: u32 = [(0, 0), (1, 0), (0, 1), (1, 1)].iter().map(|(dx, dy)| u32::from(*p.get(2 * x + dx, 2 * y + dy))).sum();
            out.push(((s + 2) / 4) as u8);
        }
    }
    Plane::from_vec(w, h, out)
}

/// One correspondence at some pyramid level: the bottom pixel, and where it was found in the
/// rectified top image (column offset, row offset = disparity; sub-pixel).
#[derive(Clone, Copy, Debug)]
struct Match {
    pair: usize,
    x: usize,
    y: usize,
    dx: f64,
    dy: f64,
}

/// Estimates the top camera's rotation from one or more pairs (grey, same size each, 2:1).
/// `rig` gives the baseline and nearest depth, which size the disparity search; its own rotation
/// is ignored.
///
/// # Errors
/// [`Error::InvalidInput`] when a pair's images differ in size or are not 2:1, or when the pairs
/// hold too little texture to find enough matches.
pub fn calibrate(pairs: &[(Plane<u8>, Plane<u8>)], rig: &Rig, unknowns: Unknowns) -> Result<Calibration> {
    if pairs.is_empty() {
        return Err(Error::invalid("calibration needs at least one --top/--bottom pair"));
    }
    for (i, (t, b)) in pairs.iter().enumerate() {
        if (t.width(), t.height()) != (b.width(), b.height()) {
            return Err(Error::invalid(format!(
                "pair {}: top is {}×{} but bottom is {}×{}: a pair must have one size",
                i + 1,
                t.width(),
                t.height(),
                b.width(),
                b.height()
            )));
        }
        Equirect::new(b.width(), b.height())?;
    }
    let pyramids: Vec<Pyramid> = pairs.iter().map(|(t, b)| Pyramid::new(t, b)).collect();
    let levels = pyramids.iter().map(|p| p.top.len()).min().expect("one pair");
    let coarse = levels - 1;

    // Coarsest level: a wide search in the raw top image.
    let mut matches: Vec<Match> = Vec::new();
    for (i, p) in pyramids.iter().enumerate() {
        let (top, bottom) = (&p.top[coarse], &p.bottom[coarse]);
        let size = Equirect::new(bottom.width(), bottom.height())?;
        let d_max = disparity_rows(size, rig) as i64;
        let dx_max = (SEARCH_DEG * (1.0 + MAX_LATITUDE_DEG.to_radians().tan()) / size.rad_per_px().to_degrees()).ceil() as i64 + 1;
        let step = 2;
        let lat_rows = latitude_rows(size);
        let points: Vec<(usize, usize)> =
            lat_rows.step_by(step).flat_map(|y| (0..size.width()).step_by(step).map(move |x| (x, y))).collect();
        let found: Vec<Match> = points
            .par_iter()
            .filter_map(|&(x, y)| {
                let (dx, dy) = best_match(bottom, top, x, y, 3, (-dx_max, dx_max), (-4, d_max + 4))?;
                Some(Match { pair: i, x, y, dx, dy })
            })
            .collect();
        matches.extend(found);
    }
    let mut rotation = identity();
    let mut direction = VERTICAL;
    let mut fit = fit_rig(&pyramids, coarse, &matches, &rotation, direction, unknowns)?;
    (rotation, direction) = (fit.matrix, fit.direction);
    matches = fit.kept(&matches);

    // Finer levels: follow the kept matches in the top image rectified so far.
    for level in (0..coarse).rev() {
        let rounds = if level == 0 { 2 } else { 1 };
        for round in 0..rounds {
            let scale = if round == 0 { 2.0 } else { 1.0 };
            let radius = if level == 0 { 5 } else { 4 };
            let rectified: Vec<Plane<u8>> = pyramids
                .iter()
                .map(|p| {
                    let size = Equirect::new(p.top[level].width(), p.top[level].height()).expect("2:1 pyramid");
                    Rectifier::new(size, Rotation::from_matrix(&rotation)).grey(&p.top[level])
                })
                .collect();
            // On the finest level's first round every match also seeds its four neighbours a few
            // pixels away (same disparity prior): more equations where the fit is most precise.
            let seeds: &[(i64, i64)] = if level == 0 && round == 0 { &[(0, 0), (-3, 0), (3, 0), (0, -3), (0, 3)] } else { &[(0, 0)] };
            matches = matches
                .par_iter()
                .flat_map_iter(|m| {
                    let bottom = &pyramids[m.pair].bottom[level];
                    let (x, y) = if round == 0 { (2 * m.x as i64, 2 * m.y as i64) } else { (m.x as i64, m.y as i64) };
                    let prior = (m.dy * scale).round() as i64;
                    let (w, top) = (bottom.width() as i64, &rectified[m.pair]);
                    seeds.iter().filter_map(move |(ox, oy)| {
                        let (x, y) = ((x + ox).rem_euclid(w) as usize, usize::try_from(y + oy).ok()?);
                        let (dx, dy) = best_match(bottom, top, x, y, radius, (-2, 2), (prior - 3, prior + 3))?;
                        Some(Match { pair: m.pair, x, y, dx, dy })
                    })
                })
                .collect();
            fit = fit_rig(&pyramids, level, &matches, &rotation, direction, unknowns)?;
            (rotation, direction) = (fit.matrix, fit.direction);
            matches = fit.kept(&matches);
        }
    }
    Ok(Calibration {
        rotation: Rotation::from_matrix(&rotation),
        residual_deg: fit.rms_rad.to_degrees(),
        std_deg: fit.std_rad.map(f64::to_degrees),
        matches: fit.weights.len(),
        inliers: fit.weights.iter().filter(|w| **w > 0.5).count(),
        baseline_direction: fit.direction,
        direction_std_deg: fit.direction_std_rad.map(f64::to_degrees),
    })
}

fn identity() -> Mat3 {
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
}

/// The disparity search a rig needs at `size`, in rows.
fn disparity_rows(size: Equirect, rig: &Rig) -> usize {
    rig.vertical().max_disparity_rows(size, rig.min_depth_m()).min(size.height() / 2)
}

/// Rows within ±[`MAX_LATITUDE_DEG`].
fn latitude_rows(size: Equirect) -> std::ops::Range<usize> {
    let first = size.row(MAX_LATITUDE_DEG.to_radians()).ceil().max(0.0) as usize;
    first..size.height() - first
}

/// The best ZNCC position of the bottom patch around `(x, y)` in `top`, searched over column
/// offsets `dxs` and row offsets `dys` (inclusive), with a sub-pixel parabola on each axis. `None`
/// for a textureless patch, a weak peak, an ambiguous one or one on the search window's edge.
fn best_match(bottom: &Plane<u8>, top: &Plane<u8>, x: usize, y: usize, r: i64, dxs: (i64, i64), dys: (i64, i64)) -> Option<(f64, f64)> {
    let (w, h) = (bottom.width() as i64, bottom.height() as i64);
    let (y, x) = (y as i64, x as i64);
    if y - r < 0 || y + r >= h {
        return None;
    }
    let n = ((2 * r + 1) * (2 * r + 1)) as f32;
    let at = |p: &Plane<u8>, xx: i64, yy: i64| f32::from(*p.get(xx.rem_euclid(w) as usize, yy as usize));
    let mut patch = Vec::with_capacity(n as usize);
    for j in -r..=r {
        for i in -r..=r {
            patch.push(at(bottom, x + i, y + j));
        }
    }
    let mean = patch.iter().sum::<f32>() / n;
    patch.iter_mut().for_each(|v| *v -= mean);
    let norm = patch.iter().map(|v| v * v).sum::<f32>().sqrt();
    if norm / n.sqrt() < MIN_TEXTURE {
        return None;
    }
    let (nx, ny) = ((dxs.1 - dxs.0 + 1) as usize, (dys.1 - dys.0 + 1) as usize);
    let mut scores = vec![f32::NEG_INFINITY; nx * ny];
    for (iy, dy) in (dys.0..=dys.1).enumerate() {
        let ty = y + dy;
        if ty - r < 0 || ty + r >= h {
            continue;
        }
        for (ix, dx) in (dxs.0..=dxs.1).enumerate() {
            let (mut s, mut s2, mut sp) = (0.0f32, 0.0f32, 0.0f32);
            let mut k = 0;
            for j in -r..=r {
                for i in -r..=r {
                    let q = at(top, x + dx + i, ty + j);
                    s += q;
                    s2 += q * q;
                    sp += q * patch[k];
                    k += 1;
                }
            }
            let var = (s2 - s * s / n).max(0.0);
            if var > 0.0 {
                scores[iy * nx + ix] = sp / (norm * var.sqrt());
            }
        }
    }
    let (best, &score) = scores.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    let (bx, by) = (best % nx, best / nx);
    if score < MIN_ZNCC || bx == 0 || by == 0 || bx + 1 == nx || by + 1 == ny {
        return None;
    }
    let rival = scores
        .iter()
        .enumerate()
        .filter(|(k, _)| (k % nx).abs_diff(bx) > 1 || (k / nx).abs_diff(by) > 1)
        .map(|(_, s)| *s)
        .fold(f32::NEG_INFINITY, f32::max);
    if rival > score - PEAK_MARGIN {
        return None;
    }
    let neighbours = [scores[by * nx + bx - 1], scores[by * nx + bx + 1], scores[(by - 1) * nx + bx], scores[(by + 1) * nx + bx]];
    if !neighbours.iter().all(|s| s.is_finite()) {
        // A neighbour off the image or without variance: no sub-pixel fit to trust.
        return None;
    }
    let parabola = |a: f32, b: f32, c: f32| {
        let den = a - 2.0 * b + c;
        if den < 0.0 { f64::from(0.5 * (a - c) / den).clamp(-0.5, 0.5) } else { 0.0 }
    };
    let sx = parabola(scores[by * nx + bx - 1], score, scores[by * nx + bx + 1]);
    let sy = parabola(scores[(by - 1) * nx + bx], score, scores[(by + 1) * nx + bx]);
    Some(((dxs.0 + bx as i64) as f64 + sx, (dys.0 + by as i64) as f64 + sy))
}

/// A robust fit of the rig and the weight each match ended with.
struct Fit {
    matrix: Mat3,
    direction: Vec3,
    weights: Vec<f64>,
    rms_rad: f64,
    std_rad: [f64; 3],
    direction_std_rad: Option<f64>,
}

impl Fit {
    fn kept(&self, matches: &[Match]) -> Vec<Match> {
        matches.iter().zip(&self.weights).filter(|(_, w)| **w > 0.5).map(|(m, _)| *m).collect()
    }
}

/// Fits `R` (and the baseline's direction, if it is unknown) to matches found at `level` in the
/// top image rectified by `current` (the identity: the raw image), starting from `current` and
/// `direction`.
fn fit_rig(pyramids: &[Pyramid], level: usize, matches: &[Match], current: &Mat3, direction: Vec3, unknowns: Unknowns) -> Result<Fit> {
    let rays = rays_of(pyramids, level, matches, current);
    solve(&rays, current, direction, unknowns)
}

/// (bottom ray, raw top ray) of each match; `rectified_by` is the rotation the top image was
/// rectified with (identity: raw).
fn rays_of(pyramids: &[Pyramid], level: usize, matches: &[Match], rectified_by: &Mat3) -> Vec<(Vec3, Vec3)> {
    matches
        .iter()
        .map(|m| {
            let b = &pyramids[m.pair].bottom[level];
            let size = Equirect::new(b.width(), b.height()).expect("2:1 pyramid");
            let v = size.ray(m.x as f64, m.y as f64);
            let u_rectified = size.ray(m.x as f64 + m.dx, m.y as f64 + m.dy);
            (v, apply_transpose(rectified_by, u_rectified))
        })
        .collect()
}

/// The unit normal of the epipolar plane of bottom ray `v` for a baseline along `t`.
fn normal(t: Vec3, v: Vec3) -> Vec3 {
    normalize(cross(t, v))
}

/// Two unit vectors orthogonal to the unit vector `t` and to each other: the directions a small
/// change of `t` moves along.
fn tangents(t: Vec3) -> (Vec3, Vec3) {
    let helper = if t[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    let e1 = normalize(cross(helper, t));
    (e1, cross(t, e1))
}

/// Gauss–Newton on `R = exp([ω]×)·R₀` minimising Σ ρ(n(t, v)·R·u) with a Cauchy ρ whose scale
/// follows the residuals' median absolute deviation; weights below ½ mark outliers. With the
/// baseline's direction unknown, each iteration also takes a Gauss–Newton step on `t` (2 DoF, in
/// the plane tangent to it) with `R` and the weights held.
fn solve(rays: &[(Vec3, Vec3)], start: &Mat3, direction: Vec3, unknowns: Unknowns) -> Result<Fit> {
    const MIN_MATCHES: usize = 30;
    if rays.len() < MIN_MATCHES {
        return Err(Error::invalid(format!(
            "only {} matches between the top and bottom images (need {MIN_MATCHES}): give pairs with more texture, \
             or more pairs, or check that top and bottom are not swapped",
            rays.len()
        )));
    }
    let mut r = *start;
    let mut t = direction;
    let mut weights = vec![1.0; rays.len()];
    let mut scale = f64::INFINITY;
    let residual = |r: &Mat3, t: Vec3, (v, u): &(Vec3, Vec3)| dot(normal(t, *v), apply(r, *u));
    // The direction's steps couple with the rotation's: more iterations when it is unknown.
    let iterations = if unknowns == Unknowns::Rotation { 12 } else { 30 };
    for iteration in 0..iterations {
        let residuals: Vec<f64> = rays.iter().map(|ray| residual(&r, t, ray)).collect();
        let mut abs: Vec<f64> = residuals.iter().map(|e| e.abs()).collect();
        abs.sort_by(f64::total_cmp);
        // σ from the median absolute residual, never below the sampling floor (0.01 px at 1024).
        let sigma = (1.4826 * abs[abs.len() / 2]).max(1e-5);
        scale = if iteration == 0 { 4.0 * sigma } else { (2.5 * sigma).min(scale) };
        let mut jtj = [[0.0f64; 3]; 3];
        let mut jtr = [0.0f64; 3];
        for (k, ((v, u), e)) in rays.iter().zip(&residuals).enumerate() {
            let ru = apply(&r, *u);
            let j = cross(ru, normal(t, *v));
            let wgt = 1.0 / (1.0 + (e / scale).powi(2));
            weights[k] = wgt;
            for a in 0..3 {
                jtr[a] += wgt * j[a] * e;
                for b in 0..3 {
                    jtj[a][b] += wgt * j[a] * j[b];
                }
            }
        }
        let step = solve3(&jtj, &jtr).ok_or_else(|| Error::invalid("the matches do not constrain the rotation: give pairs with texture away from the horizon"))?;
        r = mat_mul(&axis_angle(step.map(|s| -s)), &r);
        let mut largest = step.iter().map(|s| s.abs()).fold(0.0, f64::max);
        if unknowns == Unknowns::RotationAndBaselineDirection {
            let step;
            (t, step) = direction_step(rays, &weights, &r, t).ok_or_else(|| Error::invalid("the matches do not constrain the baseline's direction: give pairs with near and far texture"))?;
            largest = largest.max(step[0].abs()).max(step[1].abs());
        }
        if largest < 1e-9 && iteration > 2 {
            break;
        }
    }
    // Final residuals, weights and covariance at the solution.
    let residuals: Vec<f64> = rays.iter().map(|ray| residual(&r, t, ray)).collect();
    let mut jtj = [[0.0f64; 3]; 3];
    let (mut sum_w, mut sum_we2) = (0.0f64, 0.0f64);
    for (k, ((v, u), e)) in rays.iter().zip(&residuals).enumerate() {
        let wgt = 1.0 / (1.0 + (e / scale).powi(2));
        weights[k] = wgt;
        if wgt > 0.5 {
            let j = cross(apply(&r, *u), normal(t, *v));
            for a in 0..3 {
                for b in 0..3 {
                    jtj[a][b] += j[a] * j[b];
                }
            }
            sum_w += 1.0;
            sum_we2 += e * e;
        }
    }
    let rms = (sum_we2 / sum_w.max(1.0)).sqrt();
    let inv = invert3(&jtj).unwrap_or([[f64::INFINITY; 3]; 3]);
    // ω's components are about X, Y, Z; report them as yaw (Z), pitch (Y), roll (X). The
    // covariance assumes independent residuals, but neighbouring matches share texture and
    // sampling errors; the spread of the fits that each leave out one sector of longitude counts
    // those. The larger of the two is reported.
    let independent = [2, 1, 0].map(|a| (rms * rms * inv[a][a]).max(0.0).sqrt());
    let (sectors, direction_std_rad) = match unknowns {
        Unknowns::Rotation => {
            let normals: Vec<(Vec3, Vec3)> = rays.iter().map(|(v, u)| (normal(t, *v), *u)).collect();
            (jackknife(&normals, &weights, &r), None)
        }
        // The direction's: the angle whose variance is the trace of its 2×2 covariance (inliers
        // only), or the joint jackknife's spread, whichever is larger. Rotation and direction
        // are refitted together there: in a room, where nearness follows latitude, a pitch or a
        // roll and a tilt of the baseline move the matches alike, and only the joint fit shows it.
        Unknowns::RotationAndBaselineDirection => {
            let inliers: Vec<f64> = weights.iter().map(|w| if *w > 0.5 { 1.0 } else { 0.0 }).collect();
            let (m, _, _) = direction_normal_equations(rays, &inliers, &r, t);
            let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
            let independent = if det > 0.0 { (rms * rms * (m[0][0] + m[1][1]) / det).max(0.0).sqrt() } else { f64::INFINITY };
            let joint = joint_jackknife(rays, &weights, &r, t);
            (joint.map(|(rotation, _)| rotation), Some(independent.max(joint.map_or(0.0, |(_, direction)| direction))))
        }
    };
    let std_rad = [0, 1, 2].map(|i| independent[i].max(sectors.map_or(0.0, |s| s[i])));
    Ok(Fit { matrix: r, direction: t, weights, rms_rad: rms, std_rad, direction_std_rad })
}

/// The weighted normal equations `(JᵀWJ, JᵀWe)` of the residuals `e = n(t, v)·R·u` in the two
/// directions `(e1, e2)` tangent to `t`: with `w = v × R·u` and `s = |t × v|`, `e = t·w / s` and
/// `∂e/∂t_i = e_i·w / s + (t·w)(t·v)(e_i·v) / s³`.
fn direction_normal_equations(rays: &[(Vec3, Vec3)], weights: &[f64], r: &Mat3, t: Vec3) -> ([[f64; 2]; 2], [f64; 2], (Vec3, Vec3)) {
    let (e1, e2) = tangents(t);
    let (mut jtj, mut jtr) = ([[0.0f64; 2]; 2], [0.0f64; 2]);
    for ((v, u), wgt) in rays.iter().zip(weights) {
        let w = cross(*v, apply(r, *u));
        let s = norm(cross(t, *v));
        if s < 1e-6 {
            continue;
        }
        let (tw, tv) = (dot(t, w), dot(t, *v));
        let e = tw / s;
        let j = [e1, e2].map(|ei| dot(ei, w) / s + tw * tv * dot(ei, *v) / (s * s * s));
        for a in 0..2 {
            jtr[a] += wgt * j[a] * e;
            for b in 0..2 {
                jtj[a][b] += wgt * j[a] * j[b];
            }
        }
    }
    (jtj, jtr, (e1, e2))
}

/// The jackknife standard errors of the rotation (yaw, pitch, roll) and of the baseline's
/// direction (an angle), radians, over [`SECTORS`] sectors of the bottom rays' longitude: the
/// inliers' rotation and direction refitted together without each sector. `None` when a
/// sector-less fit is not determined.
fn joint_jackknife(rays: &[(Vec3, Vec3)], weights: &[f64], r: &Mat3, t: Vec3) -> Option<([f64; 3], f64)> {
    let (e1, e2) = tangents(t);
    let mut deltas = Vec::with_capacity(SECTORS);
    for left_out in 0..SECTORS {
        let kept: Vec<(Vec3, Vec3)> = rays.iter().zip(weights).filter(|((v, _), w)| **w > 0.5 && sector(v) != left_out).map(|(ray, _)| *ray).collect();
        if kept.len() < 30 {
            return None;
        }
        let ones = vec![1.0; kept.len()];
        let (mut rk, mut tk) = (*r, t);
        for _ in 0..6 {
            rk = rotation_step(kept.iter().map(|(v, u)| (normal(tk, *v), *u)), &rk)?;
            (tk, _) = direction_step(&kept, &ones, &rk, tk)?;
        }
        // The rotation's and the direction's moves (the latter in the plane tangent to t).
        let [a, b, c] = rotation_delta(&rk, r);
        deltas.push([a, b, c, dot(tk, e1), dot(tk, e2)]);
    }
    let var = |axis: usize| jackknife_variance(deltas.iter().map(|d| d[axis]));
    // ω about X, Y, Z → yaw (Z), pitch (Y), roll (X).
    Some(([var(2).sqrt(), var(1).sqrt(), var(0).sqrt()], (var(3) + var(4)).sqrt()))
}

/// One Gauss–Newton step of the baseline's direction `t` (`R` and the weights held): the new
/// direction and the step taken along `t`'s two tangents; `None` when the matches do not
/// determine it.
fn direction_step(rays: &[(Vec3, Vec3)], weights: &[f64], r: &Mat3, t: Vec3) -> Option<(Vec3, [f64; 2])> {
    let (jtj, jtr, (e1, e2)) = direction_normal_equations(rays, weights, r, t);
    let step = solve2(&jtj, &jtr)?;
    Some((normalize([0, 1, 2].map(|c| t[c] - step[0] * e1[c] - step[1] * e2[c])), step))
}

/// The jackknife sector of a direction by its longitude (of [`SECTORS`]).
fn sector(v: &Vec3) -> usize {
    let lon = v[1].atan2(v[0]) + std::f64::consts::PI;
    ((lon / (2.0 * std::f64::consts::PI) * SECTORS as f64) as usize).min(SECTORS - 1)
}

/// The small rotation from `r` to `rk`, as a vector about X, Y, Z (the skew part of `rk·rᵀ`).
fn rotation_delta(rk: &Mat3, r: &Mat3) -> [f64; 3] {
    let d = mat_mul(rk, &transpose(r));
    [(d[2][1] - d[1][2]) / 2.0, (d[0][2] - d[2][0]) / 2.0, (d[1][0] - d[0][1]) / 2.0]
}

/// The jackknife variance of the leave-one-out estimates `values`: `(k − 1)/k · Σ (v − mean)²`.
fn jackknife_variance(values: impl Iterator<Item = f64> + Clone) -> f64 {
    let k = values.clone().count() as f64;
    let mean = values.clone().sum::<f64>() / k;
    (k - 1.0) / k * values.map(|v| (v - mean).powi(2)).sum::<f64>()
}

/// `x` with `a·x = b` for a 2×2 `a`; `None` when it is singular.
fn solve2(a: &[[f64; 2]; 2], b: &[f64; 2]) -> Option<[f64; 2]> {
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    let norm = a[0][0].abs().max(a[1][1].abs());
    (det.abs() > 1e-12 * norm * norm && det.is_finite()).then(|| [(b[0] * a[1][1] - b[1] * a[0][1]) / det, (a[0][0] * b[1] - a[1][0] * b[0]) / det])
}

/// One plain (unweighted) Gauss–Newton step of `r` on the residuals `n·r·u` of `(n, u)`; `None`
/// when they do not determine it.
fn rotation_step(rays: impl Iterator<Item = (Vec3, Vec3)>, r: &Mat3) -> Option<Mat3> {
    let (mut jtj, mut jtr) = ([[0.0f64; 3]; 3], [0.0f64; 3]);
    for (n, u) in rays {
        let ru = apply(r, u);
        let (e, j) = (dot(n, ru), cross(ru, n));
        for a in 0..3 {
            jtr[a] += j[a] * e;
            for b in 0..3 {
                jtj[a][b] += j[a] * j[b];
            }
        }
    }
    let step = solve3(&jtj, &jtr)?;
    Some(mat_mul(&axis_angle(step.map(|v| -v)), r))
}

/// Longitude sectors of the jackknife.
const SECTORS: usize = 8;

/// The jackknife standard error (yaw, pitch, roll; radians) over [`SECTORS`] sectors of the bottom
/// rays' longitude: the inliers' fit repeated without each sector, from the solution `r`. `None`
/// when a sector-less fit is not determined (too few inliers).
fn jackknife(rays: &[(Vec3, Vec3)], weights: &[f64], r: &Mat3) -> Option<[f64; 3]> {
    // The sectors are of the epipolar planes' normals: horizontal for a vertical baseline and
    // perpendicular to the ray's plane, so a normal's longitude is its ray's + 90°.
    let mut deltas = Vec::with_capacity(SECTORS);
    for left_out in 0..SECTORS {
        let kept: Vec<(Vec3, Vec3)> =
            rays.iter().zip(weights).filter(|((n, _), w)| **w > 0.5 && sector(n) != left_out).map(|(ray, _)| *ray).collect();
        if kept.len() < 30 {
            return None;
        }
        // Three Gauss–Newton steps from the full solution (plain least squares on the inliers).
        let mut rk = *r;
        for _ in 0..3 {
            rk = rotation_step(kept.iter().copied(), &rk)?;
        }
        deltas.push(rotation_delta(&rk, r));
    }
    let std = |axis: usize| jackknife_variance(deltas.iter().map(|d| d[axis])).sqrt();
    // ω about X, Y, Z → yaw (Z), pitch (Y), roll (X).
    Some([std(2), std(1), std(0)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sgm::luma;
    use crate::synth::{Preset, Scene, render_view, render_view_rotated};
    use crate::geometry::VerticalRig;

    #[test]
    fn recovers_a_rotation_rendered_into_a_synthetic_room() {
        let size = Equirect::new(512, 256).unwrap();
        let b = 0.26;
        let truth = Rotation::new(1.7, -1.1, 2.3).unwrap();
        let scene = Scene::generate_for_baseline(Preset::Standard, 11, 0, b);
        let bottom = render_view(&scene, size, [0.0; 3]).color;
        let top = render_view_rotated(&scene, size, VerticalRig::new(b).top_centre(), Some(&truth)).color;
        let rig = Rig::new(b, 0.5).unwrap();
        let c = calibrate(&[(luma(&top), luma(&bottom))], &rig, Unknowns::Rotation).unwrap();
        for (found, want) in c.rotation.degrees().iter().zip(truth.degrees()) {
            assert!((found - want).abs() < 0.1, "found {:?}, rendered {:?} ({c:?})", c.rotation, truth);
        }
        assert!(c.inliers > 100 && c.residual_deg < 0.1, "{c:?}");
    }

    /// A tilted baseline (3.3°) with a turned top camera: both are recovered; taking the baseline
    /// as vertical instead biases the rotation.
    #[test]
    fn recovers_the_baseline_direction_with_the_rotation() {
        let size = Equirect::new(512, 256).unwrap();
        let b = 0.26;
        let truth = Rotation::new(1.2, -0.8, 1.5).unwrap();
        let direction = normalize([0.03, 0.05, 1.0]);
        let scene = Scene::generate_for_baseline(Preset::Standard, 11, 0, b);
        let bottom = luma(&render_view(&scene, size, [0.0; 3]).color);
        let top = luma(&render_view_rotated(&scene, size, direction.map(|c| c * b), Some(&truth)).color);
        let rig = Rig::new(b, 0.5).unwrap();
        let angle_deg = |a: Vec3, b: Vec3| dot(a, b).clamp(-1.0, 1.0).acos().to_degrees();
        let c = calibrate(&[(top.clone(), bottom.clone())], &rig, Unknowns::RotationAndBaselineDirection).unwrap();
        let rotation_err = c.rotation.degrees().iter().zip(truth.degrees()).map(|(f, w)| (f - w).abs()).fold(0.0, f64::max);
        let direction_err = angle_deg(c.baseline_direction, direction);
        assert!(rotation_err < 0.1 && direction_err < 0.3, "rotation off by {rotation_err:.3}°, direction by {direction_err:.3}° ({c:?})");
        // The reported uncertainty covers the error found, and is not wildly above it.
        assert!(c.direction_std_deg.is_some_and(|s| s > direction_err && s < 1.0), "{c:?}");
        let vertical = calibrate(&[(top, bottom)], &rig, Unknowns::Rotation).unwrap();
        let vertical_err = vertical.rotation.degrees().iter().zip(truth.degrees()).map(|(f, w)| (f - w).abs()).fold(0.0, f64::max);
        assert!(vertical_err > 3.0 * rotation_err && vertical.residual_deg > c.residual_deg, "taken as vertical: {vertical:?}");
        assert_eq!(vertical.baseline_direction, VERTICAL);
    }

    #[test]
    fn an_aligned_rig_calibrates_to_the_identity_and_bad_pairs_are_named() {
        let size = Equirect::new(256, 128).unwrap();
        let b = 0.26;
        let scene = Scene::generate_for_baseline(Preset::Standard, 12, 0, b);
        let bottom = luma(&render_view(&scene, size, [0.0; 3]).color);
        let top = luma(&render_view(&scene, size, VerticalRig::new(b).top_centre()).color);
        let rig = Rig::new(b, 0.5).unwrap();
        let c = calibrate(&[(top.clone(), bottom.clone())], &rig, Unknowns::Rotation).unwrap();
        assert!(c.rotation.degrees().iter().all(|a| a.abs() < 0.15), "{c:?}");
        let small = Plane::filled(64, 32, 0u8);
        assert!(calibrate(&[(small, bottom)], &rig, Unknowns::Rotation).unwrap_err().to_string().contains("pair 1"));
        let blank = Plane::filled(256, 128, 128u8);
        assert!(calibrate(&[(blank.clone(), blank)], &rig, Unknowns::Rotation).unwrap_err().to_string().contains("matches"));
    }
}
