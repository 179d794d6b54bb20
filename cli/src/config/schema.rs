//! The config schema as data (`jax_pipeline/jax_pipeline/config_schema.toml`, compiled in; it lives
//! in the Python package because the dataclass defaults of `config.py` are read from it too): every
//! key's type, unit, valid range or set, default and meaning, and the rules that join keys.
//! [`problems`] checks a resolved config against it (called by `Config::validate`, so by every
//! command that loads a config); [`DEFAULTS`] is every default, from which `Config::default` and
//! the loader's filling-in of the keys a file leaves out both come; [`explain`] is
//! `psc config --explain`; [`markdown_table`] is docs/config.md's table and [`paper_config`] is
//! configs/anymal_d_rough.toml.
//!
//! A range is written `[lo, hi]` / `(lo, hi]` / `[lo, inf)` …: brackets include the bound,
//! parentheses exclude it; NaN and ±inf never pass. List keys apply their range to every number.

use std::sync::LazyLock;

use serde::Deserialize;

use super::Config;

/// The schema file, from the repository root.
pub const SCHEMA_PATH: &str = "jax_pipeline/jax_pipeline/config_schema.toml";

/// The schema file's text (also read by tests of the docs and of Python's defaults).
pub const SCHEMA_TOML: &str = include_str!("../../../jax_pipeline/jax_pipeline/config_schema.toml");

/// The parsed schema.
pub static SCHEMA: LazyLock<Schema> = LazyLock::new(|| {
    // The file is part of the binary and tested (`schema_parses`); a broken one cannot ship.
    #[allow(clippy::expect_used)]
    Schema::parse(SCHEMA_TOML)
        .expect("jax_pipeline/jax_pipeline/config_schema.toml is a valid schema")
});

/// Every key's default as a value tree, `[distill]` included ([`Schema::defaults_tree`]): the one
/// place a default is read from. Sections are tables, everything else is a leaf key.
pub static DEFAULTS: LazyLock<toml::Value> = LazyLock::new(|| SCHEMA.defaults_tree());

/// Give every key `tree` lacks its default from `defaults` (the same place of [`DEFAULTS`]); keys
/// `tree` has are kept, and so is a value where a section belongs (the typing pass reports it).
pub fn fill_defaults(tree: &mut toml::Value, defaults: &toml::Value) {
    let (Some(table), Some(defaults)) = (tree.as_table_mut(), defaults.as_table()) else {
        return;
    };
    for (key, default) in defaults {
        match table.get_mut(key) {
            Some(sub) => fill_defaults(sub, default),
            None => {
                table.insert(key.clone(), default.clone());
            }
        }
    }
}

/// One section's typed value from a tree that may lack keys (a `[curriculum]` kept in a checkpoint
/// from before a key existed): every key it lacks gets its default first ([`fill_defaults`]).
pub fn section_with_defaults<T: serde::de::DeserializeOwned>(
    section: &str,
    mut value: toml::Value,
) -> Result<T, toml::de::Error> {
    if let Some(defaults) = lookup(&DEFAULTS, section) {
        fill_defaults(&mut value, defaults);
    }
    value.try_into()
}

/// A whole config's value tree with every key it lacks filled in ([`fill_defaults`]), but for an
/// optional section (`[distill]`) it does not have.
pub fn fill_config_defaults(tree: &mut toml::Value) {
    let mut defaults = DEFAULTS.clone();
    if let (Some(d), Some(t)) = (defaults.as_table_mut(), tree.as_table()) {
        for section in &SCHEMA.optional_sections {
            if !t.contains_key(section) {
                d.remove(section);
            }
        }
    }
    fill_defaults(tree, &defaults);
}

/// The whole schema.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schema {
    /// Sections a config may leave out (`distill`): their keys are checked only when present.
    pub optional_sections: Vec<String>,
    #[serde(rename = "key")]
    pub keys: Vec<KeySpec>,
    #[serde(rename = "rule")]
    pub rules: Vec<RuleSpec>,
}

/// One config key.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeySpec {
    /// Dotted name, as `--set` spells it.
    pub name: String,
    /// `bool`, `int`, `float`, `string`, `enum`, `int[]`, `float[]`, `float[N]`, `string[]`,
    /// `float[3][]`.
    #[serde(rename = "type")]
    pub ty: String,
    pub default: toml::Value,
    /// Numbers (every number of a list): the valid interval.
    #[serde(default, deserialize_with = "range_opt")]
    pub range: Option<Range>,
    /// `enum` and `string[]`: the valid spellings.
    #[serde(default)]
    pub values: Vec<String>,
    /// Instead of `values`: the file whose names are the valid spellings, so that they are written
    /// once (`"env/event_payloads.json"`: the env's event table, [`super::EVENT_PAYLOAD_SIZES`]).
    #[serde(default)]
    pub values_from: Option<String>,
    /// Lists: exact length.
    #[serde(default)]
    pub len: Option<usize>,
    /// Lists: least length.
    #[serde(default)]
    pub min_len: Option<usize>,
    /// Lists: nondecreasing (`[lo, hi]` with lo ≤ hi).
    #[serde(default)]
    pub ordered: bool,
    /// Lists: no entry twice.
    #[serde(default)]
    pub distinct: bool,
    pub unit: String,
    pub doc: String,
    /// The value that keeps the behaviour of configs written before the key existed. A key of a
    /// required section: filled into a run's `config.resolved.toml` that lacks it
    /// ([`legacy_values`]`(false)`, `Config::load_run`: older runs resume, evaluate and play as they
    /// were trained). A key of an optional section: filled into any config whose section is there
    /// without the key (`(true)`: a `[distill]` from before `scan_noise_model`).
    #[serde(default)]
    pub legacy: Option<toml::Value>,
}

/// A rule joining several keys; its check is [`check_rule`] under the same id.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuleSpec {
    pub id: String,
    pub keys: Vec<String>,
    pub text: String,
}

/// An interval of valid numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub lo: f64,
    pub lo_closed: bool,
    pub hi: f64,
    pub hi_closed: bool,
}

