//! Expansion of a sweep spec into its runs: one per (condition, seed), each with its run directory
//! `<out>/<sweep name>/<label>/seed_<s>/`, its `--set` overrides and its iteration count.
//!
//! The run index (conditions in label order, seeds in spec order within each) is what a Slurm
//! array task id refers to (`psc sweep SPEC --only-index I`), so it depends only on the spec.

use std::path::{Path, PathBuf};

use crate::error::bad_input;
use crate::sweep::spec::{Override, SweepSpec};

/// One run of the cohort.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedRun {
    /// Position in the expansion (the Slurm array index).
    pub index: usize,
    /// Condition label: the run's directory and report column (`psc`, `psc_alpha0.01`).
    pub label: String,
    /// The `[methods.X]` table it comes from.
    pub method: String,
    pub seed: u64,
    pub run_dir: PathBuf,
    /// Every override except the seed, in precedence order (later wins).
    pub overrides: Vec<Override>,
    /// `run.iterations` of the resolved config: "trained" means reaching it.
    pub iterations: u64,
}

impl PlannedRun {
    /// The `--set` arguments of `psc train` for this run (the seed last, so it always wins).
    pub fn train_set_args(&self) -> Vec<String> {
        let mut args: Vec<String> = self.overrides.iter().map(Override::to_set_arg).collect();
        args.push(format!("seed={}", self.seed));
        args
    }

    /// `label/seed_<s>`: how the run is named in progress lines and summaries.
    pub fn name(&self) -> String {
        format!("{}/seed_{}", self.label, self.seed)
    }
}

/// A sweep spec expanded against an output directory.
#[derive(Debug, Clone)]
pub struct SweepPlan {
    pub spec: SweepSpec,
    /// `<out>/<sweep name>`.
    pub sweep_dir: PathBuf,
    /// `psc sweep --set` overrides (already folded into every run's `overrides`).
    pub cli_overrides: Vec<Override>,
    pub runs: Vec<PlannedRun>,
}

/// Expand `spec` into runs under `out`. `cli_overrides` apply to every run, after the spec's own.
pub fn expand(
    spec: &SweepSpec,
    out: &Path,
    cli_overrides: &[Override],
) -> anyhow::Result<SweepPlan> {
    let base_text = std::fs::read_to_string(&spec.base).map_err(|e| {
        bad_input(format!(
            "cannot read base config {}: {e}",
            spec.base.display()
        ))
    })?;
    let base: toml::Table = base_text.parse().map_err(|e| {
        bad_input(format!(
            "base config {} is not valid TOML: {e}",
            spec.base.display()
        ))
    })?;
    let out = std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf());
    let sweep_dir = out.join(&spec.name);
    let mut runs = Vec::new();
    for cond in &spec.conditions {
        let mut overrides = cond.overrides.clone();
        overrides.extend(cli_overrides.iter().cloned());
        let resolved = apply_overrides(&base, &overrides)?;
        let iterations = resolved
            .get("run")
            .and_then(|r| r.get("iterations"))
            .and_then(toml::Value::as_integer)
            .filter(|n| *n > 0)
            .ok_or_else(|| {
                bad_input(format!(
                    "run {:?}: `run.iterations` is missing or not a positive integer in {} \
                     with its overrides",
                    cond.label,
                    spec.base.display()
                ))
            })?;
        for &seed in &spec.seeds {
            runs.push(PlannedRun {
                index: runs.len(),
                label: cond.label.clone(),
                method: cond.method.clone(),
                seed,
                run_dir: sweep_dir.join(&cond.label).join(format!("seed_{seed}")),
                overrides: overrides.clone(),
                iterations: iterations as u64,
            });
        }
    }
    Ok(SweepPlan {
        spec: spec.clone(),
        sweep_dir,
        cli_overrides: cli_overrides.to_vec(),
        runs,
    })
}

