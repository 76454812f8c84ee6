//! The paper's seven depth metrics (Abs Rel, Sq Rel, RMSE, RMSE log, δ < 1.25, 1.25², 1.25³), per
//! image and averaged over a data set.
//!
//! # Which pixels count
//! A pixel is **eligible** when the mask allows it and its ground truth is finite and in
//! `(min_depth_m, max_depth_m]` (default `(0, 20]` m). It is **evaluated** when, in addition, the
//! prediction is finite and > 0. A method that declines to predict a pixel (SGM's invalidated
//! matches, NaN/∞ output) is therefore scored only where it predicted, and
//! [`DepthMetrics::coverage`] = evaluated / eligible is always reported beside the scores: a
//! sparse method cannot look better without its coverage showing it. For a dense network the
//! coverage is 1 and the scores are the usual ones. An image with no evaluated pixel gets NaN
//! scores and is skipped (and counted) by the aggregate.
//!
//! # Median scaling
//! With [`MetricOptions::median_scaling`] the prediction is multiplied by
//! `median(gt) / median(pred)` over the evaluated pixels before scoring (the median of an even
//! count is the mean of the two middle values, as numpy's), so the scores ignore the global scale.
//! Optional clamping to `[min_depth_m, max_depth_m]` happens after scaling.
//!
//! # Aggregation
//! [`MetricsAggregate`] averages the per-image scores (each image weighs the same, as peers'
//! evaluation scripts do) and sums the pixel counts.

use std::fmt;

use crate::geometry::{Equirect, VerticalRig};
use crate::raster::{DepthMap, Plane};
use crate::stats::median;
use crate::{Error, Result};

/// Which pixels are scored and how the prediction is treated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MetricOptions {
    /// Ground truth must be **greater** than this (metres).
    pub min_depth_m: f32,
    /// Ground truth must be at most this (metres); `+∞` for no cap.
    pub max_depth_m: f32,
    /// Scale the prediction by `median(gt)/median(pred)` over the evaluated pixels.
    pub median_scaling: bool,
    /// Clamp the (scaled) prediction to `[min_depth_m, max_depth_m]` before scoring.
    pub clamp_prediction: bool,
}

impl Default for MetricOptions {
    fn default() -> Self {
        Self { min_depth_m: 0.0, max_depth_m: 20.0, median_scaling: false, clamp_prediction: false }
    }
}

impl MetricOptions {
    fn validate(&self) -> Result<()> {
        let (lo, hi) = (self.min_depth_m, self.max_depth_m);
        if !(lo.is_finite() && lo >= 0.0 && hi > lo) {
            return Err(Error::invalid(format!(
                "depth range ({lo}, {hi}] m: need 0 ≤ min < max (max may be infinite)"
            )));
        }
        Ok(())
    }
}

/// The seven scores of one image (or their mean over images), with the pixels behind them.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DepthMetrics {
    pub abs_rel: f64,
    pub sq_rel: f64,
    /// Metres.
    pub rmse: f64,
    pub rmse_log: f64,
    pub delta1: f64,
    pub delta2: f64,
    pub delta3: f64,
    /// Pixels scored (eligible and predicted).
    #[serde(default)]
    pub pixels: u64,
    /// Pixels eligible (mask, ground truth in range), predicted or not.
    #[serde(default)]
    pub eligible_pixels: u64,
    /// The factor the prediction was multiplied by (1 without median scaling; for an aggregate, the
    /// mean over images).
    #[serde(default = "unit_scale")]
    pub scale: f64,
}

fn unit_scale() -> f64 {
    1.0
}

impl DepthMetrics {
    /// Scored / eligible pixels (NaN when nothing was eligible).
    pub fn coverage(&self) -> f64 {
        self.pixels as f64 / self.eligible_pixels as f64
    }

    /// No pixel was scored; the scores are NaN.
    pub fn is_empty(&self) -> bool {
        self.pixels == 0
    }

    fn scores(&self) -> [f64; 7] {
        [self.abs_rel, self.sq_rel, self.rmse, self.rmse_log, self.delta1, self.delta2, self.delta3]
    }

