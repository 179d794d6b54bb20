//! `eval/summary.json`, the evaluation summary (docs/evaluation.md §5), as one typed schema.
//!
//! The Python evaluator (`jax_pipeline/evaluation/protocol.py`) writes it, the fake backend
//! (`backend::fake_eval`) writes it, `psc eval` prints it and `psc report` reads it — all through
//! these structs. Unknown keys are errors, so a writer that adds, renames or nests a key is caught:
//! `docs/data/eval_example/summary.json` is the Python writer's output for scripted streams, and a
//! Rust test (here) and a pytest (`tests/test_eval_protocol.py`) both check against it.
//!
//! The conditions are data: their names, noise flags and occupancies come from the summary, in
//! the order the evaluator wrote them (clean before noise, `eval.occupancy` order).
//!
//! The critic diagnostics are data too: their names, report labels and the CSV columns are the
//! registry `jax_pipeline/jax_pipeline/evaluation/diagnostics.json` (compiled in), which the
//! Python evaluator reads as well. A [`Diagnostics`] object holds one [`Metric`] per registry
//! entry; `psc eval`'s table, the report's tables, `runs.csv` and the fake evaluation's CSVs
//! iterate the registry ([`diagnostics`], [`conditions_csv_columns`], [`diagnostics_csv_columns`]).

use std::collections::BTreeMap;
use std::fmt;
use std::sync::LazyLock;

use serde::de::{MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// `summary_version` of the schema these structs describe.
pub const SUMMARY_VERSION: u32 = 1;

/// The registry file's text.
pub const DIAGNOSTICS_JSON: &str =
    include_str!("../../jax_pipeline/jax_pipeline/evaluation/diagnostics.json");

/// One critic diagnostic of the registry.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiagnosticSpec {
    /// Its key in a diagnostics object and in `diagnostics.csv`'s `metric` column.
    pub name: String,
    /// Row name in `psc report`'s tables.
    pub label: String,
    /// Column head of `psc eval`'s table.
    pub short: String,
    /// Decimals `psc report` prints.
    pub decimals: usize,
    /// The lowest and highest value a defined metric can take (`None`: unbounded): Spearman's ρ in
    /// [−1, 1], an AUPRC gain (AP − prevalence) in [−1, 1], a lift ≥ 0.
    pub range: [Option<f64>; 2],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Registry {
    #[serde(rename = "_doc")]
    _doc: String,
    diagnostics: Vec<DiagnosticSpec>,
    conditions_csv: Vec<String>,
    diagnostics_csv: Vec<String>,
}

static REGISTRY: LazyLock<Registry> = LazyLock::new(|| {
    let r: Registry = serde_json::from_str(DIAGNOSTICS_JSON)
        .expect("jax_pipeline/evaluation/diagnostics.json is the registry's format");
    assert!(!r.diagnostics.is_empty(), "diagnostics.json lists no diagnostic");
    r
});

static NAMES: LazyLock<Vec<&'static str>> =
    LazyLock::new(|| REGISTRY.diagnostics.iter().map(|d| d.name.as_str()).collect());

/// The critic diagnostics, in report order (the registry's).
pub fn diagnostics() -> &'static [DiagnosticSpec] {
    &REGISTRY.diagnostics
}

/// Their names, in report order: the metric keys of a [`Diagnostics`] object.
pub fn diagnostic_names() -> &'static [&'static str] {
    &NAMES
}

/// The columns of `eval/conditions.csv`.
pub fn conditions_csv_columns() -> &'static [String] {
    &REGISTRY.conditions_csv
}

