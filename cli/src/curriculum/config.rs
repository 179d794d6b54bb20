//! The `[curriculum]` section of the run config and the six curriculum methods.
//!
//! Defaults are the paper's, written in the config schema (`jax_pipeline/jax_pipeline/
//! config_schema.toml`; `Default` comes from it, `crate::config`), docs/curriculum.md. A method is fully
//! described by two things (see [`Method::episode_score`] and `super::priority::Transform`):
//! which per-episode signal it buffers per context, and how the context priorities become the
//! table p_j^ctx(ℓ, b | τ). Everything else (support, staleness, coverage, event replay) is
//! shared bookkeeping.

use serde::{Deserialize, Serialize};

use super::priority::Transform;
use crate::error::bad_input;
use crate::types::EpisodeRecord;

/// Which curriculum decides the context table and the event-replay priorities.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum Method {
    /// Isaac Lab terrain progression only: graduates go to a uniformly random level; no replay.
    Baseline,
    /// Prioritized Level Replay: rank transform of mean |GAE| mixed with staleness.
    Plr,
    /// Learning progress (Li, Li & Hutter 2026): softmax of the signed change of episodic return.
    Lp,
    /// Predictive Safety Curricula: episode-mean CVaR readout of the safety critic (Eq. 7–10).
    #[default]
    Psc,
    /// Ablation: PSC with the critic's mean readout μ̂ instead of the CVaR readout.
    QcMean,
    /// Ablation: PSC with the empirical upper-tail mean of realized safety returns G_0^c.
    EmpiricalCvar,
}

impl Method {
    /// The config spelling (`curriculum.method`).
    pub fn name(self) -> &'static str {
        match self {
            Method::Baseline => "baseline",
            Method::Plr => "plr",
            Method::Lp => "lp",
            Method::Psc => "psc",
            Method::QcMean => "qc_mean",
            Method::EmpiricalCvar => "empirical_cvar",
        }
    }

    /// The per-episode value kept in the context's score buffer B_j(z) (Eq. 8):
    /// s̄_e with s = R̂_α^disc (PSC), s = μ̂ (QC-mean), the realized G_0^c (empirical CVaR),
    /// mean |GAE| (PLR; a student's action error in distillation, which has no value function),
    /// the undiscounted task return (LP's R_j); the Baseline buffers nothing.
    pub fn episode_score(self, record: &EpisodeRecord) -> Option<f32> {
        match self {
            Method::Baseline => None,
            Method::Plr => record.abs_gae.or(record.action_mse),
            Method::Lp => Some(record.ret),
            Method::Psc => Some(record.score_cvar),
            Method::QcMean => Some(record.score_mean),
            Method::EmpiricalCvar => Some(record.safety_return),
        }
    }

    /// The score attached to every event realization of the episode (Sec. 2.5). LP has no
    /// per-episode priority (its signal is a difference between stages), so it replays uniformly;
    /// the Baseline never replays. Every method is named (no `_` arm): a new one is a compile
    /// error here until its choice is written.
    pub fn event_score(self, record: &EpisodeRecord) -> Option<f32> {
        match self {
            Method::Baseline | Method::Lp => None,
            Method::Plr | Method::Psc | Method::QcMean | Method::EmpiricalCvar => {
                self.episode_score(record)
            }
        }
    }

    /// Whether the method uses the event-replay pathway at all (stores realizations and sets
    /// `evt_replay_prob`); every method is named, so a new one must choose.
    pub fn replays_events(self) -> bool {
        match self {
            Method::Baseline => false,
            Method::Plr | Method::Lp | Method::Psc | Method::QcMean | Method::EmpiricalCvar => true,
        }
    }

    /// How a context's buffered episode scores become its score (the `score` signal of
    /// [`super::priority::context_distribution`]).
    pub fn context_score(self) -> ContextScore {
        match self {
            Method::Baseline => ContextScore::None,
            Method::Psc | Method::QcMean | Method::Plr => ContextScore::BufferMean,
            Method::EmpiricalCvar => ContextScore::UpperTailMean,
            Method::Lp => ContextScore::Progress,
        }
    }
}

