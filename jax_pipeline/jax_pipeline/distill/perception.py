"""The student's perception-noise model: the height scan a robot's elevation map would give.

The teacher reads the terrain exactly (the env's clean height scan). A robot builds its elevation
map from depth sensors and its own pose estimate, so the scan it reads is wrong in structured ways
(docs/distillation.md, "Perception noise", for the sources and magnitudes):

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
a proportionally worse one. Shapes: N envs, 187 scan points.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jax_pipeline import config as config_lib


@struct.dataclass
class PerceptionState:
    offset: jax.Array  # f32[N, 3] current map offset (x, y, z) in metres, world frame
    outage: jax.Array  # i32[N] control steps of scan outage still to come (0 = scan available)


def init_perception(num_envs: int) -> PerceptionState:
    """Zero offsets, no outage. The first observation of every episode draws its own offset."""
    return PerceptionState(offset=jnp.zeros((num_envs, 3), jnp.float32),
                           outage=jnp.zeros((num_envs,), jnp.int32))


def _scaled(d: config_lib.DistillConfig, scale: float) -> dict:
    prob = lambda p: min(max(p * scale, 0.0), 1.0)  # noqa: E731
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


def observe_scan(key: jax.Array, env: Any, qpos: jax.Array, state: PerceptionState, first: jax.Array,
                 d: config_lib.DistillConfig, scale: float, control_dt: float
                 ) -> tuple[jax.Array, PerceptionState]:
    """Advance the perception state to the current observation and return (student scan, state)."""
    k_adv, k_scan = jax.random.split(key)
    state = advance(k_adv, state, first, d, scale, control_dt)
    shifted = env.height_scan_shifted(qpos, state.offset)
    return corrupt_scan(k_scan, shifted, state, d, scale), state
