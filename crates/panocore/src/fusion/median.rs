//! Median scaling (the paper's rule, in consistent units), and the global alignment the anchored
//! fusion starts from.
//!
//! The paper rescales the network output so that its median matches the median of SGM's output.
//! Raw vertical angular disparity scales like `cos(lat)/ρ`, while the network predicts inverse depth
//! `1/ρ`; comparing the two directly would bias the scale by the latitude mix of the valid pixels.
//! So both sides are compared as **inverse depth** (SGM's depth comes from the exact triangulation),
//! over the pixels where SGM is valid and confident only:
//!
//! ```text
//! s = median(1/ρ_sgm) / median(1/ρ_net)      fused depth = ρ_net / s
//! ```
//!
//! Medians are robust to SGM's outliers and holes, which is why the paper chose them.

use std::ops::Range;

use rayon::prelude::*;

use crate::fusion::AnchoredParams;
use crate::{Error, Result};

/// What fusion needs to know besides the maps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FusionParams {
    /// SGM pixels below this confidence do not vote for the scale.
    pub min_confidence: f32,
    /// Fewer voting pixels than this fraction of the image → no trustworthy anchor: an error rather
    /// than a scale drawn from a handful of pixels.
    pub min_support_fraction: f32,
    /// The anchored solve (the default fused answer).
    pub anchored: AnchoredParams,
}

impl Default for FusionParams {
    fn default() -> Self {
        Self { min_confidence: 0.5, min_support_fraction: 0.01, anchored: AnchoredParams::default() }
    }
}

/// The scale and the medians it came from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scale {
    /// Multiply the network's inverse depth by this (divide its depth by it).
    pub scale: f32,
    /// Median network inverse depth (1/m) over the voting pixels.
    pub median_network_inv: f32,
    /// Median SGM inverse depth (1/m) over the voting pixels.
    pub median_sgm_inv: f32,
    /// How many pixels voted.
    pub support: usize,
}

/// Computes the median-matching scale.
///
/// `network_inv_depth` (1/m), `sgm_depth_m` (NaN/∞ where invalid) and `sgm_confidence` are maps of
/// the same size in the bottom camera's grid.
///
/// # Errors
/// [`Error::InvalidInput`] if the maps differ in size, or fewer than
/// `min_support_fraction` of the pixels are valid, confident and have a positive network value.
pub fn median_scale(
    network_inv_depth: &[f32],
    sgm_depth_m: &[f32],
    sgm_confidence: &[f32],
    params: &FusionParams,
) -> Result<Scale> {
    let n = network_inv_depth.len();
    if sgm_depth_m.len() != n || sgm_confidence.len() != n {
        return Err(Error::invalid(format!(
            "fusion maps differ in size: network {n}, SGM depth {}, confidence {}",
            sgm_depth_m.len(),
            sgm_confidence.len()
        )));
    }
    // The voters of a band of pixels: SGM valid and confident, the network positive. One test
    // of `&` (not `&&`), so that a pixel costs one branch.
    let min_confidence = params.min_confidence;
    let voters_in = |band: Range<usize>| {
        let mut voters = Vec::with_capacity(band.len());
        let pixels = network_inv_depth[band.clone()].iter().zip(&sgm_depth_m[band.clone()]).zip(&sgm_confidence[band]);
        for ((&q, &d), &c) in pixels {
            if (c >= min_confidence) & (d > 0.0) & (d < f32::INFINITY) & (q > 0.0) & (q < f32::INFINITY) {
                voters.push([q, 1.0 / d]);
            }
        }
        voters
    };
    let (voters, histograms) = gather_voters(n, &voters_in);
    let support = histograms[0].total;
    let needed = ((params.min_support_fraction * n as f32).ceil() as usize).max(1);
    if support < needed {
        return Err(Error::NoMetricAnchor { support, needed, pixels: n });
    }
    let [median_network_inv, median_sgm_inv] = middle_values(&voters, &histograms);
    Ok(Scale { scale: median_sgm_inv / median_network_inv, median_network_inv, median_sgm_inv, support })
}

