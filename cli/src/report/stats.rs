//! The statistics of the tables: mean ± sample standard deviation over seeds (n − 1), paired
//! differences over shared seeds, and the 95 % Student-t interval mean ± t_{0.975, n−1}·s/√n
//! (paper Sec. 3, Tables 1–3; reporting convention of /work/shared/reference "Result tables").

/// Mean, sample standard deviation (n − 1 denominator; `None` for one value) and count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanSd {
    pub mean: f64,
    pub sd: Option<f64>,
    pub n: usize,
}

/// Mean and sample s.d. of `xs`; `None` when empty.
pub fn mean_sd(xs: &[f64]) -> Option<MeanSd> {
    let n = xs.len();
    if n == 0 {
        return None;
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    let sd = (n >= 2).then(|| {
        let ss: f64 = xs.iter().map(|x| (x - mean).powi(2)).sum();
        (ss / (n - 1) as f64).sqrt()
    });
    Some(MeanSd { mean, sd, n })
}

/// Two-sided 95 % critical values t_{0.975, ν} of Student's t for ν = 1…30 (standard tables,
/// e.g. NIST/SEMATECH e-Handbook of Statistical Methods §1.3.6.7.2; checked against
/// `scipy.stats.t.ppf(0.975, ν)` to 4 decimals).
const T975: [f64; 30] = [
    12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622, 2.2281, 2.2010,
    2.1788, 2.1604, 2.1448, 2.1314, 2.1199, 2.1098, 2.1009, 2.0930, 2.0860, 2.0796, 2.0739, 2.0687,
    2.0639, 2.0595, 2.0555, 2.0518, 2.0484, 2.0452, 2.0423,
];

/// t_{0.975, ν}: the table for ν ≤ 30, beyond it the Cornish–Fisher expansion of the t quantile
/// around z = 1.959964 (Abramowitz & Stegun 26.7.5; error < 1e-4 for ν > 30).
pub fn t_quantile_975(df: usize) -> Option<f64> {
    match df {
        0 => None,
        1..=30 => Some(T975[df - 1]),
        _ => {
            let z: f64 = 1.959_963_985;
            let v = df as f64;
            let g1 = (z.powi(3) + z) / 4.0;
            let g2 = (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / 96.0;
            let g3 = (3.0 * z.powi(7) + 19.0 * z.powi(5) + 17.0 * z.powi(3) - 15.0 * z) / 384.0;
            Some(z + g1 / v + g2 / v.powi(2) + g3 / v.powi(3))
        }
    }
}

/// The 95 % t-interval of the mean of `xs` (needs at least two values).
pub fn t_interval_95(xs: &[f64]) -> Option<(f64, f64)> {
    let m = mean_sd(xs)?;
    let sd = m.sd?;
    let t = t_quantile_975(m.n - 1)?;
    let half = t * sd / (m.n as f64).sqrt();
    Some((m.mean - half, m.mean + half))
}

/// Paired differences a_s − b_s over the keys both have, in key order.
pub fn paired_differences<K: Ord + Clone>(
    a: &std::collections::BTreeMap<K, f64>,
    b: &std::collections::BTreeMap<K, f64>,
) -> Vec<(K, f64)> {
    a.iter().filter_map(|(k, x)| b.get(k).map(|y| (k.clone(), x - y))).collect()
}

/// Total-variation distance ½ Σ |p − q| of two distributions on the same support.
pub fn total_variation(p: &[f64], q: &[f64]) -> f64 {
    0.5 * p.iter().zip(q).map(|(a, b)| (a - b).abs()).sum::<f64>()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    #[test]
    fn mean_and_sample_sd_by_hand() {
        // 1, 2, 3, 4: mean 2.5; squared deviations 2.25 + 0.25 + 0.25 + 2.25 = 5; s² = 5/3.
        let m = mean_sd(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(m.mean, 2.5);
        assert!((m.sd.unwrap() - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(m.n, 4);
        assert_eq!(mean_sd(&[7.0]).unwrap().sd, None);
        assert!(mean_sd(&[]).is_none());
    }

    #[test]
    fn t_interval_reproduces_the_papers_spearman_row() {
        // Table 3: 0.773 ± 0.018 over six seeds → [0.754, 0.792]: 2.5706·0.018/√6 = 0.01889.
        let t = t_quantile_975(5).unwrap();
        let half = t * 0.018 / 6f64.sqrt();
        assert!((half - 0.01889).abs() < 1e-4);
        assert_eq!(format!("{:.3}", 0.773 - half), "0.754");
        assert_eq!(format!("{:.3}", 0.773 + half), "0.792");
        // By hand on data: 1, 2, 3 → mean 2, s = 1, half-width 4.3027/√3 = 2.48417.
        let (lo, hi) = t_interval_95(&[1.0, 2.0, 3.0]).unwrap();
        assert!((lo - (2.0 - 2.48417)).abs() < 1e-4 && (hi - (2.0 + 2.48417)).abs() < 1e-4);
        assert!(t_interval_95(&[1.0]).is_none());
    }

    #[test]
    fn t_quantiles_beyond_the_table_join_it_smoothly() {
        // scipy: t.ppf(0.975, 31) = 2.0395, 40 → 2.0211, 120 → 1.9799.
        assert!((t_quantile_975(31).unwrap() - 2.0395).abs() < 2e-4);
        assert!((t_quantile_975(40).unwrap() - 2.0211).abs() < 2e-4);
        assert!((t_quantile_975(120).unwrap() - 1.9799).abs() < 2e-4);
        assert!(t_quantile_975(0).is_none());
    }

    #[test]
    fn paired_differences_use_shared_seeds_only() {
        let a = BTreeMap::from([(13, 90.0), (19, 92.0), (23, 91.0)]);
        let b = BTreeMap::from([(13, 93.0), (19, 93.5), (31, 80.0)]);
        assert_eq!(paired_differences(&a, &b), [(13, -3.0), (19, -1.5)]);
        assert!((total_variation(&[0.5, 0.5, 0.0], &[0.25, 0.25, 0.5]) - 0.5).abs() < 1e-12);
    }
}
