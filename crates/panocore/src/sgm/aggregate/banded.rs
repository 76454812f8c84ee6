//! Path aggregation over per-pixel disparity bands: the full-resolution level of the pyramid
//! search (tSGM's variable ranges, Rothermel et al. 2012).
//!
//! Each matched pixel `p` searches only its band `[lo_p, lo_p + n_p)` (`n_p` a multiple of
//! [`CHUNK`] lanes, from the coarse level, see `pyramid`). Along a path from `q` to `p`,
//! `L_q(d) = +∞` for `d` outside `q`'s band, so
//! `L_p(d) = C_p(d) + min(L_q(d), L_q(d ± 1) + P1, min L_q + P2) − min L_q` for `d` in `p`'s band,
//! with `min L_q` over `q`'s band: where the bands do not overlap the step is `C_p + P2`.
//!
//! Layout: each row's costs and 4-path sums hold the bands packed one after the other (the
//! volume is written once and read once, so its bytes are its time); the path buffers keep the sweeps' absolute layout (`dp` lanes per pixel, lane `d` is
//! disparity `d`), and every lane outside the band a buffer slot holds is `u16::MAX`, which the
//! saturating step never picks over `min L_q + P2`. So the step is the full search's [`step`]
//! on the band's slice of lanes, and no lane is shifted or gathered; a slot's previous band
//! (two rows back, or the previous horizontal pixel but one) is cleared to `MAX` before the new
//! one is written. With every band `[0, dp)` this is the full search, lane for lane.
//!
//! These sweeps are the auto-vectorised ones (compiled per ISA by `simd::dispatch!`, AVX-512
//! included), with `u16` lanes; the matching costs of the band's lanes are computed once per
//! row in phase 1 and stored for phase 2, as in `aggregate`.
//! [`crate::sgm::reference::aggregate_banded`] is the plain version they equal bit for bit.

use std::ops::Range;

use crate::sgm::buffers::{Placed, line_offsets};
use crate::sgm::cost::{PREFETCH, prefetch};
use crate::sgm::kernel::{Frame, Phase};
use crate::sgm::simd::{Isa, dispatch};
use crate::sgm::support::pixel_support;
use crate::sgm::wta::wta_pixel;
use super::portable::{PathBufs, PathLane, absdiff, add_into, emit, left, right, sum2, sum4};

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
    /// Where each pixel's band starts in the row's packed costs and sums (`W + 1` offsets).
    off: Vec<usize>,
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
        self.sum.fit_fill(line_offsets::SUM, dp, 0);
        self.ring.fit_fill(line_offsets::RING, w * d, u32::MAX);
        self.done = 0;
    }
}

/// Runs one banded sweep over `rows` (`forward`: ascending, else descending); as
/// `aggregate::sweep`, with `top_census_cols` column-major of stride `H` (`census::transpose`) and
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
fn band_costs(f: &Frame<'_>, bands: Bands<'_>, y: usize, off: &[usize], out: &mut [u8]) {
    let (w, h) = (f.w, f.h);
    let real = f.d.min(h - y);
    let bottom = &f.bcen[y * w..(y + 1) * w];
    for (x, &cb) in bottom.iter().enumerate() {
        let (lo, n) = bands.at(y * w + x);
        let o = &mut out[off[x]..off[x] + n];
        // Columns are `h` descriptors apart: no hardware prefetcher follows them.
        if x + PREFETCH < w {
            let (pl, pn) = bands.at(y * w + x + PREFETCH);
            let a = (x + PREFETCH) * h + y + pl;
            prefetch(&f.top_census_cols[a..(a + pn).min(f.top_census_cols.len())]);
        }
        let k = real.saturating_sub(lo).min(n);
        let col = &f.top_census_cols[x * h + y + lo..x * h + y + lo + k];
        for (c, &t) in o[..k].iter_mut().zip(col) {
            *c = (cb ^ t).count_ones() as u8;
        }
        if k < n {
            o[k..].fill(f.max_cost);
        }
    }
}

/// `buf` (a whole number of [`CHUNK`]s) set to `v`, one fixed-size chunk at a time: band-long
/// fills and copies are a register or two, which the general `fill` / `copy_from_slice` turned
/// into calls to `memset` / `memmove`.
#[inline(always)]
fn fill_chunks<T: Copy>(buf: &mut [T], v: T) {
    for c in buf.chunks_exact_mut(CHUNK) {
        let c: &mut [T; CHUNK] = c.try_into().expect("chunk");
        *c = [v; CHUNK];
    }
}

