//! Issue 46 item 5: what a careful user can do to `psc` that it must survive — a closed stdout,
//! non-UTF-8 paths, a FIFO where a run file belongs, an edited config under `psc eval`, a summary
//! copied from another run, `--set` of a whole section, two `--only-index` tasks racing on a fresh
//! sweep dir, a read-only shipped model. Each test failed (panic, hang, silent wrong result) before
//! its fix. Fake backend throughout.

use crate::common;

use std::os::unix::ffi::OsStrExt as _;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::{code, fake_config, fake_psc, output_text as text};

/// A temp dir with `cfg.toml` (4 iterations, a checkpoint every 2) and the run `run` trained and
/// evaluated from it.
fn evaluated() -> tempfile::TempDir {
    let tmp = tempfile::tempdir().expect("tmp");
    std::fs::write(tmp.path().join("cfg.toml"), fake_config(4, 2)).expect("cfg");
    for args in [&["train", "--config", "cfg.toml", "--out", "run"][..], &["eval", "run"]] {
        let o = fake_psc(tmp.path(), args).output().expect("psc");
        assert_eq!(code(&o), 0, "{}", text(&o));
    }
    tmp
}

/// Run `cmd` (stdin closed), killing it and failing the test if it is not done in `secs`: a hang
/// is a failure, not a stuck test suite.
fn output_within(mut cmd: Command, secs: u64) -> Output {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn psc");
    let deadline = Instant::now() + Duration::from_secs(secs);
    while child.try_wait().expect("wait").is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            let o = child.wait_with_output().expect("output");
            panic!("psc hung (killed after {secs} s): {:?}\n{}", cmd, text(&o));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().expect("output")
}

/// The write end of a pipe whose read end is already closed: every write to it is EPIPE (what
/// `psc … | head -0` gives, without the race of `head` closing before or after psc writes).
fn closed_pipe() -> Stdio {
    use std::os::fd::FromRawFd as _;
    let mut fds = [0; 2];
    // SAFETY: pipe(2) fills the two descriptors; this function owns both.
    assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
    // SAFETY: closing the read end this function owns.
    unsafe { libc::close(fds[0]) };
    // SAFETY: the write end is an open descriptor owned by nothing else.
    Stdio::from(unsafe { std::os::fd::OwnedFd::from_raw_fd(fds[1]) })
}

/// Every file under `d` with the sha256 of its bytes, the lock files left out (psc records its pid
/// in them whenever it takes one) — to assert that a refused command wrote nothing.
fn snapshot(d: &Path) -> std::collections::BTreeMap<std::path::PathBuf, String> {
    common::files_under(d, None)
        .into_iter()
        .filter(|(p, _)| !p.file_name().is_some_and(|n| n.to_string_lossy().starts_with(".psc")))
        .map(|(p, bytes)| (p, psc::checkpoint::sha256_bytes(&bytes)))
        .collect()
}

fn mkfifo(path: &Path) {
    let c = std::ffi::CString::new(path.as_os_str().as_bytes()).expect("path");
    // SAFETY: mkfifo on a NUL-terminated path this test owns.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0, "mkfifo {}", path.display());
}

/// Every command that prints a result, with the reader of its stdout gone: exit 141 (what a shell
/// reports for a program killed by SIGPIPE), no panic, no message; what it wrote to files stays.
#[test]
fn a_closed_stdout_is_exit_141_never_a_panic() {
    let tmp = evaluated();
    let cases: [&[&str]; 7] = [
        &["info", "run"],
        &["info", "run", "--json"],
        &["config", "cfg.toml"],
        &["config", "cfg.toml", "--json"],
        &["config", "--explain"],
        &["config", "--explain", "ppo.clip"],
        &["eval", "run", "--out", "again"],
    ];
    for args in cases {
        let o = fake_psc(tmp.path(), args)
            .stdout(closed_pipe())
            .stderr(Stdio::piped())
            .output()
            .expect("psc");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(code(&o), 141, "psc {args:?}: {err}");
        assert!(!err.contains("panicked") && !err.contains("error:"), "psc {args:?}: {err}");
    }
    assert!(tmp.path().join("again/summary.json").is_file(), "eval's files are written");
}

