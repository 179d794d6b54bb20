"""The miki2022 height-scan noise model (jax_pipeline.distill.perception, docs/distillation.md
"Perception noise"): condition frequencies, every noise component's spread and scope, the outlier
rate, what is fixed within an episode and redrawn at a reset or mid-episode, the curriculum factor,
and that zero noise reads the exact scan. The scan is read through the env's own height-scan
function (observations.height_scan) on synthetic terrains: flat (a height error shows as itself)
and a plane sloped along x (a lateral shift δx shows as −slope·δx), with the base at yaw 0, so the
grid's frame is the world's."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jax_pipeline import config as config_lib
from jax_pipeline.distill import perception as pl
from jax_pipeline.env import observations

D = config_lib.DistillConfig()
assert D.scan_noise_model == "miki2022"
SCALE = 0.1  # terrain grid spacing (m)
SLOPE = 0.5  # height per metre along x of the sloped terrain
N = 4000  # envs per statistic (one shape: few compiles)


class ScanEnv:
    """The two things the perception model needs of an env: its height scan at shifted points and
    its episode length; the terrain is a synthetic heightfield under the real scan function."""

    def __init__(self, heights: np.ndarray, episode_steps: int = 100):
        self.heights = jnp.asarray(heights, jnp.float32)
        self.episode_steps = episode_steps

    def height_scan_shifted(self, qpos, offset, point_offset=None):
        return observations.height_scan(self.heights, SCALE, qpos[:, :3] + offset,
                                        jnp.zeros(qpos.shape[0]), point_offset)


def _terrain(slope: float) -> np.ndarray:
    x = np.arange(80) * SCALE
    return np.repeat((slope * x + 1.0)[:, None], 80, axis=1)


FLAT, SLOPED = ScanEnv(_terrain(0.0)), ScanEnv(_terrain(SLOPE))


def _qpos(n: int, slope: float = 0.0) -> jax.Array:
    """Bases in the middle of the terrain, 0.5 m above it (clean readings well inside [-1, 1])."""
    z = 1.0 + slope * 4.0 + 0.5
    return jnp.tile(jnp.asarray([4.0, 4.0, z, 1.0, 0.0, 0.0, 0.0], jnp.float32), (n, 1))


def _only(**entries) -> config_lib.DistillConfig:
    """One condition's z for all three conditions, zero except the given entries (z0 … z7)."""
    z = [0.0] * 8
    for k, v in entries.items():
        z[int(k[1:])] = v
    return dataclasses.replace(D, scan_z_nominal=tuple(z), scan_z_offset=tuple(z), scan_z_noisy=tuple(z))


@functools.lru_cache(maxsize=None)
def _step_fn(env, redraw_mid_episode):
    """One jitted observation (scan − clean scan, state) per env: the config's numbers (z, the
    condition probabilities, the noise scale, c_sk) enter as traced arguments, so every test's
    config shares one whole-program compile instead of an eager dispatch per operation."""
    base = dataclasses.replace(D, scan_mode_redraw_mid_episode=redraw_mid_episode)

    def step(key, qpos, state, first, z, probs, scale, curriculum):
        d = dataclasses.replace(base, scan_z_nominal=tuple(z[0]), scan_z_offset=tuple(z[1]),
                                scan_z_noisy=tuple(z[2]), scan_mode_probs=tuple(probs))
        clean = env.height_scan_shifted(qpos, jnp.zeros((qpos.shape[0], 3)))
        scan, state = pl.observe_scan(key, env, qpos, state, first, d, scale, 0.02, curriculum)
        return scan - clean, state
    return jax.jit(step)


def _observe(env, d, n=N, key=0, slope=0.0, steps=1, first_at=(0,), scale=1.0, curriculum=1.0):
    """Run ``steps`` observations of n envs (episodes start at the given steps); return the scans'
    deviation from the clean scan per step, f32[steps, n, 187], and the states."""
    qpos = _qpos(n, slope)
    state = pl.init_perception(n, d)
    step = _step_fn(env, d.scan_mode_redraw_mid_episode)
    z = jnp.asarray([d.scan_z_nominal, d.scan_z_offset, d.scan_z_noisy], jnp.float32)
    probs = jnp.asarray(d.scan_mode_probs, jnp.float32)
    devs, states = [], []
    for t in range(steps):
        first = jnp.full((n,), t in first_at)
        dev, state = step(jax.random.PRNGKey(1000 * key + t), qpos, state, first, z, probs,
                          jnp.float32(scale), jnp.float32(curriculum))
        devs.append(np.asarray(dev))
        states.append(state)
    return np.stack(devs), states