/// A method's context score from its buffer B_j(z) (Eq. 8).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ContextScore {
    /// No score (the Baseline: its table is uniform).
    None,
    /// The mean of the buffered episode scores (PSC, QC-mean, PLR).
    BufferMean,
    /// The mean of the buffer's upper α-tail (empirical CVaR).
    UpperTailMean,
    /// LP's stage-difference estimate (`super::progress`), not the buffer.
    Progress,
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The `[curriculum]` section of the run config; its `Default` is the schema's defaults
/// (`crate::config`'s `default_from_schema!`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurriculumConfig {
    /// The method: a [`Method`], spelled as the schema's `curriculum.method` values.
    pub method: Method,
    /// ε of Eq. 9: mass of the uniform distribution over the admissible support.
    pub epsilon: f64,
    /// λ_S, λ_a, λ_u of Eq. 10 (score, staleness, coverage).
    pub lambda_score: f64,
    pub lambda_staleness: f64,
    pub lambda_coverage: f64,
    /// N: episode scores kept per context (B_j(z) of Eq. 8).
    pub buffer_size: usize,
    /// PLR rank temperature β (h = rank^(−1/β)) and staleness mixing ρ.
    pub plr_beta: f64,
    pub plr_rho: f64,
    /// LP softmax temperature β (in units of episodic task return) and stage length.
    pub lp_beta: f64,
    pub lp_stage_iterations: u64,
    /// Realizations kept per (context, event) (R of the plan tables).
    pub event_buffer_size: usize,
    /// Probability that an event draw of a context-matched env reuses a buffered realization.
    pub event_replay_prob: f64,
    /// Replay events for every env from the first episode on (the first landing's behaviour);
    /// false (default): only envs that have graduated, where prioritized allocation applies.
    pub replay_before_graduation: bool,
}

impl CurriculumConfig {
    /// The method's transform of context signals into a distribution, with this config's
    /// temperatures and weights.
    pub fn transform(&self) -> Transform {
        match self.method {
            Method::Baseline => Transform::Uniform,
            Method::Plr => Transform::RankStaleness { beta: self.plr_beta, rho: self.plr_rho },
            Method::Lp => Transform::Softmax { beta: self.lp_beta },
            Method::Psc | Method::QcMean | Method::EmpiricalCvar => Transform::SafetyMixture {
                epsilon: self.epsilon,
                lambda_score: self.lambda_score,
                lambda_staleness: self.lambda_staleness,
                lambda_coverage: self.lambda_coverage,
            },
        }
    }
}

impl CurriculumConfig {
    /// Reject values the formulas cannot use: the `curriculum.*` entries of the config schema
    /// (`config_schema.toml`); the message names the key. (The rules joining keys are
    /// checked with the whole config, `Config::validate`.)
    pub fn validate(&self) -> anyhow::Result<()> {
        let problems = crate::config::schema::section_problems("curriculum", self);
        if problems.is_empty() {
            Ok(())
        } else {
            Err(bad_input(format!("invalid curriculum config: {}", problems.join("; "))))
        }
    }
}

/// A curriculum state's config (`curriculum.json` of a checkpoint), every key it lacks at its
/// default (a checkpoint written before the key existed), as the run config's loader fills them.
pub(super) fn with_defaults<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<CurriculumConfig, D::Error> {
    let value = toml::Value::deserialize(d)?;
    crate::config::schema::section_with_defaults("curriculum", value)
        .map_err(serde::de::Error::custom)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_the_paper_config() -> anyhow::Result<()> {
        let text = crate::files::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../configs/anymal_d_rough.toml"
        ))?;
        let table: toml::Table = toml::from_str(&text)?;
        let section = table
            .get("curriculum")
            .ok_or_else(|| anyhow::anyhow!("no [curriculum] in the paper config"))?;
        let cfg: CurriculumConfig = section.clone().try_into()?;
        assert_eq!(cfg, CurriculumConfig::default());
        cfg.validate()
    }

    /// A `[curriculum]` table's text typed, the keys it leaves out at their defaults.
    fn section(text: &str) -> anyhow::Result<CurriculumConfig> {
        let value: toml::Value = toml::from_str(text)?;
        Ok(crate::config::schema::section_with_defaults("curriculum", value)?)
    }

    #[test]
    fn method_names_round_trip_and_unknown_keys_are_rejected() -> anyhow::Result<()> {
        for m in [
            Method::Baseline,
            Method::Plr,
            Method::Lp,
            Method::Psc,
            Method::QcMean,
            Method::EmpiricalCvar,
        ] {
            let cfg: CurriculumConfig = section(&format!("method = \"{m}\""))?;
            assert_eq!(cfg, CurriculumConfig { method: m, ..CurriculumConfig::default() });
        }
        assert!(section("methd = \"psc\"").is_err());
        assert!(section("method = \"qc-mean\"").is_err());
        Ok(())
    }

    #[test]
    fn invalid_values_name_their_key() {
        let cfg = CurriculumConfig { epsilon: 1.5, ..Default::default() };
        let err = cfg.validate().expect_err("epsilon 1.5 must be rejected");
        assert!(err.to_string().contains("curriculum.epsilon"), "{err}");
        assert_eq!(crate::error::exit_code_for(&err), crate::error::EXIT_BAD_INPUT);
        let cfg = CurriculumConfig { plr_beta: 0.0, ..Default::default() };
        assert!(cfg.validate().is_err());
        let cfg = CurriculumConfig { buffer_size: 0, ..Default::default() };
        assert!(cfg.validate().is_err());
    }
}
