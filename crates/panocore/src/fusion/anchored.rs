//! SGM-anchored dense fusion: SGM's pixels keep their depth where they agree with their
//! surroundings, and every other pixel gets the network's shape, aligned to the anchors around it.
//!
//! Everything is solved in **log-depth**, where the network's unknown scale is an offset. With
//! `g` the network's log-depth (after the global median alignment) and `a` SGM's log-depth on its
//! valid pixels, the unknown is the smooth offset field `δ = u − g` (the network's *local* scale):
//!
//! ```text
//! minimise  Σ_p cos φ_p · w_p · (δ_p − (a_p − g_p))²  +  λ Σ_(p,q) s_pq · k(ΔI_pq) · (δ_p − δ_q)²
//! ```
//!
//! - `w_p`: SGM's confidence on a kept anchor, without its precision factor
//!   ([`crate::sgm::precision`]: the anchor noise below models that), over the anchor's noise
//!   (weak matches: `weak_confidence`), zero elsewhere.
//! - `s_pq`: the sphere's metric — `cos φ` on edges along a column, `1 / cos φ` on edges along a
//!   row — so that the energy is the Dirichlet energy of the sphere, not of the image: a polar
//!   row is a tiny ring and is pulled to one value, and the longitude seam is an ordinary edge.
//! - `k(ΔI) = 1 / (1 + (ΔI/σ)²)`: edges of the bottom image cut the smoothing, so one surface's
//!   scale does not leak onto another.
//!
//! Minimising over `δ` rather than `u` makes "∇u follows the network's gradients" and "the local
//! scale is smooth" the same statement. The offset field is smooth except at image edges, so it
//! is solved on a grid about `solve_width` blocks wide (the aggregated problem,
//! [`super::membrane`]) and interpolated back; the depth keeps the network's full-resolution
//! shape. On a kept anchor the answer averages, in log-depth, SGM's value and the aligned
//! network's by inverse variance (the anchor's noise, and the anchors' local disagreement with the
//! network): where they agree to SGM's noise, the smooth network averages that noise out.
//!
//! **Robust anchors.** SGM's confident errors (a periodic wall matched one period off) must not
//! pull the answer. A first alignment on a coarser grid (`robust_width`) is reweighted three
//! times with a Cauchy weight `1 / (1 + (r/τ)²)` of each anchor's residual `r = a − g − δ`, `τ`
//! shrinking from `4τ₀` to `τ₀`: a patch that disagrees with the locally aligned network by far
//! more than SGM's noise loses its vote. Anchors whose residual against that alignment stays
//! beyond `outlier_log` *and* beyond four times their neighbours' typical residual (the
//! Cauchy-weighted mean around them) are dropped and filled like holes: a wrong patch disagrees
//! alone, while where the network's shape is what is wrong, every anchor around disagrees alike
//! and SGM stays. An anchor both tests would drop is still kept when the images side with SGM
//! ([`super::photometric`], given the top camera's image): a window around it matches the top
//! image through SGM's depth far better than through the alignment's. A match a period off is
//! an ambiguity, which the images cannot break; a network that is wrong is not.
//!
//! **Weak anchors.** SGM's weak matches (pixels that passed every test but the local support:
//! textureless or repetitive surfaces, filled in by its path penalties) are anchors too, with
//! the small confidence `weak_confidence`, judged by the same test at half the outlier distance
//! against the robust alignment of SGM's answer alone (they never shape it). Where SGM's answer
//! has a hole they are the only evidence of the surface there besides the network, and on real
//! photographs, far from the network's training rooms, they carry the shapes it misses; a wall
//! of them matched a period off disagrees with the alignment and is dropped.
//!
//! **Anchor noise.** A match is off by about the same fraction of a pixel whatever its
//! disparity, so its error in log-depth is that fraction over the disparity: an anchor's variance
//! is `σ₀² (1 + (disparity_noise_px / (σ₀ · disparity in rows))²)`. Its data weight is its
//! confidence over that variance (relative to σ₀²), and it sets the anchor's share against the
//! network on kept anchors: a wall 10 m away, matched at a pixel and a half, is mostly the
//! network's shape aligned to its surroundings; a table 1.5 m away is SGM's.
//!
//! **Polar caps.** Beyond SGM's polar limit the answer off the anchors moves towards the planes
//! of the floor and the ceiling fitted to SGM's points around the caps, where those are planes
//! ([`super::caps`]).
//!
//! **Confidence of the answer.** On a kept anchor: SGM's confidence. Off the anchors (weak ones included): the
//! anchors' *reach* `z` (a screened membrane `(A + μ) z = w` on the coarse grid: 1 beside dense
//! anchors, falling with distance over about `reach_px` pixels, sooner across image edges) times
//! the agreement of the nearby anchors with the aligned network, `exp(−m / (2 (2τ₀)²))`, `m`
//! their weighted mean squared residual.

use std::mem::MaybeUninit;

use rayon::prelude::*;

use crate::fusion::approx::{exp, ln};
use crate::fusion::caps::Caps;
use crate::fusion::median::{FusionParams, Scale, median_scale};
use crate::fusion::membrane::{Membrane, Multigrid, SolveOptions};
use crate::fusion::photometric::{GreyPair, TopView};
use crate::geometry::Equirect;
use crate::sgm;
use crate::{Error, Result};

