//! Checkpoints: `RUN_DIR/checkpoints/iter_NNNNNN/` written atomically, verified by sha256.
//!
//! A checkpoint holds everything needed to continue the run bitwise: `python/` (the backend's own
//! state: params, optimizer, LR schedule, env state, RNG), `curriculum.json` (the whole curriculum
//! state) and `manifest.json` (iteration, env steps, versions, the sha256 of every other file).
//! It is assembled in a temp dir next to its final place and renamed into place, so a kill at any
//! moment leaves either the previous checkpoint set or the new complete one; only then is
//! `RUN_DIR/manifest.json` (atomically) pointed at it. [`verify`] recomputes every checksum; a
//! mismatch is bad input (exit 2) and nothing is touched.

use std::collections::BTreeMap;
use std::io::Read as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::backend::Backend;
use crate::error::bad_input;
use crate::run_dir::{RunDir, TeacherRecord, checkpoint_name, sync_dir, unix_now, write_atomic};

/// `checkpoints/iter_NNNNNN/manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointManifest {
    /// Completed iterations: the run continues with this 0-based iteration.
    pub iteration: u64,
    pub env_steps: u64,
    pub api_version: u32,
    pub psc_version: String,
    pub git_revision: Option<String>,
    pub created_unix: f64,
    /// sha256 (hex) of every file in the checkpoint except this manifest, by relative path.
    pub files: BTreeMap<String, String>,
}

/// Name of the curriculum state file in a checkpoint.
pub const CURRICULUM_FILE: &str = "curriculum.json";
/// Name of the backend's directory in a checkpoint.
pub const BACKEND_DIR: &str = "python";
/// The teacher's parameters inside a student's `RUN_DIR/teacher/` (`psc distill`).
pub const TEACHER_PARAMS: &str = "params.msgpack";
/// Name of the manifest in a checkpoint.
pub const MANIFEST_FILE: &str = "manifest.json";

/// What a checkpoint records about the run's progress.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckpointMeta {
    pub iteration: u64,
    pub env_steps: u64,
    pub git_revision: Option<String>,
}

