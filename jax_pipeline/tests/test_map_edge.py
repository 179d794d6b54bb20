"""No env can walk off the collision surface (docs/environment.md "Terrain", "The map's edge").

The heightfield has collision only over its samples: the tiles plus the flat border. An evaluation
episode is 40 s with ω_z = 0, so a robot walks a straight line in whatever direction it faces; at the
largest evaluation command (1 m/s) that is 40 m. With Isaac Lab's 20 m border such a robot from an edge
tile leaves the surface, falls and is scored as a base-contact failure. With `env.terrain.border_width`
= 45 m, the shortest way from any spawn point to the edge (half a tile + the border − the 0.5 m spawn
jitter = 48.5 m on the paper grid) is more than 1.2 × 40 m.

Two checks: the geometry for every edge tile of the paper grid, and the physics at the farthest point
such a walk can reach (a robot placed there stands on the border; one placed past the edge falls).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jax_pipeline import config as config_lib
from jax_pipeline.api import uniform_plan
from jax_pipeline.config import Config, TerrainConfig
from jax_pipeline.env import RoughTerrainEnv
from jax_pipeline.env.rough_terrain import RESET_POS_XY
from jax_pipeline.env.terrain import generate, height_at

EVAL_SECONDS = Config().eval.timeout_s  # 40 s
FASTEST = max(float(np.hypot(c[0], c[1])) for c in Config().eval.commands)  # 1 m/s
OVERSHOOT = 1.2  # a walking robot may outrun its command by this factor
REACH = OVERSHOOT * FASTEST * EVAL_SECONDS  # 48 m


def test_the_border_outlasts_the_longest_evaluation_walk():
    cfg = TerrainConfig()  # the paper grid: 10 × 20 tiles of 8 m, 45 m border
    t = generate(cfg)
    ex, ey = t.extent
    # Training walks are shorter: 20 s at the square law's fastest command, √2 m/s.
    assert np.sqrt(2.0) * Config().env.episode_length_s < REACH
    for lvl in range(t.num_levels):
        for typ in range(t.num_types):
            if lvl not in (0, t.num_levels - 1) and typ not in (0, t.num_types - 1):
                continue
            ox, oy = t.origins[lvl, typ, :2]
            # the closest edge from any spawn point of this tile
            nearest = min(ox, oy, ex - ox, ey - oy) - RESET_POS_XY
            assert nearest > REACH, f"tile ({lvl}, {typ}): edge {nearest:.1f} m away, a walk reaches {REACH:.0f} m"
    # Isaac Lab's 20 m border would not do.
    t20 = generate(TerrainConfig(border_width=20.0))
    assert min(t20.origins[0, 0, :2]) - RESET_POS_XY < REACH


def test_a_robot_at_the_end_of_the_walk_stands_and_one_past_the_edge_falls():
    """One 8 m tile with the paper's 45 m border: env 0 stands at the tile centre + 48 m towards +x (the
    end of a 40 s walk at 1.2 m/s from an edge tile towards the edge), env 1 at + 50 m (past the edge).
    Zero actions for 1.5 s: env 0 is never terminated and keeps its stance height over the border;
    env 1 drops off the surface."""
    terrain = {"num_levels": 1, "num_types": 1, "tile_size": 8.0, "border_width": 45.0,
               "proportions": [0, 0, 0, 0, 1, 0], "difficulty_range": [0.0, 0.0], "max_init_level": 0}
    events = {"friction": [1.0, 1.0], "base_mass": [0.0, 0.0], "base_com": [0.0, 0.0, 0.0], "push_velocity": 0.0}
    cfg = config_lib.from_dict({"env": {"num_envs": 2, "episode_length_s": 40.0, "terrain": terrain,
                                        "events": events}})
    env = RoughTerrainEnv(cfg)
    t = env.terrain
    centre = t.origins[0, 0, :2]
    edge_x = t.extent[0]
    assert edge_x - centre[0] - RESET_POS_XY > REACH  # half a tile + the border − the spawn jitter
    xs = np.array([centre[0] + REACH, edge_x + 1.0], np.float32)
    plan = uniform_plan(tuple(env.dims))

    @jax.jit  # one compile of the reset, not one per eager op
    def start(key):
        state = env.init(key, plan)
        q = state.data.qpos
        q = q.at[:, 0].set(jnp.asarray(xs)).at[:, 1].set(float(centre[1])).at[:, 2].set(0.62)
        q = q.at[:, 3:7].set(jnp.array([1.0, 0.0, 0.0, 0.0])).at[:, 7:].set(env._default)
        return state.replace(data=state.data.replace(qpos=q, qvel=jnp.zeros_like(state.data.qvel)))

    state = start(jax.random.PRNGKey(0))
    zeros = jnp.zeros((2, env.action_size))

    @jax.jit
    def roll(s):
        def one(s, _):
            s, out = env.step(s, zeros, plan)
            return s, (s.data.qpos[:, 2], out.terminated | out.truncated)
        return jax.lax.scan(one, s, None, length=75)

    _, (z, ended) = roll(state)
    z, ended = np.asarray(z), np.asarray(ended)
    ground = float(height_at(jnp.asarray(t.heights), t.scale, jnp.asarray([[xs[0], centre[1]]]))[0])
    assert not ended[:, 0].any(), "the robot at the end of the longest walk was terminated"
    assert abs(z[-1, 0] - ground - 0.58) < 0.04, f"stance height {z[-1, 0] - ground:.3f} m over the border"
    assert ended[:, 1].any() or z[-1, 1] < -0.5, "a robot past the heightfield's edge did not fall"
