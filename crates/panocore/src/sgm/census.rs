//! Census transform: one `u64` descriptor per pixel, columns wrapping around the 360° seam, rows
//! clamped at the poles. Bit `k` is set when the `k`-th neighbour of the window (row-major, centre
//! skipped) is darker than the centre — the same order as [`super::reference::census`].

use rayon::prelude::*;

use super::params::CensusWindow;
use super::simd::{Isa, dispatch};

/// Rows per parallel task.
const ROWS_PER_TASK: usize = 8;

/// Census of `img` (`w × h`, row-major) into `out` (`w × h`).
pub fn census(isa: Isa, pool: &rayon::ThreadPool, img: &[u8], w: usize, h: usize, win: CensusWindow, out: &mut [u64]) {
    let out = &mut out[..w * h];
    #[cfg(target_arch = "x86_64")]
    let simd = isa == Isa::Avx512 && is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512bw");
    pool.install(|| {
        out.par_chunks_mut(w * ROWS_PER_TASK).enumerate().for_each(|(chunk, rows)| {
            let (hx, hy) = (win.width / 2, win.height / 2);
            let mut padded = vec![0u8; win.height * (w + 2 * hx)];
            let mut acc = vec![0u8; w];
            for (i, row) in rows.chunks_mut(w).enumerate() {
                let y = chunk * ROWS_PER_TASK + i;
                for j in 0..win.height {
                    let yy = (y + j).saturating_sub(hy).min(h - 1);
                    let src = &img[yy * w..(yy + 1) * w];
                    let dst = &mut padded[j * (w + 2 * hx)..(j + 1) * (w + 2 * hx)];
                    // dst[i] = src[(i + w − hx) mod w]: the last hx columns, the row, the first hx.
                    dst[..hx].copy_from_slice(&src[w - hx..]);
                    dst[hx..hx + w].copy_from_slice(src);
                    dst[hx + w..].copy_from_slice(&src[..hx]);
                }
                let center = &img[y * w..(y + 1) * w];
                #[cfg(target_arch = "x86_64")]
                if simd {
                    // SAFETY: AVX-512 F/BW detected; `padded` holds the window's rows.
                    unsafe { avx512::census_row(center, &padded, win, row) };
                    continue;
                }
                census_row(isa, center, &padded, win, &mut acc, row);
            }
        })
    });
}

dispatch!(fn census_row(center: &[u8], padded: &[u8], win: CensusWindow, acc: &mut [u8], out: &mut [u64]) => census_row_body);

/// One row: `padded` holds the window's rows, each wrapped by `width/2` columns on both sides.
#[inline(always)]
fn census_row_body(center: &[u8], padded: &[u8], win: CensusWindow, acc: &mut [u8], out: &mut [u64]) {
    let w = center.len();
    let hx = win.width / 2;
    let pw = w + 2 * hx;
    out.fill(0);
    let offsets = (0..win.height).flat_map(|j| (0..win.width).map(move |i| (j, i))).filter(|&(j, i)| !(j == win.height / 2 && i == hx));
    let offsets: Vec<(usize, usize)> = offsets.collect();
    for (g, group) in offsets.chunks(8).enumerate() {
        acc.fill(0);
        for (bit, &(j, i)) in group.iter().enumerate() {
            let nb = &padded[j * pw + i..j * pw + i + w];
            for ((a, &n), &c) in acc.iter_mut().zip(nb).zip(center) {
                *a |= ((n < c) as u8) << bit;
            }
        }
        for (o, &a) in out.iter_mut().zip(acc.iter()) {
            *o |= (a as u64) << (8 * g);
        }
    }
}

/// The window's neighbours `(row, column)` in bit order: row-major, the centre skipped.
#[cfg(target_arch = "x86_64")]
fn neighbours(win: CensusWindow) -> impl Iterator<Item = (usize, usize)> {
    let (hx, hy) = (win.width / 2, win.height / 2);
    (0..win.height).flat_map(move |j| (0..win.width).map(move |i| (j, i))).filter(move |&(j, i)| !(j == hy && i == hx))
}

