//! `psc sweep` end to end through the real binary with the fake backend (`PSC_BACKEND=fake`):
//! a whole cohort, a kill mid-way and a re-run that continues without retraining finished runs,
//! SIGINT forwarding, one run per GPU id, a failing run among good ones, `--dry-run`, and the
//! Slurm scripts (text, submission through a stand-in `sbatch`, and the task body run for real).

use crate::common;

use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

use common::{code, fake_config, fake_psc, files_under, signal};

struct Sandbox {
    dir: tempfile::TempDir,
}

impl Sandbox {
    /// A temp dir with `cfg.toml` and `spec.toml` (methods `a`, `b` × seeds 13, 19 unless given).
    fn new(spec_body: &str) -> Sandbox {
        let dir = tempfile::tempdir().expect("tmp");
        let config = fake_config(6, 2) + "[eval]\nnum_envs = 12\n";
        std::fs::write(dir.path().join("cfg.toml"), config).expect("cfg");
        std::fs::write(dir.path().join("spec.toml"), spec_body).expect("spec");
        Sandbox { dir }
    }

    fn path(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }

    fn cmd(&self, args: &[&str]) -> Command {
        let mut c = fake_psc(self.dir.path(), args);
        c.env_remove("PSC_PROGRESS");
        c
    }

    fn sweep(&self, extra: &[&str]) -> Command {
        let mut args = vec!["sweep", "spec.toml", "--out", "out"];
        args.extend_from_slice(extra);
        self.cmd(&args)
    }

    fn run_dir(&self, label: &str, seed: u64) -> PathBuf {
        self.path(&format!("out/s/{label}/seed_{seed}"))
    }
}

