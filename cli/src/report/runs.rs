//! Finding runs and reading what the report needs from them.
//!
//! A run is a directory holding `manifest.json` and `config.resolved.toml` (docs/architecture.md
//! "Run directory"). Its condition label is the sweep's run name — the parent directory of a
//! `seed_<s>` directory (`psc`, `psc_alpha0.01`) — else the config's `curriculum.method`; its seed
//! is the config's `seed`. `eval/summary.json` (docs/evaluation.md) holds, per evaluation
//! condition `clean_v1` … `noise_v3`, `success_pct`, `episodes`, `assignment_sha256` and, for
//! the clean conditions, `diagnostics` whose entries are numbers or `{"value": null, "reason"}`;
//! and a top-level `checkpoint_id`. Anything absent is tolerated and reported, never guessed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

/// The six evaluation conditions, in table order (clean/noise × occupancy v = 1, 2, 3).
pub const CONDITIONS: [&str; 6] =
    ["clean_v1", "clean_v2", "clean_v3", "noise_v1", "noise_v2", "noise_v3"];

/// The clean conditions, over which the critic diagnostics are computed (docs/evaluation.md).
pub const CLEAN_CONDITIONS: [&str; 3] = ["clean_v1", "clean_v2", "clean_v3"];

/// Critic diagnostics: key in the summary, label in the tables, decimals shown.
pub const DIAGNOSTICS: [(&str, &str, usize); 5] = [
    ("spearman", "Spearman(μ̂, G_t^c)", 3),
    ("collision_auprc_gain", "Collision AUPRC gain", 3),
    ("collision_top_decile_lift", "Collision top-decile lift", 2),
    ("contact_auprc_gain", "Contact AUPRC gain", 3),
    ("contact_top_decile_lift", "Contact top-decile lift", 2),
];

/// One diagnostic value: a number, or undefined with the evaluator's reason.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Diagnostic {
    Value(f64),
    Undefined { reason: String },
}

/// One evaluation condition of one run.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct ConditionResult {
    pub success_pct: Option<f64>,
    pub episodes: Option<u64>,
    pub assignment_sha256: Option<String>,
    pub diagnostics: BTreeMap<String, Diagnostic>,
}

/// A run's `eval/summary.json`.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct EvalSummary {
    /// `checkpoint.id` (`iter_003000`).
    pub checkpoint_id: Option<String>,
    /// `checkpoint.iteration`, when the summary gives it.
    pub checkpoint_iteration: Option<u64>,
    /// `backend` (`"fake"` for the test stand-in's summaries).
    pub backend: Option<String>,
    pub conditions: BTreeMap<String, ConditionResult>,
    /// `diagnostics.clean_pooled`: the diagnostics pooled over the three clean conditions, the
    /// one value per seed that Table 3 aggregates.
    pub pooled: BTreeMap<String, Diagnostic>,
}

/// Where each diagnostic sits in a diagnostics object: `spearman_mean_return`,
/// `collision.auprc_gain`, … (docs/evaluation.md §5), or the flat key itself.
fn diagnostic_paths(key: &str) -> [&str; 2] {
    match key {
        "spearman" => ["spearman_mean_return", "spearman"],
        "collision_auprc_gain" => ["collision.auprc_gain", key],
        "collision_top_decile_lift" => ["collision.top_decile_lift", key],
        "contact_auprc_gain" => ["contact.auprc_gain", key],
        "contact_top_decile_lift" => ["contact.top_decile_lift", key],
        _ => [key, key],
    }
}