impl Range {
    /// Parse `[lo, hi]`, `(lo, hi)`, `[lo, inf)` …
    pub fn parse(text: &str) -> Result<Range, String> {
        let t = text.trim();
        let bad = || format!("range {text:?}: expected e.g. \"[0, 1]\" or \"(0, inf)\"");
        let lo_closed = match t.chars().next() {
            Some('[') => true,
            Some('(') => false,
            _ => return Err(bad()),
        };
        let hi_closed = match t.chars().last() {
            Some(']') => true,
            Some(')') => false,
            _ => return Err(bad()),
        };
        let inner = &t[1..t.len() - 1];
        let (lo, hi) = inner.split_once(',').ok_or_else(bad)?;
        let lo: f64 = lo.trim().parse().map_err(|_| bad())?;
        let hi: f64 = hi.trim().parse().map_err(|_| bad())?;
        if lo.is_nan() || hi.is_nan() || lo > hi {
            return Err(bad());
        }
        if (lo.is_infinite() && lo_closed) || (hi.is_infinite() && hi_closed) {
            return Err(format!("range {text:?}: an infinite bound is open"));
        }
        Ok(Range { lo, lo_closed, hi, hi_closed })
    }

    /// Whether `x` lies in the interval (never NaN or ±inf).
    pub fn contains(&self, x: f64) -> bool {
        x.is_finite()
            && (if self.lo_closed { x >= self.lo } else { x > self.lo })
            && (if self.hi_closed { x <= self.hi } else { x < self.hi })
    }
}

impl std::fmt::Display for Range {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let num = |x: f64| {
            if x == f64::INFINITY {
                "∞".to_string()
            } else if x == f64::NEG_INFINITY {
                "−∞".to_string()
            } else {
                format!("{x}")
            }
        };
        write!(
            f,
            "{}{}, {}{}",
            if self.lo_closed { '[' } else { '(' },
            num(self.lo),
            num(self.hi),
            if self.hi_closed { ']' } else { ')' }
        )
    }
}

fn range_opt<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<Range>, D::Error> {
    let text = Option::<String>::deserialize(d)?;
    text.map(|t| Range::parse(&t).map_err(serde::de::Error::custom)).transpose()
}

impl Schema {
    /// Parse a schema file and check that it is coherent (every rule has a check, ranges parse,
    /// every default passes its own key's checks).
    pub fn parse(text: &str) -> Result<Schema, String> {
        let mut schema: Schema = toml::from_str(text).map_err(|e| format!("{SCHEMA_PATH}: {e}"))?;
        for k in &mut schema.keys {
            let Some(source) = &k.values_from else { continue };
            if !k.values.is_empty() {
                return Err(format!("{SCHEMA_PATH}: {} has both values and values_from", k.name));
            }
            k.values = match source.as_str() {
                "env/event_payloads.json" => {
                    super::EVENT_PAYLOAD_SIZES.iter().map(|(n, _)| n.clone()).collect()
                }
                other => {
                    return Err(format!(
                        "{SCHEMA_PATH}: {}: values_from {other:?} is not a known table \
                         (\"env/event_payloads.json\")",
                        k.name
                    ));
                }
            };
        }
        let mut seen = std::collections::BTreeSet::new();
        for k in &schema.keys {
            if !seen.insert(k.name.as_str()) {
                return Err(format!("{SCHEMA_PATH}: key {} listed twice", k.name));
            }
            if let Some(p) = key_problem(k, &k.default) {
                return Err(format!(
                    "{SCHEMA_PATH}: the default of {} fails its own check: {p}",
                    k.name
                ));
            }
            if let Some(p) = k.legacy.as_ref().and_then(|v| key_problem(k, v)) {
                return Err(format!(
                    "{SCHEMA_PATH}: the legacy value of {} fails its own check: {p}",
                    k.name
                ));
            }
        }
        for r in &schema.rules {
            if !RULE_IDS.contains(&r.id.as_str()) {
                return Err(format!("{SCHEMA_PATH}: rule {} has no check in schema.rs", r.id));
            }
            for key in &r.keys {
                if schema.key(key).is_none() {
                    return Err(format!("{SCHEMA_PATH}: rule {} names unknown key {key}", r.id));
                }
            }
        }
        for id in RULE_IDS {
            if !schema.rules.iter().any(|r| r.id == *id) {
                return Err(format!(
                    "schema.rs checks rule {id}, which {SCHEMA_PATH} does not list"
                ));
            }
        }
        Ok(schema)
    }

    /// The entry of a dotted key.
    pub fn key(&self, name: &str) -> Option<&KeySpec> {
        self.keys.iter().find(|k| k.name == name)
    }

    /// The default config as a value tree (every key, `[distill]` included).
    pub fn defaults_tree(&self) -> toml::Value {
        let mut root = toml::Table::new();
        for k in &self.keys {
            let parts: Vec<&str> = k.name.split('.').collect();
            let mut table = &mut root;
            for part in &parts[..parts.len() - 1] {
                let entry = table
                    .entry((*part).to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                let toml::Value::Table(t) = entry else { unreachable!("sections are tables") };
                table = t;
            }
            table.insert(parts[parts.len() - 1].to_string(), k.default.clone());
        }
        toml::Value::Table(root)
    }
}

/// The `(key, legacy value)` of every schema key that has one ([`KeySpec::legacy`]), of the
/// optional sections (`optional_sections`: `true`) or of the others (`false`), in schema order.
pub fn legacy_values(optional_sections: bool) -> Vec<(&'static str, &'static toml::Value)> {
    let schema: &'static Schema = &SCHEMA;
    schema
        .keys
        .iter()
        .filter_map(|k| Some((k.name.as_str(), k.legacy.as_ref()?)))
        .filter(|(name, _)| {
            let section = name.split('.').next().unwrap_or("");
            schema.optional_sections.iter().any(|o| o == section) == optional_sections
        })
        .collect()
}

/// The value at a dotted path of a tree.
pub fn lookup<'a>(tree: &'a toml::Value, dotted: &str) -> Option<&'a toml::Value> {
    dotted.split('.').try_fold(tree, |node, part| node.as_table()?.get(part))
}

fn as_number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(x) => Some(*x),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

fn show(v: &toml::Value) -> String {
    match v {
        toml::Value::Float(x) if x.is_nan() => "nan".to_string(),
        toml::Value::Float(x) if x.is_infinite() => {
            if *x > 0.0 { "inf" } else { "-inf" }.to_string()
        }
        other => other.to_string(),
    }
}

fn quoted_list(values: &[String]) -> String {
    let q: Vec<String> = values.iter().map(|v| format!("{v:?}")).collect();
    match q.as_slice() {
        [a, b] => format!("{a} or {b}"),
        _ => format!("one of {}", q.join(", ")),
    }
}

