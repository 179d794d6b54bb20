//! `psc model RUN_DIR --out DIR [--checkpoint ITER] [--venv DIR]`: a shipped model.
//!
//! The output is a run directory with one checkpoint whose learner state holds the parameters
//! only (policy, value, safety critic and its target — no optimizer, env or curriculum state): the run's
//! `config.resolved.toml`, `manifest.json` (`"model": true`), `checkpoints/iter_NNNNNN/` and, when
//! the run has an evaluation of that checkpoint, `eval/`. `psc eval` / `psc info` read it like any
//! run dir (`psc eval` needs `--out`: the shipped evaluation is never replaced); `psc resume` refuses
//! it. It is assembled in a temp dir next to `--out` and renamed into place.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;

use crate::checkpoint::resolve_checkpoint;
use crate::checkpoint::{self, CheckpointManifest};
use crate::config::Config;
use crate::error::bad_input;
use crate::run_dir::{RunDir, checkpoint_name, unix_now, write_atomic};

#[derive(Debug, clap::Args)]
pub struct ModelArgs {
    /// The trained run directory.
    #[arg(value_name = "RUN_DIR")]
    pub run_dir: PathBuf,
    /// The model directory to create (must not exist).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Ship `checkpoints/iter_<ITER>` instead of the last complete checkpoint.
    #[arg(long, value_name = "ITER")]
    pub checkpoint: Option<u64>,
    /// Python virtualenv holding jax_pipeline (default: $VIRTUAL_ENV, else ./.venv).
    #[arg(long, value_name = "DIR")]
    pub venv: Option<PathBuf>,
}

pub fn run(args: ModelArgs) -> anyhow::Result<ExitCode> {
    let run = RunDir::open(&args.run_dir)?;
    let manifest = run.read_manifest()?;
    if args.out.exists() {
        return Err(bad_input(format!(
            "--out {} already exists; choose a new directory",
            args.out.display()
        )));
    }
    let cfg = crate::checkpoint::load_run_config(&run, &manifest, &[])?;
    let (iteration, dir, src, _) = resolve_checkpoint(&run, &manifest, args.checkpoint)?;

    let parent = args.out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let name = args.out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = parent.join(format!(".tmp-{name}-{}", std::process::id()));
    let result = assemble(&run, &cfg, &manifest, iteration, &dir, &src, &tmp, args.venv.as_deref());
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    let bytes = result?;
    std::fs::rename(&tmp, &args.out)
        .with_context(|| format!("publishing {}", args.out.display()))?;
    #[allow(clippy::print_stderr)]
    {
        eprintln!(
            "wrote model {} from {} {} ({:.1} MB of parameters); evaluate it with `psc eval {} --out DIR`",
            args.out.display(),
            run.root().display(),
            checkpoint_name(iteration),
            bytes as f64 / 1e6,
            args.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[allow(clippy::too_many_arguments)]
fn assemble(
    run: &RunDir,
    cfg: &Config,
    manifest: &crate::run_dir::RunManifest,
    iteration: u64,
    src_dir: &Path,
    src: &CheckpointManifest,
    tmp: &Path,
    venv: Option<&Path>,
) -> anyhow::Result<u64> {
    let out = RunDir::at(tmp);
    let ckpt = out.checkpoint(iteration);
    std::fs::create_dir_all(ckpt.join(checkpoint::BACKEND_DIR))
        .with_context(|| format!("creating {}", tmp.display()))?;
    crate::files::copy(run.config_resolved(), out.config_resolved())?;
    // No curriculum.json: the curriculum state (score and replay buffers, 11 MB at paper scale) is
    // training state, like the optimizer's; evaluation does not read it.
    let bytes = strip(
        cfg,
        &src_dir.join(checkpoint::BACKEND_DIR),
        &ckpt.join(checkpoint::BACKEND_DIR),
        venv,
    )?;

    let cm = CheckpointManifest {
        files: checkpoint::hash_files(&ckpt)?,
        created_unix: unix_now(),
        ..src.clone()
    };
    let text = format!("{}\n", serde_json::to_string_pretty(&cm)?);
    write_atomic(&ckpt.join(checkpoint::MANIFEST_FILE), text.as_bytes())?;

    // The run's evaluation of this checkpoint, if it has one.
    let id = checkpoint_name(iteration);
    for eval_dir in [run.eval_dir(), run.eval_dir().join(&id)] {
        let summary = eval_dir.join("summary.json");
        let Ok(s) = crate::files::read_to_string(&summary) else { continue };
        let Ok(v) = serde_json::from_str::<serde_json::Value>(&s) else { continue };
        if v.get("checkpoint_id").and_then(|x| x.as_str()) == Some(id.as_str()) {
            std::fs::create_dir_all(out.eval_dir())?;
            for entry in std::fs::read_dir(&eval_dir)? {
                let path = entry?.path();
                if path.is_file() {
                    crate::files::copy(
                        &path,
                        out.eval_dir().join(path.file_name().unwrap_or_default()),
                    )?;
                }
            }
            break;
        }
    }
    let m = crate::run_dir::RunManifest {
        iteration,
        env_steps: src.env_steps,
        last_checkpoint: Some(format!("checkpoints/{id}")),
        last_checkpoint_sha256: Some(checkpoint::sha256_bytes(text.as_bytes())),
        finished: manifest.finished && iteration == manifest.iteration,
        model: true,
        updated_unix: unix_now(),
        ..manifest.clone()
    };
    out.write_manifest(&m)?;
    Ok(bytes)
}

fn strip(cfg: &Config, src: &Path, dst: &Path, venv: Option<&Path>) -> anyhow::Result<u64> {
    use crate::backend::python_api::{PythonApi, Start};
    let mut cpu = cfg.clone();
    cpu.runtime.platform = crate::config::Platform::Cpu; // nothing runs: shapes only
    let v = PythonApi::start(&cpu, venv, Start::Plain)?.params_only(&cpu, src, dst)?;
    Ok(v["bytes"].as_u64().unwrap_or(0))
}
