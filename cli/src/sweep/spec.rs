//! The sweep spec: a TOML file naming a cohort of runs (base config × methods × axes × seeds).
//!
//! ```toml
//! name = "paper_main"                      # runs go to <out>/paper_main/<label>/seed_<s>/
//! base = "../configs/anymal_d_rough.toml"  # relative to this spec file
//! seeds = [13, 19, 23, 31, 47, 61]
//! eval = true                              # `psc eval` every run after training (default true)
//!
//! [overrides]                              # `--set` overrides for every run
//! "run.iterations" = 3000
//!
//! [methods.psc]                            # one named table of `--set` overrides per method
//! "curriculum.method" = "psc"
//!
//! [[axes]]                                 # optional: one variant per value (cartesian over axes)
//! key = "safety_critic.alpha"
//! values = [0.01, 0.1, 0.2]
//! methods = ["psc"]                        # default: every method
//! label = "alpha"                          # default: the key's last segment
//! ```
//!
//! An axis replaces each method it names by one variant per value, labelled
//! `<method>_<label><value>` (`psc_alpha0.01`). Precedence of overrides, weakest first: the base
//! config file < `[overrides]` < `[methods.X]` < axis values < `psc sweep --set` < the seed.
//! Unknown keys are errors that name the offending key path (like the run config's).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::bad_input;

/// One `--set key=value` override, the value kept as a typed TOML value.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    /// Dotted config path, e.g. `safety_critic.alpha`.
    pub key: String,
    pub value: toml::Value,
}

impl Override {
    /// Parse a command-line `key=value` (the value is read as a TOML value; anything that is not
    /// one, like `psc`, is a bare string — the same rule as `psc train --set`).
    pub fn parse_cli(arg: &str) -> anyhow::Result<Override> {
        let Some((key, raw)) = arg.split_once('=') else {
            return Err(bad_input(format!(
                "--set {arg:?}: expected key=value, e.g. --set run.iterations=4"
            )));
        };
        let key = key.trim();
        validate_key(key).map_err(|e| bad_input(format!("--set {arg:?}: {e}")))?;
        let raw = raw.trim();
        let value = parse_value(raw).map_err(|e| bad_input(format!("--set {arg:?}: {e}")))?;
        Ok(Override { key: key.to_string(), value })
    }

    /// The argument for `psc train --set`: `key=value` with the value written as TOML, except
    /// that a string which cannot be misread as another TOML value is written bare.
    pub fn to_set_arg(&self) -> String {
        format!("{}={}", self.key, value_to_arg(&self.value))
    }
}

/// Read a `--set` value: a TOML value if it parses as one, else the bare string (the rule of
/// `psc train --set`, [`crate::config::parse_override_value`]).
pub fn parse_value(raw: &str) -> Result<toml::Value, String> {
    crate::config::parse_override_value(raw)
}

/// How a value is written on a `--set` command line (inverse of [`parse_value`]).
pub fn value_to_arg(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => {
            // Bare when reading it back gives the same string; quoted otherwise ("13", "true").
            if !s.is_empty() && parse_value(s) == Ok(toml::Value::String(s.clone())) {
                s.clone()
            } else {
                toml_inline(v)
            }
        }
        _ => toml_inline(v),
    }
}

/// A value written as inline TOML (`0.01`, `[64, 64]`, `"psc"`).
pub fn toml_inline(v: &toml::Value) -> String {
    let mut t = toml::Table::new();
    t.insert("v".into(), v.clone());
    let s = toml::to_string(&t).unwrap_or_default();
    s.trim().strip_prefix("v = ").unwrap_or(s.trim()).to_string()
}

/// The text a value contributes to a run label (`0.01`, `false`, `psc`).
pub fn value_label(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Float(f) => {
            // Shortest round-trip representation, with a trailing ".0" dropped for whole numbers.
            let s = format!("{f}");
            s.strip_suffix(".0").map(str::to_string).unwrap_or(s)
        }
        other => toml_inline(other),
    }
}

