//! Finding runs and reading what the report needs from them.
//!
//! A run is a directory holding `manifest.json` and `config.resolved.toml` (docs/architecture.md
//! "Run directory"). Its condition label is the sweep's run name — the parent directory of a
//! `seed_<s>` directory (`psc`, `psc_alpha0.01`) — else the config's `curriculum.method`; its seed
//! is the config's `seed`. Its evaluation is `eval/summary.json` in the one summary schema
//! ([`crate::eval_summary`], docs/evaluation.md §5): the conditions, their success and critic
//! diagnostics come from there. A summary that is absent or not the schema is reported, never
//! guessed at.

use std::path::{Path, PathBuf};
use std::sync::LazyLock;

use serde::Serialize;

pub use crate::eval_summary::EvalSummary;

/// Critic diagnostics: key in the summary, label in the tables, decimals shown — the registry's
/// (`jax_pipeline/evaluation/diagnostics.json`, [`crate::eval_summary::diagnostics`]), in its order.
pub static DIAGNOSTICS: LazyLock<Vec<(&'static str, &'static str, usize)>> = LazyLock::new(|| {
    crate::eval_summary::diagnostics()
        .iter()
        .map(|d| (d.name.as_str(), d.label.as_str(), d.decimals))
        .collect()
});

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
    /// A student's teacher (`psc distill`: the manifest's `teacher`), with the teacher's own
    /// evaluation when its run dir still has one.
    pub teacher: Option<TeacherInfo>,
}

/// The teacher of a student run, as its manifest records it.
#[derive(Debug, Clone, Serialize)]
pub struct TeacherInfo {
    pub dir: PathBuf,
    /// `curriculum.method` the teacher was trained with.
    pub method: String,
    pub seed: u64,
    pub iteration: u64,
    pub eval: Option<EvalSummary>,
    /// Why `eval` is `None`.
    pub eval_problem: Option<String>,
}

/// A run's `eval/summary.json`, or why there is none.
fn read_eval(dir: &Path) -> (Option<EvalSummary>, Option<String>) {
    let path = crate::sweep::status::eval_summary_path(dir);
    // A FIFO or device in its place would block the read forever: only a regular file is read.
    match crate::files::read_to_string(&path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            (None, Some("no eval/summary.json".to_string()))
        }
        Err(e) => (None, Some(format!("eval/summary.json: {e}"))),
        Ok(t) => match EvalSummary::from_json_str(&t) {
            // Numbers that contradict one another are stated, never tabled (or bolded as best).
            Ok(s) => match inconsistency(&s) {
                None => (Some(s), None),
                Some(why) => (None, Some(format!("eval/summary.json is inconsistent: {why}"))),
            },
            Err(e) => (None, Some(format!("eval/summary.json is unreadable: {e:#}"))),
        },
    }
}

/// Where an evaluation summary's numbers contradict one another (None: they agree): per
/// condition `successes + failures = episodes`, `success_pct` = 100 · successes / episodes (absent
/// exactly when there are no episodes) within 0–100, and `mean_success_pct` within 0–100.
pub fn inconsistency(s: &EvalSummary) -> Option<String> {
    let in_range = |p: f64| p.is_finite() && (0.0..=100.0).contains(&p);
    for (name, c) in &s.conditions {
        if c.successes.checked_add(c.failures) != Some(c.episodes) {
            return Some(format!(
                "condition {name}: {} successes + {} failures ≠ {} episodes",
                c.successes, c.failures, c.episodes
            ));
        }
        match (c.success_pct, c.episodes) {
            (None, 0) => {}
            (None, n) => return Some(format!("condition {name}: no success_pct for {n} episodes")),
            (Some(p), 0) => {
                return Some(format!("condition {name}: success_pct {p} for 0 episodes"));
            }
            (Some(p), n) => {
                let want = 100.0 * c.successes as f64 / n as f64;
                if !in_range(p) || (p - want).abs() > 1e-6 * want.max(1.0) {
                    return Some(format!(
                        "condition {name}: success_pct {p}, but {} of {n} episodes succeeded \
                         ({want:.4} %)",
                        c.successes
                    ));
                }
            }
        }
    }
    if let Some(m) = s.mean_success_pct
        && !in_range(m)
    {
        return Some(format!("mean_success_pct {m} is outside 0–100"));
    }
    None
}

/// Warnings for runs of one label whose training configs differ (anything but `seed`, `[eval]`
/// and `[runtime]`): a label's seeds must be one experiment. Names the label, the two run dirs
/// and the differing keys.
pub fn mixed_label_warnings(runs: &[RunInfo]) -> Vec<String> {
    let training = |dir: &Path| -> Option<toml::Table> {
        let mut t: toml::Table =
            crate::files::read_to_string(dir.join("config.resolved.toml")).ok()?.parse().ok()?;
        for key in ["seed", "eval", "runtime"] {
            t.remove(key);
        }
        Some(t)
    };
    let mut out = Vec::new();
    let mut i = 0;
    while i < runs.len() {
        let label = &runs[i].label;
        let group: Vec<&RunInfo> = runs[i..].iter().take_while(|r| &r.label == label).collect();
        i += group.len();
        let Some(first) = training(&group[0].dir) else { continue };
        for other in &group[1..] {
            let Some(cfg) = training(&other.dir) else { continue };
            let mut keys = Vec::new();
            crate::sweep::status::differences(&first, &cfg, "", &mut keys);
            if !keys.is_empty() {
                out.push(format!(
                    "MIXED CONFIGS: runs of {label} were trained under different configs ({} and \
                     {} differ in {}); their seeds are not one experiment",
                    group[0].dir.display(),
                    other.dir.display(),
                    keys.join(", ")
                ));
            }
        }
    }
    out
}

