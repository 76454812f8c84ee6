//! A health signal for a drifting rig. SGM's valid fraction depends on the scene, but on one rig
//! it stays within a band; a knocked camera (a turned top camera, a loosened mount) drops it to a
//! few percent at once, and fused depth loses its metric anchor. The watch keeps the recent
//! fractions and flags an estimate whose fraction falls far below their median, so operators can
//! recalibrate (`panodepth calibrate`) before depth goes wrong for long.

use std::collections::VecDeque;
use std::sync::Mutex;

/// Estimates remembered. A lasting drop shows for about half of them before it becomes the new
/// usual level.
pub const WINDOW: usize = 128;

/// Estimates needed before anything is flagged.
pub const MIN_HISTORY: usize = 16;

/// An estimate is flagged below this fraction of the usual level.
pub const LOW_RATIO: f32 = 0.5;

/// Counter of estimates flagged low.
pub const COVERAGE_LOW_METRIC: &str = "panodepth_sgm_coverage_low_total";

/// What the watch says about one estimate.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CoverageCheck {
    /// The median valid fraction of the recent estimates (0 until [`MIN_HISTORY`] were seen).
    pub usual: f32,
    /// This estimate's fraction is below [`LOW_RATIO`] of `usual`.
    pub low: bool,
}

#[derive(Debug, Default)]
pub struct CoverageWatch {
    recent: Mutex<VecDeque<f32>>,
}

impl CoverageWatch {
    /// Checks `fraction` against the recent ones, then remembers it.
    pub fn observe(&self, fraction: f32) -> CoverageCheck {
        let mut recent = self.recent.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let check = if recent.len() >= MIN_HISTORY {
            let mut sorted: Vec<f32> = recent.iter().copied().collect();
            sorted.sort_by(f32::total_cmp);
            let usual = sorted[sorted.len() / 2];
            CoverageCheck { usual, low: fraction < LOW_RATIO * usual }
        } else {
            CoverageCheck::default()
        };
        if recent.len() == WINDOW {
            recent.pop_front();
        }
        recent.push_back(fraction);
        if check.low {
            metrics::counter!(COVERAGE_LOW_METRIC).increment(1);
        }
        check
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sudden_drop_is_flagged_and_ordinary_spread_is_not() {
        let watch = CoverageWatch::default();
        // A rig whose valid fraction wanders between 45 % and 65 % with the scene.
        for i in 0..MIN_HISTORY {
            let c = watch.observe(0.45 + 0.2 * ((i * 7) % 10) as f32 / 10.0);
            assert!(!c.low && (i < MIN_HISTORY || c.usual > 0.0));
        }
        for i in 0..40 {
            let c = watch.observe(0.45 + 0.2 * ((i * 3) % 10) as f32 / 10.0);
            assert!(!c.low, "{c:?}");
            assert!((0.45..=0.65).contains(&c.usual));
        }
        // The top camera is knocked: SGM keeps 4 %.
        let c = watch.observe(0.04);
        assert!(c.low && c.usual > 0.45, "{c:?}");
        // A lasting drop is flagged for a while, then becomes the usual level.
        let flagged = (0..WINDOW).filter(|_| watch.observe(0.04).low).count();
        assert!(flagged >= WINDOW / 4 && flagged < WINDOW, "{flagged}");
        assert!(!watch.observe(0.04).low);
    }
}
