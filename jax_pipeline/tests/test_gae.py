"""GAE with RSL-RL's timeout bootstrap, against hand-computed numbers and Brax's compute_gae."""

import jax
import jax.numpy as jnp
import numpy as np
from brax.training.agents.ppo import losses as brax_losses

from jax_pipeline.learner import gae


def test_gae_hand_computed_with_termination_and_truncation():
    # env 0: t=1 truncated (V(final) = 10), t=2 terminated; env 1: no done. γ = 0.9, λ = 0.5.
    reward = jnp.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 1.0]])
    value = jnp.array([[0.5, 0.0], [1.0, 0.0], [1.5, 0.0], [2.0, 0.0]])
    final_value = jnp.array([[99.0, 0.0], [10.0, 0.0], [99.0, 0.0], [99.0, 0.0]])
    terminated = jnp.array([[0, 0], [0, 0], [1, 0], [0, 0]], bool)
    truncated = jnp.array([[0, 0], [1, 0], [0, 0], [0, 0]], bool)
    bootstrap = jnp.array([5.0, 0.0])

    r = gae.bootstrap_timeouts(reward, truncated, final_value, 0.9)
    np.testing.assert_allclose(r[:, 0], [1.0, 11.0, 3.0, 4.0], rtol=1e-6)
    adv, ret = gae.compute_gae(r, value, terminated | truncated, bootstrap, 0.9, 0.5)
    # δ = [1 + .9·1 − .5, 11 − 1, 3 − 1.5, 4 + .9·5 − 2] = [1.4, 10, 1.5, 6.5]
    # Â_3 = 6.5, Â_2 = 1.5 (cut), Â_1 = 10 (cut), Â_0 = 1.4 + .45·10 = 5.9
    np.testing.assert_allclose(adv[:, 0], [5.9, 10.0, 1.5, 6.5], rtol=1e-6)
    np.testing.assert_allclose(ret[:, 0], [6.4, 11.0, 3.0, 8.5], rtol=1e-6)
    np.testing.assert_allclose(adv[:, 1], [0.45**3, 0.45**2, 0.45, 1.0], rtol=1e-6)


def test_gae_matches_brax_without_truncations():
    k1, k2, k3, k4 = jax.random.split(jax.random.PRNGKey(0), 4)
    shape = (11, 5)
    reward = jax.random.normal(k1, shape)
    value = jax.random.normal(k2, shape)
    terminated = jax.random.uniform(k3, shape) < 0.2
    bootstrap = jax.random.normal(k4, (5,))
    adv, ret = gae.compute_gae(reward, value, terminated, bootstrap, 0.99, 0.95)
    vs, brax_adv = brax_losses.compute_gae(
        truncation=jnp.zeros(shape), termination=terminated.astype(jnp.float32), rewards=reward,
        values=value, bootstrap_value=bootstrap, lambda_=0.95, discount=0.99,
    )
    # Brax returns the λ-return targets v_s (= our R); its second output is a one-step advantage
    # r + γ v_{s+1} − V built from them, not Â, so compare Â through Â = R − V.
    np.testing.assert_allclose(ret, vs, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(adv, np.asarray(vs) - np.asarray(value), rtol=1e-4, atol=1e-5)
