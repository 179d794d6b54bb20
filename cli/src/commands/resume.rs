//! `psc resume RUN_DIR [--checkpoint ITER] [--venv DIR]`: continue exactly where the last complete
//! checkpoint (or an earlier one) left off.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use std::process::ExitCode;

use crate::backend::{self, PythonChoice};
use crate::run_dir::RunDir;
use crate::runner::{self, ResumePoint, Trainer};

#[derive(Debug, clap::Args)]
pub struct ResumeArgs {
    /// The run directory (as given to `psc train --out`).
    #[arg(value_name = "RUN_DIR")]
    pub run_dir: PathBuf,
    /// Fall back to this earlier complete checkpoint (e.g. when the last one diverged). Later
    /// checkpoints and the logs as they were move to RUN_DIR/superseded/<unix time>/; nothing is
    /// deleted.
    #[arg(long, value_name = "ITER")]
    pub checkpoint: Option<u64>,
    /// Python virtualenv holding jax_pipeline (default: $VIRTUAL_ENV, else ./.venv).
    #[arg(long, value_name = "DIR")]
    pub venv: Option<PathBuf>,
}

/// Verify the last checkpoint (nothing is touched if it fails), restore, and continue the loop.
/// The run's own `config.resolved.toml` is its config.
pub fn run(args: ResumeArgs) -> anyhow::Result<ExitCode> {
    let run = RunDir::open(&args.run_dir)?;
    let _lock = crate::run_dir::lock(run.root(), "resume")?;
    if run.read_manifest()?.model {
        return Err(crate::error::bad_input(format!(
            "{} is a shipped model (`psc model`: parameters only, no optimizer or env state); it can be \
             evaluated (`psc eval {} --out DIR`), not resumed",
            run.root().display(),
            run.root().display()
        )));
    }
    // Everything is checked before anything is written: the config (against the schema), the
    // checkpoint, the logs, the Python env. Only then may `--checkpoint N` move later checkpoints
    // aside, or an interrupted fall-back be finished.
    let current = ResumePoint::load(&run)?; // reads only: the config's sha256, the last checkpoint
    let cfg = crate::checkpoint::load_run_config(&run, &current.manifest, &[])?;
    let manifest = current.manifest.clone();
    if args.checkpoint.is_none() {
        let at = &current;
        if at.iteration() >= cfg.run.iterations {
            // A run killed after its last checkpoint was published, while it pruned older ones or
            // before it removed a temp file, is finished but not tidy: finish that, as a resume would.
            finish_fallbacks(&run, &current.manifest)?;
            crate::checkpoint::remove_partial(&run)?;
            crate::checkpoint::prune(&run, cfg.run.keep_checkpoints, Some(at.iteration()))?;
            #[allow(clippy::print_stderr)]
            {
                eprintln!(
                    "{}: already finished ({}/{} iterations); nothing to do",
                    run.root().display(),
                    at.iteration(),
                    cfg.run.iterations
                );
            }
            return Ok(ExitCode::SUCCESS);
        }
    }
    let target = match args.checkpoint {
        None => current.iteration(),
        Some(iteration) => check_fall_back(&run, &current, iteration)?.0,
    };
    if target < cfg.run.iterations {
        // The logs must cover the iterations before the resume point (exit 2 naming the file and
        // line otherwise): checked here, before a fall-back moves anything, and cut only when the
        // trainer opens them.
        crate::logging::check_logs_cover(&run, cfg.run.episode_format(), target)?;
    }
    let python = PythonChoice { venv: args.venv.clone() };
    let backend = match (&cfg.distill, &manifest.teacher) {
        (None, _) => backend::create(&cfg, &python)?,
        (Some(_), Some(teacher)) => {
            let dir = crate::checkpoint::verify_teacher_copy(&run, teacher)?;
            backend::create_student(&cfg, &python, &dir)?
        }
        (Some(_), None) => {
            return Err(crate::error::bad_input(format!(
                "{}: its config has [distill] but its manifest names no teacher",
                run.root().display()
            )));
        }
    };
    finish_fallbacks(&run, &current.manifest)?;
    let at = match args.checkpoint {
        None => current,
        Some(iteration) => fall_back(&run, current, iteration)?,
    };
    if at.iteration() >= cfg.run.iterations {
        #[allow(clippy::print_stderr)]
        {
            eprintln!(
                "{}: now at its last checkpoint ({}/{} iterations); nothing to do",
                run.root().display(),
                at.iteration(),
                cfg.run.iterations
            );
        }
        return Ok(ExitCode::SUCCESS);
    }
    let stop = runner::install_stop_flag()?;
    let mut trainer = Trainer::resume(run, cfg, backend, at)?;
    trainer.run(&stop)?;
    Ok(ExitCode::SUCCESS)
}

