//! The context table p_j^ctx(ℓ, b | τ) of one terrain type, for every method (paper Eq. 9–10).
//!
//! One function, [`context_distribution`], serves all six methods. A method enters only through
//! (a) the per-context score it supplies in [`ContextSignals::score`] (S_j(z) of Eq. 8 for
//! PSC / QC-mean / empirical CVaR / PLR, LP(z) for LP, nothing for the Baseline) and (b) its
//! [`Transform`]:
//!
//! * `SafetyMixture` (PSC and its ablations), Eq. 10 then Eq. 9:
//!   P = λ_S·S̃ + λ_a·ã + λ_u·ũ, each signal min–max normalized over the support
//!   ([`min_max_normalize`]); p = ε·U + (1−ε)·P/ΣP; ΣP = 0 → p = U.
//! * `RankStaleness` (PLR, Jiang et al. 2021): h = rank^(−1/β) over the scored contexts,
//!   P_S = h/Σh, P_C = a/Σa, P_replay = (1−ρ)·P_S + ρ·P_C; unscored contexts take the mass of
//!   PLR's "sample an unseen level" branch (see [`context_distribution`]).
//! * `Softmax` (LP, Li, Li & Hutter 2026, their Eq. 7): p = softmax(LP/β).
//! * `Uniform` (Baseline): U over the support.
//!
//! All inputs and outputs are over the L·B contexts of one τ, flat index ℓ·B + b; contexts outside
//! the support get probability 0 and every distribution sums to 1 over the support.

/// Relative tolerance under which two signal values count as equal (a "constant" signal in the
/// min–max normalization, a tie in PLR's ranking). Context scores are means over ring buffers;
/// the same multiset summed in another order can differ in the last ulp, and that must not turn
/// "all contexts equal" into a 0-vs-1 normalization or a rank-1-vs-rank-2 split (1024× at β = 0.1).
const EQUAL_TOLERANCE: f64 = 1e-9;

fn same_value(a: f64, b: f64) -> bool {
    (a - b).abs() <= EQUAL_TOLERANCE * a.abs().max(b.abs())
}

/// What the priority of one context z = (τ, ℓ, b) is computed from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContextSignals {
    /// The method's context score: S_j(z) (Eq. 8) or LP(z); `None` when z has no scored episode
    /// (for LP: when either stage estimate is missing).
    pub score: Option<f64>,
    /// a_ℓ: env steps since level ℓ of this τ was last selected (Eq. 10).
    pub staleness: f64,
    /// u_ℓ = (1 + n_ℓ)^−1 with n_ℓ the cumulative scored-episode count of level ℓ (Eq. 10).
    pub coverage: f64,
}

/// How a method turns signals into a distribution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Transform {
    /// U over the support (Baseline).
    Uniform,
    /// Eq. 9–10 (PSC, QC-mean, empirical CVaR).
    SafetyMixture { epsilon: f64, lambda_score: f64, lambda_staleness: f64, lambda_coverage: f64 },
    /// PLR's rank transform with temperature β, mixed with staleness by ρ.
    RankStaleness { beta: f64, rho: f64 },
    /// LP's softmax with temperature β.
    Softmax { beta: f64 },
}

/// p_j^ctx(· | τ) over the L·B contexts of one terrain type.
///
/// `support[i]` marks the admissible contexts E_τ,j; `signals[i]` are their signals (entries
/// outside the support are ignored). Returns probabilities summing to 1 over the support (0
/// elsewhere); an empty support gives all zeros.
///
/// PLR and unscored contexts: PLR samples an unseen level with probability 1 − (fraction of
/// levels seen) and replays a seen one by P_replay otherwise (level-replay's "proportionate"
/// schedule). Here the marginal of that rule is used: with f = |scored| / |support|,
/// p(z) = f·P_replay(z) for scored z and (1 − f)/|unscored| for unscored z. Once every admissible
/// context is scored this is exactly P = (1 − ρ)·P_S + ρ·P_C; PLR needs no extra ε mixing because
/// ρ·P_C and the unseen branch already keep every context reachable.
pub fn context_distribution(
    support: &[bool],
    signals: &[ContextSignals],
    transform: Transform,
) -> Vec<f64> {
    debug_assert_eq!(support.len(), signals.len());
    let admissible: Vec<usize> = (0..support.len()).filter(|&i| support[i]).collect();
    let mut table = vec![0.0; support.len()];
    if admissible.is_empty() {
        return table;
    }
    let sig: Vec<ContextSignals> = admissible.iter().map(|&i| signals[i]).collect();
    let probs = match transform {
        Transform::Uniform => uniform(sig.len()),
        Transform::SafetyMixture { epsilon, lambda_score, lambda_staleness, lambda_coverage } => {
            let score = min_max_normalize(&sig.iter().map(|s| s.score).collect::<Vec<_>>());
            let stale =
                min_max_normalize(&sig.iter().map(|s| Some(s.staleness)).collect::<Vec<_>>());
            let cover =
                min_max_normalize(&sig.iter().map(|s| Some(s.coverage)).collect::<Vec<_>>());
            let priority: Vec<f64> = (0..sig.len())
                .map(|i| {
                    lambda_score * score[i]
                        + lambda_staleness * stale[i]
                        + lambda_coverage * cover[i]
                })
                .collect();
            epsilon_mixture(&priority, epsilon)
        }
        Transform::RankStaleness { beta, rho } => rank_staleness(&sig, beta, rho),
        Transform::Softmax { beta } => {
            softmax(&sig.iter().map(|s| s.score.unwrap_or(0.0) / beta).collect::<Vec<_>>())
        }
    };
    for (&i, p) in admissible.iter().zip(probs) {
        table[i] = p;
    }
    table
}

