//! Local support: is the winner seen by the pixels' own matching costs, or only carried in by the
//! path penalties?
//!
//! SGM's smoothness term fills textureless and repetitive surfaces (a blank ceiling, a wall of
//! regular dots) with disparities propagated from their surroundings. Those pass the uniqueness
//! test — the *aggregated* minimum is sharp — and often the consistency check too, yet can be
//! several rows off. Per pixel, WTA records `s = c_far − c_b`: the raw census cost of the best
//! candidate more than one row from the winner `b`, minus the raw cost at `b` (the largest cost
//! where no such candidate exists); `s < 0` means that the pixel's own cost prefers another
//! disparity. One pixel's `s` is noisy, so the test averages it over a
//! [`SUPPORT_WINDOW`]² window (columns wrap across the seam; rows outside the image are left out)
//! and invalidates the pixels whose mean is below [`SgmParams::min_support_bits`].
//!
//! Implemented once, after WTA, for every kernel and the reference.
//!
//! [`SgmParams::min_support_bits`]: super::SgmParams::min_support_bits

use rayon::prelude::*;

use super::params::SUPPORT_WINDOW;

/// Support of one pixel from its raw costs `c` (any number of lanes, lanes past the real candidates
/// holding the largest cost) and its winner `b`.
#[inline(always)]
pub(crate) fn pixel_support(c: &[u8], b: usize) -> i8 {
    let mut far = u8::MAX;
    for (d, &v) in c.iter().enumerate() {
        if d.abs_diff(b) > 1 {
            far = far.min(v);
        }
    }
    (far as i16 - c[b] as i16) as i8
}

/// Sets `disp` to NaN where the window mean of `support` (`w × h`) is below `min_bits`.
pub(crate) fn apply(pool: &rayon::ThreadPool, disp: &mut [f32], support: &[i8], w: usize, h: usize, min_bits: f32) {
    let r = SUPPORT_WINDOW / 2;
    pool.install(|| {
        disp[..w * h].par_chunks_mut(w).enumerate().for_each(|(y, drow)| {
            let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
            let mut col = vec![0i32; w];
            for yy in y0..y1 {
                for (c, &s) in col.iter_mut().zip(&support[yy * w..(yy + 1) * w]) {
                    *c += s as i32;
                }
            }
            // Sum over columns x − r ..= x + r (mod w), slid along the row; integer sums, so the
            // result does not depend on the order.
            let k = (2 * r + 1).min(w);
            let lo = r.min(w - 1);
            let mut sum: i32 = (0..k).map(|i| col[(i + w - lo) % w]).sum();
            let n = ((y1 - y0) * k) as f32;
            // `mean < min` as `sum < min · n`.
            let limit = min_bits * n;
            for x in 0..w {
                if (sum as f32) < limit {
                    drow[x] = f32::NAN;
                }
                if k == 2 * r + 1 {
                    sum += col[(x + r + 1) % w] - col[(x + w - r) % w];
                }
            }
        })
    });
}
