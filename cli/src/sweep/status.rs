//! How far a planned run got, read from its run directory (docs/architecture.md "Run directory"):
//! `manifest.json` (`iteration` = PPO iterations completed), `checkpoints/iter_NNNNNN/` (complete
//! once it holds its `manifest.json`: checkpoints are written to a temp dir and renamed) and
//! `eval/summary.json`. This decides what a (re-)run of the sweep does with each run.

use std::path::{Path, PathBuf};

use crate::sweep::plan::{PlannedRun, lookup, same_value};

/// What the sweep will do with a run.
#[derive(Debug, Clone, PartialEq)]
pub enum RunStatus {
    /// No run directory yet: `psc train`.
    New,
    /// A run directory without a complete checkpoint (killed before its first one): train again
    /// from scratch (the old log is kept at the top of the new one).
    Restart { reason: String },
    /// Interrupted after a complete checkpoint: `psc resume`.
    Resumable { checkpoint: u64 },
    /// Trained to the configured iteration count but not evaluated: `psc eval`.
    Trained { iteration: u64 },
    /// Trained and (when the sweep evaluates) evaluated: skipped.
    Done { iteration: u64 },
    /// The run directory belongs to a different config than the spec asks for: refused, since
    /// resuming it would silently mix two experiments.
    Conflict { reason: String },
    /// A student whose teacher has not finished training: not started.
    WaitingForTeacher { reason: String },
}

impl RunStatus {
    /// One word or phrase for the plan table.
    pub fn describe(&self) -> String {
        match self {
            RunStatus::New => "new".into(),
            RunStatus::Restart { reason } => format!("restart ({reason})"),
            RunStatus::Resumable { checkpoint } => format!("resumable at iteration {checkpoint}"),
            RunStatus::Trained { iteration } => format!("trained ({iteration} it.), needs eval"),
            RunStatus::Done { iteration } => format!("done ({iteration} it.)"),
            RunStatus::Conflict { reason } => format!("CONFLICT: {reason}"),
            RunStatus::WaitingForTeacher { reason } => {
                format!("waiting for its teacher ({reason})")
            }
        }
    }

    pub fn is_done(&self) -> bool {
        matches!(self, RunStatus::Done { .. })
    }
}

/// Completed (and checkpointed) iterations recorded in `RUN_DIR/manifest.json` (`iteration`),
/// if readable.
pub fn manifest_iteration(run_dir: &Path) -> Option<u64> {
    let text = crate::files::read_to_string(run_dir.join("manifest.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v.get("iteration").and_then(serde_json::Value::as_u64)
}

/// The iteration of the latest complete checkpoint (`checkpoints/iter_NNNNNN/manifest.json`).
pub fn latest_checkpoint(run_dir: &Path) -> Option<u64> {
    let entries = std::fs::read_dir(run_dir.join("checkpoints")).ok()?;
    entries
        .filter_map(Result::ok)
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let it: u64 = name.strip_prefix("iter_")?.parse().ok()?;
            e.path().join("manifest.json").is_file().then_some(it)
        })
        .max()
}

/// `RUN_DIR/eval/summary.json`.
pub fn eval_summary_path(run_dir: &Path) -> PathBuf {
    run_dir.join("eval").join("summary.json")
}

/// Whether the run has a readable evaluation summary of its last checkpoint: a summary of an
/// earlier (intermediate) checkpoint — `psc eval RUN --checkpoint N` — does not count.
pub fn is_evaluated(run_dir: &Path) -> bool {
    let Some(v) = crate::files::read_to_string(eval_summary_path(run_dir))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .filter(serde_json::Value::is_object)
    else {
        return false;
    };
    let evaluated =
        v.pointer("/checkpoint/iteration").and_then(serde_json::Value::as_u64).or_else(|| {
            let id = v.get("checkpoint_id")?.as_str()?;
            let rest = &id[id.find("iter_")? + 5..];
            rest.chars().take_while(char::is_ascii_digit).collect::<String>().parse().ok()
        });
    match (evaluated, manifest_iteration(run_dir)) {
        (Some(e), Some(trained)) => e == trained,
        _ => true, // a summary that does not say which checkpoint: as before
    }
}

