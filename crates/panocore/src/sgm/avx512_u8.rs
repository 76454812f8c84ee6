//! The AVX-512 sweeps of [`super::avx512`] with **`u8` path lanes**: one pixel's path costs are
//! `dp / 64` `zmm` of `u8` instead of `dp / 32` of `u16`, which halves the arithmetic of every
//! path step and the bytes of every per-row path buffer. Same schedule as `avx512` (pipelined
//! horizontal chain, early-stopping second lap, in-place row buffers, top winners in registers),
//! same results bit for bit; the 4-path sums, the volume and winner-take-all stay `u16` (the
//! finish of a pixel is `avx512`'s own [`finish_pixel`]).
//!
//! # Why `u8` is exact
//! The reference step is `L(p, d) = C(p, d) + v(d) − m` with `m = min L(q)` over the real lanes and
//! `v(d) = min(L(q, d), L(q, d ± 1) + P1, m + P2)`. Since every term of `v` is at least `m`,
//! `0 ≤ v − m ≤ P2`, hence `0 ≤ L ≤ max C + P2`; and at the lane where `L(q)` is minimal,
//! `v = m`, so `m ≤ max C` for the next step too (and `m = 0` for the zero start state). The kernel
//! computes `L = C + sat(v − m)` in that order, so that no intermediate exceeds `max C + P2`:
//!
//! * `m + P2 ≤ max C + P2 ≤ 255` is exact;
//! * `L(q, d ± 1) + P1` saturates at 255 only when the true value is ≥ 255 ≥ `m + P2`, which then
//!   wins the minimum either way (the `u8` penalty tables hold 255 where the `u16` ones hold
//!   `u16::MAX`: at `d = 0` from the left and `d ≥ D − 1` from the right, the same effect);
//! * `v − m ≥ 0` on real lanes and `C + (v − m) ≤ max C + P2 ≤ 255`.
//!
//! So every real lane holds exactly the reference's value, provided `max C + max P2 ≤ 255`
//! ([`SgmParams::path_costs_fit_u8`](super::SgmParams::path_costs_fit_u8)). Padding lanes
//! (`d ≥ D`) may saturate; they never reach a real lane (the penalty tables) nor a minimum (the
//! padding mask), exactly as in `avx512`.
//!
//! # Lane order
//! Costs are computed straight into `u8` natural order from aligned census lines (`vpopcntq`,
//! then `vpermt2b` gathers the counts: this needs AVX512_VBMI, checked at run time, see
//! [`super::aggregate::uses_u8_paths`]). The sum of a sweep's paths
//! widens each path to `u16` as even and odd byte lanes (`and`, `shift`: no shuffle), adds them,
//! and interleaves the two sums back to natural order with two `vpermt2w` per 64 lanes.

use std::arch::x86_64::*;
use std::ops::Range;

use super::aggregate::{Frame, Phase};
use super::avx512::{Ctx, FinishOut, FinishScratch, LANES, PREFETCH, col, column_stride, finish_pixel, key, load, prefetch_vol, store, stream, valid_masks};
use super::workspace::Aligned;

type V = __m512i;

/// `u8` lanes of one chunk (one `zmm`).
pub(crate) const BLANES: usize = 64;
/// The largest number of `u8` chunks per pixel the kernel is instantiated for (D ≤ 256).
pub(crate) const MAX_BCHUNKS: usize = 4;

/// Whether the kernel handles `dp` lanes (whole `zmm` of `u8`).
pub(crate) fn supports(dp: usize) -> bool {
    dp.is_multiple_of(BLANES) && (1..=MAX_BCHUNKS).contains(&(dp / BLANES))
}

/// Whether this CPU has the byte permutes (AVX512_VBMI) the kernel needs on top of
/// [`super::simd::Isa::Avx512`].
pub(crate) fn detected() -> bool {
    is_x86_feature_detected!("avx512vbmi")
}

