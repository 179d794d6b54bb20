//! What of a plan's event tables to send to the backend: at paper dims `evt_payload` and
//! `evt_probs` are 6 MB together, and from one iteration to the next only the buffers of the
//! contexts whose episodes ended change (none before any env has graduated). [`EventTablesSent`]
//! remembers what the backend holds and gives the rows of the contexts that changed since.

use std::borrow::Cow;

use crate::types::Plan;

/// The event tables of one plan as the backend must receive them.
#[derive(Debug, Clone, PartialEq)]
pub enum EventTables<'a> {
    /// Both tables whole (the first plan, or when most contexts changed), row-major: borrowed
    /// from the plan (copied only from tables that are not in standard layout).
    Whole { payload: Cow<'a, [f32]>, probs: Cow<'a, [f32]> },
    /// The rows of the flat contexts (τ·L + ℓ)·B + b that changed, in increasing order:
    /// `payload` holds `contexts.len() × E·R·P` values, `probs` `contexts.len() × E·R`.
    Rows { contexts: Vec<i32>, payload: Vec<f32>, probs: Vec<f32> },
}

/// The event tables the backend holds (what the last [`EventTablesSent::next`] returned, applied).
#[derive(Debug, Default, Clone)]
pub struct EventTablesSent {
    held: Option<(Vec<f32>, Vec<f32>)>,
}

impl EventTablesSent {
    /// What to send for `plan`, remembering its tables as held by the backend. Call
    /// [`EventTablesSent::forget`] if the send then fails, so the next one is whole again.
    pub fn next<'a>(&mut self, plan: &'a Plan) -> EventTables<'a> {
        fn row_major<'a, D: ndarray::Dimension>(a: &'a ndarray::Array<f32, D>) -> Cow<'a, [f32]> {
            match a.as_slice() {
                Some(values) => Cow::Borrowed(values),
                None => Cow::Owned(a.iter().copied().collect()),
            }
        }
        let (payload, probs) = (row_major(&plan.evt_payload), row_major(&plan.evt_probs));
        let contexts = plan.ctx_probs.len();
        let (payload, probs) = (&payload, &probs);
        let whole = || EventTables::Whole { payload: payload.clone(), probs: probs.clone() };
        let Some((held_payload, held_probs)) =
            self.held.as_mut().filter(|(p, q)| p.len() == payload.len() && q.len() == probs.len())
        else {
            self.held = Some((payload.to_vec(), probs.to_vec()));
            return whole();
        };
        let changed = changed_rows(held_payload, payload, held_probs, probs, contexts);
        let (pr, qr) = (payload.len() / contexts.max(1), probs.len() / contexts.max(1));
        // The held copy follows the plan row by row: no 6 MB copy per iteration.
        for &c in &changed {
            held_payload[c * pr..(c + 1) * pr].copy_from_slice(&payload[c * pr..(c + 1) * pr]);
            held_probs[c * qr..(c + 1) * qr].copy_from_slice(&probs[c * qr..(c + 1) * qr]);
        }
        // Rows only pay off while they are a minority of the table.
        if changed.len() * 2 > contexts {
            return whole();
        }
        EventTables::Rows {
            contexts: changed.iter().map(|&c| c as i32).collect(),
            payload: changed
                .iter()
                .flat_map(|&c| &payload[c * pr..(c + 1) * pr])
                .copied()
                .collect(),
            probs: changed.iter().flat_map(|&c| &probs[c * qr..(c + 1) * qr]).copied().collect(),
        }
    }

    /// The backend's tables are unknown (a failed send): the next plan goes whole.
    pub fn forget(&mut self) {
        self.held = None;
    }
}

