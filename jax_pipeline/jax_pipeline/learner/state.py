"""TrainingState: everything one run carries from iteration to iteration, as one pytree.

It stays on the device between calls (docs/architecture.md "Boundary rules" 1) and is what a checkpoint serializes:
params (policy, value, safety, safety_target), both Adam states, the adaptive learning rate, the
env state (physics, per-env events, curriculum levels, env RNG), the per-env episode accumulators
of the learner, the iteration counter and the learner's RNG key. Every leaf is a strongly typed
array (no weak types), so a restored state hits the same compiled iteration and continues bitwise.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jax_pipeline import config as config_lib
from jax_pipeline.learner import episodes as episodes_lib
from jax_pipeline.learner import networks as nets
from jax_pipeline.learner import update as update_lib


@struct.dataclass
class TrainingState:
    params: dict  # {"policy", "value", "safety", "safety_target"} (safety ones None if disabled)
    opt_state: Any  # Adam state of {"policy", "value"}
    safety_opt_state: Any  # Adam state of the safety critic (None if disabled)
    learning_rate: jax.Array  # f32[] current adaptive learning rate
    env_state: Any  # the env's EnvState
    accumulators: episodes_lib.EpisodeAccumulators  # per-env running-episode sums
    iteration: jax.Array  # i32[] completed iterations
    rng: jax.Array  # u32[2] learner key (policy sampling, minibatch permutation)


def _strong(x):
    """Drop weak types so that the state's avals never depend on how a leaf was produced."""
    if isinstance(x, jax.Array) and getattr(x, "weak_type", False):
        return jnp.asarray(x, dtype=x.dtype)
    return x


def strip_weak_types(tree):
    return jax.tree.map(_strong, tree)


def init_training_state(
    cfg: config_lib.Config, env: Any, networks: nets.Networks, plan: Any, rng: jax.Array
) -> TrainingState:
    """A fresh state from the key `rng` (= PRNGKey(cfg.seed)): initial params, zero Adam moments,
    lr = cfg.ppo.learning_rate, every env reset by env.init under `plan`. Jittable."""
    rng, k_net, k_env = jax.random.split(rng, 3)
    params = nets.init_params(networks, k_net)
    optimizer = update_lib.make_optimizer(cfg.ppo.max_grad_norm)
    opt_state = optimizer.init({"policy": params["policy"], "value": params["value"]})
    safety_opt_state = optimizer.init(params["safety"]) if networks.safety is not None else None
    state = TrainingState(
        params=params,
        opt_state=opt_state,
        safety_opt_state=safety_opt_state,
        learning_rate=jnp.asarray(cfg.ppo.learning_rate, jnp.float32),
        env_state=env.init(k_env, plan),
        accumulators=episodes_lib.init_accumulators(env.num_envs),
        iteration=jnp.asarray(0, jnp.int32),
        rng=rng,
    )
    return strip_weak_types(state)
