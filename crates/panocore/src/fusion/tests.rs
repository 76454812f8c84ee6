//! The anchored fusion against exact depth: synthetic rooms whose "SGM" is the true depth with
//! holes (and planted outliers) and whose "network" is the true depth under a known smooth scale
//! field, so every expected answer is known independently of the solver.

use std::f32::consts::PI;

use super::*;
use crate::geometry::{Equirect, VerticalRig};
use crate::sgm;
use crate::synth::{Preset, Scene, render_view};

struct Case {
    size: Equirect,
    truth: Vec<f32>,
    guide: Vec<u8>,
    /// The network's inverse depth: 1 / (truth · scale field).
    network_inv: Vec<f32>,
    sgm: Vec<f32>,
    disparity: Vec<f32>,
    confidence: Vec<f32>,
    /// SGM's weak matches (none unless a test plants them).
    weak: Vec<f32>,
    weak_disparity: Vec<f32>,
    /// The top camera's grey image, for the photometric check (none unless a test renders it).
    top: Option<Vec<u8>>,
}

impl Case {
    fn maps(&self) -> SgmMaps<'_> {
        SgmMaps { depth_m: &self.sgm, disparity_rad: &self.disparity, confidence: &self.confidence, weak_depth_m: &self.weak, weak_disparity_rad: &self.weak_disparity, top: self.top.as_deref().map(TopView::InBottomGrid) }
    }
}

/// A rendered room; SGM = the truth except the polar caps beyond ±70° and `hole(x, y)`, the
/// network = the truth times `2.5 · exp(0.25 sin(lon) cos(lat))` (a smooth scale field).
fn room(width: usize, seed: u64, hole: impl Fn(usize, usize) -> bool) -> Case {
    let size = Equirect::new(width, width / 2).unwrap();
    let view = render_view(&Scene::generate(Preset::Standard, seed, 0), size, [0.0; 3]);
    let (w, h) = (size.width(), size.height());
    let truth = view.depth.data().to_vec();
    let guide = sgm::luma(&view.color).into_vec();
    let mut network_inv = vec![0f32; w * h];
    let mut sgm_depth = vec![f32::NAN; w * h];
    let mut confidence = vec![0f32; w * h];
    for y in 0..h {
        let lat = size.latitude(y as f64) as f32;
        for x in 0..w {
            let i = y * w + x;
            let lon = size.longitude(x as f64) as f32;
            network_inv[i] = 1.0 / (truth[i] * 2.5 * (0.25 * lon.sin() * lat.cos()).exp());
            if lat.abs() < 70f32.to_radians() && !hole(x, y) {
                sgm_depth[i] = truth[i];
                confidence[i] = 0.9;
            }
        }
    }
    let disparity = disparities(size, &sgm_depth);
    let none = vec![f32::NAN; w * h];
    Case { size, truth, guide, network_inv, sgm: sgm_depth, disparity, confidence, weak: none.clone(), weak_disparity: none, top: None }
}

/// The top camera's grey image of [`room`]`(width, seed, …)`.
fn top_image(width: usize, seed: u64) -> Vec<u8> {
    let size = Equirect::new(width, width / 2).unwrap();
    let view = render_view(&Scene::generate(Preset::Standard, seed, 0), size, VerticalRig::new(BASELINE_M).top_centre());
    sgm::luma(&view.color).into_vec()
}

/// The rendered rooms' baseline.
const BASELINE_M: f64 = 0.26;

/// The exact disparity of each depth (NaN where the depth is).
fn disparities(size: Equirect, depth_m: &[f32]) -> Vec<f32> {
    let rig = VerticalRig::new(BASELINE_M);
    let w = size.width();
    depth_m.iter().enumerate().map(|(i, &d)| rig.disparity_from_depth(size.latitude((i / w) as f64), f64::from(d)) as f32).collect()
}

fn fuse(c: &Case, params: &FusionParams) -> Anchored {
    anchored_fusion(c.size, &c.network_inv, &c.maps(), &c.guide, params).unwrap()
}

/// Mean |pred/truth − 1| over the pixels `keep` selects.
fn abs_rel(pred: &[f32], truth: &[f32], keep: impl Fn(usize) -> bool) -> f64 {
    let (sum, n) = (0..truth.len()).filter(|&i| keep(i)).fold((0.0, 0usize), |(s, n), i| (s + f64::from((pred[i] / truth[i] - 1.0).abs()), n + 1));
    assert!(n > 0, "no pixel selected");
    sum / n as f64
}