/// The uniform distribution over n entries.
pub fn uniform(n: usize) -> Vec<f64> {
    vec![1.0 / n as f64; n]
}

/// Min–max normalization over the present entries (the tilde of Eq. 10): (x − min)/(max − min).
/// Missing entries (no scored episode) get 0, and a constant signal (max − min within the relative
/// tolerance) normalizes to 0 everywhere, so it does not move the distribution.
pub fn min_max_normalize(values: &[Option<f64>]) -> Vec<f64> {
    let present = values.iter().flatten();
    let lo = present.clone().copied().fold(f64::INFINITY, f64::min);
    let hi = present.copied().fold(f64::NEG_INFINITY, f64::max);
    if hi <= lo || same_value(hi, lo) {
        return vec![0.0; values.len()];
    }
    values.iter().map(|v| v.map_or(0.0, |x| (x - lo) / (hi - lo))).collect()
}

/// Eq. 9 over the support: ε·U + (1 − ε)·P/ΣP, and U alone when ΣP = 0 (uninformative priorities).
pub fn epsilon_mixture(priority: &[f64], epsilon: f64) -> Vec<f64> {
    let n = priority.len();
    let total: f64 = priority.iter().sum();
    if total.is_nan() || total <= 0.0 || total.is_infinite() {
        return uniform(n);
    }
    priority.iter().map(|p| epsilon / n as f64 + (1.0 - epsilon) * p / total).collect()
}

/// Competition ranks (rank 1 = highest score). Tied scores (equal within the relative tolerance
/// of the group's first value) share the best rank of their group and the next group continues
/// after them (1, 1, 3): deterministic and independent of the contexts' order, so equal scores
/// get equal weight instead of an index-dependent split.
pub fn competition_ranks(scores: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    let mut ranks = vec![0; scores.len()];
    let mut group_top = f64::NAN;
    let mut group_rank = 0;
    for (position, &i) in order.iter().enumerate() {
        if position == 0 || !same_value(group_top, scores[i]) {
            group_top = scores[i];
            group_rank = position + 1;
        }
        ranks[i] = group_rank;
    }
    ranks
}

/// PLR's score distribution P_S: h = rank^(−1/β), normalized.
pub fn rank_weights(scores: &[f64], beta: f64) -> Vec<f64> {
    let h: Vec<f64> =
        competition_ranks(scores).iter().map(|&r| (r as f64).powf(-1.0 / beta)).collect();
    let total: f64 = h.iter().sum();
    h.iter().map(|x| x / total).collect()
}

/// PLR's staleness distribution P_C = a/Σa, uniform when every staleness is 0.
pub fn staleness_weights(staleness: &[f64]) -> Vec<f64> {
    let total: f64 = staleness.iter().sum();
    if total.is_nan() || total <= 0.0 {
        return uniform(staleness.len());
    }
    staleness.iter().map(|a| a / total).collect()
}

fn rank_staleness(sig: &[ContextSignals], beta: f64, rho: f64) -> Vec<f64> {
    let scored: Vec<usize> = (0..sig.len()).filter(|&i| sig[i].score.is_some()).collect();
    if scored.is_empty() {
        return uniform(sig.len());
    }
    let scores: Vec<f64> = scored.iter().map(|&i| sig[i].score.unwrap_or(0.0)).collect();
    let staleness: Vec<f64> = scored.iter().map(|&i| sig[i].staleness).collect();
    let p_score = rank_weights(&scores, beta);
    let p_stale = staleness_weights(&staleness);
    let seen = scored.len() as f64 / sig.len() as f64;
    let unseen = sig.len() - scored.len();
    let mut probs = vec![if unseen > 0 { (1.0 - seen) / unseen as f64 } else { 0.0 }; sig.len()];
    for (k, &i) in scored.iter().enumerate() {
        probs[i] = seen * ((1.0 - rho) * p_score[k] + rho * p_stale[k]);
    }
    probs
}

