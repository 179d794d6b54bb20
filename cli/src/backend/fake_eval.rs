//! `psc eval` under `PSC_BACKEND=fake`: a deterministic stand-in for the Python evaluation, so
//! that the loop, sweeps and reports can be tested end to end without Python.
//!
//! `psc eval` checks the input exactly as for the real evaluation (`psc eval`'s `prepare`) and
//! hands the verified job here. This writes `summary.json`, `conditions.csv` and `diagnostics.csv`
//! into the job's output directory in the one summary schema ([`crate::eval_summary`]), marked
//! `"backend": "fake"` (which `psc report` flags). The conditions follow `eval.occupancy` as the
//! real grid does. The numbers are pseudo-random, derived from (seed, method, condition,
//! checkpoint iteration): deterministic, and not results of anything. The grid itself is not laid
//! out: `level_counts` and the per-level breakdowns are empty, per-episode means are null, and
//! `assignment_sha256` is a digest of the eval grid's settings (equal for equal settings, never
//! equal to a real evaluation's).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Context as _;
use sha2::{Digest, Sha256};

use crate::checkpoint::CheckpointManifest;
use crate::config::Config;
use crate::eval_summary::{
    CheckpointRef, ConditionResult, Diagnostics, EvalSummary, Metric, PooledDiagnostics,
    SUMMARY_VERSION, conditions_csv_columns, diagnostic_names, diagnostics_csv_columns,
};
use crate::run_dir::write_atomic;

/// A number in [0, 1) from a label (the fake's only source of variation).
fn unit(parts: &str) -> f64 {
    let d = Sha256::digest(parts.as_bytes());
    let x = u64::from_le_bytes([d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7]]);
    (x >> 11) as f64 / (1u64 << 53) as f64
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// What the fake evaluation reads of a verified `psc eval` job.
#[derive(Debug, Clone, Copy)]
pub struct EvalInput<'a> {
    /// The run's resolved config with the `--set` overrides.
    pub cfg: &'a Config,
    pub iteration: u64,
    /// `RUN_DIR/checkpoints/iter_NNNNNN`.
    pub checkpoint_dir: &'a Path,
    /// `iter_NNNNNN`.
    pub checkpoint_id: &'a str,
    pub manifest: &'a CheckpointManifest,
    pub out_dir: &'a Path,
}

