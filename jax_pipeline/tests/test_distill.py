"""Distillation: the perception-noise model's statistics, the student's hidden state across resets,
its observation holding nothing privileged, the DAgger loss and its masking, that the student can
fit a teacher, and that a few DAgger iterations on the real env reduce the student-teacher action
error (the shipped teacher, models/psc_anymal_d_seed13_it3000, with the student config `psc distill`
resolves from configs/distill_quickstart.toml: one compiled program for both real-env tests here
and for tests/test_distill_cli.py's students). The legacy scan-noise model is tested at the
function level (its section below, test_perception_miki.py); the real-env tests run miki2022."""

import json
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jax_pipeline import config as config_lib
from jax_pipeline.distill import iteration as it_lib
from jax_pipeline.distill import perception as pl
from jax_pipeline.distill import student as st
from jax_pipeline.distill import teacher as teacher_lib
from jax_pipeline.env import observations
from jax_pipeline.learner import episodes as episodes_lib

ROOT = Path(__file__).resolve().parents[2]
TEACHER = ROOT / "models" / "psc_anymal_d_seed13_it3000"
# The legacy perception model (the miki2022 model has its own tests, test_perception_miki.py).
D = config_lib.DistillConfig(scan_noise_model="legacy")


# --- perception-noise model (legacy) ----------------------------------------------------------


def test_per_episode_offset_and_drift_have_the_configured_spread():
    n, dt = 20000, 0.02
    state = pl.init_perception(n, D)
    first = jnp.ones(n, bool)
    s0 = pl.advance(jax.random.PRNGKey(0), state, first, D, 1.0, dt)
    std = np.std(np.asarray(s0.offset), axis=0)
    np.testing.assert_allclose(std, [D.scan_offset_xy_std, D.scan_offset_xy_std, D.scan_offset_z_std], rtol=0.05)
    # Within an episode the offset is a random walk: increments of std drift·√dt, offsets kept.
    s1 = pl.advance(jax.random.PRNGKey(1), s0, jnp.zeros(n, bool), D, 1.0, dt)
    inc = np.std(np.asarray(s1.offset - s0.offset), axis=0)
    want = np.array([D.scan_drift_xy_std, D.scan_drift_xy_std, D.scan_drift_z_std]) * np.sqrt(dt)
    np.testing.assert_allclose(inc, want, rtol=0.05)
    # A new episode draws a new offset, independent of the old one.
    s2 = pl.advance(jax.random.PRNGKey(2), s1, first, D, 1.0, dt)
    corr = np.corrcoef(np.asarray(s1.offset[:, 2]), np.asarray(s2.offset[:, 2]))[0, 1]
    assert abs(corr) < 0.05


def test_point_noise_missing_points_and_outages():
    n = 4000
    clean = jnp.full((n, 187), 0.1, jnp.float32)
    state = pl.init_perception(n, D)
    scan = np.asarray(pl.corrupt_scan(jax.random.PRNGKey(3), clean, state, D, 1.0))
    missing = scan == D.scan_fill_value
    assert abs(missing.mean() - D.scan_missing_prob) < 0.005
    present = scan[~missing] - 0.1
    assert abs(present.std() - D.scan_point_noise_std) < 0.001 and abs(present.mean()) < 0.001
    # An outage blanks the whole scan for exactly scan_outage_steps observations.
    d = config_lib.DistillConfig(scan_outage_prob=1.0, scan_outage_steps=3, scan_missing_prob=0.0)
    s = pl.advance(jax.random.PRNGKey(4), state, jnp.zeros(n, bool), d, 1.0, 0.02)
    blanks = []
    for k in range(4):
        out = np.asarray(pl.corrupt_scan(jax.random.PRNGKey(10 + k), clean, s, d, 1.0))
        blanks.append(np.all(out == d.scan_fill_value, axis=1).mean())
        s = pl.advance(jax.random.PRNGKey(20 + k), s, jnp.zeros(n, bool), d, 1.0, 0.02)
    # prob 1: an outage starts as soon as the previous one ended (3 blank steps, then a fresh start)
    assert blanks[:3] == [1.0, 1.0, 1.0]
    # Outage frequency at the default rate: about one step in 1/p starts one.
    s = pl.advance(jax.random.PRNGKey(5), pl.init_perception(n * 10, D), jnp.zeros(n * 10, bool),
                   config_lib.DistillConfig(scan_outage_steps=1), 1.0, 0.02)
    assert abs(float(jnp.mean(s.outage > 0)) - D.scan_outage_prob) < 0.0015