/// Voters are gathered in bands of this many pixels, in parallel: few enough that each band's
/// histograms (64 KB, zeroed and summed once per band) cost little beside its pixels.
const BAND: usize = 1 << 16;

/// Histogram bins: the leading 11 bits of a positive float (its exponent and 3 bits of its
/// mantissa). A positive float's bits order like its value, so the bins are ordered too. Two
/// values' double histograms then fill 32 KB, the size of a core's first-level cache.
const BIN_SHIFT: u32 = 20;
const BINS: usize = 1 << (31 - BIN_SHIFT);

/// How many voters' values fall in each bin, for one of the two values a voter gives.
#[derive(Clone)]
struct Histogram {
    counts: Vec<u32>,
    total: usize,
}

fn bin(value: f32) -> usize {
    (value.to_bits() >> BIN_SHIFT) as usize
}

/// The voters' two values, band by band, and their histograms: each pixel's test is made once,
/// and the selection that follows reads only the voters. Bands in parallel, each counted while
/// its voters are still in cache.
fn gather_voters(n: usize, voters_in: &(impl Fn(Range<usize>) -> Vec<[f32; 2]> + Sync)) -> (Vec<Vec<[f32; 2]>>, [Histogram; 2]) {
    // Neighbouring pixels mostly fall in the same bin: alternate voters count into two copies
    // of each histogram, so that one increment need not wait for the previous one's store.
    let empty = || (Vec::new(), std::array::from_fn(|_| vec![0u32; 2 * BINS]));
    let (voters, counts): (Vec<Vec<[f32; 2]>>, [Vec<u32>; 2]) = (0..n.div_ceil(BAND))
        .into_par_iter()
        .fold(empty, |(mut voters, mut h): (Vec<Vec<[f32; 2]>>, [Vec<u32>; 2]), band| {
            let band = voters_in(band * BAND..((band + 1) * BAND).min(n));
            let mut pairs = band.chunks_exact(2);
            for pair in &mut pairs {
                for (k, h) in h.iter_mut().enumerate() {
                    h[bin(pair[0][k])] += 1;
                    h[BINS + bin(pair[1][k])] += 1;
                }
            }
            for v in pairs.remainder() {
                for (h, &v) in h.iter_mut().zip(v) {
                    h[bin(v)] += 1;
                }
            }
            voters.push(band);
            (voters, h)
        })
        .reduce(empty, |(mut voters, mut a), (more, b)| {
            voters.extend(more);
            for (a, b) in a.iter_mut().zip(&b) {
                a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
            }
            (voters, a)
        });
    let total = voters.iter().map(Vec::len).sum();
    let histograms = counts.map(|c| Histogram { counts: c[..BINS].iter().zip(&c[BINS..]).map(|(a, b)| a + b).collect(), total });
    (voters, histograms)
}

/// The exact median of each of the voters' two values (the mean of the two middle values for
/// an even count), found without sorting every voter: the histogram gives the bins of the
/// middle ranks, and only the values in those bins are gathered and selected.
fn middle_values(voters: &[Vec<[f32; 2]>], histograms: &[Histogram; 2]) -> [f32; 2] {
    std::array::from_fn(|k| {
        let h = &histograms[k];
        let (lower_rank, upper_rank) = ((h.total - 1) / 2, h.total / 2);
        // The bin holding a rank, and the count of values in the bins before it.
        let locate = |rank: usize| {
            let mut below = 0;
            for (b, &c) in h.counts.iter().enumerate() {
                if below + c as usize > rank {
                    return (b, below);
                }
                below += c as usize;
            }
            unreachable!("rank {rank} is below the total {}", h.total)
        };
        let ((first, below), (last, _)) = (locate(lower_rank), locate(upper_rank));
        let mut middle: Vec<f32> = voters
            .par_iter()
            .flat_map_iter(|band| band.iter().map(|v| v[k]).filter(|&v| (first..=last).contains(&bin(v))))
            .collect();
        let (_, &mut upper, _) = middle.select_nth_unstable_by(upper_rank - below, f32::total_cmp);
        if lower_rank == upper_rank {
            return upper;
        }
        let (_, &mut lower, _) = middle.select_nth_unstable_by(lower_rank - below, f32::total_cmp);
        0.5 * (lower + upper)
    })
}