    /// Column names in the order of [`fmt::Display`].
    pub const NAMES: [&'static str; 7] = ["abs_rel", "sq_rel", "rmse", "rmse_log", "d1", "d2", "d3"];
}

impl fmt::Display for DepthMetrics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (name, value) in Self::NAMES.iter().zip(self.scores()) {
            write!(f, "{name} {value:.4}  ")?;
        }
        write!(f, "pixels {} coverage {:.3}", self.pixels, self.coverage())
    }
}

/// Scores `pred` against `gt` (both metres, same size) over the pixels that `mask` allows (all
/// when `None`); see the module docs for which pixels count.
///
/// # Errors
/// [`Error::InvalidInput`] if the sizes differ or the options' depth range is empty or negative.
pub fn compute(pred: &DepthMap, gt: &DepthMap, mask: Option<&Plane<bool>>, opts: &MetricOptions) -> Result<DepthMetrics> {
    opts.validate()?;
    let size = (gt.width(), gt.height());
    if (pred.width(), pred.height()) != size {
        return Err(Error::invalid(format!(
            "prediction is {}×{} but the ground truth is {}×{}",
            pred.width(),
            pred.height(),
            size.0,
            size.1
        )));
    }
    if let Some(m) = mask
        && (m.width(), m.height()) != size
    {
        return Err(Error::invalid(format!("mask is {}×{} but the ground truth is {}×{}", m.width(), m.height(), size.0, size.1)));
    }

    let mut eligible = 0u64;
    let mut pairs: Vec<(f64, f64)> = Vec::new();
    for (i, (&p, &g)) in pred.data().iter().zip(gt.data()).enumerate() {
        let allowed = mask.is_none_or(|m| m.data()[i]);
        if !(allowed && g.is_finite() && g > opts.min_depth_m && g <= opts.max_depth_m) {
            continue;
        }
        eligible += 1;
        if p.is_finite() && p > 0.0 {
            pairs.push((f64::from(p), f64::from(g)));
        }
    }

    let scale = if opts.median_scaling && !pairs.is_empty() {
        let mut gts: Vec<f64> = pairs.iter().map(|x| x.1).collect();
        let mut preds: Vec<f64> = pairs.iter().map(|x| x.0).collect();
        median(&mut gts) / median(&mut preds)
    } else {
        1.0
    };
    let (lo, hi) = (f64::from(opts.min_depth_m), f64::from(opts.max_depth_m));

    let mut sums = [0.0f64; 7];
    for &(p, g) in &pairs {
        let mut p = p * scale;
        if opts.clamp_prediction {
            // The lower bound stays positive so the log and the ratio remain defined.
            p = p.clamp(lo.max(f64::MIN_POSITIVE), hi);
        }
        let diff = p - g;
        let ratio = (p / g).max(g / p);
        sums[0] += diff.abs() / g;
        sums[1] += diff * diff / g;
        sums[2] += diff * diff;
        sums[3] += (p.ln() - g.ln()).powi(2);
        sums[4] += f64::from(u8::from(ratio < 1.25));
        sums[5] += f64::from(u8::from(ratio < 1.25 * 1.25));
        sums[6] += f64::from(u8::from(ratio < 1.25 * 1.25 * 1.25));
    }
    let n = pairs.len() as f64; // 0 → every score NaN, as documented
    let mean = sums.map(|s| s / n);
    Ok(DepthMetrics {
        abs_rel: mean[0],
        sq_rel: mean[1],
        rmse: mean[2].sqrt(),
        rmse_log: mean[3].sqrt(),
        delta1: mean[4],
        delta2: mean[5],
        delta3: mean[6],
        pixels: pairs.len() as u64,
        eligible_pixels: eligible,
        scale,
    })
}

/// Mean of per-image metrics over a data set, with pixel totals.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MetricsAggregate {
    sums: [f64; 7],
    scale_sum: f64,
    images: usize,
    empty_images: usize,
    pixels: u64,
    eligible_pixels: u64,
}

impl MetricsAggregate {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one image's metrics; an image with no scored pixel only counts as empty.
    pub fn add(&mut self, m: &DepthMetrics) {
        self.eligible_pixels += m.eligible_pixels;
        if m.is_empty() {
            self.empty_images += 1;
            return;
        }
        for (s, v) in self.sums.iter_mut().zip(m.scores()) {
            *s += v;
        }
        self.scale_sum += m.scale;
        self.images += 1;
        self.pixels += m.pixels;
    }