/// What is wrong with `value` as the value of `spec` (None: nothing). Types are serde's job;
/// this checks what types cannot say.
pub fn key_problem(spec: &KeySpec, value: &toml::Value) -> Option<String> {
    let name = &spec.name;
    let range_text = spec.range.map(|r| r.to_string()).unwrap_or_default();
    let unit = if spec.unit.is_empty() { String::new() } else { format!(" {}", spec.unit) };
    let number_problem = |x: f64, at: &str| -> Option<String> {
        let r = spec.range?;
        if r.contains(x) {
            return None;
        }
        let what = if x.is_finite() { "" } else { "a finite number " };
        Some(format!(
            "{name}{at} = {} must be {what}in {range_text}{unit}",
            show(&toml::Value::Float(x))
        ))
    };
    match value {
        toml::Value::Integer(i) => number_problem(*i as f64, ""),
        toml::Value::Float(x) => number_problem(*x, ""),
        toml::Value::String(s) => (!spec.values.is_empty() && !spec.values.contains(s))
            .then(|| format!("{name} must be {} (got {s:?})", quoted_list(&spec.values))),
        toml::Value::Array(items) => {
            if let Some(n) = spec.len {
                if items.len() != n {
                    return Some(format!("{name} must have {n} entries (got {})", items.len()));
                }
            }
            if let Some(n) = spec.min_len {
                if items.len() < n {
                    return Some(format!("{name} must list at least {n} (got {})", items.len()));
                }
            }
            for (i, item) in items.iter().enumerate() {
                let at = format!("[{i}]");
                match item {
                    toml::Value::Array(inner) => {
                        for (j, x) in inner.iter().enumerate() {
                            if let Some(p) =
                                as_number(x).and_then(|x| number_problem(x, &format!("{at}[{j}]")))
                            {
                                return Some(p);
                            }
                        }
                    }
                    toml::Value::String(s)
                        if !spec.values.is_empty() && !spec.values.contains(s) =>
                    {
                        return Some(format!(
                            "{name}: unknown entry {s:?} (known: {})",
                            spec.values.join(", ")
                        ));
                    }
                    other => {
                        if let Some(p) = as_number(other).and_then(|x| number_problem(x, &at)) {
                            return Some(p);
                        }
                    }
                }
            }
            if spec.ordered {
                let nums: Vec<f64> = items.iter().filter_map(as_number).collect();
                if nums.windows(2).any(|w| w[0] > w[1]) {
                    let shown: Vec<String> = items.iter().map(show).collect();
                    return Some(format!(
                        "{name} must be [lo, hi] with lo ≤ hi (got [{}])",
                        shown.join(", ")
                    ));
                }
            }
            if spec.distinct {
                let mut seen = Vec::new();
                for item in items {
                    if seen.contains(&item) {
                        return Some(format!("{name}: {} listed twice", show(item)));
                    }
                    seen.push(item);
                }
            }
            None
        }
        _ => None,
    }
}

/// Every rule id [`check_rule`] implements; [`Schema::parse`] requires the same set in the file.
pub const RULE_IDS: &[&str] = &[
    "ppo_minibatches_divide",
    "lr_within_bounds",
    "episode_one_control_step",
    "resample_one_control_step",
    "eval_timeout_one_control_step",
    "cvar_tail_whole_quantile",
    "tile_one_cell",
    "init_level_exists",
    "proportions_positive_sum",
    "curriculum_weights_positive_sum",
    "eval_commands_trained",
    "distill_minibatches_divide",
    "distill_probe_leaves_students",
    "square_law_symmetric",
    "standing_in_bucket_zero",
    "scan_mode_probs_sum",
    "scan_outlier_probability",
];

/// Check rule `id` on a config whose keys passed their own checks: None if it holds, else the
/// values that break it.
pub fn check_rule(id: &str, cfg: &Config) -> Option<String> {
    let control_dt = cfg.env.sim_dt * f64::from(cfg.env.decimation);
    let at_least_one_step = |key: &str, v: f64| {
        (v < control_dt).then(|| format!("{key} = {v} s, one control step = {control_dt} s"))
    };
    match id {
        "ppo_minibatches_divide" => {
            let batch = cfg.env.num_envs as u64 * cfg.ppo.steps_per_env;
            let mb = u64::from(cfg.ppo.minibatches);
            (mb == 0 || batch % mb != 0).then(|| {
                format!("ppo.minibatches = {mb}, env.num_envs × ppo.steps_per_env = {batch}")
            })
        }
        "lr_within_bounds" => {
            let p = &cfg.ppo;
            (!(p.lr_min <= p.learning_rate && p.learning_rate <= p.lr_max))
                .then(|| format!("{} ≤ {} ≤ {} does not hold", p.lr_min, p.learning_rate, p.lr_max))
        }
        "episode_one_control_step" => {
            at_least_one_step("env.episode_length_s", cfg.env.episode_length_s)
        }
        "resample_one_control_step" => {
            at_least_one_step("env.commands.resample_s", cfg.env.commands.resample_s)
        }
        "eval_timeout_one_control_step" => at_least_one_step("eval.timeout_s", cfg.eval.timeout_s),
        "cvar_tail_whole_quantile" => {
            let sc = &cfg.safety_critic;
            // α·K is compared with a relative tolerance: α is a decimal literal (0.05·20 = 1).
            let tail = sc.alpha * f64::from(sc.num_quantiles);
            (tail < 1.0 - 1e-9)
                .then(|| format!("α·K = {} × {} = {tail}", sc.alpha, sc.num_quantiles))
        }
        "tile_one_cell" => {
            let t = &cfg.env.terrain;
            (t.tile_size < t.horizontal_scale).then(|| {
                format!(
                    "tile_size = {} m, horizontal_scale = {} m",
                    t.tile_size, t.horizontal_scale
                )
            })
        }
        "init_level_exists" => {
            let t = &cfg.env.terrain;
            (t.max_init_level >= t.num_levels).then(|| {
                format!("max_init_level = {}, num_levels = {}", t.max_init_level, t.num_levels)
            })
        }
        "proportions_positive_sum" => {
            let sum: f64 = cfg.env.terrain.proportions.iter().sum();
            (sum.is_nan() || sum <= 0.0).then(|| format!("sum = {sum}"))
        }
        "curriculum_weights_positive_sum" => {
            let c = &cfg.curriculum;
            let sum = c.lambda_score + c.lambda_staleness + c.lambda_coverage;
            (sum.is_nan() || sum <= 0.0).then(|| format!("sum = {sum}"))
        }
        "eval_commands_trained" => {
            let c = &cfg.env.commands;
            let inside = |x: f64, [lo, hi]: [f64; 2]| lo <= x && x <= hi;
            cfg.eval.commands.iter().enumerate().find_map(|(i, cmd)| {
                let ok = inside(cmd[0], c.lin_vel_x)
                    && inside(cmd[1], c.lin_vel_y)
                    && inside(cmd[2], c.ang_vel_z);
                (!ok).then(|| {
                    format!(
                        "eval.commands[{i}] = [{}, {}, {}], trained on {:?} × {:?} × {:?}",
                        cmd[0], cmd[1], cmd[2], c.lin_vel_x, c.lin_vel_y, c.ang_vel_z
                    )
                })
            })
        }
        "distill_minibatches_divide" => cfg.distill.as_ref().and_then(|d| {
            let mb = d.minibatches as usize;
            (mb == 0 || cfg.env.num_envs % mb != 0)
                .then(|| format!("distill.minibatches = {mb}, env.num_envs = {}", cfg.env.num_envs))
        }),
        "distill_probe_leaves_students" => cfg.distill.as_ref().and_then(|d| {
            (d.teacher_probe_every == 1).then(|| "teacher_probe_every = 1".to_string())
        }),
        "square_law_symmetric" => {
            let c = &cfg.env.commands;
            let symmetric = |r: [f64; 2]| r[1] > 0.0 && r[0] == -r[1];
            (c.law == "square" && !(symmetric(c.lin_vel_x) && symmetric(c.lin_vel_y)))
                .then(|| format!("lin_vel_x = {:?}, lin_vel_y = {:?}", c.lin_vel_x, c.lin_vel_y))
        }
        "standing_in_bucket_zero" => {
            let c = &cfg.env.commands;
            (c.standing_fraction >= 1.0 || c.standing_fraction * c.num_buckets as f64 > 1.0).then(
                || {
                    format!(
                        "standing_fraction = {}, num_buckets = {}",
                        c.standing_fraction, c.num_buckets
                    )
                },
            )
        }
        "scan_mode_probs_sum" => cfg.distill.as_ref().and_then(|d| {
            let sum: f64 = d.scan_mode_probs.iter().sum();
            ((sum - 1.0).abs() > 1e-6).then(|| format!("sum = {sum}"))
        }),
        "scan_outlier_probability" => cfg.distill.as_ref().and_then(|d| {
            [
                ("scan_z_nominal", &d.scan_z_nominal),
                ("scan_z_offset", &d.scan_z_offset),
                ("scan_z_noisy", &d.scan_z_noisy),
            ]
            .into_iter()
            .find_map(|(name, z)| {
                z.get(5).filter(|&&p| p > 1.0).map(|p| format!("distill.{name}[5] = {p}"))
            })
        }),
        other => Some(format!("rule {other} has no check (a bug of psc)")),
    }
}