def test_conditions_are_drawn_in_the_configured_ratio_at_every_episode_start():
    n = N
    _, states = _observe(FLAT, D, n, steps=1)
    freq = np.bincount(np.asarray(states[0].mode), minlength=3) / n
    np.testing.assert_allclose(freq, D.scan_mode_probs, atol=0.03)  # ≥ 3.5 binomial σ
    # Other ratios are honoured too, a zero probability exactly.
    d = dataclasses.replace(D, scan_mode_probs=(0.0, 0.25, 0.75))
    _, states = _observe(FLAT, d, n, steps=1)
    freq = np.bincount(np.asarray(states[0].mode), minlength=3) / n
    assert freq[0] == 0.0 and abs(freq[1] - 0.25) < 0.03


@pytest.mark.parametrize("mode", [0, 1, 2])
def test_each_condition_has_the_papers_height_spread(mode):
    """On flat terrain a reading's error is −(ε_pz + ε_fz + w_z + ε_outlier): per condition its
    variance is z1² + z3² + z7² + z5·z4², with the defaults of Miki et al. S8."""
    n = N
    probs = [0.0, 0.0, 0.0]
    probs[mode] = 1.0
    d = dataclasses.replace(D, scan_mode_probs=tuple(probs))
    dev, states = _observe(FLAT, d, n, steps=1)
    assert np.all(np.asarray(states[0].mode) == mode)
    z = np.asarray([D.scan_z_nominal, D.scan_z_offset, D.scan_z_noisy][mode])
    want = np.sqrt(z[1] ** 2 + z[3] ** 2 + z[7] ** 2 + z[5] * z[4] ** 2)
    assert abs(dev.std() - want) < 0.03 * want
    assert abs(dev.mean()) < 0.02 * want


def test_point_height_noise_is_independent_per_point():
    d = _only(z1=0.05)
    dev, _ = _observe(FLAT, d, steps=1)
    assert abs(dev.std() - 0.05) < 0.001 and abs(dev.mean()) < 0.001
    corr = np.corrcoef(dev[0, :, 0], dev[0, :, 1])[0, 1]  # two neighbouring points of one foot
    assert abs(corr) < 0.06


def test_foot_height_noise_is_shared_by_a_foots_points_and_redrawn_every_step():
    d = _only(z3=0.04)
    dev, _ = _observe(FLAT, d, steps=2)
    foot = pl.FOOT_OF_POINT
    for g in range(pl.FEET):
        pts = dev[:, :, foot == g]
        assert np.allclose(pts, pts[:, :, :1], atol=1e-6)  # one value per foot
        assert abs(pts[0, :, 0].std() - 0.04) < 0.002
    # Feet independent of each other, and of the previous step.
    first_of = [int(np.argmax(foot == g)) for g in range(pl.FEET)]
    assert abs(np.corrcoef(dev[0, :, first_of[0]], dev[0, :, first_of[3]])[0, 1]) < 0.05
    assert abs(np.corrcoef(dev[0, :, 0], dev[1, :, 0])[0, 1]) < 0.05
    # The quadrants: four feet, each a non-empty block of the 17 × 11 grid.
    assert sorted(np.unique(foot)) == [0, 1, 2, 3] and len(foot) == 187