/// Inspect a planned run's directory.
pub fn inspect(run: &PlannedRun, eval: bool) -> RunStatus {
    let dir = &run.run_dir;
    let waiting = || run.teacher.as_deref().and_then(teacher_unfinished);
    if !dir.exists() {
        return match waiting() {
            Some(reason) => RunStatus::WaitingForTeacher { reason },
            None => RunStatus::New,
        };
    }
    if let Some(reason) = config_conflict(run) {
        return RunStatus::Conflict { reason };
    }
    // Only the run manifest says how far a run got: it is written after its checkpoint is
    // published, so a kill between the two leaves a newer checkpoint dir than the manifest names,
    // and `psc eval`/`psc resume` follow the manifest (resume redoes those iterations).
    let trained_to = manifest_iteration(dir).unwrap_or(0);
    if trained_to >= run.iterations {
        return if eval && !is_evaluated(dir) {
            RunStatus::Trained { iteration: trained_to }
        } else {
            RunStatus::Done { iteration: trained_to }
        };
    }
    match manifest_iteration(dir).filter(|&i| i > 0).or_else(|| latest_checkpoint(dir)) {
        Some(checkpoint) => RunStatus::Resumable { checkpoint },
        None => match waiting() {
            Some(reason) => RunStatus::WaitingForTeacher { reason },
            None => RunStatus::Restart { reason: "no complete checkpoint".into() },
        },
    }
}

/// Why the teacher run at `dir` cannot be distilled from yet (`None`: it finished, or is a
/// shipped model).
fn teacher_unfinished(dir: &Path) -> Option<String> {
    let text = match crate::files::read_to_string(dir.join("manifest.json")) {
        Ok(t) => t,
        Err(_) => return Some(format!("{} has not started", dir.display())),
    };
    let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
    let flag = |k: &str| v.get(k).and_then(serde_json::Value::as_bool).unwrap_or(false);
    if flag("finished") || flag("model") {
        return None;
    }
    Some(format!(
        "{} is at iteration {} of {}",
        dir.display(),
        v.get("iteration").and_then(serde_json::Value::as_u64).unwrap_or(0),
        v.get("iterations_total").map_or_else(|| "?".into(), ToString::to_string)
    ))
}

/// If the run dir's `config.resolved.toml` disagrees with the config this invocation resolves for
/// it (the seed, a key the sweep overrides, or anything the base config or a default gives), say
/// so, naming every differing key.
fn config_conflict(run: &PlannedRun) -> Option<String> {
    let reason = first_conflict(run)?;
    let keys = crate::files::read_to_string(run.run_dir.join("config.resolved.toml"))
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .zip(run.resolved_config.parse::<toml::Table>().ok())
        .map(|(have, want)| {
            let mut keys = Vec::new();
            differences(&have, &want, "", &mut keys);
            keys
        })
        .unwrap_or_default();
    if keys.len() > 1 {
        Some(format!("{reason}; differing keys: {}", keys.join(", ")))
    } else {
        Some(reason)
    }
}

/// Every dotted key at which two TOML tables differ, in order.
pub fn differences(have: &toml::Table, want: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    let keys: std::collections::BTreeSet<&String> = have.keys().chain(want.keys()).collect();
    let empty = toml::Table::new();
    for key in keys {
        let path = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
        match (have.get(key), want.get(key)) {
            (Some(toml::Value::Table(a)), Some(toml::Value::Table(b))) => {
                differences(a, b, &path, out)
            }
            (Some(toml::Value::Table(a)), None) => differences(a, &empty, &path, out),
            (None, Some(toml::Value::Table(b))) => differences(&empty, b, &path, out),
            (Some(a), Some(b)) if same_value(a, b) => {}
            _ => out.push(path),
        }
    }
}