/// The columns of `eval/diagnostics.csv`.
pub fn diagnostics_csv_columns() -> &'static [String] {
    &REGISTRY.diagnostics_csv
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalSummary {
    pub summary_version: u32,
    /// `"fake"` for the test stand-in's summaries; absent for real evaluations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backend: Option<String>,
    /// `iter_NNNNNN`: what `psc report` keys on.
    pub checkpoint_id: String,
    pub checkpoint_manifest_sha256: Option<String>,
    pub checkpoint: CheckpointRef,
    pub config: ProtocolConfig,
    /// Condition name → result, in the evaluator's order.
    #[serde(with = "ordered")]
    pub conditions: Vec<(String, ConditionResult)>,
    /// Mean of `success_pct` over the conditions that have one.
    pub mean_success_pct: Option<f64>,
    /// Present when some condition is clean.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diagnostics: Option<PooledDiagnostics>,
    /// Wall time: `load` and one entry per condition.
    pub seconds: BTreeMap<String, f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointRef {
    pub id: String,
    pub dir: String,
    pub manifest_sha256: Option<String>,
    /// From the checkpoint's manifest, when it has them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iteration: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env_steps: Option<u64>,
}

/// What a reader needs to know the evaluation was the same across runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolConfig {
    pub seed: u64,
    pub method: String,
    pub eval: ProtocolEval,
    pub terrain: ProtocolTerrain,
    pub control_dt: f64,
    pub safety_discount: f64,
    pub safety_critic: ProtocolCritic,
    /// The contact solver the evaluation ran with (`psc eval` may change it: a policy trained in
    /// less converged physics can be scored in converged physics); absent in summaries written
    /// before it was recorded (their evaluations ran with the run's own `env.*_iterations`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solver: Option<ProtocolSolver>,
}

/// `env.solver_iterations` and `env.ls_iterations` of an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolSolver {
    pub iterations: u64,
    pub ls_iterations: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolEval {
    pub num_envs: u64,
    pub steps: u64,
    pub timeout_s: f64,
    pub seed: u64,
    pub noise_multiplier: f64,
    pub clean_noise_scale: f64,
    pub nominal_noise_scale: f64,
    pub occupancy: Vec<u32>,
    pub horizon: u64,
    pub commands: Vec<[f64; 3]>,
    /// `eval.pushes`; absent in summaries written before the key existed (their evaluations ran
    /// with pushes on).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pushes: Option<bool>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolTerrain {
    pub num_levels: u64,
    pub num_types: u64,
    pub seed: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolCritic {
    pub num_quantiles: u64,
    pub alpha: f64,
}

/// One evaluation condition (docs/evaluation.md §3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConditionResult {
    /// Observation noise doubled (a noise condition) or not (a clean one).
    pub noisy: bool,
    /// The occupancy exponent v.
    pub occupancy: u32,
    /// The `env.noise_scale` the policy observations were corrupted with.
    pub noise_scale: f64,
    pub num_envs: u64,
    pub steps: u64,
    pub level_counts: Vec<u64>,
    pub assignment_sha256: String,
    pub episodes: u64,
    pub successes: u64,
    pub failures: u64,
    /// `None` when no episode completed.
    pub success_pct: Option<f64>,
    pub failure_causes: BTreeMap<String, u64>,
    pub incomplete_at_cutoff: u64,
    pub mean_collisions: Option<f64>,
    pub mean_contacts: Option<f64>,
    pub mean_episode_steps: Option<f64>,
    pub mean_episode_s: Option<f64>,
    pub episodes_by_level: Vec<u64>,
    pub success_pct_by_level: Vec<Option<f64>>,
    /// Failures per level (absent in summaries written before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failures_by_level: Option<Vec<u64>>,
    /// The same episodes per sub-terrain kind (the terrain columns grouped by kind), in the
    /// generator's kind order; kinds without a column are left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub by_type: Option<Vec<TypeOutcome>>,
    /// The same episodes per evaluation command (`eval.commands` order).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub by_command: Option<Vec<CommandOutcome>>,
    /// Episodes that ended with the base beyond the tile grid (in the flat border), and how many
    /// of them were failures.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub off_tiles: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub off_tiles_failures: Option<u64>,
    /// The critic diagnostics of a clean condition; absent for noise conditions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diagnostics: Option<Diagnostics>,
    pub seconds: f64,
}

/// Episodes of one sub-terrain kind (`by_type`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TypeOutcome {
    /// `pyramid_stairs`, `pyramid_stairs_inv`, `boxes`, `random_rough`, `pyramid_slope`,
    /// `pyramid_slope_inv`.
    #[serde(rename = "type")]
    pub kind: String,
    /// Terrain columns of this kind.
    pub columns: u64,
    pub episodes: u64,
    pub successes: u64,
    pub failures: u64,
}

/// Episodes of one evaluation command (`by_command`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandOutcome {
    /// (v_x, v_y, ω_z).
    pub command: [f64; 3],
    pub episodes: u64,
    pub successes: u64,
    pub failures: u64,
}

