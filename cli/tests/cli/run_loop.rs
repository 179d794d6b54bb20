//! The run loop end to end through the real `psc` binary with the fake backend
//! (`PSC_BACKEND=fake`): checkpoint cadence, NaN stop, SIGTERM, kill + resume, bad input.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Child, Output, Stdio};
use std::time::{Duration, Instant};

use common::{code, files_under, signal, stderr, wait_for_lines};

use common::FakeSandbox as Sandbox;

impl Sandbox {
    fn train(&self, out: &str, extra: &[&str]) -> Output {
        let mut args = vec!["train", "--config", "cfg.toml", "--out", out];
        args.extend_from_slice(extra);
        self.cmd(&args).output().expect("run psc")
    }
}

/// metrics.jsonl without the fields that measure time.
fn metrics_without_timing(run: &Path) -> Vec<serde_json::Value> {
    common::without_timing(common::jsonl(&run.join("metrics.jsonl")))
}

fn manifest(run: &Path) -> serde_json::Value {
    common::read_json(&run.join("manifest.json"))
}

fn checkpoint_iters(run: &Path) -> Vec<u64> {
    let mut v: Vec<u64> = std::fs::read_dir(run.join("checkpoints"))
        .expect("ls")
        .filter_map(|e| e.ok()?.file_name().to_string_lossy().strip_prefix("iter_")?.parse().ok())
        .collect();
    v.sort();
    v
}

#[test]
fn checkpoints_at_cadence_and_end() {
    let sb = Sandbox::new();
    let o = sb.train("run", &[]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let run = sb.path("run");
    assert_eq!(checkpoint_iters(&run), vec![3, 6, 9, 10]);
    let m = manifest(&run);
    assert_eq!(m["finished"], true);
    assert_eq!(m["iteration"], 10);
    assert_eq!(m["env_steps"], 10 * 8 * 24);
    assert_eq!(m["last_checkpoint"], "checkpoints/iter_000010");
    let metrics = metrics_without_timing(&run);
    assert_eq!(metrics.len(), 10);
    for (i, line) in metrics.iter().enumerate() {
        assert_eq!(line["iteration"], i as u64);
        assert_eq!(line["env_steps"], (i as u64 + 1) * 8 * 24);
        assert!(line["loss/value"].is_number());
    }
    // Resolved config, logs, TensorBoard.
    assert!(run.join("config.resolved.toml").is_file());
    let alloc = std::fs::read_to_string(run.join("allocation.jsonl")).expect("alloc");
    assert_eq!(alloc.lines().count(), 10);
    let first: serde_json::Value =
        serde_json::from_str(alloc.lines().next().expect("line")).expect("json");
    assert_eq!(first["occupancy"].as_array().expect("T").len(), 2);
    assert_eq!(first["env_steps"], 8.0 * 24.0);
    let level_sum: f64 =
        first["level"].as_array().expect("L").iter().map(|v| v.as_f64().expect("f")).sum();
    assert!((level_sum - 1.0).abs() < 1e-12);
    let episodes = std::fs::read_to_string(run.join("episodes.jsonl")).expect("episodes");
    assert!(episodes.lines().count() > 0);
    let tb: Vec<_> = std::fs::read_dir(run.join("tb")).expect("tb").collect();
    assert_eq!(tb.len(), 1);
    assert!(std::fs::read_to_string(run.join("log.txt")).expect("log").contains("iter 10/10"));
    // Resuming a finished run says so and succeeds.
    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 0);
    assert!(stderr(&o).contains("already finished"), "{}", stderr(&o));
    // info reads it.
    let o = sb.cmd(&["info", "run"]).output().expect("info");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("10/10 iterations") && out.contains("checksums ok"), "{out}");
}

