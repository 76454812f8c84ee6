//! SGM matchers kept between requests, within a byte budget.
//!
//! A matcher's workspace is sized by the image and the disparity count D (`W·H·D`-sized volumes:
//! tens of MB at 512×256, gigabytes at 4096×2048), and a matcher is only reused by a request with
//! the same parameters. Kept without bound, every distinct (size, rig) a client sends would stay
//! allocated for the life of the process. So idle matchers are kept most recently used last, and
//! the least recently used are freed while their workspaces add up to more than the budget (a
//! matcher larger than the whole budget is freed after its request). A steady stream of one size
//! and rig keeps reusing its matcher; a request of a new kind pays for its allocation once.

use std::collections::VecDeque;
use std::sync::Mutex;

use panocore::sgm::{Sgm, SgmParams};

/// Idle matchers, least recently used first.
pub struct MatcherPool {
    idle: Mutex<VecDeque<Sgm>>,
    budget_bytes: usize,
}

impl MatcherPool {
    pub fn new(budget_bytes: usize) -> Self {
        Self { idle: Mutex::new(VecDeque::new()), budget_bytes }
    }

    /// An idle matcher made for `params`, or a new one (its workspace grows on first use).
    pub fn take(&self, params: &SgmParams) -> Sgm {
        let mut idle = self.idle.lock().expect("matcher pool poisoned");
        match idle.iter().rposition(|m| m.params() == params) {
            Some(i) => idle.remove(i).expect("index from rposition"),
            None => Sgm::new(params.clone()),
        }
    }

    /// Returns a matcher after its request, then frees the least recently used ones beyond the
    /// budget.
    pub fn give_back(&self, matcher: Sgm) {
        let mut idle = self.idle.lock().expect("matcher pool poisoned");
        idle.push_back(matcher);
        let mut total: usize = idle.iter().map(Sgm::workspace_bytes).sum();
        while total > self.budget_bytes {
            let Some(evicted) = idle.pop_front() else { break };
            total -= evicted.workspace_bytes();
        }
    }

    /// Bytes of workspace the idle matchers hold.
    pub fn idle_bytes(&self) -> usize {
        self.idle.lock().expect("matcher pool poisoned").iter().map(Sgm::workspace_bytes).sum()
    }

    /// Idle matchers kept.
    pub fn idle_count(&self) -> usize {
        self.idle.lock().expect("matcher pool poisoned").len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panocore::raster::Plane;

    fn matched(pool: &MatcherPool, threads: &rayon::ThreadPool, d: usize) {
        let params = SgmParams { num_disparities: d, ..SgmParams::default() };
        let mut m = pool.take(&params);
        let img = Plane::from_vec(64, 32, (0..64 * 32).map(|i| (i * 37 % 251) as u8).collect());
        m.compute(threads, panocore::pair::StereoPair::new(&img, &img).unwrap(), &panocore::rig::Rig::new(0.2, panocore::rig::Rig::DEFAULT_MIN_DEPTH_M).unwrap()).unwrap();
        pool.give_back(m);
    }

    #[test]
    fn idle_workspaces_stay_within_the_budget() {
        let threads = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let one = panocore::sgm::workspace_bytes(64, 32, 8);
        // Room for two matchers of D = 8 (at most), not three.
        let pool = MatcherPool::new(2 * one + one / 2);
        for d in [8, 7, 6] {
            matched(&pool, &threads, d);
        }
        assert_eq!(pool.idle_count(), 2);
        assert!(pool.idle_bytes() <= 2 * one + one / 2);
        // The most recent (D = 6) is reused, not rebuilt.
        let params = SgmParams { num_disparities: 6, ..SgmParams::default() };
        assert!(pool.take(&params).workspace_bytes() > 0);
        // A budget of 0 keeps nothing.
        let none = MatcherPool::new(0);
        matched(&none, &threads, 8);
        assert_eq!((none.idle_count(), none.idle_bytes()), (0, 0));
    }
}