/// A block hole left of centre, well inside the non-polar band.
fn block(width: usize) -> impl Fn(usize, usize) -> bool {
    move |x, y| (width / 8..width / 8 + width / 6).contains(&x) && (width / 8..width / 8 + width / 8).contains(&y)
}

#[test]
fn recovers_the_true_depth_in_holes_from_the_networks_shape() {
    for width in [256, 512] {
        let c = room(width, 11, block(width));
        let fused = fuse(&c, &FusionParams::default());
        let w = c.size.width();
        let in_hole = |i: usize| block(width)(i % w, i / w);
        let cap = |i: usize| c.size.latitude((i / w) as f64).abs() > 70f64.to_radians();
        let hole_err = abs_rel(&fused.depth_m, &c.truth, in_hole);
        let cap_err = abs_rel(&fused.depth_m, &c.truth, cap);
        let kept_err = abs_rel(&fused.depth_m, &c.truth, |i| c.sgm[i].is_finite());
        // The network alone, at the global median scale, is off by the scale field's ±25 %.
        let median = median_scale(&c.network_inv, &c.sgm, &c.confidence, &FusionParams::default()).unwrap();
        let median_err = abs_rel(&fused_depth(&c.network_inv, median.scale), &c.truth, in_hole);
        assert!(hole_err < 0.02 && cap_err < 0.01, "{width}: hole {hole_err:.4}, caps {cap_err:.4} (median rule {median_err:.4})");
        assert!(kept_err < 0.002, "{width}: SGM's pixels {kept_err:.4}");
        assert!(median_err > 5.0 * hole_err, "{width}: the median rule {median_err:.4} should be far worse than {hole_err:.4}");
        assert_eq!(fused.rejected, 0, "{width}: exact anchors rejected");
        assert!(fused.depth_m.iter().all(|d| d.is_finite() && *d > 0.0));
    }
}

/// The network's shape is wrong in the polar caps (a ripple of ±30 % beyond 60°, as a network
/// errs where the equirectangular image is most stretched): the floor's and the ceiling's
/// planes, fitted to SGM's points around them, give the caps back; without them the ripple
/// stays.
#[test]
fn the_caps_follow_the_floor_and_ceiling_planes() {
    for width in [256, 512] {
        let mut c = room(width, 2, |_, _| false);
        let w = c.size.width();
        for (i, inv) in c.network_inv.iter_mut().enumerate() {
            let (lat, lon) = (c.size.latitude((i / w) as f64) as f32, c.size.longitude((i % w) as f64) as f32);
            if lat.abs() > 60f32.to_radians() {
                *inv *= 1.0 + 0.3 * (3.0 * lon).sin();
            }
        }
        let cap = |i: usize| c.size.latitude((i / w) as f64).abs() > 70f64.to_radians();
        let with = abs_rel(&fuse(&c, &FusionParams::default()).depth_m, &c.truth, cap);
        let mut p = FusionParams::default();
        p.anchored.planar_caps = false;
        let without = abs_rel(&fuse(&c, &p).depth_m, &c.truth, cap);
        assert!(with < 1e-3 && without > 0.1, "{width}: caps with the planes {with:.4}, without {without:.4}");
    }
}

#[test]
fn the_networks_shape_beats_a_membrane_of_sgm_alone_in_a_hole() {
    let width = 256;
    let c = room(width, 5, block(width));
    let w = c.size.width();
    let in_hole = |i: usize| block(width)(i % w, i / w);
    let with = abs_rel(&fuse(&c, &FusionParams::default()).depth_m, &c.truth, in_hole);
    let mut p = FusionParams::default();
    p.anchored.use_network = false;
    let without = abs_rel(&fuse(&c, &p).depth_m, &c.truth, in_hole);
    assert!(with < 0.5 * without, "with the network {with:.4}, without {without:.4}");
}

