"""The learning step of one iteration: epochs × minibatches of PPO, with the safety critic updated
once per minibatch (docs/learner.md; paper Sec. 3 "optimized jointly with the policy").

Layers (Brax habit, each scanning the one below): `sgd` scans epochs, each epoch scans the
minibatches with `minibatch_step`, which does one PPO update and one safety-critic update.

- Optimizer: gradient-norm clip (cfg.ppo.max_grad_norm), then Adam (β = 0.9, 0.999, ε = 1e−8, as
  torch.optim.Adam), then × −lr with the *current* adaptive learning rate. The actor-critic
  {"policy", "value"} share one Adam state and one clip (RSL-RL clips the whole ActorCritic); the
  safety critic has its own Adam state and its own clip with the same bound, and steps with the same
  (just adapted) learning rate: "same optimizer and schedule".
- Minibatches: like RSL-RL's `mini_batch_generator`, one random permutation of the N·T samples is
  drawn per iteration (inside jit) and every epoch walks the same minibatch partition.
- The Polyak target update follows every safety-critic update.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from jax_pipeline import config as config_lib
from jax_pipeline.learner import networks as nets
from jax_pipeline.learner import ppo
from jax_pipeline.learner import safety_critic as sc


class SafetyBatch(NamedTuple):
    """Transitions for the one-step safety targets, leading axis B."""

    critic_obs: jax.Array  # f32[B, C] x_t
    next_critic_obs: jax.Array  # f32[B, C] x_{t+1} before any auto-reset (final_critic_obs)
    cost: jax.Array  # f32[B] c_t
    terminated: jax.Array  # bool[B]


class Minibatch(NamedTuple):
    ppo: ppo.PPOBatch
    safety: SafetyBatch | None


def make_optimizer(max_grad_norm: float) -> optax.GradientTransformation:
    """Clip, then Adam's scaling; the caller multiplies by −lr (the lr is state, not a schedule)."""
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.scale_by_adam(eps=1e-8))


def apply_step(params, updates, lr: jax.Array):
    """θ ← θ − lr·u."""
    return jax.tree.map(lambda p, u: p - lr * u, params, updates)


def safety_loss(
    safety_params: dict,
    target_params: dict,
    networks: nets.Networks,
    batch: SafetyBatch,
    cfg: config_lib.Config,
) -> tuple[jax.Array, dict]:
    """cfg.safety_critic.loss_coef × quantile-Huber(q_ψ(x_t), y_t) with one-step targets from ψ̄."""
    quantiles = networks.safety.apply(safety_params, batch.critic_obs)
    next_quantiles = networks.safety.apply(target_params, batch.next_critic_obs)
    targets = sc.one_step_targets(
        batch.cost, batch.terminated, next_quantiles, cfg.env.safety.discount
    )
    loss = sc.quantile_huber_loss(quantiles, targets, cfg.safety_critic.kappa)
    return cfg.safety_critic.loss_coef * loss, {
        "safety_loss": loss,
        "safety_target_mean": jnp.mean(targets),
    }


def safety_update(
    safety_params: dict,
    target_params: dict,
    opt_state,
    lr: jax.Array,
    networks: nets.Networks,
    batch: SafetyBatch,
    cfg: config_lib.Config,
):
    """One safety-critic step and the Polyak update; returns (params, target, opt_state, metrics)."""
    optimizer = make_optimizer(cfg.ppo.max_grad_norm)
    (_, metrics), grads = jax.value_and_grad(safety_loss, has_aux=True)(
        safety_params, target_params, networks, batch, cfg
    )
    updates, opt_state = optimizer.update(grads, opt_state)
    safety_params = apply_step(safety_params, updates, lr)
    target_params = sc.polyak_update(target_params, safety_params, cfg.safety_critic.polyak)
    metrics["safety_grad_norm"] = optax.tree.norm(grads)
    return safety_params, target_params, opt_state, metrics


class LearnerCarry(NamedTuple):
    params: dict  # {"policy", "value", "safety", "safety_target"}
    opt_state: optax.OptState  # actor-critic
    safety_opt_state: optax.OptState | None
    learning_rate: jax.Array  # f32[]


def minibatch_step(
    carry: LearnerCarry,
    batch: Minibatch,
    networks: nets.Networks,
    old_log_std: jax.Array,
    cfg: config_lib.Config,
) -> tuple[LearnerCarry, dict]:
    """One PPO update (KL → adapt lr → step with the new lr) and one safety-critic update."""
    optimizer = make_optimizer(cfg.ppo.max_grad_norm)
    params = carry.params
    ac_params = {"policy": params["policy"], "value": params["value"]}
    (_, metrics), grads = jax.value_and_grad(ppo.ppo_loss, has_aux=True)(
        ac_params, networks, batch.ppo, old_log_std, cfg.ppo
    )
    lr = ppo.adaptive_learning_rate(carry.learning_rate, metrics["kl"], cfg.ppo)
    updates, opt_state = optimizer.update(grads, carry.opt_state)
    ac_params = apply_step(ac_params, updates, lr)
    metrics["grad_norm"] = optax.tree.norm(grads)
    new_params = {**params, **ac_params}

    safety_opt_state = carry.safety_opt_state
    if networks.safety is not None:
        safety, target, safety_opt_state, safety_metrics = safety_update(
            params["safety"], params["safety_target"], safety_opt_state, lr, networks,
            batch.safety, cfg,
        )
        new_params["safety"], new_params["safety_target"] = safety, target
        metrics.update(safety_metrics)
    return LearnerCarry(new_params, opt_state, safety_opt_state, lr), metrics


def sgd(
    carry: LearnerCarry,
    data: Minibatch,
    rng: jax.Array,
    networks: nets.Networks,
    old_log_std: jax.Array,
    cfg: config_lib.Config,
) -> tuple[LearnerCarry, dict]:
    """cfg.ppo.epochs × cfg.ppo.minibatches updates over `data` (leading axis N·T, flat).

    Returns the new carry and the metrics averaged over all updates.
    """
    num_samples = jax.tree.leaves(data)[0].shape[0]
    num_mb = cfg.ppo.minibatches
    if num_samples % num_mb:
        raise ValueError(
            f"num_envs × steps_per_env = {num_samples} is not divisible by ppo.minibatches = {num_mb}"
        )
    permutation = jax.random.permutation(rng, num_samples)
    shuffled = jax.tree.map(
        lambda x: jnp.take(x, permutation, axis=0).reshape((num_mb, -1) + x.shape[1:]), data
    )

    def one_minibatch(c, mb):
        return minibatch_step(c, mb, networks, old_log_std, cfg)

    def one_epoch(c, _):
        return jax.lax.scan(one_minibatch, c, shuffled)

    carry, metrics = jax.lax.scan(one_epoch, carry, None, length=cfg.ppo.epochs)
    return carry, jax.tree.map(jnp.mean, metrics)
