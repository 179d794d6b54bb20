"""`psc sweep --slurm` on a real Slurm: a single-node cluster (cluster.sh beside this file) started
for this module and stopped at its end, the real `psc` binary, the fake backend.

One sweep of four runs (a, b × seeds 13, 19) goes through everything a cluster does to it:
- every array task trains and evaluates its run, and the report job writes the report;
- task 1 is preempted with `scontrol requeue` (SIGTERM to the job): psc checkpoints and exits,
  Slurm requeues the task, and the resumed run's metrics equal an uninterrupted run's;
- task 2 gets the pre-timeout signal by hand (`scancel --signal=USR1 --batch`): psc checkpoints and
  the batch script requeues the task itself; its metrics too equal an uninterrupted run's;
- task 3 turns NaN (`PSC_FAKE_NAN_AT`, set by a `[slurm] setup` line while a flag file exists):
  it fails alone, the report job still runs and lists the run as missing, and a re-submission
  (through the `bash …/submit.sh` that psc prints where sbatch is absent) trains only that run;
  cancelled with `scancel`, that task checkpoints and stays cancelled, and the next re-submission
  finishes the run;
- `sacct` shows the array tasks, the requeued attempts, the failure and the report job's
  dependency on the array.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from conftest import read_jsonl, run_psc, without_timing

CLUSTER = Path(__file__).resolve().with_name("cluster.sh")

CONFIG = """\
seed = 7
[run]
iterations = 6
checkpoint_every = 2
[runtime]
platform = "cpu"
[env]
num_envs = 8
[env.terrain]
num_levels = 3
num_types = 2
max_init_level = 1
[curriculum]
event_buffer_size = 4
[eval]
num_envs = 12
"""

ITERATIONS = 40
NAN_AT = 7

SPEC = """\
name = "s"
base = "cfg.toml"
seeds = [13, 19]
[overrides]
"run.iterations" = {iterations}
"run.checkpoint_every" = 5
[methods.a]
"curriculum.method" = "lp"
[methods.b]
"curriculum.method" = "psc"
[slurm]
time = "00:10:00"
gpus_per_task = 0
cpus_per_task = 1
setup = ['f={flags}/nan_at.${{SLURM_ARRAY_TASK_ID:-}}; if [ -e "$f" ]; then export PSC_FAKE_NAN_AT=$(cat "$f"); fi']
"""


def wait_until(what: str, limit: float, check):
    end = time.monotonic() + limit
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {limit} s waiting for {what}")
        time.sleep(0.2)


class Cluster:
    def __init__(self, root: Path):
        self.root = root
        self.env = dict(os.environ)
        self.env["SLURM_CONF"] = str(root / "slurm.conf")

    def run(self, *args: str, env: dict | None = None, check: bool = True) -> str:
        proc = subprocess.run(list(args), env=env or self.env, capture_output=True, text=True,
                              timeout=60)
        if check:
            assert proc.returncode == 0, f"{args} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
        return proc.stdout

    def queued(self, *jobs: str) -> list[str]:
        out = self.run("squeue", "-h", "-o", "%i %T", "-j", ",".join(jobs), check=False)
        return [line for line in out.splitlines() if line.strip()]

    def state(self, task: str) -> str:
        out = self.run("squeue", "-h", "-o", "%T", "-j", task, check=False).strip()
        return out.splitlines()[0] if out else ""

    def wait_idle(self, *jobs: str, limit: float = 90):
        wait_until(f"jobs {jobs} to end", limit, lambda: not self.queued(*jobs))

    def sacct(self, *jobs: str) -> list[dict]:
        fields = ["JobID", "State", "ExitCode", "Eligible", "Start", "End", "SubmitLine"]
        out = self.run("sacct", "-a", "--duplicates", "-X", "-n", "-P", "--format=" + ",".join(fields),
                       "-j", ",".join(jobs))
        return [dict(zip(fields, line.split("|", len(fields) - 1))) for line in out.splitlines()]


def daemon_pids(root: Path) -> dict[str, int]:
    found = {}
    for name in ("munge/munged.pid", "mariadbd.pid", "slurmdbd.pid", "slurmctld.pid", "slurmd.pid"):
        try:
            found[name] = int((root / name).read_text().strip())
        except (OSError, ValueError):
            pass
    return found


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture(scope="module")
def cluster():
    # Not under pytest's tmp dir: munged wants every directory above its socket open to all.
    root = Path(tempfile.mkdtemp(prefix="psc-slurm-"))
    root.chmod(0o755)
    started = subprocess.run(["bash", str(CLUSTER), "start", str(root)], capture_output=True,
                             text=True, timeout=120)
    try:
        assert started.returncode == 0, (
            f"cluster.sh start failed ({started.returncode}):\n{started.stderr}\n" + logs(root))
        yield Cluster(root)
    finally:
        pids = daemon_pids(root)
        stopped = subprocess.run(["bash", str(CLUSTER), "stop", str(root)], capture_output=True,
                                 text=True, timeout=120)
        left = {n: p for n, p in pids.items() if alive(p)}
        # Daemons, step daemons, batch shells and psc all carry the cluster's SLURM_CONF.
        strays = processes_with_env(f"SLURM_CONF={root}/slurm.conf")
        shutil.rmtree(root, ignore_errors=True)
        assert stopped.returncode == 0, stopped.stderr
        assert not left, f"daemons still running after cluster.sh stop: {left}"
        assert not strays, f"processes of the cluster still running: {strays}"


def processes_with_env(entry: str) -> list[str]:
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            if entry.encode() in (proc / "environ").read_bytes().split(b"\0"):
                cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
                found.append(f"{proc.name} {cmdline}")
        except OSError:
            pass
    return found


def logs(root: Path) -> str:
    text = []
    for p in sorted((root / "log").glob("*.log")):
        text.append(f"--- {p.name}\n" + "\n".join(p.read_text(errors="replace").splitlines()[-15:]))
    return "\n".join(text)


def manifest_iteration(run: Path) -> int:
    try:
        return int(json.loads((run / "manifest.json").read_text())["iteration"])
    except (OSError, ValueError, KeyError):
        return 0


def train_command(run: Path) -> list[str]:
    """The `psc train …` command line the sweep logged for this run."""
    for line in (run / "log.txt").read_text().splitlines():
        if line.startswith("=== command: ") and " train " in line:
            return shlex.split(line[len("=== command: "):])
    raise AssertionError(f"no train command in {run / 'log.txt'}")


def reference_metrics(psc: Path, run: Path, out: Path) -> list[dict]:
    """The same run trained in one go, outside Slurm."""
    cmd = train_command(run)
    cmd[cmd.index("--out") + 1] = str(out)
    run_psc(psc, *cmd[1:], env={"PSC_BACKEND": "fake", "PSC_FAKE_SLEEP_MS": "0"})
    return read_jsonl(out / "metrics.jsonl")


def test_sweep_on_a_real_slurm(cluster, psc, tmp_path):
    work = tmp_path / "sweep"
    flags = tmp_path / "flags"
    work.mkdir()
    flags.mkdir()
    (work / "cfg.toml").write_text(CONFIG)
    (work / "spec.toml").write_text(SPEC.format(iterations=ITERATIONS, flags=flags))
    (flags / "nan_at.3").write_text(f"{NAN_AT}\n")
    out = work / "out"
    env = dict(cluster.env)
    env.update({"PSC_BACKEND": "fake", "PSC_FAKE_SLEEP_MS": "150", "PSC_PROGRESS": "plain"})
    for var in ("PSC_FAKE_NAN_AT", "CUDA_VISIBLE_DEVICES"):
        env.pop(var, None)

    # Submission: sbatch is on PATH, so psc submits the array and the report job itself.
    proc = subprocess.run([str(psc), "sweep", "spec.toml", "--out", "out", "--slurm"], cwd=work,
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    array = re.search(r"submitted array job (\d+) \(4 tasks\)", proc.stdout)
    report = re.search(r"submitted report job (\d+)", proc.stdout)
    assert array and report, proc.stdout
    array, report = array.group(1), report.group(1)
    plan = (out / "s/slurm/plan.tsv").read_text().splitlines()[1:]
    runs = {int(i): Path(d) for i, _, _, d in (line.split("\t") for line in plan)}
    assert [(line.split("\t")[1], line.split("\t")[2]) for line in plan] == [
        ("a", "13"), ("a", "19"), ("b", "13"), ("b", "19")]

    # Preemption: requeue task 1 once it has a checkpoint (Slurm sends SIGTERM to the job).
    wait_until("task 1 to checkpoint", 60, lambda: manifest_iteration(runs[1]) >= 5
               and cluster.state(f"{array}_1") == "RUNNING")
    cluster.run("scontrol", "requeue", f"{array}_1")
    # The pre-timeout signal, by hand: USR1 to task 2's batch shell.
    wait_until("task 2 to checkpoint", 60, lambda: manifest_iteration(runs[2]) >= 5
               and cluster.state(f"{array}_2") == "RUNNING")
    cluster.run("scancel", "--signal=USR1", "--batch", f"{array}_2")
    cluster.wait_idle(array, report)

    # 1. Tasks 0-2 trained and evaluated their runs; the report job wrote the report.
    for i in (0, 1, 2):
        assert manifest_iteration(runs[i]) == ITERATIONS, (runs[i] / "log.txt").read_text()
        assert (runs[i] / "eval/summary.json").is_file()
    report_md = out / "s/report/report.md"
    assert report_md.is_file(), logs(cluster.root)
    assert (out / f"s/slurm/logs/report_{report}.out").is_file()

    # 2. The interrupted runs stopped early with a checkpoint, resumed, and reproduce an
    # uninterrupted run bitwise apart from timing.
    for i in (1, 2):
        log = (runs[i] / "log.txt").read_text()
        assert "=== train finished: exit code 130" in log, log
        assert log.count("| step resume |") == 1, log
        got = without_timing(read_jsonl(runs[i] / "metrics.jsonl"))
        ref = without_timing(reference_metrics(psc, runs[i], tmp_path / f"ref_{i}"))
        assert len(got) == ITERATIONS
        assert got == ref
    task2_out = (out / f"s/slurm/logs/{array}_2.out").read_text()
    assert f"requeueing {array}_2" in task2_out, task2_out

    # 3. Task 3 failed alone, and the report lists its run as missing.
    assert not (runs[3] / "eval/summary.json").exists()
    assert "exited with code 1" in (out / f"s/slurm/logs/{array}_3.out").read_text()
    report_text = report_md.read_text()
    assert re.search(r"MISSING: b seed 19", report_text), report_text
    assert not re.search(r"MISSING: (a|b) seed 13|MISSING: a seed 19", report_text), report_text

    # 4. sacct: the four array tasks, a requeued attempt of tasks 1 and 2, task 3 failed, and the
    # report job submitted after the array with afterany, eligible only once every task ended.
    def accounted():
        rows = cluster.sacct(array, report)
        states = [(r["JobID"], r["State"]) for r in rows]
        return rows if sorted(states) == sorted([
            (f"{array}_0", "COMPLETED"),
            (f"{array}_1", "REQUEUED"), (f"{array}_1", "COMPLETED"),
            (f"{array}_2", "REQUEUED"), (f"{array}_2", "COMPLETED"),
            (f"{array}_3", "FAILED"),
            (report, "COMPLETED"),
        ]) else None

    try:
        rows = wait_until("the accounting records", 30, accounted)
    except AssertionError:
        raise AssertionError(f"sacct shows {cluster.sacct(array, report)}") from None
    failed = next(r for r in rows if r["JobID"] == f"{array}_3")
    assert failed["ExitCode"] == "1:0", failed
    rep = next(r for r in rows if r["JobID"] == report)
    assert f"--dependency=afterany:{array}" in rep["SubmitLine"], rep
    last_end = max(r["End"] for r in rows if r["JobID"].startswith(f"{array}_"))
    assert rep["Eligible"] >= last_end, rows

    # Re-submission where sbatch is absent: psc writes the scripts and prints the command.
    (flags / "nan_at.3").unlink()
    before = {i: (runs[i] / "manifest.json").stat().st_mtime_ns for i in (0, 1, 2)}
    no_slurm = dict(env, PATH=str(tmp_path / "no-bin"))

    def resubmit() -> tuple[str, str]:
        proc = subprocess.run([str(psc), "sweep", "spec.toml", "--out", "out", "--slurm"],
                              cwd=work, env=no_slurm, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert "1 of 4 runs to do" in proc.stdout, proc.stdout
        printed = re.search(r"^\s+(bash \S+/submit\.sh)$", proc.stdout, re.M)
        assert printed, proc.stdout
        assert "#SBATCH --array=3\n" in (out / "s/slurm/array.sbatch").read_text()
        submitted = subprocess.run(printed.group(1), shell=True, cwd=work, env=env,
                                   capture_output=True, text=True, timeout=60)
        assert submitted.returncode == 0, submitted.stderr
        ids = re.fullmatch(r"array job (\d+)\n(\d+)\n", submitted.stdout)
        assert ids, submitted.stdout
        return ids.group(1), ids.group(2)

    # The user cancels the resumed task: the run checkpoints, and the task stays cancelled.
    array_c, report_c = resubmit()
    started_at = manifest_iteration(runs[3])
    wait_until("task 3 to resume and checkpoint", 60, lambda: manifest_iteration(runs[3])
               >= started_at + 5 and cluster.state(f"{array_c}_3") == "RUNNING")
    cluster.run("scancel", f"{array_c}_3")
    cluster.wait_idle(array_c, report_c)
    assert "=== resume finished: exit code 130" in (runs[3] / "log.txt").read_text()
    assert manifest_iteration(runs[3]) < ITERATIONS
    try:
        wait_until("the cancelled task's accounting record", 30, lambda: [
            (r["JobID"], r["State"].split()[0]) for r in cluster.sacct(array_c)
        ] == [(f"{array_c}_3", "CANCELLED")])
    except AssertionError:
        raise AssertionError(f"sacct shows {cluster.sacct(array_c)}") from None
    assert re.search(r"MISSING: b seed 19", report_md.read_text())

    # Submitted again, the run resumes from that checkpoint and finishes; nothing else is touched.
    array2, report2 = resubmit()
    cluster.wait_idle(array2, report2)

    assert manifest_iteration(runs[3]) == ITERATIONS, (runs[3] / "log.txt").read_text()
    assert (runs[3] / "eval/summary.json").is_file()
    assert {i: (runs[i] / "manifest.json").stat().st_mtime_ns for i in (0, 1, 2)} == before
    assert "MISSING" not in report_md.read_text()
    def resubmission_accounted():
        rows = cluster.sacct(array2, report2)
        states = sorted((r["JobID"], r["State"]) for r in rows)
        return rows if states == sorted([(f"{array2}_3", "COMPLETED"), (report2, "COMPLETED")]) else None

    try:
        wait_until("the re-submission's accounting records", 30, resubmission_accounted)
    except AssertionError:
        raise AssertionError(f"sacct shows {cluster.sacct(array2, report2)}") from None
