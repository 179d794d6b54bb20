//! `psc sweep --slurm`: the cohort as a Slurm job array plus an aggregation job. Slurm is the
//! engine (queueing, requeue, accounting); we write scripts and submit them, nothing more.
//!
//! `<out>/<name>/slurm/array.sbatch` has one array task per unfinished run; task `i` runs
//! `psc sweep SPEC --out OUT --only-index i`, which trains or resumes run `i` and evaluates it.
//! `--signal=B:USR1@<s>` makes Slurm signal the batch shell `s` seconds before the time limit;
//! the shell passes the signal to `psc`, which has its child checkpoint and exit 130, and then the
//! task requeues itself (`scontrol requeue`) to continue from that checkpoint. SIGTERM (preemption,
//! `scontrol requeue`, `scancel`, node shutdown) is passed on too, so the run checkpoints, but the
//! task does not requeue itself: Slurm decides whether it comes back (`--requeue` allows it to),
//! and a task the user cancelled stays cancelled. `report.sbatch` runs `psc report` once every
//! array task has ended, successfully or not (`--dependency=afterany:<array job id>`): the report
//! lists the runs that are missing, and a re-submission retrains only those.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;

use crate::sweep::exec::{shell_quote, utc_now};
use crate::sweep::plan::SweepPlan;
use crate::sweep::spec::Override;

/// The scripts of one `--slurm` invocation.
#[derive(Debug, Clone, PartialEq)]
pub struct SlurmScripts {
    pub dir: PathBuf,
    pub array: Option<PathBuf>,
    pub report: PathBuf,
    pub submit: PathBuf,
}

/// `0,1,2,5,7,8` → `0-2,5,7-8` (Slurm's `--array` syntax).
pub fn array_ranges(indices: &[usize]) -> String {
    crate::sweep::devices::compress_ranges(indices)
}

/// The text of `array.sbatch` for the runs `pending` (indices into `plan.runs`).
pub fn array_script(plan: &SweepPlan, pending: &[usize], program: &Path, out: &Path) -> String {
    let s = &plan.spec.slurm;
    let slurm_dir = plan.sweep_dir.join("slurm");
    let mut t = String::new();
    t.push_str("#!/bin/bash\n");
    t.push_str(&format!(
        "# Written by `psc sweep --slurm` ({}): sweep {:?}, one array task per unfinished run.\n\
         # Task i trains (or resumes) and evaluates run i of the expansion; see plan.tsv beside\n\
         # this file for which run each index is.\n",
        utc_now(),
        plan.spec.name
    ));
    let mut array = array_ranges(pending);
    if s.max_parallel > 0 {
        array.push_str(&format!("%{}", s.max_parallel));
    }
    let mut lines = vec![
        format!("--job-name=psc-{}", plan.spec.name),
        format!("--array={array}"),
        "--ntasks=1".to_string(),
        format!("--cpus-per-task={}", s.cpus_per_task),
        format!("--time={}", s.time),
    ];
    if s.gpus_per_task > 0 {
        lines.push(format!("--gres=gpu:{}", s.gpus_per_task));
    }
    if let Some(p) = &s.partition {
        lines.push(format!("--partition={p}"));
    }
    if let Some(a) = &s.account {
        lines.push(format!("--account={a}"));
    }
    if let Some(m) = &s.mem {
        lines.push(format!("--mem={m}"));
    }
    lines.extend([
        format!("--signal=B:USR1@{}", s.signal_before_s),
        "--requeue".to_string(),
        "--open-mode=append".to_string(),
        format!("--output={}", slurm_dir.join("logs").join("%A_%a.out").display()),
    ]);
    lines.extend(s.extra.iter().cloned());
    for l in lines {
        t.push_str(&format!("#SBATCH {l}\n"));
    }
    t.push('\n');
    push_setup(&mut t, &s.setup);
    t.push_str("set -u\n");
    let mut cmd = vec![
        shell_quote(&program.display().to_string()),
        "sweep".into(),
        shell_quote(&plan.spec.path.display().to_string()),
        "--out".into(),
        shell_quote(&out.display().to_string()),
    ];
    for o in &plan.cli_overrides {
        cmd.push("--set".into());
        cmd.push(shell_quote(&Override::to_set_arg(o)));
    }
    if let Some(v) = &plan.venv {
        cmd.push("--venv".into());
        cmd.push(shell_quote(&v.display().to_string()));
    }
    cmd.push("--only-index".into());
    cmd.push("\"$SLURM_ARRAY_TASK_ID\"".into());
    t.push_str(&format!(
        r#"
# Slurm signals only this shell (B:), {before} s before the time limit, with USR1: pass it on to
# psc, whose run checkpoints and exits 130, then requeue this task so that it resumes from that
# checkpoint. SIGTERM (preemption, `scontrol requeue`, `scancel`) is passed on as well so the run
# checkpoints before Slurm's KillWait runs out, but whether the task comes back is Slurm's call.
requeue=0
trap 'requeue=1; kill -USR1 "$pid" 2>/dev/null' USR1
trap 'kill -TERM "$pid" 2>/dev/null' TERM
{cmd} &
pid=$!
while :; do
  wait "$pid"; rc=$?
  # A trapped signal cuts `wait` short (rc > 128) while psc is still checkpointing: wait again.
  if [ "$rc" -gt 128 ] && kill -0 "$pid" 2>/dev/null; then continue; fi
  break
done
if [ "$requeue" = 1 ] && [ "$rc" != 0 ]; then
  echo "psc stopped (exit $rc) before the time limit; requeueing ${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
  scontrol requeue "${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
  exit 0
fi
exit "$rc"
"#,
        before = s.signal_before_s,
        cmd = cmd.join(" ")
    ));
    t
}

