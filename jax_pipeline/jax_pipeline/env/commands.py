"""Velocity commands with command buckets (docs/environment.md "Commands"; the b of z = (τ, ℓ, b)).

Responsible for drawing (vx, vy) inside a command bucket, Isaac Lab's heading control for ω_z, and the
bucket of a given command (evaluation). Bucket b ∈ [0, B) holds commands whose planar speed lies in
[b/B, (b+1)/B]·max_speed; a draw takes the speed uniformly in that interval and the direction uniformly
on the circle. Resampling (every ``resample_s``) keeps the bucket.

Standing commands (all zero, Isaac Lab's ``rel_standing_envs``) have speed 0 and so belong to bucket 0:
a bucket-0 draw is standing with probability min(1, B·standing_fraction), which keeps Isaac Lab's 2 %
of standing commands overall when buckets are uniform, and keeps every command inside its bucket.

All functions are batched over N envs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jax_pipeline.config import CommandConfig


class CommandDraw(NamedTuple):
    lin_vel: jax.Array  # f32[N, 2] commanded (vx, vy) in the base frame
    heading: jax.Array  # f32[N] heading target (world yaw)
    standing: jax.Array  # bool[N]


def sample_commands(key: jax.Array, bucket: jax.Array, cfg: CommandConfig) -> CommandDraw:
    """A command inside each env's bucket: speed ~ U(b/B, (b+1)/B)·max_speed, direction ~ U(−π, π)."""
    k_speed, k_dir, k_stand, k_head = jax.random.split(key, 4)
    n = bucket.shape[0]
    speed = (bucket + jax.random.uniform(k_speed, (n,))) / cfg.num_buckets * cfg.max_speed
    theta = jax.random.uniform(k_dir, (n,), minval=-jnp.pi, maxval=jnp.pi)
    vx = jnp.clip(speed * jnp.cos(theta), *cfg.lin_vel_x)  # guards only: the disc fits the ranges
    vy = jnp.clip(speed * jnp.sin(theta), *cfg.lin_vel_y)
    p_stand = min(1.0, cfg.num_buckets * cfg.standing_fraction)
    standing = (bucket == 0) & (jax.random.uniform(k_stand, (n,)) < p_stand)
    lin_vel = jnp.where(standing[:, None], 0.0, jnp.stack([vx, vy], axis=-1))
    heading = jax.random.uniform(k_head, (n,), minval=-jnp.pi, maxval=jnp.pi)
    return CommandDraw(lin_vel, heading, standing)


def wrap_to_pi(angle: jax.Array) -> jax.Array:
    return (angle + jnp.pi) % (2 * jnp.pi) - jnp.pi


def heading_control(heading_target: jax.Array, yaw: jax.Array, standing: jax.Array,
                    cfg: CommandConfig) -> jax.Array:
    """ω_z = clip(stiffness·wrap(heading_target − yaw), ang_vel_z range); 0 for standing envs."""
    wz = jnp.clip(cfg.heading_stiffness * wrap_to_pi(heading_target - yaw), *cfg.ang_vel_z)
    return jnp.where(standing, 0.0, wz)


def bucket_of(lin_vel: jax.Array, cfg: CommandConfig) -> jax.Array:
    """The bucket of commands f32[..., 2]: ⌊|v_xy| / max_speed · B⌋ clipped to [0, B): i32[...]."""
    speed = jnp.linalg.norm(lin_vel, axis=-1)
    b = jnp.floor(speed / cfg.max_speed * cfg.num_buckets).astype(jnp.int32)
    return jnp.clip(b, 0, cfg.num_buckets - 1)
