"""What scripts/cohort.py and scripts/gpu_long_run.sh check before they replace a carried run (issue 46).

Every case of issue 46 with the real driver and the fake backend (``PSC_BACKEND=fake``): two jobs
are run once per module (job 1: Baseline seed 13 stopped in training; job 2: it finished and PSC
seed 13 stopped in training), and each test unpacks a damaged, repeated, reordered or foreign copy of
what they returned into a copy of the state after job 1. A refused unpack is exit 2 with one
``cohort:`` line and leaves the results and carry dirs byte for byte as they were. Last, a seeded
random walk of jobs, deadlines, file limits, warm machines, damage and unpack orders checks that no
finished run is lost, no run moves backwards and no archive is carried that does not open.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

from conftest import REPO

COHORT = REPO / "scripts" / "cohort.py"
# One xdist worker runs the module: its tests share the two jobs of the `jobs` fixture.
pytestmark = pytest.mark.xdist_group("cohort_checks")
sys.path.insert(0, str(REPO / "scripts"))
import cohort  # noqa: E402

FAST = {"PSC_BACKEND": "fake", "PACK_SECONDS": "0.2", "MIN_LEG": "0.3", "EVAL_SECONDS": "0.3", "GRACE": "1"}


def write_spec(tmp: Path, iterations: dict[str, int], seeds: list[int]) -> Path:
    lines = ['name = "rehearsal"', f'base = "{REPO / "configs" / "quickstart.toml"}"', f"seeds = {seeds}",
             "eval = true", "", "[overrides]", '"run.compact_checkpoints" = true',
             '"run.checkpoint_every" = 100000', '"run.episode_log" = false']
    for label, its in iterations.items():
        lines += ["", f"[methods.{label}]", f'"curriculum.method" = "{label}"', f'"run.iterations" = {its}']
    spec = tmp / "rehearsal.toml"
    spec.write_text("\n".join(lines) + "\n")
    spec.with_suffix(".order").write_text("\n".join(f"{label}/{s}" for label in iterations for s in seeds) + "\n")
    return spec


def drive(psc: Path, spec: Path, state: Path, out: Path, work: Path, deadline: float, env: dict | None = None,
          *args: str) -> subprocess.CompletedProcess:
    """One job: the real driver on `work` (a fresh dir: a new machine; an old one: a warm machine),
    reading the carry and results dirs of `state` as the lent machine gets them (a copy)."""
    full = dict(os.environ, PSC=str(psc), OUT=str(out), COHORT_WORK=str(work), DEADLINE=str(deadline),
                PSC_PROGRESS="plain", **{**FAST, **(env or {})})
    return subprocess.run([sys.executable, str(COHORT), "drive", "--spec", str(spec), "--results",
                           str(state / "results"), "--carry", str(state / "carry"), *args],
                          env=full, capture_output=True, text=True, timeout=deadline + 60)


def cohort_cmd(psc: Path, *args: str, state: Path | None = None, spec: Path | None = None) -> subprocess.CompletedProcess:
    where = ["--results", str(state / "results"), "--carry", str(state / "carry")] if state else []
    return subprocess.run([sys.executable, str(COHORT), *args, *(["--spec", str(spec)] if spec else []), *where],
                          env=dict(os.environ, PSC=str(psc)), capture_output=True, text=True, timeout=120)


def unpack(psc: Path, spec: Path, state: Path, files: Path) -> subprocess.CompletedProcess:
    return cohort_cmd(psc, "unpack", str(files), state=state, spec=spec)


def snapshot(*dirs: Path) -> dict[str, str]:
    """Every file under `dirs` (path → sha256): what a refused command must leave as it was."""
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest()
            for d in dirs if d.exists() for p in sorted(d.rglob("*")) if p.is_file()}


def refused(proc: subprocess.CompletedProcess, *words: str) -> None:
    """Exit 2 with one `cohort:` line on stderr naming `words`, no traceback."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cohort: "), proc.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.fixture(scope="module")