def test_noise_scale_zero_reads_the_exact_scan():
    clean = jax.random.uniform(jax.random.PRNGKey(6), (64, 187), minval=-1, maxval=1)
    s = pl.advance(jax.random.PRNGKey(7), pl.init_perception(64, D), jnp.ones(64, bool), D, 0.0, 0.02)
    assert np.all(np.asarray(s.offset) == 0.0)
    np.testing.assert_array_equal(np.asarray(pl.corrupt_scan(jax.random.PRNGKey(8), clean, s, D, 0.0)),
                                  np.asarray(clean))


# --- the student: observation, hidden state -----------------------------------------------------


def _student(g=16):
    m = st.make_student(g, (32,), 12)
    return m, st.init_student(m, jax.random.PRNGKey(0))


def test_student_observation_has_no_privileged_quantity():
    policy_obs = jax.random.normal(jax.random.PRNGKey(1), (5, observations.POLICY_OBS_SIZE))
    scan = jax.random.normal(jax.random.PRNGKey(2), (5, 187))
    obs = st.student_observation(policy_obs, scan)
    assert obs.shape == (5, st.STUDENT_OBS_SIZE)
    # The base linear velocity and the clean scan of the policy observation do not enter...
    changed = policy_obs.at[:, 0:3].set(9.0).at[:, 48:].set(-7.0)
    np.testing.assert_array_equal(np.asarray(st.student_observation(changed, scan)), np.asarray(obs))
    # ...the proprioceptive terms and the perceived scan do.
    assert not np.array_equal(np.asarray(st.student_observation(policy_obs.at[:, 3].add(1.0), scan)), obs)
    np.testing.assert_array_equal(np.asarray(obs[:, 45:]), np.asarray(scan))
    assert sum(s for _, s in st.STUDENT_OBS_LAYOUT) == st.STUDENT_OBS_SIZE


