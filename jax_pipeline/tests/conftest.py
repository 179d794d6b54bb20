"""Process-wide settings for the pipeline tests.

MuJoCo picks its GL backend from MUJOCO_GL when `mujoco` is first imported, which happens while the
test modules are collected; the render tests need the software (OSMesa) backend on CPU machines,
as `psc play` sets it. An explicit MUJOCO_GL is kept.

`checkpoint` is a freshly initialized quickstart checkpoint on disk, as `psc train` lays it out,
for the tests that load a policy from one (export, play).
"""

import json
import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "osmesa")

REPO = Path(__file__).resolve().parents[2]
QUICKSTART = REPO / "configs" / "quickstart.toml"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """(config, RUN_DIR/checkpoints/iter_000000-like dir, the api.Session it was saved from)."""
    from jax_pipeline import api, config

    cfg = config.from_toml(QUICKSTART)
    session = api.Session(json.dumps(config.to_dict(cfg)))
    ckpt = tmp_path_factory.mktemp("ckpt") / "iter_000000"
    (ckpt / "python").mkdir(parents=True)
    session.save(str(ckpt / "python"))
    (ckpt / "manifest.json").write_text(json.dumps({"iteration": 0, "env_steps": 0}))
    return cfg, ckpt, session
