"""The student's perception-noise models: the height scan a robot's elevation map would give.

The teacher reads the terrain exactly (the env's clean height scan). A robot builds its elevation
map from depth sensors and its own pose estimate, so the scan it reads is wrong in structured ways.
``distill.scan_noise_model`` picks one of two models (docs/distillation.md, "Perception noise",
gives every constant and its source):

**"miki2022"** (the default of a new student): the height-sample noise of Miki et al. 2022
(Science Robotics 7, eabk2822; supplement S8). Every sample point is read at a laterally shifted
position and its height is perturbed, by Gaussian terms of three scopes: per point and step, per
foot and step, per foot and episode, plus occasional large outliers. The standard deviations are
the condition's vector z = (z0 … z7); the condition (nominal / offset / noisy) is drawn per env at
every episode start and, optionally, again at half the episode length. Our scan is a 17 × 11 grid
around the base, not circles around each foot, so a "foot" here is a quadrant of the grid (front /
rear × left / right): the points nearest each foot.

**"legacy"** (the model before it; a config without the key keeps it):

- **map misregistration**: the map is offset from the true terrain by a per-episode offset
  (x, y, z) drawn at the episode's start, which then drifts as a random walk (pose-estimate drift);
  the scan is read at the shifted position, so steps and edges appear displaced, not just noisy;
- **per-point noise**: independent Gaussian noise on every scan point at every step;
- **missing points**: every point is missing with a fixed probability at every step and then holds
  the fill value (occlusions, no return);
- **outages**: with a small probability per step the whole scan is lost for a fixed number of
  control steps (every point holds the fill value).

All magnitudes are those of the ``[distill]`` keys at ``env.noise_scale = 1``; standard deviations
scale linearly with ``env.noise_scale`` and probabilities too (clipped to 1), so the evaluation's
clean conditions (noise scale 0) read the exact scan and its noisy ones (× eval.noise_multiplier)
a proportionally worse one (the miki2022 condition probabilities do not scale). Shapes: N envs,
187 scan points.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jax_pipeline import config as config_lib
from jax_pipeline.env import observations

# miki2022 constants.
MODES = ("nominal", "offset", "noisy")
FEET = 4
# The entries of z that Miki et al. (S8, eqs. 2-4) multiply by the student curriculum factor c_sk.
CURRICULUM_MASK = np.array([
    [0, 0, 0, 0, 0, 0, 0, 0],  # nominal
    [0, 0, 0, 1, 1, 0, 0, 0],  # offset: z3, z4
    [0, 1, 1, 1, 1, 1, 0, 0],  # noisy: z1 … z5
], bool)
# The "foot" of each scan point: its quadrant of the yaw-aligned grid, 0 front-left, 1 front-right,
# 2 rear-left, 3 rear-right (x ≥ 0 is front, y ≥ 0 is left; the centre lines go front / left).
FOOT_OF_POINT = (2 * (observations.SCAN_POINTS[:, 0] < 0)
                 + (observations.SCAN_POINTS[:, 1] < 0)).astype(np.int32)


@struct.dataclass
class PerceptionState:
    offset: jax.Array  # f32[N, 3] current map offset (x, y, z) in metres, world frame
    outage: jax.Array  # i32[N] control steps of scan outage still to come (0 = scan available)


@struct.dataclass
class MikiPerceptionState:
    mode: jax.Array  # i32[N] the condition in force: 0 nominal, 1 offset, 2 noisy
    episode_offset: jax.Array  # f32[N, 4, 3] per-foot per-episode (w_x, w_y, w_z) in metres
    step: jax.Array  # i32[N] control steps since the episode started


def init_perception(num_envs: int, d: config_lib.DistillConfig
                    ) -> PerceptionState | MikiPerceptionState:
    """The state of ``d.scan_noise_model`` before the first observation, which opens an episode
    and draws everything per-episode. Legacy: zero offsets, no outage (the state older student
    checkpoints hold)."""
    if d.scan_noise_model == config_lib.LEGACY_SCAN_NOISE_MODEL:
        return PerceptionState(offset=jnp.zeros((num_envs, 3), jnp.float32),
                               outage=jnp.zeros((num_envs,), jnp.int32))
    check_model(d)
    return MikiPerceptionState(mode=jnp.zeros((num_envs,), jnp.int32),
                               episode_offset=jnp.zeros((num_envs, FEET, 3), jnp.float32),
                               step=jnp.zeros((num_envs,), jnp.int32))


def check_model(d: config_lib.DistillConfig) -> None:
    if d.scan_noise_model not in config_lib.SCAN_NOISE_MODELS:
        raise config_lib.ConfigError(f"distill.scan_noise_model must be one of "
                                     f"{config_lib.SCAN_NOISE_MODELS}, got {d.scan_noise_model!r}")


def _scaled(d: config_lib.DistillConfig, scale: float | jax.Array) -> dict:
    """The magnitudes at ``scale``: a Python number (training: a constant of the program) or a
    traced f32[] (evaluation: one program for every condition's scale)."""
    if isinstance(scale, (int, float)):
        prob = lambda p: min(max(p * scale, 0.0), 1.0)  # noqa: E731
    else:
        prob = lambda p: jnp.clip(jnp.float32(p) * scale, 0.0, 1.0)  # noqa: E731
    return {
        "point": d.scan_point_noise_std * scale,
        "offset": jnp.asarray([d.scan_offset_xy_std, d.scan_offset_xy_std, d.scan_offset_z_std]) * scale,
        "drift": jnp.asarray([d.scan_drift_xy_std, d.scan_drift_xy_std, d.scan_drift_z_std]) * scale,
        "missing": prob(d.scan_missing_prob),
        "outage": prob(d.scan_outage_prob),
    }


def advance(key: jax.Array, state: PerceptionState, first: jax.Array, d: config_lib.DistillConfig,
            scale: float, control_dt: float) -> PerceptionState:
    """The perception state of the current observation: a fresh per-episode offset where ``first``
    (bool[N], the observation opens an episode) and no outage there; elsewhere the offset takes one
    random-walk step (std ``drift · √dt``) and the outage counter counts down or starts."""
    s = _scaled(d, scale)
    k_off, k_drift, k_out = jax.random.split(key, 3)
    n = first.shape[0]
    fresh = jax.random.normal(k_off, (n, 3)) * s["offset"]
    walked = state.offset + jax.random.normal(k_drift, (n, 3)) * (s["drift"] * jnp.sqrt(control_dt))
    offset = jnp.where(first[:, None], fresh, walked)
    starts = jax.random.uniform(k_out, (n,)) < s["outage"]
    counting = jnp.maximum(state.outage - 1, 0)
    outage = jnp.where(counting > 0, counting, jnp.where(starts, d.scan_outage_steps, 0))
    outage = jnp.where(first, 0, outage).astype(jnp.int32)
    return PerceptionState(offset=offset.astype(jnp.float32), outage=outage)


def corrupt_scan(key: jax.Array, shifted_scan: jax.Array, state: PerceptionState,
                 d: config_lib.DistillConfig, scale: float) -> jax.Array:
    """The scan the student sees, f32[N, 187], from the scan read at the offset position
    (``env.height_scan_shifted(qpos, state.offset)``): per-point noise, re-clipped to the scan's
    range [−1, 1], then missing points and outages set to ``scan_fill_value``."""
    s = _scaled(d, scale)
    k_point, k_miss = jax.random.split(key)
    noisy = jnp.clip(shifted_scan + jax.random.normal(k_point, shifted_scan.shape) * s["point"], -1.0, 1.0)
    missing = jax.random.uniform(k_miss, shifted_scan.shape) < s["missing"]
    missing = missing | (state.outage > 0)[:, None]
    return jnp.where(missing, jnp.float32(d.scan_fill_value), noisy)


def _observe_legacy(key: jax.Array, env: Any, qpos: jax.Array, state: PerceptionState, first: jax.Array,
                    d: config_lib.DistillConfig, scale: float, control_dt: float
                    ) -> tuple[jax.Array, PerceptionState]:
    k_adv, k_scan = jax.random.split(key)
    state = advance(k_adv, state, first, d, scale, control_dt)
    shifted = env.height_scan_shifted(qpos, state.offset)
    return corrupt_scan(k_scan, shifted, state, d, scale), state


# --- miki2022 -----------------------------------------------------------------------------------

def curriculum_at(iteration: jax.Array, d: config_lib.DistillConfig) -> jax.Array:
    """c_sk = min(1, i / scan_noise_curriculum_iterations) (1 throughout if that is 0)."""
    if d.scan_noise_curriculum_iterations <= 0:
        return jnp.ones((), jnp.float32)
    return jnp.clip(jnp.asarray(iteration, jnp.float32) / float(d.scan_noise_curriculum_iterations), 0.0, 1.0)


def z_table(d: config_lib.DistillConfig, curriculum: jax.Array | float = 1.0) -> jax.Array:
    """f32[3, 8]: z of the nominal, offset and noisy conditions at curriculum factor c_sk."""
    base = jnp.asarray([d.scan_z_nominal, d.scan_z_offset, d.scan_z_noisy], jnp.float32)
    return base * jnp.where(jnp.asarray(CURRICULUM_MASK), jnp.asarray(curriculum, jnp.float32), 1.0)


def _scaled_z(d: config_lib.DistillConfig, mode: jax.Array, scale: float,
              curriculum: jax.Array | float) -> jax.Array:
    """f32[N, 8]: each env's z at the noise scale (standard deviations × scale, z5 × scale ≤ 1)."""
    z = z_table(d, curriculum)[mode] * jnp.float32(scale)
    return z.at[:, 5].set(jnp.clip(z[:, 5], 0.0, 1.0))


def redraw_step(d: config_lib.DistillConfig, episode_steps: int) -> int:
    """The episode step at which the condition is drawn again (-1: never)."""
    half = int(episode_steps) // 2
    return half if d.scan_mode_redraw_mid_episode and half >= 1 else -1


def advance_miki(key: jax.Array, state: MikiPerceptionState, first: jax.Array,
                 d: config_lib.DistillConfig, scale: float, redraw_at: int,
                 curriculum: jax.Array | float = 1.0) -> MikiPerceptionState:
    """The state of the current observation: where ``first`` (bool[N]) a fresh condition and fresh
    per-foot episode offsets w ~ N(0, (z6, z6, z7)); at step ``redraw_at`` of an episode a fresh
    condition (w kept); elsewhere both kept."""
    k_mode, k_w = jax.random.split(key)
    n = first.shape[0]
    step = jnp.where(first, 0, state.step + 1).astype(jnp.int32)
    redraw = first | ((step == redraw_at) & (redraw_at >= 1))
    logits = jnp.log(jnp.asarray(d.scan_mode_probs, jnp.float32))
    drawn = jax.random.categorical(k_mode, logits, shape=(n,)).astype(jnp.int32)
    mode = jnp.where(redraw, drawn, state.mode)
    z = _scaled_z(d, mode, scale, curriculum)
    w = jax.random.normal(k_w, (n, FEET, 3)) * jnp.stack([z[:, 6], z[:, 6], z[:, 7]], -1)[:, None, :]
    episode_offset = jnp.where(first[:, None, None], w, state.episode_offset).astype(jnp.float32)
    return MikiPerceptionState(mode=mode, episode_offset=episode_offset, step=step)


def miki_point_offsets(key: jax.Array, state: MikiPerceptionState, d: config_lib.DistillConfig,
                       scale: float, curriculum: jax.Array | float = 1.0) -> jax.Array:
    """f32[N, 187, 3]: every sample point's lateral shift (x, y, in the scan's yaw-aligned frame)
    and height error (z, added to the map's height) of this step, Miki et al. S8:
    x_p += ε_px + ε_fx + w_x, y_p likewise, h_p = h + ε_pz + ε_fz + w_z + ε_outlier."""
    z = _scaled_z(d, state.mode, scale, curriculum)
    n, p = state.mode.shape[0], len(FOOT_OF_POINT)
    k_pxy, k_pz, k_fxy, k_fz, k_out, k_hit = jax.random.split(key, 6)
    point_xy = jax.random.normal(k_pxy, (n, p, 2)) * z[:, None, 0:1]
    point_z = jax.random.normal(k_pz, (n, p)) * z[:, 1:2]
    foot_xy = jax.random.normal(k_fxy, (n, FEET, 2)) * z[:, None, 2:3]
    foot_z = jax.random.normal(k_fz, (n, FEET)) * z[:, 3:4]
    hit = jax.random.uniform(k_hit, (n, p)) < z[:, 5:6]
    outlier = jnp.where(hit, jax.random.normal(k_out, (n, p)) * z[:, 4:5], 0.0)
    foot = jnp.asarray(FOOT_OF_POINT)
    w = state.episode_offset[:, foot, :]  # [N, P, 3]
    dxy = point_xy + foot_xy[:, foot, :] + w[..., :2]
    dz = point_z + foot_z[:, foot] + w[..., 2] + outlier
    return jnp.concatenate([dxy, dz[..., None]], axis=-1)


def _observe_miki(key: jax.Array, env: Any, qpos: jax.Array, state: MikiPerceptionState,
                  first: jax.Array, d: config_lib.DistillConfig, scale: float,
                  curriculum: jax.Array | float) -> tuple[jax.Array, MikiPerceptionState]:
    k_adv, k_scan = jax.random.split(key)
    state = advance_miki(k_adv, state, first, d, scale, redraw_step(d, env.episode_steps), curriculum)
    offsets = miki_point_offsets(k_scan, state, d, scale, curriculum)
    # The scan is base z − map height − 0.5: a map height error +dz reads as −dz.
    point_offset = offsets * jnp.asarray([1.0, 1.0, -1.0], jnp.float32)
    zero = jnp.zeros((qpos.shape[0], 3), jnp.float32)
    return env.height_scan_shifted(qpos, zero, point_offset), state


def observe_scan(key: jax.Array, env: Any, qpos: jax.Array, state: Any, first: jax.Array,
                 d: config_lib.DistillConfig, scale: float, control_dt: float,
                 curriculum: jax.Array | float = 1.0) -> tuple[jax.Array, Any]:
    """Advance the perception state to the current observation and return (student scan, state)
    under ``d.scan_noise_model``. ``curriculum`` is miki2022's c_sk (``curriculum_at``; 1 outside
    training); the legacy model ignores it."""
    if d.scan_noise_model == config_lib.LEGACY_SCAN_NOISE_MODEL:
        return _observe_legacy(key, env, qpos, state, first, d, scale, control_dt)
    check_model(d)
    return _observe_miki(key, env, qpos, state, first, d, scale, curriculum)