def test_episode_offsets_are_fixed_within_an_episode_and_redrawn_at_a_reset():
    d = dataclasses.replace(_only(z6=0.1, z7=0.1), scan_mode_redraw_mid_episode=True)
    env = ScanEnv(_terrain(0.0), episode_steps=6)
    dev, states = _observe(env, d, steps=8, first_at=(0, 5))
    # Height: one value per foot, the same every step of the episode, std z7...
    np.testing.assert_array_equal(dev[1:5], np.broadcast_to(dev[0], dev[1:5].shape))
    assert abs(dev[0, :, 0].std() - 0.1) < 0.005
    w0, w5 = np.asarray(states[0].episode_offset), np.asarray(states[5].episode_offset)
    assert np.all(np.asarray(states[4].episode_offset) == w0)
    # ...(x, y also std z6), and a new, independent one from the reset at step 5 on.
    np.testing.assert_allclose(w0.reshape(-1, 3).std(axis=0), [0.1, 0.1, 0.1], rtol=0.05)
    assert abs(np.corrcoef(w0[:, 0, 2], w5[:, 0, 2])[0, 1]) < 0.06
    np.testing.assert_array_equal(np.asarray(states[7].episode_offset), w5)


def test_the_condition_is_kept_within_an_episode_redrawn_mid_episode_and_at_a_reset():
    n = N
    env = ScanEnv(_terrain(0.0), episode_steps=6)  # redraw at step 3 of an episode
    _, states = _observe(env, D, n, steps=9, first_at=(0, 7))
    modes = [np.asarray(s.mode) for s in states]
    assert [int(s.step[0]) for s in states] == [0, 1, 2, 3, 4, 5, 6, 0, 1]
    kept = 1.0 - np.sum(np.square(D.scan_mode_probs))  # share changed by an independent redraw
    for t in (1, 2, 4, 5, 6, 8):
        np.testing.assert_array_equal(modes[t], modes[t - 1])
    for t in (3, 7):
        assert abs(np.mean(modes[t] != modes[t - 1]) - kept) < 0.03
        np.testing.assert_allclose(np.bincount(modes[t], minlength=3) / n, D.scan_mode_probs, atol=0.03)
    # The episode offsets stay through the mid-episode redraw; without it the condition stays too.
    assert np.all(np.asarray(states[3].episode_offset) == np.asarray(states[2].episode_offset))
    _, states = _observe(env, dataclasses.replace(D, scan_mode_redraw_mid_episode=False), steps=7)
    assert all(np.all(np.asarray(s.mode) == np.asarray(states[0].mode)) for s in states)


def test_outliers_hit_the_configured_share_of_points_with_the_configured_spread():
    d = _only(z4=0.3, z5=0.05)
    dev, _ = _observe(FLAT, d, steps=1)
    hit = dev != 0.0
    assert abs(hit.mean() - 0.05) < 0.002
    assert abs(dev[hit].std() - 0.3) < 0.01 and abs(dev[hit].mean()) < 0.01


def test_lateral_shifts_have_the_configured_spread_per_scope():
    """On terrain sloped along x, a reading shifted by δx reads slope·δx higher terrain."""
    for key, scope in ((1, "z0"), (2, "z2"), (3, "z6")):
        d = _only(**{scope: 0.02})
        dev, _ = _observe(SLOPED, d, slope=SLOPE, steps=1, key=key)
        dx = -dev / SLOPE
        assert abs(dx.std() - 0.02) < 0.001, scope
        foot1 = dx[:, :, pl.FOOT_OF_POINT == 1]
        assert np.allclose(foot1, foot1[:, :, :1], atol=1e-5) == (scope != "z0"), scope


def test_the_curriculum_factor_scales_the_entries_the_paper_marks():
    d = dataclasses.replace(D, scan_noise_curriculum_iterations=100)
    assert float(pl.curriculum_at(jnp.asarray(25), d)) == 0.25
    assert float(pl.curriculum_at(jnp.asarray(400), d)) == 1.0
    assert float(pl.curriculum_at(jnp.asarray(0), D)) == 1.0  # 0 iterations: full from the start
    z = np.asarray(pl.z_table(D, 0.5))
    np.testing.assert_allclose(z[0], D.scan_z_nominal, rtol=1e-6)
    np.testing.assert_allclose(z[1], np.asarray(D.scan_z_offset) * [1, 1, 1, .5, .5, 1, 1, 1], rtol=1e-6)
    np.testing.assert_allclose(z[2], np.asarray(D.scan_z_noisy) * [1, .5, .5, .5, .5, .5, 1, 1], rtol=1e-6)
    # At c_sk = 0 the noisy condition keeps only the point xy shift and the episode offsets.
    d = dataclasses.replace(_only(z1=0.1, z3=0.3), scan_mode_probs=(0.0, 0.0, 1.0))
    dev, _ = _observe(FLAT, d, steps=1, curriculum=0.0)
    assert np.all(dev == 0.0)


