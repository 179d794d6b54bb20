"""A student in the six-condition evaluation (evaluation.rollout.Evaluator calls this).

The student acts as it would on the robot: deterministic ``student_apply`` on its own observation
(the env's noisy proprioception without linear velocity, the perception-noise model's scan), its
hidden state zeroed at every episode start. The condition's noise scale (``env.noise_scale`` of
the evaluation env: 0 in the clean conditions, ``eval.noise_multiplier`` × nominal in the noisy
ones) scales both the proprioceptive noise and every magnitude of the perception-noise model. The
safety critic read at every state is the student run's own (the teacher's, trained on).
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

from jax_pipeline import config as config_lib
from jax_pipeline.distill import iteration as iteration_lib
from jax_pipeline.distill import perception as perception_lib
from jax_pipeline.distill import session as session_lib
from jax_pipeline.distill import student as student_lib
from jax_pipeline.env.types import PlanArrays
from jax_pipeline.learner import safety_critic as sc


def state_template(cfg: config_lib.Config, env: Any) -> Any:
    """The DistillState's structure for ``cfg`` (jax.eval_shape: nothing runs)."""
    student = session_lib.student_module(cfg, env.action_size)
    safety = session_lib.safety_module(cfg)

    def build():
        key = jax.random.PRNGKey(cfg.seed)
        teacher = {"safety": None, "safety_target": None}
        if safety is not None:
            p = safety.init(key, jnp.zeros((1, env.critic_obs_size), jnp.float32))
            teacher = {"safety": p, "safety_target": p}
        from jax_pipeline.env.types import uniform_plan

        return iteration_lib.init_distill_state(cfg, env, student, teacher, uniform_plan(env.dims), key)

    return jax.eval_shape(build)



def make_program(env: Any, cfg: config_lib.Config, tail_count: int, num_steps: int
                 ) -> tuple[Callable, Callable]:
    """Jitted ``init(key, plan, assignment, noise_scale) -> carry`` and
    ``chunk(params, carry, plan, noise_scale) -> (carry, records [num_steps, N])``
    (evaluation.rollout's contract; ``noise_scale`` f32[] is the condition's)."""
    d = cfg.distill
    dt = cfg.env.control_dt
    n = env.num_envs

    def init(key, plan: PlanArrays, assignment, noise_scale):
        state = env.init(key, plan, assignment, noise_scale=noise_scale)
        return (state, student_lib.initial_hidden(n, d.gru_size), perception_lib.init_perception(n, d),
                jax.random.fold_in(key, 7))

    from jax_pipeline.evaluation import rollout

    bounds = rollout.tile_bounds(env)

    def chunk(params, carry, plan, noise_scale):
        def body(c, _):
            state, hidden, percept, key = c
            off = None if bounds is None else rollout.off_tiles_flag(bounds, state)
            key, k_scan = jax.random.split(key)
            first = state.episode.length == 0
            scan, percept = perception_lib.observe_scan(k_scan, env, state.data.qpos, percept, first, d,
                                                        noise_scale, dt)
            obs = student_lib.student_observation(state.obs, scan)
            action, hidden = student_lib.student_apply(params["student"], obs,
                                                       student_lib.reset_hidden(hidden, first))
            if params["safety"] is not None:
                from jax_pipeline.learner import networks as nets

                q = nets.safety_apply(params["safety"], state.critic_obs)
                cvar, mean = sc.cvar_readout(q, tail_count), sc.mean_readout(q)
            else:
                cvar = mean = jnp.zeros((n,), jnp.float32)
            state, out = env.step(state, action, plan, noise_scale=noise_scale)
            record = {
                "terminated": out.terminated,
                "truncated": out.truncated,
                "collision": out.collision,
                "contact": out.contact,
                "physics_failure": out.physics_failure,
                "cost": out.cost.astype(jnp.float32),
                "score_cvar": cvar.astype(jnp.float32),
                "score_mean": mean.astype(jnp.float32),
            }
            if off is not None:
                record["off_tiles"] = off
            return (state, hidden, percept, key), record

        return jax.lax.scan(body, carry, None, length=num_steps)

    return jax.jit(init), jax.jit(chunk)