impl ConditionResult {
    /// Clean = the critic diagnostics are computed over it: the policy saw no doubled noise.
    pub fn is_clean(&self) -> bool {
        !self.noisy
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PooledDiagnostics {
    /// The diagnostics over all clean conditions' states together (one value per seed).
    pub clean_pooled: Diagnostics,
    pub pooled_conditions: Vec<String>,
}

/// The critic diagnostics of one state table (docs/evaluation.md §4): one [`Metric`] per entry of
/// the registry ([`diagnostic_names`]: its keys, in its order, all required), and the state counts.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnostics {
    /// In registry order.
    metrics: Vec<Metric>,
    /// State counts; absent when the run has no safety critic.
    pub states: Option<u64>,
    pub valid_window_states: Option<u64>,
    pub complete_episode_states: Option<u64>,
}

/// The keys of a diagnostics object besides the metrics.
const COUNT_KEYS: [&str; 3] = ["states", "valid_window_states", "complete_episode_states"];

impl Diagnostics {
    /// The metric named `key` (one of [`diagnostic_names`]).
    pub fn metric(&self, key: &str) -> Option<&Metric> {
        diagnostic_names().iter().position(|n| *n == key).map(|i| &self.metrics[i])
    }

    /// The metric named `key`, to set it; `None` for a name the registry does not list.
    pub fn metric_mut(&mut self, key: &str) -> Option<&mut Metric> {
        diagnostic_names().iter().position(|n| *n == key).map(|i| &mut self.metrics[i])
    }

    /// Every metric undefined for the same reason.
    pub fn undefined(reason: &str) -> Diagnostics {
        let m = Metric { reason: Some(reason.to_string()), ..Metric::default() };
        Diagnostics {
            metrics: vec![m; diagnostic_names().len()],
            states: None,
            valid_window_states: None,
            complete_episode_states: None,
        }
    }

