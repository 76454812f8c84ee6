//! Path aggregation over per-pixel disparity bands: the full-resolution level of the pyramid
//! search (tSGM's variable ranges, Rothermel et al. 2012).
//!
//! Each matched pixel `p` searches only its band `[lo_p, lo_p + n_p)` (`n_p` a multiple of
//! [`CHUNK`] lanes, from the coarse level, see `pyramid`). Along a path from `q` to `p`,
//! `L_q(d) = +∞` for `d` outside `q`'s band, so
//! `L_p(d) = C_p(d) + min(L_q(d), L_q(d ± 1) + P1, min L_q + P2) − min L_q` for `d` in `p`'s band,
//! with `min L_q` over `q`'s band: where the bands do not overlap the step is `C_p + P2`.
//!
//! Layout: the path buffers keep the sweeps' absolute layout (`dp` lanes per pixel, lane `d` is
//! disparity `d`), and every lane outside the band a buffer slot holds is `u16::MAX`, which the
//! saturating step never picks over `min L_q + P2`. So the step is the full search's [`step`]
//! on the band's slice of lanes, and no lane is shifted or gathered; a slot's previous band
//! (two rows back, or the previous horizontal pixel but one) is cleared to `MAX` before the new
//! one is written. With every band `[0, dp)` this is the full search, lane for lane.
//!
//! These sweeps are the auto-vectorised ones (compiled per ISA by `simd::dispatch!`, AVX-512
//! included), with `u16` lanes; the matching costs of the band's lanes are computed once per
//! row in phase 1 and stored for phase 2, as in `aggregate`.
//! [`super::reference::aggregate_banded`] is the plain version they equal bit for bit.

use std::ops::Range;

use super::aggregate::{Frame, PathBufs, PathLane, Phase, absdiff, add_into, colours, emit, left, right, sum2, sum4};
use super::simd::{Isa, dispatch};
use super::support::pixel_support;
use super::workspace::Placed;
use super::wta::wta_pixel;

/// Band widths are multiples of this many lanes (one chunk of the `u16` step).
pub(crate) const CHUNK: usize = 16;

/// Each matched pixel's band `[lo, lo + n)`, row-major over the matched rows.
#[derive(Clone, Copy)]
pub(crate) struct Bands<'a> {
    pub lo: &'a [u16],
    pub n: &'a [u16],
}

impl Bands<'_> {
    #[inline(always)]
    fn at(&self, i: usize) -> (usize, usize) {
        (self.lo[i] as usize, self.n[i] as usize)
    }
}

/// Reusable buffers of one banded sweep.
#[derive(Default)]
pub(crate) struct BandState {
    paths: PathBufs<u16>,
    sum: Placed<u16>,
    ring: Placed<u32>,
    /// Rows this sweep has done since [`BandState::start`]: which band each path buffer holds.
    done: usize,
}

impl BandState {
    /// Sizes the buffers and starts every path: the previous rows are 0 (so the first row is
    /// `L = C`), the buffer the first row is written to is all `MAX`.
    pub fn start(&mut self, w: usize, d: usize, dp: usize) {
        self.paths.start(w, dp);
        for c in self.paths.cur.iter_mut() {
            c.fill(u16::MAX);
        }
        self.sum.fit_fill(colours::SUM, dp, 0);
        self.ring.fit_fill(colours::RING, w * d, u32::MAX);
        self.done = 0;
    }
}

/// Runs one banded sweep over `rows` (`forward`: ascending, else descending); as
/// `aggregate::sweep`, with `tcen_t` column-major of stride `H` (`census::transpose`) and
/// `Phase::Store::costs` / `Phase::Finish::costs` `W·H·dp` long.
pub(crate) fn sweep(isa: Isa, f: &Frame<'_>, bands: Bands<'_>, st: &mut BandState, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    if let Phase::Finish { .. } = phase {
        st.ring.fill(u32::MAX);
    }
    st.paths.tables(f);
    sweep_rows(isa, f, bands, st, rows.clone(), forward, phase);
    if let Phase::Finish { top, .. } = phase
        && !forward
        && rows.start == 0
    {
        for yt in 0..(f.d - 1).min(f.h) {
            emit(f, &mut st.ring, top, yt);
        }
    }
}