/// SGM's answer as fusion reads it: maps in the bottom camera's grid, `size.pixels()` long.
#[derive(Clone, Copy, Debug)]
pub struct SgmMaps<'a> {
    /// Metres; NaN where SGM is invalid.
    pub depth_m: &'a [f32],
    /// Angular disparity in radians (`rows · π/H`); NaN where invalid. A match's error is about
    /// the same number of pixels whatever its disparity, so its error in log-depth is that
    /// number over the disparity: this map sets each anchor's noise.
    pub disparity_rad: &'a [f32],
    /// In `[0, 1]`, 0 where invalid.
    pub confidence: &'a [f32],
    /// SGM's weak matches (`SgmOutput::weak_depth_m`, `weak_disparity_rad`): NaN where none.
    pub weak_depth_m: &'a [f32],
    pub weak_disparity_rad: &'a [f32],
    /// The top camera's grey image ([`TopView`]: the one SGM matched in the bottom camera's
    /// grid, or the camera's own with the rig's geometry). With it, an anchor the outlier test
    /// would drop is kept unless the network's depth matches the images as well
    /// ([`super::photometric`]); without it, the test alone decides.
    pub top: Option<TopView<'a>>,
}

/// The fused answer.
#[derive(Clone, Debug)]
pub struct Anchored {
    /// Metres, finite and positive everywhere.
    pub depth_m: Vec<f32>,
    /// In `[0, 1]`, see the module docs.
    pub confidence: Vec<f32>,
    /// The global median alignment the solve starts from.
    pub scale: Scale,
    /// SGM's valid pixels and weak matches (the candidate anchors).
    pub anchors: usize,
    /// Candidate anchors the robust test dropped (filled like holes).
    pub rejected: usize,
}

/// The parameters of the anchored solve (part of [`FusionParams`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AnchoredParams {
    /// The offset field is solved on a grid of about this many blocks around the sphere (the
    /// image width divided by a power of two, never above it).
    pub solve_width: usize,
    /// The robust alignment and the confidence's reach run on a grid about this wide.
    pub robust_width: usize,
    /// λ: weight of the smoothness of the offset field against the anchors, per pixel edge at
    /// 512 pixels wide (scaled with the pixel count, so that the answer does not depend on the
    /// resolution).
    pub smoothness: f64,
    /// λ of the robust alignment: stiff, so that it cannot follow a wrong patch of SGM.
    pub robust_smoothness: f64,
    /// σ of the image-edge weight, in grey levels of 0–255.
    pub edge_contrast: f64,
    /// τ₀: the Cauchy scale of the anchors' residuals, in log-depth.
    pub robust_scale: f64,
    /// Anchors whose residual against the robust alignment exceeds this (log-depth) are dropped.
    /// The test does not widen with an anchor's noise: a far wall matched one period off is both
    /// noisy and wrong, and must still be caught.
    pub outlier_log: f64,
    /// σ₀: the noise floor of an anchor in log-depth, and the network's own noise after the local
    /// alignment. On a kept anchor the answer averages SGM's value and the aligned network's by
    /// inverse variance, the network's variance being σ₀² plus the anchors' mean squared residual
    /// around the pixel: where the network agrees with SGM to its noise they count alike, where
    /// it does not SGM stays.
    pub sgm_noise_log: f64,
    /// SGM's matching error in pixels of the image's own rows. An anchor's variance in log-depth
    /// is `σ₀² + (disparity_noise_px / disparity in rows)²`: far and polar points, whose
    /// disparity is a pixel or two, weigh little; near ones weigh fully.
    pub disparity_noise_px: f64,
    /// The confidence given to SGM's weak matches (pixels that passed every test but the local
    /// support): anchors with a small vote, subject to the same robust test, that tell a hole's
    /// surfaces apart where the network cannot (real photographs far from its training rooms).
    pub weak_confidence: f64,
    /// Use the network's shape; `false` fills holes from SGM alone (a membrane of log-depth).
    pub use_network: bool,
    /// Distance over which the confidence falls off away from anchors, in pixels at 512 wide.
    pub reach_px: f64,
    /// In the polar caps, where SGM has no match, move the answer off SGM's pixels towards the
    /// planes of the floor and the ceiling fitted to SGM's points around them
    /// ([`super::caps`]).
    pub planar_caps: bool,
}

impl Default for AnchoredParams {
    fn default() -> Self {
        Self {
            solve_width: 64,
            robust_width: 64,
            smoothness: 4.8,
            robust_smoothness: 2.4,
            edge_contrast: 8.0,
            robust_scale: 0.05,
            outlier_log: 0.5,
            sgm_noise_log: 0.035,
            disparity_noise_px: 0.2,
            weak_confidence: 0.05,
            use_network: true,
            reach_px: 24.0,
            planar_caps: true,
        }
    }
}

/// An anchor whose squared residual exceeds this many times its neighbours' typical one (and
/// `outlier_log`) is an outlier.
const LOCAL_OUTLIER_RATIO: f32 = 16.0;

/// A weak match is dropped beyond this fraction of `outlier_log` (with the same test against
/// its neighbours): it was carried in by SGM's path penalties, so it must agree more closely.
const WEAK_OUTLIER_FRACTION: f32 = 0.5;

/// The robust alignment and the confidence's reach visit every second pixel of every second row.
const COARSE_STRIDE: usize = 2;

/// Iterations of the robust alignment and their Cauchy scales, in units of `robust_scale`.
const ROBUST_SCHEDULE: [f32; 3] = [4.0, 2.0, 1.0];

/// One pixel's anchor: its target offset, weight, and its variance relative to σ₀².
///
/// Twelve bytes, the weak flag in the variance's sign: the fusion's per-pixel passes are bound
/// by memory traffic, and a separate flag would pad the record to sixteen.
#[derive(Clone, Copy, Default)]
struct Anchor {
    /// `t = a − g`: SGM's log-depth minus the network's (0 off the anchors).
    target: f32,
    /// `confidence / noise`; 0 off SGM's valid pixels and weak matches.
    weight: f32,
    /// The anchor's variance over σ₀² (≥ 1), negated for a weak match.
    signed_noise: f32,
}

