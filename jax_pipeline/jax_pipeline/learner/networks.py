"""Networks of the learner: Gaussian policy, value critic, quantile safety critic (docs/learner.md).

All three are independent ELU MLPs (flax linen), as RSL-RL's ANYmal-D rough actor-critic:
- the policy maps the (noisy) policy observation f32[..., 235] to the mean of a Gaussian over the
  12 joint-position actions; its std is a learned, state-independent parameter: log σ
  (``ppo.std_param = "log"``, parameter ``log_std``, initialized to log(cfg.ppo.init_std), always
  positive) or σ itself (``"scalar"``, RSL-RL's default, parameter ``std``, initialized to
  cfg.ppo.init_std and read as max(σ, STD_FLOOR));
- the value critic maps the privileged critic observation f32[..., C] to V(x) f32[...];
- the safety critic (paper Sec. 2.2, Eq. quantile-critic) maps the same critic observation to the K
  quantiles q_{ψ,i}(x) ≈ F^{-1}_{G^c_t | x}(u_i) of the discounted safety return, f32[..., K].

The Gaussian's log-prob, entropy and KL are written here (not taken from Brax's
`NormalDistribution`) because PPO's adaptive-KL schedule needs RSL-RL's exact KL(old ‖ new) formula.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from jax_pipeline import config as config_lib


def _torch_bias_init(fan_in: int):
    """U(−1/√fan_in, 1/√fan_in): torch.nn.Linear's bias initialization."""
    bound = 1.0 / math.sqrt(fan_in)

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


# torch.nn.Linear's kernel initialization (kaiming_uniform with a = √5): U(−1/√fan_in, 1/√fan_in),
# i.e. variance 1/(3·fan_in) — a third of flax's default lecun_normal.
_TORCH_KERNEL_INIT = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")


class MLP(nn.Module):
    """ELU MLP: hidden layers with ELU, a linear output layer of width `out`.

    Weights are initialized as torch.nn.Linear does by default (the initialization RSL-RL's
    actor-critic trains from; docs/learner.md "Initialization").
    """

    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, width in enumerate(self.hidden):
            dense = nn.Dense(width, name=f"hidden_{i}", kernel_init=_TORCH_KERNEL_INIT,
                             bias_init=_torch_bias_init(x.shape[-1]))
            x = nn.elu(dense(x))
        return nn.Dense(self.out, name="output", kernel_init=_TORCH_KERNEL_INIT,
                        bias_init=_torch_bias_init(x.shape[-1]))(x)


STD_FLOOR = 1e-6  # the smallest σ a "scalar" std parameter is read as


class GaussianPolicy(nn.Module):
    """π(a | o) = N(μ(o), diag σ²) with σ independent of the observation: σ = exp(log_std)
    (``std_param = "log"``) or σ = max(std, STD_FLOOR) (``"scalar"``).

    Returns (mean f32[..., A], log σ f32[A]) either way.
    """

    hidden: Sequence[int]
    action_size: int
    init_std: float
    std_param: str = "log"

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean = MLP(self.hidden, self.action_size, name="mlp")(obs)
        if self.std_param == "scalar":
            std = self.param("std", nn.initializers.constant(self.init_std), (self.action_size,))
            return mean, jnp.log(jnp.maximum(std, STD_FLOOR))
        if self.std_param != "log":
            raise ValueError(f"ppo.std_param must be 'log' or 'scalar', got {self.std_param!r}")
        log_std = self.param(
            "log_std", nn.initializers.constant(math.log(self.init_std)), (self.action_size,)
        )
        return mean, log_std