/// A non-UTF-8 argument, current directory or path a sweep derives (a base config symlinked into
/// a non-UTF-8 directory) is exit 2 before anything is written — `psc sweep` used to train every
/// run (into a second, lossily named directory) and then panic writing its summary.
#[test]
fn non_utf8_paths_are_exit_2_before_any_work() {
    let tmp = tempfile::tempdir().expect("tmp");
    let d = tmp.path();
    std::fs::write(d.join("cfg.toml"), fake_config(2, 1)).expect("cfg");
    let spec = "name = \"mini\"\nbase = \"cfg.toml\"\nseeds = [1]\neval = true\n\
                [methods.baseline]\n\"curriculum.method\" = \"baseline\"\n";
    std::fs::write(d.join("sw.toml"), spec).expect("spec");
    let bad = std::ffi::OsStr::from_bytes(b"out\xff").to_os_string();
    let before = snapshot(d);
    let runs: [Vec<std::ffi::OsString>; 3] = [
        vec![
            "sweep".into(),
            "sw.toml".into(),
            "--gpus".into(),
            "none".into(),
            "--out".into(),
            bad.clone(),
        ],
        vec!["train".into(), "--config".into(), "cfg.toml".into(), "--out".into(), bad.clone()],
        vec!["sweep".into(), bad.clone(), "--gpus".into(), "none".into()],
    ];
    for args in runs {
        let mut c = fake_psc(d, &[]);
        c.args(&args);
        let o = output_within(c, 60);
        assert_eq!(code(&o), 2, "{args:?}: {}", text(&o));
        assert!(text(&o).contains("not valid UTF-8"), "{}", text(&o));
        assert_eq!(snapshot(d), before, "{args:?} wrote something");
    }
    // The current directory.
    let cwd = d.join(std::ffi::OsStr::from_bytes(b"cwd\xff"));
    std::fs::create_dir(&cwd).expect("mkdir");
    let o = output_within(fake_psc(&cwd, &["train", "--config", "../cfg.toml", "--out", "r"]), 60);
    assert_eq!(code(&o), 2, "{}", text(&o));
    assert!(std::fs::read_dir(&cwd).expect("ls").next().is_none(), "nothing written");
    // A path the sweep derives from its spec: the base config, a symlink into that directory.
    std::fs::rename(d.join("cfg.toml"), cwd.join("cfg.toml")).expect("mv");
    std::os::unix::fs::symlink(cwd.join("cfg.toml"), d.join("cfg.toml")).expect("ln");
    let before = snapshot(d);
    let o = output_within(fake_psc(d, &["sweep", "sw.toml", "--gpus", "none", "--out", "o"]), 60);
    assert_eq!(code(&o), 2, "{}", text(&o));
    assert!(text(&o).contains("base config") && text(&o).contains("UTF-8"), "{}", text(&o));
    assert_eq!(snapshot(d), before, "nothing written");
}

