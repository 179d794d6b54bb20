//! Launching one step of one run as a child process of this same binary
//! (`std::env::current_exe()`): `psc train … --out RUN_DIR`, `psc resume RUN_DIR` or
//! `psc eval RUN_DIR`, with stdout and stderr appended to `RUN_DIR/log.txt`.
//!
//! Every step is framed in the log by a header (sweep, run, step, device, time, command line) and a
//! footer (exit code, duration) written by the sweep, so the log tells what ran where even when a
//! child dies without a word. Children get their own process group, so a terminal's Ctrl-C reaches
//! only the sweep, which forwards exactly one SIGINT to each child (they checkpoint and exit 130);
//! and, on Linux, a parent-death signal (SIGTERM), so a sweep that is killed outright does not
//! leave orphans training on.

use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Instant;

use anyhow::Context;

use crate::sweep::devices::Slot;
use crate::sweep::plan::{PlannedRun, SweepPlan};
use crate::sweep::spec::Override;

/// One step of a run's life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// `psc train` from scratch.
    Train,
    /// `psc resume` from the last complete checkpoint.
    Resume,
    /// `psc eval`.
    Eval,
}

impl Step {
    pub fn name(self) -> &'static str {
        match self {
            Step::Train => "train",
            Step::Resume => "resume",
            Step::Eval => "eval",
        }
    }
}

/// The arguments of the child command for `step` (after the program name).
pub fn step_args(plan: &SweepPlan, run: &PlannedRun, step: Step) -> Vec<String> {
    let dir = run.run_dir.display().to_string();
    match step {
        Step::Train => {
            let mut a = match &run.teacher {
                Some(t) => vec!["distill".into(), "--teacher".into(), t.display().to_string()],
                None => vec!["train".into()],
            };
            a.extend(["--config".into(), plan.spec.base.display().to_string()]);
            for s in run.train_set_args() {
                a.push("--set".into());
                a.push(s);
            }
            a.extend(["--out".into(), dir]);
            a
        }
        Step::Resume => vec!["resume".into(), dir],
        Step::Eval => {
            let mut a = vec!["eval".into(), dir];
            for o in &plan.spec.eval_overrides {
                a.push("--set".into());
                a.push(Override::to_set_arg(o));
            }
            a
        }
    }
}

/// Environment variables a child in `slot` gets, on top of the sweep's own.
pub fn slot_env(slot: &Slot) -> Vec<(String, String)> {
    let mut env = Vec::new();
    match (&slot.gpu, &slot.cpus) {
        (Some(gpu), _) => env.push(("CUDA_VISIBLE_DEVICES".into(), gpu.clone())),
        (None, cpus) => {
            // A CPU slot sees no GPU, so `runtime.platform = "auto"` cannot grab one that another
            // slot (or another user) holds.
            env.push(("CUDA_VISIBLE_DEVICES".into(), String::new()));
            if let Some(c) = cpus {
                let n = c.len().max(1).to_string();
                for var in ["OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"] {
                    env.push((var.into(), n.clone()));
                }
            }
        }
    }
    env.push(("PSC_SWEEP_DEVICE".into(), slot.device()));
    env
}

/// A running child step.
#[derive(Debug)]
pub struct RunningStep {
    pub step: Step,
    pub child: Child,
    pub started: Instant,
    /// Where the log is being written now (a partial log beside the run dir until `psc train`
    /// has created the run dir; see [`RunningStep::settle_log`]).
    log_now: PathBuf,
    /// `RUN_DIR/log.txt`.
    pub log: PathBuf,
    run_dir: PathBuf,
    /// Whether [`RunningStep::interrupt`] has signalled the child already.
    interrupted: bool,
}

/// The partial log of a fresh run, written beside its (not yet existing) run dir.
fn partial_log_path(run_dir: &Path) -> PathBuf {
    let name = run_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    run_dir.with_file_name(format!(".{name}.log.partial"))
}

