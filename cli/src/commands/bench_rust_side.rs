//! `psc bench-rust-side [--episodes N] [--iterations K] [--methods LIST] [--python]` (hidden): what
//! the run loop spends between two Python step calls at paper dimensions (docs/perf_rust_side.md).
//!
//! For each method it runs the real loop ([`Trainer`]) of `--config` (default the paper config)
//! for `--iterations` iterations over a backend that returns synthetic step results of `--episodes`
//! completed episodes each ([`crate::backend::synthetic`]): decoding the step result, the checks,
//! the curriculum update, the plan and its bytes for the bridge, metrics, the episode log in the
//! config's format, allocation.jsonl, TensorBoard and the progress line. With `--python` the
//! results cross the real embedded interpreter and `bridge.py` (needs the venv) as in a run, so
//! the number is metrics.jsonl's `rust_seconds`: the iteration's wall time less the Python call's
//! own. It prints, per method, the mean and median of `rust_seconds` over the iterations after
//! `--warmup` (in ms), and the run dirs stay under `--out` when given.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use anyhow::Context as _;

use crate::backend::Backend;
use crate::backend::synthetic::{self, SyntheticBackend};
use crate::config::Config;
use crate::run_dir::RunDir;
use crate::runner::Trainer;

#[derive(Debug, clap::Args)]
pub struct BenchRustSideArgs {
    /// Run config (TOML) whose dimensions, events and logs are used.
    #[arg(long, value_name = "FILE", default_value = "configs/anymal_d_rough.toml")]
    pub config: PathBuf,
    /// Override a config key, e.g. --set run.episode_log_format=jsonl.zst.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Completed episodes per iteration.
    #[arg(long, default_value_t = 9000)]
    pub episodes: usize,
    /// Iterations per method.
    #[arg(long, default_value_t = 30)]
    pub iterations: u64,
    /// Iterations left out of the statistics (the buffers fill, the files open).
    #[arg(long, default_value_t = 5)]
    pub warmup: u64,
    /// Methods, comma-separated.
    #[arg(long, default_value = "baseline,plr,lp,psc")]
    pub methods: String,
    /// Cross the real embedded interpreter and bridge (the transfer included).
    #[arg(long)]
    pub python: bool,
    /// Python virtualenv holding jax_pipeline (with --python; default: $VIRTUAL_ENV, else ./.venv).
    #[arg(long, value_name = "DIR")]
    pub venv: Option<PathBuf>,
    /// Keep the run dirs here (default: a temporary dir, removed).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Seconds each step spends on the device (slept, reported as the Python call's own time):
    /// the time the loop's other threads (the episode log's) have to finish their part. The
    /// default is the Python share of a paper-scale iteration on an H200 (issue 47).
    #[arg(long, default_value_t = 0.5)]
    pub step_seconds: f64,
    /// Keep a checksum of every plan (in each checkpoint's python/synthetic.json; costs time):
    /// with --out, a check that two builds plan alike.
    #[arg(long)]
    pub digest_plans: bool,
    /// Distinct synthetic batches replayed in turn.
    #[arg(long, default_value_t = 8)]
    pub batches: u64,
}

pub fn run(args: BenchRustSideArgs) -> anyhow::Result<ExitCode> {
    let (root, temporary) = match &args.out {
        Some(dir) => (dir.clone(), false),
        None => {
            (std::env::temp_dir().join(format!("psc-bench-rust-side-{}", std::process::id())), true)
        }
    };
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let mut rows = Vec::new();
    for method in args.methods.split(',').map(str::trim).filter(|m| !m.is_empty()) {
        let mut set = args.set.clone();
        set.extend([
            format!("curriculum.method={method}"),
            format!("run.iterations={}", args.iterations),
            format!("run.checkpoint_every={}", args.iterations),
            "runtime.platform=cpu".to_string(),
            "runtime.compilation_cache=false".to_string(),
        ]);
        let cfg = Config::load(&args.config, &set)?;
        let spec = synthetic::spec(&cfg, 16, 6)?;
        let batches = (0..args.batches.max(1))
            .map(|it| synthetic::batch(&spec, it, args.episodes, cfg.seed))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let backend: Box<dyn Backend> = if args.python {
            python_backend(&cfg, &args, spec, &batches)?
        } else {
            Box::new(SyntheticBackend::new(
                spec,
                batches,
                std::time::Duration::from_secs_f64(args.step_seconds.max(0.0)),
                args.digest_plans,
            )?)
        };
        let marks = Arc::new(Mutex::new(Vec::new()));
        let backend = Box::new(Marked { inner: backend, marks: Arc::clone(&marks) });
        let dir = root.join(method);
        let run = RunDir::create(&dir, true)?;
        let mut trainer = Trainer::start(run, cfg, backend)?;
        trainer.run(&AtomicBool::new(false))?;
        let wall = rust_ms(&dir.join("metrics.jsonl"), args.warmup)?;
        let marks = marks.lock().map_err(|_| anyhow::anyhow!("poisoned"))?.clone();
        let from = (args.warmup as usize).min(marks.len().saturating_sub(1));
        let per = |f: fn(&Mark) -> f64| -> f64 {
            let span = &marks[from..];
            (f(&span[span.len() - 1]) - f(&span[0])) * 1e3 / (span.len() - 1).max(1) as f64
        };
        rows.push(Row {
            method: method.to_string(),
            wall,
            thread_cpu: per(|m| m.thread_cpu),
            process_cpu: per(|m| m.process_cpu),
        });
    }
    let how = if args.python { "embedded Python + bridge" } else { "synthetic, no Python" };
    crate::logging::stdout_line(&format!(
        "rust side per iteration at {} episodes ({how}; iterations {}..{} of {}):",
        args.episodes, args.warmup, args.iterations, args.iterations
    ))?;
    crate::logging::stdout_line(&format!(
        "{:>10}  {:>12}  {:>14}  {:>12}  {:>15}",
        "method", "wall mean ms", "wall median ms", "loop CPU ms", "process CPU ms"
    ))?;
    for r in &rows {
        let mean = r.wall.iter().sum::<f64>() / r.wall.len().max(1) as f64;
        let mut sorted = r.wall.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN);
        crate::logging::stdout_line(&format!(
            "{:>10}  {mean:>12.2}  {median:>14.2}  {:>12.2}  {:>15.2}",
            r.method, r.thread_cpu, r.process_cpu
        ))?;
    }
    crate::logging::stdout_line(
        "wall: metrics.jsonl's rust_seconds; loop CPU: the run loop's thread between two step \
         calls (the step's Rust part included); process CPU: every thread of psc",
    )?;
    if temporary {
        std::fs::remove_dir_all(&root).ok();
    }
    Ok(ExitCode::SUCCESS)
}

