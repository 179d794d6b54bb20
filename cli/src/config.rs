//! The typed run config: load a TOML file, apply `--set key=value` overrides, validate, and hand
//! the resolved config on (docs/architecture.md "Boundary rules" 4: one config, parsed twice).
//!
//! Loading happens in three passes over a `toml::Value`, so that every error names the full dotted
//! key the user wrote:
//! 1. `--set a.b=c` overrides are applied to the file's value tree (the value is parsed as TOML,
//!    falling back to a plain string, so `--set curriculum.method=plr` needs no quotes). A key the
//!    schema does not have is an error.
//! 2. Every key of the tree is checked against the schema (the tree of the default config), so an
//!    unknown key is reported as e.g. `env.terrain.num_levelz`, with the closest known key.
//! 3. Every key the tree lacks gets its default from the schema ([`schema::fill_config_defaults`]),
//!    and the tree is typed with serde (`deny_unknown_fields` on every section), tracking the path
//!    so a wrong type is reported as e.g. `env.num_envs: invalid type: string "abc"`.
//!
//! No default is written here: every default is the schema's (`jax_pipeline/jax_pipeline/
//! config_schema.toml`), and each section's `Default` is its part of [`DEFAULT`], the schema's
//! defaults typed once. Python's dataclass defaults (`config.py`) are read from the same file and
//! `configs/anymal_d_rough.toml` is generated from it ([`schema::paper_config`]).
//! [`Config::to_toml_string`] writes the resolved config (all defaults filled) as
//! `config.resolved.toml`; [`Config::to_json`] is what Python parses with `config.from_json`.

use std::path::Path;

use anyhow::Context as _;
use serde::{Deserialize, Serialize};

use crate::curriculum::CurriculumConfig;
use crate::error::bad_input;
use crate::types::{Dims, EventSpec};

pub mod schema;
pub mod section;

use section::schema_section;

/// One replayable event type of the env's table (`jax_pipeline/env/event_payloads.json`, compiled
/// in, so the two languages cannot disagree): its payload length (the random draws that fully
/// determine a realization) and its documentation, docs/environment.md's "Replayable events"
/// table ([`events_markdown_table`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventType {
    pub name: String,
    pub size: usize,
    /// What the payload's numbers are.
    pub payload: String,
    /// How a fresh realization is drawn and applied.
    pub fresh_draw: String,
}

/// The env's event table, in its order.
pub static EVENT_TYPES: std::sync::LazyLock<Vec<EventType>> = std::sync::LazyLock::new(|| {
    #[derive(Deserialize)]
    struct Table {
        events: Vec<EventType>,
    }
    let text = include_str!("../../jax_pipeline/jax_pipeline/env/event_payloads.json");
    // The file is part of the binary and tested (`events_docs_table_is_the_event_table`).
    serde_json::from_str::<Table>(text).expect("event_payloads.json is valid").events
});

/// Payload length of each replayable event type ([`EVENT_TYPES`]), by name in the table's order.
pub static EVENT_PAYLOAD_SIZES: std::sync::LazyLock<Vec<(String, usize)>> =
    std::sync::LazyLock::new(|| EVENT_TYPES.iter().map(|e| (e.name.clone(), e.size)).collect());

/// docs/environment.md's "Replayable events" table (between its markers), generated from
/// [`EVENT_TYPES`].
pub fn events_markdown_table() -> String {
    let cell = |s: &str| s.replace('|', "\\|");
    let mut out = String::from("| event | payload | fresh draw |\n|---|---|---|\n");
    for e in EVENT_TYPES.iter() {
        out.push_str(&format!(
            "| `{}` | {} | {} |\n",
            e.name,
            cell(&e.payload),
            cell(&e.fresh_draw)
        ));
    }
    out
}

/// The default config with a `[distill]` section: the schema's defaults ([`schema::DEFAULTS`])
/// typed, once. A struct field the schema does not list, or a schema key no struct has, makes this
/// panic with the key's name (`schema_matches_the_typed_config_and_its_defaults` runs it).
static DEFAULT: std::sync::LazyLock<Config> = std::sync::LazyLock::new(|| {
    serde_path_to_error::deserialize(schema::DEFAULTS.clone()).unwrap_or_else(
        |e: serde_path_to_error::Error<toml::de::Error>| {
            panic!(
                "the defaults of {} do not type as a config: `{}`: {}",
                schema::SCHEMA_PATH,
                e.path(),
                e.inner()
            )
        },
    )
});

/// Each section's `Default` is its part of [`DEFAULT`] (the schema's defaults).
macro_rules! default_from_schema {
    ($($ty:ty => $($field:ident).+;)*) => {$(
        impl Default for $ty {
            fn default() -> Self {
                DEFAULT.$($field).+.clone()
            }
        }
    )*};
}

default_from_schema! {
    RunConfig => run;
    RuntimeConfig => runtime;
    EnvConfig => env;
    TerrainConfig => env.terrain;
    CommandConfig => env.commands;
    RewardConfig => env.rewards;
    SafetyConfig => env.safety;
    EventConfig => env.events;
    PpoConfig => ppo;
    SafetyCriticConfig => safety_critic;
    CurriculumConfig => curriculum;
    EvalConfig => eval;
}

/// A teacher's default config: no `[distill]` section.
impl Default for Config {
    fn default() -> Self {
        Config { distill: None, ..DEFAULT.clone() }
    }
}

impl Default for DistillConfig {
    fn default() -> Self {
        // DEFAULT is typed from a tree with every section, `[distill]` included.
        DEFAULT.distill.clone().unwrap_or_else(|| unreachable!("the defaults have [distill]"))
    }
}

/// The whole run config. Sections mirror the TOML tables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The run's seed (top level so sweeps can `--set seed=19`).
    pub seed: u64,
    pub run: RunConfig,
    pub runtime: RuntimeConfig,
    pub env: EnvConfig,
    pub ppo: PpoConfig,
    pub safety_critic: SafetyCriticConfig,
    pub curriculum: CurriculumConfig,
    pub eval: EvalConfig,
    /// `[distill]`: only a student's config (`psc distill`) has it; a teacher's has none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub distill: Option<DistillConfig>,
}

/// `[run]`: length and cadence of the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// PPO iterations.
    pub iterations: u64,
    /// Write a checkpoint every this many iterations (and always at the end).
    pub checkpoint_every: u64,
    /// Keep every completed episode in `RUN_DIR/episodes.jsonl`.
    pub episode_log: bool,
    /// `"jsonl"` (`episodes.jsonl`) or `"jsonl.zst"` (`episodes.jsonl.zst`: the same lines,
    /// zstd-compressed, one frame per log sync). See [`EpisodeLogFormat`].
    pub episode_log_format: String,
    /// Checkpoints leave out what the env recomputes (MJX derived fields, observations, per-env
    /// model fields): ~17 MB instead of ~225 MB at 8192 envs; resume redraws one observation noise.
    pub compact_checkpoints: bool,
    /// Keep only the newest this many checkpoints (older ones are deleted once a newer one is
    /// published and named by the manifest); 0 keeps every one.
    pub keep_checkpoints: u64,
}

/// How `RUN_DIR/episodes.jsonl*` is written (`run.episode_log_format`); fixed for a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpisodeLogFormat {
    /// `episodes.jsonl`: one JSON object per line, flushed after each iteration's last line.
    Jsonl,
    /// `episodes.jsonl.zst`: the same lines as a sequence of independent zstd frames, one finished
    /// (and fsynced) at every log sync.
    JsonlZst,
}

impl EpisodeLogFormat {
    /// Every config spelling, in the order the error message lists them.
    pub const NAMES: [&'static str; 2] = ["jsonl", "jsonl.zst"];

    /// The format a config spelling names (None: not one of [`Self::NAMES`]).
    pub fn parse(name: &str) -> Option<EpisodeLogFormat> {
        match name {
            "jsonl" => Some(EpisodeLogFormat::Jsonl),
            "jsonl.zst" => Some(EpisodeLogFormat::JsonlZst),
            _ => None,
        }
    }

    /// The config spelling, which is also the log's file extension.
    pub fn name(&self) -> &'static str {
        match self {
            EpisodeLogFormat::Jsonl => "jsonl",
            EpisodeLogFormat::JsonlZst => "jsonl.zst",
        }
    }
}

impl RunConfig {
    /// `episode_log_format` as a format; `Config::validate` has refused any other spelling, so an
    /// unknown one (an unvalidated config) falls back to plain JSONL.
    pub fn episode_format(&self) -> EpisodeLogFormat {
        EpisodeLogFormat::parse(&self.episode_log_format).unwrap_or(EpisodeLogFormat::Jsonl)
    }
}

/// Where JAX runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Platform {
    /// GPU if JAX finds one, else CPU.
    Auto,
    Cpu,
    Gpu,
}

impl Platform {
    /// The config spelling (`auto`, `cpu`, `gpu`).
    pub fn name(&self) -> &'static str {
        match self {
            Platform::Auto => "auto",
            Platform::Cpu => "cpu",
            Platform::Gpu => "gpu",
        }
    }
}

/// The env's physics backend (`env.physics`; docs/environment.md "Physics backends").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Physics {
    /// MJX's JAX implementation.
    Jax,
    /// MuJoCo Warp through MJX (needs warp-lang in the venv; refused by the env without it).
    Warp,
}

