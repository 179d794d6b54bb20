"""``psc play``: roll a checkpoint's policy out deterministically, write the trajectory, render a video.

The policy is the teacher's (Gaussian mean) or, for a distilled student's run, the student acting
as on the robot (its own observation, GRU hidden state carried and zeroed at episode starts;
:mod:`.rollout`).

:func:`play` pins K envs to one terrain cell and one command, rolls ``seconds`` of control steps
out (:mod:`.rollout`) and writes a trajectory ``.npz`` (format below) and, when asked, an MP4 of
env 0 (:mod:`.render`). Both files are written under temporary names beside their targets and
renamed into place once both are complete; existing files are replaced only with ``overwrite``.

Trajectory file (``numpy.load``), S steps, K envs; per step t the state the step reached (after a
respawn where ``terminated``):
``time f32[S]``, ``qpos f32[S,K,19]``, ``qvel f32[S,K,18]``, ``qpos0``/``qvel0`` (the initial
state), ``actions f32[S,K,12]`` (policy output), ``joint_pos_targets f32[S,K,12]``,
``command f32[S,K,3]``, ``base_lin_vel f32[S,K,3]`` (base frame), ``contacts bool[S,K,12]``
(columns ``contact_names``), ``safety_cost``, ``cost_ori``, ``cost_dist``, ``cost_und`` ``f32[S,K]``,
``terminated``, ``collision`` (base contact), ``contact`` (thigh/shank) ``bool[S,K]``,
``joint_names``, ``contact_names`` and ``meta`` (JSON text: cell, command, checkpoint, seed, dt).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from jax_pipeline import config as config_lib
from jax_pipeline.env import robot

MAX_SECONDS = 3600.0
MAX_ENVS = 4096


def load_policy_params(cfg: config_lib.Config, checkpoint_dir: str | Path) -> tuple[Path, dict]:
    """(state dir, the policy's variables) of a checkpoint (``RUN_DIR/checkpoints/iter_NNNNNN``,
    full or parameters-only), checked against the structure ``cfg`` builds: the teacher's policy,
    or for a distilled student (``cfg.distill``) the student's variables."""
    from jax_pipeline.evaluation import protocol
    from jax_pipeline.evaluation import rollout as eval_rollout

    state_dir, _ = protocol.resolve_checkpoint(checkpoint_dir)
    params = eval_rollout.load_params(cfg, eval_rollout.training_env(cfg), state_dir)
    return state_dir, params["student" if cfg.distill is not None else "policy"]


def resolve_terrain_type(terrain, value: Any) -> int:
    """A terrain-type column from an index or a type name (the first column of that type)."""
    from jax_pipeline.env.terrain import TERRAIN_TYPES

    columns = [TERRAIN_TYPES[int(k)] for k in terrain.tile_type]
    if value is None:
        return 0
    if isinstance(value, str) and not value.lstrip("-").isdigit():
        if value not in columns:
            raise config_lib.ConfigError(
                f"--terrain-type {value!r}: this terrain's columns are "
                + ", ".join(f"{i} {n}" for i, n in enumerate(columns)))
        return columns.index(value)
    tau = int(value)
    if not 0 <= tau < len(columns):
        raise config_lib.ConfigError(f"--terrain-type {tau}: the terrain has types 0..{len(columns) - 1}")
    return tau


def _check_target(path: Path, overwrite: bool, what: str) -> None:
    if path.exists() and not overwrite:
        raise config_lib.ConfigError(f"{what} {path} already exists; pass --overwrite to replace it")
    if not path.parent.is_dir():
        raise config_lib.ConfigError(f"{what} {path}: directory {path.parent} does not exist")


