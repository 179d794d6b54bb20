//! `psc distill --teacher RUN_DIR --config FILE --out RUN_DIR [--checkpoint ITER] [--set k=v]…
//! [--overwrite] [--venv DIR]`: distill a student from a trained teacher with DAgger
//! (docs/distillation.md).
//!
//! The student's config is the teacher's `config.resolved.toml` with FILE laid over it (FILE must
//! have a `[distill]` section) and the `--set` overrides on top. Everything is checked before the
//! student's run dir is touched: the teacher is a trained run (finished, or `--checkpoint ITER`) or
//! a shipped model, not a student; its config is unedited and every checkpoint file matches its
//! checksum; its networks fit this env's observation layout (checked by Python while building the
//! student's session). The teacher's parameters are copied into `RUN_DIR/teacher/` (a few MB), so
//! the student does not depend on the teacher's dir afterwards; the manifest records the teacher's
//! dir, checkpoint, config sha256, checkpoint-manifest sha256, method and the copy's sha256.
//! Then the run loop is the training one: `psc resume`, `psc eval`, `psc info` work on the student.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;

use crate::backend::{self, PythonChoice};
use crate::checkpoint::{self, TEACHER_PARAMS, resolve_checkpoint};
use crate::config::Config;
use crate::error::bad_input;
use crate::run_dir::{RunDir, TeacherRecord, checkpoint_name};
use crate::runner::{self, Trainer};

#[derive(Debug, clap::Args)]
pub struct DistillArgs {
    /// The teacher: a finished `psc train` run dir (or any run with --checkpoint), or a model dir.
    #[arg(long, value_name = "RUN_DIR")]
    pub teacher: PathBuf,
    /// Take the teacher's `checkpoints/iter_<ITER>` instead of its last complete checkpoint.
    #[arg(long, value_name = "ITER")]
    pub checkpoint: Option<u64>,
    /// Distillation config (TOML, with a [distill] section) laid over the teacher's config, e.g.
    /// configs/distill.toml.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Override a config key, e.g. --set curriculum.method=baseline (the student without PSC).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// The student's run directory to create.
    #[arg(long, value_name = "RUN_DIR")]
    pub out: PathBuf,
    /// Replace an existing run directory.
    #[arg(long)]
    pub overwrite: bool,
    /// Python virtualenv holding jax_pipeline (default: $VIRTUAL_ENV, else ./.venv).
    #[arg(long, value_name = "DIR")]
    pub venv: Option<PathBuf>,
}

/// What `psc distill` verified about the teacher.
#[derive(Debug, Clone)]
pub struct TeacherSource {
    pub run: RunDir,
    /// Its `config.resolved.toml`, verbatim.
    pub config_text: String,
    pub config: Config,
    pub checkpoint_dir: PathBuf,
    pub record: TeacherRecord,
}

/// Check the teacher dir and pick its checkpoint (reads only; every failure is bad input).
pub fn check_teacher(dir: &Path, iteration: Option<u64>) -> anyhow::Result<TeacherSource> {
    let run = RunDir::open(dir)?;
    let manifest = run.read_manifest()?;
    if manifest.teacher.is_some() {
        return Err(bad_input(format!(
            "--teacher {} is itself a student (`psc distill`); distill from a trained teacher",
            dir.display()
        )));
    }
    let config_text = checkpoint::verified_config_text(&run, &manifest)
        .map_err(|e| bad_input(format!("--teacher {}: {e:#}", dir.display())))?;
    let config = Config::from_run_toml_str(&config_text, &[])
        .map_err(|e| bad_input(format!("--teacher {}: its config: {e:#}", dir.display())))?;
    if config.distill.is_some() {
        return Err(bad_input(format!(
            "--teacher {} has a [distill] config: it is a student, not a teacher",
            dir.display()
        )));
    }
    if iteration.is_none() && !manifest.finished && !manifest.model {
        return Err(bad_input(format!(
            "--teacher {} is not a finished run ({}/{} iterations); finish it (`psc resume {}`) or \
             pick a checkpoint with --checkpoint ITER",
            dir.display(),
            manifest.iteration,
            manifest.iterations_total,
            dir.display()
        )));
    }
    let (it, ckpt_dir, _, _) = resolve_checkpoint(&run, &manifest, iteration)?;
    if !ckpt_dir.join(checkpoint::BACKEND_DIR).is_dir() {
        return Err(bad_input(format!(
            "teacher checkpoint {} has no {}/ (the learner's state)",
            ckpt_dir.display(),
            checkpoint::BACKEND_DIR
        )));
    }
    let checkpoint_sha256 = checkpoint::sha256_file(&ckpt_dir.join(checkpoint::MANIFEST_FILE))?;
    let record = TeacherRecord {
        run_dir: std::path::absolute(dir)
            .unwrap_or_else(|_| dir.to_path_buf())
            .display()
            .to_string(),
        checkpoint: format!("checkpoints/{}", checkpoint_name(it)),
        iteration: it,
        config_sha256: manifest.config_sha256.clone(),
        checkpoint_sha256,
        method: manifest.method.clone(),
        seed: manifest.seed,
        params_sha256: String::new(),
    };
    Ok(TeacherSource { run, config_text, config, checkpoint_dir: ckpt_dir, record })
}

