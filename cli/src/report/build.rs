//! The paper-style tables from a cohort of evaluated runs (paper Sec. 3, Tables 1–3):
//! 1. success (%) per evaluation condition × method, mean ± s.d. over seeds, bold best mean;
//! 2. safety-priority ablation: success averaged over the six conditions within each seed,
//!    mean ± s.d., and the paired difference against PSC over shared seeds;
//! 3. critic diagnostics: mean ± s.d. and 95 % t-interval over seeds.
//!
//! Nothing is dropped silently: a run without an evaluation (or a seed with no run) is listed as
//! MISSING under every table, cells computed from fewer seeds than the cohort has show their `n`,
//! and conditions evaluated on different assignments are flagged.

use std::collections::{BTreeMap, BTreeSet};

use crate::report::runs::{CLEAN_CONDITIONS, CONDITIONS, DIAGNOSTICS, Diagnostic, RunInfo};
use crate::report::stats::{self, mean_sd};
use crate::report::table::{Cell, Row, Table};

/// The label PSC's paired differences are taken against.
pub const REFERENCE: &str = "psc";

/// The cohort: one run per (label, seed) after de-duplication, labels in table order.
#[derive(Debug, Clone)]
pub struct Cohort {
    pub labels: Vec<String>,
    pub seeds: Vec<u64>,
    pub runs: BTreeMap<(String, u64), RunInfo>,
    pub warnings: Vec<String>,
}

/// Table order: the paper's methods first, then the ablations, then anything else by name.
pub fn label_rank(label: &str) -> (usize, String) {
    const ORDER: [&str; 8] = [
        "baseline",
        "plr",
        "lp",
        "psc",
        "qc_mean",
        "empirical_cvar",
        "qc_mean_nocontact",
        "psc_nocontact",
    ];
    let rank = ORDER.iter().position(|m| *m == label).unwrap_or(ORDER.len());
    (rank, label.to_string())
}

/// How a label is shown: `psc` → `PSC`, `psc_alpha0.01` → `PSC (α = 0.01)`,
/// `qc_mean_nocontact` → `QC-mean (no contact term)`.
pub fn display_name(label: &str) -> String {
    const NAMES: [(&str, &str); 6] = [
        ("empirical_cvar", "Empirical CVaR"),
        ("baseline", "Baseline"),
        ("qc_mean", "QC-mean"),
        ("plr", "PLR"),
        ("psc", "PSC"),
        ("lp", "LP"),
    ];
    for (key, name) in NAMES {
        if label == key {
            return name.to_string();
        }
        if let Some(rest) = label.strip_prefix(key).and_then(|r| r.strip_prefix('_')) {
            let parts: Vec<String> = rest
                .split('_')
                .map(|p| match p {
                    "nocontact" => "no contact term".to_string(),
                    _ => match p.strip_prefix("alpha") {
                        Some(v) if !v.is_empty() => format!("α = {v}"),
                        _ => p.to_string(),
                    },
                })
                .collect();
            return format!("{name} ({})", parts.join(", "));
        }
    }
    label.to_string()
}

impl Cohort {
    /// Group runs by (label, seed); a duplicate keeps the first directory and warns.
    pub fn new(runs: Vec<RunInfo>) -> Cohort {
        let mut map: BTreeMap<(String, u64), RunInfo> = BTreeMap::new();
        let mut warnings = Vec::new();
        for r in runs {
            let key = (r.label.clone(), r.seed);
            if let Some(first) = map.get(&key) {
                warnings.push(format!(
                    "two runs of {} seed {}: {} and {}; the report uses the first",
                    display_name(&r.label),
                    r.seed,
                    first.dir.display(),
                    r.dir.display()
                ));
                continue;
            }
            map.insert(key, r);
        }
        let mut labels: Vec<String> =
            map.keys().map(|(l, _)| l.clone()).collect::<BTreeSet<_>>().into_iter().collect();
        labels.sort_by_key(|l| label_rank(l));
        let seeds: Vec<u64> =
            map.keys().map(|(_, s)| *s).collect::<BTreeSet<_>>().into_iter().collect();
        let fake: Vec<String> = map
            .iter()
            .filter(|(_, r)| r.eval.as_ref().and_then(|e| e.backend.as_deref()) == Some("fake"))
            .map(|((l, s), _)| format!("{} seed {s}", display_name(l)))
            .collect();
        if !fake.is_empty() {
            warnings.push(format!(
                "FAKE EVALUATION (PSC_BACKEND=fake, a test stand-in; these numbers are not results): {}",
                fake.join(", ")
            ));
        }
        let mut c = Cohort { labels, seeds, runs: map, warnings };
        c.check_checkpoints();
        c
    }