/// `[runtime]`: JAX/XLA settings, applied as environment variables before the interpreter starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuntimeConfig {
    /// Becomes `JAX_PLATFORMS` (`auto` leaves JAX to choose).
    pub platform: Platform,
    /// `XLA_PYTHON_CLIENT_PREALLOCATE`.
    pub preallocate: bool,
    /// `XLA_CLIENT_MEM_FRACTION` (fraction of GPU memory JAX may take).
    pub mem_fraction: f64,
    /// Use JAX's persistent compilation cache.
    pub compilation_cache: bool,
    /// Its directory; "" = `$JAX_COMPILATION_CACHE_DIR` when set, else `~/.cache/psc/jax`.
    pub cache_dir: String,
    /// Extra `XLA_FLAGS`.
    pub xla_flags: String,
}

/// `[env]`: the MJX rough-terrain environment (docs/environment.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    pub num_envs: usize,
    /// Physics time step (s).
    pub sim_dt: f64,
    /// Physics substeps per control step.
    pub decimation: u32,
    pub episode_length_s: f64,
    /// Joint targets = default pose + action_scale · a.
    pub action_scale: f64,
    pub kp: f64,
    pub kd: f64,
    pub effort_limit: f64,
    /// DC motor torque-speed curve: stall torque (N·m) and no-load speed (rad/s) of
    /// τ_max(q̇) = clip(τ_sat·(1 − q̇/q̇_max), 0, effort_limit); `velocity_limit` ≤ 0 = plain PD.
    pub saturation_effort: f64,
    pub velocity_limit: f64,
    /// MuJoCo's `impratio` (frictional-to-normal constraint impedance; > 1 stops feet creeping).
    pub impratio: f64,
    pub solver_iterations: u32,
    pub ls_iterations: u32,
    pub max_contact_points: u32,
    /// Shank collision spheres: "full" (the whole shank covered) or "mid" (one mid-shank sphere,
    /// runs trained before this key existed).
    pub shank_colliders: String,
    /// Multiplier on Isaac Lab's policy-observation noise ranges.
    pub noise_scale: f64,
    /// Physics backend: `jax` or `warp`.
    pub physics: Physics,
    pub terrain: TerrainConfig,
    pub commands: CommandConfig,
    pub rewards: RewardConfig,
    pub safety: SafetyConfig,
    pub events: EventConfig,
}

/// `[env.terrain]`: the terrain grid (levels ℓ = rows, types τ = columns).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainConfig {
    /// Levels L (grid rows).
    pub num_levels: usize,
    /// Terrain types T (grid columns).
    pub num_types: usize,
    /// Tile edge (m).
    pub tile_size: f64,
    /// Heightfield resolution (m).
    pub horizontal_scale: f64,
    pub border_width: f64,
    /// Seed of the terrain generator (independent of the run seed).
    pub seed: u64,
    /// Column proportions: pyramid_stairs, pyramid_stairs_inv, boxes, random_rough,
    /// pyramid_slope, pyramid_slope_inv.
    pub proportions: Vec<f64>,
    /// [lo, hi]: tile difficulty d = lo + (hi − lo)·(ℓ + U(0, 1))/L (Isaac Lab's
    /// `difficulty_range`); [0, 0] with slopes only is flat ground.
    pub difficulty_range: Vec<f64>,
    /// Initial levels are drawn from U{0..max_init_level}.
    pub max_init_level: usize,
    /// Promotion distance as a fraction of the tile edge (Isaac Lab: 0.5); the rule runs in JAX.
    pub promote_fraction: f64,
    /// Pyramid-stairs layout: "isaac" (Isaac Lab's ring count and platform) or "legacy" (one ring
    /// fewer and a wider platform: runs trained before this key existed).
    pub stairs: String,
}

/// `[env.commands]`: velocity commands and their buckets b.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandConfig {
    pub resample_s: f64,
    pub lin_vel_x: [f64; 2],
    pub lin_vel_y: [f64; 2],
    pub ang_vel_z: [f64; 2],
    pub heading_stiffness: f64,
    pub standing_fraction: f64,
    /// Command buckets B (parts of equal probability of the command law).
    pub num_buckets: usize,
    /// Largest planar speed of the "disc" law (unused by "square").
    pub max_speed: f64,
    /// "square": Isaac Lab's v_x, v_y ~ U(range) independently, buckets = equal-probability speed
    /// quantiles; "disc": speed uniform in [b, b+1]/B·max_speed, uniform direction (runs trained
    /// before this key existed).
    pub law: String,
}

schema_section! {
    /// `[env.rewards]`: reward-term weights (per second; each term is multiplied by weight × dt)
    /// and the terms' parameters. `psc` reads none of them, it hands them to the env: every key is
    /// carried, by name in the schema's order, so a new term's weight is one schema entry
    /// (docs/contributing.md "Add a reward term").
    pub struct RewardConfig("env.rewards", table "a table of reward-term weights") {}
}

schema_section! {
    /// `[env.safety]`: the safety cost c_t, the sum of the cost terms switched on (paper Sec. 3).
    /// `psc` reads only the discount; the cost terms' switches and the terms' parameters are
    /// carried, so a new cost term's switch is one schema entry (docs/contributing.md "Add a cost
    /// term").
    pub struct SafetyConfig("env.safety") {
        /// γ_c (the fake evaluation's safety returns).
        pub discount: f64,
    }
}

schema_section! {
    /// `[env.events]`: randomized events; the replayable ones form the E axis, in this order.
    /// `psc` reads only `replayable` (the E axis and the payload sizes); each event's ranges are
    /// carried, so a new event's range key is one schema entry (docs/contributing.md "Add a
    /// replayable event type").
    pub struct EventConfig("env.events") {
        pub replayable: Vec<String>,
    }
}

/// PPO learning-rate schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LrSchedule {
    /// RSL-RL's adaptive-KL rule (×1.5 / ÷1.5 around desired_kl).
    Adaptive,
    Fixed,
}

/// What the policy learns for its action std (docs/learner.md "Policy").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StdParam {
    /// log σ: σ = exp(param).
    Log,
    /// σ itself (RSL-RL's `noise_std_type = "scalar"`).
    Scalar,
}

/// `[ppo]`: RSL-RL's ANYmal-D rough settings (docs/learner.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PpoConfig {
    pub hidden: Vec<usize>,
    pub steps_per_env: u64,
    pub epochs: u32,
    pub minibatches: u32,
    pub learning_rate: f64,
    pub schedule: LrSchedule,
    pub desired_kl: f64,
    pub lr_min: f64,
    pub lr_max: f64,
    pub clip: f64,
    pub clipped_value_loss: bool,
    pub value_coef: f64,
    pub entropy_coef: f64,
    pub gamma: f64,
    pub lam: f64,
    pub max_grad_norm: f64,
    pub init_std: f64,
    pub std_param: StdParam,
    pub normalize_advantage: bool,
}

/// `[safety_critic]`: the quantile safety critic (paper Sec. 2.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyCriticConfig {
    pub enabled: bool,
    pub hidden: Vec<usize>,
    /// K quantiles.
    pub num_quantiles: u32,
    /// Huber κ.
    pub kappa: f64,
    /// Polyak coefficient of the target net.
    pub polyak: f64,
    pub loss_coef: f64,
    /// Upper-tail mass α of the CVaR readout.
    pub alpha: f64,
}

/// `[eval]`: the evaluation protocol (docs/evaluation.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    pub num_envs: usize,
    /// Control steps per evaluation rollout.
    pub steps: u64,
    pub timeout_s: f64,
    pub seed: u64,
    /// The noise conditions' multiplier of the nominal policy-observation noise (`env.noise_scale`).
    pub noise_multiplier: f64,
    /// The clean conditions' multiplier: 0 = uncorrupted observations (Isaac Lab's play configs;
    /// the paper's Clean); 1 = the training noise (the first landing's reading).
    pub clean_noise_scale: f64,
    /// Level-occupancy exponents v of p_v(ℓ) ∝ (ℓ+1)^(v−1).
    pub occupancy: Vec<u32>,
    /// Prediction horizon H (steps) of the critic diagnostics.
    pub horizon: u64,
    /// Interval pushes during evaluation (Isaac Lab's play config: off; the paper is silent).
    pub pushes: bool,
    /// Commands (v_x, v_y, ω_z) cycled over the eval envs.
    pub commands: Vec<[f64; 3]>,
}

