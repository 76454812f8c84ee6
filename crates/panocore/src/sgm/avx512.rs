//! The sweeps of [`super::aggregate`] written with AVX-512 intrinsics (F + BW + VPOPCNTDQ), for
//! `dp = 32·N` lanes per pixel with `N ≤ 8` (D ≤ 256), with `u16` path lanes. Same schedule, same
//! arithmetic, same results bit for bit; only the way each row is computed differs. The row
//! schedule itself is shared with the `u8`-lane kernel ([`super::avx512_u8`]) in
//! [`super::avx512_schedule`]; this module holds the census layout, the `u16` arithmetic
//! ([`avx512_schedule::Lanes`]) and the per-pixel finish both kernels use:
//!
//! * **costs in registers**: the top census is stored column-major with a padded stride
//!   ([`columns`]), so the candidates of one pixel are contiguous: per chunk of 32, four
//!   8-descriptor loads, XOR with the bottom descriptor, `vpopcntq`, and two `vpermt2w` + a blend
//!   give the 32 `u16` costs in natural order;
//! * **one pixel = `N` `zmm`** per path: the vertical and diagonal paths read the previous row with
//!   unaligned loads at lane offsets −1/0/+1; the horizontal path keeps its state in registers and
//!   shifts it by one lane with `vpermt2w`; `min L` of a path is a `vpminuw` tree plus
//!   `vphminposuw`;
//! * **horizontal paths software-pipelined**: while row `y` is aggregated, the horizontal chain of
//!   the next row (and its costs) is computed in the same loop, so that the chain's latency hides
//!   behind independent work. With the default full warm-up lap (K = W), that pipelined pass is the
//!   warm-up lap; the recorded lap then only runs until its state equals the warm-up lap's at the
//!   same column (from there on the two laps are identical, the step being a function of the
//!   state and the column), typically a few dozen columns instead of W;
//! * **the volume around the caches**: phase 1 writes its 4-path sums with non-temporal stores
//!   (read back only in phase 2, long after), so they neither evict the rows' working set from L2
//!   nor cost a read-for-ownership per line; phase 2 prefetches them a few pixels ahead;
//! * **winner-take-all and the top winners in registers**: the best cost is a `vpminuw` tree, its
//!   first lane a compare mask + `tzcnt`; the top image's running winner of each column is a
//!   vector of `D` (cost, bottom row) pairs shifted by one lane per row (the candidate `d` of
//!   bottom row `y` belongs to top row `y + d`), updated with one compare and two selects.

use std::arch::x86_64::*;
use std::ops::Range;

use super::kernel::{Frame, Phase};
use super::avx512_schedule;

type V = __m512i;

/// Lanes of one chunk.
pub(crate) const LANES: usize = 32;
/// How many columns ahead the census window is prefetched.
pub(super) const PREFETCH: usize = 6;
/// The largest number of chunks per pixel the kernel is instantiated for.
pub(crate) const MAX_CHUNKS: usize = 8;

/// Column stride of [`columns`] for an image `h` rows high and `dp` lanes: room for the
/// window `y .. y + dp` of every row, rounded to whole cache lines, and an odd number of lines so
/// that consecutive columns do not alias in the caches (a power-of-two stride would).
pub(crate) fn column_stride(h: usize, dp: usize) -> usize {
    let lines = (h + dp).div_ceil(8) + 1;
    8 * (lines | 1)
}

