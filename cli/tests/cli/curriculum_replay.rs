//! `psc curriculum replay` end to end: the built binary on small JSONL files.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use psc::curriculum::{
    ContextRow, Curriculum, CurriculumConfig, Method, ReplayCandidate, occupancy_from_episodes,
};
use psc::types::{Dims, EpisodeRecord, EventSpec};
use serde_json::{Value, json};

fn psc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_psc")).args(args).output().unwrap()
}

/// One JSON line of episodes.jsonl (the `EpisodeRecord` format).
#[allow(clippy::too_many_arguments)]
fn line(
    iteration: u64,
    env: u32,
    ctx: (u32, u32, u32),
    length: u32,
    ret: f32,
    cvar: f32,
    gae: f32,
    g: f32,
    friction: f32,
    slot: Option<u32>,
) -> String {
    json!({
        "iteration": iteration, "env": env, "terrain_type": ctx.0, "level": ctx.1, "bucket": ctx.2,
        "length": length, "return": ret, "terminated": false, "distance": 2.1, "command": [0.5, 0, 0],
        "safety_return": g, "score_cvar": cvar, "score_mean": cvar / 2.0, "abs_gae": gae,
        "collisions": 0, "contacts": 3, "graduated": false,
        "events": {"friction": {"payload": [friction], "replayed_slot": slot}}
    })
    .to_string()
}

fn write(dir: &tempfile::TempDir, name: &str, lines: &[String]) -> PathBuf {
    let path = dir.path().join(name);
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    path
}