/// A FIFO where a run file, a config or a spec belongs is refused at once (exit 2, naming it as a
/// FIFO) by every command that would read or append to it — never opened blocking (each of these
/// hung before: a FIFO without a writer blocks the open forever). Each file is put back after.
#[test]
fn a_fifo_where_a_run_file_belongs_is_refused_never_read() {
    let tmp = evaluated();
    let d = tmp.path();
    std::fs::write(
        d.join("sw.toml"),
        "name = \"s\"\nbase = \"cfg.toml\"\nseeds = [1]\n\
                   [methods.b]\n\"curriculum.method\" = \"baseline\"\n",
    )
    .expect("spec");
    // Resume needs an unfinished run: `short` stops at its checkpoint of iteration 2 of 4.
    let o = fake_psc(d, &["train", "--config", "cfg.toml", "--out", "short"])
        .env("PSC_FAKE_NAN_AT", "3")
        .output()
        .expect("psc");
    assert_eq!(code(&o), 1, "{}", text(&o));
    let cases: &[(&str, &[&str])] = &[
        ("cfg.toml", &["train", "--config", "cfg.toml", "--out", "new"]),
        ("cfg.toml", &["config", "cfg.toml"]),
        ("sw.toml", &["sweep", "sw.toml", "--dry-run"]),
        ("run/config.resolved.toml", &["info", "run"]),
        ("run/config.resolved.toml", &["eval", "run", "--out", "e"]),
        ("run/manifest.json", &["info", "run"]),
        ("run/manifest.json", &["eval", "run", "--out", "e"]),
        ("run/checkpoints/iter_000004/manifest.json", &["eval", "run", "--out", "e"]),
        ("run/checkpoints/iter_000004/curriculum.json", &["eval", "run", "--out", "e"]),
        ("run/checkpoints/iter_000004/python/fake_state.json", &["eval", "run", "--out", "e"]),
        ("short/config.resolved.toml", &["resume", "short"]),
        ("short/manifest.json", &["resume", "short"]),
        ("short/metrics.jsonl", &["resume", "short"]),
        ("short/checkpoints/iter_000002/curriculum.json", &["resume", "short"]),
        ("short/log.txt", &["resume", "short"]),
        ("short/.psc.lock", &["resume", "short"]),
        ("run/.psc.eval.lock", &["eval", "run"]),
    ];
    for (rel, args) in cases {
        let path = d.join(rel);
        let kept = std::fs::read(&path).ok();
        let _ = std::fs::remove_file(&path);
        mkfifo(&path);
        let o = output_within(fake_psc(d, args), 30);
        std::fs::remove_file(&path).expect("rm fifo");
        if let Some(bytes) = kept {
            std::fs::write(&path, bytes).expect("restore");
        }
        assert_eq!(code(&o), 2, "{rel} under psc {args:?}: {}", text(&o));
        assert!(
            text(&o).contains("FIFO") || text(&o).contains("not a regular file"),
            "{rel} under psc {args:?}: {}",
            text(&o)
        );
    }
    // The reports read a run's summary only if it is a regular file: stated, not tabled, no hang.
    mkfifo(&d.join("run/eval/summary.json.fifo"));
    let summary = d.join("run/eval/summary.json");
    std::fs::rename(&summary, d.join("summary.kept")).expect("mv");
    std::fs::rename(d.join("run/eval/summary.json.fifo"), &summary).expect("mv");
    let o = output_within(fake_psc(d, &["report", "run", "--out", "rep"]), 60);
    let md = std::fs::read_to_string(d.join("rep/report.md")).unwrap_or_default();
    assert!(md.contains("FIFO"), "{}\n{md}", text(&o));
    assert!(!d.join("new").exists(), "nothing trained");
}

/// `psc eval` (and `resume`, `export`, `play`, `model`, `distill --teacher`) use a run only with the config it was trained
/// with: an edited or cut-short `config.resolved.toml` is refused by its sha256 in the manifest,
/// exit 2, nothing written — `psc eval` used to evaluate under whatever the file said, defaults
/// filling what was cut. Its own `--set` of the keys it may change keeps working.
#[test]
fn eval_refuses_an_edited_or_incomplete_config_as_resume_does() {
    let tmp = evaluated();
    let d = tmp.path();
    let args = ["eval", "run", "--out", "solver", "--set", "env.solver_iterations=3"];
    let o = fake_psc(d, &[&args[..], &["--set", "env.ls_iterations=5"]].concat())
        .output()
        .expect("psc");
    assert_eq!(code(&o), 0, "{}", text(&o));
    let s = common::read_json(&d.join("solver/summary.json"));
    assert_eq!(s["config"]["solver"], serde_json::json!({"iterations": 3, "ls_iterations": 5}));
    let path = d.join("run/config.resolved.toml");
    let original = std::fs::read_to_string(&path).expect("cfg");
    let cut = original.find("[eval]").expect("[eval]");
    for edited in
        [original.replace("num_envs = 8\n", "num_envs = 16\n"), original[..cut].to_string()]
    {
        assert_ne!(edited, original);
        std::fs::write(&path, &edited).expect("edit");
        let before = snapshot(d);
        // (`export` and `play` read it the same way, before they need the JAX pipeline.)
        for args in [&["eval", "run", "--out", "e"][..], &["eval", "run"], &["resume", "run"]] {
            let o = fake_psc(d, args).output().expect("psc");
            assert_eq!(code(&o), 2, "psc {args:?}: {}", text(&o));
            assert!(text(&o).contains("was edited after the run started"), "{}", text(&o));
        }
        assert_eq!(snapshot(d), before, "nothing written");
    }
    std::fs::write(&path, &original).expect("restore");
    let o = fake_psc(d, &["eval", "run", "--out", "e"]).output().expect("psc");
    assert_eq!(code(&o), 0, "{}", text(&o));
}