#[test]
fn nan_stops_keeps_last_good_checkpoint() {
    let sb = Sandbox::new();
    let o = sb
        .cmd(&["train", "--config", "cfg.toml", "--out", "run"])
        .env("PSC_FAKE_NAN_AT", "7")
        .output()
        .expect("run");
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("iteration 7") && err.contains("`loss/value`") && err.contains("NaN"),
        "{err}"
    );
    assert!(err.contains("iter_000006"), "{err}");
    let run = sb.path("run");
    assert_eq!(checkpoint_iters(&run), vec![3, 6]);
    assert_eq!(manifest(&run)["last_checkpoint"], "checkpoints/iter_000006");
    assert_eq!(manifest(&run)["finished"], false);
    // The bad iteration is not logged.
    assert_eq!(metrics_without_timing(&run).len(), 7);
    assert!(std::fs::read_to_string(run.join("log.txt")).expect("log").contains("iteration 7"));
}

/// `psc ARGS` in the background, each fake iteration taking `sleep_ms`.
fn spawn_psc(sb: &Sandbox, args: &[&str], sleep_ms: u64) -> Child {
    sb.cmd(args)
        .env("PSC_FAKE_SLEEP_MS", sleep_ms.to_string())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn")
}

/// `psc train --out OUT` in the background, each fake iteration taking `sleep_ms`.
fn spawn_train(sb: &Sandbox, out: &str, sleep_ms: u64) -> Child {
    spawn_psc(sb, &["train", "--config", "cfg.toml", "--out", out], sleep_ms)
}