/// The row-major top census `src` (`w × h`) column-major: `out[x·hs + y] = src[y·w + x]`, zero for
/// `y ≥ h`, `hs = column_stride(h, dp)`. One pixel's `D` candidates are then contiguous.
///
/// Each task owns 8 columns; with AVX-512 F (detected here) it moves 8 × 8 blocks through
/// registers (8 row loads, an in-register transpose, 8 column stores), else one `u64` at a time.
pub(crate) fn columns(pool: &rayon::ThreadPool, src: &[u64], w: usize, h: usize, dp: usize, out: &mut [u64]) {
    use rayon::prelude::*;
    const COLS: usize = 8;
    let hs = column_stride(h, dp);
    let simd = is_x86_feature_detected!("avx512f");
    assert!(src.len() >= w * h && out.len() >= w * hs);
    pool.install(|| {
        out[..w * hs].par_chunks_mut(hs * COLS).enumerate().for_each(|(chunk, cols)| {
            let x0 = chunk * COLS;
            let n = cols.len() / hs;
            let mut y0 = 0;
            if simd && n == COLS {
                while y0 + 8 <= h {
                    // SAFETY: AVX-512 F detected; rows y0 .. y0 + 8 of columns x0 .. x0 + 8 are
                    // within `src` (x0 + 8 ≤ w, y0 + 8 ≤ h) and rows y0 .. y0 + 8 of the 8
                    // columns within `cols` (y0 + 8 ≤ h < hs).
                    unsafe { transpose_block(src.as_ptr().add(y0 * w + x0), w, cols.as_mut_ptr().add(y0), hs) };
                    y0 += 8;
                }
            }
            for y in y0..h {
                let row = &src[y * w + x0..y * w + x0 + n];
                for (i, &v) in row.iter().enumerate() {
                    cols[i * hs + y] = v;
                }
            }
            for i in 0..n {
                cols[i * hs + h..(i + 1) * hs].fill(0);
            }
        })
    });
}

/// `out[c·stride + r] = src[r·w + c]` for an 8 × 8 block: after `vpunpck{l,h}qdq` of row pairs,
/// column `2l + e` is lane `l` of registers `e`, `2 + e`, `4 + e`, `6 + e` ([`lanes4x4`]).
///
/// # Safety
/// AVX-512 F; `src + r·w .. + 8` readable and `out + c·stride .. + 8` writable for `r, c < 8`.
#[target_feature(enable = "avx512f")]
unsafe fn transpose_block(src: *const u64, w: usize, out: *mut u64, stride: usize) {
    // SAFETY: the caller's ranges.
    let r: [V; 8] = std::array::from_fn(|i| unsafe { _mm512_loadu_si512(src.add(i * w).cast()) });
    let t: [V; 8] = std::array::from_fn(|i| {
        let (a, b) = (r[2 * (i / 2)], r[2 * (i / 2) + 1]);
        if i % 2 == 0 { _mm512_unpacklo_epi64(a, b) } else { _mm512_unpackhi_epi64(a, b) }
    });
    // t[2p + e], lane l: rows 2p, 2p + 1 of column 2l + e.
    for e in 0..2 {
        let cols = lanes4x4([t[e], t[2 + e], t[4 + e], t[6 + e]]);
        for (l, &v) in cols.iter().enumerate() {
            // SAFETY: column 2l + e, rows 0 .. 8.
            unsafe { _mm512_storeu_si512(out.add((2 * l + e) * stride).cast(), v) };
        }
    }
}

/// How many pixels ahead phase 2 prefetches the other sweep's stored sums.
const VOL_PREFETCH: usize = 24;

/// Prefetches the stored 4-path sums [`VOL_PREFETCH`] pixels ahead of `px` in the sweep's order
/// (`forward`: ascending addresses, else descending). The volume streams from memory once, and
/// measured without this the read of it took about a third of phase 2.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
pub(super) fn prefetch_vol(vol: &[u16], px: usize, dp: usize, forward: bool) {
    let ahead = if forward { px.wrapping_add(VOL_PREFETCH) } else { px.wrapping_sub(VOL_PREFETCH) };
    // Prefetches never fault: past either end of the volume they are merely wasted.
    let p = vol.as_ptr().wrapping_add(ahead.wrapping_mul(dp));
    for l in 0..dp / LANES {
        _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(LANES * l).cast());
    }
}

