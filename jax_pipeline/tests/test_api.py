"""The Session API on the real quickstart env (configs/quickstart.toml, MJX on CPU).

One program (env + compiled iteration) serves every Session of this file: the iteration compiles
once. Checks: spec contract, one iteration changes the parameters and keeps every metric finite,
episode fields follow the contract, same seed → bitwise identical, save/restore → bitwise
continuation, policy export round trip.
"""

import json
from pathlib import Path

import jax
import numpy as np
import pytest

from jax_pipeline import api
from jax_pipeline import config as config_lib
from jax_pipeline.env import safety
from jax_pipeline.env.types import uniform_plan_host
from jax_pipeline.learner import checkpoint

# The real MJX env on CPU: compiles for minutes on a cold cache (docs/testing.md).
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def _plan(session):
    return uniform_plan_host(session.dims)


def _leaves(session):
    return [np.asarray(x) for x in jax.tree.leaves(session.state)]


@pytest.fixture(scope="module")
def config_json():
    cfg = config_lib.from_toml(ROOT / "configs" / "quickstart.toml")
    return json.dumps(config_lib.to_dict(cfg))


@pytest.fixture(scope="module")
def run(config_json, tmp_path_factory):
    """A session that ran 2 iterations, with a checkpoint written after the first."""
    session = api.Session(config_json)
    initial = [np.asarray(x) for x in jax.tree.leaves(session.state.params)]
    plan = _plan(session)
    first = session.step(plan)
    ckpt = tmp_path_factory.mktemp("ckpt")
    session.save(str(ckpt))
    second = session.step(plan)
    return {"session": session, "initial": initial, "results": [first, second], "ckpt": ckpt}


def _device_metrics(session, result):
    return result["metrics"]


def test_spec_contract(run):
    session = run["session"]
    spec = session.spec()
    assert spec["api_version"] == api.API_VERSION == 1
    assert set(spec["dims"]) == {"t", "l", "b", "e", "r", "p"}
    assert tuple(spec["dims"].values()) == session.dims
    assert spec["dims"]["r"] == session.cfg.curriculum.event_buffer_size
    assert [e["name"] for e in spec["events"]] == list(session.env.event_names)
    assert all(e["payload_size"] <= spec["dims"]["p"] for e in spec["events"])
    assert spec["num_envs"] == 32 and spec["steps_per_iteration"] == 32 * 24
    names = spec["metric_names"]
    assert len(names) == len(set(names))
    for required in ("loss/policy", "loss/safety", "ppo/kl", "ppo/lr", "episode/count",
                     "episode/overflow", "safety/cvar_mean", "cost/total", "reward/track_lin_vel_xy"):
        assert required in names
    # The one list psc's fake backend and progress display read too (cli/src/metric_names.rs).
    registry = json.loads((ROOT / "jax_pipeline" / "jax_pipeline" / "learner" / "metric_names.json").read_text())
    # One reward/ metric per weight of the config schema (the env.rewards keys of unit 1/s, in the
    # schema's order) and one cost/ metric per cost term: what the env computes, read from the
    # sources rather than from the env.
    weights = [k.removeprefix("env.rewards.") for k, v in config_lib.SCHEMA_KEYS.items()
               if k.startswith("env.rewards.") and v["unit"] == "1/s"]
    assert weights and "tracking_std" not in weights
    assert names == (registry["training_head"] + [f"reward/{n}" for n in weights] + ["reward/total"]
                     + [f"cost/{n}" for n in safety.COST_NAMES] + ["cost/total"] + registry["tail"])


