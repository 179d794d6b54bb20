"""Evaluation rollout plumbing on the learner's point-mass stand-in env (fast; no MJX).

The MJX end-to-end evaluation is tests/test_eval_e2e.py; here: checkpoint → params, chunked
recording cut at exactly eval.steps, deterministic actions, readouts per state, bad checkpoints.
"""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest

from jax_pipeline import api, config
from jax_pipeline.evaluation import grid, rollout
from jax_pipeline.learner.checkpoint import CheckpointError, params_only
import toy_env


ToyEnv = toy_env.ToyEnv


def toy_cfg(**eval_overrides):
    base = {"env": {"num_envs": 8, "terrain": {"num_levels": 3, "num_types": 2}},
            "ppo": {"hidden": [16], "minibatches": 2, "steps_per_env": 4},
            "safety_critic": {"hidden": [16]},
            "curriculum": {"event_buffer_size": 4},
            "eval": {"num_envs": 12, "steps": 23, "horizon": 5, **eval_overrides}}
    return config.from_dict(base)


def saved_state(cfg, tmp_path, seed):
    cfg = dataclasses.replace(cfg, seed=seed)
    session = api.Session(json.dumps(config.to_dict(cfg)), env=ToyEnv(cfg))
    path = tmp_path / f"seed_{seed}"
    path.mkdir()
    session.save(str(path))
    return session, path


def test_params_roundtrip_and_streams(tmp_path):
    cfg = toy_cfg()
    session, path = saved_state(cfg, tmp_path, 13)
    ev = rollout.Evaluator(cfg, path, make_env=ToyEnv, chunk_steps=10)
    same = jax.tree.map(lambda a, b: bool(np.array_equal(a, b)), ev.params, session.state.params)
    assert all(jax.tree.leaves(same))
    cond = grid.conditions(cfg)[0]
    streams = ev.run(cond)
    # 23 steps recorded from 3 chunks of 10 (the last 7 simulated steps are dropped).
    assert set(streams) == set(rollout.STREAM_FIELDS)
    for v in streams.values():
        assert v.shape == (23, 12)
    # Toy episodes truncate every 7 steps: done rows at t = 6, 13, 20.
    assert np.flatnonzero(streams["truncated"][:, 0] | streams["terminated"][:, 0]).tolist() == [6, 13, 20]
    # Deterministic policy + fixed eval seed: a second run is identical.
    again = ev.run(cond)
    for k in streams:
        assert np.array_equal(streams[k], again[k])
    # The readouts vary across states (a real critic forward pass per state).
    assert np.unique(streams["score_cvar"]).size > 10
    assert np.all(streams["score_cvar"] >= streams["score_mean"] - 1e-6)


def test_two_policies_same_conditions_different_behaviour(tmp_path):
    cfg = toy_cfg()
    _, p13 = saved_state(cfg, tmp_path, 13)
    _, p19 = saved_state(cfg, tmp_path, 19)
    runs = [rollout.Evaluator(cfg, p, make_env=ToyEnv).run(grid.conditions(cfg)[1]) for p in (p13, p19)]
    assert not np.array_equal(runs[0]["score_cvar"], runs[1]["score_cvar"])


def test_bad_checkpoints(tmp_path):
    cfg = toy_cfg()
    with pytest.raises(CheckpointError, match="state.json is missing"):
        rollout.Evaluator(cfg, tmp_path, make_env=ToyEnv)
    _, path = saved_state(cfg, tmp_path, 13)
    other = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, hidden=(8,)))
    with pytest.raises(CheckpointError, match="wrong shape"):
        rollout.Evaluator(other, path, make_env=ToyEnv)
    (path / "state.msgpack").write_bytes(b"\x00garbage")
    with pytest.raises(CheckpointError, match="corrupt"):
        rollout.Evaluator(cfg, path, make_env=ToyEnv)


def test_run_without_safety_critic(tmp_path):
    cfg = toy_cfg()
    cfg = dataclasses.replace(cfg, safety_critic=dataclasses.replace(cfg.safety_critic, enabled=False))
    _, path = saved_state(cfg, tmp_path, 13)
    ev = rollout.Evaluator(cfg, path, make_env=ToyEnv)
    assert not ev.has_safety_critic
    streams = ev.run(grid.conditions(cfg)[0])
    assert not streams["score_cvar"].any() and not streams["score_mean"].any()


