"""Evaluation rollouts of one checkpoint (paper Sec. 3 "Evaluation protocol"; docs/evaluation.md).

For one condition of the grid: the MJX env rebuilt at evaluation size (``cfg.eval.num_envs`` envs,
episode timeout ``cfg.eval.timeout_s``), the condition's policy-observation noise scale passed to the
compiled program as a value (so the clean and noisy conditions share one program), every env
pinned to its cell and command by an :class:`~jax_pipeline.env.types.EvalAssignment` (no terrain
progression, no command resampling, resets return to the same cell), the checkpoint's policy acting
deterministically (the Gaussian's mean), and the safety critic read at every visited state
(CVaR readout over the top ⌈αK⌉ sorted quantiles, and the mean readout, Eq. risk-readouts).
Randomized events are drawn fresh at every reset (no replay: empty event tables). The env is reset
from ``PRNGKey(cfg.eval.seed)`` for every condition, so every method sees the same simulator
randomness within a condition.

``cfg.eval.steps`` control steps run as jitted ``lax.scan`` chunks of :data:`CHUNK_STEPS` steps; after
each chunk the per-step arrays (time first, [chunk, N]) move to the host. The recording is cut at
exactly ``cfg.eval.steps``: a last partial chunk is simulated in full and its extra steps dropped, so
the compiled chunk is reused.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from jax_pipeline import config as config_lib
from jax_pipeline import xla
from jax_pipeline.env.types import PlanArrays, uniform_plan
from jax_pipeline.evaluation.grid import Condition
from jax_pipeline.learner import checkpoint as ckpt_lib
from jax_pipeline.learner import networks as nets
from jax_pipeline.learner import safety_critic as sc
from jax_pipeline.learner.state import init_training_state

CHUNK_STEPS = 100

# Per-step fields recorded for every condition ([S, N] on the host).
STREAM_FIELDS = ("terminated", "truncated", "collision", "contact", "physics_failure", "cost",
                 "score_cvar", "score_mean")
# Recorded where the env has a generated terrain (the MJX env; not test stand-ins): the base was
# beyond the tile grid at the start of step t (`off_tiles_flag`).
OPTIONAL_FIELDS = ("off_tiles",)


def tile_bounds(env: Any) -> tuple[float, float, float, float] | None:
    """(x0, x1, y0, y1) in metres of the grid of tiles (the flat border lies outside), or None for
    an env without a generated :class:`~jax_pipeline.env.terrain.Terrain`. Height sample (i, j) lies
    at world (i·scale, j·scale); the tiles start ``border_samples`` in."""
    t = getattr(env, "terrain", None)
    if t is None or not hasattr(t, "border_samples"):
        return None
    x0 = y0 = t.border_samples * t.scale
    return (x0, x0 + t.num_levels * t.tile_samples * t.scale,
            y0, y0 + t.num_types * t.tile_samples * t.scale)


def off_tiles_flag(bounds: tuple[float, float, float, float], state: Any) -> jax.Array:
    """bool[N]: the base xy of ``state`` (before the step; within one control step of where an
    episode ending in that step ends) lies outside ``bounds``."""
    x, y = state.data.qpos[:, 0], state.data.qpos[:, 1]
    x0, x1, y0, y1 = bounds
    return (x < x0) | (x > x1) | (y < y0) | (y > y1)


def eval_env_config(cfg: config_lib.Config) -> config_lib.Config:
    """The config of the evaluation env: eval env count, eval timeout, and without interval pushes
    unless ``eval.pushes`` (their Δv is zeroed; the schedule's draws stay, so the rest of the
    episode's random stream is the same either way). Its ``env.noise_scale`` stays the trained one:
    the program takes each condition's noise scale as an argument."""
    events = cfg.env.events if cfg.eval.pushes else dataclasses.replace(cfg.env.events, push_velocity=0.0)
    env = dataclasses.replace(
        cfg.env,
        num_envs=cfg.eval.num_envs,
        episode_length_s=cfg.eval.timeout_s,
        events=events,
    )
    return dataclasses.replace(cfg, env=env)


def state_template(cfg: config_lib.Config, env: Any, networks: nets.Networks) -> Any:
    """The TrainingState's structure, shapes and dtypes for `cfg` (jax.eval_shape: no compile, no
    device memory) — what a saved checkpoint is checked against."""
    return jax.eval_shape(
        lambda: init_training_state(cfg, env, networks, uniform_plan(env.dims), jax.random.PRNGKey(cfg.seed))
    )


def checkpoint_template(cfg: config_lib.Config, train_env: Any) -> Any:
    """The structure of the state a run of ``cfg`` saves (jax.eval_shape: no compile, no device
    memory): a student's DistillState when ``cfg`` has a [distill] section (`psc distill`), else
    the TrainingState."""
    if cfg.distill is not None:
        from jax_pipeline.distill import evaluation as student_eval

        return student_eval.state_template(cfg, train_env)
    networks = nets.make_networks(cfg, train_env.obs_size, train_env.critic_obs_size, train_env.action_size)
    return state_template(cfg, train_env, networks)


def load_params(cfg: config_lib.Config, train_env: Any, state_dir: Path) -> dict:
    """The params of a saved state: {"policy", "value", "safety", "safety_target"} of a
    TrainingState, {"student", "safety", "safety_target"} of a student's DistillState.

    ``Session.save`` writes the whole state (learner.checkpoint). Its template is built with
    ``jax.eval_shape`` from the run's config (`checkpoint_template`), the saved treedef and the
    params' shapes/dtypes are checked against it, and only the param leaves are kept.
    """
    return load_params_of(checkpoint_template(cfg, train_env), state_dir)


def load_params_of(template: Any, state_dir: Path) -> dict:
    """The ``params`` field of the saved state in ``state_dir`` whose full structure is
    ``template`` (a TrainingState, or a student's DistillState): checked leaf by leaf."""
    state_dir = Path(state_dir)
    meta_file, data_file = state_dir / "state.json", state_dir / "state.msgpack"
    for f in (meta_file, data_file):
        if not f.is_file():
            raise ckpt_lib.CheckpointError(
                f"evaluate: {f} is missing — expected a learner checkpoint (Session.save) there"
            )
    try:
        meta = json.loads(meta_file.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ckpt_lib.CheckpointError(f"evaluate: {meta_file} is not valid JSON ({err})") from err
    if meta.get("format") != ckpt_lib.STATE_FORMAT:
        raise ckpt_lib.CheckpointError(
            f"evaluate: {meta_file} has format {meta.get('format')!r}, expected {ckpt_lib.STATE_FORMAT!r}"
        )
    # Only the parameters are read (the state's leading field): the structure is checked up to
    # their end, so a model saved under another MuJoCo (other mjx.Data fields) evaluates too.
    n_params = ckpt_lib.check_params_structure(template, meta, f"evaluate: {state_dir}")
    with_path = jax.tree_util.tree_flatten_with_path(template)[0][:n_params]
    try:
        payload = serialization.msgpack_restore(data_file.read_bytes())
    except Exception as err:  # msgpack raises several unrelated types on corrupt input
        raise ckpt_lib.CheckpointError(f"evaluate: {data_file} is corrupt ({type(err).__name__}: {err})") from err
    leaves = []
    for i, (path, leaf) in enumerate(with_path):
        arr = payload.get(str(i))
        want = (tuple(leaf.shape), str(leaf.dtype))
        if arr is None or (tuple(np.shape(arr)), str(np.asarray(arr).dtype)) != want:
            raise ckpt_lib.CheckpointError(
                f"evaluate: parameter {jax.tree_util.keystr(path)} in {data_file} is missing or has "
                f"the wrong shape/dtype (want {want})"
            )
        leaves.append(jnp.asarray(arr))
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template.params), leaves)


