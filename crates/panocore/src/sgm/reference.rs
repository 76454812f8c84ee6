//! A plain, obviously-correct implementation of every stage, written for reading rather than speed:
//! whole volumes, one direction at a time, no SIMD, no threads. The fast stages are tested to equal
//! these bit for bit on random, odd-sized inputs.
//!
//! Volumes are row-major `[y][x][d]` with exactly `D` entries per pixel.

use super::params::{Paths, SgmParams};
use crate::raster::Plane;

pub use super::polar::{first_matched_row, row_is_polar};
use super::wta::subpixel_offset;

/// `(dx, dy)` of the eight paths: a path in direction `(dx, dy)` reaches pixel `p` from `p − (dx, dy)`.
/// The first four are the [`Paths::Four`] set.
pub const DIRECTIONS: [(isize, isize); 8] = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, 1), (1, -1), (-1, -1)];

fn wrap(x: isize, w: usize) -> usize {
    x.rem_euclid(w as isize) as usize
}

/// Census descriptor of every pixel: bit `k` is set when the `k`-th window neighbour (row-major
/// over the window, the centre skipped) is darker than the centre. Columns wrap around the seam,
/// rows are clamped at the poles.
pub fn census(img: &Plane<u8>, width: usize, height: usize) -> Vec<u64> {
    let (w, h) = (img.width(), img.height());
    let (hx, hy) = ((width / 2) as isize, (height / 2) as isize);
    let mut out = vec![0u64; w * h];
    for y in 0..h {
        for x in 0..w {
            let c = *img.get(x, y);
            let mut k = 0;
            let mut bits = 0u64;
            for dy in -hy..=hy {
                for dx in -hx..=hx {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                    let xx = wrap(x as isize + dx, w);
                    if *img.get(xx, yy) < c {
                        bits |= 1 << k;
                    }
                    k += 1;
                }
            }
            out[y * w + x] = bits;
        }
    }
    out
}

/// Matching cost `C(x, y, d)` = Hamming distance between the bottom descriptor at `(x, y)` and the
/// top descriptor at `(x, y + d)`; `max_cost` (the descriptor's bit count) where `y + d` is outside.
pub fn cost_volume(bottom: &[u64], top: &[u64], w: usize, h: usize, d_count: usize, max_cost: u8) -> Vec<u8> {
    let mut out = vec![max_cost; w * h * d_count];
    for y in 0..h {
        for x in 0..w {
            for d in 0..d_count {
                if y + d < h {
                    out[(y * w + x) * d_count + d] = (bottom[y * w + x] ^ top[(y + d) * w + x]).count_ones() as u8;
                }
            }
        }
    }
    out
}

/// One SGM step: `L(p, d) = C(p, d) + min(L(q, d), L(q, d ± 1) + P1, min L(q) + P2) − min L(q)`.
fn step(cost: &[u8], prev: Option<&[u16]>, p1: u16, p2: u16) -> Vec<u16> {
    let Some(prev) = prev else {
        return cost.iter().map(|&c| c as u16).collect();
    };
    let n = cost.len();
    let m = *prev.iter().min().expect("D ≥ 1");
    (0..n)
        .map(|d| {
            let mut v = prev[d];
            if d > 0 {
                v = v.min(prev[d - 1] + p1);
            }
            if d + 1 < n {
                v = v.min(prev[d + 1] + p1);
            }
            v = v.min(m + p2);
            cost[d] as u16 + v - m
        })
        .collect()
}