/// `dst = src` (a whole number of [`CHUNK`]s), as [`fill_chunks`].
#[inline(always)]
fn copy_chunks<T: Copy>(dst: &mut [T], src: &[T]) {
    for (d, s) in dst.chunks_exact_mut(CHUNK).zip(src.chunks_exact(CHUNK)) {
        let d: &mut [T; CHUNK] = d.try_into().expect("chunk");
        *d = s.try_into().expect("chunk");
    }
}

/// Whether `a == b` (a whole number of [`CHUNK`]s each), as [`fill_chunks`].
#[inline(always)]
fn same_chunks(a: &[u16], b: &[u16]) -> bool {
    a.len() == b.len()
        && a.chunks_exact(CHUNK).zip(b.chunks_exact(CHUNK)).all(|(x, y)| {
            let (x, y): (&[u16; CHUNK], &[u16; CHUNK]) = (x.try_into().expect("chunk"), y.try_into().expect("chunk"));
            x.iter().zip(y).fold(true, |acc, (p, q)| acc & (p == q))
        })
}

/// Sets lanes `[lo, lo + n)` of pixel slot `x` (margin lane first) to `MAX`.
#[inline(always)]
fn clear(buf: &mut [u16], x: usize, dp: usize, lo: usize, n: usize) {
    fill_chunks(&mut buf[1 + x * dp + lo..1 + x * dp + lo + n], u16::MAX);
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

#[inline(always)]
fn release(buf: &mut [u16], held: Held) {
    match held {
        Held::None => {}
        Held::Zero => buf.fill(u16::MAX),
        Held::Band(lo, n) => fill_chunks(&mut buf[1 + lo..1 + lo + n], u16::MAX),
    }
}

/// The horizontal chain's state: which bands its two buffers hold, and the last pixel's minimum.
struct Chain {
    held_prev: Held,
    held_cur: Held,
    hmin: u16,
}

impl Chain {
    /// One pixel of the chain (costs `c` of the band starting at `lo`): into `hcur`, then the
    /// buffers swap.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn step(&mut self, c: &[u8], lo: usize, p2: u16, hprev: &mut Placed<u16>, hcur: &mut Placed<u16>, p1l: &[u16], p1r: &[u16], pad: &[u16]) {
        let n = c.len();
        release(hcur, self.held_cur);
        self.hmin = u16::step(c, &hprev[lo..lo + n + 2], &p1l[lo..], &p1r[lo..], &pad[lo..], self.hmin, p2, &mut hcur[1 + lo..1 + lo + n]);
        std::mem::swap(hprev, hcur);
        self.held_cur = self.held_prev;
        self.held_prev = Held::Band(lo, n);
    }
}

/// The horizontal path of row `y` into `hrow` (band lanes), chained as `aggregate::horizontal`
/// (warm-up, recorded lap that stops where it meets the warm-up lap).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn horizontal(f: &Frame<'_>, bands: Bands<'_>, y: usize, off: &[usize], costs: &[u8], img: &[u8], forward: bool, hprev: &mut Placed<u16>, hcur: &mut Placed<u16>, hrow: &mut [u16], p1l: &[u16], p1r: &[u16], pad: &[u16]) {
    let (w, dp) = (f.w, f.dp);
    let p2 = |x: usize, xq: usize| f.lut[absdiff(img[x], img[xq])];
    let col = |i: usize| {
        let x = if forward { i } else { w - 1 - i };
        (x, if forward { left(x, w) } else { right(x, w) })
    };
    hprev.fill(0);
    hcur.fill(u16::MAX);
    let mut chain = Chain { held_prev: Held::Zero, held_cur: Held::None, hmin: 0 };
    // A macro rather than a closure: called from three loops, the closure was not inlined.
    macro_rules! step {
        ($x:expr, $xq:expr, $hprev:expr, $hcur:expr) => {{
            let (x, xq) = ($x, $xq);
            let (lo, n) = bands.at(y * w + x);
            if n == CHUNK {
                chain.step(&costs[off[x]..off[x] + CHUNK], lo, p2(x, xq), $hprev, $hcur, p1l, p1r, pad);
            } else {
                chain.step(&costs[off[x]..off[x] + n], lo, p2(x, xq), $hprev, $hcur, p1l, p1r, pad);
            }
            (lo, n)
        }};
    }
    let k = f.warmup;
    if k < w {
        for j in 0..k {
            let x = if forward { w - k + j } else { k - 1 - j };
            let xq = if forward { left(x, w) } else { right(x, w) };
            step!(x, xq, hprev, hcur);
        }
    }
    for i in 0..w {
        let (x, xq) = col(i);
        let (lo, n) = step!(x, xq, hprev, hcur);
        copy_chunks(&mut hrow[x * dp + lo..x * dp + lo + n], &hprev[1 + lo..1 + lo + n]);
    }
    if k < w {
        return;
    }
    for i in 0..w {
        let (x, xq) = col(i);
        let (lo, n) = step!(x, xq, hprev, hcur);
        let (l, recorded) = (&hprev[1 + lo..1 + lo + n], &mut hrow[x * dp + lo..x * dp + lo + n]);
        if same_chunks(l, recorded) {
            return;
        }
        copy_chunks(recorded, l);
    }
}