/// The network as it is on real photographs, a smooth blob: inside the hole it says "the same
/// depth everywhere". SGM's weak matches there carry the surface the network misses, and the
/// answer follows them, with the low confidence of a hole.
#[test]
fn weak_matches_give_a_hole_the_surface_the_network_misses() {
    let width = 256;
    let mut c = room(width, 11, block(width));
    let w = c.size.width();
    let in_hole = |i: usize| block(width)(i % w, i / w);
    let hole: Vec<usize> = (0..c.truth.len()).filter(|&i| in_hole(i)).collect();
    let mean_inv = hole.iter().map(|&i| c.network_inv[i]).sum::<f32>() / hole.len() as f32;
    for &i in &hole {
        c.network_inv[i] = mean_inv;
    }
    let without = fuse(&c, &FusionParams::default());
    for &i in &hole {
        c.weak[i] = c.truth[i];
    }
    c.weak_disparity = disparities(c.size, &c.weak);
    let with = fuse(&c, &FusionParams::default());
    let (err_with, err_without) = (abs_rel(&with.depth_m, &c.truth, in_hole), abs_rel(&without.depth_m, &c.truth, in_hole));
    // The weak matches beyond half the outlier distance from the (flat) network are dropped:
    // they correct the rest of the hole.
    assert!(err_with < 0.6 * err_without, "in the hole: with weak matches {err_with:.4}, without {err_without:.4}");
    let mean_conf = hole.iter().map(|&i| f64::from(with.confidence[i])).sum::<f64>() / hole.len() as f64;
    assert!(mean_conf < 0.9, "weak matches answered with SGM's confidence: {mean_conf:.3}");
    // SGM's own pixels are not disturbed by the weak matches beside them.
    let kept_err = abs_rel(&with.depth_m, &c.truth, |i| c.sgm[i].is_finite());
    assert!(kept_err < 0.002, "SGM's pixels {kept_err:.4}");
}

/// A patch of weak matches a period off among right ones (a dotted stretch of a wall): it
/// disagrees alone, so the robust test drops it and the patch is filled like a hole. (A hole
/// covered by wrong weak matches alone follows them: they are all the evidence there is.)
#[test]
fn a_wrong_patch_of_weak_matches_is_outvoted() {
    let width = 256;
    let mut c = room(width, 11, block(width));
    let w = c.size.width();
    let in_hole = |i: usize| block(width)(i % w, i / w);
    let patch = |i: usize| in_hole(i) && in_hole(i - 12 * w - 12) && in_hole(i + 12 * w + 12);
    for i in (0..c.truth.len()).filter(|&i| in_hole(i)) {
        c.weak[i] = if patch(i) { 1.6 * c.truth[i] } else { c.truth[i] };
    }
    c.weak_disparity = disparities(c.size, &c.weak);
    let fused = fuse(&c, &FusionParams::default());
    let err = abs_rel(&fused.depth_m, &c.truth, patch);
    assert!(err < 0.05, "on the patch 60 % off: {err:.4}");
}

#[test]
fn confident_outliers_do_not_become_anchors() {
    // A 3,136-pixel patch SGM matched one period off reads 9.5× too far (18 m for 1.9 m), at
    // full confidence.
    let width = 512;
    let c0 = room(width, 21, |_, _| false);
    let w = c0.size.width();
    let patch = |i: usize| (300..356).contains(&(i % w)) && (100..156).contains(&(i / w));
    let mut c = c0;
    for i in (0..c.truth.len()).filter(|&i| patch(i)) {
        c.sgm[i] = 9.5 * c.truth[i];
        c.confidence[i] = 1.0;
    }
    c.disparity = disparities(c.size, &c.sgm);
    // With the top image the images side with the network: SGM's depth does not explain them.
    for top in [None, Some(top_image(width, 21))] {
        c.top = top;
        let fused = fuse(&c, &FusionParams::default());
        let sgm_err = abs_rel(&c.sgm, &c.truth, patch);
        let fused_err = abs_rel(&fused.depth_m, &c.truth, patch);
        let images = c.top.is_some();
        assert!(fused_err < 0.1 * sgm_err, "on the outlier patch (images {images}): fused {fused_err:.4}, SGM {sgm_err:.4}");
        assert!(fused.rejected >= 56 * 56 * 9 / 10, "rejected only {} (images {images})", fused.rejected);
    }
}

