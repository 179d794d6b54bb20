//! Backends: what the run loop calls once per PPO iteration.
//!
//! [`Backend`] is the whole interface between the Rust side and the jitted JAX pipeline. The real
//! implementation embeds CPython (`python.rs`, the only module that touches pyo3); [`fake`] is a
//! deterministic stand-in so the loop, checkpoints, curriculum and sweeps test without Python.

use std::path::Path;

use crate::types::{Plan, Spec, StepResult};

pub mod fake;
#[cfg(feature = "python")]
pub mod python;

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
    /// Write the policy alone (weights + normalizer + metadata) into `dir`.
    fn export_policy(&mut self, dir: &Path) -> anyhow::Result<()>;
}