/// Write the checkpoint after `meta.iteration` completed iterations and return its final path
/// and the sha256 of its manifest. Does not touch `RUN_DIR/manifest.json` (the caller does, once
/// this returned).
pub fn write(
    run: &RunDir,
    meta: &CheckpointMeta,
    backend: &mut dyn Backend,
    curriculum_json: &str,
) -> anyhow::Result<(PathBuf, String)> {
    let final_dir = run.checkpoint(meta.iteration);
    let parent = run.checkpoints_dir();
    std::fs::create_dir_all(&parent).with_context(|| format!("creating {}", parent.display()))?;
    let name = checkpoint_name(meta.iteration);
    let tmp = parent.join(format!(".tmp-{name}-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)
            .with_context(|| format!("removing stale {}", tmp.display()))?;
    }
    std::fs::create_dir_all(tmp.join(BACKEND_DIR))
        .with_context(|| format!("creating {}", tmp.display()))?;

    backend
        .save(&tmp.join(BACKEND_DIR))
        .with_context(|| format!("saving the backend state for checkpoint {name}"))?;
    write_atomic(&tmp.join(CURRICULUM_FILE), curriculum_json.as_bytes())?;

    let files = hash_files(&tmp)?;
    let manifest = CheckpointManifest {
        iteration: meta.iteration,
        env_steps: meta.env_steps,
        api_version: crate::API_VERSION,
        psc_version: env!("CARGO_PKG_VERSION").to_string(),
        git_revision: meta.git_revision.clone(),
        created_unix: unix_now(),
        files,
    };
    let text = format!(
        "{}\n",
        serde_json::to_string_pretty(&manifest).context("serializing checkpoint manifest")?
    );
    write_atomic(&tmp.join(MANIFEST_FILE), text.as_bytes())?;
    sync_dir(&tmp);

    // Publish: rename into place. A checkpoint of the same iteration can exist when a killed run
    // got past this point but not past the run-manifest update; it is replaced.
    if final_dir.exists() {
        let old = parent.join(format!(".old-{name}-{}", std::process::id()));
        std::fs::rename(&final_dir, &old)
            .with_context(|| format!("moving aside {}", final_dir.display()))?;
        std::fs::rename(&tmp, &final_dir)
            .with_context(|| format!("publishing {}", final_dir.display()))?;
        std::fs::remove_dir_all(&old).with_context(|| format!("removing {}", old.display()))?;
    } else {
        std::fs::rename(&tmp, &final_dir)
            .with_context(|| format!("publishing {}", final_dir.display()))?;
    }
    sync_dir(&parent);
    Ok((final_dir, sha256_bytes(text.as_bytes())))
}

/// Check a checkpoint dir: its manifest parses and every listed file has its recorded sha256.
/// Any failure is [`bad_input`] (a corrupt checkpoint is the user's input to `psc resume`/`eval`).
pub fn verify(dir: &Path) -> anyhow::Result<CheckpointManifest> {
    let mpath = dir.join(MANIFEST_FILE);
    let text = crate::files::read_to_string(&mpath).map_err(|e| {
        bad_input(format!("checkpoint {}: cannot read {MANIFEST_FILE}: {e}", dir.display()))
    })?;
    let manifest: CheckpointManifest = serde_json::from_str(&text).map_err(|e| {
        bad_input(format!("checkpoint {}: {MANIFEST_FILE} is corrupt: {e}", dir.display()))
    })?;
    for (rel, want) in &manifest.files {
        let path = dir.join(rel);
        let got = sha256_file(&path).map_err(|e| {
            bad_input(format!("checkpoint {}: cannot read {rel}: {e:#}", dir.display()))
        })?;
        if &got != want {
            return Err(bad_input(format!(
                "checkpoint {} is corrupt: {rel} has sha256 {got}, its manifest records {want}; \
                 restore the file or start from an earlier checkpoint",
                dir.display()
            )));
        }
    }
    Ok(manifest)
}

/// Verify a checkpoint and also that its manifest is the one `RUN_DIR/manifest.json` points to.
pub fn verify_with_digest(
    dir: &Path,
    manifest_sha256: Option<&str>,
) -> anyhow::Result<CheckpointManifest> {
    if let Some(want) = manifest_sha256 {
        let mpath = dir.join(MANIFEST_FILE);
        let got = sha256_file(&mpath).map_err(|e| {
            bad_input(format!("checkpoint {}: cannot read {MANIFEST_FILE}: {e:#}", dir.display()))
        })?;
        if got != want {
            return Err(bad_input(format!(
                "checkpoint {}: its {MANIFEST_FILE} has sha256 {got}, the run manifest records {want}",
                dir.display()
            )));
        }
    }
    verify(dir)
}

/// Remove leftovers of interrupted checkpoint writes (`.tmp-*`, `.old-*`).
pub fn remove_partial(run: &RunDir) -> anyhow::Result<()> {
    // Temp files of interrupted atomic writes in the run dir itself (`.manifest.json.tmp-PID`);
    // the run-dir lock is held, so none of them belongs to a live writer.
    if let Ok(entries) = std::fs::read_dir(run.root()) {
        for entry in entries.flatten() {
            let path = entry.path();
            let name =
                path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            if name.starts_with('.') && name.contains(".tmp-") && path.is_file() {
                std::fs::remove_file(&path)
                    .with_context(|| format!("removing {}", path.display()))?;
            }
        }
    }
    let dir = run.checkpoints_dir();
    let Ok(entries) = std::fs::read_dir(&dir) else { return Ok(()) };
    for entry in entries {
        let path = entry?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if name.starts_with(".tmp-") || name.starts_with(".old-") {
            std::fs::remove_dir_all(&path)
                .with_context(|| format!("removing {}", path.display()))?;
        }
    }
    Ok(())
}

/// `run.keep_checkpoints = keep > 0`: delete all but the newest `keep` complete checkpoints, never
/// `protect` (the one the run manifest names). Each goes in two steps: renamed to
/// `.old-iter_NNNNNN-PID` (at once no longer a checkpoint), then removed; a kill in between leaves
/// only an `.old-*` dir, which [`remove_partial`] removes — never a half-deleted `iter_NNNNNN` that
/// still lists as complete, or one that lost its manifest first and is never pruned.
pub fn prune(run: &RunDir, keep: u64, protect: Option<u64>) -> anyhow::Result<()> {
    if keep == 0 {
        return Ok(());
    }
    let all = list(run);
    let old = all.len().saturating_sub(keep as usize);
    for (iteration, dir) in &all[..old] {
        if Some(*iteration) == protect {
            continue;
        }
        let aside = run.checkpoints_dir().join(format!(
            ".old-{}-{}",
            checkpoint_name(*iteration),
            std::process::id()
        ));
        std::fs::rename(dir, &aside)
            .with_context(|| format!("removing the old checkpoint {}", dir.display()))?;
        std::fs::remove_dir_all(&aside)
            .with_context(|| format!("removing the old checkpoint {}", aside.display()))?;
    }
    Ok(())
}

/// The complete checkpoints of a run (by iteration, ascending).
pub fn list(run: &RunDir) -> Vec<(u64, PathBuf)> {
    let mut out: Vec<(u64, PathBuf)> = std::fs::read_dir(run.checkpoints_dir())
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let it = name.strip_prefix("iter_")?.parse::<u64>().ok()?;
            e.path().join(MANIFEST_FILE).is_file().then(|| (it, e.path()))
        })
        .collect();
    out.sort();
    out
}

