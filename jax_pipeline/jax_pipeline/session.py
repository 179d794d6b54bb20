"""What every device session shares: the `spec` / `step(plan)` / `save` / `restore` contract.

`api.Session` (a training run) and `distill.session.DistillSession` (a student run) differ only in
the program they build and the iteration they call; the plan validation (`plan_arrays`), the
spec, the host side of a step (one device→host copy, episode dtypes, the appended timing
metrics) and the checkpoint calls are this module's `DeviceSession`. It imports neither of the
two sessions, so `api` → `distill.session` → `session` has no cycle.
"""

from __future__ import annotations

import functools
import json
import time
from typing import Any, Callable

import jax
import numpy as np

from jax_pipeline import config as config_lib
from jax_pipeline import profiling
from jax_pipeline.env.types import PlanArrays, uniform_plan
from jax_pipeline.learner import checkpoint
from jax_pipeline.learner import episodes as episodes_lib
from jax_pipeline.learner.state import strip_weak_types

API_VERSION: int = 1

# dtype of every episode field on the host side: the registry's (learner/episode_fields.json,
# docs/architecture.md "Episode fields").
EPISODE_DTYPES = episodes_lib.HOST_DTYPES

PLAN_KEYS = ("ctx_probs", "evt_payload", "evt_probs", "evt_replay_prob")


def make_env(cfg: config_lib.Config):
    """The real env of `cfg` (imported late: the MJX import is slow)."""
    from jax_pipeline.env import RoughTerrainEnv

    return RoughTerrainEnv(cfg)


def cached_programs(build: Callable[[config_lib.Config, Any], Any]):
    """An LRU cache of `build(cfg, env)` keyed on (the config without its seed, env object):
    sessions of one config in one process share the env and the compiled iteration (neither holds
    run state), so e.g. a restore into a fresh session does not compile again. `env` None builds
    the real RoughTerrainEnv."""

    @functools.lru_cache(maxsize=4)
    def program_for(canonical_config_json: str, env: Any = None):
        cfg = config_lib.from_json(canonical_config_json)
        return build(cfg, make_env(cfg) if env is None else env)

    def get(cfg: config_lib.Config, env: Any = None):
        structure = {**config_lib.to_dict(cfg), "seed": 0}
        return program_for(json.dumps(structure, sort_keys=True), env)

    return get


def jit_iteration(iteration):
    """`jax.jit` of an iteration whose first argument is the state: donated where the backend
    implements donation (XLA then updates the state in place; CPU does not)."""
    donate = () if jax.default_backend() == "cpu" else (0,)
    return jax.jit(iteration, donate_argnums=donate)


def jit_rebuild(env):
    """The env's `rebuild` (recompute what a compact checkpoint left out), or the identity."""
    return jax.jit(env.rebuild) if hasattr(env, "rebuild") else (lambda state: state)