dispatch!(fn sweep_rows(f: &Frame<'_>, bands: Bands<'_>, st: &mut BandState, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) => sweep_body);

#[inline(always)]
fn sweep_body(f: &Frame<'_>, bands: Bands<'_>, st: &mut BandState, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    let r0 = rows.start;
    for i in 0..rows.len() {
        let y = if forward { rows.start + i } else { rows.end - 1 - i };
        row(f, bands, st, y, r0, forward, phase);
        st.done += 1;
    }
}

/// Costs of the band's lanes of row `y` into `out[x·dp + d]` (`d < min(D, H − y)` real, other
/// band lanes `max_cost`, as `cost::cost_row`); lanes outside the bands are left as they are.
#[inline(always)]
fn band_costs(f: &Frame<'_>, bands: Bands<'_>, y: usize, out: &mut [u8]) {
    let (w, h, dp) = (f.w, f.h, f.dp);
    let real = f.d.min(h - y);
    let bottom = &f.bcen[y * w..(y + 1) * w];
    for (x, &cb) in bottom.iter().enumerate() {
        let (lo, n) = bands.at(y * w + x);
        let o = &mut out[x * dp + lo..x * dp + lo + n];
        let k = real.saturating_sub(lo).min(n);
        let col = &f.tcen_t[x * h + y + lo..x * h + y + lo + k];
        for (c, &t) in o[..k].iter_mut().zip(col) {
            *c = (cb ^ t).count_ones() as u8;
        }
        o[k..].fill(f.max_cost);
    }
}

/// Sets lanes `[lo, lo + n)` of pixel slot `x` (margin lane first) to `MAX`.
#[inline(always)]
fn clear(buf: &mut [u16], x: usize, dp: usize, lo: usize, n: usize) {
    buf[1 + x * dp + lo..1 + x * dp + lo + n].fill(u16::MAX);
}

/// Which band a horizontal-chain buffer holds.
#[derive(Clone, Copy)]
enum Held {
    /// Nothing: every lane is `MAX`.
    None,
    /// The chain's start: every lane 0.
    Zero,
    Band(usize, usize),
}

fn release(buf: &mut [u16], held: Held) {
    match held {
        Held::None => {}
        Held::Zero => buf.fill(u16::MAX),
        Held::Band(lo, n) => buf[1 + lo..1 + lo + n].fill(u16::MAX),
    }
}

