//! The images' verdict on an anchor the outlier test would drop: does the aligned network's depth
//! explain the stereo pair about as well as SGM's match does?
//!
//! SGM's confident errors are ambiguities — a periodic wall matched one period off, where the
//! true disparity matches the images as well as the wrong one. Where instead the network's shape
//! is what is wrong (real photographs far from its training rooms), SGM's match explains the
//! images and the network's depth does not. The outlier test cannot tell the two apart when the
//! anchor disagrees with its neighbours too; the images can. So an anchor the test would drop is
//! dropped only if a window around it, seen through the network's depth, matches the top image
//! about as well as through SGM's.
//!
//! The top image is either the one SGM matched, in the bottom camera's grid with the baseline
//! vertical (an aligned rig, or the top image rectified into the bottom camera's orientation), so
//! that a depth is a shift along the column — the top pixel of bottom pixel `(x, y)` at a
//! disparity of `d` rows is `(x, y + d)` — or the top camera's own image with the rig's geometry
//! (a tilted baseline, matched in another grid): a depth is then a point projected into it.

use crate::geometry::{Equirect, Vec3, VerticalRig, sub};
use crate::rig::{Mat3, Rig, apply, transpose};

/// Half-size of the compared window (5 × 5 pixels).
const RADIUS: isize = 2;
const N: usize = ((2 * RADIUS + 1) * (2 * RADIUS + 1)) as usize;
/// SGM's disparity is searched within ±half a row (its sub-pixel fit is not exact), the
/// network's within ±15 % (at least a row, in steps of a quarter of that): its depth is only
/// locally aligned, and a periodic match is a whole period away, far beyond either.
const SGM_SEARCH_ROWS: f32 = 0.5;
const NETWORK_SEARCH: f32 = 0.15;
const NETWORK_STEPS: usize = 4;
/// The network's depth "explains the images about as well" when its best window cost is at most
/// three times SGM's plus a grey level (per pixel, mean absolute difference after removing each
/// window's mean; about the sensor noise of 8-bit images): SGM is kept only on clear evidence.
/// Chosen on the rooms of seed 4242 and the real pairs: a looser test keeps more of SGM on real
/// photographs, and more of its errors on synthetic walls, whose smooth textures say less.
const COST_RATIO: f32 = 3.0;
const MARGIN_GREY: f32 = 1.0;

/// The top camera's grey image as the check reads it.
#[derive(Clone, Copy, Debug)]
pub enum TopView<'a> {
    /// The image SGM matched, in the bottom camera's grid with the baseline vertical.
    InBottomGrid(&'a [u8]),
    /// The top camera's own image: `centre` is its centre in the bottom camera's frame (metres),
    /// `to_top` turns the bottom camera's directions into its own.
    Own { grey: &'a [u8], centre: Vec3, to_top: Mat3 },
}

impl<'a> TopView<'a> {
    /// The top camera's own image `grey`, read through `rig`'s geometry.
    pub fn own(grey: &'a [u8], rig: &Rig) -> Self {
        TopView::Own { grey, centre: rig.top_centre(), to_top: transpose(&rig.top_rotation().matrix()) }
    }

    /// The grey levels, `W·H` of them.
    pub fn grey(&self) -> &[u8] {
        match self {
            TopView::InBottomGrid(grey) | TopView::Own { grey, .. } => grey,
        }
    }
}

/// The bottom camera's grey image and the top camera's view.
#[derive(Clone, Copy, Debug)]
pub struct GreyPair<'a> {
    pub size: Equirect,
    pub bottom: &'a [u8],
    pub top: TopView<'a>,
}

