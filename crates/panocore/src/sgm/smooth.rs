//! Edge-aware smoothing of the sub-pixel disparity: every valid pixel becomes the mean of the
//! valid disparities in the `(2r + 1)²` window around it (wrapping in x; rows beyond the image
//! are left out) that differ from its own `d` by at most `min(range_rows, range_rel · d)` — a box
//! filter restricted to the pixel's own surface (a bilateral filter with box kernels).
//!
//! The relative bound matters for far pixels, where a row of disparity is a large part of the
//! depth: with the absolute 1 row alone, a far wall at d ≈ 1 mixed with the infinite-depth pixels
//! at d = 0 around it and turned them into finite, hugely wrong depths (held-out rooms: SGM Sq Rel
//! 0.073 → 0.755). With 30 % a pixel at d = 0 averages only other zeros and stays at infinity
//! (invalid), and the mean never moves a depth across a step of more than ~30 %.
//!
//! Why: after the median, what is left of SGM's error on smooth surfaces is the sub-pixel noise of
//! the census costs, about 0.15 rows per pixel. Far walls sit at 2–8 rows of disparity, where that
//! is 2–8 % of depth. Averaging over the surface cuts it; the range keeps depth edges (steps of
//! more than `range_rows`, the speckle filter's notion of one surface) out of the mean. Larger
//! windows than the default r = 3 bias curved surfaces.
//!
//! Invalid pixels stay invalid and valid ones stay valid: the filter only moves values.

use rayon::prelude::*;

use super::simd::{Isa, dispatch};

/// Largest radius accepted (a 31 × 31 window).
pub const MAX_RADIUS: usize = 15;

/// The window: its radius in pixels, and which neighbours count as the pixel's own surface:
/// disparity within `min(range_rows, range_rel · d)` of the pixel's `d`.
#[derive(Clone, Copy)]
pub(crate) struct Window {
    pub radius: usize,
    pub range_rows: f32,
    pub range_rel: f32,
}

/// Per-thread scratch of one output row: the wrap-padded source row and the running sums.
struct Scratch {
    pad: Vec<f32>,
    sum: Vec<f32>,
    count: Vec<f32>,
}

pub(crate) fn smooth(isa: Isa, pool: &rayon::ThreadPool, src: &[f32], w: usize, h: usize, win: Window, out: &mut [f32]) {
    let src = &src[..w * h];
    let r = win.radius;
    pool.install(|| {
        out[..w * h].par_chunks_mut(w).enumerate().for_each_init(
            || Scratch { pad: vec![0.0; w + 2 * r], sum: vec![0.0; w], count: vec![0.0; w] },
            |scratch, (y, orow)| smooth_row(isa, src, w, y, h, win, scratch, orow),
        )
    });
}

dispatch!(fn smooth_row(src: &[f32], w: usize, y: usize, h: usize, win: Window, scratch: &mut Scratch, orow: &mut [f32]) => smooth_row_body);

