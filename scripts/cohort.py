#!/usr/bin/env python3
"""A cohort of paper-budget runs advanced one short GPU job at a time (docs/cohort.md).
Standard library only: it runs on the lent machine's Python and here.

    cohort.py drive   [--spec S] [--deadline SECONDS] …   on the lent machine (scripts/gpu_cohort.sh)
    cohort.py unpack  FILES_AT [--spec S] [--set K=V]…    here, after each job
    cohort.py import-run LABEL SEED MODEL_DIR METRICS [--allocation F] [--spec S]
    cohort.py status  [--spec S]                          here: where each run of the cohort stands
    cohort.py seal ARCHIVE | open-carry ARCHIVE DEST | check-run DIR
                                                          a carried run archive (scripts/gpu_long_run.sh)

The spec is a `psc sweep` spec (sweeps/comparison.toml); the order in which its runs are taken is
`<spec>.order` beside it (one `label/seed` a line), else the sweep's own run order. Each run is
trained and evaluated by `psc sweep SPEC --only-index I` (so a run is exactly the sweep's run),
interrupted by SIGTERM at the deadline (psc finishes the iteration, writes a compact checkpoint).

State, in two places:
  results/<sweep name>/<label>/seed_<s>/   committed: finished runs (the `psc model` directory's
      manifest.json, config.resolved.toml and eval/; metrics.jsonl.zst, the curves' key fields;
      allocation.jsonl.zst, the late-training window); checkpoints/ (the parameters, 4.7 MB) is
      git-ignored so that it does not travel with every job (results/README.md).
  .gpu/cohort/   carried to the next job: active/<label>__seed_<s>.tgz, the run in progress as a
      compact run dir (config, manifest, metrics, log, last checkpoint, late allocation window),
      with its sha256 beside it (<archive>.sha256); state.json, the last job unpacked here.

What a job returns in $OUT (at most --max-files files of ≤ 16 MiB): cohort_log.txt,
cohort_status.json (written last: a job that has it finished packing), cohort_active_<label>__seed_<s>
.tgz.part_* (15 MB parts) and one cohort_done_<label>__seed_<s>.tgz per run finished in the job
(model + metrics + late allocation, ≈ 5 MB). A job that could not return more stops and says so.

Nothing is taken on its name: every archive is checked against the sha256 recorded when it was
made, opened to its end, and its run dir checked (manifest, config, checkpoint; a finished run's
metrics and evaluation) and matched against the spec by `psc sweep --dry-run`'s own conflict rule
before anything in results/ or the carry dir is replaced (docs/cohort.md lists every check).
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import math
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
import tomllib
import zlib
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DEFAULT_SPEC = REPO / "sweeps" / "comparison.toml"
PART_BYTES = 15 * 1000 * 1000  # the device returns files up to 16 MiB
MAX_FILES = 8  # … and at most 8 of them
STATUS_FORMAT = 2
STATE_FORMAT = 1
# Fields of metrics.jsonl kept in results/ (prefixes end in "/"): what the report's curves show.
CURVE_FIELDS = ("iteration", "env_steps", "steps_per_s", "episode/", "cost/", "curriculum/", "safety/",
                "reward/total", "ppo/kl", "ppo/lr", "ppo/action_std", "loss/safety")
EXIT_BAD_INPUT = 2
# A label or sweep name: a plain file name, never `.`, `..` or a path.
NAME = r"[A-Za-z0-9_][A-Za-z0-9_.\-]*"
SHA256 = re.compile(r"[0-9a-f]{64}")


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
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise BadInput(f"sweep spec {spec}: {err}") from err
        self.name = raw.get("name")
        self.seeds = raw.get("seeds", [])
        methods = raw.get("methods", {})
        if not isinstance(self.name, str) or not isinstance(self.seeds, list) or not self.seeds \
                or not isinstance(methods, dict) or not methods:
            raise BadInput(f"sweep spec {spec}: needs name, seeds and [methods.*]")
        if not re.fullmatch(NAME, self.name):
            raise BadInput(f"sweep spec {spec}: name {self.name!r} is not a plain file name")
        if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in self.seeds):
            raise BadInput(f"sweep spec {spec}: seeds must be non-negative integers, not {self.seeds}")
        self.labels = sorted(methods)
        for label in self.labels:
            if not re.fullmatch(NAME, label):
                raise BadInput(f"sweep spec {spec}: [methods.{label}] is not a plain file name")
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
        for n, line in enumerate(read_text(path).splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            m = re.fullmatch(rf"({NAME})/(\d+)", line)
            if not m or (m[1], int(m[2])) not in every:
                raise BadInput(f"{path}:{n}: {line!r} is not a label/seed of {self.spec.name} "
                               f"(labels {', '.join(self.labels)}; seeds {self.seeds})")
            if (m[1], int(m[2])) in out:
                raise BadInput(f"{path}:{n}: {line!r} is listed twice")
            out.append((m[1], int(m[2])))
        return out + [r for r in every if r not in out]  # the rest after the listed ones

    def run_of(self, text, where: str) -> tuple[str, int]:
        """`label/seed` of this cohort's order, or bad input (a path such as `../13` is neither)."""
        m = re.fullmatch(rf"({NAME})/(\d+)", text) if isinstance(text, str) else None
        if not m or (m[1], int(m[2])) not in self.order:
            raise BadInput(f"{where}: {text!r} is not a run of {self.name} "
                           f"({', '.join(f'{a}/{b}' for a, b in self.order)})")
        return m[1], int(m[2])

    def result_dir(self, label: str, seed: int) -> Path:
        return self.results / label / f"seed_{seed}"

    def finished_in_results(self, label: str, seed: int) -> bool:
        return (self.result_dir(label, seed) / "eval" / "summary.json").is_file()

    def active_archives(self) -> dict[tuple[str, int], Path]:
        """The carried runs in progress (`active/<label>__seed_<s>.tgz`); anything else there that
        is not a file this tool writes is bad input: nothing guesses what it is."""
        d = self.carry / "active"
        out = {}
        for p in sorted(d.iterdir()) if d.is_dir() else []:
            if p.name.startswith(".") or p.name.endswith(".sha256"):
                continue  # this tool's own temporaries and sidecars
            key = run_key(p.name)
            if key is None or key not in self.order or p.name != f"{archive_name(*key)}.tgz":
                raise BadInput(f"{p}: not a run archive of {self.name} (<label>__seed_<s>.tgz); "
                               "move it out of the carry dir")
            out[key] = p
        return out


def run_key(name: str) -> tuple[str, int] | None:
    m = re.fullmatch(rf"(?:cohort_(?:active|done)_)?({NAME}?)__seed_(\d+)(?:\.tgz.*)?", name)
    return (m[1], int(m[2])) if m else None


def archive_name(label: str, seed: int) -> str:
    return f"{label}__seed_{seed}"


def run_text(key: tuple[str, int]) -> str:
    return f"{key[0]}/{key[1]}"


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise BadInput(f"{path}: cannot be read ({err})") from err


def read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