/// The network's shape is what is wrong over a patch (2.5× too near, as on a real photograph's
/// object the network does not see), and SGM is right there: the patch's anchors disagree with
/// the alignment alone, so the outlier test drops them; the images, which SGM's depth explains
/// and the network's does not, keep them. The patch (a stretch of floor, 7–8 rows of disparity)
/// is painted with a texture of incommensurate waves, in the top image through the true
/// disparity, so that the images have something to say there.
#[test]
fn the_images_keep_sgm_where_the_networks_shape_is_wrong() {
    let width = 512;
    let mut c = room(width, 21, |_, _| false);
    let (w, h) = (c.size.width(), c.size.height());
    let (cols, rows) = (300..340, 185..215);
    let patch = |i: usize| cols.contains(&(i % w)) && rows.contains(&(i / w));
    let texture = |x: f32, y: f32| 128.0 + 35.0 * ((0.5 * y + 0.7 * x).sin() + (0.8 * y - 0.4 * x + 2.0).sin() + (1.1 * y + 0.3 * x + 1.0).sin());
    let rows_per_rad = h as f32 / PI;
    let disparity_rows = |x: usize, y: f32| c.disparity[(y.round() as usize).clamp(rows.start, rows.end - 1) * w + x] * rows_per_rad;
    let mut top = top_image(width, 21);
    for x in cols.clone() {
        for y in rows.clone() {
            c.guide[y * w + x] = texture(x as f32, y as f32).round() as u8;
        }
        // Top row `r` sees bottom row `y` with `y + d(y) = r`: two fixed-point steps.
        let shift = disparity_rows(x, rows.start as f32);
        for r in (rows.start + shift as usize + 1)..(rows.end + shift as usize - 1) {
            let mut y = r as f32 - shift;
            for _ in 0..2 {
                y = r as f32 - disparity_rows(x, y);
            }
            top[r * w + x] = texture(x as f32, y).round() as u8;
        }
    }
    for i in (0..c.truth.len()).filter(|&i| patch(i)) {
        c.network_inv[i] *= 2.5;
    }
    let without = fuse(&c, &FusionParams::default());
    c.top = Some(top);
    let with = fuse(&c, &FusionParams::default());
    let (err_without, err_with) = (abs_rel(&without.depth_m, &c.truth, patch), abs_rel(&with.depth_m, &c.truth, patch));
    let n = cols.len() * rows.len();
    assert!(without.rejected > n / 2, "the outlier test alone dropped only {} of {n} anchors", without.rejected);
    assert!(with.rejected < without.rejected / 4, "with the images {} dropped, without {}", with.rejected, without.rejected);
    assert!(err_with < 0.02 && err_without > 5.0 * err_with, "on the patch: with the images {err_with:.4}, without {err_without:.4}");
    // The same through the rig's geometry on the top camera's own image (what a tilted baseline
    // gets): the same anchors kept.
    let top = c.top.as_deref().unwrap();
    let own = TopView::own(top, &crate::rig::Rig::new(BASELINE_M, 0.5).unwrap());
    let through_rig = anchored_fusion(c.size, &c.network_inv, &SgmMaps { top: Some(own), ..c.maps() }, &c.guide, &FusionParams::default()).unwrap();
    let err_rig = abs_rel(&through_rig.depth_m, &c.truth, patch);
    assert!(through_rig.rejected.abs_diff(with.rejected) <= n / 20 && err_rig < 0.02, "through the rig: {} dropped, error {err_rig:.4}", through_rig.rejected);
}

