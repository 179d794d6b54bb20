//! `psc play RUN_DIR|MODEL_DIR [--checkpoint ITER] [--terrain-type T --level L] [--command vx,vy,wz]
//! [--seconds S] [--envs K] [--video FILE.mp4] [--trajectory FILE.npz] [--overwrite]`:
//! watch a policy walk (docs/export.md).
//!
//! Rolls the checkpoint's deterministic policy (a distilled student's run: the student, its hidden
//! state carried and zeroed at episode starts) out for `S` seconds with `K` envs pinned to one
//! terrain cell and one command (a robot that falls respawns in the cell) and writes the
//! trajectory (`.npz`: qpos, qvel, actions, contacts, safety cost per step) and, with `--video`, an
//! MP4 of env 0 rendered by MuJoCo (tracking camera, text overlay). The trajectory goes to
//! `--trajectory`, else beside the video (`FILE.npz`), else to `RUN_DIR/play/iter_NNNNNN.npz` (a
//! shipped model's directory is never written: name a file). Rust checks the arguments and the
//! checkpoint first and sets `MUJOCO_GL` (osmesa on the CPU, egl on a GPU) before Python starts;
//! where MuJoCo cannot render, Python says what to install before anything runs (exit 2).
//! Existing files are replaced only with `--overwrite`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use serde_json::{Value, json};

use crate::backend::BackendKind;
use crate::checkpoint::{check_checkpoint, resolve_checkpoint};
use crate::config::Config;
use crate::error::bad_input;
use crate::policy_source::PolicySource;
use crate::policy_source::check_runtime_overrides;
use crate::run_dir::{RunDir, checkpoint_name};

/// Longest rollout `psc play` accepts, in seconds.
pub const MAX_SECONDS: f64 = 3600.0;
/// Most envs `psc play` rolls out at once.
pub const MAX_ENVS: u32 = 4096;

#[derive(Debug, clap::Args)]
pub struct PlayArgs {
    /// The policy to roll out.
    #[command(flatten)]
    pub source: PolicySource,
    /// Terrain type: a column index 0..T or a type name (e.g. pyramid_stairs: its first column).
    #[arg(long, value_name = "T", default_value = "0")]
    pub terrain_type: String,
    /// Terrain level 0..L.
    #[arg(long, value_name = "L", default_value_t = 0)]
    pub level: u32,
    /// The velocity command (vx m/s, vy m/s, wz rad/s in the base frame).
    #[arg(long, value_name = "VX,VY,WZ", default_value = "1,0,0", allow_hyphen_values = true)]
    pub command: String,
    /// Seconds to roll out (one video frame per control step).
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub seconds: f64,
    /// Number of envs rolled out side by side (all in the trajectory; the video shows env 0).
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub envs: u32,
    /// Render env 0 into this MP4.
    #[arg(long, value_name = "FILE.mp4")]
    pub video: Option<PathBuf>,
    /// Where the trajectory goes (default: beside the video, else RUN_DIR/play/iter_NNNNNN.npz).
    #[arg(long, value_name = "FILE.npz")]
    pub trajectory: Option<PathBuf>,
    /// Replace existing trajectory/video files.
    #[arg(long)]
    pub overwrite: bool,
    /// Override a runtime key (`runtime.*`), e.g. --set runtime.platform=cpu.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Everything `psc play` resolved and checked before anything runs.
#[derive(Debug, Clone)]
pub struct PlayJob {
    pub run: RunDir,
    pub cfg: Config,
    pub iteration: u64,
    pub checkpoint_dir: PathBuf,
    /// The terrain type as given: an index already range-checked, or a name Python resolves.
    pub terrain_type: Value,
    pub command: [f64; 3],
    pub trajectory: PathBuf,
    /// `RUN_DIR/play/` to create when the trajectory goes there by default.
    pub create_dir: Option<PathBuf>,
}

pub fn run(args: PlayArgs) -> anyhow::Result<ExitCode> {
    if BackendKind::from_env()? == BackendKind::Fake {
        return Err(bad_input(
            "psc play needs the JAX pipeline: the fake backend (PSC_BACKEND=fake) has no policy",
        ));
    }
    let job = prepare(&args)?;
    if let Some(dir) = &job.create_dir {
        std::fs::create_dir_all(dir)
            .map_err(|e| bad_input(format!("cannot create {}: {e}", dir.display())))?;
    }
    let summary = play_python(&job, &args)?;
    crate::logging::stdout_line(&format_summary(&job, &summary))?;
    Ok(ExitCode::SUCCESS)
}

/// Parse `vx,vy,wz` into three finite numbers.
pub fn parse_command(text: &str) -> anyhow::Result<[f64; 3]> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let values: Vec<f64> = parts.iter().filter_map(|p| p.parse::<f64>().ok()).collect();
    if parts.len() != 3 || values.len() != 3 || !values.iter().all(|v| v.is_finite()) {
        return Err(bad_input(format!(
            "--command `{text}`: expected three numbers vx,vy,wz (m/s, m/s, rad/s), e.g. 1,0,0"
        )));
    }
    Ok([values[0], values[1], values[2]])
}

