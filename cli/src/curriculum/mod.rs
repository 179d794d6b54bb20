//! Curriculum bookkeeping: everything that decides *what the policy trains on next* (paper
//! Sec. 2.3–2.5, docs/curriculum.md). No pyo3 here; the run loop calls [`Curriculum::plan`] before and
//! [`Curriculum::observe`] after every PPO iteration, and checkpoints store the serde state.
//!
//! The training distribution factorizes as d_j(z, ξ) = p(τ)·p_j^ctx(ℓ, b | τ)·p_j^evt(ξ | z)
//! (Eq. 1). p(τ) is fixed by env index (JAX side). This module maintains
//! * the admissible support E_τ,j of the capability (terrain) curriculum, from episode records,
//!   occupancy and graduation (`support`);
//! * per context z = (τ, ℓ, b) a ring buffer B_j(z) of the latest N episode scores s̄_e (Eq. 8);
//! * per level (τ, ℓ) staleness a_ℓ and coverage u_ℓ = (1 + n_ℓ)^−1 (Eq. 10);
//! * LP's stage estimates ([`progress`]);
//! * per (context, event) the replay buffers of Sec. 2.5 ([`events`]);
//!
//! and turns them into the plan: ctx_probs via the one function
//! [`priority::context_distribution`] (Eq. 9–10 for PSC and its ablations, PLR's rank/staleness
//! mixture, LP's softmax, the Baseline's uniform table), and the event-replay tables.
//! docs/curriculum.md records every choice the paper leaves open.

mod allocation;
mod config;
pub mod events;
pub mod priority;
pub mod progress;
mod ring;
pub mod score;

use std::collections::BTreeMap;

use ndarray::Array3;
use serde::{Deserialize, Deserializer, Serialize};

pub use allocation::{AllocationRow, allocation_row};
pub use config::{ContextScore, CurriculumConfig, Method};
use events::EventReplay;
pub use events::{StoredRealization, sample_event};
use priority::{ContextSignals, context_distribution};
use progress::LearningProgress;
use ring::Ring;

use crate::error::bad_input;
use crate::types::{Dims, EpisodeRecord, EventSpec, Plan};

/// Format version of the serialized state (curriculum.json in checkpoints).
const STATE_VERSION: u32 = 1;

/// The curriculum of one run: configuration plus every piece of state the tables depend on.
/// `serde_json` round-trips it exactly (floats are written shortest-round-trip and parsed with
/// `float_roundtrip`); deserialization checks that the state is consistent.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(transparent)]
pub struct Curriculum {
    state: State,
}

/// Per (τ, ℓ) signals of Eq. 10.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LevelState {
    /// a_ℓ: env steps since the level last had an episode start.
    staleness: u64,
    /// n_ℓ: cumulative scored (completed) episodes of the level.
    episodes: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct State {
    version: u32,
    #[serde(deserialize_with = "config::with_defaults")]
    config: CurriculumConfig,
    /// CVaR tail mass α (safety_critic.alpha), used by the empirical-CVaR ablation.
    alpha: f64,
    dims: Dims,
    events: Vec<EventSpec>,
    steps_per_iteration: u64,
    last_iteration: Option<u64>,
    /// Per τ: the highest level admitted by the capability curriculum so far;
    /// E_τ,j = {ℓ ≤ admitted_level[τ]} × all buckets.
    admitted_level: Vec<u32>,
    /// Envs seen graduated (cleared the top level), with their terrain type.
    graduated_envs: BTreeMap<u32, u32>,
    /// B_j(z): the method's episode scores per context, flat index (τ·L + ℓ)·B + b.
    scores: Vec<Ring<f32>>,
    /// Per level, flat index τ·L + ℓ.
    levels: Vec<LevelState>,
    progress: LearningProgress,
    event_replay: EventReplay,
    /// Event realizations observed in episodes, and how many of them were replayed.
    realizations_observed: u64,
    realizations_replayed: u64,
}

