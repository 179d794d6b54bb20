//! The run directory: where each file of a run lives (docs/runs.md), how a run dir
//! is created or reopened, the run manifest, and atomic file writes.
//!
//! ```text
//! RUN_DIR/config.resolved.toml   the config the run uses (file + --set + defaults)
//! RUN_DIR/manifest.json          RunManifest: progress, last complete checkpoint, versions
//! RUN_DIR/metrics.jsonl          one object per iteration
//! RUN_DIR/episodes.jsonl         one object per completed episode (run.episode_log)
//!        or episodes.jsonl.zst     the same lines zstd-compressed (run.episode_log_format)
//! RUN_DIR/allocation.jsonl       per iteration: occupancy, resets, ctx_probs per context
//! RUN_DIR/tb/events.out.tfevents.*
//! RUN_DIR/log.txt                the plain progress lines and errors
//! RUN_DIR/checkpoints/iter_NNNNNN/{python/, curriculum.json, manifest.json}
//! RUN_DIR/eval/                  written by `psc eval`
//! ```

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde::{Deserialize, Serialize};

use crate::error::bad_input;

/// Paths of one run directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

/// Version of the run-directory layout (bumped when files change meaning).
pub const RUN_FORMAT: u32 = 1;

/// The advisory lock file of a run dir: one trainer (`train`, `resume`) at a time.
pub const LOCK_FILE: &str = ".psc.lock";
/// The lock of its `eval/` outputs: one `psc eval` at a time (it may run beside the trainer,
/// e.g. on an intermediate checkpoint).
pub const EVAL_LOCK_FILE: &str = ".psc.eval.lock";

/// Holds the exclusive `flock` on a run dir's [`LOCK_FILE`] for as long as it lives; the OS
/// releases it when the process ends, however it ends (a SIGKILL leaves no stale lock).
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
}

/// The lock file at `path` opened for [`try_flock`] / [`flock_wait`] (see there).
fn open_lock(path: &Path) -> anyhow::Result<std::fs::File> {
    use std::os::unix::fs::OpenOptionsExt as _;
    let file = match std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
    {
        Ok(f) => f,
        Err(e) if e.raw_os_error() == Some(libc::ELOOP) => {
            return Err(bad_input(format!(
                "{} is a symlink; a lock file must be a plain file (remove the link)",
                path.display()
            )));
        }
        Err(e) => {
            return Err(
                anyhow::Error::new(e).context(format!("opening the lock {}", path.display()))
            );
        }
    };
    // A FIFO or device in its place is not a lock psc made (O_RDWR opened it without blocking).
    if !file.metadata().is_ok_and(|m| m.is_file()) {
        return Err(bad_input(format!(
            "{} is not a regular file; a lock file must be a plain file (remove it)",
            path.display()
        )));
    }
    Ok(file)
}

/// Open `path` for locking — created if missing, never through a symlink (O_NOFOLLOW: a lock file
/// that is a link would let psc truncate whatever it points to) — and `flock` it without waiting,
/// exclusively or shared. `Ok(None)`: another process holds it in a conflicting mode. The OS
/// releases the lock when the returned file is closed or the process ends, however it ends.
pub fn try_flock(path: &Path, exclusive: bool) -> anyhow::Result<Option<std::fs::File>> {
    use std::os::fd::AsRawFd;
    let file = open_lock(path)?;
    let mode = if exclusive { libc::LOCK_EX } else { libc::LOCK_SH };
    // SAFETY: flock on a file descriptor this function owns.
    if unsafe { libc::flock(file.as_raw_fd(), mode | libc::LOCK_NB) } != 0 {
        let err = std::io::Error::last_os_error();
        if err.raw_os_error() == Some(libc::EWOULDBLOCK) {
            return Ok(None);
        }
        return Err(anyhow::Error::new(err).context(format!("locking {}", path.display())));
    }
    Ok(Some(file))
}

