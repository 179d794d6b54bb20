"""Hand-computed checks of the environment's formulas (no physics step; small jits only)."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jax_pipeline.config import CommandConfig, EnvConfig, EventConfig, RewardConfig, SafetyConfig
from jax_pipeline.env import commands, contexts, events, observations, rewards, robot
from jax_pipeline.env.rewards import REWARD_NAMES, reward_terms
from jax_pipeline.env.safety import COST_NAMES, cost_terms, distance_cost, orientation_cost, undesired_contact_cost


# --- contexts ---------------------------------------------------------------------------------------

def test_terrain_type_of_env_is_floor_i_t_over_n():
    np.testing.assert_array_equal(contexts.terrain_type_of_env(8, 4), [0, 0, 1, 1, 2, 2, 3, 3])
    np.testing.assert_array_equal(contexts.terrain_type_of_env(5, 20), [0, 4, 8, 12, 16])
    assert contexts.flat_context(jnp.array(2), jnp.array(1), jnp.array(2), 3, 3) == (2 * 3 + 1) * 3 + 2


def test_terrain_progression_rule():
    level = jnp.array([3, 3, 3, 3, 0])
    # promotion at 4 m (half an 8 m tile), episode 20 s: promote if d > 4; demote if
    # d < 0.5·|cmd|·20 = 10·|cmd| and not promoted.
    distance = jnp.array([4.5, 2.0, 6.0, 0.0, 0.1])
    cmd = jnp.array([1.0, 0.5, 1.0, 0.0, 0.5])
    got = contexts.terrain_progression(level, distance, cmd, 4.0, 20.0)
    # 4.5 > 4 → up (the demotion test 4.5 < 10 is overridden); 2 < 5 → down; 6 > 4 → up;
    # zero command never demotes; the floor clip happens later (−1 here).
    np.testing.assert_array_equal(got, [4, 2, 4, 3, -1])


def test_next_contexts_graduation_and_ctx_probs():
    L, B = 3, 2
    ctx_probs = np.zeros((2, L, B), np.float32)
    ctx_probs[0, 1, 1] = 1.0  # type 0: always (ℓ=1, b=1); type 1: empty slice → uniform fallback
    tau = jnp.array([0, 0, 0, 1])
    level = jnp.array([2, 2, 0, 2])
    graduated = jnp.array([False, True, False, False])
    distance = jnp.array([5.0, 0.0, 0.0, 5.0])  # env 0 and 3 clear the top level
    draw = jax.jit(contexts.next_contexts, static_argnums=(7, 8))(jax.random.PRNGKey(0), tau, level, graduated, distance, jnp.zeros(4),
                                  jnp.asarray(ctx_probs), 4.0, 20.0)
    np.testing.assert_array_equal(draw.graduated, [True, True, False, True])
    assert (draw.level[0], draw.bucket[0]) == (1, 1) and (draw.level[1], draw.bucket[1]) == (1, 1)
    assert draw.level[2] == 0  # not promoted, not demoted (zero command)
    # Uniform fallback over (ℓ, b) for an all-zero slice: many draws cover every cell.
    lv, bk = contexts.draw_from_ctx_probs(jax.random.PRNGKey(1), jnp.ones(300, jnp.int32), jnp.asarray(ctx_probs))
    cells = set(zip(np.asarray(lv).tolist(), np.asarray(bk).tolist()))
    assert cells == {(l, b) for l in range(L) for b in range(B)}


# --- commands ----------------------------------------------------------------------------------------

def test_square_law_buckets_reproduce_isaac_labs_command_distribution():
    """A uniform draw over the B buckets is Isaac Lab's law: v_x, v_y ~ U(−1, 1) independently, 2 %
    standing (Monte Carlo, 3 × 40 000 draws; tolerances ≈ 4-5 standard errors)."""
    cfg = CommandConfig()
    assert cfg.law == "square"
    n = 40_000
    bucket = jnp.repeat(jnp.arange(3), n)
    draw = commands.sample_commands(jax.random.PRNGKey(0), bucket, cfg)
    v, standing, b = np.asarray(draw.lin_vel), np.asarray(draw.standing), np.asarray(bucket)
    # Standing commands: 2 % overall, all in bucket 0 (6 % there), exactly zero.
    assert abs(standing.mean() - 0.02) < 0.0035 and not standing[b > 0].any()
    np.testing.assert_array_equal(v[standing], 0.0)
    moving = v[~standing]
    # The moving commands are uniform on the square: each axis uniform, the two independent.
    for axis in (0, 1):
        hist = np.histogram(moving[:, axis], bins=8, range=(-1, 1))[0] / len(moving)
        np.testing.assert_allclose(hist, 1 / 8, atol=0.006)
    joint = np.histogram2d(moving[:, 0], moving[:, 1], bins=4, range=[[-1, 1], [-1, 1]])[0] / len(moving)
    np.testing.assert_allclose(joint, 1 / 16, atol=0.005)
    speed = np.linalg.norm(moving, axis=-1)
    # Mean speed of U(−1, 1)²: (√2 + asinh 1) / 3 = 0.7652; 21.5 % above 1 m/s (1 − π/4).
    assert abs(speed.mean() - 0.7652) < 0.005
    assert abs((speed > 1).mean() - (1 - np.pi / 4)) < 0.006
    # The speed CDF is the rectangle's exactly (empirical vs analytic, Kolmogorov distance).
    s_sorted = np.sort(speed)
    gap = np.abs(np.asarray(commands.speed_cdf(jnp.asarray(s_sorted), cfg)) - np.arange(1, len(s_sorted) + 1) / len(s_sorted))
    assert gap.max() < 0.01
    # Every command lies in the bucket it was drawn from, and the buckets are equally likely parts
    # of the law (boundaries are speed quantiles of the 2 %-standing mixture).
    got = np.asarray(commands.bucket_of(jnp.asarray(v), cfg))
    assert (got == b).mean() > 0.9999
    f = commands.speed_cdf(jnp.asarray(speed), cfg)
    mix = 0.02 + 0.98 * np.asarray(f)
    np.testing.assert_allclose(np.histogram(mix, bins=3, range=(0, 1))[0] / len(v), [1 / 3 - 0.02, 1 / 3, 1 / 3],
                               atol=0.006)
    # The evaluation commands' buckets: standing and 0.5 m/s in 0, (0.5, 0.5) in 1, 1 m/s in 2.
    evals = jnp.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [0.5, 0.5]])
    np.testing.assert_array_equal(commands.bucket_of(evals, cfg), [0, 0, 2, 1])


def test_speed_quantile_inverts_the_speed_cdf():
    cfg = CommandConfig()
    u = jnp.linspace(0.0, 1.0, 101)
    np.testing.assert_allclose(commands.speed_cdf(commands.speed_quantile(u, cfg), cfg), u, atol=1e-4)  # float32
    # Hand values: F(1) = π/4 for the unit square; F(√2) = 1; F(0.5) = π/16.
    np.testing.assert_allclose(commands.speed_cdf(jnp.array([0.5, 1.0, np.sqrt(2)]), cfg),
                               [np.pi / 16, np.pi / 4, 1.0], rtol=1e-5)
    # A rectangle: [−1, 1] × [−0.5, 0.5]: F(0.5) = π·0.25 / 2 / 4 (a quarter disc of r 0.5 in 1 × 0.5).
    rect = dataclasses.replace(cfg, lin_vel_y=(-0.5, 0.5))
    np.testing.assert_allclose(commands.speed_cdf(jnp.array([0.5]), rect), [np.pi * 0.25 / 4 / 0.5], rtol=1e-5)


def test_disc_law_commands_stay_inside_their_bucket():
    """The "disc" law of runs trained before: speed uniform inside [b, b+1]/B, direction uniform."""
    cfg = dataclasses.replace(CommandConfig(), law="disc")
    bucket = jnp.repeat(jnp.arange(3), 2000)
    draw = commands.sample_commands(jax.random.PRNGKey(0), bucket, cfg)
    speed = np.linalg.norm(np.asarray(draw.lin_vel), axis=-1)
    b = np.asarray(bucket)
    lo, hi = b / 3, (b + 1) / 3
    moving = ~np.asarray(draw.standing)
    assert np.all((speed[moving] >= lo[moving] - 1e-6) & (speed[moving] <= hi[moving] + 1e-6))
    # Standing (zero) commands only in bucket 0, at rate B·2 % = 6 % there.
    assert not np.any(np.asarray(draw.standing)[b > 0])
    assert 0.03 < np.asarray(draw.standing)[b == 0].mean() < 0.09
    np.testing.assert_array_equal(speed[np.asarray(draw.standing)], 0.0)
    np.testing.assert_array_equal(commands.bucket_of(draw.lin_vel[moving], cfg), b[moving])
    # Directions cover the circle.
    theta = np.arctan2(draw.lin_vel[:, 1], draw.lin_vel[:, 0])[moving]
    assert np.histogram(theta, bins=4, range=(-np.pi, np.pi))[0].min() > 1000


def test_heading_control():
    cfg = CommandConfig()
    wz = commands.heading_control(jnp.array([1.0, 3.0, -3.0, 1.0]), jnp.array([0.5, -3.0, 3.0, 0.0]),
                                  jnp.array([False, False, False, True]), cfg)
    # 0.5·0.5 = 0.25; wrap(6.0) = 6 − 2π → 0.5·(−0.283); wrap(−6) = −6 + 2π → +0.142; standing → 0.
    np.testing.assert_allclose(wz, [0.25, 0.5 * (6 - 2 * np.pi), 0.5 * (-6 + 2 * np.pi), 0.0], atol=1e-5)
    assert commands.heading_control(jnp.array([3.0]), jnp.array([0.0]), jnp.array([False]), cfg)[0] == 1.0


# --- events ------------------------------------------------------------------------------------------

def test_fresh_event_draws_are_in_range():
    cfg = EventConfig()
    f = events.draw_fresh(jax.random.PRNGKey(0), 1000, cfg)
    assert {k: v.shape[1] for k, v in f.items()} == events.PAYLOAD_SIZES
    assert np.all((f["friction"] >= 0.5) & (f["friction"] <= 1.25))
    assert np.all(np.abs(f["base_mass"]) <= 5.0)
    assert np.all(np.abs(f["base_com"]) <= np.array([0.05, 0.05, 0.01]) + 1e-7)
    sched = events.push_schedule(f["push"])
    assert np.all((sched[..., 0] >= 10.0) & (sched[..., 0] <= 15.0))
    assert np.all(np.abs(sched[..., 1:]) <= 0.5)


def test_choose_events_replays_by_slot_probability():
    T, L, B, R, P = 2, 2, 1, 4, 9
    names = ("friction", "push")
    payload = np.zeros((T, L, B, 2, R, P), np.float32)
    payload[1, 0, 0, 0, 2, 0] = 0.77  # friction slot 2 of context (1, 0, 0)
    payload[1, 0, 0, 1, 3, :] = np.arange(9)  # push slot 3
    probs = np.zeros((T, L, B, 2, R), np.float32)
    probs[1, 0, 0, 0, 2] = 0.5  # unnormalized weights are fine
    probs[1, 0, 0, 1, 3] = 2.0
    n = 6
    ctx = (jnp.array([1, 1, 1, 0, 0, 1]), jnp.array([0, 0, 0, 0, 1, 1]), jnp.zeros(n, jnp.int32))
    fresh = events.draw_fresh(jax.random.PRNGKey(0), n, EventConfig())
    choose = jax.jit(events.choose_events, static_argnums=2)
    ch = choose(jax.random.PRNGKey(1), fresh, names, ctx, jnp.asarray(payload), jnp.asarray(probs),
                              jnp.asarray(1.0))
    replayed = np.array([True, True, True, False, False, False])  # the others have empty buffers
    np.testing.assert_array_equal(ch.replayed_slot[:, 0], np.where(replayed, 2, -1))
    np.testing.assert_array_equal(ch.replayed_slot[:, 1], np.where(replayed, 3, -1))
    np.testing.assert_allclose(ch.payload[replayed, 0, 0], 0.77)
    np.testing.assert_array_equal(ch.payload[replayed, 0, 1:], 0.0)  # zero padding
    np.testing.assert_allclose(ch.payload[replayed, 1], np.tile(np.arange(9.0), (3, 1)))
    np.testing.assert_allclose(ch.payload[~replayed, 0, 0], fresh["friction"][~replayed, 0])
    # Replay probability 0.4: about 40 % of draws from a non-empty buffer are replays.
    big = 4000
    ctx = (jnp.ones(big, jnp.int32), jnp.zeros(big, jnp.int32), jnp.zeros(big, jnp.int32))
    ch = choose(jax.random.PRNGKey(2), events.draw_fresh(jax.random.PRNGKey(3), big, EventConfig()),
                              names, ctx, jnp.asarray(payload), jnp.asarray(probs), jnp.asarray(0.4))
    assert 0.37 < np.mean(np.asarray(ch.replayed_slot[:, 0]) >= 0) < 0.43
    # Replay is gated by eligibility (graduated envs): ineligible envs always draw fresh.
    eligible = jnp.arange(big) % 2 == 0
    ch = jax.jit(events.choose_events, static_argnums=2)(
        jax.random.PRNGKey(2), events.draw_fresh(jax.random.PRNGKey(3), big, EventConfig()), names, ctx,
        jnp.asarray(payload), jnp.asarray(probs), jnp.asarray(1.0), eligible)
    slots = np.asarray(ch.replayed_slot[:, 0])
    assert np.all(slots[1::2] == -1) and np.all(slots[0::2] == 2)


def test_baseline_past_the_top_level_goes_to_a_random_level_and_never_graduates():
    """Isaac Lab's terrain curriculum (update_env_origins) for the Baseline; the prioritized
    methods graduate instead (test_next_contexts_graduation_and_ctx_probs)."""
    L, B, n = 4, 2, 2000
    ctx_probs = jnp.zeros((1, L, B)).at[0, 1, 1].set(1.0)
    level = jnp.full(n, L - 1).at[: n // 2].set(1)
    distance = jnp.where(jnp.arange(n) < n // 2, 0.0, 5.0)  # first half: demoted; second: passes the top
    draw = jax.jit(contexts.next_contexts, static_argnums=(7, 8, 9))(
        jax.random.PRNGKey(0), jnp.zeros(n, jnp.int32), level, jnp.zeros(n, bool), distance,
        jnp.full(n, 1.0), ctx_probs, 4.0, 20.0, False)
    assert not np.any(np.asarray(draw.graduated))
    passed = np.asarray(draw.level[n // 2:])
    assert set(passed.tolist()) == set(range(L))  # uniform over every level, not ctx_probs' cell
    assert abs(np.mean(passed == 0) - 1 / L) < 0.05
    np.testing.assert_array_equal(np.asarray(draw.level[: n // 2]), 0)  # demoted 1 → 0 as before
    # the same envs under a prioritized method graduate and follow ctx_probs
    draw = jax.jit(contexts.next_contexts, static_argnums=(7, 8, 9))(
        jax.random.PRNGKey(0), jnp.zeros(n, jnp.int32), level, jnp.zeros(n, bool), distance,
        jnp.full(n, 1.0), ctx_probs, 4.0, 20.0, True)
    assert np.all(np.asarray(draw.graduated[n // 2:])) and np.all(np.asarray(draw.level[n // 2:]) == 1)


def test_model_fields_from_payloads():
    nominal = {"geom_friction": jnp.array([[1.0, 0.005, 1e-4]] * 3), "body_mass": jnp.array([0.0, 30.0, 2.0]),
               "body_ipos": jnp.zeros((3, 3)), "body_inertia": jnp.array([[0, 0, 0], [1.0, 2.0, 3.0], [1, 1, 1.0]])}
    p = {"friction": jnp.array([[0.5]]), "base_mass": jnp.array([[-3.0]]), "base_com": jnp.array([[0.01, 0.02, -0.01]]),
         "push": jnp.zeros((1, 9))}
    f = events.model_fields(p, nominal, base_body=1)
    # The fields set are those whose nominal values the env hands over (events.MODEL_FIELDS).
    assert tuple(f) == events.MODEL_FIELDS == tuple(nominal)
    np.testing.assert_allclose(f["geom_friction"][0], [[0.5, 0.005, 1e-4]] * 3, rtol=1e-6)
    np.testing.assert_allclose(f["body_mass"][0], [0.0, 27.0, 2.0])
    np.testing.assert_allclose(f["body_inertia"][0, 1], np.array([1.0, 2.0, 3.0]) * 27 / 30, rtol=1e-6)
    np.testing.assert_allclose(f["body_inertia"][0, 2], [1, 1, 1])
    np.testing.assert_allclose(f["body_ipos"][0], [[0, 0, 0], [0.01, 0.02, -0.01], [0, 0, 0]])
    with pytest.raises(ValueError, match="replayable"):
        events.check_replayable(("friction", "wind"))


# --- safety cost ---------------------------------------------------------------------------------------

def test_orientation_cost():
    # upright (g_z = −1) → 0; tilted 60° (g_z = −0.5) → 0; lying on the side (0) → 0.5; upside down → 1.5.
    np.testing.assert_allclose(orientation_cost(jnp.array([-1.0, -0.5, 0.0, 1.0])), [0, 0, 0.5, 1.5], atol=1e-6)


def test_distance_cost():
    base = jnp.zeros((2, 3))
    links = jnp.array([[[0.4, 0, 0], [0, 0.5, 0]], [[0.175, 0, 0], [0, 0.5, 0]]])
    np.testing.assert_allclose(distance_cost(base, links, 0.35), [0.0, 0.5], atol=1e-6)


def test_undesired_contact_cost_and_switches():
    und = jnp.array([[True, False, True, False, False, False, False, True]])
    assert undesired_contact_cost(und)[0] == 3.0
    terms = cost_terms(SafetyConfig(contact=False, distance=False), jnp.array([1.0]), jnp.zeros((1, 3)),
                       jnp.zeros((1, 8, 3)), und)
    assert terms["und"][0] == 0.0 and terms["dist"][0] == 0.0 and terms["ori"][0] == 1.5


# --- rewards -------------------------------------------------------------------------------------------

def reward_inputs():
    """A hand-made state of two envs, every input of ``reward_terms`` (a new input goes here once)."""
    return dict(command=jnp.array([[1.0, 0.0, 0.5], [0.05, 0.0, 0.0]]),
              base_lin_vel=jnp.array([[0.5, 0.0, 0.1], [0.0, 0.0, 0.0]]),
              base_ang_vel=jnp.array([[0.1, 0.2, 0.0], [0.0, 0.0, 0.0]]),
              joint_torque=jnp.full((2, 12), 10.0), joint_acc=jnp.full((2, 12), 100.0),
              action=jnp.ones((2, 12)), last_action=jnp.zeros((2, 12)),
              first_contact=jnp.array([[True, False, True, False]] * 2),
              air_time_at_touchdown=jnp.array([[0.7, 0.0, 0.3, 0.0]] * 2),
              thigh_contact=jnp.array([[True, True, False, False]] * 2))


def test_reward_terms_hand_computed():
    cfg, dt, kw = RewardConfig(), 0.02, reward_inputs()
    r = reward_terms(cfg, dt, **kw)
    # Env 0's value of every term, by hand (raw value × weight × dt). A new term needs its line
    # here: the comparison below names the terms without one.
    expected = {
        "track_lin_vel_xy": np.exp(-0.25 / 0.25) * 1.0 * dt,
        "track_ang_vel_z": np.exp(-0.25 / 0.25) * 0.5 * dt,
        "lin_vel_z": 0.01 * -2.0 * dt,
        "ang_vel_xy": 0.05 * -0.05 * dt,
        "joint_torques": 1200 * -1e-5 * dt,
        "joint_acc": 120000 * -2.5e-7 * dt,
        "action_rate": 12 * -0.01 * dt,
        # (0.7 − 0.5) + (0.3 − 0.5) = 0 … with weights: 0.125·dt·0.0.
        "feet_air_time": 0.0,
        # Two thighs in contact (the shanks count in the safety cost only).
        "undesired_contacts": 2 * -1.0 * dt,
    }
    assert list(r) == list(REWARD_NAMES)
    assert sorted(expected) == sorted(REWARD_NAMES), "terms without a hand-computed value: " \
        f"{sorted(set(REWARD_NAMES) - set(expected))}"
    for name, value in expected.items():
        np.testing.assert_allclose(r[name][0], value, rtol=1e-6, atol=1e-9, err_msg=name)
    kw["air_time_at_touchdown"] = jnp.array([[0.9, 0.0, 0.6, 0.0]] * 2)
    r = reward_terms(cfg, dt, **kw)
    np.testing.assert_allclose(r["feet_air_time"], [0.5 * 0.125 * dt, 0.0], rtol=1e-5)  # |cmd| ≤ 0.1 → 0


def test_a_weight_without_a_term_or_a_term_without_a_weight_is_named(monkeypatch):
    # The schema's reward weights (env.rewards keys of unit 1/s) are the terms: neither side can be
    # dropped silently (a weight the env never applies, a term no weight scales).
    kw = reward_inputs()
    assert list(reward_terms(RewardConfig(), 0.02, **kw)) == list(REWARD_NAMES)
    monkeypatch.setattr(rewards, "REWARD_NAMES", REWARD_NAMES + ("not_a_term",))
    with pytest.raises(ValueError, match=r"weights without a term in reward_terms: \['not_a_term'\]"):
        reward_terms(RewardConfig(), 0.02, **kw)
    monkeypatch.setattr(rewards, "REWARD_NAMES", REWARD_NAMES[1:])
    with pytest.raises(ValueError, match=rf"reward terms without a weight .*: \['{REWARD_NAMES[0]}'\]"):
        reward_terms(RewardConfig(), 0.02, **kw)


def _doc_section(page: str, heading: str) -> str:
    text = (Path(__file__).resolve().parents[2] / "docs" / page).read_text(encoding="utf-8")
    start = text.index(f"\n## {heading}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end if end > 0 else len(text)]


def test_the_docs_name_every_reward_and_cost_term_in_order():
    # docs/environment.md "Rewards" gives each term's formula and weight in env.reward_names order;
    # docs/learner.md "Metrics" lists the reward/ and cost/ terms (both pages are written by hand).
    rewards_md = _doc_section("environment.md", "Rewards")
    in_order = [n for n in re.findall(r"`([a-z_]+)`", rewards_md) if n in REWARD_NAMES]
    assert sorted(set(in_order)) == sorted(REWARD_NAMES), (
        f"docs/environment.md \"Rewards\" lacks {sorted(set(REWARD_NAMES) - set(in_order))}")
    assert list(dict.fromkeys(in_order)) == list(REWARD_NAMES), in_order
    metrics_md = _doc_section("learner.md", "Metrics")
    listed = re.search(r"reward/<term> for term in env\.reward_names, reward/total\s*\(([^)]*)\)", metrics_md)
    assert listed and listed.group(1).split() == list(REWARD_NAMES), listed and listed.group(1)
    listed = re.search(r"cost/<term> for term in env\.cost_names, cost/total\s*\(([^)]*)\)", metrics_md)
    assert listed and listed.group(1).split() == list(COST_NAMES), listed and listed.group(1)


# --- robot and observations ------------------------------------------------------------------------------

def _model():
    xml = robot.robot_xml(EnvConfig(), 11, 11, (0.5, 0.5, 0.1, 0.1), (0.0, 0.0, 0.0))
    return mujoco.MjModel.from_xml_string(xml)


def test_robot_model_layout():
    m = _model()
    assert m.body_mass.sum() == pytest.approx(50.0)
    names = [m.body(i).name for i in range(m.nbody)]
    for b in ("base",) + robot.THIGH_BODIES + robot.SHANK_BODIES + robot.FOOT_BODIES:
        assert b in names
    assert tuple(m.actuator(i).name for i in range(m.nu)) == robot.JOINT_NAMES
    colliding = [i for i in range(m.ngeom) if m.geom_conaffinity[i] and m.geom_bodyid[i] != 0]
    # per leg: thigh + knee + 4 shank spheres + foot
    assert len(colliding) == 28 and all(m.geom_type[i] == mujoco.mjtGeom.mjGEOM_SPHERE for i in colliding)
    assert all(m.geom_contype[i] == 0 for i in colliding)  # no self-collision
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON and m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    # torque motors (the PD law runs in the env, robot.actuator_torques), limited to the effort limit
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], 1.0)
    np.testing.assert_allclose(m.actuator_biasprm[:, :3], 0.0)
    np.testing.assert_allclose(m.actuator_ctrlrange, np.tile([-80.0, 80.0], (12, 1)))
    assert m.opt.impratio == pytest.approx(30.0)


@pytest.mark.parametrize("layout,covered", [("full", True), ("mid", False)])
def test_shank_colliders_cover_the_whole_shank(layout, covered):
    """Every point of each shank's axis (knee → foot) lies inside a collision sphere ("full"); the
    single mid-shank sphere of "mid" leaves about half of it bare."""
    m = mujoco.MjModel.from_xml_string(robot.robot_xml(
        dataclasses.replace(EnvConfig(), shank_colliders=layout), 11, 11, (0.5, 0.5, 0.1, 0.1), (0.0, 0.0, 0.0)))
    d = mujoco.MjData(m)
    d.qpos[7:] = robot.DEFAULT_JOINT_POS
    d.qpos[2] = robot.DEFAULT_BASE_HEIGHT
    mujoco.mj_kinematics(m, d)
    spheres = [i for i in range(m.ngeom) if m.geom_conaffinity[i] and m.geom_bodyid[i] != 0]
    centres, radii = d.geom_xpos[spheres], m.geom_size[spheres, 0]
    for leg in robot.LEGS:
        knee = d.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_SHANK")]
        foot = d.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_FOOT")]
        axis = knee + np.linspace(0, 1, 331)[:, None] * (foot - knee)  # 1 mm apart
        inside = (np.linalg.norm(axis[:, None] - centres[None], axis=-1) <= radii[None] + 1e-9).any(-1)
        if covered:
            assert inside.all(), f"{leg}: {np.count_nonzero(~inside)} mm of the shank uncovered"
        else:
            assert 0.4 < 1 - inside.mean() < 0.6


def test_actuator_torques_follow_pd_within_the_dc_motor_curve():
    cfg = dataclasses.replace(EnvConfig(), kp=80.0, kd=2.0)  # effort 80, saturation 120, 7.5 rad/s
    target, q = np.zeros(12, np.float32), np.zeros(12, np.float32)
    # small error at rest: plain PD
    tau = robot.actuator_torques(cfg, target + 0.1, q, np.full(12, 0.5, np.float32))
    np.testing.assert_allclose(tau, 80 * 0.1 - 2 * 0.5, rtol=1e-6)
    # large error at rest: the effort limit
    np.testing.assert_allclose(robot.actuator_torques(cfg, target + 2.0, q, np.zeros(12, np.float32)), 80.0)
    # at 5 rad/s forward the motor gives at most 120·(1 − 5/7.5) = 40 N·m forward, but brakes fully
    qd = np.full(12, 5.0, np.float32)
    np.testing.assert_allclose(robot.actuator_torques(cfg, target + 2.0, q, qd), 40.0, rtol=1e-5)
    np.testing.assert_allclose(robot.actuator_torques(cfg, target - 2.0, q, qd), -80.0)
    # beyond the no-load speed it cannot drive forward at all
    np.testing.assert_allclose(robot.actuator_torques(cfg, target + 2.0, q, np.full(12, 8.0, np.float32)), 0.0)
    # velocity_limit 0: a plain PD clipped to the effort limit
    plain = dataclasses.replace(cfg, velocity_limit=0.0)
    np.testing.assert_allclose(robot.actuator_torques(plain, target + 2.0, q, qd), 80.0)


def test_default_pose_feet_touch_flat_ground():
    m = _model()
    d = mujoco.MjData(m)
    d.qpos[7:] = robot.DEFAULT_JOINT_POS
    d.qpos[2] = robot.DEFAULT_BASE_HEIGHT
    mujoco.mj_kinematics(m, d)
    feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f) for f in robot.FOOT_BODIES]
    np.testing.assert_allclose(d.xpos[feet, 2] - robot.FOOT_RADIUS, 0.0, atol=2e-3)


def test_leg_link_origins_match_mujoco_kinematics():
    m = _model()
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in robot.THIGH_BODIES + robot.SHANK_BODIES]
    for _ in range(3):
        q = rng.normal(size=m.nq)
        q[3:7] /= np.linalg.norm(q[3:7])
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        ours = np.asarray(robot.leg_link_origins(jnp.asarray(q[None], jnp.float32)))[0]
        np.testing.assert_allclose(ours, d.xpos[ids], atol=1e-5)
    # Nominal stance: d_t = 0.375 m (thigh origins) > d_nom = 0.35 m, so c_dist = 0.
    q = np.zeros(m.nq)
    q[3], q[7:] = 1.0, robot.DEFAULT_JOINT_POS
    links = robot.leg_link_origins(jnp.asarray(q[None], jnp.float32))
    assert float(jnp.min(jnp.linalg.norm(links[0], axis=-1))) == pytest.approx(0.375, abs=1e-3)


def test_base_sample_points_cover_the_box_surface():
    pts = robot.BASE_SAMPLE_POINTS
    half = np.array(robot.BASE_SIZE) / 2
    assert np.all(np.any(np.isclose(np.abs(pts), half), axis=1))
    for corner in np.array(np.meshgrid(*[[-1, 1]] * 3)).T.reshape(-1, 3) * half:
        assert np.any(np.all(np.isclose(pts, corner), axis=1))
    # Bottom face: no point of the face is more than 0.05·√2 m from a sample point.
    grid = np.stack(np.meshgrid(np.linspace(-0.3, 0.3, 61), np.linspace(-0.125, 0.125, 26)), -1).reshape(-1, 2)
    bottom = pts[np.isclose(pts[:, 2], -half[2])][:, :2]
    gap = np.min(np.linalg.norm(grid[:, None] - bottom[None], axis=-1), axis=1).max()
    assert gap <= 0.05 * np.sqrt(2) + 1e-6


def test_observation_layout_and_noise():
    assert observations.POLICY_OBS_SIZE == 235 and observations.CRITIC_OBS_SIZE == 256
    assert observations.SCAN_POINTS.shape == (187, 2)
    # x fastest: the first 17 points run along x at y = −0.5.
    np.testing.assert_allclose(observations.SCAN_POINTS[:17, 0], np.linspace(-0.8, 0.8, 17), atol=1e-6)
    np.testing.assert_allclose(observations.SCAN_POINTS[:17, 1], -0.5)
    clean = jnp.zeros((500, 235)).at[:, 48:].set(0.98)
    assert jnp.array_equal(observations.corrupt(jax.random.PRNGKey(0), clean, 0.0), clean)
    noisy = np.asarray(observations.corrupt(jax.random.PRNGKey(0), clean, 2.0))
    width = np.concatenate([np.full(3, 0.1), np.full(3, 0.2), np.full(3, 0.05), np.zeros(3), np.full(12, 0.01),
                            np.full(12, 1.5), np.zeros(12)]) * 2.0
    dev = np.abs(noisy[:, :48])
    assert np.all(dev <= width + 1e-6) and np.all(dev.max(0)[width > 0] > 0.9 * width[width > 0])
    assert np.all(noisy[:, 48:] <= 1.0) and noisy[:, 48:].min() < 0.8  # ±0.2 noise, re-clipped to 1
    # The evaluation passes the scale as a traced value (one program for all conditions): at 0 the
    # observation is exactly the clean one, at 2 exactly the constant-scale program's.
    traced = jax.jit(lambda k, c, s: observations.corrupt(k, c, s))
    assert jnp.array_equal(traced(jax.random.PRNGKey(0), clean, jnp.float32(0.0)), clean)
    assert np.array_equal(np.asarray(traced(jax.random.PRNGKey(0), clean, jnp.float32(2.0))), noisy)


def test_contact_forces_match_mujoco_contact_force():
    """The pyramid decoding of the contact-force readout (undesired contacts, foot contact) against
    MuJoCo's own mj_contactForce, on contacts of a robot that collapses onto flat ground with zero
    torque and a sideways push (so the friction components are large)."""
    from jax_pipeline.env.rough_terrain import contact_forces_world

    m = _model()
    d = mujoco.MjData(m)
    d.qpos[2], d.qpos[3], d.qpos[7:] = robot.DEFAULT_BASE_HEIGHT, 1.0, robot.DEFAULT_JOINT_POS
    d.qvel[0:2] = (1.0, 0.5)
    checked, tangential = 0, 0.0
    for _ in range(150):
        mujoco.mj_step(m, d)
        if d.ncon == 0:
            continue
        c = d.contact
        rows = c.efc_address[:, None] + np.arange(4)[None]
        ours = np.asarray(contact_forces_world(jnp.asarray(d.efc_force[rows], jnp.float32),
                                               jnp.asarray(c.friction[:, :2], jnp.float32),
                                               jnp.asarray(c.frame.reshape(-1, 3, 3), jnp.float32)))
        for i in range(d.ncon):
            local = np.zeros(6)
            mujoco.mj_contactForce(m, d, i, local)
            want = local[:3] @ c.frame[i].reshape(3, 3)
            np.testing.assert_allclose(ours[i], want, rtol=1e-4, atol=1e-3)
            tangential = max(tangential, float(np.linalg.norm(local[1:3])))
            checked += 1
    assert checked > 50 and tangential > 1.0  # friction forces were present and decoded
    # unequal edges carry friction: (Σf, μ₁(f₀−f₁), μ₂(f₂−f₃)) = (4, 2, 0), norm 4.47 > the normal 4
    f = jnp.asarray([[2.0, 0.0, 1.0, 1.0]])
    world = contact_forces_world(f, jnp.asarray([[1.0, 1.0]]), jnp.eye(3)[None])
    np.testing.assert_allclose(np.asarray(world), [[4.0, 2.0, 0.0]])
