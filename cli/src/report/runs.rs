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
            Ok(s) => match (inconsistency(&s), not_its_own(dir, &s)) {
                (None, None) => (Some(s), None),
                (Some(why), _) => (None, Some(format!("eval/summary.json is inconsistent: {why}"))),
                // A summary copied from another run: its numbers are not this run's.
                (None, Some(why)) => {
                    (None, Some(format!("eval/summary.json is not this run's: {why}")))
                }
            },
            Err(e) => (None, Some(format!("eval/summary.json is unreadable: {e:#}"))),
        },
    }
}

/// Where an evaluation summary's numbers contradict one another or leave their range (None: they
/// agree): per condition `successes + failures = episodes`, `success_pct` = 100 · successes /
/// episodes (absent exactly when there are no episodes) within 0–100, `mean_success_pct` within
/// 0–100; in each breakdown (per level, sub-terrain kind, command) no row with more failures than
/// episodes (or successes + failures ≠ episodes where it counts both); every critic diagnostic
/// within its registry range (Spearman in [−1, 1], …) and its prevalence and AP within [0, 1].
pub fn inconsistency(s: &EvalSummary) -> Option<String> {
    let in_range = |p: f64| p.is_finite() && (0.0..=100.0).contains(&p);
    for (name, c) in &s.conditions {
        if let Some(why) = breakdown_problem(c) {
            return Some(format!("condition {name}: {why}"));
        }
        if let Some(why) = c.diagnostics.as_ref().and_then(diagnostics_problem) {
            return Some(format!("condition {name}: {why}"));
        }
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
    if let Some(why) = s.diagnostics.as_ref().and_then(|d| diagnostics_problem(&d.clean_pooled)) {
        return Some(format!("clean_pooled: {why}"));
    }
    None
}

/// A breakdown row with more failures (or successes) than episodes, or a level's success rate
/// outside 0–100.
fn breakdown_problem(c: &crate::eval_summary::ConditionResult) -> Option<String> {
    // Per breakdown: its rows as (label, episodes, failures, successes where it has them).
    type Rows = Vec<(String, u64, u64, Option<u64>)>;
    let mut tables: Vec<(&str, Rows)> = Vec::new();
    if let Some(f) = &c.failures_by_level {
        if f.len() != c.episodes_by_level.len() {
            return Some(format!(
                "failures_by_level has {} levels, episodes_by_level {}",
                f.len(),
                c.episodes_by_level.len()
            ));
        }
        let rows = c.episodes_by_level.iter().zip(f);
        tables.push((
            "level",
            rows.enumerate().map(|(i, (&e, &f))| (i.to_string(), e, f, None)).collect(),
        ));
    }
    if let Some(t) = &c.by_type {
        tables.push((
            "type",
            t.iter().map(|t| (t.kind.clone(), t.episodes, t.failures, Some(t.successes))).collect(),
        ));
    }
    if let Some(t) = &c.by_command {
        let rows = t
            .iter()
            .map(|t| (format!("{:?}", t.command), t.episodes, t.failures, Some(t.successes)));
        tables.push(("command", rows.collect()));
    }
    for (what, rows) in tables {
        for (row, e, f, s) in rows {
            if f > e || s.is_some_and(|s| s.checked_add(f) != Some(e)) {
                let s = s.map_or_else(String::new, |s| format!("{s} successes + "));
                return Some(format!("{what} {row}: {s}{f} failures of {e} episodes"));
            }
        }
    }
    let bad_pct = c
        .success_pct_by_level
        .iter()
        .flatten()
        .find(|p| !(p.is_finite() && (0.0..=100.0).contains(*p)));
    bad_pct.map(|p| format!("a level's success_pct {p} is outside 0–100"))
}

/// A defined diagnostic outside its registry range (or not finite), or a prevalence or AP outside
/// [0, 1].
fn diagnostics_problem(d: &crate::eval_summary::Diagnostics) -> Option<String> {
    for spec in crate::eval_summary::diagnostics() {
        let Some(m) = d.metric(&spec.name) else { continue };
        let [lo, hi] = spec.range;
        if let Some(v) = m.value
            && !(v.is_finite() && lo.is_none_or(|lo| v >= lo) && hi.is_none_or(|hi| v <= hi))
        {
            let show =
                |b: Option<f64>, inf: &str| b.map_or_else(|| inf.to_string(), |b| b.to_string());
            return Some(format!(
                "{} = {v} is outside its range [{}, {}]",
                spec.name,
                show(lo, "−∞"),
                show(hi, "∞")
            ));
        }
        for (what, x) in [("prevalence", m.prevalence), ("auprc", m.auprc)] {
            if let Some(x) = x
                && !(x.is_finite() && (0.0..=1.0).contains(&x))
            {
                return Some(format!("{} {what} {x} is outside [0, 1]", spec.name));
            }
        }
    }
    None
}

/// Why a parsed summary is not the run's own evaluation (None: it is, or the run dir has no psc
/// manifest to check it against): of a checkpoint the run has, by the sha256 of that checkpoint's
/// manifest (the file's, or the digest the run manifest records for its last checkpoint, whose
/// files may be gone: results/ keeps none); and of the run's config — seed, method, terrain, control
/// step, safety discount and critic (what `psc eval --set` cannot change). A shipped model's
/// summary is its training run's (`psc model` copies it; the model's checkpoint is rewritten with
/// the parameters only): for a model the checkpoint's iteration and env steps are compared.
pub fn not_its_own(dir: &Path, s: &EvalSummary) -> Option<String> {
    let manifest = crate::run_dir::psc_manifest(dir)?;
    let rel = format!("checkpoints/{}", s.checkpoint_id);
    if manifest.model {
        if manifest.last_checkpoint.as_deref() != Some(rel.as_str())
            || s.checkpoint.iteration.is_some_and(|i| i != manifest.iteration)
            || s.checkpoint.env_steps.is_some_and(|e| e != manifest.env_steps)
        {
            return Some(format!(
                "it evaluates {} ({} env steps), the model is {} ({} env steps)",
                s.checkpoint_id,
                s.checkpoint.env_steps.map_or_else(|| "?".into(), |e| e.to_string()),
                manifest.last_checkpoint.as_deref().unwrap_or("no checkpoint"),
                manifest.env_steps
            ));
        }
    } else if let Some(got) = &s.checkpoint_manifest_sha256 {
        let file = dir.join(&rel).join(crate::checkpoint::MANIFEST_FILE);
        let want = match crate::files::read(&file) {
            Ok(bytes) => Some(crate::checkpoint::sha256_bytes(&bytes)),
            Err(_) if manifest.last_checkpoint.as_deref() == Some(rel.as_str()) => {
                manifest.last_checkpoint_sha256.clone()
            }
            Err(_) => None,
        };
        match want {
            None => {
                return Some(format!(
                    "it evaluates {}, a checkpoint this run does not have",
                    s.checkpoint_id
                ));
            }
            Some(want) if &want != got => {
                return Some(format!(
                    "it evaluates a checkpoint whose manifest has sha256 {got}; this run's {} has {want}",
                    s.checkpoint_id
                ));
            }
            Some(_) => {}
        }
    }
    let text = crate::files::read_to_string(dir.join("config.resolved.toml")).ok()?;
    let cfg = crate::config::Config::from_run_toml_str(&text, &[]).ok()?;
    let want = crate::eval_summary::protocol_config(&cfg);
    let have = &s.config;
    let differs: Vec<&str> = [
        ("seed", have.seed == want.seed),
        ("method", have.method == want.method),
        ("terrain", have.terrain == want.terrain),
        ("control_dt", (have.control_dt - want.control_dt).abs() <= 1e-9),
        ("safety_discount", (have.safety_discount - want.safety_discount).abs() <= 1e-12),
        ("safety_critic", have.safety_critic == want.safety_critic),
    ]
    .into_iter()
    .filter_map(|(k, same)| (!same).then_some(k))
    .collect();
    (!differs.is_empty()).then(|| {
        format!(
            "its config differs from the run's config.resolved.toml in {} (seed {} / method {} in \
             the summary, {} / {} in the run)",
            differs.join(", "),
            have.seed,
            have.method,
            want.seed,
            want.method
        )
    })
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
