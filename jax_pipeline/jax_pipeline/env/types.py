"""Pytrees shared by the environment and the learner (docs/architecture.md, "Environment ↔ learner").

Shapes: N envs; T terrain types, L levels, B command buckets; E replayable events, R replay slots,
P payload length; C critic-observation size.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


class Dims(NamedTuple):
    t: int
    l: int  # noqa: E741 - the paper's ℓ
    b: int
    e: int
    r: int
    p: int


@struct.dataclass
class PlanArrays:
    """The curriculum's sampling tables for one iteration (sent by Rust, read at every reset)."""

    ctx_probs: jax.Array  # f32[T, L, B]
    evt_payload: jax.Array  # f32[T, L, B, E, R, P]
    evt_probs: jax.Array  # f32[T, L, B, E, R]
    evt_replay_prob: jax.Array  # f32[]


def uniform_plan(dims) -> PlanArrays:
    """The plan of a run that has seen nothing (Rust's `Plan::uniform`): uniform contexts, empty
    event buffers, no replay. Also the plan of evaluation and play, where contexts come from the
    assignment and events are always fresh. ``dims`` = (T, L, B, E, R, P)."""
    t, l, b, e, r, p = (int(d) for d in dims)
    return PlanArrays(
        ctx_probs=jnp.full((t, l, b), 1.0 / (l * b), jnp.float32),
        evt_payload=jnp.zeros((t, l, b, e, r, p), jnp.float32),
        evt_probs=jnp.zeros((t, l, b, e, r), jnp.float32),
        evt_replay_prob=jnp.zeros((), jnp.float32),
    )


def uniform_plan_host(dims) -> dict:
    """`uniform_plan` as the host arrays Rust sends (the argument of `Session.step`)."""
    return {k: np.asarray(v) for k, v in vars(uniform_plan(dims)).items()}


@struct.dataclass
class EvalAssignment:
    """Evaluation only: each env's fixed terrain cell and command."""

    level: jax.Array  # i32[N]
    terrain_type: jax.Array  # i32[N]
    command: jax.Array  # f32[N, 3]


@struct.dataclass
class EpisodeInfo:
    """Per-env episode summary; meaningful where the step's done flag is set."""

    terrain_type: jax.Array  # i32[N]
    level: jax.Array  # i32[N]
    bucket: jax.Array  # i32[N]
    length: jax.Array  # i32[N]
    ret: jax.Array  # f32[N] undiscounted task return
    distance: jax.Array  # f32[N]
    command: jax.Array  # f32[N, 3]
    safety_return: jax.Array  # f32[N] G_0^c
    collisions: jax.Array  # i32[N]
    contacts: jax.Array  # i32[N]
    graduated: jax.Array  # bool[N]
    payload: jax.Array  # f32[N, E, P]
    replayed_slot: jax.Array  # i32[N, E], -1 = fresh


@struct.dataclass
class StepOutput:
    reward: jax.Array  # f32[N]
    reward_terms: dict  # name -> f32[N] (already × weight × dt)
    cost: jax.Array  # f32[N]
    cost_terms: dict  # "ori" | "dist" | "und" -> f32[N]
    terminated: jax.Array  # bool[N]
    truncated: jax.Array  # bool[N]
    final_critic_obs: jax.Array  # f32[N, C], before auto-reset
    collision: jax.Array  # bool[N]
    contact: jax.Array  # bool[N]
    context: jax.Array  # i32[N] flat context index of this step
    reset_context: jax.Array  # i32[N] new episode's context where reset, else -1
    episode: EpisodeInfo
    level: jax.Array  # f32[N]
    # Extension (env branch): the physics state became non-finite or absurd (|qvel| > 1e3) in this
    # step. Such envs are terminated and reset, and their reward, cost and final_critic_obs are
    # zeroed so that no NaN reaches the learner; count it as a metric (it should stay 0).
    physics_failure: jax.Array  # bool[N]