/// Every problem of a typed config: each key against its entry, then every rule whose keys all
/// passed (so no rule sees a NaN). Empty: the config is valid.
pub fn problems(cfg: &Config) -> Vec<String> {
    let tree = match toml::Value::try_from(cfg) {
        Ok(t) => t,
        Err(e) => return vec![format!("the config cannot be written as TOML: {e}")],
    };
    let schema = &*SCHEMA;
    let keyed = tree_problems(schema, &tree, "");
    let mut out: Vec<String> = keyed.iter().map(|(_, p)| p.clone()).collect();
    for rule in &schema.rules {
        if rule.keys.iter().any(|k| keyed.iter().any(|(bad, _)| bad == k)) {
            continue;
        }
        if let Some(detail) = check_rule(&rule.id, cfg) {
            out.push(format!("rule `{}` must hold: {}; here {detail}", rule.id, rule.text));
        }
    }
    out
}

/// Key problems (key, message) of the keys under `prefix` ("" = all) in `tree` (a config's
/// value tree, or one section's when `prefix` names it: see [`section_problems`]).
fn tree_problems(schema: &Schema, tree: &toml::Value, prefix: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for spec in &schema.keys {
        let Some(rel) = (if prefix.is_empty() {
            Some(spec.name.as_str())
        } else {
            spec.name.strip_prefix(prefix).and_then(|r| r.strip_prefix('.'))
        }) else {
            continue;
        };
        match lookup(tree, rel) {
            Some(v) => {
                out.extend(key_problem(spec, v).map(|p| (spec.name.clone(), p)));
            }
            None => {
                let section = spec.name.split('.').next().unwrap_or_default();
                let optional = schema.optional_sections.iter().any(|s| s == section)
                    && lookup(tree, section).is_none();
                if !optional && prefix.is_empty() {
                    let msg =
                        format!("{}: missing from the resolved config (a bug of psc)", spec.name);
                    out.push((spec.name.clone(), msg));
                }
            }
        }
    }
    out
}

/// Key problems of one section's typed value (e.g. `curriculum` for a `CurriculumConfig`).
pub fn section_problems<T: serde::Serialize>(section: &str, value: &T) -> Vec<String> {
    match toml::Value::try_from(value) {
        Ok(tree) => tree_problems(&SCHEMA, &tree, section).into_iter().map(|(_, p)| p).collect(),
        Err(e) => vec![format!("[{section}] cannot be written as TOML: {e}")],
    }
}

/// One key's entry as `psc config --explain KEY` prints it.
fn explain_key(k: &KeySpec) -> String {
    let mut lines = vec![format!("{}  ({})", k.name, k.ty)];
    lines.push(format!("  default  {}", show(&k.default)));
    if let Some(r) = k.range {
        let per = if k.ty.ends_with(']') { " (each number)" } else { "" };
        lines.push(format!("  range    {r}{per}"));
    }
    if !k.values.is_empty() {
        lines.push(format!("  values   {}", k.values.join(", ")));
    }
    let mut list = Vec::new();
    if let Some(n) = k.len {
        list.push(format!("{n} entries"));
    }
    if let Some(n) = k.min_len {
        list.push(format!("at least {n}"));
    }
    if k.ordered {
        list.push("lo ≤ hi".to_string());
    }
    if k.distinct {
        list.push("distinct".to_string());
    }
    if !list.is_empty() {
        lines.push(format!("  list     {}", list.join(", ")));
    }
    if !k.unit.is_empty() {
        lines.push(format!("  unit     {}", k.unit));
    }
    lines.push(format!("  {}", k.doc));
    for r in SCHEMA.rules.iter().filter(|r| r.keys.contains(&k.name)) {
        lines.push(format!("  rule     {}", r.text));
    }
    lines.join("\n")
}