/// [`try_flock`] exclusively, waiting for the holder (for a lock held a moment: a sweep's claim).
pub fn flock_wait(path: &Path) -> anyhow::Result<std::fs::File> {
    use std::os::fd::AsRawFd;
    let file = open_lock(path)?;
    // SAFETY: flock on a descriptor this function owns; EINTR (a signal) is tried again.
    while unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX) } != 0 {
        let err = std::io::Error::last_os_error();
        if err.kind() != std::io::ErrorKind::Interrupted {
            return Err(anyhow::Error::new(err).context(format!("locking {}", path.display())));
        }
    }
    Ok(file)
}

/// The holder line a lock file records (`pid N (command)`), or "pid unknown".
pub fn lock_holder_line(path: &Path) -> String {
    let text = crate::files::read_to_string(path).unwrap_or_default();
    let text = text.trim();
    if text.is_empty() { "pid unknown".to_string() } else { text.to_string() }
}

/// Take the run dir's writer lock for `command` (`train`, `resume`, a sweep's restart:
/// [`LOCK_FILE`]; `eval`: [`EVAL_LOCK_FILE`]), or [`bad_input`] naming the process that holds it.
/// The file records the holder's pid and command.
pub fn lock(root: &Path, command: &str) -> anyhow::Result<RunLock> {
    use std::io::Write;
    let path = root.join(if command == "eval" { EVAL_LOCK_FILE } else { LOCK_FILE });
    let Some(mut file) = try_flock(&path, true)? else {
        return Err(bad_input(format!(
            "run directory {} is in use by another psc ({}); wait for it to finish or stop it — \
             one process writes a run dir at a time",
            root.display(),
            lock_holder_line(&path)
        )));
    };
    file.set_len(0)?;
    writeln!(file, "pid {} ({command})", std::process::id())?;
    Ok(RunLock { _file: file })
}

/// Whether another process holds the run dir's lock (its holder line), without taking it.
fn lock_holder(root: &Path) -> Option<String> {
    if !root.join(LOCK_FILE).is_file() {
        return None;
    }
    match lock(root, "probe") {
        Ok(_probe) => None, // released at once
        Err(e) => Some(format!("{e:#}")),
    }
}

/// Whether `root` holds nothing but what [`RunDir::create`], [`lock`] and an interrupted
/// [`write_atomic`] leave before a run's first file is written: empty `checkpoints/` and `tb/`,
/// the lock file, `.NAME.tmp-PID` files. A `psc train` killed (or out of disk space) at that
/// point leaves such a directory; `--overwrite` may replace it like any run dir.
pub(crate) fn is_unstarted_run_dir(root: &Path) -> bool {
    let Ok(entries) = std::fs::read_dir(root) else { return false };
    // A run killed after writing its resolved config but before its first manifest: the config
    // is psc's by its content (the header `Config::to_toml_string` writes), and beside it the
    // log psc opened.
    let psc_config = crate::files::read_to_string(root.join("config.resolved.toml"))
        .is_ok_and(|t| t.starts_with("# Resolved PSC config"));
    // The log a sweep writes for a run (its step header first: sweep/exec.rs), kept when the
    // step failed before the run's first file.
    let sweep_log = crate::files::read_to_string(root.join("log.txt"))
        .is_ok_and(|t| t.starts_with("=== psc sweep "));
    entries.into_iter().all(|entry| {
        let Ok(entry) = entry else { return false };
        let name = entry.file_name().to_string_lossy().into_owned();
        let path = entry.path();
        match name.as_str() {
            "checkpoints" | "tb" => {
                path.is_dir() && std::fs::read_dir(&path).is_ok_and(|mut d| d.next().is_none())
            }
            LOCK_FILE => path.is_file(),
            "config.resolved.toml" => psc_config && path.is_file(),
            "log.txt" => (psc_config || sweep_log) && path.is_file(),
            _ => name.starts_with('.') && name.contains(".tmp-") && path.is_file(),
        }
    })
}

