//! Winner-take-all on one pixel's aggregated costs, with the uniqueness test and equiangular
//! refinement, and the running winner of the top image (OpenCV's `disp2`) kept in a ring per column.
//!
//! Candidates are compared as `u32` keys `cost << 16 | d`, so one vector `min` finds the smallest
//! cost and, among equal costs, the smallest `d` — the same tie rule as the reference.


/// WTA over the first `n ≥ 1` of the lanes of `s`: the winner `b` and the pixel's raw record
/// `[best, second, s[b − 1], s[b + 1]]` for [`finish`] (`second` = `u16::MAX` where no candidate
/// lies more than one row from `b`; the neighbours are only read where `0 < b < n − 1`).
///
/// Written as reductions over contiguous slices (the smallest cost; the smallest cost left and
/// right of the winner's ±1 neighbourhood), which vectorise; the winner is the first lane holding
/// the smallest cost, the reference's tie rule. The uniqueness test, the margin and the sub-pixel
/// fit (divisions) are left to [`finish`], which does them 8 pixels at a time over a row.
#[inline(always)]
pub(crate) fn wta_pixel(s: &[u16], n: usize) -> (u16, [u16; 4]) {
    let real = &s[..n];
    let best = real.iter().fold(u16::MAX, |a, &v| a.min(v));
    let b = real.iter().position(|&v| v == best).unwrap_or(0);
    let (left, right) = far_from(real, b);
    let second = left.iter().chain(right).fold(u16::MAX, |a, &v| a.min(v));
    let at = |i: usize| real.get(i).copied().unwrap_or(u16::MAX);
    (b as u16, [best, second, at(b.wrapping_sub(1)), at(b + 1)])
}

/// The lanes of `s` more than one row from `b`, as two slices (`0 .. b − 1` and `b + 2 ..`): a
/// plain minimum over them vectorises, where a mask per lane stayed scalar.
#[inline(always)]
pub(crate) fn far_from<T>(s: &[T], b: usize) -> (&[T], &[T]) {
    (&s[..b.saturating_sub(1)], &s[(b + 2).min(s.len())..])
}

/// Offers bottom pixel `(x, y)`'s candidates `s[..n]` to the top pixels `(x, y + d)`: `ring[(y + d)
/// mod D]` keeps the smallest key `cost << 16 | d` seen so far for that top row.
#[inline(always)]
pub(crate) fn ring_update(ring: &mut [u32], s: &[u16], y: usize) {
    let dn = ring.len();
    let n = s.len();
    let start = y % dn;
    let first = (dn - start).min(n);
    let (head, tail) = s.split_at(first);
    for (d, (r, &c)) in ring[start..start + first].iter_mut().zip(head).enumerate() {
        *r = (*r).min(((c as u32) << 16) | d as u32);
    }
    for (d, (r, &c)) in ring[..tail.len()].iter_mut().zip(tail).enumerate() {
        *r = (*r).min(((c as u32) << 16) | (d + first) as u32);
    }
}

/// Completes every kernel's winner-take-all (see `kernel::Phase::Finish`): from each pixel's
/// `raw = [best, second, s[b − 1], s[b + 1]]` and winner `b`, the uniqueness test, the margin and
/// the equiangular sub-pixel fit (as `reference::wta` and `reference::subpixel`), vectorised over
/// a row.
#[allow(clippy::too_many_arguments)]
pub(crate) fn finish(
    isa: super::simd::Isa,
    pool: &rayon::ThreadPool,
    raw: &[[u16; 4]],
    disp_int: &[u16],
    w: usize,
    d: usize,
    uniqueness_pct: u8,
    subpix: bool,
    disp: &mut [f32],
    margin: &mut [f32],
) {
    use rayon::prelude::*;
    let h = disp.len() / w;
    pool.install(|| {
        disp.par_chunks_mut(w).zip(margin.par_chunks_mut(w)).enumerate().for_each(|(y, (dr, mr))| {
            let n = d.min(h - y);
            let (r, b) = (&raw[y * w..(y + 1) * w], &disp_int[y * w..(y + 1) * w]);
            finish_row(isa, r, b, n, uniqueness_pct, subpix, dr, mr);
        })
    });
}

super::simd::dispatch!(fn finish_row(raw: &[[u16; 4]], b: &[u16], n: usize, uniqueness_pct: u8, subpix: bool, disp: &mut [f32], margin: &mut [f32]) => finish_row_body);

#[inline(always)]
fn finish_row_body(raw: &[[u16; 4]], b: &[u16], n: usize, uniqueness_pct: u8, subpix: bool, disp: &mut [f32], margin: &mut [f32]) {
    let keep = 100 - uniqueness_pct as u32;
    for (((r, &b), dp), mg) in raw.iter().zip(b).zip(disp.iter_mut()).zip(margin.iter_mut()) {
        let [best, second, l, rr] = *r;
        let (bc, sc) = (best as u32, second as u32);
        let none = second == u16::MAX;
        let unique = none || sc * keep >= bc * 100;
        *mg = if none || sc == 0 { 0.0 } else { (sc as f32 - bc as f32) / sc as f32 };
        // As `reference::subpixel`.
        let refined = b as f32 + subpixel_offset(l as i32, best as i32, rr as i32);
        let bf = b as f32;
        let v = if !subpix || b == 0 || b as usize + 1 >= n { bf } else { refined };
        *dp = if unique { v } else { f32::NAN };
    }
}

/// Offset in (−½, ½] of the cost minimum from the winner `c` between its neighbours `l` and `r`:
/// the equiangular (V) fit, two lines of opposite slope through the three costs.
///
/// Why not a parabola: aggregated Hamming costs are V-shaped near their minimum, and a parabola
/// through a V pulls the estimate toward the integer (for a true offset δ it returns
/// δ / (2 (1 − δ)): 0.2 → 0.125). On synthetic rooms at 512×256 the parabola's estimates of
/// 0.125 / 0.225 / 0.325 lay at true offsets of 0.215 / 0.331 / 0.401, as the V predicts (0.2 /
/// 0.31 / 0.39), and the V fit cut the mean row error 5–9 % and Abs Rel 4–10 %.
#[inline(always)]
pub(crate) fn subpixel_offset(l: i32, c: i32, r: i32) -> f32 {
    let denom = (l.max(r) - c).max(1);
    (l - r) as f32 / (2 * denom) as f32
}