/// `manifest.json`'s `teacher` record of a student run (None for a teacher).
fn read_teacher(dir: &Path) -> Option<TeacherInfo> {
    let text = crate::files::read_to_string(dir.join("manifest.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let t = v.get("teacher")?.as_object()?;
    let teacher_dir = PathBuf::from(t.get("run_dir")?.as_str()?);
    let (eval, eval_problem) = read_eval(&teacher_dir);
    let eval_problem = eval_problem.map(|p| format!("{p} ({})", teacher_dir.display()));
    Some(TeacherInfo {
        dir: teacher_dir,
        method: t.get("method").and_then(serde_json::Value::as_str).unwrap_or("unknown").into(),
        seed: t.get("seed").and_then(serde_json::Value::as_u64).unwrap_or(0),
        iteration: t.get("iteration").and_then(serde_json::Value::as_u64).unwrap_or(0),
        eval,
        eval_problem,
    })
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
    warnings.extend(mixed_label_warnings(&found));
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
    let text = crate::files::read_to_string(dir.join("config.resolved.toml"))?;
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
    let (eval, eval_problem) = read_eval(dir);
    Ok(RunInfo {
        dir: dir.to_path_buf(),
        label,
        method,
        seed,
        iteration,
        configured_iterations,
        eval,
        eval_problem,
        teacher: read_teacher(dir),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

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
        // A summary in another schema is a stated problem, not a run with some fields missing.
        let flat = r#"{"checkpoint_id": "iter_000004", "clean_v1": {"success_pct": 90.0}}"#;
        std::fs::create_dir_all(d.path().join("solo/eval")).unwrap();
        std::fs::write(d.path().join("solo/eval/summary.json"), flat).unwrap();
        let (runs, _) = discover(&[d.path().to_path_buf()]).unwrap();
        let why = runs[0].eval_problem.as_deref().unwrap();
        assert!(runs[0].eval.is_none() && why.contains("not the summary schema"), "{why}");
        assert!(discover(&[d.path().join("nope")]).is_err());
        // Two seeds of one label under different training configs are flagged; the seed, [eval]
        // and [runtime] may differ.
        mk("abl/psc_alpha0.01/seed_19", "psc", 19);
        let (_, warnings) = discover(&[d.path().to_path_buf()]).unwrap();
        assert!(warnings.is_empty(), "{warnings:?}");
        let p = d.path().join("abl/psc_alpha0.01/seed_19/config.resolved.toml");
        let text = crate::files::read_to_string(&p).unwrap();
        std::fs::write(&p, text.replace("iterations = 4", "iterations = 4\ncheckpoint_every = 2"))
            .unwrap();
        let (_, warnings) = discover(&[d.path().to_path_buf()]).unwrap();
        assert_eq!(warnings.len(), 1, "{warnings:?}");
        assert!(
            warnings[0].contains("MIXED CONFIGS") && warnings[0].contains("run.checkpoint_every")
        );
    }

    /// A FIFO where the summary should be is not read (a read would block forever).
    #[test]
    fn a_fifo_summary_is_not_read() {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(d.path().join("eval")).unwrap();
        let fifo = std::ffi::CString::new(
            d.path().join("eval/summary.json").to_string_lossy().into_owned(),
        )
        .unwrap();
        // SAFETY: mkfifo on a NUL-terminated path this test owns.
        assert_eq!(unsafe { libc::mkfifo(fifo.as_ptr(), 0o644) }, 0);
        let (eval, why) = read_eval(d.path());
        assert!(eval.is_none());
        assert!(why.unwrap().contains("not a regular file"));
    }

    /// A summary whose numbers contradict one another is a stated problem, never tabled.
    #[test]
    fn inconsistent_summary_numbers_are_flagged() {
        let c = EvalSummary::from_json_str(include_str!(
            "../../../docs/data/eval_example/summary.json"
        ))
        .unwrap();
        assert_eq!(inconsistency(&c), None);
        let mut bad = c.clone();
        bad.conditions[0].1.success_pct = Some(150.0);
        assert!(inconsistency(&bad).unwrap().contains("success_pct 150"));
        let mut bad = c.clone();
        let cond = &mut bad.conditions[0].1;
        cond.successes += 1;
        assert!(inconsistency(&bad).unwrap().contains("≠"));
        let mut bad = c.clone();
        bad.mean_success_pct = Some(-20.0);
        assert!(inconsistency(&bad).unwrap().contains("outside 0–100"));
    }
}