fn replay_json(path: &Path, method: &str, extra: &[&str]) -> Value {
    let mut args = vec!["curriculum", "replay", path.to_str().unwrap(), "--method", method];
    args.extend_from_slice(extra);
    let out = psc(&args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// One iteration on a 1 × 2 × 2 grid: levels 0 and 1 both had episodes (staleness 0, two
/// episodes each → constant coverage), so only the CVaR readouts move the PSC table.
fn hand_computed_records() -> Vec<String> {
    vec![
        line(0, 0, (0, 0, 0), 10, 1.0, 1.0, 0.1, 1.0, 0.7, None),
        line(0, 1, (0, 0, 1), 10, 1.0, 3.0, 0.1, 2.0, 0.8, None),
        line(0, 2, (0, 1, 1), 10, 1.0, 2.0, 0.1, 0.0, 0.9, None),
        line(0, 3, (0, 1, 1), 10, 1.0, 4.0, 0.1, 6.0, 1.0, None),
    ]
}

#[test]
fn psc_replay_hand_computed() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(&dir, "episodes.jsonl", &hand_computed_records());
    let report = replay_json(&path, "psc", &[]);
    assert_eq!(report["method"], "psc");
    assert_eq!(report["iteration"], 0);
    assert_eq!(report["episodes"], 4);
    let contexts = report["contexts"].as_array().unwrap();
    assert_eq!(contexts.len(), 4);
    // S = (1, 3, –, 3) → S̃ = (0, 1, 0, 1); p = 0.3/4 + 0.7·(0, ½, 0, ½).
    let probs: Vec<f64> = contexts.iter().map(|c| c["probability"].as_f64().unwrap()).collect();
    for (p, want) in probs.iter().zip([0.075, 0.425, 0.075, 0.425]) {
        assert!((p - want).abs() < 1e-12, "{probs:?}");
    }
    assert_eq!(contexts[2]["score"], Value::Null);
    assert_eq!(contexts[3]["score"], 3.0);
    assert_eq!(contexts[3]["buffered"], 2);
    assert_eq!(contexts[0]["staleness"], 0);
    assert!((contexts[0]["coverage"].as_f64().unwrap() - 1.0 / 3.0).abs() < 1e-12);
    assert!(contexts.iter().all(|c| c["admissible"] == true));
    // Context (0, 1, 1) holds two friction realizations with scores 2 and 4 → 1/3, 2/3.
    let candidates = report["replay_candidates"].as_array().unwrap();
    let z: Vec<&Value> =
        candidates.iter().filter(|c| c["level"] == 1 && c["bucket"] == 1).collect();
    assert_eq!(z.len(), 2);
    assert_eq!((z[0]["slot"].as_u64(), z[0]["score"].as_f64()), (Some(1), Some(4.0)));
    assert!((z[0]["probability"].as_f64().unwrap() - 2.0 / 3.0).abs() < 1e-7);
    assert_eq!(z[0]["payload"], json!([1.0]));
    // The empirical-CVaR ablation replays the same file with G_0^c: S = (1, 2, –, 6).
    let report = replay_json(&path, "empirical_cvar", &[]);
    let scores: Vec<Value> =
        report["contexts"].as_array().unwrap().iter().map(|c| c["score"].clone()).collect();
    assert_eq!(scores, vec![json!(1.0), json!(2.0), Value::Null, json!(6.0)]);
}

/// A multi-iteration file: every method's replay equals the library fed the same records.
#[test]
fn replay_uses_the_same_bookkeeping_as_the_library() {
    let mut lines = Vec::new();
    let mut records: Vec<EpisodeRecord> = Vec::new();
    for it in 0..7u64 {
        for k in 0..6u32 {
            let ctx = (k % 2, (k + it as u32) % 3, k % 2);
            let x = ((k as f32) * 0.7 + it as f32 * 0.3).sin().abs();
            let l = line(
                it,
                k,
                ctx,
                20 + k,
                x * 3.0 + it as f32 * 0.2,
                x,
                1.0 - x,
                2.0 * x,
                0.5 + x / 2.0,
                (k == 3).then_some(0),
            );
            records.push(serde_json::from_str(&l).unwrap());
            lines.push(l);
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = write(&dir, "episodes.jsonl", &lines);
    let dims = Dims { t: 2, l: 3, b: 2, e: 1, r: 64, p: 1 };
    let events = [EventSpec { name: "friction".into(), payload_size: 1 }];
    let steps =
        (records.iter().map(|r| u64::from(r.length)).sum::<u64>() as f64 / 7.0).round() as u64;
    use clap::ValueEnum as _;
    for &method in Method::value_variants() {
        let name = method.name();
        // Without --config the command uses the default settings.
        let cfg = CurriculumConfig { method, ..CurriculumConfig::default() };
        let mut c = Curriculum::new(&cfg, 0.05, dims, &events, steps).unwrap();
        for it in 0..7u64 {
            let group: Vec<EpisodeRecord> =
                records.iter().filter(|r| r.iteration == it).cloned().collect();
            let (occ, resets) = occupancy_from_episodes(&dims, &group);
            c.observe(it, &group, &occ, &resets).unwrap();
        }
        let report = replay_json(&path, name, &["--top", "64"]);
        let contexts: Vec<ContextRow> = serde_json::from_value(report["contexts"].clone()).unwrap();
        let candidates: Vec<ReplayCandidate> =
            serde_json::from_value(report["replay_candidates"].clone()).unwrap();
        assert_eq!(contexts, c.contexts(), "{name}");
        assert_eq!(candidates, c.replay_candidates(64), "{name}");
        assert_eq!(report["iteration"], 6);
    }
}

#[test]
fn table_format_and_top() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(&dir, "episodes.jsonl", &hand_computed_records());
    let out = psc(&[
        "curriculum",
        "replay",
        path.to_str().unwrap(),
        "--method",
        "qc_mean",
        "--format",
        "table",
        "--top",
        "1",
    ]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.starts_with(
            "curriculum qc_mean after iteration 0 (1 iterations, 4 episodes replayed)"
        ),
        "{text}"
    );
    assert!(text.contains("probability") && text.contains("replay candidates"), "{text}");
    // Three non-empty (context, event) buffers, one candidate each.
    assert_eq!(text.lines().filter(|l| l.contains("friction")).count(), 3, "{text}");
    let report = replay_json(&path, "psc", &["--top", "1"]);
    assert_eq!(report["replay_candidates"].as_array().unwrap().len(), 3);
}

fn assert_bad_input(args: &[&str], expected: &str) {
    let out = psc(args);
    assert_eq!(out.status.code(), Some(2), "{args:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains(expected), "expected {expected:?} in {stderr}");
    assert_eq!(stderr.lines().count(), 1, "one message: {stderr}");
    assert!(out.stdout.is_empty());
}

#[test]
fn bad_input_exits_2_with_one_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let good = hand_computed_records();
    let mut wrong_payload = good.clone();
    let mut record: Value = serde_json::from_str(&wrong_payload[2]).unwrap();
    record["events"]["friction"]["payload"] = json!([0.9, 0.1]);
    wrong_payload[2] = record.to_string();
    let p = write(&dir, "payload.jsonl", &wrong_payload);
    assert_bad_input(
        &["curriculum", "replay", p.to_str().unwrap(), "--method", "psc"],
        "payload.jsonl line 3: env 2, context (terrain_type 0, level 1, bucket 1): event 'friction' has a payload of 2 values, expected 1",
    );
    let mut garbage = good.clone();
    garbage[1] = "{\"iteration\": 0, \"score_cvar\": NaN}".into();
    let p = write(&dir, "garbage.jsonl", &garbage);
    assert_bad_input(
        &["curriculum", "replay", p.to_str().unwrap(), "--method", "psc"],
        "garbage.jsonl line 2: not an episode record",
    );
    let mut order = good.clone();
    order.push(line(3, 0, (0, 0, 0), 10, 1.0, 1.0, 0.1, 1.0, 0.7, None));
    order.push(line(2, 0, (0, 0, 0), 10, 1.0, 1.0, 0.1, 1.0, 0.7, None));
    let p = write(&dir, "order.jsonl", &order);
    assert_bad_input(
        &["curriculum", "replay", p.to_str().unwrap(), "--method", "lp"],
        "line 6: iteration 2 after iteration 3",
    );
    let mut slot = good;
    slot[0] = line(0, 0, (0, 0, 0), 10, 1.0, 1.0, 0.1, 1.0, 0.7, Some(64));
    let p = write(&dir, "slot.jsonl", &slot);
    assert_bad_input(
        &["curriculum", "replay", p.to_str().unwrap(), "--method", "plr"],
        "line 1: env 0, context (terrain_type 0, level 0, bucket 0): event 'friction' names replay slot 64",
    );
    let p = write(&dir, "empty.jsonl", &[]);
    assert_bad_input(
        &["curriculum", "replay", p.to_str().unwrap(), "--method", "psc"],
        "holds no episode records",
    );
    let missing = dir.path().join("missing.jsonl");
    assert_bad_input(
        &["curriculum", "replay", missing.to_str().unwrap(), "--method", "psc"],
        "cannot open",
    );
}

/// With `--config` the run's grid, events, α, settings and staleness increment are used, and the
/// method defaults to the config's (`--method` and `--set` override it).
#[test]
fn replay_with_a_run_config() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("run.toml");
    std::fs::write(
        &config,
        "[env]\nnum_envs = 8\n[env.terrain]\nnum_types = 2\nnum_levels = 4\nmax_init_level = 0\n\
         [env.commands]\nnum_buckets = 2\n[env.events]\nreplayable = [\"push\", \"friction\"]\n\
         [ppo]\nsteps_per_env = 3\n[safety_critic]\nalpha = 0.5\n\
         [curriculum]\nmethod = \"lp\"\nlp_stage_iterations = 2\nevent_buffer_size = 4\n",
    )
    .unwrap();
    let mut lines = Vec::new();
    let mut records: Vec<EpisodeRecord> = Vec::new();
    for it in 0..6u64 {
        for k in 0..5u32 {
            let ctx = (k % 2, (k + it as u32) % 3, k % 2);
            let x = ((k as f32) * 1.3 + it as f32 * 0.4).cos().abs();
            let l = line(
                it,
                k,
                ctx,
                9 + k,
                x * 4.0 - it as f32 * 0.1,
                x,
                0.5 * x,
                3.0 * x,
                0.6 + x / 3.0,
                None,
            );
            records.push(serde_json::from_str(&l).unwrap());
            lines.push(l);
        }
    }
    let path = write(&dir, "episodes.jsonl", &lines);
    let dims = Dims { t: 2, l: 4, b: 2, e: 2, r: 4, p: 9 };
    let events = [
        EventSpec { name: "push".into(), payload_size: 9 },
        EventSpec { name: "friction".into(), payload_size: 1 },
    ];
    let expected = |method: Method| {
        let cfg = CurriculumConfig {
            method,
            lp_stage_iterations: 2,
            event_buffer_size: 4,
            ..CurriculumConfig::default()
        };
        let mut c = Curriculum::new(&cfg, 0.5, dims, &events, 24).unwrap();
        for it in 0..6u64 {
            let group: Vec<EpisodeRecord> =
                records.iter().filter(|r| r.iteration == it).cloned().collect();
            let (occ, resets) = occupancy_from_episodes(&dims, &group);
            c.observe(it, &group, &occ, &resets).unwrap();
        }
        c
    };
    let check = |args: &[&str], method: Method, name: &str| {
        let mut all = vec![
            "curriculum",
            "replay",
            path.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
        ];
        all.extend_from_slice(args);
        let out = psc(&all);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let report: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(report["method"], name);
        let c = expected(method);
        let contexts: Vec<ContextRow> = serde_json::from_value(report["contexts"].clone()).unwrap();
        assert_eq!(contexts.len(), 16, "the config's grid, including the never-reached level 3");
        assert_eq!(contexts, c.contexts(), "{name}");
        let candidates: Vec<ReplayCandidate> =
            serde_json::from_value(report["replay_candidates"].clone()).unwrap();
        assert_eq!(candidates, c.replay_candidates(3), "{name}");
        contexts
    };
    // LP with 2-iteration stages over 6 iterations: the table has moved off uniform.
    let lp = check(&[], Method::Lp, "lp");
    let admissible: Vec<f64> =
        lp.iter().filter(|r| r.admissible && r.terrain_type == 0).map(|r| r.probability).collect();
    assert!(admissible.iter().any(|&p| (p - admissible[0]).abs() > 1e-6), "{admissible:?}");
    // α = 0.5 from the config: k = ⌈0.5·n⌉ of the buffered G_0^c.
    check(&["--method", "empirical_cvar"], Method::EmpiricalCvar, "empirical_cvar");
    check(&["--set", "curriculum.method=plr"], Method::Plr, "plr");
    // A record outside the config's grid is rejected.
    let outside =
        write(&dir, "outside.jsonl", &[line(0, 0, (2, 0, 0), 10, 1.0, 1.0, 0.1, 1.0, 0.7, None)]);
    assert_bad_input(
        &["curriculum", "replay", outside.to_str().unwrap(), "--config", config.to_str().unwrap()],
        "outside.jsonl line 1: env 0, context (terrain_type 2, level 0, bucket 0): unknown context: terrain_type 2 is outside 0..2",
    );
    // Neither --method nor --config.
    let out = psc(&["curriculum", "replay", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
}

/// A live or killed run's episodes.jsonl can end in a partial line (the write in progress): it is
/// left out with a note, as a torn last zstd frame of episodes.jsonl.zst is; the same bytes
/// anywhere but at the end, or a complete line that does not parse, stay bad input.
#[test]
fn a_partial_last_line_is_left_out_with_a_note() {
    let dir = tempfile::tempdir().unwrap();
    let good = hand_computed_records();
    let whole = write(&dir, "whole.jsonl", &good);
    let partial_line = line(1, 0, (0, 0, 0), 10, 1.0, 1.0, 0.1, 1.0, 0.7, None);
    let cut = &partial_line[..partial_line.len() / 2];
    let torn = dir.path().join("torn.jsonl");
    std::fs::write(&torn, good.join("\n") + "\n" + cut).unwrap();
    let out = psc(&["curriculum", "replay", torn.to_str().unwrap(), "--method", "psc"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("ends in a partial line 5") && stderr.contains("the 4 line(s) before it"),
        "{stderr}"
    );
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report, replay_json(&whole, "psc", &[]));

    // The same partial line followed by a newline is a damaged record, not a write in progress.
    let mut damaged = good.clone();
    damaged.push(cut.to_string());
    let p = write(&dir, "damaged.jsonl", &damaged);
    assert_bad_input(
        &["curriculum", "replay", p.to_str().unwrap(), "--method", "psc"],
        "damaged.jsonl line 5: not an episode record",
    );
}