impl Anchor {
    /// A weak match rather than one of SGM's valid pixels.
    fn weak(&self) -> bool {
        self.signed_noise < 0.0
    }

    /// One of SGM's valid pixels.
    fn strong(&self) -> bool {
        self.weight > 0.0 && self.signed_noise > 0.0
    }

    fn noise(&self) -> f32 {
        self.signed_noise.abs()
    }
}

/// Fuses the network's inverse depth with SGM's depth into a dense metric answer.
///
/// `network_inv_depth` (1/m, any scale) and `guide` (the bottom image's grey levels) are
/// `size.pixels()` long, in the bottom camera's grid, like SGM's maps.
///
/// # Errors
/// [`Error::InvalidInput`] on maps of the wrong size or an image narrower than 8 pixels;
/// [`Error::NoMetricAnchor`] when too few SGM pixels are confident to fix the global scale (the
/// caller decides the fallback).
pub fn anchored_fusion(
    size: Equirect,
    network_inv_depth: &[f32],
    sgm: &SgmMaps<'_>,
    guide: &[u8],
    params: &FusionParams,
) -> Result<Anchored> {
    let (w, h) = (size.width(), size.height());
    let n = size.pixels();
    let lengths = [
        network_inv_depth.len(),
        sgm.depth_m.len(),
        sgm.disparity_rad.len(),
        sgm.confidence.len(),
        sgm.weak_depth_m.len(),
        sgm.weak_disparity_rad.len(),
        guide.len(),
        sgm.top.map_or(n, |t| t.grey().len()),
    ];
    if lengths.iter().any(|&l| l != n) {
        return Err(Error::invalid(format!(
            "fusion maps must all have {w}×{h} = {n} pixels: network {}, SGM depth {}, disparity {}, confidence {}, weak depth {}, weak disparity {}, guide {}, top grey {}",
            lengths[0], lengths[1], lengths[2], lengths[3], lengths[4], lengths[5], lengths[6], lengths[7]
        )));
    }
    if w < MIN_RING {
        return Err(Error::invalid(format!(
            "fusion needs an image at least {MIN_RING} pixels wide, got {w}×{h}"
        )));
    }
    let scale = median_scale(network_inv_depth, sgm.depth_m, sgm.confidence, params)?;
    let p = &params.anchored;

    // The answer off the anchors is `e^(g + δ) = e^δ · e^(−g)⁻¹`: no logarithm of the network is
    // ever taken.
    let align = Alignment { use_network: p.use_network, scale: scale.scale, median_inv: scale.median_sgm_inv };
    let rows_per_rad = (h as f64 / std::f64::consts::PI) as f32;
    let (floor, matching) = (p.sgm_noise_log as f32, p.disparity_noise_px as f32);
    let weak_confidence = p.weak_confidence.clamp(0.0, 1.0) as f32;
    // This plane and the answer's are written whole, row by row, and not zeroed first: a zeroed
    // allocation of a few MB makes jemalloc clear the reused memory (or the kernel fault fresh
    // zero pages in), which costs as much as a pass.
    let mut anchor: Vec<Anchor> = Vec::with_capacity(n);
    let pass = AnchorPass { align, rows_per_rad, floor, matching, weak_confidence };
    let isa = sgm::Isa::detect();
    let anchors: usize = anchor.spare_capacity_mut()[..n]
        .par_chunks_mut(w)
        .enumerate()
        .map(|(y, out)| {
            let row = y * w..(y + 1) * w;
            let planes = [
                &network_inv_depth[row.clone()],
                &sgm.depth_m[row.clone()],
                &sgm.disparity_rad[row.clone()],
                &sgm.confidence[row.clone()],
                &sgm.weak_depth_m[row.clone()],
                &sgm.weak_disparity_rad[row],
            ];
            anchor_row(isa, &pass, planes, out)
        })
        .sum();
    // SAFETY: the rows (`w` long, `n / w` of them) cover `0..n`, and every element of every row
    // was written above.
    unsafe { anchor.set_len(n) };

    let grid = Grid::new(size, guide, p);
    let robust = grid.level(p.robust_width);
    let fine = if grid.shift(p.solve_width) == robust.shift {
        robust.clone()
    } else {
        grid.level(p.solve_width)
    };

    // Robust alignment on the coarse grid, reweighted from the global alignment (δ = 0), from
    // SGM's answer only: the weak matches are judged against it, never shape it (a wall of them
    // matched a period off would otherwise carry the alignment along). The caps' planes are
    // fitted meanwhile: they read SGM's maps only, and the alignment's solves leave a core idle.
    let (caps, reference) = rayon::join(
        || if p.planar_caps { Caps::fit(size, sgm.depth_m, sgm.confidence) } else { Caps::default() },
        || {
            let zeros = vec![0.0; robust.width * robust.height];
            let mut reference: Option<Vec<f32>> = None;
            for factor in ROBUST_SCHEDULE {
                let inv_tau2 = 1.0 / (factor * p.robust_scale as f32).powi(2);
                let field = reference.as_deref().unwrap_or(&zeros);
                let acc = grid.accumulate(&robust, &mut anchor, [(&robust, field)], COARSE_STRIDE, |a, [delta], _| {
                    a.strong().then(|| {
                        let r = a.target - delta;
                        (a.weight / (1.0 + r * r * inv_tau2), [a.target])
                    })
                });
                reference = Some(grid.solve(&robust, p.robust_smoothness, acc, 0.0, reference.as_deref()).swap_remove(0));
            }
            reference.expect("the schedule is not empty")
        },
    );

    // The confidence's reach, the nearby anchors' squared residuals (every anchor of SGM's
    // answer, each in units of its own noise), and the same residuals weighted by the final
    // Cauchy weight: the typical disagreement of the anchors that agree best, around each node.
    let screening = p.smoothness / (p.reach_px * p.reach_px);
    let inv_tau2 =
        1.0 / (ROBUST_SCHEDULE[ROBUST_SCHEDULE.len() - 1] * p.robust_scale as f32).powi(2);
    let acc = grid.accumulate(&robust, &mut anchor, [(&robust, &reference)], COARSE_STRIDE, |a, [delta], _| {
        a.strong().then(|| {
            let r = a.target - delta;
            let e = r * r / a.noise();
            let c = 1.0 / (1.0 + r * r * inv_tau2);
            (a.weight, [1.0, e, c, c * e])
        })
    });
    let reach = grid.solve(&robust, p.smoothness, acc, screening, None);
    let typical: Vec<f32> = reach[2]
        .iter()
        .zip(&reach[3])
        .map(|(&c, &ce)| if c > 1e-6 { ce.max(0.0) / c } else { 0.0 })
        .collect();

    // An anchor is dropped when it is beyond `outlier_log` from the robust alignment *and* far
    // beyond its neighbours' typical disagreement: a patch matched one period off disagrees
    // alone, while where the network itself is wrong (real photographs far from its training
    // rooms) every anchor around disagrees alike and SGM is kept. Weak matches: half the distance.
    // The test is made once, as the answer's solve gathers its data: a dropped anchor loses its
    // weight there, and is filled like a hole.
    let outlier2 = (p.outlier_log * p.outlier_log) as f32;
    let weak_outlier2 = outlier2 * WEAK_OUTLIER_FRACTION * WEAK_OUTLIER_FRACTION;
    // An anchor that fails both is still kept when the images side with SGM: its match explains
    // them, the network's depth (the alignment's) does not.
    let pair = sgm.top.map(|top| GreyPair { size, bottom: guide, top });
    let kept = |a: &Anchor, reference: f32, typical: f32, i: usize| {
        let r = a.target - reference;
        let limit2 = if a.weak() { weak_outlier2 } else { outlier2 };
        if r * r <= limit2 || r * r / a.noise() <= LOCAL_OUTLIER_RATIO * typical {
            return true;
        }
        pair.is_some_and(|pair| {
            let (depth, disparity) = if a.weak() { (sgm.weak_depth_m[i], sgm.weak_disparity_rad[i]) } else { (sgm.depth_m[i], sgm.disparity_rad[i]) };
            // `r` is SGM's log-depth minus the alignment's.
            !pair.explains_as_well(i, depth, disparity, depth * exp(-r))
        })
    };
    let test_fields = [(&robust, reference.as_slice()), (&robust, typical.as_slice())];
    let acc = grid.accumulate(&fine, &mut anchor, test_fields, 1, |a, [reference, typical], i| {
        if a.weight == 0.0 {
            None
        } else if kept(a, reference, typical, i) {
            Some((a.weight, [a.target]))
        } else {
            a.weight = 0.0;
            None
        }
    });
    let rejected = anchors - acc.count;
    let delta = grid
        .solve(&fine, p.smoothness, acc, 0.0, Some(&reference))
        .swap_remove(0);

    // Per node of the reach grid: the anchors' mean squared residual `m`, and the confidence of
    // the answer away from the anchors, `z · exp(−m / (2 (2τ₀)²))`.
    let agreement = (1.0 / (2.0 * (2.0 * p.robust_scale).powi(2))) as f32;
    let (nearby, off_anchor): (Vec<f32>, Vec<f32>) = reach[0]
        .iter()
        .zip(&reach[1])
        .map(|(&z, &m)| {
            let z = z.clamp(0.0, 1.0);
            if z > 1e-6 {
                let m = m.max(0.0) / z;
                (m, z * exp(-m * agreement))
            } else {
                (NO_ANCHOR_NEARBY, 0.0)
            }
        })
        .unzip();

    // The answer: on kept anchors SGM averaged with the aligned network by their noise (the
    // network's from its local disagreement with the anchors), the aligned network elsewhere.
    let answer = AnswerPass { align, floor2: floor * floor };
    // Each row's coarse fields are brought to its pixels first (the gathers), so that the
    // per-pixel arithmetic reads contiguous rows and chooses between its answers without a
    // branch.
    let (mut depth_m, mut confidence) = (Vec::with_capacity(n), Vec::with_capacity(n));
    depth_m.spare_capacity_mut()[..n]
        .par_chunks_mut(w)
        .zip(confidence.spare_capacity_mut()[..n].par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (out_depth, out_confidence)): (usize, (&mut [MaybeUninit<f32>], &mut [MaybeUninit<f32>]))| {
            let at_pixels = |level: &Level, field: &[f32]| level.row_values(field, y);
            let (d, m, c) = (at_pixels(&fine, &delta), at_pixels(&robust, &nearby), at_pixels(&robust, &off_anchor));
            let row = y * w..(y + 1) * w;
            let inputs = (&anchor[row.clone()], &network_inv_depth[row.clone()], &sgm.confidence[row]);
            answer_row(isa, &answer, inputs, [&d, &m, &c], out_depth, out_confidence);
        });
    // SAFETY: the rows (`w` long, `n / w` of them) cover `0..n`, and every element of every row
    // was written above.
    unsafe {
        depth_m.set_len(n);
        confidence.set_len(n);
    }

    // The polar caps, off SGM's own pixels: towards the floor's and the ceiling's planes.
    depth_m.par_chunks_mut(w).zip(anchor.par_chunks(w)).enumerate().for_each(|(y, (depth, anchor))| {
        if let Some(cap) = caps.row(size, y) {
            // After the outlier test a strong anchor is a kept one (a dropped one has no weight).
            cap.mix(depth, |x| !anchor[x].strong());
        }
    });
    Ok(Anchored {
        depth_m,
        confidence,
        scale,
        anchors,
        rejected,
    })
}

