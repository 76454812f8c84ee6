//! Path aggregation, fused with the matching cost and with winner-take-all.
//!
//! # Schedule
//! Two sweeps run side by side on the pool, each owning four of the eight paths:
//! * the **forward** sweep goes down the rows and carries the paths that arrive from above or from
//!   the left: `+x` (horizontal, left → right), `+y` (vertical), and the diagonals from
//!   `(x − 1, y − 1)` and `(x + 1, y − 1)`;
//! * the **backward** sweep goes up the rows with the mirror set: `−x`, `−y`, and the diagonals
//!   from `(x + 1, y + 1)` and `(x − 1, y + 1)`.
//!
//! Each sweep keeps only the previous row of its three vertical/diagonal paths (`W·D` `u16` each)
//! and one vector for its horizontal path, computes the costs of the row it is on ([`cost_row`]),
//! and adds its four paths into one sum per pixel. The image is cut at the middle row `H/2`:
//! * phase 1: forward does rows `0..H/2`, backward does rows `H−1..H/2`; each stores its 4-path
//!   sum for its half in the shared `u16` volume;
//! * phase 2: forward continues `H/2..H` and backward `H/2−1..0`, each adding the other sweep's
//!   stored sums, so the 8-path total of every pixel appears in registers exactly once, where
//!   winner-take-all ([`wta_pixel`]) and the top image's running winner ([`ring_update`]) are
//!   done on the spot. The volume is written once and read once, and never as a whole 8-path sum.
//!
//! With more than two threads the census stages and the post-processing use them; the sweeps use
//! two.
//!
//! # Seam
//! Columns wrap: the diagonals read column `x ± 1 mod W` of the previous row, and each horizontal
//! path first runs `K` warm-up columns (a full lap by default) ending just before the seam, then
//! records a full lap continuing the same chain (see [`super::reference::aggregate_path`]).
//!
//! # Arithmetic
//! Costs per pixel are `dp` lanes (`D` rounded up to 16) of saturating `u16`. The `d ± 1`
//! neighbours are unaligned loads at offset ±1 of the previous vector; lane-constant penalty
//! vectors (`P1`, or `u16::MAX` at `d = 0` from the left and at `d ≥ D − 1` from the right) keep
//! neighbouring pixels' lanes and padding out of the minimum without any branch.
//!
//! # Kernels
//! Which one runs: the AVX-512 kernel with `u8` path lanes (`avx512_u8`) where
//! [`uses_u8_paths`] (AVX-512 + VBMI, `dp` a multiple of 64, every path cost within `u8`, and not
//! forbidden by `Sgm::with_u8_paths`), else the AVX-512 `u16` kernel (`avx512`) where
//! [`uses_avx512`], else the auto-vectorised sweeps of this file. All give the same bits.

use std::ops::Range;

use super::cost::cost_row;
use super::simd::{Isa, dispatch};
use super::support::pixel_support;
use super::wta::{ring_update, wta_pixel};

/// Read-only inputs of both sweeps.
pub(crate) struct Frame<'a> {
    pub w: usize,
    pub h: usize,
    /// `D`, the number of candidates.
    pub d: usize,
    /// Lanes per pixel (`D` rounded up to 16).
    pub dp: usize,
    /// Bottom luma (for the adaptive P2).
    pub img: &'a [u8],
    /// Bottom census, row-major.
    pub bcen: &'a [u64],
    /// Top census, column-major: stride `H` for this file's sweeps ([`super::census::transpose`]),
    /// `avx512::column_stride` for the AVX-512 ones (`avx512::columns`).
    pub tcen_t: &'a [u64],
    pub max_cost: u8,
    /// `P1`, but `u16::MAX` at `d = 0` (penalty for coming from `d − 1`).
    pub p1l: &'a [u16],
    /// `P1`, but `u16::MAX` at `d ≥ D − 1` (penalty for coming from `d + 1`).
    pub p1r: &'a [u16],
    /// `u16::MAX` on padding lanes, else 0 (keeps them out of the per-pixel minimum).
    pub padmask: &'a [u16],
    pub lut: &'a [u16; 256],
    pub diag: bool,
    pub warmup: usize,
    pub uniqueness_pct: u8,
    pub subpixel: bool,
    /// Run the AVX-512 kernel with `u8` path lanes (`avx512_u8`); only where [`uses_u8_paths`].
    pub narrow: bool,
}

