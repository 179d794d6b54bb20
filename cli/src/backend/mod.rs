//! Backends: what the run loop calls once per PPO iteration.
//!
//! [`Backend`] is the whole interface between the Rust side and the jitted JAX pipeline. The real
//! implementation embeds CPython (`python.rs`, the only module that touches pyo3); [`fake`] is a
//! deterministic stand-in so the loop, checkpoints, curriculum and sweeps test without Python.
//! [`create`] picks one: the fake when `PSC_BACKEND=fake` is set (a testing aid), else Python.

use std::path::{Path, PathBuf};

use crate::config::Config;
use crate::error::bad_input;
use crate::types::{Plan, Spec, StepResult};

pub mod fake;
pub mod fake_eval;
pub mod plan_delta;
#[cfg(feature = "python")]
pub mod python;
pub mod python_api;
pub mod synthetic;
pub mod wire;

/// One training session: env + learner state living on the device, behind an opaque handle.
pub trait Backend {
    /// What the backend announced at construction (metric names, table shapes).
    fn spec(&self) -> &Spec;
    /// Run one PPO iteration (rollout → GAE → PPO epochs → safety critic) under `plan`.
    fn step(&mut self, plan: &Plan) -> anyhow::Result<StepResult>;
    /// Serialize the full training state (params, optimizer, env state, RNG) into `dir`
    /// (which exists and is empty).
    fn save(&mut self, dir: &Path) -> anyhow::Result<()>;
    /// Restore the state written by [`Backend::save`].
    fn restore(&mut self, dir: &Path) -> anyhow::Result<()>;
}

/// Environment variable selecting the backend: `fake` (tests) or `python` (the default).
pub const BACKEND_ENV: &str = "PSC_BACKEND";

/// Which backend [`create`] builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackendKind {
    Python,
    Fake,
}

impl BackendKind {
    /// From `PSC_BACKEND` (unset or empty → Python).
    pub fn from_env() -> anyhow::Result<BackendKind> {
        match std::env::var(BACKEND_ENV).unwrap_or_default().as_str() {
            "" | "python" => Ok(BackendKind::Python),
            "fake" => Ok(BackendKind::Fake),
            other => Err(bad_input(format!("{BACKEND_ENV}={other}: expected `python` or `fake`"))),
        }
    }
}

/// Where to find Python, from the command line (`--venv DIR`).
#[derive(Debug, Clone, Default)]
pub struct PythonChoice {
    pub venv: Option<PathBuf>,
}

/// Build the backend for a run: the fake one under `PSC_BACKEND=fake`, else an embedded Python
/// `jax_pipeline.api.Session` built from the resolved config.
pub fn create(cfg: &Config, python: &PythonChoice) -> anyhow::Result<Box<dyn Backend>> {
    match BackendKind::from_env()? {
        BackendKind::Fake => {
            Ok(Box::new(fake::FakeBackend::new(cfg, fake::FakeOptions::from_env()?)?))
        }
        BackendKind::Python => create_python(cfg, python),
    }
}

/// The backend of a student run (`psc distill`, or `psc resume` of one): the fake one under
/// `PSC_BACKEND=fake` (it ignores the teacher), else `jax_pipeline.api.DistillSession` reading the
/// teacher's parameters from `teacher_dir` (`RUN_DIR/teacher`).
pub fn create_student(
    cfg: &Config,
    python: &PythonChoice,
    teacher_dir: &Path,
) -> anyhow::Result<Box<dyn Backend>> {
    match BackendKind::from_env()? {
        BackendKind::Fake => {
            Ok(Box::new(fake::FakeBackend::new(cfg, fake::FakeOptions::from_env()?)?))
        }
        BackendKind::Python => create_python_with(cfg, python, Some(teacher_dir)),
    }
}

fn create_python(cfg: &Config, python: &PythonChoice) -> anyhow::Result<Box<dyn Backend>> {
    create_python_with(cfg, python, None)
}

fn create_python_with(
    cfg: &Config,
    python: &PythonChoice,
    teacher_dir: Option<&Path>,
) -> anyhow::Result<Box<dyn Backend>> {
    let api = python_api::PythonApi::start(cfg, python.venv.as_deref(), python_api::Start::Plain)?;
    match teacher_dir {
        None => api.session(cfg),
        Some(dir) => api.student_session(cfg, dir),
    }
}
