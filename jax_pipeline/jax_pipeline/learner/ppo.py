"""PPO's loss and RSL-RL's adaptive-KL learning-rate rule (docs/learner.md).

Per minibatch (shapes [B, ...], B = N·T / minibatches), exactly as RSL-RL's `PPO.update`:

    ratio        = exp(log π(a|o) − log π_old(a|o))
    L_policy     = mean( max(−Â·ratio, −Â·clip(ratio, 1 − ε, 1 + ε)) )
    V_clip       = V_old + clip(V − V_old, −ε, ε)
    L_value      = mean( max((V − R)², (V_clip − R)²) )            (clipped value loss; no ½)
    L            = L_policy + c_V·L_value − c_H·H[π]
    KL           = mean( KL(π_old ‖ π) )  (Gaussian closed form, summed over actions)

The adaptive learning rate is evaluated per minibatch *before* that minibatch's optimizer step and
applies to it: if KL > 2·KL* then lr ← max(lr_min, lr/1.5); elif 0 < KL < KL*/2 then
lr ← min(lr_max, lr·1.5).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jax_pipeline import config as config_lib
from jax_pipeline.learner import networks as nets


class PPOBatch(NamedTuple):
    """One minibatch of rollout data, every field with leading axis B."""

    obs: jax.Array  # f32[B, obs_size]
    critic_obs: jax.Array  # f32[B, C]
    action: jax.Array  # f32[B, A]
    log_prob: jax.Array  # f32[B] log π_old(a|o)
    mean: jax.Array  # f32[B, A] μ_old(o)
    value: jax.Array  # f32[B] V_old(x)
    advantage: jax.Array  # f32[B] Â (normalized over the whole rollout when configured)
    returns: jax.Array  # f32[B] R = Â_raw + V_old


def ppo_loss(
    ac_params: dict,
    networks: nets.Networks,
    batch: PPOBatch,
    old_log_std: jax.Array,
    cfg: config_lib.PPOConfig,
) -> tuple[jax.Array, dict]:
    """(L, metrics) for the actor-critic params {"policy", "value"}; old_log_std f32[A] is the
    rollout policy's (state-independent) log-std."""
    mean, log_std = networks.policy.apply(ac_params["policy"], batch.obs)
    value = networks.value.apply(ac_params["value"], batch.critic_obs)

    log_prob = nets.gaussian_log_prob(mean, log_std, batch.action)
    ratio = jnp.exp(log_prob - batch.log_prob)
    surrogate = -batch.advantage * ratio
    surrogate_clipped = -batch.advantage * jnp.clip(ratio, 1.0 - cfg.clip, 1.0 + cfg.clip)
    policy_loss = jnp.mean(jnp.maximum(surrogate, surrogate_clipped))

    if cfg.clipped_value_loss:
        value_clipped = batch.value + jnp.clip(value - batch.value, -cfg.clip, cfg.clip)
        value_loss = jnp.mean(
            jnp.maximum(jnp.square(value - batch.returns), jnp.square(value_clipped - batch.returns))
        )
    else:
        value_loss = jnp.mean(jnp.square(value - batch.returns))

    entropy = nets.gaussian_entropy(log_std)  # state-independent std: the same for every sample
    loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy

    kl = jnp.mean(nets.gaussian_kl(batch.mean, old_log_std, mean, log_std))
    metrics = {
        "policy_loss": policy_loss,
        "value_loss": value_loss,
        "entropy": entropy,
        "kl": jax.lax.stop_gradient(kl),
        "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > cfg.clip).astype(jnp.float32)),
        "action_std": jnp.mean(jnp.exp(log_std)),
    }
    return loss, metrics


def adaptive_learning_rate(lr: jax.Array, kl: jax.Array, cfg: config_lib.PPOConfig) -> jax.Array:
    """RSL-RL's adaptive-KL rule (module docstring); identity when cfg.schedule == "fixed"."""
    if cfg.schedule == "fixed":
        return lr
    if cfg.schedule != "adaptive":
        raise ValueError(f'ppo.schedule must be "adaptive" or "fixed", got "{cfg.schedule}"')
    decreased = jnp.maximum(cfg.lr_min, lr / 1.5)
    increased = jnp.minimum(cfg.lr_max, lr * 1.5)
    too_far = kl > 2.0 * cfg.desired_kl
    too_close = (kl < 0.5 * cfg.desired_kl) & (kl > 0.0)
    return jnp.where(too_far, decreased, jnp.where(too_close, increased, lr)).astype(lr.dtype)