    fn counts_mut(&mut self) -> [&mut Option<u64>; 3] {
        [&mut self.states, &mut self.valid_window_states, &mut self.complete_episode_states]
    }
}

impl Serialize for Diagnostics {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let counts = [self.states, self.valid_window_states, self.complete_episode_states];
        let mut map = s.serialize_map(Some(
            self.metrics.len() + counts.iter().filter(|c| c.is_some()).count(),
        ))?;
        for (name, m) in diagnostic_names().iter().zip(&self.metrics) {
            map.serialize_entry(name, m)?;
        }
        for (key, c) in COUNT_KEYS.iter().zip(counts) {
            if let Some(c) = c {
                map.serialize_entry(key, &c)?;
            }
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for Diagnostics {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Diagnostics, D::Error> {
        struct Fields;
        impl<'de> Visitor<'de> for Fields {
            type Value = Diagnostics;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a diagnostics object")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Diagnostics, A::Error> {
                use serde::de::Error;
                let names = diagnostic_names();
                let mut metrics: Vec<Option<Metric>> = vec![None; names.len()];
                let mut out = Diagnostics::undefined("");
                let mut seen_counts = [false; 3];
                while let Some(key) = m.next_key::<String>()? {
                    if let Some(i) = names.iter().position(|n| *n == key) {
                        if metrics[i].is_some() {
                            return Err(A::Error::duplicate_field(names[i]));
                        }
                        metrics[i] = Some(m.next_value()?);
                    } else if let Some(i) = COUNT_KEYS.iter().position(|n| *n == key) {
                        if seen_counts[i] {
                            return Err(A::Error::duplicate_field(COUNT_KEYS[i]));
                        }
                        seen_counts[i] = true;
                        *out.counts_mut()[i] = m.next_value()?;
                    } else {
                        let mut all: Vec<&'static str> = names.to_vec();
                        all.extend(COUNT_KEYS);
                        return Err(A::Error::custom(format!(
                            "unknown field `{key}`, expected one of `{}`",
                            all.join("`, `")
                        )));
                    }
                }
                for (i, m) in metrics.into_iter().enumerate() {
                    out.metrics[i] = m.ok_or_else(|| A::Error::missing_field(names[i]))?;
                }
                Ok(out)
            }
        }
        d.deserialize_map(Fields)
    }
}

/// One diagnostic: `value` is `null` when undefined, and then `reason` says why.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Metric {
    pub value: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub auprc: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub top_k: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub top_positives: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub positives: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prevalence: Option<f64>,
}

impl Metric {
    pub fn value(x: f64) -> Metric {
        Metric { value: Some(x), ..Metric::default() }
    }
}

/// The [`ProtocolConfig`] an evaluation of `cfg` records (the fake evaluation writes it; `psc
/// report` compares a summary's with its run's).
pub fn protocol_config(cfg: &crate::config::Config) -> ProtocolConfig {
    let ev = &cfg.eval;
    ProtocolConfig {
        seed: cfg.seed,
        method: cfg.curriculum.method.name().to_string(),
        eval: ProtocolEval {
            num_envs: ev.num_envs as u64,
            steps: ev.steps,
            timeout_s: ev.timeout_s,
            seed: ev.seed,
            noise_multiplier: ev.noise_multiplier,
            clean_noise_scale: ev.clean_noise_scale,
            nominal_noise_scale: cfg.env.noise_scale,
            occupancy: ev.occupancy.clone(),
            horizon: ev.horizon,
            commands: ev.commands.clone(),
            pushes: Some(ev.pushes),
        },
        terrain: ProtocolTerrain {
            num_levels: cfg.env.terrain.num_levels as u64,
            num_types: cfg.env.terrain.num_types as u64,
            seed: cfg.env.terrain.seed,
        },
        control_dt: cfg.env.sim_dt * f64::from(cfg.env.decimation),
        safety_discount: cfg.env.safety.discount,
        safety_critic: ProtocolCritic {
            num_quantiles: u64::from(cfg.safety_critic.num_quantiles),
            alpha: cfg.safety_critic.alpha,
        },
        solver: Some(ProtocolSolver {
            iterations: u64::from(cfg.env.solver_iterations),
            ls_iterations: u64::from(cfg.env.ls_iterations),
        }),
    }
}

impl EvalSummary {
    /// Parse and check a summary: the schema, its version, and that the pooled conditions are
    /// conditions of the summary.
    pub fn from_json_str(text: &str) -> anyhow::Result<EvalSummary> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let s: EvalSummary = serde_path_to_error::deserialize(de)
            .map_err(|e| anyhow::anyhow!("not the summary schema (docs/evaluation.md §5): {e}"))?;
        if s.summary_version != SUMMARY_VERSION {
            anyhow::bail!(
                "summary_version {} (this psc reads version {SUMMARY_VERSION})",
                s.summary_version
            );
        }
        if let Some(d) = &s.diagnostics
            && let Some(bad) = d.pooled_conditions.iter().find(|c| s.condition(c).is_none())
        {
            anyhow::bail!("diagnostics.pooled_conditions names `{bad}`, which is not a condition");
        }
        Ok(s)
    }

    pub fn condition(&self, name: &str) -> Option<&ConditionResult> {
        self.conditions.iter().find(|(n, _)| n == name).map(|(_, c)| c)
    }

    /// The condition names, in the evaluator's order.
    pub fn condition_names(&self) -> Vec<&str> {
        self.conditions.iter().map(|(n, _)| n.as_str()).collect()
    }

    /// The PPO iteration of the evaluated checkpoint: the manifest's, else parsed from
    /// `checkpoint_id` (`iter_003000`, `…/iter_003000@…`, or a bare number).
    pub fn checkpoint_iteration(&self) -> Option<u64> {
        if let Some(it) = self.checkpoint.iteration {
            return Some(it);
        }
        let id = self.checkpoint_id.as_str();
        if let Ok(n) = id.parse() {
            return Some(n);
        }
        let rest = &id[id.find("iter_")? + 5..];
        let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
        digits.parse().ok()
    }
}

/// A JSON object whose key order is kept (a `Vec` of entries); a repeated key is an error.
mod ordered {
    use super::*;

    pub fn serialize<S: Serializer, V: Serialize>(
        entries: &[(String, V)],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(entries.len()))?;
        for (k, v) in entries {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }

