//! `psc sweep`: a cohort of runs from one spec — expansion, skip-done/resume, local scheduling on
//! GPUs or CPU cores, Slurm scripts, and the report at the end (docs/architecture.md, docs/runs.md, docs/sweeps.md).
//!
//! - [`spec`]: the sweep spec TOML (methods, axes, seeds, overrides).
//! - [`plan`]: expansion into runs `<out>/<name>/<label>/seed_<s>/` with their overrides.
//! - [`status`]: what a run dir says about a run (new / resumable / trained / done).
//! - [`devices`]: worker slots (one per GPU, or CPU cores split between `--jobs`).
//! - [`exec`]: one step (train / resume / eval) as a child process of this binary, logged.
//! - [`schedule`]: the local scheduler loop, failures and interruption.
//! - [`slurm`]: the job array and aggregation job for clusters.
//! - [`progress`]: the printer and progress bars.
//!
//! Each run is a separate `psc` process (one process trains one run on one device), so a sweep
//! is exactly as reproducible as its runs, and a crash of one run cannot take the others with it.

pub mod devices;
pub mod exec;
pub mod plan;
pub mod progress;
pub mod schedule;
pub mod slurm;
pub mod spec;
pub mod status;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;

use crate::error::{EXIT_OK, EXIT_RUN_FAILURE, Interrupted, bad_input};
use crate::report::{self, FigureRenderer, ReportOptions};
use devices::Slot;
use plan::SweepPlan;
use progress::Printer;
use schedule::{Outcome, SweepOutcome};
use spec::{Override, SweepSpec};

/// What the user asked `psc sweep` to do (resolved from the command line).
#[derive(Debug, Clone)]
pub struct SweepOptions {
    pub spec: PathBuf,
    pub out: PathBuf,
    pub jobs: Option<usize>,
    pub dry_run: bool,
    pub slurm: bool,
    /// `--gpus`, parsed; `None` = auto-detect.
    pub gpus: Option<Vec<String>>,
    pub overrides: Vec<Override>,
    pub only_index: Option<usize>,
    pub no_report: bool,
    /// The Python virtualenv for every run (`VIRTUAL_ENV` of the children).
    pub venv: Option<PathBuf>,
}

