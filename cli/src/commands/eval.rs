//! `psc eval RUN_DIR [--checkpoint ITER] [--set eval.key=value]… [--venv DIR]`
//! (docs/evaluation.md).
//!
//! The Python evaluation (`jax_pipeline.api.evaluate`) is the evalrep branch's; until it lands
//! here only the fake path exists: under `PSC_BACKEND=fake`, `backend::fake_eval` writes a
//! deterministic `eval/summary.json` so sweeps and reports test end to end without Python.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::backend::BackendKind;

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The run directory.
    #[arg(value_name = "RUN_DIR")]
    pub run_dir: PathBuf,
    /// Evaluate checkpoints/iter_<ITER> instead of the last complete checkpoint.
    #[arg(long, value_name = "ITER")]
    pub checkpoint: Option<u64>,
    /// Override an eval.* key, e.g. --set eval.num_envs=100.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Python virtualenv holding jax_pipeline (default: $VIRTUAL_ENV, else ./.venv).
    #[arg(long, value_name = "DIR")]
    pub venv: Option<PathBuf>,
}

pub fn run(args: EvalArgs) -> anyhow::Result<ExitCode> {
    // --- fake path (PSC_BACKEND=fake): keep when merging the Python evaluation ---
    if BackendKind::from_env()? == BackendKind::Fake {
        crate::backend::fake_eval::evaluate(&args.run_dir, args.checkpoint, &args.set)?;
        return Ok(ExitCode::SUCCESS);
    }
    // --- end of the fake path ---
    anyhow::bail!("psc eval with the Python pipeline is not built in this branch yet (evalrep)")
}