    pub fn deserialize<'de, D: Deserializer<'de>, V: Deserialize<'de>>(
        d: D,
    ) -> Result<Vec<(String, V)>, D::Error> {
        struct Entries<V>(std::marker::PhantomData<V>);
        impl<'de, V: Deserialize<'de>> Visitor<'de> for Entries<V> {
            type Value = Vec<(String, V)>;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an object of conditions")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Self::Value, A::Error> {
                let mut out: Vec<(String, V)> = Vec::new();
                while let Some((k, v)) = m.next_entry::<String, V>()? {
                    if out.iter().any(|(seen, _)| *seen == k) {
                        return Err(serde::de::Error::custom(format!("`{k}` appears twice")));
                    }
                    out.push((k, v));
                }
                Ok(out)
            }
        }
        d.deserialize_map(Entries(std::marker::PhantomData))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::path::{Path, PathBuf};

    fn repo(rel: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
    }

    /// Numbers as f64 (a JSON number is a number: `1` and `1.0` are the same value).
    fn normalized(v: serde_json::Value) -> serde_json::Value {
        use serde_json::Value;
        match v {
            Value::Number(n) => serde_json::json!(n.as_f64().unwrap()),
            Value::Array(a) => Value::Array(a.into_iter().map(normalized).collect()),
            Value::Object(o) => {
                Value::Object(o.into_iter().map(|(k, v)| (k, normalized(v))).collect())
            }
            other => other,
        }
    }

    /// Every key of the file is a field of the structs and every field is written back: the
    /// structs are the schema, exactly.
    fn round_trips(path: &Path) -> EvalSummary {
        let text = crate::files::read_to_string(path).unwrap();
        let s =
            EvalSummary::from_json_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let back = serde_json::to_value(&s).unwrap();
        let original: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(normalized(back), normalized(original), "{}", path.display());
        s
    }

    #[test]
    fn the_golden_example_is_exactly_the_schema() {
        let s = round_trips(&repo("docs/data/eval_example/summary.json"));
        // The example covers what the structs must express: clean and noise conditions, defined
        // metrics with their counts, undefined ones with a reason, pooled diagnostics.
        assert!(s.conditions.iter().any(|(_, c)| c.noisy && c.diagnostics.is_none()));
        let pooled = &s.diagnostics.as_ref().unwrap().clean_pooled;
        assert!(pooled.metric("collision_top_decile_lift").unwrap().top_k.is_some());
        let undefined = s.conditions.iter().filter_map(|(_, c)| c.diagnostics.as_ref()).any(|d| {
            let m = d.metric("collision_auprc_gain").unwrap();
            m.value.is_none() && m.reason.is_some()
        });
        assert!(undefined, "the example has an undefined metric");
        // … and the breakdowns: per level, per sub-terrain kind, per command, off the tiles.
        for (name, c) in &s.conditions {
            let by_type = c.by_type.as_ref().unwrap_or_else(|| panic!("{name}: by_type"));
            let by_command = c.by_command.as_ref().unwrap_or_else(|| panic!("{name}: by_command"));
            assert_eq!(by_type.iter().map(|t| t.episodes).sum::<u64>(), c.episodes, "{name}");
            assert_eq!(by_command.iter().map(|t| t.failures).sum::<u64>(), c.failures, "{name}");
            assert_eq!(by_command.len(), s.config.eval.commands.len(), "{name}");
            assert_eq!(by_type.iter().map(|t| t.columns).sum::<u64>(), s.config.terrain.num_types);
            let fails = c.failures_by_level.as_ref().unwrap_or_else(|| panic!("{name}"));
            assert_eq!(fails.iter().sum::<u64>(), c.failures, "{name}");
            assert!(c.off_tiles_failures <= c.off_tiles && c.off_tiles.is_some(), "{name}");
        }
    }

    /// The registry is well formed, and a diagnostics object's metric keys are exactly its names,
    /// in its order (reading and writing both go through it: the golden example above, written by
    /// the Python evaluator from the same file, round-trips).
    #[test]
    fn diagnostics_are_the_registrys() {
        let names = diagnostic_names();
        let unique: std::collections::BTreeSet<&&str> = names.iter().collect();
        assert_eq!(unique.len(), names.len(), "a diagnostic listed twice");
        for d in diagnostics() {
            assert!(!d.label.is_empty() && !d.short.is_empty(), "{}", d.name);
            assert!(d.short.chars().count() <= 11, "{}: psc eval's columns are 11 wide", d.name);
        }
        let mut d = Diagnostics::undefined("x");
        d.states = Some(3);
        let text = serde_json::to_string(&d).unwrap();
        let positions: Vec<usize> =
            names.iter().map(|n| text.find(&format!("\"{n}\":")).unwrap()).collect();
        assert!(positions.windows(2).all(|w| w[0] < w[1]), "registry order: {text}");
        assert!(text.ends_with("\"states\":3}"), "{text}");
        assert_eq!(serde_json::from_str::<Diagnostics>(&text).unwrap(), d);
        // A missing metric is an error, naming it.
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v.as_object_mut().unwrap().remove(names[0]);
        let e = serde_json::from_value::<Diagnostics>(v).unwrap_err().to_string();
        assert!(e.contains(names[0]), "{e}");
        for cols in [conditions_csv_columns(), diagnostics_csv_columns()] {
            assert_eq!(cols[0], "condition");
        }
    }

    #[test]
    fn shipped_evaluations_parse() {
        for rel in [
            "models/psc_anymal_d_seed13_it3000/eval/summary.json",
            "models/psc_anymal_d_fixed_task_seed13_it3000/eval/summary.json",
            "docs/data/gpu_long_psc_seed13_eval/summary.json",
            "docs/data/gpu_long_psc_seed13_eval_it2158/summary.json",
        ] {
            let s = round_trips(&repo(rel));
            assert_eq!(s.condition_names().len(), 6, "{rel}");
            // The GPU evaluations of 2026-12-16 predate the breakdowns: still read, and written
            // back without them.
            if rel.starts_with("docs/data/") {
                assert!(
                    s.conditions.iter().all(|(_, c)| c.by_type.is_none() && c.off_tiles.is_none())
                );
            }
        }
    }

    #[test]
    fn other_schemas_are_rejected_with_the_path() {
        let text =
            crate::files::read_to_string(repo("docs/data/eval_example/summary.json")).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let clean = v["diagnostics"]["pooled_conditions"][0].as_str().unwrap().to_string();
        // The nested form (`spearman_mean_return`) is not the schema.
        let d = &mut v["conditions"][&clean]["diagnostics"];
        d["spearman_mean_return"] = d["spearman"].take();
        d.as_object_mut().unwrap().remove("spearman");
        let e = EvalSummary::from_json_str(&v.to_string()).unwrap_err().to_string();
        assert!(e.contains("spearman_mean_return") && e.contains(&clean), "{e}");
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["summary_version"] = serde_json::json!(2);
        let e = EvalSummary::from_json_str(&v.to_string()).unwrap_err().to_string();
        assert!(e.contains("summary_version 2"), "{e}");
    }

    #[test]
    fn condition_order_is_the_files() {
        let text =
            crate::files::read_to_string(repo("docs/data/eval_example/summary.json")).unwrap();
        let s = EvalSummary::from_json_str(&text).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let names = s.condition_names();
        // serde_json's map sorts keys; the file's order is clean first, then noise.
        let first_noise = names.iter().position(|n| s.condition(n).unwrap().noisy).unwrap();
        assert!(names[..first_noise].iter().all(|n| !s.condition(n).unwrap().noisy));
        assert!(names[first_noise..].iter().all(|n| s.condition(n).unwrap().noisy));
        assert_eq!(names.len(), v["conditions"].as_object().unwrap().len());
        let de = &mut serde_json::Deserializer::from_str(r#"{"b": 1, "a": 2}"#);
        assert_eq!(ordered::deserialize::<_, u32>(de).unwrap(), [("b".into(), 1), ("a".into(), 2)]);
        let de = &mut serde_json::Deserializer::from_str(r#"{"a": 1, "a": 2}"#);
        let e = ordered::deserialize::<_, u32>(de).unwrap_err().to_string();
        assert!(e.contains("`a` appears twice"), "{e}");
    }

    #[test]
    fn checkpoint_iteration_from_the_id() {
        let text =
            crate::files::read_to_string(repo("docs/data/eval_example/summary.json")).unwrap();
        let mut s = EvalSummary::from_json_str(&text).unwrap();
        s.checkpoint.iteration = None;
        s.checkpoint_id = "run-x/iter_000012@sha".into();
        assert_eq!(s.checkpoint_iteration(), Some(12));
        s.checkpoint_id = "40".into();
        assert_eq!(s.checkpoint_iteration(), Some(40));
    }
}
