"""Curriculum contexts z = (τ, ℓ, b) at episode resets (paper Sec. 2.1, Eq. 1; docs/curriculum.md).

Responsible for the flat context index, the capability curriculum (Isaac Lab's terrain-progression
rule, run in JAX at reset because it needs the episode's final distance), graduation, and drawing the
next episode's (level, bucket): graduated envs from p_j^ctx(ℓ, b | τ) (``plan.ctx_probs``), the others
from the progression rule with a uniform bucket. τ is fixed per env: τ = ⌊i·T/N⌋.

All functions are batched over N envs and jit-compatible.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


def terrain_type_of_env(num_envs: int, num_types: int) -> np.ndarray:
    """τ_i = ⌊i·T/N⌋ (docs/architecture.md, "Context indexing"): i32[N]."""
    return (np.arange(num_envs) * num_types // num_envs).astype(np.int32)


def flat_context(terrain_type: jax.Array, level: jax.Array, bucket: jax.Array,
                 num_levels: int, num_buckets: int) -> jax.Array:
    """Flat context index (τ·L + ℓ)·B + b, i32[N]."""
    return (terrain_type * num_levels + level) * num_buckets + bucket


def terrain_progression(level: jax.Array, distance: jax.Array, command_xy_norm: jax.Array,
                        promote_distance: float, episode_length_s: float) -> jax.Array:
    """Isaac Lab's ``terrain_levels_vel`` rule: the level after an episode, i32[N] (unclipped).

    promote if distance > promote_distance (Isaac Lab: half the tile edge; ``env.terrain.
    promote_fraction`` × ``tile_size``); demote if distance < 0.5·|cmd_xy|·episode_length_s and not
    promoted. The result may be −1 (clip at 0) or L (the env cleared the top level: it graduates).
    """
    up = distance > promote_distance
    down = (distance < 0.5 * command_xy_norm * episode_length_s) & ~up
    return level + up.astype(jnp.int32) - down.astype(jnp.int32)


def initial_levels(key: jax.Array, num_envs: int, max_init_level: int, num_levels: int) -> jax.Array:
    """Initial levels U{0..min(max_init_level, L−1)}: i32[N]."""
    top = min(max_init_level, num_levels - 1)
    return jax.random.randint(key, (num_envs,), 0, top + 1, dtype=jnp.int32)


def draw_from_ctx_probs(key: jax.Array, terrain_type: jax.Array, ctx_probs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(ℓ, b) ~ p^ctx(ℓ, b | τ) per env: two i32[N]. An all-zero slice falls back to uniform."""
    _, num_levels, num_buckets = ctx_probs.shape
    probs = ctx_probs[terrain_type].reshape(terrain_type.shape[0], num_levels * num_buckets)
    probs = jnp.where(probs.sum(-1, keepdims=True) > 0, jnp.maximum(probs, 0.0), 1.0)
    idx = jax.random.categorical(key, jnp.log(probs), axis=-1).astype(jnp.int32)
    return idx // num_buckets, idx % num_buckets


class ContextDraw(NamedTuple):
    level: jax.Array  # i32[N]
    bucket: jax.Array  # i32[N]
    graduated: jax.Array  # bool[N] (after this reset)


def next_contexts(key: jax.Array, terrain_type: jax.Array, level: jax.Array, graduated: jax.Array,
                  distance: jax.Array, command_xy_norm: jax.Array, ctx_probs: jax.Array,
                  promote_distance: float, episode_length_s: float, graduate: bool = True) -> ContextDraw:
    """The next episode's context for every env (the caller keeps it only where an episode ended).

    A non-graduated env moves by the progression rule. With ``graduate`` (every prioritized
    method, paper Sec. 2.4) an env that passes the top level graduates (permanently) and, like
    every graduated env, draws (ℓ, b) from ``ctx_probs[τ]``. Without it (the Baseline: Isaac Lab's
    terrain curriculum, ``update_env_origins``) it is sent to a uniformly random level in
    {0..L−1} and the promote/demote rule continues from there; it never graduates.
    """
    _, num_levels, num_buckets = ctx_probs.shape
    k_ctx, k_bucket = jax.random.split(key)
    progressed = terrain_progression(level, distance, command_xy_norm, promote_distance, episode_length_s)
    passed = progressed >= num_levels
    u_bucket = jax.random.randint(k_bucket, level.shape, 0, num_buckets, dtype=jnp.int32)
    if not graduate:
        restart = jax.random.randint(k_ctx, level.shape, 0, num_levels, dtype=jnp.int32)
        return ContextDraw(level=jnp.where(passed, restart, jnp.clip(progressed, 0, num_levels - 1)),
                           bucket=u_bucket, graduated=jnp.zeros_like(graduated))
    graduated = graduated | passed
    g_level, g_bucket = draw_from_ctx_probs(k_ctx, terrain_type, ctx_probs)
    return ContextDraw(
        level=jnp.where(graduated, g_level, jnp.clip(progressed, 0, num_levels - 1)),
        bucket=jnp.where(graduated, g_bucket, u_bucket),
        graduated=graduated,
    )