const SPEC: &str = r#"
name = "s"
base = "cfg.toml"
seeds = [13, 19]
[methods.a]
"curriculum.method" = "lp"
[methods.b]
"curriculum.method" = "psc"
"#;

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn mtime(p: &Path) -> SystemTime {
    std::fs::metadata(p).and_then(|m| m.modified()).expect("mtime")
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn json(p: &Path) -> serde_json::Value {
    common::read_json(p)
}

fn manifest_iteration(run: &Path) -> u64 {
    std::fs::read_to_string(run.join("manifest.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["iteration"].as_u64())
        .unwrap_or(0)
}

fn wait_until(what: &str, limit: Duration, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn wait_exit(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let t = Instant::now();
    loop {
        if let Some(s) = child.try_wait().expect("wait") {
            return s;
        }
        if t.elapsed() > limit {
            let _ = child.kill();
            panic!("process did not exit within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Direct children of `pid` (from /proc).
fn children_of(pid: u32) -> Vec<i32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").expect("/proc").flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<i32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else { continue };
        // Fields after the parenthesized command name: state, ppid, …
        let Some(rest) = stat.rsplit(')').next() else { continue };
        let ppid: Option<u32> = rest.split_whitespace().nth(1).and_then(|x| x.parse().ok());
        if ppid == Some(pid) {
            out.push(p);
        }
    }
    out
}

fn alive(pid: i32) -> bool {
    // A zombie still has a /proc entry; it is dead for our purposes.
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| !s.rsplit(')').next().unwrap_or("").trim_start().starts_with('Z'))
        .unwrap_or(false)
}

fn headers(log: &Path, step: &str) -> usize {
    read(log)
        .lines()
        .filter(|l| l.starts_with("=== psc sweep") && l.contains(&format!("| step {step} |")))
        .count()
}

#[test]
fn sweep_runs_everything_then_a_killed_sweep_continues_without_redoing_finished_runs() {
    let sb = Sandbox::new(SPEC);
    // 1. The plan first: four new runs.
    let o = sb.sweep(&["--dry-run"]).output().expect("dry run");
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let plan = text(&o.stdout);
    assert_eq!(plan.matches(" new ").count(), 4, "{plan}");
    assert!(plan.contains("4 of 4 runs to do"), "{plan}");
    assert!(!sb.path("out/s").exists(), "--dry-run must not create anything");

    // 2. Start, slowly (80 ms per iteration), one run at a time; kill sweep and children hard once
    //    the first run is finished and the second has a checkpoint.
    let mut child = sb
        .sweep(&["--jobs", "1"])
        .env("PSC_FAKE_SLEEP_MS", "80")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .process_group(0)
        .spawn()
        .expect("spawn sweep");
    let first = sb.run_dir("a", 13);
    let second = sb.run_dir("a", 19);
    wait_until("run a/13 evaluated and a/19 checkpointed", Duration::from_secs(60), || {
        first.join("eval/summary.json").is_file() && manifest_iteration(&second) >= 2
    });
    let kids = children_of(child.id());
    assert_eq!(kids.len(), 1, "one run at a time: {kids:?}");
    for k in &kids {
        // SAFETY: kill(2) on our own descendants.
        unsafe { libc::kill(*k, libc::SIGKILL) };
    }
    child.kill().expect("SIGKILL sweep");
    let _ = child.wait();
    wait_until("children gone", Duration::from_secs(10), || kids.iter().all(|k| !alive(*k)));
    assert!(manifest_iteration(&second) < 6, "killed before the end");

    let first_manifest = mtime(&first.join("manifest.json"));
    let first_summary = mtime(&first.join("eval/summary.json"));
    let plan = text(&sb.sweep(&["--dry-run"]).output().expect("dry").stdout);
    assert!(plan.contains("done (6 it.)"), "{plan}");
    assert!(plan.contains("resumable at iteration"), "{plan}");

    // 3. Re-run: finishes everything, skips a/13, resumes a/19.
    let o = sb.sweep(&[]).output().expect("rerun");
    assert_eq!(code(&o), 0, "{}\n{}", text(&o.stdout), text(&o.stderr));
    assert_eq!(mtime(&first.join("manifest.json")), first_manifest, "a finished run was retrained");
    assert_eq!(
        mtime(&first.join("eval/summary.json")),
        first_summary,
        "a finished run was re-evaluated"
    );
    assert_eq!(headers(&first.join("log.txt"), "train"), 1);
    assert_eq!(headers(&second.join("log.txt"), "train"), 1);
    assert_eq!(headers(&second.join("log.txt"), "resume"), 1, "{}", read(&second.join("log.txt")));
    let summary = json(&sb.path("out/s/sweep_summary.json"));
    let outcomes: Vec<(String, String)> = summary["runs"]
        .as_array()
        .expect("runs")
        .iter()
        .map(|r| {
            (
                format!("{}/{}", r["label"].as_str().unwrap_or(""), r["seed"]),
                r["outcome"].as_str().unwrap_or("").to_string(),
            )
        })
        .collect();
    assert_eq!(
        outcomes,
        [
            ("a/13".to_string(), "already_done".to_string()),
            ("a/19".to_string(), "completed".to_string()),
            ("b/13".to_string(), "completed".to_string()),
            ("b/19".to_string(), "completed".to_string())
        ]
    );
    for (l, s) in [("a", 13), ("a", 19), ("b", 13), ("b", 19)] {
        let m = json(&sb.run_dir(l, s).join("manifest.json"));
        assert_eq!(m["iteration"], 6);
        assert_eq!(m["finished"], true);
        assert!(sb.run_dir(l, s).join("eval/summary.json").is_file());
    }
    // The resumed run's metrics cover every iteration exactly once.
    let its: Vec<u64> = read(&second.join("metrics.jsonl"))
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).expect("line")["iteration"]
                .as_u64()
                .expect("it")
        })
        .collect();
    assert_eq!(its, [0, 1, 2, 3, 4, 5]);
    // The report ran over the cohort.
    let report = read(&sb.path("out/s/report/report.md"));
    assert!(report.contains("| Clean | v1 |"), "{report}");
    assert!(report.contains("FAKE EVALUATION"), "{report}");

    // 4. A third run has nothing to do.
    let o = sb.sweep(&[]).output().expect("third");
    assert_eq!(code(&o), 0);
    assert!(text(&o.stdout).contains("4 of 4 runs done, 0 failed"), "{}", text(&o.stdout));
    assert_eq!(mtime(&first.join("manifest.json")), first_manifest);
}

#[test]
fn sigint_is_forwarded_children_checkpoint_and_the_sweep_exits_130() {
    let sb = Sandbox::new(SPEC);
    let mut child = sb
        .sweep(&["--jobs", "2", "--set", "run.iterations=40"])
        .env("PSC_FAKE_SLEEP_MS", "60")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let (r1, r2) = (sb.run_dir("a", 13), sb.run_dir("a", 19));
    wait_until("both running runs checkpointed", Duration::from_secs(60), || {
        manifest_iteration(&r1) >= 2 && manifest_iteration(&r2) >= 2
    });
    let kids = children_of(child.id());
    assert_eq!(kids.len(), 2, "{kids:?}");
    signal(&child, libc::SIGINT);
    let status = wait_exit(&mut child, Duration::from_secs(30));
    assert_eq!(status.code(), Some(130));
    let out = child.wait_with_output().expect("output");
    assert!(text(&out.stdout).contains("interrupted"), "{}", text(&out.stdout));
    for r in [&r1, &r2] {
        let log = read(&r.join("log.txt"));
        assert!(log.contains("=== train finished: exit code 130"), "{log}");
        let it = manifest_iteration(r);
        assert!((2..40).contains(&it), "checkpoint at the interruption: {it}");
    }
    assert!(!sb.run_dir("b", 13).exists(), "no new run starts after the interrupt");
    // The re-run resumes both and does the rest.
    let o = sb.sweep(&["--jobs", "2", "--set", "run.iterations=40"]).output().expect("rerun");
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    assert_eq!(headers(&r1.join("log.txt"), "resume"), 1);
    assert_eq!(manifest_iteration(&sb.run_dir("b", 19)), 40);
}

#[test]
fn one_run_per_gpu_at_a_time_and_the_device_is_logged() {
    let sb = Sandbox::new(SPEC);
    let o = sb
        .sweep(&["--gpus", "0,1", "--jobs", "2", "--no-report"])
        .env("PSC_FAKE_SLEEP_MS", "30")
        .output()
        .expect("sweep");
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let summary = json(&sb.path("out/s/sweep_summary.json"));
    assert_eq!(summary["slots"], serde_json::json!(["GPU 0", "GPU 1"]));
    let mut spans: Vec<(String, u128, u128)> = Vec::new();
    for r in summary["runs"].as_array().expect("runs") {
        let steps = r["steps"].as_array().expect("steps");
        assert_eq!(steps.len(), 2, "train + eval: {r}");
        let dev = steps[0]["device"].as_str().expect("device").to_string();
        assert!(steps.iter().all(|s| s["device"] == dev.as_str()), "a run stays on its GPU: {r}");
        let start = steps[0]["started_unix_ms"].as_u64().expect("start") as u128;
        let end = steps[1]["finished_unix_ms"].as_u64().expect("end") as u128;
        spans.push((dev.clone(), start, end));
        let log = read(Path::new(r["log"].as_str().expect("log")));
        let id = dev.trim_start_matches("GPU ");
        assert!(log.contains(&format!("device {dev} (CUDA_VISIBLE_DEVICES=\"{id}\")")), "{log}");
    }
    let used: std::collections::BTreeSet<&str> = spans.iter().map(|s| s.0.as_str()).collect();
    assert_eq!(used.len(), 2, "both GPUs used: {spans:?}");
    for (i, a) in spans.iter().enumerate() {
        for b in &spans[i + 1..] {
            if a.0 == b.0 {
                assert!(a.2 <= b.1 || b.2 <= a.1, "two runs overlapped on {}: {a:?} {b:?}", a.0);
            }
        }
    }
    // The two GPUs did work at the same time (otherwise the test shows nothing).
    let overlap = spans.iter().any(|a| spans.iter().any(|b| a.0 != b.0 && a.1 < b.2 && b.1 < a.2));
    assert!(overlap, "{spans:?}");
    assert!(
        text(&o.stdout).contains("GPU 0") && text(&o.stdout).contains("GPU 1"),
        "{}",
        text(&o.stdout)
    );
}

#[test]
fn a_failing_run_does_not_stop_the_others_and_is_named() {
    // NaN at iteration 4 only reaches the runs of `b`, which train 6 iterations; `a` trains 3.
    let sb = Sandbox::new(
        r#"
name = "s"
base = "cfg.toml"
seeds = [13, 19]
[methods.a]
"run.iterations" = 3
[methods.b]
"run.iterations" = 6
"#,
    );
    let o = sb.sweep(&["--jobs", "2"]).env("PSC_FAKE_NAN_AT", "4").output().expect("sweep");
    assert_eq!(code(&o), 1, "{}\n{}", text(&o.stdout), text(&o.stderr));
    let out = text(&o.stdout);
    for s in [13, 19] {
        assert!(sb.run_dir("a", s).join("eval/summary.json").is_file(), "a/{s} finished");
        let log = sb.run_dir("b", s).join("log.txt");
        assert!(out.contains(&format!("failed: b/seed_{s} — log {}", log.display())), "{out}");
        assert!(read(&log).contains("=== train finished: exit code 1"), "{}", read(&log));
    }
    assert!(out.contains("2 of 4 runs done, 2 failed"), "{out}");
    let report = read(&sb.path("out/s/report/report.md"));
    assert!(report.contains("MISSING: b seed 13"), "{report}");
}

#[test]
fn bad_specs_and_overrides_exit_2_before_anything_runs() {
    let sb = Sandbox::new(SPEC);
    let o = sb.sweep(&["--set", "ppo.epochz=3"]).output().expect("sweep");
    assert_eq!(code(&o), 2, "{}", text(&o.stderr));
    assert!(text(&o.stderr).contains("ppo.epochz"), "{}", text(&o.stderr));
    assert!(!sb.path("out").exists());
    std::fs::write(
        sb.path("bad.toml"),
        "name = \"s\"\nbase = \"cfg.toml\"\nseeds = [1]\nmethodz = 1\n",
    )
    .expect("w");
    let o = sb.cmd(&["sweep", "bad.toml"]).output().expect("sweep");
    assert_eq!(code(&o), 2);
    assert!(text(&o.stderr).contains("methodz"), "{}", text(&o.stderr));
    // A FIFO as the spec is refused, not read (that read would block).
    let fifo =
        std::ffi::CString::new(sb.path("fifo.toml").to_string_lossy().into_owned()).expect("path");
    // SAFETY: mkfifo on a NUL-terminated path this test owns.
    assert_eq!(unsafe { libc::mkfifo(fifo.as_ptr(), 0o644) }, 0);
    let o = sb.cmd(&["sweep", "fifo.toml"]).output().expect("sweep");
    assert_eq!(code(&o), 2);
    assert!(text(&o.stderr).contains("not a regular file"), "{}", text(&o.stderr));
    let o = sb.sweep(&["--only-index", "9"]).output().expect("sweep");
    assert_eq!(code(&o), 2);
    assert!(text(&o.stderr).contains("has 4 runs"), "{}", text(&o.stderr));
}

/// A stand-in `sbatch`/`scontrol` pair that records their arguments.
fn fake_slurm_bin(dir: &Path) -> PathBuf {
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).expect("bin");
    let calls = dir.join("slurm_calls.txt");
    let write = |name: &str, body: String| {
        let p = bin.join(name);
        std::fs::write(&p, body).expect("script");
        use std::os::unix::fs::PermissionsExt as _;
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    };
    write(
        "sbatch",
        format!(
            "#!/bin/sh\necho \"sbatch $*\" >> {calls}\nn=$(grep -c '^sbatch' {calls})\necho \"$((4000 + n));cluster\"\n",
            calls = calls.display()
        ),
    );
    write("scontrol", format!("#!/bin/sh\necho \"scontrol $*\" >> {}\n", calls.display()));
    bin
}

/// The array script's body as Slurm would run it for task 2 of job 4001 (b/13), on the fake
/// backend at 60 ms an iteration, with `path` (the fake `sbatch`/`scontrol` first) as PATH.
fn array_task(sb: &Sandbox, path: &str) -> Child {
    Command::new("bash")
        .arg(sb.path("out/s/slurm/array.sbatch"))
        .current_dir(sb.dir.path())
        .env("PATH", path)
        .env("PSC_BACKEND", "fake")
        .env("PSC_FAKE_SLEEP_MS", "60")
        .env("SLURM_ARRAY_TASK_ID", "2")
        .env("SLURM_ARRAY_JOB_ID", "4001")
        .env_remove("CUDA_VISIBLE_DEVICES")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("task")
}

#[test]
fn slurm_scripts_are_written_submitted_and_their_task_body_trains_and_requeues() {
    let sb = Sandbox::new(SPEC);
    // Without sbatch (a PATH without it, even where Slurm is installed): scripts and instructions.
    let o = sb
        .sweep(&["--slurm", "--set", "run.iterations=30"])
        .env("PATH", sb.path("no-bin"))
        .output()
        .expect("slurm");
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    assert!(text(&o.stdout).contains("sbatch is not on PATH"), "{}", text(&o.stdout));
    let array = read(&sb.path("out/s/slurm/array.sbatch"));
    assert!(array.contains("#SBATCH --array=0-3\n"), "{array}");
    assert!(array.contains("--only-index \"$SLURM_ARRAY_TASK_ID\""), "{array}");
    assert!(array.contains("--set run.iterations=30"), "{array}");
    let syntax = Command::new("bash")
        .arg("-n")
        .arg(sb.path("out/s/slurm/array.sbatch"))
        .status()
        .expect("bash -n");
    assert!(syntax.success());

    // With a stand-in sbatch on PATH: the array, then the report with afterany on the array id.
    let bin = fake_slurm_bin(sb.dir.path());
    let path = format!("{}:/usr/bin:/bin", bin.display());
    let o = sb
        .sweep(&["--slurm", "--set", "run.iterations=30"])
        .env("PATH", &path)
        .output()
        .expect("slurm");
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let calls = read(&sb.path("slurm_calls.txt"));
    let lines: Vec<&str> = calls.lines().collect();
    assert_eq!(lines.len(), 2, "{calls}");
    assert_eq!(
        lines[0],
        format!("sbatch --parsable {}", sb.path("out/s/slurm/array.sbatch").display())
    );
    assert_eq!(
        lines[1],
        format!(
            "sbatch --parsable --dependency=afterany:4001 {}",
            sb.path("out/s/slurm/report.sbatch").display()
        )
    );
    assert!(text(&o.stdout).contains("submitted array job 4001"), "{}", text(&o.stdout));

    // Run the array script's body as Slurm would for task 2 (b/13), then signal it the way
    // `--signal=B:USR1@…` does: psc checkpoints, the task requeues itself.
    std::fs::remove_file(sb.path("slurm_calls.txt")).expect("rm");
    let mut task = array_task(&sb, &path);
    let run = sb.run_dir("b", 13);
    wait_until("task checkpointed", Duration::from_secs(60), || manifest_iteration(&run) >= 2);
    signal(&task, libc::SIGUSR1); // the batch shell
    let status = wait_exit(&mut task, Duration::from_secs(30));
    assert_eq!(status.code(), Some(0), "a requeued task exits 0");
    let calls = read(&sb.path("slurm_calls.txt"));
    assert_eq!(calls.trim(), "scontrol requeue 4001_2", "{calls}");
    assert!(read(&run.join("log.txt")).contains("=== train finished: exit code 130"));
    assert!(manifest_iteration(&run) < 30);
    // SIGTERM (scancel, preemption) makes the run checkpoint too, but the task must not requeue
    // itself: a cancelled task stays cancelled, and a preempted one is Slurm's to requeue.
    std::fs::remove_file(sb.path("slurm_calls.txt")).expect("rm");
    let before = manifest_iteration(&run);
    let mut task = array_task(&sb, &path);
    wait_until("task resumed and checkpointed", Duration::from_secs(60), || {
        manifest_iteration(&run) >= before + 2
    });
    signal(&task, libc::SIGTERM); // the batch shell
    let status = wait_exit(&mut task, Duration::from_secs(30));
    assert_eq!(status.code(), Some(130), "a terminated task passes psc's exit code on");
    assert!(!sb.path("slurm_calls.txt").exists(), "SIGTERM must not requeue the task");
    assert!(read(&run.join("log.txt")).contains("=== resume finished: exit code 130"));
    assert!(manifest_iteration(&run) < 30);
    // The requeued task resumes and finishes (no signal this time).
    let o = Command::new("bash")
        .arg(sb.path("out/s/slurm/array.sbatch"))
        .current_dir(sb.dir.path())
        .env("PATH", &path)
        .env("PSC_BACKEND", "fake")
        .env("SLURM_ARRAY_TASK_ID", "2")
        .env("SLURM_ARRAY_JOB_ID", "4001")
        .env_remove("CUDA_VISIBLE_DEVICES")
        .output()
        .expect("task again");
    assert_eq!(code(&o), 0, "{}\n{}", text(&o.stdout), text(&o.stderr));
    assert_eq!(manifest_iteration(&run), 30);
    assert!(run.join("eval/summary.json").is_file());
    assert_eq!(headers(&run.join("log.txt"), "resume"), 2);
    // Only that run was touched.
    assert!(!sb.run_dir("a", 13).exists());
}

/// One writer per sweep dir, by an OS lock: a whole sweep holds `.sweep.lock` exclusively,
/// `--only-index` tasks shared. A second whole sweep, or a task beside a whole sweep, exits 2 and
/// writes nothing; tasks run beside one another.
#[test]
fn a_sweep_dir_has_one_writer_and_only_index_honours_it() {
    let sb = Sandbox::new(SPEC);
    let sweep_dir = sb.path("out/s");
    std::fs::create_dir_all(&sweep_dir).expect("mkdir");
    let whole = psc::sweep::SweepLock::acquire(&sweep_dir, true).expect("a whole sweep");
    for extra in [&[][..], &["--only-index", "0"][..]] {
        let o = sb.sweep(extra).output().expect("sweep");
        assert_eq!(code(&o), 2, "{extra:?}: {}", text(&o.stderr));
        assert!(text(&o.stderr).contains("psc sweep is running in"), "{}", text(&o.stderr));
        assert!(
            text(&o.stderr).contains(&format!("pid {}", std::process::id())),
            "{}",
            text(&o.stderr)
        );
        let names: Vec<_> =
            std::fs::read_dir(&sweep_dir).expect("ls").flatten().map(|e| e.file_name()).collect();
        assert_eq!(names, [".sweep.lock"], "nothing written by the refused sweep");
    }
    drop(whole);
    let task = psc::sweep::SweepLock::acquire(&sweep_dir, false).expect("an --only-index task");
    let o = sb.sweep(&["--no-report"]).output().expect("sweep");
    assert_eq!(code(&o), 2, "a whole sweep beside a task: {}", text(&o.stderr));
    let o = sb.sweep(&["--only-index", "1"]).output().expect("sweep");
    assert_eq!(code(&o), 0, "a task beside a task: {}", text(&o.stderr));
    assert!(sb.run_dir("a", 19).join("eval/summary.json").is_file());
    drop(task);
}

/// The sweep's restart path (a run dir without a complete checkpoint is removed and trained
/// afresh) takes the run dir's lock first: a live writer's dir is refused and left as it was.
#[test]
fn a_restart_does_not_remove_a_live_run_dir() {
    let sb = Sandbox::new(SPEC);
    // A run that failed at its first iteration: a manifest at iteration 0, no checkpoint.
    let o = sb.sweep(&["--only-index", "0"]).env("PSC_FAKE_NAN_AT", "0").output().expect("sweep");
    assert_eq!(code(&o), 1, "{}", text(&o.stderr));
    let run = sb.run_dir("a", 13);
    assert_eq!(manifest_iteration(&run), 0);
    let before = files_under(&run, None);
    let held = psc::run_dir::lock(&run, "train").expect("a live writer");
    let before_locked = files_under(&run, None);
    let o = sb.sweep(&["--only-index", "0"]).output().expect("sweep");
    let out = format!("{}{}", text(&o.stdout), text(&o.stderr));
    assert_eq!(code(&o), 1, "{out}");
    assert!(out.contains("in use by another psc"), "{out}");
    assert_eq!(files_under(&run, None), before_locked, "the live run dir is untouched");
    assert!(before.len() > 2, "{before:?}");
    drop(held);
    let o = sb.sweep(&["--only-index", "0"]).output().expect("sweep");
    assert_eq!(code(&o), 0, "once free, the restart goes ahead: {}", text(&o.stderr));
    assert_eq!(manifest_iteration(&run), 6);
}

/// A cohort has one config: a re-run with another `--set` is refused as a whole (exit 2, the
/// differing key named) before it writes anything — no new run joins the old ones.
#[test]
fn a_sweep_re_run_under_another_config_is_refused_as_a_whole() {
    let sb = Sandbox::new(SPEC);
    let o = sb.sweep(&["--only-index", "0"]).output().expect("sweep");
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let before = files_under(&sb.path("out"), None);
    let o = sb.sweep(&["--set", "ppo.epochs=3"]).output().expect("sweep");
    assert_eq!(code(&o), 2, "{}", text(&o.stderr));
    let err = text(&o.stderr);
    assert!(err.contains("a cohort has one config") && err.contains("ppo.epochs"), "{err}");
    assert!(err.contains("a/seed_13"), "{err}");
    assert_eq!(files_under(&sb.path("out"), None), before, "nothing written");
    assert!(!sb.run_dir("b", 13).exists());
}
