//! The local scheduler: runs a sweep's unfinished runs on its worker slots, at most one run per
//! slot at a time, each run's train-or-resume and eval as child processes in the same slot.
//!
//! One thread polls the children (no worker threads: the parent-death signal of each child is tied
//! to the thread that spawned it). A failed run does not stop the others. SIGINT, SIGTERM or
//! SIGUSR1 (Slurm's pre-timeout signal) stop launching, forward SIGINT to every running child and
//! wait for them to checkpoint and exit; the sweep then reports itself interrupted (exit 130) and a
//! re-run continues where it stopped.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::sweep::devices::Slot;
use crate::sweep::exec::{self, RunningStep, Step};
use crate::sweep::plan::{PlannedRun, SweepPlan};
use crate::sweep::progress::{Printer, RunBar, current_iteration};
use crate::sweep::status::{self, RunStatus};

/// How a run ended in this invocation of the sweep.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum Outcome {
    /// Trained and evaluated before this invocation: skipped.
    AlreadyDone,
    /// Finished in this invocation.
    Completed,
    /// A step failed (non-zero exit, or exited 0 without finishing), or the run was refused.
    Failed { step: Option<&'static str>, exit_code: Option<i32>, reason: String },
    /// Stopped by the sweep's interruption (the child checkpointed).
    Interrupted { step: &'static str },
    /// Not started because the sweep was interrupted first.
    NotStarted,
}

impl Outcome {
    pub fn is_failure(&self) -> bool {
        matches!(self, Outcome::Failed { .. })
    }
}

/// One child process of a run.
#[derive(Debug, Clone, Serialize)]
pub struct StepRecord {
    pub step: &'static str,
    pub device: String,
    pub exit_code: Option<i32>,
    pub started_unix_ms: u128,
    pub finished_unix_ms: u128,
}

/// What happened to one run.
#[derive(Debug, Clone, Serialize)]
pub struct RunRecord {
    pub index: usize,
    pub label: String,
    pub seed: u64,
    pub run_dir: PathBuf,
    pub log: PathBuf,
    /// Its state before this invocation (`new`, `resumable at iteration 4`, …).
    pub status_before: String,
    pub steps: Vec<StepRecord>,
    #[serde(flatten)]
    pub outcome: Outcome,
}

impl RunRecord {
    /// The devices the run used in this invocation (for the summary), e.g. `GPU 1`.
    pub fn devices(&self) -> String {
        let mut d: Vec<&str> = self.steps.iter().map(|s| s.device.as_str()).collect();
        d.dedup();
        if d.is_empty() { "-".into() } else { d.join(", ") }
    }
}

/// The result of one invocation of the scheduler.
#[derive(Debug, Clone, Serialize)]
pub struct SweepOutcome {
    pub records: Vec<RunRecord>,
    pub interrupted: bool,
}

/// A run in a slot.
struct Job {
    run: usize,
    step: RunningStep,
    bar: RunBar,
    started_unix_ms: u128,
}

fn unix_ms() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0)
}

/// SIGINT/SIGTERM/SIGUSR1 → a flag the loop polls.
pub fn install_stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in
        [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM, signal_hook::consts::SIGUSR1]
    {
        signal_hook::flag::register(sig, Arc::clone(&flag))?;
    }
    Ok(flag)
}