/// Offers bottom pixel `(x, y)`'s candidates `s` (disparities `lo ..`) to the top pixels
/// `(x, y + d)` (as `wta::ring_update`).
#[inline(always)]
fn ring_update(ring: &mut [u32], s: &[u16], y: usize, lo: usize) {
    let dn = ring.len();
    let start = (y + lo) % dn;
    let first = (dn - start).min(s.len());
    let (head, tail) = s.split_at(first);
    for (j, (r, &c)) in ring[start..start + first].iter_mut().zip(head).enumerate() {
        *r = (*r).min(((c as u32) << 16) | (lo + j) as u32);
    }
    for (j, (r, &c)) in ring[..tail.len()].iter_mut().zip(tail).enumerate() {
        *r = (*r).min(((c as u32) << 16) | (lo + first + j) as u32);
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
    let BandState { paths, sum, ring, off, done } = st;
    // The row's bands packed one after the other in its costs and sums.
    off.resize(w + 1, 0);
    for x in 0..w {
        off[x + 1] = off[x] + bands.at(y * w + x).1;
    }
    let off = &off[..];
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
            band_costs(f, bands, y, off, c);
            (&*c, Out::Store(vol), None)
        }
        Phase::Finish { vol, costs, disp_int, raw, support, top } => (&costs[rr], Out::Finish { vol, disp_int, raw, support }, Some(top)),
    };
    let img = &f.img[y * w..(y + 1) * w];
    let py = if forward { y.checked_sub(1) } else { (y + 1 < h).then_some(y + 1) };
    let pimg = &f.img[py.unwrap_or(y) * w..(py.unwrap_or(y) + 1) * w];
    horizontal(f, bands, y, off, row_costs, img, forward, hprev, hcur, hrow, p1l, p1r, pad);
    let hrow: &[u16] = hrow;

    let ctx = RowCtx { f, off, row_costs, img, pimg, hrow, p1l, p1r, pad, y, r0, real: f.d.min(h - y) };
    let [prev0, prev1, prev2] = &*prev;
    let pv = [&prev0[..], &prev1[..], &prev2[..]];
    let [cur0, cur1, cur2] = cur;
    let mut cu = [&mut cur0[..], &mut cur1[..], &mut cur2[..]];
    let [pmin0, pmin1, pmin2] = &*prev_min;
    let pm = [&pmin0[..], &pmin1[..], &pmin2[..]];
    let [cmin0, cmin1, cmin2] = cur_min;
    let mut cm = [&mut cmin0[..], &mut cmin1[..], &mut cmin2[..]];
    for i in 0..w {
        let x = if forward { i } else { w - 1 - i };
        let (lo, n) = bands.at(y * w + x);
        // Nearly every band is one chunk: with `n` a constant the pixel's loops unroll.
        if n == CHUNK {
            pixel(&ctx, x, lo, CHUNK, pv, &mut cu, pm, &mut cm, &mut sum[..], &mut out, ring);
        } else {
            pixel(&ctx, x, lo, n, pv, &mut cu, pm, &mut cm, &mut sum[..], &mut out, ring);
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

/// What every pixel of a row shares.
struct RowCtx<'a> {
    f: &'a Frame<'a>,
    off: &'a [usize],
    row_costs: &'a [u8],
    img: &'a [u8],
    pimg: &'a [u8],
    hrow: &'a [u16],
    p1l: &'a [u16],
    p1r: &'a [u16],
    pad: &'a [u16],
    y: usize,
    r0: usize,
    real: usize,
}

/// One pixel `x` of a row, band `[lo, lo + n)`: its three vertical/diagonal paths, the 4-path
/// sum, and the phase's store or winner-take-all.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn pixel(r: &RowCtx<'_>, x: usize, lo: usize, n: usize, prev: [&[u16]; 3], cur: &mut [&mut [u16]; 3], pmin: [&[u16]; 3], cmin: &mut [&mut [u16]; 3], sum: &mut [u16], out: &mut Out<'_>, ring: &mut [u32]) {
    let f = r.f;
    let (w, dp) = (f.w, f.dp);
    let (xl, xr) = (left(x, w), right(x, w));
    let p2 = |a: u8, b: u8| f.lut[absdiff(a, b)];
    let c = &r.row_costs[r.off[x]..r.off[x] + n];
    let (tl, tr, tp) = (&r.p1l[lo..lo + n], &r.p1r[lo..lo + n], &r.pad[lo..lo + n]);
    let o = 1 + x * dp + lo;
    let img = r.img;
    cmin[0][x] = u16::step(c, &prev[0][x * dp + lo..x * dp + lo + n + 2], tl, tr, tp, pmin[0][x], p2(img[x], r.pimg[x]), &mut cur[0][o..o + n]);
    let lh = &r.hrow[x * dp + lo..x * dp + lo + n];
    let s = &mut sum[..n];
    if f.diag {
        cmin[1][x] = u16::step(c, &prev[1][xl * dp + lo..xl * dp + lo + n + 2], tl, tr, tp, pmin[1][xl], p2(img[x], r.pimg[xl]), &mut cur[1][o..o + n]);
        cmin[2][x] = u16::step(c, &prev[2][xr * dp + lo..xr * dp + lo + n + 2], tl, tr, tp, pmin[2][xr], p2(img[x], r.pimg[xr]), &mut cur[2][o..o + n]);
        sum4(s, lh, &cur[0][o..o + n], &cur[1][o..o + n], &cur[2][o..o + n]);
    } else {
        sum2(s, lh, &cur[0][o..o + n]);
    }
    let base = (r.y - r.r0) * w * dp + r.off[x];
    match out {
        Out::Store(vol) => copy_chunks(&mut vol[base..base + n], s),
        Out::Finish { vol, disp_int, raw, support } => {
            add_into(s, &vol[base..base + n]);
            // `lo < real` (see `pyramid::bands`): at least one real candidate.
            let k = (r.real - lo).min(n);
            let (b, rr, sup) = if n == CHUNK && k == CHUNK {
                let (b, rr) = wta_chunk((&*s).try_into().expect("chunk"));
                (b, rr, support_chunk(c.try_into().expect("chunk"), b as usize))
            } else {
                let (b, rr) = wta_pixel(&s[..k], k);
                (b, rr, pixel_support(c, b as usize))
            };
            let i = (r.y - r.r0) * w + x;
            disp_int[i] = lo as u16 + b;
            raw[i] = rr;
            support[i] = sup;
            ring_update(&mut ring[x * f.d..(x + 1) * f.d], &s[..k], r.y, lo);
        }
    }
}

