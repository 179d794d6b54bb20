"""Task reward terms (Isaac Lab's rough-terrain velocity tracking; docs/environment.md "Rewards").

Responsible for the named reward terms, each already multiplied by weight × control dt (Isaac Lab's
reward manager computes func · weight · dt). The safety cost is elsewhere (safety.py) and never enters
the reward.

The terms are the reward weights of the config schema: every ``env.rewards.*`` key of unit ``1/s``
(weights are per second) names one, in the schema's order (``REWARD_NAMES``); the section's other
keys are the terms' parameters (``tracking_std``, ``feet_air_time_threshold``). ``reward_terms``
computes a raw value for each and fails, naming it, on a weight without a term or a term without a
weight — neither can be dropped silently.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jax_pipeline.config import SCHEMA_KEYS, RewardConfig

# The unit of a reward weight in the schema (term × weight × dt is a reward per step).
WEIGHT_UNIT = "1/s"
REWARD_NAMES: tuple[str, ...] = tuple(
    name.removeprefix("env.rewards.") for name, key in SCHEMA_KEYS.items()
    if name.startswith("env.rewards.") and key["unit"] == WEIGHT_UNIT)


def reward_terms(cfg: RewardConfig, dt: float, *, command: jax.Array, base_lin_vel: jax.Array,
                 base_ang_vel: jax.Array, joint_torque: jax.Array, joint_acc: jax.Array,
                 action: jax.Array, last_action: jax.Array, first_contact: jax.Array,
                 air_time_at_touchdown: jax.Array, thigh_contact: jax.Array) -> dict[str, jax.Array]:
    """Every term f32[N], already × weight × dt.

    Args (batched over N):
      command f32[N, 3] (vx, vy, ωz); base_lin_vel, base_ang_vel f32[N, 3] in the base frame;
      joint_torque, joint_acc f32[N, 12]; action, last_action f32[N, 12];
      first_contact bool[N, 4] (a foot touched down this step), air_time_at_touchdown f32[N, 4]
      (length of the air phase that just ended); thigh_contact bool[N, 4] (> 1 N in any substep).
    """
    var = cfg.tracking_std**2
    lin_err = jnp.sum(jnp.square(command[:, :2] - base_lin_vel[:, :2]), axis=-1)
    ang_err = jnp.square(command[:, 2] - base_ang_vel[:, 2])
    moving = jnp.linalg.norm(command[:, :2], axis=-1) > 0.1
    air = jnp.sum((air_time_at_touchdown - cfg.feet_air_time_threshold) * first_contact, axis=-1)
    raw = {
        "track_lin_vel_xy": jnp.exp(-lin_err / var),
        "track_ang_vel_z": jnp.exp(-ang_err / var),
        "lin_vel_z": jnp.square(base_lin_vel[:, 2]),
        "ang_vel_xy": jnp.sum(jnp.square(base_ang_vel[:, :2]), axis=-1),
        "joint_torques": jnp.sum(jnp.square(joint_torque), axis=-1),
        "joint_acc": jnp.sum(jnp.square(joint_acc), axis=-1),
        "action_rate": jnp.sum(jnp.square(action - last_action), axis=-1),
        "feet_air_time": jnp.where(moving, air, 0.0),
        "undesired_contacts": jnp.sum(thigh_contact.astype(jnp.float32), axis=-1),
    }
    if set(raw) != set(REWARD_NAMES):
        raise ValueError(
            f"rewards.py: reward terms without a weight (an env.rewards key of unit {WEIGHT_UNIT} in "
            f"config_schema.toml): {sorted(set(raw) - set(REWARD_NAMES))}; weights without a term in "
            f"reward_terms: {sorted(set(REWARD_NAMES) - set(raw))}")
    return {name: raw[name] * getattr(cfg, name) * dt for name in REWARD_NAMES}