#[test]
fn sigterm_checkpoints_and_exits_130_then_resume_matches() {
    let sb = Sandbox::new();
    let mut child = spawn_train(&sb, "run", 150);
    let run = sb.path("run");
    wait_for_lines(&run.join("metrics.jsonl"), 4, &mut child);
    signal(&child, libc::SIGTERM);
    let o = child.wait_with_output().expect("wait");
    assert_eq!(code(&o), 130, "{}", stderr(&o));
    let m = manifest(&run);
    let done = m["iteration"].as_u64().expect("iteration");
    assert!((4..10).contains(&done), "stopped at {done}");
    // The checkpoint covers every logged iteration: nothing is lost.
    assert_eq!(metrics_without_timing(&run).len() as u64, done);
    assert!(checkpoint_iters(&run).contains(&done));
    assert!(stderr(&o).contains("psc resume"), "{}", stderr(&o));

    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o = sb.train("straight", &[]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(metrics_without_timing(&run), metrics_without_timing(&sb.path("straight")));
    assert_eq!(
        std::fs::read_to_string(run.join("episodes.jsonl")).expect("ep"),
        std::fs::read_to_string(sb.path("straight/episodes.jsonl")).expect("ep")
    );
}

/// A run dir moved between machines without its allocation log (scripts/gpu_long_run.sh keeps it
/// out of the archive) resumes, and psc starts a new log at the checkpoint; the next resume keeps
/// that late-starting log and continues it (it refused it as "iteration N where 0 was expected",
/// which cost a GPU call on 2026-12-21). The log then equals an uninterrupted run's from there on.
#[test]
fn a_resume_without_the_allocation_log_can_be_resumed_again() {
    let sb = Sandbox::new();
    let run = sb.path("run");
    let mut child = spawn_train(&sb, "run", 150);
    wait_for_lines(&run.join("metrics.jsonl"), 3, &mut child);
    signal(&child, libc::SIGTERM);
    assert_eq!(code(&child.wait_with_output().expect("wait")), 130);
    let first = manifest(&run)["iteration"].as_u64().expect("iteration");
    std::fs::remove_file(run.join("allocation.jsonl")).expect("rm");

    let mut child = spawn_psc(&sb, &["resume", "run"], 150);
    wait_for_lines(&run.join("allocation.jsonl"), 2, &mut child);
    signal(&child, libc::SIGTERM);
    let o = child.wait_with_output().expect("wait");
    assert_eq!(code(&o), 130, "{}", stderr(&o));
    let second = manifest(&run)["iteration"].as_u64().expect("iteration");
    assert!(second > first, "{first} {second}");

    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(code(&sb.train("straight", &[])), 0);
    let iterations = |p: &Path| -> Vec<u64> {
        common::jsonl(&p.join("allocation.jsonl"))
            .iter()
            .map(|l| l["iteration"].as_u64().expect("iteration"))
            .collect()
    };
    let straight = iterations(&sb.path("straight"));
    let total = straight.len() as u64;
    assert_eq!(iterations(&run), (first..total).collect::<Vec<_>>());
    let tail = |p: &Path| -> Vec<serde_json::Value> {
        let lines = common::jsonl(&p.join("allocation.jsonl"));
        lines[lines.len() - (total - first) as usize..].to_vec()
    };
    assert_eq!(tail(&run), tail(&sb.path("straight")));
    assert_eq!(metrics_without_timing(&run), metrics_without_timing(&sb.path("straight")));
}

/// `timeout`, Slurm and shells deliver one stop request to the process and to its process group:
/// the same signal twice within microseconds must still checkpoint (it exited without one, so a
/// GPU job's `timeout --signal=TERM` lost the whole run), while a real second Ctrl-C, later,
/// still exits at once.
#[test]
fn a_signal_delivered_twice_at_once_still_checkpoints_a_later_second_one_exits() {
    let sb = Sandbox::new();
    let mut child = spawn_train(&sb, "run", 150);
    let run = sb.path("run");
    // past the checkpoint at 3, so only a checkpoint written on the signal satisfies the test
    wait_for_lines(&run.join("metrics.jsonl"), 4, &mut child);
    signal(&child, libc::SIGTERM);
    signal(&child, libc::SIGTERM);
    let o = child.wait_with_output().expect("wait");
    assert_eq!(code(&o), 130, "{}", stderr(&o));
    let done = manifest(&run)["iteration"].as_u64().expect("iteration");
    assert!(
        done >= 4 && checkpoint_iters(&run).contains(&done),
        "no checkpoint after a doubled SIGTERM"
    );

    let mut child = spawn_train(&sb, "run2", 1500);
    wait_for_lines(&sb.path("run2").join("metrics.jsonl"), 1, &mut child);
    signal(&child, libc::SIGINT);
    std::thread::sleep(Duration::from_millis(700));
    signal(&child, libc::SIGINT);
    let t0 = Instant::now();
    let o = child.wait_with_output().expect("wait");
    assert_eq!(code(&o), 130, "{}", stderr(&o));
    assert!(t0.elapsed() < Duration::from_millis(1000), "a second Ctrl-C did not exit at once");
    assert_eq!(manifest(&sb.path("run2"))["last_checkpoint"], serde_json::Value::Null);
}

/// `psc train … 2>&1 | tee log` after tee died, `| head -3`, `2>/dev/full`: progress lines that
/// cannot be written must not kill the run (it panicked with exit 101 before its checkpoint).
#[test]
fn an_unwritable_stderr_does_not_stop_training() {
    let sb = Sandbox::new();
    let full = std::fs::OpenOptions::new().write(true).open("/dev/full").expect("/dev/full");
    let o = sb
        .cmd(&["train", "--config", "cfg.toml", "--out", "run"])
        .env("PSC_PROGRESS", "plain")
        .stderr(Stdio::from(full))
        .output()
        .expect("run");
    assert_eq!(code(&o), 0, "exit {:?}", o.status);
    let run = sb.path("run");
    assert_eq!(manifest(&run)["finished"], serde_json::Value::Bool(true));
    let log = std::fs::read_to_string(run.join("log.txt")).expect("log.txt");
    assert!(log.contains("10/10"), "log.txt keeps the progress: {log}");
}

#[test]
fn sigkill_then_resume_matches_uninterrupted_run() {
    let sb = Sandbox::new();
    let mut child = spawn_train(&sb, "run", 100);
    let run = sb.path("run");
    // Past the checkpoint at 3, before the one at 6: iterations 4.. are logged but not checkpointed.
    wait_for_lines(&run.join("metrics.jsonl"), 5, &mut child);
    signal(&child, libc::SIGKILL);
    let _ = child.wait();
    let before = metrics_without_timing(&run).len();
    assert!(before >= 5);
    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stderr(&o).contains("resuming"), "{}", stderr(&o));
    let o = sb.train("straight", &[]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(metrics_without_timing(&run), metrics_without_timing(&sb.path("straight")));
    for f in ["episodes.jsonl", "allocation.jsonl"] {
        assert_eq!(
            std::fs::read_to_string(run.join(f)).expect("log"),
            std::fs::read_to_string(sb.path("straight").join(f)).expect("log"),
            "{f}"
        );
    }
    // The resumed run wrote a second event file.
    assert_eq!(std::fs::read_dir(run.join("tb")).expect("tb").count(), 2);
}

#[test]
fn bad_input_exits_2_and_overwrites_nothing() {
    let sb = Sandbox::new();
    std::fs::write(sb.path("typo.toml"), "[env.terrain]\nnum_levelz = 3\n").expect("w");
    let o = sb.cmd(&["train", "--config", "typo.toml", "--out", "r1"]).output().expect("run");
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("env.terrain.num_levelz"), "{}", stderr(&o));
    assert!(!sb.path("r1").exists());

    let o = sb.cmd(&["train", "--config", "missing.toml", "--out", "r1"]).output().expect("run");
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("missing.toml"), "{}", stderr(&o));

    let o = sb.train("r1", &["--set", "run.iteratons=3"]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("run.iteratons"), "{}", stderr(&o));

    let o = sb.train("r1", &["--set", "env.num_envs=many"]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("env.num_envs"), "{}", stderr(&o));

    // An existing run dir is not touched without --overwrite.
    assert_eq!(code(&sb.train("r1", &["--set", "run.iterations=2"])), 0);
    let before = std::fs::read_to_string(sb.path("r1/metrics.jsonl")).expect("metrics");
    let o = sb.train("r1", &["--set", "run.iterations=3"]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("--overwrite"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(sb.path("r1/metrics.jsonl")).expect("metrics"), before);
    assert_eq!(code(&sb.train("r1", &["--set", "run.iterations=3", "--overwrite"])), 0);
    assert_eq!(metrics_without_timing(&sb.path("r1")).len(), 3);

    // Resume of something that is not a run dir.
    std::fs::create_dir_all(sb.path("empty")).expect("mkdir");
    let o = sb.cmd(&["resume", "empty"]).output().expect("run");
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("not a PSC run directory"), "{}", stderr(&o));
    let o = sb.cmd(&["info", "empty"]).output().expect("run");
    assert_eq!(code(&o), 2);
}