def test_hidden_state_is_carried_within_and_reset_across_episodes():
    m, p = _student()
    t, n = 10, 4
    obs = jax.random.normal(jax.random.PRNGKey(3), (t, n, st.STUDENT_OBS_SIZE))
    first = jnp.zeros((t, n), bool).at[6, 1].set(True)
    h0 = jax.random.normal(jax.random.PRNGKey(4), (n, 16))
    actions, h_end = st.unroll(m, p, obs, first, h0)
    # Step by step through the public boundary gives the same.
    h = h0
    for k in range(t):
        a, h = st.student_apply(p, obs[k], st.reset_hidden(h, first[k]))
        np.testing.assert_allclose(np.asarray(a), np.asarray(actions[k]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(h), np.asarray(h_end), atol=1e-5)
    # Splitting the rollout and carrying the hidden state changes nothing (iteration boundaries).
    a1, h_mid = st.unroll(m, p, obs[:4], first[:4], h0)
    a2, h_end2 = st.unroll(m, p, obs[4:], first[4:], h_mid)
    np.testing.assert_allclose(np.asarray(jnp.concatenate([a1, a2])), np.asarray(actions), atol=1e-5)
    # After env 1's reset at step 6 its actions do not depend on what came before...
    other = obs.at[:6, 1].set(3.0)
    h_other = h0.at[1].set(-5.0)
    b, _ = st.unroll(m, p, other, first, h_other)
    np.testing.assert_allclose(np.asarray(b[6:, 1]), np.asarray(actions[6:, 1]), atol=1e-6)
    assert not np.allclose(np.asarray(b[:6, 1]), np.asarray(actions[:6, 1]))
    # ...while env 0 (no reset) remembers: its history changes its later actions.
    c, _ = st.unroll(m, p, obs.at[:6, 0].set(3.0), first, h0)
    assert not np.allclose(np.asarray(c[6:, 0]), np.asarray(actions[6:, 0]))


# --- the DAgger loss ------------------------------------------------------------------------------


def test_loss_is_per_dimension_mse_over_unmasked_samples():
    s = jax.random.normal(jax.random.PRNGKey(5), (6, 3, 12))
    tch = jax.random.normal(jax.random.PRNGKey(6), (6, 3, 12))
    mask = jnp.ones((6, 3), bool).at[0].set(False).at[3, 2].set(False)
    loss, per_dim = it_lib.masked_action_mse(s, tch, mask)
    m = np.asarray(mask)
    err = (np.asarray(s) - np.asarray(tch)) ** 2
    np.testing.assert_allclose(np.asarray(per_dim), err[m].mean(axis=0), rtol=1e-5)
    np.testing.assert_allclose(float(loss), err[m].mean(), rtol=1e-5)
    # Masked samples carry no loss and no gradient: changing their teacher actions changes nothing.
    tch2 = tch.at[0].set(100.0).at[3, 2].set(-50.0)
    f = lambda x, t: it_lib.masked_action_mse(x, t, mask)[0]  # noqa: E731
    np.testing.assert_allclose(float(f(s, tch2)), float(loss), rtol=1e-6)
    g1, g2 = jax.grad(f)(s, tch), jax.grad(f)(s, tch2)
    np.testing.assert_array_equal(np.asarray(g1), np.asarray(g2))
    assert np.all(np.asarray(g1)[0] == 0.0)
    # The teacher's action is a constant of the loss.
    assert np.all(np.asarray(jax.grad(lambda t: f(s, t))(tch)) == 0.0)
    assert float(it_lib.masked_action_mse(s, tch, jnp.zeros((6, 3), bool))[0]) == 0.0


def test_beta_schedule():
    sched = it_lib.beta_schedule(config_lib.DistillConfig(beta_start=0.8, beta_iterations=4))
    got = [float(it_lib.beta_at(jnp.asarray(i), sched)) for i in range(6)]
    np.testing.assert_allclose(got, [0.8, 0.6, 0.4, 0.2, 0.0, 0.0], atol=1e-7)
    off = it_lib.beta_schedule(config_lib.DistillConfig(beta_iterations=0))
    assert [float(it_lib.beta_at(jnp.asarray(i), off)) for i in range(3)] == [0.0, 0.0, 0.0]
    # A value of the program, not a constant: one compiled function for every schedule.
    f = jax.jit(it_lib.beta_at)
    assert float(f(jnp.asarray(1), sched)) == pytest.approx(0.6) and float(f(jnp.asarray(1), off)) == 0.0
    assert f._cache_size() == 1


def test_student_fits_a_linear_teacher_on_a_fixed_batch():
    """A few hundred Adam steps on a fixed batch of sequences bring the loss below 10 % of its
    start, and the student then reproduces the linear teacher on it."""
    m, p = _student(32)
    t, n = 16, 64
    obs = jax.random.normal(jax.random.PRNGKey(7), (t, n, st.STUDENT_OBS_SIZE)) * 0.5
    w = jax.random.normal(jax.random.PRNGKey(8), (st.STUDENT_OBS_SIZE, 12)) * 0.05
    teacher = obs @ w
    first = jnp.zeros((t, n), bool).at[0].set(True).at[8, ::3].set(True)
    mask = jnp.ones((t, n), bool).at[0].set(False)
    h0 = jnp.zeros((n, 32))
    opt = optax.adam(3e-3)

    def loss_fn(params):
        a, _ = st.unroll(m, params, obs, first, h0)
        return it_lib.masked_action_mse(a, teacher, mask)[0]

    @jax.jit
    def step(params, state):
        loss, g = jax.value_and_grad(loss_fn)(params)
        u, state = opt.update(g, state, params)
        return optax.apply_updates(params, u), state, loss

    state = opt.init(p)
    start = float(loss_fn(p))
    for _ in range(300):
        p, state, _ = step(p, state)
    end = float(loss_fn(p))
    assert end < 0.1 * start, (start, end)


# --- on the real env with the shipped teacher ----------------------------------------------------


@pytest.fixture(scope="module")
def teacher_dir(tmp_path_factory):
    tcfg = config_lib.from_run_toml(TEACHER / "config.resolved.toml")
    out = tmp_path_factory.mktemp("teacher")
    teacher_lib.extract(json.dumps(config_lib.to_dict(tcfg)),
                        TEACHER / "checkpoints" / "iter_003000" / "python", out)
    return out, tcfg


def test_teacher_extraction_refuses_a_student_and_a_mismatched_layout(teacher_dir, tmp_path):
    _, tcfg = teacher_dir
    state = TEACHER / "checkpoints" / "iter_003000" / "python"
    student_cfg = config_lib.from_dict({**config_lib.to_dict(tcfg), "distill": {}})
    with pytest.raises(config_lib.ConfigError, match="itself a student"):
        teacher_lib.extract(json.dumps(config_lib.to_dict(student_cfg)), state, tmp_path)
    other = config_lib.from_dict({**config_lib.to_dict(tcfg), "ppo": {**config_lib.to_dict(tcfg.ppo),
                                                                      "hidden": [64, 64]}})
    with pytest.raises(config_lib.ConfigError, match="another observation layout or network"):
        teacher_lib.extract(json.dumps(config_lib.to_dict(other)), state, tmp_path)
    assert not any(tmp_path.iterdir())


def cli_student_dict() -> dict:
    """The student config `psc distill --teacher TEACHER --config configs/distill_quickstart.toml
    --set env.num_envs=16` resolves (cli/src/config.rs `load_over`: the teacher's
    config.resolved.toml, the distillation file laid over it, today's default for each `legacy` key
    of [distill] the file leaves out). tests/test_distill_cli.py distils with it, so under make the
    integration suite's `psc distill` loads the student's programs this test compiled from the
    persistent cache (docs/testing.md)."""
    base = config_lib.to_dict(config_lib.from_run_toml(TEACHER / "config.resolved.toml"))
    with open(ROOT / "configs" / "distill_quickstart.toml", "rb") as f:
        over = tomllib.load(f)
    for dotted, _ in config_lib.SECTION_LEGACY_DEFAULTS:
        if dotted.startswith("distill."):
            over["distill"].setdefault(dotted.split(".", 1)[1], config_lib.SCHEMA_KEYS[dotted]["default"])

    def lay_over(a: dict, b: dict) -> dict:
        return {**a, **{k: lay_over(a[k], v) if isinstance(v, dict) and isinstance(a.get(k), dict) else v
                        for k, v in b.items()}}

    merged = lay_over(base, over)
    merged["env"]["num_envs"] = 16
    return merged


def test_cli_student_config_is_the_distillation_files(teacher_dir):
    _, tcfg = teacher_dir
    cfg = config_lib.from_dict(cli_student_dict())
    assert cfg.distill.scan_noise_model == "miki2022" and cfg.distill.gru_size == 64
    assert cfg.env.num_envs == 16 and cfg.env.episode_length_s == 3.0 and cfg.env.terrain.num_levels == 3
    assert cfg.ppo == tcfg.ppo and cfg.safety_critic == tcfg.safety_critic  # the teacher's networks


@pytest.mark.slow  # DistillSession on the real MJX env
def test_dagger_iterations_reduce_the_action_error_on_the_real_env(teacher_dir):
    from jax_pipeline import api
    from jax_pipeline.distill.session import DistillSession

    tdir, _ = teacher_dir
    # The integration test's student (configs/distill_quickstart.toml over the teacher: miki2022
    # scan noise, GRU 64), with β = 1 throughout: the teacher drives, so the visited states stay the
    # teacher's and the error measured before each update is on comparable states. β is a value of
    # the compiled iteration (it_lib.beta_schedule), so this is the program `psc distill` runs.
    base = cli_student_dict()
    base["distill"].update(beta_start=1.0, beta_iterations=100000)
    s = DistillSession(json.dumps(base), str(tdir))
    pa = api.uniform_plan(s.dims)
    plan = {k: np.asarray(getattr(pa, k)) for k in api.PLAN_KEYS}
    idx = s.metric_names.index("distill/action_mse")
    mse = []
    for _ in range(8):
        out = s.step(plan)
        assert np.all(np.isfinite(out["metrics"]))
        mse.append(float(out["metrics"][idx]))
    assert np.mean(mse[-2:]) < 0.5 * mse[0], mse
    assert float(out["metrics"][s.metric_names.index("distill/teacher_action_fraction")]) > 0.99


@pytest.mark.slow  # DistillSession on the real MJX env
def test_teacher_probes_drive_their_envs_and_stay_out_of_the_curriculum(teacher_dir):
    from jax_pipeline import api
    from jax_pipeline.distill.session import DistillSession

    assert np.flatnonzero(np.asarray(it_lib.probe_envs(16, 4))).tolist() == [3, 7, 11, 15]
    assert not np.asarray(it_lib.probe_envs(16, 0)).any()
    tdir, _ = teacher_dir
    # The DAgger test's student (the integration test's: its compiled program, β being a value of
    # it) with β = 0: only the probes (every 8th env of 16: envs 7 and 15) run the teacher's action.
    base = cli_student_dict()
    base["distill"].update(beta_start=0.0, beta_iterations=0)
    s = DistillSession(json.dumps(base), str(tdir))
    every, steps = s.cfg.distill.teacher_probe_every, s.cfg.distill.steps_per_env
    assert (every, s.env.num_envs) == (8, 16)
    pa = api.uniform_plan(s.dims)
    plan = {k: np.asarray(getattr(pa, k)) for k in api.PLAN_KEYS}
    names = s.metric_names
    # The spec's names are the one list's (learner/metric_names.json, read by psc too), in order.
    registry = json.loads((ROOT / "jax_pipeline" / "jax_pipeline" / "learner" / "metric_names.json").read_text())
    assert list(names) == (registry["distill_head"] + [f"reward/{n}" for n in s.env.reward_names]
                           + ["reward/total"] + [f"cost/{n}" for n in s.env.cost_names] + ["cost/total"]
                           + registry["tail"])
    assert {f"teacher/{k}" for k in it_lib.TEACHER_STATS} <= set(registry["distill_head"])
    assert s.spec()["metric_names"] == list(names)
    for _ in range(2):
        out = s.step(plan)
        m = dict(zip(names, out["metrics"].tolist()))
        assert np.isclose(m["distill/teacher_action_fraction"], 2 / 16) and np.isclose(m["distill/probe_fraction"], 2 / 16)
        # The curriculum's occupancy counts the 14 student envs' steps only.
        assert out["occupancy"].sum() == steps * 14
        # A student's records carry its action error as action_mse; it has no |GAE|.
        assert "action_mse" in out["episodes"] and "abs_gae" not in out["episodes"]
        assert sorted(out["episodes"]) == sorted(episodes_lib.run_fields("distill"))  # the registry's
        assert all(np.isfinite(m[k]) for k in names if k.startswith("teacher/"))
        assert 0.0 <= m["teacher/terrain_level"] < s.dims[1]
