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
    let (left, right) = super::wta::far_from(c, b);
    let far = left.iter().chain(right).fold(u8::MAX, |a, &v| a.min(v));
    (far as i16 - c[b] as i16) as i8
}

/// Sets `disp` to NaN where the window mean of `support` (`w × h`) is below `min_bits`.
pub(crate) fn apply(pool: &rayon::ThreadPool, disp: &mut [f32], support: &[i8], w: usize, h: usize, min_bits: f32) {
    window_test(pool, disp, support, w, h, |v, sum, n| {
        if sum < min_bits * n {
            *v = f32::NAN;
        }
    });
}

/// Writes into `keep` whether the window mean of `support` (`w × h`) reaches `min_bits`.
pub(crate) fn verdicts(pool: &rayon::ThreadPool, keep: &mut [bool], support: &[i8], w: usize, h: usize, min_bits: f32) {
    window_test(pool, keep, support, w, h, |v, sum, n| *v = sum >= min_bits * n);
}

/// Calls `verdict(element, window sum, window size)` once for each of the `w × h` elements of
/// `plane` (the sum and size as `f32`: the tests compare `sum < min · n`, exact for these sizes).
///
/// Rows go in bands (in parallel); down a band the per-column sums over the window's rows are
/// slid by one row (add the entering row, subtract the leaving one), and along a row the window
/// sum is slid over a copy of the column sums extended by the wrapped columns. Integer sums, so
/// the result does not depend on the order or the bands.
fn window_test<T: Send>(pool: &rayon::ThreadPool, plane: &mut [T], support: &[i8], w: usize, h: usize, verdict: impl Fn(&mut T, f32, f32) + Sync) {
    if w == 0 || h == 0 {
        return;
    }
    let r = SUPPORT_WINDOW / 2;
    let rows = h.div_ceil(pool.current_num_threads().max(1) * 4).max(8);
    let k = (2 * r + 1).min(w);
    let lo = r.min(w - 1);
    let add = |col: &mut [i32], yy: usize, sign: i32| {
        for (c, &s) in col.iter_mut().zip(&support[yy * w..(yy + 1) * w]) {
            *c += sign * s as i32;
        }
    };
    pool.install(|| {
        plane[..w * h].par_chunks_mut(rows * w).enumerate().for_each(|(band, drows)| {
            let ys = band * rows;
            let mut col = vec![0i32; w];
            let mut ext = vec![0i32; w + k];
            for yy in ys.saturating_sub(r)..(ys + r + 1).min(h) {
                add(&mut col, yy, 1);
            }
            for (j, drow) in drows.chunks_mut(w).enumerate() {
                let y = ys + j;
                if j > 0 {
                    // Window rows move from y − 1 − r ..= y − 1 + r to y − r ..= y + r.
                    if y + r < h {
                        add(&mut col, y + r, 1);
                    }
                    if y > r {
                        add(&mut col, y - 1 - r, -1);
                    }
                }
                let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
                // ext[i] = col[(i − lo) mod w]: the window of x is ext[x .. x + k].
                ext[..lo].copy_from_slice(&col[w - lo..]);
                ext[lo..lo + w].copy_from_slice(&col);
                ext[lo + w..].copy_from_slice(&col[..k - lo]);
                let mut sum: i32 = ext[..k].iter().sum();
                let n = ((y1 - y0) * k) as f32;
                if k == 2 * r + 1 {
                    for (x, v) in drow.iter_mut().enumerate() {
                        verdict(v, sum as f32, n);
                        sum += ext[x + k] - ext[x];
                    }
                } else {
                    // Narrower than the window: every pixel's window is the whole row.
                    drow.iter_mut().for_each(|v| verdict(v, sum as f32, n));
                }
            }
        })
    });
}