#[test]
fn corrupt_checkpoint_refuses_resume() {
    let sb = Sandbox::new();
    let mut child = spawn_train(&sb, "run", 100);
    let run = sb.path("run");
    wait_for_lines(&run.join("metrics.jsonl"), 4, &mut child);
    signal(&child, libc::SIGKILL);
    let _ = child.wait();
    let ckpt = run.join(manifest(&run)["last_checkpoint"].as_str().expect("ckpt"));
    let state = ckpt.join("python/fake_state.json");
    let mut bytes = std::fs::read(&state).expect("read");
    bytes[10] ^= 1;
    std::fs::write(&state, &bytes).expect("tamper");
    let metrics_before = std::fs::read_to_string(run.join("metrics.jsonl")).expect("m");
    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("corrupt") && stderr(&o).contains("python/fake_state.json"),
        "{}",
        stderr(&o)
    );
    // Nothing was touched: logs are not truncated, the tampered file is still there.
    assert_eq!(std::fs::read_to_string(run.join("metrics.jsonl")).expect("m"), metrics_before);
    assert_eq!(std::fs::read(&state).expect("read"), bytes);
    let o = sb.cmd(&["info", "run"]).output().expect("info");
    assert!(String::from_utf8_lossy(&o.stdout).contains("CORRUPT"));

    // An edited config is refused as well.
    bytes[10] ^= 1;
    std::fs::write(&state, &bytes).expect("untamper");
    let cfg = run.join("config.resolved.toml");
    let text = std::fs::read_to_string(&cfg).expect("cfg");
    std::fs::write(&cfg, text.replace("num_envs = 8", "num_envs = 16")).expect("edit");
    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("was edited"), "{}", stderr(&o));
}

