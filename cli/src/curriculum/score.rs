//! Context scores S_j(z) from a context's buffered episode scores (paper Eq. 8, Sec. 2.4).
//!
//! * [`buffer_mean`]: S_j(z) = (1/|B_j(z)|) Σ_{e ∈ B_j(z)} s̄_e — PSC (s = R̂_α^disc), QC-mean
//!   (s = μ̂) and PLR (mean |GAE|).
//! * [`upper_tail_mean`]: the empirical-CVaR ablation, the mean of the largest
//!   max(1, ⌈α n_z⌉) realized safety returns G_0^c among the n_z buffered episodes.
//!
//! [`tail_count`] computes ⌈α n⌉ robustly: α comes from a decimal literal in the config
//! (0.05, 0.07, 0.25), so when α·n is an integer in exact arithmetic the float product may land
//! one ulp above it (0.07·100 = 7.000000000000001) and a plain `ceil` would take one value too many.

/// Relative distance from an integer below which α·n is taken to *be* that integer.
/// A genuinely non-integer α·n this close to an integer would need α with ≳ 9 significant digits.
const INTEGER_TOLERANCE: f64 = 1e-9;

/// k = max(1, ⌈α·n⌉), clamped to n (for n ≥ 1); exact when α·n is an integer in decimal arithmetic.
///
/// Also the convention of the critic's readout k_α = ⌈αK⌉ (Eq. 7): ⌈0.05·32⌉ = 2, ⌈0.25·32⌉ = 8.
pub fn tail_count(alpha: f64, n: usize) -> usize {
    if n == 0 {
        return 0;
    }
    let x = alpha * n as f64;
    let nearest = x.round();
    let ceil = if (x - nearest).abs() <= INTEGER_TOLERANCE * nearest.abs().max(1.0) {
        nearest
    } else {
        x.ceil()
    };
    // `ceil` is finite and in [0, n] for α ∈ (0, 1]; the casts cannot truncate meaningfully.
    (ceil.max(1.0) as usize).min(n)
}

/// S_j(z) of Eq. 8: the mean of the buffered episode scores, `None` for an empty buffer.
pub fn buffer_mean<'a>(scores: impl IntoIterator<Item = &'a f32>) -> Option<f64> {
    let (sum, n) =
        scores.into_iter().fold((0.0_f64, 0_usize), |(s, n), &x| (s + f64::from(x), n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// Empirical upper-tail CVaR: the mean of the largest max(1, ⌈α n⌉) of the n values.
/// Ties need no rule: tied values are equal, so which of them are taken does not change the mean.
pub fn upper_tail_mean<'a>(values: impl IntoIterator<Item = &'a f32>, alpha: f64) -> Option<f64> {
    let mut sorted: Vec<f64> = values.into_iter().map(|&x| f64::from(x)).collect();
    if sorted.is_empty() {
        return None;
    }
    sorted.sort_by(|a, b| b.total_cmp(a));
    let k = tail_count(alpha, sorted.len());
    Some(sorted[..k].iter().sum::<f64>() / k as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tail_count_integer_products_do_not_round_up() {
        // The paper's readout: K = 32 quantiles, α = 0.05 → ⌈1.6⌉ = 2.
        assert_eq!(tail_count(0.05, 32), 2);
        // 0.25·32 = 8 exactly: 8 quantiles, not 9.
        assert_eq!(tail_count(0.25, 32), 8);
        // 0.07·100 evaluates to 7.000000000000001 in f64; the intended value is 7.
        assert!(std::hint::black_box(0.07_f64) * 100.0 > 7.0);
        assert_eq!(tail_count(0.07, 100), 7);
        assert_eq!(tail_count(0.1, 30), 3);
        assert_eq!(tail_count(0.05, 20), 1);
        assert_eq!(tail_count(0.05, 21), 2); // 1.05 → 2
        assert_eq!(tail_count(0.05, 128), 7); // 6.4 → 7
    }

    #[test]
    fn tail_count_takes_at_least_one_and_at_most_n() {
        // n_z < 1/α: ⌈0.05·10⌉ = ⌈0.5⌉ = 1, and max(1, ·) keeps one even for a tiny product.
        assert_eq!(tail_count(0.05, 10), 1);
        assert_eq!(tail_count(1e-6, 3), 1);
        assert_eq!(tail_count(1.0, 5), 5);
        assert_eq!(tail_count(0.05, 0), 0);
    }

    #[test]
    fn buffer_mean_hand_computed() {
        assert_eq!(buffer_mean(&[1.0, 2.0, 6.0]), Some(3.0));
        assert_eq!(buffer_mean(&[]), None);
    }

    #[test]
    fn empirical_cvar_hand_computed() {
        // n = 4 < 1/α = 20 → k = 1: the maximum.
        assert_eq!(upper_tail_mean(&[0.5, 2.0, 1.0, 0.25], 0.05), Some(2.0));
        // α = 0.5, n = 4 → k = 2: mean of {2.0, 1.0}.
        assert_eq!(upper_tail_mean(&[0.5, 2.0, 1.0, 0.25], 0.5), Some(1.5));
        // Ties at the cut: values {3, 3, 3, 1}, k = 2 → 3 whichever two 3s are taken.
        assert_eq!(upper_tail_mean(&[3.0, 1.0, 3.0, 3.0], 0.5), Some(3.0));
        // α·n exactly integer: α = 0.25, n = 8 → k = 2 (not 3): mean of {8, 7}.
        let v: Vec<f32> = (1..=8).map(|x| x as f32).collect();
        assert_eq!(upper_tail_mean(&v, 0.25), Some(7.5));
        // α = 0.07, n = 100 → k = 7: values 1..=100, top 7 = 94..=100, mean 97.
        let v: Vec<f32> = (1..=100).map(|x| x as f32).collect();
        assert_eq!(upper_tail_mean(&v, 0.07), Some(97.0));
        assert_eq!(upper_tail_mean(&[], 0.05), None);
    }
}
