//! Winner-take-all on one pixel's aggregated costs, with the uniqueness test and parabola
//! refinement, and the running winner of the top image (OpenCV's `disp2`) kept in a ring per column.
//!
//! Candidates are compared as `u32` keys `cost << 16 | d`, so one vector `min` finds the smallest
//! cost and, among equal costs, the smallest `d` — the same tie rule as the reference.

use super::aggregate::LANES;
use super::reference::subpixel;

/// What WTA decides for one bottom pixel.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Winner {
    pub d: u16,
    /// Sub-pixel rows, NaN if the uniqueness test fails.
    pub disp: f32,
    pub margin: f32,
}

/// WTA over the first `n ≥ 1` of the `dp` lanes of `s` (`dp` a multiple of [`LANES`]).
#[inline(always)]
pub(crate) fn wta_pixel(s: &[u16], n: usize, uniqueness_pct: u8, subpix: bool) -> Winner {
    let n32 = n as u32;
    let mut best = [u32::MAX; LANES];
    for k in (0..s.len()).step_by(LANES) {
        let c: &[u16; LANES] = s[k..k + LANES].try_into().expect("chunk");
        for j in 0..LANES {
            let d = (k + j) as u32;
            let key = ((c[j] as u32) << 16) | d;
            best[j] = best[j].min(if d < n32 { key } else { u32::MAX });
        }
    }
    let best = best.iter().fold(u32::MAX, |a, &b| a.min(b));
    let b = best & 0xFFFF;
    let best_cost = best >> 16;
    let mut second = [u32::MAX; LANES];
    for k in (0..s.len()).step_by(LANES) {
        let c: &[u16; LANES] = s[k..k + LANES].try_into().expect("chunk");
        for j in 0..LANES {
            let d = (k + j) as u32;
            let far = d < n32 && (d > b + 1 || d + 1 < b);
            second[j] = second[j].min(if far { c[j] as u32 } else { u32::MAX });
        }
    }
    let second = second.iter().fold(u32::MAX, |a, &b| a.min(b));
    let (unique, margin) = if second == u32::MAX {
        (true, 0.0)
    } else {
        let unique = second * (100 - uniqueness_pct as u32) >= best_cost * 100;
        let margin = if second > 0 { (second as f32 - best_cost as f32) / second as f32 } else { 0.0 };
        (unique, margin)
    };
    Winner { d: b as u16, disp: if unique { subpixel(&s[..n], b as usize, subpix) } else { f32::NAN }, margin }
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
