//! PSC: the run orchestrator of Predictive Safety Curricula.
//!
//! The binary `psc` owns a run: config, the iteration loop, all curriculum bookkeeping,
//! checkpoints and resume, logging, sweeps, evaluation and reports. The jitted JAX pipeline is
//! reached through [`backend::Backend`]; only `backend::python` knows about pyo3.

// Unit tests read their own fixtures directly; the crate reads through `files` (clippy.toml).
#![cfg_attr(test, allow(clippy::disallowed_methods))]

pub mod backend;
pub mod checkpoint;
pub mod cli;
pub mod commands;
pub mod config;
pub mod curriculum;
pub mod episode_fields;
pub mod error;
pub mod eval_summary;
pub mod files;
#[cfg(test)]
pub mod generated;
pub mod logging;
pub mod metric_names;
pub mod policy_source;
pub mod report;
pub mod run_dir;
pub mod runner;
pub mod sweep;
pub mod types;

/// The Python API version this binary speaks (`jax_pipeline.api.API_VERSION` must match).
pub const API_VERSION: u32 = 1;
