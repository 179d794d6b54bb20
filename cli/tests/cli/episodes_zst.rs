//! `run.episode_log_format = "jsonl.zst"` end to end through the real `psc` binary with the fake
//! backend: `episodes.jsonl.zst` decompresses to the plain log of the same run, survives a stop,
//! a kill and a torn last frame on resume, is refused when damaged before its last sync, and
//! `psc curriculum replay` reads it.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Child, Output, Stdio};

use common::{code, signal, stderr, wait_for_lines};

const ZST: &str = "run.episode_log_format=jsonl.zst";

use common::FakeSandbox as Sandbox;

impl Sandbox {
    fn train_ok(&self, out: &str, extra: &[&str]) -> Output {
        let mut args = vec!["train", "--config", "cfg.toml", "--out", out];
        for e in extra {
            args.extend_from_slice(&["--set", e]);
        }
        let o = self.cmd(&args).output().expect("run psc");
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        o
    }
    /// `psc train` in the background with `--set ZST`, each fake iteration taking `sleep_ms`.
    fn spawn_zst(&self, out: &str, sleep_ms: u64) -> Child {
        self.cmd(&["train", "--config", "cfg.toml", "--out", out, "--set", ZST])
            .env("PSC_FAKE_SLEEP_MS", sleep_ms.to_string())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn")
    }
    fn resume(&self, run: &str) -> Output {
        self.cmd(&["resume", run]).output().expect("resume")
    }
}

/// Everything the `.zst` log decodes to (it must hold only complete frames).
fn decompressed(path: &Path) -> Vec<u8> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    zstd::stream::decode_all(&bytes[..]).expect("decodes")
}

/// The (offset, size) of each complete frame (the decoder `psc` itself uses).
fn frames(bytes: &[u8]) -> Vec<(usize, usize)> {
    psc::logging::decode_zst_frames(bytes, Path::new("episodes.jsonl.zst")).expect("decodes").frames
}

/// SIGTERM a `.zst` run after iteration 4 (it syncs and checkpoints, exit 130).
fn stopped_zst_run(sb: &Sandbox, out: &str) -> PathBuf {
    let mut child = sb.spawn_zst(out, 150);
    let run = sb.path(out);
    wait_for_lines(&run.join("metrics.jsonl"), 4, &mut child);
    signal(&child, libc::SIGTERM);
    let o = child.wait_with_output().expect("wait");
    assert_eq!(code(&o), 130, "{}", stderr(&o));
    run
}

fn replay(sb: &Sandbox, file: &Path, extra: &[&str]) -> Vec<u8> {
    let mut args = vec!["curriculum", "replay", file.to_str().expect("utf8")];
    args.extend_from_slice(extra);
    let o = sb.cmd(&args).output().expect("replay");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    o.stdout
}

/// The same run in both formats: the `.zst` log decompresses to the plain log's bytes, the plain
/// run writes no `.zst` (and vice versa), and `psc curriculum replay` prints the same on both.
#[test]
fn zst_log_decompresses_to_the_plain_log_and_replays_the_same() {
    let sb = Sandbox::new();
    sb.train_ok("plain", &[]);
    sb.train_ok("zst", &[ZST]);
    let plain = sb.path("plain/episodes.jsonl");
    let zst = sb.path("zst/episodes.jsonl.zst");
    assert!(!sb.path("plain/episodes.jsonl.zst").exists());
    assert!(!sb.path("zst/episodes.jsonl").exists());
    let text = std::fs::read(&plain).expect("plain");
    assert!(!text.is_empty());
    assert_eq!(decompressed(&zst), text);
    // One frame per checkpoint (3, 6, 9, 10): each log sync finishes one.
    assert_eq!(frames(&std::fs::read(&zst).expect("zst")).len(), 4);

    let cfg = sb.path("zst/config.resolved.toml");
    let cfg = cfg.to_str().expect("utf8");
    for extra in [&["--config", cfg][..], &["--method", "psc", "--format", "table"][..]] {
        assert_eq!(replay(&sb, &zst, extra), replay(&sb, &plain, extra), "{extra:?}");
    }
}

/// On the repo's quickstart config (fake backend) the compressed log is 4.5× smaller (measured:
/// 126,656 → 28,097 bytes); the test asserts ≥ 3.5×.
#[test]
fn zst_log_is_much_smaller_on_the_quickstart() {
    let sb = Sandbox::new();
    let quickstart = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/quickstart.toml");
    let q = quickstart.to_str().expect("utf8");
    for (out, format) in [("plain", "jsonl"), ("zst", "jsonl.zst")] {
        let set = format!("run.episode_log_format={format}");
        let o =
            sb.cmd(&["train", "--config", q, "--out", out, "--set", &set]).output().expect("train");
        assert_eq!(code(&o), 0, "{}", stderr(&o));
    }
    let plain = std::fs::metadata(sb.path("plain/episodes.jsonl")).expect("plain").len();
    let zst = std::fs::metadata(sb.path("zst/episodes.jsonl.zst")).expect("zst").len();
    let ratio = plain as f64 / zst as f64;
    assert!(ratio >= 3.5, "compression ratio {ratio:.2} ({plain} → {zst} bytes)");
    assert_eq!(
        decompressed(&sb.path("zst/episodes.jsonl.zst")),
        std::fs::read(sb.path("plain/episodes.jsonl")).expect("r")
    );
}

