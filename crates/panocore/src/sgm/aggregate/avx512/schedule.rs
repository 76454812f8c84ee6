//! The row schedule of the AVX-512 sweeps, written once for both path-lane types: `u16` lanes
//! ([`super::u16_paths`], any P2) and `u8` lanes ([`super::u8_paths`], half the arithmetic where
//! every path cost fits a byte). A kernel supplies its arithmetic through [`Lanes`]; this module
//! holds what they share: the buffers, the pipelined horizontal chain, the early-stopping second
//! lap of a full warm-up, the diagonals' in-place row buffers, the volume stores and the finish.
//!
//! Everything here is `#[inline(always)]` and carries no target features of its own: it is
//! compiled into each kernel's `#[target_feature]` entry point (`sweep_n`), with that kernel's
//! features, so the intrinsics the [`Lanes`] methods call inline as if written there.
//!
//! # Schedule of one row `y` (see [`row`])
//! Per column, in sweep order: read this row's costs and horizontal path of the column; compute
//! the next row's costs and horizontal path into the same slots (pipelined, so each row's census
//! window is read once); step the vertical path and the two diagonals from the previous row's
//! buffers, in place; add the paths; store the sum (phase 1) or add the other sweep's stored sum
//! and finish the pixel (phase 2).

use std::arch::x86_64::*;
use std::ops::Range;

use crate::sgm::buffers::{Aligned, Plain};
use crate::sgm::kernel::Phase;
use super::vector::{FinishOut, FinishScratch, LANES, PREFETCH, SweepInputs, V, adds, col, finish_pixel, key, load, prefetch_vol, store, stream, valid_masks};

/// A kernel's path-lane arithmetic, for the `N` `u16` chunks (`dp = 32N` lanes) of the sums.
///
/// # Safety
/// The methods use AVX-512 intrinsics: call them only from code compiled with the kernel's
/// target features (its `sweep_n`), on a CPU that has them.
pub(super) trait Lanes<const N: usize> {
    /// A path cost lane (`u16` or `u8`).
    type E: Plain + Default;
    /// One pixel's path costs (or matching costs), `dp` lanes of [`Lanes::E`].
    type P: Copy;
    /// Which of a row's `dp` lanes are real candidates (`d < min(D, H − y)`).
    type M: Copy;

