//! Safety-prioritized event replay (paper Sec. 2.5): p_j^evt(ξ | z) of Eq. 1.
//!
//! For every context z and replayable event type e a FIFO ring of the last R realizations ξ
//! (their payload vectors) used in episodes of z, each stored with the score of the episode it
//! occurred in. A fresh realization an episode used is pushed (evicting the oldest); a replayed
//! one that still sits in its slot gets the new episode's score there, so a realization that keeps
//! producing risky episodes keeps a high weight without filling the buffer with copies of itself.
//! The JAX side replays only for envs that have graduated (`curriculum.replay_before_graduation`).
//!
//! The plan gives, per (z, e), the payloads zero-padded to P and the slot probabilities
//! ∝ max(score, 0) over the filled slots (uniform over the filled slots when every score is 0 or
//! the method has no episode score, i.e. LP); an empty buffer has an all-zero row, which tells the
//! JAX side to draw fresh. [`sample_event`] is the reference of how the JAX side draws.

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::ring::Ring;
use crate::types::Plan;

/// One buffered event realization.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredRealization {
    /// The draws that determine the realization (length = the event's payload size).
    pub payload: Vec<f32>,
    /// The episode score it was stored with; `None` for methods without one (LP).
    pub score: Option<f32>,
}

/// The replay buffers of every (context, event), flat index `context · E + e`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventReplay {
    num_events: usize,
    buffers: Vec<Ring<StoredRealization>>,
}

impl EventReplay {
    pub fn new(num_contexts: usize, num_events: usize, capacity: usize) -> Self {
        EventReplay { num_events, buffers: vec![Ring::new(capacity); num_contexts * num_events] }
    }

    /// Store a realization used in an episode of context `ctx` (flat index).
    pub fn push(&mut self, ctx: usize, event: usize, realization: StoredRealization) {
        self.buffers[ctx * self.num_events + event].push(realization);
    }

    /// Store a realization (`payload`, with the episode's `score`) an episode of `ctx` used. A
    /// replayed one (`replayed_slot`) that still sits in its slot gets the new score there instead
    /// of a second copy in a new slot; one whose slot has since been overwritten, and every fresh
    /// draw, is pushed (evicting the oldest, whose allocation it reuses).
    pub fn store(
        &mut self,
        ctx: usize,
        event: usize,
        payload: &[f32],
        score: Option<f32>,
        replayed_slot: Option<u32>,
    ) {
        let idx = ctx * self.num_events + event;
        if let Some(slot) = replayed_slot {
            if let Some(stored) = self.buffers[idx].get_mut(slot as usize) {
                if stored.payload == payload {
                    stored.score = score;
                    return;
                }
            }
        }
        self.buffers[idx].push_with(|evicted| match evicted {
            Some(oldest) => {
                oldest.payload.clear();
                oldest.payload.extend_from_slice(payload);
                oldest.score = score;
                None
            }
            None => Some(StoredRealization { payload: payload.to_vec(), score }),
        });
    }

    /// The buffer of (ctx, event), slots in physical order.
    pub fn buffer(&self, ctx: usize, event: usize) -> &Ring<StoredRealization> {
        &self.buffers[ctx * self.num_events + event]
    }

    /// Replay probability of each of the R slots of (ctx, event): ∝ max(score, 0) over the
    /// filled slots, uniform over them when no score is positive, 0 for empty slots.
    pub fn slot_probabilities(&self, ctx: usize, event: usize) -> Vec<f64> {
        let buffer = self.buffer(ctx, event);
        let mut probs = vec![0.0; buffer.capacity()];
        let slots = buffer.slots();
        if slots.is_empty() {
            return probs;
        }
        let weights: Vec<f64> =
            slots.iter().map(|s| s.score.map_or(0.0, |x| f64::from(x).max(0.0))).collect();
        let total: f64 = weights.iter().sum();
        for (r, w) in weights.iter().enumerate() {
            probs[r] = if total > 0.0 { w / total } else { 1.0 / slots.len() as f64 };
        }
        probs
    }