/// Prepare a run directory that must be trained from scratch: its old log (if any) is carried
/// into the new log, the directory itself removed (it holds no complete checkpoint — see
/// `status::RunStatus::Restart`), so that `psc train` finds no existing run. Only a directory psc
/// made is removed (a run dir by its manifest, or the skeleton of one that never started:
/// `run_dir::is_unstarted_run_dir`), and only under its writer lock: a live run (a `psc train`
/// before its first checkpoint, another sweep's task) is refused as bad input, untouched.
pub fn clear_for_restart(run_dir: &Path) -> anyhow::Result<()> {
    use crate::run_dir::{LOCK_FILE, is_unstarted_run_dir, psc_manifest};
    if psc_manifest(run_dir).is_none() && !is_unstarted_run_dir(run_dir) {
        return Err(crate::error::bad_input(format!(
            "{} is not a PSC run directory (no manifest.json written by psc); the sweep will not \
             remove it — move it away, or use another --out",
            run_dir.display()
        )));
    }
    let held = crate::run_dir::lock(run_dir, "sweep restart")?;
    let old_log = crate::files::read(run_dir.join("log.txt")).unwrap_or_default();
    let clear = || -> std::io::Result<()> {
        for entry in std::fs::read_dir(run_dir)? {
            let entry = entry?;
            if entry.file_name() == LOCK_FILE {
                continue;
            }
            let path = entry.path();
            if path.is_dir() && !path.is_symlink() {
                std::fs::remove_dir_all(&path)?;
            } else {
                std::fs::remove_file(&path)?;
            }
        }
        // The lock file last, while still held; then the empty directory.
        std::fs::remove_file(run_dir.join(LOCK_FILE))?;
        std::fs::remove_dir(run_dir)
    };
    clear().with_context(|| format!("cannot clear {} for a restart", run_dir.display()))?;
    drop(held);
    if !old_log.is_empty() {
        let p = partial_log_path(run_dir);
        let mut f = crate::files::append_regular(&p)?;
        f.write_all(&old_log)?;
        writeln!(f, "=== (log of the attempt above ends here; it left no complete checkpoint)")?;
    }
    Ok(())
}

/// Start `step` of `run` in `slot`. `program` is the `psc` binary.
pub fn spawn(
    program: &Path,
    plan: &SweepPlan,
    run: &PlannedRun,
    step: Step,
    slot: &Slot,
) -> anyhow::Result<RunningStep> {
    let parent = run.run_dir.parent().context("run dir has no parent")?;
    std::fs::create_dir_all(parent)
        .with_context(|| format!("cannot create {}", parent.display()))?;
    let log = run.run_dir.join("log.txt");
    let log_now = if run.run_dir.exists() { log.clone() } else { partial_log_path(&run.run_dir) };
    let mut file = crate::files::append_regular(&log_now)
        .with_context(|| format!("cannot open log {}", log_now.display()))?;
    let args = step_args(plan, run, step);
    let mut env = slot_env(slot);
    if let Some(v) = &plan.venv {
        env.push(("VIRTUAL_ENV".into(), v.display().to_string()));
    }
    let visible = env
        .iter()
        .find(|(k, _)| k == "CUDA_VISIBLE_DEVICES")
        .map(|(_, v)| v.as_str())
        .unwrap_or("");
    writeln!(
        file,
        "=== psc sweep {} | run {} (index {}) | step {} | device {} (CUDA_VISIBLE_DEVICES={visible:?}) | {}",
        plan.spec.name,
        run.name(),
        run.index,
        step.name(),
        slot.device(),
        utc_now()
    )?;
    writeln!(file, "=== command: {} {}", program.display(), shell_words(&args))?;
    file.flush()?;

    let mut cmd = Command::new(program);
    cmd.args(&args)
        .envs(env)
        .stdin(Stdio::null())
        .stdout(Stdio::from(file.try_clone()?))
        .stderr(Stdio::from(file))
        .process_group(0);
    let pin = slot.cpus.clone();
    let parent_pid = std::process::id() as libc::pid_t;
    // SAFETY: the closure runs between fork and exec and only makes async-signal-safe syscalls
    // (prctl, getppid, sched_setaffinity) on data prepared before the fork.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if let Some(cpus) = &pin {
            for &c in cpus {
                libc::CPU_SET(c, &mut set);
            }
        }
        cmd.pre_exec(move || {
            #[cfg(target_os = "linux")]
            {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong);
                if libc::getppid() != parent_pid {
                    // The sweep died between fork and prctl: do not start an orphan.
                    libc::_exit(130);
                }
            }
            if pin.is_some()
                && libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let child = cmd
        .spawn()
        .with_context(|| format!("cannot start {} {}", program.display(), step.name()))?;
    Ok(RunningStep {
        step,
        child,
        started: Instant::now(),
        log_now,
        log,
        run_dir: run.run_dir.clone(),
        interrupted: false,
    })
}