/// `[distill]`: teacher–student distillation with DAgger (docs/distillation.md). Its defaults are
/// the schema's; `configs/distill.toml` lists them (a test holds it to the schema).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistillConfig {
    /// Control steps per env per iteration (the rollout the GRU is unrolled over).
    pub steps_per_env: u64,
    pub epochs: u32,
    /// The envs are split into this many minibatches (whole sequences).
    pub minibatches: u32,
    pub learning_rate: f64,
    pub max_grad_norm: f64,
    /// DAgger mixing: the teacher's action runs with probability β, linear from `beta_start` at
    /// iteration 0 to 0 at `beta_iterations`.
    pub beta_start: f64,
    pub beta_iterations: u64,
    /// The first this many control steps of every episode carry no loss.
    pub loss_mask_steps: u64,
    /// The student's GRU belief state size and its MLP head.
    pub gru_size: u32,
    pub head_hidden: Vec<u32>,
    /// The safety critic (from the teacher) keeps learning on the student's transitions.
    pub safety_critic_learning: bool,
    pub safety_learning_rate: f64,
    /// Perception-noise model of the student's height scan (at `env.noise_scale` = 1).
    pub scan_point_noise_std: f64,
    pub scan_offset_z_std: f64,
    pub scan_offset_xy_std: f64,
    pub scan_drift_z_std: f64,
    pub scan_drift_xy_std: f64,
    pub scan_missing_prob: f64,
    pub scan_fill_value: f64,
    pub scan_outage_prob: f64,
    pub scan_outage_steps: u64,
    /// Which height-scan noise model the student is trained and evaluated with: `"miki2022"`
    /// (Miki et al. 2022's nominal / offset / noisy mixture, the `scan_mode_*` and `scan_z_*` keys)
    /// or `"legacy"` (the `scan_*` keys above). A `[distill]` section without this key is one
    /// written before the key existed and keeps the legacy model (the key's `legacy` in the schema);
    /// `psc distill` fills the new default into a distillation file that leaves it out
    /// ([`Config::load_over`]).
    pub scan_noise_model: String,
    /// Probabilities of the nominal, offset and noisy conditions, drawn per env at every episode
    /// start (and again mid-episode with `scan_mode_redraw_mid_episode`).
    pub scan_mode_probs: Vec<f64>,
    /// Miki et al.'s z = (z0 … z7) of each condition: standard deviations (m) of the per-point xy
    /// shift, per-point z, per-foot xy and z (per step), the outlier z, then the outlier
    /// probability, the per-foot per-episode xy and z.
    pub scan_z_nominal: Vec<f64>,
    pub scan_z_offset: Vec<f64>,
    pub scan_z_noisy: Vec<f64>,
    /// The student curriculum factor c_sk rises linearly from 0 to 1 over this many iterations
    /// (0: 1 from the start); it scales the entries Miki et al. mark with c_sk.
    pub scan_noise_curriculum_iterations: u64,
    /// Draw the condition again at half the episode length.
    pub scan_mode_redraw_mid_episode: bool,
    /// Every this-many-th env (i % k == k − 1) is driven by the teacher throughout and logged as
    /// `teacher/*`; the curriculum does not see it. 0 = no probes.
    pub teacher_probe_every: u64,
}

/// Keys of an optional section that a config's section predates, with the value that keeps the
/// behaviour it was written for (their `legacy` in the schema): a `[distill]` without
/// `scan_noise_model` is a student's config from before the key, trained with the legacy
/// height-scan noise. Filled into every config that has the section but not the key (a new
/// student's distillation file gets the schema's default first, [`Config::load_over`]).
pub fn section_legacy_defaults() -> Vec<(&'static str, &'static toml::Value)> {
    schema::legacy_values(true)
}

/// Keys added after runs were trained and shipped, with the value that reproduces those runs'
/// behaviour (their `legacy` in the schema). A run directory's `config.resolved.toml` lists every
/// key its `psc` knew; one that lacks such a key was trained before it existed, so
/// [`Config::load_run`] fills in the old value instead of today's default (docs/runs.md "Older
/// runs"). A new key that changes behaviour gets a `legacy` entry.
pub fn legacy_defaults() -> Vec<(&'static str, &'static toml::Value)> {
    schema::legacy_values(false)
}

/// Fill each `(key, value)` of `table` that `value` lacks (the old behaviour's value).
/// `create_sections`: a missing section is made (a run's keys, [`legacy_defaults`]); else only the
/// sections `value` has get their keys (an optional section's, [`section_legacy_defaults`]).
fn fill_absent(value: &mut toml::Value, table: &[(&str, &toml::Value)], create_sections: bool) {
    for (key, old) in table {
        let (sections, last) = key.rsplit_once('.').unwrap_or(("", key));
        let mut node = Some(&mut *value);
        for part in sections.split('.').filter(|p| !p.is_empty()) {
            node = node.and_then(|n| n.as_table_mut()).and_then(|t| {
                if create_sections {
                    Some(t.entry(part).or_insert_with(|| toml::Value::Table(toml::Table::new())))
                } else {
                    t.get_mut(part)
                }
            });
        }
        if let Some(table) = node.and_then(|n| n.as_table_mut())
            && !table.contains_key(last)
        {
            table.insert(last.to_string(), (*old).clone());
        }
    }
}

/// Fill the [`legacy_defaults`] a run's resolved config lacks (see there).
fn fill_legacy(value: &mut toml::Value) {
    fill_absent(value, &legacy_defaults(), true);
}

impl Config {
    /// Load a run directory's `config.resolved.toml` (train/resume/eval/play/model/info/distill's
    /// teacher): as [`Config::load`], with the [`legacy_defaults`] of keys it predates filled in.
    pub fn load_run(path: &Path, overrides: &[String]) -> anyhow::Result<Config> {
        let text = crate::files::read_to_string(path)
            .map_err(|e| bad_input(format!("cannot read config file {}: {e}", path.display())))?;
        Self::from_run_toml_str(&text, overrides)
            .with_context(|| format!("in config file {}", path.display()))
            .map_err(|e| bad_input(flatten(&e)))
    }

    /// A run's resolved config from its text (see [`Config::load_run`]).
    pub fn from_run_toml_str(text: &str, overrides: &[String]) -> anyhow::Result<Config> {
        let table: toml::Table =
            toml::from_str(text).map_err(|e| bad_input(format!("invalid TOML: {e}")))?;
        let mut value = toml::Value::Table(table);
        fill_legacy(&mut value);
        Self::from_value_with_overrides(value, overrides)
    }

    /// Load `path`, apply `--set` overrides (`key=value`, dotted keys), check and type it.
    /// Every failure is a [`crate::error::BadInput`] naming the file and the offending key.
    pub fn load(path: &Path, overrides: &[String]) -> anyhow::Result<Config> {
        let text = crate::files::read_to_string(path)
            .map_err(|e| bad_input(format!("cannot read config file {}: {e}", path.display())))?;
        Self::from_toml_str_with_overrides(&text, overrides)
            .with_context(|| format!("in config file {}", path.display()))
            .map_err(|e| bad_input(flatten(&e)))
    }

    /// A student's config (`psc distill`): the teacher's resolved config `base` (TOML text), the
    /// distillation file `path` laid over it key by key (its keys win), then the `--set` overrides.
    /// The file must have a `[distill]` section. Errors are bad input.
    pub fn load_over(base: &str, path: &Path, overrides: &[String]) -> anyhow::Result<Config> {
        let text = crate::files::read_to_string(path)
            .map_err(|e| bad_input(format!("cannot read config file {}: {e}", path.display())))?;
        let parse = |t: &str, what: &str| -> anyhow::Result<toml::Table> {
            toml::from_str(t).map_err(|e| bad_input(format!("{what}: invalid TOML: {e}")))
        };
        let mut overlay = parse(&text, &path.display().to_string())?;
        if !overlay.contains_key("distill") {
            return Err(bad_input(format!(
                "{} has no [distill] section; a distillation config sets at least one [distill] key \
                 (see configs/distill.toml)",
                path.display()
            )));
        }
        // A new student gets today's default of every [`section_legacy_defaults`] key its file
        // leaves out; a `[distill]` section read back without one (an older run's) keeps the old
        // value.
        if let Some(toml::Value::Table(d)) = overlay.get_mut("distill") {
            for (key, _) in section_legacy_defaults() {
                if let Some(last) = key.strip_prefix("distill.")
                    && let Some(default) = schema::lookup(&schema::DEFAULTS, key)
                {
                    d.entry(last).or_insert_with(|| default.clone());
                }
            }
        }
        let mut merged = toml::Value::Table(parse(base, "the teacher's config.resolved.toml")?);
        fill_legacy(&mut merged);
        merge_into(&mut merged, toml::Value::Table(overlay));
        Self::from_value_with_overrides(merged, overrides)
            .with_context(|| format!("in config file {} over the teacher's config", path.display()))
            .map_err(|e| bad_input(flatten(&e)))
    }

    /// Parse a config from TOML text (no overrides).
    pub fn from_toml_str(text: &str) -> anyhow::Result<Config> {
        Self::from_toml_str_with_overrides(text, &[])
    }

    /// Parse TOML text and apply `--set` overrides; errors are [`crate::error::BadInput`].
    pub fn from_toml_str_with_overrides(
        text: &str,
        overrides: &[String],
    ) -> anyhow::Result<Config> {
        let table: toml::Table =
            toml::from_str(text).map_err(|e| bad_input(format!("invalid TOML: {e}")))?;
        Self::from_value_with_overrides(toml::Value::Table(table), overrides)
    }

