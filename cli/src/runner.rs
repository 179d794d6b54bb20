//! The iteration loop: plan → step → check → observe → log → checkpoint (docs/architecture.md, docs/runs.md).
//!
//! [`Trainer`] owns one run: the backend (the jitted JAX pipeline behind an opaque handle), the
//! curriculum, the run directory and the counters. [`Trainer::run`] is the loop; it reads like
//! the pseudocode of one PPO run. Stopping:
//! - NaN/Inf in a metric or episode statistic → error naming the iteration and the value; the
//!   iteration is not logged and the last good checkpoint stays the run's resume point (exit 1).
//! - SIGINT/SIGTERM/SIGUSR1 ([`install_stop_flag`]) → the current iteration finishes, a checkpoint is
//!   written, and the loop returns [`Interrupted`] (exit 130). A second signal exits at once.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

use anyhow::Context as _;

use crate::backend::Backend;
use crate::checkpoint::{self, CheckpointMeta};
use crate::config::Config;
use crate::curriculum::Curriculum;
use crate::error::{Interrupted, bad_input};
use crate::logging::progress::{KeyMetrics, Progress};
use crate::logging::{IterationRecord, MetricsLine, RunLogs};
use crate::run_dir::{RUN_FORMAT, RunDir, RunManifest, unix_now};
use crate::types::{Spec, StepResult};

/// A repeat of the stop signal within this window is the same request delivered twice, not a
/// second Ctrl-C: `timeout`, Slurm and shells signal both the process and its process group, so one
/// request often arrives twice within microseconds.
const REPEAT_WINDOW_NS: u64 = 500_000_000;

/// Metrics the runner appends to the backend's in `metrics.jsonl` and TensorBoard: envs seen
/// graduated (cleared the top level) so far, and that count over the run's env count.
pub const CURRICULUM_METRICS: [&str; 2] =
    ["curriculum/graduated_envs", "curriculum/graduated_fraction"];

/// Nanoseconds (+1, so never 0) since the first call, from the monotonic clock (clock_gettime is
/// async-signal-safe).
fn monotonic_ns() -> u64 {
    static ORIGIN: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    ORIGIN.get_or_init(Instant::now).elapsed().as_nanos() as u64 + 1
}

/// Register SIGINT, SIGTERM and SIGUSR1 (Slurm's pre-timeout signal): the first sets the
/// returned flag (the loop stops after the current iteration and checkpoints); a second one more
/// than [`REPEAT_WINDOW_NS`] later terminates the process with exit code 130 (no checkpoint).
///
/// Call this *after* the Python interpreter started and reset its SIGINT handler (the python
/// backend does that), so Python never sees the signal.
pub fn install_stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    static FIRST_NS: AtomicU64 = AtomicU64::new(0);
    let flag = Arc::new(AtomicBool::new(false));
    monotonic_ns(); // fix the clock's origin outside the handler
    for sig in
        [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM, signal_hook::consts::SIGUSR1]
    {
        let flag = Arc::clone(&flag);
        let handler = move || {
            let now = monotonic_ns();
            match FIRST_NS.compare_exchange(0, now, Ordering::SeqCst, Ordering::SeqCst) {
                Ok(_) => flag.store(true, Ordering::SeqCst),
                Err(first) if now.saturating_sub(first) > REPEAT_WINDOW_NS => {
                    signal_hook::low_level::exit(130)
                }
                Err(_) => {} // the same request, delivered again
            }
        };
        // SAFETY: the handler only touches atomics, reads the monotonic clock and calls the
        // async-signal-safe `_exit` (signal_hook::low_level::exit).
        unsafe { signal_hook::low_level::register(sig, handler) }
            .context("installing the signal handler")?;
    }
    Ok(flag)
}

/// How many `iter_*` entries `checkpoints/` holds.
fn checkpoint_dirs(run: &RunDir) -> usize {
    std::fs::read_dir(run.checkpoints_dir()).map_or(0, |d| {
        d.flatten().filter(|e| e.file_name().to_string_lossy().starts_with("iter_")).count()
    })
}

/// Where a resumed run continues from: a verified checkpoint, or nothing (start over).
#[derive(Debug, Clone)]
pub struct ResumePoint {
    pub manifest: RunManifest,
    /// The verified checkpoint (`None`: the run never completed a checkpoint).
    pub checkpoint: Option<(std::path::PathBuf, checkpoint::CheckpointManifest)>,
}