/// An I/O error on `--out` itself: bad input (exit 2) where it is the user's path that is wrong —
/// not writable, on a read-only file system, under a file, in the way — else an error.
fn out_error(root: &Path, what: &str, e: std::io::Error) -> anyhow::Error {
    use std::io::ErrorKind as K;
    match e.kind() {
        K::PermissionDenied | K::ReadOnlyFilesystem | K::NotADirectory | K::AlreadyExists => {
            bad_input(format!("--out {}: cannot {what} it: {e}", root.display()))
        }
        _ => anyhow::Error::new(e).context(format!("cannot {what} {}", root.display())),
    }
}

/// Check an output directory a command will create or write into (`psc eval --out`, `psc report
/// --out`): a file in its place, or a symlink to nothing, is [`bad_input`].
pub fn check_out_dir(path: &Path) -> anyhow::Result<()> {
    if path.exists() && !path.is_dir() {
        return Err(bad_input(format!("--out {}: exists and is not a directory", path.display())));
    }
    if !path.exists() && path.is_symlink() {
        return Err(bad_input(format!(
            "--out {}: a symlink to nothing; give a directory (or a path that does not exist yet)",
            path.display()
        )));
    }
    Ok(())
}

/// [`check_out_dir`], then create it (and its parents); a path that cannot be created (read-only,
/// under a file) is [`bad_input`].
pub fn create_out_dir(path: &Path) -> anyhow::Result<()> {
    check_out_dir(path)?;
    std::fs::create_dir_all(path).map_err(|e| out_error(path, "create", e))
}

impl RunDir {
    /// A run dir at `root` (nothing is checked or created).
    pub fn at(root: impl Into<PathBuf>) -> RunDir {
        RunDir { root: root.into() }
    }

    /// Check, without touching anything, that `root` can hold a new run: it does not exist, is
    /// an empty directory, or `overwrite` is set. Otherwise [`bad_input`].
    pub fn check_new(root: &Path, overwrite: bool) -> anyhow::Result<()> {
        if !root.exists() {
            if root.is_symlink() {
                return Err(bad_input(format!(
                    "--out {}: a symlink to nothing; give a directory (or a path that does not \
                     exist yet)",
                    root.display()
                )));
            }
            return Ok(());
        }
        if !root.is_dir() {
            return Err(bad_input(format!(
                "--out {}: exists and is not a directory",
                root.display()
            )));
        }
        let non_empty = std::fs::read_dir(root)
            .with_context(|| format!("reading {}", root.display()))?
            .next()
            .is_some();
        if non_empty && !overwrite {
            return Err(bad_input(format!(
                "run directory {} already exists; pass --overwrite to replace it, \
                 or `psc resume {}` to continue it",
                root.display(),
                root.display()
            )));
        }
        // --overwrite empties only what is recognisably a run dir — by content, not by file
        // names: a manifest.json psc wrote (see [`psc_manifest`]) or the skeleton of a run that
        // never started; never a home directory or a folder of someone's files that happened to
        // be named as --out, and never a shipped model.
        let manifest = psc_manifest(root);
        if non_empty && overwrite && manifest.as_ref().is_some_and(|m| m.model) {
            return Err(bad_input(format!(
                "--overwrite refuses to replace {}: it is a shipped model (`psc model`); choose \
                 another --out",
                root.display()
            )));
        }
        let is_run_dir = manifest.is_some() || is_unstarted_run_dir(root);
        if non_empty && overwrite && is_run_dir {
            if let Some(busy) = lock_holder(root) {
                return Err(bad_input(format!(
                    "--overwrite refuses to replace a live run: {busy}"
                )));
            }
        }
        if non_empty && overwrite && !is_run_dir {
            return Err(bad_input(format!(
                "--overwrite refuses to empty {}: it is not a PSC run directory (no manifest.json \
                 written by psc); choose another --out or remove it yourself",
                root.display()
            )));
        }
        Ok(())
    }