    /// Images that contributed scores.
    pub fn images(&self) -> usize {
        self.images
    }

    /// Images skipped because none of their pixels could be scored.
    pub fn empty_images(&self) -> usize {
        self.empty_images
    }

    /// The mean of the per-image scores (`None` before any non-empty image); `pixels` and
    /// `eligible_pixels` are totals, so [`DepthMetrics::coverage`] is the pooled coverage.
    pub fn mean(&self) -> Option<DepthMetrics> {
        if self.images == 0 {
            return None;
        }
        let n = self.images as f64;
        let m = self.sums.map(|s| s / n);
        Some(DepthMetrics {
            abs_rel: m[0],
            sq_rel: m[1],
            rmse: m[2],
            rmse_log: m[3],
            delta1: m[4],
            delta2: m[5],
            delta3: m[6],
            pixels: self.pixels,
            eligible_pixels: self.eligible_pixels,
            scale: self.scale_sum / n,
        })
    }
}

impl Extend<DepthMetrics> for MetricsAggregate {
    fn extend<I: IntoIterator<Item = DepthMetrics>>(&mut self, iter: I) {
        for m in iter {
            self.add(&m);
        }
    }
}

/// How well a disparity map matches exact depth: over the pixels within the polar limit that have
/// a finite positive true depth (`evaluated`), how many the matcher kept (`valid`), how many of
/// those are more than one row off the exact disparity (`bad`), and their Abs Rel (each pixel's
/// capped at 1, a disparity at infinity counting 1). Sums, so that scenes add up.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DisparityScore {
    pub evaluated: usize,
    pub valid: usize,
    pub bad: usize,
    pub abs_rel_sum: f64,
}

impl DisparityScore {
    /// Scores `disparity_rows` (row-major, NaN where invalid) of a `size` image against
    /// `gt_depth`, radial metres from the bottom camera of `rig`.
    pub fn of(size: Equirect, rig: VerticalRig, gt_depth: &Plane<f32>, disparity_rows: &[f32], polar_limit_deg: f64) -> Self {
        let mut s = Self::default();
        let (w, h) = (size.width(), size.height());
        for y in 0..h {
            let lat = size.latitude(y as f64);
            if lat.abs() > polar_limit_deg.to_radians() {
                continue;
            }
            for x in 0..w {
                let g = f64::from(*gt_depth.get(x, y));
                if !(g.is_finite() && g > 0.0) {
                    continue;
                }
                s.evaluated += 1;
                let d = f64::from(disparity_rows[y * w + x]);
                if !d.is_finite() {
                    continue;
                }
                s.valid += 1;
                if (d - size.disparity_rows(rig.disparity_from_depth(lat, g))).abs() > 1.0 {
                    s.bad += 1;
                }
                let z = rig.depth_from_disparity(lat, size.disparity_rad(d));
                s.abs_rel_sum += if z.is_finite() { ((z - g).abs() / g).min(1.0) } else { 1.0 };
            }
        }
        s
    }

    pub fn add(&mut self, other: Self) {
        self.evaluated += other.evaluated;
        self.valid += other.valid;
        self.bad += other.bad;
        self.abs_rel_sum += other.abs_rel_sum;
    }