/// Reusable buffers of one sweep: [`super::avx512::State`] with `u8` paths.
#[derive(Default)]
pub(crate) struct State {
    /// Costs, `dp` `u8` per pixel, natural order.
    cost: Aligned<u8>,
    /// Horizontal path, `dp` per pixel.
    hor: Aligned<u8>,
    /// Vertical path and the two diagonals: `dp` per pixel after a margin of `BLANES`.
    paths: [Aligned<u8>; 3],
    mins: [Vec<u8>; 3],
    /// Three slots of `dp + 2·BLANES` (see `avx512::State::scratch`).
    scratch: Aligned<u8>,
    /// Top winners in progress, laid out as in `avx512::State` (read by [`finish_pixel`]).
    vc: Aligned<u16>,
    vd: Aligned<u8>,
}

fn slot(dp: usize) -> usize {
    dp + 2 * BLANES
}

impl State {
    /// Sizes the buffers and clears the path state so that the first row starts every path.
    pub fn start(&mut self, w: usize, dp: usize) {
        self.cost.fit_fill(w * dp, 0);
        self.hor.fit_fill(w * dp, 0);
        for b in &mut self.paths {
            b.fit_fill(w * dp + 2 * BLANES, 0);
        }
        for v in &mut self.mins {
            super::avx512::fit_vec(v, w, 0);
        }
        self.scratch.fit_fill(3 * slot(dp), 0);
    }
}

/// Runs one sweep (see [`super::aggregate::sweep`]).
///
/// # Safety
/// The CPU must support [`super::simd::Isa::Avx512`] and AVX512_VBMI ([`detected`]);
/// `supports(f.dp)`; every path cost fits `u8` (`f.max_cost + max(f.lut) ≤ 255`); `f.tcen_t` is
/// laid out by `avx512::columns`; `st` was `start`ed for this frame.
pub(crate) unsafe fn sweep(f: &Frame<'_>, st: &mut State, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    // SAFETY (all arms): the caller guarantees the features and the frame.
    unsafe {
        match f.dp / BLANES {
            1 => sweep_n::<1, 2>(f, st, rows, forward, phase),
            2 => sweep_n::<2, 4>(f, st, rows, forward, phase),
            3 => sweep_n::<3, 6>(f, st, rows, forward, phase),
            4 => sweep_n::<4, 8>(f, st, rows, forward, phase),
            _ => unreachable!("supports(dp)"),
        }
    }
}

/// Lane-constant `u8` vectors of one frame.
#[derive(Clone, Copy)]
struct Consts<const B: usize> {
    p1l: [V; B],
    p1r: [V; B],
    pad: [V; B],
    max_cost: V,
    ones: V,
    padded: bool,
    /// [`gather_index`] for each offset `s = y mod 8`.
    gather: [V; 8],
}

/// Everything of one sweep that the row kernels read: `avx512`'s context of the `N = 2B` `u16`
/// chunks (frame, direction, census stride; the finish) and the `u8` constants.
struct Ctx8<'a, const B: usize, const N: usize> {
    c: Ctx<'a, N>,
    k: Consts<B>,
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
fn splat8(v: u8) -> V {
    _mm512_set1_epi8(v as i8)
}

