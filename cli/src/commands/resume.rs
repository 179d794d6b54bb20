//! `psc resume RUN_DIR [--venv DIR]`: continue exactly where the last complete checkpoint left off.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::backend::{self, PythonChoice};
use crate::config::Config;
use crate::run_dir::RunDir;
use crate::runner::{self, ResumePoint, Trainer};

#[derive(Debug, clap::Args)]
pub struct ResumeArgs {
    /// The run directory (as given to `psc train --out`).
    #[arg(value_name = "RUN_DIR")]
    pub run_dir: PathBuf,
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
    let at = ResumePoint::load(&run)?;
    let cfg = Config::load(&run.config_resolved(), &[])?;
    if at.iteration() >= cfg.run.iterations {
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
    let python = PythonChoice { venv: args.venv.clone() };
    let backend = match (&cfg.distill, &at.manifest.teacher) {
        (None, _) => backend::create(&cfg, &python)?,
        (Some(_), Some(teacher)) => {
            let dir = crate::commands::distill::verify_teacher_copy(&run, teacher)?;
            backend::create_student(&cfg, &python, &dir)?
        }
        (Some(_), None) => {
            return Err(crate::error::bad_input(format!(
                "{}: its config has [distill] but its manifest names no teacher",
                run.root().display()
            )));
        }
    };
    let stop = runner::install_stop_flag()?;
    let mut trainer = Trainer::resume(run, cfg, backend, at)?;
    trainer.run(&stop)?;
    Ok(ExitCode::SUCCESS)
}
