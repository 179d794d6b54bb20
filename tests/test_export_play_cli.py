"""`psc export` and `psc play` driving the real JAX pipeline (the shared quickstart run of five iterations, CPU).

The export's verification and the renderer are tested in jax_pipeline/tests/test_{export,play}.py;
here: the binary resolves the run's checkpoint, writes a verified export and a trajectory + MP4,
and bad input (existing --out, bad arguments, no GL backend) exits non-zero with one message and
leaves what exists untouched.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from conftest import QUICKSTART_RUN, run_psc

VENV = ["--venv", sys.prefix]


@pytest.mark.slow  # the real JAX pipeline: XLA compiles
@QUICKSTART_RUN
def test_psc_export_and_play(psc, tmp_path, quickstart_run):
    run = quickstart_run  # 5 iterations, checkpoints at 2, 4 and 5 (trained once in this worker)
    out = tmp_path / "exports" / "policy"
    proc = run_psc(psc, "export", str(run), "--out", str(out), *VENV)
    assert "verified: onnx.checker passed" in proc.stdout and "1600 observations" in proc.stdout, proc.stdout
    assert sorted(p.name for p in out.iterdir()) == ["policy.json", "policy.onnx", "policy.safetensors"]
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".tmp-")]
    doc = json.loads((out / "policy.json").read_text())
    manifest = json.loads((run / "manifest.json").read_text())
    prov = doc["provenance"]
    assert prov["config_sha256"] == manifest["config_sha256"]
    assert prov["checkpoint"] == "iter_000005" and prov["iteration"] == 5
    assert prov["checkpoint_manifest_sha256"] == manifest["last_checkpoint_sha256"]
    assert max(doc["verification"]["max_abs_diff"].values()) <= 1e-5

    # Bad input: exit 2, one message, nothing replaced.
    before = (out / "policy.onnx").stat().st_mtime_ns
    bad = run_psc(psc, "export", str(run), "--out", str(out), *VENV, check_code=2)
    assert "already exists" in bad.stderr and "Traceback" not in bad.stderr
    bad = run_psc(psc, "export", str(run), "--out", str(tmp_path / "x"), "--checkpoint", "3", *VENV,
                  check_code=2)
    assert "no complete checkpoint iter_000003" in bad.stderr
    (tmp_path / "file").write_text("")
    bad = run_psc(psc, "export", str(run), "--out", str(tmp_path / "file" / "x"), *VENV, check_code=2)
    assert "cannot create" in bad.stderr
    assert (out / "policy.onnx").stat().st_mtime_ns == before

    # play: trajectory + video of 1 s with the export's 16 envs (its rollout program is cached).
    video = tmp_path / "walk.mp4"
    proc = run_psc(psc, "play", str(run), "--seconds", "1", "--envs", "16", "--command", "0.5,0,-0.2",
                   "--terrain-type", "1", "--level", "1", "--video", str(video), *VENV)
    assert "16 env(s) × 50 control steps" in proc.stdout and "MUJOCO_GL=osmesa" in proc.stdout, proc.stdout
    traj = np.load(tmp_path / "walk.npz")
    assert traj["qpos"].shape == (50, 16, 19) and traj["safety_cost"].shape == (50, 16)
    assert np.allclose(traj["command"][0, 0], [0.5, 0.0, -0.2])
    assert video.stat().st_size > 10_000
    mtime = video.stat().st_mtime_ns
    bad = run_psc(psc, "play", str(run), "--video", str(video), *VENV, check_code=2)
    assert "--overwrite" in bad.stderr
    bad = run_psc(psc, "play", str(run), "--level", "3", *VENV, check_code=2)
    assert "levels 0..2" in bad.stderr
    bad = run_psc(psc, "play", str(run), "--command", "fast", *VENV, check_code=2)
    assert "--command" in bad.stderr
    # No GL backend that works (GLX without a display): one message naming what to install.
    bad = run_psc(psc, "play", str(run), "--video", str(tmp_path / "none.mp4"), *VENV, check_code=2,
                  env={"MUJOCO_GL": "glx", "DISPLAY": ""})
    assert "libosmesa6" in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
    assert not (tmp_path / "none.mp4").exists() and not (tmp_path / "none.npz").exists()
    assert video.stat().st_mtime_ns == mtime