#[test]
fn config_command_prints_resolved() {
    let sb = Sandbox::new();
    let o = sb.cmd(&["config", "cfg.toml", "--set", "seed=19", "--json"]).output().expect("run");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v["seed"], 19);
    assert_eq!(v["ppo"]["steps_per_env"], 24);
    let o = sb.cmd(&["config", "cfg.toml"]).output().expect("run");
    let back =
        psc::config::Config::from_toml_str(&String::from_utf8_lossy(&o.stdout)).expect("reparse");
    assert_eq!(back.env.num_envs, 8);
}

#[test]
fn a_live_run_dir_has_one_writer() {
    let sb = Sandbox::new();
    let mut child = spawn_train(&sb, "run", 150);
    let run = sb.path("run");
    wait_for_lines(&run.join("metrics.jsonl"), 2, &mut child);
    // A second writer is refused (exit 2, naming the holder) and changes nothing.
    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("in use") && stderr(&o).contains(&format!("pid {}", child.id())),
        "{}",
        stderr(&o)
    );
    let o = sb
        .cmd(&["train", "--config", "cfg.toml", "--out", "run", "--overwrite"])
        .output()
        .expect("train --overwrite");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("live run"), "{}", stderr(&o));
    assert!(run.join("metrics.jsonl").is_file(), "the live run was not touched");
    signal(&child, libc::SIGTERM);
    let o = child.wait_with_output().expect("wait");
    assert_eq!(code(&o), 130, "{}", stderr(&o));
    // Once the holder has exited the run dir is free again.
    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
}

/// Resume keeps iterations 0..checkpoint of every log or refuses: a corrupt line in the middle of
/// metrics.jsonl used to cut the log there and go on with exit 0.
#[test]
fn resume_refuses_a_log_that_does_not_cover_the_checkpoint() {
    let sb = Sandbox::new();
    let o = sb.train("run", &["--set", "run.iterations=6"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let run = sb.path("run");
    // Make it resumable from iteration 3 again (the manifest points at the middle checkpoint).
    let o = sb
        .cmd(&["resume", "run", "--checkpoint", "3"])
        .env("PSC_FAKE_NAN_AT", "4")
        .output()
        .expect("resume");
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let metrics = run.join("metrics.jsonl");
    let text = std::fs::read_to_string(&metrics).expect("m");
    let mut lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 4, "{text}");
    lines[1] = "{\"iteration\": 1, \"trunc";
    let damaged = lines.join("\n") + "\n";
    std::fs::write(&metrics, &damaged).expect("damage");
    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("metrics.jsonl line 2: not JSON"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&metrics).expect("m"), damaged, "the log is left as it was");
}

/// `psc resume --checkpoint N` falls back to an earlier checkpoint: the later ones and the logs as
/// they were are kept under superseded/, and the continued run equals an uninterrupted one.
#[test]
fn resume_from_an_earlier_checkpoint_matches_an_uninterrupted_run() {
    let sb = Sandbox::new();
    assert_eq!(code(&sb.train("straight", &[])), 0);
    assert_eq!(code(&sb.train("run", &[])), 0);
    let run = sb.path("run");
    assert_eq!(checkpoint_iters(&run), vec![3, 6, 9, 10]);
    let o = sb.cmd(&["resume", "run", "--checkpoint", "11"]).output().expect("resume");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("newer than the run's last checkpoint"), "{}", stderr(&o));
    let o = sb.cmd(&["resume", "run", "--checkpoint", "4"]).output().expect("resume");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("no complete checkpoint iter_000004"), "{}", stderr(&o));
    let before = std::fs::read_to_string(run.join("metrics.jsonl")).expect("m");

    let o = sb.cmd(&["resume", "run", "--checkpoint", "3"]).output().expect("resume");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stderr(&o).contains("falling back to checkpoint iter_000003"), "{}", stderr(&o));
    assert_eq!(metrics_without_timing(&run), metrics_without_timing(&sb.path("straight")));
    assert_eq!(manifest(&run)["finished"], true);
    let aside: Vec<PathBuf> = std::fs::read_dir(run.join("superseded"))
        .expect("superseded")
        .map(|e| e.expect("entry").path())
        .collect();
    assert_eq!(aside.len(), 1);
    assert_eq!(std::fs::read_to_string(aside[0].join("metrics.jsonl")).expect("m"), before);
    assert_eq!(checkpoint_iters(&aside[0]), vec![6, 9, 10]);
    assert_eq!(checkpoint_iters(&run), vec![3, 6, 9, 10]);
}