/// Fused depth in metres: the network's inverse depth times the scale, inverted. Non-positive or
/// non-finite network values become NaN (unknown). In parallel on the current rayon pool.
pub fn fused_depth(network_inv_depth: &[f32], scale: f32) -> Vec<f32> {
    network_inv_depth.par_iter().map(|&q| depth_from_inverse(q, scale)).collect()
}

/// [`fused_depth`] of one value.
#[inline]
pub fn depth_from_inverse(network_inv_depth: f32, scale: f32) -> f32 {
    let q = network_inv_depth;
    if q.is_finite() && q > 0.0 { 1.0 / (q * scale) } else { f32::NAN }
}

#[cfg(test)]
mod tests {
    use super::*;


    #[test]
    fn recovers_a_known_scale_despite_outliers_and_holes() {
        // The network is right up to a factor 2.5 in inverse depth; SGM is metric but has holes
        // (NaN), unconfident pixels with wild values and a few confident outliers.
        let truth_m: Vec<f32> = (0..1000).map(|i| 1.0 + (i % 97) as f32 * 0.05).collect();
        let net: Vec<f32> = truth_m.iter().map(|d| 2.5 / d).collect();
        let mut sgm = truth_m.clone();
        let mut conf = vec![0.9f32; 1000];
        for i in (0..1000).step_by(7) {
            sgm[i] = f32::NAN;
        }
        for i in (3..1000).step_by(11) {
            sgm[i] = 100.0;
            conf[i] = 0.1;
        }
        for i in (5..1000).step_by(101) {
            sgm[i] = 0.2;
        }
        let s = median_scale(&net, &sgm, &conf, &FusionParams::default()).unwrap();
        assert!((s.scale - 0.4).abs() < 0.01, "{s:?}");
        let fused = fused_depth(&net, s.scale);
        let worst = fused.iter().zip(&truth_m).map(|(f, t)| (f / t - 1.0).abs()).fold(0.0, f32::max);
        assert!(worst < 0.03, "worst relative error {worst}");
    }

    #[test]
    fn the_histogram_median_equals_a_selection() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        // Odd and even counts, across several bands, with ties and a wide range of values.
        for n in [1usize, 2, 3, 1000, 140_001, 140_002] {
            let values: Vec<[f32; 2]> = (0..n)
                .map(|_| [rng.random_range(0.01f32..100.0), (rng.random_range(0..50) as f32) * 0.37 + 0.1])
                .collect();
            let (voters, histograms) = gather_voters(n, &|band: Range<usize>| values[band].to_vec());
            let got = middle_values(&voters, &histograms);
            for k in 0..2 {
                let mut column: Vec<f32> = values.iter().map(|v| v[k]).collect();
                assert_eq!(got[k], crate::stats::median(&mut column), "n {n}, value {k}");
            }
        }
    }

    #[test]
    fn too_little_support_is_an_error_not_a_guess() {
        let net = vec![1.0f32; 1000];
        let mut sgm = vec![f32::NAN; 1000];
        sgm[0] = 2.0;
        let conf = vec![1.0f32; 1000];
        let err = median_scale(&net, &sgm, &conf, &FusionParams::default()).unwrap_err();
        assert!(matches!(err, Error::NoMetricAnchor { support: 1, pixels: 1000, .. }), "{err}");
        assert!(err.to_string().contains("confident pixels"), "{err}");
        assert!(median_scale(&net, &sgm[..10], &conf, &FusionParams::default()).is_err());
    }
}
