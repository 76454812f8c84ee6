//! Independent check of the synthetic renderer's geometry and photometry: every valid
//! `Left_Down` pixel is lifted to 3-D with its own depth and projected into the `Up` and `Right`
//! cameras with the exact rig geometry. Where the partner sees the same point (its depth at that
//! pixel equals the distance from its centre: not occluded), the colours must match up to
//! anti-aliasing, and such agreement must hold for the vast majority of pixels.

use panocore::dataset::View;
use panocore::geometry::{Equirect, Vec3, norm, scale, sub};
use panocore::raster::RgbImage;
use panocore::synth::{Preset, Scene, ViewRender, render_sample, view_centre};

/// Agreement statistics of one (reference, partner) pair.
#[derive(Debug, Default)]
struct Stats {
    /// Reference pixels with |latitude| < 80° and finite depth.
    candidates: usize,
    /// ... of which the partner sees the same point.
    agreeing: usize,
    /// Sum over agreeing pixels of the mean absolute colour difference (grey levels).
    abs_diff_sum: f64,
    /// Agreeing pixels whose largest channel difference is ≤ 8 grey levels.
    close: usize,
}

impl Stats {
    fn agree_fraction(&self) -> f64 {
        self.agreeing as f64 / self.candidates as f64
    }
    fn mean_abs_diff(&self) -> f64 {
        self.abs_diff_sum / self.agreeing as f64
    }
    fn close_fraction(&self) -> f64 {
        self.close as f64 / self.agreeing as f64
    }
}

/// Bilinear colour at continuous pixel `(x, y)`, wrapping in longitude, clamping in latitude.
fn sample(img: &RgbImage, x: f64, y: f64) -> [f64; 3] {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let y = y.clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let px = |xi: i64, yi: i64| img.get_pixel(xi.rem_euclid(w) as u32, yi.clamp(0, h - 1) as u32).0.map(f64::from);
    let (a, b) = (px(x0 as i64, y0 as i64), px(x0 as i64 + 1, y0 as i64));
    let (c, d) = (px(x0 as i64, y0 as i64 + 1), px(x0 as i64 + 1, y0 as i64 + 1));
    std::array::from_fn(|k| (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy)
}

/// Projects the reference view into a partner whose centre is `partner_centre` (rig frame).
fn compare(size: Equirect, reference: &ViewRender, partner: &ViewRender, partner_centre: Vec3) -> Stats {
    let mut s = Stats::default();
    let (w, h) = (size.width(), size.height());
    for y in 0..h {
        if size.latitude(y as f64).abs() >= 80f64.to_radians() {
            continue;
        }
        for x in 0..w {
            let depth = f64::from(*reference.depth.get(x, y));
            if !depth.is_finite() {
                continue;
            }
            s.candidates += 1;
            let point = scale(size.ray(x as f64, y as f64), depth);
            let seen_from_partner = sub(point, partner_centre);
            let expected = norm(seen_from_partner);
            let (px, py) = size.pixel(seen_from_partner);
            let (xi, yi) = ((px.round() as i64).rem_euclid(w as i64) as usize, (py.round().max(0.0) as usize).min(h - 1));
            let got = f64::from(*partner.depth.get(xi, yi));
            // Up to half a pixel off the projected point: allow the depth change across half a
            // pixel on a surface seen at up to ~75° incidence, plus 1 cm.
            if (got - expected).abs() > 0.01 + 0.03 * expected {
                continue;
            }
            s.agreeing += 1;
            let a = reference.color.get_pixel(x as u32, y as u32).0.map(f64::from);
            let b = sample(&partner.color, px, py);
            let diffs: Vec<f64> = (0..3).map(|k| (a[k] - b[k]).abs()).collect();
            s.abs_diff_sum += diffs.iter().sum::<f64>() / 3.0;
            if diffs.iter().all(|&d| d <= 8.0) {
                s.close += 1;
            }
        }
    }
    s
}

/// Thresholds, measured over these 18 pairs at 256×128 (worst: agree 0.979, mean |Δ| 3.75,
/// ≤ 8 levels 0.708 — AA at texture detail) and set with margin.
const AGREE: f64 = 0.96;
const MEAN_ABS: f64 = 5.0;
const CLOSE: f64 = 0.65;

#[test]
fn left_down_pixels_reproject_into_up_and_right_with_matching_colour() {
    let size = Equirect::with_height(128);
    let mut failures = Vec::new();
    for (preset, seed) in [(Preset::Standard, 1), (Preset::Standard, 2), (Preset::Shifted, 3)] {
        for index in 0..3 {
            let scene = Scene::generate(preset, seed, index);
            let b = scene.baseline_m;
            let views = render_sample(&scene, size, b);
            for (partner, view) in [(&views[2], View::Up), (&views[1], View::Right)] {
                let s = compare(size, &views[0], partner, view_centre(view, b));
                eprintln!(
                    "{preset} seed {seed} #{index} {view:?}: agree {:.4}, mean |Δ| {:.2}, ≤8 levels {:.4}",
                    s.agree_fraction(),
                    s.mean_abs_diff(),
                    s.close_fraction()
                );
                assert!(s.candidates > size.pixels() / 2);
                if s.agree_fraction() < AGREE || s.mean_abs_diff() > MEAN_ABS || s.close_fraction() < CLOSE {
                    failures.push(format!("{preset} {seed} #{index} {view:?}: {s:?}"));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// The check above can fail: with the partner's centre wrong (Up on the wrong side, or a doubled
/// baseline) the depths stop agreeing.
#[test]
fn the_reprojection_check_rejects_a_wrong_rig() {
    let size = Equirect::with_height(128);
    let scene = Scene::generate(Preset::Standard, 1, 0);
    let b = scene.baseline_m;
    let views = render_sample(&scene, size, b);
    let right = compare(size, &views[0], &views[2], [0.0, 0.0, b]).agree_fraction();
    let flipped = compare(size, &views[0], &views[2], [0.0, 0.0, -b]).agree_fraction();
    let doubled = compare(size, &views[0], &views[2], [0.0, 0.0, 2.0 * b]).agree_fraction();
    let swapped = compare(size, &views[0], &views[1], [0.0, 0.0, b]).agree_fraction();
    eprintln!("agree: true rig {right:.3}, flipped {flipped:.3}, doubled {doubled:.3}, Right as Up {swapped:.3}");
    for wrong in [flipped, doubled, swapped] {
        assert!(wrong < right - 0.2, "a wrong rig must not agree: {wrong} vs {right}");
    }
}