/// `run.keep_checkpoints = 2` keeps the newest two checkpoints, and the run still resumes exactly.
#[test]
fn keep_checkpoints_retains_the_newest_and_resume_still_matches() {
    let sb = Sandbox::new();
    assert_eq!(code(&sb.train("straight", &[])), 0);
    let o = sb.train("run", &["--set", "run.keep_checkpoints=2", "--set", "run.iterations=8"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let run = sb.path("run");
    assert_eq!(checkpoint_iters(&run), vec![6, 8]);
    // Continue the same run to 10 iterations as if it had been configured so from the start.
    let cfg = run.join("config.resolved.toml");
    let text =
        std::fs::read_to_string(&cfg).expect("cfg").replace("iterations = 8", "iterations = 10");
    std::fs::write(&cfg, &text).expect("cfg");
    let mut m = manifest(&run);
    m["config_sha256"] = serde_json::json!(psc::checkpoint::sha256_bytes(text.as_bytes()));
    m["iterations_total"] = serde_json::json!(10);
    m["finished"] = serde_json::json!(false);
    std::fs::write(run.join("manifest.json"), m.to_string()).expect("manifest");
    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(checkpoint_iters(&run), vec![9, 10]);
    assert_eq!(metrics_without_timing(&run), metrics_without_timing(&sb.path("straight")));
}

/// A run that cannot fit this machine's memory is refused before anything is allocated or
/// written (it used to be OOM-killed, or abort with 134 in the terrain generator).
#[test]
fn a_run_too_large_for_memory_is_refused_before_it_starts() {
    let sb = Sandbox::new();
    for set in ["env.num_envs=100000000", "env.terrain.num_levels=1000000"] {
        let o = sb.train("run", &["--set", set, "--set", "runtime.platform=cpu"]);
        assert_eq!(code(&o), 2, "{set}: {}", stderr(&o));
        assert!(stderr(&o).contains("GiB available"), "{set}: {}", stderr(&o));
        assert!(!sb.path("run").exists(), "{set}: nothing is written");
    }
}

#[test]
fn metrics_log_the_curriculums_graduated_envs() {
    let sb = Sandbox::new();
    let o = sb.train("run", &["--set", "run.iterations=40"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let metrics = metrics_without_timing(&sb.path("run"));
    let g: Vec<f64> = metrics
        .iter()
        .map(|m| m["curriculum/graduated_envs"].as_f64().expect("graduated_envs"))
        .collect();
    // Envs seen graduated only accumulate; the fraction is over the run's 8 envs.
    assert!(g.windows(2).all(|w| w[0] <= w[1]), "{g:?}");
    assert!(g[0] == 0.0 && g[39] > 0.0 && g[39] <= 8.0, "{g:?}");
    for (m, n) in metrics.iter().zip(&g) {
        let f = m["curriculum/graduated_fraction"].as_f64().expect("fraction");
        assert!((f - n / 8.0).abs() < 1e-6, "{f} vs {n}");
    }
}

/// A later iteration's line in the middle of episodes.jsonl used to cut the log there silently
/// (exit 0, most records dropped), and a refused `resume --checkpoint N` had already moved the
/// later checkpoints aside and cut metrics.jsonl: now it is exit 2 naming the file and line, and
/// not one file of the run dir changes.
#[test]
fn an_out_of_order_log_line_refuses_the_resume_and_changes_no_file() {
    let sb = Sandbox::new();
    assert_eq!(code(&sb.train("run", &[])), 0);
    let run = sb.path("run");
    let episodes = run.join("episodes.jsonl");
    let text = std::fs::read_to_string(&episodes).expect("episodes");
    let mut lines: Vec<&str> = text.lines().collect();
    let late = lines.iter().position(|l| l.contains("\"iteration\":9")).expect("a line of it 9");
    let moved = lines.remove(late);
    let at = lines.iter().position(|l| l.contains("\"iteration\":2")).expect("a line of it 2");
    lines.insert(at, moved);
    std::fs::write(&episodes, lines.join("\n") + "\n").expect("w");
    let before = files_under(&run, Some(psc::run_dir::LOCK_FILE));
    for args in
        [&["resume", "run", "--checkpoint", "3"][..], &["resume", "run", "--checkpoint", "6"][..]]
    {
        let o = sb.cmd(args).output().expect("resume");
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        let err = stderr(&o);
        assert!(err.contains(&format!("episodes.jsonl line {}", at + 2)), "{err}");
        assert!(err.contains("out of order"), "{err}");
        assert_eq!(
            files_under(&run, Some(psc::run_dir::LOCK_FILE)),
            before,
            "{args:?}: no file changed"
        );
        assert!(!run.join("superseded").exists());
    }
}

/// `psc resume --checkpoint N` killed after it rewrote the manifest but before it moved every
/// later checkpoint aside (the state its commit point leaves) is resumed by a plain `psc resume`,
/// which finishes the move and trains to the same result as an uninterrupted run. (The kill at
/// every file-system call of the fall-back is tests/test_fault_injection.py's.)
#[test]
fn an_interrupted_fall_back_is_finished_by_the_next_resume() {
    let sb = Sandbox::new();
    assert_eq!(code(&sb.train("straight", &[])), 0);
    assert_eq!(code(&sb.train("run", &[])), 0);
    let run = sb.path("run");
    // What `fall_back` has done at that point: the pending record and the copies of the logs in
    // superseded/<time>/, the manifest naming iter_000003; iter_000006 moved, 9 and 10 not yet.
    let aside = run.join("superseded").join("1000");
    std::fs::create_dir_all(aside.join("checkpoints")).expect("mkdir");
    std::fs::write(aside.join("fallback.pending.json"), "{\"checkpoint\":3,\"from\":10}\n")
        .expect("record");
    std::fs::copy(run.join("metrics.jsonl"), aside.join("metrics.jsonl")).expect("copy");
    std::fs::rename(run.join("checkpoints/iter_000006"), aside.join("checkpoints/iter_000006"))
        .expect("mv");
    let mut m = manifest(&run);
    let digest = psc::checkpoint::sha256_file(&run.join("checkpoints/iter_000003/manifest.json"))
        .expect("digest");
    m["iteration"] = serde_json::json!(3);
    m["env_steps"] =
        common::read_json(&run.join("checkpoints/iter_000003/manifest.json"))["env_steps"].clone();
    m["last_checkpoint"] = serde_json::json!("checkpoints/iter_000003");
    m["last_checkpoint_sha256"] = serde_json::json!(digest);
    m["finished"] = serde_json::json!(false);
    std::fs::write(run.join("manifest.json"), m.to_string()).expect("manifest");

    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stderr(&o).contains("finished the interrupted fall-back"), "{}", stderr(&o));
    assert_eq!(metrics_without_timing(&run), metrics_without_timing(&sb.path("straight")));
    assert_eq!(checkpoint_iters(&aside), vec![6, 9, 10]);
    assert!(aside.join("fallback.json").is_file() && !aside.join("fallback.pending.json").exists());
    assert_eq!(checkpoint_iters(&run), vec![3, 6, 9, 10]);
    assert_eq!(manifest(&run)["finished"], true);
}

/// A pending fall-back whose manifest was never rewritten (killed before its commit) leaves the
/// run as it was: the next resume marks it abandoned and moves nothing.
#[test]
fn a_fall_back_killed_before_its_commit_changes_nothing() {
    let sb = Sandbox::new();
    assert_eq!(code(&sb.train("run", &["--set", "run.iterations=6"])), 0);
    let run = sb.path("run");
    let aside = run.join("superseded").join("1000");
    std::fs::create_dir_all(aside.join("checkpoints")).expect("mkdir");
    std::fs::write(aside.join("fallback.pending.json"), "{\"checkpoint\":3,\"from\":6}\n")
        .expect("record");
    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stderr(&o).contains("already finished"), "{}", stderr(&o));
    assert!(aside.join("fallback.abandoned.json").is_file());
    assert_eq!(checkpoint_iters(&run), vec![3, 6]);
    assert_eq!(checkpoint_iters(&aside), Vec::<u64>::new());
}

/// A manifest that names no checkpoint while several are there is damage, not a run killed
/// before its first checkpoint was named: resume refuses it (it used to start over at 0 and
/// empty the logs).
#[test]
fn a_null_last_checkpoint_beside_several_checkpoints_is_refused() {
    let sb = Sandbox::new();
    assert_eq!(code(&sb.train("run", &[])), 0);
    let run = sb.path("run");
    let mut m = manifest(&run);
    m["iteration"] = serde_json::json!(0);
    m["env_steps"] = serde_json::json!(0);
    m["last_checkpoint"] = serde_json::Value::Null;
    m["last_checkpoint_sha256"] = serde_json::Value::Null;
    m["finished"] = serde_json::json!(false);
    std::fs::write(run.join("manifest.json"), m.to_string()).expect("manifest");
    let before = files_under(&run, Some(psc::run_dir::LOCK_FILE));
    let o = sb.cmd(&["resume", "run"]).output().expect("resume");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("names no checkpoint"), "{}", stderr(&o));
    assert_eq!(files_under(&run, Some(psc::run_dir::LOCK_FILE)), before);
}

/// Bad --out paths are bad input (exit 2), not run failures: a dangling symlink, a path under a
/// file, a read-only parent.
#[test]
fn bad_out_paths_exit_2() {
    let sb = Sandbox::new();
    std::os::unix::fs::symlink(sb.path("nowhere"), sb.path("dangling")).expect("link");
    std::fs::write(sb.path("afile"), "x").expect("w");
    let ro = sb.path("ro");
    std::fs::create_dir(&ro).expect("mkdir");
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o555)).expect("chmod");
    let root = unsafe { libc::geteuid() } == 0; // root writes anywhere
    for out in ["dangling", "afile/run", "afile", "ro/run"] {
        if out == "ro/run" && root {
            continue;
        }
        let o = sb.train(out, &[]);
        assert_eq!(code(&o), 2, "--out {out}: {}", stderr(&o));
        assert!(stderr(&o).contains("--out"), "{}", stderr(&o));
    }
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    assert_eq!(std::fs::read_to_string(sb.path("afile")).expect("r"), "x");
}

/// A FIFO given as a config is refused, not read (the read blocked forever); a file where an
/// output directory should be is exit 2 for `psc eval --out` and `psc report --out`.
#[test]
fn a_fifo_config_and_a_file_as_out_dir_exit_2() {
    let sb = Sandbox::new();
    let fifo =
        std::ffi::CString::new(sb.path("fifo.toml").to_string_lossy().into_owned()).expect("path");
    // SAFETY: mkfifo on a NUL-terminated path this test owns.
    assert_eq!(unsafe { libc::mkfifo(fifo.as_ptr(), 0o644) }, 0);
    let o = sb.cmd(&["train", "--config", "fifo.toml", "--out", "run"]).output().expect("train");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("not a regular file"), "{}", stderr(&o));
    assert_eq!(code(&sb.train("run", &["--set", "run.iterations=3"])), 0);
    std::fs::write(sb.path("afile"), "x").expect("w");
    for args in [&["eval", "run", "--out", "afile"][..], &["report", "run", "--out", "afile"][..]] {
        let o = sb.cmd(args).output().expect("psc");
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains("exists and is not a directory"), "{}", stderr(&o));
    }
    assert_eq!(std::fs::read_to_string(sb.path("afile")).expect("r"), "x");
}