def load_json(path: Path, what: str):
    """`path` parsed, or bad input saying why."""
    text = read_text(path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise BadInput(f"{path}: {what} is not JSON ({err})") from err


def is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def configured_iterations(run_dir: Path) -> int | None:
    try:
        cfg = tomllib.loads((run_dir / "config.resolved.toml").read_text(encoding="utf-8"))
        return int(cfg["run"]["iterations"])
    except (OSError, KeyError, TypeError, ValueError, tomllib.TOMLDecodeError):
        return None


def run_state(run_dir: Path) -> dict:
    """What the device's run dir holds: new / started / trained / done, with its iteration."""
    manifest = read_json(run_dir / "manifest.json")
    if not isinstance(manifest, dict):
        return {"state": "new", "iteration": 0}
    it = manifest.get("iteration")
    it = it if is_int(it) else 0
    if not manifest.get("finished"):
        return {"state": "started", "iteration": it}
    summary = read_json(run_dir / "eval" / "summary.json")
    ck = (summary or {}).get("checkpoint", {}).get("iteration") if isinstance(summary, dict) else None
    if summary is not None and (ck is None or ck == it):
        return {"state": "done", "iteration": it}
    return {"state": "trained", "iteration": it}


# --------------------------------------------------------------------------------------------
# Checking what is carried: sha256 sidecars, archives, run dirs (both machines)
# --------------------------------------------------------------------------------------------


def sidecar(path: Path) -> Path:
    """`<archive>.sha256` beside it, in `sha256sum` form (`sha256sum -c` reads it too)."""
    return path.with_name(path.name + ".sha256")


def write_sidecar(path: Path, digest: str) -> Path:
    side = sidecar(path)
    tmp = side.with_name(f".{side.name}.tmp")
    tmp.write_text(f"{digest}  {path.name}\n", encoding="ascii")
    os.replace(tmp, side)
    return side


def recorded_sha256(path: Path) -> str:
    side = sidecar(path)
    if not side.is_file():
        raise BadInput(f"{path}: no {side.name} beside it, so nothing says it is whole; if it is "
                       f"the archive this tool made, `cohort.py seal {path}` checks it opens and "
                       "records its sha256")
    m = re.fullmatch(r"([0-9a-f]{64})  (\S+)\n?", read_text(side))
    if not m or m[2] != path.name:
        raise BadInput(f"{side}: not `<sha256>  {path.name}`")
    return m[1]


def check_sha256(path: Path, want: str, what: str) -> None:
    if not path.is_file():
        raise BadInput(f"{path}: missing ({what})")
    got = sha256(path)
    if got != want:
        raise BadInput(f"{path}: sha256 {got[:12]}… differs from the {want[:12]}… recorded in {what} "
                       "(a truncated, damaged or other file); nothing was changed")


def extract(archive: Path, dest: Path) -> None:
    """Unpack a .tgz into the empty dir `dest`, reading the gzip stream to its end first (a
    truncated or damaged archive fails its length/CRC check there, before any file is used)."""
    try:
        with gzip.open(archive, "rb") as g:
            while g.read(1 << 20):
                pass
        with tarfile.open(archive, "r:gz") as tar:
            tar.extractall(dest, filter="data")
    except (OSError, EOFError, zlib.error, tarfile.TarError) as err:
        raise BadInput(f"{archive}: does not open as a .tgz ({err}); nothing was changed") from err


def check_checkpoint(run_dir: Path, rel: str, digest: str | None, iteration: int) -> None:
    """`psc resume`'s check of the checkpoint a manifest names (cli/src/checkpoint.rs `verify`):
    its manifest is the one the run manifest records, and every file it lists has its sha256."""
    where = f"{run_dir}: checkpoint {rel}"
    if not re.fullmatch(r"checkpoints/iter_\d{6,}", rel):
        raise BadInput(f"{run_dir}: manifest names checkpoint {rel!r}, not checkpoints/iter_NNNNNN")
    ck = run_dir / rel
    mpath = ck / "manifest.json"
    if not mpath.is_file():
        raise BadInput(f"{where} is missing (its manifest.json is not there)")
    if digest is not None and sha256(mpath) != digest:
        raise BadInput(f"{where}: its manifest.json is not the one the run manifest records")
    cm = load_json(mpath, "the checkpoint manifest")
    files = cm.get("files") if isinstance(cm, dict) else None
    if not isinstance(files, dict) or not files or cm.get("iteration") != iteration:
        raise BadInput(f"{where}: its manifest lists no files or is not of iteration {iteration}")
    for name, want in files.items():
        p = Path(name)
        if p.is_absolute() or ".." in p.parts or not isinstance(want, str):
            raise BadInput(f"{where}: its manifest lists {name!r}")
        if not (ck / p).is_file():
            raise BadInput(f"{where}: {name} is missing")
        if sha256(ck / p) != want:
            raise BadInput(f"{where}: {name} has another sha256 than its manifest records (damaged)")


def check_run_dir(run_dir: Path, seed: int | None = None, need_checkpoint: bool = True) -> dict:
    """A run dir as `psc resume` reads it: manifest.json, the config it records (sha256) and the
    checkpoint it names (with every file's sha256). Past iteration 0 the checkpoint must be there
    unless `need_checkpoint` is false (a fake-backend model, which has no parameters to ship): then
    it is checked where present. Returns the manifest."""
    m = read_json(run_dir / "manifest.json")
    fields = {"iteration": is_int, "iterations_total": is_int, "seed": is_int, "finished":
              lambda v: isinstance(v, bool), "method": lambda v: isinstance(v, str),
              "config_sha256": lambda v: isinstance(v, str) and bool(SHA256.fullmatch(v))}
    if not isinstance(m, dict) or not all(ok(m.get(k)) for k, ok in fields.items()):
        raise BadInput(f"{run_dir}: no readable run manifest.json (with {', '.join(fields)})")
    cfg_path = run_dir / "config.resolved.toml"
    if not cfg_path.is_file() or sha256(cfg_path) != m["config_sha256"]:
        raise BadInput(f"{run_dir}: config.resolved.toml is missing or not the config its manifest "
                       "records (config_sha256)")
    try:
        cfg = tomllib.loads(read_text(cfg_path))
    except tomllib.TOMLDecodeError as err:
        raise BadInput(f"{cfg_path}: {err}") from err
    said = {"seed": cfg.get("seed"), "iterations_total": (cfg.get("run") or {}).get("iterations")}
    for k, v in said.items():
        if v is not None and v != m[k]:
            raise BadInput(f"{run_dir}: manifest.json has {k} {m[k]}, its config {v}")
    if seed is not None and m["seed"] != seed:
        raise BadInput(f"{run_dir}: a run of seed {m['seed']}, not {seed}")
    if not 0 <= m["iteration"] <= m["iterations_total"] or \
            (m["finished"] and m["iteration"] != m["iterations_total"]):
        raise BadInput(f"{run_dir}: manifest.json is at iteration {m['iteration']} of "
                       f"{m['iterations_total']} with finished = {m['finished']}")
    last = m.get("last_checkpoint")
    if m["iteration"] == 0 and last is None:
        pass  # not trained yet: nothing to check
    elif not isinstance(last, str):
        raise BadInput(f"{run_dir}: manifest.json is at iteration {m['iteration']} but names no checkpoint")
    elif need_checkpoint or (run_dir / last).exists():
        digest = m.get("last_checkpoint_sha256")
        check_checkpoint(run_dir, last, digest if isinstance(digest, str) else None, m["iteration"])
    return m


def carried_run(run_dir: Path, seed: int | None = None) -> dict:
    """check_run_dir of a run to carry: it must have trained (a checkpoint to resume from)."""
    m = check_run_dir(run_dir, seed)
    if m["iteration"] < 1:
        raise BadInput(f"{run_dir}: has no checkpoint yet (iteration 0): nothing to carry")
    return m


def open_carry(archive: Path, dest: Path, seed: int | None = None) -> dict:
    """A carried archive → `dest` (which must not exist), only once its sha256 matches the one
    recorded beside it, it opens to its end and the run dir inside checks; else bad input naming
    the archive, `dest` untouched. Returns the run manifest."""
    check_sha256(archive, recorded_sha256(archive), sidecar(archive).name)
    stage = dest.with_name(f".{dest.name}.incoming")
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    try:
        extract(archive, stage)
        try:
            m = carried_run(stage, seed)
        except BadInput as err:
            raise BadInput(f"{archive}: {err}") from err
        os.replace(stage, dest)
        return m
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def archived_run(archive: Path) -> dict:
    """The run manifest of the run dir in a carry archive, once the archive opens and that run dir
    checks (in a scratch dir beside it, removed after)."""
    with tempfile.TemporaryDirectory(dir=archive.parent, prefix=".check_") as tmp:
        extract(archive, Path(tmp))
        try:
            return carried_run(Path(tmp))
        except BadInput as err:
            raise BadInput(f"{archive}: {err}") from err


def seal(archive: Path) -> dict:
    """Check a freshly made carry archive (it opens; the run dir in it checks) and record its
    sha256 beside it. Returns the run manifest."""
    m = archived_run(archive)
    write_sidecar(archive, sha256(archive))
    return m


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
# The carry dir's state: which job was unpacked last (here; read on the device)
# --------------------------------------------------------------------------------------------


def read_state(cohort: Cohort) -> dict | None:
    """`.gpu/cohort/state.json`: {format, name, job: {seq, id}} of the last job unpacked here."""
    path = cohort.carry / "state.json"
    if not path.exists():
        return None
    s = load_json(path, "the carry state")
    job = s.get("job") if isinstance(s, dict) else None
    if not isinstance(job, dict) or s.get("format") != STATE_FORMAT or s.get("name") != cohort.name \
            or not is_int(job.get("seq")) or job["seq"] < 1 or not isinstance(job.get("id"), str):
        raise BadInput(f"{path}: not a carry state of cohort {cohort.name!r} "
                       "({format, name, job: {seq, id}}); restore it from the last unpack")
    return s


def write_state(cohort: Cohort, job: dict, carried: dict) -> None:
    path = cohort.carry / "state.json"
    tmp = path.with_name(".state.json.tmp")
    tmp.write_text(json.dumps({"format": STATE_FORMAT, "name": cohort.name,
                               "job": {"seq": job["seq"], "id": job["id"]},
                               "unpacked_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                               "carried": carried}, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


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
        m = re.match(rf"^(\d+)\s+({NAME})/seed_(\d+)\s", line)
        if m:
            index[(m[2], int(m[3]))] = int(m[1])
    missing = [run_text(k) for k in cohort.order if k not in index]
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


def pack_active(run_dir: Path, archive: Path) -> dict:
    """The run dir without its bulky logs and with only its last checkpoint → `archive` (checked
    and sealed: it opens and holds a run dir whose checkpoint verifies). Returns the manifest."""
    carried_run(run_dir)  # never pack a broken checkpoint into a good-looking archive
    manifest = read_json(run_dir / "manifest.json")
    last = manifest.get("last_checkpoint")
    merge_late_allocation(run_dir)
    tmp = archive.with_name(f"partial_{archive.name}")
    with tarfile.open(tmp, "w:gz") as tar:
        for p in sorted(run_dir.iterdir()):
            if p.name in ("allocation.jsonl", "tb", "checkpoints", "play") or p.name.startswith(("episodes", ".")):
                continue
            tar.add(p, arcname=p.name)
        if last:
            tar.add(run_dir / last, arcname=last)
    os.replace(tmp, archive)
    return seal(archive)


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


def take_carried(cohort: Cohort, index: dict, run_dir, work: Path) -> list[tuple[str, int]]:
    """What the previous job left: each carried archive is checked (sha256, opens, run dir and
    checkpoint) before it is used; a warm machine's own run dir is kept only if it checks and is
    at least as far. Bad input (exit 2, nothing run) names an archive that does not check."""
    carried = []
    for key, archive in cohort.active_archives().items():
        if key not in index:
            raise BadInput(f"{archive}: psc sweep lists no run {run_text(key)}")
        if cohort.finished_in_results(*key):
            log(f"{archive.name}: {run_text(key)} is already in {cohort.results}; archive ignored")
            continue
        d = run_dir(*key)
        incoming = d.with_name(f"{d.name}.carried")
        shutil.rmtree(incoming, ignore_errors=True)
        m = open_carry(archive, incoming, seed=key[1])
        if (d / "manifest.json").is_file():
            try:
                warm = check_run_dir(d, seed=key[1])["iteration"]
            except BadInput as err:
                warm = -1
                log(f"{run_text(key)}: this machine's run dir does not check ({err})")
            if warm >= m["iteration"]:
                log(f"{run_text(key)}: this warm machine still holds its run dir (iteration {warm} ≥ "
                    f"the carried {m['iteration']}); archive checked, not unpacked")
                shutil.rmtree(incoming)
                carried.append(key)
                continue
            aside = work / ".aside" / f"{archive_name(*key)}_{time.time_ns()}"
            aside.parent.mkdir(parents=True, exist_ok=True)
            os.replace(d, aside)
            log(f"{run_text(key)}: this machine's run dir (iteration {warm}) is behind the carried "
                f"{m['iteration']}: moved to {aside}")
        d.parent.mkdir(parents=True, exist_ok=True)
        os.replace(incoming, d)
        log(f"{run_text(key)}: unpacked the carried run dir at iteration {m['iteration']} "
            f"({archive.stat().st_size / 1e6:.1f} MB, sha256 checked)")
        carried.append(key)
    return carried


def drive(args) -> int:
    t0 = time.monotonic()
    # The deadline counts from the job's start (scripts/gpu_cohort.sh sets COHORT_T0, Unix time).
    try:
        job_start = float(os.environ.get("COHORT_T0") or time.time())
    except ValueError as err:
        raise BadInput(f"COHORT_T0={os.environ['COHORT_T0']!r} is not a Unix time") from err
    deadline = t0 + (job_start + args.deadline - time.time())
    cohort = make_cohort(args)
    if args.max_files < 4:
        raise BadInput(f"--max-files {args.max_files}: a job returns its log, its status, a finished "
                       "run and the run in progress: at least 4")
    psc, venv = os.environ.get("PSC", "psc"), os.environ.get("prefix") or None
    out = Path(os.environ.get("OUT", "out")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    stale = [p.name for p in out.iterdir() if p.name.startswith(("cohort_status", "cohort_done_", "cohort_active_"))]
    if stale:
        raise BadInput(f"{out} already holds {', '.join(sorted(stale))}: a job returns into an empty $OUT")
    scratch = args.work or (Path(os.environ["RUNS"]) / "cohort" if os.environ.get("RUNS") else None)
    if scratch is None:
        raise BadInput("no scratch dir: set RUNS (scripts/gpu_env.sh does) or COHORT_WORK / --work")
    work = Path(scratch).resolve()
    work.mkdir(parents=True, exist_ok=True)
    sets = [a for kv in args.set for a in ("--set", kv)]
    state = read_state(cohort)
    job = {"seq": state["job"]["seq"] + 1 if state else 1, "id": secrets.token_hex(8),
           "after": state["job"]["id"] if state else None}
    status = {"format": STATUS_FORMAT, "job": job, "sets": list(args.set),
              "spec": str(cohort.spec.relative_to(REPO)) if cohort.spec.is_relative_to(REPO) else str(cohort.spec),
              "name": cohort.name, "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
              "deadline_s": args.deadline, "max_files": args.max_files, "legs": [], "done": [],
              "active": None, "failed": [], "stopped": None,
              "order": [run_text(k) for k in cohort.order]}
    index = sweep_indices(psc, cohort, work, sets)

    def run_dir(label, seed):
        return work / cohort.name / label / f"seed_{seed}"

    carried = take_carried(cohort, index, run_dir, work)
    queue = carried + [k for k in cohort.order if k not in carried and not cohort.finished_in_results(*k)]
    log(f"{cohort.name}: job {job['seq']}; {len(cohort.order) - len(queue)} of {len(cohort.order)} runs "
        f"finished before this job; queue {', '.join(run_text(k) for k in queue) or '(empty)'}; "
        f"deadline {args.deadline:.0f} s")
    # Files this job returns: log + status + one per finished run + the parts of the run in
    # progress, at most --max-files. A run is started only while its outcome (a finished-run file,
    # or its parts: as many as the largest archive seen, 2 if none) still fits.
    sizes = [a.stat().st_size for a in cohort.active_archives().values()]
    reserve = max([1] + [math.ceil(1.2 * s / args.part_bytes) for s in sizes]) if sizes else 2
    if sizes and 2 + math.ceil(max(sizes) / args.part_bytes) > args.max_files:
        raise BadInput(f"the carried run ({max(sizes)} bytes) needs {math.ceil(max(sizes) / args.part_bytes)} "
                       f"parts of --part-bytes {args.part_bytes}: more than --max-files {args.max_files} "
                       "leaves beside the log and the status; nothing run")

    def carry_it(key) -> bool:
        return run_state(run_dir(*key))["iteration"] > 0  # iteration 0: nothing to carry yet

    active = None
    with open(out / "cohort_log.txt", "ab") as logfile:
        for label, seed in queue:
            d = run_dir(label, seed)
            before = run_state(d)
            if 2 + len(status["done"]) + reserve > args.max_files:
                status["stopped"] = "file limit"
                log(f"{label}/{seed}: {2 + len(status['done'])} files to return already, {reserve} more "
                    f"for this run would pass --max-files {args.max_files}: the rest next job")
                active = (label, seed) if carry_it((label, seed)) else None
                break
            if before["state"] != "done":
                # SIGTERM early enough that a run which ignores it is killed `grace` later and
                # there is still `pack_seconds` to pack: the job never runs past the deadline.
                left = deadline - time.monotonic() - args.pack_seconds - args.grace
                need = args.eval_seconds if before["state"] == "trained" else args.min_leg
                if left < need:
                    status["stopped"] = "deadline"
                    log(f"{label}/{seed}: {before['state']} at iteration {before['iteration']}; "
                        f"{left:.0f} s left < {need:.0f} s needed: stopping here")
                    active = (label, seed) if carry_it((label, seed)) else None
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
                    status["stopped"] = "deadline" if stopped else "failed"
                    if not stopped and rc not in (0, 130):
                        status["failed"].append({"run": f"{label}/{seed}", "rc": rc})
                        log(f"{label}/{seed}: FAILED (exit {rc}); see cohort_log.txt; stopping")
                    active = (label, seed) if carry_it((label, seed)) else None
                    break
            dest = out / f"cohort_done_{archive_name(label, seed)}.tgz"
            try:
                bundle_done(psc, venv, d, work, dest)
            except (RuntimeError, OSError) as err:
                dest.unlink(missing_ok=True)
                status["failed"].append({"run": f"{label}/{seed}", "error": str(err)})
                status["stopped"] = "failed"
                log(f"{label}/{seed}: {err}; the run dir travels on instead")
                active = (label, seed)
                break
            status["done"].append({"run": f"{label}/{seed}", "file": dest.name, "sha256": sha256(dest),
                                   "bytes": dest.stat().st_size, "iteration": run_state(d)["iteration"]})
            log(f"{label}/{seed}: finished and evaluated → {dest.name} ({dest.stat().st_size / 1e6:.1f} MB)")
        else:
            status["stopped"] = "queue empty"

    if active is not None:
        label, seed = active
        archive = work / f"{archive_name(label, seed)}.tgz"
        try:
            m = pack_active(run_dir(label, seed), archive)
        except BadInput as err:
            # The previous carry (if it is this run's) stays the one to resume: unpack keeps it.
            status["failed"].append({"run": f"{label}/{seed}", "error": f"not carried: {err}"})
            log(f"{label}/{seed}: NOT carried: {err}")
        else:
            parts = split(archive, out / f"cohort_active_{archive_name(label, seed)}", args.part_bytes)
            if 2 + len(status["done"]) + len(parts) > args.max_files:
                for p in parts:
                    p.unlink()
                status["failed"].append({"run": f"{label}/{seed}", "error": f"not carried: {len(parts)} "
                                         f"parts would pass --max-files {args.max_files}"})
                log(f"{label}/{seed}: NOT carried: {len(parts)} parts would pass --max-files")
            else:
                status["active"] = {"run": f"{label}/{seed}", **run_state(run_dir(label, seed)),
                                    "iteration": m["iteration"], "sha256": sha256(archive),
                                    "bytes": archive.stat().st_size,
                                    "parts": [{"file": p.name, "sha256": sha256(p), "bytes": p.stat().st_size}
                                              for p in parts]}
                log(f"{label}/{seed}: packed for the next job at iteration {m['iteration']} in "
                    f"{len(parts)} part(s), {archive.stat().st_size / 1e6:.1f} MB (archive checked)")
    status["seconds"] = round(time.monotonic() - t0, 1)
    status["seconds_since_job_start"] = round(time.time() - job_start, 1)
    remaining = [run_text(k) for k in cohort.order if not cohort.finished_in_results(*k)
                 and run_text(k) not in [d["run"] for d in status["done"]]]
    status["remaining"] = remaining
    tmp = out / "partial_cohort_status.json"
    tmp.write_text(json.dumps(status, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, out / "cohort_status.json")
    log(f"job {job['seq']} done in {status['seconds']} s of {args.deadline:.0f}: {len(status['done'])} "
        f"finished here, active {status['active']['run'] if status['active'] else 'none'}, "
        f"{len(remaining)} to go")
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


def find_psc() -> str:
    """The `psc` binary that says whether a run is the spec's ($PSC, $PSC_BIN, target/release/psc, PATH)."""
    for cand in (os.environ.get("PSC"), os.environ.get("PSC_BIN"), REPO / "target" / "release" / "psc",
                 shutil.which("psc")):
        if cand and Path(cand).is_file():
            return str(cand)
    raise BadInput("no psc binary to check runs against the spec: build it (cargo build --release) "
                   "or set PSC=path/to/psc")


def toml_literal(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    raise BadInput(f"a [runtime] value {v!r} that is not a scalar")


def spec_verdict(cohort: Cohort, key: tuple[str, int], run_dir: Path, sets: list[str]) -> str:
    """What `psc sweep SPEC --dry-run` says of this run dir as the spec's run `key`: its own rule
    (seed, iterations, every override, every key of the resolved config) decides whether the run
    is the cohort's. Only `[runtime]` (platform, memory, compilation cache: where it ran, not what
    it trained) is taken as the run's own, passed as `--set`s."""
    with tempfile.TemporaryDirectory(prefix="cohort_spec_") as tmp:
        stage = Path(tmp) / cohort.name / key[0] / f"seed_{key[1]}"
        (stage / "eval").mkdir(parents=True)
        for name in ("manifest.json", "config.resolved.toml", "eval/summary.json"):
            if (run_dir / name).is_file():
                shutil.copy2(run_dir / name, stage / name)
        try:
            runtime = tomllib.loads(read_text(run_dir / "config.resolved.toml")).get("runtime") or {}
        except tomllib.TOMLDecodeError as err:
            raise BadInput(f"{run_dir / 'config.resolved.toml'}: {err}") from err
        own = [a for k, v in sorted(runtime.items()) for a in ("--set", f"runtime.{k}={toml_literal(v)}")]
        cmd = [find_psc(), "sweep", str(cohort.spec), "--out", tmp, "--dry-run",
               *[a for kv in sets for a in ("--set", kv)], *own]
        out = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PSC_PROGRESS": "plain"})
        if out.returncode != 0:
            raise BadInput(f"`psc sweep {cohort.spec.name} --dry-run` failed ({out.returncode}): "
                           f"{out.stderr.strip()[-400:]}")
        for line in out.stdout.splitlines():
            m = re.match(rf"^\d+\s+{re.escape(key[0])}/seed_{key[1]}\s+(.*)$", line)
            if m and str(stage) in m[1]:
                return m[1][:m[1].rindex(str(stage))].strip()
    raise BadInput(f"psc sweep --dry-run of {cohort.spec.name} lists no run {run_text(key)}")


def check_finished_run(cohort: Cohort, key: tuple[str, int], model_dir: Path, metrics: Path,
                       allocation: Path | None, sets: list[str]) -> dict:
    """A finished run is known by its content: the model dir (manifest, its config, its checkpoint
    where the backend has parameters), its metrics.jsonl and eval/summary.json are one run, and
    that run is the spec's `key`. Returns {"manifest", "rows", "allocation"}; bad input otherwise."""
    label, seed = key
    if not model_dir.is_dir():
        raise BadInput(f"{model_dir}: not a directory")
    summary_path = model_dir / "eval" / "summary.json"
    if not summary_path.is_file():
        raise BadInput(f"{model_dir}: no eval/summary.json (not an evaluated run)")
    summary = load_json(summary_path, "the evaluation summary")
    if not isinstance(summary, dict):
        raise BadInput(f"{summary_path}: not an evaluation summary")
    fake = summary.get("backend") == "fake"
    m = check_run_dir(model_dir, seed=seed, need_checkpoint=not fake)
    it = m["iteration"]
    if not m["finished"]:
        raise BadInput(f"{model_dir}: trained to iteration {it} of {m['iterations_total']}, not finished")
    ck = summary.get("checkpoint") if isinstance(summary.get("checkpoint"), dict) else {}
    cfg = summary.get("config") if isinstance(summary.get("config"), dict) else {}
    for what, have, want in (("checkpoint_id", summary.get("checkpoint_id"), f"iter_{it:06d}"),
                             ("checkpoint.iteration", ck.get("iteration", it), it),
                             ("checkpoint.env_steps", ck.get("env_steps", m.get("env_steps")), m.get("env_steps")),
                             ("config.seed", cfg.get("seed"), m["seed"]),
                             ("config.method", cfg.get("method"), m["method"])):
        if have != want:
            raise BadInput(f"{summary_path}: {what} is {have!r}, the run's manifest says {want!r}: "
                           "the evaluation of another run")
    if not metrics.is_file():
        raise BadInput(f"{metrics} does not exist")
    rows = []
    try:
        opener = gzip.open if metrics.suffix == ".gz" else open
        with opener(metrics, "rt", encoding="utf-8") as f:
            for n, line in enumerate(f, 1):
                if line.strip():
                    row = json.loads(line)
                    if not isinstance(row, dict):
                        raise BadInput(f"{metrics}:{n}: not a metrics row")
                    rows.append(row)
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise BadInput(f"{metrics}: not a metrics.jsonl ({err})") from err
    if [r.get("iteration") for r in rows] != list(range(it)) or \
            (rows and rows[-1].get("env_steps", m.get("env_steps")) != m.get("env_steps")):
        raise BadInput(f"{metrics}: iterations {rows[0].get('iteration') if rows else '-'}…"
                       f"{rows[-1].get('iteration') if rows else '-'} ({len(rows)} rows) ending at env "
                       f"step {rows[-1].get('env_steps') if rows else '-'}: not the metrics of this run "
                       f"(iterations 0…{it - 1}, {m.get('env_steps')} env steps)")
    lines = []
    if allocation is not None and allocation.is_file():
        first = late_window_first(it)
        try:
            opener = gzip.open if allocation.suffix == ".gz" else open
            with opener(allocation, "rt", encoding="utf-8") as f:
                for n, line in enumerate(f, 1):
                    if line.strip():
                        a = json.loads(line).get("iteration")
                        if not is_int(a) or not first <= a < it:
                            raise BadInput(f"{allocation}:{n}: iteration {a!r} is outside this run's late "
                                           f"window ({first}…{it - 1})")
                        lines.append(line if line.endswith("\n") else line + "\n")
        except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError, AttributeError) as err:
            raise BadInput(f"{allocation}: not allocation lines ({err})") from err
    verdict = spec_verdict(cohort, key, model_dir, sets)
    if not verdict.startswith("done"):
        raise BadInput(f"{model_dir} is not the finished run {label}/{seed} of {cohort.spec.name}: "
                       f"psc sweep --dry-run says {verdict}")
    return {"manifest": m, "rows": rows, "allocation": lines}


def stage_result(cohort: Cohort, key: tuple[str, int], model_dir: Path, run: dict, work: Path) -> Path | None:
    """The results dir of a checked run, built in `work`; None if results/ already has it (the
    same evaluation). A different evaluation already there is bad input: never replaced."""
    dest = cohort.result_dir(*key)
    summary = model_dir / "eval" / "summary.json"
    if (dest / "eval" / "summary.json").is_file():
        if sha256(dest / "eval" / "summary.json") == sha256(summary):
            return None
        raise BadInput(f"{dest} already holds a different evaluation of {run_text(key)}; "
                       "move it away first if this one should replace it")
    stage = work / f"{archive_name(*key)}.result"
    stage.mkdir(parents=True)
    for name in ("manifest.json", "config.resolved.toml"):
        shutil.copy2(model_dir / name, stage / name)
    shutil.copytree(model_dir / "eval", stage / "eval")
    if (model_dir / "checkpoints").is_dir():  # git-ignored: the parameters stay on this machine
        shutil.copytree(model_dir / "checkpoints", stage / "checkpoints")
    write_zst_or_plain([json.dumps(curve_fields(r), separators=(",", ":")) + "\n" for r in run["rows"]],
                       stage / "metrics.jsonl")
    if run["allocation"]:
        write_zst_or_plain(run["allocation"], stage / "allocation.jsonl")
    return stage


def install_result(cohort: Cohort, key: tuple[str, int], stage: Path) -> Path:
    """stage → results/<name>/<label>/seed_<s>/. What was there (no evaluation: an interrupted
    import, or the git-ignored checkpoints/ left by a checkout) is replaced, but its
    checkpoints are kept: each one the new dir lacks is moved in, never deleted."""
    dest = cohort.result_dir(*key)
    dest.parent.mkdir(parents=True, exist_ok=True)
    if dest.exists():
        old_ck = dest / "checkpoints"
        if old_ck.is_dir():
            (stage / "checkpoints").mkdir(exist_ok=True)
            for ck in sorted(old_ck.iterdir()):
                target = stage / "checkpoints" / ck.name
                if target.exists():
                    target = stage / "checkpoints" / f"{ck.name}.previous_{time.time_ns()}"
                os.replace(ck, target)
                log(f"{run_text(key)}: kept the checkpoint {ck.name} that was in {dest}")
        old = dest.with_name(f".{dest.name}.replaced_{time.time_ns()}")
        os.replace(dest, old)
        os.replace(stage, dest)
        shutil.rmtree(old)  # its tracked files are in git; its parameters were moved over
    else:
        os.replace(stage, dest)
    size = sum(p.stat().st_size for p in dest.rglob("*") if p.is_file() and "checkpoints" not in p.parts)
    log(f"{run_text(key)}: → {dest} ({size / 1e3:.0f} kB committed; checkpoints/ git-ignored)")
    return dest


def import_run(cohort: Cohort, label: str, seed: int, model_dir: Path, metrics: Path,
               allocation: Path | None, sets: list[str]) -> Path:
    """A finished, evaluated run (its `psc model` dir, metrics.jsonl and late allocation lines)
    → results/<name>/<label>/seed_<s>/, once it checks as that run of the spec."""
    key = cohort.run_of(f"{label}/{seed}", "import-run")
    run = check_finished_run(cohort, key, model_dir, metrics, allocation, sets)
    dest = cohort.result_dir(*key)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=dest.parent, prefix=".importing_") as tmp:
        stage = stage_result(cohort, key, model_dir, run, Path(tmp))
        if stage is None:
            log(f"{run_text(key)}: already in {dest} (same evaluation)")
            return dest
        return install_result(cohort, key, stage)


def parse_status(path: Path, cohort: Cohort, sets: list[str]) -> dict:
    """cohort_status.json, checked whole: its shape, its runs (runs of this cohort's order), its
    file names (what the driver names them), parts numbered in order. Bad input otherwise."""
    s = load_json(path, "the job's status")
    where = str(path)
    if not isinstance(s, dict):
        raise BadInput(f"{where}: not a job status (a JSON object), but {type(s).__name__}")
    if s.get("format") != STATUS_FORMAT:
        raise BadInput(f"{where}: format {s.get('format')!r}, this unpack reads {STATUS_FORMAT} "
                       "(a job of another driver version)")
    if s.get("name") != cohort.name:
        raise BadInput(f"{where}: of cohort {s.get('name')!r}, not {cohort.name!r}")
    job = s.get("job")
    if not isinstance(job, dict) or not is_int(job.get("seq")) or job["seq"] < 1 or \
            not isinstance(job.get("id"), str) or not (job.get("after") is None or isinstance(job["after"], str)):
        raise BadInput(f"{where}: job is not {{seq, id, after}}")
    if s.get("sets") != list(sets):
        raise BadInput(f"{where}: the job ran with --set {s.get('sets')}, this unpack has {list(sets)}; "
                       "pass the same --set (a cohort has one config)")

    def sha(v, what):
        if not isinstance(v, str) or not SHA256.fullmatch(v):
            raise BadInput(f"{where}: {what} has no sha256")
        return v

    done = s.get("done")
    if not isinstance(done, list):
        raise BadInput(f"{where}: done is not a list")
    seen = set()
    for i, d in enumerate(done):
        if not isinstance(d, dict):
            raise BadInput(f"{where}: done[{i}] is not an object")
        key = cohort.run_of(d.get("run"), f"{where}: done[{i}].run")
        if key in seen:
            raise BadInput(f"{where}: {run_text(key)} is listed twice in done")
        seen.add(key)
        if d.get("file") != f"cohort_done_{archive_name(*key)}.tgz":
            raise BadInput(f"{where}: done[{i}].file is {d.get('file')!r}, not the file of {run_text(key)}")
        sha(d.get("sha256"), f"done[{i}]")
        d["key"] = key
    a = s.get("active")
    if a is not None:
        if not isinstance(a, dict):
            raise BadInput(f"{where}: active is neither null nor an object")
        key = cohort.run_of(a.get("run"), f"{where}: active.run")
        if key in seen:
            raise BadInput(f"{where}: {run_text(key)} is both finished and in progress")
        if not is_int(a.get("iteration")) or a["iteration"] < 1:
            raise BadInput(f"{where}: active.iteration is {a.get('iteration')!r}")
        sha(a.get("sha256"), "active")
        parts = a.get("parts")
        if not isinstance(parts, list) or not parts:
            raise BadInput(f"{where}: active lists no parts")
        for i, p in enumerate(parts):
            want = f"cohort_active_{archive_name(*key)}.tgz.part_{i:02d}"
            if not isinstance(p, dict) or p.get("file") != want:
                raise BadInput(f"{where}: active.parts[{i}] is {p.get('file') if isinstance(p, dict) else p!r}, "
                               f"expected {want} (parts missing or out of order)")
            sha(p.get("sha256"), f"active.parts[{i}]")
        a["key"] = key
    return s


def archive_iteration(path: Path) -> int | None:
    """The iteration of the run manifest inside a carried archive (None if it cannot be read)."""
    try:
        with tarfile.open(path, "r:gz") as tar:
            f = tar.extractfile("manifest.json")
            it = json.loads(f.read()).get("iteration") if f else None
    except (OSError, EOFError, zlib.error, tarfile.TarError, KeyError, json.JSONDecodeError, AttributeError):
        return None
    return it if is_int(it) else None


def restore_interrupted(cohort: Cohort) -> None:
    """An unpack killed between moving the old carry aside (`.old_<archive>`) and removing it:
    an archive whose place is still empty goes back (the state before that unpack); one whose
    place holds the new archive is left for the user to remove once `status` shows the carry."""
    d = cohort.carry / "active"
    for old in sorted(d.glob(".old_*.tgz")) if d.is_dir() else []:
        place = d / old.name[len(".old_"):]
        if place.exists():
            log(f"carry: {old.name} is left from an interrupted unpack; {place.name} replaced it")
            continue
        if old.with_name(old.name + ".sha256").exists():
            os.replace(old.with_name(old.name + ".sha256"), sidecar(place))
        os.replace(old, place)
        log(f"carry: {place.name} restored (an unpack was interrupted after moving it aside)")


def unpack(args) -> int:
    """A job's returned files → results/ (finished runs) and the carry dir (the run in progress).
    Everything is checked first; only then is anything replaced, the old carry moved aside until
    the new one is in place and verified. Bad input: exit 2 and nothing changed."""
    cohort = make_cohort(args)
    src = Path(args.files_at)
    if not src.is_dir():
        raise BadInput(f"{src} is not a directory")
    restore_interrupted(cohort)
    carried = cohort.active_archives()
    state = read_state(cohort)
    status_path = src / "cohort_status.json"
    present = sorted(p.name for p in src.iterdir() if p.name.startswith(("cohort_done_", "cohort_active_")))
    status = parse_status(status_path, cohort, args.set) if status_path.exists() else None
    if status is None:
        done = []
        for name in present:
            key = run_key(name)
            if not name.startswith("cohort_done_") or key is None or key not in cohort.order \
                    or name != f"cohort_done_{archive_name(*key)}.tgz":
                continue  # parts of a run in progress without their status: unusable, left alone
            done.append({"file": name, "key": key, "sha256": None})
        if not done:
            raise BadInput(f"{src} has no cohort_status.json and no finished run: the job ended before "
                           f"packing; nothing changed (the next job resumes from {cohort.carry})")
        log(f"{src} has no cohort_status.json (the job did not finish packing): its finished runs are "
            f"checked by their content and imported; the carry dir {cohort.carry} is left as it was")
    else:
        job = status["job"]
        if state is not None:
            last = state["job"]
            if job["seq"] <= last["seq"]:
                same = " (the same job again)" if job["id"] == last["id"] else \
                    " (an older job, or one started from the same carry as a job already unpacked)"
                raise BadInput(f"{status_path}: job {job['seq']} is not newer than job {last['seq']}, the "
                               f"last unpacked into {cohort.carry}{same}; nothing changed")
            if job["after"] != last["id"]:
                raise BadInput(f"{status_path}: job {job['seq']} started from another carry than the one "
                               f"in {cohort.carry} (job {last['seq']}); nothing changed")
        elif job["after"] is not None:
            raise BadInput(f"{status_path}: job {job['seq']} follows a job that was never unpacked into "
                           f"{cohort.carry} (it has no state.json); nothing changed")
        done = status["done"]
        listed = {d["file"] for d in done} | {p["file"] for p in (status["active"] or {}).get("parts", [])}
        for name in present:
            if name not in listed:
                raise BadInput(f"{src / name}: not listed in {status_path.name} (a file of another job?); "
                               "nothing changed")
        missing = [d["file"] for d in done if not (src / d["file"]).is_file()] + \
            [p["file"] for p in (status["active"] or {}).get("parts", []) if not (src / p["file"]).is_file()]
        if missing:
            raise BadInput(f"{src}: {', '.join(missing)} listed in {status_path.name} but not there "
                           "(the device returns at most 8 files: fetch them all); nothing changed")

    active_dir = cohort.carry / "active"
    active_dir.mkdir(parents=True, exist_ok=True)
    cohort.results.mkdir(parents=True, exist_ok=True)
    incoming = None
    # Staged beside what they replace (one file system: each replacement is a rename).
    with tempfile.TemporaryDirectory(dir=cohort.results, prefix=".unpacking_") as tmp:
        tmp = Path(tmp)
        try:
            # 1. Every finished run: its file's sha256, opened, checked by its content.
            results = []
            for d in done:
                f, key = src / d["file"], d["key"]
                if d["sha256"] is not None:
                    check_sha256(f, d["sha256"], status_path.name)
                t = tmp / archive_name(*key)
                t.mkdir()
                extract(f, t)
                try:
                    run = check_finished_run(cohort, key, t / "model", t / "metrics.jsonl",
                                             t / "allocation_late.jsonl", args.set)
                    stage = stage_result(cohort, key, t / "model", run, tmp / "results")
                except BadInput as err:
                    raise BadInput(f"{f}: {err}") from err
                results.append((key, stage))
            # 2. The run in progress: parts → the joined archive, its recorded sha256, opened, its
            #    run dir and checkpoint checked, the spec's run, never behind what is carried now.
            a = status["active"] if status else None
            if a:
                key = a["key"]
                for p in a["parts"]:
                    check_sha256(src / p["file"], p["sha256"], status_path.name)
                incoming = active_dir / f".incoming_{archive_name(*key)}.tgz"
                with open(incoming, "wb") as w:
                    for p in a["parts"]:
                        with open(src / p["file"], "rb") as r:
                            shutil.copyfileobj(r, w)
                got = sha256(incoming)
                if got != a["sha256"]:
                    raise BadInput(f"{src}: the joined {archive_name(*key)}.tgz has sha256 {got[:12]}…, "
                                   f"{status_path.name} records {a['sha256'][:12]}…; nothing changed")
                t = tmp / "active"
                t.mkdir()
                extract(incoming, t)
                try:
                    m = carried_run(t, seed=key[1])
                except BadInput as err:
                    raise BadInput(f"the joined {archive_name(*key)}.tgz: {err}") from err
                if m["iteration"] != a["iteration"]:
                    raise BadInput(f"the joined {archive_name(*key)}.tgz is at iteration {m['iteration']}, "
                                   f"{status_path.name} says {a['iteration']}")
                verdict = spec_verdict(cohort, key, t, args.set)
                if verdict.startswith(("CONFLICT", "new", "restart")):
                    raise BadInput(f"the joined {archive_name(*key)}.tgz is not the run {run_text(key)} of "
                                   f"{cohort.spec.name}: psc sweep --dry-run says {verdict}")
                if key in carried:
                    old = archive_iteration(carried[key])
                    if old is not None and old > m["iteration"]:
                        raise BadInput(f"{run_text(key)}: this job carries it at iteration {m['iteration']}, "
                                       f"{carried[key]} is at {old}: never moved backwards; nothing changed")
            if status is not None:
                finished = {d["key"] for d in done}
                for key, path in carried.items():
                    if key not in finished and not (a and a["key"] == key) and \
                            not cohort.finished_in_results(key[0], key[1]):
                        log(f"carry: {path.name} is neither finished nor carried on by this job: kept")
        except BaseException:
            if incoming is not None:
                incoming.unlink(missing_ok=True)
            raise

        # Everything checked: now replace. Finished runs first (so that a run never leaves the
        # carry before it is in results/), then the carry: old archives aside, the new one in.
        for key, stage in results:
            if stage is None:
                log(f"{run_text(key)}: already in {cohort.result_dir(*key)} (same evaluation)")
            else:
                install_result(cohort, key, stage)
        if status is None:
            return 0
        aside = []
        for key, path in carried.items():
            superseded = a and a["key"] == key
            if superseded or cohort.finished_in_results(*key):
                moved = active_dir / f".old_{path.name}"
                os.replace(path, moved)
                side = sidecar(path)
                if side.exists():
                    os.replace(side, active_dir / f".old_{side.name}")
                aside.append(moved)
        new_state = {}
        if a:
            new = active_dir / f"{archive_name(*a['key'])}.tgz"
            os.replace(incoming, new)
            write_sidecar(new, a["sha256"])
            if sha256(new) != a["sha256"]:  # pragma: no cover - the disk lost it under us
                raise BadInput(f"{new}: changed while being installed; the previous carry is in {aside}")
            new_state[new.name] = {"run": run_text(a["key"]), "iteration": a["iteration"], "sha256": a["sha256"]}
            log(f"carry: {new} ({new.stat().st_size / 1e6:.1f} MB; {a.get('state')} at iteration "
                f"{a['iteration']}; sha256 checked)")
        write_state(cohort, status["job"], new_state)
        for moved in aside:
            moved.unlink()
            (active_dir / f"{moved.name}.sha256").unlink(missing_ok=True)
            if not (a and moved.name == f".old_{archive_name(*a['key'])}.tgz"):
                log(f"carry: removed {moved.name[5:]} (finished, in {cohort.results})")
    left = [r for r in cohort.order if not cohort.finished_in_results(*r)]
    log(f"{cohort.name}: job {status['job']['seq']} unpacked; {len(cohort.order) - len(left)} of "
        f"{len(cohort.order)} runs in {cohort.results}; next: "
        f"{', '.join(run_text(k) for k in left[:3]) or 'nothing, the cohort is complete'}")
    return 0


def show_status(args) -> int:
    cohort = make_cohort(args)
    active = cohort.active_archives()
    state = read_state(cohort)
    print(f"{cohort.name}: last job unpacked: {state['job']['seq'] if state else 'none'}")
    for label, seed in cohort.order:
        d = cohort.result_dir(label, seed)
        if cohort.finished_in_results(label, seed):
            s = read_json(d / "eval" / "summary.json") or {}
            pct = s.get("mean_success_pct") if isinstance(s, dict) else None
            what = f"finished, mean success {pct:.2f} %" if isinstance(pct, (int, float)) else "finished"
        elif (label, seed) in active:
            p = active[(label, seed)]
            what = f"in progress at iteration {archive_iteration(p)} ({p})"
            if not sidecar(p).is_file():
                what += f"; no {sidecar(p).name}: `cohort.py seal {p}` before the next job"
        else:
            what = "to do"
        print(f"{label}/{seed}: {what}")
    return 0


def make_cohort(args) -> Cohort:
    return Cohort(Path(args.spec), results=Path(args.results) if args.results else None,
                  carry=Path(args.carry) if args.carry else None)


class Parser(argparse.ArgumentParser):
    """argparse with its errors as one `cohort:` line (exit 2), like every other bad input."""

    def error(self, message):
        raise BadInput(f"{self.prog.split()[-1]}: {message}")


def env_number(name: str, default: float, kind=float):
    text = os.environ.get(name)
    if not text:
        return default
    try:
        return kind(text)
    except ValueError as err:
        raise BadInput(f"{name}={text!r} is not a number") from err


def main(argv=None) -> int:
    try:
        return run(argv)
    except BadInput as err:
        print(f"cohort: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as err:  # a path that cannot be read or written: said in one line too
        print(f"cohort: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT


def run(argv) -> int:
    p = Parser(prog="cohort.py", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=Parser)

    def common(q):
        q.add_argument("--spec", default=str(DEFAULT_SPEC))
        q.add_argument("--carry", default=None, help="carry dir (default .gpu/cohort)")
        q.add_argument("--results", default=None, help="finished runs (default results/<sweep name>)")

    d = sub.add_parser("drive")
    common(d)
    d.add_argument("--deadline", type=float, default=env_number("DEADLINE", 540))
    d.add_argument("--pack-seconds", type=float, default=env_number("PACK_SECONDS", 30))
    d.add_argument("--min-leg", type=float, default=env_number("MIN_LEG", 150))
    d.add_argument("--eval-seconds", type=float, default=env_number("EVAL_SECONDS", 260))
    d.add_argument("--grace", type=float, default=env_number("GRACE", 15))
    d.add_argument("--part-bytes", type=int, default=env_number("PART_BYTES", PART_BYTES, int))
    d.add_argument("--max-files", type=int, default=env_number("MAX_FILES", MAX_FILES, int),
                   help="files the device returns at most (8)")
    d.add_argument("--work", default=os.environ.get("COHORT_WORK"))
    d.add_argument("--set", action="append", default=os.environ.get("SETS", "").split(),
                   help="psc sweep --set key=value (every job must pass the same)")
    u = sub.add_parser("unpack")
    common(u)
    u.add_argument("files_at")
    u.add_argument("--set", action="append", default=[], help="the --set the jobs ran with")
    i = sub.add_parser("import-run")
    common(i)
    i.add_argument("label")
    i.add_argument("seed", type=int)
    i.add_argument("model_dir")
    i.add_argument("metrics")
    i.add_argument("--allocation", default=None)
    i.add_argument("--set", action="append", default=[], help="the --set the cohort runs with")
    s = sub.add_parser("status")
    common(s)
    q = sub.add_parser("seal", help="check a run archive opens and record its sha256 beside it")
    q.add_argument("archive")
    q.add_argument("--check", action="store_true",
                   help="check it against the sha256 already beside it instead; write nothing")
    o = sub.add_parser("open-carry", help="a checked run archive → DEST (a new dir)")
    o.add_argument("archive")
    o.add_argument("dest")
    c = sub.add_parser("check-run", help="check a run dir as psc resume would read it")
    c.add_argument("run_dir")
    args = p.parse_args(argv)
    if args.cmd == "drive":
        return drive(args)
    if args.cmd == "unpack":
        return unpack(args)
    if args.cmd == "import-run":
        cohort = make_cohort(args)
        import_run(cohort, args.label, args.seed, Path(args.model_dir), Path(args.metrics),
                   Path(args.allocation) if args.allocation else None, args.set)
        return 0
    if args.cmd == "seal":
        archive = Path(args.archive)
        if not archive.is_file():
            raise BadInput(f"{archive} does not exist")
        if args.check:
            check_sha256(archive, recorded_sha256(archive), sidecar(archive).name)
            m = archived_run(archive)
            log(f"{archive}: sha256 as recorded, opens, run at iteration {m['iteration']} checks")
            return 0
        m = seal(archive)
        log(f"{archive}: opens, run at iteration {m['iteration']}; sha256 → {sidecar(archive).name}")
        return 0
    if args.cmd == "open-carry":
        archive, dest = Path(args.archive), Path(args.dest)
        if not archive.is_file():
            raise BadInput(f"{archive} does not exist")
        if dest.exists():
            raise BadInput(f"{dest} exists: open-carry unpacks into a new dir only")
        m = open_carry(archive, dest)
        log(f"{archive}: sha256 and run dir checked (iteration {m['iteration']}) → {dest}")
        return 0
    if args.cmd == "check-run":
        m = check_run_dir(Path(args.run_dir))
        print(f"{args.run_dir}: iteration {m['iteration']} of {m['iterations_total']}, checkpoint checked")
        return 0
    return show_status(args)


if __name__ == "__main__":
    sys.exit(main())
