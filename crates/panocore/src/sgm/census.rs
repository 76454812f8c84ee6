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
                census_row(isa, &img[y * w..(y + 1) * w], &padded, win, &mut acc, row);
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