def test_zero_noise_reads_the_exact_scan():
    # Noise scale 0 (the evaluation's clean conditions), on the sloped terrain and at every step.
    dev, _ = _observe(SLOPED, D, slope=SLOPE, steps=3, scale=0.0)
    assert np.all(dev == 0.0)
    # All z zero at noise scale 1 likewise.
    dev, _ = _observe(SLOPED, _only(), slope=SLOPE, steps=3)
    assert np.all(dev == 0.0)
    # And a half noise scale halves every standard deviation.
    d = _only(z1=0.05)
    dev, _ = _observe(FLAT, d, steps=1, scale=0.5)
    assert abs(dev.std() - 0.025) < 0.0008


def test_a_traced_noise_scale_reads_what_a_constant_one_does():
    """Evaluation passes the condition's noise scale as a value (one program for the clean and
    noisy conditions): both noise models give the constant-scale program's scan, bit for bit."""
    n = 64
    qpos = _qpos(n)
    for d in (D, dataclasses.replace(D, scan_noise_model=config_lib.LEGACY_SCAN_NOISE_MODEL)):
        state = pl.init_perception(n, d)
        first = jnp.ones(n, bool)
        traced = jax.jit(lambda k, s, f, c, d=d: pl.observe_scan(k, FLAT, qpos, s, f, d, c, 0.02))
        for scale in (0.0, 2.0):
            const = jax.jit(lambda k, s, f, c=scale, d=d: pl.observe_scan(k, FLAT, qpos, s, f, d, c, 0.02))
            a, sa = const(jax.random.PRNGKey(3), state, first)
            b, sb = traced(jax.random.PRNGKey(3), state, first, jnp.float32(scale))
            assert np.array_equal(np.asarray(a), np.asarray(b)), (d.scan_noise_model, scale)
            assert all(np.array_equal(np.asarray(x), np.asarray(y))
                       for x, y in zip(jax.tree.leaves(sa), jax.tree.leaves(sb)))


def test_the_scan_stays_in_its_range_and_the_state_is_jittable():
    d = dataclasses.replace(D, scan_mode_probs=(0.0, 0.0, 1.0))
    n = 512
    qpos = _qpos(n)
    state = pl.init_perception(n, d)
    step = jax.jit(lambda k, s, f: pl.observe_scan(k, FLAT, qpos, s, f, d, 3.0, 0.02))
    scan, state = step(jax.random.PRNGKey(0), state, jnp.ones(n, bool))
    scan, state = step(jax.random.PRNGKey(1), state, jnp.zeros(n, bool))
    assert scan.shape == (n, 187) and float(jnp.max(jnp.abs(scan))) <= 1.0
    assert isinstance(state, pl.MikiPerceptionState) and state.episode_offset.shape == (n, 4, 3)


def test_legacy_model_stays_selectable_with_its_own_state():
    legacy = dataclasses.replace(D, scan_noise_model="legacy")
    state = pl.init_perception(8, legacy)
    assert isinstance(state, pl.PerceptionState)
    scan, state = pl.observe_scan(jax.random.PRNGKey(0), FLAT, _qpos(8), state, jnp.ones(8, bool), legacy,
                                  1.0, 0.02)
    assert isinstance(state, pl.PerceptionState) and scan.shape == (8, 187)
    with pytest.raises(config_lib.ConfigError, match="scan_noise_model"):
        pl.init_perception(8, dataclasses.replace(D, scan_noise_model="miki"))


def test_a_distill_section_without_the_model_key_is_legacy():
    """An older student's resolved config has no scan_noise_model: it keeps the legacy model."""
    assert config_lib.from_dict({"distill": {"gru_size": 8}}).distill.scan_noise_model == "legacy"
    got = config_lib.from_dict({"distill": {"scan_noise_model": "miki2022"}}).distill
    assert got == config_lib.DistillConfig()
    assert config_lib.from_dict({}).distill is None