/// sha256 of every regular file under `dir` by relative path (a checkpoint manifest's `files`),
/// each synced first so that a rename publishing `dir` publishes durable files.
pub(crate) fn hash_files(dir: &Path) -> anyhow::Result<BTreeMap<String, String>> {
    let mut files = BTreeMap::new();
    for rel in list_files(dir)? {
        let path = dir.join(&rel);
        // A failed fsync (ENOSPC, EIO) means the file may not be on disk: the checkpoint must not
        // be published as if it were (the kernel may have dropped the dirty pages already).
        crate::files::open_regular(&path)
            .and_then(|f| f.sync_all())
            .with_context(|| format!("syncing {}", path.display()))?;
        files.insert(rel, sha256_file(&path)?);
    }
    Ok(files)
}

/// Every regular file under `root`, as `/`-separated relative paths, sorted.
fn list_files(root: &Path) -> anyhow::Result<Vec<String>> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in
            std::fs::read_dir(&dir).with_context(|| format!("listing {}", dir.display()))?
        {
            let entry = entry?;
            let path = entry.path();
            let ty = entry.file_type()?;
            if ty.is_dir() {
                stack.push(path);
            } else if ty.is_file() {
                let rel = path.strip_prefix(root).context("relative path")?;
                let rel: Vec<String> = rel
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy().into_owned())
                    .collect();
                out.push(rel.join("/"));
            }
        }
    }
    out.sort();
    Ok(out)
}

/// sha256 of a file, hex.
pub fn sha256_file(path: &Path) -> anyhow::Result<String> {
    let mut f =
        crate::files::open_regular(path).with_context(|| format!("opening {}", path.display()))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf).with_context(|| format!("reading {}", path.display()))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hex(&hasher.finalize()))
}

