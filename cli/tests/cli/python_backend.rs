//! The embedded-Python backend through the real `psc` binary, against a tiny throwaway
//! `jax_pipeline` (numpy only) written to a temp dir and selected with `PSC_JAX_PIPELINE`: venv
//! discovery, API_VERSION check, the byte-level array exchange in both directions, Python
//! tracebacks as errors, save/restore through Python, and `call_api` (via `psc terrain`).
//!
//! Needs a venv with numpy: `$PSC_TEST_VENV`, else `<repo>/.venv`, else `$VIRTUAL_ENV`. Without
//! one the tests are skipped with a message, unless `PSC_REQUIRE_PYTHON_TESTS=1` (set by
//! `make test`), where that is a failure.
#![cfg(feature = "python")]

use crate::common;

use common::{code, stderr, test_venv};

use std::path::{Path, PathBuf};
use std::process::Command;

const CONFIG: &str = r#"
seed = 3
[run]
iterations = 5
checkpoint_every = 2
[runtime]
platform = "cpu"
compilation_cache = false
[env]
num_envs = 6
[env.terrain]
num_levels = 2
num_types = 3
max_init_level = 1
[curriculum]
event_buffer_size = 4
"#;

struct Sandbox {
    dir: tempfile::TempDir,
    venv: PathBuf,
}

impl Sandbox {
    fn new() -> Option<Sandbox> {
        let venv = test_venv()?;
        let dir = tempfile::tempdir().expect("tmp");
        common::write_pipeline(dir.path());
        std::fs::write(dir.path().join("cfg.toml"), CONFIG).expect("cfg");
        Some(Sandbox { dir, venv })
    }
    fn path(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }
    fn cmd(&self, args: &[&str]) -> Command {
        let mut c = Command::new(env!("CARGO_BIN_EXE_psc"));
        c.args(args)
            .arg("--venv")
            .arg(&self.venv)
            .current_dir(self.dir.path())
            .env("PSC_JAX_PIPELINE", self.path("pipeline"))
            .env("PSC_PROGRESS", "plain")
            .env_remove("PSC_BACKEND")
            .env_remove("FAKE_PIPELINE_RAISE_AT")
            .env_remove("FAKE_PIPELINE_SLEEP")
            .env_remove("FAKE_PIPELINE_API_VERSION");
        c
    }
}

fn lines(path: &Path) -> Vec<serde_json::Value> {
    common::jsonl(path)
}

fn strip_timing(v: Vec<serde_json::Value>) -> Vec<serde_json::Value> {
    common::without_timing(v)
}

#[test]
fn trains_through_python_and_decodes_arrays() {
    let Some(sb) = Sandbox::new() else { return };
    let o = sb.cmd(&["train", "--config", "cfg.toml", "--out", "run"]).output().expect("run");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let metrics = lines(&sb.path("run/metrics.jsonl"));
    assert_eq!(metrics.len(), 5);
    for (i, m) in metrics.iter().enumerate() {
        assert_eq!(m["debug/iteration"], i as f64);
        // Rust's uniform plan: each of the 3 [L, B] slices sums to 1.
        assert!((m["debug/ctx_sum"].as_f64().expect("f") - 3.0).abs() < 1e-5, "{m}");
        assert_eq!(m["python_seconds"], 0.001);
    }
    let eps = lines(&sb.path("run/episodes.jsonl"));
    assert_eq!(eps.len(), 15);
    let e1 = &eps[1];
    assert_eq!(e1["iteration"], 0);
    assert_eq!(e1["env"], 1);
    assert_eq!(e1["level"], 1);
    assert_eq!(e1["bucket"], 2);
    assert_eq!(e1["length"], 20);
    assert_eq!(e1["terminated"], false);
    assert_eq!(e1["graduated"], true);
    assert_eq!(e1["distance"], 4.5);
    assert_eq!(e1["command"], serde_json::json!([1.0, 0.0, 0.5]));
    assert_eq!(e1["score_cvar"], 0.125);
    assert_eq!(e1["contacts"], 2);
    assert_eq!(e1["events"]["friction"]["replayed_slot"], 2);
    assert_eq!(e1["events"]["push"]["replayed_slot"], serde_json::Value::Null);
    assert_eq!(e1["events"]["push"]["payload"].as_array().expect("payload").len(), 9);
    assert_eq!(e1["events"]["base_com"]["payload"].as_array().expect("payload").len(), 3);
    assert_eq!(eps[2]["env"], 5);
    let alloc = lines(&sb.path("run/allocation.jsonl"));
    assert_eq!(alloc[0]["occupancy"][0][0][0], 6.0 * 24.0);
    assert_eq!(alloc[0]["resets"][2][1][2], 3);
    assert!(sb.path("run/checkpoints/iter_000004/python/state.json").is_file());
    assert!(sb.path("run/checkpoints/iter_000005/python/state.json").is_file());
}

