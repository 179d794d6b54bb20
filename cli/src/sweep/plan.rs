//! Expansion of a sweep spec into its runs: one per (condition, seed), each with its run directory
//! `<out>/<sweep name>/<label>/seed_<s>/`, its `--set` overrides and its iteration count.
//!
//! The run index (conditions in label order, seeds in spec order within each) is what a Slurm
//! array task id refers to (`psc sweep SPEC --only-index I`), so it depends only on the spec.

use std::path::{Path, PathBuf};

use anyhow::Context as _;

use crate::config::Config;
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
    /// `curriculum.method` of the resolved config.
    pub curriculum: String,
    /// The run's whole resolved config (`config.resolved.toml` as `psc train` would write it):
    /// a run dir holding another one belongs to another experiment.
    pub resolved_config: String,
    /// A student's teacher run dir (`psc distill --teacher`), in the `teachers` sweep.
    pub teacher: Option<PathBuf>,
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
    /// `psc sweep --venv` (absolute): the children's `VIRTUAL_ENV`.
    pub venv: Option<PathBuf>,
}

/// Expand `spec` into runs under `out`. `cli_overrides` apply to every run, after the spec's own.
/// Each condition's config is loaded and validated exactly as `psc train` will (unknown keys,
/// wrong types → bad input, exit 2) before anything runs.
pub fn expand(
    spec: &SweepSpec,
    out: &Path,
    cli_overrides: &[Override],
) -> anyhow::Result<SweepPlan> {
    let out = std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf());
    let sweep_dir = out.join(&spec.name);
    let mut runs = Vec::new();
    let teacher_plan = match &spec.teachers {
        Some(t) => Some(expand(t, &out, &[])?),
        None => None,
    };
    for cond in &spec.conditions {
        let mut overrides = cond.overrides.clone();
        overrides.extend(cli_overrides.iter().cloned());
        let context = || format!("run {:?} of sweep {:?}", cond.label, spec.name);
        for &seed in &spec.seeds {
            let mut args: Vec<String> = overrides.iter().map(Override::to_set_arg).collect();
            args.push(format!("seed={seed}"));
            let teacher = match (&cond.teacher, &teacher_plan) {
                (Some(label), Some(tp)) => Some(
                    tp.runs.iter().find(|r| &r.label == label && r.seed == seed).with_context(
                        || format!("{}: no teacher run {label}/seed_{seed}", context()),
                    )?,
                ),
                _ => None,
            };
            // A student's config is the teacher's (its own once it exists, which is what `psc
            // distill` will read, else the one its sweep will give it) with the base laid over it.
            let seeded = match teacher {
                Some(t) => {
                    let text = crate::files::read_to_string(t.run_dir.join("config.resolved.toml"))
                        .unwrap_or_else(|_| t.resolved_config.clone());
                    Config::load_over(&text, &spec.base, &args)
                }
                None => Config::load(&spec.base, &args),
            }
            .with_context(context)?;
            let teacher = teacher.map(|t| t.run_dir.clone());
            let resolved_config = seeded.to_toml_string()?;
            runs.push(PlannedRun {
                index: runs.len(),
                label: cond.label.clone(),
                method: cond.method.clone(),
                seed,
                run_dir: sweep_dir.join(&cond.label).join(format!("seed_{seed}")),
                overrides: overrides.clone(),
                iterations: seeded.run.iterations,
                curriculum: seeded.curriculum.method.name().to_string(),
                resolved_config,
                teacher,
            });
        }
    }
    Ok(SweepPlan {
        spec: spec.clone(),
        sweep_dir,
        cli_overrides: cli_overrides.to_vec(),
        runs,
        venv: None,
    })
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