/// The first way the run dir's config disagrees with the spec's, in words.
fn first_conflict(run: &PlannedRun) -> Option<String> {
    let text = crate::files::read_to_string(run.run_dir.join("config.resolved.toml")).ok()?;
    let Ok(resolved) = text.parse::<toml::Table>() else {
        return Some("config.resolved.toml is not valid TOML".into());
    };
    if let Some(seed) = resolved.get("seed").and_then(toml::Value::as_integer)
        && seed as u64 != run.seed
    {
        return Some(format!("its config has seed {seed}, the sweep asks for {}", run.seed));
    }
    if let Some(its) = lookup(&resolved, "run.iterations").and_then(toml::Value::as_integer)
        && its as u64 != run.iterations
    {
        return Some(format!(
            "its config trains {its} iterations, the sweep asks for {} (a different --set run.iterations?)",
            run.iterations
        ));
    }
    // The last override of a key is the one in force.
    let mut seen = std::collections::BTreeSet::new();
    for o in run.overrides.iter().rev() {
        if !seen.insert(o.key.as_str()) {
            continue;
        }
        match lookup(&resolved, &o.key) {
            Some(v) if crate::sweep::plan::holds(v, &o.value) => {}
            Some(v) => {
                return Some(format!(
                    "its config has {} = {}, the sweep asks for {}",
                    o.key,
                    crate::sweep::spec::toml_inline(v),
                    crate::sweep::spec::toml_inline(&o.value)
                ));
            }
            None => return Some(format!("its config has no key {}", o.key)),
        }
    }
    // Everything else: the base config (or a default) changed between two invocations.
    let Ok(wanted) = run.resolved_config.parse::<toml::Table>() else {
        return Some("the sweep's own resolved config does not parse".into());
    };
    first_difference(&resolved, &wanted, "").map(|(key, have, want)| {
        format!(
            "its config has {key} = {have}, the sweep's base config now gives {want} (was the base \
             config edited? a cohort must not mix two experiments)"
        )
    })
}