/// Run `psc sweep`.
pub fn run(opts: &SweepOptions, figures: &dyn FigureRenderer) -> anyhow::Result<ExitCode> {
    let spec = SweepSpec::load(&opts.spec)?;
    // Validates every condition's config, so a bad key fails here (exit 2), not in every run.
    let mut plan = plan::expand(&spec, &opts.out, &opts.overrides)?;
    plan.venv = opts.venv.as_ref().map(|v| std::path::absolute(v).unwrap_or_else(|_| v.clone()));
    let mut printer = Printer::new();
    let program = std::env::current_exe().context("cannot locate the psc binary")?;
    check_utf8_paths(&plan, &program)?;

    if opts.dry_run {
        printer.result(&plan_table(&plan));
        return Ok(ExitCode::from(EXIT_OK));
    }
    // A cohort has one config: an existing run trained under another one, or a run another
    // invocation already claimed under another one, refuses the whole invocation before its first
    // run (no new run joins a mixed cohort) — checked and claimed atomically ([`claim_cohort`]),
    // once the sweep dir's writer lock is held (a refused invocation writes nothing).
    if opts.slurm {
        claim_cohort(&plan)?;
        return run_slurm(&plan, &program, &opts.out, &printer);
    }

    let gpus = match &opts.gpus {
        Some(g) => g.clone(),
        None => devices::detect_gpus(
            std::env::var("CUDA_VISIBLE_DEVICES").ok().as_deref(),
            devices::nvidia_smi_list,
        ),
    };
    if let Some(i) = opts.only_index {
        if i >= plan.runs.len() {
            return Err(bad_input(format!(
                "--only-index {i}: sweep {:?} has {} runs (0..{})",
                spec.name,
                plan.runs.len(),
                plan.runs.len().saturating_sub(1)
            )));
        }
        std::fs::create_dir_all(&plan.sweep_dir)
            .with_context(|| format!("cannot create {}", plan.sweep_dir.display()))?;
        let _lock = SweepLock::acquire_checked(&plan.sweep_dir, false, || claim_cohort(&plan))?;
        let slots = devices::make_slots(&gpus, Some(1), &devices::allowed_cpus());
        let stop = schedule::install_stop_flag()?;
        let outcome = schedule::execute(&program, &plan, &[i], &slots, &mut printer, &stop);
        printer.result(&summary_table(&outcome));
        return finish(&outcome);
    }

    std::fs::create_dir_all(&plan.sweep_dir)
        .with_context(|| format!("cannot create {}", plan.sweep_dir.display()))?;
    let _lock = SweepLock::acquire_checked(&plan.sweep_dir, true, || claim_cohort(&plan))?;
    let slots = devices::make_slots(&gpus, opts.jobs, &devices::allowed_cpus());
    printer.status(&format!(
        "sweep {}: {} runs in {} on {}",
        spec.name,
        plan.runs.len(),
        plan.sweep_dir.display(),
        slots.iter().map(Slot::device).collect::<Vec<_>>().join(", ")
    ));
    let stop = schedule::install_stop_flag()?;
    let all: Vec<usize> = (0..plan.runs.len()).collect();
    let outcome = schedule::execute(&program, &plan, &all, &slots, &mut printer, &stop);
    write_summary(&plan, &slots, &outcome)?;
    printer.result(&summary_table(&outcome));

    if !outcome.interrupted && !opts.no_report {
        let dirs = report_dirs(&plan, &opts.out);
        let ropts = ReportOptions { dirs, out: plan.sweep_dir.join("report") };
        match report::generate(&ropts, figures) {
            Ok(rep) => {
                for w in &rep.warnings {
                    printer.status(&format!("report: {w}"));
                }
                printer.result(&format!("report: {}", rep.report_md.display()));
            }
            Err(e) => printer.status(&format!("report failed: {e:#}")),
        }
    }
    finish(&outcome)
}

/// Bad input unless every path the sweep hands its children or records is UTF-8: the spec and its
/// base config (after symlinks), each run dir, teacher, the venv and this binary. The arguments
/// and the current directory are checked before any command (`crate::cli::check_utf8`); these are
/// the paths derived from them and from the spec, checked before the first run.
fn check_utf8_paths(plan: &SweepPlan, program: &Path) -> anyhow::Result<()> {
    let mut paths: Vec<(&str, &Path)> = vec![
        ("the sweep spec", &plan.spec.path),
        ("its base config", &plan.spec.base),
        ("the sweep dir", &plan.sweep_dir),
        ("the psc binary", program),
    ];
    if let Some(v) = &plan.venv {
        paths.push(("--venv", v));
    }
    for r in &plan.runs {
        paths.push(("a run dir", &r.run_dir));
        if let Some(t) = &r.teacher {
            paths.push(("a teacher", t));
        }
    }
    match paths.into_iter().find(|(_, p)| p.to_str().is_none()) {
        None => Ok(()),
        Some((what, p)) => Err(bad_input(format!(
            "{what} {} is not a valid UTF-8 path; a sweep passes paths to its runs as text, so \
             nothing is run — rename the file or directory",
            p.display()
        ))),
    }
}

/// The record of the configs a sweep dir's runs were claimed with: `SWEEP_DIR/.sweep.cohort.json`,
/// `{"runs": {"<label>/seed_<s>": "<resolved config TOML>"}}`.
pub const COHORT_FILE: &str = ".sweep.cohort.json";
/// Held (exclusively, briefly) while an invocation checks and claims its runs' configs.
pub const CLAIM_LOCK_FILE: &str = ".sweep.claim.lock";

