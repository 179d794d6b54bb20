"""One PPO iteration as one jittable function (docs/architecture.md; docs/learner.md).

    rollout (scan T steps)  →  timeout bootstrap + GAE (reverse scan)
      →  episode scan (readout / |GAE| accumulators, one record per done step)
      →  epochs × minibatches: PPO update + safety-critic update + Polyak (scan of scans)
      →  record compaction, occupancy / resets per context, metrics vector

`make_iteration(cfg, env, networks)` returns `iteration(state, plan) -> (state, IterationOutput)`;
the caller jits it. Nothing in it depends on the plan's values, so a new plan never recompiles.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from jax_pipeline import config as config_lib
from jax_pipeline.env.types import PlanArrays
from jax_pipeline.learner import episodes as episodes_lib
from jax_pipeline.learner import gae as gae_lib
from jax_pipeline.learner import metrics as metrics_lib
from jax_pipeline.learner import networks as nets
from jax_pipeline.learner import ppo
from jax_pipeline.learner import rollout as rollout_lib
from jax_pipeline.learner import safety_critic as sc
from jax_pipeline.learner import update as update_lib
from jax_pipeline.learner.state import TrainingState

# The reward term whose per-episode-second sum is reported as episode/tracking.
TRACKING_TERM = "track_lin_vel_xy"


class IterationOutput(NamedTuple):
    metrics: jax.Array  # f32[M_device] in metrics.device_metric_names order
    episodes: dict  # field -> [capacity, ...]; rows < min(episode_count, capacity) are valid
    episode_count: jax.Array  # i32[] completed episodes (may exceed capacity: overflow)
    occupancy: jax.Array  # f32[T, L, B] env steps per context
    resets: jax.Array  # i32[T, L, B] episode starts per context


def _flat(x: jax.Array) -> jax.Array:
    """[T, N, ...] → [T·N, ...]."""
    return x.reshape((-1,) + x.shape[2:])


def normalize_advantages(advantages: jax.Array) -> jax.Array:
    """(Â − mean) / (std + 1e−8) over the whole rollout (RSL-RL; torch's unbiased std)."""
    return (advantages - jnp.mean(advantages)) / (jnp.std(advantages, ddof=1) + 1e-8)


def make_iteration(
    cfg: config_lib.Config, env: Any, networks: nets.Networks
) -> Callable[[TrainingState, PlanArrays], tuple[TrainingState, IterationOutput]]:
    num_steps = cfg.ppo.steps_per_env
    num_envs = env.num_envs
    dims = env.dims
    num_contexts = dims.t * dims.l * dims.b
    capacity = episodes_lib.episode_capacity(num_envs, num_steps)
    tail_count = sc.cvar_tail_count(cfg.safety_critic.alpha, cfg.safety_critic.num_quantiles)
    reward_names = tuple(env.reward_names)
    cost_names = tuple(env.cost_names)
    names = metrics_lib.device_metric_names(reward_names, cost_names)
    safety_on = networks.safety is not None
    gamma = cfg.ppo.gamma
    control_dt = cfg.env.control_dt

    def iteration(state: TrainingState, plan: PlanArrays) -> tuple[TrainingState, IterationOutput]:
        rng, k_rollout, k_perm = jax.random.split(state.rng, 3)
        params = state.params

        # --- rollout -------------------------------------------------------------------------
        env_state, traj = rollout_lib.rollout(
            env, networks, params, state.env_state, plan, k_rollout, num_steps, tail_count
        )
        step = traj.step
        done = step.terminated | step.truncated

        # --- returns and advantages ------------------------------------------------------------
        bootstrap_value = networks.value.apply(params["value"], env_state.critic_obs)
        reward = gae_lib.bootstrap_timeouts(step.reward, step.truncated, traj.final_value, gamma)
        advantages, returns = gae_lib.compute_gae(
            reward, traj.value, done, bootstrap_value, gamma, cfg.ppo.lam
        )

        # --- per-episode signals (episodes span iterations: sums live in the state) ------------
        tracking = step.reward_terms.get(TRACKING_TERM, jnp.zeros_like(step.reward))
        per_step = {
            "cvar": traj.cvar,
            "mean": traj.mean_readout,
            "abs_gae": jnp.abs(advantages),
            "tracking": tracking,
        }
        accumulators, episode_means, _ = episodes_lib.accumulate(
            state.accumulators, per_step, done
        )

        # --- epochs × minibatches --------------------------------------------------------------
        norm_adv = normalize_advantages(advantages) if cfg.ppo.normalize_advantage else advantages
        ppo_data = ppo.PPOBatch(
            obs=_flat(traj.obs),
            critic_obs=_flat(traj.critic_obs),
            action=_flat(traj.action),
            log_prob=_flat(traj.log_prob),
            mean=_flat(traj.mean),
            value=_flat(traj.value),
            advantage=_flat(norm_adv),
            returns=_flat(returns),
        )
        safety_data = None
        if safety_on:
            safety_data = update_lib.SafetyBatch(
                critic_obs=ppo_data.critic_obs,
                next_critic_obs=_flat(step.final_critic_obs),
                cost=_flat(step.cost),
                terminated=_flat(step.terminated),
            )
        carry = update_lib.LearnerCarry(
            params, state.opt_state, state.safety_opt_state, state.learning_rate
        )
        old_log_std = nets.policy_log_std(params["policy"])
        carry, learn = update_lib.sgd(
            carry, update_lib.Minibatch(ppo_data, safety_data), k_perm, networks, old_log_std, cfg
        )

        # --- episode records (the registry's training fields: learner/episode_fields.json) -------
        info = step.episode
        fields = episodes_lib.record_fields("train", info, step, episode_means)
        records, count = episodes_lib.compact_records(done, fields, capacity)
        occupancy, resets = episodes_lib.context_counts(
            step.context, step.reset_context, num_contexts
        )

        # --- metrics ---------------------------------------------------------------------------
        values = {
            "loss/policy": learn["policy_loss"],
            "loss/value": learn["value_loss"],
            "loss/entropy": learn["entropy"],
            "ppo/kl": learn["kl"],
            "ppo/lr": carry.learning_rate,
            "ppo/entropy": learn["entropy"],
            "ppo/action_std": jnp.mean(jnp.exp(nets.policy_log_std(carry.params["policy"]))),
            "ppo/clip_fraction": learn["clip_fraction"],
            "ppo/grad_norm": learn["grad_norm"],
            "ppo/value_mean": jnp.mean(traj.value),
            "ppo/return_mean": jnp.mean(returns),
            "ppo/advantage_abs": jnp.mean(jnp.abs(advantages)),
            **metrics_lib.rollout_metrics(step, traj, info, done, episode_means, learn, count, capacity,
                                          control_dt, reward_names, cost_names),
        }

        new_state = TrainingState(
            params=carry.params,
            opt_state=carry.opt_state,
            safety_opt_state=carry.safety_opt_state,
            learning_rate=carry.learning_rate,
            env_state=env_state,
            accumulators=accumulators,
            iteration=state.iteration + 1,
            rng=rng,
        )
        shape = (dims.t, dims.l, dims.b)
        out = IterationOutput(
            metrics=metrics_lib.assemble(values, names),
            episodes=records,
            episode_count=count,
            occupancy=occupancy.reshape(shape),
            resets=resets.reshape(shape),
        )
        return new_state, out

    return iteration