impl GreyPair<'_> {
    /// Whether pixel `i`'s window is matched by the depth `alternative_m` about as well as by SGM's
    /// depth `sgm_m` at a disparity of `sgm_rad` radians (when the geometry cannot be read from
    /// them: yes, and the outlier test decides).
    pub fn explains_as_well(&self, i: usize, sgm_m: f32, sgm_rad: f32, alternative_m: f32) -> bool {
        let (w, h) = (self.size.width(), self.size.height());
        let (x, y) = (i % w, i / w);
        let top = match self.top {
            TopView::InBottomGrid(top) => top,
            TopView::Own { grey, centre, to_top } => return self.explains_as_well_own(grey, centre, &to_top, x, y, sgm_m, alternative_m),
        };
        let lat = self.size.latitude(y as f64);
        let rows_per_rad = h as f32 / std::f32::consts::PI;
        // The law of sines of the rig's triangle, `depth = b cos(φ − α) / sin α`, gives the
        // baseline from SGM's own pair of depth and disparity, then the alternative's disparity.
        let (sgm_d, sgm_a) = (f64::from(sgm_m), f64::from(sgm_rad));
        let baseline = sgm_d * sgm_a.sin() / (lat - sgm_a).cos();
        if !(baseline.is_finite() && baseline > 0.0) {
            return true;
        }
        let alternative_rad = VerticalRig::new(baseline).disparity_from_depth(lat, f64::from(alternative_m)) as f32;
        if !alternative_rad.is_finite() {
            return true;
        }
        let window = Window::at(self, x, y);
        let (sgm_rows, alternative_rows) = (sgm_rad * rows_per_rad, alternative_rad * rows_per_rad);
        let cost = |d: f32| window.cost(self, top, d);
        let limit = COST_RATIO * around(sgm_rows, SGM_SEARCH_ROWS, 1, 0.0).map(cost).fold(f32::INFINITY, f32::min) + MARGIN_GREY;
        around(alternative_rows, (NETWORK_SEARCH * alternative_rows).max(1.0), NETWORK_STEPS, 0.0).any(|d| cost(d) <= limit)
    }

    /// [`GreyPair::explains_as_well`] through the rig's geometry: each depth is the bottom ray's
    /// point at that depth projected into the top camera's own image, searched in inverse depth
    /// (in which parallax is about linear) over the same spans as in the bottom grid.
    #[allow(clippy::too_many_arguments)]
    fn explains_as_well_own(&self, grey: &[u8], centre: Vec3, to_top: &Mat3, x: usize, y: usize, sgm_m: f32, alternative_m: f32) -> bool {
        let w = self.size.width() as f64;
        let v = self.size.ray(x as f64, y as f64);
        let project = |q: f64| self.size.pixel(apply(to_top, sub(v.map(|c| c / q), centre)));
        let (q_sgm, q_alternative) = (1.0 / f64::from(sgm_m), 1.0 / f64::from(alternative_m));
        if !(q_sgm.is_finite() && q_sgm > 0.0 && q_alternative.is_finite() && q_alternative > 0.0) {
            return true;
        }
        // Pixels of parallax per unit of inverse depth, at SGM's depth.
        let ((x0, y0), (x1, y1)) = (project(q_sgm), project(1.01 * q_sgm));
        let dx = (x1 - x0 + 1.5 * w).rem_euclid(w) - 0.5 * w;
        let per_q = dx.hypot(y1 - y0) / (0.01 * q_sgm);
        if !(per_q.is_finite() && per_q > 0.0) {
            return true;
        }
        let window = Window::at(self, x, y);
        let cost = |q: f64| {
            let (tx, ty) = project(q);
            window.cost_at(self, grey, tx as f32, ty as f32)
        };
        let floor = 1e-3 * q_sgm.min(q_alternative);
        let around = |q: f64, half: f64, steps: usize| around(q as f32, half as f32, steps, floor as f32).map(f64::from);
        let limit = COST_RATIO * around(q_sgm, f64::from(SGM_SEARCH_ROWS) / per_q, 1).map(cost).fold(f32::INFINITY, f32::min) + MARGIN_GREY;
        let half = (f64::from(NETWORK_SEARCH) * q_alternative).max(1.0 / per_q);
        around(q_alternative, half, NETWORK_STEPS).any(|q| cost(q) <= limit)
    }
}

/// `centre ± half` in `2·steps + 1` steps, from the middle out, none below `floor`.
fn around(centre: f32, half: f32, steps: usize, floor: f32) -> impl Iterator<Item = f32> {
    let step = half / steps as f32;
    (0..=2 * steps).map(move |k| {
        let offset = k.div_ceil(2) as f32 * step;
        (if k % 2 == 0 { centre + offset } else { centre - offset }).max(floor)
    })
}

/// The bottom image's window around `(x, y)`, without its mean.
struct Window {
    x: usize,
    y: usize,
    values: [f32; N],
}

impl Window {
    fn at(pair: &GreyPair<'_>, x: usize, y: usize) -> Self {
        let mut values = [0f32; N];
        pair.visit(x, y, |k, row, col| values[k] = f32::from(pair.bottom[row * pair.size.width() + col]));
        let mean = values.iter().sum::<f32>() / N as f32;
        values.iter_mut().for_each(|v| *v -= mean);
        Self { x, y, values }
    }

    /// Mean absolute difference with the window of `top` (in the bottom grid) `d` rows lower
    /// (linear between rows), the top window's mean removed.
    fn cost(&self, pair: &GreyPair<'_>, top: &[u8], d: f32) -> f32 {
        let (w, h) = (pair.size.width(), pair.size.height());
        let mut t = [0f32; N];
        pair.visit(self.x, self.y, |k, row, col| {
            let r = (row as f32 + d).min((h - 1) as f32);
            let r0 = (r as usize).min(h - 2);
            let f = r - r0 as f32;
            let (t0, t1) = (f32::from(top[r0 * w + col]), f32::from(top[(r0 + 1) * w + col]));
            t[k] = t0 + f * (t1 - t0);
        });
        self.difference(&t)
    }