/// `e^(−g)`: the network's inverse depth at the global scale; where it has no value (or is not
/// used), the global median, so that the solve fills from the anchors alone.
#[derive(Clone, Copy)]
struct Alignment {
    use_network: bool,
    /// The network's global scale.
    scale: f32,
    /// The global median of SGM's inverse depth.
    median_inv: f32,
}

impl Alignment {
    #[inline(always)]
    fn inv(&self, q: f32) -> f32 {
        if self.use_network && q.is_finite() && q > 0.0 { q * self.scale } else { self.median_inv }
    }
}

/// The anchors pass's constants (see [`anchored_fusion`]).
struct AnchorPass {
    align: Alignment,
    rows_per_rad: f32,
    /// The noise floor σ₀ and SGM's matching noise in rows.
    floor: f32,
    matching: f32,
    weak_confidence: f32,
}

crate::sgm::simd::dispatch!(fn anchor_row(pass: &AnchorPass, planes: [&[f32]; 6], out: &mut [MaybeUninit<Anchor>]) -> usize => anchor_row_body);

/// One row of anchors from the row's network inverse depth and SGM's depth, disparity,
/// confidence, weak depth and weak disparity (`planes`); returns how many have a weight.
#[inline(always)]
fn anchor_row_body(pass: &AnchorPass, planes: [&[f32]; 6], out: &mut [MaybeUninit<Anchor>]) -> usize {
    let [net, strong_depth, strong_disparity, confidence, weak_depth, weak_disparity] = planes;
    let mut count = 0;
    // Iterators in step rather than indices, so that the loop carries no bounds checks.
    let strong = strong_depth.iter().zip(strong_disparity).zip(confidence);
    let weak = weak_depth.iter().zip(weak_disparity);
    for (((out, &q), ((&strong_depth, &strong_disparity), &confidence)), (&weak_depth, &weak_disparity)) in
        out.iter_mut().zip(net).zip(strong).zip(weak)
    {
        // Computed for every pixel and kept where SGM has a value, so that the loop has no
        // branch on validity (`ln` of a value that is not kept is harmless bit arithmetic).
        let strong = strong_depth.is_finite();
        let (d, disparity) = if strong { (strong_depth, strong_disparity) } else { (weak_depth, weak_disparity) };
        let rows = disparity * pass.rows_per_rad;
        // SGM's confidence without its precision factor: the noise below models that.
        let c = if strong { confidence / sgm::precision(rows) } else { pass.weak_confidence };
        let spread = if rows.is_finite() && rows > 0.0 { pass.matching / (rows * pass.floor) } else { 0.0 };
        let noise = 1.0 + spread * spread;
        let candidate = Anchor {
            target: ln(d * pass.align.inv(q)),
            weight: c.min(1.0) / noise,
            signed_noise: if strong { noise } else { -noise },
        };
        let anchor = if d.is_finite() && d > 0.0 && c > 0.0 { candidate } else { Anchor::default() };
        count += usize::from(anchor.weight > 0.0);
        out.write(anchor);
    }
    count
}