fn has_extension(path: &Path, ext: &str) -> bool {
    path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

/// A file `psc play` will write: the right extension, an existing directory, and not already
/// there unless `--overwrite`.
fn check_target(
    path: &Path,
    ext: &str,
    flag: &str,
    overwrite: bool,
    dir_made: bool,
) -> anyhow::Result<()> {
    if !has_extension(path, ext) {
        return Err(bad_input(format!("{flag} {}: the file must end in .{ext}", path.display())));
    }
    if path.is_dir() {
        return Err(bad_input(format!("{flag} {} is a directory", path.display())));
    }
    if path.exists() && !overwrite {
        return Err(bad_input(format!(
            "{flag} {} already exists; pass --overwrite to replace it",
            path.display()
        )));
    }
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !dir_made && !parent.is_dir() {
        return Err(bad_input(format!(
            "{flag} {}: the directory {} does not exist",
            path.display(),
            parent.display()
        )));
    }
    Ok(())
}

/// Resolve and check the input (nothing is written).
pub fn prepare(args: &PlayArgs) -> anyhow::Result<PlayJob> {
    let (run, manifest) = args.source.open()?;
    check_runtime_overrides("play", &args.set)?;
    let cfg = crate::checkpoint::load_run_config(&run, &manifest, &args.set)?;
    let command = parse_command(&args.command)?;
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= MAX_SECONDS) {
        return Err(bad_input(format!(
            "--seconds {}: must lie in (0, {MAX_SECONDS}]",
            args.seconds
        )));
    }
    if args.envs < 1 || args.envs > MAX_ENVS {
        return Err(bad_input(format!("--envs {}: must lie in [1, {MAX_ENVS}]", args.envs)));
    }
    let t = &cfg.env.terrain;
    if args.level as usize >= t.num_levels {
        return Err(bad_input(format!(
            "--level {}: the run's terrain has levels 0..{} (env.terrain.num_levels = {})",
            args.level,
            t.num_levels.saturating_sub(1),
            t.num_levels
        )));
    }
    let terrain_type = match args.terrain_type.trim().parse::<i64>() {
        Ok(tau) if tau < 0 || tau as u64 >= t.num_types as u64 => {
            return Err(bad_input(format!(
                "--terrain-type {tau}: the run's terrain has types 0..{} (env.terrain.num_types = {})",
                t.num_types.saturating_sub(1),
                t.num_types
            )));
        }
        Ok(tau) => json!(tau),
        Err(_) => json!(args.terrain_type.trim()),
    };
    let (iteration, dir, ckpt, _) = resolve_checkpoint(&run, &manifest, args.source.checkpoint)?;
    check_checkpoint(&dir, iteration, &ckpt)?;

    let (trajectory, create_dir) = match (&args.trajectory, &args.video) {
        (Some(t), _) => (t.clone(), None),
        (None, Some(v)) => (v.with_extension("npz"), None),
        (None, None) if manifest.model => {
            return Err(bad_input(format!(
                "{} is a shipped model and its directory is never written: pass --trajectory \
                 FILE.npz and/or --video FILE.mp4",
                run.root().display()
            )));
        }
        (None, None) => {
            let dir = run.root().join("play");
            (dir.join(format!("{}.npz", checkpoint_name(iteration))), Some(dir))
        }
    };
    check_target(&trajectory, "npz", "--trajectory", args.overwrite, create_dir.is_some())?;
    if let Some(video) = &args.video {
        check_target(video, "mp4", "--video", args.overwrite, false)?;
        if std::path::absolute(video).ok() == std::path::absolute(&trajectory).ok() {
            return Err(bad_input("--video and --trajectory name the same file"));
        }
    }
    Ok(PlayJob {
        run,
        cfg,
        iteration,
        checkpoint_dir: dir,
        terrain_type,
        command,
        trajectory,
        create_dir,
    })
}