    /// Write `evt_payload` and `evt_probs` of the plan (`[T, L, B, E, R, P]`, `[T, L, B, E, R]`),
    /// whose other entries must be 0. The flat row-major offset of (context, e, r) is
    /// (context·E + e)·R + r, since the context index is itself (τ·L + ℓ)·B + b.
    pub fn fill_plan(&self, plan: &mut Plan) {
        let (t, l, b, e, r, p) = plan.evt_payload.dim();
        if !plan.evt_payload.is_standard_layout() || !plan.evt_probs.is_standard_layout() {
            plan.evt_payload = plan.evt_payload.as_standard_layout().into_owned();
            plan.evt_probs = plan.evt_probs.as_standard_layout().into_owned();
        }
        let (Some(payload), Some(probs)) =
            (plan.evt_payload.as_slice_mut(), plan.evt_probs.as_slice_mut())
        else {
            return; // unreachable: both arrays are in standard layout now
        };
        for ctx in 0..t * l * b {
            for event in 0..e {
                let buffer = self.buffer(ctx, event);
                if buffer.is_empty() {
                    continue;
                }
                let row = (ctx * e + event) * r;
                // slot_probabilities without its allocation (this runs for every buffer, every iteration)
                let slots = buffer.slots();
                let weight = |s: &StoredRealization| s.score.map_or(0.0, |x| f64::from(x).max(0.0));
                let total: f64 = slots.iter().map(weight).sum();
                for (slot, realization) in slots.iter().enumerate().take(r) {
                    probs[row + slot] = if total > 0.0 {
                        (weight(realization) / total) as f32
                    } else {
                        (1.0 / slots.len() as f64) as f32
                    };
                    let at = (row + slot) * p;
                    let n = realization.payload.len().min(p);
                    payload[at..at + n].copy_from_slice(&realization.payload[..n]);
                }
            }
        }
    }

    pub fn is_consistent(&self, num_contexts: usize, num_events: usize, capacity: usize) -> bool {
        self.num_events == num_events
            && self.buffers.len() == num_contexts * num_events
            && self.buffers.iter().all(|ring| ring.capacity() == capacity && ring.is_consistent())
    }
}