/// A 4 × 4 transpose of 128-bit lanes: lane `k` of result `l` is lane `l` of `q[k]`.
#[inline]
#[target_feature(enable = "avx512f")]
pub(super) fn lanes4x4(q: [V; 4]) -> [V; 4] {
    let t0 = _mm512_shuffle_i64x2::<0b01_00_01_00>(q[0], q[1]);
    let t1 = _mm512_shuffle_i64x2::<0b11_10_11_10>(q[0], q[1]);
    let t2 = _mm512_shuffle_i64x2::<0b01_00_01_00>(q[2], q[3]);
    let t3 = _mm512_shuffle_i64x2::<0b11_10_11_10>(q[2], q[3]);
    [
        _mm512_shuffle_i64x2::<0b10_00_10_00>(t0, t2),
        _mm512_shuffle_i64x2::<0b11_01_11_01>(t0, t2),
        _mm512_shuffle_i64x2::<0b10_00_10_00>(t1, t3),
        _mm512_shuffle_i64x2::<0b11_01_11_01>(t1, t3),
    ]
}

/// Reusable buffers of one sweep with `u16` path lanes (see [`avx512_schedule::State`]).
pub(crate) type State = avx512_schedule::State<u16>;

/// Whether the kernel handles `dp` lanes.
pub(crate) fn supports(dp: usize) -> bool {
    dp % LANES == 0 && (1..=MAX_CHUNKS).contains(&(dp / LANES))
}

/// Runs one sweep (see [`super::aggregate::sweep`]).
///
/// # Safety
/// The CPU must support AVX-512 F/BW/VL/VPOPCNTDQ, BMI1/2 and POPCNT ([`super::simd::Isa::Avx512`]);
/// `supports(f.dp)`; `f.tcen_t` is the top census laid out by [`columns`]; `st` was `start`ed for
/// this frame.
pub(crate) unsafe fn sweep(f: &Frame<'_>, st: &mut State, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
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

/// Lane-constant vectors of one frame.
#[derive(Clone, Copy)]
pub(super) struct Consts<const N: usize> {
    p1l: [V; N],
    p1r: [V; N],
    pad: [V; N],
    max_cost: V,
    ones: V,
    /// `32i + l` in byte lane `l` of chunk `i`.
    iota: [__m256i; N],
    /// Whether `D < dp` (padding lanes to keep out of the minima).
    padded: bool,
}

/// Everything of one sweep that the row kernels read.
pub(super) struct Ctx<'a, const N: usize> {
    pub f: &'a Frame<'a>,
    pub k: Consts<N>,
    pub forward: bool,
    /// Column stride of `f.tcen_t`.
    pub hs: usize,
}

