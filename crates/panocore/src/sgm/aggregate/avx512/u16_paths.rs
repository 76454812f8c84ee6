//! The AVX-512 sweeps with **`u16` path lanes** (any P2): the lane arithmetic
//! ([`schedule::Lanes`]) for the shared row schedule.

use std::arch::x86_64::*;
use std::ops::Range;

use crate::sgm::kernel::{Frame, Phase};
use super::schedule::{self, SweepBuffers};
use super::vector::{Consts, LANES, MAX_CHUNKS, SweepInputs, V, adds, hmin, hmin_v, load, splat, store, valid_masks};

/// Reusable buffers of one sweep with `u16` path lanes.
pub(crate) type Buffers = SweepBuffers<u16>;

/// Whether the kernel handles `dp` lanes.
pub(crate) fn supports(dp: usize) -> bool {
    dp % LANES == 0 && (1..=MAX_CHUNKS).contains(&(dp / LANES))
}

/// Runs one sweep (see [`aggregate::sweep`](crate::sgm::aggregate::sweep)).
///
/// # Safety
/// The CPU must support AVX-512 F/BW/VL/VPOPCNTDQ, BMI1/2 and POPCNT ([`Isa::Avx512`](crate::sgm::simd::Isa::Avx512));
/// `supports(f.dp)`; `f.top_census_cols` is the top census laid out by [`columns`](super::columns::columns); `st` was `start`ed for
/// this frame.
pub(crate) unsafe fn sweep(f: &Frame<'_>, st: &mut Buffers, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    // SAFETY (all arms): the caller guarantees the features and the frame.
    unsafe {
        match f.dp / LANES {
            1 => sweep_n::<1>(f, st, rows, forward, phase),
            2 => sweep_n::<2>(f, st, rows, forward, phase),
            3 => sweep_n::<3>(f, st, rows, forward, phase),
            4 => sweep_n::<4>(f, st, rows, forward, phase),
            5 => sweep_n::<5>(f, st, rows, forward, phase),
            6 => sweep_n::<6>(f, st, rows, forward, phase),
            7 => sweep_n::<7>(f, st, rows, forward, phase),
            8 => sweep_n::<8>(f, st, rows, forward, phase),
            _ => unreachable!("supports(dp)"),
        }
    }
}

/// The candidates' costs of bottom pixel `(x, y)`: Hamming distances to top `(x, y + d)`;
/// `max_cost` for `d ≥ min(D, H − y)`. `valid[i]` = [`lanes_below`]`(min(D, H − y), i)`.
///
/// Per chunk: four 8-descriptor loads, XOR, `vpopcntq` (counts in `u64` lanes), then two
/// `vpermt2w` gather the low words of two loads each into one half of the chunk.
///
/// # Safety
/// `x < W`, `y < H`, and `f.top_census_cols` holds [`columns`](super::columns::columns) for this frame.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
unsafe fn costs<const N: usize>(c: &SweepInputs<'_, N>, x: usize, y: usize, valid: &[u32; N]) -> [V; N] {
    let f = c.f;
    let b = _mm512_set1_epi64(f.bcen[y * f.w + x] as i64);
    let col = f.top_census_cols.as_ptr().wrapping_add(x * c.hs + y);
    let idx = _mm512_set_epi16(60, 56, 52, 48, 44, 40, 36, 32, 28, 24, 20, 16, 12, 8, 4, 0, 60, 56, 52, 48, 44, 40, 36, 32, 28, 24, 20, 16, 12, 8, 4, 0);
    let mut out = [_mm512_setzero_si512(); N];
    for (i, o) in out.iter_mut().enumerate() {
        // SAFETY: y + 32N ≤ hs: the window stays within column x.
        let v = unsafe {
            let p = col.add(LANES * i);
            let lo = _mm512_permutex2var_epi16(hamming(p, b), idx, hamming(p.add(8), b));
            let hi = _mm512_permutex2var_epi16(hamming(p.add(16), b), idx, hamming(p.add(24), b));
            _mm512_mask_blend_epi16(0xFFFF_0000, lo, hi)
        };
        *o = _mm512_mask_mov_epi16(c.k.max_cost, valid[i], v);
    }
    out
}

/// Popcounts of `b ^ p[0..8]`, one per `u64` lane.
///
/// # Safety
/// `p .. p + 8` readable.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
unsafe fn hamming(p: *const u64, b: V) -> V {
    // SAFETY: the caller's range.
    _mm512_popcnt_epi64(_mm512_xor_si512(unsafe { _mm512_loadu_si512(p.cast()) }, b))
}