def play(cfg: config_lib.Config, checkpoint_dir: str | Path, options: dict[str, Any]) -> dict[str, Any]:
    """Roll out, write the trajectory (and video); returns a summary. ``options``: trajectory
    (path), video (path or None), terrain_type (index, name or None), level, command [3],
    seconds, envs, overwrite, label (text for the overlay), width, height."""
    from jax_pipeline.play import render, rollout

    seconds = float(options.get("seconds", 10.0))
    envs = int(options.get("envs", 1))
    command = [float(c) for c in options.get("command") or (1.0, 0.0, 0.0)]
    if not (0 < seconds <= MAX_SECONDS) or not math.isfinite(seconds):
        raise config_lib.ConfigError(f"--seconds must lie in (0, {MAX_SECONDS:g}], got {seconds}")
    if not 1 <= envs <= MAX_ENVS:
        raise config_lib.ConfigError(f"--envs must lie in [1, {MAX_ENVS}], got {envs}")
    if len(command) != 3 or not all(math.isfinite(c) for c in command):
        raise config_lib.ConfigError(f"--command needs three finite numbers vx,vy,wz, got {command}")
    overwrite = bool(options.get("overwrite", False))
    traj_path = Path(options["trajectory"])
    video_path = Path(options["video"]) if options.get("video") else None
    _check_target(traj_path, overwrite, "trajectory")
    if video_path is not None:
        _check_target(video_path, overwrite, "video")
        gl = render.check_gl()  # before anything runs: no backend, one message

    prog = rollout.program(cfg, envs)
    terrain = prog.env.terrain
    tau = resolve_terrain_type(terrain, options.get("terrain_type"))
    level = int(options.get("level") or 0)
    if not 0 <= level < terrain.num_levels:
        raise config_lib.ConfigError(f"--level {level}: the terrain has levels 0..{terrain.num_levels - 1}")
    _, params = load_policy_params(cfg, checkpoint_dir)
    dt = float(prog.env.control_dt)
    steps = max(1, int(round(seconds / dt)))
    seed = int(options.get("seed", cfg.eval.seed))
    traj = rollout.rollout(prog, params, rollout.pinned(envs, tau, level, command), steps, seed)
    traj["time"] = (np.arange(1, steps + 1) * dt).astype(np.float32)
    traj["base_lin_vel"] = rollout.base_frame_velocity(traj["qpos"], traj["qvel"])
    traj["joint_pos_targets"] = (robot.DEFAULT_JOINT_POS
                                 + cfg.env.action_scale * traj["actions"]).astype(np.float32)
    cell = render.terrain_cell_info(terrain, tau, level)
    info = {**cell, "policy": "student" if cfg.distill is not None else "teacher",
            "command": command, "seconds": steps * dt, "steps": steps, "envs": envs,
            "control_dt": dt, "seed": seed, "label": str(options.get("label", "")),
            "noise_scale": float(prog.env.cfg.env.noise_scale)}
    # Observations are in the export's verification, not in the trajectory file.
    traj.pop("obs")
    traj.pop("first")
    arrays = {**traj, "joint_names": np.asarray(robot.JOINT_NAMES),
              "contact_names": np.asarray(rollout.CONTACT_NAMES), "meta": np.asarray(json.dumps(info))}

    pid = os.getpid()
    tmp_traj = traj_path.with_name(f".{traj_path.name}.tmp-{pid}")
    tmp_video = video_path.with_name(f".{video_path.name}.tmp-{pid}") if video_path else None
    summary: dict[str, Any] = {**info, "trajectory": str(traj_path)}
    try:
        with open(tmp_traj, "wb") as f:
            np.savez_compressed(f, **arrays)
        if video_path is not None:
            summary["video"] = {"path": str(video_path), "gl": gl,
                                **render.write_video(tmp_video, cfg, terrain, traj, info,
                                                     width=int(options.get("width", 640)),
                                                     height=int(options.get("height", 360)))}
        os.replace(tmp_traj, traj_path)
        if video_path is not None:
            os.replace(tmp_video, video_path)
    finally:
        for tmp in (tmp_traj, tmp_video):
            if tmp is not None and tmp.exists():
                tmp.unlink()
    falls = int(traj["terminated"][:, :].sum())
    summary.update({
        "falls": falls,
        "mean_speed": float(np.linalg.norm(traj["base_lin_vel"][..., :2], axis=-1).mean()),
        "mean_safety_cost": float(traj["safety_cost"].mean()),
        "distance_env0": float(np.linalg.norm(traj["qpos"][-1, 0, :2] - traj["qpos0"][0, :2])),
    })
    return summary
