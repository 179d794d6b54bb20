"""Replayable randomized events ξ (paper Sec. 2.5 "event replay"; docs/environment.md).

Responsible for each event's payload (the random draws that fully determine a realization), drawing
payloads fresh, choosing between fresh draws and buffered realizations from the plan
(``evt_payload`` / ``evt_probs`` / ``evt_replay_prob``), and turning payloads into the per-env
physical parameters (batched ``mjx.Model`` fields) and the push schedule.

The event types, their payload sizes and what each payload is and how it is drawn are listed once,
in ``event_payloads.json`` beside this module (docs/environment.md's table is generated from it);
payloads are zero-padded to P = max payload size on the E axis, and each fresh draw's ranges are
the ``env.events.*`` keys.

Every event is always active. ``env.events.replayable`` lists the ones exposed on the E axis
(in that order): only those can be replayed and are reported per episode; the others are drawn fresh.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jax_pipeline.config import EventConfig

# The event table shared with psc's config validation (one file, read by both languages).
_TABLE = json.loads((Path(__file__).parent / "event_payloads.json").read_text(encoding="utf-8"))
PAYLOAD_SIZES: dict[str, int] = {e["name"]: e["size"] for e in _TABLE["events"]}
PUSHES_PER_PAYLOAD: int = _TABLE["pushes_per_payload"]
assert PAYLOAD_SIZES["push"] == 3 * PUSHES_PER_PAYLOAD, "a push payload is (time, dv_x, dv_y) per push"
# The mjx.Model fields the events set per env (model_fields' keys): the env hands their nominal
# values to model_fields and substitutes the batched result into the model.
MODEL_FIELDS: tuple[str, ...] = ("geom_friction", "body_mass", "body_ipos", "body_inertia")


def check_replayable(names: tuple[str, ...]) -> None:
    unknown = [n for n in names if n not in PAYLOAD_SIZES]
    if unknown or len(set(names)) != len(names):
        raise ValueError(
            f"env.events.replayable must list distinct names from {sorted(PAYLOAD_SIZES)}, got {list(names)}"
        )


def draw_fresh(key: jax.Array, num_envs: int, cfg: EventConfig) -> dict[str, jax.Array]:
    """Fresh payloads of every event: name → f32[N, size]."""
    k_fr, k_m, k_c, k_t, k_v = jax.random.split(key, 5)
    com_range = jnp.asarray(cfg.base_com, dtype=jnp.float32)
    interval = jax.random.uniform(k_t, (num_envs, PUSHES_PER_PAYLOAD, 1),
                                  minval=cfg.push_interval_s[0], maxval=cfg.push_interval_s[1])
    dv = jax.random.uniform(k_v, (num_envs, PUSHES_PER_PAYLOAD, 2),
                            minval=-cfg.push_velocity, maxval=cfg.push_velocity)
    return {
        "friction": jax.random.uniform(k_fr, (num_envs, 1), minval=cfg.friction[0], maxval=cfg.friction[1]),
        "base_mass": jax.random.uniform(k_m, (num_envs, 1), minval=cfg.base_mass[0], maxval=cfg.base_mass[1]),
        "base_com": jax.random.uniform(k_c, (num_envs, 3), minval=-1.0, maxval=1.0) * com_range,
        "push": jnp.concatenate([interval, dv], axis=-1).reshape(num_envs, 3 * PUSHES_PER_PAYLOAD),
    }


class EventChoice(NamedTuple):
    payloads: dict  # name -> f32[N, size], the realizations used this episode (all events)
    payload: jax.Array  # f32[N, E, P] replayable ones, zero-padded (reported per episode)
    replayed_slot: jax.Array  # i32[N, E], −1 = drawn fresh


def choose_events(key: jax.Array, fresh: dict[str, jax.Array], replayable: tuple[str, ...],
                  context: tuple[jax.Array, jax.Array, jax.Array], evt_payload: jax.Array,
                  evt_probs: jax.Array, evt_replay_prob: jax.Array,
                  eligible: jax.Array | None = None) -> EventChoice:
    """Event replay at reset (Sec. 2.5).

    For each replayable event e of an env in context (τ, ℓ, b): if the env is ``eligible`` (bool[N];
    the env uses prioritized allocation, i.e. has graduated — see the env) and the context's buffer
    is non-empty (Σ_r evt_probs[τ,ℓ,b,e,r] > 0), with probability ``evt_replay_prob`` take slot
    r ~ evt_probs[τ,ℓ,b,e,:] and apply evt_payload[τ,ℓ,b,e,r,:]; otherwise keep the fresh draw.
    """
    tau, level, bucket = context
    n = tau.shape[0]
    p_max = evt_payload.shape[-1]
    payloads = dict(fresh)
    reported, slots = [], []
    keys = jax.random.split(key, 2 * max(len(replayable), 1))
    for e, name in enumerate(replayable):
        size = PAYLOAD_SIZES[name]
        probs = evt_probs[tau, level, bucket, e]  # f32[N, R]
        nonempty = probs.sum(-1) > 0
        if eligible is not None:
            nonempty = nonempty & eligible
        replay = nonempty & (jax.random.uniform(keys[2 * e], (n,)) < evt_replay_prob)
        logits = jnp.log(jnp.where(nonempty[:, None], jnp.maximum(probs, 0.0), 1.0))
        slot = jax.random.categorical(keys[2 * e + 1], logits, axis=-1).astype(jnp.int32)
        buffered = evt_payload[tau, level, bucket, e, slot, :size]  # f32[N, size]
        used = jnp.where(replay[:, None], buffered, fresh[name])
        payloads[name] = used
        reported.append(jnp.pad(used, ((0, 0), (0, p_max - size))))
        slots.append(jnp.where(replay, slot, -1))
    if replayable:
        payload = jnp.stack(reported, axis=1)
        replayed_slot = jnp.stack(slots, axis=1)
    else:
        payload = jnp.zeros((n, 0, p_max), jnp.float32)
        replayed_slot = jnp.zeros((n, 0), jnp.int32)
    return EventChoice(payloads, payload, replayed_slot)


def model_fields(payloads: dict[str, jax.Array], nominal: dict[str, jax.Array], base_body: int) -> dict[str, jax.Array]:
    """Per-env physical parameters as batched mjx.Model fields.

    Args:
      payloads: the used realizations (name → f32[N, size]).
      nominal: the model's nominal value of each of ``MODEL_FIELDS``: ``geom_friction`` f32[G, 3],
        ``body_mass`` f32[NB], ``body_ipos`` f32[NB, 3], ``body_inertia`` f32[NB, 3].
      base_body: body id of the base.
    Returns: geom_friction f32[N, G, 3], body_mass f32[N, NB], body_ipos f32[N, NB, 3],
      body_inertia f32[N, NB, 3].
    """
    n = payloads["friction"].shape[0]
    mu = payloads["friction"][:, 0]
    # Sliding friction of every geom = μ; MJX takes the max of the two geoms, so the pair gets μ.
    geom_friction = jnp.broadcast_to(nominal["geom_friction"], (n,) + nominal["geom_friction"].shape)
    geom_friction = geom_friction.at[:, :, 0].set(mu[:, None])
    m0 = nominal["body_mass"][base_body]
    m_new = m0 + payloads["base_mass"][:, 0]
    body_mass = jnp.broadcast_to(nominal["body_mass"], (n,) + nominal["body_mass"].shape)
    body_mass = body_mass.at[:, base_body].set(m_new)
    # Isaac Lab's add_base_mass recomputes the inertia: scale it with the mass ratio.
    body_inertia = jnp.broadcast_to(nominal["body_inertia"], (n,) + nominal["body_inertia"].shape)
    body_inertia = body_inertia.at[:, base_body].set(nominal["body_inertia"][base_body] * (m_new / m0)[:, None])
    body_ipos = jnp.broadcast_to(nominal["body_ipos"], (n,) + nominal["body_ipos"].shape)
    body_ipos = body_ipos.at[:, base_body].add(payloads["base_com"])
    return {"geom_friction": geom_friction, "body_mass": body_mass, "body_ipos": body_ipos,
            "body_inertia": body_inertia}


def push_schedule(payload_push: jax.Array) -> jax.Array:
    """Push payload f32[N, 9] → schedule f32[N, 3, 3] of (interval, dvx, dvy) rows."""
    return payload_push.reshape(payload_push.shape[0], PUSHES_PER_PAYLOAD, 3)