    /// The same with the window of `top` centred on its continuous pixel `(tx, ty)` (bilinear;
    /// columns wrap at the seam, rows clamp).
    fn cost_at(&self, pair: &GreyPair<'_>, top: &[u8], tx: f32, ty: f32) -> f32 {
        let (w, h) = (pair.size.width(), pair.size.height());
        let at = |r: usize, c: isize| f32::from(top[r * w + c.rem_euclid(w as isize) as usize]);
        let mut t = [0f32; N];
        let mut k = 0;
        for j in -RADIUS..=RADIUS {
            let r = (ty + j as f32).clamp(0.0, (h - 1) as f32);
            let r0 = (r as usize).min(h - 2);
            let fr = r - r0 as f32;
            for i in -RADIUS..=RADIUS {
                let c = tx + i as f32;
                let c0 = c.floor();
                let fc = c - c0;
                let c0 = c0 as isize;
                let row = |r: usize| at(r, c0) + fc * (at(r, c0 + 1) - at(r, c0));
                t[k] = row(r0) + fr * (row(r0 + 1) - row(r0));
                k += 1;
            }
        }
        self.difference(&t)
    }

    /// Mean absolute difference of this window and `top` with its mean removed.
    fn difference(&self, top: &[f32; N]) -> f32 {
        let mean = top.iter().sum::<f32>() / N as f32;
        self.values.iter().zip(top).map(|(&b, &t)| (b - (t - mean)).abs()).sum::<f32>() / N as f32
    }
}

impl GreyPair<'_> {
    /// Calls `f(k, row, column)` for the `k`-th pixel of the window around `(x, y)`: columns wrap
    /// at the seam, rows clamp at the poles.
    fn visit(&self, x: usize, y: usize, mut f: impl FnMut(usize, usize, usize)) {
        let (w, h) = (self.size.width() as isize, self.size.height() as isize);
        let mut k = 0;
        for j in -RADIUS..=RADIUS {
            let row = (y as isize + j).clamp(0, h - 1) as usize;
            for i in -RADIUS..=RADIUS {
                f(k, row, (x as isize + i).rem_euclid(w) as usize);
                k += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::VerticalRig;
    use rand::{Rng, SeedableRng};

    /// A top image that is the bottom one shifted down by `shift` rows: every bottom pixel's
    /// match is `shift` rows of disparity.
    fn shifted(bottom: &[u8], w: usize, h: usize, shift: usize) -> Vec<u8> {
        (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).map(|(x, y)| bottom[y.saturating_sub(shift) * w + x]).collect()
    }

    /// `(depth, disparity)` of a match `rows` rows of disparity at row `y`, from the rig's own
    /// geometry.
    fn depth_at(size: Equirect, rig: &VerticalRig, y: usize, rows: f64) -> (f32, f32) {
        let rad = rows * std::f64::consts::PI / size.height() as f64;
        (rig.depth_from_disparity(size.latitude(y as f64), rad) as f32, rad as f32)
    }

    #[test]
    fn the_images_side_with_the_true_match_unless_the_texture_repeats() {
        let (w, h) = (128, 64);
        let size = Equirect::new(w, h).unwrap();
        let rig = VerticalRig::new(0.26);
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let random: Vec<u8> = (0..w * h).map(|_| rng.random_range(0..=255u8)).collect();
        // Stripes along the rows with a period of 6 rows: a match 6 rows off is as good.
        let periodic: Vec<u8> = (0..w * h).map(|i| if (i / w) % 6 < 3 { 40 } else { 200 }).collect();
        let shift = 4;
        for (name, bottom, alternative_rows, as_well) in [
            ("random texture, 6 rows off", &random, 10.0, false),
            ("random texture, 3 rows off", &random, 7.0, false),
            ("periodic texture, a period off", &periodic, 10.0, true),
            ("random texture, the match itself", &random, 4.0, true),
        ] {
            let top = shifted(bottom, w, h, shift);
            // The same verdicts in the bottom grid and through the rig's geometry on the top
            // camera's own image (here the same image: an aligned rig).
            let own = TopView::own(&top, &Rig::new(rig.baseline_m, 0.5).unwrap());
            for view in [TopView::InBottomGrid(&top), own] {
                let pair = GreyPair { size, bottom, top: view };
                for (x, y) in [(0, 20), (60, 30), (127, 40)] {
                    let (sgm_m, sgm_rad) = depth_at(size, &rig, y, shift as f64);
                    let (alternative_m, _) = depth_at(size, &rig, y, alternative_rows);
                    assert_eq!(pair.explains_as_well(y * w + x, sgm_m, sgm_rad, alternative_m), as_well, "{name} at ({x}, {y}), {view:?}");
                }
            }
        }
    }
}