/// The answer pass's constants (see [`anchored_fusion`]).
struct AnswerPass {
    align: Alignment,
    /// σ₀².
    floor2: f32,
}

crate::sgm::simd::dispatch!(fn answer_row(pass: &AnswerPass, pixels: (&[Anchor], &[f32], &[f32]), fields: [&[f32]; 3], out_depth: &mut [MaybeUninit<f32>], out_confidence: &mut [MaybeUninit<f32>]) => answer_row_body);

/// One row of the answer from the row's anchors, network inverse depth and SGM confidence
/// (`pixels`) and the coarse fields at its pixels (`fields`: the offset δ, the anchors' mean
/// squared residual, the confidence off the anchors).
#[inline(always)]
fn answer_row_body(pass: &AnswerPass, pixels: (&[Anchor], &[f32], &[f32]), fields: [&[f32]; 3], out_depth: &mut [MaybeUninit<f32>], out_confidence: &mut [MaybeUninit<f32>]) {
    let (anchor, net, sgm_confidence) = pixels;
    let [d, m, c] = fields;
    let floor2 = pass.floor2;
    // Iterators in step rather than indices, so that the loop carries no bounds checks.
    let fields = d.iter().zip(m).zip(c);
    let pixels = anchor.iter().zip(net).zip(sgm_confidence);
    for (((out_depth, out_confidence), ((&a, &q), &sgm_confidence)), ((&delta, &m), &c)) in
        out_depth.iter_mut().zip(out_confidence.iter_mut()).zip(pixels).zip(fields)
    {
        let sgm_var = floor2 * a.noise();
        let share = sgm_var / (sgm_var + m + floor2);
        let blended = delta + (1.0 - share) * (a.target - delta);
        let kept = a.weight > 0.0;
        // A weak match is SGM's guess in a hole: the answer follows it, but is only as sure of
        // it as of a hole's fill.
        let (log, confidence) = if kept && !a.weak() {
            (blended, sgm_confidence.min(1.0))
        } else if kept {
            (blended, c.clamp(0.0, 1.0))
        } else {
            (delta, c.clamp(0.0, 1.0))
        };
        out_depth.write(exp(log) / pass.align.inv(q));
        out_confidence.write(confidence);
    }
}