    /// Why (label, seed) has no value for `what`, or `None` when it has one.
    fn missing_reason(&self, label: &str, seed: u64, conditions: &[&str]) -> Option<String> {
        let Some(run) = self.runs.get(&(label.to_string(), seed)) else {
            return Some("no run directory".into());
        };
        let Some(eval) = &run.eval else {
            return Some(format!(
                "{} ({})",
                run.eval_problem.as_deref().unwrap_or("not evaluated"),
                run.dir.display()
            ));
        };
        let absent: Vec<&str> = conditions
            .iter()
            .copied()
            .filter(|c| eval.conditions.get(*c).and_then(|r| r.success_pct).is_none())
            .collect();
        (!absent.is_empty()).then(|| {
            format!(
                "no success_pct for {} in eval/summary.json ({})",
                absent.join(", "),
                run.dir.display()
            )
        })
    }

    /// `MISSING: …` lines for `labels` × every cohort seed.
    fn missing_notes(&self, labels: &[String], conditions: &[&str]) -> Vec<String> {
        let mut notes = Vec::new();
        for l in labels {
            for &s in &self.seeds {
                if let Some(why) = self.missing_reason(l, s, conditions) {
                    notes.push(format!("MISSING: {} seed {s} — {why}", display_name(l)));
                }
            }
        }
        notes
    }

    fn success(&self, label: &str, seed: u64, condition: &str) -> Option<f64> {
        self.runs
            .get(&(label.to_string(), seed))?
            .eval
            .as_ref()?
            .conditions
            .get(condition)?
            .success_pct
    }

    /// Warn when runs of one label (or the labels among themselves) were evaluated at different
    /// checkpoints, or not at the final one, so a report never mixes checkpoints silently.
    fn check_checkpoints(&mut self) {
        let mut per_label: BTreeMap<&str, BTreeMap<String, Vec<u64>>> = BTreeMap::new();
        for ((label, seed), run) in &self.runs {
            let Some(eval) = &run.eval else { continue };
            let key = match (eval.checkpoint_iteration(), &eval.checkpoint_id) {
                (Some(it), _) => format!("iteration {it}"),
                (None, Some(id)) => format!("checkpoint {id:?}"),
                (None, None) => {
                    self.warnings.push(format!(
                        "{} seed {seed}: eval/summary.json has no checkpoint_id; cannot verify which checkpoint was evaluated",
                        display_name(label)
                    ));
                    continue;
                }
            };
            per_label.entry(label).or_default().entry(key).or_default().push(*seed);
            if let (Some(it), Some(cfg)) = (eval.checkpoint_iteration(), run.configured_iterations)
                && it != cfg
            {
                self.warnings.push(format!(
                    "{} seed {seed} was evaluated at iteration {it}, not at its final iteration {cfg}",
                    display_name(label)
                ));
            }
        }
        let mut finals = BTreeSet::new();
        for (label, groups) in &per_label {
            if groups.len() > 1 {
                let parts: Vec<String> = groups
                    .iter()
                    .map(|(k, seeds)| {
                        format!(
                            "{k} (seeds {})",
                            seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
                        )
                    })
                    .collect();
                self.warnings.push(format!(
                    "MIXED CHECKPOINTS: runs of {} were evaluated at different checkpoints: {}",
                    display_name(label),
                    parts.join("; ")
                ));
            }
            finals.extend(groups.keys().filter(|k| k.starts_with("iteration ")).cloned());
        }
        if finals.len() > 1 {
            self.warnings.push(format!(
                "methods were evaluated at different iterations ({}): compare with care",
                finals.into_iter().collect::<Vec<_>>().join(", ")
            ));
        }
    }

