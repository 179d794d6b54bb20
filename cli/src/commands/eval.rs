//! `psc eval RUN_DIR [--checkpoint ITER] [--set eval.key=value]… [--out DIR] [--venv DIR]`:
//! the six-condition evaluation of one checkpoint (paper Sec. 3; docs/evaluation.md).
//!
//! Rust checks the input completely before anything runs — the run directory, the `--set` keys
//! (only `eval.*` and `runtime.*`: the policy was trained with everything else), the checkpoint
//! and every checksum in its manifest — then hands the resolved config and the checkpoint to
//! `jax_pipeline.api.evaluate`, which rolls out the conditions and writes `summary.json`,
//! `conditions.csv` and `diagnostics.csv`. The summary comes back as JSON, is read as the one
//! summary schema ([`crate::eval_summary`]) and printed as a compact table, one row per condition
//! of the summary. Bad input exits with 2 and writes nothing.
//!
//! Output goes to `RUN_DIR/eval/` when the run's last complete checkpoint is evaluated (what
//! `psc report` and `psc sweep` read), and to `RUN_DIR/eval/iter_NNNNNN/` for an earlier one,
//! so evaluating an intermediate checkpoint never replaces the final evaluation.
//!
//! Under `PSC_BACKEND=fake` (tests of the Rust side, no Python), after the same checks,
//! `backend::fake_eval` writes the same three files, in the same schema and place, with
//! deterministic stand-in numbers, marked `"backend": "fake"`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;

use crate::backend::{BackendKind, fake_eval};
use crate::checkpoint::{CheckpointManifest, check_checkpoint, resolve_checkpoint};
use crate::config::Config;
use crate::error::bad_input;
use crate::eval_summary::EvalSummary;
use crate::policy_source::PolicySource;
use crate::run_dir::{RunDir, checkpoint_name};

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The policy to evaluate.
    #[command(flatten)]
    pub source: PolicySource,
    /// Override an evaluation key (`eval.*`, or `runtime.*`), e.g. --set eval.num_envs=200.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Where to write the evaluation (default: RUN_DIR/eval, or RUN_DIR/eval/iter_NNNNNN for a
    /// checkpoint other than the last; required for a shipped model).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// Everything `psc eval` resolved and verified before evaluating.
#[derive(Debug, Clone)]
pub struct EvalJob {
    pub run: RunDir,
    /// The run's `config.resolved.toml` with the `--set` overrides.
    pub cfg: Config,
    pub iteration: u64,
    /// `RUN_DIR/checkpoints/iter_NNNNNN`.
    pub checkpoint_dir: PathBuf,
    /// `iter_NNNNNN`.
    pub checkpoint_id: String,
    pub manifest: CheckpointManifest,
    pub out_dir: PathBuf,
}