def test_one_iteration_changes_params_and_metrics_are_finite(run):
    session, result = run["session"], run["results"][0]
    assert result["metrics"].dtype == np.float32
    assert result["metrics"].shape == (len(session.metric_names),)
    bad = [n for n, v in zip(session.metric_names, result["metrics"]) if not np.isfinite(v)]
    assert not bad, bad
    after = [np.asarray(x) for x in jax.tree.leaves(session.state.params)]
    changed = [not np.array_equal(a, b) for a, b in zip(run["initial"], after)]
    assert all(changed)  # every weight of policy, value, safety and target moved
    assert result["python_seconds"] > 0
    m = dict(zip(session.metric_names, result["metrics"]))
    assert m["loss/safety"] > 0 and m["ppo/lr"] > 0


def test_outputs_follow_the_contract(run):
    session, result = run["session"], run["results"][1]
    t, l, b, e, r, p = session.dims
    assert result["occupancy"].shape == (t, l, b) and result["occupancy"].dtype == np.float32
    assert result["resets"].shape == (t, l, b) and result["resets"].dtype == np.int32
    assert result["occupancy"].sum() == session.steps_per_iteration
    ep = result["episodes"]
    n = len(ep["env"])
    m = dict(zip(session.metric_names, result["metrics"]))
    assert n == m["episode/count"] - m["episode/overflow"]
    assert result["resets"].sum() == m["episode/count"]
    assert set(ep) == set(api.EPISODE_DTYPES) - {"action_mse"}  # a student's field
    for key in ep:
        assert ep[key].dtype == api.EPISODE_DTYPES[key] and ep[key].shape[0] == n, key
    assert ep["command"].shape == (n, 3)
    assert ep["payload"].shape == (n, e, p) and ep["replayed_slot"].shape == (n, e)
    if n:
        assert np.all((ep["env"] >= 0) & (ep["env"] < session.env.num_envs))
        assert np.all(ep["length"] >= 1) and np.all(np.isfinite(ep["score_cvar"]))
        assert np.all(ep["score_cvar"] >= ep["score_mean"] - 1e-5)


def test_same_seed_is_bitwise_reproducible(config_json, run):
    other = api.Session(config_json)
    res = other.step(_plan(other))
    session = run["session"]
    np.testing.assert_array_equal(_device_metrics(other, res), _device_metrics(session, run["results"][0]))
    for k, v in res["episodes"].items():
        np.testing.assert_array_equal(v, run["results"][0]["episodes"][k])