/// `min` of the 64 lanes, broadcast to every lane.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
fn hmin8_v(a: V) -> V {
    let y = _mm256_min_epu8(_mm512_castsi512_si256(a), _mm512_extracti64x4_epi64::<1>(a));
    let x = _mm_min_epu8(_mm256_castsi256_si128(y), _mm256_extracti128_si256::<1>(y));
    let x = _mm_min_epu8(x, _mm_srli_si128::<8>(x));
    // The low 8 bytes hold the candidates: as `u16`, `phminposuw` finds their minimum (≤ 255,
    // so its low byte is the minimum).
    _mm512_broadcastb_epi8(_mm_minpos_epu16(_mm_cvtepu8_epi16(x)))
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
fn hmin8(a: V) -> u8 {
    _mm_cvtsi128_si32(_mm512_castsi512_si128(hmin8_v(a))) as u8
}

/// Byte lanes `l` of chunk `i` with `64i + l < n`.
#[inline(always)]
fn bytes_below(n: usize, i: usize) -> u64 {
    let k = n.saturating_sub(i * BLANES).min(BLANES);
    if k == BLANES { u64::MAX } else { (1u64 << k) - 1 }
}

#[inline(always)]
fn byte_masks<const B: usize>(n: usize) -> [u64; B] {
    std::array::from_fn(|i| bytes_below(n, i))
}

/// A `u16` lane table of the frame as `u8` (`u16::MAX` and anything above 255 become 255).
///
/// # Safety
/// `t.len() ≥ 64B`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn narrow_table<const B: usize>(t: &[u16]) -> [V; B] {
    std::array::from_fn(|i| {
        // SAFETY: 64 lanes from 64i, within the table.
        let (lo, hi) = unsafe { (_mm512_loadu_si512(t.as_ptr().add(BLANES * i).cast()), _mm512_loadu_si512(t.as_ptr().add(BLANES * i + LANES).cast())) };
        // `vpackuswb` saturates to 255 and interleaves 128-bit lanes; `vpermq` restores the order.
        let packed = _mm512_packus_epi16(_mm512_min_epu16(lo, _mm512_set1_epi16(255)), _mm512_min_epu16(hi, _mm512_set1_epi16(255)));
        _mm512_permutexvar_epi64(_mm512_set_epi64(7, 5, 3, 1, 6, 4, 2, 0), packed)
    })
}

/// The [`costs8`] byte gather for a window starting `s` descriptors into an aligned line: output
/// byte `16g + r` is candidate `16g + r`, i.e. aligned descriptor `a = s + r` counted from line
/// `2g`: count `a mod 8` of line `2g + ⌊a/8⌋`, where lines `2g`, `2g + 1` are bytes `8q`, `8q + 1`
/// of the first table and line `2g + 2` bytes `64 + 8q` of the second (see [`costs8`]).
fn gather_index(s: usize) -> [u8; BLANES] {
    std::array::from_fn(|p| {
        let a = s + p % 16;
        let q = (a % 8) as u8;
        match a / 8 {
            0 => 8 * q,
            1 => 8 * q + 1,
            _ => 64 + 8 * q,
        }
    })
}

/// The candidates' costs of bottom pixel `(x, y)` as `u8` in natural order: Hamming distances to
/// top `(x, y + d)`; `max_cost` where `valid` is clear.
///
/// The window `y .. y + 64` of column `x` starts `s = y mod 8` descriptors into a cache line (the
/// census is 64-byte aligned and its column stride a multiple of 8), so per chunk of 64 the nine
/// aligned lines it touches are loaded whole (nine loads instead of eight that each split two
/// lines), XORed and counted (`vpopcntq`: one count per `u64` lane, ≤ 64). Lines `2j` and
/// `2j + 1` are packed into one register (byte 0 and byte 1 of each `u64`), so that two packed
/// registers hold the 16 candidates of any 16-byte group whatever `s`; four `vpermt2b` with the
/// row's [`gather_index`] gather them, three blends join the groups.
///
/// # Safety
/// `x < W`, `y < H`, and `f.tcen_t` holds `avx512::columns` for this frame, 64-byte aligned.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn costs8<const B: usize, const N: usize>(c: &Ctx8<'_, B, N>, x: usize, y: usize, valid: &[u64; B]) -> [V; B] {
    let f = c.c.f;
    let b = _mm512_set1_epi64(f.bcen[y * f.w + x] as i64);
    let s = y % 8;
    // The aligned line holding descriptor (x, y): column x starts on a line (hs ≡ 0 mod 8).
    let line = f.tcen_t.as_ptr().wrapping_add(x * c.c.hs + y - s);
    let idx = c.k.gather[s];
    let mut out = [_mm512_setzero_si512(); B];
    for (i, o) in out.iter_mut().enumerate() {
        // SAFETY: lines y − s .. y − s + 64B + 8 < hs (`column_stride` leaves ≥ dp + 8 rows past
        // H), so the nine lines stay within column x; they are 64-byte aligned.
        let v = unsafe {
            let p = line.add(BLANES * i);
            let count = |l: usize| _mm512_popcnt_epi64(_mm512_xor_si512(_mm512_load_si512(p.add(8 * l).cast()), b));
            let pair = |l: usize| _mm512_or_si512(count(l), _mm512_slli_epi64::<8>(count(l + 1)));
            let (p0, p1, p2, p3, p4) = (pair(0), pair(2), pair(4), pair(6), count(8));
            let q0 = _mm512_permutex2var_epi8(p0, idx, p1);
            let q1 = _mm512_permutex2var_epi8(p1, idx, p2);
            let q2 = _mm512_permutex2var_epi8(p2, idx, p3);
            let q3 = _mm512_permutex2var_epi8(p3, idx, p4);
            let lo = _mm512_mask_blend_epi8(0x0000_0000_FFFF_0000, q0, q1);
            let hi = _mm512_mask_blend_epi8(0xFFFF_0000_0000_0000, q2, q3);
            _mm512_mask_blend_epi8(0xFFFF_FFFF_0000_0000, lo, hi)
        };
        *o = _mm512_mask_mov_epi8(c.k.max_cost, valid[i], v);
    }
    out
}

