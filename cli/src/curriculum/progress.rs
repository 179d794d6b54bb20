//! Learning-progress bookkeeping for LP (Li, Li & Hutter 2026, their Eq. 5–7).
//!
//! Training is cut into stages of `lp_stage_iterations` PPO iterations; stage j covers iterations
//! [j·K, (j+1)·K). R_j(z) is the mean undiscounted episodic task return of the episodes of context
//! z that completed during stage j, and at the end of stage j
//! LP(z) = R_j(z) − R_{j−1}(z) (signed; undefined — used as 0 — when either estimate is missing).
//! The table softmax(LP/β) therefore changes only at stage boundaries.

use serde::{Deserialize, Serialize};

/// Per-context stage accumulators and the last computed learning progress.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearningProgress {
    stage_iterations: u64,
    /// Index j of the stage currently being accumulated.
    stage: u64,
    /// Σ returns and episode counts of the current stage, per context.
    sums: Vec<f64>,
    counts: Vec<u64>,
    /// R_{j−1}(z) of the last closed stage.
    previous: Vec<Option<f64>>,
    /// LP(z) computed when the last stage closed.
    progress: Vec<Option<f64>>,
}

impl LearningProgress {
    pub fn new(num_contexts: usize, stage_iterations: u64) -> Self {
        LearningProgress {
            stage_iterations,
            stage: 0,
            sums: vec![0.0; num_contexts],
            counts: vec![0; num_contexts],
            previous: vec![None; num_contexts],
            progress: vec![None; num_contexts],
        }
    }

    /// Close the stages that ended before `iteration`'s stage began (iterations can be skipped
    /// when an offline replay has no episode in them). Two closes already empty every estimate,
    /// so a longer gap needs no more work.
    pub fn begin_iteration(&mut self, iteration: u64) {
        let target = iteration / self.stage_iterations;
        for _ in 0..target.saturating_sub(self.stage).min(2) {
            self.close_stage();
        }
        self.stage = self.stage.max(target);
    }

    /// Add one completed episode of context `ctx` with task return `ret`.
    pub fn record(&mut self, ctx: usize, ret: f64) {
        self.sums[ctx] += ret;
        self.counts[ctx] += 1;
    }

    /// Close the stage when `iteration` was its last one, so that the plan for the next iteration
    /// already uses the new LP values.
    pub fn end_iteration(&mut self, iteration: u64) {
        if (iteration + 1) % self.stage_iterations == 0
            && (iteration + 1) / self.stage_iterations > self.stage
        {
            self.close_stage();
        }
    }

    fn close_stage(&mut self) {
        for z in 0..self.sums.len() {
            let current = (self.counts[z] > 0).then(|| self.sums[z] / self.counts[z] as f64);
            self.progress[z] = match (current, self.previous[z]) {
                (Some(now), Some(before)) => Some(now - before),
                _ => None,
            };
            self.previous[z] = current;
            self.sums[z] = 0.0;
            self.counts[z] = 0;
        }
        self.stage += 1;
    }

    /// LP(z) from the last closed stage, `None` while either estimate is missing.
    pub fn progress(&self, ctx: usize) -> Option<f64> {
        self.progress[ctx]
    }

    /// The stage currently being accumulated.
    pub fn stage(&self) -> u64 {
        self.stage
    }

    pub fn is_consistent(&self, num_contexts: usize) -> bool {
        self.stage_iterations >= 1
            && [self.sums.len(), self.counts.len(), self.previous.len(), self.progress.len()]
                .iter()
                .all(|&n| n == num_contexts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Feed iterations `range` with the given per-iteration returns for context 0 and 1.
    fn feed(
        lp: &mut LearningProgress,
        iterations: std::ops::Range<u64>,
        ret0: Option<f64>,
        ret1: Option<f64>,
    ) {
        for it in iterations {
            lp.begin_iteration(it);
            if let Some(r) = ret0 {
                lp.record(0, r);
            }
            if let Some(r) = ret1 {
                lp.record(1, r);
            }
            lp.end_iteration(it);
        }
    }

    #[test]
    fn stage_logic_hand_computed() {
        // Stage length 3. Stage 0 (iterations 0..3): context 0 returns 1, context 1 returns 2.
        let mut lp = LearningProgress::new(2, 3);
        feed(&mut lp, 0..2, Some(1.0), Some(2.0));
        assert_eq!((lp.stage(), lp.progress(0)), (0, None));
        feed(&mut lp, 2..3, Some(1.0), Some(2.0));
        // Stage 0 closed after iteration 2: one estimate per context, LP still undefined.
        assert_eq!((lp.stage(), lp.progress(0), lp.progress(1)), (1, None, None));
        // Stage 1: context 0 returns (2, 3, 4) → R_1 = 3 → LP = 3 − 1 = 2;
        // context 1 returns 1 each → LP = 1 − 2 = −1 (signed).
        lp.begin_iteration(3);
        lp.record(0, 2.0);
        lp.record(1, 1.0);
        lp.end_iteration(3);
        assert_eq!(lp.progress(0), None, "the table only changes at the stage boundary");
        lp.begin_iteration(4);
        lp.record(0, 3.0);
        lp.record(1, 1.0);
        lp.end_iteration(4);
        lp.begin_iteration(5);
        lp.record(0, 4.0);
        lp.record(1, 1.0);
        lp.end_iteration(5);
        assert_eq!((lp.stage(), lp.progress(0), lp.progress(1)), (2, Some(2.0), Some(-1.0)));
        // Stage 2: only context 0 has episodes → context 1's LP becomes undefined.
        feed(&mut lp, 6..9, Some(3.0), None);
        assert_eq!((lp.progress(0), lp.progress(1)), (Some(0.0), None));
    }

    #[test]
    fn skipped_iterations_close_the_missing_stages() {
        let mut lp = LearningProgress::new(1, 2);
        feed(&mut lp, 0..1, Some(1.0), None); // stage 0 open (iteration 1 never observed)
        feed(&mut lp, 2..4, Some(5.0), None); // closes stage 0, then stage 1 at its end
        assert_eq!((lp.stage(), lp.progress(0)), (2, Some(4.0)));
        // A jump over several stages leaves nothing to compare with.
        feed(&mut lp, 20..21, Some(5.0), None);
        assert_eq!((lp.stage(), lp.progress(0)), (10, None));
    }
}
