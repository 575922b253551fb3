//! [project] The running estimate of one CEM iteration's wall time, which decides whether a
//! plan (or one more iteration of it) still fits a decision's time budget.
//!
//! A plan the estimate says will not fit is not run, so it measures nothing. An estimate
//! that only planning updates can therefore lock a session out of Slow Mode for good: one
//! plan stretched past the budget by a host stall, and every later decision skips the plan
//! on the strength of that one figure. Two rules keep it honest:
//! - every skipped plan decays the estimate by [`SKIP_DECAY`], so a plan is tried again after
//!   a bounded number of decisions (about 114 from an estimate 10× the budget);
//! - a plan that overran its budget raises the estimate at once (up to 2× per plan) rather
//!   than through the slow mean, so a budget the planner truly cannot meet is re-tried about
//!   once every 35 decisions, not every third.
//!
//! Ordinary plans move the estimate through a slow, outlier-clamped mean: one plan
//! stretched by preemption must not make the next steps give up planning.

/// Per skipped plan, the estimate shrinks by this factor (see the module doc).
pub const SKIP_DECAY: f64 = 0.98;
/// Weight of one plan's per-iteration time in the running mean.
const MEAN_WEIGHT: f64 = 0.05;

/// The estimate of one CEM iteration's wall time, µs (0 until the first plan).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct IterationCost {
    us: f64,
}

impl IterationCost {
    /// No plan measured yet: everything fits.
    pub fn new() -> Self {
        IterationCost { us: 0.0 }
    }

    /// The current estimate, µs (0 = unknown).
    pub fn estimate_us(&self) -> f64 {
        self.us
    }

    /// Whether one more iteration, started `elapsed_us` into a decision, ends within
    /// `budget_us`.
    pub fn fits(&self, elapsed_us: f64, budget_us: f64) -> bool {
        elapsed_us + self.us <= budget_us
    }

    /// A plan ran at `per_iter_us` per iteration; `overran` says whether it ended after the
    /// decision's budget.
    pub fn observe(&mut self, per_iter_us: f64, overran: bool) {
        if !per_iter_us.is_finite() || per_iter_us <= 0.0 {
            return;
        }
        if self.us == 0.0 {
            self.us = per_iter_us;
            return;
        }
        let x = per_iter_us.clamp(0.5 * self.us, 2.0 * self.us);
        let mean = (1.0 - MEAN_WEIGHT) * self.us + MEAN_WEIGHT * x;
        self.us = if overran { mean.max(x) } else { mean };
    }

    /// A plan was skipped because the estimate did not fit: decay it so that one is tried
    /// again.
    pub fn skipped(&mut self) {
        self.us *= SKIP_DECAY;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One decision of a session whose plans truly take `true_us` per iteration (1 iteration)
    /// against `budget_us`: plans when the estimate fits; returns (planned, overran).
    fn decision(c: &mut IterationCost, true_us: f64, budget_us: f64) -> (bool, bool) {
        if c.fits(0.0, budget_us) {
            let overran = true_us > budget_us;
            c.observe(true_us, overran);
            (true, overran)
        } else {
            c.skipped();
            (false, false)
        }
    }

    #[test]
    fn a_stalled_first_plan_does_not_lock_planning_out() {
        let mut c = IterationCost::new();
        c.observe(50_000.0, true); // the first plan, stretched 50× by a host stall
        let mut skips = 0;
        while !c.fits(0.0, 5_000.0) {
            c.skipped();
            skips += 1;
            assert!(skips < 200, "never re-tried");
        }
        // ln(10) / -ln(0.98) ≈ 114 skipped decisions: about a second at 100 Hz.
        assert!((110..=120).contains(&skips), "{skips}");
        // Back to planning, the ordinary plans pull it down and it keeps fitting.
        for _ in 0..500 {
            assert_eq!(decision(&mut c, 1_000.0, 5_000.0), (true, false));
        }
        assert!(c.estimate_us() < 1_100.0, "{}", c.estimate_us());
    }

    #[test]
    fn one_stretched_plan_among_ordinary_ones_keeps_planning() {
        let mut c = IterationCost::new();
        for _ in 0..100 {
            decision(&mut c, 1_000.0, 5_000.0);
        }
        c.observe(40_000.0, true); // preempted once
        assert!(c.estimate_us() <= 2_000.0 + 1e-9, "{}", c.estimate_us());
        assert_eq!(decision(&mut c, 1_000.0, 5_000.0), (true, false));
    }

    #[test]
    fn an_impossible_budget_is_retried_rarely_but_forever() {
        let mut c = IterationCost::new();
        c.observe(4_000.0, false); // it once fitted; then the host got slower
        let (mut planned, mut overran) = (0, 0);
        let n = 10_000;
        for i in 0..n {
            let (p, o) = decision(&mut c, 10_000.0, 5_000.0);
            planned += usize::from(p);
            overran += usize::from(o);
            if i == n - 1 {
                assert!(c.estimate_us().is_finite());
            }
        }
        // Each overrun doubles the estimate's distance above the budget; ln 2 / -ln 0.98 ≈ 34
        // skips follow: about 3 % of decisions pay a miss to find out whether it fits again.
        let rate = overran as f64 / n as f64;
        assert!(rate > 0.0 && rate < 0.04, "{overran} of {n}");
        assert_eq!(planned, overran);
    }

    #[test]
    fn bad_figures_leave_the_estimate_alone() {
        let mut c = IterationCost::new();
        c.observe(f64::NAN, false);
        c.observe(-1.0, false);
        c.observe(0.0, true);
        assert_eq!(c.estimate_us(), 0.0);
        assert!(c.fits(0.0, 1.0));
    }
}