/// The horizontal path of row `y` into `hrow` (band lanes), chained as `aggregate::horizontal`
/// (warm-up, recorded lap that stops where it meets the warm-up lap).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn horizontal(f: &Frame<'_>, bands: Bands<'_>, y: usize, costs: &[u8], img: &[u8], forward: bool, hprev: &mut Placed<u16>, hcur: &mut Placed<u16>, hrow: &mut [u16], p1l: &[u16], p1r: &[u16], pad: &[u16]) {
    let (w, dp) = (f.w, f.dp);
    let p2 = |x: usize, xq: usize| f.lut[absdiff(img[x], img[xq])];
    let col = |i: usize| {
        let x = if forward { i } else { w - 1 - i };
        (x, if forward { left(x, w) } else { right(x, w) })
    };
    hprev.fill(0);
    hcur.fill(u16::MAX);
    let (mut held_prev, mut held_cur) = (Held::Zero, Held::None);
    let mut hmin = 0u16;
    let mut step = |x: usize, xq: usize, hprev: &mut Placed<u16>, hcur: &mut Placed<u16>| {
        let (lo, n) = bands.at(y * w + x);
        release(hcur, held_cur);
        hmin = u16::step(&costs[x * dp + lo..x * dp + lo + n], &hprev[lo..lo + n + 2], &p1l[lo..], &p1r[lo..], &pad[lo..], hmin, p2(x, xq), &mut hcur[1 + lo..1 + lo + n]);
        std::mem::swap(hprev, hcur);
        held_cur = held_prev;
        held_prev = Held::Band(lo, n);
        (lo, n)
    };
    let k = f.warmup;
    if k < w {
        for j in 0..k {
            let x = if forward { w - k + j } else { k - 1 - j };
            let xq = if forward { left(x, w) } else { right(x, w) };
            step(x, xq, hprev, hcur);
        }
    }
    for i in 0..w {
        let (x, xq) = col(i);
        let (lo, n) = step(x, xq, hprev, hcur);
        hrow[x * dp + lo..x * dp + lo + n].copy_from_slice(&hprev[1 + lo..1 + lo + n]);
    }
    if k < w {
        return;
    }
    for i in 0..w {
        let (x, xq) = col(i);
        let (lo, n) = step(x, xq, hprev, hcur);
        let (l, recorded) = (&hprev[1 + lo..1 + lo + n], &mut hrow[x * dp + lo..x * dp + lo + n]);
        if l == &recorded[..] {
            return;
        }
        recorded.copy_from_slice(l);
    }
}

/// Offers bottom pixel `(x, y)`'s candidates `s` (disparities `lo ..`) to the top pixels
/// `(x, y + d)` (as `wta::ring_update`).
#[inline(always)]
fn ring_update(ring: &mut [u32], s: &[u16], y: usize, lo: usize) {
    let dn = ring.len();
    for (j, &c) in s.iter().enumerate() {
        let d = lo + j;
        let r = &mut ring[(y + d) % dn];
        *r = (*r).min(((c as u32) << 16) | d as u32);
    }
}

/// Where a row's sums go: [`Phase`]'s buffers, borrowed apart from its costs.
enum Out<'a> {
    Store(&'a mut [u16]),
    Finish { vol: &'a [u16], disp_int: &'a mut [u16], raw: &'a mut [[u16; 4]], support: &'a mut [i8] },
}