def jobs(psc, tmp_path_factory):
    """Two real jobs, unpacked in turn: {spec, after1 (state after job 1), job1, job2 (returned dirs)}."""
    tmp = tmp_path_factory.mktemp("cohort_jobs")
    spec = write_spec(tmp, {"baseline": 30, "psc": 400}, [13])
    state = tmp / "state"
    (state / "carry").mkdir(parents=True)
    sleep = {"PSC_FAKE_SLEEP_MS": "100"}
    # Job 1: Baseline's 30 iterations × 100 ms do not fit a 2.5 s leg: stopped in training.
    p1 = drive(psc, spec, state, tmp / "job1", tmp / "work1", 4.0, sleep)
    assert p1.returncode == 0, p1.stdout + p1.stderr
    s1 = json.loads((tmp / "job1" / "cohort_status.json").read_text())
    assert s1["active"] and s1["active"]["run"] == "baseline/13" and not s1["done"], s1
    assert unpack(psc, spec, state, tmp / "job1").returncode == 0
    after1 = tmp / "after1"
    shutil.copytree(state, after1)
    # Job 2: Baseline finishes (≈ 2 s more), PSC seed 13 (400 iterations) is stopped in training.
    p2 = drive(psc, spec, state, tmp / "job2", tmp / "work2", 7.0, sleep)
    assert p2.returncode == 0, p2.stdout + p2.stderr
    s2 = json.loads((tmp / "job2" / "cohort_status.json").read_text())
    assert [d["run"] for d in s2["done"]] == ["baseline/13"] and s2["active"]["run"] == "psc/13", s2
    return {"spec": spec, "after1": after1, "job1": tmp / "job1", "job2": tmp / "job2", "tmp": tmp}


@pytest.fixture
def world(jobs, tmp_path):
    """This test's copy of the state after job 1 and of both jobs' returned files."""
    state = Path(shutil.copytree(jobs["after1"], tmp_path / "state"))
    j1 = Path(shutil.copytree(jobs["job1"], tmp_path / "job1"))
    j2 = Path(shutil.copytree(jobs["job2"], tmp_path / "job2"))
    return {"spec": jobs["spec"], "state": state, "job1": j1, "job2": j2, "tmp": tmp_path,
            "dirs": (state / "results", state / "carry")}


def edit_status(files: Path, change) -> None:
    path = files / "cohort_status.json"
    s = json.loads(path.read_text())
    s = change(s) or s
    path.write_text(json.dumps(s))


def test_job_two_unpacks_and_the_carry_moves_on(psc, world):
    state, spec = world["state"], world["spec"]
    proc = unpack(psc, spec, state, world["job2"])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (state / "results" / "baseline" / "seed_13" / "eval" / "summary.json").is_file()
    active = state / "carry" / "active"
    assert sorted(p.name for p in active.iterdir()) == ["psc__seed_13.tgz", "psc__seed_13.tgz.sha256"]
    assert json.loads((state / "carry" / "state.json").read_text())["job"]["seq"] == 2
    assert cohort_cmd(psc, "seal", "--check", str(active / "psc__seed_13.tgz")).returncode == 0


def test_an_interrupted_unpack_leaves_the_old_carry_to_restore(psc, world):
    """Killed after moving the old carry aside: the next unpack puts it back before anything else."""
    state, spec = world["state"], world["spec"]
    active = state / "carry" / "active"
    for name in ("baseline__seed_13.tgz", "baseline__seed_13.tgz.sha256"):
        os.replace(active / name, active / f".old_{name}")
    refused(unpack(psc, spec, state, world["job1"]), "the same job again")
    assert (active / "baseline__seed_13.tgz").is_file() and not list(active.glob(".old_*"))
    assert cohort_cmd(psc, "seal", "--check", str(active / "baseline__seed_13.tgz")).returncode == 0


def test_an_older_job_or_the_same_job_again_is_refused(psc, world):
    state, spec = world["state"], world["spec"]
    before = snapshot(*world["dirs"])
    refused(unpack(psc, spec, state, world["job1"]), "job 1 is not newer than job 1", "the same job again")
    assert snapshot(*world["dirs"]) == before
    assert unpack(psc, spec, state, world["job2"]).returncode == 0
    after = snapshot(*world["dirs"])
    refused(unpack(psc, spec, state, world["job1"]), "job 1 is not newer than job 2", "older job")
    refused(unpack(psc, spec, state, world["job2"]), "job 2 is not newer than job 2", "the same job again")
    assert snapshot(*world["dirs"]) == after


@pytest.mark.parametrize("case", ["not json", "a list", "path", "foreign run", "no parts", "parts swapped",
                                  "part dropped from list", "part file missing", "done file missing",
                                  "joined sha256", "other format", "other sets"])