/// Reusable buffers of one sweep.
#[derive(Default)]
pub(crate) struct SweepState {
    cost: Vec<u8>,
    prev: [Vec<u16>; 3],
    cur: [Vec<u16>; 3],
    prev_min: [Vec<u16>; 3],
    cur_min: [Vec<u16>; 3],
    hprev: Vec<u16>,
    hcur: Vec<u16>,
    sum: Vec<u16>,
    ring: Vec<u32>,
    /// The AVX-512 sweeps' buffers.
    #[cfg(target_arch = "x86_64")]
    fast: super::avx512::State,
    /// The `u8`-lane AVX-512 sweeps' buffers.
    #[cfg(target_arch = "x86_64")]
    narrow: super::avx512_u8::State,
}

fn fit<T: Clone>(v: &mut Vec<T>, n: usize, value: T) {
    if v.len() != n {
        v.clear();
        v.resize(n, value);
    }
}

impl SweepState {
    /// Sizes the buffers (reusing their allocations) and clears the path state so that the first
    /// row starts every path (`L = C`), for the kernel that [`sweep`] picks for `isa`, `dp` and
    /// `narrow` ([`Frame::narrow`]).
    pub fn start(&mut self, isa: Isa, w: usize, d: usize, dp: usize, narrow: bool) {
        #[cfg(target_arch = "x86_64")]
        if uses_avx512(isa, dp) {
            if narrow {
                self.narrow.start(w, dp);
            } else {
                self.fast.start(w, dp);
            }
            return;
        }
        let _ = (isa, narrow);
        fit(&mut self.cost, w * dp, 0);
        for v in self.prev.iter_mut().chain(self.cur.iter_mut()) {
            fit(v, w * dp + 2, 0);
        }
        for v in &mut self.prev {
            v.fill(0);
        }
        for v in self.prev_min.iter_mut().chain(self.cur_min.iter_mut()) {
            fit(v, w, 0);
        }
        for v in &mut self.prev_min {
            v.fill(0);
        }
        fit(&mut self.hprev, dp + 2, 0);
        fit(&mut self.hcur, dp + 2, 0);
        fit(&mut self.sum, dp, 0);
        fit(&mut self.ring, w * d, u32::MAX);
    }
}

/// Whether [`sweep`] runs the AVX-512 kernel (whose `Frame::tcen_t` is laid out by
/// `avx512::columns`) for this level and `dp`.
pub(crate) fn uses_avx512(isa: Isa, dp: usize) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        isa == Isa::Avx512 && super::avx512::supports(dp)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (isa, dp);
        false
    }
}

/// Whether every path cost fits `u8` for census costs up to `max_cost` and the adaptive P2 table
/// `lut`: path costs lie in `0 ..= max C + max P2` (see `avx512_u8`), so the rule is
/// `max_cost + max(lut) ≤ 255`. (P1 < P2 needs no term of its own.)
pub(crate) fn u8_paths_fit(max_cost: u8, lut: &[u16; 256]) -> bool {
    let p2 = lut.iter().copied().max().unwrap_or(0);
    max_cost as u32 + p2 as u32 <= u8::MAX as u32
}

/// Whether the AVX-512 kernel may run with `u8` path lanes: AVX-512 is in use for `dp`, `dp` is a
/// whole number of 64-byte registers, the CPU has AVX512_VBMI, and the costs fit
/// ([`u8_paths_fit`]). Otherwise the `u16` kernel runs.
pub(crate) fn uses_u8_paths(isa: Isa, dp: usize, max_cost: u8, lut: &[u16; 256]) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        uses_avx512(isa, dp) && super::avx512_u8::supports(dp) && super::avx512_u8::detected() && u8_paths_fit(max_cost, lut)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (isa, dp, max_cost, lut);
        false
    }
}

