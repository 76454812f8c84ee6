//! The paper's training losses, over PADENet's 4 inverse-depth scales (coarse → fine) with the
//! scale weights 1/4^(4−i), i = 1..4, i.e. 1/64, 1/16, 1/4, 1.
//!
//! - [`supervised`]: smooth-L1 between predicted and ground-truth inverse depth.
//! - [`unsupervised`]: rebuild the bottom view from the top one by sampling along latitude with
//!   the exact vertical-stereo geometry ([`warp_top_to_bottom`]), L1 photometric error, plus the
//!   edge-aware smoothness term with λ = 1 on the disparity in the paper's unit (a fraction of
//!   the image height, B·q/π at the equator for inverse depth q). Taken on mean-normalised
//!   inverse depth instead (Monodepth2's habit, which pairs with λ = 1e-3), λ = 1 let the
//!   smoothness term dominate and the unsupervised runs collapsed to a flat map.
//!
//! Every scale is compared at the input resolution (the prediction is upsampled bilinearly, as
//! in Monodepth2), so coarse scales are not judged against a blurred target; the smoothness term
//! is taken at each scale's own resolution against the image downscaled to it.

use std::f32::consts::{FRAC_PI_2, PI};

use burn::tensor::module::{avg_pool2d, interpolate};
use burn::tensor::ops::{AvgPoolOptions, InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Int, Tensor, TensorData};

use crate::model::{NUM_SCALES, PadeNetOutput};

/// Weight of scale i (0 = coarsest 1/8, 3 = finest): 1/4^(3−i), the paper's 1/4^(4−i) for i = 1..4.
pub fn scale_weight(i: usize) -> f32 {
    1.0 / 4f32.powi((NUM_SCALES - 1 - i) as i32)
}

/// Settings of the losses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossConfig {
    /// Smooth-L1 transition in 1/m. PyTorch's default of 1 would make it plain L2 over the whole
    /// indoor range (inverse depth 0.05–2 /m); 0.1 /m keeps it L1-like for gross errors.
    pub smooth_l1_beta: f32,
    /// Weight of the edge-aware smoothness term (the paper: 1).
    pub lambda_smooth: f32,
    /// Rows above this |latitude| are left out of the photometric term: vertical parallax
    /// vanishes at the poles (the same rule as the SGM engine's polar limit).
    pub polar_limit_deg: f32,
    /// Vertical baseline of the training rig in metres.
    pub baseline_m: f32,
}

impl LossConfig {
    /// The paper's settings for a rig of `baseline_m`.
    pub fn new(baseline_m: f32) -> Self {
        Self { smooth_l1_beta: 0.1, lambda_smooth: 1.0, polar_limit_deg: 70.0, baseline_m }
    }
}

/// Bilinear (half-pixel) resize to `[h, w]`.
pub fn resize(x: Tensor<4>, hw: [usize; 2]) -> Tensor<4> {
    if x.dims()[2..] == hw {
        return x;
    }
    interpolate(x, InterpolateOptions::new(InterpolateMode::Bilinear).with_align_corners(false).with_output_size(hw))
}

/// Masked mean: `sum(x · mask) / max(sum(mask) · channels, 1)`.
fn masked_mean(x: Tensor<4>, mask: Tensor<4>) -> Tensor<1> {
    let channels = x.dims()[1] as f32;
    let den = mask.clone().sum().mul_scalar(channels).clamp_min(1.0);
    (x * mask).sum().div(den)
}

/// Smooth-L1 (Huber with transition `beta`) of `pred − target` over `mask`.
pub fn smooth_l1(pred: Tensor<4>, target: Tensor<4>, mask: Tensor<4>, beta: f32) -> Tensor<1> {
    let diff = (pred - target).abs();
    let quadratic = diff.clone().lower_elem(beta);
    let l = diff.clone().powi_scalar(2).mul_scalar(0.5 / beta).mask_where(quadratic.bool_not(), diff.sub_scalar(0.5 * beta));
    masked_mean(l, mask)
}