/// One SGM step with the previous pixel's `L` in memory at `prev` (lane 0; lanes −1 and `64B` must
/// be readable), in the order `C + sat(v − m)` (see the module docs). Writes `L` to `out`
/// (aligned; may be `prev`) and returns it with `min L` (over real lanes).
///
/// # Safety
/// `prev − 1 .. prev + 64B + 1` readable, `out .. out + 64B` writable and 64-byte aligned.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn step_mem8<const B: usize>(k: &Consts<B>, c: &[V; B], prev: *const u8, pmin: u8, p2: u8, out: *mut u8) -> ([V; B], u8) {
    let pm = splat8(pmin);
    let cap = splat8(pmin.saturating_add(p2));
    let mut acc = k.ones;
    let mut l = [_mm512_setzero_si512(); B];
    for i in 0..B {
        // SAFETY: within the ranges the caller guarantees.
        let (pc, pl, pr) = unsafe {
            let p = prev.add(BLANES * i);
            (_mm512_loadu_si512(p.cast()), _mm512_loadu_si512(p.sub(1).cast()), _mm512_loadu_si512(p.add(1).cast()))
        };
        let v = _mm512_min_epu8(
            _mm512_min_epu8(pc, _mm512_adds_epu8(pl, k.p1l[i])),
            _mm512_min_epu8(_mm512_adds_epu8(pr, k.p1r[i]), cap),
        );
        l[i] = _mm512_adds_epu8(c[i], _mm512_subs_epu8(v, pm));
        acc = _mm512_min_epu8(acc, if k.padded { _mm512_or_si512(l[i], k.pad[i]) } else { l[i] });
    }
    // Stores after every load: `out` may be `prev` (the vertical path is updated in place).
    for (i, &v) in l.iter().enumerate() {
        // SAFETY: as above.
        unsafe { _mm512_store_si512(out.add(BLANES * i).cast(), v) };
    }
    (l, hmin8(acc))
}

/// One SGM step with the previous `L` in registers and its minimum broadcast in `pm`; returns `L`
/// and its minimum broadcast.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
fn step_reg8<const B: usize>(k: &Consts<B>, c: &[V; B], prev: &[V; B], pm: V, p2: u8) -> ([V; B], V) {
    // Lane j of `down` is lane j − 1 (across chunks: 63 of the first table is the previous
    // chunk's last lane); of `up`, lane j + 1 (64 = the next chunk's first lane).
    let down: [u8; BLANES] = std::array::from_fn(|j| (63 + j) as u8);
    let up: [u8; BLANES] = std::array::from_fn(|j| (j + 1) as u8);
    // SAFETY: 64 bytes each.
    let (idx_down, idx_up) = unsafe { (_mm512_loadu_si512(down.as_ptr().cast()), _mm512_loadu_si512(up.as_ptr().cast())) };
    let cap = _mm512_adds_epu8(pm, splat8(p2));
    let mut acc = k.ones;
    let mut l = [_mm512_setzero_si512(); B];
    for i in 0..B {
        let pl = _mm512_permutex2var_epi8(prev[if i == 0 { 0 } else { i - 1 }], idx_down, prev[i]);
        let pr = _mm512_permutex2var_epi8(prev[i], idx_up, prev[if i + 1 < B { i + 1 } else { i }]);
        let v = _mm512_min_epu8(
            _mm512_min_epu8(prev[i], _mm512_adds_epu8(pl, k.p1l[i])),
            _mm512_min_epu8(_mm512_adds_epu8(pr, k.p1r[i]), cap),
        );
        l[i] = _mm512_adds_epu8(c[i], _mm512_subs_epu8(v, pm));
        acc = _mm512_min_epu8(acc, if k.padded { _mm512_or_si512(l[i], k.pad[i]) } else { l[i] });
    }
    (l, hmin8_v(acc))
}