/// Aggregated costs `L_r` of one path direction `(dx, dy)`.
///
/// Vertical and diagonal paths start at the first row they meet (L = C there) and wrap in x.
/// Horizontal paths go around the circle: the path in `+x` starts (L = C) at column `W − K`,
/// runs `K` warm-up columns up to column `W − 1` without recording, then records columns
/// `0..W` continuing the same chain across the seam; the path in `−x` mirrors this (start at
/// column `K − 1`). `K = 0` means no warm-up (the first recorded pixel starts the path).
pub fn aggregate_path(cost: &[u8], img: &Plane<u8>, d_count: usize, dir: (isize, isize), params: &SgmParams) -> Vec<u16> {
    let (w, h) = (img.width(), img.height());
    let lut = params.p2_table();
    let p1 = params.p1;
    let c = |x: usize, y: usize| &cost[(y * w + x) * d_count..(y * w + x + 1) * d_count];
    let di = |a: (usize, usize), b: (usize, usize)| (*img.get(a.0, a.1) as i32 - *img.get(b.0, b.1) as i32).unsigned_abs() as usize;
    let mut out = vec![0u16; w * h * d_count];
    let (dx, dy) = dir;
    if dy == 0 {
        let k = params.warmup(w);
        for y in 0..h {
            // The chain of columns this path visits, warm-up first.
            let order: Vec<usize> = if dx > 0 {
                ((w - k)..w).chain(0..w).collect()
            } else {
                (0..k).rev().chain((0..w).rev()).collect()
            };
            let mut prev: Option<(Vec<u16>, usize)> = None;
            for (i, &x) in order.iter().enumerate() {
                let l = match &prev {
                    None => step(c(x, y), None, p1, 0),
                    Some((pl, px)) => step(c(x, y), Some(pl), p1, lut[di((x, y), (*px, y))]),
                };
                if i >= k {
                    out[(y * w + x) * d_count..(y * w + x + 1) * d_count].copy_from_slice(&l);
                }
                prev = Some((l, x));
            }
        }
    } else {
        let rows: Vec<usize> = if dy > 0 { (0..h).collect() } else { (0..h).rev().collect() };
        for (i, &y) in rows.iter().enumerate() {
            for x in 0..w {
                let l = if i == 0 {
                    step(c(x, y), None, p1, 0)
                } else {
                    let (qx, qy) = (wrap(x as isize - dx, w), (y as isize - dy) as usize);
                    let q = &out[(qy * w + qx) * d_count..(qy * w + qx + 1) * d_count];
                    step(c(x, y), Some(q), p1, lut[di((x, y), (qx, qy))])
                };
                out[(y * w + x) * d_count..(y * w + x + 1) * d_count].copy_from_slice(&l);
            }
        }
    }
    out
}

/// Sum over the paths of [`aggregate_path`].
pub fn aggregate(cost: &[u8], img: &Plane<u8>, d_count: usize, params: &SgmParams) -> Vec<u16> {
    let n = match params.paths {
        Paths::Four => 4,
        Paths::Eight => 8,
    };
    let mut sum = vec![0u16; cost.len()];
    for &dir in &DIRECTIONS[..n] {
        let l = aggregate_path(cost, img, d_count, dir, params);
        for (s, v) in sum.iter_mut().zip(l) {
            *s = s.checked_add(v).expect("path sums fit u16 by the P2 bound");
        }
    }
    sum
}

/// Winner-take-all of the bottom image.
#[derive(Clone, Debug, PartialEq)]
pub struct Wta {
    /// Integer winner (smallest cost, then smallest d).
    pub disp_int: Vec<u16>,
    /// Sub-pixel disparity in rows; NaN where the uniqueness test fails.
    pub disp: Vec<f32>,
    /// `(second − best) / second`, second = best cost more than one row from the winner; 0 if none.
    pub margin: Vec<f32>,
}

