//! `psc export RUN_DIR|MODEL_DIR --out DIR [--checkpoint ITER] [--set runtime.key=value]… [--venv DIR]`:
//! a checkpoint's policy as files a robot runs (docs/export.md).
//!
//! `DIR` gets `policy.onnx` (the teacher MLP: raw observations in, actions and joint position
//! targets out; for a distilled student the GRU student, with its hidden state as the extra input
//! `hidden_in` and output `hidden_out`), `policy.safetensors` (the raw weights) and `policy.json`
//! (observation layout, recurrent state and its reset rule, action scale and offsets, joint order,
//! control dt, provenance, the verification's numbers).
//! Rust checks everything it can first — the run, the checkpoint and its checksums, that an
//! unfinished training run names its checkpoint, that `--out` is new and its parent writable —
//! then `jax_pipeline.api.export_onnx` writes into `.tmp-NAME-PID` beside `--out`, verifying the
//! ONNX graph against the JAX policy (onnx.checker, then onnxruntime on 1,600 observations of real
//! env states, max abs difference ≤ 1e-5) before writing anything. Only a verified export is
//! renamed into place; a failed one is removed and its numbers reported (exit 1). Bad input exits
//! 2 and writes nothing.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;
use serde_json::{Value, json};

use crate::backend::BackendKind;
use crate::checkpoint::{check_checkpoint, resolve_checkpoint};
use crate::config::Config;
use crate::error::bad_input;
use crate::policy_source::{PolicySource, check_runtime_overrides};
use crate::run_dir::{RunDir, RunManifest, checkpoint_name};

#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The policy (`--checkpoint` is required for a training run that has not finished).
    #[command(flatten)]
    pub source: PolicySource,
    /// The export directory to create (must not exist).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Override a runtime key (`runtime.*`), e.g. --set runtime.platform=cpu.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// What `psc export` resolved and verified before anything runs.
#[derive(Debug, Clone)]
pub struct ExportJob {
    pub run: RunDir,
    pub cfg: Config,
    pub iteration: u64,
    pub checkpoint_dir: PathBuf,
    pub manifest: RunManifest,
}

pub fn run(args: ExportArgs) -> anyhow::Result<ExitCode> {
    if BackendKind::from_env()? == BackendKind::Fake {
        return Err(bad_input(
            "psc export needs the JAX pipeline: the fake backend (PSC_BACKEND=fake) has no policy",
        ));
    }
    let job = prepare(&args)?;
    let (parent, tmp) = staging_dir(&args.out)?;
    let result = export_python(&job, &tmp, args.source.venv());
    let summary = match result {
        Ok(v) => v,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    if let Err(e) = std::fs::rename(&tmp, &args.out) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e).with_context(|| format!("publishing {}", args.out.display()));
    }
    crate::run_dir::sync_dir(parent);
    crate::logging::stdout_line(&format_summary(&job, &args.out, &summary))?;
    Ok(ExitCode::SUCCESS)
}

/// Resolve and verify the input (nothing is written).
pub fn prepare(args: &ExportArgs) -> anyhow::Result<ExportJob> {
    let (run, manifest) = args.source.open()?;
    check_runtime_overrides("export", &args.set)?;
    if args.out.exists() {
        return Err(bad_input(format!(
            "--out {} already exists; choose a new directory",
            args.out.display()
        )));
    }
    if !manifest.finished && !manifest.model && args.source.checkpoint.is_none() {
        return Err(bad_input(format!(
            "{} has not finished training (iteration {} of {}); name the checkpoint to export \
             with --checkpoint ITER (complete: {})",
            run.root().display(),
            manifest.iteration,
            manifest.iterations_total,
            available(&run)
        )));
    }
    let cfg = crate::checkpoint::load_run_config(&run, &manifest, &args.set)?;
    let (iteration, dir, ckpt, _) = resolve_checkpoint(&run, &manifest, args.source.checkpoint)?;
    check_checkpoint(&dir, iteration, &ckpt)?;
    Ok(ExportJob { run, cfg, iteration, checkpoint_dir: dir, manifest })
}

fn available(run: &RunDir) -> String {
    let its: Vec<String> =
        crate::checkpoint::list(run).iter().map(|(it, _)| it.to_string()).collect();
    if its.is_empty() { "none".to_string() } else { its.join(", ") }
}