/// Flat contexts whose payload rows or probability rows differ (bitwise, so a NaN never hides a
/// change and -0.0 vs 0.0 is one).
fn changed_rows(
    old_p: &[f32],
    new_p: &[f32],
    old_q: &[f32],
    new_q: &[f32],
    contexts: usize,
) -> Vec<usize> {
    if contexts == 0 {
        return Vec::new();
    }
    let (pr, qr) = (new_p.len() / contexts, new_q.len() / contexts);
    let differs = |a: &[f32], b: &[f32]| a.iter().zip(b).any(|(x, y)| x.to_bits() != y.to_bits());
    (0..contexts)
        .filter(|&c| {
            differs(&old_p[c * pr..(c + 1) * pr], &new_p[c * pr..(c + 1) * pr])
                || differs(&old_q[c * qr..(c + 1) * qr], &new_q[c * qr..(c + 1) * qr])
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::types::Dims;

    fn dims() -> Dims {
        Dims { t: 2, l: 2, b: 2, e: 2, r: 3, p: 2 }
    }

    /// Apply what was sent to a copy of the backend's tables, as the Python side does.
    fn apply(tables: &EventTables, held: &mut (Vec<f32>, Vec<f32>), d: &Dims) {
        let (pr, qr) = (d.e * d.r * d.p, d.e * d.r);
        match tables {
            EventTables::Whole { payload, probs } => *held = (payload.to_vec(), probs.to_vec()),
            EventTables::Rows { contexts, payload, probs } => {
                for (i, &c) in contexts.iter().enumerate() {
                    let c = c as usize;
                    held.0[c * pr..(c + 1) * pr].copy_from_slice(&payload[i * pr..(i + 1) * pr]);
                    held.1[c * qr..(c + 1) * qr].copy_from_slice(&probs[i * qr..(i + 1) * qr]);
                }
            }
        }
    }

    #[test]
    fn first_plan_is_whole_then_unchanged_is_zero_rows_then_changed_rows_only() {
        let d = dims();
        let mut sent = EventTablesSent::default();
        let mut plan = Plan::uniform(&d);
        assert!(matches!(sent.next(&plan), EventTables::Whole { .. }));
        assert_eq!(
            sent.next(&plan),
            EventTables::Rows { contexts: vec![], payload: vec![], probs: vec![] }
        );
        // Context (τ=1, ℓ=0, b=1) = flat 5: one payload value; context 2: one probability.
        plan.evt_payload[[1, 0, 1, 1, 2, 0]] = 0.5;
        plan.evt_probs[[0, 1, 0, 0, 1]] = 1.0;
        let EventTables::Rows { contexts, payload, probs } = sent.next(&plan) else {
            panic!("expected rows");
        };
        assert_eq!(contexts, vec![2, 5]);
        assert_eq!(payload.len(), 2 * 12);
        assert_eq!(probs.len(), 2 * 6);
        assert_eq!(payload[12 + (3 + 2) * 2], 0.5); // row 1 = context 5, (e=1)·R + (r=2), p=0
        assert_eq!(probs[1], 1.0); // row 0 = context 2, e=0, r=1
    }

    #[test]
    fn a_majority_of_changed_contexts_goes_whole_and_forget_resends_whole() {
        let d = dims();
        let mut sent = EventTablesSent::default();
        let mut plan = Plan::uniform(&d);
        sent.next(&plan);
        plan.evt_probs.fill(0.25); // every context changed
        assert!(matches!(sent.next(&plan), EventTables::Whole { .. }));
        sent.forget();
        assert!(matches!(sent.next(&plan), EventTables::Whole { .. }));
    }

    #[test]
    fn applying_what_was_sent_always_reproduces_the_plan() {
        use rand::{Rng, SeedableRng};
        let d = dims();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut sent = EventTablesSent::default();
        let mut held = (Vec::new(), Vec::new());
        let mut plan = Plan::uniform(&d);
        for _ in 0..200 {
            // Change a random handful of entries (sometimes none, sometimes many).
            for _ in 0..rng.random_range(0..12) {
                let i = rng.random_range(0..plan.evt_payload.len());
                plan.evt_payload.as_slice_mut().unwrap()[i] = rng.random();
                let j = rng.random_range(0..plan.evt_probs.len());
                plan.evt_probs.as_slice_mut().unwrap()[j] = rng.random();
            }
            let tables = sent.next(&plan);
            apply(&tables, &mut held, &d);
            assert_eq!(held.0, plan.evt_payload.as_slice().unwrap());
            assert_eq!(held.1, plan.evt_probs.as_slice().unwrap());
        }
    }
}
