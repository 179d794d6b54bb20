"""Shared fixtures for the cross-language integration tests: the `psc` binary and the repo.

The binary is `$PSC_BIN` if set (the Makefile sets it), else the newest of
`$CARGO_TARGET_DIR|target/{release,debug}/psc`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

# Fields of metrics.jsonl that measure time (they differ between otherwise identical runs).
TIMING_FIELDS = ("wall_time", "iteration_seconds", "steps_per_s", "python_seconds", "rust_seconds")


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: drives the real JAX pipeline (XLA compiles); `-m \"not slow\"` (make test-fast) "
        "leaves it out (docs/testing.md)")


def pytest_collection_modifyitems(items):
    """Slow tests first, the others in their order: pytest-xdist hands them out in this order
    (make's --dist loadgroup), and the long ones started first end together."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


def find_psc() -> Path:
    if os.environ.get("PSC_BIN"):
        return Path(os.environ["PSC_BIN"])
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    found = [p for p in (target / "release" / "psc", target / "debug" / "psc") if p.is_file()]
    if not found:
        raise RuntimeError(f"no psc binary under {target}; run `make build` or set PSC_BIN")
    return max(found, key=lambda p: p.stat().st_mtime)


@pytest.fixture(scope="session")
def psc() -> Path:
    return find_psc()


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


# The tests that need a trained quickstart run (train's run dir, SIGKILL/resume's uninterrupted
# reference, eval, export, play) share one: they run in one xdist worker (make's --dist loadgroup),
# which trains it once, instead of one `psc train` each (docs/testing.md).
QUICKSTART_RUN = pytest.mark.xdist_group("quickstart_run")
QUICKSTART_RUN_ARGS = ("--set", "run.iterations=5", "--set", "run.checkpoint_every=2")


@pytest.fixture(scope="session")
def quickstart_run_trained(psc, tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """(run dir, the finished process) of `psc train --config configs/quickstart.toml` with
    QUICKSTART_RUN_ARGS, trained once per process. Read it only: `quickstart_run` is a copy."""
    run = tmp_path_factory.mktemp("quickstart_run") / "run"
    proc = run_psc(psc, "train", "--config", str(REPO / "configs/quickstart.toml"), "--out", str(run),
                   "--venv", sys.prefix, *QUICKSTART_RUN_ARGS)
    return run, proc


@pytest.fixture
def quickstart_run(quickstart_run_trained, tmp_path) -> Path:
    """This test's own copy (tmp_path/run) of the quickstart run of `quickstart_run_trained`."""
    return Path(shutil.copytree(quickstart_run_trained[0], tmp_path / "run"))


def run_psc(psc: Path, *args: str, cwd: Path | None = None, env: dict | None = None,
            check_code: int | None = 0, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run psc; assert its exit code (unless check_code is None)."""
    full_env = dict(os.environ)
    full_env.setdefault("PSC_PROGRESS", "plain")
    full_env.update(env or {})
    start = time.monotonic()
    proc = subprocess.run([str(psc), *args], cwd=cwd, env=full_env, capture_output=True, text=True,
                          timeout=timeout)
    if os.environ.get("PSC_TEST_TIMES"):  # one JSON line per psc process (docs/testing.md "Measuring where the time goes")
        with open(os.environ["PSC_TEST_TIMES"], "a") as f:
            f.write(json.dumps({"test": os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0],
                                "command": str(args[0]) if args else "", "seconds": round(time.monotonic() - start, 2),
                                "code": proc.returncode}) + "\n")
    if check_code is not None:
        assert proc.returncode == check_code, (
            f"psc {' '.join(args)} exited {proc.returncode}, expected {check_code}\n"
            f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}")
    return proc


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def without_timing(lines: list[dict]) -> list[dict]:
    return [{k: v for k, v in line.items() if k not in TIMING_FIELDS} for line in lines]
