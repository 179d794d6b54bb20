"""End-to-end evaluation on the real MJX env: quickstart config, freshly initialized Sessions.

One module-scoped pair of saved checkpoints (seeds 13 and 19, i.e. two differently initialized
policies and critics), each evaluated once with the quickstart evaluation on a 200-step recording
(36 envs × 200 steps per condition: the 4-s timeout once; the quickstart's 300 steps run the same
program longer). The first test checks seed 13's summary and files; the second that both were evaluated
on identical cells and commands — by the reported hashes and by the env's own pinned state after
resets. Compiled programs are shared within the process, so the second test compiles nothing new.
"""

from __future__ import annotations

import csv
import dataclasses
import json

import jax
import numpy as np
import pytest

from jax_pipeline import api, config
from jax_pipeline.evaluation import grid, rollout

from conftest import QUICKSTART

# The real MJX env on CPU: compiles for minutes on a cold cache (docs/testing.md).
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    cfg = config.from_toml(QUICKSTART)
    root = tmp_path_factory.mktemp("ckpt")
    out = {}
    for seed in (13, 19):
        seeded = dataclasses.replace(cfg, seed=seed)
        session = api.Session(json.dumps(config.to_dict(seeded)))
        ckpt = root / f"seed_{seed}" / "iter_000000"
        (ckpt / "python").mkdir(parents=True)
        session.save(str(ckpt / "python"))
        (ckpt / "manifest.json").write_text(json.dumps({"iteration": 0, "env_steps": 0}))
        out[seed] = (seeded, ckpt, session)
    return out


STEPS = 200


@pytest.fixture(scope="module")
def evaluated(checkpoints, tmp_path_factory):
    """Each checkpoint's evaluation summary and output directory (STEPS control steps)."""
    out = {}
    for seed, (cfg, ckpt, _) in checkpoints.items():
        short = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, steps=STEPS))
        where = tmp_path_factory.mktemp(f"eval_{seed}")
        out[seed] = (api.evaluate(json.dumps(config.to_dict(short)), str(ckpt), str(where), "iter_000000"), where)
    return out


def test_quickstart_eval_end_to_end(checkpoints, evaluated):
    cfg, _, _ = checkpoints[13]
    summary, where = evaluated[13]
    names = [c.name for c in grid.conditions(cfg)]
    assert list(summary["conditions"]) == names
    assert summary["checkpoint_id"] == "iter_000000"
    assert summary["checkpoint"]["iteration"] == 0 and len(summary["checkpoint_manifest_sha256"]) == 64
    on_disk = json.loads((where / "summary.json").read_text())
    assert on_disk["conditions"].keys() == summary["conditions"].keys()
    for cond in grid.conditions(cfg):
        c = summary["conditions"][cond.name]
        assert c["steps"] == STEPS and c["num_envs"] == 36
        assert c["assignment_sha256"] == cond.assignment_sha256
        # An untrained policy falls within the 4 s timeout: episodes end, some by base contact.
        assert c["episodes"] > 36 and c["failures"] > 0
        assert c["successes"] + c["failures"] == c["episodes"]
        assert sum(c["failure_causes"].values()) == c["failures"]
        assert c["failure_causes"]["physics_failure"] == 0, "the MJX state never blew up"
        assert 0 <= c["incomplete_at_cutoff"] <= 36
        assert sum(c["episodes_by_level"]) == c["episodes"]
        assert c["mean_episode_s"] <= cfg.eval.timeout_s + 1e-6
        assert c["mean_collisions"] == pytest.approx(
            c["failure_causes"]["base_contact"] / c["episodes"])
    for name in ("clean_v1", "clean_v2", "clean_v3"):
        d = summary["conditions"][name]["diagnostics"]
        assert d["valid_window_states"] <= d["states"] == 36 * STEPS
        for metric in ("spearman", "collision_auprc_gain", "collision_top_decile_lift"):
            assert d[metric]["value"] is not None, (name, metric, d[metric])
            assert np.isfinite(d[metric]["value"])
    assert "diagnostics" not in summary["conditions"]["noise_v1"]
    pooled = summary["diagnostics"]["clean_pooled"]
    assert pooled["valid_window_states"] == sum(
        summary["conditions"][n]["diagnostics"]["valid_window_states"] for n in names[:3])
    with open(where / "diagnostics.csv") as f:
        assert len(list(csv.DictReader(f))) == 4 * 5


def test_two_policies_identical_assignment(checkpoints, evaluated):
    a, b = evaluated[13][0]["conditions"], evaluated[19][0]["conditions"]
    assert [a[n]["assignment_sha256"] for n in a] == [b[n]["assignment_sha256"] for n in b]
    # Different policies behave differently on those cells.
    assert [a[n]["episodes"] for n in a] != [b[n]["episodes"] for n in b] or \
        a["clean_v1"]["diagnostics"]["spearman"] != b["clean_v1"]["diagnostics"]["spearman"]

    # The env really keeps every env on its assigned cell and command, across resets.
    cfg, ckpt, session = checkpoints[13]
    ev = rollout.Evaluator(cfg, ckpt / "python")
    cond = grid.conditions(cfg)[2]  # clean_v3
    program = ev._program()
    scale = np.float32(cond.noise_scale)
    state = program.init(jax.random.PRNGKey(cfg.eval.seed), program.plan, cond.eval_assignment(), scale)
    state, rec = program.chunk(ev.params, state, program.plan, scale)
    assert np.asarray(rec["terminated"] | rec["truncated"]).any(), "some envs were reset"
    assert np.array_equal(np.asarray(state.context.level), cond.level)
    assert np.array_equal(np.asarray(state.context.terrain_type), cond.terrain_type)
    assert np.allclose(np.asarray(state.command.command), cond.command)
