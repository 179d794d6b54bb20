#!/usr/bin/env python3
"""A cohort of paper-budget runs advanced one short GPU job at a time (docs/cohort.md).
Standard library only: it runs on the lent machine's Python and here.

    cohort.py drive   [--spec S] [--deadline SECONDS] …   on the lent machine (scripts/gpu_cohort.sh)
    cohort.py unpack  FILES_AT [--spec S]                 here, after each job
    cohort.py import-run LABEL SEED MODEL_DIR METRICS [--allocation F] [--spec S]
    cohort.py status  [--spec S]                          here: where each run of the cohort stands

The spec is a `psc sweep` spec (sweeps/comparison.toml); the order in which its runs are taken is
`<spec>.order` beside it (one `label/seed` a line), else the sweep's own run order. Each run is
trained and evaluated by `psc sweep SPEC --only-index I` (so a run is exactly the sweep's run),
interrupted by SIGTERM at the deadline (psc finishes the iteration, writes a compact checkpoint).

State, in two places:
  results/<sweep name>/<label>/seed_<s>/   committed: finished runs (the `psc model` directory's
      manifest.json, config.resolved.toml and eval/; metrics.jsonl.zst, the curves' key fields;
      allocation.jsonl.zst, the late-training window); checkpoints/ (the parameters, 4.7 MB) is
      git-ignored so that it does not travel with every job (results/README.md).
  .gpu/cohort/active/<label>__seed_<s>.tgz   carried to the next job: the run in progress as a
      compact run dir (config, manifest, metrics, log, last checkpoint, late allocation window).

What a job returns in $OUT (at most 8 files of ≤ 16 MiB): cohort_log.txt, cohort_status.json
(written last: a job that has it finished packing), cohort_active_<label>__seed_<s>.tgz.part_* (15 MB
parts) and one cohort_done_<label>__seed_<s>.tgz per run finished in the job (model + metrics +
late allocation, ≈ 5 MB).
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DEFAULT_SPEC = REPO / "sweeps" / "comparison.toml"
PART_BYTES = 15 * 1000 * 1000  # the device returns files up to 16 MiB
# Fields of metrics.jsonl kept in results/ (prefixes end in "/"): what the report's curves show.
CURVE_FIELDS = ("iteration", "env_steps", "steps_per_s", "episode/", "cost/", "curriculum/", "safety/",
                "reward/total", "ppo/kl", "ppo/lr", "ppo/action_std", "loss/safety")
EXIT_BAD_INPUT = 2


class BadInput(Exception):
    pass


def log(msg: str) -> None:
    print(f"[cohort {time.strftime('%H:%M:%S', time.gmtime())}] {msg}", flush=True)


# --------------------------------------------------------------------------------------------
# The cohort: spec, order, where things live
# --------------------------------------------------------------------------------------------


class Cohort:
    def __init__(self, spec: Path, results: Path | None = None, carry: Path | None = None):
        self.spec = spec.resolve()
        if not self.spec.is_file():
            raise BadInput(f"sweep spec {spec} does not exist")
        try:
            raw = tomllib.loads(self.spec.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as err:
            raise BadInput(f"sweep spec {spec}: {err}") from err
        self.name = raw.get("name")
        self.seeds = list(raw.get("seeds", []))
        self.labels = sorted(raw.get("methods", {}))
        if not self.name or not self.seeds or not self.labels:
            raise BadInput(f"sweep spec {spec}: needs name, seeds and [methods.*]")
        self.results = results or REPO / "results" / self.name
        self.carry = carry or REPO / ".gpu" / "cohort"
        self.order = self._order()

    def _order(self) -> list[tuple[str, int]]:
        """`<spec>.order` (label/seed a line, # comments), else labels × seeds in sweep order."""
        path = self.spec.with_suffix(".order")
        every = [(label, seed) for label in self.labels for seed in self.seeds]
        if not path.is_file():
            return every
        out = []
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            m = re.fullmatch(r"([A-Za-z0-9_.\-]+)/(\d+)", line)
            if not m or (m[1], int(m[2])) not in every:
                raise BadInput(f"{path}:{n}: {line!r} is not a label/seed of {self.spec.name} "
                               f"(labels {', '.join(self.labels)}; seeds {self.seeds})")
            if (m[1], int(m[2])) in out:
                raise BadInput(f"{path}:{n}: {line!r} is listed twice")
            out.append((m[1], int(m[2])))
        return out + [r for r in every if r not in out]  # the rest after the listed ones

    def result_dir(self, label: str, seed: int) -> Path:
        return self.results / label / f"seed_{seed}"

    def finished_in_results(self, label: str, seed: int) -> bool:
        return (self.result_dir(label, seed) / "eval" / "summary.json").is_file()


def run_key(name: str) -> tuple[str, int] | None:
    m = re.fullmatch(r"(?:cohort_(?:active|done)_)?([A-Za-z0-9_.\-]+?)__seed_(\d+)(?:\.tgz.*)?", name)
    return (m[1], int(m[2])) if m else None


def archive_name(label: str, seed: int) -> str:
    return f"{label}__seed_{seed}"


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def configured_iterations(run_dir: Path) -> int | None:
    try:
        cfg = tomllib.loads((run_dir / "config.resolved.toml").read_text(encoding="utf-8"))
        return int(cfg["run"]["iterations"])
    except (OSError, KeyError, ValueError, tomllib.TOMLDecodeError):
        return None


def run_state(run_dir: Path) -> dict:
    """What the device's run dir holds: new / started / trained / done, with its iteration."""
    manifest = read_json(run_dir / "manifest.json")
    if not isinstance(manifest, dict):
        return {"state": "new", "iteration": 0}
    it = int(manifest.get("iteration") or 0)
    if not manifest.get("finished"):
        return {"state": "started", "iteration": it}
    summary = read_json(run_dir / "eval" / "summary.json")
    ck = (summary or {}).get("checkpoint", {}).get("iteration") if isinstance(summary, dict) else None
    if summary is not None and (ck is None or ck == it):
        return {"state": "done", "iteration": it}
    return {"state": "trained", "iteration": it}


# --------------------------------------------------------------------------------------------
# The late-training allocation window (what `psc report` reads from allocation.jsonl)
# --------------------------------------------------------------------------------------------


def late_window_first(total: int) -> int:
    """First iteration of the report's late window for a run of `total` iterations: the last
    ⌈0.1·total⌉ (cli/src/report/figures.rs `read_allocation`)."""
    return total - max(1, math.ceil(0.1 * total))


def merge_late_allocation(run_dir: Path) -> int:
    """allocation_late.jsonl := the late-window lines (iteration + occupancy) of the carried
    allocation_late.jsonl and of this machine's allocation.jsonl (newer wins). Returns lines kept."""
    total = configured_iterations(run_dir)
    if total is None:
        return 0
    first = late_window_first(total)
    rows: dict[int, str] = {}
    for name in ("allocation_late.jsonl", "allocation.jsonl"):
        path = run_dir / name
        if not path.is_file():
            continue
        with open(path, encoding="utf-8") as f:
            for line in f:
                if '"iteration"' not in line:
                    continue
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a torn last line of a killed writer
                it = row.get("iteration")
                if isinstance(it, int) and it >= first and "occupancy" in row:
                    rows[it] = json.dumps({"iteration": it, "occupancy": row["occupancy"]},
                                          separators=(",", ":"))
    tmp = run_dir / ".allocation_late.jsonl.tmp"
    tmp.write_text("".join(rows[k] + "\n" for k in sorted(rows)), encoding="utf-8")
    os.replace(tmp, run_dir / "allocation_late.jsonl")
    return len(rows)


# --------------------------------------------------------------------------------------------
# drive: one job on the lent machine
# --------------------------------------------------------------------------------------------


def sweep_indices(psc: str, cohort: Cohort, work: Path, sets: list[str]) -> dict[tuple[str, int], int]:
    """(label, seed) → run index, from `psc sweep --dry-run` (the sweep's own expansion)."""
    cmd = [psc, "sweep", str(cohort.spec), "--out", str(work), "--dry-run", *sets]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        raise BadInput(f"`{' '.join(cmd)}` failed ({out.returncode}): {out.stderr.strip()}")
    index = {}
    for line in out.stdout.splitlines():
        m = re.match(r"^(\d+)\s+([A-Za-z0-9_.\-]+)/seed_(\d+)\s", line)
        if m:
            index[(m[2], int(m[3]))] = int(m[1])
    missing = [f"{label}/{seed}" for label, seed in cohort.order if (label, seed) not in index]
    if missing:
        raise BadInput(f"psc sweep --dry-run lists no run for {', '.join(missing)}")
    return index


def run_until(cmd: list[str], seconds: float, grace: float, logfile) -> tuple[int, bool]:
    """Run `cmd`; at `seconds` send SIGTERM (psc checkpoints and exits 130), SIGKILL after
    `grace` more. Returns (exit code, whether it was stopped)."""
    proc = subprocess.Popen(cmd, stdout=logfile, stderr=subprocess.STDOUT)
    try:
        return proc.wait(timeout=max(1.0, seconds)), False
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(timeout=grace), True
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait(), True


def pack_active(run_dir: Path, dest_prefix: Path, part_bytes: int) -> list[Path]:
    """The run dir without its bulky logs and with only its last checkpoint, as tgz parts."""
    manifest = read_json(run_dir / "manifest.json") or {}
    last = manifest.get("last_checkpoint")
    merge_late_allocation(run_dir)
    tmp = dest_prefix.parent / f"partial_{dest_prefix.name}.tgz"
    with tarfile.open(tmp, "w:gz") as tar:
        for p in sorted(run_dir.iterdir()):
            if p.name in ("allocation.jsonl", "tb", "checkpoints", "play") or p.name.startswith("episodes"):
                continue
            tar.add(p, arcname=p.name)
        if last:
            tar.add(run_dir / last, arcname=last)
    parts = split(tmp, dest_prefix, part_bytes)
    tmp.unlink()
    return parts


def split(path: Path, dest_prefix: Path, part_bytes: int) -> list[Path]:
    parts = []
    with open(path, "rb") as f:
        for i in range(10_000):
            block = f.read(part_bytes)
            if not block and i > 0:
                break
            part = dest_prefix.with_name(f"{dest_prefix.name}.tgz.part_{i:02d}")
            tmp = part.with_name("partial_" + part.name)
            tmp.write_bytes(block)
            os.replace(tmp, part)
            parts.append(part)
            if len(block) < part_bytes:
                break
    return parts


def bundle_done(psc: str, venv: str | None, run_dir: Path, work: Path, dest: Path) -> None:
    """A finished, evaluated run → dest (tgz): model/ (`psc model`), metrics.jsonl, allocation_late.jsonl."""
    stage = work / f"bundle_{dest.stem}"
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    if os.environ.get("PSC_BACKEND") == "fake":
        # The fake backend (tests) has no parameters to ship: manifest, config and eval only.
        (stage / "model").mkdir()
        for name in ("manifest.json", "config.resolved.toml"):
            shutil.copy2(run_dir / name, stage / "model" / name)
        shutil.copytree(run_dir / "eval", stage / "model" / "eval")
    else:
        cmd = [psc, "model", str(run_dir), "--out", str(stage / "model")] + (["--venv", venv] if venv else [])
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode != 0:
            raise RuntimeError(f"psc model failed ({out.returncode}): {out.stderr.strip()[-400:]}")
    if not (stage / "model" / "eval" / "summary.json").is_file():
        raise RuntimeError(f"psc model of {run_dir} has no eval/summary.json")
    shutil.copy2(run_dir / "metrics.jsonl", stage / "metrics.jsonl")
    merge_late_allocation(run_dir)
    shutil.copy2(run_dir / "allocation_late.jsonl", stage / "allocation_late.jsonl")
    tmp = dest.with_name("partial_" + dest.name)
    with tarfile.open(tmp, "w:gz") as tar:
        for p in sorted(stage.iterdir()):
            tar.add(p, arcname=p.name)
    os.replace(tmp, dest)
    shutil.rmtree(stage, ignore_errors=True)


def drive(args) -> int:
    t0 = time.monotonic()
    # The deadline counts from the job's start (scripts/gpu_cohort.sh sets COHORT_T0, Unix time).
    job_start = float(os.environ.get("COHORT_T0") or time.time())
    deadline = t0 + (job_start + args.deadline - time.time())
    cohort = make_cohort(args)
    psc, venv = os.environ.get("PSC", "psc"), os.environ.get("prefix") or None
    out = Path(os.environ.get("OUT", "out")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    work = Path(args.work or Path(os.environ.get("RUNS", "/tmp/psc_gpu_runs")) / "cohort").resolve()
    work.mkdir(parents=True, exist_ok=True)
    sets = [a for kv in args.set for a in ("--set", kv)]
    status = {"spec": str(cohort.spec.relative_to(REPO)) if cohort.spec.is_relative_to(REPO) else str(cohort.spec),
              "name": cohort.name, "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
              "deadline_s": args.deadline, "legs": [], "done": [], "active": None, "failed": [],
              "order": [f"{label}/{seed}" for label, seed in cohort.order]}
    index = sweep_indices(psc, cohort, work, sets)

    def run_dir(label, seed):
        return work / cohort.name / label / f"seed_{seed}"

    # What the previous job left: the run in progress (a fresh machine has nothing else).
    carried = []
    for archive in sorted((cohort.carry / "active").glob("*.tgz")):
        key = run_key(archive.name)
        if key is None or key not in index:
            raise BadInput(f"{archive}: not a run archive of {cohort.name} (<label>__seed_<s>.tgz)")
        if cohort.finished_in_results(*key):
            log(f"{archive.name}: {key[0]}/{key[1]} is already in {cohort.results}; archive ignored")
            continue
        d = run_dir(*key)
        if (d / "manifest.json").is_file():
            log(f"{key[0]}/{key[1]}: this warm machine still holds its run dir; archive not unpacked")
        else:
            d.mkdir(parents=True, exist_ok=True)
            with tarfile.open(archive) as tar:
                tar.extractall(d, filter="data")
            log(f"{key[0]}/{key[1]}: unpacked the carried run dir ({archive.stat().st_size / 1e6:.1f} MB)")
        carried.append(key)
    queue = carried + [k for k in cohort.order if k not in carried and not cohort.finished_in_results(*k)]
    log(f"{cohort.name}: {len(cohort.order) - len(queue)} of {len(cohort.order)} runs finished before "
        f"this job; queue {', '.join(f'{label}/{seed}' for label, seed in queue) or '(empty)'}; "
        f"deadline {args.deadline:.0f} s")

    active = None
    with open(out / "cohort_log.txt", "ab") as logfile:
        for label, seed in queue:
            d = run_dir(label, seed)
            before = run_state(d)
            if before["state"] != "done":
                # SIGTERM early enough that a run which ignores it is killed `grace` later and
                # there is still `pack_seconds` to pack: the job never runs past the deadline.
                left = deadline - time.monotonic() - args.pack_seconds - args.grace
                need = args.eval_seconds if before["state"] == "trained" else args.min_leg
                if left < need:
                    log(f"{label}/{seed}: {before['state']} at iteration {before['iteration']}; "
                        f"{left:.0f} s left < {need:.0f} s needed: stopping here")
                    active = (label, seed) if before["state"] != "new" else active
                    break
                cmd = [psc, "sweep", str(cohort.spec), "--out", str(work), "--only-index",
                       str(index[(label, seed)]), "--no-report", *sets] + (["--venv", venv] if venv else [])
                log(f"{label}/{seed}: {before['state']} at iteration {before['iteration']}: "
                    f"psc sweep --only-index {index[(label, seed)]} for at most {left:.0f} s")
                logfile.write(f"\n=== {label}/{seed}: {' '.join(cmd)}\n".encode())
                logfile.flush()
                started = time.monotonic()
                rc, stopped = run_until(cmd, left, args.grace, logfile)
                after = run_state(d)
                leg = {"run": f"{label}/{seed}", "rc": rc, "stopped_at_deadline": stopped,
                       "seconds": round(time.monotonic() - started, 1), "from": before, "to": after}
                status["legs"].append(leg)
                log(f"{label}/{seed}: exit {rc}{' (stopped at the deadline)' if stopped else ''} after "
                    f"{leg['seconds']} s: {after['state']} at iteration {after['iteration']}")
                if after["state"] != "done":
                    if not stopped and rc not in (0, 130):
                        status["failed"].append({"run": f"{label}/{seed}", "rc": rc})
                        log(f"{label}/{seed}: FAILED (exit {rc}); see cohort_log.txt; stopping")
                    active = (label, seed) if after["state"] != "new" else None
                    break
            dest = out / f"cohort_done_{archive_name(label, seed)}.tgz"
            try:
                bundle_done(psc, venv, d, work, dest)
            except RuntimeError as err:
                status["failed"].append({"run": f"{label}/{seed}", "error": str(err)})
                log(f"{label}/{seed}: {err}; the run dir travels on instead")
                active = (label, seed)
                break
            status["done"].append({"run": f"{label}/{seed}", "file": dest.name,
                                   "sha256": sha256(dest), "iteration": run_state(d)["iteration"]})
            log(f"{label}/{seed}: finished and evaluated → {dest.name} ({dest.stat().st_size / 1e6:.1f} MB)")

    if active is not None:
        label, seed = active
        parts = pack_active(run_dir(label, seed), out / f"cohort_active_{archive_name(label, seed)}",
                            args.part_bytes)
        status["active"] = {"run": f"{label}/{seed}", **run_state(run_dir(label, seed)),
                            "parts": [{"file": p.name, "sha256": sha256(p), "bytes": p.stat().st_size}
                                      for p in parts]}
        log(f"{label}/{seed}: packed for the next job in {len(parts)} part(s), "
            f"{sum(p.stat().st_size for p in parts) / 1e6:.1f} MB")
    status["seconds"] = round(time.monotonic() - t0, 1)
    status["seconds_since_job_start"] = round(time.time() - job_start, 1)
    remaining = [f"{label}/{seed}" for label, seed in cohort.order
                 if not cohort.finished_in_results(label, seed)
                 and f"{label}/{seed}" not in [d["run"] for d in status["done"]]]
    status["remaining"] = remaining
    tmp = out / "partial_cohort_status.json"
    tmp.write_text(json.dumps(status, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, out / "cohort_status.json")
    log(f"job done in {status['seconds']} s of {args.deadline:.0f}: {len(status['done'])} finished here, "
        f"active {status['active']['run'] if status['active'] else 'none'}, {len(remaining)} to go")
    return 1 if status["failed"] else 0


# --------------------------------------------------------------------------------------------
# unpack / import-run: on the development machine
# --------------------------------------------------------------------------------------------


def curve_fields(row: dict) -> dict:
    keep = {}
    for k, v in row.items():
        if any(k == f or (f.endswith("/") and k.startswith(f)) for f in CURVE_FIELDS):
            keep[k] = float(f"{v:.6g}") if isinstance(v, float) else v
    return keep


def write_zst_or_plain(lines: list[str], dest_plain: Path) -> Path:
    """`dest.zst` via the zstd tool (the report reads both forms), else the plain file."""
    text = "".join(lines).encode("utf-8")
    zstd = shutil.which("zstd")
    for stale in (dest_plain, dest_plain.with_name(dest_plain.name + ".zst")):
        stale.unlink(missing_ok=True)
    if zstd:
        dest = dest_plain.with_name(dest_plain.name + ".zst")
        subprocess.run([zstd, "-q", "-19", "-f", "-o", str(dest)], input=text, check=True)
        return dest
    log(f"zstd is not installed: {dest_plain.name} is kept uncompressed")
    dest_plain.write_bytes(text)
    return dest_plain


def import_run(cohort: Cohort, label: str, seed: int, model_dir: Path, metrics: Path,
               allocation: Path | None) -> Path:
    """A finished, evaluated run (its `psc model` dir, metrics.jsonl and late allocation lines)
    → results/<name>/<label>/seed_<s>/. An existing different result is never replaced."""
    if (label, seed) not in cohort.order:
        raise BadInput(f"{label}/{seed} is not a run of {cohort.name}")
    manifest = read_json(model_dir / "manifest.json")
    summary = model_dir / "eval" / "summary.json"
    if not isinstance(manifest, dict) or not manifest.get("finished") or not summary.is_file():
        raise BadInput(f"{model_dir}: not a finished run with eval/summary.json")
    if not metrics.is_file():
        raise BadInput(f"{metrics} does not exist")
    dest = cohort.result_dir(label, seed)
    if (dest / "eval" / "summary.json").is_file():
        if sha256(dest / "eval" / "summary.json") == sha256(summary):
            log(f"{label}/{seed}: already in {dest} (same evaluation)")
            return dest
        raise BadInput(f"{dest} already holds a different evaluation of {label}/{seed}; "
                       "move it away first if this one should replace it")
    stage = dest.with_name(f".{dest.name}.importing")
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    for name in ("manifest.json", "config.resolved.toml"):
        shutil.copy2(model_dir / name, stage / name)
    shutil.copytree(model_dir / "eval", stage / "eval")
    if (model_dir / "checkpoints").is_dir():  # git-ignored: the parameters stay on this machine
        shutil.copytree(model_dir / "checkpoints", stage / "checkpoints")
    opener = gzip.open if metrics.suffix == ".gz" else open
    with opener(metrics, "rt", encoding="utf-8") as f:
        rows = [json.loads(line) for line in f if line.strip()]
    write_zst_or_plain([json.dumps(curve_fields(r), separators=(",", ":")) + "\n" for r in rows],
                       stage / "metrics.jsonl")
    if allocation is not None and allocation.is_file():
        opener = gzip.open if allocation.suffix == ".gz" else open
        with opener(allocation, "rt", encoding="utf-8") as f:
            lines = [line if line.endswith("\n") else line + "\n" for line in f if line.strip()]
        if lines:
            write_zst_or_plain(lines, stage / "allocation.jsonl")
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(dest, ignore_errors=True)
    os.replace(stage, dest)
    size = sum(p.stat().st_size for p in dest.rglob("*") if p.is_file() and "checkpoints" not in p.parts)
    log(f"{label}/{seed}: → {dest} ({size / 1e3:.0f} kB committed; checkpoints/ git-ignored)")
    return dest


def unpack(args) -> int:
    cohort = make_cohort(args)
    src = Path(args.files_at)
    if not src.is_dir():
        raise BadInput(f"{src} is not a directory")
    status = read_json(src / "cohort_status.json")
    if status is not None and status.get("name") != cohort.name:
        raise BadInput(f"{src}/cohort_status.json is of cohort {status.get('name')!r}, not {cohort.name!r}")
    done_files = sorted(src.glob("cohort_done_*.tgz"))
    expected = {d["file"]: d["sha256"] for d in (status or {}).get("done", [])}
    for f in done_files:
        if f.name in expected and sha256(f) != expected[f.name]:
            raise BadInput(f"{f}: sha256 differs from cohort_status.json (a damaged copy)")
    # Check every active part before changing anything.
    active = (status or {}).get("active")
    if active:
        for p in active["parts"]:
            if not (src / p["file"]).is_file() or sha256(src / p["file"]) != p["sha256"]:
                raise BadInput(f"{src / p['file']}: missing or damaged (sha256 differs from "
                               "cohort_status.json); the carry dir is left as it was")
    for f in done_files:
        key = run_key(f.name)
        if key is None:
            raise BadInput(f"{f}: not a cohort_done_<label>__seed_<s>.tgz")
        with tempfile.TemporaryDirectory() as tmp:
            with tarfile.open(f) as tar:
                tar.extractall(tmp, filter="data")
            t = Path(tmp)
            import_run(cohort, key[0], key[1], t / "model", t / "metrics.jsonl", t / "allocation_late.jsonl")
    if status is None:
        log(f"{src} has no cohort_status.json: the job did not finish packing; its finished runs "
            f"(if any) are imported, the carry dir {cohort.carry} is left as it was")
        return EXIT_BAD_INPUT if not done_files else 0
    active_dir = cohort.carry / "active"
    active_dir.mkdir(parents=True, exist_ok=True)
    new = None
    if active:
        label, seed = active["run"].split("/")
        new = active_dir / f"{archive_name(label, int(seed))}.tgz"
        tmp = active_dir / f".{new.name}.tmp"
        with open(tmp, "wb") as w:
            for p in active["parts"]:
                w.write((src / p["file"]).read_bytes())
        os.replace(tmp, new)
        log(f"carry: {new} ({new.stat().st_size / 1e6:.1f} MB; {active['state']} at iteration "
            f"{active['iteration']})")
    for old in active_dir.glob("*.tgz"):
        if old != new:
            old.unlink()
            log(f"carry: removed {old.name} (no longer in progress)")
    left = [r for r in cohort.order if not cohort.finished_in_results(*r)]
    log(f"{cohort.name}: {len(cohort.order) - len(left)} of {len(cohort.order)} runs in {cohort.results}; "
        f"next: {', '.join(f'{a}/{b}' for a, b in left[:3]) or 'nothing, the cohort is complete'}")
    return 0


def show_status(args) -> int:
    cohort = make_cohort(args)
    active = {run_key(p.name): p for p in (cohort.carry / "active").glob("*.tgz")}
    for label, seed in cohort.order:
        d = cohort.result_dir(label, seed)
        if cohort.finished_in_results(label, seed):
            s = read_json(d / "eval" / "summary.json") or {}
            what = f"finished, mean success {s.get('mean_success_pct', float('nan')):.2f} %"
        elif (label, seed) in active:
            what = f"in progress ({active[(label, seed)]})"
        else:
            what = "to do"
        print(f"{label}/{seed}: {what}")
    return 0


def make_cohort(args) -> Cohort:
    return Cohort(Path(args.spec), results=Path(args.results) if args.results else None,
                  carry=Path(args.carry) if args.carry else None)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    def common(q):
        q.add_argument("--spec", default=str(DEFAULT_SPEC))
        q.add_argument("--carry", default=None, help="carry dir (default .gpu/cohort)")
        q.add_argument("--results", default=None, help="finished runs (default results/<sweep name>)")

    d = sub.add_parser("drive")
    common(d)
    d.add_argument("--deadline", type=float, default=float(os.environ.get("DEADLINE", 540)))
    d.add_argument("--pack-seconds", type=float, default=float(os.environ.get("PACK_SECONDS", 30)))
    d.add_argument("--min-leg", type=float, default=float(os.environ.get("MIN_LEG", 150)))
    d.add_argument("--eval-seconds", type=float, default=float(os.environ.get("EVAL_SECONDS", 260)))
    d.add_argument("--grace", type=float, default=float(os.environ.get("GRACE", 15)))
    d.add_argument("--part-bytes", type=int, default=int(os.environ.get("PART_BYTES", PART_BYTES)))
    d.add_argument("--work", default=os.environ.get("COHORT_WORK"))
    d.add_argument("--set", action="append", default=os.environ.get("SETS", "").split(),
                   help="psc sweep --set key=value (every job must pass the same)")
    u = sub.add_parser("unpack")
    common(u)
    u.add_argument("files_at")
    i = sub.add_parser("import-run")
    common(i)
    i.add_argument("label")
    i.add_argument("seed", type=int)
    i.add_argument("model_dir")
    i.add_argument("metrics")
    i.add_argument("--allocation", default=None)
    s = sub.add_parser("status")
    common(s)
    args = p.parse_args(argv)
    try:
        if args.cmd == "drive":
            return drive(args)
        if args.cmd == "unpack":
            return unpack(args)
        if args.cmd == "import-run":
            cohort = make_cohort(args)
            import_run(cohort, args.label, args.seed, Path(args.model_dir), Path(args.metrics),
                       Path(args.allocation) if args.allocation else None)
            return 0
        return show_status(args)
    except BadInput as err:
        print(f"cohort: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