/// The base table with `overrides` applied in order (a dotted key creates missing tables). This
/// is only what the sweep needs to plan (iteration counts, consistency checks); `psc train`
/// validates the full config against its schema.
pub fn apply_overrides(base: &toml::Table, overrides: &[Override]) -> anyhow::Result<toml::Table> {
    let mut table = base.clone();
    for o in overrides {
        let mut node = &mut table;
        let segs: Vec<&str> = o.key.split('.').collect();
        let (last, parents) = segs
            .split_last()
            .ok_or_else(|| bad_input("empty override key"))?;
        for seg in parents {
            let entry = node
                .entry(seg.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            node = entry.as_table_mut().ok_or_else(|| {
                bad_input(format!(
                    "override {:?}: {seg:?} is not a table in the config",
                    o.key
                ))
            })?;
        }
        node.insert(last.to_string(), o.value.clone());
    }
    Ok(table)
}

/// The value at a dotted path of a TOML table.
pub fn lookup<'a>(table: &'a toml::Table, key: &str) -> Option<&'a toml::Value> {
    let mut segs = key.split('.');
    let mut cur = table.get(segs.next()?)?;
    for seg in segs {
        cur = cur.as_table()?.get(seg)?;
    }
    Some(cur)
}

/// Whether two config values mean the same (integers and floats compare numerically, so that an
/// override `1` matches a resolved `1.0`).
pub fn same_value(a: &toml::Value, b: &toml::Value) -> bool {
    use toml::Value::{Array, Float, Integer};
    match (a, b) {
        (Integer(x), Float(y)) | (Float(y), Integer(x)) => (*x as f64 - y).abs() <= 1e-12 * y.abs(),
        (Float(x), Float(y)) => (x - y).abs() <= 1e-12 * x.abs().max(y.abs()),
        (Array(x), Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(p, q)| same_value(p, q))
        }
        _ => a == b,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn runs_are_indexed_condition_major_and_take_their_iterations_from_the_overrides() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(
            d.path().join("base.toml"),
            "seed = 1\n[run]\niterations = 10\n",
        )
        .unwrap();
        let spec = SweepSpec::parse(
            "name = \"s\"\nbase = \"base.toml\"\nseeds = [13, 19]\n\
             [methods.a]\n\"curriculum.method\" = \"lp\"\n\
             [methods.b]\n\"run.iterations\" = 7\n",
            &d.path().join("spec.toml"),
        )
        .unwrap();
        let cli = [Override::parse_cli("ppo.epochs=2").unwrap()];
        let plan = expand(&spec, &d.path().join("out"), &cli).unwrap();
        let names: Vec<_> = plan
            .runs
            .iter()
            .map(|r| (r.index, r.name(), r.iterations))
            .collect();
        assert_eq!(
            names,
            [
                (0, "a/seed_13".to_string(), 10),
                (1, "a/seed_19".to_string(), 10),
                (2, "b/seed_13".to_string(), 7),
                (3, "b/seed_19".to_string(), 7)
            ]
        );
        assert_eq!(plan.runs[3].run_dir, d.path().join("out/s/b/seed_19"));
        assert_eq!(
            plan.runs[1].train_set_args(),
            ["curriculum.method=lp", "ppo.epochs=2", "seed=19"]
        );
        // The command line beats the spec.
        let cli = [Override::parse_cli("run.iterations=3").unwrap()];
        let plan = expand(&spec, &d.path().join("out"), &cli).unwrap();
        assert!(plan.runs.iter().all(|r| r.iterations == 3));
    }

    #[test]
    fn overrides_create_tables_and_refuse_to_descend_into_values() {
        let base: toml::Table = "a = 1\n[b]\nc = 2\n".parse().unwrap();
        let t = apply_overrides(
            &base,
            &[
                Override::parse_cli("b.c=3").unwrap(),
                Override::parse_cli("x.y.z=true").unwrap(),
            ],
        )
        .unwrap();
        assert_eq!(lookup(&t, "b.c"), Some(&toml::Value::Integer(3)));
        assert_eq!(lookup(&t, "x.y.z"), Some(&toml::Value::Boolean(true)));
        assert!(apply_overrides(&base, &[Override::parse_cli("a.b=1").unwrap()]).is_err());
        assert!(same_value(
            &toml::Value::Integer(1),
            &toml::Value::Float(1.0)
        ));
        assert!(!same_value(
            &toml::Value::Float(0.05),
            &toml::Value::Float(0.01)
        ));
    }
}