class ValueCritic(nn.Module):
    """V(x): critic observation f32[..., C] → f32[...]."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, critic_obs: jax.Array) -> jax.Array:
        return MLP(self.hidden, 1, name="mlp")(critic_obs)[..., 0]


class SafetyCritic(nn.Module):
    """Quantile safety critic q_ψ(x): critic observation f32[..., C] → K quantiles f32[..., K]."""

    hidden: Sequence[int]
    num_quantiles: int

    @nn.compact
    def __call__(self, critic_obs: jax.Array) -> jax.Array:
        return MLP(self.hidden, self.num_quantiles, name="mlp")(critic_obs)


class Networks(NamedTuple):
    """The three flax modules and the sizes they were built for (static, not a pytree of params)."""

    policy: GaussianPolicy
    value: ValueCritic
    safety: SafetyCritic | None  # None when cfg.safety_critic.enabled is false
    obs_size: int
    critic_obs_size: int
    action_size: int


def make_networks(
    cfg: config_lib.Config, obs_size: int, critic_obs_size: int, action_size: int
) -> Networks:
    """Build the policy, value critic and (if enabled) safety critic from the config."""
    safety = None
    if cfg.safety_critic.enabled:
        safety = SafetyCritic(tuple(cfg.safety_critic.hidden), cfg.safety_critic.num_quantiles)
    return Networks(
        policy=GaussianPolicy(tuple(cfg.ppo.hidden), action_size, cfg.ppo.init_std, cfg.ppo.std_param),
        value=ValueCritic(tuple(cfg.ppo.hidden)),
        safety=safety,
        obs_size=obs_size,
        critic_obs_size=critic_obs_size,
        action_size=action_size,
    )


def init_params(networks: Networks, rng: jax.Array) -> dict:
    """Initial parameters {"policy", "value", "safety", "safety_target"} (the last two None when the
    safety critic is disabled). The target net starts as an exact copy of the online net."""
    k_pi, k_v, k_s = jax.random.split(rng, 3)
    obs = jnp.zeros((1, networks.obs_size), jnp.float32)
    critic_obs = jnp.zeros((1, networks.critic_obs_size), jnp.float32)
    params = {
        "policy": networks.policy.init(k_pi, obs),
        "value": networks.value.init(k_v, critic_obs),
        "safety": None,
        "safety_target": None,
    }
    if networks.safety is not None:
        params["safety"] = networks.safety.init(k_s, critic_obs)
        params["safety_target"] = jax.tree.map(jnp.copy, params["safety"])
    return params


# --- the Gaussian ------------------------------------------------------------------------------

_LOG_2PI = math.log(2.0 * math.pi)


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
    """log N(a; μ, σ²) summed over the action axis: f32[..., A] → f32[...]."""
    z = (action - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * _LOG_2PI, axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    """Entropy of the diagonal Gaussian, summed over the action axis: f32[A] → f32[]."""
    return jnp.sum(log_std + 0.5 + 0.5 * _LOG_2PI, axis=-1)


def gaussian_kl(
    old_mean: jax.Array, old_log_std: jax.Array, mean: jax.Array, log_std: jax.Array
) -> jax.Array:
    """KL(old ‖ new) per sample, summed over actions (RSL-RL's formula): f32[..., A] → f32[...].

    Σ_a [ log(σ/σ_old) + (σ_old² + (μ_old − μ)²) / (2σ²) − ½ ].
    """
    var = jnp.exp(2.0 * log_std)
    old_var = jnp.exp(2.0 * old_log_std)
    return jnp.sum(
        log_std - old_log_std + (old_var + jnp.square(old_mean - mean)) / (2.0 * var) - 0.5,
        axis=-1,
    )


# --- what evaluation uses ----------------------------------------------------------------------
# These take only a params dict (as saved in checkpoints and exported policies): the architecture
# is read off the parameter shapes, so evaluation and export need no config to rebuild the modules.


def _hidden_sizes(mlp_params: dict) -> tuple[int, ...]:
    n = sum(1 for k in mlp_params if k.startswith("hidden_"))
    return tuple(int(mlp_params[f"hidden_{i}"]["kernel"].shape[1]) for i in range(n))


def policy_from_params(params: dict) -> GaussianPolicy:
    """The policy module matching a policy params dict ({"params": {"mlp": ..., "log_std"|"std": ...}})."""
    p = params["params"]
    std_param = "scalar" if "std" in p else "log"
    size = int(p["std" if std_param == "scalar" else "log_std"].shape[0])
    return GaussianPolicy(_hidden_sizes(p["mlp"]), size, init_std=1.0, std_param=std_param)


def policy_log_std(params: dict) -> jax.Array:
    """log σ f32[A] of a policy params dict, whichever parametrization it was trained with."""
    p = params["params"]
    if "std" in p:
        return jnp.log(jnp.maximum(p["std"], STD_FLOOR))
    return p["log_std"]


def safety_from_params(params: dict) -> SafetyCritic:
    """The safety-critic module matching a safety params dict."""
    p = params["params"]["mlp"]
    return SafetyCritic(_hidden_sizes(p), int(p["output"]["kernel"].shape[1]))


def policy_apply(
    params: dict, obs: jax.Array, deterministic: bool, rng: jax.Array | None = None
) -> jax.Array:
    """Actions f32[..., A] for policy observations f32[..., obs_size].

    `params` is the policy's variables dict (TrainingState.params["policy"]). Deterministic: the
    Gaussian's mean (evaluation protocol, docs/evaluation.md); otherwise a sample, which needs `rng`.
    """
    mean, log_std = policy_from_params(params).apply(params, obs)
    if deterministic:
        return mean
    if rng is None:
        raise ValueError("policy_apply: a stochastic action needs an rng key (or deterministic=True)")
    return mean + jnp.exp(log_std) * jax.random.normal(rng, mean.shape, mean.dtype)


def safety_apply(params: dict, critic_obs: jax.Array) -> jax.Array:
    """The safety critic's K quantiles f32[..., K] (unsorted, Eq. quantile-critic) for critic
    observations f32[..., C]. `params` is TrainingState.params["safety"]."""
    return safety_from_params(params).apply(params, critic_obs)