/// Check and claim this invocation's configs, atomically: under the sweep dir's claim lock (taken
/// by every local sweep, `--only-index` task and `--slurm` submission, waiting for one another),
/// refuse (bad input) when an existing run dir holds another config ([`refuse_mixed_cohort`]) or
/// when [`COHORT_FILE`] records another config for a run of the plan; otherwise record the configs
/// of the plan's runs not yet recorded. Two `--only-index` tasks of different `--set` started
/// together on a fresh sweep dir both passed the run-dir check (neither run dir existed yet);
/// now the second finds the first's record. A student waiting for its teacher is not recorded (its
/// config is the teacher's env's, known once the teacher is). A run's record stays when its dir is removed: another
/// cohort in the same place needs another `--out` (or the record removed by hand).
fn claim_cohort(plan: &SweepPlan) -> anyhow::Result<()> {
    std::fs::create_dir_all(&plan.sweep_dir)
        .with_context(|| format!("cannot create {}", plan.sweep_dir.display()))?;
    let _claim = crate::run_dir::flock_wait(&plan.sweep_dir.join(CLAIM_LOCK_FILE))?;
    refuse_mixed_cohort(plan)?;
    let path = plan.sweep_dir.join(COHORT_FILE);
    let mut record: serde_json::Map<String, serde_json::Value> =
        match crate::files::read_to_string(&path) {
            Ok(text) => serde_json::from_str::<serde_json::Value>(&text)
                .ok()
                .and_then(|v| v.get("runs").and_then(|r| r.as_object()).cloned())
                .ok_or_else(|| {
                    bad_input(format!(
                        "{} is not psc's record of this sweep's configs; restore or remove it",
                        path.display()
                    ))
                })?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => serde_json::Map::new(),
            Err(e) => return Err(bad_input(format!("cannot read {}: {e}", path.display()))),
        };
    let mut conflicts = Vec::new();
    let mut added = false;
    for r in &plan.runs {
        match record.get(&r.name()).and_then(|v| v.as_str()) {
            Some(claimed) => {
                let (Ok(have), Ok(want)) =
                    (claimed.parse::<toml::Table>(), r.resolved_config.parse::<toml::Table>())
                else {
                    conflicts.push(format!("{}: its recorded config does not parse", r.name()));
                    continue;
                };
                let mut keys = Vec::new();
                status::differences(&have, &want, "", &mut keys);
                if !keys.is_empty() {
                    conflicts.push(format!(
                        "{}: claimed by an earlier invocation under another config; differing \
                         keys: {}",
                        r.name(),
                        keys.join(", ")
                    ));
                }
            }
            // A student waiting for its teacher is not claimed: its config takes the teacher's
            // env, so it resolves to its final config only once the teacher has finished.
            None if matches!(
                status::inspect(r, plan.spec.eval),
                status::RunStatus::WaitingForTeacher { .. }
            ) => {}
            None => {
                record.insert(r.name(), serde_json::Value::String(r.resolved_config.clone()));
                added = true;
            }
        }
    }
    if !conflicts.is_empty() {
        return Err(bad_input(format!(
            "sweep {}: {} of its {} runs were claimed (recorded in {}) under another config than \
             this invocation resolves; a cohort has one config, so nothing is run — re-run with \
             the base config and --set they were claimed with, or use another --out:\n  {}",
            plan.spec.name,
            conflicts.len(),
            plan.runs.len(),
            path.display(),
            conflicts.join("\n  ")
        )));
    }
    if added {
        let text = serde_json::to_string_pretty(&serde_json::json!({ "runs": record }))?;
        crate::run_dir::write_atomic(&path, format!("{text}\n").as_bytes())?;
    }
    Ok(())
}

/// Bad input when any existing run dir of the plan holds a config other than the one this
/// invocation resolves for it (`status::RunStatus::Conflict`), naming each such run and its
/// differing keys.
fn refuse_mixed_cohort(plan: &SweepPlan) -> anyhow::Result<()> {
    let conflicts: Vec<String> = plan
        .runs
        .iter()
        .filter_map(|r| match status::inspect(r, plan.spec.eval) {
            status::RunStatus::Conflict { reason } => {
                Some(format!("{} ({}): {reason}", r.name(), r.run_dir.display()))
            }
            _ => None,
        })
        .collect();
    if conflicts.is_empty() {
        return Ok(());
    }
    Err(bad_input(format!(
        "sweep {}: {} of its {} runs exist under another config than this invocation resolves; a \
         cohort has one config, so nothing is run — re-run with the base config and --set they \
         were trained with, or use another --out:\n  {}",
        plan.spec.name,
        conflicts.len(),
        plan.runs.len(),
        conflicts.join("\n  ")
    )))
}