/// Winner-take-all with uniqueness test and equiangular sub-pixel refinement, over the candidates `d < min(D, H − y)`.
pub fn wta(sum: &[u16], w: usize, h: usize, d_count: usize, params: &SgmParams) -> Wta {
    let mut r = Wta { disp_int: vec![0; w * h], disp: vec![f32::NAN; w * h], margin: vec![0.0; w * h] };
    for y in 0..h {
        let n = d_count.min(h - y);
        for x in 0..w {
            let s = &sum[(y * w + x) * d_count..(y * w + x) * d_count + n];
            let mut b = 0;
            for d in 1..n {
                if s[d] < s[b] {
                    b = d;
                }
            }
            let second = (0..n).filter(|d| d.abs_diff(b) > 1).map(|d| s[d]).min();
            let i = y * w + x;
            r.disp_int[i] = b as u16;
            let best = s[b] as u32;
            let unique = match second {
                None => true,
                Some(sc) => sc as u32 * (100 - params.uniqueness_pct as u32) >= best * 100,
            };
            r.margin[i] = match second {
                Some(sc) if sc > 0 => (sc as f32 - best as f32) / sc as f32,
                _ => 0.0,
            };
            if unique {
                r.disp[i] = subpixel(s, b, params.subpixel);
            }
        }
    }
    r
}

/// Sub-pixel winner from the winner's cost and its two neighbours (where both exist), see
/// [`subpixel_offset`].
pub(crate) fn subpixel(s: &[u16], b: usize, enabled: bool) -> f32 {
    if !enabled || b == 0 || b + 1 >= s.len() {
        return b as f32;
    }
    b as f32 + subpixel_offset(s[b - 1] as i32, s[b] as i32, s[b + 1] as i32)
}

/// Local support of every pixel (see `sgm::support`): the smallest raw cost more than one row from
/// the winner (the largest cost `max_cost` where there is none) minus the raw cost at the winner.
pub fn support(cost: &[u8], disp_int: &[u16], w: usize, h: usize, d_count: usize, max_cost: u8) -> Vec<i8> {
    let mut out = vec![0i8; w * h];
    for y in 0..h {
        let n = d_count.min(h - y);
        for x in 0..w {
            let i = y * w + x;
            let c = &cost[i * d_count..i * d_count + n];
            let b = disp_int[i] as usize;
            let far = (0..n).filter(|d| d.abs_diff(b) > 1).map(|d| c[d]).min().unwrap_or(max_cost).min(max_cost);
            out[i] = (far as i16 - c[b] as i16) as i8;
        }
    }
    out
}

/// Winner of the top image from the same volume: top pixel `(x, yt)` with candidate `d` is bottom
/// pixel `(x, yt − d)`.
pub fn top_wta(sum: &[u16], w: usize, h: usize, d_count: usize) -> Vec<u16> {
    let mut out = vec![0u16; w * h];
    for yt in 0..h {
        for x in 0..w {
            let mut best = (u16::MAX, 0usize);
            for d in 0..d_count.min(yt + 1) {
                let y = yt - d;
                let c = sum[(y * w + x) * d_count + d];
                if c < best.0 {
                    best = (c, d);
                }
            }
            out[yt * w + x] = best.1 as u16;
        }
    }
    out
}

/// Bottom↔top consistency: sets `disp` to NaN where `|d − d_top(x, y + d)| > tolerance`; returns
/// that difference per pixel (0 where `disp` is NaN).
pub fn consistency(wta: &mut Wta, top: &[u16], w: usize, h: usize, tolerance: u16) -> Vec<u16> {
    let mut diff = vec![0u16; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if wta.disp[i].is_nan() {
                continue;
            }
            let d = wta.disp_int[i];
            let dt = top[(y + d as usize) * w + x];
            diff[i] = d.abs_diff(dt);
            if diff[i] > tolerance {
                wta.disp[i] = f32::NAN;
            }
        }
    }
    diff
}

