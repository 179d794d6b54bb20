"""PSC's learner: PPO (RSL-RL's ANYmal-D settings) plus the quantile safety critic, as one jitted
iteration over a TrainingState pytree (docs/learner.md; docs/learner.md).

Files, bottom-up: networks (flax modules, Gaussian), gae, safety_critic (quantile math, readouts),
ppo (loss, adaptive KL), update (optimizer, minibatch step, epochs), rollout, episodes (per-episode
accumulators, record buffer), metrics, state (TrainingState), iteration (the jitted step),
checkpoint (save/restore/export).
"""

from jax_pipeline.learner.iteration import IterationOutput, make_iteration
from jax_pipeline.learner.networks import Networks, make_networks, policy_apply, safety_apply
from jax_pipeline.learner.state import TrainingState, init_training_state

__all__ = [
    "IterationOutput",
    "Networks",
    "TrainingState",
    "init_training_state",
    "make_iteration",
    "make_networks",
    "policy_apply",
    "safety_apply",
]
