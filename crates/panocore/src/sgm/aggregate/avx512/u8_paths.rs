//! The AVX-512 sweeps of [`super::u16_paths`] with **`u8` path lanes**: one pixel's path costs are
//! `dp / 64` `zmm` of `u8` instead of `dp / 32` of `u16`, which halves the arithmetic of every
//! path step and the bytes of every per-row path buffer. The row schedule is the one both kernels
//! share ([`super::schedule`]: pipelined horizontal chain, early-stopping second lap,
//! in-place row buffers, top winners in registers); this module supplies its `u8` arithmetic
//! ([`schedule::Lanes`]), with the same results bit for bit. The 4-path sums, the volume and
//! winner-take-all stay `u16` (the finish of a pixel is [`super::vector::finish_pixel`]).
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
//! ([`SgmParams::path_costs_fit_u8`](crate::sgm::SgmParams::path_costs_fit_u8)). Padding lanes
//! (`d ≥ D`) may saturate; they never reach a real lane (the penalty tables) nor a minimum (the
//! padding mask), exactly as in [`super::u16_paths`].
//!
//! # Lane order
//! Costs are computed straight into `u8` natural order from aligned census lines (`vpopcntq`,
//! then `vpermt2b` gathers the counts: this needs AVX512_VBMI, checked at run time, see
//! [`aggregate::uses_u8_paths`](crate::sgm::aggregate::uses_u8_paths)). The sum of a sweep's paths
//! widens each path to `u16` as even and odd byte lanes (`and`, `shift`: no shuffle), adds them,
//! and interleaves the two sums back to natural order with two `vpermt2w` per 64 lanes.

use std::arch::x86_64::*;
use std::ops::Range;

use crate::sgm::kernel::{Frame, Phase};
use super::columns::column_stride;
use super::schedule::{self, SweepBuffers};
use super::vector::{LANES, SweepInputs, V};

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

/// Reusable buffers of one sweep with `u8` path lanes (see [`schedule::Buffers`]).
pub(crate) type Buffers = SweepBuffers<u8>;