impl RunningStep {
    /// Move a fresh run's partial log into `RUN_DIR/log.txt` once `psc train` has created the run
    /// dir (the child keeps writing to the same file through its open descriptor). With
    /// `force`, create the run dir if the child never did (it failed before), so the log is kept
    /// where the summary says it is.
    pub fn settle_log(&mut self, force: bool) {
        if self.log_now == self.log {
            return;
        }
        if force && !self.run_dir.exists() {
            let _ = std::fs::create_dir_all(&self.run_dir);
        }
        if self.run_dir.is_dir() && std::fs::rename(&self.log_now, &self.log).is_ok() {
            self.log_now = self.log.clone();
        }
    }

    /// Append the step's footer (exit status, duration) to its log.
    pub fn write_footer(&mut self, code: Option<i32>) {
        self.settle_log(true);
        let secs = self.started.elapsed().as_secs_f64();
        let status = match code {
            Some(c) => format!("exit code {c}"),
            None => "killed by a signal".into(),
        };
        if let Ok(mut f) = crate::files::append_regular(&self.log_now) {
            let _ = writeln!(
                f,
                "=== {} finished: {status} after {secs:.1} s ({})",
                self.step.name(),
                utc_now()
            );
        }
    }

    /// Forward SIGINT (the child checkpoints and exits 130), once: a second SIGINT would make
    /// the child exit without a checkpoint, and one stop request often arrives as several
    /// signals (under Slurm, SIGTERM to every process of the job plus the batch shell's relay).
    pub fn interrupt(&mut self) {
        if std::mem::replace(&mut self.interrupted, true) {
            return;
        }
        if let Ok(pid) = libc::pid_t::try_from(self.child.id()) {
            // SAFETY: kill(2) with a pid of our own child.
            unsafe {
                libc::kill(pid, libc::SIGINT);
            }
        }
    }
}

/// Arguments joined for display, quoting the ones a shell would split.
pub fn shell_words(args: &[String]) -> String {
    args.iter().map(|a| shell_quote(a)).collect::<Vec<_>>().join(" ")
}

/// One argument quoted for a POSIX shell when needed.
pub fn shell_quote(a: &str) -> String {
    let plain =
        !a.is_empty() && a.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:,@%+".contains(c));
    if plain { a.to_string() } else { format!("'{}'", a.replace('\'', "'\\''")) }
}

/// Current UTC time as `YYYY-MM-DD HH:MM:SS UTC` (no time-zone database needed).
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    format_utc(secs)
}

/// Seconds since the epoch as a UTC date-time (H. Hinnant's days-to-civil algorithm).
pub fn format_utc(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02} UTC", rem / 3600, (rem / 60) % 60, rem % 60)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn utc_dates_are_right() {
        assert_eq!(format_utc(0), "1970-01-01 00:00:00 UTC");
        // 2000-02-29 12:34:56 UTC (a leap day).
        assert_eq!(format_utc(951_827_696), "2000-02-29 12:34:56 UTC");
        assert_eq!(format_utc(1_798_761_599), "2026-12-31 23:59:59 UTC");
    }

    #[test]
    fn quoting() {
        assert_eq!(shell_quote("run.iterations=4"), "run.iterations=4");
        assert_eq!(shell_quote("a b"), "'a b'");
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
        assert_eq!(shell_quote("x=\"13\""), "'x=\"13\"'");
    }

    #[test]
    fn slot_environment() {
        let gpu = Slot { id: 0, gpu: Some("1".into()), cpus: None };
        assert!(slot_env(&gpu).contains(&("CUDA_VISIBLE_DEVICES".into(), "1".into())));
        let cpu = Slot { id: 1, gpu: None, cpus: Some(vec![2, 3]) };
        let env = slot_env(&cpu);
        assert!(env.contains(&("CUDA_VISIBLE_DEVICES".into(), String::new())));
        assert!(env.contains(&("OMP_NUM_THREADS".into(), "2".into())));
    }
}
