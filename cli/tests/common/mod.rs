//! Shared by the integration tests: the small config the fake-backend tests train, `psc` with the
//! fake backend, reading outputs and logs; for the python-backend tests a throwaway
//! `jax_pipeline.api` (numpy only) that honours the contract, and where to find a venv.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

/// The fake-backend tests' config: 8 envs on a 2 × 3 terrain, `iterations` iterations with a
/// checkpoint every `checkpoint_every`.
pub fn fake_config(iterations: u64, checkpoint_every: u64) -> String {
    format!(
        "seed = 7\n[run]\niterations = {iterations}\ncheckpoint_every = {checkpoint_every}\n\
         [runtime]\nplatform = \"cpu\"\n[env]\nnum_envs = 8\n[env.terrain]\nnum_levels = 3\n\
         num_types = 2\nmax_init_level = 1\n[curriculum]\nevent_buffer_size = 4\n"
    )
}

/// `psc ARGS` in `dir` with the fake backend, plain progress lines and none of the fake's
/// failure switches inherited from the caller's environment.
pub fn fake_psc(dir: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_psc"));
    c.args(args)
        .current_dir(dir)
        .env("PSC_BACKEND", "fake")
        .env("PSC_PROGRESS", "plain")
        .env_remove("PSC_FAKE_NAN_AT")
        .env_remove("PSC_FAKE_SLEEP_MS")
        .env_remove("CUDA_VISIBLE_DEVICES");
    c
}

/// A temp dir holding `cfg.toml` (the fake-backend config of 10 iterations, a checkpoint every
/// 3), where `psc` runs with the fake backend; each test file adds the commands it needs.
pub struct FakeSandbox {
    pub dir: tempfile::TempDir,
}

impl FakeSandbox {
    pub fn new() -> FakeSandbox {
        let dir = tempfile::tempdir().expect("tmp");
        std::fs::write(dir.path().join("cfg.toml"), fake_config(10, 3)).expect("write cfg");
        FakeSandbox { dir }
    }
    pub fn path(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }
    pub fn cmd(&self, args: &[&str]) -> Command {
        fake_psc(self.dir.path(), args)
    }
}