/// A shipped model copied read-only (`chmod -R a-w`) is evaluated with `--out` elsewhere, and
/// nothing in it changes — no lock file either: `psc eval` used to take its lock in the model dir
/// (EACCES for a user without write permission there). The lock now guards what is written: the
/// `--out` dir.
#[test]
fn a_read_only_shipped_model_is_evaluated_with_out_elsewhere() {
    let tmp = tempfile::tempdir().expect("tmp");
    let model = tmp.path().join("model");
    let src = common::repo_root().join("models/psc_anymal_d_seed13_it3000");
    let copy = Command::new("cp").arg("-r").arg(&src).arg(&model).status().expect("cp");
    assert!(copy.success());
    let listing = |d: &Path| -> Vec<String> {
        let out =
            Command::new("find").arg(d).arg("-printf").arg("%P %m %s\n").output().expect("find");
        let mut lines: Vec<String> =
            String::from_utf8_lossy(&out.stdout).lines().map(String::from).collect();
        lines.sort();
        lines
    };
    let chmod = |mode: &str| {
        assert!(
            Command::new("chmod").args(["-R", mode]).arg(&model).status().expect("chmod").success()
        );
    };
    chmod("a-w");
    let before = (listing(&model), common::files_under(&model, None));
    let o = fake_psc(tmp.path(), &["eval", "--model", "model", "--out", "elsewhere"])
        .output()
        .expect("psc");
    let after = (listing(&model), common::files_under(&model, None));
    chmod("u+w");
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert!(tmp.path().join("elsewhere/summary.json").is_file());
    assert_eq!(after, before, "the model dir is left exactly as it was");
}

/// `psc report` tables a run's evaluation only if it is the run's own and its numbers hold: a
/// summary copied from another run (same config: its checkpoint manifest's sha256 differs; another
/// seed: its config differs), a diagnostic outside its range (a Spearman of 5.0 was tabled) and a
/// breakdown with more failures than episodes (printed `699800609776538240.0 ± …`) are each stated
/// as that run's problem in report.md, never tabled.
#[test]
fn report_states_a_foreign_or_impossible_summary_instead_of_tabling_it() {
    let tmp = evaluated();
    let d = tmp.path();
    for (name, seed) in [("twin", "7"), ("other", "8")] {
        for args in [
            &["train", "--config", "cfg.toml", "--out", name, "--set", &format!("seed={seed}")][..],
            &["eval", name],
        ] {
            let o = fake_psc(d, args).output().expect("psc");
            assert_eq!(code(&o), 0, "{}", text(&o));
        }
    }
    let own = std::fs::read_to_string(d.join("run/eval/summary.json")).expect("summary");
    let report = |what: &str| -> String {
        let o = fake_psc(d, &["report", "run", "--out", "rep"]).output().expect("psc");
        let md = std::fs::read_to_string(d.join("rep/report.md")).unwrap_or_default();
        assert!(md.contains("run"), "{what}: {}\n{md}", text(&o));
        md
    };
    assert!(!report("own").contains("eval/summary.json is"), "the run's own summary is tabled");
    let edit = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut v: serde_json::Value = serde_json::from_str(&own).expect("json");
        f(&mut v);
        std::fs::write(d.join("run/eval/summary.json"), v.to_string()).expect("write");
    };
    type Edit<'a> = Box<dyn Fn(&mut serde_json::Value) + 'a>;
    let cases: [(&str, Edit, &str); 4] = [
        (
            "copied from a twin",
            Box::new(|v| *v = common::read_json(&d.join("twin/eval/summary.json"))),
            "not this run's",
        ),
        (
            "copied from another seed",
            Box::new(|v| {
                *v = common::read_json(&d.join("other/eval/summary.json"));
                // Even with this run's checkpoint digest, its config is another run's.
                v["checkpoint_manifest_sha256"] = serde_json::from_str::<serde_json::Value>(&own)
                    .expect("json")["checkpoint_manifest_sha256"]
                    .clone();
            }),
            "differs from the run's config.resolved.toml in seed",
        ),
        (
            "a Spearman of 5",
            Box::new(|v| v["diagnostics"]["clean_pooled"]["spearman"]["value"] = 5.0.into()),
            "spearman = 5 is outside its range [-1, 1]",
        ),
        (
            "more failures than episodes in a level",
            Box::new(|v| {
                let c = &mut v["conditions"]["clean_v1"];
                c["episodes_by_level"] = serde_json::json!([10, 5]);
                c["success_pct_by_level"] = serde_json::json!([null, 100.0]);
                c["failures_by_level"] = serde_json::json!([20, 0]);
            }),
            "level 0: 20 failures of 10 episodes",
        ),
    ];
    for (what, change, says) in cases {
        edit(&*change);
        let md = report(what);
        assert!(md.contains(says), "{what}: {md}");
        assert!(!md.contains("699800609776538240"), "{what}: {md}");
    }
}