def make_chunk(env: Any, tail_count: int, num_steps: int) -> Callable:
    """Jitted ``(params, env_state, plan, noise_scale f32[]) -> (env_state, records [num_steps, N])``."""

    bounds = tile_bounds(env)

    def chunk(params, env_state, plan, noise_scale):
        def body(state, _):
            off = None if bounds is None else off_tiles_flag(bounds, state)
            action = nets.policy_apply(params["policy"], state.obs, deterministic=True)
            if params["safety"] is not None:
                quantiles = nets.safety_apply(params["safety"], state.critic_obs)  # [N, K]
                cvar = sc.cvar_readout(quantiles, tail_count)
                mean = sc.mean_readout(quantiles)
            else:
                cvar = mean = jnp.zeros(action.shape[0], jnp.float32)
            state, out = env.step(state, action, plan, noise_scale=noise_scale)
            # The env's guard against blown-up physics (an extension of the StepOutput contract).
            failure = getattr(out, "physics_failure", None)
            record = {
                "terminated": out.terminated,
                "truncated": out.truncated,
                "collision": out.collision,
                "contact": out.contact,
                "physics_failure": jnp.zeros_like(out.terminated) if failure is None else failure,
                "cost": out.cost.astype(jnp.float32),
                "score_cvar": cvar.astype(jnp.float32),
                "score_mean": mean.astype(jnp.float32),
            }
            if off is not None:
                record["off_tiles"] = off
            return state, record

        return jax.lax.scan(body, env_state, None, length=num_steps)

    return xla.jit_long_running(chunk)  # thousands of steps, even in the test suite (xla.py)


def _default_env(cfg: config_lib.Config):
    from jax_pipeline.env import RoughTerrainEnv  # late: the MJX import is slow

    return RoughTerrainEnv(cfg)


def _env_key(cfg: config_lib.Config) -> str:
    """Canonical JSON of what an env depends on. The training seed, ``[run]`` and ``[eval]`` are
    reset to defaults: the env never reads them (its randomness comes from the key passed to
    ``init``; the eval sizes enter through ``eval_env_config``), so checkpoints of different seeds
    share one compiled program."""
    normalized = dataclasses.replace(
        cfg, seed=0, run=config_lib.RunConfig(), eval=config_lib.EvalConfig()
    )
    return json.dumps(config_lib.to_dict(normalized), sort_keys=True)