/// One SGM step with the previous pixel's `L` in memory at `prev` (lane 0; lanes −1 and `32N` must
/// be readable). Writes `L` to `out` (aligned; may be `prev`) and returns it with `min L` (over
/// real lanes).
///
/// # Safety
/// `prev − 1 .. prev + 32N + 1` readable, `out .. out + 32N` writable and 64-byte aligned.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
unsafe fn step_mem<const N: usize>(k: &Consts<N>, c: &[V; N], prev: *const u16, pmin: u16, p2: u16, out: *mut u16) -> ([V; N], u16) {
    let pm = splat(pmin);
    let cap = splat(pmin.saturating_add(p2));
    let mut acc = k.ones;
    let mut l = [_mm512_setzero_si512(); N];
    for i in 0..N {
        // SAFETY: within the ranges the caller guarantees.
        let (pc, pl, pr) = unsafe {
            let p = prev.add(LANES * i);
            (_mm512_loadu_si512(p.cast()), _mm512_loadu_si512(p.sub(1).cast()), _mm512_loadu_si512(p.add(1).cast()))
        };
        let v = _mm512_min_epu16(
            _mm512_min_epu16(pc, _mm512_adds_epu16(pl, k.p1l[i])),
            _mm512_min_epu16(_mm512_adds_epu16(pr, k.p1r[i]), cap),
        );
        l[i] = _mm512_subs_epu16(_mm512_adds_epu16(c[i], v), pm);
        acc = _mm512_min_epu16(acc, if k.padded { _mm512_or_si512(l[i], k.pad[i]) } else { l[i] });
    }
    // Stores after every load: `out` may be `prev` (the vertical path is updated in place).
    for (i, &v) in l.iter().enumerate() {
        // SAFETY: as above.
        unsafe { _mm512_store_si512(out.add(LANES * i).cast(), v) };
    }
    (l, hmin(acc))
}

/// One SGM step with the previous `L` in registers and its minimum broadcast in `pm`; returns `L`
/// and its minimum broadcast.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
fn step_reg<const N: usize>(k: &Consts<N>, c: &[V; N], prev: &[V; N], pm: V, p2: u16) -> ([V; N], V) {
    // Lane j of `down` is lane j − 1 (across chunks); of `up`, lane j + 1.
    let idx_down = _mm512_set_epi16(
        62, 61, 60, 59, 58, 57, 56, 55, 54, 53, 52, 51, 50, 49, 48, 47, 46, 45, 44, 43, 42, 41, 40, 39, 38, 37, 36, 35, 34, 33, 32, 31,
    );
    let idx_up = _mm512_set_epi16(32, 31, 30, 29, 28, 27, 26, 25, 24, 23, 22, 21, 20, 19, 18, 17, 16, 15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1);
    let cap = _mm512_adds_epu16(pm, splat(p2));
    let mut acc = k.ones;
    let mut l = [_mm512_setzero_si512(); N];
    for i in 0..N {
        let pl = _mm512_permutex2var_epi16(prev[if i == 0 { 0 } else { i - 1 }], idx_down, prev[i]);
        let pr = _mm512_permutex2var_epi16(prev[i], idx_up, prev[if i + 1 < N { i + 1 } else { i }]);
        let v = _mm512_min_epu16(
            _mm512_min_epu16(prev[i], _mm512_adds_epu16(pl, k.p1l[i])),
            _mm512_min_epu16(_mm512_adds_epu16(pr, k.p1r[i]), cap),
        );
        l[i] = _mm512_subs_epu16(_mm512_adds_epu16(c[i], v), pm);
        acc = _mm512_min_epu16(acc, if k.padded { _mm512_or_si512(l[i], k.pad[i]) } else { l[i] });
    }
    (l, hmin_v(acc))
}

/// Stores `N` chunks of costs (each ≤ 64) as `dp` bytes: pairs of chunks packed by `vpackuswb`
/// (which interleaves them per 128-bit lane, undone by [`load_costs`]), an odd last one narrowed.
///
/// # Safety
/// `p .. p + 32N` writable.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
unsafe fn store_costs<const N: usize>(p: *mut u8, c: &[V; N]) {
    let mut i = 0;
    while i + 1 < N {
        // SAFETY: the caller's range.
        unsafe { _mm512_storeu_si512(p.add(LANES * i).cast(), _mm512_packus_epi16(c[i], c[i + 1])) };
        i += 2;
    }
    if i < N {
        // SAFETY: the caller's range.
        unsafe { _mm256_storeu_si256(p.add(LANES * i).cast(), _mm512_cvtepi16_epi8(c[i])) };
    }
}