/// Runs one sweep (see [`aggregate::sweep`](crate::sgm::aggregate::sweep)).
///
/// # Safety
/// The CPU must support [`super::simd::Isa::Avx512`] and AVX512_VBMI ([`detected`]);
/// `supports(f.dp)`; every path cost fits `u8` (`f.max_cost + max(f.lut) ≤ 255`); `f.top_census_cols` is
/// laid out by `avx512::columns`; `st` was `start`ed for this frame.
pub(crate) unsafe fn sweep(f: &Frame<'_>, st: &mut Buffers, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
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

/// Everything of one sweep that the row kernels read: the `u16` kernel's inputs ([`SweepInputs`]) of the `N = 2B` `u16`
/// chunks (frame, direction, census stride; the finish) and the `u8` constants.
struct SweepInputsU8<'a, const B: usize, const N: usize> {
    c: SweepInputs<'a, N>,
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
/// `x < W`, `y < H`, and `f.top_census_cols` holds `avx512::columns` for this frame, 64-byte aligned.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn costs8<const B: usize, const N: usize>(c: &SweepInputsU8<'_, B, N>, x: usize, y: usize, valid: &[u64; B]) -> [V; B] {
    let f = c.c.f;
    let b = _mm512_set1_epi64(f.bcen[y * f.w + x] as i64);
    let s = y % 8;
    // The aligned line holding descriptor (x, y): column x starts on a line (hs ≡ 0 mod 8).
    let line = f.top_census_cols.as_ptr().wrapping_add(x * c.c.hs + y - s);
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

/// Whether `a` and `b` hold the same lanes.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
fn same8<const B: usize>(a: &[V; B], b: &[V; B]) -> bool {
    let mut same = true;
    for j in 0..B {
        same &= _mm512_cmpneq_epu8_mask(a[j], b[j]) == 0;
    }
    same
}

/// The `u8` lanes' arithmetic for the shared row schedule.
impl<const B: usize, const N: usize> schedule::Lanes<N> for SweepInputsU8<'_, B, N> {
    type E = u8;
    type P = [V; B];
    type M = [u64; B];

    #[inline(always)]
    fn ctx(&self) -> &SweepInputs<'_, N> {
        &self.c
    }
    #[inline(always)]
    fn masks(n: usize) -> [u64; B] {
        byte_masks(n)
    }
    #[inline(always)]
    fn none() -> [u64; B] {
        [0; B]
    }
    #[inline(always)]
    unsafe fn zero() -> [V; B] {
        // SAFETY: the trait's contract (the kernel's features).
        [unsafe { _mm512_setzero_si512() }; B]
    }
    #[inline(always)]
    unsafe fn costs(&self, x: usize, y: usize, valid: &[u64; B]) -> [V; B] {
        // SAFETY: the trait's contract and the caller's pixel.
        unsafe { costs8(self, x, y, valid) }
    }
    #[inline(always)]
    unsafe fn load(p: *const u8) -> [V; B] {
        // SAFETY: as above.
        unsafe { load8(p) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut u8, v: &[V; B]) {
        // SAFETY: as above.
        unsafe { store8(p, v) }
    }
    #[inline(always)]
    unsafe fn load_costs(p: *const u8) -> [V; B] {
        // SAFETY: as above (costs are kept as the `u8` lanes themselves).
        unsafe { load8(p) }
    }
    #[inline(always)]
    unsafe fn store_costs(p: *mut u8, c: &[V; B]) {
        // SAFETY: as above.
        unsafe { store8(p, c) }
    }
    #[inline(always)]
    unsafe fn step_reg(&self, c: &[V; B], prev: &[V; B], pm: V, p2: u16) -> ([V; B], V) {
        // SAFETY: as above. P2 ≤ 255 − max C: the selection rule (`SgmParams::path_costs_fit_u8`).
        unsafe { step_reg8(&self.k, c, prev, pm, p2 as u8) }
    }
    #[inline(always)]
    unsafe fn step_mem(&self, c: &[V; B], prev: *const u8, pmin: u8, p2: u16, out: *mut u8) -> ([V; B], u8) {
        // SAFETY: as above.
        unsafe { step_mem8(&self.k, c, prev, pmin, p2 as u8, out) }
    }
    #[inline(always)]
    unsafe fn same(a: &[V; B], b: &[V; B]) -> bool {
        // SAFETY: as above.
        unsafe { same8(a, b) }
    }
    #[inline(always)]
    unsafe fn sum(paths: &[&[V; B]]) -> [V; N] {
        // SAFETY: as above.
        unsafe { widen_sum(paths) }
    }
    #[inline(always)]
    unsafe fn widen(c: &[V; B]) -> [V; N] {
        // SAFETY: as above.
        unsafe { widen(c) }
    }
    #[inline(always)]
    unsafe fn row(&self, st: &mut Buffers, y: usize, next: Option<usize>, r0: usize, phase: &mut Phase<'_>) {
        // SAFETY: as above.
        unsafe { row_n(self, st, y, next, r0, phase) }
    }
}

/// One row of the shared schedule with `u8` lanes (see [`schedule::Lanes::row`]).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn row_n<const B: usize, const N: usize>(c: &SweepInputsU8<'_, B, N>, st: &mut Buffers, y: usize, next: Option<usize>, r0: usize, phase: &mut Phase<'_>) {
    // SAFETY: this function's features; the caller's row and state.
    unsafe { schedule::row(c, st, y, next, r0, phase) }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx512vbmi,popcnt,bmi1,bmi2,avx2")]
unsafe fn sweep_n<const B: usize, const N: usize>(f: &Frame<'_>, st: &mut Buffers, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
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
    let c = SweepInputsU8 { c: SweepInputs::<N>::new(f, forward), k };
    assert!(f.top_census_cols.len() >= w * c.c.hs && f.bcen.len() >= w * h && f.img.len() >= w * h);
    assert_eq!(c.c.hs, column_stride(h, dp));
    assert!((f.top_census_cols.as_ptr() as usize).is_multiple_of(64) && c.c.hs.is_multiple_of(8), "costs8 loads whole aligned lines");
    // SAFETY: this function's features; the caller's frame and state.
    unsafe { schedule::sweep(&c, st, rows, forward, phase) };
}
