//! When the fused regimen stops unsupervised learning: "until the loss is steady" (the paper),
//! made concrete as a windowed plateau test with a hard cap.

use serde::{Deserialize, Serialize};

/// Switch when the mean loss of the last `window` steps improved by less than `tolerance`
/// (relative) on the mean of the `window` steps before it; in any case once `max_fraction` of
/// the planned steps are spent, so the supervised phase always gets the rest.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SteadyRule {
    /// Steps per averaging window.
    pub window: usize,
    /// Relative improvement below which the loss counts as steady.
    pub tolerance: f64,
    /// Latest switch point, as a fraction of the planned steps.
    pub max_fraction: f64,
}

impl Default for SteadyRule {
    fn default() -> Self {
        Self { window: 100, tolerance: 0.02, max_fraction: 0.5 }
    }
}

impl SteadyRule {
    /// Decides from the recent losses (oldest first; at least the last `2·window` are needed
    /// for the plateau test) at `step` of `total_steps`.
    pub fn should_switch(&self, recent: &[f64], step: usize, total_steps: usize) -> bool {
        if step as f64 >= self.max_fraction * total_steps as f64 {
            return true;
        }
        let w = self.window.max(1);
        if recent.len() < 2 * w {
            return false;
        }
        let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
        let n = recent.len();
        let before = mean(&recent[n - 2 * w..n - w]);
        let last = mean(&recent[n - w..]);
        before > 0.0 && (before - last) / before < self.tolerance
    }

    /// How many recent losses the rule looks at.
    pub fn history(&self) -> usize {
        2 * self.window.max(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn falling_loss_is_not_steady_flat_loss_is() {
        let rule = SteadyRule { window: 10, tolerance: 0.02, max_fraction: 0.9 };
        let falling: Vec<f64> = (0..20).map(|i| 1.0 - 0.02 * i as f64).collect();
        assert!(!rule.should_switch(&falling, 20, 1000));
        let flat: Vec<f64> = (0..20).map(|i| 0.5 + 0.001 * (i % 2) as f64).collect();
        assert!(rule.should_switch(&flat, 20, 1000));
        assert!(!rule.should_switch(&flat[..15], 15, 1000), "needs two full windows");
    }

    #[test]
    fn cap_forces_the_switch() {
        let rule = SteadyRule { window: 10, tolerance: 0.0, max_fraction: 0.5 };
        assert!(!rule.should_switch(&[1.0, 0.9], 499, 1000));
        assert!(rule.should_switch(&[1.0, 0.9], 500, 1000));
    }
}
