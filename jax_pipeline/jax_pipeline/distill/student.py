"""The student policy: what a robot can run — its observation, its recurrent belief, its action.

Observation (``STUDENT_OBS_SIZE`` = 232, offsets):
[0:3] base angular velocity (base frame) | [3:6] projected gravity | [6:9] command (vx, vy, ωz) |
[9:21] joint positions − default | [21:33] joint velocities | [33:45] last action |
[45:232] height scan (17 × 11, x fastest) through the perception-noise model.
The proprioceptive terms are the env's own noisy policy terms (Isaac Lab's uniform noise at
``env.noise_scale``); the base linear velocity (policy obs [0:3]) is left out: no state estimator is
assumed. Nothing privileged (clean scan, linear velocity, friction, masses, contacts) enters.

Network: a GRU belief state h (``distill.gru_size``) updated from the observation, then an ELU MLP
head on [observation, h] → the 12 joint-position actions (docs/distillation.md, "History").

The deployment boundary is :func:`student_apply` ``(params, obs, hidden) -> (action, hidden)``:
``obs`` f32[..., 232], ``hidden`` f32[..., gru_size] → action f32[..., 12], the next hidden. The
caller owns the hidden state: zeros at the start of an episode (:func:`reset_hidden`), the
returned one otherwise. The architecture is read off the parameter shapes, so an exporter needs
only the params.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from jax_pipeline.env import observations
from jax_pipeline.learner.networks import MLP

SCAN_SIZE = len(observations.SCAN_POINTS)
# Policy-observation slice of the proprioceptive terms the student keeps (after base_lin_vel).
PROPRIO = slice(3, observations.POLICY_OBS_SIZE - SCAN_SIZE)
STUDENT_OBS_SIZE = observations.POLICY_OBS_SIZE - 3  # 232
STUDENT_OBS_LAYOUT = (
    ("base_ang_vel", 3), ("projected_gravity", 3), ("velocity_command", 3), ("joint_pos", 12),
    ("joint_vel", 12), ("last_action", 12), ("height_scan", SCAN_SIZE),
)


class StudentPolicy(nn.Module):
    """(obs f32[..., D], hidden f32[..., G]) → (action f32[..., A], hidden f32[..., G])."""

    gru_size: int
    head_hidden: Sequence[int]
    action_size: int

    @nn.compact
    def __call__(self, obs: jax.Array, hidden: jax.Array) -> tuple[jax.Array, jax.Array]:
        hidden, _ = nn.GRUCell(self.gru_size, name="gru")(hidden, obs)
        action = MLP(tuple(self.head_hidden), self.action_size, name="head")(
            jnp.concatenate([obs, hidden], axis=-1))
        return action, hidden


def make_student(gru_size: int, head_hidden: Sequence[int], action_size: int) -> StudentPolicy:
    return StudentPolicy(int(gru_size), tuple(int(h) for h in head_hidden), int(action_size))


def init_student(module: StudentPolicy, rng: jax.Array, obs_size: int = STUDENT_OBS_SIZE) -> dict:
    return module.init(rng, jnp.zeros((1, obs_size), jnp.float32),
                       jnp.zeros((1, module.gru_size), jnp.float32))


def student_from_params(params: dict) -> StudentPolicy:
    """The module matching a student params dict (sizes read off the parameter shapes)."""
    p = params["params"]
    head = p["head"]
    n = sum(1 for k in head if k.startswith("hidden_"))
    hidden = tuple(int(head[f"hidden_{i}"]["kernel"].shape[1]) for i in range(n))
    gru_size = int(p["gru"]["hn"]["kernel"].shape[1])
    return StudentPolicy(gru_size, hidden, int(head["output"]["kernel"].shape[1]))


def student_apply(params: dict, obs: jax.Array, hidden: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The deterministic student: (action, next hidden) for one control step (see module doc)."""
    return student_from_params(params).apply(params, obs, hidden)


def initial_hidden(batch: int, gru_size: int) -> jax.Array:
    return jnp.zeros((batch, gru_size), jnp.float32)


def reset_hidden(hidden: jax.Array, first: jax.Array) -> jax.Array:
    """Zero the hidden state of the envs whose observation opens an episode (first: bool[N])."""
    return jnp.where(first[:, None], 0.0, hidden)


def student_observation(policy_obs: jax.Array, scan: jax.Array) -> jax.Array:
    """f32[N, 232] from the env's noisy policy observation f32[N, 235] (only its proprioceptive
    terms after the base linear velocity are read) and the perception model's scan f32[N, 187]."""
    return jnp.concatenate([policy_obs[:, PROPRIO], scan], axis=-1)


def unroll(module: StudentPolicy, params: dict, obs: jax.Array, first: jax.Array,
           hidden0: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Run the student over a rollout: obs f32[T, N, D], first bool[T, N] (observation t opens an
    episode: the hidden state is zeroed before it), hidden0 f32[N, G] (the hidden state carried
    into step 0). Returns (actions f32[T, N, A], hidden after the last step f32[N, G])."""

    def step(h, xs):
        o, f = xs
        a, h = module.apply(params, o, reset_hidden(h, f))
        return h, a

    hidden, actions = jax.lax.scan(step, hidden0, (obs, first))
    return actions, hidden