/// `psc config --explain [KEY]`: every key (KEY empty), one key, or the keys of a section
/// (`env.terrain`); None when KEY names neither.
pub fn explain(key: &str) -> Option<String> {
    let schema = &*SCHEMA;
    let key = key.trim();
    let picked: Vec<&KeySpec> = schema
        .keys
        .iter()
        .filter(|k| {
            key.is_empty()
                || k.name == key
                || k.name.strip_prefix(key).is_some_and(|r| r.starts_with('.'))
        })
        .collect();
    if picked.is_empty() {
        return None;
    }
    let mut out: Vec<String> = picked.iter().map(|k| explain_key(k)).collect();
    if key.is_empty() {
        let rules: Vec<String> =
            schema.rules.iter().map(|r| format!("  {}: {}", r.id, r.text)).collect();
        out.push(format!("rules joining keys:\n{}", rules.join("\n")));
    }
    Some(out.join("\n\n"))
}

/// docs/config.md's generated part: the key table and the rules.
pub fn markdown_table() -> String {
    let schema = &*SCHEMA;
    let cell = |s: &str| s.replace('|', "\\|");
    let mut out = String::from(
        "| key | type | default | valid | unit | meaning |\n| --- | --- | --- | --- | --- | --- |\n",
    );
    for k in &schema.keys {
        let mut valid = Vec::new();
        if let Some(r) = k.range {
            valid.push(r.to_string());
        }
        if !k.values.is_empty() {
            valid.push(k.values.join(", "));
        }
        if let Some(n) = k.len {
            valid.push(format!("{n} entries"));
        }
        if let Some(n) = k.min_len {
            valid.push(format!("≥ {n} entries"));
        }
        if k.ordered {
            valid.push("lo ≤ hi".into());
        }
        if k.distinct {
            valid.push("distinct".into());
        }
        out.push_str(&format!(
            "| `{}` | {} | `{}` | {} | {} | {} |\n",
            k.name,
            cell(&k.ty),
            cell(&show(&k.default)),
            cell(&valid.join("; ")),
            cell(&k.unit),
            cell(&k.doc)
        ));
    }
    out.push_str("\nRules that join keys (checked once every key is in its range):\n\n");
    for r in &schema.rules {
        out.push_str(&format!("- `{}`: {}\n", r.id, r.text));
    }
    out
}

/// `configs/anymal_d_rough.toml`, the paper config: every key of a teacher's config (the optional
/// sections left out) at its default, one table per section in the schema's order, each key under
/// a comment with its meaning and unit. Generated: `PSC_BLESS=1 cargo test --locked
/// --all-features generated_configs` rewrites the file (and configs/distill.toml's section,
/// [`distill_section`]), and the test fails while they differ.
pub fn paper_config() -> String {
    let schema = &*SCHEMA;
    let mut sections: Vec<(&str, Vec<&KeySpec>)> = Vec::new();
    for k in &schema.keys {
        let section = k.name.rsplit_once('.').map_or("", |(s, _)| s);
        let top = section.split('.').next().unwrap_or_default();
        if schema.optional_sections.iter().any(|o| o == top) {
            continue;
        }
        match sections.iter_mut().find(|(s, _)| *s == section) {
            Some((_, keys)) => keys.push(k),
            None => sections.push((section, vec![k])),
        }
    }
    // Top-level keys come first: TOML puts every key after a table header into that table.
    sections.sort_by_key(|(s, _)| !s.is_empty());
    let number =
        |name: &str| schema.key(name).and_then(|k| k.default.as_integer()).unwrap_or_default();
    let (envs, steps, iterations) =
        (number("env.num_envs"), number("ppo.steps_per_env"), number("run.iterations"));
    let mut out = format!(
        "# ANYmal-D-like rough-terrain velocity tracking at paper scale (docs/environment.md,\n\
         # docs/learner.md, docs/curriculum.md, docs/evaluation.md): {envs} envs × {steps} steps\n\
         # × {iterations} iterations = {} transitions. Every key of a run config is listed at its\n\
         # default, under its meaning and [unit]; `psc train --set a.b=c` overrides any of them\n\
         # (docs/config.md has the valid ranges).\n\
         #\n\
         # Generated from {SCHEMA_PATH}: change a default or a\n\
         # meaning there, then\n\
         # `PSC_BLESS=1 cargo test --locked --all-features generated_configs` rewrites\n\
         # this file.\n\n",
        thousands(envs * steps * iterations)
    );
    for (section, keys) in sections {
        if !section.is_empty() {
            out.push_str(&format!("\n[{section}]\n"));
        }
        out.push_str(&key_lines(&keys));
    }
    out
}

/// `configs/distill.toml`'s `[distill]` section: every `distill.*` key at its default, as
/// [`paper_config`] writes a section. The file's head (its comment and the `[run]` keys a student
/// run changes) is written by hand; the section is generated (`… generated_configs` rewrites it too).
pub fn distill_section() -> String {
    let keys: Vec<&KeySpec> =
        SCHEMA.keys.iter().filter(|k| k.name.starts_with("distill.")).collect();
    format!("[distill]\n{}", key_lines(&keys))
}

/// Each key of one section under its meaning and [unit]: `# meaning [unit]` then `key = default`.
fn key_lines(keys: &[&KeySpec]) -> String {
    let mut out = String::new();
    for k in keys {
        let key = k.name.rsplit_once('.').map_or(k.name.as_str(), |(_, key)| key);
        let unit = if k.unit.is_empty() { String::new() } else { format!(" [{}]", k.unit) };
        out.push_str(&format!("# {}{unit}\n{key} = {}\n", k.doc, show(&k.default)));
    }
    out
}