/// Supervised loss: Σ_i w_i · smooth-L1(upsampled inverse depth_i, ground truth) over valid pixels.
/// `gt_inv` and `valid` are `[batch, 1, h, w]` at the input resolution.
pub fn supervised(out: &PadeNetOutput, gt_inv: Tensor<4>, valid: Tensor<4>, cfg: &LossConfig) -> Tensor<1> {
    let hw = [gt_inv.dims()[2], gt_inv.dims()[3]];
    let mut total: Option<Tensor<1>> = None;
    for (i, inv) in out.inverse_depth.iter().enumerate() {
        let l = smooth_l1(resize(inv.clone(), hw), gt_inv.clone(), valid.clone(), cfg.smooth_l1_beta).mul_scalar(scale_weight(i));
        total = Some(match total {
            Some(t) => t + l,
            None => l,
        });
    }
    total.expect("PADENet has 4 scales")
}

/// Per-row constants of the bottom camera's latitude grid, `[1, 1, h, 1]`.
fn latitude_rows(h: usize, device: &Device) -> (Tensor<4>, Tensor<4>, Vec<f32>) {
    let lat: Vec<f32> = (0..h).map(|y| FRAC_PI_2 - (y as f32 + 0.5) * PI / h as f32).collect();
    let sin = lat.iter().map(|l| l.sin()).collect::<Vec<_>>();
    let cos = lat.iter().map(|l| l.cos()).collect::<Vec<_>>();
    let t = |v: Vec<f32>| Tensor::from_data(TensorData::new(v, [1, 1, h, 1]), device);
    (t(sin), t(cos), lat)
}

/// Rebuilds the bottom view from the top view through the bottom camera's inverse depth.
///
/// A bottom pixel at latitude θ_b with inverse depth q (1/m) sees the point
/// P = (cos θ_b, sin θ_b)/q in its vertical half-plane; the top camera, B higher, sees it at
/// θ_t = atan2(sin θ_b − B·q, cos θ_b), in the same column (epipolar lines are columns). The top
/// image is sampled there by linear interpolation between rows, which is differentiable in q.
///
/// Shapes: `top` `[b, c, h, w]`, `inv_depth` `[b, 1, h, w]`. Returns the rebuilt view and a mask
/// (`[b, 1, h, w]`, 1/0) of the pixels whose sample lies inside the top image.
pub fn warp_top_to_bottom(top: Tensor<4>, inv_depth: Tensor<4>, baseline_m: f32) -> (Tensor<4>, Tensor<4>) {
    let [b, c, h, w] = top.dims();
    let device = top.device();
    let (sin, cos, _) = latitude_rows(h, &device);
    let lat_top = (sin - inv_depth.mul_scalar(baseline_m)).atan2(cos.expand([b, 1, h, w]));
    // Continuous row in the top image: y = (π/2 − θ)·h/π − 0.5.
    let row = lat_top.neg().add_scalar(FRAC_PI_2).mul_scalar(h as f32 / PI).sub_scalar(0.5);
    let inside = row.clone().greater_equal_elem(0.0).bool_and(row.clone().lower_equal_elem((h - 1) as f32));
    let row0 = row.clone().detach().floor().clamp(0.0, (h - 2) as f32);
    let frac = (row - row0.clone()).clamp(0.0, 1.0);
    let idx0: Tensor<4, Int> = row0.int().expand([b, c, h, w]);
    let idx1 = idx0.clone().add_scalar(1);
    let v0 = top.clone().gather(2, idx0);
    let v1 = top.gather(2, idx1);
    let frac = frac.expand([b, c, h, w]);
    let warped = v0.clone() + (v1 - v0) * frac;
    (warped, inside.float())
}

/// Mask of the rows within the polar limit, `[1, 1, h, 1]`.
fn non_polar_rows(h: usize, limit_deg: f32, device: &Device) -> Tensor<4> {
    let (_, _, lat) = latitude_rows(h, device);
    let v: Vec<f32> = lat.iter().map(|l| f32::from(l.abs() <= limit_deg.to_radians())).collect();
    Tensor::from_data(TensorData::new(v, [1, 1, h, 1]), device)
}