    /// The sweep's frame, direction and constants.
    fn ctx(&self) -> &SweepInputs<'_, N>;
    /// Valid-lane masks for `n` real candidates; `none` for no row at all.
    fn masks(n: usize) -> Self::M;
    fn none() -> Self::M;
    unsafe fn zero() -> Self::P;
    /// Matching costs of bottom pixel `(x, y)` (see `avx512::costs`).
    unsafe fn costs(&self, x: usize, y: usize, valid: &Self::M) -> Self::P;
    unsafe fn load(p: *const Self::E) -> Self::P;
    unsafe fn store(p: *mut Self::E, v: &Self::P);
    /// Matching costs to and from the per-row cost buffer (`dp` bytes per pixel).
    unsafe fn load_costs(p: *const u8) -> Self::P;
    unsafe fn store_costs(p: *mut u8, c: &Self::P);
    /// One step with the previous `L` in registers, its minimum broadcast in `pm`.
    unsafe fn step_reg(&self, c: &Self::P, prev: &Self::P, pm: V, p2: u16) -> (Self::P, V);
    /// One step with the previous `L` in memory at `prev`, written to `out` (see `avx512::step_mem`).
    unsafe fn step_mem(&self, c: &Self::P, prev: *const Self::E, pmin: Self::E, p2: u16, out: *mut Self::E) -> (Self::P, Self::E);
    unsafe fn same(a: &Self::P, b: &Self::P) -> bool;
    /// The sum of a sweep's paths (2 or 4) as `u16` chunks.
    unsafe fn sum(paths: &[&Self::P]) -> [V; N];
    /// Matching costs as `u16` chunks, for the finish.
    unsafe fn widen(c: &Self::P) -> [V; N];
    /// [`row`] for this kernel, as a function of its own compiled with the kernel's features.
    /// (Inlined into the whole sweep instead, LLVM stops inlining the per-pixel `finish_pixel`.)
    unsafe fn row(&self, st: &mut SweepBuffers<Self::E>, y: usize, next: Option<usize>, r0: usize, phase: &mut Phase<'_>);
}

/// Elements of one register: the margin before and after each path row and scratch slot (the
/// lane −1 and lane `dp` loads of `step_mem` stay in bounds).
fn margin<E>() -> usize {
    64 / size_of::<E>()
}

/// Reusable buffers of one sweep, each one row (about 1.1 MB in all at 1024 columns and D = 64
/// with `u16` lanes, so that together with the census window of a row they stay in L2). Every
/// buffer is updated in place: column `x` of the next row replaces column `x` of the current one
/// as soon as it has been read.
#[derive(Default)]
pub(crate) struct SweepBuffers<E: Plain> {
    /// Matching costs, `dp` bytes per pixel (in the kernel's `store_costs` layout).
    cost: Aligned<u8>,
    /// Horizontal path, `dp` per pixel.
    hor: Aligned<E>,
    /// Vertical path, the diagonal from `x − 1` and the diagonal from `x + 1`: `dp` per pixel after
    /// a margin of one register.
    paths: [Aligned<E>; 3],
    mins: [Vec<E>; 3],
    /// Three slots of `dp` plus margins: two alternating copies of the previous column of the
    /// diagonal whose source was already overwritten, and the seam column of the other diagonal.
    scratch: Aligned<E>,
    /// Top winners in progress: per column `dp` lanes, columns separated by `LANES` sentinel lanes
    /// (the ±1 loads read a sentinel): costs (`u16::MAX` = none) and disparities (`u8`).
    vc: Aligned<u16>,
    vd: Aligned<u8>,
}

impl<E: Plain + Default> SweepBuffers<E> {
    /// Sizes the buffers and clears the path state so that the first row starts every path.
    pub fn start(&mut self, w: usize, dp: usize) {
        let m = margin::<E>();
        self.cost.fit_fill(w * dp, 0);
        self.hor.fit_fill(w * dp, E::default());
        for b in &mut self.paths {
            b.fit_fill(w * dp + 2 * m, E::default());
        }
        for v in &mut self.mins {
            v.clear();
            v.resize(w, E::default());
        }
        self.scratch.fit_fill(3 * (dp + 2 * m), E::default());
    }
}

/// One sweep over `rows` (see [`aggregate::sweep`](crate::sgm::aggregate::sweep)).
///
/// # Safety
/// As the kernel's `sweep`: its CPU features, a frame it supports, `st` `start`ed for the frame.
#[inline(always)]
pub(super) unsafe fn sweep<K: Lanes<N>, const N: usize>(k: &K, st: &mut SweepBuffers<K::E>, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    let c = k.ctx();
    let f = c.f;
    let (w, h, dp) = (f.w, f.h, f.dp);
    assert!(f.top_census_cols.len() >= w * c.hs && f.bcen.len() >= w * h && f.img.len() >= w * h);
    let finish = matches!(phase, Phase::Finish { .. });
    let vs = dp + LANES;
    if finish {
        st.vc.fit_fill(LANES + w * vs, u16::MAX);
        st.vd.fit_fill(LANES + w * vs, 0);
    }
    let nrows = rows.len();
    let y_at = |i: usize| if forward { rows.start + i } else { rows.end - 1 - i };
    // SAFETY: y < H; buffers sized by `start`.
    unsafe { row_prologue(k, y_at(0), st.cost.as_mut_slice(), st.hor.as_mut_slice()) };
    for i in 0..nrows {
        let y = y_at(i);
        let next = (i + 1 < nrows).then(|| y_at(i + 1));
        // SAFETY: as above.
        unsafe { k.row(st, y, next, rows.start, phase) };
    }
    if !finish {
        // The volume went out with non-temporal stores: make them visible before the other
        // sweep (another thread, after the join) reads them.
        // SAFETY: SSE, which every AVX-512 CPU has.
        unsafe { _mm_sfence() };
    }
    // The backward sweep's last row: top rows 0..D−1 got all their candidates only now.
    if let Phase::Finish { top, .. } = phase
        && !forward
        && rows.start == 0
    {
        let (vc, vd) = (st.vc.as_slice(), st.vd.as_slice());
        for j in 0..f.d.min(h) {
            for x in 0..w {
                let o = LANES + x * vs + j;
                top[j * w + x] = key(vc[o], vd[o]);
            }
        }
    }
}

/// The horizontal chain's state before the first recorded column: the zero state (`L = C` at the
/// next step), or, with `0 < K < W`, after `K` warm-up columns ending just before the seam.
#[inline(always)]
unsafe fn chain_start<K: Lanes<N>, const N: usize>(k: &K, y: usize, valid: &K::M) -> (K::P, V) {
    let c = k.ctx();
    let f = c.f;
    // SAFETY (whole body): the kernel's features; x < W, y < H.
    unsafe {
        let (mut l, mut m) = (K::zero(), _mm512_setzero_si512());
        let n = f.warmup;
        if n > 0 && n < f.w {
            let img = &f.img[y * f.w..(y + 1) * f.w];
            for j in 0..n {
                let x = if c.forward { f.w - n + j } else { n - 1 - j };
                let xq = if c.forward { (x + f.w - 1) % f.w } else { (x + 1) % f.w };
                let cost = k.costs(x, y, valid);
                (l, m) = k.step_reg(&cost, &l, m, f.lut[img[x].abs_diff(img[xq]) as usize]);
            }
        }
        (l, m)
    }
}

/// With a full warm-up lap (K = W), `hor` holds the warm-up lap and `(l, m)` the state after it:
/// runs the recorded lap until it meets the warm-up lap, overwriting `hor` up to there.
#[inline(always)]
unsafe fn second_lap<K: Lanes<N>, const N: usize>(k: &K, y: usize, cost: &[u8], hor: &mut [K::E], mut l: K::P, mut m: V) {
    let c = k.ctx();
    let f = c.f;
    if f.warmup != f.w {
        return;
    }
    let (w, dp) = (f.w, f.dp);
    let img = &f.img[y * w..(y + 1) * w];
    for i in 0..w {
        let (x, xq) = col(c.forward, w, i);
        let hp = hor[x * dp..(x + 1) * dp].as_mut_ptr();
        // SAFETY: the kernel's features; pixel x's `dp` lanes are in bounds of both buffers.
        unsafe {
            let cx = K::load_costs(cost.as_ptr().add(x * dp));
            (l, m) = k.step_reg(&cx, &l, m, f.lut[img[x].abs_diff(img[xq]) as usize]);
            if K::same(&K::load(hp), &l) {
                return;
            }
            K::store(hp, &l);
        }
    }
}

/// Costs and horizontal path of row `y`, serially (the first row of a sweep).
#[inline(always)]
unsafe fn row_prologue<K: Lanes<N>, const N: usize>(k: &K, y: usize, cost: &mut [u8], hor: &mut [K::E]) {
    let f = k.ctx().f;
    let (w, dp) = (f.w, f.dp);
    let valid = K::masks(f.d.min(f.h - y));
    // SAFETY: y < H.
    let (mut l, mut m) = unsafe { chain_start(k, y, &valid) };
    let img = &f.img[y * w..(y + 1) * w];
    for i in 0..w {
        let (x, xq) = col(k.ctx().forward, w, i);
        // SAFETY: the kernel's features; x < W, y < H; pixel x's lanes are in bounds.
        unsafe {
            let cx = k.costs(x, y, &valid);
            K::store_costs(cost.as_mut_ptr().add(x * dp), &cx);
            (l, m) = k.step_reg(&cx, &l, m, f.lut[img[x].abs_diff(img[xq]) as usize]);
            K::store(hor.as_mut_ptr().add(x * dp), &l);
        }
    }
    // SAFETY: as above.
    unsafe { second_lap(k, y, cost, hor, l, m) };
}

/// One row: the paths of row `y` (costs and horizontal path already in `st`), their sums stored or
/// finished, and — pipelined in the same loop — the costs and horizontal path of row `next`.
///
/// # Safety
/// As [`sweep`], from the kernel's [`Lanes::row`].
#[inline(always)]
pub(super) unsafe fn row<K: Lanes<N>, const N: usize>(k: &K, st: &mut SweepBuffers<K::E>, y: usize, next: Option<usize>, r0: usize, phase: &mut Phase<'_>) {
    let c = k.ctx();
    let f = c.f;
    let (w, h, dp) = (f.w, f.h, f.dp);
    let forward = c.forward;
    let mg = margin::<K::E>();
    let SweepBuffers { cost, hor, paths, mins, scratch, vc, vd } = st;
    let costp = cost.as_mut_slice().as_mut_ptr();
    let horp = hor.as_mut_slice().as_mut_ptr();
    let pp: [*mut K::E; 3] = {
        let [a, b, d] = paths;
        [a, b, d].map(|p| p.as_mut_slice().as_mut_ptr().wrapping_add(mg))
    };
    let [m0, m1, m2] = mins;
    let img = &f.img[y * w..(y + 1) * w];
    let py = if forward { y.checked_sub(1) } else { (y + 1 < h).then_some(y + 1) }.unwrap_or(y);
    let pimg = &f.img[py * w..(py + 1) * w];
    let valid16 = valid_masks::<N>(f.d.min(h - y));
    let p2 = |a: u8, b: u8| f.lut[a.abs_diff(b) as usize];

    // The diagonal whose source column (the horizontal predecessor xq) is overwritten before it is
    // read ("carried": its old values go to two alternating scratch slots), and the other one
    // ("ahead", source = the next column; at the last column, the seam column saved here).
    let (carry, ahead) = if forward { (1, 2) } else { (2, 1) };
    let (mc, ma): (&mut [K::E], &mut [K::E]) = if forward { (m1, m2) } else { (m2, m1) };
    let sl = dp + 2 * mg;
    let scr = scratch.as_mut_slice().as_mut_ptr().wrapping_add(mg);
    let (first, _) = col(forward, w, 0);
    let mut carry_min = K::E::default();
    let ahead_min_seam;
    // SAFETY: the kernel's features; pixel `first`'s lanes and scratch slot 2.
    unsafe {
        let v = K::load(pp[ahead].add(first * dp));
        K::store(scr.add(2 * sl), &v);
        ahead_min_seam = ma[first];
    }

    // The next row's horizontal chain, pipelined.
    let (nvalid, nimg) = match next {
        Some(yn) => (K::masks(f.d.min(h - yn)), &f.img[yn * w..(yn + 1) * w]),
        None => (K::none(), img),
    };
    // SAFETY: the kernel's features; yn < H.
    let (mut hl, mut hm) = unsafe {
        match next {
            Some(yn) => chain_start(k, yn, &nvalid),
            None => (K::zero(), _mm512_setzero_si512()),
        }
    };
    let (vcp, vdp) = (vc.as_mut_slice().as_mut_ptr(), vd.as_mut_slice().as_mut_ptr());
    let mut fscratch = FinishScratch::new();
    // Non-temporal stores for the volume where it is aligned (always, in `Sgm::compute`).
    let nt = matches!(phase, Phase::Store { vol, .. } if (vol.as_ptr() as usize).is_multiple_of(64));
    for i in 0..w {
        let (x, xq) = col(forward, w, i);
        let xa = if forward { if x + 1 == w { 0 } else { x + 1 } } else if x == 0 { w - 1 } else { x - 1 };
        let o = x * dp;
        // This row's costs and horizontal path of column x, before the next row's replace them.
        // SAFETY: the kernel's features; pixel x's lanes.
        let (cx, lh) = unsafe { (K::load_costs(costp.add(o)), K::load(horp.add(o))) };
        if let Some(yn) = next {
            // The census columns are a page apart: no hardware prefetcher follows them.
            let ip = i + PREFETCH;
            let (xp, _) = col(forward, w, if ip >= w { ip - w } else { ip });
            let pf = f.top_census_cols.as_ptr().wrapping_add(xp * c.hs + yn);
            // SAFETY: the kernel's features; x < W, yn < H, pixel x's lanes in bounds (prefetches
            // never fault).
            unsafe {
                for l in 0..=dp / 8 {
                    _mm_prefetch::<_MM_HINT_T0>(pf.wrapping_add(8 * l).cast());
                }
                let cn = k.costs(x, yn, &nvalid);
                K::store_costs(costp.add(o), &cn);
                (hl, hm) = k.step_reg(&cn, &hl, hm, p2(nimg[x], nimg[xq]));
                K::store(horp.add(o), &hl);
            }
        }
        // SAFETY: the kernel's features; pixel x's lanes; path rows and scratch slots have a
        // register of margin on both sides.
        let s: [V; N] = unsafe {
            let (l0, mv) = k.step_mem(&cx, pp[0].add(o), m0[x], p2(img[x], pimg[x]), pp[0].add(o));
            m0[x] = mv;
            if f.diag {
                // Carried diagonal: save column x's old values, then read the previous column's.
                let cur = i & 1;
                let old = K::load(pp[carry].add(o));
                K::store(scr.add(cur * sl), &old);
                let old_min = mc[x];
                let (src, smin) = if i == 0 { (pp[carry].add(xq * dp) as *const K::E, mc[xq]) } else { (scr.add((cur ^ 1) * sl) as *const K::E, carry_min) };
                carry_min = old_min;
                let (lc, mv) = k.step_mem(&cx, src, smin, p2(img[x], pimg[xq]), pp[carry].add(o));
                mc[x] = mv;
                // Ahead diagonal.
                let (src, amin) = if i + 1 == w { (scr.add(2 * sl) as *const K::E, ahead_min_seam) } else { (pp[ahead].add(xa * dp) as *const K::E, ma[xa]) };
                let (la, mv) = k.step_mem(&cx, src, amin, p2(img[x], pimg[xa]), pp[ahead].add(o));
                ma[x] = mv;
                K::sum(&[&lh, &l0, &lc, &la])
            } else {
                K::sum(&[&lh, &l0])
            }
        };
        let px = (y - r0) * w + x;
        match phase {
            Phase::Store { vol, .. } => {
                let dst = &mut vol[px * dp..(px + 1) * dp];
                // SAFETY: `dp` lanes; `stream` only where 64-byte aligned (`dp` is a multiple of 32).
                unsafe {
                    if nt {
                        stream(dst.as_mut_ptr(), &s);
                    } else {
                        store(dst.as_mut_ptr(), &s);
                    }
                }
            }
            Phase::Finish { vol, disp_int, raw, support, top, .. } => {
                // SAFETY: the kernel's features; `dp` lanes of the volume; column x's lanes of the
                // top winners (sized in `sweep`).
                unsafe {
                    prefetch_vol(vol, px, dp, forward);
                    let other: [V; N] = load(vol[px * dp..(px + 1) * dp].as_ptr());
                    let t = adds(&s, &other);
                    let out = FinishOut { disp_int: &mut disp_int[..], raw: &mut raw[..], support: &mut support[..], top: &mut top[..] };
                    finish_pixel(c, &t, &K::widen(&cx), &valid16, x, y, px, (vcp, vdp), &mut fscratch, out);
                }
            }
        }
    }
    if let Some(yn) = next {
        // SAFETY: yn < H; buffers sized by `start`.
        unsafe { second_lap(k, yn, cost.as_slice(), hor.as_mut_slice(), hl, hm) };
    }
}