/// The `[slurm] setup` lines, before `set -u`: module systems and venv activation scripts may
/// read variables that are unset in a batch job.
fn push_setup(t: &mut String, setup: &[String]) {
    for l in setup {
        t.push_str(l);
        t.push('\n');
    }
}

/// The text of `report.sbatch`: `psc report` over the cohort (and its `report_with` sweeps).
pub fn report_script(plan: &SweepPlan, program: &Path, report_dirs: &[PathBuf]) -> String {
    let s = &plan.spec.slurm;
    let slurm_dir = plan.sweep_dir.join("slurm");
    let mut t = String::from("#!/bin/bash\n");
    t.push_str(&format!(
        "# Written by `psc sweep --slurm` ({}): tables and figures of sweep {:?} once every task\n\
         # of its array has ended (submitted with --dependency=afterany:<array job id>); runs\n\
         # that failed are listed as missing.\n",
        utc_now(),
        plan.spec.name
    ));
    let mut lines = vec![
        format!("--job-name=psc-{}-report", plan.spec.name),
        "--ntasks=1".to_string(),
        "--cpus-per-task=2".to_string(),
        "--time=01:00:00".to_string(),
        format!("--output={}", slurm_dir.join("logs").join("report_%j.out").display()),
    ];
    if let Some(p) = &s.partition {
        lines.push(format!("--partition={p}"));
    }
    if let Some(a) = &s.account {
        lines.push(format!("--account={a}"));
    }
    for l in lines {
        t.push_str(&format!("#SBATCH {l}\n"));
    }
    t.push('\n');
    push_setup(&mut t, &s.setup);
    t.push_str("set -eu\n");
    let mut cmd = vec![shell_quote(&program.display().to_string()), "report".to_string()];
    cmd.extend(report_dirs.iter().map(|d| shell_quote(&d.display().to_string())));
    cmd.push("--out".into());
    cmd.push(shell_quote(&plan.sweep_dir.join("report").display().to_string()));
    t.push_str(&cmd.join(" "));
    t.push('\n');
    t
}