fn validate_key(key: &str) -> Result<(), String> {
    if key.is_empty() {
        return Err("empty key".into());
    }
    for seg in key.split('.') {
        if seg.is_empty() || !seg.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(format!(
                "key {key:?} is not a dotted config path (segments of letters, digits, '_')"
            ));
        }
    }
    if key == "seed" {
        return Err("`seed` comes from the sweep's `seeds` list; do not override it".into());
    }
    Ok(())
}

/// A name usable as a directory: letters, digits, `.`, `_`, `-`.
pub fn validate_dir_name(what: &str, name: &str) -> anyhow::Result<()> {
    let ok = !name.is_empty()
        && name != "."
        && name != ".."
        && name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if ok {
        Ok(())
    } else {
        Err(bad_input(format!(
            "{what} {name:?} cannot be a directory name: use letters, digits, '.', '_' or '-'"
        )))
    }
}

/// The sweep spec file as written (unknown keys are errors).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpec {
    name: String,
    base: PathBuf,
    seeds: Vec<u64>,
    methods: BTreeMap<String, BTreeMap<String, toml::Value>>,
    #[serde(default)]
    axes: Vec<RawAxis>,
    #[serde(default)]
    overrides: BTreeMap<String, toml::Value>,
    #[serde(default = "default_true")]
    eval: bool,
    /// `--set` overrides for `psc eval` (e.g. a smaller evaluation for smoke tests).
    #[serde(default)]
    eval_overrides: BTreeMap<String, toml::Value>,
    /// Sibling sweeps (same `--out`) whose runs join this sweep's report, e.g. the ablation sweep
    /// reports against `paper_main`'s PSC runs instead of training them again.
    #[serde(default)]
    report_with: Vec<String>,
    #[serde(default)]
    slurm: SlurmSpec,
    #[serde(default)]
    description: Option<String>,
    /// A sweep of students (`psc distill`): the spec of the sweep that trains their teachers
    /// (relative to this file; its runs live under the same `--out`). Each method then names its
    /// teacher's label there with `teacher = "LABEL"`.
    #[serde(default)]
    teachers: Option<PathBuf>,
}

fn default_true() -> bool {
    true
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAxis {
    key: String,
    values: Vec<toml::Value>,
    #[serde(default)]
    methods: Option<Vec<String>>,
    #[serde(default)]
    label: Option<String>,
}

/// `[slurm]`: resources of each array task (all optional; see `sweep::slurm`).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SlurmSpec {
    /// `--time` of one array task (training + eval of one run).
    #[serde(default = "default_time")]
    pub time: String,
    #[serde(default)]
    pub partition: Option<String>,
    #[serde(default)]
    pub account: Option<String>,
    #[serde(default = "default_gpus")]
    pub gpus_per_task: u32,
    #[serde(default = "default_cpus")]
    pub cpus_per_task: u32,
    #[serde(default)]
    pub mem: Option<String>,
    /// At most this many array tasks at once (`--array=…%K`); 0 = no cap.
    #[serde(default)]
    pub max_parallel: u32,
    /// Seconds before the time limit at which Slurm signals the task to checkpoint.
    #[serde(default = "default_signal_s")]
    pub signal_before_s: u32,
    /// Lines added verbatim as `#SBATCH <line>` (e.g. `--qos=normal`).
    #[serde(default)]
    pub extra: Vec<String>,
    /// Shell lines run before `psc` in every job (module loads, venv activation).
    #[serde(default)]
    pub setup: Vec<String>,
}

fn default_time() -> String {
    "24:00:00".into()
}
fn default_gpus() -> u32 {
    1
}
fn default_cpus() -> u32 {
    8
}
fn default_signal_s() -> u32 {
    120
}

impl Default for SlurmSpec {
    fn default() -> SlurmSpec {
        SlurmSpec {
            time: default_time(),
            partition: None,
            account: None,
            gpus_per_task: default_gpus(),
            cpus_per_task: default_cpus(),
            mem: None,
            max_parallel: 0,
            signal_before_s: default_signal_s(),
            extra: Vec::new(),
            setup: Vec::new(),
        }
    }
}