/// # Safety
/// `p .. p + 64B` readable.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn load8<const B: usize>(p: *const u8) -> [V; B] {
    // SAFETY: the caller's range.
    std::array::from_fn(|i| unsafe { _mm512_loadu_si512(p.add(BLANES * i).cast()) })
}

/// # Safety
/// `p .. p + 64B` writable.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn store8<const B: usize>(p: *mut u8, v: &[V; B]) {
    for (i, &o) in v.iter().enumerate() {
        // SAFETY: the caller's range.
        unsafe { _mm512_storeu_si512(p.add(BLANES * i).cast(), o) };
    }
}

/// The `u16` sum of some paths' `u8` lanes, in natural order (`N = 2B` chunks of 32): even and odd
/// byte lanes are widened by a mask and a shift and summed apart, then interleaved (`vpermt2w`).
/// Each path is at most 255, so four of them fit `u16` with room to spare.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
fn widen_sum<const B: usize, const N: usize>(paths: &[&[V; B]]) -> [V; N] {
    let low = _mm512_set1_epi16(0xFF);
    // Natural lane k of the first half of a chunk is byte 2j + parity, j = k/2: u16 lane j of the
    // even (parity 0) or odd (32 + j) sum; of the second half, j = 16 + k/2.
    let first: [u16; LANES] = std::array::from_fn(|k| (k % 2 * 32 + k / 2) as u16);
    let second: [u16; LANES] = std::array::from_fn(|k| (k % 2 * 32 + 16 + k / 2) as u16);
    // SAFETY: 64 bytes each.
    let (i0, i1) = unsafe { (_mm512_loadu_si512(first.as_ptr().cast()), _mm512_loadu_si512(second.as_ptr().cast())) };
    let mut out = [_mm512_setzero_si512(); N];
    for i in 0..B {
        let mut even = _mm512_setzero_si512();
        let mut odd = _mm512_setzero_si512();
        for p in paths {
            even = _mm512_adds_epu16(even, _mm512_and_si512(p[i], low));
            odd = _mm512_adds_epu16(odd, _mm512_srli_epi16::<8>(p[i]));
        }
        out[2 * i] = _mm512_permutex2var_epi16(even, i0, odd);
        out[2 * i + 1] = _mm512_permutex2var_epi16(even, i1, odd);
    }
    out
}

/// `u8` lanes as `u16`, natural order.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
fn widen<const B: usize, const N: usize>(v: &[V; B]) -> [V; N] {
    let mut out = [_mm512_setzero_si512(); N];
    for i in 0..B {
        out[2 * i] = _mm512_cvtepu8_epi16(_mm512_castsi512_si256(v[i]));
        out[2 * i + 1] = _mm512_cvtepu8_epi16(_mm512_extracti64x4_epi64::<1>(v[i]));
    }
    out
}

/// The horizontal chain's state before the first recorded column (see `avx512::chain_start`).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn chain_start<const B: usize, const N: usize>(c: &Ctx8<'_, B, N>, y: usize, valid: &[u64; B]) -> ([V; B], V) {
    let f = c.c.f;
    let mut l = [_mm512_setzero_si512(); B];
    let mut m = _mm512_setzero_si512();
    let k = f.warmup;
    if k > 0 && k < f.w {
        let img = &f.img[y * f.w..(y + 1) * f.w];
        for j in 0..k {
            let x = if c.c.forward { f.w - k + j } else { k - 1 - j };
            let xq = if c.c.forward { (x + f.w - 1) % f.w } else { (x + 1) % f.w };
            // SAFETY: x < W, y < H.
            let cost = unsafe { costs8(c, x, y, valid) };
            (l, m) = step_reg8(&c.k, &cost, &l, m, f.lut[img[x].abs_diff(img[xq]) as usize] as u8);
        }
    }
    (l, m)
}