    /// Prepare `root` for a new run (see [`RunDir::check_new`]); with `overwrite`, the contents
    /// of an existing directory are removed first. The lock is dropped again at once; a command
    /// that goes on writing uses [`RunDir::create_locked`].
    pub fn create(root: &Path, overwrite: bool) -> anyhow::Result<RunDir> {
        Self::create_locked(root, overwrite, "train").map(|(run, _lock)| run)
    }

    /// [`RunDir::create`] holding the run dir's writer lock (for `command`) from before anything
    /// is removed: of two `--overwrite`s of one dir, the second is refused (bad input) before it
    /// touches a file, and the lock file itself is never removed while held.
    pub fn create_locked(
        root: &Path,
        overwrite: bool,
        command: &str,
    ) -> anyhow::Result<(RunDir, RunLock)> {
        Self::check_new(root, overwrite)?;
        std::fs::create_dir_all(root).map_err(|e| out_error(root, "create", e))?;
        let held = lock(root, command).map_err(|e| match e.downcast::<std::io::Error>() {
            Ok(io) => out_error(root, "write in", io),
            Err(e) => e,
        })?;
        for entry in
            std::fs::read_dir(root).with_context(|| format!("reading {}", root.display()))?
        {
            let entry = entry?;
            if entry.file_name() == LOCK_FILE {
                continue;
            }
            let path = entry.path();
            if path.is_dir() && !path.is_symlink() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            }
            .with_context(|| format!("removing {}", path.display()))?;
        }
        let run = RunDir::at(root);
        std::fs::create_dir_all(run.checkpoints_dir())?;
        std::fs::create_dir_all(run.tb_dir())?;
        Ok((run, held))
    }

    /// Reopen an existing run dir (for resume, info, eval); [`bad_input`] if it is not one.
    pub fn open(root: &Path) -> anyhow::Result<RunDir> {
        let run = RunDir::at(root);
        if !root.is_dir() {
            return Err(bad_input(format!("{} is not a directory", root.display())));
        }
        for path in [run.config_resolved(), run.manifest()] {
            crate::files::check_regular_or_absent(&path)
                .map_err(|e| bad_input(format!("{}: {e}", path.display())))?;
        }
        if !run.config_resolved().is_file() || !run.manifest().is_file() {
            // What a `psc train` killed before it wrote its first file leaves behind.
            let again = if is_unstarted_run_dir(root) {
                format!(
                    "it is what a run killed before its first file leaves; start it again with \
                     `psc train --config FILE --out {} --overwrite`",
                    root.display()
                )
            } else {
                format!("start one with `psc train --config FILE --out {}`", root.display())
            };
            return Err(bad_input(format!(
                "{} is not a PSC run directory (no config.resolved.toml / manifest.json); {again}",
                root.display()
            )));
        }
        Ok(run)
    }

    pub fn root(&self) -> &Path {
        &self.root
    }
    pub fn config_resolved(&self) -> PathBuf {
        self.root.join("config.resolved.toml")
    }
    pub fn manifest(&self) -> PathBuf {
        self.root.join("manifest.json")
    }
    pub fn metrics(&self) -> PathBuf {
        self.root.join("metrics.jsonl")
    }
    /// `episodes.jsonl`, the plain episode log (`run.episode_log_format = "jsonl"`).
    pub fn episodes(&self) -> PathBuf {
        self.episodes_in(crate::config::EpisodeLogFormat::Jsonl)
    }
    /// The episode log a run with `run.episode_log_format = format` writes: `episodes.jsonl` or
    /// `episodes.jsonl.zst`.
    pub fn episodes_in(&self, format: crate::config::EpisodeLogFormat) -> PathBuf {
        self.root.join(format!("episodes.{}", format.name()))
    }
    pub fn allocation(&self) -> PathBuf {
        self.root.join("allocation.jsonl")
    }
    pub fn tb_dir(&self) -> PathBuf {
        self.root.join("tb")
    }
    pub fn log_txt(&self) -> PathBuf {
        self.root.join("log.txt")
    }
    pub fn checkpoints_dir(&self) -> PathBuf {
        self.root.join("checkpoints")
    }
    /// `checkpoints/iter_NNNNNN`: the state after `iteration` completed iterations.
    pub fn checkpoint(&self, iteration: u64) -> PathBuf {
        self.checkpoints_dir().join(checkpoint_name(iteration))
    }
    pub fn teacher_dir(&self) -> PathBuf {
        self.root.join(TEACHER_DIR)
    }
    pub fn eval_dir(&self) -> PathBuf {
        self.root.join("eval")
    }

    /// Read `manifest.json`; a missing or unreadable one is [`bad_input`].
    pub fn read_manifest(&self) -> anyhow::Result<RunManifest> {
        let path = self.manifest();
        let text = crate::files::read_to_string(&path)
            .map_err(|e| bad_input(format!("cannot read {}: {e}", path.display())))?;
        let m: RunManifest = serde_json::from_str(&text)
            .map_err(|e| bad_input(format!("{} is corrupt: {e}", path.display())))?;
        m.check().map_err(|e| bad_input(format!("{}: {e}", path.display())))?;
        Ok(m)
    }

    /// Replace `manifest.json` atomically.
    pub fn write_manifest(&self, m: &RunManifest) -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(m).context("serializing the run manifest")?;
        write_atomic(&self.manifest(), format!("{text}\n").as_bytes())
    }
}