/// One condition of the cohort: a method, or a method's axis variant (`psc_alpha0.01`).
#[derive(Debug, Clone, PartialEq)]
pub struct Condition {
    /// Directory name and report column (`psc`, `psc_alpha0.01`).
    pub label: String,
    /// The `[methods.X]` table it comes from.
    pub method: String,
    /// Common, method and axis overrides in precedence order (later wins).
    pub overrides: Vec<Override>,
    /// A student's teacher: the label of a condition of the `teachers` sweep (same seed).
    pub teacher: Option<String>,
}

/// A validated sweep spec with paths resolved.
#[derive(Debug, Clone)]
pub struct SweepSpec {
    /// Absolute path of the spec file.
    pub path: PathBuf,
    pub name: String,
    pub description: Option<String>,
    /// Absolute path of the base run config.
    pub base: PathBuf,
    pub seeds: Vec<u64>,
    /// In label order (methods sorted by name, axis variants in value order).
    pub conditions: Vec<Condition>,
    pub eval: bool,
    pub eval_overrides: Vec<Override>,
    pub report_with: Vec<String>,
    pub slurm: SlurmSpec,
    /// A student sweep's teacher sweep (`teachers = "…"`), loaded and validated.
    pub teachers: Option<Box<SweepSpec>>,
}

impl SweepSpec {
    /// Read and validate a sweep spec. Any problem is bad input (exit code 2).
    pub fn load(path: &Path) -> anyhow::Result<SweepSpec> {
        let text = crate::files::read_to_string(path)
            .map_err(|e| bad_input(format!("cannot read sweep spec {}: {e}", path.display())))?;
        let abs = std::path::absolute(path)
            .map_err(|e| bad_input(format!("sweep spec {}: {e}", path.display())))?;
        SweepSpec::parse(&text, &abs)
    }