/// One context as the curriculum sees it (for `psc curriculum replay` and logging).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContextRow {
    pub terrain_type: usize,
    pub level: usize,
    pub bucket: usize,
    /// p_j^ctx(ℓ, b | τ) of the next plan.
    pub probability: f64,
    /// The method's context score: S_j(z) (Eq. 8; empirical CVaR for `empirical_cvar`), LP(z) for
    /// LP, `None` when there is none yet (and always for the Baseline).
    pub score: Option<f64>,
    /// a_ℓ of the context's level (env steps).
    pub staleness: u64,
    /// u_ℓ = (1 + n_ℓ)^−1 of the context's level.
    pub coverage: f64,
    /// In the support of the table (E_τ,j; the whole grid for the Baseline).
    pub admissible: bool,
    /// Episode scores currently in B_j(z).
    pub buffered: usize,
}

/// A buffered event realization with its replay probability.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayCandidate {
    pub terrain_type: usize,
    pub level: usize,
    pub bucket: usize,
    pub event: String,
    pub slot: usize,
    /// evt_probs[τ, ℓ, b, e, slot] of the next plan.
    pub probability: f64,
    /// The episode score it was stored with (`None` for LP).
    pub score: Option<f64>,
    pub payload: Vec<f32>,
}

/// Scalars worth logging every iteration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurriculumSummary {
    pub admissible_contexts: usize,
    pub scored_contexts: usize,
    pub graduated_envs: usize,
    pub buffered_realizations: usize,
    /// Fraction of the observed event realizations that were replayed (None before any).
    pub replayed_fraction: Option<f64>,
    /// LP's current stage index.
    pub lp_stage: u64,
}

impl Curriculum {
    /// A curriculum that has seen nothing. `alpha` = safety_critic.alpha (CVaR tail mass, used by
    /// empirical_cvar); `dims`/`events` from the backend spec; `steps_per_iteration` = env steps
    /// of one iteration (the staleness increment).
    pub fn new(
        cfg: &CurriculumConfig,
        alpha: f64,
        dims: Dims,
        events: &[EventSpec],
        steps_per_iteration: u64,
    ) -> anyhow::Result<Self> {
        cfg.validate()?;
        check_setup(cfg, alpha, &dims, events).map_err(bad_input)?;
        let contexts = dims.num_contexts();
        Ok(Curriculum {
            state: State {
                version: STATE_VERSION,
                config: cfg.clone(),
                alpha,
                dims,
                events: events.to_vec(),
                steps_per_iteration,
                last_iteration: None,
                admitted_level: vec![0; dims.t],
                graduated_envs: BTreeMap::new(),
                scores: vec![Ring::new(cfg.buffer_size); contexts],
                levels: vec![LevelState::default(); dims.t * dims.l],
                progress: LearningProgress::new(contexts, cfg.lp_stage_iterations),
                event_replay: EventReplay::new(contexts, dims.e, dims.r),
                realizations_observed: 0,
                realizations_replayed: 0,
            },
        })
    }

    pub fn method(&self) -> Method {
        self.state.config.method
    }

    pub fn config(&self) -> &CurriculumConfig {
        &self.state.config
    }

    pub fn dims(&self) -> Dims {
        self.state.dims
    }

    /// The last iteration fed to [`Curriculum::observe`].
    pub fn last_iteration(&self) -> Option<u64> {
        self.state.last_iteration
    }

    /// The sampling tables for the next iteration.
    pub fn plan(&self) -> Plan {
        let s = &self.state;
        let (l, b) = (s.dims.l, s.dims.b);
        let mut plan = Plan::uniform(&s.dims);
        for tau in 0..s.dims.t {
            let table = s.context_table(tau);
            for level in 0..l {
                for bucket in 0..b {
                    plan.ctx_probs[[tau, level, bucket]] = table[level * b + bucket] as f32;
                }
            }
        }
        if s.config.method.replays_events() {
            s.event_replay.fill_plan(&mut plan);
            plan.evt_replay_prob = s.config.event_replay_prob as f32;
        }
        plan
    }

    /// Check one episode record against this run's contexts and events (what [`Self::observe`]
    /// checks for every record before changing anything).
    pub fn check_record(&self, record: &EpisodeRecord) -> anyhow::Result<()> {
        match self.state.record_problem(record) {
            None => Ok(()),
            Some(problem) => Err(bad_input(format!("{}: {problem}", describe(record)))),
        }
    }

