//! The comparison tables beside the paper's three (docs/report.md "Comparison tables"):
//!
//! - [`Cohort::paper_table`]: the paper's Table 1 layout (Baseline, PLR, LP, PSC × the six
//!   conditions), ours (mean ± s.d. over the seeds present, n in every cell) beside the paper's
//!   published numbers;
//! - [`Cohort::paired_table`]: the per-seed paired differences of two methods (PSC − Baseline) per
//!   condition and for the six-condition mean, with their mean, s.d. and range;
//! - [`Cohort::breakdown_tables`]: where the episodes failed, per level, per sub-terrain kind (the
//!   terrain columns grouped by kind) and per evaluation command, pooled over the conditions;
//! - [`Cohort::off_tiles_table`]: per condition, the episodes that ended with the base beyond the
//!   tile grid (in the flat border).
//!
//! The per-type, per-command and off-tile counts exist only in summaries written since they were
//! added (docs/evaluation.md §5); older summaries show `—` there, never a guess.

use std::collections::BTreeMap;

use crate::eval_summary::ConditionResult;
use crate::report::build::{Cohort, display_name};
use crate::report::stats::{mean_sd, paired_differences};
use crate::report::table::{Cell, Row, Table};

/// The paper's methods, in Table 1's column order.
pub const TABLE1_METHODS: [&str; 4] = ["baseline", "plr", "lp", "psc"];

/// The paper's six conditions, in Table 1's row order.
pub const TABLE1_CONDITIONS: [&str; 6] =
    ["clean_v1", "clean_v2", "clean_v3", "noise_v1", "noise_v2", "noise_v3"];

/// Seeds behind every number of the paper's Table 1.
pub const PAPER_SEEDS: usize = 6;

/// The paper's Table 1 (psc.tex, `tab:anymal_success`): success (%) mean and sample s.d. over six
/// training seeds, per method, in [`TABLE1_CONDITIONS`] order.
pub const PAPER_TABLE1: [(&str, [(f64, f64); 6]); 4] = [
    (
        "baseline",
        [(91.94, 1.56), (91.20, 1.50), (89.07, 2.06), (91.11, 1.69), (88.81, 2.65), (86.86, 3.56)],
    ),
    (
        "plr",
        [(93.31, 3.13), (92.29, 4.65), (90.76, 4.51), (91.44, 2.98), (89.54, 3.51), (87.78, 4.36)],
    ),
    (
        "lp",
        [(94.40, 0.95), (93.81, 1.00), (92.81, 0.99), (92.27, 1.78), (91.20, 2.11), (89.08, 2.30)],
    ),
    (
        "psc",
        [(94.56, 1.08), (95.19, 1.77), (93.31, 1.36), (92.82, 1.01), (92.53, 1.74), (89.92, 1.71)],
    ),
];

/// The paper's (mean, s.d.) of `method` on `condition`, if Table 1 has it.
pub fn paper_value(method: &str, condition: &str) -> Option<(f64, f64)> {
    let row = TABLE1_CONDITIONS.iter().position(|c| *c == condition)?;
    PAPER_TABLE1.iter().find(|(m, _)| *m == method).map(|(_, v)| v[row])
}

/// `m ± s (n=k)`: a statistic with its seed count always shown.
fn with_n(xs: &[f64], decimals: usize) -> Cell {
    match mean_sd(xs) {
        None => Cell::text("—"),
        Some(m) => Cell::text(match m.sd {
            Some(sd) => format!("{:.d$} ± {sd:.d$} (n={})", m.mean, m.n, d = decimals),
            None => format!("{:.d$} (n=1)", m.mean, d = decimals),
        }),
    }
}

/// (episodes, failures) of one row of a breakdown in one condition, if the summary has it.
type Counts = Option<(u64, u64)>;

/// The rows of a breakdown: a label per row and how to read its counts from a condition.
struct Breakdown {
    id: &'static str,
    title: &'static str,
    corner: &'static str,
    rows: Vec<String>,
    counts: fn(&ConditionResult, usize) -> Counts,
    note: String,
}

fn level_counts(c: &ConditionResult, i: usize) -> Counts {
    let eps = *c.episodes_by_level.get(i)?;
    let fails = match &c.failures_by_level {
        Some(f) => *f.get(i)?,
        // Older summaries: the failures follow from the level's success rate.
        None => match c.success_pct_by_level.get(i)? {
            Some(pct) => ((eps as f64) * (1.0 - pct / 100.0)).round() as u64,
            None => 0,
        },
    };
    Some((eps, fails))
}