/// The record of a fall-back in progress, `superseded/<time>/FALLBACK_PENDING`: written before
/// anything else of it, renamed to [`FALLBACK_DONE`] once every later checkpoint is moved (or to
/// [`FALLBACK_ABANDONED`] when the run manifest was never rewritten to name its checkpoint).
pub const FALLBACK_PENDING: &str = "fallback.pending.json";
pub const FALLBACK_DONE: &str = "fallback.json";
pub const FALLBACK_ABANDONED: &str = "fallback.abandoned.json";

/// What a fall-back record says.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct FallbackRecord {
    /// The checkpoint the run falls back to (`--checkpoint N`).
    checkpoint: u64,
    /// The run manifest's checkpoint before the fall-back.
    from: u64,
}

/// `--checkpoint iteration`, checked without writing: not newer than the last checkpoint,
/// complete and verified. Returns (iteration, its dir, its manifest, the digest of that manifest).
fn check_fall_back(
    run: &RunDir,
    current: &ResumePoint,
    iteration: u64,
) -> anyhow::Result<(u64, PathBuf, crate::checkpoint::CheckpointManifest, String)> {
    use crate::checkpoint;
    use crate::error::bad_input;
    let last = current.iteration();
    if iteration > last {
        return Err(bad_input(format!(
            "--checkpoint {iteration}: newer than the run's last checkpoint ({last}); `psc resume` \
             without --checkpoint continues from the last one"
        )));
    }
    let (_, dir) = checkpoint::select_checkpoint(run, None, Some(iteration))?;
    let m = checkpoint::verify(&dir)?;
    checkpoint::check_checkpoint(&dir, iteration, &m)?;
    let digest = checkpoint::sha256_file(&dir.join(checkpoint::MANIFEST_FILE))?;
    Ok((iteration, dir, m, digest))
}

/// Every checkpoint dir of the run later than `iteration`, complete or not (a later run would
/// replace it when it gets there).
fn later_checkpoints(run: &RunDir, iteration: u64) -> anyhow::Result<Vec<PathBuf>> {
    let dir = run.checkpoints_dir();
    let mut later: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(|e| crate::error::bad_input(format!("cannot list {}: {e}", dir.display())))?
        .flatten()
        .filter(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.strip_prefix("iter_")
                .and_then(|n| n.parse::<u64>().ok())
                .is_some_and(|i| i > iteration)
        })
        .map(|e| e.path())
        .collect();
    later.sort();
    Ok(later)
}

/// Move `later` into `aside/checkpoints/`, one rename each (a dir already gone was moved by an
/// earlier, interrupted attempt).
fn move_aside(later: &[PathBuf], aside: &Path) -> anyhow::Result<()> {
    for ckpt in later {
        if let Some(name) = ckpt.file_name() {
            std::fs::rename(ckpt, aside.join("checkpoints").join(name))
                .with_context(|| format!("cannot move {} aside", ckpt.display()))?;
        }
    }
    crate::run_dir::sync_dir(&aside.join("checkpoints"));
    Ok(())
}