impl ResumePoint {
    /// Read `RUN_DIR/manifest.json` and verify the checkpoint it points to (checksums, and that
    /// the config was not edited). Touches nothing; every failure is bad input.
    pub fn load(run: &RunDir) -> anyhow::Result<ResumePoint> {
        let manifest = run.read_manifest()?;
        if manifest.api_version != crate::API_VERSION {
            return Err(bad_input(format!(
                "{}: the run was trained with Python API version {} and this psc speaks version {}; \
                 resume it with the psc that trained it",
                run.manifest().display(),
                manifest.api_version,
                crate::API_VERSION
            )));
        }
        checkpoint::verified_config_text(run, &manifest)?;
        let checkpoint = match &manifest.last_checkpoint {
            // A run killed after its first checkpoint dir was renamed into place but before the
            // manifest named it still says iteration 0: it starts over, as it would have (that
            // leaves one checkpoint dir, the first). A manifest that recorded progress but names
            // no checkpoint, or names none beside several checkpoints, is damaged.
            None if (manifest.iteration > 0 && checkpoint_dirs(run) > 0)
                || checkpoint_dirs(run) > 1 =>
            {
                return Err(bad_input(format!(
                    "{} names no checkpoint (last_checkpoint null) but {} holds {}; the manifest \
                     is damaged — resuming would start over and drop the logs (restore the \
                     manifest, or start the run again with `psc train --overwrite`)",
                    run.manifest().display(),
                    run.checkpoints_dir().display(),
                    checkpoint_dirs(run)
                )));
            }
            None => None,
            Some(rel) => {
                let dir = run.root().join(rel);
                let m = checkpoint::verify_with_digest(
                    &dir,
                    manifest.last_checkpoint_sha256.as_deref(),
                )?;
                Some((dir, m))
            }
        };
        Ok(ResumePoint { manifest, checkpoint })
    }

    /// Completed iterations at the resume point.
    pub fn iteration(&self) -> u64 {
        self.checkpoint.as_ref().map_or(0, |(_, m)| m.iteration)
    }
}

/// What a finished [`Trainer::run`] reports.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    pub iterations: u64,
    pub env_steps: u64,
    /// Iterations run by this process.
    pub ran: u64,
    pub seconds: f64,
}

/// One run in progress.
pub struct Trainer {
    run: RunDir,
    cfg: Config,
    backend: Box<dyn Backend>,
    spec: Spec,
    curriculum: Curriculum,
    /// Completed iterations (= the 0-based index of the next one).
    iteration: u64,
    env_steps: u64,
    /// Iteration of the last complete checkpoint, if any.
    last_checkpoint: Option<u64>,
    git_revision: Option<String>,
    config_sha256: String,
    resumed: bool,
    /// A student's teacher (kept in every manifest the run writes).
    teacher: Option<crate::run_dir::TeacherRecord>,
}

impl Trainer {
    /// A new run in a freshly created run dir: writes `config.resolved.toml` and the manifest.
    pub fn start(run: RunDir, cfg: Config, backend: Box<dyn Backend>) -> anyhow::Result<Trainer> {
        Self::start_with_teacher(run, cfg, backend, None)
    }

    /// [`Trainer::start`] for a student (`psc distill`): the manifest records its teacher.
    pub fn start_with_teacher(
        run: RunDir,
        cfg: Config,
        backend: Box<dyn Backend>,
        teacher: Option<crate::run_dir::TeacherRecord>,
    ) -> anyhow::Result<Trainer> {
        let spec = checked_spec(&cfg, backend.as_ref())?;
        let curriculum = new_curriculum(&cfg, &spec)?;
        let resolved = cfg.to_toml_string()?;
        crate::run_dir::write_atomic(&run.config_resolved(), resolved.as_bytes())?;
        let t = Trainer {
            run,
            cfg,
            backend,
            spec,
            curriculum,
            iteration: 0,
            env_steps: 0,
            last_checkpoint: None,
            git_revision: crate::run_dir::git_revision(),
            config_sha256: crate::checkpoint::sha256_bytes(resolved.as_bytes()),
            resumed: false,
            teacher,
        };
        t.write_run_manifest(None)?;
        Ok(t)
    }