def test_restore_continues_bitwise(config_json, run):
    restored = api.Session(config_json)
    restored.restore(str(run["ckpt"]))
    assert int(restored.state.iteration) == 1
    res = restored.step(_plan(restored))
    session = run["session"]
    np.testing.assert_array_equal(_device_metrics(restored, res), _device_metrics(session, run["results"][1]))
    for a, b in zip(jax.tree.leaves(restored.state), jax.tree.leaves(session.state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_plan_shape_errors_name_the_dims(run):
    session = run["session"]
    plan = _plan(session)
    plan["evt_probs"] = plan["evt_probs"][..., :-1]
    with pytest.raises(ValueError, match=r"evt_probs.*\[T, L, B, E, R\]"):
        session.step(plan)


def test_event_table_updates_equal_the_whole_tables(run):
    """`evt_update` (the rows Rust sends once the session holds the tables) gives the device the
    same tables as sending them whole; n = 0 keeps them; bad updates are refused by name."""
    session = run["session"]
    t, l, b, e, r, p = session.dims
    rng = np.random.default_rng(3)
    whole = _plan(session)
    whole["evt_payload"] = rng.normal(size=whole["evt_payload"].shape).astype(np.float32)
    whole["evt_probs"] = rng.uniform(size=whole["evt_probs"].shape).astype(np.float32)
    session.plan_arrays(whole)
    changed = np.array([1, t * l * b - 1, 4], np.int32)  # 3 rows: padded to 4 inside
    new_payload = whole["evt_payload"].reshape(t * l * b, e, r, p).copy()
    new_probs = whole["evt_probs"].reshape(t * l * b, e, r).copy()
    new_payload[changed] = rng.normal(size=(3, e, r, p))
    new_probs[changed] = rng.uniform(size=(3, e, r))
    update = {"contexts": changed, "payload": new_payload[changed], "probs": new_probs[changed]}
    partial = {"ctx_probs": whole["ctx_probs"], "evt_replay_prob": whole["evt_replay_prob"]}
    got = session.plan_arrays({**partial, "evt_update": update})
    np.testing.assert_array_equal(np.asarray(got.evt_payload), new_payload.reshape(whole["evt_payload"].shape))
    np.testing.assert_array_equal(np.asarray(got.evt_probs), new_probs.reshape(whole["evt_probs"].shape))
    empty = {"contexts": np.zeros(0, np.int32), "payload": np.zeros((0, e, r, p), np.float32),
             "probs": np.zeros((0, e, r), np.float32)}
    kept = session.plan_arrays({**partial, "evt_update": empty})
    np.testing.assert_array_equal(np.asarray(kept.evt_probs), np.asarray(got.evt_probs))
    with pytest.raises(ValueError, match="distinct flat contexts"):
        session.plan_arrays({**partial, "evt_update": {**update, "contexts": np.array([1, 1, 4], np.int32)}})
    with pytest.raises(ValueError, match=r"evt_update.payload.*\[n, E, R, P\]"):
        session.plan_arrays({**partial, "evt_update": {**update, "payload": new_payload[:2]}})
    with pytest.raises(ValueError, match="unknown keys"):
        session.plan_arrays({**whole, "evt_update": update})
    fresh = object.__new__(type(session))  # a session that has not seen a whole plan yet
    fresh.dims = session.dims
    with pytest.raises(ValueError, match="needs an earlier plan"):
        api.Session.plan_arrays(fresh, {**partial, "evt_update": update})
    session.plan_arrays(_plan(session))  # leave the module's session with its uniform tables


def test_compact_checkpoint_is_small_and_continues_like_the_full_one(config_json, run, tmp_path):
    """A compact checkpoint (run.compact_checkpoints) leaves the recomputable env leaves out; what
    `rebuild` recomputes equals what was saved, and with the one redrawn observation noise put back,
    the next iteration is bitwise that of the full checkpoint: the dropped MJX fields are never read."""
    full = api.Session(config_json)
    full.restore(str(run["ckpt"]))
    compact_dir = tmp_path / "compact"
    compact_dir.mkdir()
    checkpoint.save_state(full.state, compact_dir, extra={"iteration": 1}, drop=full._compact_drop())
    assert checkpoint.is_compact(compact_dir) and not checkpoint.is_compact(run["ckpt"])
    full_bytes = (run["ckpt"] / "state.msgpack").stat().st_size
    env_bytes = sum(np.asarray(x).nbytes for x in jax.tree.leaves(full.state.env_state))
    saved = (compact_dir / "state.msgpack").stat().st_size
    assert saved < full_bytes - env_bytes / 2, (saved, full_bytes, env_bytes)

    compact = api.Session(config_json)
    compact.restore(str(compact_dir))
    a, b = full.state.env_state, compact.state.env_state
    np.testing.assert_array_equal(np.asarray(a.critic_obs), np.asarray(b.critic_obs))
    for x, y in zip(jax.tree.leaves(a.events), jax.tree.leaves(b.events)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for name in ("qpos", "qvel", "ctrl", "qacc_warmstart"):
        np.testing.assert_array_equal(np.asarray(getattr(a.data, name)), np.asarray(getattr(b.data, name)))
    assert not np.array_equal(np.asarray(a.obs), np.asarray(b.obs))  # fresh noise, documented
    compact._state = compact.state.replace(env_state=b.replace(obs=a.obs))

    res_full, res_compact = full.step(_plan(full)), compact.step(_plan(compact))
    np.testing.assert_array_equal(_device_metrics(full, res_full), _device_metrics(compact, res_compact))
    for x, y in zip(jax.tree.leaves(full.state.params), jax.tree.leaves(compact.state.params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
