"""The comparison cohort across short jobs (scripts/gpu_cohort.sh + scripts/cohort.py), rehearsed on CPU.

Each "job" is one call of the real driver with ``LOCAL=1`` on a fresh work dir (a lent machine keeps
nothing), a deadline of a few seconds, and its ``$OUT`` unpacked afterwards into the results dir
(committed state) and the carry dir (the next job's input), exactly as on the development machine.

1. Bookkeeping with the fake backend (``PSC_BACKEND=fake``, 150 ms per iteration): four runs that do
   not fit one job, each one's training longer than any job's leg (so some leg is always stopped in
   training, however loaded the machine); runs stopped at the deadline resume in the next job from the carried archive;
   every job returns before its deadline; the finished runs land in the results layout with the same
   curves and late-training allocation as an uninterrupted run; ``psc report`` over the results
   has the Table 1 comparison and the paired PSC − Baseline table (what a damaged or out-of-order
   return does: tests/test_cohort_checks.py).
2. One real tiny leg (quickstart, real JAX on CPU): train → evaluate → ``psc model`` → unpack →
   ``psc report`` with the per-type / per-command / off-tile tables and the all-runs figure.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from conftest import REPO, TIMING_FIELDS, run_psc

DRIVER = REPO / "scripts" / "gpu_cohort.sh"
COHORT = REPO / "scripts" / "cohort.py"


def write_spec(tmp: Path, methods: dict[str, str], seeds: list[int], overrides: dict, order: list[str]) -> Path:
    lines = ['name = "rehearsal"', f'base = "{REPO / "configs" / "quickstart.toml"}"',
             f"seeds = {seeds}", "eval = true", "", "[overrides]"]
    lines += [f'"{k}" = {json.dumps(v)}' for k, v in overrides.items()]
    for label, method in methods.items():
        lines += ["", f"[methods.{label}]", f'"curriculum.method" = "{method}"']
    spec = tmp / "rehearsal.toml"
    spec.write_text("\n".join(lines) + "\n")
    spec.with_suffix(".order").write_text("# test order\n" + "\n".join(order) + "\n")
    return spec


def job(psc: Path, tmp: Path, n: int, spec: Path, deadline: float, env: dict) -> tuple[dict, float]:
    """One job on a fresh machine, then the unpack step; returns (its cohort_status.json, wall s)."""
    out, work = tmp / f"job{n}", tmp / f"work{n}"
    full = dict(os.environ, LOCAL="1", PSC_BIN=str(psc), OUT=str(out), COHORT_WORK=str(work),
                SPEC=str(spec), DEADLINE=str(deadline), PSC_PROGRESS="plain", **env)
    t0 = time.monotonic()
    proc = subprocess.run(["bash", str(DRIVER), "--results", str(tmp / "results"), "--carry", str(tmp / "carry")],
                          env=full, capture_output=True, text=True, timeout=deadline + 120)
    wall = time.monotonic() - t0
    assert proc.returncode == 0, f"job {n}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    shutil.rmtree(work)  # the lent machine goes back
    unpack = subprocess.run([sys.executable, str(COHORT), "unpack", str(out), "--spec", str(spec),
                             "--results", str(tmp / "results"), "--carry", str(tmp / "carry")],
                            capture_output=True, text=True, timeout=120, env=dict(os.environ, PSC=str(psc)))
    assert unpack.returncode == 0, f"unpack {n}: {unpack.stdout}\n{unpack.stderr}"
    return json.loads((out / "cohort_status.json").read_text()), wall


def log_file(d: Path, name: str) -> Path:
    """`name.zst` where the unpack step had `zstd`, else the plain file (the report reads both)."""
    return d / f"{name}.zst" if shutil.which("zstd") else d / name


def curves(path: Path) -> list[dict]:
    text = subprocess.run(["zstd", "-dc", str(path)], capture_output=True, text=True, check=True).stdout \
        if path.suffix == ".zst" else path.read_text()
    return [json.loads(line) for line in text.splitlines()]


def test_fake_cohort_across_jobs(psc, tmp_path):
    iters = 40
    spec = write_spec(tmp_path, {"baseline": "baseline", "psc": "psc"}, [13, 19],
                      {"run.iterations": iters, "run.compact_checkpoints": True,
                       "run.checkpoint_every": 100000, "run.episode_log": False},
                      ["baseline/13", "psc/13", "psc/19", "baseline/19"])
    # 40 × 150 ms = 6 s of training, more than a leg's most (deadline − pack − grace = 5.5 s): every
    # run's first leg stops in training. At 100 ms a loaded machine could stop every leg in its
    # evaluation instead (seen 2026-12-21 under a load of 3), and the resume-in-training case went untested.
    env = {"PSC_BACKEND": "fake", "PSC_FAKE_SLEEP_MS": "150", "PACK_SECONDS": "0.5", "MIN_LEG": "0.5",
           "EVAL_SECONDS": "0.5", "GRACE": "2"}
    deadline = 8.0
    statuses = []
    for n in range(1, 17):
        status, wall = job(psc, tmp_path, n, spec, deadline, env)
        statuses.append(status)
        # Returned before the deadline (the status is written last; the wrapper's own start-up counts).
        assert status["seconds_since_job_start"] <= deadline, status
        assert wall <= deadline + 2.0, wall
        if not status["remaining"]:
            break
    assert not statuses[-1]["remaining"] and statuses[-1]["active"] is None, statuses[-1]
    assert len(statuses) >= 3, [s["legs"] for s in statuses]
    legs = [leg for s in statuses for leg in s["legs"]]
    # The order of the spec's .order file; runs stopped at a deadline resume in the next job.
    assert [leg["run"] for leg in legs if leg["from"]["state"] == "new"] == \
        ["baseline/13", "psc/13", "psc/19", "baseline/19"]
    # Stopped at a deadline: in training (checkpointed), or trained with its evaluation cut short.
    stopped = [leg for leg in legs if leg["stopped_at_deadline"] and leg["to"]["state"] != "done"]
    assert stopped and all(leg["to"]["state"] in ("started", "trained") and leg["to"]["iteration"] > 0
                           for leg in stopped)
    assert any(leg["to"]["state"] == "started" for leg in stopped)
    resumed = [leg for leg in legs if leg["from"]["state"] in ("started", "trained")]
    assert [(leg["run"], leg["from"]) for leg in resumed] == [(leg["run"], leg["to"]) for leg in stopped]
    stopped = [leg for leg in stopped if leg["to"]["state"] == "started"]
    assert not list((tmp_path / "carry" / "active").glob("*.tgz"))  # nothing left in progress
    # Each job followed the one unpacked before it (the carry's job sequence).
    assert [s["job"]["seq"] for s in statuses] == list(range(1, len(statuses) + 1))
    assert json.loads((tmp_path / "carry" / "state.json").read_text())["job"]["seq"] == len(statuses)

    results = tmp_path / "results"
    for label, seed in [("baseline", 13), ("psc", 13), ("psc", 19), ("baseline", 19)]:
        d = results / label / f"seed_{seed}"
        manifest = json.loads((d / "manifest.json").read_text())
        assert manifest["finished"] and manifest["iteration"] == iters
        summary = json.loads((d / "eval" / "summary.json").read_text())
        assert summary["backend"] == "fake" and summary["checkpoint"]["iteration"] == iters
        rows = curves(log_file(d, "metrics.jsonl"))
        assert [r["iteration"] for r in rows] == list(range(iters))  # continuous across the resumes
        assert "curriculum/graduated_envs" in rows[-1] and "wall_time" not in rows[-1]
        assert len(curves(log_file(d, "allocation.jsonl"))) == 4  # the last ⌈0.1 · 40⌉ iterations
        assert not (d / "checkpoints").exists()  # the fake backend has no parameters
        assert sum(p.stat().st_size for p in d.rglob("*") if p.is_file()) < 200_000

    # A run that crossed a job boundary has the curves and late allocation of an uninterrupted run.
    label, seed = stopped[0]["run"].split("/")
    ref = tmp_path / "reference"
    proc = run_psc(psc, "sweep", str(spec), "--out", str(ref), "--only-index",
                   str({"baseline/13": 0, "baseline/19": 1, "psc/13": 2, "psc/19": 3}[f"{label}/{seed}"]),
                   "--no-report", env={"PSC_BACKEND": "fake", "PSC_FAKE_SLEEP_MS": "0"}, check_code=None)
    assert proc.returncode == 0, proc.stderr
    ref_dir = ref / "rehearsal" / label / f"seed_{seed}"
    sys.path.insert(0, str(REPO / "scripts"))
    import cohort  # noqa: E402

    want = [cohort.curve_fields(r) for r in curves(ref_dir / "metrics.jsonl")]
    got = curves(log_file(results / label / f"seed_{seed}", "metrics.jsonl"))
    strip = lambda rs: [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in rs]  # noqa: E731
    assert strip(got) == strip(want)
    report_ref = tmp_path / "report_ref"
    run_psc(psc, "report", str(ref_dir), "--out", str(report_ref), env={"PSC_BACKEND": "fake"})

    report = tmp_path / "report"
    run_psc(psc, "report", str(results), "--out", str(report), env={"PSC_BACKEND": "fake"})
    md = (report / "report.md").read_text()
    assert "### Against the paper's Table 1" in md and "| 91.94 ± 1.56 |" in md and "94.56 ± 1.08" in md
    assert "(n=2)" in md and "### Paired differences PSC − Baseline" in md
    assert "| seed 13 | seed 19 | mean | s.d. | range | n |" in md
    alloc = json.loads((report / "figures_data.json").read_text())["allocation"][label][seed]
    alloc_ref = json.loads((report_ref / "figures_data.json").read_text())["allocation"][label][seed]
    assert alloc == alloc_ref