    /// Feed one iteration's results: the episodes completed during it and the `[T, L, B]`
    /// occupancy (env steps) and resets (episode starts) per context. Everything is checked first;
    /// a bad record or array leaves the state unchanged and returns a [`crate::error::BadInput`].
    pub fn observe(
        &mut self,
        iteration: u64,
        episodes: &[EpisodeRecord],
        occupancy: &Array3<f32>,
        resets: &Array3<i32>,
    ) -> anyhow::Result<()> {
        self.state.check_iteration(iteration, occupancy, resets).map_err(bad_input)?;
        for (i, record) in episodes.iter().enumerate() {
            if let Some(problem) = self.state.record_problem(record) {
                return Err(bad_input(format!(
                    "episode record {i} of iteration {iteration} ({}): {problem}",
                    describe(record)
                )));
            }
        }
        self.state.apply(iteration, episodes, occupancy, resets);
        Ok(())
    }

    /// Per-context view of the next plan.
    pub fn contexts(&self) -> Vec<ContextRow> {
        let s = &self.state;
        let (l, b) = (s.dims.l, s.dims.b);
        let mut rows = Vec::with_capacity(s.dims.num_contexts());
        for tau in 0..s.dims.t {
            let table = s.context_table(tau);
            let support = s.support(tau);
            for level in 0..l {
                let level_state = &s.levels[tau * l + level];
                for bucket in 0..b {
                    let ctx = s.context_index(tau, level, bucket);
                    rows.push(ContextRow {
                        terrain_type: tau,
                        level,
                        bucket,
                        probability: table[level * b + bucket],
                        score: s.context_score(ctx),
                        staleness: level_state.staleness,
                        coverage: coverage(level_state.episodes),
                        admissible: support[level * b + bucket],
                        buffered: s.scores[ctx].len(),
                    });
                }
            }
        }
        rows
    }

    /// The `top` most probable replay slots of every non-empty (context, event) buffer, ordered by
    /// context, event, then probability (descending; ties by slot).
    pub fn replay_candidates(&self, top: usize) -> Vec<ReplayCandidate> {
        let s = &self.state;
        let mut out = Vec::new();
        if !s.config.method.replays_events() {
            return out;
        }
        for ctx in 0..s.dims.num_contexts() {
            let (tau, level, bucket) = s.context_of(ctx);
            for (e, spec) in s.events.iter().enumerate() {
                let buffer = s.event_replay.buffer(ctx, e);
                let probs = s.event_replay.slot_probabilities(ctx, e);
                let mut slots: Vec<usize> = (0..buffer.len()).collect();
                slots.sort_by(|&x, &y| probs[y].total_cmp(&probs[x]).then(x.cmp(&y)));
                for slot in slots.into_iter().take(top) {
                    let realization = &buffer.slots()[slot];
                    out.push(ReplayCandidate {
                        terrain_type: tau,
                        level,
                        bucket,
                        event: spec.name.clone(),
                        slot,
                        probability: probs[slot],
                        score: realization.score.map(f64::from),
                        payload: realization.payload.clone(),
                    });
                }
            }
        }
        out
    }

    /// Envs seen graduated so far (cleared the top level; PSC's prioritized allocation and event
    /// replay act on their terrain types only).
    pub fn graduated_envs(&self) -> usize {
        self.state.graduated_envs.len()
    }

    /// Scalars for the run log.
    pub fn summary(&self) -> CurriculumSummary {
        let s = &self.state;
        let n = s.dims.num_contexts();
        CurriculumSummary {
            admissible_contexts: (0..s.dims.t)
                .map(|tau| s.support(tau).iter().filter(|&&x| x).count())
                .sum(),
            scored_contexts: (0..n).filter(|&ctx| s.context_score(ctx).is_some()).count(),
            graduated_envs: s.graduated_envs.len(),
            buffered_realizations: (0..n)
                .map(|ctx| {
                    (0..s.dims.e).map(|e| s.event_replay.buffer(ctx, e).len()).sum::<usize>()
                })
                .sum(),
            replayed_fraction: (s.realizations_observed > 0)
                .then(|| s.realizations_replayed as f64 / s.realizations_observed as f64),
            lp_stage: s.progress.stage(),
        }
    }
}