/// `589824000` as `589,824,000`.
fn thousands(n: i64) -> String {
    let digits = n.unsigned_abs().to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i) % 3 == 0 {
            out.push(',');
        }
        out.push(c);
    }
    if n < 0 { format!("-{out}") } else { out }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::DistillConfig;

    use crate::generated::{check_generated, repo_file};

    /// The default config with a `[distill]` section, as a value tree.
    fn full_default_tree() -> toml::Value {
        let full = Config { distill: Some(DistillConfig::default()), ..Config::default() };
        toml::Value::try_from(full).expect("tree")
    }

    fn leaves(v: &toml::Value, prefix: &str, out: &mut Vec<(String, toml::Value)>) {
        match v.as_table() {
            Some(t) => {
                for (k, sub) in t {
                    let path = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    leaves(sub, &path, out);
                }
            }
            None => out.push((prefix.to_string(), v.clone())),
        }
    }

    fn type_of(v: &toml::Value) -> String {
        match v {
            toml::Value::Boolean(_) => "bool".into(),
            toml::Value::Integer(_) => "int".into(),
            toml::Value::Float(_) => "float".into(),
            toml::Value::String(_) => "string".into(),
            toml::Value::Array(a) => match a.first() {
                Some(first) => format!("{}[]", type_of(first)),
                None => "[]".into(),
            },
            _ => "table".into(),
        }
    }

    #[test]
    fn legacy_values_are_the_schemas_split_by_optional_section() {
        let names = |v: Vec<(&str, &toml::Value)>| -> Vec<String> {
            v.iter().map(|(k, val)| format!("{k}={val}")).collect()
        };
        // Every key with a `legacy` entry, in schema order, falls on exactly one side: the
        // optional sections' (`[distill]`) or the others'. Derived from the schema, so a new
        // legacy value needs no edit here.
        let optional = |name: &str| {
            SCHEMA.optional_sections.iter().any(|o| name.split('.').next() == Some(o.as_str()))
        };
        let with_legacy = |want_optional: bool| -> Vec<String> {
            SCHEMA
                .keys
                .iter()
                .filter(|k| optional(&k.name) == want_optional)
                .filter_map(|k| Some(format!("{}={}", k.name, k.legacy.as_ref()?)))
                .collect()
        };
        let (required, optional_keys) = (names(legacy_values(false)), names(legacy_values(true)));
        assert_eq!(required, with_legacy(false));
        assert_eq!(optional_keys, with_legacy(true));
        assert!(
            !required.is_empty() && !optional_keys.is_empty(),
            "{required:?} {optional_keys:?}"
        );
        assert!(required.iter().all(|k| !k.starts_with("distill.")), "{required:?}");
        assert!(optional_keys.iter().all(|k| k.starts_with("distill.")), "{optional_keys:?}");
        // A legacy value is checked like a default.
        let bad = SCHEMA_TOML.replacen("legacy = \"mid\"", "legacy = \"half\"", 1);
        let err = Schema::parse(&bad).expect_err("a legacy value outside the key's values");
        assert!(
            err.contains("the legacy value of env.shank_colliders fails its own check"),
            "{err}"
        );
    }

    #[test]
    fn schema_parses() {
        assert!(SCHEMA.keys.len() > 100, "{}", SCHEMA.keys.len());
        assert_eq!(SCHEMA.rules.len(), RULE_IDS.len());
    }

    /// Every key of the typed config has an entry and every entry a key, of the same type; and
    /// Rust's `Default`s are the schema's defaults (they are typed from it: building them panics,
    /// naming the key, where a field and an entry do not pair up; one source per default).
    #[test]
    fn schema_matches_the_typed_config_and_its_defaults() {
        let mut typed = Vec::new();
        leaves(&full_default_tree(), "", &mut typed);
        let names: Vec<&str> = typed.iter().map(|(n, _)| n.as_str()).collect();
        for k in &SCHEMA.keys {
            assert!(names.contains(&k.name.as_str()), "schema key {} is no config field", k.name);
        }
        for (name, value) in &typed {
            let spec =
                SCHEMA.key(name).unwrap_or_else(|| panic!("config key {name} has no schema entry"));
            assert_eq!(&spec.default, value, "{name}: Rust's Default differs from the schema's");
            let want = match spec.ty.as_str() {
                "enum" => "string".to_string(),
                t if t.starts_with("float[3][]") => "float[][]".to_string(),
                t => match t.find('[') {
                    Some(i) => format!("{}[]", &t[..i]),
                    None => t.to_string(),
                },
            };
            assert_eq!(type_of(value), want, "{name}: schema type {}", spec.ty);
            if let Some(n) = spec.ty.strip_prefix("float[").and_then(|r| r.strip_suffix(']')) {
                if let Ok(n) = n.parse::<usize>() {
                    assert_eq!(value.as_array().map(Vec::len), Some(n), "{name}");
                }
            }
        }
        assert_eq!(SCHEMA.defaults_tree(), full_default_tree());
    }

    /// The typing of the schema's defaults ([`crate::config`]'s `DEFAULT`, every `Default`) fails
    /// naming the key when a struct field has no schema entry or an entry has no field.
    #[test]
    fn a_key_only_the_structs_or_only_the_schema_have_is_named() {
        let typed = |tree: toml::Value| {
            serde_path_to_error::deserialize::<_, Config>(tree)
                .map(|_| ())
                .map_err(|e| format!("`{}`: {}", e.path(), e.inner()))
        };
        assert_eq!(typed(DEFAULTS.clone()), Ok(()));
        let mut lacking = DEFAULTS.clone();
        let ppo = lacking.get_mut("ppo").and_then(|p| p.as_table_mut()).expect("[ppo]");
        ppo.remove("clip").expect("ppo.clip");
        let e = typed(lacking).expect_err("a field without a default");
        assert!(e.contains("`ppo`") && e.contains("missing field `clip`"), "{e}");
        let mut extra = DEFAULTS.clone();
        let terrain = extra
            .get_mut("env")
            .and_then(|e| e.get_mut("terrain"))
            .and_then(|t| t.as_table_mut())
            .expect("[env.terrain]");
        terrain.insert("ramps".into(), toml::Value::Integer(3));
        let e = typed(extra).expect_err("an entry without a field");
        assert!(e.contains("`env.terrain.ramps`") && e.contains("unknown field `ramps`"), "{e}");
    }

    /// configs/anymal_d_rough.toml and configs/distill.toml's `[distill]` are generated:
    /// `PSC_BLESS=1 cargo test … generated_configs` rewrites them.
    #[test]
    fn generated_configs_equal_the_schema() {
        let want = paper_config();
        check_generated(
            "configs/anymal_d_rough.toml",
            None,
            &want,
            "text",
            SCHEMA_PATH,
            "generated_configs",
        );
        // configs/distill.toml: a hand-written head, then the generated [distill] section.
        let text =
            crate::files::read_to_string(repo_file("configs/distill.toml")).expect("distill.toml");
        let (head, _) =
            text.split_once("\n[distill]\n").expect("configs/distill.toml has [distill]");
        let distill = format!("{head}\n{}", distill_section());
        check_generated(
            "configs/distill.toml",
            None,
            &distill,
            "[distill]",
            SCHEMA_PATH,
            "generated_configs",
        );
        // What the paper config says is a teacher's default config.
        assert_eq!(
            Config::from_toml_str(&want).expect("the paper config loads"),
            Config::default()
        );
        assert!(want.contains("8192 envs × 24 steps\n# × 3000 iterations = 589,824,000"), "{want}");
        assert_eq!(thousands(1_000), "1,000");
        assert_eq!(thousands(999), "999");
    }

    #[test]
    fn the_paper_config_sets_every_key_to_its_schema_default() {
        let text =
            crate::files::read_to_string(repo_file("configs/anymal_d_rough.toml")).expect("read");
        let file = toml::Value::Table(toml::from_str(&text).expect("toml"));
        let mut listed = Vec::new();
        leaves(&file, "", &mut listed);
        for k in SCHEMA.keys.iter().filter(|k| !k.name.starts_with("distill.")) {
            let got = lookup(&file, &k.name)
                .unwrap_or_else(|| panic!("configs/anymal_d_rough.toml lacks {}", k.name));
            assert_eq!(got, &k.default, "configs/anymal_d_rough.toml: {}", k.name);
        }
        assert_eq!(
            listed.len(),
            SCHEMA.keys.iter().filter(|k| !k.name.starts_with("distill.")).count()
        );
        // configs/distill.toml's [distill] is the distill defaults.
        let text = crate::files::read_to_string(repo_file("configs/distill.toml")).expect("read");
        let file = toml::Value::Table(toml::from_str(&text).expect("toml"));
        for k in SCHEMA.keys.iter().filter(|k| k.name.starts_with("distill.")) {
            assert_eq!(
                lookup(&file, &k.name),
                Some(&k.default),
                "configs/distill.toml: {}",
                k.name
            );
        }
    }

    #[test]
    fn replayable_events_are_the_envs_event_table() {
        let spec = SCHEMA.key("env.events.replayable").expect("entry");
        // Written once: the schema names the env's table instead of listing the events again.
        assert_eq!(spec.values_from.as_deref(), Some("env/event_payloads.json"));
        let env: Vec<&str> =
            crate::config::EVENT_PAYLOAD_SIZES.iter().map(|(n, _)| n.as_str()).collect();
        let schema: Vec<&str> = spec.values.iter().map(String::as_str).collect();
        assert_eq!(
            schema, env,
            "config_schema.toml's events vs jax_pipeline/env/event_payloads.json"
        );
    }

    /// docs/runs.md "Older runs" lists, in the schema's order, every key of a required section
    /// that has a `legacy` value, with its default and that value (each row's second and third
    /// cells hold them in backquotes; the rest of a cell is prose).
    #[test]
    fn runs_md_lists_every_legacy_value() {
        let text = std::fs::read_to_string(crate::generated::repo_file("docs/runs.md"))
            .expect("docs/runs.md");
        let section = text.split_once("## Older runs").expect("an \"Older runs\" section").1;
        let section = section.split_once("\n## ").map_or(section, |(s, _)| s);
        let rows: Vec<Vec<&str>> = section
            .lines()
            .filter(|l| l.starts_with("| `"))
            .map(|l| l.trim_matches('|').split(" | ").map(str::trim).collect())
            .collect();
        let listed: Vec<&str> = rows.iter().map(|r| r[0].trim_matches('`')).collect();
        let legacy = legacy_values(false);
        let want: Vec<&str> = legacy.iter().map(|(k, _)| *k).collect();
        assert_eq!(listed, want, "docs/runs.md \"Older runs\" vs the schema's legacy values");
        for (row, (key, value)) in rows.iter().zip(&legacy) {
            let default = &SCHEMA.key(key).expect("a schema key").default;
            assert!(
                row[1].contains(&format!("`{default}`")),
                "{key}: default {default} in {row:?}"
            );
            assert!(row[2].contains(&format!("`{value}`")), "{key}: legacy {value} in {row:?}");
        }
    }

    /// docs/config.md's table is generated: `PSC_BLESS=1 cargo test … docs_table` rewrites it.
    #[test]
    fn docs_table_equals_the_schema() {
        check_generated(
            "docs/config.md",
            Some((
                "<!-- schema table: generated from jax_pipeline/jax_pipeline/config_schema.toml -->\n",
                "<!-- end of schema table -->",
            )),
            &markdown_table(),
            "key table",
            SCHEMA_PATH,
            "docs_table",
        );
    }

    #[test]
    fn explain_prints_a_key_a_section_and_everything() {
        let one = explain("safety_critic.alpha").expect("key");
        assert!(one.contains("(0, 1]") && one.contains("0.05") && one.contains("CVaR"), "{one}");
        let section = explain("env.terrain").expect("section");
        assert!(section.contains("env.terrain.tile_size") && !section.contains("env.num_envs"));
        let all = explain("").expect("all");
        assert!(all.contains("rules joining keys") && all.contains("distill.gru_size"));
        assert!(explain("env.terr").is_none(), "a prefix that is no section is not a section");
        assert!(explain("nonsense").is_none());
    }

    #[test]
    fn ranges_parse_and_bound() {
        let r = Range::parse("(0, 1]").expect("range");
        assert!(!r.contains(0.0) && r.contains(1e-300) && r.contains(1.0) && !r.contains(1.0001));
        assert!(!r.contains(f64::NAN));
        let r = Range::parse("(-inf, inf)").expect("range");
        assert!(r.contains(-1e300) && !r.contains(f64::INFINITY) && !r.contains(f64::NAN));
        assert!(Range::parse("[1, 0]").is_err());
        assert!(Range::parse("[0, inf]").is_err());
        assert!(Range::parse("0, 1").is_err());
        assert_eq!(Range::parse("[0, inf)").expect("r").to_string(), "[0, ∞)");
    }

    // ---- The property test over the schema (issue 31 item 3).

    /// The dotted key and its `--set` value with `x` in the first number of the key's value.
    fn set_first_number(spec: &KeySpec, x: &str) -> String {
        let value = match &spec.default {
            toml::Value::Array(items) => {
                let rest: Vec<String> = items.iter().skip(1).map(|v| v.to_string()).collect();
                let first = match items.first() {
                    Some(toml::Value::Array(inner)) => {
                        let tail: Vec<String> =
                            inner.iter().skip(1).map(|v| v.to_string()).collect();
                        format!(
                            "[{}]",
                            std::iter::once(x.to_string())
                                .chain(tail)
                                .collect::<Vec<_>>()
                                .join(", ")
                        )
                    }
                    _ => x.to_string(),
                };
                format!("[{}]", std::iter::once(first).chain(rest).collect::<Vec<_>>().join(", "))
            }
            _ => x.to_string(),
        };
        format!("{}={value}", spec.name)
    }

    fn is_numeric(spec: &KeySpec) -> bool {
        spec.ty.starts_with("int") || spec.ty.starts_with("float")
    }

    fn next_up(x: f64) -> f64 {
        if x == 0.0 {
            f64::from_bits(1)
        } else if x > 0.0 {
            f64::from_bits(x.to_bits() + 1)
        } else {
            f64::from_bits(x.to_bits() - 1)
        }
    }
    fn next_down(x: f64) -> f64 {
        -next_up(-x)
    }

    /// (value text, what it is) pairs just outside the key's range, and NaN/±inf.
    fn bad_values(spec: &KeySpec) -> Vec<(String, &'static str)> {
        let mut out = vec![
            ("nan".to_string(), "NaN"),
            ("inf".to_string(), "+inf"),
            ("-inf".to_string(), "-inf"),
        ];
        let Some(r) = spec.range else { return out };
        let int = spec.ty.starts_with("int");
        if r.lo.is_finite() {
            let below = if int {
                format!("{}", r.lo as i64 - if r.lo_closed { 1 } else { 0 })
            } else if r.lo_closed {
                format!("{:?}", next_down(r.lo))
            } else {
                format!("{:?}", r.lo)
            };
            out.push((below, "below"));
        }
        if r.hi.is_finite() {
            let above = if int {
                format!("{}", r.hi as i64 + if r.hi_closed { 1 } else { 0 })
            } else if r.hi_closed {
                format!("{:?}", next_up(r.hi))
            } else {
                format!("{:?}", r.hi)
            };
            out.push((above, "above"));
        }
        out
    }

    /// The edges of the key's range that a value may take.
    fn edge_values(spec: &KeySpec) -> Vec<String> {
        let Some(r) = spec.range else { return Vec::new() };
        let int = spec.ty.starts_with("int");
        let mut out = Vec::new();
        if r.lo.is_finite() {
            out.push(if int {
                format!("{}", r.lo as i64 + if r.lo_closed { 0 } else { 1 })
            } else if r.lo_closed {
                format!("{:?}", r.lo)
            } else {
                format!("{:?}", next_up(r.lo))
            });
        }
        if r.hi.is_finite() {
            out.push(if int {
                format!("{}", r.hi as i64 - if r.hi_closed { 0 } else { 1 })
            } else if r.hi_closed {
                format!("{:?}", r.hi)
            } else {
                format!("{:?}", next_down(r.hi))
            });
        }
        out
    }

    /// The base a key is tried on: the paper defaults, with a `[distill]` section for its keys.
    fn base_for(spec: &KeySpec) -> &'static str {
        if spec.name.starts_with("distill.") { "[distill]\n" } else { "" }
    }

    /// For every numeric key: NaN, ±inf and the values just outside its range are refused as bad
    /// input naming the key; the values at its edges pass the key's own check (and the whole
    /// config, but for a rule that joins this key with another, which is then named).
    #[test]
    fn property_every_numeric_key_refuses_nan_inf_and_out_of_range_and_takes_its_edges() {
        let mut refused = 0;
        let mut edges = 0;
        let mut edge_rules = Vec::new();
        for spec in SCHEMA.keys.iter().filter(|k| is_numeric(k)) {
            let base = base_for(spec);
            for (value, what) in bad_values(spec) {
                let ov = set_first_number(spec, &value);
                let err = Config::from_toml_str_with_overrides(base, std::slice::from_ref(&ov))
                    .expect_err(&format!("--set {ov} ({what}) must be refused"));
                assert_eq!(crate::error::exit_code_for(&err), crate::error::EXIT_BAD_INPUT, "{ov}");
                let msg = format!("{err:#}");
                assert!(
                    msg.contains(&spec.name),
                    "--set {ov}: the message must name the key: {msg}"
                );
                refused += 1;
            }
            for value in edge_values(spec) {
                let ov = set_first_number(spec, &value);
                edges += 1;
                match Config::from_toml_str_with_overrides(base, std::slice::from_ref(&ov)) {
                    Ok(cfg) => assert!(problems(&cfg).is_empty()),
                    Err(e) => {
                        let msg = format!("{e:#}");
                        // Only a rule that joins this key with others may refuse an edge.
                        let rule = SCHEMA.rules.iter().find(|r| {
                            r.keys.contains(&spec.name) && msg.contains(&format!("rule `{}`", r.id))
                        });
                        let rule = rule.unwrap_or_else(|| {
                            panic!("--set {ov}: an edge of the range is refused: {msg}")
                        });
                        assert!(
                            !msg.contains(&format!("{} = ", spec.name)) || msg.contains("rule `"),
                            "--set {ov}: {msg}"
                        );
                        edge_rules.push(format!("{ov} ({})", rule.id));
                    }
                }
            }
        }
        eprintln!(
            "schema property test: {refused} bad values refused over {} numeric keys; {edges} edges tried, \
             {} of them refused by a rule joining keys: {edge_rules:?}",
            SCHEMA.keys.iter().filter(|k| is_numeric(k)).count(),
            edge_rules.len()
        );
        assert!(refused > 300, "{refused}");
    }

    /// The examples issue 31 lists (out of range and questionable), each refused naming its key.
    #[test]
    fn the_issues_examples_are_refused() {
        for (ov, key) in [
            ("env.noise_scale=nan", "env.noise_scale"),
            ("env.commands.standing_fraction=1.5", "env.commands.standing_fraction"),
            ("env.safety.discount=1.5", "env.safety.discount"),
            ("env.events.friction=[1.2, 0.4]", "env.events.friction"),
            ("env.terrain.tile_size=0", "env.terrain.tile_size"),
            ("env.terrain.horizontal_scale=-0.1", "env.terrain.horizontal_scale"),
            ("safety_critic.loss_coef=nan", "safety_critic.loss_coef"),
            ("eval.commands=[[nan, 0, 0]]", "eval.commands"),
            ("env.episode_length_s=1e-9", "env.episode_length_s"),
            ("env.solver_iterations=0", "env.solver_iterations"),
            ("env.events.push_interval_s=[15, 10]", "env.events.push_interval_s"),
            ("env.rewards.tracking_std=0", "env.rewards.tracking_std"),
            ("ppo.learning_rate=1.0", "ppo.learning_rate"),
            ("safety_critic.num_quantiles=1", "safety_critic.num_quantiles"),
            ("eval.commands=[[100, 0, 0]]", "eval.commands"),
            ("curriculum.plr_beta=0", "curriculum.plr_beta"),
        ] {
            let e = Config::from_toml_str_with_overrides("", &[ov.to_string()]).expect_err(ov);
            assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT, "{ov}");
            assert!(format!("{e:#}").contains(key), "{ov}: {e:#}");
        }
    }
}
