//! Speckle filter (OpenCV's `filterSpeckles`): small islands of disparity that disagree with their
//! surroundings are mismatches far more often than real objects, so they are invalidated.
//!
//! Regions are 4-connected sets of valid (non-NaN) pixels whose neighbours differ by at most
//! `range` rows; columns wrap across the seam, so a region cut by it is one region. Every region
//! smaller than `max_px` pixels becomes NaN. Implemented once for every kernel and the reference.
//!
//! A region is a connected component of the graph whose edges join 4-neighbours that are both
//! valid and within `range` (a symmetric relation), so it does not depend on the order of the
//! search: [`reference::speckle`](super::reference::speckle) finds them by a flood fill in raster
//! order, this one by union-find in parallel row bands:
//! 1. per band (in parallel), a raster scan joins each pixel with its left neighbour (and the
//!    row's last pixel with its first, across the seam) and its upper neighbour inside the band,
//!    linking the larger root to the smaller, so every parent index is at most its child's
//!    (unions that a square of joined pixels makes redundant are skipped); a forward pass then
//!    points every pixel at its band root and counts the roots' pixels;
//! 2. (sequential, `W` pixel pairs per border) the bands' roots are joined across the band
//!    borders, sizes summed, and every root that was linked is pointed at its final root;
//! 3. per band (in parallel), a pixel's region is `parent[parent[p]]`: too small → NaN.

use rayon::prelude::*;

/// Reusable buffers of the labelling.
#[derive(Default)]
pub(crate) struct Scratch {
    /// Parent of every pixel (global index); ≤ the pixel's own index.
    parent: Vec<u32>,
    /// Pixel count of each root.
    size: Vec<u32>,
    /// Roots linked to another root in step 2.
    linked: Vec<u32>,
}

/// Rows per band for `threads` workers: a few bands per thread, at least 16 rows each.
fn band_rows(h: usize, threads: usize) -> usize {
    let bands = (threads * 4).max(1);
    h.div_ceil(bands).max(16).min(h.max(1))
}

/// Invalidates (NaN) the regions of `disp` (`w × h`) smaller than `max_px`. `max_px = 0` or `1`:
/// nothing to do.
pub(crate) fn filter(pool: &rayon::ThreadPool, disp: &mut [f32], w: usize, h: usize, max_px: usize, range: f32, s: &mut Scratch) {
    let rows = band_rows(h, pool.current_num_threads());
    filter_bands(pool, disp, w, h, max_px, range, rows, s);
}

#[inline(always)]
fn joined(a: f32, b: f32, range: f32) -> bool {
    // NaN (invalid) on either side fails the comparison.
    (a - b).abs() <= range
}

/// Root of `i` with path halving; parents are never larger than their children.
#[inline(always)]
fn find(parent: &mut [u32], mut i: u32) -> u32 {
    loop {
        let p = parent[i as usize];
        if p == i {
            return i;
        }
        let g = parent[p as usize];
        parent[i as usize] = g;
        if g == p {
            return p;
        }
        i = g;
    }
}

/// Joins the trees of `a` and `b` (indices into `parent`), the larger root under the smaller.
#[inline(always)]
fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi as usize] = lo;
    }
}

/// Step 1 on one band (`disp`, `parent`, `size` hold the band's rows; `off` is its first pixel's
/// global index).
///
/// A pixel joined to its left neighbour takes that neighbour's parent (an ancestor of smaller
/// index, so the invariant holds); one joined to its upper neighbour is united with it unless the
/// two are already connected around the square (left, the left one's up, the upper one's left) —
/// inside a smooth region that is nearly every pixel, so few unions run.
fn label_band(disp: &[f32], parent: &mut [u32], size: &mut [u32], w: usize, off: usize, range: f32) {
    let n = disp.len();
    for y in 0..n / w {
        let r = y * w;
        let row = &disp[r..r + w];
        parent[r] = r as u32;
        // The parent given to a pixel joined to its left: the left one's (an ancestor either way).
        let mut cur = r as u32;
        if y == 0 {
            for x in 1..w {
                let p = r + x;
                cur = if joined(row[x], row[x - 1], range) { cur } else { p as u32 };
                parent[p] = cur;
            }
        } else {
            let above = &disp[r - w..r];
            if joined(row[0], above[0], range) {
                union(parent, r as u32, (r - w) as u32);
            }
            let mut prev_up = joined(row[0], above[0], range);
            for x in 1..w {
                let p = r + x;
                let v = row[x];
                let left = joined(v, row[x - 1], range);
                cur = if left { cur } else { p as u32 };
                parent[p] = cur;
                let up = joined(v, above[x], range);
                // Already connected around the square: p – (p − 1) – (p − 1 − w) – (p − w).
                let square = left & prev_up & joined(above[x], above[x - 1], range);
                if up & !square {
                    union(parent, p as u32, (p - w) as u32);
                }
                prev_up = up;
            }
        }
        if w > 1 && joined(row[w - 1], row[0], range) {
            union(parent, (r + w - 1) as u32, r as u32);
        }
    }
    // Forward pass: a parent precedes its child, so it already points at its root.
    size.fill(0);
    for p in 0..n {
        let q = parent[p] as usize;
        let root = if q == p { q } else { parent[q] as usize };
        parent[p] = root as u32;
        if !disp[p].is_nan() {
            size[root] += 1;
        }
    }
    for p in parent.iter_mut() {
        *p += off as u32;
    }
}

/// [`filter`] with bands of `rows` rows (any `rows ≥ 1` gives the same result).
#[allow(clippy::too_many_arguments)]
pub(crate) fn filter_bands(pool: &rayon::ThreadPool, disp: &mut [f32], w: usize, h: usize, max_px: usize, range: f32, rows: usize, s: &mut Scratch) {
    if max_px <= 1 || w == 0 || h == 0 {
        return;
    }
    let n = w * h;
    assert!(n <= u32::MAX as usize, "speckle filter: image of {n} pixels");
    let rows = rows.clamp(1, h);
    let band = rows * w;
    s.parent.resize(n, 0);
    s.size.resize(n, 0);
    let disp = &mut disp[..n];
    let (parent, size) = (&mut s.parent[..n], &mut s.size[..n]);

    // 1. Bands.
    pool.install(|| {
        disp.par_chunks(band).zip(parent.par_chunks_mut(band)).zip(size.par_chunks_mut(band)).enumerate().for_each(|(b, ((d, p), sz))| {
            label_band(d, p, sz, w, b * band, range)
        })
    });

    // 2. Borders.
    s.linked.clear();
    for start in (band..n).step_by(band) {
        for x in 0..w {
            let (a, b) = (start - w + x, start + x);
            if joined(disp[a], disp[b], range) {
                let (ra, rb) = (find(parent, parent[a]), find(parent, parent[b]));
                if ra != rb {
                    let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
                    parent[hi as usize] = lo;
                    size[lo as usize] += size[hi as usize];
                    s.linked.push(hi);
                }
            }
        }
    }
    for &r in &s.linked {
        let root = find(parent, r);
        parent[r as usize] = root;
    }

    // 3. Small regions out.
    let (parent, size) = (&*parent, &*size);
    pool.install(|| {
        disp.par_chunks_mut(band).zip(parent.par_chunks(band)).for_each(|(d, p)| {
            for (v, &q) in d.iter_mut().zip(p) {
                if !v.is_nan() && (size[parent[q as usize] as usize] as usize) < max_px {
                    *v = f32::NAN;
                }
            }
        })
    });
}