    /// Abs Rel over the valid pixels.
    pub fn abs_rel(&self) -> f64 {
        self.abs_rel_sum / self.valid.max(1) as f64
    }
    /// Share of the evaluated pixels that are valid.
    pub fn valid_fraction(&self) -> f64 {
        self.valid as f64 / self.evaluated.max(1) as f64
    }
    /// Share of the valid pixels more than one row off.
    pub fn bad_fraction(&self) -> f64 {
        self.bad as f64 / self.valid.max(1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(v: &[f32]) -> DepthMap {
        Plane::from_vec(v.len(), 1, v.to_vec())
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    /// Five pixels worked by hand (pred, gt → |d|/g, d²/g, d², ratio):
    /// (1, 1) → 0, 0, 0, 1 (δ1 δ2 δ3); (2, 1) → 1, 1, 1, 2 (none); (4, 5) → 0.2, 0.2, 1, 1.25
    /// (δ2 δ3: the δ tests are strict); (3, 2) → 0.5, 0.5, 1, 1.5 (δ2 δ3); (1.8, 1) → 0.8, 0.64,
    /// 0.64, 1.8 (δ3). Abs Rel = 2.5/5 = 0.5, Sq Rel = 2.34/5 = 0.468, RMSE = √(3.64/5) = 0.853229,
    /// RMSE log = √((ln²2 + ln²0.8 + ln²1.5 + ln²1.8)/5) = √(1.040142/5) = 0.456101,
    /// δ = 1/5, 3/5, 4/5.
    const PRED: [f32; 5] = [1.0, 2.0, 4.0, 3.0, 1.8];
    const GT: [f32; 5] = [1.0, 1.0, 5.0, 2.0, 1.0];

    fn assert_hand_values(m: &DepthMetrics) {
        assert!(close(m.abs_rel, 0.5, 1e-7), "{m:?}");
        assert!(close(m.sq_rel, 0.468, 1e-7), "{m:?}");
        assert!(close(m.rmse, 0.853_229, 1e-6), "{m:?}");
        assert!(close(m.rmse_log, 0.456_101, 1e-6), "{m:?}");
        assert_eq!((m.delta1, m.delta2, m.delta3), (0.2, 0.6, 0.8));
        assert_eq!(m.pixels, 5);
    }

    #[test]
    fn matches_hand_computed_values() {
        let m = compute(&plane(&PRED), &plane(&GT), None, &MetricOptions::default()).unwrap();
        assert_hand_values(&m);
        assert_eq!((m.eligible_pixels, m.scale, m.coverage()), (5, 1.0, 1.0));
    }

    #[test]
    fn mask_range_and_unpredicted_pixels_are_excluded() {
        let mut pred = PRED.to_vec();
        let mut gt = GT.to_vec();
        let mut mask = vec![true; 5];
        // Not eligible: masked out, beyond 20 m, infinite, zero or NaN ground truth.
        for (p, g, m) in [(100.0, 1.0, false), (1.0, 20.5, true), (1.0, f32::INFINITY, true), (1.0, 0.0, true), (1.0, f32::NAN, true)] {
            pred.push(p);
            gt.push(g);
            mask.push(m);
        }
        // Eligible but not predicted: they lower the coverage, not the scores.
        for p in [f32::NAN, f32::INFINITY, 0.0, -3.0] {
            pred.push(p);
            gt.push(2.0);
            mask.push(true);
        }
        let mask = Plane::from_vec(mask.len(), 1, mask);
        let m = compute(&plane(&pred), &plane(&gt), Some(&mask), &MetricOptions::default()).unwrap();
        assert_hand_values(&m);
        assert_eq!(m.eligible_pixels, 9);
        assert!(close(m.coverage(), 5.0 / 9.0, 1e-12));

        // Raising the cap to 25 m lets the 20.5 m pixel in (pred 1 vs 20.5: |d|/g = 0.95122).
        let opts = MetricOptions { max_depth_m: 25.0, ..Default::default() };
        let m = compute(&plane(&pred), &plane(&gt), Some(&mask), &opts).unwrap();
        assert_eq!(m.pixels, 6);
        assert!(close(m.abs_rel, (2.5 + 19.5 / 20.5) / 6.0, 1e-7), "{m:?}");
    }

    #[test]
    fn the_depth_range_is_open_below_and_closed_above() {
        let opts = MetricOptions { min_depth_m: 0.5, max_depth_m: 20.0, ..Default::default() };
        let gt = plane(&[0.5, 0.500_001, 20.0, 20.000_002]);
        let m = compute(&plane(&[1.0; 4]), &gt, None, &opts).unwrap();
        assert_eq!(m.eligible_pixels, 2);
    }

    #[test]
    fn median_scaling_ignores_the_prediction_scale() {
        // A deterministic scatter of depths 0.5–15 m and predictions off by up to ±30 %.
        let gt: Vec<f32> = (0..997).map(|i| 0.5 + ((i * 7919) % 1000) as f32 * 0.0145).collect();
        let pred: Vec<f32> = gt.iter().enumerate().map(|(i, g)| g * (0.7 + ((i * 104_729) % 601) as f32 * 0.001)).collect();
        let opts = MetricOptions { median_scaling: true, ..Default::default() };
        let base = compute(&plane(&pred), &plane(&gt), None, &opts).unwrap();
        for k in [0.01f32, 0.37, 3.0, 1000.0] {
            let scaled: Vec<f32> = pred.iter().map(|p| p * k).collect();
            let m = compute(&plane(&scaled), &plane(&gt), None, &opts).unwrap();
            for (a, b) in m.scores().iter().zip(base.scores()) {
                assert!(close(*a, b, 1e-5 * b.abs().max(1e-3)), "k = {k}: {m:?} vs {base:?}");
            }
            assert!(close(m.scale * f64::from(k), base.scale, 1e-5 * base.scale));
        }
        // Without median scaling the scale matters.
        let unscaled = compute(&plane(&pred.iter().map(|p| p * 3.0).collect::<Vec<_>>()), &plane(&gt), None, &MetricOptions::default()).unwrap();
        assert!(unscaled.abs_rel > 1.5, "{unscaled:?}");
        // A prediction right up to scale scores perfectly.
        let m = compute(&plane(&gt.iter().map(|g| g * 0.25).collect::<Vec<_>>()), &plane(&gt), None, &opts).unwrap();
        assert!(m.abs_rel < 1e-6 && m.delta1 == 1.0 && close(m.scale, 4.0, 1e-6), "{m:?}");
    }


    #[test]
    fn clamping_limits_the_prediction() {
        let opts = MetricOptions { clamp_prediction: true, ..Default::default() };
        // 80 m clamps to 20 m against 10 m truth: Abs Rel 1 instead of 7.
        let m = compute(&plane(&[80.0]), &plane(&[10.0]), None, &opts).unwrap();
        assert_eq!(m.abs_rel, 1.0);
    }

    #[test]
    fn bad_sizes_and_ranges_are_errors() {
        let err = compute(&plane(&[1.0; 3]), &plane(&[1.0; 4]), None, &MetricOptions::default()).unwrap_err();
        assert!(err.to_string().contains("3×1") && err.to_string().contains("4×1"), "{err}");
        let mask = Plane::filled(2, 2, true);
        assert!(compute(&plane(&[1.0; 4]), &plane(&[1.0; 4]), Some(&mask), &MetricOptions::default()).is_err());
        let opts = MetricOptions { min_depth_m: 5.0, max_depth_m: 5.0, ..Default::default() };
        assert!(compute(&plane(&[1.0]), &plane(&[1.0]), None, &opts).unwrap_err().to_string().contains("(5, 5]"));
        let opts = MetricOptions { max_depth_m: f32::INFINITY, ..Default::default() };
        assert_eq!(compute(&plane(&[1.0]), &plane(&[1000.0]), None, &opts).unwrap().pixels, 1);
    }

    #[test]
    fn aggregate_is_the_mean_of_images_and_skips_empty_ones() {
        let opts = MetricOptions::default();
        let a = compute(&plane(&PRED), &plane(&GT), None, &opts).unwrap();
        let b = compute(&plane(&[2.0, 2.0]), &plane(&[2.0, 2.0]), None, &opts).unwrap(); // perfect
        let empty = compute(&plane(&[f32::NAN, 1.0]), &plane(&[1.0, f32::INFINITY]), None, &opts).unwrap();
        assert!(empty.is_empty() && empty.abs_rel.is_nan() && empty.eligible_pixels == 1);
        let mut agg = MetricsAggregate::new();
        assert_eq!(agg.mean(), None);
        agg.extend([a, b, empty]);
        let mean = agg.mean().unwrap();
        assert_eq!((agg.images(), agg.empty_images()), (2, 1));
        assert!(close(mean.abs_rel, 0.25, 1e-7) && close(mean.rmse, 0.853_229 / 2.0, 1e-6));
        assert_eq!((mean.delta1, mean.delta3), (0.6, 0.9));
        assert_eq!((mean.pixels, mean.eligible_pixels), (7, 8));
        assert!(mean.to_string().starts_with("abs_rel 0.2500  sq_rel 0.2340"), "{mean}");
    }
}