/// Two `psc sweep --only-index` tasks with different `--set`, started together on a fresh sweep
/// dir: exactly one passes the one-config check, the other is refused (exit 2) — both used to pass
/// (neither run dir existed yet when each looked), mixing two configs in one cohort. The claim is
/// recorded, so a task whose sibling's run dir does not exist yet is refused as well.
#[test]
fn only_index_tasks_of_different_configs_cannot_both_claim_a_fresh_sweep() {
    let tmp = tempfile::tempdir().expect("tmp");
    let d = tmp.path();
    std::fs::write(d.join("cfg.toml"), fake_config(2, 1)).expect("cfg");
    std::fs::write(
        d.join("sw.toml"),
        "name = \"race\"\nbase = \"cfg.toml\"\nseeds = [1, 2]\n\
         [methods.baseline]\n\"curriculum.method\" = \"baseline\"\n",
    )
    .expect("spec");
    let task = |out: &str, index: &str, iterations: &str| {
        let mut c =
            fake_psc(d, &["sweep", "sw.toml", "--gpus", "none", "--no-report", "--out", out]);
        c.args(["--only-index", index, "--set", &format!("run.iterations={iterations}")]);
        c.stdout(Stdio::piped()).stderr(Stdio::piped());
        c
    };
    for round in 0..4 {
        let out = format!("out{round}");
        let a = task(&out, "0", "2").spawn().expect("spawn");
        let b = task(&out, "1", "3").spawn().expect("spawn");
        let (a, b) = (a.wait_with_output().expect("a"), b.wait_with_output().expect("b"));
        let mut codes = [code(&a), code(&b)];
        codes.sort();
        assert_eq!(codes, [0, 2], "round {round}:\n{}\n{}", text(&a), text(&b));
        let refused = if code(&a) == 2 { &a } else { &b };
        assert!(text(refused).contains("another config"), "{}", text(refused));
    }
    // Deterministic: the first task's run dir is gone (as if not created yet); its claim is not.
    let a = task("det", "0", "2").output().expect("a");
    assert_eq!(code(&a), 0, "{}", text(&a));
    std::fs::remove_dir_all(d.join("det/race/baseline/seed_1")).expect("rm");
    let b = task("det", "1", "3").output().expect("b");
    assert_eq!(code(&b), 2, "{}", text(&b));
    assert!(text(&b).contains("run.iterations"), "{}", text(&b));
    assert!(!d.join("det/race/baseline/seed_2").exists(), "nothing run");
    // The same config is no conflict: the second task of the first one's --set runs.
    let c = task("det", "1", "2").output().expect("c");
    assert_eq!(code(&c), 0, "{}", text(&c));
}