/// The anchors' mean squared residual where none is near: large enough that SGM keeps its value.
const NO_ANCHOR_NEARBY: f32 = 1e6;

/// The shortest ring of blocks a coarse grid may have.
const MIN_RING: usize = 8;

/// A coarse grid: blocks of `2^shift × 2^shift` pixels, the first starting at column `origin`,
/// and each pixel's bilinear taps between block centres (wrapping in longitude, clamped at the
/// poles).
#[derive(Clone)]
struct Level {
    shift: u32,
    origin: usize,
    width: usize,
    height: usize,
    /// Per column: its block.
    col_block: Vec<usize>,
    /// The weight of the right block centre for each of the `2^shift` columns from one centre
    /// to the next.
    taps: Vec<f32>,
    /// Per row: upper block row, lower block row, weight of the lower one.
    rows: Vec<(usize, usize, f32)>,
    /// Per block: the summed image-edge weights of the fine edges to its east and south
    /// neighbours, times the sphere's metric (before λ).
    east: Vec<f64>,
    south: Vec<f64>,
}

impl Level {
    /// The image column of the `k`-th column counted from the origin.
    fn column(&self, k: usize) -> usize {
        let x = k + self.origin;
        if x >= self.col_block.len() {
            x - self.col_block.len()
        } else {
            x
        }
    }

    /// `field` at every pixel of row `y` (image-column order): bilinear between the centres of
    /// the blocks around it, wrapping in longitude.
    ///
    /// Between two block centres the column weights are the same `2^shift` values whatever
    /// the pair (`taps`), so the row is made run by run, columns counted from the origin, and
    /// turned into image order at the end: no per-pixel lookup of its taps.
    fn row_values(&self, field: &[f32], y: usize) -> Vec<f32> {
        let (y0, y1, s) = self.rows[y];
        let cw = self.width;
        let (upper, lower) = (&field[y0 * cw..(y0 + 1) * cw], &field[y1 * cw..(y1 + 1) * cw]);
        let coarse: Vec<f32> = upper.iter().zip(lower).map(|(&a, &b)| a + s * (b - a)).collect();
        let w = self.col_block.len();
        let (step, half) = (self.taps.len(), self.taps.len() / 2);
        let mut out = Vec::with_capacity(w);
        let run = |out: &mut Vec<f32>, a: f32, b: f32, taps: &[f32]| {
            out.extend(taps.iter().map(|&t| a + t * (b - a)));
        };
        // Before the first centre: between the last block and the first (the seam).
        run(&mut out, coarse[cw - 1], coarse[0], &self.taps[step - half..step - half + half.min(w)]);
        for j in 0..cw {
            let start = j * step + half;
            if start >= w {
                break;
            }
            let next = if j + 1 == cw { 0 } else { j + 1 };
            run(&mut out, coarse[j], coarse[next], &self.taps[..step.min(w - start)]);
        }
        out.rotate_right(self.origin);
        out
    }
}

/// Sums of one level's data weights (`data[cell]`) and weighted targets (`rhs[k][cell]`).
struct Accumulator {
    data: Vec<f64>,
    rhs: Vec<Vec<f64>>,
    /// The pixels that contributed.
    count: usize,
}

/// The sphere's weights of one image, and the solves on its coarser grids.
struct Grid<'a> {
    size: Equirect,
    guide: &'a [u8],
    params: AnchoredParams,
    /// cos φ of each row, and of the edge below each row.
    cos_row: Vec<f64>,
    cos_below: Vec<f64>,
    /// The brightest column of the guide: blocks are laid out from it, not from column 0, so
    /// that rotating the image in longitude rotates the blocks with it and the answer exactly.
    origin: usize,
}