/// sha256 of bytes, hex.
pub fn sha256_bytes(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

// --- Finding the checkpoint a command reads (`psc eval`, `export`, `play`, `model`, `distill`,
// `resume`) -------------------------------------------------------------------------------------

/// A verified checkpoint is usable by this psc: its manifest names its own iteration, it was
/// written by this Python API version, and it holds the learner's state.
pub fn check_checkpoint(
    dir: &Path,
    iteration: u64,
    manifest: &CheckpointManifest,
) -> anyhow::Result<()> {
    if manifest.iteration != iteration {
        return Err(bad_input(format!(
            "checkpoint {}: its manifest says iteration {}, its name says {iteration}",
            dir.display(),
            manifest.iteration
        )));
    }
    if manifest.api_version != crate::API_VERSION {
        return Err(bad_input(format!(
            "checkpoint {} was written by Python API version {}, this psc speaks {}; use it \
             with the psc/jax_pipeline that trained it",
            dir.display(),
            manifest.api_version,
            crate::API_VERSION
        )));
    }
    if !dir.join(BACKEND_DIR).is_dir() {
        return Err(bad_input(format!(
            "checkpoint {} has no {}/ directory (the learner's state)",
            dir.display(),
            BACKEND_DIR
        )));
    }
    Ok(())
}

/// The checkpoint to use (the last complete one, or `iter`), verified: its files against its
/// manifest and, for the last one, that manifest against the digest the run manifest records.
/// Returns (iteration, dir, its manifest, whether it is the last).
pub fn resolve_checkpoint(
    run: &RunDir,
    run_manifest: &crate::run_dir::RunManifest,
    iter: Option<u64>,
) -> anyhow::Result<(u64, PathBuf, CheckpointManifest, bool)> {
    let last = run_manifest.last_checkpoint.as_ref().map(|rel| run.root().join(rel));
    let (iteration, dir) = select_checkpoint(run, last.as_deref(), iter)?;
    let is_last = last.as_deref() == Some(dir.as_path());
    let digest = if is_last { run_manifest.last_checkpoint_sha256.as_deref() } else { None };
    let manifest = verify_with_digest(&dir, digest)?;
    Ok((iteration, dir, manifest, is_last))
}

/// `checkpoints/iter_<ITER>` if asked (it must be complete), else the run manifest's last one:
/// (iteration, dir), unverified.
pub fn select_checkpoint(
    run: &RunDir,
    last: Option<&Path>,
    iter: Option<u64>,
) -> anyhow::Result<(u64, PathBuf)> {
    let available = || {
        let its: Vec<String> = list(run).iter().map(|(it, _)| it.to_string()).collect();
        if its.is_empty() { "none".to_string() } else { its.join(", ") }
    };
    match iter {
        Some(it) => {
            let dir = run.checkpoint(it);
            if !dir.join(MANIFEST_FILE).is_file() {
                return Err(bad_input(format!(
                    "{}: no complete checkpoint {} (complete checkpoints: {})",
                    run.root().display(),
                    checkpoint_name(it),
                    available()
                )));
            }
            Ok((it, dir))
        }
        None => {
            let Some(dir) = last else {
                return Err(bad_input(format!(
                    "{}: the run has no complete checkpoint yet; train it further (`psc resume {}`)",
                    run.root().display(),
                    run.root().display()
                )));
            };
            let it = dir
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_prefix("iter_"))
                .and_then(|n| n.parse::<u64>().ok())
                .ok_or_else(|| {
                    bad_input(format!(
                        "run manifest points at {}, which is not a checkpoint dir",
                        dir.display()
                    ))
                })?;
            Ok((it, dir.to_path_buf()))
        }
    }
}

/// The run's `config.resolved.toml` as its manifest records it: the text, or bad input when its
/// sha256 is not the manifest's `config_sha256` — a config edited, cut short or replaced after the
/// run started. Every command that continues or reads a trained policy (`psc resume`, `eval`,
/// `export`, `play`, `model`, `distill --teacher`) reads the config through here: a policy is used
/// only with the config it was trained with (a command's own `--set` overrides come on top).
pub fn verified_config_text(
    run: &RunDir,
    manifest: &crate::run_dir::RunManifest,
) -> anyhow::Result<String> {
    let path = run.config_resolved();
    let bytes = crate::files::read(&path)
        .map_err(|e| bad_input(format!("cannot read {}: {e}", path.display())))?;
    let sha = sha256_bytes(&bytes);
    if sha != manifest.config_sha256 {
        return Err(bad_input(format!(
            "{} was edited after the run started (sha256 {sha}, manifest records {}); a run is \
             resumed, evaluated, exported or played only with the config it was trained with — \
             restore the file (a command's --set overrides what it may change), or start a new \
             run with `psc train`",
            path.display(),
            manifest.config_sha256
        )));
    }
    String::from_utf8(bytes).map_err(|e| bad_input(format!("{}: not UTF-8: {e}", path.display())))
}

/// [`verified_config_text`] as the run's [`crate::config::Config`], with `overrides` applied.
pub fn load_run_config(
    run: &RunDir,
    manifest: &crate::run_dir::RunManifest,
    overrides: &[String],
) -> anyhow::Result<crate::config::Config> {
    let text = verified_config_text(run, manifest)?;
    let path = run.config_resolved();
    crate::config::Config::from_run_toml_str(&text, overrides)
        .map_err(|e| bad_input(format!("in config file {}: {e:#}", path.display())))
}

