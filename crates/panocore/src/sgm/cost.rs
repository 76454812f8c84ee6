//! Matching cost of one bottom row: the Hamming distance between the bottom descriptor at
//! `(x, y)` and the top descriptor at `(x, y + d)`, for every candidate `d`. The auto-vectorised
//! sweeps compute each row once, in phase 1, and keep it for the other sweep's phase 2 (see
//! `aggregate`): the top descriptors are stored column-major, so the `D` candidates of one pixel
//! are contiguous and the XOR + popcount vectorise.

/// Costs of row `y` into `out[x·dp + d]`: `d < min(D, H − y)` real, other `d < dp` = `max_cost`
/// (impossible: `y + d` is below the image, or padding).
#[inline(always)]
pub(crate) fn cost_row(bottom_row: &[u64], top_t: &[u64], h: usize, y: usize, d_count: usize, dp: usize, max_cost: u8, out: &mut [u8]) {
    let n = d_count.min(h - y);
    let w = bottom_row.len();
    for (x, (o, &cb)) in out.chunks_exact_mut(dp).zip(bottom_row).enumerate() {
        // Columns are `h` descriptors apart (pages, at 512 rows): no hardware prefetcher follows
        // them, so the window of the column `PREFETCH` ahead is asked for now.
        if x + PREFETCH < w {
            prefetch(&top_t[(x + PREFETCH) * h + y..(x + PREFETCH) * h + y + n]);
        }
        let col = &top_t[x * h + y..x * h + y + n];
        let (real, rest) = o.split_at_mut(n);
        for (c, &t) in real.iter_mut().zip(col) {
            *c = (cb ^ t).count_ones() as u8;
        }
        rest.fill(max_cost);
    }
}

/// How many columns ahead [`cost_row`] prefetches.
pub(crate) const PREFETCH: usize = 4;

/// Asks for the cache lines of `s` (a hint: it never faults, whatever the address).
#[inline(always)]
pub(crate) fn prefetch(s: &[u64]) {
    #[cfg(target_arch = "x86_64")]
    for line in s.chunks(8) {
        // SAFETY: a prefetch is a hint that cannot fault; SSE is part of the x86_64 baseline.
        unsafe { std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(line.as_ptr().cast()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = s;
}
