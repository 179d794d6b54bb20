//! Curriculum bookkeeping — TEMPORARY stand-in on the `backbone` branch.
//!
//! The real module (contexts, admissible support, scores, PSC/PLR/LP priorities, event replay) is
//! written on the `curriculum` branch; the lead takes that branch's file at merge. This stand-in
//! has exactly the agreed interface ([`CurriculumConfig`], [`Method`], [`Curriculum::new`],
//! [`Curriculum::plan`], [`Curriculum::observe`], serde state) so the run loop, checkpoints and
//! config compile and test. Its plans are uniform (every admissible context equally likely, empty
//! event buffers): the Isaac Lab baseline's "graduated envs go to a random level".

use ndarray::Array3;
use serde::{Deserialize, Serialize};

use crate::types::{Dims, EpisodeRecord, EventSpec, Plan};

/// Which curriculum chooses the next contexts (DESIGN.md §6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Isaac Lab's terrain progression only; graduated envs go to a uniformly random level.
    Baseline,
    /// Prioritized Level Replay (score = episode-mean |GAE|).
    Plr,
    /// Learning progress (signed change of episodic-return estimates).
    Lp,
    /// Predictive Safety Curricula (score = episode-mean CVaR readout, Eq. 7–8).
    #[default]
    Psc,
    /// Ablation: PSC with the mean readout instead of CVaR.
    QcMean,
    /// Ablation: PSC with the empirical CVaR of realized safety returns.
    EmpiricalCvar,
}

impl Method {
    /// The name used in configs, run paths and tables.
    pub fn name(&self) -> &'static str {
        match self {
            Method::Baseline => "baseline",
            Method::Plr => "plr",
            Method::Lp => "lp",
            Method::Psc => "psc",
            Method::QcMean => "qc_mean",
            Method::EmpiricalCvar => "empirical_cvar",
        }
    }
}

/// The `[curriculum]` config section. Defaults are those of `configs/anymal_d_rough.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CurriculumConfig {
    pub method: Method,
    /// ε of the uniform mixture p = ε·U + (1−ε)·P/ΣP (Eq. 8).
    pub epsilon: f64,
    /// Weights of score, staleness and coverage in P (Eq. 7).
    pub lambda_score: f64,
    pub lambda_staleness: f64,
    pub lambda_coverage: f64,
    /// Episode scores kept per context (ring buffer).
    pub buffer_size: usize,
    /// PLR rank temperature β and staleness mix ρ.
    pub plr_beta: f64,
    pub plr_rho: f64,
    /// LP softmax temperature β and stage length (iterations between return estimates).
    pub lp_beta: f64,
    pub lp_stage_iterations: u64,
    /// Realizations kept per (context, event): the R axis of the plan.
    pub event_buffer_size: usize,
    /// Probability of reusing a buffered realization at an event draw (Sec. 2.5).
    pub event_replay_prob: f64,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        CurriculumConfig {
            method: Method::Psc,
            epsilon: 0.3,
            lambda_score: 0.7,
            lambda_staleness: 0.2,
            lambda_coverage: 0.1,
            buffer_size: 128,
            plr_beta: 0.1,
            plr_rho: 0.1,
            lp_beta: 0.5,
            lp_stage_iterations: 50,
            event_buffer_size: 64,
            event_replay_prob: 0.4,
        }
    }
}

/// Stand-in curriculum: uniform plans, counts what it observed (so its state round-trips).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Curriculum {
    cfg: CurriculumConfig,
    alpha: f64,
    dims: Dims,
    events: Vec<EventSpec>,
    steps_per_iteration: u64,
    episodes_seen: u64,
    last_iteration: Option<u64>,
}

impl Curriculum {
    pub fn new(
        cfg: &CurriculumConfig,
        alpha: f64,
        dims: Dims,
        events: &[EventSpec],
        steps_per_iteration: u64,
    ) -> anyhow::Result<Self> {
        Ok(Curriculum {
            cfg: cfg.clone(),
            alpha,
            dims,
            events: events.to_vec(),
            steps_per_iteration,
            episodes_seen: 0,
            last_iteration: None,
        })
    }

    /// The sampling tables for the next iteration.
    pub fn plan(&self) -> Plan {
        Plan::uniform(&self.dims)
    }

    /// Take in what one iteration produced.
    pub fn observe(
        &mut self,
        iteration: u64,
        episodes: &[EpisodeRecord],
        occupancy: &Array3<f32>,
        resets: &Array3<i32>,
    ) -> anyhow::Result<()> {
        let shape = [self.dims.t, self.dims.l, self.dims.b];
        anyhow::ensure!(
            occupancy.shape() == shape && resets.shape() == shape,
            "occupancy/resets shape {:?}/{:?} does not match the context grid {shape:?}",
            occupancy.shape(),
            resets.shape()
        );
        self.episodes_seen += episodes.len() as u64;
        self.last_iteration = Some(iteration);
        Ok(())
    }
}