/// Edge-aware mean (see `sgm::smooth`): each valid pixel becomes the mean of the valid pixels in
/// the `(2r + 1)²` window around it (columns wrap, rows beyond the image left out) whose disparity
/// differs from its own `d` by at most `min(range_rows, range_rel · d)`. NaN pixels stay NaN.
pub fn smooth(disp: &[f32], w: usize, h: usize, radius: usize, range_rows: f32, range_rel: f32) -> Vec<f32> {
    let mut out = vec![f32::NAN; w * h];
    let r = radius as isize;
    for y in 0..h {
        for x in 0..w {
            let c = disp[y * w + x];
            if c.is_nan() {
                continue;
            }
            let (mut sum, mut n) = (0.0f32, 0u32);
            for dy in -r..=r {
                let yy = y as isize + dy;
                if !(0..h as isize).contains(&yy) {
                    continue;
                }
                for dx in -r..=r {
                    let v = disp[yy as usize * w + wrap(x as isize + dx, w)];
                    if (v - c).abs() <= range_rows.min(range_rel * c) {
                        sum += v;
                        n += 1;
                    }
                }
            }
            out[y * w + x] = sum / n as f32;
        }
    }
    out
}

/// 3×3 median of the valid pixels (columns wrap); inside the window an invalid (NaN) neighbour
/// or one beyond the top/bottom row counts as the centre's value. NaN pixels stay NaN.
pub fn median(disp: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut out = vec![f32::NAN; w * h];
    for y in 0..h {
        for x in 0..w {
            let c = disp[y * w + x];
            if c.is_nan() {
                continue;
            }
            let mut v = Vec::new();
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let yy = y as isize + dy;
                    let d = if (0..h as isize).contains(&yy) { disp[yy as usize * w + wrap(x as isize + dx, w)] } else { f32::NAN };
                    v.push(if d.is_nan() { c } else { d });
                }
            }
            v.sort_by(f32::total_cmp);
            out[y * w + x] = v[4];
        }
    }
    out
}

/// Speckle filter (see `sgm::speckle`) by a flood fill in raster order: 4-connected regions of
/// valid pixels whose neighbours differ by at most `range` (columns wrap) with fewer than `max_px`
/// pixels become NaN.
pub fn speckle(disp: &mut [f32], w: usize, h: usize, max_px: usize, range: f32) {
    if max_px <= 1 {
        return;
    }
    let n = w * h;
    let mut seen = vec![false; n];
    let mut stack = Vec::new();
    let mut members = Vec::new();
    for start in 0..n {
        if seen[start] || disp[start].is_nan() {
            continue;
        }
        seen[start] = true;
        stack.clear();
        members.clear();
        stack.push(start);
        while let Some(p) = stack.pop() {
            members.push(p);
            let (x, y) = (p % w, p / w);
            let v = disp[p];
            let left = if x == 0 { p + w - 1 } else { p - 1 };
            let right = if x + 1 == w { p + 1 - w } else { p + 1 };
            let mut visit = |q: usize| {
                if !seen[q] && !disp[q].is_nan() && (disp[q] - v).abs() <= range {
                    seen[q] = true;
                    stack.push(q);
                }
            };
            visit(left);
            visit(right);
            if y > 0 {
                visit(p - w);
            }
            if y + 1 < h {
                visit(p + w);
            }
        }
        if members.len() < max_px {
            for &m in &members {
                disp[m] = f32::NAN;
            }
        }
    }
}

/// Per-pixel disparity bands (the pyramid search's full-resolution level): pixel `i` searches
/// `lo[i] .. lo[i] + n[i]`, clipped to `0..D`.
#[derive(Clone, Copy)]
pub struct BandsRef<'a> {
    pub lo: &'a [u16],
    pub n: &'a [u16],
}

impl BandsRef<'_> {
    /// The disparities pixel `i` searches among `0..limit`.
    pub fn range(&self, i: usize, limit: usize) -> std::ops::Range<usize> {
        let lo = self.lo[i] as usize;
        lo.min(limit)..(lo + self.n[i] as usize).min(limit)
    }
}

/// Path costs outside a band.
pub const OUT_OF_BAND: u16 = u16::MAX;