@functools.lru_cache(maxsize=4)
def _cached_env(canonical_config_json: str):
    """The MJX env of a config, shared by every Evaluator of this process (it holds no run state)."""
    return _default_env(config_lib.from_json(canonical_config_json))


def training_env(cfg: config_lib.Config):
    """The MJX env a checkpoint of ``cfg`` was trained in (cached per config; holds no run state):
    the template that ``load_params`` checks a saved state against."""
    return _cached_env(_env_key(cfg))


class _Program(NamedTuple):
    """``init(key, plan, assignment, noise_scale)`` and ``chunk(params, state, plan, noise_scale)``,
    jitted; ``noise_scale`` is the condition's (f32[], a value: one program for all conditions)."""

    env: Any
    init: Callable
    chunk: Callable
    plan: PlanArrays


def _build_program(env: Any, tail_count: int, chunk_steps: int) -> _Program:
    cfg = getattr(env, "cfg", None)
    if cfg is not None and cfg.distill is not None:
        from jax_pipeline.distill import evaluation as student_eval

        init, chunk = student_eval.make_program(env, cfg, tail_count, chunk_steps)
        return _Program(env, init, chunk, uniform_plan(env.dims))
    def init(key, plan, assignment, noise_scale):
        return env.init(key, plan, assignment, noise_scale=noise_scale)

    return _Program(env, jax.jit(init), make_chunk(env, tail_count, chunk_steps), uniform_plan(env.dims))


@functools.lru_cache(maxsize=8)
def _cached_program(canonical_eval_config_json: str, tail_count: int, chunk_steps: int) -> _Program:
    """Compiled evaluation program of one eval-env config: evaluating a second checkpoint of the
    same config in this process (params are arguments, not constants) compiles nothing."""
    return _build_program(_cached_env(canonical_eval_config_json), tail_count, chunk_steps)


class Evaluator:
    """One checkpoint's params plus the compiled evaluation program (one for all conditions: the
    noise scale is an argument).

    ``make_env(cfg)`` builds an env with the documented interface (default: the MJX
    ``RoughTerrainEnv``); tests may pass a stand-in.
    """

    def __init__(self, cfg: config_lib.Config, state_dir: str | Path, *,
                 make_env: Callable[[config_lib.Config], Any] | None = None,
                 chunk_steps: int = CHUNK_STEPS) -> None:
        t0 = time.perf_counter()
        self.cfg = cfg
        self._make_env = make_env
        train_env = make_env(cfg) if make_env else training_env(cfg)
        self.networks = nets.make_networks(
            cfg, train_env.obs_size, train_env.critic_obs_size, train_env.action_size
        )
        self.params = load_params(cfg, train_env, Path(state_dir))  # a student's own, with [distill]
        self.tail_count = sc.cvar_tail_count(cfg.safety_critic.alpha, cfg.safety_critic.num_quantiles)
        if cfg.eval.steps < 1:
            raise config_lib.ConfigError(f"eval.steps must be >= 1, got {cfg.eval.steps}")
        self.chunk_steps = max(1, min(chunk_steps, cfg.eval.steps))
        self._injected: _Program | None = None  # only with an injected make_env
        self.setup_seconds = time.perf_counter() - t0

    @property
    def has_safety_critic(self) -> bool:
        return self.params["safety"] is not None

    def _program(self) -> _Program:
        eval_cfg = eval_env_config(self.cfg)
        if self._make_env is None:
            program = _cached_program(_env_key(eval_cfg), self.tail_count, self.chunk_steps)
        else:
            if self._injected is None:
                self._injected = _build_program(self._make_env(eval_cfg), self.tail_count, self.chunk_steps)
            program = self._injected
        if int(program.env.num_envs) != self.cfg.eval.num_envs:
            raise ValueError(f"eval env has {program.env.num_envs} envs, expected {self.cfg.eval.num_envs}")
        return program

    def run(self, cond: Condition) -> dict[str, np.ndarray]:
        """Roll out one condition; returns the :data:`STREAM_FIELDS` (and those of
        :data:`OPTIONAL_FIELDS` the program records) as host arrays [S, N]."""
        if cond.num_envs != self.cfg.eval.num_envs:
            raise ValueError(f"condition {cond.name} has {cond.num_envs} envs, eval.num_envs is "
                             f"{self.cfg.eval.num_envs}")
        _, init, chunk, plan = self._program()
        scale = jnp.float32(cond.noise_scale)
        state = init(jax.random.PRNGKey(self.cfg.eval.seed), plan, cond.eval_assignment(), scale)
        steps = self.cfg.eval.steps
        pieces = {k: [] for k in STREAM_FIELDS}
        done_steps = 0
        while done_steps < steps:
            state, rec = chunk(self.params, state, plan, scale)
            host = jax.device_get(rec)  # [chunk, N] per field: one transfer per chunk
            for k in STREAM_FIELDS + tuple(f for f in OPTIONAL_FIELDS if f in host):
                pieces.setdefault(k, []).append(np.asarray(host[k]))
            done_steps += self.chunk_steps
        return {k: np.concatenate(v, axis=0)[:steps] for k, v in pieces.items()}