    /// Parse spec text; `path` (absolute) anchors the relative `base` path.
    pub fn parse(text: &str, path: &Path) -> anyhow::Result<SweepSpec> {
        let raw: RawSpec = toml::from_str(text).map_err(|e| {
            bad_input(format!("sweep spec {}: {}", path.display(), describe_toml_error(text, &e)))
        })?;
        let where_ = path.display().to_string();
        let err = |msg: String| bad_input(format!("sweep spec {where_}: {msg}"));

        validate_dir_name("sweep name", &raw.name).map_err(|e| err(e.to_string()))?;
        if raw.seeds.is_empty() {
            return Err(err("`seeds` is empty: list at least one training seed".into()));
        }
        let mut seen = std::collections::BTreeSet::new();
        for s in &raw.seeds {
            if !seen.insert(*s) {
                return Err(err(format!("seed {s} is listed twice in `seeds`")));
            }
        }
        if raw.methods.is_empty() {
            return Err(err("no `[methods.<name>]` table: name at least one method".into()));
        }
        let spec_dir = path.parent().unwrap_or(Path::new("."));
        let base = spec_dir.join(&raw.base);
        if !base.is_file() {
            return Err(err(format!(
                "base config {} (from base = {:?}, relative to the spec file) does not exist",
                base.display(),
                raw.base.display().to_string()
            )));
        }
        let base = std::fs::canonicalize(&base).unwrap_or(base);

        let common = to_overrides("overrides", &raw.overrides).map_err(&err)?;
        let eval_overrides = to_overrides("eval_overrides", &raw.eval_overrides).map_err(&err)?;

        for (i, axis) in raw.axes.iter().enumerate() {
            validate_key(&axis.key).map_err(|e| err(format!("axes[{i}].key: {e}")))?;
            if axis.values.is_empty() {
                return Err(err(format!("axes[{i}].values is empty")));
            }
            if let Some(ms) = &axis.methods {
                for m in ms {
                    if !raw.methods.contains_key(m) {
                        return Err(err(format!(
                            "axes[{i}].methods names {m:?}, which has no [methods.{m}] table"
                        )));
                    }
                }
            }
        }

        let teachers = match &raw.teachers {
            None => None,
            Some(rel) => {
                let shown = rel.display().to_string();
                let teacher_path = std::path::absolute(spec_dir.join(rel))
                    .map_err(|e| err(format!("teachers = {shown:?}: {e}")))?;
                let text = crate::files::read_to_string(&teacher_path).map_err(|e| {
                    err(format!(
                        "teachers = {shown:?}: cannot read {}: {e}",
                        teacher_path.display()
                    ))
                })?;
                // Checked before parsing it whole, so that two specs naming each other stop here.
                if toml::from_str::<toml::Table>(&text).is_ok_and(|t| t.contains_key("teachers")) {
                    return Err(err(format!(
                        "teachers = {shown:?} is itself a sweep of students; name the sweep that trains the teachers"
                    )));
                }
                let t = SweepSpec::parse(&text, &teacher_path)
                    .map_err(|e| err(format!("teachers = {shown:?}: {e:#}")))?;
                if t.name == raw.name {
                    return Err(err(
                        "the teachers' sweep has this sweep's name; their run dirs would collide"
                            .into(),
                    ));
                }
                if let Some(s) = raw.seeds.iter().find(|s| !t.seeds.contains(s)) {
                    return Err(err(format!(
                        "seed {s} has no teacher: the teachers' sweep {:?} trains seeds {:?}",
                        t.name, t.seeds
                    )));
                }
                Some(Box::new(t))
            }
        };

        let mut conditions = Vec::new();
        for (method, table) in &raw.methods {
            validate_dir_name("method name", method).map_err(|e| err(e.to_string()))?;
            let mut table = table.clone();
            let teacher = match (table.remove("teacher"), &teachers) {
                (None, None) => None,
                (Some(toml::Value::String(label)), Some(t)) => {
                    if !t.conditions.iter().any(|c| c.label == label) {
                        return Err(err(format!(
                            "[methods.{method}] teacher = {label:?}: the teachers' sweep {:?} has no such run label (it has {})",
                            t.name,
                            t.conditions
                                .iter()
                                .map(|c| c.label.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        )));
                    }
                    Some(label)
                }
                (Some(_), Some(_)) => {
                    return Err(err(format!(
                        "[methods.{method}] teacher must be a run label of the teachers' sweep (a string)"
                    )));
                }
                (Some(_), None) => {
                    return Err(err(format!(
                        "[methods.{method}] names a teacher, but the spec has no `teachers = \"SPEC.toml\"` (the sweep that trains them)"
                    )));
                }
                (None, Some(_)) => {
                    return Err(err(format!(
                        "[methods.{method}] has no teacher: in a sweep of students every method names one (teacher = \"LABEL\")"
                    )));
                }
            };
            let own = to_overrides(&format!("methods.{method}"), &table).map_err(&err)?;
            // Start from the method itself, then multiply by every axis that applies to it.
            let mut variants: Vec<(String, Vec<Override>)> = vec![(method.clone(), Vec::new())];
            for axis in &raw.axes {
                let applies = axis.methods.as_ref().is_none_or(|ms| ms.contains(method));
                if !applies {
                    continue;
                }
                let axis_label = axis
                    .label
                    .clone()
                    .unwrap_or_else(|| axis.key.rsplit('.').next().unwrap_or(&axis.key).into());
                let mut next = Vec::new();
                for (label, ovs) in &variants {
                    for v in &axis.values {
                        let mut ovs = ovs.clone();
                        ovs.push(Override { key: axis.key.clone(), value: v.clone() });
                        next.push((format!("{label}_{axis_label}{}", value_label(v)), ovs));
                    }
                }
                variants = next;
            }
            for (label, axis_ovs) in variants {
                validate_dir_name("run label", &label).map_err(|e| err(e.to_string()))?;
                let mut overrides = common.clone();
                overrides.extend(own.iter().cloned());
                overrides.extend(axis_ovs);
                conditions.push(Condition {
                    label,
                    method: method.clone(),
                    overrides,
                    teacher: teacher.clone(),
                });
            }
        }
        let mut labels = std::collections::BTreeSet::new();
        for c in &conditions {
            if !labels.insert(c.label.clone()) {
                return Err(err(format!(
                    "two runs would be labelled {:?}; rename a method or an axis label",
                    c.label
                )));
            }
        }
        for other in &raw.report_with {
            validate_dir_name("report_with entry", other).map_err(|e| err(e.to_string()))?;
        }

        Ok(SweepSpec {
            path: path.to_path_buf(),
            name: raw.name,
            description: raw.description,
            base,
            seeds: raw.seeds,
            conditions,
            eval: raw.eval,
            eval_overrides,
            report_with: raw.report_with,
            slurm: raw.slurm,
            teachers,
        })
    }
}

fn to_overrides(
    table_name: &str,
    table: &BTreeMap<String, toml::Value>,
) -> Result<Vec<Override>, String> {
    let mut out = Vec::new();
    for (k, v) in table {
        validate_key(k).map_err(|e| format!("[{table_name}] {e}"))?;
        if let toml::Value::Table(_) = v {
            return Err(format!(
                "[{table_name}] {k:?} is a table; write overrides as quoted dotted keys, \
                 e.g. \"{k}.key\" = value"
            ));
        }
        out.push(Override { key: k.clone(), value: v.clone() });
    }
    Ok(out)
}

/// A TOML error with the key path it happened at (`methods.psc.…`, `axes[0].valuez`) and the
/// line, so the user finds the mistake without reading serde's wording.
fn describe_toml_error(text: &str, e: &toml::de::Error) -> String {
    let msg = e.message().to_string();
    let Some(span) = e.span() else {
        return msg;
    };
    let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
    let path = key_path_at(text, span.start);
    let at = if path.is_empty() { String::new() } else { format!(" at `{path}`") };
    format!("{msg}{at} (line {line})")
}

/// The dotted key path of the TOML entry at byte `offset`: the innermost `[table]` or
/// `[[array]]` header above it plus the key on the offending line.
fn key_path_at(text: &str, offset: usize) -> String {
    let before = &text[..offset.min(text.len())];
    let mut header = String::new();
    let mut array_counts: BTreeMap<String, usize> = BTreeMap::new();
    for l in before.lines() {
        let t = l.trim();
        if let Some(h) = t.strip_prefix("[[").and_then(|r| r.split("]]").next()) {
            let h = h.trim().to_string();
            let n = array_counts.entry(h.clone()).or_insert(0);
            header = format!("{h}[{n}]");
            *n += 1;
        } else if let Some(h) = t.strip_prefix('[').and_then(|r| r.split(']').next()) {
            header = h.trim().to_string();
        }
    }
    let line_start = before.rfind('\n').map(|i| i + 1).unwrap_or(0);
    let line = text[line_start..].lines().next().unwrap_or("");
    let key = if line.trim_start().starts_with('[') {
        String::new()
    } else {
        line.split('=').next().unwrap_or("").trim().trim_matches('"').to_string()
    };
    match (header.is_empty(), key.is_empty()) {
        (true, _) => key,
        (false, true) => header,
        (false, false) => format!("{header}.{key}"),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn write_base(dir: &Path) -> PathBuf {
        let base = dir.join("base.toml");
        std::fs::write(&base, "seed = 1\n[run]\niterations = 10\n").unwrap();
        base
    }

    fn parse(dir: &Path, text: &str) -> anyhow::Result<SweepSpec> {
        SweepSpec::parse(text, &dir.join("spec.toml"))
    }

    #[test]
    fn expands_methods_and_axes_into_labelled_conditions() {
        let d = tempfile::tempdir().unwrap();
        write_base(d.path());
        let spec = parse(
            d.path(),
            r#"
name = "abl"
base = "base.toml"
seeds = [13, 19]
[overrides]
"run.iterations" = 4
[methods.psc]
"curriculum.method" = "psc"
[methods.lp]
"curriculum.method" = "lp"
[[axes]]
key = "safety_critic.alpha"
values = [0.01, 0.1]
methods = ["psc"]
"#,
        )
        .unwrap();
        let labels: Vec<_> = spec.conditions.iter().map(|c| c.label.as_str()).collect();
        assert_eq!(labels, ["lp", "psc_alpha0.01", "psc_alpha0.1"]);
        let c = &spec.conditions[1];
        let args: Vec<_> = c.overrides.iter().map(Override::to_set_arg).collect();
        assert_eq!(args, ["run.iterations=4", "curriculum.method=psc", "safety_critic.alpha=0.01"]);
        assert!(spec.eval);
    }

    #[test]
    fn two_axes_multiply() {
        let d = tempfile::tempdir().unwrap();
        write_base(d.path());
        let spec = parse(
            d.path(),
            r#"
name = "x"
base = "base.toml"
seeds = [1]
[methods.psc]
[[axes]]
key = "safety_critic.alpha"
values = [0.01, 0.2]
[[axes]]
key = "env.safety.contact"
label = "contact"
values = [true, false]
"#,
        )
        .unwrap();
        let labels: Vec<_> = spec.conditions.iter().map(|c| c.label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "psc_alpha0.01_contacttrue",
                "psc_alpha0.01_contactfalse",
                "psc_alpha0.2_contacttrue",
                "psc_alpha0.2_contactfalse"
            ]
        );
    }

    #[test]
    fn unknown_key_names_its_path_and_line() {
        let d = tempfile::tempdir().unwrap();
        write_base(d.path());
        let err = parse(
            d.path(),
            "name = \"x\"\nbase = \"base.toml\"\nseeds = [1]\n[methods.psc]\n[[axes]]\nkey = \"a.b\"\nvalues = [1]\nvaluez = 3\n",
        )
        .unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("valuez"), "{msg}");
        assert!(msg.contains("axes[0].valuez"), "{msg}");
        assert!(msg.contains("line 8"), "{msg}");
        assert_eq!(crate::error::exit_code_for(&err), crate::error::EXIT_BAD_INPUT);
    }