/// The exit code (-1 when killed by a signal).
pub fn code(o: &Output) -> i32 {
    o.status.code().unwrap_or(-1)
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// stdout followed by stderr.
pub fn output_text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Every line of a JSONL file.
pub fn jsonl(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect()
}

/// `metrics.jsonl` lines without the fields that measure time (each must be there).
pub fn without_timing(mut lines: Vec<serde_json::Value>) -> Vec<serde_json::Value> {
    for line in &mut lines {
        let obj = line.as_object_mut().expect("object");
        for k in psc::logging::TIMING_FIELDS {
            assert!(obj.remove(k).is_some(), "metrics line lacks {k}");
        }
    }
    lines
}

pub const API: &str = r#"
"""Throwaway jax_pipeline.api for psc's Rust tests: honours the contract with numpy only."""
import json, os
import numpy as np

API_VERSION = int(os.environ.get("FAKE_PIPELINE_API_VERSION", "1"))
SIZES = {"friction": 1, "base_mass": 1, "base_com": 3, "push": 9}

class Session:
    def __init__(self, config_json):
        cfg = json.loads(config_json)
        if cfg["ppo"]["minibatches"] == 7:
            from jax_pipeline.config import ConfigError
            raise ConfigError("ppo.minibatches = 7 does not divide the batch")
        self.events = cfg["env"]["events"]["replayable"]
        self.t = cfg["env"]["terrain"]["num_types"]
        self.l = cfg["env"]["terrain"]["num_levels"]
        self.b = cfg["env"]["commands"]["num_buckets"]
        self.r = cfg["curriculum"]["event_buffer_size"]
        self.n = cfg["env"]["num_envs"]
        self.steps = cfg["ppo"]["steps_per_env"]
        self.rng = np.random.default_rng(cfg["seed"])
        self.iteration = 0

    def spec(self):
        return {
            "api_version": API_VERSION,
            "metric_names": ["loss/value", "debug/iteration", "debug/ctx_sum", "debug/payload_sum"],
            "dims": {"t": self.t, "l": self.l, "b": self.b, "e": len(self.events), "r": self.r, "p": 9},
            "events": [{"name": e, "payload_size": SIZES[e]} for e in self.events],
            "num_envs": self.n,
            "steps_per_iteration": self.n * self.steps,
        }

    def step(self, plan):
        e = len(self.events)
        assert plan["ctx_probs"].dtype == np.float32
        assert plan["ctx_probs"].shape == (self.t, self.l, self.b)
        if "evt_update" in plan:  # the rows that changed since the last plan (api.Session.plan_arrays)
            u = plan["evt_update"]
            n = len(u["contexts"])
            assert u["payload"].shape == (n, e, self.r, 9) and u["probs"].shape == (n, e, self.r)
            self.tables[0].reshape(-1, e, self.r, 9)[u["contexts"]] = u["payload"]
            self.tables[1].reshape(-1, e, self.r)[u["contexts"]] = u["probs"]
        else:
            self.tables = (plan["evt_payload"].copy(), plan["evt_probs"].copy())
        assert self.tables[0].shape == (self.t, self.l, self.b, e, self.r, 9)
        assert self.tables[1].shape == (self.t, self.l, self.b, e, self.r)
        assert np.allclose(plan["ctx_probs"].sum(axis=(1, 2)), 1.0)
        if os.environ.get("FAKE_PIPELINE_SLEEP"):
            import signal, time
            signal.getsignal(signal.SIGINT)  # importing `signal` used to arm KeyboardInterrupt
            time.sleep(float(os.environ["FAKE_PIPELINE_SLEEP"]))
        if os.environ.get("FAKE_PIPELINE_RAISE_AT") == str(self.iteration):
            raise ValueError(f"boom at iteration {self.iteration}")
        k = 3
        payload = np.zeros((k, e, 9), np.float32)
        for j, name in enumerate(self.events):
            payload[:, j, :SIZES[name]] = self.rng.uniform(-1, 1, (k, SIZES[name]))
        replayed = np.full((k, e), -1, np.int32)
        replayed[1, 0] = 2
        episodes = {
            "env": np.array([0, 1, self.n - 1], np.int32),
            "terrain_type": np.array([0, 0, self.t - 1], np.int32),
            "level": np.array([0, 1, self.l - 1], np.int32),
            "bucket": np.array([0, self.b - 1, 1], np.int32),
            "length": np.array([10, 20, 30], np.int32),
            "return": self.rng.normal(size=k).astype(np.float32),
            "terminated": np.array([True, False, True]),
            "distance": np.array([0.5, 4.5, 1.25], np.float32),
            "command": np.array([[0.5, 0, 0], [1, 0, 0.5], [0, 0, 0]], np.float32),
            "safety_return": np.array([0.25, 0.0, 2.0], np.float32),
            "score_cvar": np.array([0.5, 0.125, 3.0], np.float32),
            "score_mean": np.array([0.25, 0.0625, 1.5], np.float32),
            "abs_gae": np.array([1.0, 2.0, 3.0], np.float32),
            "collisions": np.array([1, 0, 1], np.int32),
            "contacts": np.array([0, 2, 5], np.int32),
            "graduated": np.array([False, True, False]),
            "payload": payload,
            "replayed_slot": replayed,
        }
        # Any other field of a training record in the registry (a new one): its zero.
        with open(os.path.join(os.path.dirname(__file__), "episode_fields.json")) as f:
            registry = json.load(f)["fields"]
        dtypes = {"i32": np.int32, "f32": np.float32, "bool": np.bool_}
        for field in registry:
            if field["from"] != "psc" and "train" in field["runs"] and field["name"] not in episodes:
                dims = [{"E": e, "P": payload.shape[2]}.get(d, d) for d in field["shape"]]
                episodes[field["name"]] = np.zeros([k, *dims], dtypes[field["dtype"]])
        occupancy = np.zeros((self.t, self.l, self.b), np.float32)
        occupancy[0, 0, 0] = self.n * self.steps
        resets = np.zeros((self.t, self.l, self.b), np.int32)
        resets[self.t - 1, self.l - 1, self.b - 1] = k
        metrics = np.array([self.rng.normal(), self.iteration, plan["ctx_probs"].sum(),
                            self.tables[0].sum()], np.float32)
        self.iteration += 1
        return {"metrics": metrics, "episodes": episodes, "occupancy": occupancy,
                "resets": resets, "python_seconds": 0.001}

    def save(self, path):
        with open(os.path.join(path, "state.json"), "w") as f:
            json.dump({"iteration": self.iteration, "rng": self.rng.bit_generator.state}, f)

    def restore(self, path):
        with open(os.path.join(path, "state.json")) as f:
            state = json.load(f)
        self.iteration = state["iteration"]
        self.rng.bit_generator.state = state["rng"]


def runtime_info():
    return {"backend": "cpu", "devices": ["cpu:0 stand-in"], "jax_version": "stand-in", "gpu_error": ""}

def render_terrain(config_json, out_png):
    cfg = json.loads(config_json)
    with open(out_png, "wb") as f:
        f.write(b"\x89PNG fake " + str(cfg["env"]["terrain"]["num_types"]).encode())
    return {"path": out_png, "shape": np.zeros((2, 3)).shape, "max": np.float32(0.5)}
"#;

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

pub fn test_venv() -> Option<PathBuf> {
    let candidates = [
        std::env::var("PSC_TEST_VENV").ok().map(PathBuf::from),
        Some(repo_root().join(".venv")),
        std::env::var("VIRTUAL_ENV").ok().map(PathBuf::from),
    ];
    let found = candidates.into_iter().flatten().find(|v| v.join("bin/python").exists());
    if found.is_none() {
        let required = std::env::var("PSC_REQUIRE_PYTHON_TESTS").is_ok_and(|v| v == "1");
        assert!(
            !required,
            "no Python venv for the python-backend tests: run `make venv` or set PSC_TEST_VENV"
        );
        eprintln!("SKIPPED: no Python venv (set PSC_TEST_VENV or run `make venv`)");
    }
    found
}

/// Write the throwaway package under `dir/pipeline/jax_pipeline` and return `dir/pipeline`.
pub fn write_pipeline(dir: &Path) -> PathBuf {
    let pkg = dir.join("pipeline/jax_pipeline");
    std::fs::create_dir_all(&pkg).expect("mkdir");
    std::fs::write(pkg.join("__init__.py"), "").expect("init");
    std::fs::write(pkg.join("api.py"), API).expect("api");
    std::fs::write(pkg.join("episode_fields.json"), psc::episode_fields::JSON).expect("registry");
    std::fs::write(pkg.join("config.py"), "class ConfigError(ValueError):\n    pass\n")
        .expect("config");
    dir.join("pipeline")
}

/// Every file under `dir` (relative path → bytes), but those named `skip` (e.g. the run dir's
/// lock file, where each taker records its pid): a refused command must leave this unchanged.
pub fn files_under(dir: &Path, skip: Option<&str>) -> std::collections::BTreeMap<PathBuf, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("ls").flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if skip.is_none_or(|s| e.file_name() != s) {
                let bytes = std::fs::read(&p).expect("read");
                out.insert(p.strip_prefix(dir).expect("rel").to_path_buf(), bytes);
            }
        }
    }
    out
}

/// Wait until `path` holds `n` lines (a live `psc` writing its log); panics if `child` exits first
/// or after 60 s.
pub fn wait_for_lines(path: &Path, n: usize, child: &mut Child) {
    let t0 = Instant::now();
    loop {
        let lines = std::fs::read_to_string(path).map(|t| t.lines().count()).unwrap_or(0);
        if lines >= n {
            return;
        }
        if let Ok(Some(status)) = child.try_wait() {
            panic!("psc exited early with {status}");
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "timed out waiting for {n} lines in {}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Send `sig` to `child` (SIGTERM, SIGINT, SIGKILL …); panics if kill(2) fails.
pub fn signal(child: &Child, sig: i32) {
    // SAFETY: kill(2) on a child of this process.
    let rc = unsafe { libc::kill(child.id() as i32, sig) };
    assert_eq!(rc, 0, "kill failed");
}