/// `iter_NNNNNN` (six digits, zero-padded).
pub fn checkpoint_name(iteration: u64) -> String {
    format!("iter_{iteration:06}")
}

/// `RUN_DIR/manifest.json`: what the run is and how far it got.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunManifest {
    /// [`RUN_FORMAT`].
    pub format: u32,
    /// The Python API version the run was trained with.
    pub api_version: u32,
    /// The `psc` version that last wrote the run.
    pub psc_version: String,
    /// `git rev-parse HEAD` of the source tree (with `-dirty` for uncommitted changes), if known.
    pub git_revision: Option<String>,
    /// sha256 of `config.resolved.toml` (resume refuses an edited config).
    pub config_sha256: String,
    pub method: String,
    pub seed: u64,
    /// `run.iterations`.
    pub iterations_total: u64,
    /// Completed iterations as of the last complete checkpoint (0 before the first one).
    pub iteration: u64,
    /// Env steps as of the last complete checkpoint.
    pub env_steps: u64,
    /// The last complete checkpoint, relative to the run dir (`checkpoints/iter_NNNNNN`).
    pub last_checkpoint: Option<String>,
    /// sha256 of that checkpoint's `manifest.json` (which holds the sha256 of every file).
    pub last_checkpoint_sha256: Option<String>,
    /// Every iteration is done and checkpointed.
    pub finished: bool,
    /// The compute device of the last session that wrote the run (`Spec::device`).
    #[serde(default)]
    pub device: String,
    /// A shipped model (`psc model`): parameters only; evaluable, never resumed.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub model: bool,
    /// A student (`psc distill`): the teacher it is distilled from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teacher: Option<TeacherRecord>,
    /// Unix time of the last update.
    pub updated_unix: f64,
}

impl RunManifest {
    /// What a manifest must say to be read by this psc: its layout version and a
    /// `last_checkpoint` that is the run's own `checkpoints/iter_NNNNNN` of `iteration` (never a
    /// path outside the run dir), present exactly when `iteration` > 0 or a checkpoint digest is.
    pub fn check(&self) -> Result<(), String> {
        if self.format != RUN_FORMAT {
            return Err(format!(
                "run-dir format {} (this psc reads format {RUN_FORMAT})",
                self.format
            ));
        }
        match &self.last_checkpoint {
            Some(rel) => {
                let want = format!("checkpoints/{}", checkpoint_name(self.iteration));
                if *rel != want {
                    return Err(format!(
                        "last_checkpoint {rel:?} is not this run's checkpoint of iteration {} \
                         ({want:?})",
                        self.iteration
                    ));
                }
            }
            None if self.iteration > 0 => {
                return Err(format!(
                    "last_checkpoint is null but the manifest records iteration {}",
                    self.iteration
                ));
            }
            None => {}
        }
        Ok(())
    }
}