/// Distill one student. Input is checked completely (teacher, config, run dir, the teacher's fit
/// to the env) before the student's run dir is created.
pub fn run(args: DistillArgs) -> anyhow::Result<ExitCode> {
    let teacher = check_teacher(&args.teacher, args.checkpoint)?;
    let cfg = Config::load_over(&teacher.config_text, &args.config, &args.set)?;
    RunDir::check_new(&args.out, args.overwrite)?;
    crate::config::check_memory(&cfg)?;
    if same_dir(&args.out, teacher.run.root()) {
        return Err(bad_input("--out names the teacher's own run directory"));
    }
    // The teacher's parameters go to a temp dir beside --out first; the student's session reads
    // them there (refusing a teacher that does not fit the env) before the run dir is created.
    let parent = args.out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let name = args.out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = parent.join(format!(".tmp-teacher-{name}-{}", std::process::id()));
    let prepared = prepare_teacher(&teacher, &cfg, &tmp, args.venv.as_deref()).and_then(|sha| {
        let backend =
            backend::create_student(&cfg, &PythonChoice { venv: args.venv.clone() }, &tmp)?;
        Ok((sha, backend))
    });
    let (params_sha256, backend) = match prepared {
        Ok(v) => v,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    let stop = runner::install_stop_flag()?;
    let (run, _lock) = RunDir::create_locked(&args.out, args.overwrite, "train")?;
    std::fs::rename(&tmp, run.teacher_dir()).with_context(|| {
        format!("moving the teacher's parameters into {}", run.root().display())
    })?;
    let record = TeacherRecord { params_sha256, ..teacher.record };
    let mut trainer = Trainer::start_with_teacher(run, cfg, backend, Some(record))?;
    trainer.run(&stop)?;
    Ok(ExitCode::SUCCESS)
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    }
}

/// `tmp/`: the teacher's parameters (`params.msgpack`, `teacher.json`, by Python) and its
/// `config.resolved.toml`. Returns the sha256 of `params.msgpack`.
fn prepare_teacher(
    teacher: &TeacherSource,
    cfg: &Config,
    tmp: &Path,
    venv: Option<&Path>,
) -> anyhow::Result<String> {
    std::fs::create_dir_all(tmp).with_context(|| format!("creating {}", tmp.display()))?;
    std::fs::write(tmp.join("config.resolved.toml"), &teacher.config_text)?;
    extract_params(teacher, cfg, tmp, venv)?;
    checkpoint::sha256_file(&tmp.join(TEACHER_PARAMS))
}

fn extract_params(
    teacher: &TeacherSource,
    cfg: &Config,
    tmp: &Path,
    venv: Option<&Path>,
) -> anyhow::Result<()> {
    use crate::backend::python_api::{PythonApi, Start};
    // The student's runtime settings: the session that follows reuses this interpreter.
    let api = PythonApi::start(cfg, venv, Start::Plain)?;
    let state = teacher.checkpoint_dir.join(checkpoint::BACKEND_DIR);
    api.extract_teacher(&teacher.config, &state, tmp).map_err(|e| {
        // The teacher's own checks (another observation layout, a student) are bad input.
        let text = format!("{e:#}");
        if text.contains("ConfigError") {
            bad_input(format!("--teacher {}: {}", teacher.run.root().display(), last_line(&text)))
        } else {
            e
        }
    })?;
    Ok(())
}

/// The exception line of a Python traceback.
fn last_line(text: &str) -> String {
    text.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or(text).trim().to_string()
}
