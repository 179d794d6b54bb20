"""Failure forensics of one checkpoint on chosen cells (docs/evaluation.md "Probing failures").

The evaluation grid says *how often* a policy fails; a probe says *how*. It rolls a few dozen envs
of one checkpoint, pinned to chosen terrain types, levels and one command (as the grid pins them:
resets return to the same cell), under one or more *variants* of the acting policy, and classifies
every failure (illegal base contact) from the last seconds before it:

- ``tumble``: the base tilted past ``TILT_DEG`` while the robot still made progress — a fall;
- ``stall``: over the last ``WINDOW_S`` the base covered less than ``STALL_FRACTION`` of the
  commanded distance — stuck, typically before a riser or a box, until a leg or the base hits it;
- ``slip``: a foot in contact slid faster than ``SLIP_SPEED`` m/s in the last 0.5 s;
- ``other``: none of these.

A variant perturbs what the policy acts on or what it does, never the task: ``obs=K`` observation
noise at K × the nominal ranges (the grid's clean condition is ``obs=0``, its noise condition
``obs=2``), ``act=K`` Gaussian action noise of K × the policy's own σ (``act=1``: the stochastic
policy PPO optimized), ``last=W`` uniform jitter of half-width W on the last-action input only.
Terms combine with ``+``: ``obs=0+act=1``.

    python -m jax_pipeline.evaluation.probe RUN_OR_MODEL_DIR --types pyramid_stairs,boxes \\
        --levels 6-9 --command 0.5,0,0 --envs 48 --seconds 20 --variants obs=0,obs=2,act=1,last=0.1 \\
        [--set env.solver_iterations=6 ...] [--json OUT.json]

Runs on the CPU in about a minute a variant at 48 envs × 20 s (2-core VM).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jax_pipeline import config as config_lib
from jax_pipeline.env import robot
from jax_pipeline.env.types import EvalAssignment
from jax_pipeline.evaluation.rollout import eval_env_config, load_params, training_env
from jax_pipeline.learner import networks as nets

TILT_DEG = 45.0
WINDOW_S = 2.0
STALL_FRACTION = 0.25
SLIP_SPEED = 0.3
LAST_ACTION = slice(36, 48)  # the policy observation's last-action term (observations.policy_terms)
CHUNK = 50


@dataclass(frozen=True)
class Variant:
    obs: float = 0.0
    act: float = 0.0
    last: float = 0.0
    term: str = ""  # one policy-observation term (observations.POLICY_TERMS) ...
    term_scale: float = 0.0  # ... with its nominal noise × this, on top of `obs`

    @classmethod
    def parse(cls, text: str) -> "Variant":
        v = cls()
        from jax_pipeline.env.observations import POLICY_TERMS

        for term in text.split("+"):
            name, _, value = term.partition("=")
            if name in ("obs", "act", "last") and value:
                v = replace(v, **{name: float(value)})
            elif name in {n for n, _, w in POLICY_TERMS if w > 0} and value:
                v = replace(v, term=name, term_scale=float(value))
            else:
                raise ValueError(f"variant term {term!r}: expected obs=K, act=K, last=W or TERM=K for a "
                                 f"noisy policy-observation term ({', '.join(n for n, _, w in POLICY_TERMS if w)})")
        return v

    def label(self) -> str:
        parts = [f"{k}={getattr(self, k):g}" for k in ("obs", "act", "last") if getattr(self, k) or k == "obs"]
        return "+".join(parts + ([f"{self.term}={self.term_scale:g}"] if self.term else []))


def _levels(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def assignment(cfg: config_lib.Config, types: list[str], levels: list[int],
               num_envs: int) -> tuple[np.ndarray, np.ndarray]:
    """(level i32[N], column i32[N]): envs cycle over every (column of the chosen types, level)."""
    from jax_pipeline.env.terrain import TERRAIN_TYPES, column_types

    kinds = column_types(cfg.env.terrain)
    unknown = [t for t in types if t not in TERRAIN_TYPES]
    if unknown:
        raise ValueError(f"unknown terrain type(s) {unknown}; known: {', '.join(TERRAIN_TYPES)}")
    cols = [c for c in range(len(kinds)) if TERRAIN_TYPES[kinds[c]] in types]
    bad = [lv for lv in levels if not 0 <= lv < cfg.env.terrain.num_levels]
    if bad:
        raise ValueError(f"levels {bad} outside 0..{cfg.env.terrain.num_levels - 1}")
    cells = [(lv, c) for lv in levels for c in cols]
    idx = np.arange(num_envs) % len(cells)
    return (np.array([cells[i][0] for i in idx], np.int32), np.array([cells[i][1] for i in idx], np.int32))


def make_chunk(env, params, variant: Variant, plan):
    """Jitted ((state, previous mean action), key) → (the same, per-step records [CHUNK, N])."""
    ec = env.cfg.env
    foot_ids = jnp.asarray(env._foot_ids)

    def body(carry, key):
        state, prev_mean = carry
        k_last, k_act = jax.random.split(key)
        obs = state.obs
        if variant.last:
            obs = obs.at[:, LAST_ACTION].add(
                jax.random.uniform(k_last, obs[:, LAST_ACTION].shape, minval=-1.0, maxval=1.0) * variant.last)
        if variant.term:
            lo, hi, width = _term_slice(variant.term)
            obs = obs.at[:, lo:hi].add(jax.random.uniform(jax.random.fold_in(k_last, 1), (obs.shape[0], hi - lo),
                                                          minval=-1.0, maxval=1.0) * width * variant.term_scale)
        mean, log_std = nets.policy_from_params(params["policy"]).apply(params["policy"], obs)
        action = mean + variant.act * jnp.exp(log_std) * jax.random.normal(k_act, mean.shape)
        d = state.data
        q, qd = d.qpos[:, 7:], d.qvel[:, 6:]
        target = env._default + ec.action_scale * action
        pd = ec.kp * (target - q) - ec.kd * qd
        saturated = jnp.abs(robot.actuator_torques(ec, target, q, qd) - pd) > 1.0
        rec = {
            "pos": d.qpos[:, :3], "quat": d.qpos[:, 3:7], "feet": d.xpos[:, foot_ids],
            "flags": state.contact_flags, "saturated": jnp.mean(saturated, -1),
            "level": state.context.level, "type": state.context.terrain_type,
            # How fast the policy's mean moves (rad of joint target a step): chatter of the controller.
            "mean_rate": jnp.mean(jnp.abs(mean - prev_mean), -1) * ec.action_scale,
        }
        state, out = env.step(state, action, plan, noise_scale=jnp.float32(variant.obs))
        rec.update(terminated=out.terminated, truncated=out.truncated)
        done = (out.terminated | out.truncated)[:, None]
        return (state, jnp.where(done, 0.0, mean)), rec

    return jax.jit(lambda carry, k: jax.lax.scan(body, carry, jax.random.split(k, CHUNK)))


def _term_slice(name: str) -> tuple[int, int, float]:
    from jax_pipeline.env.observations import POLICY_TERMS

    lo = 0
    for n, size, width in POLICY_TERMS:
        if n == name:
            return lo, lo + size, width
        lo += size
    raise ValueError(name)


def _gravity_z(quat: np.ndarray) -> np.ndarray:
    """z of gravity in the base frame (−1 upright) for quaternions (w, x, y, z) [..., 4]."""
    w, x, y, z = (quat[..., i] for i in range(4))
    return -(1.0 - 2.0 * (x * x + y * y))


def classify(rec: dict, env_i: int, start: int, end: int, dt: float, cmd_speed: float) -> dict:
    """The record of the failure of env ``env_i`` at step ``end`` (its episode began at ``start``)."""
    win = max(start, end - int(WINDOW_S / dt))
    pos = rec["pos"][win:end + 1, env_i]
    gz = _gravity_z(rec["quat"][start:end + 1, env_i])
    tilt_deg = np.degrees(np.arccos(np.clip(-gz, -1.0, 1.0)))
    progress = float(np.linalg.norm(pos[-1, :2] - pos[0, :2]))
    wanted = cmd_speed * (end - win + 1) * dt
    feet = rec["feet"][max(start, end - int(0.5 / dt)):end + 1, env_i]  # [t, 4, 3]
    foot_flags = rec["flags"][max(start, end - int(0.5 / dt)):end + 1, env_i, :4]
    slip = 0.0
    if len(feet) > 1:
        speed = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1) / dt  # [t-1, 4]
        in_contact = (foot_flags[1:] > 0) & (foot_flags[:-1] > 0)
        slip = float(np.max(np.where(in_contact, speed, 0.0)))
    tilted = np.nonzero(tilt_deg > TILT_DEG)[0]
    first_tilt = int(tilted[0]) if len(tilted) else None
    if wanted > 0 and progress < STALL_FRACTION * wanted:
        kind = "stall"
    elif first_tilt is not None:
        kind = "tumble"
    elif slip > SLIP_SPEED:
        kind = "slip"
    else:
        kind = "other"
    last_s = rec["flags"][max(start, end - int(1.0 / dt)):end + 1, env_i]
    legs = ("LF", "RF", "LH", "RH")
    touched = [f"{legs[i % 4]}_{'THIGH' if i < 8 else 'SHANK'}" for i in range(4, 12) if np.any(last_s[:, i] > 0)]
    return {
        "env": env_i, "type": int(rec["type"][end, env_i]), "level": int(rec["level"][end, env_i]),
        "t_s": round((end - start + 1) * dt, 2), "kind": kind, "progress_m_last_2s": round(progress, 3),
        "commanded_m_last_2s": round(wanted, 3), "max_tilt_deg": round(float(tilt_deg.max()), 1),
        "max_foot_slip_m_s": round(slip, 3), "dz_m": round(float(rec["pos"][end, env_i, 2] - rec["pos"][start, env_i, 2]), 3),
        "touched_last_1s": touched,
        "saturated_last_2s": round(float(np.mean(rec["saturated"][win:end + 1, env_i])), 3),
    }


def probe(run_dir: str | Path, types: list[str], levels: list[int], command: tuple[float, float, float],
          num_envs: int, seconds: float, variants: list[Variant], overrides: dict | None = None,
          seed: int = 42, log=print) -> dict:
    run_dir = Path(run_dir)
    cfg = config_lib.from_run_toml(run_dir / "config.resolved.toml")
    ckpts = sorted((run_dir / "checkpoints").glob("iter_*"))
    if not ckpts:
        raise FileNotFoundError(f"{run_dir}/checkpoints holds no iter_* checkpoint")
    params = load_params(cfg, training_env(cfg), ckpts[-1] / "python")
    for dotted, value in (overrides or {}).items():  # solver keys etc.: applied to the probe env only
        cfg = config_lib.from_dict(_set(config_lib.to_dict(cfg), dotted, value))
    cfg = replace(cfg, eval=replace(cfg.eval, num_envs=num_envs))
    from jax_pipeline.env import RoughTerrainEnv
    from jax_pipeline.env.terrain import TERRAIN_TYPES, column_types

    env = RoughTerrainEnv(eval_env_config(cfg))
    level, column = assignment(cfg, types, levels, num_envs)
    pin = EvalAssignment(level=jnp.asarray(level), terrain_type=jnp.asarray(column),
                         command=jnp.tile(jnp.asarray(command, jnp.float32), (num_envs, 1)))
    from jax_pipeline.env.types import uniform_plan

    plan = uniform_plan(env.dims)
    dt = env.control_dt
    steps = int(math.ceil(seconds / dt / CHUNK)) * CHUNK
    kinds = column_types(cfg.env.terrain)
    out = {"run": str(run_dir), "checkpoint": ckpts[-1].name, "types": types, "levels": levels,
           "command": list(command), "envs": num_envs, "seconds": steps * dt,
           "solver": [cfg.env.solver_iterations, cfg.env.ls_iterations], "variants": []}
    for v in variants:
        t0 = time.perf_counter()
        chunk = make_chunk(env, params, v, plan)
        state = jax.jit(env.init)(jax.random.PRNGKey(seed), plan, pin, jnp.float32(v.obs))
        state = (state, jnp.zeros((num_envs, env.action_size)))
        key = jax.random.PRNGKey(seed + 1)
        pieces = []
        for i in range(steps // CHUNK):
            state, rec = chunk(state, jax.random.fold_in(key, i))
            pieces.append(jax.device_get(rec))
        rec = {k: np.concatenate([p[k] for p in pieces]) for k in pieces[0]}
        failures, episodes = [], 0
        for e in range(num_envs):
            start = 0
            for t in np.nonzero(rec["terminated"][:, e] | rec["truncated"][:, e])[0]:
                episodes += 1
                if rec["terminated"][t, e]:
                    f = classify(rec, e, start, int(t), dt, float(np.linalg.norm(command[:2])))
                    f["type"] = TERRAIN_TYPES[kinds[f["type"]]]
                    failures.append(f)
                start = int(t) + 1
        counts = {k: sum(f["kind"] == k for f in failures) for k in ("stall", "tumble", "slip", "other")}
        # Ground speed over every step that did not end an episode (a reset jumps the base).
        moved = np.linalg.norm(np.diff(rec["pos"][..., :2], axis=0), axis=-1) / dt  # [S-1, N]
        ended = (rec["terminated"] | rec["truncated"])[:-1]
        row = {"variant": v.label(), "episodes_ended": episodes, "failures": len(failures), **counts,
               "mean_t_s": round(float(np.mean([f["t_s"] for f in failures])), 2) if failures else None,
               "saturated_all": round(float(np.mean(rec["saturated"])), 4),
               "mean_speed_m_s": round(float(np.mean(moved[~ended])), 3),
               "mean_rate_rad": round(float(np.mean(rec["mean_rate"][1:][~ended])), 4),
               "seconds": round(time.perf_counter() - t0, 1), "failure_records": failures}
        out["variants"].append(row)
        log(f"{v.label():<22} failures {len(failures):3d}  stall {counts['stall']:3d}  tumble {counts['tumble']:3d}  "
            f"slip {counts['slip']:3d}  other {counts['other']:3d}  speed {row['mean_speed_m_s']:.2f} m/s  "
            f"mean rate {row['mean_rate_rad']:.4f} rad/step  "
            f"({row['seconds']} s)")
    return out


def _set(data: dict, dotted: str, value) -> dict:
    node = data
    *parents, leaf = dotted.split(".")
    for p in parents:
        node = node[p]
    if leaf not in node:
        raise KeyError(f"--set {dotted}: no such key")
    node[leaf] = value
    return data


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m jax_pipeline.evaluation.probe", description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir")
    ap.add_argument("--types", default="pyramid_stairs,pyramid_stairs_inv,boxes")
    ap.add_argument("--levels", default="6-9", help="a level or a range, 0-based grid rows: 6-9")
    ap.add_argument("--command", default="0.5,0,0")
    ap.add_argument("--envs", type=int, default=48)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--variants", default="obs=0,obs=2,act=1,last=0.1")
    ap.add_argument("--seed", type=int, default=42)
    ap.add_argument("--json", help="write every failure record here")
    ap.epilog = "--set KEY=VALUE (repeatable): an env key of the probe's env, e.g. env.solver_iterations=6"
    try:  # --set KEY=VALUE, read as psc reads it
        argv, overrides = config_lib.split_set_args(sys.argv[1:] if argv is None else argv)
    except config_lib.ConfigError as err:
        ap.error(str(err))
    a = ap.parse_args(argv)
    command = tuple(float(x) for x in a.command.split(","))
    if len(command) != 3:
        ap.error("--command takes vx,vy,wz")
    try:
        res = probe(a.run_dir, a.types.split(","), _levels(a.levels), command, a.envs, a.seconds,
                    [Variant.parse(v) for v in a.variants.split(",")], overrides, a.seed)
    except (ValueError, KeyError, FileNotFoundError) as err:
        print(f"probe: {err}", file=sys.stderr)
        return 2
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
