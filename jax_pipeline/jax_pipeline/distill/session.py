"""`DistillSession`: one student run on the device, with the interface of `api.Session`.

Rust drives it exactly like a training session (spec / step(plan) / save /
restore): one jitted DAgger iteration per `psc` iteration, the same plan tables, episode
records, occupancy and resets, so the curriculum bookkeeping, logs, checkpoints and resume are the
training ones. The teacher's parameters are read from the student run dir's ``teacher/`` directory
at construction and are not part of the checkpointed state (they never change).
"""

from __future__ import annotations

import functools
import json
import time
from typing import Any

import jax
import numpy as np

from jax_pipeline import config as config_lib
from jax_pipeline.distill import iteration as iteration_lib
from jax_pipeline.distill import student as student_lib
from jax_pipeline.distill import teacher as teacher_lib
from jax_pipeline.learner import checkpoint
from jax_pipeline.learner import episodes as episodes_lib
from jax_pipeline.learner import networks as nets
from jax_pipeline.learner.state import strip_weak_types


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
        donate = () if jax.default_backend() == "cpu" else (0,)
        self.iteration = jax.jit(iteration_lib.make_distill_iteration(cfg, env, self.student, self.safety),
                                 donate_argnums=donate)
        self.init = jax.jit(functools.partial(iteration_lib.init_distill_state, cfg, env, self.student))
        self.rebuild = jax.jit(env.rebuild) if hasattr(env, "rebuild") else (lambda s: s)


@functools.lru_cache(maxsize=4)
def _program_for(canonical_config_json: str, env: Any = None) -> _Program:
    cfg = config_lib.from_json(canonical_config_json)
    if env is None:
        from jax_pipeline.env import RoughTerrainEnv  # late: the MJX import is slow
        env = RoughTerrainEnv(cfg)
    return _Program(cfg, env)


class DistillSession:
    """A student run: env + student + (teacher's) safety critic + DistillState on the device."""

    def __init__(self, config_json: str, teacher_dir: str, *, env: Any = None) -> None:
        from jax_pipeline import api  # the shared plan checks and constants

        cfg = config_lib.from_json(config_json)
        validate_distill_config(cfg)
        structure = {**config_lib.to_dict(cfg), "seed": 0}
        program = _program_for(json.dumps(structure, sort_keys=True), env)
        self.cfg, self._program, self.env = cfg, program, program.env
        self.dims = tuple(int(x) for x in self.env.dims)
        if self.dims[4] != cfg.curriculum.event_buffer_size:
            raise config_lib.ConfigError("the env's replay-slot count differs from curriculum.event_buffer_size")
        self.teacher = teacher_lib.load(teacher_dir)
        check_teacher(cfg, self.env, self.teacher)
        self.metric_names = iteration_lib.metric_names(self.env.reward_names, self.env.cost_names)
        self.capacity = episodes_lib.episode_capacity(self.env.num_envs, cfg.distill.steps_per_env)
        self.steps_per_iteration = self.env.num_envs * cfg.distill.steps_per_env
        self._api = api
        self._state = strip_weak_types(
            program.init(self.teacher, api.uniform_plan(self.dims), jax.random.PRNGKey(cfg.seed)))

    def spec(self) -> dict:
        t, l, b, e, r, p = self.dims
        return {
            "api_version": self._api.API_VERSION,
            "metric_names": list(self.metric_names),
            "dims": {"t": t, "l": l, "b": b, "e": e, "r": r, "p": p},
            "events": [{"name": n, "payload_size": int(s)}
                       for n, s in zip(self.env.event_names, self.env.payload_sizes)],
            "num_envs": int(self.env.num_envs),
            "steps_per_iteration": int(self.steps_per_iteration),
        }

    def step(self, plan: dict[str, np.ndarray]) -> dict:
        start = time.perf_counter()
        plan_arrays = self._api.Session.plan_arrays(self, plan)
        self._state, out = self._program.iteration(self._state, plan_arrays, self.teacher["policy"])
        host = jax.device_get(out)
        n = min(int(host.episode_count), self.capacity)
        episodes = {k: np.asarray(v[:n], dtype=self._api.EPISODE_DTYPES[k]) for k, v in host.episodes.items()}
        seconds = time.perf_counter() - start
        metrics = np.concatenate([np.asarray(host.metrics, np.float32),
                                  np.asarray([seconds, self.steps_per_iteration / seconds], np.float32)])
        return {"metrics": metrics, "episodes": episodes, "occupancy": np.asarray(host.occupancy, np.float32),
                "resets": np.asarray(host.resets, np.int32), "python_seconds": seconds}

    def save(self, path: str) -> None:
        drop = None
        env_drop = getattr(self.env, "checkpoint_drop", None)
        if self.cfg.run.compact_checkpoints and env_drop is not None:
            drop = lambda p: p.startswith(".env_state") and env_drop(p[len(".env_state"):])  # noqa: E731
        checkpoint.save_state(self._state, path, drop=drop, extra={
            "api_version": self._api.API_VERSION, "iteration": int(self._state.iteration),
            "num_envs": int(self.env.num_envs), "seed": self.cfg.seed, "student": True})

    def restore(self, path: str) -> None:
        restored = checkpoint.restore_state(self._state, path)
        if checkpoint.is_compact(path):
            restored = restored.replace(env_state=self._program.rebuild(restored.env_state))
        self._state = restored

    @property
    def state(self):
        return self._state