/// Write the scripts (and `plan.tsv`, `submit.sh`) under `<sweep dir>/slurm/`.
pub fn write_scripts(
    plan: &SweepPlan,
    pending: &[usize],
    program: &Path,
    out: &Path,
    report_dirs: &[PathBuf],
) -> anyhow::Result<SlurmScripts> {
    let dir = plan.sweep_dir.join("slurm");
    std::fs::create_dir_all(dir.join("logs"))
        .with_context(|| format!("cannot create {}", dir.display()))?;
    let mut tsv = String::from("index\tlabel\tseed\trun_dir\n");
    for r in &plan.runs {
        tsv.push_str(&format!("{}\t{}\t{}\t{}\n", r.index, r.label, r.seed, r.run_dir.display()));
    }
    write_file(&dir.join("plan.tsv"), &tsv, false)?;
    let array = if pending.is_empty() {
        let _ = std::fs::remove_file(dir.join("array.sbatch"));
        None
    } else {
        let p = dir.join("array.sbatch");
        write_file(&p, &array_script(plan, pending, program, out), true)?;
        Some(p)
    };
    let report = dir.join("report.sbatch");
    write_file(&report, &report_script(plan, program, report_dirs), true)?;
    let submit = dir.join("submit.sh");
    write_file(&submit, &submit_script(array.as_deref(), &report), true)?;
    Ok(SlurmScripts { dir, array, report, submit })
}

/// What `submit.sh` does (and what [`submit`] does when `sbatch` is here).
fn submit_script(array: Option<&Path>, report: &Path) -> String {
    let report = shell_quote(&report.display().to_string());
    match array {
        Some(a) => format!(
            "#!/bin/bash\n# Submit the run array, then the report job that waits for it.\nset -eu\n\
             jid=$(sbatch --parsable {})\njid=${{jid%%;*}}\n\
             echo \"array job $jid\"\n\
             sbatch --parsable --dependency=afterany:$jid {report}\n",
            shell_quote(&a.display().to_string())
        ),
        None => {
            format!(
                "#!/bin/bash\n# Every run is finished: only the report job.\nset -eu\nsbatch --parsable {report}\n"
            )
        }
    }
}

fn write_file(p: &Path, text: &str, executable: bool) -> anyhow::Result<()> {
    std::fs::write(p, text).with_context(|| format!("cannot write {}", p.display()))?;
    if executable {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o755))?;
    }
    Ok(())
}

/// Whether `sbatch` is on `PATH`.
pub fn sbatch_available() -> bool {
    std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|d| d.join("sbatch").is_file()))
}

/// Job ids of a submission.
#[derive(Debug, Clone, PartialEq)]
pub struct Submitted {
    pub array_job: Option<String>,
    pub report_job: String,
}

/// Submit with `sbatch --parsable`: the array first, then the report job, which starts once every
/// array task has ended (`afterany`: failed runs are listed as missing in the report).
pub fn submit(scripts: &SlurmScripts) -> anyhow::Result<Submitted> {
    let array_job = match &scripts.array {
        Some(a) => Some(sbatch(&[a.display().to_string()])?),
        None => None,
    };
    let mut args = Vec::new();
    if let Some(id) = &array_job {
        args.push(format!("--dependency=afterany:{id}"));
    }
    args.push(scripts.report.display().to_string());
    let report_job = sbatch(&args)?;
    Ok(Submitted { array_job, report_job })
}