    /// Conditions whose runs do not share one `assignment_sha256` (→ flagged in Table 1).
    pub fn assignment_flags(&self) -> BTreeMap<&'static str, String> {
        let mut flags = BTreeMap::new();
        for cond in CONDITIONS {
            let mut hashes: BTreeMap<String, Vec<String>> = BTreeMap::new();
            let mut without = Vec::new();
            for ((label, seed), run) in &self.runs {
                let Some(c) = run.eval.as_ref().and_then(|e| e.conditions.get(cond)) else {
                    continue;
                };
                let who = format!("{} seed {seed}", display_name(label));
                match &c.assignment_sha256 {
                    Some(h) => hashes.entry(h.clone()).or_default().push(who),
                    None => without.push(who),
                }
            }
            if hashes.len() > 1 {
                let parts: Vec<String> = hashes
                    .iter()
                    .map(|(h, who)| format!("{}… ({})", &h[..h.len().min(12)], who.join(", ")))
                    .collect();
                flags.insert(
                    cond,
                    format!(
                        "{cond}: runs were evaluated on {} different assignments: {}",
                        hashes.len(),
                        parts.join("; ")
                    ),
                );
            } else if !without.is_empty() {
                flags.insert(
                    cond,
                    format!("{cond}: no assignment_sha256 for {}", without.join(", ")),
                );
            }
        }
        flags
    }

    /// Table 1: success (%) per condition (rows) and method (columns).
    pub fn success_table(&self) -> Table {
        let n = self.seeds.len();
        let flags = self.assignment_flags();
        let mut rows = Vec::new();
        for cond in CONDITIONS {
            let (group, v) = cond.split_once('_').unwrap_or((cond, ""));
            let group = if group == "clean" { "Clean" } else { "Noise" };
            let mut label = v.to_string();
            if flags.contains_key(cond) {
                label.push_str(" †");
            }
            let cells = self
                .labels
                .iter()
                .map(|l| {
                    let xs: Vec<f64> =
                        self.seeds.iter().filter_map(|&s| self.success(l, s, cond)).collect();
                    mean_sd(&xs).map(|m| Cell::stat(m, n, 2)).unwrap_or(Cell::Missing)
                })
                .collect();
            rows.push(Row { group: Some(group.into()), label, cells });
        }
        let mut notes: Vec<String> = flags.values().map(|f| format!("† {f}")).collect();
        notes.extend(self.missing_notes(&self.labels, &CONDITIONS));
        let mut t = Table {
            id: "success".into(),
            title: "Success per evaluation condition".into(),
            caption: format!(
                "Success (%): mean ± sample standard deviation over {n} training seeds ({}). v controls terrain occupancy. Bold denotes the highest mean.",
                self.seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
            ),
            corner: "Occupancy".into(),
            columns: self.labels.iter().map(|l| display_name(l)).collect(),
            rows,
            notes,
        };
        t.bold_row_maxima(0..self.labels.len());
        t
    }

    /// Per-seed success averaged over the six conditions (seeds missing a condition are absent).
    pub fn seed_means(&self, label: &str) -> BTreeMap<u64, f64> {
        self.seeds
            .iter()
            .filter_map(|&s| {
                let xs: Vec<f64> =
                    CONDITIONS.iter().filter_map(|c| self.success(label, s, c)).collect();
                (xs.len() == CONDITIONS.len())
                    .then(|| (s, xs.iter().sum::<f64>() / xs.len() as f64))
            })
            .collect()
    }

    /// Table 2: success averaged over conditions within each seed, and the paired difference
    /// against PSC over the seeds both have.
    pub fn ablation_table(&self) -> Table {
        let n = self.seeds.len();
        let reference = self.seed_means(REFERENCE);
        let has_ref = self.labels.iter().any(|l| l == REFERENCE);
        let mut rows = Vec::new();
        for l in &self.labels {
            let means = self.seed_means(l);
            let xs: Vec<f64> = means.values().copied().collect();
            let success = mean_sd(&xs).map(|m| Cell::stat(m, n, 2)).unwrap_or(Cell::Missing);
            let delta = if l == REFERENCE {
                Cell::text("—")
            } else if !has_ref {
                Cell::text("no PSC runs")
            } else {
                let d: Vec<f64> = stats::paired_differences(&means, &reference)
                    .into_iter()
                    .map(|(_, d)| d)
                    .collect();
                mean_sd(&d).map(|m| Cell::stat(m, n, 2)).unwrap_or(Cell::Missing)
            };
            rows.push(Row { group: None, label: display_name(l), cells: vec![success, delta] });
        }
        let mut notes = vec![format!(
            "Δ: paired difference (method − PSC) over the seeds both have; n is shown where fewer than {n}."
        )];
        if !has_ref {
            notes.push("No PSC runs in this report: run `psc report` over the PSC cohort too (e.g. the sweep's `report_with`).".into());
        }
        notes.extend(self.missing_notes(&self.labels, &CONDITIONS));
        let mut t = Table {
            id: "safety_ablation".into(),
            title: "Safety-priority ablation".into(),
            caption: format!(
                "Success is averaged over the six evaluation conditions within each seed and reported as mean ± sample standard deviation over {n} training seeds. Δ denotes the paired difference relative to PSC (QC-CVaR)."
            ),
            corner: "Priority".into(),
            columns: vec!["Success (%) ↑".into(), "Δ (pp)".into()],
            rows,
            notes,
        };
        t.bold_column_max(0);
        t
    }

    /// One seed's value of a diagnostic: the evaluator's value pooled over the clean conditions
    /// (`diagnostics.clean_pooled`) when the summary has it, else the mean over the clean
    /// conditions where it is defined. `Err(reason)` when undefined; `None` when absent.
    fn seed_diagnostic(&self, label: &str, seed: u64, key: &str) -> Option<Result<f64, String>> {
        let eval = self.runs.get(&(label.to_string(), seed))?.eval.as_ref()?;
        match eval.pooled.get(key) {
            Some(Diagnostic::Value(v)) => return Some(Ok(*v)),
            Some(Diagnostic::Undefined { reason }) => {
                return Some(Err(format!("clean_pooled: {reason}")));
            }
            None => {}
        }
        let mut values = Vec::new();
        let mut reason = None;
        for c in CLEAN_CONDITIONS {
            match eval.conditions.get(c).and_then(|r| r.diagnostics.get(key)) {
                Some(Diagnostic::Value(v)) => values.push(*v),
                Some(Diagnostic::Undefined { reason: r }) => reason = Some(format!("{c}: {r}")),
                None => {}
            }
        }
        if !values.is_empty() {
            Some(Ok(values.iter().sum::<f64>() / values.len() as f64))
        } else {
            reason.map(Err)
        }
    }

    /// Table 3: critic diagnostics per method with diagnostics: mean ± s.d. and 95 % t-interval.
    pub fn diagnostics_table(&self) -> Table {
        let n = self.seeds.len();
        let mut rows = Vec::new();
        let mut notes = vec![
            "Each seed's value is the diagnostic pooled over the three clean conditions (the evaluator's `clean_pooled`; where a summary lacks it, the mean over the clean conditions where it is defined); the 95 % interval is mean ± t_{0.975, n−1}·s/√n.".to_string(),
        ];
        let mut with_diag = Vec::new();
        for l in &self.labels {
            let has_any = DIAGNOSTICS.iter().any(|(k, _, _)| {
                self.seeds.iter().any(|&s| self.seed_diagnostic(l, s, k).is_some())
            });
            if !has_any {
                continue;
            }
            with_diag.push(l.clone());
            for (key, name, decimals) in DIAGNOSTICS {
                let mut xs = Vec::new();
                let mut undefined = Vec::new();
                for &s in &self.seeds {
                    match self.seed_diagnostic(l, s, key) {
                        Some(Ok(v)) => xs.push(v),
                        Some(Err(r)) => undefined.push(format!("seed {s} ({r})")),
                        None => {}
                    }
                }
                if !undefined.is_empty() {
                    notes.push(format!(
                        "{} {name} undefined for {}",
                        display_name(l),
                        undefined.join(", ")
                    ));
                }
                let cells = match mean_sd(&xs) {
                    Some(m) => vec![
                        Cell::stat(m, n, decimals),
                        stats::t_interval_95(&xs)
                            .map(|(lo, hi)| Cell::Interval { lo, hi, decimals })
                            .unwrap_or_else(|| Cell::text("— (n < 2)")),
                    ],
                    None if !undefined.is_empty() => {
                        let reason = undefined.join(", ");
                        vec![Cell::Undefined { reason: reason.clone() }, Cell::Undefined { reason }]
                    }
                    None => vec![Cell::Missing, Cell::Missing],
                };
                rows.push(Row { group: Some(display_name(l)), label: name.to_string(), cells });
            }
        }
        for l in &self.labels {
            for &s in &self.seeds {
                let run = self.runs.get(&(l.clone(), s));
                if run.is_some_and(|r| r.eval.is_some())
                    && with_diag.contains(l)
                    && DIAGNOSTICS.iter().all(|(k, _, _)| self.seed_diagnostic(l, s, k).is_none())
                {
                    notes.push(format!(
                        "{} seed {s}: eval/summary.json has no diagnostics",
                        display_name(l)
                    ));
                }
            }
        }
        notes.extend(self.missing_notes(&with_diag, &[]));
        if with_diag.is_empty() {
            notes.push("No run has critic diagnostics in eval/summary.json.".into());
        }
        Table {
            id: "critic_diagnostics".into(),
            title: "Safety-critic diagnostics".into(),
            caption: format!(
                "Safety-critic diagnostics over {n} seeds: mean ± sample standard deviation and 95 % confidence interval. AUPRC gain is measured relative to event prevalence; top-decile lift has reference value one."
            ),
            corner: "Metric".into(),
            columns: vec!["Mean ± s.d.".into(), "95 % CI".into()],
            rows,
            notes,
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::report::runs::{ConditionResult, EvalSummary};
    use std::path::PathBuf;

    /// A run whose six conditions all have success `base + offset(condition)`.
    fn run(label: &str, seed: u64, success: [f64; 6], ckpt: &str, hash: &str) -> RunInfo {
        let mut conditions = BTreeMap::new();
        for (c, s) in CONDITIONS.iter().zip(success) {
            conditions.insert(
                c.to_string(),
                ConditionResult {
                    success_pct: Some(s),
                    episodes: Some(100),
                    assignment_sha256: Some(hash.into()),
                    diagnostics: BTreeMap::new(),
                },
            );
        }
        RunInfo {
            dir: PathBuf::from(format!("/runs/{label}/seed_{seed}")),
            label: label.into(),
            method: label.into(),
            seed,
            iteration: Some(10),
            configured_iterations: Some(10),
            eval: Some(EvalSummary {
                checkpoint_id: Some(ckpt.into()),
                conditions,
                ..Default::default()
            }),
            eval_problem: None,
        }
    }

    fn flat(x: f64) -> [f64; 6] {
        [x; 6]
    }

    #[test]
    fn success_table_mean_sd_bold_and_missing_by_hand() {
        let mut runs = vec![
            run("lp", 13, flat(90.0), "iter_000010", "h"),
            run("lp", 19, flat(92.0), "iter_000010", "h"),
            run("psc", 13, flat(93.0), "iter_000010", "h"),
        ];
        let mut missing = run("psc", 19, flat(0.0), "iter_000010", "h");
        missing.eval = None;
        missing.eval_problem = Some("no eval/summary.json".into());
        runs.push(missing);
        let c = Cohort::new(runs);
        assert_eq!(c.labels, ["lp", "psc"]);
        let t = c.success_table();
        let md = t.markdown();
        // LP: mean 91, s.d. of {90, 92} = √2 = 1.41; PSC has one seed: bold, n=1, no s.d.
        assert!(md.contains("| Clean | v1 | 91.00 ± 1.41 | **93.00** (n=1) |"), "{md}");
        assert!(
            md.contains("MISSING: PSC seed 19 — no eval/summary.json (/runs/psc/seed_19)"),
            "{md}"
        );
        // Listed under every table.
        assert!(c.ablation_table().markdown().contains("MISSING: PSC seed 19"));
    }

    #[test]
    fn ablation_paired_differences_by_hand() {
        // Per-seed means over the six conditions:
        //   psc: seed 13 → (92+94)/2 = 93, seed 19 → 95, seed 23 → 91
        //   qc_mean: 13 → 90, 19 → 94, 23 → 86
        // Δ = qc − psc: −3, −1, −5 → mean −3, s.d. 2.
        let two = |a: f64, b: f64| [a, a, a, b, b, b];
        let c = Cohort::new(vec![
            run("psc", 13, two(92.0, 94.0), "iter_000010", "h"),
            run("psc", 19, two(95.0, 95.0), "iter_000010", "h"),
            run("psc", 23, two(90.0, 92.0), "iter_000010", "h"),
            run("qc_mean", 13, two(90.0, 90.0), "iter_000010", "h"),
            run("qc_mean", 19, two(93.0, 95.0), "iter_000010", "h"),
            run("qc_mean", 23, two(86.0, 86.0), "iter_000010", "h"),
        ]);
        let t = c.ablation_table();
        let md = t.markdown();
        // psc mean 93, s.d. 2; qc_mean mean 90, s.d. 4.
        assert!(md.contains("| PSC | **93.00 ± 2.00** | — |"), "{md}");
        assert!(md.contains("| QC-mean | 90.00 ± 4.00 | -3.00 ± 2.00 |"), "{md}");
    }

    #[test]
    fn mixed_checkpoints_and_assignments_are_flagged() {
        let c = Cohort::new(vec![
            run("psc", 13, flat(93.0), "iter_000010", "aaaa"),
            run("psc", 19, flat(93.0), "iter_000008", "aaaa"),
            run("lp", 13, flat(93.0), "iter_000010", "bbbb"),
        ]);
        let w = c.warnings.join("\n");
        assert!(w.contains("MIXED CHECKPOINTS: runs of PSC were evaluated at different checkpoints: iteration 10 (seeds 13); iteration 8 (seeds 19)"), "{w}");
        assert!(
            w.contains("PSC seed 19 was evaluated at iteration 8, not at its final iteration 10"),
            "{w}"
        );
        let md = c.success_table().markdown();
        assert!(md.contains("| Clean | v1 † |"), "{md}");
        assert!(md.contains("clean_v1: runs were evaluated on 2 different assignments"), "{md}");
    }

    #[test]
    fn diagnostics_mean_sd_interval_and_undefined() {
        let mut runs = Vec::new();
        // Spearman per seed (averaged over the clean conditions): 0.7, 0.8, 0.9 → mean 0.8, s 0.1,
        // 95 % CI 0.8 ± 4.3027·0.1/√3 = ±0.24842 → [0.552, 1.048].
        for (seed, sp) in [(13, 0.7), (19, 0.8), (23, 0.9)] {
            let mut r = run("psc", seed, flat(93.0), "iter_000010", "h");
            let e = r.eval.as_mut().unwrap();
            for (i, c) in CLEAN_CONDITIONS.iter().enumerate() {
                let d = &mut e.conditions.get_mut(*c).unwrap().diagnostics;
                // Clean conditions differ by ±0.05 around the seed value: the mean is the seed value.
                d.insert("spearman".into(), Diagnostic::Value(sp + 0.05 * (i as f64 - 1.0)));
                d.insert(
                    "collision_auprc_gain".into(),
                    Diagnostic::Undefined { reason: "no collisions".into() },
                );
            }
            runs.push(r);
        }
        let c = Cohort::new(runs);
        let md = c.diagnostics_table().markdown();
        assert!(
            md.contains("| PSC | Spearman(μ̂, G_t^c) | 0.800 ± 0.100 | [0.552, 1.048] |"),
            "{md}"
        );
        assert!(
            md.contains("| | Collision AUPRC gain | undefined | undefined |")
                || md.contains("|  | Collision AUPRC gain | undefined | undefined |"),
            "{md}"
        );
        assert!(md.contains("Contact top-decile lift | MISSING | MISSING |"), "{md}");
        assert!(
            md.contains("PSC Collision AUPRC gain undefined for seed 13 (clean_v3: no collisions)"),
            "{md}"
        );
    }

    #[test]
    fn pooled_diagnostics_take_precedence() {
        let mut r = run("psc", 13, flat(93.0), "iter_000010", "h");
        let e = r.eval.as_mut().unwrap();
        e.conditions
            .get_mut("clean_v1")
            .unwrap()
            .diagnostics
            .insert("spearman".into(), Diagnostic::Value(0.1));
        e.pooled.insert("spearman".into(), Diagnostic::Value(0.6));
        let mut r2 = run("psc", 19, flat(93.0), "iter_000010", "h");
        r2.eval.as_mut().unwrap().pooled.insert("spearman".into(), Diagnostic::Value(0.8));
        let md = Cohort::new(vec![r, r2]).diagnostics_table().markdown();
        // mean 0.7, s = √0.02 = 0.141; 12.7062·0.141421/√2 = 1.27062 → [−0.571, 1.971].
        assert!(
            md.contains("| PSC | Spearman(μ̂, G_t^c) | 0.700 ± 0.141 | [-0.571, 1.971] |"),
            "{md}"
        );
    }

    #[test]
    fn display_names() {
        assert_eq!(display_name("psc_alpha0.01"), "PSC (α = 0.01)");
        assert_eq!(display_name("qc_mean_nocontact"), "QC-mean (no contact term)");
        assert_eq!(display_name("empirical_cvar"), "Empirical CVaR");
        assert_eq!(display_name("mine"), "mine");
        let mut l = vec!["psc_alpha0.1", "psc", "baseline", "zz", "qc_mean"];
        l.sort_by_key(|x| label_rank(x));
        assert_eq!(l, ["baseline", "psc", "qc_mean", "psc_alpha0.1", "zz"]);
    }
}