/// Edge-aware smoothness of `disparity` against `image` (same size):
/// mean |∂x d|·e^(−|∂x I|) + mean |∂y d|·e^(−|∂y I|). Longitude wraps: the column difference
/// includes the seam pair (column 0 vs column w−1), as the panorama has no border there.
pub fn edge_aware_smoothness(disparity: Tensor<4>, image: Tensor<4>) -> Tensor<1> {
    let [b, _, h, w] = disparity.dims();
    let d = disparity;
    let grey = image.mean_dim(1);
    let dx = |t: Tensor<4>| t.clone().roll_dim(-1, 3) - t;
    let dy = |t: Tensor<4>| t.clone().slice([0..b, 0..1, 1..h, 0..w]) - t.slice([0..b, 0..1, 0..h - 1, 0..w]);
    let sx = dx(d.clone()).abs() * dx(grey.clone()).abs().neg().exp();
    let sy = dy(d).abs() * dy(grey).abs().neg().exp();
    sx.mean() + sy.mean()
}

/// Unsupervised loss: Σ_i w_i · (L1 photometric(bottom, top warped by scale i) + λ · smoothness_i).
/// `top` and `bottom` are `[batch, 3, h, w]` RGB/255 at the input resolution.
pub fn unsupervised(out: &PadeNetOutput, top: Tensor<4>, bottom: Tensor<4>, cfg: &LossConfig) -> Tensor<1> {
    let [_, _, h, w] = bottom.dims();
    let polar = non_polar_rows(h, cfg.polar_limit_deg, &bottom.device());
    let mut total: Option<Tensor<1>> = None;
    for (i, inv) in out.inverse_depth.iter().enumerate() {
        let (warped, inside) = warp_top_to_bottom(top.clone(), resize(inv.clone(), [h, w]), cfg.baseline_m);
        let mask = inside * polar.clone();
        let photo = masked_mean((warped - bottom.clone()).abs(), mask);
        let [_, _, hi, wi] = inv.dims();
        let f = w / wi;
        let image_i = if f == 1 { bottom.clone() } else { avg_pool2d(bottom.clone(), AvgPoolOptions::new([f, f]).with_stride([f, f])) };
        debug_assert_eq!(image_i.dims()[2..], [hi, wi]);
        // Disparity as a fraction of the image height: angular disparity ≈ B·q (radians, small
        // angle, equator) over the π radians the rows span.
        let smooth = edge_aware_smoothness(inv.clone().mul_scalar(cfg.baseline_m / PI), image_i);
        let l = (photo + smooth.mul_scalar(cfg.lambda_smooth)).mul_scalar(scale_weight(i));
        total = Some(match total {
            Some(t) => t + l,
            None => l,
        });
    }
    total.expect("PADENet has 4 scales")
}

#[cfg(test)]
mod tests {
    use super::*;
    use panocore::geometry::{Equirect, VerticalRig};

    fn t4(v: Vec<f32>, dims: [usize; 4], device: &Device) -> Tensor<4> {
        Tensor::from_data(TensorData::new(v, dims), device)
    }

    fn vals(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_into_vec_as::<f32>().unwrap()
    }

    #[test]
    fn scale_weights_are_the_papers() {
        let w: Vec<f32> = (0..4).map(scale_weight).collect();
        assert_eq!(w, vec![1.0 / 64.0, 1.0 / 16.0, 0.25, 1.0]);
    }