/// The sweep dir and those of its `report_with` siblings.
fn report_dirs(plan: &SweepPlan, out: &Path) -> Vec<PathBuf> {
    let out = std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf());
    let mut dirs = vec![plan.sweep_dir.clone()];
    dirs.extend(plan.spec.report_with.iter().map(|n| out.join(n)));
    dirs
}

fn finish(outcome: &SweepOutcome) -> anyhow::Result<ExitCode> {
    if outcome.interrupted {
        return Err(anyhow::Error::new(Interrupted(
            "sweep stopped; running runs checkpointed — re-run the same command to continue".into(),
        )));
    }
    let failed = outcome.records.iter().any(|r| r.outcome.is_failure());
    Ok(ExitCode::from(if failed { EXIT_RUN_FAILURE } else { EXIT_OK }))
}

fn run_slurm(
    plan: &SweepPlan,
    program: &Path,
    out: &Path,
    printer: &Printer,
) -> anyhow::Result<ExitCode> {
    let pending: Vec<usize> = plan
        .runs
        .iter()
        .filter(|r| !status::inspect(r, plan.spec.eval).is_done())
        .map(|r| r.index)
        .collect();
    let out = std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf());
    let scripts = slurm::write_scripts(plan, &pending, program, &out, &report_dirs(plan, &out))?;
    printer.result(&format!(
        "{} of {} runs to do; scripts in {}",
        pending.len(),
        plan.runs.len(),
        scripts.dir.display()
    ));
    if slurm::sbatch_available() {
        let ids = slurm::submit(&scripts)?;
        if let Some(a) = &ids.array_job {
            printer.result(&format!("submitted array job {a} ({} tasks)", pending.len()));
        }
        printer.result(&format!(
            "submitted report job {} (after every array task has ended)",
            ids.report_job
        ));
    } else {
        printer.result(&format!(
            "sbatch is not on PATH here; on the cluster's login node run:\n  bash {}\n\
             (it submits {} and then {} with --dependency=afterany:<array job id>)",
            scripts.submit.display(),
            scripts
                .array
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_else(|| "no array (all runs done)".into()),
            scripts.report.display()
        ));
    }
    Ok(ExitCode::from(EXIT_OK))
}

/// The `--dry-run` table: every run with its status and overrides.
pub fn plan_table(plan: &SweepPlan) -> String {
    let mut t = format!(
        "sweep {} ({} runs; base {}; eval {})\n",
        plan.spec.name,
        plan.runs.len(),
        plan.spec.base.display(),
        if plan.spec.eval { "on" } else { "off" }
    );
    t.push_str("index  run                            status                          run dir\n");
    for r in &plan.runs {
        let st = status::inspect(r, plan.spec.eval);
        t.push_str(&format!(
            "{:<6} {:<30} {:<31} {}\n       curriculum {} seed {} iterations {}; --set {}\n",
            r.index,
            r.name(),
            st.describe(),
            r.run_dir.display(),
            r.curriculum,
            r.seed,
            r.iterations,
            r.train_set_args().join(" ")
        ));
        if let Some(teacher) = &r.teacher {
            t.push_str(&format!("       psc distill --teacher {}\n", teacher.display()));
        }
    }
    let todo = plan.runs.iter().filter(|r| !status::inspect(r, plan.spec.eval).is_done()).count();
    t.push_str(&format!("{todo} of {} runs to do", plan.runs.len()));
    t
}