def test_a_bad_status_changes_nothing(psc, world, case):
    state, spec, files = world["state"], world["spec"], world["job2"]
    if case == "parts swapped":  # two parts: re-split the job's archive finer
        a = json.loads((files / "cohort_status.json").read_text())["active"]
        joined = b"".join((files / p["file"]).read_bytes() for p in a["parts"])
        half = len(joined) // 2
        for p in a["parts"]:
            (files / p["file"]).unlink()
        a["parts"] = []
        for i, block in enumerate((joined[:half], joined[half:])):
            f = files / f"cohort_active_psc__seed_13.tgz.part_{i:02d}"
            f.write_bytes(block)
            a["parts"].append({"file": f.name, "sha256": hashlib.sha256(block).hexdigest(), "bytes": len(block)})
        edit_status(files, lambda s: s.update(active=a))
        assert unpack(psc, spec, Path(shutil.copytree(state, world["tmp"] / "probe")), files).returncode == 0
    before = snapshot(*world["dirs"])
    words = {
        "not json": ("is not JSON",), "a list": ("not a job status",), "path": ("'../13' is not a run",),
        "foreign run": ("'lp/13' is not a run",), "no parts": ("lists no parts",),
        "parts swapped": ("parts[0]", "out of order"), "part dropped from list": ("not listed",),
        "part file missing": ("part_00 listed", "not there"),
        "done file missing": ("cohort_done_baseline__seed_13.tgz listed", "not there"),
        "joined sha256": ("the joined psc__seed_13.tgz has sha256",), "other format": ("format 1",),
        "other sets": ("pass the same --set",)}[case]
    if case == "not json":
        (files / "cohort_status.json").write_text('{"name": "rehearsal", ')
    elif case == "a list":
        (files / "cohort_status.json").write_text("[]")
    elif case == "path":
        edit_status(files, lambda s: s["active"].update(run="../13"))
    elif case == "foreign run":
        edit_status(files, lambda s: s["active"].update(run="lp/13"))
    elif case == "no parts":
        edit_status(files, lambda s: s["active"].update(parts=[]))
    elif case == "parts swapped":
        edit_status(files, lambda s: s["active"].update(parts=s["active"]["parts"][::-1]))
    elif case == "part dropped from list":
        edit_status(files, lambda s: s["active"].update(parts=s["active"]["parts"][:-1] or [{"x": 1}]))
        words = ("parts[0]",) if len(json.loads((world["job2"] / "cohort_status.json").read_text())
                                     ["active"]["parts"]) == 1 else words
    elif case == "part file missing":
        next(files.glob("cohort_active_*.part_00")).unlink()
    elif case == "done file missing":
        (files / "cohort_done_baseline__seed_13.tgz").unlink()
    elif case == "joined sha256":
        edit_status(files, lambda s: s["active"].update(sha256="0" * 64))
    elif case == "other format":
        edit_status(files, lambda s: s.update(format=1))
    elif case == "other sets":
        edit_status(files, lambda s: s.update(sets=["run.iterations=6"]))
    refused(unpack(psc, spec, state, files), *words)
    assert snapshot(*world["dirs"]) == before