    fn from_value_with_overrides(
        mut value: toml::Value,
        overrides: &[String],
    ) -> anyhow::Result<Config> {
        let schema = &*schema::DEFAULTS;
        for ov in overrides {
            apply_override(&mut value, schema, ov)?;
        }
        check_keys(&value, schema, "")?;
        fill_absent(&mut value, &section_legacy_defaults(), false);
        schema::fill_config_defaults(&mut value);
        let cfg: Config = serde_path_to_error::deserialize(value).map_err(|e| {
            let path = e.path().to_string();
            bad_input(format!("config key `{path}`: {}", e.into_inner()))
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The resolved config (every key, defaults filled) as TOML: `RUN_DIR/config.resolved.toml`.
    pub fn to_toml_string(&self) -> anyhow::Result<String> {
        let body = toml::to_string_pretty(self).context("serializing the resolved config")?;
        Ok(format!(
            "# Resolved PSC config: the file, its --set overrides and every default. \
             `psc resume` reads this file.\n{body}"
        ))
    }

    /// The resolved config as JSON, parsed on the Python side by `jax_pipeline.config.from_json`.
    pub fn to_json(&self) -> anyhow::Result<String> {
        serde_json::to_string(self).context("serializing the config to JSON")
    }

    /// A rough upper estimate of the memory a run of this config takes, in bytes: (host, device).
    /// Host: the terrain heightfield (generated in float64, kept as float32 in the model and the
    /// height-scan table) and the plan's tables (Rust's copy, the serialized copy, Python's).
    /// Device: the env state (≈ 28 KB an env at the paper's dims: 225 MB for 8192 envs) and the
    /// rollout buffers (≈ 7.2 KB per env step: observations, critic observations, actions and
    /// per-step outputs), doubled for XLA's temporaries (3.4 GB measured at 8192 envs × 24 steps
    /// on an H200, docs/benchmarks.md). Used to refuse a run that cannot fit before anything is
    /// allocated.
    pub fn memory_estimate(&self) -> (f64, f64) {
        let tr = &self.env.terrain;
        let n = (tr.tile_size / tr.horizontal_scale).round().max(1.0);
        let border = 2.0 * (tr.border_width / tr.horizontal_scale).round().max(0.0);
        let cells = (tr.num_levels as f64 * n + border) * (tr.num_types as f64 * n + border);
        let d = self.dims();
        let contexts = (d.t * d.l * d.b) as f64;
        let plan = contexts * (d.e * d.r) as f64 * (d.p as f64 + 1.0) * 4.0;
        let host = cells * 16.0 + 3.0 * plan;
        let envs = self.env.num_envs as f64;
        let steps =
            self.distill.as_ref().map_or(self.ppo.steps_per_env, |d| d.steps_per_env) as f64;
        let device = 2.0 * (envs * 28e3 + envs * steps * 7.2e3) + plan;
        (host, device)
    }

    /// Sizes of the context space and of the event-replay tables.
    pub fn dims(&self) -> Dims {
        Dims {
            t: self.env.terrain.num_types,
            l: self.env.terrain.num_levels,
            b: self.env.commands.num_buckets,
            e: self.env.events.replayable.len(),
            r: self.curriculum.event_buffer_size,
            p: self.payload_len(),
        }
    }

    /// Payload length `P` of the event tables: the longest payload among the replayable events
    /// (1 when none is replayable), the same rule the env applies to the shapes it builds.
    pub fn payload_len(&self) -> usize {
        self.event_specs().iter().map(|e| e.payload_size).max().unwrap_or(1)
    }

    /// The replayable events in the order of the E axis, with their payload sizes.
    pub fn event_specs(&self) -> Vec<EventSpec> {
        self.env
            .events
            .replayable
            .iter()
            .map(|name| EventSpec {
                name: name.clone(),
                payload_size: payload_size(name).unwrap_or(0),
            })
            .collect()
    }

    /// Env steps per iteration: `num_envs × ppo.steps_per_env`, or `× distill.steps_per_env` for a
    /// student.
    pub fn steps_per_iteration(&self) -> u64 {
        let steps = self.distill.as_ref().map_or(self.ppo.steps_per_env, |d| d.steps_per_env);
        self.env.num_envs as u64 * steps
    }

    /// Check every key against the schema (`config_schema.toml`: its type, range or set) and
    /// then the schema's rules that join keys. Every problem is listed; errors are
    /// [`crate::error::BadInput`]. Every command that loads a config calls this (through
    /// [`Config::load`] and friends) before it writes anything.
    pub fn validate(&self) -> anyhow::Result<()> {
        let problems = schema::problems(self);
        if problems.is_empty() {
            Ok(())
        } else {
            Err(bad_input(format!("invalid config: {}", problems.join("; "))))
        }
    }
}

/// Payload length of a replayable event type, `None` if the name is unknown.
pub fn payload_size(name: &str) -> Option<usize> {
    EVENT_PAYLOAD_SIZES.iter().find(|(n, _)| n == name).map(|(_, s)| *s)
}

/// Lay `overlay` over `base`: tables merge key by key, anything else replaces.
fn merge_into(base: &mut toml::Value, overlay: toml::Value) {
    match (base, overlay) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(existing) => merge_into(existing, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}

/// One error line from an error chain (the outer context first), so [`bad_input`] keeps it all.
fn flatten(err: &anyhow::Error) -> String {
    err.chain().map(|c| c.to_string()).collect::<Vec<_>>().join(": ")
}

/// Reject any key of `value` that the schema does not have, naming its full dotted path.
fn check_keys(value: &toml::Value, schema: &toml::Value, prefix: &str) -> anyhow::Result<()> {
    let (Some(table), Some(known)) = (value.as_table(), schema.as_table()) else {
        // Type mismatches (a table where a number belongs…) are reported by the typing pass.
        return Ok(());
    };
    for (key, sub) in table {
        let path = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
        match known.get(key) {
            Some(sub_schema) => check_keys(sub, sub_schema, &path)?,
            None => return Err(bad_input(unknown_key_message(&path, key, known, prefix))),
        }
    }
    Ok(())
}

fn unknown_key_message(path: &str, key: &str, known: &toml::Table, prefix: &str) -> String {
    let dotted = |k: &str| if prefix.is_empty() { k.to_string() } else { format!("{prefix}.{k}") };
    let closest = known
        .keys()
        .map(|k| (edit_distance(k, key), k))
        .min()
        .filter(|(d, k)| *d <= 2.max(k.len() / 3));
    match closest {
        Some((_, k)) => format!("unknown config key `{path}` (did you mean `{}`?)", dotted(k)),
        None => {
            let keys: Vec<&str> = known.keys().map(String::as_str).collect();
            let section =
                if prefix.is_empty() { "the top level".to_string() } else { format!("[{prefix}]") };
            format!("unknown config key `{path}`; {section} has: {}", keys.join(", "))
        }
    }
}

/// Levenshtein distance (for "did you mean").
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != *cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

/// Parse a `--set` value: one TOML value (`3`, `0.5`, `true`, `[1, 2]`, `"x"`, `{a = 1}`), else
/// the text as a plain string (`plr`, `cpu`, `/tmp/x y`). A TOML value with more text after it
/// (`3 x`, `true false`, `"a" b`, `3 # c`) is an error, never read as a string or as its first part.
pub fn parse_override_value(raw: &str) -> Result<toml::Value, String> {
    let raw = raw.trim();
    if let Ok(v) = raw.parse::<toml::Value>() {
        return Ok(v);
    }
    // A value, then more text: some head of it up to a blank or `#` is a whole TOML value.
    let trailing = raw.char_indices().any(|(i, c)| {
        (c.is_whitespace() || c == '#') && raw[..i].trim_end().parse::<toml::Value>().is_ok()
    });
    if trailing {
        return Err(format!(
            "`{raw}` is a value with more text after it; give one value, and quote a string \
             that has spaces ('key=\"a b\"')"
        ));
    }
    Ok(toml::Value::String(raw.to_string()))
}

/// Apply one `key=value` override to the value tree; the key must exist in the schema.
fn apply_override(value: &mut toml::Value, schema: &toml::Value, ov: &str) -> anyhow::Result<()> {
    let Some((key, raw)) = ov.split_once('=') else {
        return Err(bad_input(format!(
            "--set `{ov}`: expected KEY=VALUE (e.g. --set run.iterations=3)"
        )));
    };
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(bad_input(format!("--set `{ov}`: `{key}` is not a dotted config key")));
    }
    // The key must name an existing entry of the schema.
    let mut node = schema;
    for (i, part) in parts.iter().enumerate() {
        let prefix = parts[..i].join(".");
        let Some(known) = node.as_table() else {
            return Err(bad_input(format!(
                "--set `{ov}`: `{prefix}` is a value, not a section, so `{key}` does not exist"
            )));
        };
        match known.get(*part) {
            Some(sub) => node = sub,
            None => {
                let msg = unknown_key_message(key, part, known, &prefix);
                return Err(bad_input(format!("--set `{ov}`: {msg}")));
            }
        }
    }
    let new_value =
        parse_override_value(raw).map_err(|e| bad_input(format!("--set `{ov}`: {e}")))?;
    // A whole section (`env.terrain={num_levels = 3}`) is merged key by key into what the file
    // has, as that many `--set env.terrain.KEY=…` would be — never a replacement that drops the
    // file's other keys of the section for their defaults. Anything but a table there is refused.
    let section = node.is_table();
    if section && !new_value.is_table() {
        return Err(bad_input(format!(
            "--set `{ov}`: `{key}` is a section; set one of its keys (`--set {key}.KEY=VALUE`) or \
             give an inline table of them (`--set '{key}={{KEY = VALUE}}'`)"
        )));
    }
    // Walk the user's tree, creating the sections the file left out.
    let mut target = value;
    for part in &parts[..parts.len() - 1] {
        let table = target.as_table_mut().ok_or_else(|| {
            bad_input(format!(
                "--set `{ov}`: the config file has a value where section `{part}` belongs"
            ))
        })?;
        target = table
            .entry((*part).to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    }
    let table = target.as_table_mut().ok_or_else(|| {
        bad_input(format!("--set `{ov}`: the config file has a value where a section belongs"))
    })?;
    let last = parts[parts.len() - 1].to_string();
    match table.get_mut(&last) {
        Some(existing) if section && existing.is_table() => merge_into(existing, new_value),
        _ => {
            table.insert(last, new_value);
        }
    }
    Ok(())
}

/// Refuse (bad input) a run whose [`Config::memory_estimate`] exceeds this machine's available
/// memory (`MemAvailable` in /proc/meminfo): the host part always, the device part too when the
/// run will be on the CPU (`runtime.platform = "cpu"`, or `auto` with no NVIDIA device node).
/// Nothing is checked where /proc/meminfo cannot be read; GPU memory is not known here.
pub fn check_memory(cfg: &Config) -> anyhow::Result<()> {
    let Some(available) = crate::files::read_to_string("/proc/meminfo").ok().and_then(|t| {
        t.lines()
            .find_map(|l| l.strip_prefix("MemAvailable:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map(|kb| kb * 1024.0)
    }) else {
        return Ok(());
    };
    let (host, device) = cfg.memory_estimate();
    let on_cpu = match cfg.runtime.platform {
        Platform::Cpu => true,
        Platform::Gpu => false,
        Platform::Auto => !std::path::Path::new("/dev/nvidiactl").exists(),
    };
    let need = if on_cpu { host + device } else { host };
    if need > available {
        let gib = |b: f64| b / (1u64 << 30) as f64;
        return Err(bad_input(format!(
            "this run needs about {:.1} GiB of {} memory (terrain and curriculum tables {:.1} GiB, \
             env state and rollout {:.1} GiB{}), this machine has {:.1} GiB available: lower \
             env.num_envs, env.terrain.num_levels/num_types or curriculum.event_buffer_size",
            gib(need),
            if on_cpu { "host" } else { "host (CPU)" },
            gib(host),
            gib(device),
            if on_cpu { "" } else { ", on the GPU: not checked" },
            gib(available)
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::curriculum::Method;

    use crate::generated::repo_file;

    fn err_text(r: anyhow::Result<Config>) -> String {
        let e = r.expect_err("expected an error");
        assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT, "{e:#}");
        format!("{e:#}")
    }

    /// The `prefix.*` keys of the schema, in its order.
    fn section_keys(prefix: &str) -> Vec<&'static str> {
        let schema: &'static schema::Schema = std::sync::LazyLock::force(&schema::SCHEMA);
        schema.keys.iter().filter_map(|k| k.name.strip_prefix(prefix)?.strip_prefix('.')).collect()
    }

    fn carried_names<T: section::SchemaSection>(s: &T) -> Vec<&'static str> {
        s.carried().iter().map(|(n, _)| *n).collect()
    }

    #[test]
    fn reward_weights_are_the_schemas_keys_in_its_order() {
        use section::{SchemaSection as _, Value};
        let names = section_keys("env.rewards");
        let r = RewardConfig::default();
        assert_eq!(carried_names(&r), names);
        assert_eq!(r.get("lin_vel_z"), Some(&Value::Float(-2.0)));
        assert_eq!(r.get("lin_vel_zz"), None);
        // Written in the schema's order whatever the order read (here: every key of the schema,
        // last first, each at its default + 1); a round trip is the identity.
        let reversed: String = names
            .iter()
            .rev()
            .map(|n| match r.get(n) {
                Some(Value::Float(x)) => format!("{n} = {:?}\n", x + 1.0),
                other => panic!("env.rewards.{n} is {other:?}, not a float"),
            })
            .collect();
        let shuffled: RewardConfig = toml::from_str(&reversed).expect("parses");
        assert_eq!(carried_names(&shuffled), names);
        assert_eq!(shuffled.get("lin_vel_z"), Some(&Value::Float(-1.0)));
        let text = toml::to_string(&shuffled).expect("writes");
        assert_eq!(toml::from_str::<RewardConfig>(&text).expect("reads"), shuffled);
        // An unknown or a missing name is serde's error, as for the typed sections.
        let e = toml::from_str::<RewardConfig>("wind = 1.0").expect_err("unknown");
        let want = format!("unknown field `wind`, expected one of `{}`", names[0]);
        assert!(e.to_string().contains(&want), "{e}");
        let e =
            toml::from_str::<RewardConfig>(&format!("{} = 1.0", names[1])).expect_err("missing");
        assert!(e.to_string().contains(&format!("missing field `{}`", names[0])), "{e}");
        // The section is a table of weights: neither another value nor an array of them.
        for (toml, got) in [("rewards = 3", "integer `3`"), ("rewards = [1.0]", "sequence")] {
            let msg = err_text(Config::from_toml_str(&format!("[env]\n{toml}\n")));
            let want = format!(
                "config key `env.rewards`: invalid type: {got}, expected a table of reward-term weights"
            );
            assert!(msg.contains(&want), "{msg}");
        }
    }

    #[test]
    fn safety_switches_are_the_schemas_bool_keys_in_its_order() {
        use section::{SchemaSection as _, Value};
        let keys: Vec<&schema::KeySpec> =
            schema::SCHEMA.keys.iter().filter(|k| k.name.starts_with("env.safety.")).collect();
        let name = |k: &schema::KeySpec| k.name.trim_start_matches("env.safety.").to_string();
        let names: Vec<String> = keys.iter().map(|k| name(k)).collect();
        let switches: Vec<String> =
            keys.iter().filter(|k| k.ty == "bool").map(|k| name(k)).collect();
        let s = SafetyConfig::default();
        // Every key but the typed `discount` is carried, the switches among them.
        let carried: Vec<String> = names.iter().filter(|n| *n != "discount").cloned().collect();
        assert_eq!(carried_names(&s), carried);
        for term in ["orientation", "distance", "contact"] {
            assert!(switches.iter().any(|s| s == term), "{term}");
            assert_eq!(s.get(term), Some(&Value::Bool(true)), "{term}");
        }
        assert_eq!(s.discount, 0.99);
        assert_eq!(
            (s.get("d_nom"), s.get("contact_threshold")),
            (Some(&Value::Float(0.35)), Some(&Value::Float(1.0)))
        );
        // Written in the schema's order, typed and carried keys interleaved as there, whatever
        // the order read; a round trip is the identity.
        let written = toml::to_string(&s).expect("writes");
        let order: Vec<&str> =
            written.lines().filter_map(|l| l.split(" = ").next()).collect::<Vec<_>>();
        assert_eq!(order, names);
        let shuffled: String = written
            .lines()
            .rev()
            .map(|l| match l.split_once(" = ") {
                Some(("distance", _)) => "distance = false\n".to_string(),
                Some(("discount", _)) => "discount = 0.9\n".to_string(),
                Some(("contact_threshold", _)) => "contact_threshold = 2\n".to_string(),
                _ => format!("{l}\n"),
            })
            .collect();
        let read: SafetyConfig = toml::from_str(&shuffled).expect("parses");
        assert_eq!(carried_names(&read), carried);
        assert_eq!(read.get("distance"), Some(&Value::Bool(false)));
        assert_eq!(read.discount, 0.9);
        assert_eq!(read.get("contact_threshold"), Some(&Value::Float(2.0)));
        let text = toml::to_string(&read).expect("writes");
        let want = written
            .replace("distance = true", "distance = false")
            .replace("discount = 0.99", "discount = 0.9")
            .replace("contact_threshold = 1.0", "contact_threshold = 2.0");
        assert_eq!(text, want);
        assert_eq!(toml::from_str::<SafetyConfig>(&text).expect("reads"), read);
        let json = serde_json::to_string(&read).expect("json");
        assert!(
            json.contains(r#""distance":false,"#)
                && json.contains(r#""discount":0.9,"d_nom":0.35,"contact_threshold":2.0}"#),
            "{json}"
        );
        assert_eq!(serde_json::from_str::<SafetyConfig>(&json).expect("reads"), read);
        // An unknown, a missing, a repeated or a mistyped key is serde's error, as the derive
        // gave.
        let e = toml::from_str::<SafetyConfig>("wind = true").expect_err("unknown");
        let expected: Vec<String> = names.iter().map(|n| format!("`{n}`")).collect();
        let msg = format!("unknown field `wind`, expected one of {}", expected.join(", "));
        assert!(e.to_string().contains(&msg), "{e}");
        for key in ["distance", "discount"] {
            let lacking: String =
                text.lines().filter(|l| !l.starts_with(key)).map(|l| format!("{l}\n")).collect();
            let e = toml::from_str::<SafetyConfig>(&lacking).expect_err("missing");
            assert!(e.to_string().contains(&format!("missing field `{key}`")), "{e}");
        }
        let e =
            toml::from_str::<SafetyConfig>(&format!("{text}discount = 0.8\n")).expect_err("twice");
        assert!(e.to_string().contains("duplicate key"), "{e}");
        let typed = |toml: &str| {
            let tree: toml::Value = toml::from_str(toml).expect("toml");
            serde_path_to_error::deserialize::<_, SafetyConfig>(tree)
                .map_err(|e| format!("`{}`: {}", e.path(), e.inner()))
        };
        let e =
            typed(&text.replace("orientation = true", "orientation = \"yes\"")).expect_err("str");
        assert!(
            e.starts_with("`orientation`: invalid type: string \"yes\", expected a boolean"),
            "{e}"
        );
        let e = typed(&text.replace("d_nom = 0.35", "d_nom = true")).expect_err("bool");
        assert!(e.starts_with("`d_nom`: invalid type: boolean `true`, expected f64"), "{e}");
        let e = typed(&text.replace("discount = 0.9", "discount = true")).expect_err("bool");
        assert!(e.starts_with("`discount`: invalid type: boolean `true`, expected f64"), "{e}");
        // Through the whole config: the key's full path, bad input.
        let msg = err_text(Config::from_toml_str("[env.safety]\ncontact = 1\n"));
        assert!(
            msg.contains(
                "config key `env.safety.contact`: invalid type: integer `1`, expected a boolean"
            ),
            "{msg}"
        );
        let msg = err_text(Config::from_toml_str("[env.safety]\nwind = true\n"));
        assert!(msg.contains("unknown config key `env.safety.wind`"), "{msg}");
        // As the derive did, the section may also be an array of its values in order.
        let msg = err_text(Config::from_toml_str("[env]\nsafety = [true, false]\n"));
        let want =
            format!("invalid length 2, expected struct SafetyConfig with {} elements", names.len());
        assert!(msg.contains(&want), "{msg}");
        let values: Vec<&str> = text.lines().filter_map(|l| l.split(" = ").nth(1)).collect();
        let cfg = Config::from_toml_str(&format!("[env]\nsafety = [{}]\n", values.join(", ")))
            .expect("array");
        assert_eq!(cfg.env.safety, read);
        // A key of the section that the schema lacks has no field: typing the defaults names it.
        let mut extra = schema::DEFAULTS.clone();
        let safety = extra
            .get_mut("env")
            .and_then(|e| e.get_mut("safety"))
            .and_then(|t| t.as_table_mut())
            .expect("[env.safety]");
        safety.insert("weight".into(), toml::Value::Float(1.0));
        let e = serde_path_to_error::deserialize::<_, Config>(extra).expect_err("no field");
        assert_eq!(e.path().to_string(), "env.safety.weight");
        assert!(e.inner().to_string().contains("unknown field `weight`"), "{e}");
    }

    /// `[env.events]`: `replayable` is typed (psc reads it), the ranges are carried as their schema
    /// types and written as the derive of the typed struct wrote them.
    #[test]
    fn event_ranges_are_carried_as_their_schema_types() {
        use section::{SchemaSection as _, Value};
        let names = section_keys("env.events");
        let e = EventConfig::default();
        assert_eq!(e.replayable, ["friction", "base_mass", "base_com", "push"]);
        let carried: Vec<&str> = names.iter().copied().filter(|n| *n != "replayable").collect();
        assert_eq!(carried_names(&e), carried);
        assert_eq!(e.get("friction"), Some(&Value::FixedFloats(vec![0.5, 1.25])));
        assert_eq!(e.get("base_com"), Some(&Value::FixedFloats(vec![0.05, 0.05, 0.01])));
        assert_eq!(e.get("push_velocity"), Some(&Value::Float(0.5)));
        // Written as `EventConfig`'s derive wrote it (config.resolved.toml's section and the JSON
        // psc hands to Python; compared byte for byte with main's binary when the section became
        // carried): every key in the schema's order, arrays as the typed arrays were.
        let cfg = Config::from_toml_str("[env.events]\nfriction = [1, 2]\npush_velocity = 1\n")
            .expect("cfg");
        let toml = cfg.to_toml_string().expect("toml");
        let section = toml.split_once("[env.events]\n").expect("section").1;
        let section = section.split_once("\n[").expect("next section").0;
        let keys: Vec<&str> = section
            .lines()
            .filter(|l| !l.starts_with(' ') && !l.starts_with(']'))
            .filter_map(|l| l.split(" = ").next())
            .collect();
        assert_eq!(keys, names);
        for fragment in [
            "replayable = [\n    \"friction\",\n    \"base_mass\",\n    \"base_com\",\n    \"push\",\n]\n",
            "\nfriction = [\n    1.0,\n    2.0,\n]\n",
            "\nbase_com = [\n    0.05,\n    0.05,\n    0.01,\n]\n",
            "\npush_velocity = 1.0\n",
        ] {
            assert!(section.contains(fragment), "{fragment:?} in {section}");
        }
        let json = serde_json::to_string(&cfg.env.events).expect("json");
        assert!(
            json.starts_with(r#"{"replayable":["friction","base_mass","base_com","push"],"friction":[1.0,2.0],"base_mass":[-5.0,5.0],"base_com":[0.05,0.05,0.01],"#)
                && json.contains(r#","push_velocity":1.0"#),
            "{json}"
        );
        let at: Vec<usize> =
            names.iter().map(|n| json.find(&format!("\"{n}\":")).expect("a key")).collect();
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{json}: not in the schema's order");
        assert_eq!(serde_json::from_str::<EventConfig>(&json).expect("reads"), cfg.env.events);
        assert_eq!(Config::from_toml_str(&toml).expect("round trip"), cfg);
        // The errors of the typed fields the derive had.
        for (toml, want) in [
            (
                "[env.events]\nfriction = [1.0]\n",
                "config key `env.events.friction`: invalid length 1, expected an array of length 2",
            ),
            (
                "[env.events]\nbase_com = [0.1, 0.1, 0.1, 0.1]\n",
                "config key `env.events.base_com`: invalid length 4, expected fewer elements in array",
            ),
            (
                "[env.events]\npush_interval_s = [1, \"a\"]\n",
                "config key `env.events.push_interval_s[1]`: invalid type: string \"a\", expected f64",
            ),
            (
                "[env.events]\nreplayable = \"push\"\n",
                "config key `env.events.replayable`: invalid type: string \"push\", expected a sequence",
            ),
            (
                "[env]\nevents = 3\n",
                "config key `env.events`: invalid type: integer `3`, expected struct EventConfig",
            ),
        ] {
            let msg = err_text(Config::from_toml_str(toml));
            assert!(msg.contains(want), "{toml}: {msg}");
        }
        let msg = err_text(Config::from_toml_str("[env]\nevents = [[\"push\"], [1, 2]]\n"));
        let want = format!(
            "config key `env.events`: invalid length 2, expected struct EventConfig with {} elements",
            names.len()
        );
        assert!(msg.contains(&want), "{msg}");
    }

    /// A typed field of another type than its key's kind, or one the schema lacks, is named when
    /// the section is typed (as the defaults are, once).
    #[test]
    fn a_typed_field_is_its_keys_kind_and_in_the_schema() {
        schema_section! {
            pub struct Mistyped("env.safety") {
                pub discount: bool,
            }
        }
        schema_section! {
            pub struct Lacking("env.safety") {
                pub gamma: f64,
            }
        }
        let defaults = schema::lookup(&schema::DEFAULTS, "env.safety").expect("[env.safety]");
        let e = Mistyped::deserialize(defaults.clone()).expect_err("mistyped");
        assert!(e.to_string().contains("env.safety.discount: the typed field is not"), "{e}");
        let e = Lacking::deserialize(defaults.clone()).expect_err("lacking");
        assert!(e.to_string().contains("missing field `gamma`"), "{e}");
    }

    #[test]
    fn defaults_equal_anymal_d_rough_toml() {
        let cfg = Config::load(&repo_file("configs/anymal_d_rough.toml"), &[]).expect("load");
        assert_eq!(cfg, Config::default());
    }

    #[test]
    fn anymal_d_rough_lists_every_key() {
        // The paper config is the schema: every key of the default tree appears in it.
        let text =
            crate::files::read_to_string(repo_file("configs/anymal_d_rough.toml")).expect("read");
        let file: toml::Value = toml::Value::Table(toml::from_str(&text).expect("toml"));
        fn walk(schema: &toml::Value, file: &toml::Value, prefix: &str) {
            if let (Some(s), Some(f)) = (schema.as_table(), file.as_table()) {
                for (k, v) in s {
                    let path = format!("{prefix}{k}");
                    let sub =
                        f.get(k).unwrap_or_else(|| panic!("anymal_d_rough.toml lacks {path}"));
                    walk(v, sub, &format!("{path}."));
                }
            }
        }
        // A teacher's config has no [distill] section: the default tree leaves it out.
        walk(&toml::Value::try_from(Config::default()).expect("tree"), &file, "");
    }

    #[test]
    fn distill_toml_lists_every_distill_key_at_its_default() {
        let text = crate::files::read_to_string(repo_file("configs/distill.toml")).expect("read");
        let file: toml::Table = toml::from_str(&text).expect("toml");
        let want = toml::Value::try_from(DistillConfig::default()).expect("tree");
        assert_eq!(file.get("distill"), Some(&want), "configs/distill.toml [distill] = defaults");
    }

    #[test]
    fn student_config_lays_the_file_over_the_teacher() {
        let dir = tempfile::tempdir().expect("tmp");
        let teacher = Config::from_toml_str("seed = 5\n[env]\nnum_envs = 8\nnoise_scale = 0.5\n")
            .expect("teacher")
            .to_toml_string()
            .expect("toml");
        let file = dir.path().join("d.toml");
        std::fs::write(&file, "[env]\nnum_envs = 4\n[distill]\nminibatches = 2\n").expect("write");
        let cfg = Config::load_over(&teacher, &file, &["distill.gru_size=8".into()]).expect("load");
        assert_eq!((cfg.seed, cfg.env.num_envs, cfg.env.noise_scale), (5, 4, 0.5));
        let d = cfg.distill.as_ref().expect("distill");
        assert_eq!((d.minibatches, d.gru_size, d.steps_per_env), (2, 8, 24));
        assert_eq!(cfg.steps_per_iteration(), 4 * 24);
        // The resolved student config round-trips, [distill] included.
        assert_eq!(Config::from_toml_str(&cfg.to_toml_string().expect("s")).expect("p"), cfg);
        // No [distill] in the file, an unknown distill key, a bad value: bad input.
        std::fs::write(&file, "[env]\nnum_envs = 4\n").expect("write");
        let e = Config::load_over(&teacher, &file, &[]).expect_err("no distill");
        assert!(format!("{e}").contains("no [distill] section"), "{e}");
        std::fs::write(&file, "[distill]\ngru_sise = 3\n").expect("write");
        let e = Config::load_over(&teacher, &file, &[]).expect_err("typo");
        assert!(format!("{e}").contains("distill.gru_size"), "{e}");
        std::fs::write(&file, "[distill]\nminibatches = 3\n").expect("write");
        let e = Config::load_over(&teacher, &file, &[]).expect_err("minibatches");
        assert!(format!("{e}").contains("distill.minibatches"), "{e}");
        std::fs::write(&file, "[distill]\nteacher_probe_every = 1\n").expect("write");
        let e = Config::load_over(&teacher, &file, &[]).expect_err("probe every env");
        assert!(format!("{e}").contains("distill.teacher_probe_every"), "{e}");
    }

    #[test]
    fn scan_noise_model_is_new_for_new_students_and_legacy_for_older_configs() {
        let dir = tempfile::tempdir().expect("tmp");
        let teacher = Config::default().to_toml_string().expect("toml");
        let file = dir.path().join("d.toml");
        // A new student whose file leaves the key out gets the current model...
        std::fs::write(&file, "[distill]\nminibatches = 2\n").expect("write");
        let cfg = Config::load_over(&teacher, &file, &[]).expect("load");
        let d = cfg.distill.as_ref().expect("distill");
        assert_eq!(d.scan_noise_model, "miki2022");
        assert_eq!(d, &DistillConfig { minibatches: 2, ..DistillConfig::default() });
        // ...and writes it into its resolved config, so reading that back keeps it.
        let resolved = cfg.to_toml_string().expect("s");
        assert!(resolved.contains("scan_noise_model = \"miki2022\""), "{resolved}");
        assert_eq!(Config::from_toml_str(&resolved).expect("p"), cfg);
        // A file or --set may choose the legacy model.
        let cfg = Config::load_over(&teacher, &file, &["distill.scan_noise_model=legacy".into()])
            .expect("set");
        assert_eq!(cfg.distill.expect("distill").scan_noise_model, "legacy");
        // A resolved config written before the key existed (psc resume / eval / info of an older
        // student) keeps the legacy model; nothing else about it changes.
        let old = resolved.replace("scan_noise_model = \"miki2022\"\n", "");
        assert_ne!(old, resolved);
        let back = Config::from_toml_str(&old).expect("old");
        let d = back.distill.as_ref().expect("distill");
        assert_eq!(d.scan_noise_model, "legacy");
        assert_eq!(
            d,
            &DistillConfig {
                minibatches: 2,
                scan_noise_model: "legacy".into(),
                ..DistillConfig::default()
            }
        );
    }

    #[test]
    fn scan_noise_keys_are_range_checked() {
        let problems = |d: &DistillConfig| {
            let mut cfg = Config::default();
            cfg.env.num_envs = 8;
            cfg.distill = Some(d.clone());
            super::schema::problems(&cfg)
        };
        let ok = DistillConfig::default();
        assert!(problems(&ok).is_empty(), "{:?}", problems(&ok));
        let bad = |d: DistillConfig, key: &str| {
            let p = problems(&d);
            assert!(p.iter().any(|m| m.contains(key)), "{key}: {p:?}");
        };
        bad(DistillConfig { scan_noise_model: "miki".into(), ..ok.clone() }, "scan_noise_model");
        bad(DistillConfig { scan_mode_probs: vec![0.6, 0.3], ..ok.clone() }, "scan_mode_probs");
        bad(
            DistillConfig { scan_mode_probs: vec![0.6, 0.3, 0.2], ..ok.clone() },
            "scan_mode_probs",
        );
        bad(
            DistillConfig { scan_mode_probs: vec![1.2, -0.2, 0.0], ..ok.clone() },
            "scan_mode_probs",
        );
        bad(DistillConfig { scan_z_nominal: vec![0.1; 7], ..ok.clone() }, "scan_z_nominal");
        let mut z = ok.scan_z_offset.clone();
        z[0] = -0.1;
        bad(DistillConfig { scan_z_offset: z, ..ok.clone() }, "scan_z_offset");
        let mut z = ok.scan_z_noisy.clone();
        z[5] = 1.5;
        bad(DistillConfig { scan_z_noisy: z, ..ok.clone() }, "scan_z_noisy");
        let mut z = ok.scan_z_noisy.clone();
        z[3] = f64::NAN;
        bad(DistillConfig { scan_z_noisy: z, ..ok.clone() }, "scan_z_noisy");
    }

    #[test]
    fn quickstart_loads() {
        let cfg = Config::load(&repo_file("configs/quickstart.toml"), &[]).expect("load");
        assert_eq!(cfg.env.num_envs, 32);
        assert_eq!(cfg.env.terrain.num_levels, 3);
        assert_eq!(cfg.env.terrain.num_types, 6);
        assert_eq!(cfg.dims(), Dims { t: 6, l: 3, b: 3, e: 4, r: 8, p: 9 });
        // Keys the quickstart does not list keep the paper defaults.
        assert_eq!(cfg.ppo.learning_rate, 1.0e-3);
        assert_eq!(cfg.curriculum.method, Method::Psc);
    }

    #[test]
    fn unknown_key_names_full_dotted_path() {
        let msg = err_text(Config::from_toml_str("[env.terrain]\nnum_levelz = 3\n"));
        assert!(msg.contains("`env.terrain.num_levelz`"), "{msg}");
        assert!(msg.contains("did you mean `env.terrain.num_levels`"), "{msg}");
        let msg = err_text(Config::from_toml_str("[envv]\nnum_envs = 3\n"));
        assert!(msg.contains("`envv`"), "{msg}");
        let msg = err_text(Config::from_toml_str("zzzzzz = 1\n"));
        assert!(msg.contains("`zzzzzz`") && msg.contains("the top level has"), "{msg}");
    }

    #[test]
    fn wrong_type_names_key() {
        let msg = err_text(Config::from_toml_str("[env]\nnum_envs = \"many\"\n"));
        assert!(msg.contains("`env.num_envs`") && msg.contains("invalid type"), "{msg}");
        let msg = err_text(Config::from_toml_str("[curriculum]\nmethod = \"pcs\"\n"));
        assert!(msg.contains("`curriculum.method`") && msg.contains("pcs"), "{msg}");
        let msg = err_text(Config::from_toml_str("[env.commands]\nlin_vel_x = [1.0]\n"));
        assert!(msg.contains("env.commands.lin_vel_x"), "{msg}");
        let msg = err_text(Config::from_toml_str("env = 3\n"));
        assert!(msg.contains("`env`"), "{msg}");
    }

    #[test]
    fn physics_backend_is_validated() {
        assert_eq!(Config::default().env.physics, Physics::Jax);
        let ov = ["env.physics=warp".to_string()];
        let cfg = Config::from_toml_str_with_overrides("", &ov).expect("cfg");
        assert_eq!(cfg.env.physics, Physics::Warp);
        let msg = err_text(Config::from_toml_str("[env]\nphysics = \"cuda\"\n"));
        assert!(msg.contains("`env.physics`") && msg.contains("cuda"), "{msg}");
    }

    #[test]
    fn episode_log_format_is_validated() {
        assert_eq!(Config::default().run.episode_format(), EpisodeLogFormat::Jsonl);
        let ov = ["run.episode_log_format=jsonl.zst".to_string()];
        let cfg = Config::from_toml_str_with_overrides("", &ov).expect("cfg");
        assert_eq!(cfg.run.episode_format(), EpisodeLogFormat::JsonlZst);
        assert_eq!(cfg.run.episode_format().name(), "jsonl.zst");
        let msg = err_text(Config::from_toml_str("[run]\nepisode_log_format = \"jsonl.gz\"\n"));
        assert!(
            msg.contains("run.episode_log_format must be \"jsonl\" or \"jsonl.zst\"")
                && msg.contains("\"jsonl.gz\""),
            "{msg}"
        );
        for name in EpisodeLogFormat::NAMES {
            assert_eq!(EpisodeLogFormat::parse(name).map(|f| f.name()), Some(name));
        }
    }

    #[test]
    fn set_overrides() {
        let ov: Vec<String> = [
            "run.iterations=3",
            "seed=19",
            "curriculum.method=plr",
            "env.terrain.proportions=[1, 0, 0, 0, 0, 0]",
            "env.sim_dt=0.01",
            "runtime.cache_dir=/tmp/x y",
            "runtime.xla_flags=\"--a=b\"",
        ]
        .map(String::from)
        .to_vec();
        let cfg =
            Config::from_toml_str_with_overrides("[run]\niterations = 12\n", &ov).expect("cfg");
        assert_eq!(cfg.run.iterations, 3);
        assert_eq!(cfg.seed, 19);
        assert_eq!(cfg.curriculum.method, Method::Plr);
        assert_eq!(cfg.env.terrain.proportions, vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(cfg.env.sim_dt, 0.01);
        assert_eq!(cfg.runtime.cache_dir, "/tmp/x y");
        assert_eq!(cfg.runtime.xla_flags, "--a=b");
    }

    /// `--set` of a whole section merges its keys into the file's section (it used to replace
    /// the section, the file's other keys falling back to defaults without a word); anything but
    /// a table there, and text after a value, are bad input.
    #[test]
    fn set_of_a_section_merges_and_text_after_a_value_is_refused() {
        let file = "seed = 1\n[env.terrain]\nnum_levels = 3\nnum_types = 2\nmax_init_level = 1\n";
        let cfg =
            Config::from_toml_str_with_overrides(file, &["env.terrain={num_levels = 4}".into()])
                .expect("merged");
        let t = &cfg.env.terrain;
        assert_eq!(
            (t.num_levels, t.num_types, t.max_init_level),
            (4, 2, 1),
            "the file's keys stay"
        );
        let same = Config::from_toml_str_with_overrides(file, &["env.terrain.num_levels=4".into()])
            .expect("one key");
        assert_eq!(cfg.to_toml_string().expect("toml"), same.to_toml_string().expect("toml"));
        // An unknown key inside the table is named.
        let e = err_text(Config::from_toml_str_with_overrides(
            file,
            &["env.terrain={nope = 1}".into()],
        ));
        assert!(e.contains("env.terrain.nope"), "{e}");
        for (ov, says) in [
            ("env.terrain=3", "is a section"),
            ("seed=3 x", "more text after it"),
            ("run.iterations=3 4", "more text after it"),
            ("curriculum.method=\"psc\" lp", "more text after it"),
            ("env.terrain.proportions=[1, 0, 0, 0, 0, 0] x", "more text after it"),
            ("seed=3 # three", "more text after it"),
            ("runtime.cache_dir=true false", "more text after it"),
        ] {
            let r = Config::from_toml_str_with_overrides(file, &[ov.into()]);
            let e = r.as_ref().map(|_| ()).expect_err(ov);
            assert_eq!(crate::error::exit_code_for(e), crate::error::EXIT_BAD_INPUT, "{ov}");
            assert!(err_text(r).contains(says), "{ov}");
        }
        // Bare words and quoted strings stay strings; TOML values stay values.
        assert_eq!(parse_override_value("plr"), Ok(toml::Value::String("plr".into())));
        assert_eq!(parse_override_value("/tmp/x y"), Ok(toml::Value::String("/tmp/x y".into())));
        assert_eq!(parse_override_value("\"a b\""), Ok(toml::Value::String("a b".into())));
        assert_eq!(parse_override_value(" 3 "), Ok(toml::Value::Integer(3)));
    }

    #[test]
    fn set_on_missing_key_is_bad_input() {
        let bad = |ov: &str| err_text(Config::from_toml_str_with_overrides("", &[ov.to_string()]));
        let msg = bad("run.iteration=3");
        assert!(
            msg.contains("run.iteration") && msg.contains("did you mean `run.iterations`"),
            "{msg}"
        );
        let msg = bad("run.iterations.x=3");
        assert!(msg.contains("not a section"), "{msg}");
        let msg = bad("run.iterations");
        assert!(msg.contains("KEY=VALUE"), "{msg}");
        let msg = bad("run.iterations=many");
        assert!(msg.contains("`run.iterations`") && msg.contains("invalid type"), "{msg}");
    }

    #[test]
    fn validation_is_bad_input() {
        let msg = err_text(Config::from_toml_str("[env.events]\nreplayable = [\"wind\"]\n"));
        assert!(msg.contains("env.events.replayable: unknown entry \"wind\""), "{msg}");
        let msg = err_text(Config::from_toml_str("[run]\ncheckpoint_every = 0\n"));
        assert!(msg.contains("run.checkpoint_every"), "{msg}");
    }

    #[test]
    fn values_the_learner_cannot_use_are_refused_before_anything_runs() {
        for (toml, key) in [
            ("[ppo]\nlearning_rate = nan\n", "ppo.learning_rate"),
            ("[ppo]\nlearning_rate = inf\n", "ppo.learning_rate"),
            ("[ppo]\nlearning_rate = -1.0\n", "ppo.learning_rate"),
            ("[ppo]\ngamma = 5.0\n", "ppo.gamma"),
            ("[ppo]\nlr_min = 0.1\nlr_max = 0.01\n", "ppo.lr_min"),
            ("[ppo]\nhidden = []\n", "ppo.hidden"),
            ("[ppo]\nminibatches = 7\n", "rule `ppo_minibatches_divide`"),
            ("[safety_critic]\nhidden = []\n", "safety_critic.hidden"),
            ("[env.commands]\nlin_vel_x = [1.0, -1.0]\n", "env.commands.lin_vel_x"),
        ] {
            let msg = err_text(Config::from_toml_str(toml));
            assert!(msg.contains(key), "{toml}: {msg}");
        }
    }

    #[test]
    fn missing_file_is_bad_input() {
        let e = Config::load(Path::new("/nonexistent/psc.toml"), &[]).expect_err("missing");
        assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT);
        assert!(format!("{e}").contains("/nonexistent/psc.toml"));
    }

    #[test]
    fn a_run_config_without_the_newer_keys_keeps_the_old_behaviour() {
        // The shipped model predates env.terrain.stairs, env.commands.law, env.shank_colliders
        // and eval.pushes: loading it as a run fills in the values it was trained and evaluated with.
        let path = repo_file("models/psc_anymal_d_seed13_it3000/config.resolved.toml");
        let old = Config::load_run(&path, &[]).expect("load");
        assert_eq!(old.env.terrain.stairs, "legacy");
        assert_eq!(old.env.commands.law, "disc");
        assert_eq!(old.env.shank_colliders, "mid");
        assert!(old.eval.pushes);
        assert_eq!(old.env.kp, 80.0);
        assert_eq!(old.env.terrain.border_width, 20.0);
        // --set still wins, and a plain config file (not a run's) gets today's defaults.
        let off = Config::load_run(&path, &["eval.pushes=false".into()]).expect("load");
        assert!(!off.eval.pushes);
        let new = Config::load(&path, &[]).expect("load");
        assert_eq!(
            (new.env.terrain.stairs.as_str(), new.env.commands.law.as_str()),
            ("isaac", "square")
        );
        // A run written today lists every key, so nothing legacy applies to it.
        let today = Config::default().to_toml_string().expect("toml");
        assert_eq!(Config::from_run_toml_str(&today, &[]).expect("parse"), Config::default());
        // The new keys are range-checked.
        for bad in [
            "env.terrain.stairs=spiral",
            "env.commands.law=circle",
            "env.shank_colliders=none",
            "env.commands.lin_vel_x=[-1.0, 0.5]",
            "env.commands.standing_fraction=0.5",
        ] {
            let e = Config::from_toml_str_with_overrides("", &[bad.to_string()]).expect_err(bad);
            let key = bad.split('=').next().unwrap_or_default();
            assert!(format!("{e:#}").contains(key), "{bad}: {e:#}");
        }
    }

    #[test]
    fn resolved_toml_round_trips() {
        let ov = vec!["seed=61".to_string(), "curriculum.method=empirical_cvar".to_string()];
        let cfg = Config::load(&repo_file("configs/quickstart.toml"), &ov).expect("load");
        let text = cfg.to_toml_string().expect("toml");
        let back = Config::from_toml_str(&text).expect("reparse");
        assert_eq!(back, cfg);
        assert!(text.contains("method = \"empirical_cvar\""), "{text}");
        let json: serde_json::Value =
            serde_json::from_str(&cfg.to_json().expect("json")).expect("parse");
        assert_eq!(json["seed"], 61);
        assert_eq!(json["env"]["terrain"]["num_types"], 6);
        assert_eq!(json["runtime"]["platform"], "cpu");
    }

    #[test]
    fn event_specs_follow_replayable_order() {
        let cfg = Config::from_toml_str("[env.events]\nreplayable = [\"push\", \"friction\"]\n")
            .expect("cfg");
        let specs = cfg.event_specs();
        assert_eq!(specs.len(), 2);
        assert_eq!((specs[0].name.as_str(), specs[0].payload_size), ("push", 9));
        assert_eq!((specs[1].name.as_str(), specs[1].payload_size), ("friction", 1));
        assert_eq!(cfg.dims().e, 2);
        assert_eq!(cfg.dims().p, 9);
    }

    #[test]
    fn payload_length_follows_the_replayable_events() {
        // Without `push` the longest payload is base_com's 3: the env builds its tables with P = 3,
        // and a config that said 9 would be refused at start-up ("table sizes differ").
        let p = |events: &str| {
            Config::from_toml_str(&format!("[env.events]\nreplayable = {events}\n"))
                .expect("cfg")
                .dims()
                .p
        };
        assert_eq!(p(r#"["friction", "base_mass", "base_com"]"#), 3);
        assert_eq!(p(r#"["friction"]"#), 1);
        assert_eq!(p("[]"), 1);
        assert_eq!(p(r#"["push", "friction"]"#), 9);
    }

    /// docs/environment.md's "Replayable events" table is generated from the env's event table:
    /// `PSC_BLESS=1 cargo test … events_docs` rewrites it.
    #[test]
    fn events_docs_table_is_the_event_table() {
        crate::generated::check_generated(
            "docs/environment.md",
            Some((
                "<!-- event table: generated from jax_pipeline/jax_pipeline/env/event_payloads.json -->\n",
                "<!-- end of event table -->",
            )),
            &events_markdown_table(),
            "event table",
            "jax_pipeline/jax_pipeline/env/event_payloads.json",
            "events_docs",
        );
        // Every entry is documented, and the names are distinct.
        let mut names: Vec<&str> = EVENT_TYPES.iter().map(|e| e.name.as_str()).collect();
        for e in EVENT_TYPES.iter() {
            assert!(e.size > 0 && !e.payload.is_empty() && !e.fresh_draw.is_empty(), "{e:?}");
        }
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), EVENT_TYPES.len(), "event_payloads.json lists a name twice");
    }

    #[test]
    fn edit_distance_hand_cases() {
        assert_eq!(edit_distance("kitten", "sitting"), 3);
        assert_eq!(edit_distance("num_levels", "num_levelz"), 1);
        assert_eq!(edit_distance("", "abc"), 3);
    }
}
