//! 3×3 median of the disparity, wrapping in x. Only valid pixels are filtered (invalid ones stay
//! invalid: the filter removes speckle, it does not fill holes); inside the window, an invalid
//! neighbour or one beyond the top/bottom row counts as the centre's value, so it pulls the median
//! neither way. With no NaN left, the median of 9 is Devillard's 19-exchange network, branch-free
//! and vectorised across x.

use rayon::prelude::*;

use super::simd::{Isa, dispatch};

#[inline(always)]
fn sort2(a: &mut f32, b: &mut f32) {
    let (lo, hi) = if *a < *b { (*a, *b) } else { (*b, *a) };
    *a = lo;
    *b = hi;
}

/// Median of 9 finite values (the 5th smallest).
#[inline(always)]
pub(crate) fn median9(mut p: [f32; 9]) -> f32 {
    let [p0, p1, p2, p3, p4, p5, p6, p7, p8] = &mut p;
    sort2(p1, p2);
    sort2(p4, p5);
    sort2(p7, p8);
    sort2(p0, p1);
    sort2(p3, p4);
    sort2(p6, p7);
    sort2(p1, p2);
    sort2(p4, p5);
    sort2(p7, p8);
    sort2(p0, p3);
    sort2(p5, p8);
    sort2(p4, p7);
    sort2(p3, p6);
    sort2(p1, p4);
    sort2(p2, p5);
    sort2(p4, p7);
    sort2(p4, p2);
    sort2(p6, p4);
    sort2(p4, p2);
    *p4
}

#[inline(always)]
fn or_centre(v: f32, c: f32) -> f32 {
    if v.is_nan() { c } else { v }
}

pub(crate) fn median(isa: Isa, pool: &rayon::ThreadPool, src: &[f32], w: usize, h: usize, out: &mut [f32]) {
    // A row beyond the image is all-NaN, i.e. the centre's value.
    let outside = vec![f32::NAN; w];
    pool.install(|| {
        out[..w * h].par_chunks_mut(w).enumerate().for_each(|(y, orow)| {
            let mid = &src[y * w..(y + 1) * w];
            let up = if y > 0 { &src[(y - 1) * w..y * w] } else { &outside };
            let down = if y + 1 < h { &src[(y + 1) * w..(y + 2) * w] } else { &outside };
            median_row(isa, up, mid, down, orow);
        })
    });
}

dispatch!(fn median_row(up: &[f32], mid: &[f32], down: &[f32], orow: &mut [f32]) => median_row_body);

#[inline(always)]
fn median_row_body(up: &[f32], mid: &[f32], down: &[f32], orow: &mut [f32]) {
    let w = mid.len();
    let at = |x: usize| {
        let c = mid[x];
        if c.is_nan() {
            return f32::NAN;
        }
        let (l, r) = ((x + w - 1) % w, (x + 1) % w);
        let g = |row: &[f32], i: usize| or_centre(row[i], c);
        median9([g(up, l), g(up, x), g(up, r), g(mid, l), c, g(mid, r), g(down, l), g(down, x), g(down, r)])
    };
    orow[0] = at(0);
    orow[w - 1] = at(w - 1);
    // Interior: the same, on shifted slices so that it vectorises.
    let n = w - 2;
    let (u0, u1, u2) = (&up[..n], &up[1..n + 1], &up[2..n + 2]);
    let (m0, m1, m2) = (&mid[..n], &mid[1..n + 1], &mid[2..n + 2]);
    let (d0, d1, d2) = (&down[..n], &down[1..n + 1], &down[2..n + 2]);
    let o = &mut orow[1..n + 1];
    for i in 0..n {
        let c = m1[i];
        let m = median9([
            or_centre(u0[i], c),
            or_centre(u1[i], c),
            or_centre(u2[i], c),
            or_centre(m0[i], c),
            c,
            or_centre(m2[i], c),
            or_centre(d0[i], c),
            or_centre(d1[i], c),
            or_centre(d2[i], c),
        ]);
        o[i] = if c.is_nan() { f32::NAN } else { m };
    }
}