/// The end-of-sweep table: every run, what happened, on which device, where its log is.
pub fn summary_table(outcome: &SweepOutcome) -> String {
    let mut t = String::new();
    let mut failures = Vec::new();
    for r in &outcome.records {
        let what = match &r.outcome {
            Outcome::AlreadyDone => "already done".to_string(),
            Outcome::Completed => "completed".to_string(),
            Outcome::Failed { reason, .. } => {
                failures.push(r);
                format!("FAILED: {reason}")
            }
            Outcome::Interrupted { step } => format!("interrupted during {step}"),
            Outcome::NotStarted => "not started".to_string(),
        };
        t.push_str(&format!(
            "{:<32} {:<16} {}\n",
            format!("{}/seed_{}", r.label, r.seed),
            r.devices(),
            what
        ));
    }
    let n = outcome.records.len();
    let done = outcome
        .records
        .iter()
        .filter(|r| matches!(r.outcome, Outcome::AlreadyDone | Outcome::Completed))
        .count();
    t.push_str(&format!("{done} of {n} runs done, {} failed", failures.len()));
    if outcome.interrupted {
        t.push_str(" — interrupted: re-run the same command to continue");
    }
    for r in failures {
        t.push_str(&format!("\nfailed: {}/seed_{} — log {}", r.label, r.seed, r.log.display()));
    }
    t
}

/// `<sweep dir>/sweep_summary.json`: the plan, the slots and what happened to each run.
fn write_summary(plan: &SweepPlan, slots: &[Slot], outcome: &SweepOutcome) -> anyhow::Result<()> {
    let v = serde_json::json!({
        "sweep": plan.spec.name,
        "spec": plan.spec.path,
        "base": plan.spec.base,
        "finished_at": exec::utc_now(),
        "interrupted": outcome.interrupted,
        "slots": slots.iter().map(Slot::device).collect::<Vec<_>>(),
        "runs": outcome.records,
    });
    let path = plan.sweep_dir.join("sweep_summary.json");
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(&v)?)
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// `<sweep dir>/.sweep.lock`, an OS file lock (`flock`) the process holds while it lives: a local
/// sweep holds it exclusively (two would train the same runs twice), each `--only-index` task
/// (a Slurm array task, or by hand) shared — tasks run beside one another, never beside a whole
/// local sweep of the same dir. Each run dir is guarded by its own lock besides (run_dir.rs). The
/// OS releases it however the process ends, so there is no stale lock to take over.
pub struct SweepLock {
    _file: std::fs::File,
}

/// The lock file of a sweep dir.
pub const SWEEP_LOCK_FILE: &str = ".sweep.lock";

impl SweepLock {
    /// Take the sweep dir's lock (`exclusive` for a whole sweep, shared for `--only-index`), or
    /// bad input naming who holds it.
    pub fn acquire(sweep_dir: &Path, exclusive: bool) -> anyhow::Result<SweepLock> {
        Self::acquire_checked(sweep_dir, exclusive, || Ok(()))
    }

    /// [`SweepLock::acquire`], then `check` with the lock held and before the lock file records
    /// its holder: a refused invocation (by the lock or by `check`) writes nothing.
    pub fn acquire_checked(
        sweep_dir: &Path,
        exclusive: bool,
        check: impl FnOnce() -> anyhow::Result<()>,
    ) -> anyhow::Result<SweepLock> {
        use std::io::Write as _;
        let path = sweep_dir.join(SWEEP_LOCK_FILE);
        let Some(mut file) = crate::run_dir::try_flock(&path, exclusive)? else {
            let holder = crate::run_dir::lock_holder_line(&path);
            return Err(bad_input(if exclusive {
                format!(
                    "another psc sweep is running in {}: a whole sweep (the last recorded: \
                     {holder}) or `--only-index` tasks; wait for it or stop it first — one sweep \
                     writes a sweep dir at a time",
                    sweep_dir.display()
                )
            } else {
                format!(
                    "a whole psc sweep is running in {} ({holder}); `--only-index` waits for it \
                     to finish or be stopped",
                    sweep_dir.display()
                )
            }));
        };
        check()?;
        if exclusive {
            file.set_len(0)?;
            writeln!(file, "pid {} (sweep)", std::process::id())?;
        }
        Ok(SweepLock { _file: file })
    }
}