    /// Continue a run from a verified [`ResumePoint`]: restores the backend and the curriculum.
    pub fn resume(
        run: RunDir,
        cfg: Config,
        mut backend: Box<dyn Backend>,
        at: ResumePoint,
    ) -> anyhow::Result<Trainer> {
        let spec = checked_spec(&cfg, backend.as_ref())?;
        let (curriculum, iteration, env_steps) = match &at.checkpoint {
            None => (new_curriculum(&cfg, &spec)?, 0, 0),
            Some((dir, m)) => {
                backend
                    .restore(&dir.join(checkpoint::BACKEND_DIR))
                    .with_context(|| format!("restoring the backend from {}", dir.display()))?;
                let path = dir.join(checkpoint::CURRICULUM_FILE);
                let text = crate::files::read_to_string(&path)
                    .with_context(|| format!("reading {}", path.display()))?;
                let curriculum: Curriculum = serde_json::from_str(&text).map_err(|e| {
                    bad_input(format!("{} does not hold a curriculum state: {e}", path.display()))
                })?;
                (curriculum, m.iteration, m.env_steps)
            }
        };
        checkpoint::remove_partial(&run)?;
        Ok(Trainer {
            run,
            cfg,
            backend,
            spec,
            curriculum,
            iteration,
            env_steps,
            last_checkpoint: at.checkpoint.as_ref().map(|(_, m)| m.iteration),
            git_revision: crate::run_dir::git_revision(),
            config_sha256: at.manifest.config_sha256.clone(),
            resumed: true,
            teacher: at.manifest.teacher.clone(),
        })
    }

    /// Completed iterations.
    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    /// The loop. Returns when `run.iterations` are done (and checkpointed), or with an error:
    /// [`Interrupted`] after `stop` was raised, a run failure on NaN/Inf or a backend error.
    pub fn run(&mut self, stop: &AtomicBool) -> anyhow::Result<RunSummary> {
        let total = self.cfg.run.iterations;
        let started = Instant::now();
        let first = self.iteration;
        let mut progress = Progress::new(total, first, &self.run.log_txt())?;
        let outcome = self.run_inner(stop, &mut progress, started);
        progress.finish();
        if let Err(e) = &outcome {
            // stderr gets it once, from main (error::message); log.txt keeps its copy.
            progress.log_only(&format!("error: {e:#}"));
        }
        let summary = outcome?;
        progress.println(&format!(
            "done: {} iterations, {} env steps, run dir {}",
            summary.iterations,
            summary.env_steps,
            self.run.root().display()
        ));
        Ok(summary)
    }