impl<'de> Deserialize<'de> for Curriculum {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let state = State::deserialize(deserializer)?;
        state.check_consistent().map_err(serde::de::Error::custom)?;
        Ok(Curriculum { state })
    }
}

/// Occupancy and resets of one iteration reconstructed from its completed episodes alone, for
/// offline replay (`psc curriculum replay`): occupancy[z] = Σ length of the episodes of z that
/// completed in the iteration, resets[z] = their number. This attributes a whole episode's steps
/// to the iteration it ended in and counts an episode start where it ended; records outside the
/// grid are skipped (observe rejects them).
pub fn occupancy_from_episodes(
    dims: &Dims,
    episodes: &[EpisodeRecord],
) -> (Array3<f32>, Array3<i32>) {
    let shape = (dims.t, dims.l, dims.b);
    let mut occupancy = Array3::<f32>::zeros(shape);
    let mut resets = Array3::<i32>::zeros(shape);
    for r in episodes {
        let idx = [r.terrain_type as usize, r.level as usize, r.bucket as usize];
        if idx[0] < dims.t && idx[1] < dims.l && idx[2] < dims.b {
            occupancy[idx] += r.length as f32;
            resets[idx] = resets[idx].saturating_add(1);
        }
    }
    (occupancy, resets)
}

/// u = (1 + n)^−1 (Eq. 10).
fn coverage(episodes: u64) -> f64 {
    1.0 / (1.0 + episodes as f64)
}

fn describe(r: &EpisodeRecord) -> String {
    format!(
        "env {}, context (terrain_type {}, level {}, bucket {})",
        r.env, r.terrain_type, r.level, r.bucket
    )
}

/// What `new` requires of the config, α and the backend's spec.
fn check_setup(
    cfg: &CurriculumConfig,
    alpha: f64,
    dims: &Dims,
    events: &[EventSpec],
) -> Result<(), String> {
    if !(alpha.is_finite() && alpha > 0.0 && alpha <= 1.0) {
        return Err(format!("safety_critic.alpha = {alpha} must lie in (0, 1]"));
    }
    if dims.t == 0 || dims.l == 0 || dims.b == 0 {
        return Err(format!(
            "the context grid must have at least one terrain type, level and bucket (T = {}, L = {}, B = {})",
            dims.t, dims.l, dims.b
        ));
    }
    if events.len() != dims.e {
        return Err(format!("{} event specs for E = {} event types", events.len(), dims.e));
    }
    if dims.r != cfg.event_buffer_size {
        return Err(format!(
            "curriculum.event_buffer_size = {} but the backend's replay tables have R = {} slots",
            cfg.event_buffer_size, dims.r
        ));
    }
    for (i, spec) in events.iter().enumerate() {
        if spec.name.is_empty() {
            return Err(format!("event {i} has an empty name"));
        }
        if events[..i].iter().any(|other| other.name == spec.name) {
            return Err(format!("event '{}' is listed twice", spec.name));
        }
        if spec.payload_size > dims.p {
            return Err(format!(
                "event '{}' has payload size {} > P = {}",
                spec.name, spec.payload_size, dims.p
            ));
        }
    }
    Ok(())
}

impl State {
    fn context_index(&self, tau: usize, level: usize, bucket: usize) -> usize {
        (tau * self.dims.l + level) * self.dims.b + bucket
    }

    fn context_of(&self, ctx: usize) -> (usize, usize, usize) {
        let (l, b) = (self.dims.l, self.dims.b);
        (ctx / (l * b), (ctx / b) % l, ctx % b)
    }

