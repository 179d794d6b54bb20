"""Task reward terms (Isaac Lab's rough-terrain velocity tracking; docs/environment.md "Rewards").

Responsible for the named reward terms, each already multiplied by weight × control dt (Isaac Lab's
reward manager computes func · weight · dt). The safety cost is elsewhere (safety.py) and never enters
the reward.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jax_pipeline.config import RewardConfig

REWARD_NAMES = (
    "track_lin_vel_xy",
    "track_ang_vel_z",
    "lin_vel_z",
    "ang_vel_xy",
    "joint_torques",
    "joint_acc",
    "action_rate",
    "feet_air_time",
    "undesired_contacts",
)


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
    return {name: raw[name] * getattr(cfg, name) * dt for name in REWARD_NAMES}