/// One banded SGM step into `out` (`D` entries, [`OUT_OF_BAND`] outside `band`): for `d` in the
/// band, `L(p, d) = C(p, d) + min(L(q, d), L(q, d ± 1) + P1, min L(q) + P2) − min L(q)` with
/// `L(q, ·) = +∞` outside `q`'s band and `min L(q)` over it; `prev = None` starts the path.
fn step_banded(cost: &[u8], band: std::ops::Range<usize>, prev: Option<&[u16]>, p1: u16, p2: u16) -> Vec<u16> {
    let n = cost.len();
    let mut out = vec![OUT_OF_BAND; n];
    let inf = u32::MAX / 2;
    let val = |q: &[u16], d: usize| if q[d] == OUT_OF_BAND { inf } else { q[d] as u32 };
    for d in band {
        out[d] = match prev {
            None => cost[d] as u16,
            Some(q) => {
                let m = (0..n).map(|k| val(q, k)).min().expect("D ≥ 1");
                let mut v = val(q, d);
                if d > 0 {
                    v = v.min(val(q, d - 1) + p1 as u32);
                }
                if d + 1 < n {
                    v = v.min(val(q, d + 1) + p1 as u32);
                }
                v = v.min(m + p2 as u32);
                (cost[d] as u32 + v - m) as u16
            }
        };
    }
    out
}

/// [`aggregate_path`] over `bands`: the same chains (warm-up, seam, first rows), each step over
/// the pixel's band ([`step_banded`]); [`OUT_OF_BAND`] outside the bands.
pub fn aggregate_path_banded(cost: &[u8], img: &Plane<u8>, d_count: usize, dir: (isize, isize), params: &SgmParams, bands: BandsRef<'_>) -> Vec<u16> {
    let (w, h) = (img.width(), img.height());
    let lut = params.p2_table();
    let p1 = params.p1;
    let c = |x: usize, y: usize| &cost[(y * w + x) * d_count..(y * w + x + 1) * d_count];
    let band = |x: usize, y: usize| bands.range(y * w + x, d_count);
    let di = |a: (usize, usize), b: (usize, usize)| (*img.get(a.0, a.1) as i32 - *img.get(b.0, b.1) as i32).unsigned_abs() as usize;
    let mut out = vec![OUT_OF_BAND; w * h * d_count];
    let (dx, dy) = dir;
    if dy == 0 {
        let k = params.warmup(w);
        for y in 0..h {
            let order: Vec<usize> = if dx > 0 { ((w - k)..w).chain(0..w).collect() } else { (0..k).rev().chain((0..w).rev()).collect() };
            let mut prev: Option<(Vec<u16>, usize)> = None;
            for (i, &x) in order.iter().enumerate() {
                let l = match &prev {
                    None => step_banded(c(x, y), band(x, y), None, p1, 0),
                    Some((pl, px)) => step_banded(c(x, y), band(x, y), Some(pl), p1, lut[di((x, y), (*px, y))]),
                };
                if i >= k {
                    out[(y * w + x) * d_count..(y * w + x + 1) * d_count].copy_from_slice(&l);
                }
                prev = Some((l, x));
            }
        }
    } else {
        let rows: Vec<usize> = if dy > 0 { (0..h).collect() } else { (0..h).rev().collect() };
        for (i, &y) in rows.iter().enumerate() {
            for x in 0..w {
                let l = if i == 0 {
                    step_banded(c(x, y), band(x, y), None, p1, 0)
                } else {
                    let (qx, qy) = (wrap(x as isize - dx, w), (y as isize - dy) as usize);
                    let q = out[(qy * w + qx) * d_count..(qy * w + qx + 1) * d_count].to_vec();
                    step_banded(c(x, y), band(x, y), Some(&q), p1, lut[di((x, y), (qx, qy))])
                };
                out[(y * w + x) * d_count..(y * w + x + 1) * d_count].copy_from_slice(&l);
            }
        }
    }
    out
}