/// The parent of `out` (created if missing) and a fresh `.tmp-NAME-PID` directory in it, where
/// the export is assembled. Any failure here is bad input: `--out` is not writable.
fn staging_dir(out: &Path) -> anyhow::Result<(&Path, PathBuf)> {
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    if name.is_empty() || name == ".." {
        return Err(bad_input(format!("--out {}: not a directory name", out.display())));
    }
    std::fs::create_dir_all(parent).map_err(|e| {
        bad_input(format!("--out {}: cannot create {}: {e}", out.display(), parent.display()))
    })?;
    let tmp = parent.join(format!(".tmp-{name}-{}", std::process::id()));
    std::fs::create_dir(&tmp).map_err(|e| {
        bad_input(format!("--out {}: cannot write in {}: {e}", out.display(), parent.display()))
    })?;
    Ok((parent, tmp))
}

/// What Rust knows of the exported checkpoint's origin, for policy.json's `provenance`.
fn provenance(job: &ExportJob) -> Value {
    let m = &job.manifest;
    json!({
        "run_dir": job.run.root().display().to_string(),
        "checkpoint": checkpoint_name(job.iteration),
        "iteration": job.iteration,
        "config_sha256": m.config_sha256,
        "method": m.method,
        "seed": m.seed,
        "iterations_total": m.iterations_total,
        "finished": m.finished,
        "shipped_model": m.model,
        "trained_git_revision": m.git_revision,
        "trained_on": m.device,
        "psc_version": env!("CARGO_PKG_VERSION"),
        "api_version": crate::API_VERSION,
        "teacher": m.teacher,
    })
}

fn export_python(job: &ExportJob, tmp: &Path, venv: Option<&Path>) -> anyhow::Result<Value> {
    use crate::backend::python_api::{PythonApi, Start};
    PythonApi::start(&job.cfg, venv, Start::Plain)?.export_onnx(
        &job.cfg,
        &job.checkpoint_dir,
        tmp,
        &provenance(job),
    )
}