/// `psc resume` of a student: its teacher copy must be the one the manifest records.
pub fn verify_teacher_copy(run: &RunDir, record: &TeacherRecord) -> anyhow::Result<PathBuf> {
    let dir = run.teacher_dir();
    let path = dir.join(TEACHER_PARAMS);
    let got = sha256_file(&path).map_err(|e| {
        bad_input(format!("{}: the student's teacher copy is unreadable: {e:#}", path.display()))
    })?;
    if got != record.params_sha256 {
        return Err(bad_input(format!(
            "{} has sha256 {got}, the manifest records {}; the student's teacher was replaced",
            path.display(),
            record.params_sha256
        )));
    }
    Ok(dir)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::backend::fake::{FakeBackend, FakeOptions};
    use crate::config::Config;

    /// A fake-backend run dir with a checkpoint at each of `its` (the checkpoint and eval tests').
    pub(crate) fn run_with_checkpoints(its: &[u64]) -> (tempfile::TempDir, RunDir) {
        let tmp = tempfile::tempdir().expect("tmp");
        let run = RunDir::create(&tmp.path().join("run"), false).expect("run");
        let cfg = Config::from_toml_str(
            "[env]\nnum_envs = 4\n[env.terrain]\nnum_levels = 2\nnum_types = 2\nmax_init_level = 1\n",
        )
        .expect("cfg");
        let mut fb = FakeBackend::new(&cfg, FakeOptions::default()).expect("fake");
        for &it in its {
            let meta = CheckpointMeta { iteration: it, env_steps: 10 * it, git_revision: None };
            write(&run, &meta, &mut fb, "{}").expect("write");
        }
        (tmp, run)
    }

    #[test]
    fn select_last_or_named_checkpoint() {
        let (_tmp, run) = run_with_checkpoints(&[2, 4]);
        let last = run.checkpoint(4);
        assert_eq!(select_checkpoint(&run, Some(&last), None).expect("last"), (4, last.clone()));
        assert_eq!(
            select_checkpoint(&run, Some(&last), Some(2)).expect("2"),
            (2, run.checkpoint(2))
        );
        let e = select_checkpoint(&run, Some(&last), Some(3)).expect_err("no 3");
        assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT);
        assert!(format!("{e}").contains("complete checkpoints: 2, 4"), "{e}");
        let e = select_checkpoint(&run, None, None).expect_err("none yet");
        assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT);
    }

    fn setup() -> (tempfile::TempDir, RunDir, FakeBackend) {
        let tmp = tempfile::tempdir().expect("tmp");
        let run = RunDir::create(&tmp.path().join("run"), false).expect("run");
        let cfg = Config::from_toml_str("[env]\nnum_envs = 4\n[env.terrain]\nnum_levels = 2\nnum_types = 2\nmax_init_level = 1\n")
            .expect("cfg");
        let fb = FakeBackend::new(&cfg, FakeOptions::default()).expect("fake");
        (tmp, run, fb)
    }

    #[test]
    fn sha256_known_value() {
        assert_eq!(
            sha256_bytes(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn write_then_verify() {
        let (_tmp, run, mut fb) = setup();
        let meta = CheckpointMeta { iteration: 4, env_steps: 96, git_revision: None };
        let (dir, digest) = write(&run, &meta, &mut fb, "{\"x\": 1}").expect("write");
        assert_eq!(dir, run.checkpoint(4));
        let m = verify_with_digest(&dir, Some(&digest)).expect("verify");
        assert_eq!(m.iteration, 4);
        assert!(m.files.contains_key("curriculum.json"));
        assert!(m.files.contains_key("python/fake_state.json"));
        // Nothing but the checkpoint is left in checkpoints/.
        let names: Vec<String> = std::fs::read_dir(run.checkpoints_dir())
            .expect("ls")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["iter_000004".to_string()]);
        assert_eq!(list(&run), vec![(4, dir)]);
    }

    #[test]
    fn corrupt_file_is_bad_input() {
        let (_tmp, run, mut fb) = setup();
        let meta = CheckpointMeta { iteration: 2, env_steps: 48, git_revision: None };
        let (dir, _) = write(&run, &meta, &mut fb, "{}").expect("write");
        std::fs::write(dir.join("curriculum.json"), "{\"tampered\": true}").expect("tamper");
        let e = verify(&dir).expect_err("corrupt");
        assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT);
        assert!(format!("{e}").contains("curriculum.json"), "{e}");
        std::fs::remove_file(dir.join("python/fake_state.json")).expect("rm");
        let e = verify(&dir).expect_err("missing");
        assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT);
    }

    #[test]
    fn rewrite_same_iteration_replaces_atomically() {
        let (_tmp, run, mut fb) = setup();
        let meta = CheckpointMeta { iteration: 3, env_steps: 1, git_revision: None };
        write(&run, &meta, &mut fb, "{\"v\": 1}").expect("first");
        let (dir, _) = write(&run, &meta, &mut fb, "{\"v\": 2}").expect("second");
        assert_eq!(
            crate::files::read_to_string(dir.join("curriculum.json")).expect("read"),
            "{\"v\": 2}"
        );
        verify(&dir).expect("verify");
        assert_eq!(std::fs::read_dir(run.checkpoints_dir()).expect("ls").count(), 1);
    }

    #[test]
    fn failing_save_leaves_previous_checkpoints() {
        struct Failing;
        impl Backend for Failing {
            fn spec(&self) -> &crate::types::Spec {
                unreachable!()
            }
            fn step(&mut self, _: &crate::types::Plan) -> anyhow::Result<crate::types::StepResult> {
                unreachable!()
            }
            fn save(&mut self, dir: &Path) -> anyhow::Result<()> {
                std::fs::write(dir.join("half"), "x")?;
                anyhow::bail!("disk full")
            }
            fn restore(&mut self, _: &Path) -> anyhow::Result<()> {
                Ok(())
            }
        }
        let (_tmp, run, mut fb) = setup();
        let m1 = CheckpointMeta { iteration: 1, env_steps: 1, git_revision: None };
        write(&run, &m1, &mut fb, "{}").expect("good");
        let m2 = CheckpointMeta { iteration: 2, env_steps: 2, git_revision: None };
        assert!(write(&run, &m2, &mut Failing, "{}").is_err());
        assert!(!run.checkpoint(2).exists(), "no half-written checkpoint published");
        // A leftover of an interrupted atomic write in the run dir goes too; other files stay.
        std::fs::write(run.root().join(".manifest.json.tmp-4242"), "partial").expect("tmp");
        std::fs::write(run.root().join("notes.txt"), "mine").expect("notes");
        remove_partial(&run).expect("cleanup");
        assert_eq!(list(&run).len(), 1);
        assert_eq!(std::fs::read_dir(run.checkpoints_dir()).expect("ls").count(), 1);
        assert!(!run.root().join(".manifest.json.tmp-4242").exists());
        assert!(run.root().join("notes.txt").exists());
    }

    /// A kill while the last checkpoint pruned an older one left a half-deleted `iter_NNNNNN`:
    /// listed as complete while its manifest was still there, never pruned once it was gone.
    /// Pruning now moves it aside first, and what a kill leaves is an `.old-*` leftover.
    #[test]
    fn prune_keeps_the_newest_and_never_leaves_a_half_deleted_checkpoint() {
        let (_tmp, run, mut fb) = setup();
        for it in [2, 4, 6] {
            let meta = CheckpointMeta { iteration: it, env_steps: it, git_revision: None };
            write(&run, &meta, &mut fb, "{}").expect("write");
        }
        prune(&run, 1, Some(6)).expect("prune");
        let names: Vec<String> = std::fs::read_dir(run.checkpoints_dir())
            .expect("ls")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["iter_000006".to_string()]);
        prune(&run, 1, Some(6)).expect("nothing more to prune");
        assert_eq!(list(&run), vec![(6, run.checkpoint(6))]);
        // a kill between the rename and the removal: remove_partial finishes it
        std::fs::create_dir_all(run.checkpoints_dir().join(".old-iter_000004-4242/python"))
            .expect("mkdir");
        remove_partial(&run).expect("cleanup");
        assert_eq!(std::fs::read_dir(run.checkpoints_dir()).expect("ls").count(), 1);
    }
}
