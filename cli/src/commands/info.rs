//! `psc info RUN_DIR [--json]`: what a run directory holds and how far it got.

use std::fmt::Write as _;
use std::io::BufRead as _;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::checkpoint;
use crate::config::Config;
use crate::run_dir::RunDir;

#[derive(Debug, clap::Args)]
pub struct InfoArgs {
    /// The run directory.
    #[arg(value_name = "RUN_DIR")]
    pub run_dir: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Collect the facts (config, progress, checkpoints and their checksums, eval, last metrics)
/// and print them. Reading only: nothing in the run dir changes.
pub fn run(args: InfoArgs) -> anyhow::Result<ExitCode> {
    let run = RunDir::open(&args.run_dir)?;
    let manifest = run.read_manifest()?;
    let cfg = Config::load_run(&run.config_resolved(), &[])?;
    let checkpoints: Vec<u64> = checkpoint::list(&run).into_iter().map(|(it, _)| it).collect();
    let last_status = match &manifest.last_checkpoint {
        None => "none yet".to_string(),
        Some(rel) => match checkpoint::verify_with_digest(
            &run.root().join(rel),
            manifest.last_checkpoint_sha256.as_deref(),
        ) {
            Ok(_) => "checksums ok".to_string(),
            Err(e) => format!("CORRUPT: {e}"),
        },
    };
    let last_metrics = last_jsonl_line(&run.metrics());
    let eval_summary = run.eval_dir().join("summary.json");
    let info = serde_json::json!({
        "run_dir": run.root().display().to_string(),
        "method": manifest.method,
        "seed": manifest.seed,
        "iterations_done": manifest.iteration,
        "iterations_total": manifest.iterations_total,
        "env_steps": manifest.env_steps,
        "finished": manifest.finished,
        "last_checkpoint": manifest.last_checkpoint,
        "last_checkpoint_status": last_status,
        "checkpoints": checkpoints,
        "eval": eval_summary.is_file(),
        "api_version": manifest.api_version,
        "git_revision": manifest.git_revision,
        "teacher": manifest.teacher,
        "config": {
            "num_envs": cfg.env.num_envs,
            "terrain": format!("{} levels x {} types", cfg.env.terrain.num_levels, cfg.env.terrain.num_types),
            "command_buckets": cfg.env.commands.num_buckets,
            "steps_per_iteration": cfg.steps_per_iteration(),
            "platform": cfg.runtime.platform.name(),
        },
        "last_metrics": last_metrics,
    });
    if args.json {
        crate::logging::stdout_line(&serde_json::to_string_pretty(&info)?)?;
        return Ok(ExitCode::SUCCESS);
    }
    // The text, then one write: a closed stdout is one error (exit 141), never a panic.
    let mut out = String::new();
    let pct = 100.0 * manifest.iteration as f64 / manifest.iterations_total.max(1) as f64;
    writeln!(out, "run dir      {}", run.root().display())?;
    writeln!(out, "method       {}   seed {}", manifest.method, manifest.seed)?;
    if manifest.model {
        writeln!(
            out,
            "kind         shipped model (`psc model`): parameters only; `psc eval … --out DIR`, not resumable"
        )?;
    }
    if let Some(t) = &manifest.teacher {
        writeln!(
            out,
            "kind         student (`psc distill`) of a {} teacher (seed {}): {} {}",
            t.method, t.seed, t.run_dir, t.checkpoint
        )?;
        writeln!(
            out,
            "teacher      config sha256 {}  checkpoint sha256 {}  copy RUN_DIR/teacher/params.msgpack sha256 {}",
            t.config_sha256, t.checkpoint_sha256, t.params_sha256
        )?;
    }
    writeln!(
        out,
        "config       {} envs, {} levels x {} types, {} command buckets, {} env steps/iteration, platform {}",
        cfg.env.num_envs,
        cfg.env.terrain.num_levels,
        cfg.env.terrain.num_types,
        cfg.env.commands.num_buckets,
        cfg.steps_per_iteration(),
        cfg.runtime.platform.name()
    )?;
    if !manifest.device.is_empty() {
        writeln!(out, "device       {}", manifest.device)?;
    }
    writeln!(
        out,
        "progress     {}/{} iterations ({pct:.1}%), {} env steps{}",
        manifest.iteration,
        manifest.iterations_total,
        manifest.env_steps,
        if manifest.finished { ", finished" } else { "" }
    )?;
    writeln!(
        out,
        "checkpoint   {} ({last_status})",
        manifest.last_checkpoint.as_deref().unwrap_or("-")
    )?;
    let list: Vec<String> = checkpoints.iter().map(u64::to_string).collect();
    writeln!(
        out,
        "checkpoints  {}",
        if list.is_empty() { "-".to_string() } else { list.join(", ") }
    )?;
    writeln!(
        out,
        "eval         {}",
        if eval_summary.is_file() { "present (eval/summary.json)" } else { "none" }
    )?;
    if let Some(m) = &last_metrics {
        let it = m.get("iteration").and_then(|v| v.as_u64()).unwrap_or(0);
        // The headline metrics; the rest is one `tail -1 metrics.jsonl` away.
        let mut shown = Vec::new();
        for key in SHOWN_METRICS {
            if let Some(v) = m.get(*key).and_then(|v| v.as_f64()) {
                shown.push(format!("{key} {v:.4}"));
            }
        }
        writeln!(out, "last metrics iteration {it}: {}", shown.join("  "))?;
    }
    if let Some(rev) = &manifest.git_revision {
        writeln!(out, "git          {rev}")?;
    }
    crate::logging::stdout(&out)?;
    Ok(ExitCode::SUCCESS)
}

/// Metrics `psc info` shows from the last line of metrics.jsonl (those present).
const SHOWN_METRICS: &[&str] = &[
    "distill/action_mse",
    "episode/return",
    "episode/terrain_level",
    "teacher/return",
    "teacher/terrain_level",
    "episode/safety_return",
    "episode/terminated",
    "loss/policy",
    "loss/value",
    "loss/safety",
    "ppo/kl",
    "steps_per_s",
];

/// The last complete line of a JSONL file, parsed.
fn last_jsonl_line(path: &std::path::Path) -> Option<serde_json::Value> {
    let file = crate::files::open_regular(path).ok()?;
    std::io::BufReader::new(file)
        .lines()
        .map_while(Result::ok)
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(&l).ok())
        .last()
}