/// The census row with AVX-512 BW: 64 pixels at a time, each neighbour one compare into a mask and
/// one masked OR into the byte of its group of 8 bits, all in registers; the 8 group bytes of each
/// pixel then go to its `u64` by an in-register 8 × 64 byte transpose, and each descriptor is
/// written once (the portable body makes 8 read-modify-write passes over the row's `u64`s).
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use crate::sgm::aggregate::avx512::columns::lanes4x4;
    use super::{CensusWindow, neighbours};

    /// Pixels per block (one `zmm` of bytes).
    const BLOCK: usize = 64;

    /// `out[x]` = descriptor of pixel `x` of the row, as [`super::census_row_body`].
    ///
    /// # Safety
    /// The CPU supports AVX-512 F and BW; `padded` holds `win.height` rows of `w + 2·(width/2)`
    /// bytes, `center` and `out` are `w` long.
    #[target_feature(enable = "avx512f,avx512bw")]
    pub(super) unsafe fn census_row(center: &[u8], padded: &[u8], win: CensusWindow, out: &mut [u64]) {
        let w = center.len();
        let pw = w + 2 * (win.width / 2);
        assert!(out.len() >= w && padded.len() >= win.height * pw);
        // Byte offset in `padded` of each neighbour of pixel 0, in bit order.
        let offs: Vec<usize> = neighbours(win).map(|(j, i)| j * pw + i).collect();
        let full = w / BLOCK * BLOCK;
        for x0 in (0..full).step_by(BLOCK) {
            // SAFETY: x0 + 64 ≤ w: the 64 centre bytes, and each neighbour row's 64 bytes from
            // `off + x0` (≤ (height − 1)·pw + width − 1 + x0, + 64 ≤ height·pw), are in bounds.
            unsafe {
                let c = _mm512_loadu_si512(center.as_ptr().add(x0).cast());
                let mut acc = [_mm512_setzero_si512(); 8];
                for (k, &off) in offs.iter().enumerate() {
                    let nb = _mm512_loadu_si512(padded.as_ptr().add(off + x0).cast());
                    let darker = _mm512_cmplt_epu8_mask(nb, c);
                    // Bit k % 8 of group k / 8 is still clear: adding it sets it.
                    let g = k / 8;
                    acc[g] = _mm512_mask_add_epi8(acc[g], darker, acc[g], _mm512_set1_epi8(1 << (k % 8)));
                }
                store_transposed(&acc, out.as_mut_ptr().add(x0));
            }
        }
        // The last `w mod 64` pixels.
        for x in full..w {
            let mut bits = 0u64;
            for (k, &off) in offs.iter().enumerate() {
                bits |= ((padded[off + x] < center[x]) as u64) << k;
            }
            out[x] = bits;
        }
    }

    /// Writes the 64 descriptors whose byte `g` is byte `p` of `acc[g]` (pixel `p`) to `out`.
    ///
    /// Three unpack stages (bytes, words, dwords) build each pixel's `u64` within its 128-bit
    /// lane: register `m` of the result holds, in lane `l`, pixels `16l + 2m` and `16l + 2m + 1`;
    /// a 4 × 4 transpose of 128-bit lanes (`vshufi64x2`) then puts pixels in order.
    ///
    /// # Safety
    /// `out .. out + 64` writable.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw")]
    unsafe fn store_transposed(acc: &[__m512i; 8], out: *mut u64) {
        let u: [__m512i; 8] = std::array::from_fn(|i| {
            let (a, b) = (acc[2 * (i / 2)], acc[2 * (i / 2) + 1]);
            if i % 2 == 0 { _mm512_unpacklo_epi8(a, b) } else { _mm512_unpackhi_epi8(a, b) }
        });
        // u[2q + h]: groups 2q, 2q + 1; lane pixels 8h .. 8h + 8 as words.
        let v: [__m512i; 8] = std::array::from_fn(|i| {
            // i = 4·half + 2·part + lohi: groups 0–3 (half 0) or 4–7; pixels 8·part + 4·lohi + 0..4.
            let (half, part, lohi) = (i / 4, (i / 2) % 2, i % 2);
            let (a, b) = (u[4 * half + part], u[4 * half + 2 + part]);
            if lohi == 0 { _mm512_unpacklo_epi16(a, b) } else { _mm512_unpackhi_epi16(a, b) }
        });
        // v[4·half + j]: lane pixels 4j .. 4j + 4, groups of that half, as dwords.
        let r: [__m512i; 8] = std::array::from_fn(|m| {
            let (a, b) = (v[m / 2], v[4 + m / 2]);
            if m % 2 == 0 { _mm512_unpacklo_epi32(a, b) } else { _mm512_unpackhi_epi32(a, b) }
        });
        // r[m]: lane pixels 2m, 2m + 1.
        for half in 0..2 {
            let lanes = lanes4x4([r[4 * half], r[4 * half + 1], r[4 * half + 2], r[4 * half + 3]]);
            for (l, &o) in lanes.iter().enumerate() {
                // SAFETY: pixels 16l + 8·half .. + 8 of the caller's 64.
                unsafe { _mm512_storeu_si512(out.add(16 * l + 8 * half).cast(), o) };
            }
        }
    }
}

/// Transposes a `w × h` row-major plane to column-major (`out[x·h + y] = src[y·w + x]`), so that
/// one column's descriptors — the candidates of one bottom pixel — are contiguous.
pub fn transpose(pool: &rayon::ThreadPool, src: &[u64], w: usize, h: usize, out: &mut [u64]) {
    const COLS: usize = 16;
    pool.install(|| {
        out[..w * h].par_chunks_mut(h * COLS).enumerate().for_each(|(chunk, cols)| {
            let x0 = chunk * COLS;
            let n = cols.len() / h;
            for y in 0..h {
                let row = &src[y * w + x0..y * w + x0 + n];
                for (i, &v) in row.iter().enumerate() {
                    cols[i * h + y] = v;
                }
            }
        })
    });
}