/// One method's numbers: `rust_seconds` per iteration (ms), and the CPU ms per iteration of the
/// loop's thread and of the whole process.
struct Row {
    method: String,
    wall: Vec<f64>,
    thread_cpu: f64,
    process_cpu: f64,
}

/// CPU seconds at the start of one step call.
#[derive(Debug, Clone, Copy)]
struct Mark {
    thread_cpu: f64,
    process_cpu: f64,
}

fn cpu_seconds(clock: libc::clockid_t) -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the timespec it is given.
    unsafe { libc::clock_gettime(clock, &mut t) };
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// A backend that notes the CPU time at each step call: the difference of two marks is what the
/// loop spent between two calls (and in the previous one).
struct Marked {
    inner: Box<dyn Backend>,
    marks: Arc<Mutex<Vec<Mark>>>,
}

impl Backend for Marked {
    fn spec(&self) -> &crate::types::Spec {
        self.inner.spec()
    }
    fn step(&mut self, plan: &crate::types::Plan) -> anyhow::Result<crate::types::StepResult> {
        let mark = Mark {
            thread_cpu: cpu_seconds(libc::CLOCK_THREAD_CPUTIME_ID),
            process_cpu: cpu_seconds(libc::CLOCK_PROCESS_CPUTIME_ID),
        };
        self.marks.lock().map_err(|_| anyhow::anyhow!("poisoned"))?.push(mark);
        self.inner.step(plan)
    }
    fn save(&mut self, dir: &std::path::Path) -> anyhow::Result<()> {
        self.inner.save(dir)
    }
    fn restore(&mut self, dir: &std::path::Path) -> anyhow::Result<()> {
        self.inner.restore(dir)
    }
}

/// `rust_seconds` of metrics.jsonl's iterations from `warmup` on, in ms.
fn rust_ms(path: &std::path::Path, warmup: u64) -> anyhow::Result<Vec<f64>> {
    let text = crate::files::read_to_string(path)
        .with_context(|| format!("reading {}", path.display()))?;
    let mut out = Vec::new();
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line)?;
        let it = v["iteration"].as_u64().unwrap_or(0);
        if it >= warmup {
            out.push(v["rust_seconds"].as_f64().unwrap_or(f64::NAN) * 1e3);
        }
    }
    Ok(out)
}

#[cfg(feature = "python")]
fn python_backend(
    cfg: &Config,
    args: &BenchRustSideArgs,
    spec: crate::types::Spec,
    batches: &[synthetic::WireBatch],
) -> anyhow::Result<Box<dyn Backend>> {
    use crate::backend::python::{PythonRuntime, PythonSession, RuntimeSettings};
    let rt = PythonRuntime::start(&RuntimeSettings::new(cfg, args.venv.as_deref())?)?;
    Ok(Box::new(PythonSession::replay(&rt, spec, batches, args.step_seconds.max(0.0))?))
}

#[cfg(not(feature = "python"))]
fn python_backend(
    _cfg: &Config,
    _args: &BenchRustSideArgs,
    _spec: crate::types::Spec,
    _batches: &[synthetic::WireBatch],
) -> anyhow::Result<Box<dyn Backend>> {
    anyhow::bail!("--python needs a psc built with the `python` feature")
}
