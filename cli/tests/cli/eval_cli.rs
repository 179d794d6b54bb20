//! `psc eval` through the real binary with the fake backend (`PSC_BACKEND=fake`): checkpoint
//! choice, output location, and every bad-input path (exit 2, nothing written). The real JAX
//! evaluation is exercised by tests/test_eval_cli.py.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::{code, fake_config, fake_psc, output_text as text};

fn psc(dir: &Path, args: &[&str]) -> Output {
    fake_psc(dir, args).output().expect("run psc")
}

fn trained() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().expect("tmp");
    std::fs::write(tmp.path().join("cfg.toml"), fake_config(6, 3)).expect("cfg");
    let o = psc(tmp.path(), &["train", "--config", "cfg.toml", "--out", "run"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    let run = tmp.path().join("run");
    (tmp, run)
}

fn summary(path: &Path) -> serde_json::Value {
    common::read_json(path)
}

#[test]
fn evaluates_last_checkpoint_into_eval_dir() {
    let (tmp, run) = trained();
    let o = psc(tmp.path(), &["eval", "run", "--set", "eval.num_envs=12"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    let s = summary(&run.join("eval/summary.json"));
    assert_eq!(s["checkpoint"]["id"], "iter_000006");
    assert_eq!(s["backend"], "fake");
    let names: Vec<&String> = s["conditions"].as_object().expect("conditions").keys().collect();
    assert_eq!(names.len(), 6);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("iter_000006 (iteration 6) — 12 envs"), "{out}");
    for c in ["clean_v1", "clean_v2", "clean_v3", "noise_v1", "noise_v2", "noise_v3"] {
        assert!(out.lines().any(|l| l.starts_with(c)), "{c} missing:\n{out}");
    }
}

#[test]
fn named_checkpoint_is_evaluated_next_to_the_final_evaluation() {
    let (tmp, run) = trained();
    let o = psc(tmp.path(), &["eval", "run", "--checkpoint", "3"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert!(!run.join("eval/summary.json").exists(), "the final evaluation's place is kept");
    let dir = run.join("eval/iter_000003");
    assert_eq!(summary(&dir.join("summary.json"))["checkpoint"]["id"], "iter_000003");
    assert!(dir.join("conditions.csv").is_file() && dir.join("diagnostics.csv").is_file());
    assert!(String::from_utf8_lossy(&o.stdout).contains("iter_000003 (iteration 3)"));
}

#[test]
fn runtime_overrides_are_accepted_as_for_the_real_evaluation() {
    let (tmp, run) = trained();
    let o = psc(tmp.path(), &["eval", "run", "--set", "runtime.platform=cpu"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert!(run.join("eval/summary.json").is_file());
}

#[test]
fn every_condition_of_the_occupancy_list_is_evaluated_and_reported() {
    let (tmp, run) = trained();
    let o = psc(tmp.path(), &["eval", "run", "--set", "eval.occupancy=[1, 2, 3, 4]"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    let rows: Vec<&str> =
        out.lines().filter(|l| l.starts_with("clean_v") || l.starts_with("noise_v")).collect();
    assert_eq!(rows.len(), 8, "{out}");
    let s = summary(&run.join("eval/summary.json"));
    let mean = s["mean_success_pct"].as_f64().expect("mean");
    let o = psc(tmp.path(), &["report", "run", "--out", "rep"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    let md = std::fs::read_to_string(tmp.path().join("rep/report.md")).expect("report.md");
    // The per-seed table has both v4 rows (the comparison tables list v4 too, without a paper value).
    assert_eq!(md.matches("| v4 | **").count(), 2, "clean_v4 and noise_v4:\n{md}");
    // Table 2's per-seed mean is the mean over all eight conditions, as psc eval's.
    assert!(md.contains(&format!("**{mean:.2}**")), "mean {mean:.2}:\n{md}");
    let csv = std::fs::read_to_string(tmp.path().join("rep/runs.csv")).expect("runs.csv");
    assert_eq!(csv.lines().count(), 1 + 8, "{csv}");
}

#[test]
fn bad_input_exits_2_and_writes_nothing() {
    let (tmp, run) = trained();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["eval", "nowhere"], "not a directory"),
        (vec!["eval", "."], "not a PSC run directory"),
        (vec!["eval", "run", "--checkpoint", "5"], "no complete checkpoint iter_000005"),
        (vec!["eval", "run", "--set", "env.num_envs=4"], "only eval.*, runtime.*"),
        (vec!["eval", "run", "--set", "eval.num_envz=4"], "unknown config key"),
    ];
    for (args, want) in cases {
        let o = psc(tmp.path(), &args);
        assert_eq!(code(&o), 2, "{args:?}: {}", text(&o));
        assert!(text(&o).contains(want), "{args:?}: want `{want}` in\n{}", text(&o));
    }
    // A tampered checkpoint file fails its checksum.
    let state = run.join("checkpoints/iter_000006/curriculum.json");
    std::fs::write(&state, "{\"tampered\": true}").expect("tamper");
    let o = psc(tmp.path(), &["eval", "run"]);
    assert_eq!(code(&o), 2, "{}", text(&o));
    assert!(text(&o).contains("is corrupt"), "{}", text(&o));
    assert!(!run.join("eval").exists(), "nothing written on bad input");
}
