"""The robot holds its default pose: zero actions (PD targets = the default joint positions) on flat
ground, through the env's own physics, for a whole 20 s episode.

A standing quadruped under its nominal PD must come to rest, not sag, creep or fall: this is the
precondition of any learning (docs/environment.md "Standing"). From the default pose with events off,
every env must be at rest within 3 cm of the nominal height after 1 s; from the training resets
(joint positions × U(0.5, 1.5), base velocity ±0.5 in all six directions) with every event on
(friction 0.5–1.25, ±5 kg, CoM offsets, 0.5 m/s pushes), ≥ 95 % must stand 20 s. The second needs
kp 100: at kp 80 the strained stance a reset leaves is close to neutrally stable and 10 % of envs
topple within seconds (docs/environment.md "Standing").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jax_pipeline import config as config_lib
from jax_pipeline import xla
from jax_pipeline.api import uniform_plan
from jax_pipeline.env import RoughTerrainEnv, robot
from jax_pipeline.env.terrain import height_at

# The real MJX env on CPU: compiles for minutes on a cold cache (docs/testing.md).
pytestmark = pytest.mark.slow

NUM_ENVS = 16
RESET_ENVS = 64  # the training-reset test: a fraction of 64 envs
STEPS = 999  # 20 s at 50 Hz, less the step at which the episode ends (and resets)
CHUNK = 50  # 1 s
FLAT = {"num_levels": 1, "num_types": 4, "tile_size": 4.0, "border_width": 2.0,
        "proportions": [0, 0, 0, 0, 1, 0], "difficulty_range": [0.0, 0.0], "max_init_level": 0}
EVENTS_OFF = {"friction": [1.0, 1.0], "base_mass": [0.0, 0.0], "base_com": [0.0, 0.0, 0.0], "push_velocity": 0.0}


def _stand(events: dict | None, nominal_start: bool, num_envs: int = NUM_ENVS):
    env_cfg = {"num_envs": num_envs, "episode_length_s": 20.0, "terrain": FLAT}
    if events is not None:
        env_cfg["events"] = events
    env = RoughTerrainEnv(config_lib.from_dict({"env": env_cfg}))
    plan = uniform_plan(tuple(env.dims))
    zeros = jnp.zeros((num_envs, env.action_size))

    # 20 s of 16 or 64 envs: full optimization even where the suite compiles at level 0 (xla.py).
    @xla.jit_long_running
    def chunk(state):
        def one(s, _):
            s, out = env.step(s, zeros, plan)
            q = s.data.qpos
            ground = height_at(env._heights, env.terrain.scale, q[:, :2])
            return s, (q[:, 2] - ground, jnp.linalg.norm(s.data.qvel[:, :3], axis=-1), out.terminated)
        return jax.lax.scan(one, state, None, length=CHUNK)

    # Jitted: one compile of the reset instead of a few hundred eager ones (one per op and shape).
    @jax.jit
    def start(key):
        state = env.init(key, plan)
        if nominal_start:  # the default pose at rest, upright, just above the ground (no reset noise)
            q = state.data.qpos.at[:, 3:7].set(jnp.array([1.0, 0.0, 0.0, 0.0])).at[:, 7:].set(env._default)
            state = state.replace(data=state.data.replace(qpos=q, qvel=jnp.zeros_like(state.data.qvel)))
        return state

    state = start(jax.random.PRNGKey(3))
    heights, speeds, terminated = [], [], []
    for _ in range(-(-STEPS // CHUNK)):
        state, (h, v, t) = chunk(state)
        heights.append(np.asarray(h)), speeds.append(np.asarray(v)), terminated.append(np.asarray(t))
    return tuple(np.concatenate(x)[:STEPS] for x in (heights, speeds, terminated))


@pytest.fixture(scope="module")
def events_off():
    return _stand(EVENTS_OFF, nominal_start=True)


def test_zero_actions_stand_still_for_20_s_with_events_off(events_off):
    heights, speeds, terminated = events_off
    assert not terminated.any(), f"envs fell: {np.nonzero(terminated.any(0))[0].tolist()}"
    settled = slice(CHUNK, None)  # after 1 s
    assert speeds[settled].max() < 0.05, f"base still moving at up to {speeds[settled].max():.3f} m/s"
    # PD compliance under the robot's weight: about 2 cm below the default pose's 0.60 m
    first_10_s = np.abs(heights[CHUNK:10 * CHUNK] - robot.DEFAULT_BASE_HEIGHT)
    assert first_10_s.max() < 0.03, f"base height off nominal by up to {first_10_s.max():.3f} m"
    # MuJoCo's soft friction lets loaded feet creep; impratio keeps it to about a centimetre in 20 s
    creep = heights[CHUNK] - heights[-1]
    assert np.all(np.abs(creep) < 0.015), f"base sank by up to {np.abs(creep).max():.3f} m in 19 s"


def test_zero_actions_stand_with_training_resets_and_events():
    heights, speeds, terminated = _stand(None, nominal_start=False, num_envs=RESET_ENVS)
    standing = ~terminated.any(0)
    # measured on seeds 3 / 4 / 5: 62 / 64 / 62 of 64 (at kp 80: 59 / 58 / 56)
    assert standing.mean() >= 0.95, f"only {standing.mean():.0%} of envs stood 20 s"