/// Evaluate the job (fake): write the three files into `job.out_dir`, return the summary.
pub fn evaluate(job: &EvalInput<'_>) -> anyhow::Result<EvalSummary> {
    let summary = fake_summary(job)?;
    let out = job.out_dir;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_atomic(&out.join("conditions.csv"), conditions_csv(&summary)?.as_bytes())?;
    write_atomic(&out.join("diagnostics.csv"), diagnostics_csv(&summary)?.as_bytes())?;
    write_atomic(&out.join("summary.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
    Ok(summary)
}

fn fake_summary(job: &EvalInput<'_>) -> anyhow::Result<EvalSummary> {
    let cfg = job.cfg;
    let method = cfg.curriculum.method.name();
    let key =
        |cond: &str, what: &str| format!("{}|{method}|{cond}|{}|{what}", cfg.seed, job.iteration);
    let grid = serde_json::to_string(&(&cfg.eval, &cfg.env.terrain, cfg.env.noise_scale))?;
    let mut conditions = Vec::new();
    let mut seconds = BTreeMap::from([("load".to_string(), 0.0)]);
    for noisy in [false, true] {
        for &v in &cfg.eval.occupancy {
            let name = format!("{}_v{v}", if noisy { "noise" } else { "clean" });
            let target = 80.0 + 15.0 * unit(&key(&name, "success"))
                - 1.5 * f64::from(v.saturating_sub(1))
                - if noisy { 2.0 } else { 0.0 };
            let episodes = (cfg.eval.num_envs as u64).max(1) * 2;
            let successes = ((episodes as f64) * target / 100.0).round() as u64;
            let failures = episodes - successes;
            let scale = if noisy { cfg.eval.noise_multiplier } else { cfg.eval.clean_noise_scale };
            let c = ConditionResult {
                noisy,
                occupancy: v,
                noise_scale: cfg.env.noise_scale * scale,
                num_envs: cfg.eval.num_envs as u64,
                steps: cfg.eval.steps,
                level_counts: Vec::new(),
                assignment_sha256: hex(&Sha256::digest(format!("fake|{grid}|v={v}"))),
                episodes,
                successes,
                failures,
                success_pct: Some(100.0 * successes as f64 / episodes as f64),
                failure_causes: BTreeMap::from([
                    ("base_contact".to_string(), failures),
                    ("physics_failure".to_string(), 0),
                ]),
                incomplete_at_cutoff: cfg.eval.num_envs as u64,
                mean_collisions: None,
                mean_contacts: None,
                mean_episode_steps: None,
                mean_episode_s: None,
                episodes_by_level: Vec::new(),
                success_pct_by_level: Vec::new(),
                failures_by_level: None,
                by_type: None,
                by_command: None,
                off_tiles: None,
                off_tiles_failures: None,
                diagnostics: (!noisy).then(|| fake_diagnostics(&|what| unit(&key(&name, what)))),
                seconds: 0.0,
            };
            seconds.insert(name.clone(), 0.0);
            conditions.push((name, c));
        }
    }
    let pcts: Vec<f64> = conditions.iter().filter_map(|(_, c)| c.success_pct).collect();
    let clean: Vec<String> =
        conditions.iter().filter(|(_, c)| c.is_clean()).map(|(n, _)| n.clone()).collect();
    let manifest_sha256 =
        crate::checkpoint::sha256_file(&job.checkpoint_dir.join(crate::checkpoint::MANIFEST_FILE))?;
    Ok(EvalSummary {
        summary_version: SUMMARY_VERSION,
        backend: Some("fake".into()),
        checkpoint_id: job.checkpoint_id.to_string(),
        checkpoint_manifest_sha256: Some(manifest_sha256.clone()),
        checkpoint: CheckpointRef {
            id: job.checkpoint_id.to_string(),
            dir: job.checkpoint_dir.display().to_string(),
            manifest_sha256: Some(manifest_sha256),
            iteration: Some(job.manifest.iteration),
            env_steps: Some(job.manifest.env_steps),
        },
        config: crate::eval_summary::protocol_config(cfg),
        mean_success_pct: (!pcts.is_empty()).then(|| pcts.iter().sum::<f64>() / pcts.len() as f64),
        diagnostics: (!clean.is_empty()).then(|| PooledDiagnostics {
            clean_pooled: fake_diagnostics(&|what| unit(&key("clean_pooled", what))),
            pooled_conditions: clean,
        }),
        conditions,
        seconds,
    })
}

/// The fake's value of each diagnostic: (name, label of its random draw, lowest value, span).
/// A diagnostic the registry lists and this table does not stays undefined in the fake.
const FAKE_DIAGNOSTICS: [(&str, &str, f64, f64); 5] = [
    ("spearman", "spearman", 0.6, 0.3),
    ("collision_auprc_gain", "col_auprc", 0.05, 0.05),
    ("collision_top_decile_lift", "col_lift", 5.0, 2.0),
    ("contact_auprc_gain", "con_auprc", 0.4, 0.1),
    ("contact_top_decile_lift", "con_lift", 2.5, 0.5),
];

fn fake_diagnostics(u: &dyn Fn(&str) -> f64) -> Diagnostics {
    let mut d = Diagnostics::undefined("");
    for (name, draw, lo, span) in FAKE_DIAGNOSTICS {
        if let Some(m) = d.metric_mut(name) {
            *m = Metric::value(lo + span * u(draw));
        }
    }
    d
}

/// A CSV field as Python's `csv.writer` writes it: quoted when it holds a comma, quote or newline.
fn quoted(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// A CSV cell as the Python writer formats it (`protocol._fmt`): empty for null or absent,
/// `true`/`false`, shortest round-trip numbers, strings as they are.
fn cell(x: Option<&serde_json::Value>) -> String {
    use serde_json::Value;
    match x {
        None | Some(Value::Null) => String::new(),
        Some(Value::String(s)) => quoted(s),
        Some(v) => quoted(&v.to_string()),
    }
}

/// `conditions.csv` (docs/evaluation.md §5): the registry's columns (`diagnostics.json`), each a
/// key of the condition's object but the ones the writers fill (as `protocol.conditions_csv`).
pub fn conditions_csv(s: &EvalSummary) -> anyhow::Result<String> {
    let columns = conditions_csv_columns();
    let mut out = columns.join(",");
    out.push('\n');
    for (name, c) in &s.conditions {
        let mut row = serde_json::to_value(c)?;
        if let Some(obj) = row.as_object_mut() {
            obj.insert("condition".into(), name.clone().into());
            for (column, cause) in
                [("base_contact_failures", "base_contact"), ("physics_failures", "physics_failure")]
            {
                obj.insert(column.into(), c.failure_causes.get(cause).copied().into());
            }
        }
        let cells: Vec<String> = columns.iter().map(|col| cell(row.get(col))).collect();
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    Ok(out)
}

/// `diagnostics.csv`: one row per (clean condition or `clean_pooled`, diagnostic of the
/// registry); the registry's columns, each a key of the metric's object but `condition` and
/// `metric`.
pub fn diagnostics_csv(s: &EvalSummary) -> anyhow::Result<String> {
    let columns = diagnostics_csv_columns();
    let mut out = columns.join(",");
    out.push('\n');
    let per_condition = s
        .conditions
        .iter()
        .filter_map(|(name, c)| Some((name.as_str(), c.diagnostics.as_ref()?)))
        .chain(s.diagnostics.as_ref().map(|d| ("clean_pooled", &d.clean_pooled)));
    for (name, d) in per_condition {
        for key in diagnostic_names() {
            let Some(m) = d.metric(key) else { continue };
            let mut row = serde_json::to_value(m)?;
            if let Some(obj) = row.as_object_mut() {
                obj.insert("condition".into(), name.into());
                obj.insert("metric".into(), (*key).into());
            }
            let cells: Vec<String> = columns.iter().map(|col| cell(row.get(col))).collect();
            out.push_str(&cells.join(","));
            out.push('\n');
        }
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::path::Path;

    /// The cells of a CSV (no quoted commas in these files but the reasons, which have none).
    fn cells(text: &str) -> Vec<Vec<String>> {
        text.lines().map(|l| l.split(',').map(str::to_string).collect()).collect()
    }

    #[test]
    fn the_fake_values_name_registry_diagnostics() {
        // A rename in diagnostics.json must not leave the fake setting nothing.
        for (name, ..) in FAKE_DIAGNOSTICS {
            assert!(diagnostic_names().contains(&name), "{name} is not in diagnostics.json");
        }
    }

    #[test]
    fn csvs_equal_the_python_writers() {
        // The same summary through the Rust writer and through the Python one (the golden files):
        // same columns, same rows, same values (numbers compared as numbers).
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/data/eval_example");
        let read = |name: &str| crate::files::read_to_string(dir.join(name)).unwrap();
        let s = EvalSummary::from_json_str(&read("summary.json")).unwrap();
        for (name, ours) in
            [("conditions.csv", conditions_csv(&s)), ("diagnostics.csv", diagnostics_csv(&s))]
                .map(|(n, t)| (n, t.unwrap()))
        {
            let (ours, theirs) = (cells(&ours), cells(&read(name)));
            assert_eq!(ours.len(), theirs.len(), "{name}");
            assert_eq!(ours[0], theirs[0], "{name}: header");
            for (a, b) in ours.iter().flatten().zip(theirs.iter().flatten()) {
                match (a.parse::<f64>(), b.parse::<f64>()) {
                    (Ok(x), Ok(y)) => assert_eq!(x, y, "{name}: {a} vs {b}"),
                    _ => assert_eq!(a, b, "{name}"),
                }
            }
        }
    }
}
