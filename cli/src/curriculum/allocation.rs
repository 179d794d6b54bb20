//! Empirical allocation A: where the env steps of one iteration actually went (paper Fig. 1b,
//! ΔA_{ℓ,t} = A^PSC_{ℓ,t} − A^LP_{ℓ,t}, and its total-variation distance).
//!
//! One [`AllocationRow`] per iteration is appended to RUN_DIR/allocation.jsonl by the run loop.
//! It carries three normalizations of the same `[T, L, B]` occupancy (env steps per context):
//! * `type_level[τ][ℓ]` = A_{ℓ,τ}: the joint distribution over the terrain grid (Σ over τ, ℓ = 1),
//!   the quantity of Fig. 1b — averaging rows over a late-training window (weighted by
//!   `env_steps`) and subtracting two methods gives ΔA, half the L1 norm of the difference is TV;
//! * `level[ℓ]`: its level marginal (how much experience each difficulty level received);
//! * `context[τ][ℓ][b]` = A(ℓ, b | τ): per terrain type, comparable with the plan's ctx_probs.
//!
//! A slice without any env step (τ with no envs) is all zeros rather than NaN.

use ndarray::Array3;
use serde::{Deserialize, Serialize};

/// One line of allocation.jsonl.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AllocationRow {
    pub iteration: u64,
    /// Σ occupancy: env steps of the iteration.
    pub env_steps: f64,
    /// A(ℓ) = Σ_{τ,b} occ / Σ occ.
    pub level: Vec<f64>,
    /// A_{ℓ,τ} = Σ_b occ[τ, ℓ, b] / Σ occ, indexed `[τ][ℓ]`.
    pub type_level: Vec<Vec<f64>>,
    /// A(ℓ, b | τ) = occ[τ, ℓ, b] / Σ_{ℓ,b} occ[τ, ·, ·], indexed `[τ][ℓ][b]`.
    pub context: Vec<Vec<Vec<f64>>>,
}

fn ratio(x: f64, total: f64) -> f64 {
    if total > 0.0 { x / total } else { 0.0 }
}

/// The allocation of one iteration from its `[T, L, B]` occupancy.
pub fn allocation_row(iteration: u64, occupancy: &Array3<f32>) -> AllocationRow {
    let (t, l, b) = occupancy.dim();
    let occ = |tau: usize, level: usize, bucket: usize| {
        f64::from(occupancy[[tau, level, bucket]]).max(0.0)
    };
    let per_level = |tau: usize, level: usize| (0..b).map(|k| occ(tau, level, k)).sum::<f64>();
    let per_type: Vec<f64> = (0..t).map(|tau| (0..l).map(|lv| per_level(tau, lv)).sum()).collect();
    let total: f64 = per_type.iter().sum();
    AllocationRow {
        iteration,
        env_steps: total,
        level: (0..l).map(|lv| ratio((0..t).map(|tau| per_level(tau, lv)).sum(), total)).collect(),
        type_level: (0..t)
            .map(|tau| (0..l).map(|lv| ratio(per_level(tau, lv), total)).collect())
            .collect(),
        context: (0..t)
            .map(|tau| {
                (0..l)
                    .map(|lv| (0..b).map(|k| ratio(occ(tau, lv, k), per_type[tau])).collect())
                    .collect()
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn allocation_hand_computed() {
        // T = 2, L = 2, B = 1; τ = 0 spent (30, 10) steps on levels (0, 1), τ = 1 (0, 60).
        let occ = Array3::from_shape_vec((2, 2, 1), vec![30.0, 10.0, 0.0, 60.0]).expect("shape");
        let row = allocation_row(7, &occ);
        assert_eq!(row.iteration, 7);
        assert_eq!(row.env_steps, 100.0);
        assert_eq!(row.level, vec![0.3, 0.7]);
        assert_eq!(row.type_level, vec![vec![0.3, 0.1], vec![0.0, 0.6]]);
        assert_eq!(row.context, vec![vec![vec![0.75], vec![0.25]], vec![vec![0.0], vec![1.0]]]);
        let json = serde_json::to_value(&row).expect("serializable");
        assert_eq!(json["level"][1], 0.7);
    }

    #[test]
    fn empty_occupancy_is_all_zero() {
        let row = allocation_row(0, &Array3::zeros((1, 2, 2)));
        assert_eq!(row.env_steps, 0.0);
        assert_eq!(row.level, vec![0.0, 0.0]);
        assert_eq!(row.context, vec![vec![vec![0.0, 0.0], vec![0.0, 0.0]]]);
    }
}
