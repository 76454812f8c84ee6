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
//! Both grey images are in the bottom camera's grid with the baseline vertical (an aligned rig,
//! or the top image rectified into the bottom camera's orientation), so a depth is a shift along
//! the column: the top pixel of bottom pixel `(x, y)` at a disparity of `d` rows is `(x, y + d)`.

use crate::geometry::Equirect;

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

/// The grey pair SGM matched, in the bottom camera's grid.
#[derive(Clone, Copy, Debug)]
pub struct GreyPair<'a> {
    pub size: Equirect,
    pub bottom: &'a [u8],
    pub top: &'a [u8],
}

impl GreyPair<'_> {
    /// Whether pixel `i`'s window is matched by the depth `alternative_m` about as well as by SGM's
    /// depth `sgm_m` at a disparity of `sgm_rad` radians (when the geometry cannot be read from
    /// them: yes, and the outlier test decides).
    pub fn explains_as_well(&self, i: usize, sgm_m: f32, sgm_rad: f32, alternative_m: f32) -> bool {
        let (w, h) = (self.size.width(), self.size.height());
        let (x, y) = (i % w, i / w);
        let lat = self.size.latitude(y as f64) as f32;
        let rows_per_rad = h as f32 / std::f32::consts::PI;
        // The law of sines of the rig's triangle, `depth = b cos(φ − α) / sin α`, gives the
        // baseline from SGM's own pair of depth and disparity, then the alternative's disparity.
        let baseline = sgm_m * sgm_rad.sin() / (lat - sgm_rad).cos();
        let alternative_rad = (baseline * lat.cos()).atan2(alternative_m - baseline * lat.sin());
        if !(baseline.is_finite() && baseline > 0.0 && alternative_rad.is_finite()) {
            return true;
        }
        let window = Window::at(self, x, y);
        let (sgm_rows, alternative_rows) = (sgm_rad * rows_per_rad, alternative_rad * rows_per_rad);
        let limit = COST_RATIO * window.best_cost(self, sgm_rows, SGM_SEARCH_ROWS, 1) + MARGIN_GREY;
        window.any_within(self, alternative_rows, (NETWORK_SEARCH * alternative_rows).max(1.0), NETWORK_STEPS, limit)
    }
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

    /// The smallest cost over disparities `rows ± half`, in `2·steps + 1` steps (none below 0).
    fn best_cost(&self, pair: &GreyPair<'_>, rows: f32, half: f32, steps: usize) -> f32 {
        Self::disparities(rows, half, steps).map(|d| self.cost(pair, d)).fold(f32::INFINITY, f32::min)
    }

    /// Whether any of those disparities costs at most `limit` (the search stops at the first).
    fn any_within(&self, pair: &GreyPair<'_>, rows: f32, half: f32, steps: usize, limit: f32) -> bool {
        Self::disparities(rows, half, steps).any(|d| self.cost(pair, d) <= limit)
    }

    /// `rows ± half` in `2·steps + 1` steps, from the middle out (none below 0).
    fn disparities(rows: f32, half: f32, steps: usize) -> impl Iterator<Item = f32> {
        let step = half / steps as f32;
        (0..=2 * steps).map(move |k| {
            let offset = k.div_ceil(2) as f32 * step;
            (if k % 2 == 0 { rows + offset } else { rows - offset }).max(0.0)
        })
    }

    /// Mean absolute difference with the top window `d` rows lower (linear between rows), the
    /// top window's mean removed.
    fn cost(&self, pair: &GreyPair<'_>, d: f32) -> f32 {
        let (w, h) = (pair.size.width(), pair.size.height());
        let mut top = [0f32; N];
        pair.visit(self.x, self.y, |k, row, col| {
            let r = (row as f32 + d).min((h - 1) as f32);
            let r0 = (r as usize).min(h - 2);
            let f = r - r0 as f32;
            let (t0, t1) = (f32::from(pair.top[r0 * w + col]), f32::from(pair.top[(r0 + 1) * w + col]));
            top[k] = t0 + f * (t1 - t0);
        });
        let mean = top.iter().sum::<f32>() / N as f32;
        self.values.iter().zip(&top).map(|(&b, &t)| (b - (t - mean)).abs()).sum::<f32>() / N as f32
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
            let pair = GreyPair { size, bottom, top: &top };
            for (x, y) in [(0, 20), (60, 30), (127, 40)] {
                let (sgm_m, sgm_rad) = depth_at(size, &rig, y, shift as f64);
                let (alternative_m, _) = depth_at(size, &rig, y, alternative_rows);
                assert_eq!(pair.explains_as_well(y * w + x, sgm_m, sgm_rad, alternative_m), as_well, "{name} at ({x}, {y})");
            }
        }
    }
}
