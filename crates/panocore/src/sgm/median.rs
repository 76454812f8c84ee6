//! 3×3 median of the disparity over the valid (non-NaN) pixels of each window; columns wrap
//! around the seam, rows outside the image are left out; the upper median for an even count.
//! Invalid pixels stay invalid (the filter removes speckle, it does not fill holes).

use rayon::prelude::*;

pub(crate) fn median(pool: &rayon::ThreadPool, src: &[f32], w: usize, h: usize, out: &mut [f32]) {
    pool.install(|| {
        out[..w * h].par_chunks_mut(w).enumerate().for_each(|(y, orow)| {
            let rows = [y.checked_sub(1), Some(y), (y + 1 < h).then_some(y + 1)];
            for x in 0..w {
                let v = src[y * w + x];
                if v.is_nan() {
                    orow[x] = f32::NAN;
                    continue;
                }
                let cols = [(x + w - 1) % w, x, (x + 1) % w];
                let mut buf = [0f32; 9];
                let mut n = 0;
                for r in rows.iter().flatten() {
                    for &c in &cols {
                        let d = src[r * w + c];
                        if !d.is_nan() {
                            // Insertion sort as the values arrive.
                            let mut j = n;
                            while j > 0 && buf[j - 1].total_cmp(&d).is_gt() {
                                buf[j] = buf[j - 1];
                                j -= 1;
                            }
                            buf[j] = d;
                            n += 1;
                        }
                    }
                }
                orow[x] = buf[n / 2];
            }
        })
    });
}