/// Finish what a killed `psc resume --checkpoint N` left: for each pending fall-back record under
/// `superseded/`, if the run manifest names its checkpoint (the fall-back was committed), move the
/// later checkpoints still in `checkpoints/` aside and mark it done; otherwise (killed before the
/// manifest was rewritten: the run is as it was) mark it abandoned. Runs under the writer lock,
/// after every check of the resume.
fn finish_fallbacks(run: &RunDir, manifest: &crate::run_dir::RunManifest) -> anyhow::Result<()> {
    let root = run.root().join("superseded");
    let Ok(entries) = std::fs::read_dir(&root) else { return Ok(()) };
    let dirs: Vec<PathBuf> = entries.flatten().map(|e| e.path()).filter(|p| p.is_dir()).collect();
    // Temp files of a record's atomic write a kill interrupted (`.NAME.tmp-PID`).
    for dir in &dirs {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') && name.contains(".tmp-") && entry.path().is_file() {
                std::fs::remove_file(entry.path())
                    .with_context(|| format!("removing {}", entry.path().display()))?;
            }
        }
    }
    let mut pending: Vec<PathBuf> =
        dirs.iter().map(|d| d.join(FALLBACK_PENDING)).filter(|p| p.is_file()).collect();
    pending.sort();
    for record_path in pending {
        let aside = record_path.parent().map(Path::to_path_buf).unwrap_or_default();
        let record: Option<FallbackRecord> = crate::files::read_to_string(&record_path)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        let committed = record.as_ref().is_some_and(|r| {
            manifest.last_checkpoint.as_deref()
                == Some(
                    format!("checkpoints/{}", crate::run_dir::checkpoint_name(r.checkpoint))
                        .as_str(),
                )
        });
        let outcome = match (&record, committed) {
            (Some(r), true) => {
                std::fs::create_dir_all(aside.join("checkpoints"))?;
                let later = later_checkpoints(run, r.checkpoint)?;
                move_aside(&later, &aside)?;
                crate::logging::stderr_line(&format!(
                    "finished the interrupted fall-back to {}: {} later checkpoint(s) moved to {}",
                    crate::run_dir::checkpoint_name(r.checkpoint),
                    later.len(),
                    aside.display()
                ));
                FALLBACK_DONE
            }
            _ => FALLBACK_ABANDONED,
        };
        std::fs::rename(&record_path, aside.join(outcome))
            .with_context(|| format!("cannot mark {}", record_path.display()))?;
        crate::run_dir::sync_dir(&aside);
    }
    Ok(())
}

/// Point the run at its earlier checkpoint `iteration`, crash-atomically: (1) a pending record in
/// a new `RUN_DIR/superseded/<unix time>/` and a copy of the JSONL logs as they are; (2) the run
/// manifest rewritten to name checkpoint `iteration` — the commit: a kill before it leaves the run
/// as it was, a kill after it a run that resumes from `iteration`; (3) every later checkpoint
/// moved into the superseded dir, and the record marked done. A resume after a kill between (2)
/// and (3) finishes the moves ([`finish_fallbacks`]). The logs themselves are cut back to the
/// checkpoint when the trainer opens them (checked before this by the caller).
fn fall_back(run: &RunDir, current: ResumePoint, iteration: u64) -> anyhow::Result<ResumePoint> {
    use crate::error::bad_input;
    let (_, dir, m, digest) = check_fall_back(run, &current, iteration)?;
    let later = later_checkpoints(run, iteration)?;
    let base = run.root().join("superseded");
    let stamp = crate::run_dir::unix_now() as u64;
    let aside = (0..)
        .map(|k| base.join(if k == 0 { format!("{stamp}") } else { format!("{stamp}-{k}") }))
        .find(|p| !p.exists())
        .unwrap_or_else(|| base.join(format!("{stamp}")));
    std::fs::create_dir_all(aside.join("checkpoints"))
        .map_err(|e| bad_input(format!("cannot create {}: {e}", aside.display())))?;
    let record = FallbackRecord { checkpoint: iteration, from: current.iteration() };
    crate::run_dir::write_atomic(
        &aside.join(FALLBACK_PENDING),
        format!("{}\n", serde_json::to_string(&record)?).as_bytes(),
    )?;
    let zst = run.episodes_in(crate::config::EpisodeLogFormat::JsonlZst);
    for log in [run.metrics(), run.episodes(), zst, run.allocation()] {
        if let Some(name) = log.file_name().filter(|_| log.is_file()) {
            crate::files::copy(&log, aside.join(name))
                .with_context(|| format!("cannot copy {} aside", log.display()))?;
        }
    }
    let mut manifest = current.manifest;
    manifest.iteration = m.iteration;
    manifest.env_steps = m.env_steps;
    manifest.last_checkpoint =
        Some(format!("checkpoints/{}", crate::run_dir::checkpoint_name(iteration)));
    manifest.last_checkpoint_sha256 = Some(digest);
    manifest.finished = m.iteration >= manifest.iterations_total;
    manifest.updated_unix = crate::run_dir::unix_now();
    run.write_manifest(&manifest)?; // the commit
    move_aside(&later, &aside)?;
    std::fs::rename(aside.join(FALLBACK_PENDING), aside.join(FALLBACK_DONE))
        .with_context(|| format!("cannot mark {}", aside.display()))?;
    crate::run_dir::sync_dir(&aside);
    crate::logging::stderr_line(&format!(
        "falling back to checkpoint {} of {}; {} later checkpoint(s) and the logs as they were \
         are in {}",
        crate::run_dir::checkpoint_name(iteration),
        run.root().display(),
        later.len(),
        aside.display()
    ));
    Ok(ResumePoint { manifest, checkpoint: Some((dir, m)) })
}