/// The manifest of `root` if psc wrote it: a `manifest.json` that parses as a whole
/// [`RunManifest`] (every field of psc's, typed) with a `psc_version` and a sha256 of the config;
/// None for any other file of that name, or none.
pub fn psc_manifest(root: &Path) -> Option<RunManifest> {
    let text = crate::files::read_to_string(root.join("manifest.json")).ok()?;
    let m: RunManifest = serde_json::from_str(&text).ok()?;
    let hex = m.config_sha256.len() == 64 && m.config_sha256.bytes().all(|b| b.is_ascii_hexdigit());
    (!m.psc_version.is_empty() && hex).then_some(m)
}

/// Where a student's teacher came from, as `psc distill` found it (docs/distillation.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeacherRecord {
    /// The teacher's run (or model) directory, as an absolute path at distillation time.
    pub run_dir: String,
    /// Its checkpoint the parameters were taken from (`checkpoints/iter_NNNNNN`).
    pub checkpoint: String,
    pub iteration: u64,
    /// sha256 of the teacher's `config.resolved.toml` (its manifest's `config_sha256`).
    pub config_sha256: String,
    /// sha256 of that checkpoint's `manifest.json` (which lists the sha256 of every file).
    pub checkpoint_sha256: String,
    /// The teacher's training curriculum (`psc`, `baseline`, …) and seed.
    pub method: String,
    pub seed: u64,
    /// sha256 of `RUN_DIR/teacher/params.msgpack`, the copy the student reads.
    pub params_sha256: String,
}

/// The student's copy of its teacher: `RUN_DIR/teacher/` (params.msgpack, teacher.json,
/// config.resolved.toml).
pub const TEACHER_DIR: &str = "teacher";

/// Write `bytes` to `path` atomically: a temp file in the same directory, fsync, rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let dir = path.parent().unwrap_or_else(|| Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    {
        let mut f =
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        f.write_all(bytes).with_context(|| format!("writing {}", tmp.display()))?;
        f.sync_all().with_context(|| format!("syncing {}", tmp.display()))?;
    }
    std::fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    sync_dir(dir);
    Ok(())
}

/// fsync a directory so a rename inside it is durable (best effort: not all filesystems allow it).
pub fn sync_dir(dir: &Path) {
    if let Ok(f) = crate::files::open_dir(dir) {
        let _ = f.sync_all();
    }
}