/// # Safety
/// `p .. p + 32N` readable, written by [`store_costs`].
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
unsafe fn load_costs<const N: usize>(p: *const u8) -> [V; N] {
    let mut out = [_mm512_setzero_si512(); N];
    let z = _mm512_setzero_si512();
    let mut i = 0;
    while i + 1 < N {
        // SAFETY: the caller's range.
        let v = unsafe { _mm512_loadu_si512(p.add(LANES * i).cast()) };
        out[i] = _mm512_unpacklo_epi8(v, z);
        out[i + 1] = _mm512_unpackhi_epi8(v, z);
        i += 2;
    }
    if i < N {
        // SAFETY: the caller's range.
        out[i] = _mm512_cvtepu8_epi16(unsafe { _mm256_loadu_si256(p.add(LANES * i).cast()) });
    }
    out
}

/// Whether `a` and `b` hold the same lanes.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
fn same<const N: usize>(a: &[V; N], b: &[V; N]) -> bool {
    let mut same = true;
    for j in 0..N {
        same &= _mm512_cmpneq_epu16_mask(a[j], b[j]) == 0;
    }
    same
}

/// The `u16` lanes' arithmetic for the shared row schedule.
impl<const N: usize> schedule::Lanes<N> for SweepInputs<'_, N> {
    type E = u16;
    type P = [V; N];
    type M = [u32; N];

    #[inline(always)]
    fn ctx(&self) -> &SweepInputs<'_, N> {
        self
    }
    #[inline(always)]
    fn masks(n: usize) -> [u32; N] {
        valid_masks(n)
    }
    #[inline(always)]
    fn none() -> [u32; N] {
        [0; N]
    }
    #[inline(always)]
    unsafe fn zero() -> [V; N] {
        // SAFETY: the trait's contract (the kernel's features).
        [unsafe { _mm512_setzero_si512() }; N]
    }
    #[inline(always)]
    unsafe fn costs(&self, x: usize, y: usize, valid: &[u32; N]) -> [V; N] {
        // SAFETY: the trait's contract and the caller's pixel.
        unsafe { costs(self, x, y, valid) }
    }
    #[inline(always)]
    unsafe fn load(p: *const u16) -> [V; N] {
        // SAFETY: as above.
        unsafe { load(p) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut u16, v: &[V; N]) {
        // SAFETY: as above.
        unsafe { store(p, v) }
    }
    #[inline(always)]
    unsafe fn load_costs(p: *const u8) -> [V; N] {
        // SAFETY: as above.
        unsafe { load_costs(p) }
    }
    #[inline(always)]
    unsafe fn store_costs(p: *mut u8, c: &[V; N]) {
        // SAFETY: as above.
        unsafe { store_costs(p, c) }
    }
    #[inline(always)]
    unsafe fn step_reg(&self, c: &[V; N], prev: &[V; N], pm: V, p2: u16) -> ([V; N], V) {
        // SAFETY: as above.
        unsafe { step_reg(&self.k, c, prev, pm, p2) }
    }
    #[inline(always)]
    unsafe fn step_mem(&self, c: &[V; N], prev: *const u16, pmin: u16, p2: u16, out: *mut u16) -> ([V; N], u16) {
        // SAFETY: as above.
        unsafe { step_mem(&self.k, c, prev, pmin, p2, out) }
    }
    #[inline(always)]
    unsafe fn same(a: &[V; N], b: &[V; N]) -> bool {
        // SAFETY: as above.
        unsafe { same(a, b) }
    }
    #[inline(always)]
    unsafe fn sum(paths: &[&[V; N]]) -> [V; N] {
        // SAFETY: as above.
        unsafe {
            match paths {
                [a, b] => adds(a, b),
                [a, b, c, d] => adds(&adds(a, b), &adds(c, d)),
                _ => unreachable!("a sweep has 2 or 4 paths"),
            }
        }
    }
    #[inline(always)]
    unsafe fn widen(c: &[V; N]) -> [V; N] {
        *c
    }
    #[inline(always)]
    unsafe fn row(&self, st: &mut Buffers, y: usize, next: Option<usize>, r0: usize, phase: &mut Phase<'_>) {
        // SAFETY: as above.
        unsafe { row_n(self, st, y, next, r0, phase) }
    }
}

/// One row of the shared schedule with `u16` lanes (see [`schedule::Lanes::row`]).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
unsafe fn row_n<const N: usize>(c: &SweepInputs<'_, N>, st: &mut Buffers, y: usize, next: Option<usize>, r0: usize, phase: &mut Phase<'_>) {
    // SAFETY: this function's features; the caller's row and state.
    unsafe { schedule::row(c, st, y, next, r0, phase) }
}

/// One sweep of `N` chunks: the constants, then the shared schedule with `u16` lanes.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
unsafe fn sweep_n<const N: usize>(f: &Frame<'_>, st: &mut Buffers, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    if rows.is_empty() {
        return;
    }
    let c = SweepInputs::<N>::new(f, forward);
    // SAFETY: this function's features; the caller's frame and state.
    unsafe { schedule::sweep(&c, st, rows, forward, phase) };
}