/// With a full warm-up lap, runs the recorded lap until it meets the warm-up lap (see
/// `avx512::second_lap`).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn second_lap<const B: usize, const N: usize>(c: &Ctx8<'_, B, N>, y: usize, cost: &[u8], hor: &mut [u8], mut l: [V; B], mut m: V) {
    let f = c.c.f;
    if f.warmup != f.w {
        return;
    }
    let (w, dp) = (f.w, f.dp);
    let img = &f.img[y * w..(y + 1) * w];
    for i in 0..w {
        let (x, xq) = col(c.c.forward, w, i);
        // SAFETY: pixel x's `dp` lanes are in bounds of both buffers.
        let cx: [V; B] = unsafe { load8(cost.as_ptr().add(x * dp)) };
        (l, m) = step_reg8(&c.k, &cx, &l, m, f.lut[img[x].abs_diff(img[xq]) as usize] as u8);
        let hp = hor[x * dp..(x + 1) * dp].as_mut_ptr();
        // SAFETY: as above.
        let old: [V; B] = unsafe { load8(hp) };
        let mut same = true;
        for j in 0..B {
            same &= _mm512_cmpneq_epu8_mask(old[j], l[j]) == 0;
        }
        if same {
            return;
        }
        // SAFETY: as above.
        unsafe { store8(hp, &l) };
    }
}

/// Costs and horizontal path of row `y`, serially (the first row of a sweep).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn row_prologue<const B: usize, const N: usize>(c: &Ctx8<'_, B, N>, y: usize, cost: &mut [u8], hor: &mut [u8]) {
    let f = c.c.f;
    let (w, dp) = (f.w, f.dp);
    let valid = byte_masks::<B>(f.d.min(f.h - y));
    // SAFETY: y < H.
    let (mut l, mut m) = unsafe { chain_start(c, y, &valid) };
    let img = &f.img[y * w..(y + 1) * w];
    for i in 0..w {
        let (x, xq) = col(c.c.forward, w, i);
        // SAFETY: x < W, y < H; pixel x's lanes are in bounds.
        unsafe {
            let cx = costs8(c, x, y, &valid);
            store8(cost.as_mut_ptr().add(x * dp), &cx);
            (l, m) = step_reg8(&c.k, &cx, &l, m, f.lut[img[x].abs_diff(img[xq]) as usize] as u8);
            store8(hor.as_mut_ptr().add(x * dp), &l);
        }
    }
    // SAFETY: as above.
    unsafe { second_lap(c, y, cost, hor, l, m) };
}