/// Seconds since the Unix epoch.
pub fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// The git revision of the source tree `psc` was built from, if it is still there.
pub fn git_revision() -> Option<String> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::process::Command::new("git")
        .arg("-C")
        .arg(src)
        .args(["rev-parse", "HEAD"])
        .stderr(std::process::Stdio::null())
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let rev = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let dirty = std::process::Command::new("git")
        .arg("-C")
        .arg(src)
        .args(["status", "--porcelain", "--untracked-files=no"])
        .stderr(std::process::Stdio::null())
        .output()
        .map(|o| !o.stdout.is_empty())
        .unwrap_or(false);
    Some(if dirty { format!("{rev}-dirty") } else { rev })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A manifest as psc writes it at the start of a run.
    fn psc_manifest_json() -> String {
        let m = RunManifest {
            format: RUN_FORMAT,
            api_version: crate::API_VERSION,
            psc_version: "0.1.0".into(),
            git_revision: None,
            config_sha256: "ab".repeat(32),
            method: "psc".into(),
            seed: 1,
            iterations_total: 2,
            iteration: 0,
            env_steps: 0,
            last_checkpoint: None,
            last_checkpoint_sha256: None,
            finished: false,
            device: String::new(),
            model: false,
            teacher: None,
            updated_unix: 0.0,
        };
        serde_json::to_string(&m).expect("json")
    }

    /// A folder holding files that are merely named like a run's is not a run dir; a shipped
    /// model is refused by --overwrite; a manifest pointing outside the run dir is refused.
    #[test]
    fn run_dirs_are_known_by_content() {
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().join("app");
        std::fs::create_dir_all(&root).expect("mkdir");
        std::fs::write(root.join("manifest.json"), "{\"name\": \"web app\"}").expect("w");
        std::fs::write(root.join("config.resolved.toml"), "x = 1").expect("w");
        let e = RunDir::create(&root, true).expect_err("not psc's");
        assert!(format!("{e}").contains("not a PSC run directory"), "{e}");
        assert!(root.join("manifest.json").is_file());
        let mut m: RunManifest = serde_json::from_str(&psc_manifest_json()).expect("m");
        m.model = true;
        std::fs::write(root.join("manifest.json"), serde_json::to_string(&m).expect("j"))
            .expect("w");
        let e = RunDir::create(&root, true).expect_err("a model");
        assert!(format!("{e}").contains("shipped model"), "{e}");
        m.model = false;
        m.iteration = 4;
        m.last_checkpoint = Some("../other/checkpoints/iter_000004".into());
        std::fs::write(root.join("manifest.json"), serde_json::to_string(&m).expect("j"))
            .expect("w");
        let e = RunDir::at(&root).read_manifest().expect_err("outside");
        assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT);
        assert!(format!("{e}").contains("not this run's checkpoint"), "{e}");
        m.last_checkpoint = Some("checkpoints/iter_000004".into());
        m.format = 7;
        std::fs::write(root.join("manifest.json"), serde_json::to_string(&m).expect("j"))
            .expect("w");
        let e = RunDir::at(&root).read_manifest().expect_err("format 7");
        assert!(format!("{e}").contains("format 7"), "{e}");
        m.format = RUN_FORMAT;
        m.last_checkpoint = None;
        std::fs::write(root.join("manifest.json"), serde_json::to_string(&m).expect("j"))
            .expect("w");
        assert!(RunDir::at(&root).read_manifest().is_err(), "null at iteration 4");
    }

    #[test]
    fn a_symlinked_lock_file_is_refused_not_followed() {
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().join("run");
        std::fs::create_dir_all(&root).expect("mkdir");
        let target = tmp.path().join("precious.txt");
        std::fs::write(&target, "keep me").expect("w");
        std::os::unix::fs::symlink(&target, root.join(LOCK_FILE)).expect("link");
        let e = lock(&root, "train").expect_err("symlink");
        assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT);
        assert_eq!(crate::files::read_to_string(&target).expect("r"), "keep me");
    }

    #[test]
    fn create_refuses_existing_without_overwrite() {
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().join("run");
        RunDir::create(&root, false).expect("fresh");
        std::fs::write(root.join("keep.txt"), "x").expect("write");
        let e = RunDir::create(&root, false).expect_err("exists");
        assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT);
        assert!(root.join("keep.txt").exists(), "nothing overwritten");
        std::fs::write(root.join("manifest.json"), psc_manifest_json()).expect("manifest");
        RunDir::create(&root, true).expect("overwrite");
        assert!(!root.join("keep.txt").exists());
        assert!(root.join("checkpoints").is_dir());
    }

    /// `mkdir -p D/important && echo x > D/important/thesis.tex; psc train … --out D --overwrite`
    /// emptied D: --overwrite must refuse a directory that is not a run dir and keep its files.
    #[test]
    fn overwrite_refuses_a_directory_that_is_not_a_run_dir() {
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().join("D");
        std::fs::create_dir_all(root.join("important")).expect("mkdir");
        std::fs::write(root.join("important").join("thesis.tex"), "x").expect("write");
        let e = RunDir::create(&root, true).expect_err("not a run dir");
        assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT);
        assert!(format!("{e}").contains("not a PSC run directory"), "{e}");
        assert!(root.join("important").join("thesis.tex").is_file(), "the user's file is kept");
        // an empty directory is fine to use as a new run dir
        let empty = tmp.path().join("empty");
        std::fs::create_dir_all(&empty).expect("mkdir");
        RunDir::create(&empty, true).expect("empty dir");
    }

    /// A `psc train` killed between creating the run dir and writing `config.resolved.toml` left
    /// `checkpoints/`, `tb/` and `.psc.lock`: resume refuses it (no manifest) and --overwrite
    /// refused it too ("not a PSC run directory"), so the run could not be started again.
    #[test]
    fn overwrite_accepts_the_skeleton_of_a_run_that_never_started() {
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().join("run");
        RunDir::create(&root, false).expect("create");
        drop(lock(&root, "train").expect("lock"));
        std::fs::write(root.join(".config.resolved.toml.tmp-4242"), "# partial").expect("tmp");
        assert!(RunDir::check_new(&root, false).is_err(), "still refused without --overwrite");
        let e = RunDir::open(&root).expect_err("a skeleton is not a run to resume");
        assert!(format!("{e:#}").contains("--overwrite"), "{e:#}");
        RunDir::create(&root, true).expect("--overwrite replaces the skeleton");
        assert!(!root.join(".config.resolved.toml.tmp-4242").exists());
        // but not once something else is in it
        std::fs::write(root.join("tb").join("notes.txt"), "mine").expect("notes");
        let e = RunDir::create(&root, true).expect_err("not only psc's skeleton");
        assert!(format!("{e}").contains("not a PSC run directory"), "{e}");
    }

    #[test]
    fn open_requires_a_run_dir() {
        let tmp = tempfile::tempdir().expect("tmp");
        let e = RunDir::open(tmp.path()).expect_err("not a run");
        assert_eq!(crate::error::exit_code_for(&e), crate::error::EXIT_BAD_INPUT);
        assert!(format!("{e}").contains("not a PSC run directory"));
    }

    #[test]
    fn one_writer_at_a_time_and_overwrite_refuses_a_live_run() {
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().join("run");
        let run = RunDir::create(&root, false).expect("create");
        std::fs::write(run.manifest(), psc_manifest_json()).expect("manifest");
        let held = lock(&root, "train").expect("first lock");
        let err = lock(&root, "resume").expect_err("a second writer must be refused");
        let msg = format!("{err:#}");
        assert!(
            msg.contains("in use") && msg.contains(&format!("pid {}", std::process::id())),
            "{msg}"
        );
        assert!(msg.contains("(train)"), "{msg}");
        assert_eq!(crate::error::exit_code_for(&err), crate::error::EXIT_BAD_INPUT);
        let err = RunDir::check_new(&root, true).expect_err("overwrite of a live run");
        assert!(format!("{err:#}").contains("live run"), "{err:#}");
        let eval = lock(&root, "eval").expect("an eval may run beside the trainer");
        assert!(lock(&root, "eval").is_err(), "but not beside another eval");
        drop((held, eval));
        lock(&root, "resume").expect("free again after the holder is gone");
        RunDir::check_new(&root, true).expect("overwrite of a finished run is fine");
    }

    #[test]
    fn write_atomic_replaces() {
        let tmp = tempfile::tempdir().expect("tmp");
        let p = tmp.path().join("m.json");
        write_atomic(&p, b"one").expect("w1");
        write_atomic(&p, b"two").expect("w2");
        assert_eq!(crate::files::read_to_string(&p).expect("read"), "two");
        let leftovers: Vec<_> = std::fs::read_dir(tmp.path()).expect("ls").collect();
        assert_eq!(leftovers.len(), 1, "no temp files left behind");
        assert_eq!(checkpoint_name(42), "iter_000042");
    }
}