/// A diagnostics object → the five diagnostics it has. Each metric is a number, `null`, or
/// `{"value": number|null, "reason": …}`.
fn parse_diagnostics(d: &serde_json::Value) -> BTreeMap<String, Diagnostic> {
    let mut out = BTreeMap::new();
    for (key, _, _) in DIAGNOSTICS {
        let found = diagnostic_paths(key)
            .iter()
            .find_map(|path| path.split('.').try_fold(d, |node, seg| node.get(seg)));
        let diag = match found {
            Some(serde_json::Value::Number(n)) => n.as_f64().map(Diagnostic::Value),
            Some(serde_json::Value::Null) => Some(Diagnostic::Undefined { reason: "null".into() }),
            Some(serde_json::Value::Object(o)) => {
                match o.get("value").and_then(serde_json::Value::as_f64) {
                    Some(val) => Some(Diagnostic::Value(val)),
                    None => Some(Diagnostic::Undefined {
                        reason: o
                            .get("reason")
                            .and_then(serde_json::Value::as_str)
                            .unwrap_or("no reason given")
                            .to_string(),
                    }),
                }
            }
            _ => None,
        };
        if let Some(diag) = diag {
            out.insert(key.to_string(), diag);
        }
    }
    out
}

impl EvalSummary {
    /// Parse the summary leniently (docs/evaluation.md §5): every field may be absent; wrong
    /// types count as absent. Also accepts the flat form (conditions at the top level,
    /// `checkpoint_id`, diagnostics keyed `collision_auprc_gain`).
    pub fn from_json(v: &serde_json::Value) -> EvalSummary {
        let id = v
            .get("checkpoint")
            .and_then(|c| c.get("id"))
            .or_else(|| v.get("checkpoint_id"))
            .and_then(|c| match c {
                serde_json::Value::String(s) => Some(s.clone()),
                serde_json::Value::Number(n) => Some(n.to_string()),
                _ => None,
            });
        let mut s = EvalSummary {
            checkpoint_id: id,
            checkpoint_iteration: v
                .get("checkpoint")
                .and_then(|c| c.get("iteration"))
                .and_then(serde_json::Value::as_u64),
            backend: v.get("backend").and_then(serde_json::Value::as_str).map(str::to_string),
            conditions: BTreeMap::new(),
            pooled: v
                .get("diagnostics")
                .and_then(|d| d.get("clean_pooled"))
                .map(parse_diagnostics)
                .unwrap_or_default(),
        };
        let holder = v.get("conditions").filter(|c| c.is_object()).unwrap_or(v);
        for name in CONDITIONS {
            let Some(c) = holder.get(name) else { continue };
            let r = ConditionResult {
                success_pct: c.get("success_pct").and_then(serde_json::Value::as_f64),
                episodes: c.get("episodes").and_then(serde_json::Value::as_u64),
                assignment_sha256: c
                    .get("assignment_sha256")
                    .and_then(serde_json::Value::as_str)
                    .map(str::to_string),
                diagnostics: c.get("diagnostics").map(parse_diagnostics).unwrap_or_default(),
            };
            s.conditions.insert(name.to_string(), r);
        }
        s
    }

    /// The PPO iteration of the evaluated checkpoint, when `checkpoint_id` names one
    /// (`iter_003000`, `iter_003000@…`, or a bare number).
    pub fn checkpoint_iteration(&self) -> Option<u64> {
        if let Some(it) = self.checkpoint_iteration {
            return Some(it);
        }
        let id = self.checkpoint_id.as_deref()?;
        if let Ok(n) = id.parse() {
            return Some(n);
        }
        let rest = &id[id.find("iter_")? + 5..];
        let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
        digits.parse().ok()
    }
}

/// Everything the report knows about one run.
#[derive(Debug, Clone, Serialize)]
pub struct RunInfo {
    pub dir: PathBuf,
    /// Report column: the sweep's run name (`psc_alpha0.01`) or `curriculum.method`.
    pub label: String,
    /// `curriculum.method` of the resolved config.
    pub method: String,
    pub seed: u64,
    /// Iterations completed (manifest) and configured (`run.iterations`).
    pub iteration: Option<u64>,
    pub configured_iterations: Option<u64>,
    pub eval: Option<EvalSummary>,
    /// Why `eval` is `None` (missing or unreadable summary).
    pub eval_problem: Option<String>,
}