#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn sweep_n<const B: usize, const N: usize>(f: &Frame<'_>, st: &mut State, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    if rows.is_empty() {
        return;
    }
    assert_eq!(N, 2 * B);
    let (w, h, dp) = (f.w, f.h, f.dp);
    assert!(f.p1l.len() >= dp && f.p1r.len() >= dp && f.padmask.len() >= dp);
    // SAFETY: the tables have `dp = 64B` lanes (asserted).
    let k = unsafe {
        Consts::<B> {
            p1l: narrow_table(f.p1l),
            p1r: narrow_table(f.p1r),
            pad: narrow_table(f.padmask),
            max_cost: splat8(f.max_cost),
            ones: splat8(u8::MAX),
            padded: f.d < dp,
            // SAFETY: 64 bytes each.
            gather: std::array::from_fn(|s| _mm512_loadu_si512(gather_index(s).as_ptr().cast())),
        }
    };
    let c = Ctx8 { c: Ctx::<N>::new(f, forward), k };
    assert!(f.tcen_t.len() >= w * c.c.hs && f.bcen.len() >= w * h && f.img.len() >= w * h);
    assert_eq!(c.c.hs, column_stride(h, dp));
    assert!((f.tcen_t.as_ptr() as usize).is_multiple_of(64) && c.c.hs.is_multiple_of(8), "costs8 loads whole aligned lines");
    let finish = matches!(phase, Phase::Finish { .. });
    let vs = dp + LANES;
    if finish {
        st.vc.fit_fill(LANES + w * vs, u16::MAX);
        st.vd.fit_fill(LANES + w * vs, 0);
    }
    let nrows = rows.len();
    let y_at = |i: usize| if forward { rows.start + i } else { rows.end - 1 - i };
    // SAFETY: y < H; buffers sized by `start`.
    unsafe { row_prologue(&c, y_at(0), st.cost.as_mut_slice(), st.hor.as_mut_slice()) };
    for i in 0..nrows {
        let y = y_at(i);
        let next = (i + 1 < nrows).then(|| y_at(i + 1));
        // SAFETY: as above.
        unsafe { row(&c, st, y, next, rows.start, phase) };
    }
    if !finish {
        // The volume went out with non-temporal stores: make them visible before the other
        // sweep (another thread, after the join) reads them.
        _mm_sfence();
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

/// One row: the paths of row `y` (costs and horizontal path already in `st`), their sums stored or
/// finished, and — pipelined in the same loop — the costs and horizontal path of row `next` (see
/// `avx512::row`, which this follows line by line with `u8` paths).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn row<const B: usize, const N: usize>(c: &Ctx8<'_, B, N>, st: &mut State, y: usize, next: Option<usize>, r0: usize, phase: &mut Phase<'_>) {
    let f = c.c.f;
    let (w, h, dp) = (f.w, f.h, f.dp);
    let forward = c.c.forward;
    let State { cost, hor, paths, mins, scratch, vc, vd } = st;
    let costp = cost.as_mut_slice().as_mut_ptr();
    let horp = hor.as_mut_slice().as_mut_ptr();
    let pp: [*mut u8; 3] = {
        let [a, b, d] = paths;
        [a, b, d].map(|p| p.as_mut_slice().as_mut_ptr().wrapping_add(BLANES))
    };
    let [m0, m1, m2] = mins;
    let img = &f.img[y * w..(y + 1) * w];
    let py = if forward { y.checked_sub(1) } else { (y + 1 < h).then_some(y + 1) }.unwrap_or(y);
    let pimg = &f.img[py * w..(py + 1) * w];
    let n = f.d.min(h - y);
    let valid16 = valid_masks::<N>(n);
    // Penalties as `u8`: the selection rule guarantees every P2 ≤ 255 − max C.
    let p2 = |a: u8, b: u8| f.lut[a.abs_diff(b) as usize] as u8;

    // The "carried" diagonal (source column overwritten before it is read: two alternating
    // scratch slots) and the "ahead" one (seam column saved in slot 2), as in `avx512::row`.
    let (carry, ahead) = if forward { (1, 2) } else { (2, 1) };
    let (mc, ma): (&mut [u8], &mut [u8]) = if forward { (m1, m2) } else { (m2, m1) };
    let sl = slot(dp);
    let scr = scratch.as_mut_slice().as_mut_ptr().wrapping_add(BLANES);
    let (first, _) = col(forward, w, 0);
    let mut carry_min = 0u8;
    let ahead_min_seam;
    // SAFETY: pixel `first`'s lanes and scratch slot 2.
    unsafe {
        let v: [V; B] = load8(pp[ahead].add(first * dp));
        store8(scr.add(2 * sl), &v);
        ahead_min_seam = ma[first];
    }

    // The next row's horizontal chain, pipelined.
    let (nvalid, nimg) = match next {
        Some(yn) => (byte_masks::<B>(f.d.min(h - yn)), &f.img[yn * w..(yn + 1) * w]),
        None => ([0; B], img),
    };
    let (mut hl, mut hm) = match next {
        // SAFETY: yn < H.
        Some(yn) => unsafe { chain_start(c, yn, &nvalid) },
        None => ([_mm512_setzero_si512(); B], _mm512_setzero_si512()),
    };
    let (vcp, vdp) = (vc.as_mut_slice().as_mut_ptr(), vd.as_mut_slice().as_mut_ptr());
    let mut fscratch = FinishScratch::new();
    // Non-temporal stores for the volume where it is aligned (always, in `Sgm::compute`).
    let nt = matches!(phase, Phase::Store { vol } if (vol.as_ptr() as usize).is_multiple_of(64));
    for i in 0..w {
        let (x, xq) = col(forward, w, i);
        let xa = if forward { if x + 1 == w { 0 } else { x + 1 } } else if x == 0 { w - 1 } else { x - 1 };
        let o = x * dp;
        // This row's costs and horizontal path of column x, before the next row's replace them.
        // SAFETY: pixel x's lanes.
        let (cx, lh): ([V; B], [V; B]) = unsafe { (load8(costp.add(o)), load8(horp.add(o))) };
        if let Some(yn) = next {
            // The census columns are a page apart: no hardware prefetcher follows them.
            let ip = i + PREFETCH;
            let (xp, _) = col(forward, w, if ip >= w { ip - w } else { ip });
            let pf = f.tcen_t.as_ptr().wrapping_add(xp * c.c.hs + yn);
            for l in 0..=dp / 8 {
                _mm_prefetch::<_MM_HINT_T0>(pf.wrapping_add(8 * l).cast());
            }
            // SAFETY: x < W, yn < H, pixel x's lanes in bounds.
            unsafe {
                let cn = costs8(c, x, yn, &nvalid);
                store8(costp.add(o), &cn);
                (hl, hm) = step_reg8(&c.k, &cn, &hl, hm, p2(nimg[x], nimg[xq]));
                store8(horp.add(o), &hl);
            }
        }
        // SAFETY: pixel x's lanes; path rows and scratch slots have BLANES margins on both sides.
        let s: [V; N] = unsafe {
            let (l0, mv) = step_mem8(&c.k, &cx, pp[0].add(o), m0[x], p2(img[x], pimg[x]), pp[0].add(o));
            m0[x] = mv;
            if f.diag {
                // Carried diagonal: save column x's old values, then read the previous column's.
                let cur = i & 1;
                let old: [V; B] = load8(pp[carry].add(o));
                store8(scr.add(cur * sl), &old);
                let old_min = mc[x];
                let (src, smin) = if i == 0 { (pp[carry].add(xq * dp) as *const u8, mc[xq]) } else { (scr.add((cur ^ 1) * sl) as *const u8, carry_min) };
                carry_min = old_min;
                let (lc, mv) = step_mem8(&c.k, &cx, src, smin, p2(img[x], pimg[xq]), pp[carry].add(o));
                mc[x] = mv;
                // Ahead diagonal.
                let (src, amin) = if i + 1 == w { (scr.add(2 * sl) as *const u8, ahead_min_seam) } else { (pp[ahead].add(xa * dp) as *const u8, ma[xa]) };
                let (la, mv) = step_mem8(&c.k, &cx, src, amin, p2(img[x], pimg[xa]), pp[ahead].add(o));
                ma[x] = mv;
                widen_sum(&[&lh, &l0, &lc, &la])
            } else {
                widen_sum(&[&lh, &l0])
            }
        };
        let px = (y - r0) * w + x;
        match phase {
            Phase::Store { vol } => {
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
                prefetch_vol(vol, px, dp, forward);
                let src = &vol[px * dp..(px + 1) * dp];
                // SAFETY: `dp` lanes.
                let other: [V; N] = unsafe { load(src.as_ptr()) };
                let t = std::array::from_fn(|j| _mm512_adds_epu16(s[j], other[j]));
                let out = FinishOut { disp_int: &mut disp_int[..], raw: &mut raw[..], support: &mut support[..], top: &mut top[..] };
                // SAFETY: column x's lanes of the top winners (sized in `sweep_n`).
                unsafe { finish_pixel(&c.c, &t, &widen::<B, N>(&cx), &valid16, x, y, px, (vcp, vdp), &mut fscratch, out) };
            }
        }
    }
    if let Some(yn) = next {
        // SAFETY: yn < H; buffers sized by `start`.
        unsafe { second_lap(c, yn, cost.as_slice(), hor.as_mut_slice(), hl, hm) };
    }
}
