"""`psc` driving the real JAX pipeline (MJX env + PPO + safety critic) on CPU, quickstart-sized.

Each psc process compiles the jitted iteration once; JAX's persistent cache
(JAX_COMPILATION_CACHE_DIR, set by the Makefile) makes the later processes cheap. The run dir test
and the SIGKILL test's uninterrupted reference are one run, conftest's `quickstart_run_trained`
(shared with test_eval_cli.py and test_export_play_cli.py in one xdist group).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest

# The real pipeline must import: a broken import fails this module rather than skipping it.
from jax_pipeline import api  # noqa: F401
from jax_pipeline.env import RoughTerrainEnv  # noqa: F401

from conftest import QUICKSTART_RUN, QUICKSTART_RUN_ARGS, read_jsonl, run_psc, without_timing

VENV = ["--venv", sys.prefix]


def train_args(repo, out, *extra):
    return ["train", "--config", str(repo / "configs/quickstart.toml"), "--out", str(out), *VENV, *extra]


def comparable(lines):
    """metrics.jsonl without what measures time (incl. the learner's time/* metrics)."""
    return [{k: v for k, v in line.items() if not k.startswith("time/")} for line in without_timing(lines)]


@pytest.mark.slow  # the real JAX pipeline: XLA compiles
@QUICKSTART_RUN
def test_train_quickstart_writes_the_run_dir(psc, quickstart_run_trained):
    run, proc = quickstart_run_trained  # QUICKSTART_RUN_ARGS: 5 iterations, a checkpoint every 2
    assert "iter 5/5" in proc.stderr
    metrics = read_jsonl(run / "metrics.jsonl")
    assert [m["iteration"] for m in metrics] == [0, 1, 2, 3, 4]
    for m in metrics:
        for key in ("loss/policy", "loss/value", "loss/safety", "ppo/kl", "episode/return"):
            assert key in m and math.isfinite(m[key]), (key, m)
        assert m["python_seconds"] > 0 and m["rust_seconds"] >= 0
    assert (run / "checkpoints/iter_000002/python").is_dir() and (run / "checkpoints/iter_000004/python").is_dir()
    assert (run / "checkpoints/iter_000005/curriculum.json").is_file()
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["finished"] and manifest["last_checkpoint"] == "checkpoints/iter_000005"
    episodes = read_jsonl(run / "episodes.jsonl")
    assert episodes, "32 envs × 3 s episodes × 5 iterations complete some episodes"
    for ep in episodes:
        assert 0 <= ep["terrain_type"] < 6 and 0 <= ep["level"] < 3 and 0 <= ep["bucket"] < 3
        assert set(ep["events"]) == {"friction", "base_mass", "base_com", "push"}
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tb"))
    acc.Reload()
    assert [e.step for e in acc.Scalars("loss/value")] == [0, 1, 2, 3, 4]
    info = run_psc(psc, "info", str(run)).stdout
    assert "5/5 iterations" in info and "checksums ok" in info


@pytest.mark.slow  # the real JAX pipeline: XLA compiles
@QUICKSTART_RUN
def test_sigkill_then_resume_is_bitwise_identical(psc, repo, tmp_path, quickstart_run_trained):
    extra = QUICKSTART_RUN_ARGS
    straight, _ = quickstart_run_trained  # the same `psc train`, not interrupted

    run = tmp_path / "killed"
    env = dict(os.environ, PSC_PROGRESS="plain")
    proc = subprocess.Popen([str(psc), *train_args(repo, run, *extra)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 600
    # Kill after iteration 2 is logged: past the checkpoint at 2, before the one at 4.
    def logged():
        path = run / "metrics.jsonl"
        return len(path.read_text().splitlines()) if path.exists() else 0

    while logged() < 3:
        assert proc.poll() is None, "psc finished before it could be killed"
        assert time.time() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert json.loads((run / "manifest.json").read_text())["iteration"] == 2

    run_psc(psc, "resume", str(run), *VENV)
    assert comparable(read_jsonl(run / "metrics.jsonl")) == comparable(read_jsonl(straight / "metrics.jsonl"))
    assert (run / "episodes.jsonl").read_text() == (straight / "episodes.jsonl").read_text()
    assert (run / "allocation.jsonl").read_text() == (straight / "allocation.jsonl").read_text()


def test_bad_input_exit_codes(psc, repo, tmp_path):
    cfg = str(repo / "configs/quickstart.toml")
    out = tmp_path / "run"
    bad = [
        (["train", "--config", cfg, "--out", str(out), "--set", "env.terrain.num_levelz=3", *VENV],
         "env.terrain.num_levelz"),
        (["train", "--config", str(tmp_path / "nope.toml"), "--out", str(out), *VENV], "nope.toml"),
        (["train", "--config", cfg, "--out", str(out), "--venv", str(tmp_path / "novenv")],
         "Python environment not found"),
        (["resume", str(tmp_path), *VENV], "not a PSC run directory"),
    ]
    for args, needle in bad:
        proc = run_psc(psc, *args, check_code=2)
        assert needle in proc.stderr, (args, proc.stderr)
    assert not out.exists()


def test_terrain_png(psc, repo, tmp_path):
    out = tmp_path / "terrain.png"
    run_psc(psc, "terrain", "--config", str(repo / "configs/quickstart.toml"), "--out", str(out), *VENV)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