/// The lines `psc export` prints: what was written and how well it reproduces the JAX policy.
pub fn format_summary(job: &ExportJob, out: &Path, summary: &Value) -> String {
    let v = &summary["verification"];
    let diffs: Vec<String> = v["max_abs_diff"]
        .as_object()
        .map(|m| {
            m.iter().map(|(k, d)| format!("{k} {:.2e}", d.as_f64().unwrap_or(f64::NAN))).collect()
        })
        .unwrap_or_default();
    let io = |key: &str| -> String {
        summary["onnx"][key]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|t| {
                        let shape: Vec<String> = t["shape"]
                            .as_array()
                            .map(|s| {
                                s.iter()
                                    .map(|d| match d {
                                        Value::String(s) => s.clone(),
                                        other => other.to_string(),
                                    })
                                    .collect()
                            })
                            .unwrap_or_default();
                        format!("{} f32[{}]", t["name"].as_str().unwrap_or("?"), shape.join(", "))
                    })
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .unwrap_or_default()
    };
    format!(
        "exported {} {} (iteration {}) to {}/{{policy.onnx, policy.safetensors, policy.json}}\n\
         onnx: {} -> {}\n\
         verified: onnx.checker passed; onnxruntime {} vs JAX on {} observations of real env \
         states: max abs difference {} (tolerance {:.0e})",
        job.run.root().display(),
        checkpoint_name(job.iteration),
        job.iteration,
        out.display(),
        io("inputs"),
        io("outputs"),
        v["onnxruntime"].as_str().unwrap_or("?"),
        v["observations"],
        diffs.join(", "),
        v["tolerance"].as_f64().unwrap_or(f64::NAN),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::fake::{FakeBackend, FakeOptions};
    use crate::error::{EXIT_BAD_INPUT, exit_code_for};
    use std::sync::atomic::AtomicBool;

    fn trained(iterations: u64, stop_after: Option<u64>) -> (tempfile::TempDir, RunDir) {
        let tmp = tempfile::tempdir().expect("tmp");
        let cfg = Config::from_toml_str(&format!(
            "[run]\niterations = {iterations}\ncheckpoint_every = 2\n[env]\nnum_envs = 4\n\
             [env.terrain]\nnum_levels = 2\nnum_types = 2\nmax_init_level = 1\n\
             [curriculum]\nevent_buffer_size = 4\n"
        ))
        .expect("cfg");
        let run = RunDir::create(&tmp.path().join("run"), false).expect("run");
        let fb = FakeBackend::new(&cfg, FakeOptions::default()).expect("fake");
        let mut trainer =
            crate::runner::Trainer::start(run.clone(), cfg, Box::new(fb)).expect("trainer");
        trainer.run(&AtomicBool::new(false)).expect("train");
        if let Some(it) = stop_after {
            let mut m = run.read_manifest().expect("manifest");
            m.finished = false;
            m.iteration = it;
            m.last_checkpoint = Some(format!("checkpoints/{}", checkpoint_name(it)));
            m.last_checkpoint_sha256 = None;
            run.write_manifest(&m).expect("write");
        }
        (tmp, run)
    }

    fn args(run: &RunDir, out: PathBuf, checkpoint: Option<u64>, set: &[&str]) -> ExportArgs {
        ExportArgs {
            source: PolicySource { checkpoint, ..PolicySource::run(run.root()) },
            out,
            set: set.iter().map(|s| s.to_string()).collect(),
        }
    }

    #[test]
    fn finished_run_exports_its_last_checkpoint() {
        let (tmp, run) = trained(4, None);
        let job = prepare(&args(&run, tmp.path().join("x"), None, &[])).expect("ok");
        assert_eq!(job.iteration, 4);
        assert_eq!(job.checkpoint_dir, run.checkpoint(4));
        let job = prepare(&args(&run, tmp.path().join("x"), Some(2), &["runtime.platform=cpu"]))
            .expect("named");
        assert_eq!(job.iteration, 2);
    }

    #[test]
    fn model_flag_takes_a_shipped_model_and_refuses_a_training_run() {
        let (tmp, run) = trained(4, None);
        let by_flag = |dir: &std::path::Path| ExportArgs {
            source: PolicySource::model(dir),
            out: tmp.path().join("x"),
            set: vec![],
        };
        let e = prepare(&by_flag(run.root())).expect_err("a training run is not a model");
        assert_eq!(exit_code_for(&e), EXIT_BAD_INPUT, "{e}");
        assert!(format!("{e}").contains("pass it as RUN_DIR"), "{e}");
        let mut m = run.read_manifest().expect("manifest");
        m.model = true;
        run.write_manifest(&m).expect("write");
        assert_eq!(prepare(&by_flag(run.root())).expect("a model").iteration, 4);
    }

    #[test]
    fn bad_input_is_refused_before_anything_runs() {
        let (tmp, run) = trained(4, Some(2));
        let msg = |a: ExportArgs| {
            let e = prepare(&a).expect_err("must fail");
            assert_eq!(exit_code_for(&e), EXIT_BAD_INPUT, "{e}");
            format!("{e}")
        };
        let out = tmp.path().join("x");
        let m = msg(args(&run, out.clone(), None, &[]));
        assert!(m.contains("has not finished training") && m.contains("--checkpoint"), "{m}");
        assert!(m.contains("complete: 2, 4"), "{m}");
        prepare(&args(&run, out.clone(), Some(2), &[])).expect("named checkpoint is fine");
        let m = msg(args(&run, out.clone(), Some(3), &[]));
        assert!(m.contains("no complete checkpoint iter_000003"), "{m}");
        let m = msg(args(&run, out.clone(), Some(2), &["env.action_scale=1"]));
        assert!(m.contains("only runtime.* keys"), "{m}");
        std::fs::create_dir(&out).expect("mkdir");
        let m = msg(args(&run, out.clone(), Some(2), &[]));
        assert!(m.contains("already exists"), "{m}");
        // A checkpoint of another API version.
        let manifest = run.checkpoint(2).join(crate::checkpoint::MANIFEST_FILE);
        let text = crate::files::read_to_string(&manifest).expect("read");
        let mut v: Value = serde_json::from_str(&text).expect("json");
        v["api_version"] = json!(99);
        std::fs::write(&manifest, serde_json::to_string(&v).expect("ser")).expect("write");
        let m = msg(args(&run, tmp.path().join("y"), Some(2), &[]));
        assert!(m.contains("Python API version 99"), "{m}");
        assert!(!tmp.path().join("y").exists());
    }

    #[test]
    fn unwritable_out_is_bad_input() {
        let tmp = tempfile::tempdir().expect("tmp");
        let file = tmp.path().join("plain_file");
        std::fs::write(&file, b"x").expect("write");
        let e = staging_dir(&file.join("export")).expect_err("parent is a file");
        assert_eq!(exit_code_for(&e), EXIT_BAD_INPUT);
        assert!(format!("{e}").contains("cannot create"), "{e}");
        let out = tmp.path().join("new/export");
        let (parent, staged) = staging_dir(&out).expect("ok");
        assert_eq!(parent, tmp.path().join("new"));
        assert!(
            staged.is_dir()
                && staged.file_name().expect("name").to_string_lossy().starts_with(".tmp-export-")
        );
    }
}