    fn run_inner(
        &mut self,
        stop: &AtomicBool,
        progress: &mut Progress,
        started: Instant,
    ) -> anyhow::Result<RunSummary> {
        let total = self.cfg.run.iterations;
        let first = self.iteration;
        let key = KeyMetrics::find(&self.spec.metric_names);
        // The backend's metrics, then the curriculum's own (docs/runs.md "metrics.jsonl").
        let mut names = self.spec.metric_names.clone();
        names.extend(CURRICULUM_METRICS.iter().map(|s| s.to_string()));
        let resume_at = self.resumed.then_some(self.iteration);
        let mut logs = RunLogs::open(
            &self.run,
            self.cfg.run.episode_log,
            self.cfg.run.episode_format(),
            resume_at,
        )?;
        if self.resumed {
            progress.println(&format!(
                "resuming {} at iteration {}/{total}",
                self.run.root().display(),
                self.iteration
            ));
            if self.cfg.run.compact_checkpoints && self.iteration > 0 {
                progress.println(
                    "the checkpoint is compact (run.compact_checkpoints): the env recomputed what it left out; \
                     the first policy observation's noise is drawn afresh, so this run is not bitwise the uninterrupted one",
                );
            }
        }
        progress.println(&format!(
            "{} {} on {}: {} envs, {} env steps per iteration, {} iterations (the first one also compiles)",
            if self.cfg.distill.is_some() { "distilling a student with" } else { "training" },
            self.cfg.curriculum.method.name(),
            self.spec.device,
            self.spec.num_envs,
            self.spec.steps_per_iteration,
            total - self.iteration
        ));
        // An iteration's wall time runs from the previous iteration's pre-logging point to this one's,
        // so it includes the previous iteration's logging (the line being written cannot time its
        // own write) and leaves checkpoints out (they happen every K iterations, not per iteration).
        let mut mark = Instant::now();
        let mut excluded = std::time::Duration::ZERO;
        while self.iteration < total {
            if stop.load(Ordering::SeqCst) {
                if let Err(e) = logs.sync() {
                    return Err(e.context("interrupted, and syncing the logs failed"));
                }
                return Err(self.interrupt(progress));
            }
            let it = self.iteration;

            let plan = self.curriculum.plan();
            let mut result = self
                .backend
                .step(&plan)
                .with_context(|| format!("iteration {it}: backend step failed"))?;
            self.check_finite(it, &result)?;
            for ep in &mut result.episodes {
                ep.iteration = it;
            }
            // A record the curriculum rejects came from the backend, not from the user: a run
            // failure (exit 1), not bad input.
            self.curriculum
                .observe(it, &result.episodes, &result.occupancy, &result.resets)
                .map_err(|e| {
                    anyhow::anyhow!(
                        "iteration {it}: the curriculum rejected the backend's results: {e:#}"
                    )
                })?;
            self.env_steps += self.spec.steps_per_iteration;

            let seconds = mark.elapsed().saturating_sub(excluded).as_secs_f64();
            mark = Instant::now();
            excluded = std::time::Duration::ZERO;
            let graduated = self.curriculum.graduated_envs();
            let mut values = result.metrics.clone();
            values.push(graduated as f32);
            values.push(graduated as f32 / (self.spec.num_envs as f32).max(1.0));
            let metrics = MetricsLine {
                iteration: it,
                env_steps: self.env_steps,
                wall_time: unix_now(),
                iteration_seconds: seconds,
                steps_per_s: self.spec.steps_per_iteration as f64 / seconds.max(1e-9),
                python_seconds: result.python_seconds,
                rust_seconds: (seconds - result.python_seconds).max(0.0),
                names: &names,
                values: &values,
            };
            logs.write(IterationRecord {
                metrics: metrics.clone(),
                episodes: std::mem::take(&mut result.episodes),
                occupancy: &result.occupancy,
                resets: &result.resets,
            })?;
            self.iteration += 1;
            progress.update(
                self.iteration,
                self.env_steps,
                metrics.steps_per_s,
                &key.describe(&result.metrics),
            );

            if self.iteration % self.cfg.run.checkpoint_every == 0 || self.iteration == total {
                let started_checkpoint = Instant::now();
                logs.sync()?;
                self.checkpoint()?;
                excluded += started_checkpoint.elapsed();
            }
        }
        Ok(RunSummary {
            iterations: self.iteration,
            env_steps: self.env_steps,
            ran: self.iteration - first,
            seconds: started.elapsed().as_secs_f64(),
        })
    }

    /// Stop on a signal: checkpoint the completed iterations (unless just done) and say how to go on.
    fn interrupt(&mut self, progress: &mut Progress) -> anyhow::Error {
        if self.last_checkpoint != Some(self.iteration) {
            if let Err(e) = self.checkpoint() {
                return e.context("interrupted, and writing the final checkpoint failed");
            }
        }
        let msg = format!(
            "stopped after iteration {}/{}; checkpoint {} written; continue with `psc resume {}`",
            self.iteration,
            self.cfg.run.iterations,
            crate::run_dir::checkpoint_name(self.iteration),
            self.run.root().display()
        );
        progress.println(&msg);
        anyhow::Error::new(Interrupted(msg))
    }

    /// NaN/Inf anywhere the curriculum or the logs would consume it is a run failure.
    fn check_finite(&self, it: u64, r: &StepResult) -> anyhow::Result<()> {
        let where_to_go_on = match self.last_checkpoint {
            Some(c) => format!(
                "the last good checkpoint is {} (`psc resume {}` continues from it)",
                crate::run_dir::checkpoint_name(c),
                self.run.root().display()
            ),
            None => "no checkpoint was written yet".to_string(),
        };
        let bad = |what: String, v: f32| {
            anyhow::anyhow!("iteration {it}: {what} is {v}; the run stopped, {where_to_go_on}")
        };
        anyhow::ensure!(
            r.metrics.len() == self.spec.metric_names.len(),
            "iteration {it}: the backend returned {} metrics, its spec names {}",
            r.metrics.len(),
            self.spec.metric_names.len()
        );
        for (name, v) in self.spec.metric_names.iter().zip(&r.metrics) {
            if !v.is_finite() {
                return Err(bad(format!("metric `{name}`"), *v));
            }
        }
        for ep in &r.episodes {
            for (field, v) in ep.scores() {
                if !v.is_finite() {
                    return Err(bad(format!("episode statistic `{field}` (env {})", ep.env), v));
                }
            }
        }
        if let Some(v) = r.occupancy.iter().find(|v| !v.is_finite()) {
            return Err(bad("the occupancy table".to_string(), *v));
        }
        Ok(())
    }