/// Output row `y`. Same order of additions as `reference::smooth` (rows, then columns, left to
/// right), so the result is the same to the bit; the inner loops run along x and vectorise.
#[inline(always)]
fn smooth_row_body(src: &[f32], w: usize, y: usize, h: usize, win: Window, scratch: &mut Scratch, orow: &mut [f32]) {
    let Window { radius, range_rows, range_rel } = win;
    let centre = &src[y * w..(y + 1) * w];
    let Scratch { pad, sum, count } = scratch;
    let (sum, count, orow) = (&mut sum[..w], &mut count[..w], &mut orow[..w]);
    sum.fill(0.0);
    count.fill(0.0);
    for yy in y.saturating_sub(radius)..(y + radius + 1).min(h) {
        // The row with `radius` columns of wrap-around on both sides: pad[k] = row[k − r mod W].
        let row = &src[yy * w..(yy + 1) * w];
        pad[..radius].copy_from_slice(&row[w - radius..]);
        pad[radius..radius + w].copy_from_slice(row);
        pad[radius + w..radius + w + radius].copy_from_slice(&row[..radius]);
        for dx in 0..=2 * radius {
            // Zipped slices of one length: no bounds checks, so the loop vectorises.
            for ((&v, &c), (s, n)) in pad[dx..dx + w].iter().zip(centre).zip(sum.iter_mut().zip(count.iter_mut())) {
                // NaN (invalid) neighbours fail the comparison and drop out.
                let same = (v - c).abs() <= range_rows.min(range_rel * c);
                *s += if same { v } else { 0.0 };
                *n += if same { 1.0 } else { 0.0 };
            }
        }
    }
    for ((o, &c), (&s, &n)) in orow.iter_mut().zip(centre).zip(sum.iter().zip(count.iter())) {
        *o = if c.is_nan() { f32::NAN } else { s / n };
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::sgm::reference;

    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap()
    }

    fn run(isa: Isa, src: &[f32], w: usize, h: usize, r: usize, t: f32) -> Vec<f32> {
        let mut out = vec![0.0; w * h];
        smooth(isa, &pool(2), src, w, h, Window { radius: r, range_rows: t, range_rel: 0.3 }, &mut out);
        out
    }

    fn same(a: &[f32], b: &[f32]) -> bool {
        a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()))
    }

    #[test]
    fn matches_the_reference_bit_for_bit_on_every_isa() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (w, h, r, t) in [(40, 20, 3, 1.0), (17, 9, 1, 0.5), (64, 32, 7, 2.0), (12, 6, 5, 1.0)] {
            // Surfaces of a few levels with noise, a quarter invalid.
            let src: Vec<f32> = (0..w * h)
                .map(|i| if rng.random_bool(0.25) { f32::NAN } else { ((i % w) / 7) as f32 * 1.5 + rng.random_range(-0.3..0.3) })
                .collect();
            let want = reference::smooth(&src, w, h, r, t, 0.3);
            for isa in Isa::available() {
                assert!(same(&run(isa, &src, w, h, r, t), &want), "{isa:?} {w}×{h} r={r}");
            }
        }
    }

    #[test]
    fn averages_noise_on_a_surface_but_not_across_a_step() {
        let (w, h) = (64, 32);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        // Left half a surface at 5 rows, right half at 8 (a depth edge of 3 rows), noise ±0.25.
        let truth = |x: usize| if x < w / 2 { 5.0 } else { 8.0 };
        let src: Vec<f32> = (0..w * h).map(|i| truth(i % w) + rng.random_range(-0.25..0.25)).collect();
        let out = run(Isa::detect(), &src, w, h, 3, 1.0);
        let rms = |v: &[f32]| {
            let e: f32 = v.iter().enumerate().map(|(i, d)| (d - truth(i % w)).powi(2)).sum();
            (e / v.len() as f32).sqrt()
        };
        assert!(rms(&out) < 0.4 * rms(&src), "noise {} → {}", rms(&src), rms(&out));
        // Right next to the step (and at the seam, which is a step too): still its own side.
        for y in 0..h {
            for x in [w / 2 - 1, w / 2, 0, w - 1] {
                let got = out[y * w + x];
                assert!((got - truth(x)).abs() < 0.3, "({x}, {y}): {got} for {}", truth(x));
            }
        }
    }

    #[test]
    fn far_pixels_and_infinity_do_not_mix() {
        // A far wall at 0.8 rows with a patch at d = 0 (beyond the search: infinite depth).
        let (w, h) = (24, 12);
        let src: Vec<f32> = (0..w * h).map(|i| if (8..12).contains(&(i % w)) { 0.0 } else { 0.8 }).collect();
        let out = run(Isa::detect(), &src, w, h, 3, 1.0);
        for (i, (&s, &o)) in src.iter().zip(&out).enumerate() {
            // Within 1 row, but not within 30 % of 0.8: neither side pulls the other (the zeros
            // stay exactly zero, the wall its own mean).
            assert!(if s == 0.0 { o == 0.0 } else { (o - s).abs() < 1e-6 }, "pixel {i}: {s} → {o}");
        }
    }

    #[test]
    fn invalid_stays_invalid_and_valid_stays_valid() {
        let (w, h) = (20, 10);
        let src: Vec<f32> = (0..w * h).map(|i| if i % 3 == 0 { f32::NAN } else { 4.0 + (i % 5) as f32 * 0.1 }).collect();
        let out = run(Isa::detect(), &src, w, h, 2, 1.0);
        for (s, o) in src.iter().zip(&out) {
            assert_eq!(s.is_nan(), o.is_nan());
            if !s.is_nan() {
                assert!((4.0..=4.4).contains(o), "{o}: a mean of values in 4.0..=4.4");
            }
        }
    }
}