    /// E_τ,j over the L·B contexts of τ (flat ℓ·B + b). The Baseline's table spans the whole grid;
    /// it is not used: Baseline envs never graduate (past the top level the env sends them to a
    /// uniformly random level, as Isaac Lab's terrain curriculum does).
    fn support(&self, tau: usize) -> Vec<bool> {
        let (l, b) = (self.dims.l, self.dims.b);
        if self.config.method == Method::Baseline {
            return vec![true; l * b];
        }
        let top = self.admitted_level[tau] as usize;
        (0..l * b).map(|i| i / b <= top).collect()
    }

    /// The method's context score (the `score` signal of the one context-distribution function).
    fn context_score(&self, ctx: usize) -> Option<f64> {
        let buffer = self.scores[ctx].slots();
        match self.config.method.context_score() {
            ContextScore::None => None,
            ContextScore::BufferMean => score::buffer_mean(buffer),
            ContextScore::UpperTailMean => score::upper_tail_mean(buffer, self.alpha),
            ContextScore::Progress => self.progress.progress(ctx),
        }
    }

    /// p_j^ctx(· | τ), flat ℓ·B + b.
    fn context_table(&self, tau: usize) -> Vec<f64> {
        let (l, b) = (self.dims.l, self.dims.b);
        let signals: Vec<ContextSignals> = (0..l * b)
            .map(|i| {
                let level = &self.levels[tau * l + i / b];
                ContextSignals {
                    score: self.context_score(self.context_index(tau, i / b, i % b)),
                    staleness: level.staleness as f64,
                    coverage: coverage(level.episodes),
                }
            })
            .collect();
        context_distribution(&self.support(tau), &signals, self.config.transform())
    }

    fn check_iteration(
        &self,
        iteration: u64,
        occupancy: &Array3<f32>,
        resets: &Array3<i32>,
    ) -> Result<(), String> {
        if let Some(last) = self.last_iteration.filter(|&last| iteration <= last) {
            return Err(format!(
                "curriculum update for iteration {iteration} after iteration {last}: iterations must increase"
            ));
        }
        let shape = (self.dims.t, self.dims.l, self.dims.b);
        if occupancy.dim() != shape || resets.dim() != shape {
            return Err(format!(
                "occupancy {:?} and resets {:?} must both have the context shape [T, L, B] = {shape:?}",
                occupancy.dim(),
                resets.dim()
            ));
        }
        if let Some((idx, v)) =
            occupancy.indexed_iter().find(|(_, v)| !(v.is_finite() && **v >= 0.0))
        {
            return Err(format!(
                "occupancy{idx:?} = {v} in iteration {iteration} (must be finite and ≥ 0)"
            ));
        }
        if let Some((idx, v)) = resets.indexed_iter().find(|(_, v)| **v < 0) {
            return Err(format!("resets{idx:?} = {v} in iteration {iteration} (must be ≥ 0)"));
        }
        Ok(())
    }

    /// Why a record cannot be used, or `None`.
    fn record_problem(&self, r: &EpisodeRecord) -> Option<String> {
        let d = &self.dims;
        for (axis, value, size) in [
            ("terrain_type", r.terrain_type, d.t),
            ("level", r.level, d.l),
            ("bucket", r.bucket, d.b),
        ] {
            if value as usize >= size {
                return Some(format!(
                    "unknown context: {axis} {value} is outside 0..{size} of this run's grid (T = {}, L = {}, B = {})",
                    d.t, d.l, d.b
                ));
            }
        }
        for (field, value) in r.scores() {
            if !value.is_finite() {
                return Some(format!("{field} is {value} (episode scores must be finite)"));
            }
        }
        for (name, realization) in &r.events {
            let Some(spec) = self.events.iter().find(|s| &s.name == name) else {
                let known: Vec<&str> = self.events.iter().map(|s| s.name.as_str()).collect();
                return Some(format!(
                    "unknown event '{name}' (this run's replayable events: [{}])",
                    known.join(", ")
                ));
            };
            if realization.payload.len() != spec.payload_size {
                return Some(format!(
                    "event '{name}' has a payload of {} values, expected {}",
                    realization.payload.len(),
                    spec.payload_size
                ));
            }
            if let Some(x) = realization.payload.iter().find(|x| !x.is_finite()) {
                return Some(format!("event '{name}' has a non-finite payload value {x}"));
            }
            if let Some(slot) = realization.replayed_slot.filter(|&slot| slot as usize >= d.r) {
                return Some(format!(
                    "event '{name}' names replay slot {slot}, but there are R = {} slots",
                    d.r
                ));
            }
        }
        None
    }

