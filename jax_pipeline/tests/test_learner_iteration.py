"""The jitted iteration on the toy env (tests/toy_env.py): episode bookkeeping across iterations,
plan → env at resets, no recompilation, bitwise reproducibility, save/restore, critic disabled."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jax_pipeline import config as config_lib
from jax_pipeline.api import Session
from jax_pipeline.learner import checkpoint, episodes
from toy_env import ToyEnv

ROOT = Path(__file__).resolve().parents[2]
OVERRIDES = {"env.num_envs": 8, "ppo.hidden": [16, 16], "safety_critic.hidden": [16, 16]}


def _config(**extra):
    return config_lib.from_toml(ROOT / "configs" / "quickstart.toml", {**OVERRIDES, **extra})


def _json(cfg):
    return json.dumps(config_lib.to_dict(cfg))


def uniform_plan(session):
    t, l, b, e, r, p = session.dims
    return {
        "ctx_probs": np.full((t, l, b), 1.0 / (l * b), np.float32),
        "evt_payload": np.zeros((t, l, b, e, r, p), np.float32),
        "evt_probs": np.zeros((t, l, b, e, r), np.float32),
        "evt_replay_prob": np.float32(0.0),
    }


def _leaves(session):
    return [np.asarray(x) for x in jax.tree.leaves(session.state)]


def _assert_states_equal(a, b):
    la, lb = _leaves(a), _leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(x, y)


@pytest.fixture(scope="module")
def cfg():
    return _config()


@pytest.fixture(scope="module")
def toy(cfg):
    # No terminations (huge box): every env completes an episode exactly every 7 steps.
    return ToyEnv(cfg, episode_steps=7, box=1e9)


@pytest.fixture(scope="module")
def three_iterations(cfg, toy):
    session = Session(_json(cfg), env=toy)
    plan = uniform_plan(session)
    return session, [session.step(plan) for _ in range(3)]


def test_episode_records_across_iterations(cfg, three_iterations):
    session, results = three_iterations
    names = session.spec()["metric_names"]
    n, t = cfg.env.num_envs, cfg.ppo.steps_per_env
    cap = episodes.episode_capacity(n, t)
    assert cap == 3 * n
    # episodes end at global steps 7, 14, ...: 3 per env in iterations 1 and 2, 4 in iteration 3
    for k, (res, per_env) in enumerate(zip(results, (3, 3, 4))):
        m = dict(zip(names, res["metrics"]))
        assert m["episode/count"] == per_env * n
        assert m["episode/overflow"] == max(per_env * n - cap, 0), k
        ep = res["episodes"]
        assert tuple(sorted(ep)) == tuple(sorted(episodes.run_fields("train")))  # the registry's
        assert len(ep["env"]) == min(per_env * n, cap)
        np.testing.assert_array_equal(ep["length"], 7)
        assert not ep["terminated"].any()
        assert np.all(np.isfinite(ep["score_cvar"])) and np.all(ep["abs_gae"] > 0)
        assert np.all(ep["score_cvar"] >= ep["score_mean"] - 1e-6)  # top-k mean ≥ mean
        assert res["occupancy"].sum() == n * t
        assert res["resets"].sum() == per_env * n
        assert res["occupancy"].shape == session.dims[:3] and res["resets"].dtype == np.int32
    # the learner's accumulators see every step of the running episode: 72 = 10·7 + 2
    np.testing.assert_array_equal(np.asarray(session.state.accumulators.steps), 2)
    assert int(session.state.iteration) == 3


def test_metrics_finite_and_params_change(cfg, toy, three_iterations):
    session, results = three_iterations
    fresh = Session(_json(cfg), env=toy)
    for res in results:
        assert res["metrics"].shape == (len(session.metric_names),)
        assert np.all(np.isfinite(res["metrics"]))
    for name in ("policy", "value", "safety", "safety_target"):
        before = jax.tree.leaves(fresh.state.params[name])
        after = jax.tree.leaves(session.state.params[name])
        assert any(not np.array_equal(a, b) for a, b in zip(before, after)), name
    m = dict(zip(session.metric_names, results[-1]["metrics"]))
    assert m["ppo/lr"] != cfg.ppo.learning_rate  # the adaptive schedule moved it
    assert m["loss/safety"] > 0 and m["safety/grad_norm"] > 0


def test_plan_reaches_the_env_and_never_recompiles(cfg, toy):
    session = Session(_json(cfg), env=toy)
    plan = uniform_plan(session)
    session.step(plan)
    t, l, b, e, r, p = session.dims
    plan["ctx_probs"] = np.zeros((t, l, b), np.float32)
    plan["ctx_probs"][:, 1, 2] = 1.0
    plan["evt_probs"] = np.zeros((t, l, b, e, r), np.float32)
    plan["evt_probs"][..., 2] = 1.0
    plan["evt_payload"] = np.full((t, l, b, e, r, p), 0.77, np.float32)
    plan["evt_replay_prob"] = np.float32(1.0)
    session.step(plan)
    res = session.step(plan)  # every episode completed here started under the new plan
    ep = res["episodes"]
    np.testing.assert_array_equal(ep["level"], 1)
    np.testing.assert_array_equal(ep["bucket"], 2)
    np.testing.assert_array_equal(ep["replayed_slot"], 2)
    np.testing.assert_allclose(ep["payload"], 0.77)
    assert session._program.iteration._cache_size() == 1


def test_same_seed_is_bitwise_reproducible(cfg, toy, three_iterations):
    session, results = three_iterations
    other = Session(_json(cfg), env=toy)
    plan = uniform_plan(other)
    again = [other.step(plan) for _ in range(3)]
    device_metrics = len(session.metric_names) - 2  # the last two are host timings
    for a, b in zip(results, again):
        np.testing.assert_array_equal(a["metrics"][:device_metrics], b["metrics"][:device_metrics])
        for k in a["episodes"]:
            np.testing.assert_array_equal(a["episodes"][k], b["episodes"][k])
    _assert_states_equal(session, other)


def test_other_seed_differs(toy):
    a = Session(_json(_config(seed=14)), env=toy)  # the seed is not part of the program
    b = Session(_json(_config()), env=toy)
    pa = jax.tree.leaves(a.state.params["policy"])
    pb = jax.tree.leaves(b.state.params["policy"])
    assert any(not np.array_equal(x, y) for x, y in zip(pa, pb))


def test_save_restore_continues_bitwise(cfg, toy, three_iterations, tmp_path):
    session, results = three_iterations
    first = Session(_json(cfg), env=toy)
    plan = uniform_plan(first)
    first.step(plan)
    first.step(plan)
    (tmp_path / "ckpt").mkdir()
    first.save(str(tmp_path / "ckpt"))
    meta = json.loads((tmp_path / "ckpt" / "state.json").read_text())
    assert meta["iteration"] == 2 and meta["api_version"] == 1

    restored = Session(_json(cfg), env=toy)
    restored.restore(str(tmp_path / "ckpt"))
    res = restored.step(plan)
    device_metrics = len(session.metric_names) - 2
    np.testing.assert_array_equal(res["metrics"][:device_metrics], results[2]["metrics"][:device_metrics])
    _assert_states_equal(restored, session)


def test_save_refuses_a_non_empty_dir_and_restore_rejects_other_configs(cfg, toy, tmp_path):
    session = Session(_json(cfg), env=toy)
    (tmp_path / "x").write_text("occupied")
    with pytest.raises(checkpoint.CheckpointError, match="not empty"):
        session.save(str(tmp_path))
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    session.save(str(ckpt))
    other_shape = session.state.replace(learning_rate=jnp.zeros(2))  # as if another config
    with pytest.raises(checkpoint.CheckpointError, match="leaf"):
        checkpoint.restore_state(other_shape, ckpt)
    (ckpt / "state.msgpack").write_bytes(b"\x00garbage")
    with pytest.raises(checkpoint.CheckpointError, match="corrupt|malformed"):
        session.restore(str(ckpt))
    with pytest.raises(checkpoint.CheckpointError, match="missing"):
        session.restore(str(tmp_path / "nowhere"))


def test_plan_validation_messages(cfg, toy):
    session = Session(_json(cfg), env=toy)
    plan = uniform_plan(session)
    with pytest.raises(ValueError, match=r"ctx_probs.*expected \[T, L, B\]"):
        session.plan_arrays({**plan, "ctx_probs": np.zeros((2, 2, 2), np.float32)})
    with pytest.raises(ValueError, match="missing keys"):
        session.plan_arrays({k: v for k, v in plan.items() if k != "evt_probs"})
    with pytest.raises(ValueError, match="NaN"):
        session.plan_arrays({**plan, "ctx_probs": plan["ctx_probs"] * np.nan})
    with pytest.raises(ValueError, match="exceeds 1"):
        session.plan_arrays({**plan, "evt_replay_prob": np.float32(1.5)})


def test_safety_critic_disabled_and_never_touches_the_policy(three_iterations):
    # The paper's premise: the critic changes what is trained on, never the PPO loss. With the
    # same seed and plan, a run without the critic trains exactly the same policy and value.
    session, results = three_iterations
    cfg = _config(**{"safety_critic.enabled": False})
    other = Session(_json(cfg), env=ToyEnv(cfg, episode_steps=7, box=1e9))
    assert other.state.params["safety"] is None and other.state.safety_opt_state is None
    plan = uniform_plan(other)
    off = [other.step(plan) for _ in range(3)]
    m = dict(zip(other.metric_names, off[-1]["metrics"]))
    assert np.all(np.isfinite(off[-1]["metrics"]))
    assert m["loss/safety"] == 0 and m["safety/cvar_mean"] == 0 and m["safety/grad_norm"] == 0
    np.testing.assert_array_equal(off[-1]["episodes"]["score_cvar"], 0.0)
    on = dict(zip(session.metric_names, results[-1]["metrics"]))
    for name in ("loss/policy", "loss/value", "ppo/kl", "ppo/lr", "episode/return"):
        assert m[name] == on[name], name
    for name in ("policy", "value"):
        for a, b in zip(jax.tree.leaves(other.state.params[name]), jax.tree.leaves(session.state.params[name])):
            np.testing.assert_array_equal(a, b)


def test_config_validation():
    cfg = _config(**{"ppo.minibatches": 5})
    with pytest.raises(config_lib.ConfigError, match="divisible"):
        Session(_json(cfg), env=ToyEnv(cfg))


def test_scalar_std_param_learns_sigma_itself(toy):
    """ppo.std_param = "scalar" (RSL-RL's default): the policy's parameter is σ (named `std`,
    initialized to ppo.init_std), the rollout samples with it, and PPO moves σ itself; the log σ
    everything else reads (the KL, the metric, evaluation, export) is log(max(σ, STD_FLOOR))."""
    from jax_pipeline.learner import networks as nets

    cfg = _config(**{"ppo.std_param": "scalar", "ppo.init_std": 0.7})
    session = Session(_json(cfg), env=toy)
    p0 = session.state.params["policy"]["params"]
    assert "log_std" not in p0 and p0["std"].shape == (toy.action_size,)
    np.testing.assert_allclose(np.asarray(p0["std"]), 0.7)
    np.testing.assert_allclose(np.asarray(nets.policy_log_std(session.state.params["policy"])), np.log(0.7), rtol=1e-6)
    plan = uniform_plan(session)
    res = [session.step(plan) for _ in range(2)]
    m = dict(zip(session.metric_names, res[-1]["metrics"]))
    std = np.asarray(session.state.params["policy"]["params"]["std"])
    assert not np.allclose(std, 0.7)  # σ itself was optimized
    assert m["ppo/action_std"] == pytest.approx(float(np.mean(std)), rel=1e-5)
    # The module reads a σ below the floor as the floor (σ stays positive, log σ finite).
    floor = nets.policy_log_std({"params": {"std": jnp.array([-0.5, 0.2])}})
    np.testing.assert_allclose(np.asarray(floor), np.log([nets.STD_FLOOR, 0.2]), rtol=1e-6)
    # A policy of either parametrization is rebuilt from its parameters alone (evaluation, export).
    obs = jnp.zeros((3, session.env.obs_size))
    mean, log_std = nets.policy_from_params(session.state.params["policy"]).apply(session.state.params["policy"], obs)
    np.testing.assert_allclose(np.asarray(log_std), np.log(std), rtol=1e-6)
    assert mean.shape == (3, toy.action_size)
