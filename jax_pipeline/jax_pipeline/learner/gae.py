"""Generalized advantage estimation with RSL-RL's timeout bootstrap (docs/learner.md).

Conventions (shapes [T, N]: T rollout steps, N envs; step t is the transition x_t → x_{t+1}):
- a *truncated* step (timeout) is bootstrapped by folding γ·V(x_{t+1}^final) into its reward, where
  x^final is the reached state before the auto-reset (StepOutput.final_critic_obs); this is
  RSL-RL's "bootstrapping on time outs", except that RSL-RL uses V(x_t) of the state *before*
  the step (the reached state is gone after its auto-reset) and we have the reached state itself;
- every done step (terminated or truncated) then cuts the GAE recursion, because x_{t+1} in the
  rollout belongs to the next episode:

    r'_t  = r_t + γ·V(x^final_{t+1})·truncated_t
    δ_t   = r'_t + γ·(1 − done_t)·V(x_{t+1}) − V(x_t)
    Â_t   = δ_t + γ·λ·(1 − done_t)·Â_{t+1},      Â_T = 0,  V(x_T) = bootstrap value
    R_t   = Â_t + V(x_t)                          (value-function target)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def bootstrap_timeouts(
    reward: jax.Array, truncated: jax.Array, final_value: jax.Array, gamma: float
) -> jax.Array:
    """r'_t = r_t + γ·V(x^final_{t+1}) where truncated. All f32/bool[T, N] (or any equal shape)."""
    return reward + gamma * final_value * truncated.astype(reward.dtype)


def compute_gae(
    reward: jax.Array,
    value: jax.Array,
    done: jax.Array,
    bootstrap_value: jax.Array,
    gamma: float,
    lam: float,
) -> tuple[jax.Array, jax.Array]:
    """Advantages Â and returns R = Â + V.

    Args:
      reward: f32[T, N], already timeout-bootstrapped (see `bootstrap_timeouts`).
      value: f32[T, N] V(x_t) under the rollout's critic.
      done: bool[T, N] terminated | truncated.
      bootstrap_value: f32[N] V(x_T) of the state after the last rollout step.
    Returns:
      (advantages f32[T, N], returns f32[T, N]).
    """
    not_done = 1.0 - done.astype(reward.dtype)
    next_value = jnp.concatenate([value[1:], bootstrap_value[None]], axis=0)
    delta = reward + gamma * not_done * next_value - value

    def backward(adv_next, xs):
        delta_t, not_done_t = xs
        adv = delta_t + gamma * lam * not_done_t * adv_next
        return adv, adv

    _, advantages = jax.lax.scan(
        backward, jnp.zeros_like(bootstrap_value), (delta, not_done), reverse=True
    )
    return advantages, advantages + value