#[inline(always)]
fn row(f: &Frame<'_>, bands: Bands<'_>, st: &mut BandState, y: usize, r0: usize, forward: bool, phase: &mut Phase<'_>) {
    let (w, h, dp) = (f.w, f.h, f.dp);
    let BandState { paths, sum, ring, done } = st;
    let PathBufs { prev, cur, prev_min, cur_min, hprev, hcur, hrow, p1l, p1r, pad } = paths;
    let (p1l, p1r, pad) = (&p1l[..], &p1r[..], &pad[..]);
    // What the buffers about to be written hold: row y ∓ 2's bands, the starting zeros (second
    // row), or nothing (first row).
    match *done {
        0 => {}
        1 => {
            for c in cur.iter_mut() {
                c.fill(u16::MAX);
            }
        }
        _ => {
            let y2 = if forward { y - 2 } else { y + 2 };
            for x in 0..w {
                let (lo, n) = bands.at(y2 * w + x);
                for c in cur.iter_mut() {
                    clear(c, x, dp, lo, n);
                }
            }
        }
    }
    let rr = (y - r0) * w * dp..(y - r0 + 1) * w * dp;
    let (row_costs, mut out, top): (&[u8], Out<'_>, Option<&mut [u32]>) = match phase {
        Phase::Store { vol, costs } => {
            let c = &mut costs[rr];
            band_costs(f, bands, y, c);
            (&*c, Out::Store(vol), None)
        }
        Phase::Finish { vol, costs, disp_int, raw, support, top } => (&costs[rr], Out::Finish { vol, disp_int, raw, support }, Some(top)),
    };
    let img = &f.img[y * w..(y + 1) * w];
    let py = if forward { y.checked_sub(1) } else { (y + 1 < h).then_some(y + 1) };
    let pimg = &f.img[py.unwrap_or(y) * w..(py.unwrap_or(y) + 1) * w];
    let p2 = |a: u8, b: u8| f.lut[absdiff(a, b)];

    horizontal(f, bands, y, row_costs, img, forward, hprev, hcur, hrow, p1l, p1r, pad);
    let hrow: &[u16] = hrow;

    let [prev0, prev1, prev2] = &*prev;
    let [cur0, cur1, cur2] = cur;
    let [pmin0, pmin1, pmin2] = &*prev_min;
    let [cmin0, cmin1, cmin2] = cur_min;
    let real = f.d.min(h - y);
    for i in 0..w {
        let x = if forward { i } else { w - 1 - i };
        let (xl, xr) = (left(x, w), right(x, w));
        let (lo, n) = bands.at(y * w + x);
        let c = &row_costs[x * dp + lo..x * dp + lo + n];
        let (tl, tr, tp) = (&p1l[lo..], &p1r[lo..], &pad[lo..]);
        let o = 1 + x * dp + lo;
        cmin0[x] = u16::step(c, &prev0[x * dp + lo..x * dp + lo + n + 2], tl, tr, tp, pmin0[x], p2(img[x], pimg[x]), &mut cur0[o..o + n]);
        let lh = &hrow[x * dp + lo..x * dp + lo + n];
        if f.diag {
            cmin1[x] = u16::step(c, &prev1[xl * dp + lo..xl * dp + lo + n + 2], tl, tr, tp, pmin1[xl], p2(img[x], pimg[xl]), &mut cur1[o..o + n]);
            cmin2[x] = u16::step(c, &prev2[xr * dp + lo..xr * dp + lo + n + 2], tl, tr, tp, pmin2[xr], p2(img[x], pimg[xr]), &mut cur2[o..o + n]);
        }
        let s = &mut sum[..n];
        if f.diag {
            sum4(s, lh, &cur0[o..o + n], &cur1[o..o + n], &cur2[o..o + n]);
        } else {
            sum2(s, lh, &cur0[o..o + n]);
        }
        let base = ((y - r0) * w + x) * dp + lo;
        match &mut out {
            Out::Store(vol) => vol[base..base + n].copy_from_slice(s),
            Out::Finish { vol, disp_int, raw, support } => {
                add_into(s, &vol[base..base + n]);
                // `lo < real` (see `pyramid::bands`): at least one real candidate.
                let k = (real - lo).min(n);
                let (b, r) = wta_pixel(&s[..k], k);
                let i = (y - r0) * w + x;
                disp_int[i] = lo as u16 + b;
                raw[i] = r;
                support[i] = pixel_support(c, b as usize);
                ring_update(&mut ring[x * f.d..(x + 1) * f.d], &s[..k], y, lo);
            }
        }
    }
    std::mem::swap(prev, cur);
    std::mem::swap(prev_min, cur_min);

    if let Some(top) = top {
        let yt = if forward { Some(y) } else { Some(y + f.d - 1).filter(|&t| t < h) };
        if let Some(yt) = yt {
            emit(f, ring, top, yt);
        }
    }
}

/// Pixels whose winner lies on an inner edge of their band (`b = lo > 0`, or `b = lo + n − 1`
/// below the last real candidate): the cost minimum may lie outside the band, so they are
/// invalid (NaN in `disp`, the matched rows `w` wide).
pub(crate) fn band_edge_rule(disp: &mut [f32], disp_int: &[u16], bands: Bands<'_>, w: usize, d: usize) {
    let h = disp.len() / w;
    for y in 0..h {
        let real = d.min(h - y);
        for x in 0..w {
            let i = y * w + x;
            let (lo, n) = bands.at(i);
            let hi = (lo + n).min(real);
            let b = disp_int[i] as usize;
            if (b == lo && lo > 0) || (b + 1 == hi && hi < real) {
                disp[i] = f32::NAN;
            }
        }
    }
}