/// Stopped (SIGTERM: sync + checkpoint) and killed (SIGKILL between checkpoints) `.zst` runs,
/// resumed, decompress to exactly the log of an uninterrupted run; the resumed file starts with
/// the kept lines as one frame and appends frames after it.
#[test]
fn stopped_or_killed_then_resumed_matches_an_uninterrupted_run() {
    let sb = Sandbox::new();
    sb.train_ok("straight", &[]);
    let want = std::fs::read(sb.path("straight/episodes.jsonl")).expect("straight");

    let run = stopped_zst_run(&sb, "stopped");
    let o = sb.resume("stopped");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(decompressed(&run.join("episodes.jsonl.zst")), want);

    let mut child = sb.spawn_zst("killed", 100);
    let run = sb.path("killed");
    // Past the checkpoint at 3, before the one at 6: iterations 4.. are logged but not synced.
    wait_for_lines(&run.join("metrics.jsonl"), 5, &mut child);
    signal(&child, libc::SIGKILL);
    let _ = child.wait();
    let o = sb.resume("killed");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(decompressed(&run.join("episodes.jsonl.zst")), want);
}

/// A torn last frame (what a kill in the middle of writing one leaves) is dropped on resume, and
/// the resumed run still matches an uninterrupted one.
#[test]
fn a_torn_last_frame_is_dropped_on_resume() {
    let sb = Sandbox::new();
    sb.train_ok("straight", &[]);
    let run = stopped_zst_run(&sb, "run");
    let log = run.join("episodes.jsonl.zst");
    // A frame of lines from after the checkpoint, cut short.
    let done = common::read_json(&run.join("manifest.json"))["iteration"].as_u64().expect("it");
    let lines: String =
        (0..50).map(|e| format!("{{\"iteration\":{done},\"env\":{e}}}\n")).collect();
    let frame = zstd::stream::encode_all(lines.as_bytes(), 3).expect("encode");
    let mut bytes = std::fs::read(&log).expect("r");
    let synced = bytes.len();
    bytes.extend_from_slice(&frame[..frame.len() / 2]);
    std::fs::write(&log, &bytes).expect("w");
    assert!(zstd::stream::decode_all(&bytes[..]).is_err(), "the last frame is torn");

    let o = sb.resume("run");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let after = std::fs::read(&log).expect("r");
    assert!(frames(&after).len() >= 2, "the kept frame, then the resumed run's");
    assert_eq!(
        zstd::stream::decode_all(&after[..]).expect("decodes"),
        std::fs::read(sb.path("straight/episodes.jsonl")).expect("r")
    );
    assert_ne!(after.len(), synced);
}

/// A frame damaged before the last sync is refused: exit 2 naming the file, the log left as it was.
#[test]
fn a_damaged_frame_before_the_last_sync_is_refused() {
    let sb = Sandbox::new();
    let run = stopped_zst_run(&sb, "run");
    let log = run.join("episodes.jsonl.zst");
    let mut bytes = std::fs::read(&log).expect("r");
    let (offset, size) = frames(&bytes)[0];
    bytes[offset + size - 1] ^= 0x55; // the first frame's content checksum
    std::fs::write(&log, &bytes).expect("w");
    let o = sb.resume("run");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("episodes.jsonl.zst: zstd frame 1 (byte 0"), "{}", stderr(&o));
    assert_eq!(std::fs::read(&log).expect("r"), bytes, "left as it was");
    // `psc curriculum replay` refuses it too.
    let o = sb
        .cmd(&["curriculum", "replay", log.to_str().expect("utf8"), "--method", "psc"])
        .output()
        .expect("replay");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("episodes.jsonl.zst: zstd frame 1"), "{}", stderr(&o));
}

/// `run.episode_log_format` other than the two formats is refused before anything is written.
#[test]
fn an_unknown_format_is_refused() {
    let sb = Sandbox::new();
    let o = sb
        .cmd(&[
            "train",
            "--config",
            "cfg.toml",
            "--out",
            "run",
            "--set",
            "run.episode_log_format=gz",
        ])
        .output()
        .expect("train");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("run.episode_log_format must be \"jsonl\" or \"jsonl.zst\""),
        "{}",
        stderr(&o)
    );
    assert!(!sb.path("run").exists());
}

/// `psc resume --checkpoint N` on a `.zst` run keeps the log as it was under superseded/ and the
/// continued run's log decompresses to the uninterrupted run's.
#[test]
fn falling_back_to_an_earlier_checkpoint_keeps_the_zst_log_aside() {
    let sb = Sandbox::new();
    sb.train_ok("straight", &[]);
    sb.train_ok("run", &[ZST]);
    let log = sb.path("run/episodes.jsonl.zst");
    let before = std::fs::read(&log).expect("r");
    let o = sb.cmd(&["resume", "run", "--checkpoint", "3"]).output().expect("resume");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let aside: Vec<PathBuf> = std::fs::read_dir(sb.path("run/superseded"))
        .expect("superseded")
        .map(|e| e.expect("entry").path().join("episodes.jsonl.zst"))
        .collect();
    assert_eq!(aside.len(), 1);
    assert_eq!(std::fs::read(&aside[0]).expect("aside"), before);
    assert_eq!(decompressed(&log), std::fs::read(sb.path("straight/episodes.jsonl")).expect("r"));
}