#[test]
fn rotating_the_inputs_rotates_the_answer() {
    let mut c = room(512, 3, block(512));
    // Weak matches over the hole's left half, slightly off.
    let w = c.size.width();
    for i in (0..c.truth.len()).filter(|&i| block(512)(i % w, i / w) && block(512)(i % w + 512 / 12, i / w)) {
        c.weak[i] = 1.05 * c.truth[i];
    }
    c.weak_disparity = disparities(c.size, &c.weak);
    // A patch SGM matched far off, across the seam, and the top image: the outlier test flags
    // the patch and the images' check looks at it through windows that wrap at the seam.
    for i in (0..c.truth.len()).filter(|&i| (100..130).contains(&(i / w)) && !(20..500).contains(&(i % w))) {
        c.sgm[i] = 3.0 * c.truth[i];
    }
    c.disparity = disparities(c.size, &c.sgm);
    c.top = Some(top_image(512, 3));
    let fused = fuse(&c, &FusionParams::default());
    assert!(fused.rejected > 0, "the outlier test flagged nothing");
    let (w, h) = (c.size.width(), c.size.height());
    let roll = |v: &[f32], k: usize| -> Vec<f32> { (0..w * h).map(|i| v[(i / w) * w + (i % w + w - k) % w]).collect() };
    let roll_u8 = |v: &[u8], k: usize| -> Vec<u8> { (0..w * h).map(|i| v[(i / w) * w + (i % w + w - k) % w]).collect() };
    for k in [1, 8, 37, 256, 511] {
        let r = Case {
            size: c.size,
            truth: roll(&c.truth, k),
            guide: roll_u8(&c.guide, k),
            network_inv: roll(&c.network_inv, k),
            sgm: roll(&c.sgm, k),
            disparity: roll(&c.disparity, k),
            confidence: roll(&c.confidence, k),
            weak: roll(&c.weak, k),
            weak_disparity: roll(&c.weak_disparity, k),
            top: c.top.as_deref().map(|t| roll_u8(t, k)),
        };
        let rotated = fuse(&r, &FusionParams::default());
        let expected = roll(&fused.depth_m, k);
        let worst = rotated.depth_m.iter().zip(&expected).map(|(a, b)| (a.ln() - b.ln()).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-3, "rotated by {k} columns: worst log-depth difference {worst}");
        let worst = rotated.confidence.iter().zip(&roll(&fused.confidence, k)).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-3, "rotated by {k} columns: worst confidence difference {worst}");
    }
}

#[test]
fn the_seam_is_continuous() {
    // A hole across the longitude seam: the answer on both sides of it meets.
    let width = 512;
    let seam = |x: usize, y: usize| !(40..width - 40).contains(&x) && (60..140).contains(&y);
    let c = room(width, 8, seam);
    let fused = fuse(&c, &FusionParams::default());
    let w = c.size.width();
    let in_hole = |i: usize| seam(i % w, i / w);
    assert!(abs_rel(&fused.depth_m, &c.truth, in_hole) < 0.01);
    let jump: f32 = (60..140).map(|y| (fused.depth_m[y * w].ln() - fused.depth_m[y * w + w - 1].ln()).abs()).sum::<f32>() / 80.0;
    let truth_jump: f32 = (60..140).map(|y| (c.truth[y * w].ln() - c.truth[y * w + w - 1].ln()).abs()).sum::<f32>() / 80.0;
    assert!(jump < truth_jump + 0.005, "mean step across the seam {jump}, truth {truth_jump}");
}

#[test]
fn hard_cases_give_finite_answers_or_a_typed_error() {
    let width = 256;
    let params = FusionParams::default();
    // Everything valid: SGM's answer, to its noise (here: none).
    let mut c = room(width, 2, |_, _| false);
    for i in 0..c.truth.len() {
        c.sgm[i] = c.truth[i];
        c.confidence[i] = 0.8;
    }
    c.disparity = disparities(c.size, &c.sgm);
    let f = fuse(&c, &params);
    assert!(abs_rel(&f.depth_m, &c.truth, |_| true) < 0.002);
    // Half the image textureless (SGM found nothing on the right half).
    let c = room(width, 2, |x, _| x >= width / 2);
    let f = fuse(&c, &params);
    assert!(f.depth_m.iter().all(|d| d.is_finite() && *d > 0.0));
    assert!(f.confidence.iter().all(|c| (0.0..=1.0).contains(c)));
    let median = median_scale(&c.network_inv, &c.sgm, &c.confidence, &params).unwrap();
    let half = |i: usize| i % width >= width / 2;
    let (fused_err, median_err) = (abs_rel(&f.depth_m, &c.truth, half), abs_rel(&fused_depth(&c.network_inv, median.scale), &c.truth, half));
    assert!(fused_err < 0.7 * median_err, "textureless half: fused {fused_err:.4}, median rule {median_err:.4}");
    // Nothing confident: the typed error the pipeline turns into its fallback.
    let mut c = room(width, 2, |_, _| true);
    c.sgm[1000] = 2.0;
    c.confidence[1000] = 1.0;
    let err = anchored_fusion(c.size, &c.network_inv, &c.maps(), &c.guide, &params).unwrap_err();
    assert!(matches!(err, crate::Error::NoMetricAnchor { .. }), "{err}");
    // Maps of the wrong size name the sizes.
    let err = anchored_fusion(c.size, &c.network_inv[1..], &c.maps(), &c.guide, &params).unwrap_err();
    assert!(err.to_string().contains("network"), "{err}");
    c.top = Some(vec![0; c.guide.len() - 1]);
    let err = anchored_fusion(c.size, &c.network_inv, &c.maps(), &c.guide, &params).unwrap_err();
    assert!(err.to_string().contains("top grey"), "{err}");
    c.top = None;
    // A network with holes of its own (NaN, 0): filled from the anchors, never NaN.
    let mut c = room(width, 2, block(width));
    for v in c.network_inv.iter_mut().step_by(7) {
        *v = f32::NAN;
    }
    c.network_inv[5] = 0.0;
    let f = fuse(&c, &params);
    assert!(f.depth_m.iter().all(|d| d.is_finite() && *d > 0.0));
}