/// `wta::wta_pixel` of one whole chunk, as lane-wise operations on fixed-size arrays (which
/// vectorise): the winner is the smallest key `cost << 8 | d`, the smallest cost and among equal
/// costs the smallest `d`, as there.
#[inline(always)]
fn wta_chunk(s: &[u16; CHUNK]) -> (u16, [u16; 4]) {
    let mut key = [0u32; CHUNK];
    for j in 0..CHUNK {
        key[j] = (s[j] as u32) << 8 | j as u32;
    }
    let k = key.iter().fold(u32::MAX, |a, &v| a.min(v));
    let (best, b) = ((k >> 8) as u16, (k & 0xFF) as usize);
    let mut far = [u16::MAX; CHUNK];
    for j in 0..CHUNK {
        far[j] = if j.abs_diff(b) > 1 { s[j] } else { u16::MAX };
    }
    let second = far.iter().fold(u16::MAX, |a, &v| a.min(v));
    let l = if b > 0 { s[b - 1] } else { u16::MAX };
    let r = if b + 1 < CHUNK { s[b + 1] } else { u16::MAX };
    (b as u16, [best, second, l, r])
}

/// `support::pixel_support` of one whole chunk, as [`wta_chunk`].
#[inline(always)]
fn support_chunk(c: &[u8; CHUNK], b: usize) -> i8 {
    let mut far = [u8::MAX; CHUNK];
    for j in 0..CHUNK {
        far[j] = if j.abs_diff(b) > 1 { c[j] } else { u8::MAX };
    }
    let f = far.iter().fold(u8::MAX, |a, &v| a.min(v));
    (f as i16 - c[b] as i16) as i8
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