class DeviceSession:
    """One run's device-resident state behind the Python API contract (docs/architecture.md).

    A subclass builds its program (with `.env`, `.init`, `.iteration`, `.rebuild`), then calls
    `_attach`, and implements `_iterate(state, plan_arrays) -> (state, out)`; `out` has
    `metrics`, `episodes`, `episode_count`, `occupancy` and `resets`.
    """

    cfg: config_lib.Config
    env: Any
    dims: tuple
    metric_names: tuple
    capacity: int
    steps_per_iteration: int
    # Written into every checkpoint's metadata next to api_version/iteration/num_envs/seed.
    checkpoint_extra: dict = {}

    def _attach(self, cfg: config_lib.Config, program: Any, metric_names, steps_per_env: int) -> None:
        self.cfg = cfg
        self._program = program
        self.env = program.env
        self.dims = tuple(int(d) for d in self.env.dims)
        if self.dims[4] != cfg.curriculum.event_buffer_size:
            raise config_lib.ConfigError(
                f"the env's replay-slot count R = {self.dims[4]} differs from "
                f"curriculum.event_buffer_size = {cfg.curriculum.event_buffer_size}"
            )
        self.metric_names = metric_names
        self.capacity = episodes_lib.episode_capacity(self.env.num_envs, steps_per_env)
        self.steps_per_iteration = self.env.num_envs * steps_per_env
        self._profiler = profiling.IterationProfiler()  # PSC_PROFILE_DIR (docs/gpu.md)

    def _init_state(self, *args) -> None:
        """The initial state from `program.init(*args, uniform plan, PRNGKey(seed))`."""
        self._state = strip_weak_types(
            self._program.init(*args, uniform_plan(self.dims), jax.random.PRNGKey(self.cfg.seed))
        )

    def _iterate(self, state, plan_arrays: PlanArrays):
        raise NotImplementedError

    # --- the contract ----------------------------------------------------------------------------

    def spec(self) -> dict:
        t, l, b, e, r, p = self.dims
        return {
            "api_version": API_VERSION,
            "metric_names": list(self.metric_names),
            "dims": {"t": t, "l": l, "b": b, "e": e, "r": r, "p": p},
            "events": [
                {"name": n, "payload_size": int(s)}
                for n, s in zip(self.env.event_names, self.env.payload_sizes)
            ],
            "num_envs": int(self.env.num_envs),
            "steps_per_iteration": int(self.steps_per_iteration),
        }

    def step(self, plan: dict[str, np.ndarray]) -> dict:
        """One iteration under `plan`; blocks once, copies once to the host. `python_seconds`: the
        host wall time of this call (jitted iteration + device→host copy)."""
        self._profiler.before()
        start = time.perf_counter()
        plan_arrays = self.plan_arrays(plan)
        self._state, out = self._iterate(self._state, plan_arrays)
        host = jax.device_get(out)  # the one synchronization and device→host copy
        n = min(int(host.episode_count), self.capacity)
        episodes = {
            k: np.asarray(v[:n], dtype=EPISODE_DTYPES[k]) for k, v in host.episodes.items()
        }
        seconds = time.perf_counter() - start
        self._profiler.after()  # (writing the trace is not the iteration's time)
        return {
            "metrics": np.asarray(host.metrics, np.float32),
            "episodes": episodes,
            "occupancy": np.asarray(host.occupancy, np.float32),
            "resets": np.asarray(host.resets, np.int32),
            "python_seconds": seconds,
        }

    def save(self, path: str) -> None:
        """Write the full state into the existing, empty directory `path`."""
        checkpoint.save_state(
            self._state,
            path,
            extra={
                "api_version": API_VERSION,
                "iteration": int(self._state.iteration),
                "num_envs": int(self.env.num_envs),
                "seed": self.cfg.seed,
                **self.checkpoint_extra,
            },
            drop=self._compact_drop() if self.cfg.run.compact_checkpoints else None,
        )

    def _compact_drop(self):
        """Predicate on state paths: the env leaves its `checkpoint_drop` can recompute."""
        env_drop = getattr(self.env, "checkpoint_drop", None)
        if env_drop is None:
            return None  # an env without the hook is saved whole
        prefix = ".env_state"
        return lambda path: path.startswith(prefix) and env_drop(path[len(prefix):])

    def restore(self, path: str) -> None:
        """Inverse of `save`; the run then continues bitwise identically (on CPU).

        From a compact checkpoint (`run.compact_checkpoints`) the env recomputes what was left out
        (`env.rebuild`); only the noise of the first policy observation after the restore is drawn
        afresh, so the run continues from the same state but not bitwise (docs/runs.md)."""
        restored = checkpoint.restore_state(self._state, path)
        if checkpoint.is_compact(path):
            restored = restored.replace(env_state=self._program.rebuild(restored.env_state))
        self._state = restored

    # --- helpers -------------------------------------------------------------------------------

    @property
    def state(self):
        """The device-resident state (read-only use: evaluation, tests)."""
        return self._state

    def plan_arrays(self, plan: dict[str, np.ndarray]) -> PlanArrays:
        """Validate the plan's keys, shapes and values against the dims and move it to the device.

        The event tables come either whole (``evt_payload``, ``evt_probs``) or, after a first whole
        plan, as ``evt_update`` = {"contexts": i32[n], "payload": f32[n, E, R, P], "probs":
        f32[n, E, R]}: the rows of the n flat contexts (τ·L + ℓ)·B + b that changed since the last
        plan, written into the tables already on the device (n = 0: unchanged). The Rust run loop
        sends updates — the whole tables are 6 MB at paper dims (docs/architecture.md)."""
        if not isinstance(plan, dict):
            raise TypeError(f"plan must be a dict of numpy arrays, got {type(plan).__name__}")
        update = plan.get("evt_update")
        required = PLAN_KEYS if update is None else ("ctx_probs", "evt_replay_prob")
        allowed = set(required) | ({"evt_update"} if update is not None else set())
        missing = [k for k in required if k not in plan]
        unknown = sorted(set(plan) - allowed)
        if missing or unknown:
            raise ValueError(
                f"plan: missing keys {missing}, unknown keys {unknown}; expected {list(PLAN_KEYS)} "
                "(or ctx_probs, evt_replay_prob and evt_update)"
            )
        t, l, b, e, r, p = self.dims
        shapes = {
            "ctx_probs": ((t, l, b), "[T, L, B]"),
            "evt_payload": ((t, l, b, e, r, p), "[T, L, B, E, R, P]"),
            "evt_probs": ((t, l, b, e, r), "[T, L, B, E, R]"),
            "evt_replay_prob": ((), "[] (a scalar)"),
        }
        arrays = {key: _checked_plan_array(key, plan[key], shape, named, self.dims)
                  for key, (shape, named) in shapes.items() if key in plan}
        if arrays["evt_replay_prob"] > 1.0:
            raise ValueError(f"plan['evt_replay_prob'] = {float(arrays['evt_replay_prob'])} exceeds 1")
        moved = jax.device_put(arrays)
        if update is not None:
            last = getattr(self, "_last_plan", None)
            if last is None:
                raise ValueError("plan['evt_update'] needs an earlier plan with whole evt_payload/evt_probs")
            moved["evt_payload"], moved["evt_probs"] = _apply_event_update(
                last.evt_payload, last.evt_probs, update, self.dims)
        self._last_plan = PlanArrays(**moved)
        return self._last_plan