/// `sbatch --parsable ARGS` → the job id (`--parsable` prints `id` or `id;cluster`).
fn sbatch(args: &[String]) -> anyhow::Result<String> {
    let out = Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .output()
        .context("cannot run sbatch")?;
    if !out.status.success() {
        anyhow::bail!(
            "sbatch {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or("").trim().to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit() || c == '_') {
        anyhow::bail!("sbatch printed {:?}, not a job id", text.trim());
    }
    Ok(id)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::sweep::plan::expand;
    use crate::sweep::spec::SweepSpec;

    fn plan(d: &Path) -> SweepPlan {
        std::fs::write(d.join("base.toml"), "seed = 1\n[run]\niterations = 10\n").unwrap();
        let spec = SweepSpec::parse(
            "name = \"main\"\nbase = \"base.toml\"\nseeds = [13, 19]\n\
             [methods.lp]\n\"curriculum.method\" = \"lp\"\n\
             [methods.psc]\n\"curriculum.method\" = \"psc\"\n\
             [slurm]\ntime = \"04:00:00\"\npartition = \"gpu\"\nmax_parallel = 2\n\
             setup = [\"module load cuda\"]\nextra = [\"--qos=normal\"]\n",
            &d.join("spec.toml"),
        )
        .unwrap();
        expand(&spec, &d.join("out"), &[Override::parse_cli("run.iterations=5").unwrap()]).unwrap()
    }

    #[test]
    fn array_script_has_the_directives_and_the_signal_relay() {
        let d = tempfile::tempdir().unwrap();
        let p = plan(d.path());
        let out = d.path().join("out");
        let s = array_script(&p, &[0, 1, 3], Path::new("/opt/psc/bin/psc"), &out);
        for needle in [
            "#SBATCH --job-name=psc-main\n",
            "#SBATCH --array=0-1,3%2\n",
            "#SBATCH --time=04:00:00\n",
            "#SBATCH --gres=gpu:1\n",
            "#SBATCH --partition=gpu\n",
            "#SBATCH --signal=B:USR1@120\n",
            "#SBATCH --requeue\n",
            "#SBATCH --qos=normal\n",
            "module load cuda\n",
            "trap 'requeue=1; kill -USR1 \"$pid\" 2>/dev/null' USR1\n",
            "trap 'kill -TERM \"$pid\" 2>/dev/null' TERM\n",
            "scontrol requeue \"${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}\"",
        ] {
            assert!(s.contains(needle), "missing {needle:?} in\n{s}");
        }
        let expected_cmd = format!(
            "/opt/psc/bin/psc sweep {} --out {} --set run.iterations=5 --only-index \"$SLURM_ARRAY_TASK_ID\" &\n",
            d.path().join("spec.toml").display(),
            out.display()
        );
        assert!(s.contains(&expected_cmd), "{s}");
        // #SBATCH lines must come before the first command, or sbatch ignores them.
        let first_cmd = s.find("\nmodule load cuda\nset -u\n").unwrap();
        assert!(s.rfind("#SBATCH").unwrap() < first_cmd);
    }

    #[test]
    fn report_script_and_submit_script() {
        let d = tempfile::tempdir().unwrap();
        let p = plan(d.path());
        let dirs = vec![p.sweep_dir.clone(), d.path().join("out/other")];
        let s = report_script(&p, Path::new("/x/psc"), &dirs);
        let expected = format!(
            "/x/psc report {} {} --out {}\n",
            p.sweep_dir.display(),
            d.path().join("out/other").display(),
            p.sweep_dir.join("report").display()
        );
        assert!(s.ends_with(&expected), "{s}");
        let scripts =
            write_scripts(&p, &[0, 2], Path::new("/x/psc"), &d.path().join("out"), &dirs).unwrap();
        let submit = crate::files::read_to_string(&scripts.submit).unwrap();
        assert!(submit.contains("sbatch --parsable --dependency=afterany:$jid"), "{submit}");
        let tsv = crate::files::read_to_string(scripts.dir.join("plan.tsv")).unwrap();
        assert_eq!(tsv.lines().count(), 5);
        assert!(tsv.contains("3\tpsc\t19\t"));
        assert_eq!(array_ranges(&[0, 1, 2, 5, 7, 8]), "0-2,5,7-8");
    }
}