    #[test]
    fn rejects_bad_specs_with_clear_messages() {
        let d = tempfile::tempdir().unwrap();
        write_base(d.path());
        let cases = [
            ("name = \"x\"\nbase = \"nope.toml\"\nseeds = [1]\n[methods.a]\n", "does not exist"),
            ("name = \"x\"\nbase = \"base.toml\"\nseeds = []\n[methods.a]\n", "seeds"),
            ("name = \"x\"\nbase = \"base.toml\"\nseeds = [1, 1]\n[methods.a]\n", "twice"),
            (
                "name = \"x\"\nbase = \"base.toml\"\nseeds = [1]\nmethods = {}\n",
                "at least one method",
            ),
            ("name = \"a/b\"\nbase = \"base.toml\"\nseeds = [1]\n[methods.a]\n", "directory name"),
            ("name = \"x\"\nbase = \"base.toml\"\nseeds = [1]\n[methods.a]\nseed = 3\n", "seeds"),
            (
                "name = \"x\"\nbase = \"base.toml\"\nseeds = [1]\n[methods.a]\n[[axes]]\nkey = \"k\"\nvalues = [1]\nmethods = [\"b\"]\n",
                "no [methods.b]",
            ),
        ];
        for (text, needle) in cases {
            let err = parse(d.path(), text).unwrap_err().to_string();
            assert!(err.contains(needle), "{text}\n→ {err}");
        }
    }

    #[test]
    fn set_values_round_trip_through_the_command_line() {
        for raw in ["psc", "0.01", "true", "[64, 64]", "\"13\"", "3000"] {
            let o = Override::parse_cli(&format!("a.b={raw}")).unwrap();
            let back = Override::parse_cli(&o.to_set_arg()).unwrap();
            assert_eq!(o, back, "{raw}");
        }
        assert_eq!(
            Override::parse_cli("curriculum.method=psc").unwrap().value,
            toml::Value::String("psc".into())
        );
        assert_eq!(
            Override { key: "a".into(), value: toml::Value::String("13".into()) }.to_set_arg(),
            "a=\"13\""
        );
        assert!(Override::parse_cli("noequals").is_err());
        assert!(Override::parse_cli("seed=3").is_err());
    }
}