def test_params_load_whatever_the_rest_of_the_saved_state_holds(tmp_path):
    """Evaluation reads the parameters only. A checkpoint whose state differs after them (another
    MuJoCo's mjx.Data fields, say) still loads, with the same params; one whose params subtree
    differs is refused."""
    cfg = toy_cfg()
    session, path = saved_state(cfg, tmp_path, 13)
    meta_file = path / "state.json"
    meta = json.loads(meta_file.read_text())
    original = dict(meta)
    # One more env-state leaf: the treedef gains a `*` in its last node, and the leaf list an entry.
    meta["treedef"] = meta["treedef"][: meta["treedef"].rindex("*")] + "*, *" + meta["treedef"][meta["treedef"].rindex("*") + 1:]
    meta["leaves"] = meta["leaves"] + [{"shape": [3], "dtype": "float32", "dropped": True}]
    meta_file.write_text(json.dumps(meta))
    ev = rollout.Evaluator(cfg, path, make_env=ToyEnv)
    same = jax.tree.map(lambda a, b: bool(np.array_equal(a, b)), ev.params, session.state.params)
    assert all(jax.tree.leaves(same))
    # `psc model` of it (parameters only) likewise, and that model evaluates to the same params.
    model = tmp_path / "model"
    model.mkdir()
    template = rollout.checkpoint_template(cfg, ToyEnv(cfg))
    assert params_only(template, path, model)["leaves"] == len(jax.tree.leaves(session.state.params))
    again = rollout.Evaluator(cfg, model, make_env=ToyEnv)
    assert all(jax.tree.leaves(jax.tree.map(lambda a, b: bool(np.array_equal(a, b)), again.params, ev.params)))
    # A params subtree of another shape of tree (a renamed network field) is another model.
    meta = dict(original, treedef=original["treedef"].replace("'log_std'", "'log_sigma'", 1))
    assert meta["treedef"] != original["treedef"]
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="different structure"):
        rollout.Evaluator(cfg, path, make_env=ToyEnv)


@pytest.mark.parametrize("name", ["psc_anymal_d_seed13_it3000", "psc_anymal_d_fixed_task_seed13_it3000"])
def test_the_shipped_model_loads_under_this_mujoco(name):
    """models/: the older teacher was saved under an older mujoco-mjx, whose mjx.Data had fewer
    fields, the newer one on the GPU under mujoco-mjx 4.2; the parameters of both load (`psc eval`,
    `psc play`, `psc export` of them). About a second each: the env is built, nothing is compiled."""
    from pathlib import Path

    model = Path(__file__).resolve().parents[2] / "models" / name
    cfg = config.from_run_toml(model / "config.resolved.toml")
    params = rollout.load_params(cfg, rollout.training_env(cfg), model / "checkpoints" / "iter_003000" / "python")
    assert params["policy"]["params"]["mlp"]["hidden_0"]["kernel"].shape == (235, 512)
    assert params["safety"] is not None


def test_a_run_config_gets_the_legacy_value_of_keys_it_predates(tmp_path):
    """The shipped model was trained before the stairs, command-law, shank-collider and eval-push
    keys: read as a run's config (as psc reads it), it gets the schema's `legacy` values, the task
    it was trained on; read as a plain config file, today's defaults. A key the file has wins."""
    from pathlib import Path

    resolved = Path(__file__).resolve().parents[2] / "models" / "psc_anymal_d_seed13_it3000" / "config.resolved.toml"
    old = config.from_run_toml(resolved)
    assert (old.env.terrain.stairs, old.env.commands.law, old.env.shank_colliders, old.eval.pushes) == \
        ("legacy", "disc", "mid", True)
    today = config.from_toml(resolved)
    assert (today.env.terrain.stairs, today.env.commands.law, today.env.shank_colliders, today.eval.pushes) == \
        ("isaac", "square", "full", False)
    assert dict(config.LEGACY_DEFAULTS) == {"env.terrain.stairs": "legacy", "env.commands.law": "disc",
                                            "env.shank_colliders": "mid", "eval.pushes": True}
    assert dict(config.SECTION_LEGACY_DEFAULTS) == {"distill.scan_noise_model": "legacy"}
    # A key the run's file has (as every key is in a run of today's psc) is not replaced.
    current = tmp_path / "config.resolved.toml"
    current.write_text(resolved.read_text().replace("[eval]\n", "[eval]\npushes = false\n", 1))
    assert config.from_run_toml(current).eval.pushes is False
