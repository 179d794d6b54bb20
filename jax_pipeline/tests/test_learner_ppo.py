"""PPO loss (hand-computed), Gaussian KL, RSL-RL's adaptive-KL learning-rate rule."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from jax_pipeline.config import PPOConfig
from jax_pipeline.learner import networks as nets
from jax_pipeline.learner import ppo


def _constant_networks(mu: float, log_std: float, v: float):
    """Policy and value with no hidden layer and zero kernels: μ(o) = mu, V(x) = v for any input."""
    policy = nets.GaussianPolicy(hidden=(), action_size=1, init_std=math.exp(log_std))
    value = nets.ValueCritic(hidden=())
    p = {"params": {"mlp": {"output": {"kernel": jnp.zeros((2, 1)), "bias": jnp.full((1,), mu)}},
                    "log_std": jnp.full((1,), log_std)}}
    vp = {"params": {"mlp": {"output": {"kernel": jnp.zeros((2, 1)), "bias": jnp.full((1,), v)}}}}
    networks = nets.Networks(policy, value, None, 2, 2, 1)
    return networks, {"policy": p, "value": vp}


def test_ppo_loss_hand_computed():
    networks, params = _constant_networks(mu=0.0, log_std=0.0, v=1.0)
    logp0 = -0.5 * math.log(2 * math.pi)  # log N(0; 0, 1)
    batch = ppo.PPOBatch(
        obs=jnp.zeros((2, 2)), critic_obs=jnp.zeros((2, 2)), action=jnp.zeros((2, 1)),
        # ratios 1.5 and 0.5
        log_prob=jnp.array([logp0 - math.log(1.5), logp0 - math.log(0.5)]),
        mean=jnp.array([[0.1], [-0.1]]), value=jnp.array([0.5, 1.1]),
        advantage=jnp.array([1.0, -2.0]), returns=jnp.array([2.0, 0.0]),
    )
    cfg = PPOConfig()
    loss, m = ppo.ppo_loss(params, networks, batch, jnp.zeros(1), cfg)
    # policy: max(−1.5, −1.2) = −1.2 ; max(1.0, 1.6) = 1.6 → mean 0.2
    assert float(m["policy_loss"]) == pytest.approx(0.2, rel=1e-5)
    # value: V = 1, V_clip = (0.7, 1.0): max(1, 1.69) and max(1, 1) → mean 1.345
    assert float(m["value_loss"]) == pytest.approx(1.345, rel=1e-5)
    entropy = 0.5 + 0.5 * math.log(2 * math.pi)
    assert float(m["entropy"]) == pytest.approx(entropy, rel=1e-6)
    assert float(loss) == pytest.approx(0.2 + 1.345 - 0.005 * entropy, rel=1e-5)
    # KL(old ‖ new) with σ_old = σ = 1: (μ_old − μ)²/2 = 0.005
    assert float(m["kl"]) == pytest.approx(0.005, rel=1e-5)
    assert float(m["clip_fraction"]) == 1.0

    unclipped = ppo.ppo_loss(params, networks, batch, jnp.zeros(1), PPOConfig(clipped_value_loss=False))[1]
    assert float(unclipped["value_loss"]) == pytest.approx(1.0, rel=1e-5)


def test_gaussian_kl_closed_form_against_numeric_integral():
    mu0, s0, mu1, s1 = 0.3, 2.0, -0.2, 0.7
    x = np.linspace(-30, 30, 600001)
    p = np.exp(-0.5 * ((x - mu0) / s0) ** 2) / (s0 * np.sqrt(2 * np.pi))
    q = np.exp(-0.5 * ((x - mu1) / s1) ** 2) / (s1 * np.sqrt(2 * np.pi))
    numeric = np.trapezoid(p * (np.log(p + 1e-300) - np.log(q + 1e-300)), x)
    kl = nets.gaussian_kl(jnp.array([mu0]), jnp.log(jnp.array([s0])), jnp.array([mu1]), jnp.log(jnp.array([s1])))
    assert float(kl) == pytest.approx(numeric, rel=1e-4)
    # sums over the action axis
    two = nets.gaussian_kl(jnp.array([mu0, mu0]), jnp.log(jnp.array([s0, s0])),
                           jnp.array([mu1, mu1]), jnp.log(jnp.array([s1, s1])))
    assert float(two) == pytest.approx(2 * float(kl), rel=1e-6)


def test_gaussian_log_prob_and_entropy():
    lp = nets.gaussian_log_prob(jnp.array([1.0, 0.0]), jnp.log(jnp.array([2.0, 1.0])), jnp.array([2.0, 0.5]))
    expected = (-0.5 * 0.25 - math.log(2.0) - 0.5 * math.log(2 * math.pi)) + (-0.125 - 0.5 * math.log(2 * math.pi))
    assert float(lp) == pytest.approx(expected, rel=1e-6)
    assert float(nets.gaussian_entropy(jnp.zeros(12))) == pytest.approx(12 * (0.5 + 0.5 * math.log(2 * math.pi)))


@pytest.mark.parametrize(
    "lr, kl, expected",
    [
        (1e-3, 0.03, 1e-3 / 1.5),  # KL > 2·KL*: decrease
        (1e-3, 0.02, 1e-3),  # exactly 2·KL*: unchanged (strict >)
        (1e-3, 0.004, 1.5e-3),  # 0 < KL < KL*/2: increase
        (1e-3, 0.005, 1e-3),  # exactly KL*/2: unchanged (strict <)
        (1e-3, 0.0, 1e-3),  # KL = 0 (e.g. nothing moved): unchanged
        (1e-3, 0.01, 1e-3),  # in band
        (1.2e-5, 0.5, 1e-5),  # clamped at lr_min
        (9e-3, 1e-4, 1e-2),  # clamped at lr_max
    ],
)
def test_adaptive_kl_rule(lr, kl, expected):
    cfg = PPOConfig()  # desired_kl 0.01, lr in [1e-5, 1e-2]
    new = ppo.adaptive_learning_rate(jnp.float32(lr), jnp.float32(kl), cfg)
    assert float(new) == pytest.approx(expected, rel=1e-6)
    assert new.dtype == jnp.float32


def test_fixed_schedule_keeps_lr():
    cfg = PPOConfig(schedule="fixed")
    assert float(ppo.adaptive_learning_rate(jnp.float32(1e-3), jnp.float32(1.0), cfg)) == pytest.approx(1e-3)