fn type_counts(c: &ConditionResult, i: usize) -> Counts {
    c.by_type.as_ref()?.get(i).map(|t| (t.episodes, t.failures))
}

fn command_counts(c: &ConditionResult, i: usize) -> Counts {
    c.by_command.as_ref()?.get(i).map(|t| (t.episodes, t.failures))
}

impl Cohort {
    fn condition(&self, label: &str, seed: u64, name: &str) -> Option<&ConditionResult> {
        self.runs.get(&(label.to_string(), seed))?.eval.as_ref()?.condition(name)
    }

    fn table1_conditions(&self) -> Vec<&'static str> {
        TABLE1_CONDITIONS
            .iter()
            .copied()
            .filter(|c| self.conditions.iter().any(|k| k.name == *c))
            .collect()
    }

    /// The paper's Table 1 layout with the paper's numbers beside ours.
    pub fn paper_table(&self) -> Table {
        let conditions = self.table1_conditions();
        let mut rows = Vec::new();
        for name in &conditions {
            let key = self.conditions.iter().find(|k| k.name == *name);
            let noisy = key.is_some_and(|k| k.noisy);
            let mut cells = Vec::new();
            for m in TABLE1_METHODS {
                let xs: Vec<f64> = self
                    .seeds
                    .iter()
                    .filter_map(|&s| self.condition(m, s, name)?.success_pct)
                    .collect();
                cells.push(with_n(&xs, 2));
                cells.push(match paper_value(m, name) {
                    Some((mean, sd)) => Cell::Stat {
                        mean,
                        sd: Some(sd),
                        n: PAPER_SEEDS,
                        expected_n: PAPER_SEEDS,
                        decimals: 2,
                        bold: false,
                    },
                    None => Cell::text("—"),
                });
            }
            rows.push(Row {
                group: Some(if noisy { "Noise" } else { "Clean" }.into()),
                label: format!("v{}", key.map_or(0, |k| k.occupancy)),
                cells,
            });
        }
        // The six-condition mean: per seed over the conditions, then over seeds (paper: per column).
        let mut mean_cells = Vec::new();
        for m in TABLE1_METHODS {
            let per_seed: Vec<f64> = self
                .seeds
                .iter()
                .filter_map(|&s| {
                    let xs: Vec<f64> = conditions
                        .iter()
                        .filter_map(|c| self.condition(m, s, c)?.success_pct)
                        .collect();
                    (xs.len() == conditions.len() && !xs.is_empty())
                        .then(|| xs.iter().sum::<f64>() / xs.len() as f64)
                })
                .collect();
            mean_cells.push(with_n(&per_seed, 2));
            let paper: Vec<f64> =
                conditions.iter().filter_map(|c| paper_value(m, c).map(|v| v.0)).collect();
            mean_cells.push(if paper.is_empty() {
                Cell::text("—")
            } else {
                Cell::text(format!("{:.2}", paper.iter().sum::<f64>() / paper.len() as f64))
            });
        }
        rows.push(Row { group: Some("Mean".into()), label: "six".into(), cells: mean_cells });
        let columns = TABLE1_METHODS
            .iter()
            .flat_map(|m| {
                [format!("{} (ours)", display_name(m)), format!("{} (paper)", display_name(m))]
            })
            .collect();
        let mut notes = vec![
            "Ours: mean ± sample s.d. over the seeds present, n = seeds in the cell; `—` = no run of that method evaluated. Paper: psc.tex Table 1 (six seeds). Mean row: each seed's mean over the conditions, then over seeds (ours); the mean of the six published means (paper).".to_string(),
        ];
        notes.extend(self.missing_notes_for(&TABLE1_METHODS.map(String::from), &conditions));
        Table {
            id: "paper_comparison".into(),
            title: "Against the paper's Table 1".into(),
            caption: "ANYmal-D success (%) per evaluation condition: ours beside the paper's Table 1 (mean ± sample standard deviation; n = training seeds).".into(),
            corner: "Occupancy".into(),
            columns,
            rows,
            notes,
        }
    }

    /// MISSING notes for the labels of `methods` that have runs (a method with no run at all is
    /// shown as `—` and not listed per seed).
    fn missing_notes_for(&self, methods: &[String], conditions: &[&str]) -> Vec<String> {
        let present: Vec<String> =
            methods.iter().filter(|m| self.labels.contains(m)).cloned().collect();
        let conds: Vec<String> = conditions.iter().map(|c| c.to_string()).collect();
        self.missing_notes(&present, &conds)
    }

    /// Per seed, `a − b` on each condition and on the mean over conditions: the seeds' values,
    /// their mean, s.d. and range.
    pub fn paired_table(&self, a: &str, b: &str) -> Table {
        let shared: Vec<u64> = self
            .seeds
            .iter()
            .copied()
            .filter(|&s| {
                self.runs.get(&(a.to_string(), s)).is_some_and(|r| r.eval.is_some())
                    && self.runs.get(&(b.to_string(), s)).is_some_and(|r| r.eval.is_some())
            })
            .collect();
        let names: Vec<String> = self.conditions.iter().map(|k| k.name.clone()).collect();
        let mut rows = Vec::new();
        let diff_row = |label: String, group: Option<String>, per_seed: BTreeMap<u64, f64>| {
            let mut cells: Vec<Cell> = shared
                .iter()
                .map(|s| {
                    per_seed.get(s).map_or(Cell::text("—"), |d| Cell::text(format!("{d:+.2}")))
                })
                .collect();
            let ds: Vec<f64> = per_seed.values().copied().collect();
            match mean_sd(&ds) {
                Some(m) => {
                    cells.push(Cell::text(format!("{:+.2}", m.mean)));
                    cells.push(Cell::text(m.sd.map_or("—".into(), |sd| format!("{sd:.2}"))));
                    let lo = ds.iter().copied().fold(f64::INFINITY, f64::min);
                    let hi = ds.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    cells.push(Cell::text(format!("[{lo:+.2}, {hi:+.2}]")));
                    cells.push(Cell::text(m.n.to_string()));
                }
                // No seed to difference: not computed. The runs that are absent are named by the
                // success table's MISSING notes; a cell here is not a run.
                None => cells.extend(["—", "—", "—", "0"].map(Cell::text)),
            }
            Row { group, label, cells }
        };
        for key in &self.conditions {
            let per_seed: BTreeMap<u64, f64> = shared
                .iter()
                .filter_map(|&s| {
                    let x = self.condition(a, s, &key.name)?.success_pct?;
                    let y = self.condition(b, s, &key.name)?.success_pct?;
                    Some((s, x - y))
                })
                .collect();
            let group = if key.noisy { "Noise" } else { "Clean" };
            rows.push(diff_row(format!("v{}", key.occupancy), Some(group.into()), per_seed));
        }
        let mean_a = self.seed_means(a);
        let mean_b = self.seed_means(b);
        let per_seed: BTreeMap<u64, f64> = paired_differences(&mean_a, &mean_b)
            .into_iter()
            .filter(|(s, _)| shared.contains(s))
            .collect();
        rows.push(diff_row(format!("{} conditions", names.len()), Some("Mean".into()), per_seed));
        let mut columns: Vec<String> = shared.iter().map(|s| format!("seed {s}")).collect();
        columns.extend(["mean".into(), "s.d.".into(), "range".into(), "n".into()]);
        let (an, bn) = (display_name(a), display_name(b));
        let mut notes = vec![format!(
            "{an} − {bn} in percentage points, per training seed that both have evaluated; s.d. is the sample s.d. of the differences."
        )];
        if shared.is_empty() {
            notes.push(format!(
                "No seed has both an evaluated {an} run and an evaluated {bn} run yet."
            ));
        }
        Table {
            id: format!("paired_{a}_{b}"),
            title: format!("Paired differences {an} − {bn}"),
            caption: format!(
                "Per-seed paired difference of success (%), {an} − {bn}, per evaluation condition and for the mean over the conditions."
            ),
            corner: "Occupancy".into(),
            columns,
            rows,
            notes,
        }
    }

    /// Where episodes fail: per level, per sub-terrain kind and per command, pooled over the
    /// cohort's conditions.
    pub fn breakdown_tables(&self) -> Vec<Table> {
        let first = |f: &dyn Fn(&ConditionResult) -> Option<Vec<String>>| -> Vec<String> {
            self.runs
                .values()
                .filter_map(|r| r.eval.as_ref())
                .flat_map(|e| e.conditions.iter().map(|(_, c)| c))
                .find_map(f)
                .unwrap_or_default()
        };
        let levels = first(&|c| {
            (!c.episodes_by_level.is_empty())
                .then(|| (0..c.episodes_by_level.len()).map(|i| format!("level {i}")).collect())
        });
        let types = first(&|c| {
            c.by_type
                .as_ref()
                .map(|t| t.iter().map(|t| format!("{} ({} col.)", t.kind, t.columns)).collect())
        });
        let commands = first(&|c| {
            c.by_command.as_ref().map(|t| {
                t.iter()
                    .map(|t| {
                        let [x, y, w] = t.command;
                        format!("({x}, {y}, {w})")
                    })
                    .collect()
            })
        });
        let pooled = format!(
            "pooled over the {} conditions of each seed (the v2/v3 grids put more envs on the upper levels)",
            self.conditions.len()
        );
        let specs = [
            Breakdown {
                id: "by_level",
                title: "Success per terrain level",
                corner: "Level (row)",
                rows: levels,
                counts: level_counts,
                note: format!(
                    "Levels are the summary's 0-based rows (the paper's ℓ = row + 1); {pooled}."
                ),
            },
            Breakdown {
                id: "by_type",
                title: "Success per sub-terrain kind",
                corner: "Kind (columns)",
                rows: types,
                counts: type_counts,
                note: format!("The terrain columns grouped by sub-terrain kind; {pooled}."),
            },
            Breakdown {
                id: "by_command",
                title: "Success per evaluation command",
                corner: "(v_x, v_y, ω_z)",
                rows: commands,
                counts: command_counts,
                note: format!("The evaluation commands (eval.commands); {pooled}."),
            },
        ];
        specs.into_iter().map(|b| self.breakdown(b)).collect()
    }

    fn breakdown(&self, b: Breakdown) -> Table {
        let n = self.seeds.len();
        let mut rows = Vec::new();
        for (i, label) in b.rows.iter().enumerate() {
            let cells = self
                .labels
                .iter()
                .map(|l| {
                    let mut pcts = Vec::new();
                    let (mut eps, mut fails) = (0u64, 0u64);
                    for &s in &self.seeds {
                        let Some(eval) =
                            self.runs.get(&(l.clone(), s)).and_then(|r| r.eval.as_ref())
                        else {
                            continue;
                        };
                        let counts: Option<Vec<(u64, u64)>> =
                            eval.conditions.iter().map(|(_, c)| (b.counts)(c, i)).collect();
                        let Some(counts) = counts else { continue };
                        let (e, f) = counts.iter().fold((0, 0), |a, c| (a.0 + c.0, a.1 + c.1));
                        // `psc report` tables only consistent summaries (runs::inconsistency: no
                        // row has more failures than episodes); never an underflow regardless.
                        if let Some(ok) = e.checked_sub(f).filter(|_| e > 0) {
                            pcts.push(100.0 * ok as f64 / e as f64);
                        }
                        eps += e;
                        fails += f;
                    }
                    match mean_sd(&pcts) {
                        None => Cell::text("—"),
                        Some(m) => {
                            let mut s = match m.sd {
                                Some(sd) => format!("{:.1} ± {sd:.1}", m.mean),
                                None => format!("{:.1}", m.mean),
                            };
                            s.push_str(&format!(" ({fails}/{eps} failed)"));
                            if m.n < n {
                                s.push_str(&format!(" (n={})", m.n));
                            }
                            Cell::text(s)
                        }
                    }
                })
                .collect();
            rows.push(Row { group: None, label: label.clone(), cells });
        }
        let mut notes = vec![format!(
            "Success (%) of the completed episodes: mean ± s.d. over seeds of each seed's pooled success; (failed/episodes) summed over seeds. {}",
            b.note
        )];
        if b.rows.is_empty() {
            notes.push(
                "No summary has this breakdown (evaluated before it was recorded, or by the fake backend)."
                    .into(),
            );
        }
        Table {
            id: b.id.into(),
            title: b.title.into(),
            caption: format!("{} (%), mean ± sample s.d. over seeds.", b.title),
            corner: b.corner.into(),
            columns: self.labels.iter().map(|l| display_name(l)).collect(),
            rows,
            notes,
        }
    }

    /// Per condition and method: episodes that ended beyond the tile grid, summed over seeds.
    pub fn off_tiles_table(&self) -> Table {
        let mut rows = Vec::new();
        let mut any = false;
        for key in &self.conditions {
            let cells = self
                .labels
                .iter()
                .map(|l| {
                    let (mut off, mut off_f, mut eps, mut seeds) = (0u64, 0u64, 0u64, 0usize);
                    for &s in &self.seeds {
                        let Some(c) = self.condition(l, s, &key.name) else { continue };
                        let Some(o) = c.off_tiles else { continue };
                        off += o;
                        off_f += c.off_tiles_failures.unwrap_or(0);
                        eps += c.episodes;
                        seeds += 1;
                    }
                    if seeds == 0 {
                        return Cell::text("—");
                    }
                    any = true;
                    let pct = if eps > 0 { 100.0 * off as f64 / eps as f64 } else { 0.0 };
                    Cell::text(format!("{off}/{eps} ({pct:.1} %; {off_f} failed) (n={seeds})"))
                })
                .collect();
            let group = if key.noisy { "Noise" } else { "Clean" };
            rows.push(Row {
                group: Some(group.into()),
                label: format!("v{}", key.occupancy),
                cells,
            });
        }
        let mut notes = vec![
            "Episodes whose base was beyond the grid of tiles (in the flat border) at their last control step / all episodes, summed over the n seeds; how many of them were failures.".to_string(),
        ];
        if !any {
            notes.push("No summary records off_tiles (evaluated before it was recorded, or by the fake backend).".into());
        }
        Table {
            id: "off_tiles".into(),
            title: "Episodes that ended off the tiles".into(),
            caption: "Evaluation episodes that ended with the base beyond the terrain tiles, per condition.".into(),
            corner: "Occupancy".into(),
            columns: self.labels.iter().map(|l| display_name(l)).collect(),
            rows,
            notes,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_values_are_table_1() {
        assert_eq!(paper_value("baseline", "clean_v1"), Some((91.94, 1.56)));
        assert_eq!(paper_value("psc", "noise_v3"), Some((89.92, 1.71)));
        assert_eq!(paper_value("lp", "clean_v2"), Some((93.81, 1.00)));
        assert_eq!(paper_value("plr", "noise_v1"), Some((91.44, 2.98)));
        assert_eq!(paper_value("psc", "clean_v4"), None);
        assert_eq!(paper_value("qc_mean", "clean_v1"), None);
        // PSC's six-row average, as issue 27 quotes it (93.1 %).
        let mean: f64 = PAPER_TABLE1[3].1.iter().map(|v| v.0).sum::<f64>() / 6.0;
        assert!((mean - 93.055).abs() < 1e-9, "{mean}");
    }

    #[test]
    fn paired_differences_by_hand_and_none_to_pair_is_not_missing() {
        use crate::report::build::tests::run;
        let c = Cohort::new(vec![
            run("psc", 13, [95.0, 94.0, 93.0, 92.0, 91.0, 90.0], "i", "h"),
            run("psc", 19, [90.0; 6], "i", "h"),
            run("baseline", 13, [91.0, 92.0, 93.0, 94.0, 95.0, 96.0], "i", "h"),
            run("baseline", 19, [88.0; 6], "i", "h"),
        ]);
        let md = c.paired_table("psc", "baseline").markdown();
        // clean_v1: +4 (seed 13), +2 (seed 19): mean +3, s.d. √2 = 1.41.
        assert!(
            md.contains("| Clean | v1 | +4.00 | +2.00 | +3.00 | 1.41 | [+2.00, +4.00] | 2 |"),
            "{md}"
        );
        // Seed 13's means are equal (92.5 − 93.5 = −1), seed 19's differ by +2: mean +0.5.
        assert!(md.contains("| +0.50 | 2.12 | [-1.00, +2.00] | 2 |"), "{md}");

        // Seeds that do not meet: nothing to difference, and no cell claims a run is missing.
        let c = Cohort::new(vec![
            run("psc", 13, [90.0; 6], "i", "h"),
            run("baseline", 19, [88.0; 6], "i", "h"),
        ]);
        let md = c.paired_table("psc", "baseline").markdown();
        assert!(!md.contains("MISSING"), "{md}");
        assert!(md.contains("| Clean | v1 | — | — | — | 0 |"), "{md}");
        assert!(md.contains("No seed has both"), "{md}");
    }
}