impl<'a, const N: usize> Ctx<'a, N> {
    /// The constants of a sweep over frame `f` (`f.dp = 32·N`).
    #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
    pub(super) fn new(f: &'a Frame<'a>, forward: bool) -> Self {
        let dp = f.dp;
        assert_eq!(dp, LANES * N);
        let ld = |s: &[u16]| -> [V; N] {
            // SAFETY: the tables have `dp = 32N` lanes.
            assert!(s.len() >= dp);
            unsafe { load(s.as_ptr()) }
        };
        let iota = std::array::from_fn(|i| {
            let b: [u8; LANES] = std::array::from_fn(|l| (LANES * i + l) as u8);
            // SAFETY: 32 bytes.
            unsafe { _mm256_loadu_si256(b.as_ptr().cast()) }
        });
        let k = Consts {
            p1l: ld(f.p1l),
            p1r: ld(f.p1r),
            pad: ld(f.padmask),
            max_cost: splat(f.max_cost as u16),
            ones: splat(u16::MAX),
            iota,
            padded: f.d < dp,
        };
        Ctx { f, k, forward, hs: column_stride(f.h, dp) }
    }
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
fn hmin(a: V) -> u16 {
    let y = _mm256_min_epu16(_mm512_castsi512_si256(a), _mm512_extracti64x4_epi64::<1>(a));
    let x = _mm_min_epu16(_mm256_castsi256_si128(y), _mm256_extracti128_si256::<1>(y));
    _mm_extract_epi16::<0>(_mm_minpos_epu16(x)) as u16
}

/// `min` of all lanes, broadcast to every lane.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
fn hmin_v(a: V) -> V {
    let y = _mm256_min_epu16(_mm512_castsi512_si256(a), _mm512_extracti64x4_epi64::<1>(a));
    let x = _mm_min_epu16(_mm256_castsi256_si128(y), _mm256_extracti128_si256::<1>(y));
    _mm512_broadcastw_epi16(_mm_minpos_epu16(x))
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
fn splat(v: u16) -> V {
    _mm512_set1_epi16(v as i16)
}

/// Lanes `l` of chunk `i` with `32i + l < n`.
#[inline(always)]
fn lanes_below(n: usize, i: usize) -> u32 {
    let k = n.saturating_sub(i * LANES).min(LANES);
    if k == LANES { u32::MAX } else { (1u32 << k) - 1 }
}

/// The candidates' costs of bottom pixel `(x, y)`: Hamming distances to top `(x, y + d)`;
/// `max_cost` for `d ≥ min(D, H − y)`. `valid[i]` = [`lanes_below`]`(min(D, H − y), i)`.
///
/// Per chunk: four 8-descriptor loads, XOR, `vpopcntq` (counts in `u64` lanes), then two
/// `vpermt2w` gather the low words of two loads each into one half of the chunk.
///
/// # Safety
/// `x < W`, `y < H`, and `f.tcen_t` holds [`columns`] for this frame.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
unsafe fn costs<const N: usize>(c: &Ctx<'_, N>, x: usize, y: usize, valid: &[u32; N]) -> [V; N] {
    let f = c.f;
    let b = _mm512_set1_epi64(f.bcen[y * f.w + x] as i64);
    let col = f.tcen_t.as_ptr().wrapping_add(x * c.hs + y);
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

/// # Safety
/// `p .. p + 32N` readable.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
pub(super) unsafe fn load<const N: usize>(p: *const u16) -> [V; N] {
    let mut out = [_mm512_setzero_si512(); N];
    for (i, o) in out.iter_mut().enumerate() {
        // SAFETY: the caller's range.
        *o = unsafe { _mm512_loadu_si512(p.add(LANES * i).cast()) };
    }
    out
}

/// # Safety
/// `p .. p + 32N` writable.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
pub(super) unsafe fn store<const N: usize>(p: *mut u16, v: &[V; N]) {
    for (i, &o) in v.iter().enumerate() {
        // SAFETY: the caller's range.
        unsafe { _mm512_storeu_si512(p.add(LANES * i).cast(), o) };
    }
}

/// Stores `N` chunks of `u16` with non-temporal stores: the volume is read only in the other phase,
/// long after, so writing it around the caches keeps the rows' working set in L2 (and saves the
/// read-for-ownership of every line).
///
/// # Safety
/// `p .. p + 32N` writable and 64-byte aligned.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
pub(super) unsafe fn stream<const N: usize>(p: *mut u16, v: &[V; N]) {
    for (i, &o) in v.iter().enumerate() {
        // SAFETY: the caller's range and alignment.
        unsafe { _mm512_stream_si512(p.add(LANES * i).cast(), o) };
    }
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

/// Column visited `i`-th by a sweep in this direction, and the column its horizontal path comes
/// from.
#[inline(always)]
pub(super) fn col(forward: bool, w: usize, i: usize) -> (usize, usize) {
    if forward {
        (i, if i == 0 { w - 1 } else { i - 1 })
    } else {
        let x = w - 1 - i;
        (x, if x + 1 == w { 0 } else { x + 1 })
    }
}

/// Lane-wise saturating `a + b` (the paths' sum, and the two sweeps' sums in the finish).
///
/// The helpers that loop over lanes carry the target features themselves: a closure or loop in
/// the feature-less shared schedule would call the intrinsics out of line.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
pub(super) fn adds<const N: usize>(a: &[V; N], b: &[V; N]) -> [V; N] {
    std::array::from_fn(|j| _mm512_adds_epu16(a[j], b[j]))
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
impl<const N: usize> avx512_schedule::Lanes<N> for Ctx<'_, N> {
    type E = u16;
    type P = [V; N];
    type M = [u32; N];

    #[inline(always)]
    fn ctx(&self) -> &Ctx<'_, N> {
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
    unsafe fn row(&self, st: &mut State, y: usize, next: Option<usize>, r0: usize, phase: &mut Phase<'_>) {
        // SAFETY: as above.
        unsafe { row_n(self, st, y, next, r0, phase) }
    }
}

/// One row of the shared schedule with `u16` lanes (see [`avx512_schedule::Lanes::row`]).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
unsafe fn row_n<const N: usize>(c: &Ctx<'_, N>, st: &mut State, y: usize, next: Option<usize>, r0: usize, phase: &mut Phase<'_>) {
    // SAFETY: this function's features; the caller's row and state.
    unsafe { avx512_schedule::row(c, st, y, next, r0, phase) }
}

#[inline(always)]
pub(super) fn valid_masks<const N: usize>(n: usize) -> [u32; N] {
    std::array::from_fn(|i| lanes_below(n, i))
}

/// One sweep of `N` chunks: the constants, then the shared schedule with `u16` lanes.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
unsafe fn sweep_n<const N: usize>(f: &Frame<'_>, st: &mut State, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    if rows.is_empty() {
        return;
    }
    let c = Ctx::<N>::new(f, forward);
    // SAFETY: this function's features; the caller's frame and state.
    unsafe { avx512_schedule::sweep(&c, st, rows, forward, phase) };
}

/// The top winner key `cost << 16 | d` (`u32::MAX` when no candidate reached the top pixel).
#[inline(always)]
pub(super) fn key(cost: u16, d: u8) -> u32 {
    if cost == u16::MAX { u32::MAX } else { (cost as u32) << 16 | d as u32 }
}

/// Where [`finish_pixel`] writes (the slices of [`Phase::Finish`]).
pub(super) struct FinishOut<'a> {
    pub disp_int: &'a mut [u16],
    pub raw: &'a mut [[u16; 4]],
    pub support: &'a mut [i8],
    pub top: &'a mut [u32],
}

/// Scratch of [`finish_pixel`], made once per row: a pixel's sums and raw costs in memory for the
/// scalar reads at `b ± 1`, with a zero chunk past the largest `dp` (read at `b + 1 = dp`).
pub(super) struct FinishScratch {
    sums: [u16; LANES * (MAX_CHUNKS + 1)],
    costs: [u16; LANES * (MAX_CHUNKS + 1)],
}

impl FinishScratch {
    pub(super) fn new() -> Self {
        Self { sums: [0; LANES * (MAX_CHUNKS + 1)], costs: [0; LANES * (MAX_CHUNKS + 1)] }
    }
}

/// Winner-take-all of bottom pixel `(x, y)` (index `px` in the phase's slices) from its 8-path
/// sums `t` and raw costs `cx` (both `u16`, natural lane order), and the top winners' update of
/// column `x` (`vc`/`vd`: the sweep's running top winners, see [`State`]).
///
/// # Safety
/// `vc`/`vd` point at [`State::vc`]/[`State::vd`], sized by [`sweep_n`] for this frame; `x < W`,
/// `y < H`, `px` within the slices.
#[inline]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
pub(super) unsafe fn finish_pixel<const N: usize>(
    c: &Ctx<'_, N>,
    t: &[V; N],
    cx: &[V; N],
    valid: &[u32; N],
    x: usize,
    y: usize,
    px: usize,
    (vcp, vdp): (*mut u16, *mut u8),
    scratch: &mut FinishScratch,
    out: FinishOut<'_>,
) {
    let f = c.f;
    let (w, h, forward) = (f.w, f.h, c.forward);
    let vs = f.dp + LANES;
    let FinishOut { disp_int, raw, support, top } = out;
    let FinishScratch { sums: sbuf, costs: cbuf } = scratch;
    let mut sm = [_mm512_setzero_si512(); N];
    let mut mn = c.k.ones;
    for j in 0..N {
        let t = t[j];
        // SAFETY: sbuf holds MAX_CHUNKS (≥ N) chunks.
        unsafe { _mm512_storeu_si512(sbuf.as_mut_ptr().add(LANES * j).cast(), t) };
        sm[j] = _mm512_mask_mov_epi16(c.k.ones, valid[j], t);
        mn = _mm512_min_epu16(mn, sm[j]);
    }
    // The winner: the first lane holding the minimum.
    let best = hmin(mn);
    let bv = splat(best);
    let mut b = usize::MAX;
    for (j, &v) in sm.iter().enumerate().rev() {
        let e = _mm512_cmpeq_epi16_mask(v, bv);
        b = if e != 0 { LANES * j + e.trailing_zeros() as usize } else { b };
    }
    // The best more than one row away (u16::MAX: none), of the sums and of the raw
    // costs (lanes past the candidates hold the largest cost).
    let mut mn2 = c.k.ones;
    let mut mn3 = c.k.ones;
    for (j, &v) in sm.iter().enumerate() {
        let rel = b as isize - (LANES * j) as isize;
        let excl = if (-1..=LANES as isize).contains(&rel) { ((7u64 << (rel + 1)) >> 2) as u32 } else { 0 };
        mn2 = _mm512_min_epu16(mn2, _mm512_mask_mov_epi16(c.k.ones, !excl, v));
        mn3 = _mm512_min_epu16(mn3, _mm512_mask_mov_epi16(c.k.ones, !excl, cx[j]));
        // SAFETY: cbuf holds MAX_CHUNKS (≥ N) chunks.
        unsafe { _mm512_storeu_si512(cbuf.as_mut_ptr().add(LANES * j).cast(), cx[j]) };
    }
    disp_int[px] = b as u16;
    raw[px] = [best, hmin(mn2), sbuf[b.saturating_sub(1)], sbuf[b + 1]];
    support[px] = (hmin(mn3) as i16 - cbuf[b] as i16) as i8;

    // Top winners: candidate d of this pixel belongs to top row y + d, lane d of the
    // column's vector; each row shifts the vector by one lane.
    let cb = LANES + x * vs;
    // SAFETY: column x's `dp` lanes; the ±1 loads read the sentinels around them.
    unsafe {
        let (vcx, vdx) = (vcp.add(cb), vdp.add(cb));
        if forward {
            for (j, &v) in sm.iter().enumerate() {
                let oc = _mm512_loadu_si512(vcx.add(LANES * j + 1).cast());
                let od = _mm256_loadu_si256(vdx.add(LANES * j + 1).cast());
                // Going down, the new candidate has the smaller d: it wins ties.
                let take = _mm512_cmple_epu16_mask(v, oc);
                _mm512_storeu_si512(vcx.add(LANES * j).cast(), _mm512_min_epu16(v, oc));
                _mm256_storeu_si256(vdx.add(LANES * j).cast(), _mm256_mask_blend_epi8(take, od, c.k.iota[j]));
            }
            // Top row y has all its candidates now (bottom rows y − D + 1 ..= y).
            top[y * w + x] = key(*vcx, *vdx);
        } else {
            // Top row y + D has all its candidates (bottom rows y + 1 ..= y + D).
            if y + f.d < h {
                top[(y + f.d) * w + x] = key(*vcx.add(f.d - 1), *vdx.add(f.d - 1));
            }
            for j in (0..N).rev() {
                let oc = _mm512_loadu_si512(vcx.add(LANES * j).sub(1).cast());
                let od = _mm256_loadu_si256(vdx.add(LANES * j).sub(1).cast());
                // Going up, the new candidate has the larger d: it wins only if cheaper.
                let take = _mm512_cmplt_epu16_mask(sm[j], oc);
                _mm512_storeu_si512(vcx.add(LANES * j).cast(), _mm512_min_epu16(sm[j], oc));
                _mm256_storeu_si256(vdx.add(LANES * j).cast(), _mm256_mask_blend_epi8(take, od, c.k.iota[j]));
            }
        }
    }
}
