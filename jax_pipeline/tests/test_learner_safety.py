"""The safety critic, trained with the learner's own update (quantile-Huber, one-step targets from
the Polyak target net, Adam + clip), learns known discounted cost returns on synthetic chains."""

import jax
import jax.numpy as jnp
import numpy as np

from jax_pipeline import config as config_lib
from jax_pipeline.learner import networks as nets
from jax_pipeline.learner import safety_critic as sc
from jax_pipeline.learner import update


def _train(cfg, batch, steps, lr, seed=0):
    critic = nets.SafetyCritic(tuple(cfg.safety_critic.hidden), cfg.safety_critic.num_quantiles)
    networks = nets.Networks(None, None, critic, 0, batch.critic_obs.shape[1], 0)
    params = critic.init(jax.random.PRNGKey(seed), batch.critic_obs)
    target = jax.tree.map(jnp.copy, params)
    opt_state = update.make_optimizer(cfg.ppo.max_grad_norm).init(params)

    @jax.jit
    def run(params, target, opt_state):
        def body(carry, _):
            p, t, o = carry
            p, t, o, m = update.safety_update(p, t, o, jnp.float32(lr), networks, batch, cfg)
            return (p, t, o), m["safety_loss"]

        (p, t, o), losses = jax.lax.scan(body, (params, target, opt_state), None, length=steps)
        return p, losses

    params, losses = run(params, target, opt_state)
    return critic.apply(params, batch.critic_obs), losses


def test_safety_critic_learns_discounted_cost_on_a_chain():
    # States 0..5 (one-hot), s → s+1, costs c_s, the last transition terminates:
    # G(s) = c_s + γ_c·G(s+1), G after termination = 0. Deterministic → all quantiles → G(s).
    cfg = config_lib.from_dict({
        "safety_critic": {"hidden": [64, 64]},
        "env": {"safety": {"discount": 0.9}},
    })
    h = 6
    cost = np.array([0.0, 0.5, 0.0, 1.0, 0.0, 2.0], np.float32)
    g = np.zeros(h + 1, np.float32)
    for s in reversed(range(h)):
        g[s] = cost[s] + 0.9 * g[s + 1]
    eye = np.eye(h, dtype=np.float32)
    nxt = np.concatenate([eye[1:], np.zeros((1, h), np.float32)])
    batch = update.SafetyBatch(
        critic_obs=jnp.asarray(eye), next_critic_obs=jnp.asarray(nxt), cost=jnp.asarray(cost),
        terminated=jnp.asarray(np.arange(h) == h - 1),
    )
    quantiles, losses = _train(cfg, batch, steps=3000, lr=1e-3)
    mean = np.asarray(sc.mean_readout(quantiles))
    assert np.max(np.abs(mean - g[:h])) < 0.05, (mean, g[:h])
    assert np.max(np.abs(np.asarray(quantiles) - g[:h, None])) < 0.05
    assert float(losses[-1]) < 0.05 * float(losses[0])


def test_safety_critic_learns_the_quantile_huber_minimizer_of_a_bernoulli_cost():
    # One state, terminal cost 1 with probability 1/4 (targets 0, 0, 0, 1). All errors lie in
    # [−1, 1], so with κ = 1 the loss is quadratic and level u's minimizer is the expectile
    # q(u) = u·p / (u·p + (1 − u)(1 − p)) = u / (3 − 2u) — not the quantile. This is the
    # paper's κ = 1 behaviour for costs of order one.
    cfg = config_lib.from_dict({"safety_critic": {"hidden": [32]}})
    obs = jnp.ones((4, 3))
    batch = update.SafetyBatch(
        critic_obs=obs, next_critic_obs=obs, cost=jnp.array([0.0, 0.0, 0.0, 1.0]),
        terminated=jnp.ones(4, bool),
    )
    quantiles, _ = _train(cfg, batch, steps=3000, lr=1e-3)
    u = np.asarray(sc.quantile_levels(32))
    expected = u / (3.0 - 2.0 * u)
    np.testing.assert_allclose(np.asarray(quantiles[0]), expected, atol=0.02)
    k = sc.cvar_tail_count(0.05, 32)
    cvar = float(sc.cvar_readout(quantiles[0], k))
    assert abs(cvar - np.sort(expected)[-k:].mean()) < 0.02