/// Run `runs` (indices into `plan.runs`) on `slots`. Never returns early on a failed run.
pub fn execute(
    program: &Path,
    plan: &SweepPlan,
    runs: &[usize],
    slots: &[Slot],
    printer: &mut Printer,
    stop: &AtomicBool,
) -> SweepOutcome {
    let eval = plan.spec.eval;
    let mut records: Vec<RunRecord> = runs
        .iter()
        .map(|&i| {
            let r = &plan.runs[i];
            RunRecord {
                index: r.index,
                label: r.label.clone(),
                seed: r.seed,
                run_dir: r.run_dir.clone(),
                log: r.run_dir.join("log.txt"),
                status_before: String::new(),
                steps: Vec::new(),
                outcome: Outcome::NotStarted,
            }
        })
        .collect();
    let mut queue = std::collections::VecDeque::new();
    for (k, &i) in runs.iter().enumerate() {
        let st = status::inspect(&plan.runs[i], eval);
        records[k].status_before = st.describe();
        match st {
            RunStatus::Done { .. } => records[k].outcome = Outcome::AlreadyDone,
            RunStatus::WaitingForTeacher { reason } => {
                printer
                    .status(&format!("not started {}: its teacher {reason}", plan.runs[i].name()));
                records[k].outcome = Outcome::Failed {
                    step: None,
                    exit_code: None,
                    reason: format!(
                        "waiting for its teacher ({reason}): finish the teachers' sweep first, then run this one again"
                    ),
                };
            }
            RunStatus::Conflict { reason } => {
                printer.status(&format!("refused {}: {reason}", plan.runs[i].name()));
                records[k].outcome = Outcome::Failed {
                    step: None,
                    exit_code: None,
                    reason: format!(
                        "{reason}; the run dir belongs to another config — use another --out or \
                         remove {}",
                        plan.runs[i].run_dir.display()
                    ),
                };
            }
            _ => queue.push_back(k),
        }
    }

    printer.start_overall(records.len() as u64);
    let mut jobs: Vec<Option<Job>> = slots.iter().map(|_| None).collect();
    let mut interrupted = false;
    let mut last_refresh = Instant::now() - Duration::from_secs(10);
    loop {
        if stop.swap(false, Ordering::SeqCst) {
            if !interrupted {
                printer.status("interrupt: letting running runs checkpoint and stop (re-run the sweep to continue)");
            }
            interrupted = true;
            for job in jobs.iter_mut().flatten() {
                job.step.interrupt();
            }
        }

        // Reap finished children; a run whose training finished goes on to eval in its slot.
        for (s, slot_job) in jobs.iter_mut().enumerate() {
            let Some(job) = slot_job.as_mut() else {
                continue;
            };
            job.step.settle_log(false);
            let exit = match job.step.child.try_wait() {
                Ok(Some(status)) => Some(status.code()),
                Ok(None) => None,
                Err(e) => {
                    printer.status(&format!(
                        "cannot wait for {}: {e}",
                        plan.runs[runs[job.run]].name()
                    ));
                    Some(None)
                }
            };
            let Some(code) = exit else { continue };
            let Some(job) = slot_job.take() else { continue };
            let next =
                finish_step(plan, runs, &mut records, job, code, &slots[s], interrupted, printer);
            if let Some(step) = next {
                *slot_job =
                    launch(program, plan, runs, &mut records, step.0, step.1, &slots[s], printer);
            }
        }

        if !interrupted {
            for (s, slot_job) in jobs.iter_mut().enumerate() {
                while slot_job.is_none() {
                    let Some(k) = queue.pop_front() else { break };
                    let run = &plan.runs[runs[k]];
                    let step = match status::inspect(run, eval) {
                        RunStatus::New => Step::Train,
                        RunStatus::Restart { .. } => {
                            if let Err(e) = exec::clear_for_restart(&run.run_dir) {
                                records[k].outcome = Outcome::Failed {
                                    step: Some("train"),
                                    exit_code: None,
                                    reason: format!("{e:#}"),
                                };
                                continue;
                            }
                            Step::Train
                        }
                        RunStatus::Resumable { .. } => Step::Resume,
                        RunStatus::Trained { .. } => Step::Eval,
                        RunStatus::Done { .. } => {
                            records[k].outcome = Outcome::AlreadyDone;
                            continue;
                        }
                        RunStatus::Conflict { reason }
                        | RunStatus::WaitingForTeacher { reason } => {
                            records[k].outcome =
                                Outcome::Failed { step: None, exit_code: None, reason };
                            continue;
                        }
                    };
                    *slot_job =
                        launch(program, plan, runs, &mut records, k, step, &slots[s], printer);
                }
            }
        }

        let running = jobs.iter().flatten().count();
        if last_refresh.elapsed() >= Duration::from_millis(500) {
            for job in jobs.iter().flatten() {
                let run = &plan.runs[runs[job.run]];
                let it = match job.step.step {
                    Step::Eval => Some(run.iterations),
                    _ => current_iteration(&run.run_dir),
                };
                job.bar.update(it, job.step.step.name());
            }
            last_refresh = Instant::now();
        }
        let failed = records.iter().filter(|r| r.outcome.is_failure()).count();
        let done = records
            .iter()
            .filter(|r| matches!(r.outcome, Outcome::AlreadyDone | Outcome::Completed))
            .count();
        printer.set_counts((done + failed) as u64, done, running, failed);
        if running == 0 && (interrupted || queue.is_empty()) {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    printer.finish();
    SweepOutcome { records, interrupted }
}

/// Start `step` of run `k` in `slot`, recording a failure to start.
#[allow(clippy::too_many_arguments)]
fn launch(
    program: &Path,
    plan: &SweepPlan,
    runs: &[usize],
    records: &mut [RunRecord],
    k: usize,
    step: Step,
    slot: &Slot,
    printer: &Printer,
) -> Option<Job> {
    let run: &PlannedRun = &plan.runs[runs[k]];
    match exec::spawn(program, plan, run, step, slot) {
        Ok(rs) => {
            printer.status(&format!(
                "start  {} {} on {} (log {})",
                run.name(),
                step.name(),
                slot.device(),
                rs.log.display()
            ));
            let bar =
                printer.run_bar(&format!("{} [{}]", run.name(), slot.device()), run.iterations);
            Some(Job { run: k, step: rs, bar, started_unix_ms: unix_ms() })
        }
        Err(e) => {
            records[k].outcome = Outcome::Failed {
                step: Some(step.name()),
                exit_code: None,
                reason: format!("{e:#}"),
            };
            printer.status(&format!("FAILED {} {}: {e:#}", run.name(), step.name()));
            None
        }
    }
}

/// Record a finished child; returns the next step of the same run, if any.
#[allow(clippy::too_many_arguments)]
fn finish_step(
    plan: &SweepPlan,
    runs: &[usize],
    records: &mut [RunRecord],
    mut job: Job,
    code: Option<i32>,
    slot: &Slot,
    interrupted: bool,
    printer: &Printer,
) -> Option<(usize, Step)> {
    job.step.write_footer(code);
    let k = job.run;
    let run = &plan.runs[runs[k]];
    let step = job.step.step;
    records[k].log = job.step.log.clone();
    records[k].steps.push(StepRecord {
        step: step.name(),
        device: slot.device(),
        exit_code: code,
        started_unix_ms: job.started_unix_ms,
        finished_unix_ms: unix_ms(),
    });
    let fail = |records: &mut [RunRecord], reason: String| {
        printer.status(&format!(
            "FAILED {} {}: {reason} (log {})",
            run.name(),
            step.name(),
            job.step.log.display()
        ));
        records[k].outcome = Outcome::Failed { step: Some(step.name()), exit_code: code, reason };
        None
    };
    match code {
        Some(0) => {}
        Some(130) if interrupted => {
            printer.status(&format!("stopped {} {} (checkpointed)", run.name(), step.name()));
            records[k].outcome = Outcome::Interrupted { step: step.name() };
            return None;
        }
        Some(c) => {
            return fail(records, format!("`psc {}` exited with code {c}", step.name()));
        }
        None => {
            return fail(records, format!("`psc {}` was killed by a signal", step.name()));
        }
    }
    match step {
        Step::Train | Step::Resume => {
            let reached = status::manifest_iteration(&run.run_dir).unwrap_or(0);
            if reached < run.iterations {
                return fail(
                    records,
                    format!(
                        "exited 0 but manifest.json says {reached} of {} iterations",
                        run.iterations
                    ),
                );
            }
            if !plan.spec.eval {
                printer.status(&format!("done   {} ({} iterations)", run.name(), reached));
                records[k].outcome = Outcome::Completed;
                None
            } else if interrupted {
                records[k].outcome = Outcome::Interrupted { step: step.name() };
                None
            } else {
                Some((k, Step::Eval))
            }
        }
        Step::Eval => {
            if !status::is_evaluated(&run.run_dir) {
                return fail(records, "exited 0 but wrote no eval/summary.json".into());
            }
            printer.status(&format!("done   {}", run.name()));
            records[k].outcome = Outcome::Completed;
            None
        }
    }
}