/// What a sweep does with each pixel's 4-path sum, for rows `rows` (slices cover exactly those rows).
pub(crate) enum Phase<'a> {
    /// Store it in `vol` (`[y − rows.start][x][dp]`).
    Store { vol: &'a mut [u16] },
    /// Add the other sweep's `vol`, then WTA into `disp_int`/`disp`/`margin` (`[y − rows.start][x]`)
    /// and the top image's winners into `top` (whole image, `[yt][x]` keys `cost << 16 | d`).
    /// The AVX-512 kernel leaves `disp` and `margin` alone and writes each pixel's best cost, best
    /// cost more than a row away and the costs at `d ± 1` to `raw` instead, for
    /// [`super::wta::finish`].
    Finish {
        vol: &'a [u16],
        disp_int: &'a mut [u16],
        disp: &'a mut [f32],
        margin: &'a mut [f32],
        raw: &'a mut [[u16; 4]],
        /// Each pixel's local support `c_far − c_b` from its raw costs ([`super::support`]).
        support: &'a mut [i8],
        top: &'a mut [u32],
    },
}

/// Runs one sweep over `rows` (`forward`: ascending, else descending).
pub(crate) fn sweep(isa: Isa, f: &Frame<'_>, st: &mut SweepState, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    #[cfg(target_arch = "x86_64")]
    if f.narrow && uses_avx512(isa, f.dp) {
        // Checked here (once per sweep) so that the kernel's preconditions never rest on the caller.
        assert!(uses_u8_paths(isa, f.dp, f.max_cost, f.lut), "u8 path lanes requested where they are not exact");
        // SAFETY: as below, plus AVX512_VBMI detected, `avx512_u8::supports(dp)` and every path
        // cost within `u8` (all asserted just above); `start` was called with `narrow`.
        unsafe { super::avx512_u8::sweep(f, &mut st.narrow, rows, forward, phase) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if uses_avx512(isa, f.dp) {
        // SAFETY: `Isa::Avx512` is only chosen after detecting every feature the kernel uses;
        // `supports(dp)` holds; callers lay `tcen_t` out with `avx512::columns` whenever `uses_avx512` and `start` the
        // state with the same level.
        unsafe { super::avx512::sweep(f, &mut st.fast, rows, forward, phase) };
        return;
    }
    if let Phase::Finish { .. } = phase {
        st.ring.fill(u32::MAX);
    }
    sweep_dispatch(isa, f, st, rows.clone(), forward, phase);
    // The backward sweep's last rows: top rows 0..D−1 got all their candidates only now.
    if let Phase::Finish { top, .. } = phase
        && !forward
        && rows.start == 0
    {
        for yt in 0..(f.d - 1).min(f.h) {
            emit(f, &mut st.ring, top, yt);
        }
    }
}

dispatch!(fn sweep_dispatch(f: &Frame<'_>, st: &mut SweepState, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) => sweep_body);

#[inline(always)]
fn sweep_body(f: &Frame<'_>, st: &mut SweepState, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    let r0 = rows.start;
    for i in 0..rows.len() {
        let y = if forward { rows.start + i } else { rows.end - 1 - i };
        row(f, st, y, r0, forward, phase);
    }
}

/// Lanes of one chunk: the kernels work on fixed-size arrays of this many `u16`, which LLVM turns
/// into single vector instructions (one `ymm`; `dp` is a multiple of it).
pub(crate) const LANES: usize = 16;

#[inline(always)]
fn chunk<T: Copy>(s: &[T], i: usize) -> &[T; LANES] {
    s[i..i + LANES].try_into().expect("chunk in range")
}

#[inline(always)]
fn chunk_mut<T>(s: &mut [T], i: usize) -> &mut [T; LANES] {
    (&mut s[i..i + LANES]).try_into().expect("chunk in range")
}

/// One SGM step: `L(p, d) = C(p, d) + min(L(q, d), L(q, d ± 1) + P1, min L(q) + P2) − min L(q)`.
/// `prev` is `L(q)` with one extra lane on each side (`prev[1 + d]` is `d`). Returns `min L(p)`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn step(c: &[u8], prev: &[u16], p1l: &[u16], p1r: &[u16], pad: &[u16], prev_min: u16, p2: u16, out: &mut [u16]) -> u16 {
    let n = out.len();
    let cap = prev_min.saturating_add(p2);
    let mut m = [u16::MAX; LANES];
    for k in (0..n).step_by(LANES) {
        let (cc, pl, pc, pr) = (chunk(c, k), chunk(prev, k), chunk(prev, k + 1), chunk(prev, k + 2));
        let (a, b, pd) = (chunk(p1l, k), chunk(p1r, k), chunk(pad, k));
        let o = chunk_mut(out, k);
        for j in 0..LANES {
            let v = pc[j].min(pl[j].saturating_add(a[j])).min(pr[j].saturating_add(b[j])).min(cap);
            let l = (cc[j] as u16).saturating_add(v).saturating_sub(prev_min);
            o[j] = l;
            m[j] = m[j].min(l | pd[j]);
        }
    }
    m.iter().fold(u16::MAX, |a, &b| a.min(b))
}

/// `s = a + b + c + d` (saturating), chunk by chunk.
#[inline(always)]
fn sum4(s: &mut [u16], a: &[u16], b: &[u16], c: &[u16], d: &[u16]) {
    for k in (0..s.len()).step_by(LANES) {
        let (a, b, c, d) = (chunk(a, k), chunk(b, k), chunk(c, k), chunk(d, k));
        let o = chunk_mut(s, k);
        for j in 0..LANES {
            o[j] = a[j].saturating_add(b[j]).saturating_add(c[j]).saturating_add(d[j]);
        }
    }
}

/// `s = a + b` (saturating).
#[inline(always)]
fn sum2(s: &mut [u16], a: &[u16], b: &[u16]) {
    for k in (0..s.len()).step_by(LANES) {
        let (a, b) = (chunk(a, k), chunk(b, k));
        let o = chunk_mut(s, k);
        for j in 0..LANES {
            o[j] = a[j].saturating_add(b[j]);
        }
    }
}

/// `s += a` (saturating).
#[inline(always)]
fn add_into(s: &mut [u16], a: &[u16]) {
    for k in (0..s.len()).step_by(LANES) {
        let a = chunk(a, k);
        let o = chunk_mut(s, k);
        for j in 0..LANES {
            o[j] = o[j].saturating_add(a[j]);
        }
    }
}

#[inline(always)]
fn absdiff(a: u8, b: u8) -> usize {
    a.abs_diff(b) as usize
}

/// Writes the finished top row `yt` from the ring and clears its slot.
#[inline(always)]
fn emit(f: &Frame<'_>, ring: &mut [u32], top: &mut [u32], yt: usize) {
    let slot = yt % f.d;
    let row = &mut top[yt * f.w..(yt + 1) * f.w];
    for (x, t) in row.iter_mut().enumerate() {
        *t = ring[x * f.d + slot];
        ring[x * f.d + slot] = u32::MAX;
    }
}

#[inline(always)]
fn row(f: &Frame<'_>, st: &mut SweepState, y: usize, r0: usize, forward: bool, phase: &mut Phase<'_>) {
    let (w, h, dp) = (f.w, f.h, f.dp);
    let SweepState { cost, prev, cur, prev_min, cur_min, hprev, hcur, sum, ring, .. } = st;
    cost_row(&f.bcen[y * w..(y + 1) * w], f.tcen_t, h, y, f.d, dp, f.max_cost, cost);
    let img = &f.img[y * w..(y + 1) * w];
    // The row the vertical paths come from (its intensities only matter where that row exists).
    let py = if forward { y.checked_sub(1) } else { (y + 1 < h).then_some(y + 1) };
    let pimg = &f.img[py.unwrap_or(y) * w..(py.unwrap_or(y) + 1) * w];
    let (p1l, p1r, pad) = (f.p1l, f.p1r, f.padmask);

    // Horizontal warm-up: start the chain K columns before the seam.
    hprev.fill(0);
    let mut hmin = 0u16;
    let k = f.warmup;
    for j in 0..k {
        let x = if forward { w - k + j } else { k - 1 - j };
        let xq = if forward { (x + w - 1) % w } else { (x + 1) % w };
        hmin = step(&cost[x * dp..(x + 1) * dp], hprev, p1l, p1r, pad, hmin, f.lut[absdiff(img[x], img[xq])], &mut hcur[1..dp + 1]);
        std::mem::swap(hprev, hcur);
    }

    let [prev0, prev1, prev2] = &*prev;
    let [cur0, cur1, cur2] = cur;
    let [pmin0, pmin1, pmin2] = &*prev_min;
    let [cmin0, cmin1, cmin2] = cur_min;
    for i in 0..w {
        let x = if forward { i } else { w - 1 - i };
        let (xl, xr) = ((x + w - 1) % w, (x + 1) % w);
        let c = &cost[x * dp..(x + 1) * dp];
        let xq = if forward { xl } else { xr };
        hmin = step(c, hprev, p1l, p1r, pad, hmin, f.lut[absdiff(img[x], img[xq])], &mut hcur[1..dp + 1]);
        std::mem::swap(hprev, hcur);

        let pv = f.lut[absdiff(img[x], pimg[x])];
        let o = 1 + x * dp;
        cmin0[x] = step(c, &prev0[x * dp..x * dp + dp + 2], p1l, p1r, pad, pmin0[x], pv, &mut cur0[o..o + dp]);
        let lh = &hprev[1..dp + 1];
        let l0 = &cur0[o..o + dp];
        let s = &mut sum[..dp];
        if f.diag {
            let pa = f.lut[absdiff(img[x], pimg[xl])];
            cmin1[x] = step(c, &prev1[xl * dp..xl * dp + dp + 2], p1l, p1r, pad, pmin1[xl], pa, &mut cur1[o..o + dp]);
            let pb = f.lut[absdiff(img[x], pimg[xr])];
            cmin2[x] = step(c, &prev2[xr * dp..xr * dp + dp + 2], p1l, p1r, pad, pmin2[xr], pb, &mut cur2[o..o + dp]);
            sum4(s, lh, l0, &cur1[o..o + dp], &cur2[o..o + dp]);
        } else {
            sum2(s, lh, l0);
        }

        match phase {
            Phase::Store { vol } => {
                let base = ((y - r0) * w + x) * dp;
                vol[base..base + dp].copy_from_slice(s);
            }
            Phase::Finish { vol, disp_int, disp, margin, support, .. } => {
                let base = ((y - r0) * w + x) * dp;
                add_into(s, &vol[base..base + dp]);
                let n = f.d.min(h - y);
                let win = wta_pixel(s, n, f.uniqueness_pct, f.subpixel);
                let i = (y - r0) * w + x;
                disp_int[i] = win.d;
                disp[i] = win.disp;
                margin[i] = win.margin;
                support[i] = pixel_support(c, win.d as usize);
                ring_update(&mut ring[x * f.d..(x + 1) * f.d], &s[..n], y);
            }
        }
    }
    std::mem::swap(prev, cur);
    std::mem::swap(prev_min, cur_min);

    if let Phase::Finish { top, .. } = phase {
        // Forward: top row y has all its candidates (bottom rows y − D + 1 ..= y). Backward: top
        // row y + D − 1 has (no later bottom row reaches it).
        let yt = if forward { Some(y) } else { Some(y + f.d - 1).filter(|&t| t < h) };
        if let Some(yt) = yt {
            emit(f, ring, top, yt);
        }
    }
}