/// Every run under `dirs` (recursively; a run's own subdirectories are not searched), sorted by
/// label then seed. A directory given that does not exist is an error.
pub fn discover(dirs: &[PathBuf]) -> anyhow::Result<(Vec<RunInfo>, Vec<String>)> {
    let mut found = Vec::new();
    let mut warnings = Vec::new();
    for d in dirs {
        if !d.is_dir() {
            return Err(crate::error::bad_input(format!(
                "{} is not a directory (give run directories or directories that contain them)",
                d.display()
            )));
        }
        walk(d, &mut found, &mut warnings, 0);
    }
    found.sort_by(|a: &RunInfo, b| (&a.label, a.seed, &a.dir).cmp(&(&b.label, b.seed, &b.dir)));
    found.dedup_by(|a, b| a.dir == b.dir);
    Ok((found, warnings))
}

fn is_run_dir(d: &Path) -> bool {
    d.join("manifest.json").is_file() && d.join("config.resolved.toml").is_file()
}

fn walk(d: &Path, found: &mut Vec<RunInfo>, warnings: &mut Vec<String>, depth: usize) {
    if is_run_dir(d) {
        match load_run(d) {
            Ok(r) => found.push(r),
            Err(e) => warnings.push(format!("skipped {}: {e:#}", d.display())),
        }
        return;
    }
    if depth > 8 {
        return;
    }
    let Ok(entries) = std::fs::read_dir(d) else {
        return;
    };
    let mut subdirs: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .filter(|p| !p.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.')))
        .collect();
    subdirs.sort();
    for s in subdirs {
        walk(&s, found, warnings, depth + 1);
    }
}

/// Read one run directory.
pub fn load_run(dir: &Path) -> anyhow::Result<RunInfo> {
    let text = std::fs::read_to_string(dir.join("config.resolved.toml"))?;
    let cfg: toml::Table = text.parse()?;
    let method = crate::sweep::plan::lookup(&cfg, "curriculum.method")
        .and_then(toml::Value::as_str)
        .unwrap_or("unknown")
        .to_string();
    let seed = cfg
        .get("seed")
        .and_then(toml::Value::as_integer)
        .ok_or_else(|| anyhow::anyhow!("config.resolved.toml has no integer `seed`"))?
        as u64;
    let configured_iterations = crate::sweep::plan::lookup(&cfg, "run.iterations")
        .and_then(toml::Value::as_integer)
        .map(|n| n as u64);
    let dir_name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let label = match (dir_name.strip_prefix("seed_"), dir.parent().and_then(Path::file_name)) {
        (Some(_), Some(parent)) => parent.to_string_lossy().into_owned(),
        _ => method.clone(),
    };
    let iteration = crate::sweep::status::manifest_iteration(dir);
    let summary_path = crate::sweep::status::eval_summary_path(dir);
    let (eval, eval_problem) = match std::fs::read_to_string(&summary_path) {
        Err(_) => (None, Some("no eval/summary.json".to_string())),
        Ok(t) => match serde_json::from_str::<serde_json::Value>(&t) {
            Ok(v) if v.is_object() => (Some(EvalSummary::from_json(&v)), None),
            Ok(_) => (None, Some("eval/summary.json is not a JSON object".into())),
            Err(e) => (None, Some(format!("eval/summary.json is unreadable: {e}"))),
        },
    };
    Ok(RunInfo {
        dir: dir.to_path_buf(),
        label,
        method,
        seed,
        iteration,
        configured_iterations,
        eval,
        eval_problem,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn parses_numbers_nulls_and_reasons() {
        let v: serde_json::Value = serde_json::from_str(
            r#"{"checkpoint_id": "iter_003000",
                "clean_v1": {"success_pct": 94.5, "episodes": 812, "assignment_sha256": "ab",
                   "diagnostics": {"spearman": 0.77, "collision_auprc_gain": {"value": null, "reason": "no collisions"},
                                   "contact_auprc_gain": {"value": 0.4}}},
                "noise_v3": {"success_pct": 88}}"#,
        )
        .unwrap();
        let s = EvalSummary::from_json(&v);
        assert_eq!(s.checkpoint_iteration(), Some(3000));
        let c = &s.conditions["clean_v1"];
        assert_eq!(c.success_pct, Some(94.5));
        assert_eq!(c.episodes, Some(812));
        assert_eq!(c.diagnostics["spearman"], Diagnostic::Value(0.77));
        assert_eq!(c.diagnostics["contact_auprc_gain"], Diagnostic::Value(0.4));
        assert_eq!(
            c.diagnostics["collision_auprc_gain"],
            Diagnostic::Undefined { reason: "no collisions".into() }
        );
        assert_eq!(s.conditions["noise_v3"].success_pct, Some(88.0));
        assert!(!s.conditions.contains_key("clean_v2"));
        let s = EvalSummary {
            checkpoint_id: Some("run-x/iter_000012@sha".into()),
            ..Default::default()
        };
        assert_eq!(s.checkpoint_iteration(), Some(12));
    }

    #[test]
    fn parses_the_documented_summary_schema() {
        let v: serde_json::Value = serde_json::from_str(
            r#"{"summary_version": 1,
                "checkpoint": {"id": "iter_000012", "iteration": 12},
                "conditions": {
                  "clean_v1": {"success_pct": 91.25, "episodes": 80, "assignment_sha256": "abc",
                    "diagnostics": {"spearman_mean_return": {"value": 0.5, "n": 10},
                                    "collision": {"auprc_gain": {"value": null, "reason": "no positive state"},
                                                  "top_decile_lift": {"value": 3.0}},
                                    "contact": {"auprc_gain": {"value": 0.25}, "top_decile_lift": {"value": 1.5}}}}},
                "diagnostics": {"clean_pooled": {"spearman_mean_return": {"value": 0.75}}}}"#,
        )
        .unwrap();
        let s = EvalSummary::from_json(&v);
        assert_eq!(s.checkpoint_id.as_deref(), Some("iter_000012"));
        assert_eq!(s.checkpoint_iteration(), Some(12));
        let d = &s.conditions["clean_v1"].diagnostics;
        assert_eq!(d["spearman"], Diagnostic::Value(0.5));
        assert_eq!(
            d["collision_auprc_gain"],
            Diagnostic::Undefined { reason: "no positive state".into() }
        );
        assert_eq!(d["collision_top_decile_lift"], Diagnostic::Value(3.0));
        assert_eq!(d["contact_top_decile_lift"], Diagnostic::Value(1.5));
        assert_eq!(s.pooled["spearman"], Diagnostic::Value(0.75));
        assert_eq!(s.pooled.len(), 1);
    }

    #[test]
    fn discovers_runs_with_their_sweep_labels() {
        let d = tempfile::tempdir().unwrap();
        let mk = |rel: &str, method: &str, seed: u64| {
            let p = d.path().join(rel);
            std::fs::create_dir_all(p.join("checkpoints/iter_000004")).unwrap();
            std::fs::write(p.join("manifest.json"), r#"{"iteration": 4}"#).unwrap();
            // A checkpoint's manifest must not make it a run of its own.
            std::fs::write(p.join("checkpoints/iter_000004/manifest.json"), "{}").unwrap();
            std::fs::write(
                p.join("config.resolved.toml"),
                format!(
                    "seed = {seed}\n[run]\niterations = 4\n[curriculum]\nmethod = \"{method}\"\n"
                ),
            )
            .unwrap();
        };
        mk("abl/psc_alpha0.01/seed_13", "psc", 13);
        mk("solo", "lp", 19);
        let (runs, warnings) = discover(&[d.path().to_path_buf()]).unwrap();
        assert!(warnings.is_empty());
        let got: Vec<_> =
            runs.iter().map(|r| (r.label.as_str(), r.method.as_str(), r.seed)).collect();
        assert_eq!(got, [("lp", "lp", 19), ("psc_alpha0.01", "psc", 13)]);
        assert_eq!(runs[0].eval_problem.as_deref(), Some("no eval/summary.json"));
        assert!(discover(&[d.path().join("nope")]).is_err());
    }
}
