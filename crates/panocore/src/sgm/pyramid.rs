//! The pyramid search's coarse level and the per-pixel bands it hands to the full resolution.
//!
//! The coarse level matches both images at half resolution (2×2 means) over the whole range
//! (`⌈D/2⌉` candidates) with the full-search kernels, then drops the pixels that fail its
//! uniqueness, consistency, local-support and speckle tests. Each full-resolution pixel's band
//! covers, at twice the coarse disparity, the valid coarse disparities of the 3×3 coarse
//! neighbourhood of its coarse pixel and that pixel's own integer winner (kept even where the
//! tests dropped it, so that a thin or small structure the filters removed at half resolution
//! stays in the band), widened by [`MARGIN_ROWS`] on both sides and rounded up to whole
//! [`CHUNK`]s. Rows the coarse level did not match (its polar band) search the whole range.

use rayon::prelude::*;

use super::aggregate::banded::CHUNK;

/// Rows added to each side of a band: the coarse disparity, doubled, is within about a row of
/// the full-resolution one, and the sub-pixel fit at full resolution needs the winner's
/// neighbours inside the band.
pub(crate) const MARGIN_ROWS: usize = 3;

/// The smallest coarse image height the pyramid runs on; below it the full search runs.
pub(crate) const MIN_COARSE_HEIGHT: usize = 8;

/// Coarse size of a `w × h` image: `(w / 2, h / 2)`.
pub(crate) fn coarse_size(w: usize, h: usize) -> (usize, usize) {
    (w / 2, h / 2)
}

/// Candidates of the coarse level for `d` at full resolution, for a coarse image `hc` rows high:
/// `⌈D/2⌉` (coarse `d` is full-resolution `2d`; the band's margin reaches `D − 1`).
pub(crate) fn coarse_disparities(d: usize, hc: usize) -> usize {
    d.div_ceil(2).min(hc.saturating_sub(1)).max(1)
}

/// 2×2 means (rounded) of `src` (`w × h`) into `out` (`w/2 × h/2`).
pub(crate) fn downsample(pool: &rayon::ThreadPool, src: &[u8], w: usize, out: &mut [u8]) {
    let wc = w / 2;
    pool.install(|| {
        out.par_chunks_mut(wc).enumerate().for_each(|(y, row)| {
            let (a, b) = (&src[2 * y * w..(2 * y + 1) * w], &src[(2 * y + 1) * w..(2 * y + 2) * w]);
            for (x, o) in row.iter_mut().enumerate() {
                let s = a[2 * x] as u16 + a[2 * x + 1] as u16 + b[2 * x] as u16 + b[2 * x + 1] as u16;
                *o = ((s + 2) / 4) as u8;
            }
        })
    });
}

/// What the coarse level found, `wc × hc`.
pub(crate) struct Coarse<'a> {
    pub w: usize,
    pub h: usize,
    /// Sub-pixel disparity in coarse rows, NaN where invalid.
    pub disp: &'a [f32],
    /// Integer winner of every matched pixel (before the tests).
    pub disp_int: &'a [u16],
    /// The first coarse row that was matched.
    pub y0: usize,
}

/// The bands of the full-resolution rows `y0..h` (`w` wide, `d` candidates, `dp` lanes) into
/// `lo` and `n` (row-major from row `y0`). Every band lies within `[0, dp)`, is a whole number
/// of [`CHUNK`]s and starts at a real candidate (`lo < min(D, H − y)`). `scratch` holds each
/// coarse pixel's band (the four full-resolution pixels it covers share it, up to that last
/// rule).
#[allow(clippy::too_many_arguments)]
pub(crate) fn bands(pool: &rayon::ThreadPool, c: &Coarse<'_>, w: usize, h: usize, y0: usize, d: usize, dp: usize, scratch: &mut Vec<(u16, u16)>, lo: &mut [u16], n: &mut [u16]) {
    let (wc, hc) = (c.w, c.h);
    scratch.resize(wc * hc, (0, dp as u16));
    pool.install(|| {
        scratch.par_chunks_mut(wc).enumerate().for_each(|(y, row)| {
            for (x, r) in row.iter_mut().enumerate() {
                *r = if y < c.y0 {
                    // Not matched at the coarse level: the whole range.
                    (0, dp as u16)
                } else {
                    let own = c.disp_int[y * wc + x] as f32;
                    let (mut mn, mut mx) = (own, own);
                    for yy in y.saturating_sub(1).max(c.y0)..(y + 2).min(hc) {
                        for xx in [if x == 0 { wc - 1 } else { x - 1 }, x, if x + 1 == wc { 0 } else { x + 1 }] {
                            let v = c.disp[yy * wc + xx];
                            if v.is_finite() {
                                mn = mn.min(v);
                                mx = mx.max(v);
                            }
                        }
                    }
                    let b = ((2.0 * mx).ceil() as usize + MARGIN_ROWS).min(d - 1);
                    let a = ((2.0 * mn).floor() as isize - MARGIN_ROWS as isize).max(0) as usize;
                    let a = a.min(b);
                    let width = ((b - a + 1).div_ceil(CHUNK) * CHUNK).min(dp);
                    (a.min(dp - width) as u16, width as u16)
                };
            }
        })
    });
    let hm = h - y0;
    let scratch = &scratch[..];
    pool.install(|| {
        lo[..w * hm].par_chunks_mut(w).zip(n[..w * hm].par_chunks_mut(w)).enumerate().for_each(|(ym, (lrow, nrow))| {
            let last = (d.min(hm - ym) - 1) as u16;
            let crow = &scratch[((y0 + ym) / 2).min(hc - 1) * wc..][..wc];
            for (x, (l, k)) in lrow.iter_mut().zip(nrow.iter_mut()).enumerate() {
                let (a, width) = crow[(x / 2).min(wc - 1)];
                *l = a.min(last);
                *k = width;
            }
        })
    });
}

/// Each pixel's uniqueness margin over the whole range: the smaller of its band's margin
/// (`margin`, `w` wide) and its coarse pixel's (`coarse`, `wc × hc`), into `out`. A band holds
/// the candidates near the coarse winner only, so a repeated texture matched one period off
/// shows a sharp minimum within the band; the coarse level compared every disparity, and its
/// margin is small wherever another period matched almost as well.
pub(crate) fn whole_range_margin(pool: &rayon::ThreadPool, margin: &[f32], coarse: &[f32], w: usize, wc: usize, hc: usize, out: &mut [f32]) {
    pool.install(|| {
        out[..margin.len()].par_chunks_mut(w).zip(margin.par_chunks(w)).enumerate().for_each(|(y, (o, m))| {
            let c = &coarse[(y / 2).min(hc - 1) * wc..][..wc];
            for (x, (o, &m)) in o.iter_mut().zip(m).enumerate() {
                *o = m.min(c[(x / 2).min(wc - 1)]);
            }
        })
    });
}
