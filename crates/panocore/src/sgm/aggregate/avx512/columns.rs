//! The top census column-major with a padded stride, the layout the AVX-512 kernels read: one
//! pixel's candidates are then contiguous.

use std::arch::x86_64::*;

type V = __m512i;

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

/// A 4 × 4 transpose of 128-bit lanes: lane `k` of result `l` is lane `l` of `q[k]`.
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn lanes4x4(q: [V; 4]) -> [V; 4] {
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