/// Reference event draw, mirroring the JAX side: with probability `evt_replay_prob`, and only if
/// the (context, event) buffer holds anything, reuse slot r with probability `evt_probs[…, r]`;
/// otherwise draw fresh (`None`). `context` = (τ, ℓ, b).
pub fn sample_event(
    plan: &Plan,
    context: (usize, usize, usize),
    event: usize,
    rng: &mut impl Rng,
) -> Option<usize> {
    let (tau, level, bucket) = context;
    let probs = plan.evt_probs.slice(ndarray::s![tau, level, bucket, event, ..]);
    let total: f64 = probs.iter().map(|&p| f64::from(p)).sum();
    let replay = rng.random::<f64>() < f64::from(plan.evt_replay_prob);
    if !replay || total.is_nan() || total <= 0.0 {
        return None;
    }
    // Inverse-CDF draw over the (possibly not exactly normalized f32) slot probabilities.
    let target = rng.random::<f64>() * total;
    let mut cumulative = 0.0;
    let mut last_filled = None;
    for (slot, &p) in probs.iter().enumerate() {
        if p > 0.0 {
            cumulative += f64::from(p);
            last_filled = Some(slot);
            if target < cumulative {
                return Some(slot);
            }
        }
    }
    last_filled
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::Dims;

    fn realization(x: f32, score: Option<f32>) -> StoredRealization {
        StoredRealization { payload: vec![x, -x], score }
    }

    #[test]
    fn slot_probabilities_hand_computed() {
        let mut replay = EventReplay::new(2, 2, 4);
        assert_eq!(replay.slot_probabilities(0, 0), vec![0.0; 4]);
        replay.push(1, 0, realization(1.0, Some(1.0)));
        replay.push(1, 0, realization(2.0, Some(3.0)));
        replay.push(1, 0, realization(3.0, Some(-2.0))); // negative scores count as 0
        assert_eq!(replay.slot_probabilities(1, 0), vec![0.25, 0.75, 0.0, 0.0]);
        // All scores 0 → uniform over the filled slots; no score (LP) → uniform as well.
        replay.push(0, 1, realization(1.0, Some(0.0)));
        replay.push(0, 1, realization(2.0, Some(0.0)));
        assert_eq!(replay.slot_probabilities(0, 1), vec![0.5, 0.5, 0.0, 0.0]);
        replay.push(1, 1, realization(1.0, None));
        replay.push(1, 1, realization(2.0, None));
        replay.push(1, 1, realization(3.0, None));
        replay.push(1, 1, realization(4.0, None));
        assert_eq!(replay.slot_probabilities(1, 1), vec![0.25; 4]);
    }

    #[test]
    fn fifo_eviction_keeps_the_latest_realizations_in_their_slots() {
        let mut replay = EventReplay::new(1, 1, 3);
        for x in 1..=5 {
            replay.push(0, 0, realization(x as f32, Some(x as f32)));
        }
        let buffer = replay.buffer(0, 0);
        let fifo: Vec<f32> = buffer.iter_fifo().map(|s| s.payload[0]).collect();
        assert_eq!(fifo, vec![3.0, 4.0, 5.0]);
        let physical: Vec<f32> = buffer.slots().iter().map(|s| s.payload[0]).collect();
        assert_eq!(physical, vec![4.0, 5.0, 3.0]);
        // Scores 4, 5, 3 → probabilities 4/12, 5/12, 3/12 in slots 0, 1, 2.
        let p = replay.slot_probabilities(0, 0);
        for (got, want) in p.iter().zip([4.0 / 12.0, 5.0 / 12.0, 3.0 / 12.0]) {
            assert!((got - want).abs() < 1e-12);
        }
    }

    #[test]
    fn plan_tables_are_zero_padded() {
        let dims = Dims { t: 1, l: 2, b: 1, e: 1, r: 2, p: 3 };
        let mut replay = EventReplay::new(2, 1, 2);
        replay.push(1, 0, realization(0.5, Some(1.0)));
        let mut plan = Plan::uniform(&dims);
        replay.fill_plan(&mut plan);
        assert_eq!(
            plan.evt_payload.slice(ndarray::s![0, 1, 0, 0, 0, ..]).to_vec(),
            vec![0.5, -0.5, 0.0]
        );
        assert_eq!(plan.evt_probs.slice(ndarray::s![0, 1, 0, 0, ..]).to_vec(), vec![1.0, 0.0]);
        assert_eq!(plan.evt_probs.slice(ndarray::s![0, 0, 0, 0, ..]).to_vec(), vec![0.0, 0.0]);
        assert!(
            plan.evt_payload.slice(ndarray::s![0, 0, .., .., .., ..]).iter().all(|&x| x == 0.0)
        );
    }

    #[test]
    fn plan_probabilities_are_slot_probabilities() {
        let dims = Dims { t: 1, l: 3, b: 1, e: 2, r: 3, p: 1 };
        let mut replay = EventReplay::new(3, 2, 3);
        let scores = [Some(1.0), Some(3.0), Some(-2.0), Some(0.0), None, Some(0.25), Some(7.0)];
        for (i, score) in scores.iter().enumerate() {
            replay.push(i % 3, i % 2, realization(i as f32, *score));
        }
        let mut plan = Plan::uniform(&dims);
        replay.fill_plan(&mut plan);
        for ctx in 0..3 {
            for event in 0..2 {
                let want: Vec<f32> =
                    replay.slot_probabilities(ctx, event).iter().map(|&p| p as f32).collect();
                let got = plan.evt_probs.slice(ndarray::s![0, ctx, 0, event, ..]).to_vec();
                assert_eq!(got, want, "context {ctx}, event {event}");
            }
        }
    }
}