/// Whether the resolved value `have` holds what an override `want` sets: [`same_value`], and for a
/// table (`--set 'env.terrain={num_levels = 3}'`, merged key by key) each of its keys.
pub fn holds(have: &toml::Value, want: &toml::Value) -> bool {
    match (have, want) {
        (toml::Value::Table(h), toml::Value::Table(w)) => {
            w.iter().all(|(k, wv)| h.get(k).is_some_and(|hv| holds(hv, wv)))
        }
        _ => same_value(have, want),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A run made with `--set 'env.terrain={num_levels = 4}'` holds that override (its terrain
    /// has more keys): a re-run of the same sweep is not a conflict; another value is.
    #[test]
    fn a_section_override_holds_key_by_key() {
        let have: toml::Value = toml::from_str::<toml::Table>("num_levels = 4\nnum_types = 2\n")
            .map(toml::Value::Table)
            .unwrap();
        let want = |t: &str| toml::Value::Table(toml::from_str::<toml::Table>(t).unwrap());
        assert!(holds(&have, &want("num_levels = 4")));
        assert!(!holds(&have, &want("num_levels = 5")));
        assert!(!holds(&have, &want("nope = 1")));
        assert!(holds(&toml::Value::Float(1.0), &toml::Value::Integer(1)));
    }

    #[test]
    fn runs_are_indexed_condition_major_and_take_their_iterations_from_the_overrides() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("base.toml"), "seed = 1\n[run]\niterations = 10\n").unwrap();
        let spec = SweepSpec::parse(
            "name = \"s\"\nbase = \"base.toml\"\nseeds = [13, 19]\n\
             [methods.a]\n\"curriculum.method\" = \"lp\"\n\
             [methods.b]\n\"run.iterations\" = 7\n",
            &d.path().join("spec.toml"),
        )
        .unwrap();
        let cli = [Override::parse_cli("ppo.epochs=2").unwrap()];
        let plan = expand(&spec, &d.path().join("out"), &cli).unwrap();
        let names: Vec<_> = plan.runs.iter().map(|r| (r.index, r.name(), r.iterations)).collect();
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
    fn bad_overrides_fail_the_whole_sweep_up_front() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("base.toml"), "seed = 1\n[run]\niterations = 10\n").unwrap();
        let spec = SweepSpec::parse(
            "name = \"s\"\nbase = \"base.toml\"\nseeds = [1]\n[methods.a]\n\"ppo.epochz\" = 2\n",
            &d.path().join("spec.toml"),
        )
        .unwrap();
        let err = expand(&spec, d.path(), &[]).unwrap_err();
        assert_eq!(crate::error::exit_code_for(&err), crate::error::EXIT_BAD_INPUT);
        assert!(format!("{err:#}").contains("ppo.epochz"), "{err:#}");
        let t: toml::Table = "[b]\nc = 2\n".parse().unwrap();
        assert_eq!(lookup(&t, "b.c"), Some(&toml::Value::Integer(2)));
        assert!(same_value(&toml::Value::Integer(1), &toml::Value::Float(1.0)));
        assert!(!same_value(&toml::Value::Float(0.05), &toml::Value::Float(0.01)));
    }

    #[test]
    fn a_student_sweep_distills_from_its_teachers_runs() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path();
        std::fs::write(p.join("base.toml"), "seed = 1\n[run]\niterations = 10\n").unwrap();
        std::fs::write(p.join("distill.toml"), "[run]\niterations = 4\n[distill]\nepochs = 3\n")
            .unwrap();
        std::fs::write(
            p.join("teach.toml"),
            "name = \"teach\"\nbase = \"base.toml\"\nseeds = [13, 19]\n\
             [methods.psc]\n\"curriculum.method\" = \"psc\"\n\
             [methods.baseline]\n\"curriculum.method\" = \"baseline\"\n",
        )
        .unwrap();
        let student = "name = \"stud\"\nbase = \"distill.toml\"\nteachers = \"teach.toml\"\nseeds = [19]\n\
                       [methods.student_psc]\nteacher = \"psc\"\n\
                       [methods.student_psc_uniform]\nteacher = \"psc\"\n\"curriculum.method\" = \"baseline\"\n";
        let spec = SweepSpec::parse(student, &p.join("stud.toml")).unwrap();
        let plan = expand(&spec, &p.join("out"), &[]).unwrap();
        let got: Vec<_> = plan
            .runs
            .iter()
            .map(|r| (r.name(), r.curriculum.clone(), r.iterations, r.teacher.clone()))
            .collect();
        let teacher = Some(p.join("out/teach/psc/seed_19"));
        assert_eq!(
            got,
            [
                ("student_psc/seed_19".to_string(), "psc".to_string(), 4, teacher.clone()),
                ("student_psc_uniform/seed_19".to_string(), "baseline".to_string(), 4, teacher)
            ]
        );
        // The student's config is the teacher's with the distill file laid over it.
        assert!(
            plan.runs[0].resolved_config.contains("epochs = 3"),
            "{}",
            plan.runs[0].resolved_config
        );
        let args =
            crate::sweep::exec::step_args(&plan, &plan.runs[1], crate::sweep::exec::Step::Train);
        assert_eq!(
            &args[..3],
            ["distill", "--teacher", &p.join("out/teach/psc/seed_19").display().to_string()]
        );
        assert!(args.contains(&"curriculum.method=baseline".to_string()), "{args:?}");

        // Refused up front, by name.
        let bad = |text: &str| {
            let e = SweepSpec::parse(text, &p.join("stud.toml")).unwrap_err();
            assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT);
            format!("{e:#}")
        };
        let head = "name = \"stud\"\nbase = \"distill.toml\"\nteachers = \"teach.toml\"\n";
        let e = bad(&format!("{head}seeds = [19]\n[methods.s]\nteacher = \"plr\"\n"));
        assert!(e.contains("no such run label") && e.contains("baseline, psc"), "{e}");
        let e = bad(&format!("{head}seeds = [19]\n[methods.s]\n\"curriculum.method\" = \"psc\"\n"));
        assert!(e.contains("has no teacher"), "{e}");
        let e = bad(&format!("{head}seeds = [23]\n[methods.s]\nteacher = \"psc\"\n"));
        assert!(e.contains("seed 23 has no teacher"), "{e}");
        let e = bad(
            "name = \"s\"\nbase = \"distill.toml\"\nseeds = [19]\n[methods.s]\nteacher = \"psc\"\n",
        );
        assert!(e.contains("no `teachers"), "{e}");
        std::fs::write(
            p.join("loop.toml"),
            format!("{head}seeds = [19]\n[methods.s]\nteacher = \"psc\"\n"),
        )
        .unwrap();
        let e = bad(&format!(
            "{}seeds = [19]\n[methods.s]\nteacher = \"psc\"\n",
            head.replace("teach.toml", "loop.toml")
        ));
        assert!(e.contains("itself a sweep of students"), "{e}");
    }
}