impl<'a> Grid<'a> {
    fn new(size: Equirect, guide: &'a [u8], params: &AnchoredParams) -> Self {
        let h = size.height();
        let cos_row = (0..h).map(|y| size.latitude(y as f64).cos()).collect();
        let cos_below = (0..h)
            .map(|y| size.latitude(y as f64 + 0.5).cos())
            .collect();
        let w = size.width();
        // Column sums, bands of rows in parallel (integers: the order does not matter).
        let sums = guide
            .par_chunks(w * 32)
            .map(|band| {
                let mut sums = vec![0u64; w];
                for row in band.chunks_exact(w) {
                    for (s, &v) in sums.iter_mut().zip(row) {
                        *s += u64::from(v);
                    }
                }
                sums
            })
            .reduce_with(|mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                a
            })
            .unwrap_or_else(|| vec![0; w]);
        let origin = (0..w)
            .max_by_key(|&x| (sums[x], std::cmp::Reverse(x)))
            .unwrap_or(0);
        Self {
            size,
            guide,
            params: *params,
            cos_row,
            cos_below,
            origin,
        }
    }

    /// log₂ of the block size of [`Grid::level`]`(target_width)`.
    fn shift(&self, target_width: usize) -> u32 {
        let w = self.size.width();
        let mut shift = 0;
        while w.div_ceil(1 << (shift + 1)) >= target_width.max(MIN_RING) {
            shift += 1;
        }
        shift
    }

    /// The level whose width is the largest `W / 2^k` not above `target_width` (at least
    /// [`MIN_RING`], at most the image).
    fn level(&self, target_width: usize) -> Level {
        let (w, h) = (self.size.width(), self.size.height());
        let shift = self.shift(target_width);
        let (cw, ch) = (w.div_ceil(1 << shift), h.div_ceil(1 << shift));
        let step = (1u64 << shift) as f32;
        let origin = self.origin;
        let shifted = |x: usize| (x + w - origin) % w;
        let col_block = (0..w).map(|x| shifted(x) >> shift).collect();
        // Exact in f32 (sums and quotients of small multiples of a power of two): each tap is the
        // same whichever pair of centres it lies between.
        let taps = (0..1usize << shift)
            .map(|i| {
                let f = (((1usize << shift) / 2 + i) as f32 + 0.5) / step - 0.5;
                f - f.floor()
            })
            .collect();
        let rows = (0..h)
            .map(|y| {
                let f = ((y as f32 + 0.5) / step - 0.5).clamp(0.0, (ch - 1) as f32);
                let y0 = (f.floor() as usize).min(ch.saturating_sub(2));
                if ch > 1 {
                    (y0, y0 + 1, f - y0 as f32)
                } else {
                    (0, 0, 0.0)
                }
            })
            .collect();
        let mut level = Level {
            shift,
            origin,
            width: cw,
            height: ch,
            col_block,
            taps,
            rows,
            east: Vec::new(),
            south: Vec::new(),
        };
        // Only the fine edges that cross between blocks survive aggregation.
        // Block rows in parallel; within a block each sum is taken in the same order as serially.
        let mut east = vec![0.0; cw * ch];
        let mut south = vec![0.0; cw * ch];
        east.par_chunks_mut(cw)
            .zip(south.par_chunks_mut(cw))
            .enumerate()
            .for_each(|(cy, (east, south))| {
                for y in (cy << shift)..((cy + 1) << shift).min(h) {
                    for (cx, e) in east.iter_mut().enumerate() {
                        let x = level.column(((cx + 1) << shift).min(w) - 1);
                        let next = if x + 1 == w { 0 } else { x + 1 };
                        *e += self.edge(y * w + x, y * w + next) / self.cos_row[y];
                    }
                }
                if cy + 1 < ch {
                    let y = ((cy + 1) << shift) - 1;
                    for x in 0..w {
                        south[level.col_block[x]] +=
                            self.edge(y * w + x, (y + 1) * w + x) * self.cos_below[y];
                    }
                }
            });
        level.east = east;
        level.south = south;
        level
    }

    /// Sums, per block of `level`, `cos φ · weight` and `cos φ · weight · target_k` over the
    /// pixels for which `f(pixel, fields at the pixel, its index)` gives `Some((weight, targets))`, and
    /// counts those pixels. `pixels` is the image's plane of what `f` reads (and may change);
    /// each field is a coarse grid's values, bilinear between its block centres. With
    /// `stride` > 1 only every `stride`-th pixel of every `stride`-th row is visited (counted
    /// `stride²` times): the coarse alignments need no more. Block rows are summed in parallel
    /// on the current rayon pool.
    fn accumulate<P: Send, const F: usize, const K: usize>(
        &self,
        level: &Level,
        pixels: &mut [P],
        fields: [(&Level, &[f32]); F],
        stride: usize,
        f: impl Fn(&mut P, [f32; F], usize) -> Option<(f32, [f32; K])> + Sync,
    ) -> Accumulator {
        let (w, h) = (self.size.width(), self.size.height());
        let (cw, step) = (level.width, 1usize << level.shift);
        let mut data = vec![0.0; cw * level.height];
        let mut rhs = vec![0.0; cw * level.height * K];
        let count = (stride * stride) as f64;
        let visited = data
            .par_chunks_mut(cw)
            .zip(rhs.par_chunks_mut(cw * K))
            .zip(pixels.par_chunks_mut(w * step))
            .enumerate()
            .map(|(cy, ((data, rhs), pixels))| {
                let mut visited = 0;
                for y in (cy * step..((cy + 1) * step).min(h)).step_by(stride) {
                    let cos = self.cos_row[y] * count;
                    let rows = fields.map(|(l, field)| l.row_values(field, y));
                    let line = &mut pixels[(y - cy * step) * w..][..w];
                    // Columns counted from the origin, so that a rotation visits the same pixels.
                    for x in (0..w).step_by(stride).map(|k| level.column(k)) {
                        let values = rows.each_ref().map(|row| row[x]);
                        if let Some((wt, targets)) = f(&mut line[x], values, y * w + x) {
                            let (cx, wc) = (level.col_block[x], cos * f64::from(wt));
                            data[cx] += wc;
                            for (k, t) in targets.into_iter().enumerate() {
                                rhs[cx * K + k] += wc * f64::from(t);
                            }
                            visited += 1;
                        }
                    }
                }
                visited
            })
            .sum();
        let rhs = (0..K)
            .map(|k| rhs.iter().skip(k).step_by(K).copied().collect())
            .collect();
        Accumulator { data, rhs, count: visited }
    }

    /// The image-edge factor `k(ΔI)` of the edge between pixels `i` and `j`.
    fn edge(&self, i: usize, j: usize) -> f64 {
        let diff =
            (f64::from(self.guide[i]) - f64::from(self.guide[j])) / self.params.edge_contrast;
        1.0 / (1.0 + diff * diff)
    }

    /// Solves the membrane of `level` with smoothness `lambda`, the accumulated data (plus
    /// `screening · cos φ` on every pixel) for each accumulated target.
    fn solve(
        &self,
        level: &Level,
        lambda: f64,
        acc: Accumulator,
        screening: f64,
        start: Option<&[f32]>,
    ) -> Vec<Vec<f32>> {
        let w = self.size.width();
        let (cw, ch, shift) = (level.width, level.height, level.shift);
        let step = 1usize << shift;
        // A block face sums `step` fine edges, but the values it couples lie `step` pixels apart:
        // dividing by `step` keeps the coarse energy that of a smooth field, not of one stepped
        // at every face. The pixel-count factor makes λ mean the same at every resolution.
        let lambda = lambda * (w as f64 / 512.0).powi(2) / step as f64;
        let mut data = acc.data;
        if screening > 0.0 {
            for (y, cos) in self.cos_row.iter().enumerate() {
                let row = &mut data[(y >> shift) * cw..((y >> shift) + 1) * cw];
                for (cx, d) in row.iter_mut().enumerate() {
                    let pixels = (((cx + 1) * step).min(w) - cx * step) as f64;
                    *d += screening * cos * pixels;
                }
            }
        }
        let mut m = Membrane::zeros(cw, ch);
        for i in 0..cw * ch {
            m.set(i, data[i], lambda * level.east[i], lambda * level.south[i]);
        }
        let total: f64 = data.iter().sum();
        let mg = Multigrid::new(m);
        // The right-hand sides are independent solves of one system: in parallel.
        acc.rhs
            .into_par_iter()
            .map(|b| {
                // Start from the given field (a previous solve of a nearby problem) or from the
                // weighted mean, the membrane's answer far from every anchor.
                let mut x = match start {
                    Some(start) if start.len() == cw * ch => {
                        start.iter().map(|&v| f64::from(v)).collect()
                    }
                    _ => vec![
                        if total > 0.0 {
                            b.iter().sum::<f64>() / total
                        } else {
                            0.0
                        };
                        cw * ch
                    ],
                };
                mg.solve(
                    &b,
                    &mut x,
                    &SolveOptions {
                        tolerance: 1e-3,
                        max_iterations: 40,
                    },
                );
                x.into_iter().map(|v| v as f32).collect()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The per-row passes give the same bits at every vector level the CPU offers, on rows with
    /// every kind of pixel: SGM's, weak matches, holes, and a network with and without values.
    #[test]
    fn the_row_passes_are_the_same_at_every_vector_level() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let n = 1000;
        let pick = |rng: &mut rand_chacha::ChaCha8Rng, p: f64, v: f32| if rng.random_bool(p) { v } else { f32::NAN };
        let mut planes: [Vec<f32>; 6] = std::array::from_fn(|_| Vec::with_capacity(n));
        for _ in 0..n {
            let net = if rng.random_bool(0.9) { rng.random_range(0.05f32..3.0) } else { 0.0 };
            let (d, wd) = (rng.random_range(0.3f32..20.0), rng.random_range(0.3f32..20.0));
            let depth = pick(&mut rng, 0.6, d);
            let weak = pick(&mut rng, 0.5, wd);
            // Disparities (radians) and confidence where the depths have values.
            let (disparity, weak_disparity) = (rng.random_range(0.001f32..0.3), rng.random_range(0.001f32..0.3));
            let confidence = rng.random_range(0.0f32..1.0);
            let values = [
                net,
                depth,
                if depth.is_finite() { disparity } else { f32::NAN },
                if depth.is_finite() { confidence } else { 0.0 },
                weak,
                if weak.is_finite() { weak_disparity } else { f32::NAN },
            ];
            for (p, v) in planes.iter_mut().zip(values) {
                p.push(v);
            }
        }
        let align = Alignment { use_network: true, scale: 0.8, median_inv: 0.4 };
        let pass = AnchorPass { align, rows_per_rad: 256.0 / std::f32::consts::PI, floor: 0.035, matching: 0.2, weak_confidence: 0.05 };
        let planes = planes.each_ref().map(Vec::as_slice);
        let anchors = |isa| {
            let mut out = vec![MaybeUninit::uninit(); n];
            let count = anchor_row(isa, &pass, planes, &mut out);
            // SAFETY: `anchor_row` writes every element.
            let out: Vec<Anchor> = out.into_iter().map(|a| unsafe { a.assume_init() }).collect();
            (count, out)
        };
        let fields: [Vec<f32>; 3] = std::array::from_fn(|k| (0..n).map(|_| rng.random_range(-0.5f32..0.5) * if k == 2 { -2.0 } else { 1.0 }).collect());
        let answer = |isa, anchor: &[Anchor]| {
            let (mut depth, mut confidence) = (vec![MaybeUninit::uninit(); n], vec![MaybeUninit::uninit(); n]);
            let pass = AnswerPass { align, floor2: 0.035 * 0.035 };
            answer_row(isa, &pass, (anchor, planes[0], planes[3]), fields.each_ref().map(Vec::as_slice), &mut depth, &mut confidence);
            // SAFETY: `answer_row` writes every element of both.
            let bits = |v: Vec<MaybeUninit<f32>>| v.into_iter().map(|x| unsafe { x.assume_init() }.to_bits()).collect::<Vec<u32>>();
            (bits(depth), bits(confidence))
        };
        let (count, portable) = anchors(sgm::Isa::Portable);
        assert!(count > n / 2 && count < n, "{count} anchors: the rows must mix every kind of pixel");
        let portable_answer = answer(sgm::Isa::Portable, &portable);
        for isa in sgm::Isa::available() {
            let (c, got) = anchors(isa);
            assert_eq!(c, count, "{isa:?}");
            for (a, b) in got.iter().zip(&portable) {
                assert_eq!([a.target, a.weight, a.signed_noise].map(f32::to_bits), [b.target, b.weight, b.signed_noise].map(f32::to_bits), "{isa:?}");
            }
            assert_eq!(answer(isa, &got), portable_answer, "{isa:?}");
        }
    }
}