    /// The warp's sampling row agrees with panocore's exact triangulation (a second
    /// implementation, in f64): a top image whose value is its own row index comes back as the
    /// row where the bottom pixel's point appears in the top camera.
    #[test]
    fn warp_samples_where_the_exact_geometry_says() {
        let device = Device::flex();
        let (h, w) = (64, 128);
        let baseline = 0.26;
        let top: Vec<f32> = (0..h * w).map(|i| (i / w) as f32).collect();
        let depths = [0.6f32, 1.5, 4.0];
        let inv: Vec<f32> = (0..h * w).map(|i| 1.0 / depths[i % 3]).collect();
        let (warped, inside) =
            warp_top_to_bottom(t4(top, [1, 1, h, w], &device), t4(inv, [1, 1, h, w], &device), baseline);
        let (warped, inside) = (vals(warped), vals(inside));
        let size = Equirect::new(w, h).unwrap();
        let rig = VerticalRig::new(f64::from(baseline));
        let mut checked = 0;
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let lat_t = rig.top_latitude(size.latitude(y as f64), f64::from(depths[i % 3]));
                let row = size.row(lat_t);
                let expect_inside = (0.0..=(h - 1) as f64).contains(&row);
                assert_eq!(inside[i] == 1.0, expect_inside, "pixel {x},{y}: row {row}");
                if expect_inside {
                    assert!((f64::from(warped[i]) - row).abs() < 2e-3, "pixel {x},{y}: {} vs {row}", warped[i]);
                    checked += 1;
                }
            }
        }
        assert!(checked > h * w * 3 / 4);
    }

    /// The photometric loss is (near) zero at the true depth and grows away from it, and its
    /// gradient points towards the truth: a smooth vertical ramp seen by a rig at 2 m.
    #[test]
    fn photometric_gradient_points_to_the_true_inverse_depth() {
        let device = Device::flex().autodiff();
        let (h, w) = (32, 64);
        let baseline = 0.26f32;
        let size = Equirect::new(w, h).unwrap();
        let rig = VerticalRig::new(f64::from(baseline));
        let depth = 2.0f64;
        // Top image: a smooth function of the top latitude; bottom: the same function of the
        // latitude its pixels' points have in the top camera (a fronto-spherical scene at 2 m).
        let f = |lat: f64| (0.5 + 0.4 * (3.0 * lat).sin()) as f32;
        let top: Vec<f32> = (0..h * w).map(|i| f(size.latitude((i / w) as f64))).collect();
        let bottom: Vec<f32> = (0..h * w).map(|i| f(rig.top_latitude(size.latitude((i / w) as f64), depth))).collect();
        let top = t4(top, [1, 1, h, w], &device);
        let bottom = t4(bottom, [1, 1, h, w], &device);
        let loss_at = |q: f32| {
            let inv = t4(vec![q; h * w], [1, 1, h, w], &device).require_grad();
            let (warped, inside) = warp_top_to_bottom(top.clone(), inv.clone(), baseline);
            let polar = non_polar_rows(h, 60.0, &device);
            let loss = masked_mean((warped - bottom.clone()).abs(), inside * polar);
            let grads = loss.backward();
            let g: f32 = inv.grad(&grads).unwrap().sum().into_scalar();
            (loss.into_scalar::<f32>(), g)
        };
        let (l_true, _) = loss_at(0.5);
        let (l_near, g_near) = loss_at(0.8);
        let (l_far, g_far) = loss_at(0.25);
        assert!(l_true < 0.01, "{l_true}");
        assert!(l_near > 5.0 * l_true && l_far > 5.0 * l_true, "{l_true} {l_near} {l_far}");
        assert!(g_near > 0.0, "too near: the loss must fall as q decreases, got {g_near}");
        assert!(g_far < 0.0, "too far: the loss must fall as q increases, got {g_far}");
    }

    #[test]
    fn smooth_l1_matches_hand_values() {
        let device = Device::flex();
        let pred = t4(vec![0.0, 0.05, 0.5, 2.0], [1, 1, 2, 2], &device);
        let target = t4(vec![0.0; 4], [1, 1, 2, 2], &device);
        let mask = t4(vec![1.0, 1.0, 1.0, 0.0], [1, 1, 2, 2], &device);
        let l: f32 = smooth_l1(pred, target, mask, 0.1).into_scalar();
        // 0, 0.5·0.05²/0.1 = 0.0125, 0.5 − 0.05 = 0.45; masked out: 2.0.
        assert!((l - (0.0125 + 0.45) / 3.0).abs() < 1e-6, "{l}");
    }

    #[test]
    fn smoothness_is_zero_for_constant_depth_and_cheaper_across_edges() {
        let device = Device::flex();
        let (h, w) = (8, 16);
        let flat = t4(vec![0.5; h * w], [1, 1, h, w], &device);
        let image: Vec<f32> = (0..3 * h * w).map(|i| f32::from((i % w) < w / 2)).collect();
        let image = t4(image, [1, 3, h, w], &device);
        let s: f32 = edge_aware_smoothness(flat, image.clone()).into_scalar();
        assert!(s.abs() < 1e-7);
        // A depth step where the image has its edge costs less than the same step elsewhere.
        let step_at = |x0: usize| {
            let v: Vec<f32> = (0..h * w).map(|i| if (i % w + w - x0) % w < w / 2 { 1.0 } else { 0.5 }).collect();
            t4(v, [1, 1, h, w], &device)
        };
        let on_edge: f32 = edge_aware_smoothness(step_at(0), image.clone()).into_scalar();
        let off_edge: f32 = edge_aware_smoothness(step_at(4), image).into_scalar();
        assert!(on_edge < 0.6 * off_edge, "{on_edge} vs {off_edge}");
    }
}