/// softmax(x) = exp(x − max x) / Σ exp(x − max x) (shifted for overflow safety).
pub fn softmax(x: &[f64]) -> Vec<f64> {
    let top = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = x.iter().map(|v| (v - top).exp()).collect();
    let total: f64 = e.iter().sum();
    e.iter().map(|v| v / total).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64]) {
        assert_eq!(a.len(), b.len(), "{a:?} vs {b:?}");
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-12, "{a:?} vs {b:?}");
        }
    }

    fn sig(score: Option<f64>, staleness: f64, coverage: f64) -> ContextSignals {
        ContextSignals { score, staleness, coverage }
    }

    const PSC: Transform = Transform::SafetyMixture {
        epsilon: 0.3,
        lambda_score: 0.7,
        lambda_staleness: 0.2,
        lambda_coverage: 0.1,
    };

    #[test]
    fn min_max_hand_computed() {
        close(&min_max_normalize(&[Some(1.0), Some(3.0), Some(2.0)]), &[0.0, 1.0, 0.5]);
        // Missing entries get 0 and do not take part in min/max.
        close(&min_max_normalize(&[Some(-1.0), None, Some(3.0)]), &[0.0, 0.0, 1.0]);
        // A constant signal normalizes to 0, also up to float noise.
        close(&min_max_normalize(&[Some(2.0), Some(2.0)]), &[0.0, 0.0]);
        close(&min_max_normalize(&[Some(0.1), Some(0.1 + 1e-17)]), &[0.0, 0.0]);
        close(&min_max_normalize(&[Some(0.3), Some(0.1 + 0.2)]), &[0.0, 0.0]);
        close(&min_max_normalize(&[None, None]), &[0.0, 0.0]);
    }

    #[test]
    fn epsilon_mixture_hand_computed() {
        // ε = 0.3, P = (1, 3, 0): 0.1 + 0.7·(1/4, 3/4, 0).
        close(&epsilon_mixture(&[1.0, 3.0, 0.0], 0.3), &[0.275, 0.625, 0.1]);
        // ΣP = 0 → uniform, whatever ε.
        close(&epsilon_mixture(&[0.0, 0.0], 0.3), &[0.5, 0.5]);
        close(&epsilon_mixture(&[0.0, 2.0], 1.0), &[0.5, 0.5]);
        close(&epsilon_mixture(&[0.0, 2.0], 0.0), &[0.0, 1.0]);
    }

    #[test]
    fn psc_combination_hand_computed() {
        // Three admissible contexts and one outside the support.
        //   score      (1, 3, none, 9)  → S̃ = (0, 1, 0)       (context 3 is outside: ignored)
        //   staleness  (0, 0, 100, 0)   → ã = (0, 0, 1)
        //   coverage   (1/2, 1/4, 1, …) → ũ = (1/3, 0, 1)
        // P = 0.7·S̃ + 0.2·ã + 0.1·ũ = (1/30, 0.7, 0.3), ΣP = 31/30
        // p = 0.1 + 0.7·P/ΣP = (0.1 + 0.7/31, 0.1 + 0.7·21/31, 0.1 + 0.7·9/31), 0.
        let signals = [
            sig(Some(1.0), 0.0, 0.5),
            sig(Some(3.0), 0.0, 0.25),
            sig(None, 100.0, 1.0),
            sig(Some(9.0), 0.0, 0.1),
        ];
        let p = context_distribution(&[true, true, true, false], &signals, PSC);
        close(&p, &[0.1 + 0.7 / 31.0, 0.1 + 0.7 * 21.0 / 31.0, 0.1 + 0.7 * 9.0 / 31.0, 0.0]);
        close(&[p.iter().sum::<f64>()], &[1.0]);
    }

    #[test]
    fn psc_all_equal_signals_give_uniform() {
        let signals = [sig(Some(0.4), 5.0, 0.5); 4];
        let p = context_distribution(&[true, true, false, true], &signals, PSC);
        close(&p, &[1.0 / 3.0, 1.0 / 3.0, 0.0, 1.0 / 3.0]);
    }

    #[test]
    fn competition_ranks_and_rank_weights_hand_computed() {
        assert_eq!(competition_ranks(&[0.2, 0.9, 0.5]), vec![3, 1, 2]);
        assert_eq!(competition_ranks(&[0.5, 0.9, 0.5, 0.1]), vec![2, 1, 2, 4]);
        assert_eq!(competition_ranks(&[0.3, 0.1 + 0.2]), vec![1, 1]);
        // β = 1: h = (1/3, 1, 1/2) / (11/6).
        close(&rank_weights(&[0.2, 0.9, 0.5], 1.0), &[2.0 / 11.0, 6.0 / 11.0, 3.0 / 11.0]);
        // β = 0.5: h = rank^-2 = (1/9, 1, 1/4), Σ = 49/36.
        close(&rank_weights(&[0.2, 0.9, 0.5], 0.5), &[4.0 / 49.0, 36.0 / 49.0, 9.0 / 49.0]);
        // β = 0.1: rank 2 gets 2^-10 of rank 1.
        let w = rank_weights(&[1.0, 0.0], 0.1);
        close(&[w[1] / w[0]], &[1.0 / 1024.0]);
    }

    #[test]
    fn plr_mixture_hand_computed() {
        // All scored: β = 1, ρ = 0.1; scores (0.2, 0.9, 0.5) → P_S = (2, 6, 3)/11;
        // staleness (1, 0, 3) → P_C = (1/4, 0, 3/4).
        let signals =
            [sig(Some(0.2), 1.0, 0.0), sig(Some(0.9), 0.0, 0.0), sig(Some(0.5), 3.0, 0.0)];
        let plr = Transform::RankStaleness { beta: 1.0, rho: 0.1 };
        let p = context_distribution(&[true; 3], &signals, plr);
        close(
            &p,
            &[0.9 * 2.0 / 11.0 + 0.1 * 0.25, 0.9 * 6.0 / 11.0, 0.9 * 3.0 / 11.0 + 0.1 * 0.75],
        );
        // Staleness all zero → P_C uniform.
        let signals = [sig(Some(0.2), 0.0, 0.0), sig(Some(0.9), 0.0, 0.0)];
        let p = context_distribution(&[true; 2], &signals, plr);
        close(&p, &[0.9 / 3.0 + 0.05, 0.9 * 2.0 / 3.0 + 0.05]);
    }

    #[test]
    fn plr_unscored_contexts_take_the_unseen_branch() {
        // 2 of 4 admissible contexts scored → f = 1/2: the two unscored share 1/2 uniformly, the
        // scored share 1/2 by P_replay (β = 1, ρ = 0.5, scores (1, 2) → P_S = (1/3, 2/3),
        // staleness (2, 2) → P_C = (1/2, 1/2)).
        let signals = [
            sig(Some(1.0), 2.0, 0.0),
            sig(None, 9.0, 0.0),
            sig(Some(2.0), 2.0, 0.0),
            sig(None, 0.0, 0.0),
            sig(Some(7.0), 0.0, 0.0), // outside the support
        ];
        let plr = Transform::RankStaleness { beta: 1.0, rho: 0.5 };
        let p = context_distribution(&[true, true, true, true, false], &signals, plr);
        close(&p, &[0.5 * (0.5 / 3.0 + 0.25), 0.25, 0.5 * (0.5 * 2.0 / 3.0 + 0.25), 0.25, 0.0]);
        // Nothing scored: uniform.
        let signals = [sig(None, 0.0, 0.0); 2];
        close(&context_distribution(&[true; 2], &signals, plr), &[0.5, 0.5]);
    }

    #[test]
    fn lp_softmax_hand_computed() {
        // β = 0.5, LP = (0.5, 0, missing, −0.5) → softmax(1, 0, 0, −1).
        let signals = [
            sig(Some(0.5), 0.0, 0.0),
            sig(Some(0.0), 0.0, 0.0),
            sig(None, 0.0, 0.0),
            sig(Some(-0.5), 0.0, 0.0),
        ];
        let p = context_distribution(&[true; 4], &signals, Transform::Softmax { beta: 0.5 });
        let e = std::f64::consts::E;
        let z = e + 2.0 + 1.0 / e;
        close(&p, &[e / z, 1.0 / z, 1.0 / z, 1.0 / e / z]);
        // Large progress values do not overflow.
        let signals = [sig(Some(1e4), 0.0, 0.0), sig(Some(0.0), 0.0, 0.0)];
        let p = context_distribution(&[true; 2], &signals, Transform::Softmax { beta: 0.5 });
        close(&p, &[1.0, 0.0]);
    }

    #[test]
    fn uniform_and_empty_support() {
        let signals = [sig(Some(1.0), 0.0, 0.0); 3];
        close(
            &context_distribution(&[true, false, true], &signals, Transform::Uniform),
            &[0.5, 0.0, 0.5],
        );
        close(&context_distribution(&[false; 3], &signals, PSC), &[0.0, 0.0, 0.0]);
    }
}