def test_damaged_files_change_nothing(psc, world):
    """A byte changed in a part or a finished run's file, a truncated part, an archive that does
    not open (its sha256s made to match, as a driver bug would): refused, nothing changed."""
    state, spec, files = world["state"], world["spec"], world["job2"]
    before = snapshot(*world["dirs"])
    for name, damage, words in [
            ("cohort_done_baseline__seed_13.tgz", lambda b: b[:100] + bytes([b[100] ^ 1]) + b[101:], "sha256"),
            ("cohort_active_psc__seed_13.tgz.part_00", lambda b: b[: len(b) // 2], "sha256"),
            ("cohort_active_psc__seed_13.tgz.part_00", lambda b: b[: len(b) // 2], "does not open")]:
        f = world["tmp"] / "bad"
        shutil.rmtree(f, ignore_errors=True)
        shutil.copytree(files, f)
        (f / name).write_bytes(damage((f / name).read_bytes()))
        if words == "does not open":  # every recorded sha256 made to match the damaged bytes
            def rehash(s):
                for p in s["active"]["parts"]:
                    p["sha256"] = hashlib.sha256((f / p["file"]).read_bytes()).hexdigest()
                joined = b"".join((f / p["file"]).read_bytes() for p in s["active"]["parts"])
                s["active"]["sha256"] = hashlib.sha256(joined).hexdigest()
            edit_status(f, rehash)
        refused(unpack(psc, spec, state, f), name if words == "sha256" else "psc__seed_13.tgz", words)
        assert snapshot(*world["dirs"]) == before


def test_a_finished_run_is_known_by_its_content(psc, world, tmp_path):
    """import-run and unpack take a run for what it is: its manifest, config, metrics and
    evaluation must be one run, and that run the spec's. A fake quickstart run is not Baseline 13."""
    state, spec = world["state"], world["spec"]
    t = tmp_path / "done"
    t.mkdir()
    with tarfile.open(world["job2"] / "cohort_done_baseline__seed_13.tgz") as tar:
        tar.extractall(t, filter="data")
    before = snapshot(*world["dirs"])

    def imp(label, seed, model, metrics, *more):
        return cohort_cmd(psc, "import-run", label, str(seed), str(model), str(metrics), *more, state=state, spec=spec)

    # Filed under another name: the spec's psc/13 is not this run.
    refused(imp("psc", 13, t / "model", t / "metrics.jsonl"), "not the finished run psc/13", "CONFLICT")
    # A quickstart run of 5 iterations (fake backend) as baseline/13.
    q = tmp_path / "quick"
    r = subprocess.run([str(psc), "train", "--config", str(REPO / "configs/quickstart.toml"), "--out", str(q),
                        "--set", "run.iterations=5", "--set", "seed=13", "--set", "curriculum.method=baseline"],
                       env=dict(os.environ, PSC_BACKEND="fake", PSC_FAKE_SLEEP_MS="0"), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([str(psc), "eval", str(q)], env=dict(os.environ, PSC_BACKEND="fake"), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    refused(imp("baseline", 13, q, q / "metrics.jsonl"), "not the finished run baseline/13", "30")
    # The right model dir with another run's metrics, or another run's evaluation.
    refused(imp("baseline", 13, t / "model", q / "metrics.jsonl"), "not the metrics of this run")
    m2 = tmp_path / "model2"
    shutil.copytree(t / "model", m2)
    shutil.copy2(q / "eval" / "summary.json", m2 / "eval" / "summary.json")
    refused(imp("baseline", 13, m2, t / "metrics.jsonl"), "the evaluation of another run")
    # An edited config (its manifest records another sha256).
    shutil.copytree(t / "model", tmp_path / "model3")
    cfg = tmp_path / "model3" / "config.resolved.toml"
    cfg.write_text(cfg.read_text().replace("num_envs = 32", "num_envs = 33"))
    refused(imp("baseline", 13, tmp_path / "model3", t / "metrics.jsonl"), "not the config its manifest records")
    # The same file as part of a job: refused the same way, naming the file.
    f = world["job2"]
    with tarfile.open(f / "cohort_done_baseline__seed_13.tgz", "w:gz") as tar:
        tar.add(q, arcname="model", filter=lambda ti: None if "checkpoints" in ti.name else ti)
        tar.add(q / "metrics.jsonl", arcname="metrics.jsonl")
    digest = hashlib.sha256((f / "cohort_done_baseline__seed_13.tgz").read_bytes()).hexdigest()
    edit_status(f, lambda s: s["done"][0].update(sha256=digest))
    refused(unpack(psc, spec, state, f), "cohort_done_baseline__seed_13.tgz", "not the finished run baseline/13")
    assert snapshot(*world["dirs"]) == before
    # The genuine one is filed, and its git-ignored parameters (left by a checkout) are kept.
    dest = state / "results" / "baseline" / "seed_13"
    (dest / "checkpoints" / "iter_000030").mkdir(parents=True)
    (dest / "checkpoints" / "iter_000030" / "params.msgpack").write_bytes(b"parameters")
    proc = imp("baseline", 13, t / "model", t / "metrics.jsonl", "--allocation", str(t / "allocation_late.jsonl"))
    assert proc.returncode == 0, proc.stderr
    assert (dest / "checkpoints" / "iter_000030" / "params.msgpack").read_bytes() == b"parameters"
    assert (dest / "eval" / "summary.json").is_file()
    again = imp("baseline", 13, t / "model", t / "metrics.jsonl")
    assert again.returncode == 0 and "same evaluation" in again.stdout


def test_the_driver_refuses_a_carry_that_does_not_check(psc, world):
    """On the lent machine: a truncated archive, one whose sha256 is not beside it (or differs), is
    refused before anything runs (exit 2, naming it); nothing is returned to unpack."""
    state, spec = world["state"], world["spec"]
    archive = state / "carry" / "active" / "baseline__seed_13.tgz"
    good = archive.read_bytes()
    for damage, words in [(lambda: archive.write_bytes(good[: len(good) // 2]), "sha256"),
                          (lambda: cohort.sidecar(archive).unlink(), "no baseline__seed_13.tgz.sha256")]:
        damage()
        out = world["tmp"] / f"out_{words[:4]}"
        proc = drive(psc, spec, state, out, world["tmp"] / "w", 30)
        refused(proc, str(archive), words)
        assert not (out / "cohort_status.json").exists()
        refused(unpack(psc, spec, state, out), "no cohort_status.json")
    # A truncated archive with its sha256 re-recorded (`seal`) does not open, and seal says so.
    archive.write_bytes(good[: len(good) // 2])
    refused(cohort_cmd(psc, "seal", str(archive)), str(archive), "does not open")


def test_bad_input_is_one_line(psc, world, tmp_path):
    state, spec = world["state"], world["spec"]
    (tmp_path / "bad.toml").write_text("name = \n")
    (tmp_path / "noname.toml").write_text("seeds = [1]\n")
    (tmp_path / "metrics.jsonl").write_text("{not json\n")
    (tmp_path / "empty").mkdir()
    cases = [
        (["unpack", str(tmp_path / "nowhere")], spec, "is not a directory"),
        (["unpack", str(tmp_path / "empty")], spec, "no cohort_status.json"),
        (["status"], tmp_path / "missing.toml", "does not exist"),
        (["status"], tmp_path / "bad.toml", "bad.toml"),
        (["status"], tmp_path / "noname.toml", "needs name"),
        (["import-run", "baseline", "thirteen", "m", "x"], spec, "invalid int value"),
        (["import-run", "baseline", "13", str(tmp_path / "nowhere"), "x"], spec, "not a directory"),
        (["import-run", "baseline", "13", str(world["job2"]), str(tmp_path / "metrics.jsonl")], spec,
         "no eval/summary.json"),
        (["import-run", "../x", "13", "m", "x"], spec, "is not a run"),
        (["frobnicate"], None, "invalid choice"),
        (["seal", str(tmp_path / "metrics.jsonl")], None, "does not open"),
        (["check-run", str(tmp_path)], None, "no readable run manifest.json"),
        (["open-carry", str(tmp_path / "nope.tgz"), str(tmp_path / "d")], None, "does not exist"),
    ]
    for args, sp, words in cases:
        refused(cohort_cmd(psc, *args, state=state if sp else None, spec=sp), words)
    (state / "carry" / "state.json").write_text("[]")
    refused(unpack(psc, spec, state, world["job2"]), "not a carry state")
    refused(drive(psc, spec, state, tmp_path / "o", tmp_path / "w", 5), "not a carry state")
    env = {k: v for k, v in os.environ.items() if k not in ("RUNS", "COHORT_WORK")}
    proc = subprocess.run([sys.executable, str(COHORT), "drive", "--spec", str(spec)],
                          env=dict(env, OUT=str(tmp_path / "o2"), MAX_FILES="8"), capture_output=True, text=True)
    refused(proc, "set RUNS")
    proc = subprocess.run([sys.executable, str(COHORT), "drive", "--spec", str(spec)],
                          env=dict(env, MAX_FILES="eight"), capture_output=True, text=True)
    refused(proc, "MAX_FILES='eight'")


def test_gpu_long_run_refuses_a_truncated_carry(psc, tmp_path):
    """scripts/gpu_long_run.sh: its archive comes back with a sha256; a truncated copy carried to the
    next call is refused naming it (exit 2), never resumed or re-packed. RUNS is the caller's."""
    runs, carry = tmp_path / "runs", tmp_path / "carry"
    # 100 iterations × 50 ms: each call is stopped in training (TERM at TRAIN_SECONDS, a checkpoint).
    env = dict(os.environ, LOCAL="1", PSC_BIN=str(psc), PSC_BACKEND="fake", PSC_FAKE_SLEEP_MS="50",
               RUNS=str(runs), CARRY_DIR=str(carry), CONFIG="configs/quickstart.toml", METHOD="baseline",
               SETS="run.iterations=100", TRAIN_SECONDS="1.5", EVAL="skip")

    def call(n):
        return subprocess.run(["bash", str(REPO / "scripts" / "gpu_long_run.sh")], cwd=REPO, capture_output=True,
                              text=True, env=dict(env, OUT=str(tmp_path / f"out{n}")), timeout=120)

    p = call(1)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    name = "long_baseline_seed13"
    out = tmp_path / "out1"
    assert (runs / name / "manifest.json").is_file()  # the caller's RUNS, no fixed /tmp path
    carry.mkdir()
    joined = b"".join(p.read_bytes() for p in sorted(out.glob(f"{name}.tgz.part_*")))
    (carry / f"{name}.tgz").write_bytes(joined)
    shutil.copy2(out / f"{name}.tgz.sha256", carry)
    assert cohort_cmd(psc, "seal", "--check", str(carry / f"{name}.tgz")).returncode == 0
    # A new machine (fresh RUNS) with a truncated carry: refused, named, nothing packed.
    shutil.rmtree(runs)
    (carry / f"{name}.tgz").write_bytes(joined[: len(joined) * 2 // 3])
    p = call(2)
    assert p.returncode == 2, p.stdout[-3000:]
    assert f"cohort: {carry / name}.tgz" in p.stdout and "refused" in p.stdout, p.stdout[-3000:]
    assert not list((tmp_path / "out2").glob(f"{name}.tgz*")) and not (runs / name).exists()
    # Without RUNS a rehearsal gets a scratch dir of its own.
    env.pop("RUNS")
    (carry / f"{name}.tgz").write_bytes(joined)
    p = call(3)
    assert p.returncode == 0 and "=== LOCAL=1: scratch RUNS=" in p.stderr + p.stdout, p.stderr[-2000:]


def damage(rng: random.Random, files: Path) -> str:
    """One random way a returned dir goes wrong on its way back (or nothing)."""
    names = sorted(p.name for p in files.iterdir() if p.name != "cohort_log.txt") or ["cohort_log.txt"]
    kind = rng.choice(["none", "none", "none", "drop", "truncate", "flip", "status []", "run ../13",
                       "parts reversed", "no status"])
    f = files / rng.choice(names)
    if kind == "drop":
        f.unlink()
    elif kind == "truncate":
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    elif kind == "flip" and f.stat().st_size:
        b = bytearray(f.read_bytes())
        b[rng.randrange(len(b))] ^= 0x10
        f.write_bytes(bytes(b))
    elif kind == "status []" and (files / "cohort_status.json").exists():
        (files / "cohort_status.json").write_text("[]")
    elif kind == "run ../13" and (files / "cohort_status.json").exists():
        edit_status(files, lambda s: s["active"] and s["active"].update(run="../13"))
    elif kind == "parts reversed" and (files / "cohort_status.json").exists():
        edit_status(files, lambda s: s["active"] and s["active"].update(parts=s["active"]["parts"][::-1]))
    elif kind == "no status":
        (files / "cohort_status.json").unlink(missing_ok=True)
    return f"{kind} {f.name}"


def test_random_jobs_and_unpacks_never_lose_or_rewind_a_run(psc, tmp_path):
    """A seeded random walk (COHORT_PROPERTY_SEED, default 46): jobs on fresh or warm machines with
    random deadlines, file limits and part sizes, started from whatever the carry holds (two jobs
    from one carry: siblings), their returns unpacked in random order, repeated, or damaged.
    After every step: a refused unpack changed nothing; no finished run left results/ or changed;
    every carried archive matches its sha256, opens and holds a run whose checkpoint checks, at an
    iteration never below one carried before; a run once carried is still carried or finished.
    Then clean jobs finish the cohort from wherever the walk left it."""
    rng = random.Random(int(os.environ.get("COHORT_PROPERTY_SEED", "46")))
    # 40 iterations × 40 ms: longer than most legs (a deadline of 1.2–2.6 s less 0.5 s), so runs
    # are carried across jobs, and some jobs are too short to start one.
    spec = write_spec(tmp_path, {"baseline": 40, "lp": 40, "psc": 40}, [13])
    home = tmp_path / "home"
    (home / "carry").mkdir(parents=True)
    (home / "results").mkdir()
    runs = [("baseline", 13), ("lp", 13), ("psc", 13)]
    finished: dict[str, str] = {}
    best: dict[str, int] = {}
    pool: list[Path] = []
    work = None
    trail = []

    def check_home():
        for label, seed in runs:
            s = home / "results" / label / f"seed_{seed}" / "eval" / "summary.json"
            key = f"{label}/{seed}"
            if key in finished:
                assert s.is_file() and hashlib.sha256(s.read_bytes()).hexdigest() == finished[key], trail
            elif s.is_file():
                finished[key] = hashlib.sha256(s.read_bytes()).hexdigest()
        carried = {}
        for a in sorted((home / "carry" / "active").glob("[!.]*.tgz")):
            cohort.check_sha256(a, cohort.recorded_sha256(a), "its sidecar")
            t = tmp_path / "check"
            shutil.rmtree(t, ignore_errors=True)
            t.mkdir()
            cohort.extract(a, t)
            key = "/".join(map(str, cohort.run_key(a.name)))
            carried[key] = cohort.check_run_dir(t, seed=cohort.run_key(a.name)[1])["iteration"]
            assert carried[key] >= best.get(key, 0), (key, carried[key], best, trail)
        for key in best:
            assert key in carried or key in finished, (key, trail)
        best.update(carried)

    def job(deadline, fresh=True, max_files=8, part_bytes=15_000_000):
        nonlocal work
        n = len(pool) + 1
        inp = Path(shutil.copytree(home, tmp_path / f"in{n}"))  # what the job carries at its start
        if fresh or work is None:
            work = tmp_path / f"machine{n}"
        out = tmp_path / f"out{n}"
        proc = drive(psc, spec, inp, out, work, deadline, {"PSC_FAKE_SLEEP_MS": "40", "GRACE": "0.3"},
                     "--max-files", str(max_files), "--part-bytes", str(part_bytes))
        trail.append(f"job {n}: deadline {deadline:.1f} fresh {fresh} max_files {max_files} part_bytes "
                     f"{part_bytes} → {proc.returncode} {proc.stdout.splitlines()[-1:]}")
        assert proc.returncode in (0, 1), proc.stdout + proc.stderr
        assert len(list(out.iterdir())) <= max_files, sorted(p.name for p in out.iterdir())
        status = json.loads((out / "cohort_status.json").read_text())
        assert proc.returncode == (1 if status["failed"] else 0)
        pool.append(out)
        return status

    def unpack_copy(src: Path, hurt: bool) -> subprocess.CompletedProcess:
        files = tmp_path / "unpacking"
        shutil.rmtree(files, ignore_errors=True)
        shutil.copytree(src, files)
        what = damage(rng, files) if hurt else "none"
        before = snapshot(home / "results", home / "carry")
        proc = unpack(psc, spec, home, files)
        trail.append(f"unpack {src.name} ({what}) → {proc.returncode}")
        assert proc.returncode in (0, 2) and "Traceback" not in proc.stderr, (trail, proc.stderr)
        if proc.returncode == 2:
            refused(proc)
            assert snapshot(home / "results", home / "carry") == before, trail
        check_home()
        if proc.returncode == 0 and (files / "cohort_status.json").exists():
            # A job's whole return taken: nothing finished is also carried (never a run set back).
            carried = {"/".join(map(str, cohort.run_key(a.name)))
                       for a in (home / "carry" / "active").glob("[!.]*.tgz")}
            assert not carried & set(finished), (carried, finished, trail)
        return proc

    for _ in range(6):
        job(rng.uniform(1.2, 2.6), fresh=rng.random() < 0.7, max_files=rng.choice([4, 5, 8]),
            part_bytes=rng.choice([20000, 15_000_000]))
        if rng.random() < 0.75:  # else it is never unpacked, or later: the next job is a sibling
            unpack_copy(pool[-1], hurt=rng.random() < 0.4)
        if len(pool) > 1 and rng.random() < 0.5:  # an older return, again or late
            unpack_copy(rng.choice(pool[:-1]), hurt=rng.random() < 0.3)
    # From wherever that left it, clean jobs unpacked at once finish the cohort.
    for _ in range(8):
        if len(finished) == len(runs):
            break
        job(6.0)
        assert unpack_copy(pool[-1], hurt=False).returncode == 0, trail
    assert len(finished) == len(runs), trail
    assert not list((home / "carry" / "active").glob("[!.]*")), trail
