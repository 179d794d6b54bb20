"""`psc eval` driving the real JAX evaluation (the shared quickstart run of five iterations, CPU).

The evaluation protocol itself is tested in jax_pipeline/tests/test_eval_*.py; here: the binary
finds the run's last checkpoint, verifies it, calls jax_pipeline.api.evaluate and prints the table,
and bad input exits 2 without writing.
"""

from __future__ import annotations

import json
import sys

import pytest

from conftest import QUICKSTART_RUN, run_psc


def _pipeline_ready() -> str | None:
    try:
        from jax_pipeline.env import RoughTerrainEnv  # noqa: F401
        from jax_pipeline.evaluation import protocol  # noqa: F401
    except ImportError as e:
        return f"jax_pipeline is incomplete ({e})"
    return None


pytestmark = pytest.mark.skipif(_pipeline_ready() is not None, reason=str(_pipeline_ready()))

VENV = ["--venv", sys.prefix]


@pytest.mark.slow  # the real JAX pipeline: XLA compiles
@QUICKSTART_RUN
def test_psc_eval_quickstart(psc, tmp_path, quickstart_run):
    run = quickstart_run  # 5 iterations, checkpoints at 2, 4 and 5
    proc = run_psc(psc, "eval", str(run), *VENV, "--set", "eval.steps=100")
    lines = proc.stdout.splitlines()  # (MJX may print import notes first)
    assert any("iter_000005 (iteration 5) — 36 envs × 100 control steps" in line for line in lines), proc.stdout
    for name in ("clean_v1", "clean_v2", "clean_v3", "noise_v1", "noise_v2", "noise_v3"):
        assert any(line.startswith(name) for line in lines), proc.stdout
    summary = json.loads((run / "eval" / "summary.json").read_text())
    assert summary["checkpoint_id"] == "iter_000005"
    manifest = json.loads((run / "manifest.json").read_text())
    assert summary["checkpoint_manifest_sha256"] == manifest["last_checkpoint_sha256"]
    assert summary["config"]["eval"]["steps"] == 100
    for c in summary["conditions"].values():
        assert c["steps"] == 100 and c["episodes"] >= 0
        # The same episodes per sub-terrain kind, per command, and those that ended off the tiles.
        assert sum(t["columns"] for t in c["by_type"]) == summary["config"]["terrain"]["num_types"]
        assert sum(t["episodes"] for t in c["by_type"]) == c["episodes"]
        assert [b["command"] for b in c["by_command"]] == summary["config"]["eval"]["commands"]
        assert sum(b["failures"] for b in c["by_command"]) == c["failures"]
        assert 0 <= c["off_tiles_failures"] <= c["off_tiles"] <= c["episodes"]
    assert (run / "eval" / "conditions.csv").is_file() and (run / "eval" / "diagnostics.csv").is_file()

    # Bad input: exit 2, nothing new written.
    before = (run / "eval" / "summary.json").stat().st_mtime_ns
    bad = run_psc(psc, "eval", str(run), *VENV, "--checkpoint", "7", check_code=2)
    assert "no complete checkpoint iter_000007" in bad.stderr
    bad = run_psc(psc, "eval", str(run), *VENV, "--set", "ppo.clip=0.1", check_code=2)
    assert "only eval.*, runtime.*" in bad.stderr
    assert (run / "eval" / "summary.json").stat().st_mtime_ns == before

    # A shipped model of that run (`psc model`): parameters only, with the run's evaluation; it
    # evaluates to the same numbers (evaluation reads parameters only), never replaces its shipped
    # eval/, and cannot be resumed.
    model = tmp_path / "model"
    run_psc(psc, "model", str(run), "--out", str(model), *VENV)
    state = json.loads((model / "checkpoints/iter_000005/python/state.json").read_text())
    assert state["params_only"] and not (model / "checkpoints/iter_000005/curriculum.json").exists()
    full = (run / "checkpoints/iter_000005/python/state.msgpack").stat().st_size
    assert (model / "checkpoints/iter_000005/python/state.msgpack").stat().st_size < full / 2
    assert json.loads((model / "eval/summary.json").read_text()) == summary
    assert json.loads((model / "manifest.json").read_text())["model"] is True
    again = run_psc(psc, "eval", str(model), *VENV, "--set", "eval.steps=100", "--out", str(tmp_path / "e2"))
    redo = json.loads((tmp_path / "e2" / "summary.json").read_text())
    for name, c in summary["conditions"].items():
        assert redo["conditions"][name]["success_pct"] == c["success_pct"], (name, again.stdout)
        assert redo["conditions"][name]["episodes"] == c["episodes"]
    assert "never replaced" in run_psc(psc, "eval", str(model), *VENV, check_code=2).stderr
    assert "not resumed" in run_psc(psc, "resume", str(model), *VENV, check_code=2).stderr
    assert "already exists" in run_psc(psc, "model", str(run), "--out", str(model), *VENV, check_code=2).stderr
