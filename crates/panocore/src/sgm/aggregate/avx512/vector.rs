//! What both AVX-512 lane types share: a sweep's lane-constant vectors and inputs
//! ([`SweepInputs`]), `u16` loads, stores and sums, and the per-pixel finish (winner-take-all and
//! the top winners' update) that runs on the `u16` sums whatever the path lanes.

use std::arch::x86_64::*;

use crate::sgm::kernel::Frame;
use super::columns::column_stride;

pub(super) type V = __m512i;

/// Lanes of one chunk.
pub(super) const LANES: usize = 32;
/// How many columns ahead the census window is prefetched.
pub(super) const PREFETCH: usize = 6;
/// The largest number of chunks per pixel the kernel is instantiated for.
pub(super) const MAX_CHUNKS: usize = 8;

/// How many pixels ahead phase 2 prefetches the other sweep's stored sums.
const VOL_PREFETCH: usize = 24;

/// Prefetches the stored 4-path sums [`VOL_PREFETCH`] pixels ahead of `px` in the sweep's order
/// (`forward`: ascending addresses, else descending). The volume streams from memory once:
/// without a prefetch phase 2 waits on each of its reads.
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

/// Lane-constant vectors of one frame.
#[derive(Clone, Copy)]
pub(super) struct Consts<const N: usize> {
    pub p1l: [V; N],
    pub p1r: [V; N],
    pub pad: [V; N],
    pub max_cost: V,
    pub ones: V,
    /// `32i + l` in byte lane `l` of chunk `i`.
    pub iota: [__m256i; N],
    /// Whether `D < dp` (padding lanes to keep out of the minima).
    pub padded: bool,
}

/// Everything of one sweep that the row kernels read.
pub(super) struct SweepInputs<'a, const N: usize> {
    pub f: &'a Frame<'a>,
    pub k: Consts<N>,
    pub forward: bool,
    /// Column stride of `f.top_census_cols`.
    pub hs: usize,
}

impl<'a, const N: usize> SweepInputs<'a, N> {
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
        SweepInputs { f, k, forward, hs: column_stride(f.h, dp) }
    }
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
pub(super) fn hmin(a: V) -> u16 {
    let y = _mm256_min_epu16(_mm512_castsi512_si256(a), _mm512_extracti64x4_epi64::<1>(a));
    let x = _mm_min_epu16(_mm256_castsi256_si128(y), _mm256_extracti128_si256::<1>(y));
    _mm_extract_epi16::<0>(_mm_minpos_epu16(x)) as u16
}

/// `min` of all lanes, broadcast to every lane.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
pub(super) fn hmin_v(a: V) -> V {
    let y = _mm256_min_epu16(_mm512_castsi512_si256(a), _mm512_extracti64x4_epi64::<1>(a));
    let x = _mm_min_epu16(_mm256_castsi256_si128(y), _mm256_extracti128_si256::<1>(y));
    _mm512_broadcastw_epi16(_mm_minpos_epu16(x))
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
pub(super) fn splat(v: u16) -> V {
    _mm512_set1_epi16(v as i16)
}

/// Lanes `l` of chunk `i` with `32i + l < n`.
#[inline(always)]
pub(super) fn lanes_below(n: usize, i: usize) -> u32 {
    let k = n.saturating_sub(i * LANES).min(LANES);
    if k == LANES { u32::MAX } else { (1u32 << k) - 1 }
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

#[inline(always)]
pub(super) fn valid_masks<const N: usize>(n: usize) -> [u32; N] {
    std::array::from_fn(|i| lanes_below(n, i))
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
/// column `x` (`vc`/`vd`: the sweep's running top winners, see [`SweepBuffers`](super::schedule::SweepBuffers)).
///
/// # Safety
/// `vc`/`vd` point at `SweepBuffers::vc`/`vd`, sized by the kernel's `sweep_n` for this frame; `x < W`,
/// `y < H`, `px` within the slices.
#[inline]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,popcnt,bmi1,bmi2,avx2")]
pub(super) unsafe fn finish_pixel<const N: usize>(
    c: &SweepInputs<'_, N>,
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