/// Evaluate, print the table, point at the files.
pub fn run(args: EvalArgs) -> anyhow::Result<ExitCode> {
    let kind = BackendKind::from_env()?;
    let job = prepare(&args)?;
    // The lock guards what is written: RUN_DIR/eval/ (RUN_DIR/.psc.eval.lock), or `--out DIR`
    // (DIR/.psc.eval.lock) — never the run dir then, which may be a read-only shipped model.
    let _lock = match &args.out {
        None => crate::run_dir::lock(job.run.root(), "eval")?,
        Some(out) => {
            crate::run_dir::create_out_dir(out)?;
            crate::run_dir::lock(out, "eval")?
        }
    };
    let summary = match kind {
        BackendKind::Python => evaluate_python(&job, args.source.venv())?,
        BackendKind::Fake => crate::backend::fake_eval::evaluate(&fake_eval::EvalInput {
            cfg: &job.cfg,
            iteration: job.iteration,
            checkpoint_dir: &job.checkpoint_dir,
            checkpoint_id: &job.checkpoint_id,
            manifest: &job.manifest,
            out_dir: &job.out_dir,
        })?,
    };
    crate::logging::stdout_line(&format_table(&job, &summary))?;
    #[allow(clippy::print_stderr)]
    {
        eprintln!(
            "wrote {}/{{summary.json, conditions.csv, diagnostics.csv}}",
            job.out_dir.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Resolve and verify the input (nothing is written).
pub fn prepare(args: &EvalArgs) -> anyhow::Result<EvalJob> {
    let (run, run_manifest) = args.source.open()?;
    check_overrides(&args.set)?;
    if run_manifest.model && args.out.is_none() {
        return Err(bad_input(format!(
            "{} is a shipped model: its eval/ is the shipped evaluation and is never replaced; \
             pass --out DIR for this evaluation",
            run.root().display()
        )));
    }
    let cfg = crate::checkpoint::load_run_config(&run, &run_manifest, &args.set)?;
    let (iteration, dir, manifest, is_last) =
        resolve_checkpoint(&run, &run_manifest, args.source.checkpoint)?;
    check_checkpoint(&dir, iteration, &manifest)?;
    let out_dir = match &args.out {
        Some(out) => out.clone(),
        None if is_last => run.eval_dir(),
        None => run.eval_dir().join(checkpoint_name(iteration)),
    };
    crate::run_dir::check_out_dir(&out_dir)?;
    Ok(EvalJob {
        checkpoint_id: checkpoint_name(iteration),
        run,
        cfg,
        iteration,
        checkpoint_dir: dir,
        manifest,
        out_dir,
    })
}

/// Env keys an evaluation may change although a run was trained with another value. None of them
/// changes the task the policy was trained on — its tiles, their heights, its observations:
/// - the flat border around the tiles decides only whether a robot that walks far can leave the
///   collision surface (docs/environment.md "The map's edge"), so an older run (20 m) can be
///   evaluated on today's 45 m map;
/// - the contact solver's Newton and line-search iteration counts decide how well each physics step
///   is solved, not what is simulated (docs/environment.md "Solver iterations"), so a policy trained
///   in less converged physics can be scored in converged physics.
const EVAL_ENV_KEYS: [&str; 3] =
    ["env.terrain.border_width", "env.solver_iterations", "env.ls_iterations"];

/// `--set` may change how the evaluation runs (`eval.*`, `runtime.*`, [`EVAL_ENV_KEYS`]), never
/// the trained model.
pub fn check_overrides(set: &[String]) -> anyhow::Result<()> {
    for ov in set {
        let key = ov.split_once('=').map_or(ov.as_str(), |(k, _)| k).trim();
        if !(key.starts_with("eval.")
            || key.starts_with("runtime.")
            || EVAL_ENV_KEYS.contains(&key))
        {
            return Err(bad_input(format!(
                "psc eval --set `{ov}`: only eval.*, runtime.* and {} can be overridden (the policy \
                 was trained with the rest of RUN_DIR/config.resolved.toml)",
                EVAL_ENV_KEYS.join(", ")
            )));
        }
    }
    Ok(())
}

fn evaluate_python(job: &EvalJob, venv: Option<&Path>) -> anyhow::Result<EvalSummary> {
    use crate::backend::python_api::{PythonApi, Start};
    let text = PythonApi::start(&job.cfg, venv, Start::Plain)?.evaluate(
        &job.cfg,
        &job.checkpoint_dir,
        &job.out_dir,
        &job.checkpoint_id,
    )?;
    EvalSummary::from_json_str(&text)
        .context("jax_pipeline.api.evaluate returned a summary psc cannot read")
}

/// The compact table printed by `psc eval`: one row per condition of the summary.
pub fn format_table(job: &EvalJob, summary: &EvalSummary) -> String {
    let ev = &job.cfg.eval;
    let mut out = format!(
        "{} {} (iteration {}) — {} envs × {} control steps per condition{}\n",
        job.run.root().display(),
        job.checkpoint_id,
        job.iteration,
        ev.num_envs,
        ev.steps,
        if summary.backend.as_deref() == Some("fake") { " [FAKE BACKEND]" } else { "" }
    );
    let mut head = format!(
        "{:<10} {:>9} {:>8} {:>8} {:>8} {:>8}",
        "condition", "success%", "episodes", "failures", "coll/ep", "cont/ep"
    );
    // The diagnostics of a clean condition, under their short heads (the registry's).
    for d in crate::eval_summary::diagnostics() {
        head.push_str(&format!(" {:>11}", d.short));
    }
    out.push_str(&head);
    out.push('\n');
    let num = |x: Option<f64>, decimals: usize| -> String {
        x.map_or_else(|| "—".to_string(), |x| format!("{x:.decimals$}"))
    };
    for (name, c) in &summary.conditions {
        let mut line = format!(
            "{:<10} {:>9} {:>8} {:>8} {:>8} {:>8}",
            name,
            num(c.success_pct, 2),
            c.episodes,
            c.failures,
            num(c.mean_collisions, 3),
            num(c.mean_contacts, 3)
        );
        for key in crate::eval_summary::diagnostic_names() {
            let cell = match c.diagnostics.as_ref().and_then(|d| d.metric(key)) {
                None => String::new(),
                Some(m) => m.value.map_or_else(|| "undef".to_string(), |v| format!("{v:.3}")),
            };
            line.push_str(&format!(" {cell:>11}"));
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    if let Some(m) = summary.mean_success_pct {
        out.push_str(&format!("{:<10} {:>9.2}\n", "mean", m));
    }
    out.push_str(
        "undef = undefined (no event, constant scores, …): see diagnostics.csv for the reason",
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::fake::{FakeBackend, FakeOptions};
    use crate::checkpoint;
    use crate::error::{EXIT_BAD_INPUT, exit_code_for};

    #[test]
    fn overrides_limited_to_eval_and_runtime() {
        check_overrides(&["eval.num_envs=10".into(), "runtime.platform=cpu".into()]).expect("ok");
        // The physics solver's accuracy may change; what it simulates may not.
        check_overrides(&["env.solver_iterations=6".into(), "env.ls_iterations=8".into()])
            .expect("solver keys");
        for bad in [
            "seed=19",
            "env.num_envs=4",
            "curriculum.method=plr",
            "evaluation.x=1",
            "env.impratio=10",
            "env.solver_iterations_x=3",
        ] {
            let e = check_overrides(&[bad.to_string()]).expect_err(bad);
            assert_eq!(exit_code_for(&e), EXIT_BAD_INPUT);
            assert!(format!("{e}").contains("only eval.*, runtime.*"), "{e}");
        }
    }

    #[test]
    fn eval_config_ranges() {
        let ok = Config::default();
        ok.validate().expect("paper defaults");
        let mut bad = Config::default();
        bad.eval.horizon = 0;
        bad.eval.occupancy = vec![1, 1];
        bad.eval.timeout_s = 0.001;
        let e = bad.validate().expect_err("bad");
        assert_eq!(exit_code_for(&e), EXIT_BAD_INPUT);
        let msg = format!("{e}");
        for want in ["eval.horizon", "eval.occupancy", "eval.timeout_s"] {
            assert!(msg.contains(want), "{msg}");
        }
    }

    use crate::checkpoint::tests::run_with_checkpoints;

    #[test]
    fn output_dir_follows_the_checkpoint() {
        use std::sync::atomic::AtomicBool;
        let tmp = tempfile::tempdir().expect("tmp");
        let cfg = Config::from_toml_str(
            "[run]\niterations = 4\ncheckpoint_every = 2\n[env]\nnum_envs = 4\n[env.terrain]\n\
             num_levels = 2\nnum_types = 2\nmax_init_level = 1\n[curriculum]\nevent_buffer_size = 4\n",
        )
        .expect("cfg");
        let run = RunDir::create(&tmp.path().join("run"), false).expect("run");
        let fb = FakeBackend::new(&cfg, FakeOptions::default()).expect("fake");
        let mut trainer =
            crate::runner::Trainer::start(run.clone(), cfg, Box::new(fb)).expect("trainer");
        trainer.run(&AtomicBool::new(false)).expect("train");
        let args = |checkpoint: Option<u64>, out: Option<PathBuf>| EvalArgs {
            source: PolicySource { checkpoint, ..PolicySource::run(run.root()) },
            set: vec!["eval.steps=7".into()],
            out,
        };
        let last = prepare(&args(None, None)).expect("last");
        assert_eq!((last.iteration, last.checkpoint_id.as_str()), (4, "iter_000004"));
        assert_eq!(last.out_dir, run.eval_dir());
        assert_eq!(last.cfg.eval.steps, 7);
        let named_last = prepare(&args(Some(4), None)).expect("4");
        assert_eq!(named_last.out_dir, run.eval_dir());
        let earlier = prepare(&args(Some(2), None)).expect("2");
        assert_eq!(earlier.out_dir, run.eval_dir().join("iter_000002"));
        assert_eq!(earlier.manifest.iteration, 2);
        let custom = prepare(&args(Some(2), Some(tmp.path().join("elsewhere")))).expect("out");
        assert_eq!(custom.out_dir, tmp.path().join("elsewhere"));
    }

    #[test]
    fn table_shows_values_and_undefined() {
        let (_tmp, run) = run_with_checkpoints(&[2]);
        let cfg = Config::default();
        let manifest = checkpoint::verify(&run.checkpoint(2)).expect("verify");
        let job = EvalJob {
            run: run.clone(),
            cfg,
            iteration: 2,
            checkpoint_dir: run.checkpoint(2),
            checkpoint_id: "iter_000002".into(),
            manifest,
            out_dir: run.eval_dir(),
        };
        // The schema's example: clean_v1, clean_v3, noise_v1, noise_v3 (eval.occupancy = [1, 3]).
        let mut summary = EvalSummary::from_json_str(include_str!(
            "../../../docs/data/eval_example/summary.json"
        ))
        .expect("example");
        summary.conditions[0].1.success_pct = Some(94.5);
        summary.conditions[3].1.success_pct = None;
        summary.mean_success_pct = Some(87.25);
        let t = format_table(&job, &summary);
        let lines: Vec<&str> = t.lines().collect();
        assert!(lines[0].contains("iter_000002 (iteration 2)"), "{t}");
        assert_eq!(lines.len(), 1 + 1 + 4 + 1 + 1, "{t}");
        let names: Vec<&str> =
            lines[2..6].iter().map(|l| l.split(' ').next().unwrap_or("")).collect();
        assert_eq!(names, ["clean_v1", "clean_v3", "noise_v1", "noise_v3"], "{t}");
        let spearman =
            summary.conditions[0].1.diagnostics.as_ref().expect("clean").metric("spearman");
        let spearman = spearman.expect("a diagnostic").value;
        let clean = lines[2];
        assert!(
            clean.contains("94.50") && clean.contains(&format!("{:.3}", spearman.expect("value"))),
            "{t}"
        );
        // clean_v3 saw no collision: its collision metrics are undefined.
        assert!(lines[3].contains("undef"), "{t}");
        assert!(lines[5].starts_with("noise_v3") && lines[5].contains("—"), "{t}");
        assert!(!lines[5].contains("undef"), "noise conditions have no diagnostics: {t}");
        assert!(lines[6].starts_with("mean") && lines[6].contains("87.25"), "{t}");
    }
}
