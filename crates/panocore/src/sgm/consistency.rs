//! Bottom↔top consistency check (OpenCV's `disp12MaxDiff`): the top image's winners come from the
//! same aggregated volume (top pixel `(x, yt)` with candidate `d` is bottom pixel `(x, yt − d)`),
//! collected by the two sweeps into two key planes whose minimum is the top winner.

use rayon::prelude::*;

/// Sets `disp` to NaN where `|d − d_top(x, y + d)| > tolerance` and writes that difference to
/// `diff` (0 where `disp` was already NaN). `None` tolerance: no check, `diff` = 0.
#[allow(clippy::too_many_arguments)]
pub(crate) fn consistency(
    pool: &rayon::ThreadPool,
    disp: &mut [f32],
    disp_int: &[u16],
    top_a: &[u32],
    top_b: &[u32],
    w: usize,
    tolerance: Option<u16>,
    diff: &mut [u16],
) {
    pool.install(|| {
        disp.par_chunks_mut(w).zip(diff.par_chunks_mut(w)).enumerate().for_each(|(y, (drow, frow))| {
            for x in 0..w {
                frow[x] = 0;
                let Some(tol) = tolerance else { continue };
                if drow[x].is_nan() {
                    continue;
                }
                let d = disp_int[y * w + x];
                let t = (y + d as usize) * w + x;
                let dt = (top_a[t].min(top_b[t]) & 0xFFFF) as u16;
                frow[x] = d.abs_diff(dt);
                if frow[x] > tol {
                    drow[x] = f32::NAN;
                }
            }
        })
    });
}

/// The top winners (`d`) of the two key planes, for tests.
#[cfg(test)]
pub(crate) fn top_disparities(top_a: &[u32], top_b: &[u32]) -> Vec<u16> {
    top_a.iter().zip(top_b).map(|(a, b)| ((*a).min(*b) & 0xFFFF) as u16).collect()
}