    /// Write the checkpoint of the completed iterations and point the run manifest at it.
    fn checkpoint(&mut self) -> anyhow::Result<()> {
        let meta = CheckpointMeta {
            iteration: self.iteration,
            env_steps: self.env_steps,
            git_revision: self.git_revision.clone(),
        };
        let curriculum =
            serde_json::to_string(&self.curriculum).context("serializing the curriculum state")?;
        let (_, digest) = checkpoint::write(&self.run, &meta, self.backend.as_mut(), &curriculum)
            .with_context(|| {
            format!("writing checkpoint {}", crate::run_dir::checkpoint_name(self.iteration))
        })?;
        self.last_checkpoint = Some(self.iteration);
        self.write_run_manifest(Some(digest))?;
        self.prune_checkpoints()
    }

    /// `run.keep_checkpoints = K > 0`: delete all but the newest K complete checkpoints, once the
    /// manifest names the newest (so a kill at any point leaves the manifest's checkpoint intact).
    fn prune_checkpoints(&self) -> anyhow::Result<()> {
        checkpoint::prune(&self.run, self.cfg.run.keep_checkpoints, self.last_checkpoint)
    }

    fn write_run_manifest(&self, checkpoint_sha256: Option<String>) -> anyhow::Result<()> {
        let m = RunManifest {
            format: RUN_FORMAT,
            api_version: self.spec.api_version,
            psc_version: env!("CARGO_PKG_VERSION").to_string(),
            git_revision: self.git_revision.clone(),
            config_sha256: self.config_sha256.clone(),
            method: self.cfg.curriculum.method.name().to_string(),
            seed: self.cfg.seed,
            iterations_total: self.cfg.run.iterations,
            iteration: self.last_checkpoint.unwrap_or(0),
            env_steps: if self.last_checkpoint.is_some() { self.env_steps } else { 0 },
            last_checkpoint: self
                .last_checkpoint
                .map(|c| format!("checkpoints/{}", crate::run_dir::checkpoint_name(c))),
            last_checkpoint_sha256: checkpoint_sha256,
            finished: self.last_checkpoint == Some(self.cfg.run.iterations),
            device: self.spec.device.clone(),
            model: false,
            teacher: self.teacher.clone(),
            updated_unix: unix_now(),
        };
        self.run.write_manifest(&m)
    }
}

/// The backend's spec, checked against the config (a mismatch is a bug on one side).
fn checked_spec(cfg: &Config, backend: &dyn Backend) -> anyhow::Result<Spec> {
    let spec = backend.spec().clone();
    anyhow::ensure!(
        spec.api_version == crate::API_VERSION,
        "the backend speaks API version {}, this psc {}",
        spec.api_version,
        crate::API_VERSION
    );
    anyhow::ensure!(
        spec.dims == cfg.dims(),
        "the backend's table sizes {:?} differ from the config's {:?}",
        spec.dims,
        cfg.dims()
    );
    anyhow::ensure!(
        spec.events == cfg.event_specs(),
        "the backend's replayable events {:?} differ from the config's {:?}",
        spec.events,
        cfg.event_specs()
    );
    anyhow::ensure!(
        spec.steps_per_iteration == cfg.steps_per_iteration(),
        "the backend runs {} env steps per iteration, the config asks for {}",
        spec.steps_per_iteration,
        cfg.steps_per_iteration()
    );
    Ok(spec)
}

fn new_curriculum(cfg: &Config, spec: &Spec) -> anyhow::Result<Curriculum> {
    Curriculum::new(
        &cfg.curriculum,
        cfg.safety_critic.alpha,
        spec.dims,
        &spec.events,
        spec.steps_per_iteration,
    )
}