#[test]
fn confidence_falls_with_distance_from_the_anchors_and_with_disagreement() {
    let width = 512;
    let c = room(width, 11, block(width));
    let f = fuse(&c, &FusionParams::default());
    let w = c.size.width();
    let at = |x: usize, y: usize| f.confidence[y * w + x];
    let (x0, y0) = (width / 8, width / 8);
    // Inside the hole: high next to its rim, lower at its centre.
    let rim = at(x0 + 1, y0 + width / 16);
    let centre = at(x0 + width / 12, y0 + width / 16);
    assert!(rim > centre + 0.1, "rim {rim}, centre {centre}");
    // Kept anchors carry SGM's confidence.
    assert!((at(10, 128) - 0.9).abs() < 1e-6);
    // The caps are anchored all around their rim: less confident than the rim, not nothing.
    let rim_row = (0..c.size.height()).find(|&y| c.size.latitude(y as f64).abs() < 70f64.to_radians()).unwrap();
    assert!(at(100, 0) < at(100, rim_row) - 0.05 && at(100, 0) > 0.2, "pole {}, cap rim {}", at(100, 0), at(100, rim_row));
    // The same hole where the network disagrees with the surrounding anchors (a shape error the
    // scale field cannot explain): lower confidence.
    let mut bad = room(width, 11, block(width));
    for y in y0 - 10..y0 + width / 8 + 10 {
        for x in x0 - 10..x0 + width / 6 + 10 {
            bad.network_inv[y * w + x] *= 1.0 + 0.3 * ((x as f32) * PI / 7.0).sin();
        }
    }
    let fb = fuse(&bad, &FusionParams::default());
    assert!(fb.confidence[(y0 + width / 16) * w + x0 + 1] < rim - 0.05, "disagreeing rim {}", fb.confidence[(y0 + width / 16) * w + x0 + 1]);
}

#[test]
fn noisy_far_anchors_lean_on_the_network_and_precise_near_ones_do_not() {
    // SGM off by 0.5 px of disparity (a fixed pixel error: far points, with small disparities, are
    // the noisiest in log-depth); the network is the truth under its smooth scale field.
    let width = 512;
    let mut c = room(width, 11, |_, _| false);
    let rows_per_rad = c.size.height() as f32 / PI;
    let mut state = 0x9e37_79b9_u32;
    let mut uniform = move || {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (state >> 8) as f32 / (1u32 << 24) as f32 - 0.5
    };
    let rig = VerticalRig::new(BASELINE_M);
    let w = c.size.width();
    for i in 0..c.truth.len() {
        if c.sgm[i].is_finite() {
            let lat = c.size.latitude((i / w) as f64);
            let noisy = c.disparity[i] + 0.5 * 2.0 * uniform() / rows_per_rad;
            c.disparity[i] = noisy.max(1e-4);
            c.sgm[i] = rig.depth_from_disparity(lat, f64::from(c.disparity[i])) as f32;
        }
    }
    let on_sgm = |i: usize| c.sgm[i].is_finite();
    let sgm_err = abs_rel(&c.sgm, &c.truth, on_sgm);
    let modelled = abs_rel(
        &fuse(&c, &FusionParams::default()).depth_m,
        &c.truth,
        on_sgm,
    );
    let mut flat = FusionParams::default();
    flat.anchored.disparity_noise_px = 0.0;
    let unmodelled = abs_rel(&fuse(&c, &flat).depth_m, &c.truth, on_sgm);
    assert!(
        modelled < 0.8 * unmodelled && modelled < 0.6 * sgm_err,
        "on SGM's pixels: modelled noise {modelled:.4}, one noise for all {unmodelled:.4}, SGM {sgm_err:.4}"
    );
}