/// Sum over the paths of [`aggregate_path_banded`]; [`OUT_OF_BAND`] outside the bands.
pub fn aggregate_banded(cost: &[u8], img: &Plane<u8>, d_count: usize, params: &SgmParams, bands: BandsRef<'_>) -> Vec<u16> {
    let n = match params.paths {
        Paths::Four => 4,
        Paths::Eight => 8,
    };
    let paths: Vec<Vec<u16>> = DIRECTIONS[..n].iter().map(|&dir| aggregate_path_banded(cost, img, d_count, dir, params, bands)).collect();
    (0..cost.len())
        .map(|i| {
            if paths[0][i] == OUT_OF_BAND {
                OUT_OF_BAND
            } else {
                paths.iter().map(|p| p[i]).try_fold(0u16, |a, v| a.checked_add(v)).expect("path sums fit u16 by the P2 bound")
            }
        })
        .collect()
}

/// [`wta`] over each pixel's band (of the candidates `d < min(D, H − y)`); a winner on an inner
/// edge of its band (the band's first candidate above 0, or its last below the last candidate)
/// is invalid: the cost minimum may lie outside the band.
pub fn wta_banded(sum: &[u16], w: usize, h: usize, d_count: usize, params: &SgmParams, bands: BandsRef<'_>) -> Wta {
    let mut r = Wta { disp_int: vec![0; w * h], disp: vec![f32::NAN; w * h], margin: vec![0.0; w * h] };
    for y in 0..h {
        let n = d_count.min(h - y);
        for x in 0..w {
            let i = y * w + x;
            let band = bands.range(i, n);
            let s = &sum[i * d_count..i * d_count + n];
            let mut b = band.start;
            for d in band.clone() {
                if s[d] < s[b] {
                    b = d;
                }
            }
            let second = band.clone().filter(|d| d.abs_diff(b) > 1).map(|d| s[d]).min();
            r.disp_int[i] = b as u16;
            let best = s[b] as u32;
            let unique = match second {
                None => true,
                Some(sc) => sc as u32 * (100 - params.uniqueness_pct as u32) >= best * 100,
            };
            r.margin[i] = match second {
                Some(sc) if sc > 0 => (sc as f32 - best as f32) / sc as f32,
                _ => 0.0,
            };
            let inner_edge = (b == band.start && band.start > 0) || (b + 1 == band.end && band.end < n);
            if unique && !inner_edge {
                r.disp[i] = subpixel(s, b, params.subpixel);
            }
        }
    }
    r
}

/// [`top_wta`] over the bands: top pixel `(x, yt)` sees candidate `d` of bottom pixel
/// `(x, yt − d)` only where `d` is in that pixel's band; `u16::MAX` where no band reaches it.
pub fn top_wta_banded(sum: &[u16], w: usize, h: usize, d_count: usize, bands: BandsRef<'_>) -> Vec<u16> {
    let mut out = vec![u16::MAX; w * h];
    for yt in 0..h {
        for x in 0..w {
            let mut best: Option<(u16, usize)> = None;
            for d in 0..d_count.min(yt + 1) {
                let y = yt - d;
                if !bands.range(y * w + x, d_count.min(h - y)).contains(&d) {
                    continue;
                }
                let c = sum[(y * w + x) * d_count + d];
                if best.is_none_or(|(bc, _)| c < bc) {
                    best = Some((c, d));
                }
            }
            if let Some((_, d)) = best {
                out[yt * w + x] = d as u16;
            }
        }
    }
    out
}

/// [`support`] over each pixel's band.
pub fn support_banded(cost: &[u8], disp_int: &[u16], w: usize, h: usize, d_count: usize, max_cost: u8, bands: BandsRef<'_>) -> Vec<i8> {
    let mut out = vec![0i8; w * h];
    for y in 0..h {
        let n = d_count.min(h - y);
        for x in 0..w {
            let i = y * w + x;
            let c = &cost[i * d_count..i * d_count + n];
            let b = disp_int[i] as usize;
            let far = bands.range(i, n).filter(|d| d.abs_diff(b) > 1).map(|d| c[d]).min().unwrap_or(max_cost).min(max_cost);
            out[i] = (far as i16 - c[b] as i16) as i8;
        }
    }
    out
}