def _checked_plan_array(key, value, shape, named, dims) -> np.ndarray:
    """One plan array as float32 of `shape`, finite, non-negative unless it is a payload."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"plan['{key}'] has dtype {arr.dtype}; expected float32")
    if arr.shape != shape:
        t, l, b, e, r, p = dims
        raise ValueError(
            f"plan['{key}'] has shape {arr.shape}; expected {named} = {shape} "
            f"(dims t={t} l={l} b={b} e={e} r={r} p={p} from spec())"
        )
    arr = arr.astype(np.float32, copy=False)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"plan['{key}'] contains NaN or Inf")
    if "payload" not in key and np.any(arr < 0.0):
        raise ValueError(f"plan['{key}'] contains negative probabilities")
    return arr


@jax.jit
def _scatter_rows(payload, probs, contexts, payload_rows, probs_rows):
    c = payload.shape[0] * payload.shape[1] * payload.shape[2]
    flat_payload = payload.reshape((c,) + payload.shape[3:]).at[contexts].set(payload_rows)
    flat_probs = probs.reshape((c,) + probs.shape[3:]).at[contexts].set(probs_rows)
    return flat_payload.reshape(payload.shape), flat_probs.reshape(probs.shape)


def _apply_event_update(payload, probs, update, dims):
    """`plan['evt_update']` written into the device tables of the previous plan (see plan_arrays)."""
    t, l, b, e, r, p = dims
    if not isinstance(update, dict) or set(update) != {"contexts", "payload", "probs"}:
        raise ValueError("plan['evt_update'] must be a dict with keys contexts, payload, probs")
    contexts = np.asarray(update["contexts"])
    n = contexts.shape[0] if contexts.ndim == 1 else -1
    if contexts.dtype.kind not in "iu" or n < 0:
        raise ValueError(f"plan['evt_update']['contexts'] must be a 1-D integer array, got {contexts.dtype}{list(contexts.shape)}")
    if n and (contexts.min() < 0 or contexts.max() >= t * l * b or len(np.unique(contexts)) != n):
        raise ValueError(f"plan['evt_update']['contexts'] must be distinct flat contexts in [0, {t * l * b})")
    rows = _checked_plan_array("evt_update.payload", update["payload"], (n, e, r, p), "[n, E, R, P]", dims)
    row_probs = _checked_plan_array("evt_update.probs", update["probs"], (n, e, r), "[n, E, R]", dims)
    if n == 0:
        return payload, probs
    # Pad n to a power of two (at most log2(T·L·B) compiled shapes) by repeating the first row:
    # the repeated index writes the same values, so the result does not depend on the padding.
    pad = min(1 << (n - 1).bit_length(), t * l * b) - n
    if pad:
        contexts = np.concatenate([contexts, np.repeat(contexts[:1], pad)])
        rows = np.concatenate([rows, np.repeat(rows[:1], pad, axis=0)])
        row_probs = np.concatenate([row_probs, np.repeat(row_probs[:1], pad, axis=0)])
    return _scatter_rows(payload, probs, jax.numpy.asarray(contexts, jax.numpy.int32), rows, row_probs)