#[test]
fn python_exception_is_a_run_failure_with_traceback_then_resume_matches() {
    let Some(sb) = Sandbox::new() else { return };
    let o = sb
        .cmd(&["train", "--config", "cfg.toml", "--out", "run"])
        .env("FAKE_PIPELINE_RAISE_AT", "3")
        .output()
        .expect("run");
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("Traceback") && err.contains("ValueError: boom at iteration 3"), "{err}");
    assert!(err.contains("iteration 3"), "{err}");
    // Resume from iter_000002 (the Python RNG state comes back through save/restore).
    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o = sb.cmd(&["train", "--config", "cfg.toml", "--out", "straight"]).output().expect("run");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(
        strip_timing(lines(&sb.path("run/metrics.jsonl"))),
        strip_timing(lines(&sb.path("straight/metrics.jsonl")))
    );
    assert_eq!(
        std::fs::read_to_string(sb.path("run/episodes.jsonl")).expect("ep"),
        std::fs::read_to_string(sb.path("straight/episodes.jsonl")).expect("ep")
    );
}

#[test]
fn api_version_mismatch_and_missing_venv_are_bad_input() {
    let Some(sb) = Sandbox::new() else { return };
    let o = sb
        .cmd(&["train", "--config", "cfg.toml", "--out", "run"])
        .env("FAKE_PIPELINE_API_VERSION", "99")
        .output()
        .expect("run");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("API version 99"), "{}", stderr(&o));
    assert!(!sb.path("run").exists(), "nothing written on bad input");

    // A config the learner cannot run is bad input, caught in Rust before Python starts.
    let o = sb
        .cmd(&["train", "--config", "cfg.toml", "--out", "run", "--set", "ppo.minibatches=7"])
        .output()
        .expect("run");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("ppo.minibatches divides"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("Traceback"), "{}", stderr(&o));

    let mut c = Command::new(env!("CARGO_BIN_EXE_psc"));
    let o = c
        .args(["train", "--config", "cfg.toml", "--out", "run", "--venv", "/nonexistent/venv"])
        .current_dir(sb.dir.path())
        .env_remove("PSC_BACKEND")
        .output()
        .expect("run");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("Python environment not found; run `make venv`"), "{}", stderr(&o));
}

#[test]
fn terrain_goes_through_call_api() {
    let Some(sb) = Sandbox::new() else { return };
    let o = sb
        .cmd(&[
            "terrain",
            "--config",
            "cfg.toml",
            "--set",
            "env.terrain.num_types=7",
            "--out",
            "t.png",
        ])
        .output()
        .expect("run");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(std::fs::read(sb.path("t.png")).expect("png"), b"\x89PNG fake 7");
}

#[test]
fn sigint_during_a_python_step_finishes_it_checkpoints_and_exits_130() {
    let Some(sb) = Sandbox::new() else { return };
    let child = sb
        .cmd(&["train", "--config", "cfg.toml", "--out", "run"])
        .env("FAKE_PIPELINE_SLEEP", "0.4")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    let metrics = sb.path("run/metrics.jsonl");
    let t0 = std::time::Instant::now();
    while std::fs::read_to_string(&metrics).map(|t| t.lines().count()).unwrap_or(0) < 1 {
        assert!(t0.elapsed().as_secs() < 60, "no iteration finished");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // Python is (very likely) inside time.sleep in the next step now.
    std::thread::sleep(std::time::Duration::from_millis(100));
    common::signal(&child, libc::SIGINT);
    let o = child.wait_with_output().expect("wait");
    assert_eq!(code(&o), 130, "{}", stderr(&o));
    assert!(!stderr(&o).contains("KeyboardInterrupt"), "{}", stderr(&o));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sb.path("run/manifest.json")).expect("m"))
            .expect("json");
    let done = m["iteration"].as_u64().expect("it");
    assert!(done >= 2, "the step in flight was finished: {done}");
    assert_eq!(lines(&metrics).len() as u64, done);
}
