//! Where one [`super::Sgm::compute`] spends its time, stage by stage, and the one way the
//! benchmarks, the CLI and the tests summarise and print many calls' timings.

use std::fmt;

/// Wall-clock milliseconds of each stage of one [`super::Sgm::compute`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SgmTimings {
    /// The pyramid search's coarse level (half-resolution matching and the bands); 0 in a full search.
    pub coarse_ms: f64,
    /// Census of both images (and the top one's transpose).
    pub census_ms: f64,
    /// Phase 1 of the two sweeps: costs + 4 paths each on half the image, stored.
    pub sweep_store_ms: f64,
    /// Phase 2: costs + 4 paths each on the other half, + the stored sums, WTA, top winners.
    pub sweep_finish_ms: f64,
    pub consistency_ms: f64,
    /// Local-support test and speckle filter.
    pub filter_ms: f64,
    pub median_ms: f64,
    /// Edge-aware smoothing of the sub-pixel disparity.
    pub smooth_ms: f64,
    /// Polar rule, radians, triangulation, confidence (and a tilted baseline's maps read back into
    /// the bottom camera's grid).
    pub output_ms: f64,
    pub total_ms: f64,
}

/// The stages' printed names, in pipeline order (the order of [`SgmTimings::stages`]).
pub const STAGE_NAMES: [&str; 10] =
    ["coarse level", "census", "sweep phase 1", "sweep phase 2 + WTA", "consistency", "support + speckle", "median", "smooth", "output", "total"];

impl SgmTimings {
    /// The stages' milliseconds in the order of [`STAGE_NAMES`].
    pub fn stages(&self) -> [f64; 10] {
        [
            self.coarse_ms,
            self.census_ms,
            self.sweep_store_ms,
            self.sweep_finish_ms,
            self.consistency_ms,
            self.filter_ms,
            self.median_ms,
            self.smooth_ms,
            self.output_ms,
            self.total_ms,
        ]
    }

    fn from_stages(s: [f64; 10]) -> Self {
        let [coarse_ms, census_ms, sweep_store_ms, sweep_finish_ms, consistency_ms, filter_ms, median_ms, smooth_ms, output_ms, total_ms] = s;
        Self { coarse_ms, census_ms, sweep_store_ms, sweep_finish_ms, consistency_ms, filter_ms, median_ms, smooth_ms, output_ms, total_ms }
    }

    /// Each stage's `stat` over many calls, stage by stage (so the stages of a per-stage minimum
    /// or median need not add up to its total). `None` for no calls.
    pub fn per_stage(calls: &[SgmTimings], stat: Stat) -> Option<SgmTimings> {
        if calls.is_empty() {
            return None;
        }
        Some(Self::from_stages(std::array::from_fn(|k| {
            let mut v: Vec<f64> = calls.iter().map(|t| t.stages()[k]).collect();
            stat.of(&mut v)
        })))
    }
}

/// A summary statistic of one stage over many calls.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stat {
    Mean,
    Median,
    /// The least disturbed figure on a shared machine.
    Min,
}

impl Stat {
    /// `v` non-empty; reorders it.
    fn of(self, v: &mut [f64]) -> f64 {
        match self {
            Stat::Mean => v.iter().sum::<f64>() / v.len() as f64,
            Stat::Median => {
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            }
            Stat::Min => v.iter().copied().fold(f64::INFINITY, f64::min),
        }
    }
}

/// `census 2.60, sweep phase 1 12.10, …, total 42.50` (ms).
impl fmt::Display for SgmTimings {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (k, (name, ms)) in STAGE_NAMES.iter().zip(self.stages()).enumerate() {
            write!(f, "{}{name} {ms:.2}", if k == 0 { "" } else { ", " })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(k: f64) -> SgmTimings {
        SgmTimings::from_stages(std::array::from_fn(|i| k * (i + 1) as f64))
    }

    #[test]
    fn per_stage_statistics() {
        let calls = [t(3.0), t(1.0), t(2.0), t(6.0)];
        assert_eq!(SgmTimings::per_stage(&calls, Stat::Min), Some(t(1.0)));
        assert_eq!(SgmTimings::per_stage(&calls, Stat::Median), Some(t(3.0)));
        assert_eq!(SgmTimings::per_stage(&calls, Stat::Mean), Some(t(3.0)));
        assert_eq!(SgmTimings::per_stage(&[], Stat::Mean), None);
    }

    #[test]
    fn stages_round_trip_and_display_in_pipeline_order() {
        let x = SgmTimings { census_ms: 2.6, sweep_store_ms: 12.1, total_ms: 42.5, ..Default::default() };
        assert_eq!(SgmTimings::from_stages(x.stages()), x);
        let s = x.to_string();
        assert!(s.starts_with("coarse level 0.00, census 2.60, sweep phase 1 12.10, sweep phase 2 + WTA 0.00, consistency 0.00"), "{s}");
        assert!(s.ends_with(", median 0.00, smooth 0.00, output 0.00, total 42.50"), "{s}");
    }
}
