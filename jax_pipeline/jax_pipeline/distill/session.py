"""`DistillSession`: one student run on the device, with the interface of `api.Session`
(both are `session.DeviceSession`s: the plan checks, spec, host-side step and checkpoints are
shared).

Rust drives it exactly like a training session (spec / step(plan) / save /
restore): one jitted DAgger iteration per `psc` iteration, the same plan tables, episode
records, occupancy and resets, so the curriculum bookkeeping, logs, checkpoints and resume are the
training ones. The teacher's parameters are read from the student run dir's ``teacher/`` directory
at construction and are not part of the checkpointed state (they never change).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax

from jax_pipeline import config as config_lib
from jax_pipeline.distill import iteration as iteration_lib
from jax_pipeline.distill import student as student_lib
from jax_pipeline.distill import teacher as teacher_lib
from jax_pipeline.learner import networks as nets
from jax_pipeline.session import DeviceSession, cached_programs, jit_iteration, jit_rebuild


def validate_distill_config(cfg: config_lib.Config) -> None:
    """The invariants a distillation program is built on.

    ``psc`` range-checks ``[distill]`` with the rest of the config, naming the key to change
    (``DistillConfig::problems`` in cli/src/config.rs); this only guards direct Python use.
    """
    d = cfg.distill
    if d is None:
        raise config_lib.ConfigError("a distillation needs a [distill] section in its config")
    assert d.steps_per_env >= 1 and d.epochs >= 1 and d.minibatches >= 1, "unvalidated [distill]"
    assert cfg.env.num_envs % d.minibatches == 0 and d.teacher_probe_every != 1, "unvalidated [distill]"


def check_teacher(cfg: config_lib.Config, env: Any, teacher: dict) -> None:
    """The teacher must fit this env and this config's safety critic (ConfigError otherwise)."""
    policy = nets.policy_from_params(teacher["policy"])
    obs_in = int(teacher["policy"]["params"]["mlp"]["hidden_0"]["kernel"].shape[0])
    if obs_in != env.obs_size or policy.action_size != env.action_size:
        raise config_lib.ConfigError(
            f"the teacher's policy maps {obs_in} observations to {policy.action_size} actions; this env "
            f"has {env.obs_size} and {env.action_size} (a teacher of another observation layout)")
    if teacher["safety"] is not None:
        s = nets.safety_from_params(teacher["safety"])
        s_in = int(teacher["safety"]["params"]["mlp"]["hidden_0"]["kernel"].shape[0])
        if s_in != env.critic_obs_size:
            raise config_lib.ConfigError(f"the teacher's safety critic reads {s_in} critic observations, "
                                         f"this env has {env.critic_obs_size}")
        if tuple(s.hidden) != tuple(cfg.safety_critic.hidden) or s.num_quantiles != cfg.safety_critic.num_quantiles:
            raise config_lib.ConfigError(
                f"the teacher's safety critic has hidden {list(s.hidden)} and {s.num_quantiles} quantiles; "
                f"the config says {list(cfg.safety_critic.hidden)} and {cfg.safety_critic.num_quantiles} "
                "(leave safety_critic.* at the teacher's values)")
    elif cfg.curriculum.method == "psc":
        raise config_lib.ConfigError("curriculum.method = \"psc\" needs the teacher's safety critic, and "
                                     "this teacher has none (safety_critic.enabled = false)")


def safety_module(cfg: config_lib.Config) -> nets.SafetyCritic | None:
    if not cfg.safety_critic.enabled:
        return None
    return nets.SafetyCritic(tuple(cfg.safety_critic.hidden), cfg.safety_critic.num_quantiles)


def student_module(cfg: config_lib.Config, action_size: int) -> student_lib.StudentPolicy:
    return student_lib.make_student(cfg.distill.gru_size, cfg.distill.head_hidden, action_size)


class _Program:
    def __init__(self, cfg: config_lib.Config, env: Any):
        self.cfg, self.env = cfg, env
        self.student = student_module(cfg, env.action_size)
        self.safety = safety_module(cfg)
        self.iteration = jit_iteration(iteration_lib.make_distill_iteration(cfg, env, self.student, self.safety))
        self.init = jax.jit(functools.partial(iteration_lib.init_distill_state, cfg, env, self.student))
        self.rebuild = jit_rebuild(env)


_program_for = cached_programs(_Program)


class DistillSession(DeviceSession):
    """A student run: env + student + (teacher's) safety critic + DistillState on the device."""

    checkpoint_extra = {"student": True}

    def __init__(self, config_json: str, teacher_dir: str, *, env: Any = None) -> None:
        cfg = config_lib.from_json(config_json)
        validate_distill_config(cfg)
        # β is the iteration's argument, not part of its program: students that differ only in
        # their β schedule share one (the key without it).
        no_beta = dataclasses.replace(cfg.distill, beta_start=0.0, beta_iterations=0)
        program = _program_for(dataclasses.replace(cfg, distill=no_beta), env)
        names = iteration_lib.metric_names(program.env.reward_names, program.env.cost_names)
        self._attach(cfg, program, names, cfg.distill.steps_per_env)
        self.teacher = teacher_lib.load(teacher_dir)
        check_teacher(cfg, self.env, self.teacher)
        self._beta_schedule = iteration_lib.beta_schedule(cfg.distill)
        self._init_state(self.teacher)

    def _iterate(self, state, plan_arrays):
        return self._program.iteration(state, plan_arrays, self.teacher["policy"], self._beta_schedule)