fn options(job: &PlayJob, args: &PlayArgs) -> Value {
    json!({
        "trajectory": job.trajectory.to_string_lossy(),
        "video": args.video.as_ref().map(|v| v.to_string_lossy().into_owned()),
        "terrain_type": job.terrain_type,
        "level": args.level,
        "command": job.command,
        "seconds": args.seconds,
        "envs": args.envs,
        "overwrite": args.overwrite,
        "label": format!(
            "{} {}",
            job.run.root().file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
            checkpoint_name(job.iteration)
        ),
    })
}

fn play_python(job: &PlayJob, args: &PlayArgs) -> anyhow::Result<Value> {
    use crate::backend::python_api::{PythonApi, Start};
    let how = if args.video.is_some() { Start::Rendering } else { Start::Plain };
    PythonApi::start(&job.cfg, args.source.venv(), how)?.play(
        &job.cfg,
        &job.checkpoint_dir,
        &options(job, args),
    )
}

/// What `psc play` prints: the cell, how the policy did, the files.
pub fn format_summary(job: &PlayJob, s: &Value) -> String {
    let f = |k: &str| s[k].as_f64().unwrap_or(f64::NAN);
    let mut out = format!(
        "played {} {} (iteration {}, {}): {} env(s) × {} control steps ({:.2} s) on {} (type {}) level \
         {}, command ({:.2}, {:.2}, {:.2})\n\
         mean planar speed {:.2} m/s, falls {}, mean safety cost {:.3}\n\
         wrote trajectory {}",
        job.run.root().display(),
        checkpoint_name(job.iteration),
        job.iteration,
        s["policy"].as_str().unwrap_or("teacher"),
        s["envs"],
        s["steps"],
        f("seconds"),
        s["terrain_type_name"].as_str().unwrap_or("?"),
        s["terrain_type"],
        s["level"],
        job.command[0],
        job.command[1],
        job.command[2],
        f("mean_speed"),
        s["falls"],
        f("mean_safety_cost"),
        job.trajectory.display(),
    );
    if let Some(v) = s.get("video").filter(|v| v.is_object()) {
        out.push_str(&format!(
            "\nwrote video {} ({} frames at {} fps, {}×{}, MUJOCO_GL={})",
            v["path"].as_str().unwrap_or("?"),
            v["frames"],
            v["fps"],
            v["width"],
            v["height"],
            v["gl"].as_str().unwrap_or("?")
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::fake::{FakeBackend, FakeOptions};
    use crate::error::{EXIT_BAD_INPUT, exit_code_for};
    use std::sync::atomic::AtomicBool;

    fn trained() -> (tempfile::TempDir, RunDir) {
        let tmp = tempfile::tempdir().expect("tmp");
        let cfg = Config::from_toml_str(
            "[run]\niterations = 2\ncheckpoint_every = 2\n[env]\nnum_envs = 4\n[env.terrain]\n\
             num_levels = 2\nnum_types = 3\nmax_init_level = 1\n[curriculum]\nevent_buffer_size = 4\n",
        )
        .expect("cfg");
        let run = RunDir::create(&tmp.path().join("run"), false).expect("run");
        let fb = FakeBackend::new(&cfg, FakeOptions::default()).expect("fake");
        let mut trainer =
            crate::runner::Trainer::start(run.clone(), cfg, Box::new(fb)).expect("trainer");
        trainer.run(&AtomicBool::new(false)).expect("train");
        (tmp, run)
    }

    fn args(run: &RunDir) -> PlayArgs {
        PlayArgs {
            source: PolicySource::run(run.root()),
            terrain_type: "0".into(),
            level: 0,
            command: "1,0,0".into(),
            seconds: 2.0,
            envs: 1,
            video: None,
            trajectory: None,
            overwrite: false,
            set: vec![],
        }
    }

    #[test]
    fn commands_parse() {
        assert_eq!(parse_command("1,0,0").expect("ok"), [1.0, 0.0, 0.0]);
        assert_eq!(parse_command(" -0.5, 0.25 ,1").expect("ok"), [-0.5, 0.25, 1.0]);
        for bad in ["1,0", "1,0,0,0", "a,b,c", "1,nan,0", "1,,0", "inf,0,0"] {
            let e = parse_command(bad).expect_err(bad);
            assert_eq!(exit_code_for(&e), EXIT_BAD_INPUT);
        }
    }

    #[test]
    fn defaults_and_targets() {
        let (tmp, run) = trained();
        let job = prepare(&args(&run)).expect("defaults");
        assert_eq!(job.trajectory, run.root().join("play/iter_000002.npz"));
        assert_eq!(job.create_dir, Some(run.root().join("play")));
        assert_eq!(job.terrain_type, json!(0));
        let mut a = args(&run);
        a.video = Some(tmp.path().join("walk.mp4"));
        a.terrain_type = "pyramid_stairs".into();
        let job = prepare(&a).expect("video");
        assert_eq!(job.trajectory, tmp.path().join("walk.npz"));
        assert_eq!(job.terrain_type, json!("pyramid_stairs"));
        assert!(job.create_dir.is_none());
    }

    #[test]
    fn bad_input_is_refused_before_anything_runs() {
        let (tmp, run) = trained();
        let msg = |a: PlayArgs| {
            let e = prepare(&a).expect_err("must fail");
            assert_eq!(exit_code_for(&e), EXIT_BAD_INPUT, "{e}");
            format!("{e}")
        };
        let with = |f: &dyn Fn(&mut PlayArgs)| {
            let mut a = args(&run);
            f(&mut a);
            a
        };
        assert!(msg(with(&|a| a.level = 2)).contains("levels 0..1"));
        assert!(msg(with(&|a| a.terrain_type = "3".into())).contains("types 0..2"));
        assert!(msg(with(&|a| a.terrain_type = "-1".into())).contains("types 0..2"));
        assert!(msg(with(&|a| a.seconds = 0.0)).contains("--seconds"));
        assert!(msg(with(&|a| a.seconds = f64::NAN)).contains("--seconds"));
        assert!(msg(with(&|a| a.envs = 0)).contains("--envs"));
        assert!(msg(with(&|a| a.command = "1,0".into())).contains("--command"));
        assert!(msg(with(&|a| a.set = vec!["seed=3".into()])).contains("only runtime.*"));
        assert!(msg(with(&|a| a.source.checkpoint = Some(1))).contains("no complete checkpoint"));
        let video = tmp.path().join("walk.mp4");
        assert!(msg(with(&|a| a.video = Some(tmp.path().join("walk.avi")))).contains(".mp4"));
        assert!(
            msg(with(&|a| a.video = Some(tmp.path().join("nodir/walk.mp4"))))
                .contains("does not exist")
        );
        std::fs::write(&video, b"old").expect("write");
        assert!(msg(with(&|a| a.video = Some(video.clone()))).contains("--overwrite"));
        let mut a = with(&|a| a.video = Some(video.clone()));
        a.overwrite = true;
        prepare(&a).expect("overwrite allowed");
        assert!(msg(with(&|a| a.trajectory = Some(tmp.path().join("t.json")))).contains(".npz"));
        assert_eq!(crate::files::read(&video).expect("read"), b"old");
        assert!(!run.root().join("play").exists());
    }

    #[test]
    fn shipped_model_needs_an_output_file() {
        let (_tmp, run) = trained();
        let mut m = run.read_manifest().expect("manifest");
        m.model = true;
        run.write_manifest(&m).expect("write");
        let e = prepare(&args(&run)).expect_err("model");
        assert!(format!("{e}").contains("never written"), "{e}");
    }
}