/// The first dotted key at which two TOML tables differ, with both values (`(absent)` for none).
fn first_difference(
    have: &toml::Table,
    want: &toml::Table,
    prefix: &str,
) -> Option<(String, String, String)> {
    let show = |v: Option<&toml::Value>| {
        v.map_or_else(|| "(absent)".to_string(), crate::sweep::spec::toml_inline)
    };
    let keys: std::collections::BTreeSet<&String> = have.keys().chain(want.keys()).collect();
    for key in keys {
        let path = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
        match (have.get(key), want.get(key)) {
            (Some(toml::Value::Table(a)), Some(toml::Value::Table(b))) => {
                if let Some(d) = first_difference(a, b, &path) {
                    return Some(d);
                }
            }
            // A whole section on one side only: name its first key.
            (Some(toml::Value::Table(a)), None) => {
                return first_difference(a, &toml::Table::new(), &path);
            }
            (None, Some(toml::Value::Table(b))) => {
                return first_difference(&toml::Table::new(), b, &path);
            }
            (Some(a), Some(b)) if same_value(a, b) => {}
            (a, b) => return Some((path, show(a), show(b))),
        }
    }
    None
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::sweep::spec::Override;

    fn run(dir: &Path) -> PlannedRun {
        PlannedRun {
            index: 0,
            label: "psc".into(),
            method: "psc".into(),
            seed: 13,
            run_dir: dir.join("psc/seed_13"),
            overrides: vec![Override::parse_cli("curriculum.method=psc").unwrap()],
            iterations: 8,
            curriculum: "psc".into(),
            resolved_config: "seed = 13\n[curriculum]\nmethod = \"psc\"\n".into(),
            teacher: None,
        }
    }

    #[test]
    fn a_student_waits_for_an_unfinished_teacher() {
        let d = tempfile::tempdir().unwrap();
        let mut r = run(d.path());
        let teacher = d.path().join("teachers/psc/seed_13");
        r.teacher = Some(teacher.clone());
        let st = inspect(&r, true);
        assert!(
            matches!(&st, RunStatus::WaitingForTeacher { reason } if reason.contains("has not started")),
            "{st:?}"
        );
        write(
            &teacher.join("manifest.json"),
            r#"{"iteration": 3, "iterations_total": 8, "finished": false}"#,
        );
        assert!(st.describe().starts_with("waiting for its teacher"));
        let st = inspect(&r, true);
        assert!(
            matches!(&st, RunStatus::WaitingForTeacher { reason } if reason.contains("iteration 3 of 8")),
            "{st:?}"
        );
        write(&teacher.join("manifest.json"), r#"{"iteration": 8, "finished": true}"#);
        assert_eq!(inspect(&r, true), RunStatus::New);
        write(&teacher.join("manifest.json"), r#"{"iteration": 8, "model": true}"#);
        assert_eq!(inspect(&r, true), RunStatus::New);
    }

    fn write(p: &Path, text: &str) {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
    }

    #[test]
    fn walks_through_the_life_of_a_run() {
        let d = tempfile::tempdir().unwrap();
        let r = run(d.path());
        assert_eq!(inspect(&r, true), RunStatus::New);
        std::fs::create_dir_all(&r.run_dir).unwrap();
        assert!(matches!(inspect(&r, true), RunStatus::Restart { .. }));
        write(
            &r.run_dir.join("config.resolved.toml"),
            "seed = 13\n[curriculum]\nmethod = \"psc\"\n",
        );
        write(&r.run_dir.join("manifest.json"), r#"{"iteration": 5}"#);
        // A checkpoint being written (no manifest yet) does not count.
        std::fs::create_dir_all(r.run_dir.join("checkpoints/iter_000006")).unwrap();
        write(&r.run_dir.join("checkpoints/iter_000004/manifest.json"), "{}");
        write(&r.run_dir.join("manifest.json"), r#"{"iteration": 4}"#);
        assert_eq!(inspect(&r, true), RunStatus::Resumable { checkpoint: 4 });
        // Killed between publishing the final checkpoint and updating the manifest: not trained
        // (the manifest still names iter_000004), so it is resumed, not evaluated at iteration 4.
        write(&r.run_dir.join("checkpoints/iter_000008/manifest.json"), "{}");
        assert_eq!(inspect(&r, true), RunStatus::Resumable { checkpoint: 4 });
        write(&r.run_dir.join("manifest.json"), r#"{"iteration": 8}"#);
        assert_eq!(inspect(&r, true), RunStatus::Trained { iteration: 8 });
        assert_eq!(inspect(&r, false), RunStatus::Done { iteration: 8 });
        // An evaluation of an intermediate checkpoint is not the run's evaluation.
        write(&r.run_dir.join("eval/summary.json"), r#"{"checkpoint_id": "iter_000004"}"#);
        assert_eq!(inspect(&r, true), RunStatus::Trained { iteration: 8 });
        write(
            &r.run_dir.join("eval/summary.json"),
            r#"{"checkpoint_id": "x", "checkpoint": {"iteration": 4}}"#,
        );
        assert_eq!(inspect(&r, true), RunStatus::Trained { iteration: 8 });
        write(&r.run_dir.join("eval/summary.json"), r#"{"checkpoint_id": "iter_000008"}"#);
        assert_eq!(inspect(&r, true), RunStatus::Done { iteration: 8 });
    }

    #[test]
    fn a_run_dir_of_another_config_is_a_conflict() {
        let d = tempfile::tempdir().unwrap();
        let r = run(d.path());
        write(
            &r.run_dir.join("config.resolved.toml"),
            "seed = 13\n[curriculum]\nmethod = \"lp\"\n",
        );
        let s = inspect(&r, true);
        assert!(
            matches!(&s, RunStatus::Conflict { reason } if reason.contains("curriculum.method")),
            "{s:?}"
        );
        write(
            &r.run_dir.join("config.resolved.toml"),
            "seed = 19\n[curriculum]\nmethod = \"psc\"\n",
        );
        assert!(
            matches!(inspect(&r, true), RunStatus::Conflict { reason } if reason.contains("seed"))
        );
        write(
            &r.run_dir.join("config.resolved.toml"),
            "seed = 13\n[run]\niterations = 4\n[curriculum]\nmethod = \"psc\"\n",
        );
        let s = inspect(&r, true);
        assert!(
            matches!(&s, RunStatus::Conflict { reason } if reason.contains("trains 4 iterations")),
            "{s:?}"
        );
        // A key no override names: the base config was edited between two invocations.
        write(
            &r.run_dir.join("config.resolved.toml"),
            "seed = 13\n[curriculum]\nmethod = \"psc\"\n[env]\nnum_envs = 64\n",
        );
        let s = inspect(&r, true);
        assert!(
            matches!(&s, RunStatus::Conflict { reason }
                if reason.contains("env.num_envs = 64") && reason.contains("(absent)")),
            "{s:?}"
        );
    }
}