    /// The update itself; every input has been checked.
    fn apply(
        &mut self,
        iteration: u64,
        episodes: &[EpisodeRecord],
        occupancy: &Array3<f32>,
        resets: &Array3<i32>,
    ) {
        let (t, l, b) = (self.dims.t, self.dims.l, self.dims.b);
        let method = self.config.method;
        self.progress.begin_iteration(iteration);
        for tau in 0..t {
            for level in 0..l {
                let started = (0..b).any(|k| resets[[tau, level, k]] > 0);
                let visited = started || (0..b).any(|k| occupancy[[tau, level, k]] > 0.0);
                if visited {
                    self.admitted_level[tau] = self.admitted_level[tau].max(level as u32);
                }
                // a_ℓ: env steps since the level was last selected (an episode started there).
                let stale = &mut self.levels[tau * l + level].staleness;
                *stale = if started { 0 } else { stale.saturating_add(self.steps_per_iteration) };
            }
        }
        for r in episodes {
            let (tau, level, bucket) =
                (r.terrain_type as usize, r.level as usize, r.bucket as usize);
            let ctx = self.context_index(tau, level, bucket);
            let admitted = &mut self.admitted_level[tau];
            *admitted = (*admitted).max(r.level);
            if r.graduated {
                // A graduated env has cleared the top level: the whole column is admitted.
                *admitted = (l - 1) as u32;
                self.graduated_envs.insert(r.env, r.terrain_type);
            }
            self.levels[tau * l + level].episodes += 1;
            if let Some(x) = method.episode_score(r) {
                self.scores[ctx].push(x);
            }
            self.progress.record(ctx, f64::from(r.ret));
            for (name, realization) in &r.events {
                self.realizations_observed += 1;
                self.realizations_replayed += u64::from(realization.replayed_slot.is_some());
                if !method.replays_events() {
                    continue;
                }
                if let Some(e) = self.events.iter().position(|s| &s.name == name) {
                    self.event_replay.store(
                        ctx,
                        e,
                        &realization.payload,
                        method.event_score(r),
                        realization.replayed_slot,
                    );
                }
            }
        }
        self.progress.end_iteration(iteration);
        self.last_iteration = Some(iteration);
    }

    /// Whether a deserialized state can be used (sizes agree with dims and config).
    fn check_consistent(&self) -> Result<(), String> {
        if self.version != STATE_VERSION {
            return Err(format!(
                "curriculum state version {} (this psc reads version {STATE_VERSION})",
                self.version
            ));
        }
        self.config.validate().map_err(|e| e.to_string())?;
        check_setup(&self.config, self.alpha, &self.dims, &self.events)?;
        let d = &self.dims;
        let n = d.num_contexts();
        let sizes_ok = self.admitted_level.len() == d.t
            && self.admitted_level.iter().all(|&x| (x as usize) < d.l)
            && self.graduated_envs.values().all(|&tau| (tau as usize) < d.t)
            && self.scores.len() == n
            && self
                .scores
                .iter()
                .all(|r| r.capacity() == self.config.buffer_size && r.is_consistent())
            && self.levels.len() == d.t * d.l
            && self.progress.is_consistent(n)
            && self.event_replay.is_consistent(n, d.e, d.r)
            && self.realizations_replayed <= self.realizations_observed;
        if !sizes_ok {
            return Err(
                "curriculum state does not match its own dims and config (corrupt checkpoint?)"
                    .into(),
            );
        }
        for ctx in 0..n {
            for (e, spec) in self.events.iter().enumerate() {
                if self
                    .event_replay
                    .buffer(ctx, e)
                    .slots()
                    .iter()
                    .any(|s| s.payload.len() != spec.payload_size)
                {
                    return Err(format!(
                        "a stored '{}' realization has the wrong payload size",
                        spec.name
                    ));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;
