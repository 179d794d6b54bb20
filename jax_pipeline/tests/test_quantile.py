"""Quantile-Huber loss, one-step targets, Polyak, CVaR/mean readouts (paper Eq. quantile-*)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.agents.ppo import losses as brax_losses

from jax_pipeline.learner import safety_critic as sc


def test_quantile_huber_hand_computed_two_quantiles():
    # K = 2: u = (0.25, 0.75). Sample 0: q = (0, 1), y = (0.5, 3); κ = 1.
    #  i=0: δ=0.5 → .25·.125 = .03125 ; δ=3 → .25·2.5 = .625  → mean .328125
    #  i=1: δ=−.5 → .25·.125 = .03125 ; δ=2 → .75·1.5 = 1.125 → mean .578125
    # (1/K²)ΣᵢΣₖ = (.328125 + .578125)/2 = .453125 (the first landing's Σᵢ meanₖ gave K× that).
    # Sample 1: q = y → 0. Mean over samples: .2265625.
    q = jnp.array([[0.0, 1.0], [1.0, 1.0]])
    y = jnp.array([[0.5, 3.0], [1.0, 1.0]])
    assert float(sc.quantile_huber_loss(q, y, 1.0)) == pytest.approx(0.2265625, rel=1e-6)
    # κ = 2: δ=3 → 2·(3−1) = 4, δ=2 → ½·4 = 2 (still quadratic at the threshold)
    expected = ((0.25 * 0.125 + 0.25 * 4.0) / 2 + (0.25 * 0.125 + 0.75 * 2.0) / 2) / 2 / 2
    assert float(sc.quantile_huber_loss(q, y, 2.0)) == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("kappa", [1.0, 0.3])
def test_quantile_huber_matches_brax(kappa):
    # Brax's quantile_huber_loss(quantiles (T, B, N), targets (T, B)) takes ONE target per sample
    # and means over everything, with the same levels (i + ½)/N and no 1/κ. Put our K' targets
    # on Brax's T axis (quantiles broadcast along it): brax = (1/(K'·B·K)) Σ_{k,b,i} ρ, and ours
    # = (1/B) Σ_b (1/(K·K')) Σ_i Σ_k ρ: the same number.
    kq, ky = jax.random.split(jax.random.PRNGKey(3))
    batch, k = 7, 32
    q = jax.random.normal(kq, (batch, k)) * 2.0
    y = jax.random.normal(ky, (batch, 16)) * 2.0
    ours = sc.quantile_huber_loss(q, y, kappa)
    brax = brax_losses.quantile_huber_loss(
        jnp.broadcast_to(q, (16, batch, k)), y.T, kappa=kappa
    )
    np.testing.assert_allclose(ours, brax, rtol=1e-5)


def test_quantile_huber_stops_target_gradient():
    q = jnp.array([[0.0, 1.0]])
    y = jnp.array([[0.5, 3.0]])
    g = jax.grad(lambda yy: sc.quantile_huber_loss(q, yy, 1.0))(y)
    assert np.all(np.asarray(g) == 0.0)


def test_one_step_targets_mask_only_terminations():
    cost = jnp.array([1.0, 2.0])
    terminated = jnp.array([False, True])
    q_next = jnp.array([[1.0, 2.0], [3.0, 4.0]])
    y = sc.one_step_targets(cost, terminated, q_next, 0.5)
    np.testing.assert_allclose(y, [[1.5, 2.0], [2.0, 2.0]])


def test_polyak_update():
    target = {"a": jnp.zeros(3), "b": {"c": jnp.full((2, 2), 2.0)}}
    online = {"a": jnp.ones(3), "b": {"c": jnp.zeros((2, 2))}}
    new = sc.polyak_update(target, online, 0.01)
    np.testing.assert_allclose(new["a"], 0.01)
    np.testing.assert_allclose(new["b"]["c"], 1.98)
    for _ in range(99):
        new = sc.polyak_update(new, online, 0.01)
    np.testing.assert_allclose(new["a"], 1.0 - 0.99**100, rtol=1e-5)


@pytest.mark.parametrize("alpha, k_alpha, cvar", [(0.01, 1, 31.0), (0.05, 2, 30.5), (0.25, 8, 27.5)])
def test_cvar_readout_k32(alpha, k_alpha, cvar):
    assert sc.cvar_tail_count(alpha, 32) == k_alpha
    q = jax.random.permutation(jax.random.PRNGKey(0), jnp.arange(32.0))  # unsorted on purpose
    assert float(sc.cvar_readout(q, k_alpha)) == cvar
    assert float(sc.mean_readout(q)) == 15.5
    batched = jnp.stack([q, q + 1.0])
    np.testing.assert_array_equal(sc.cvar_readout(batched, k_alpha), [cvar, cvar + 1.0])


def test_cvar_tail_count_is_exact_where_floats_are_not():
    # float: 0.07·100 = 0.14·50 = 7.000000000000001 → ceil 8; exact: 7.
    assert sc.cvar_tail_count(0.07, 100) == 7
    assert sc.cvar_tail_count(0.14, 50) == 7
    assert sc.cvar_tail_count(1.0, 32) == 32
    with pytest.raises(ValueError):
        sc.cvar_tail_count(0.0, 32)


def test_quantile_levels():
    np.testing.assert_allclose(sc.quantile_levels(4), [0.125, 0.375, 0.625, 0.875])
