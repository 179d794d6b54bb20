"""Peer reference: our rough-terrain env trained by Brax's own ``ppo.train`` (throughput only).

This exists to answer "how fast is PSC's iteration compared with a standard JAX PPO on the *same*
environment and card". It wraps :class:`jax_pipeline.env.RoughTerrainEnv` (already batched, with
auto-reset and a fixed uniform curriculum plan) as a ``brax.envs.Env`` and hands it to
``brax.training.agents.ppo.train.train`` with ``wrap_env=False`` and settings matched to ours
(N envs × 24 steps per update, 4 minibatches, 5 epochs, [512, 256, 128] networks, γ 0.99, λ 0.95,
clip 0.2, entropy 0.005, grad-norm 1.0, timeout bootstrap). Brax's PPO has no safety critic and no
curriculum round trip, so it is the floor our full iteration is compared against.

brax 0.14.2 calls ``jax.device_put_replicated``, which jax 0.11 removed; on one device, stacking
the pytree along a new leading axis is equivalent, and :func:`_install_device_put_replicated_shim`
provides exactly that when the function is missing.

Usage (GPU machine): ``python -m jax_pipeline.brax_peer CONFIG.toml NUM_ENVS [ITERATIONS]``.
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jax_pipeline import config as config_lib


def _install_device_put_replicated_shim() -> None:
    if hasattr(jax, "device_put_replicated"):
        return

    def device_put_replicated(x, devices):  # noqa: ANN001 - mirrors the removed jax API
        if len(devices) != 1:
            raise RuntimeError("the device_put_replicated shim supports exactly one device")
        return jax.device_put(jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)]), x), devices[0])

    jax.device_put_replicated = device_put_replicated  # type: ignore[attr-defined]


def make_brax_env(cfg: config_lib.Config):
    """Wrap our batched env as a ``brax.envs.Env`` whose reset/step act on all N envs at once."""
    from brax.envs import base as brax_base

    from jax_pipeline.env import RoughTerrainEnv
    from jax_pipeline.env.types import uniform_plan

    env = RoughTerrainEnv(cfg)
    d = env.dims
    plan = uniform_plan(d)

    class BatchedRoughTerrain(brax_base.Env):
        """All N envs in one Brax ``State``; ``done`` marks envs our env just auto-reset."""

        @property
        def observation_size(self) -> int:
            return env.obs_size

        @property
        def action_size(self) -> int:
            return env.action_size

        @property
        def backend(self) -> str:
            return "mjx"

        def reset(self, rng: jax.Array) -> brax_base.State:
            # Brax hands one key per env ([N, 2]); our env draws its own per-env keys.
            key = rng[0] if rng.ndim > 1 else rng
            es = env.init(key, plan)
            zeros = jnp.zeros((env.num_envs,), jnp.float32)
            info = {
                "env_state": es,
                "truncation": zeros,
                "time_out": zeros,
                "episode_done": zeros,
                "episode_metrics": {"reward": zeros},
            }
            return brax_base.State(pipeline_state=None, obs=es.obs, reward=zeros, done=zeros,
                                   metrics={"reward": zeros}, info=info)

        def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
            es, out = env.step(state.info["env_state"], action, plan)
            done = (out.terminated | out.truncated).astype(jnp.float32)
            trunc = out.truncated.astype(jnp.float32)
            info = {
                "env_state": es,
                "truncation": trunc,
                "time_out": trunc,
                "episode_done": done,
                "episode_metrics": {"reward": out.reward},
            }
            return state.replace(obs=es.obs, reward=out.reward, done=done,
                                 metrics={"reward": out.reward}, info=info)

    return BatchedRoughTerrain()


def brax_ppo_throughput(cfg: config_lib.Config, iterations: int = 30) -> dict:
    """Train with Brax PPO for ``iterations`` updates; env steps/s of the last (compiled) epochs."""
    _install_device_put_replicated_shim()
    import functools

    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train

    n = cfg.env.num_envs
    steps = cfg.ppo.steps_per_env
    minibatches = cfg.ppo.minibatches
    num_evals = 4  # epochs = num_evals - 1 after the initial one; the first includes compilation
    per_update = n * steps
    total = per_update * iterations
    env = make_brax_env(cfg)
    sps: list[float] = []

    def progress(step: int, metrics: dict) -> None:
        if "training/sps" in metrics:
            sps.append(float(metrics["training/sps"]))

    network_factory = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=tuple(cfg.ppo.hidden),
        value_hidden_layer_sizes=tuple(cfg.ppo.hidden),
    )
    t0 = time.perf_counter()
    ppo_train.train(
        environment=env,
        num_timesteps=total,
        wrap_env=False,
        num_envs=n,
        episode_length=cfg.env.episode_steps,  # only read by Brax's (unused) evaluator
        unroll_length=steps,
        batch_size=n // minibatches,
        num_minibatches=minibatches,
        num_updates_per_batch=cfg.ppo.epochs,
        learning_rate=cfg.ppo.learning_rate,
        entropy_cost=cfg.ppo.entropy_coef,
        discounting=cfg.ppo.gamma,
        gae_lambda=cfg.ppo.lam,
        clipping_epsilon=cfg.ppo.clip,
        max_grad_norm=cfg.ppo.max_grad_norm,
        vf_loss_coefficient=cfg.ppo.value_coef,
        bootstrap_on_timeout=True,
        normalize_observations=False,
        network_factory=network_factory,
        num_evals=num_evals,
        run_evals=False,
        seed=cfg.seed,
        progress_fn=progress,
    )
    wall = time.perf_counter() - t0
    return {"num_envs": n, "iterations": iterations, "env_steps": total, "wall_s": wall,
            "sps_per_epoch": sps, "sps": float(np.max(sps)) if sps else float("nan")}


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print("usage: python -m jax_pipeline.brax_peer CONFIG.toml NUM_ENVS [ITERATIONS]", file=sys.stderr)
        return 2
    n = int(argv[1])
    iterations = int(argv[2]) if len(argv) > 2 else 30
    cfg = config_lib.from_toml(argv[0], {"env.num_envs": n})
    res = brax_ppo_throughput(cfg, iterations)
    print(f"brax_ppo num_envs={n} env_steps/s={res['sps']:.0f} (per epoch: "
          + ", ".join(f"{s:.0f}" for s in res["sps_per_epoch"]) + f") wall={res['wall_s']:.1f}s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
