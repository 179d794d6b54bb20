"""The rollout: a `lax.scan` of cfg.ppo.steps_per_env control steps over all N envs.

At every step the policy samples actions for the current policy observations, the value critic
and (if enabled) the safety critic read the current critic observations, and the env steps
(auto-resetting finished envs, drawing contexts and events at those resets from the plan). The
safety critic's CVaR and mean readouts (Eq. risk-readouts) are computed here for every visited
state x_t, with the parameters the rollout is collected under.

Every field of `Transition` has leading axes [T, N] (time first, so `tree.map` reshapes all alike).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jax_pipeline.env.types import PlanArrays, StepOutput
from jax_pipeline.learner import networks as nets
from jax_pipeline.learner import safety_critic as sc


class Transition(NamedTuple):
    obs: jax.Array  # f32[T, N, obs_size] policy observation o_t
    critic_obs: jax.Array  # f32[T, N, C] critic observation x_t
    action: jax.Array  # f32[T, N, A]
    log_prob: jax.Array  # f32[T, N] log π_old(a_t | o_t)
    mean: jax.Array  # f32[T, N, A] μ_old(o_t)
    value: jax.Array  # f32[T, N] V(x_t)
    final_value: jax.Array  # f32[T, N] V(x^final_{t+1}) (used where truncated)
    cvar: jax.Array  # f32[T, N] R̂_α^disc(x_t) (0 when the safety critic is disabled)
    mean_readout: jax.Array  # f32[T, N] μ̂(x_t) (0 when disabled)
    step: StepOutput  # [T, N, ...]; final_critic_obs is None when the safety critic is disabled


def rollout(
    env: Any,
    networks: nets.Networks,
    params: dict,
    env_state: Any,
    plan: PlanArrays,
    rng: jax.Array,
    num_steps: int,
    cvar_tail_count: int,
) -> tuple[Any, Transition]:
    """Run `num_steps` env steps; returns (env state after the last step, Transition [T, N])."""
    keep_final_obs = networks.safety is not None

    def one_step(carry, key):
        state = carry
        obs, critic_obs = state.obs, state.critic_obs
        mean, log_std = networks.policy.apply(params["policy"], obs)
        action = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
        log_prob = nets.gaussian_log_prob(mean, log_std, action)
        value = networks.value.apply(params["value"], critic_obs)
        if networks.safety is not None:
            quantiles = networks.safety.apply(params["safety"], critic_obs)
            cvar = sc.cvar_readout(quantiles, cvar_tail_count)
            mean_readout = sc.mean_readout(quantiles)
        else:
            cvar = mean_readout = jnp.zeros_like(value)

        state, out = env.step(state, action, plan)
        final_value = networks.value.apply(params["value"], out.final_critic_obs)
        if not keep_final_obs:
            out = out.replace(final_critic_obs=None)
        transition = Transition(
            obs=obs, critic_obs=critic_obs, action=action, log_prob=log_prob, mean=mean,
            value=value, final_value=final_value, cvar=cvar, mean_readout=mean_readout, step=out,
        )
        return state, transition

    keys = jax.random.split(rng, num_steps)
    return jax.lax.scan(one_step, env_state, keys)
