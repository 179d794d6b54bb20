"""``psc export`` on the Python side: a checkpoint's teacher → a verified export directory.

The verification observations are real env states: :data:`VERIFY_ENVS` envs spread over the
terrain grid and ``eval.commands`` (``play.rollout.spread``), :data:`VERIFY_STEPS` control steps of
the deterministic policy from ``PRNGKey(eval.seed)`` — 1,600 observations, the same rollout program
``psc play`` uses.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from jax_pipeline import config as config_lib
from jax_pipeline.env import observations, robot
from jax_pipeline.export.bundle import write_export
from jax_pipeline.export.policies import TeacherMLP

VERIFY_ENVS = 16
VERIFY_STEPS = 100

# What each policy-observation term is (units, frame), for policy.json.
TERM_DOC = {
    "base_lin_vel": "base linear velocity in the base frame, m/s",
    "base_ang_vel": "base angular velocity in the base frame, rad/s",
    "projected_gravity": "unit gravity vector in the base frame",
    "velocity_command": "command (vx m/s, vy m/s, wz rad/s), base frame",
    "joint_pos": "joint positions minus default_joint_pos, rad, in joint_order",
    "joint_vel": "joint velocities, rad/s, in joint_order",
    "last_action": "the previous step's `actions` output (0 at an episode start)",
    "height_scan": "base z − terrain z − 0.5 m at 17 × 11 yaw-aligned points, clipped to [−1, 1]",
}


def interface_meta(cfg: config_lib.Config) -> dict[str, Any]:
    """The observation and action interface of the env's policy (policy.json)."""
    terms, offset = [], 0
    for name, size, noise in observations.POLICY_TERMS:
        terms.append({
            "name": name, "slice": [offset, offset + size], "size": size, "scale": 1.0,
            "noise": noise, "noise_trained": noise * cfg.env.noise_scale, "description": TERM_DOC.get(name, ""),
        })
        offset += size
    ec = cfg.env
    return {
        "observation": {
            "size": offset,
            "history_length": 1,
            "normalization": None,
            "note": "the network takes the raw concatenated terms (scale 1, no normalizer); `noise` "
                    "is Isaac Lab's uniform half-width at noise_scale 1, `noise_trained` what training "
                    "added (U(−w, w)); the height scan is re-clipped to [−1, 1] after noise",
            "terms": terms,
            "height_scan": {
                "points": [len(observations.SCAN_X), len(observations.SCAN_Y)],
                "x": [float(observations.SCAN_X[0]), float(observations.SCAN_X[-1])],
                "y": [float(observations.SCAN_Y[0]), float(observations.SCAN_Y[-1])],
                "spacing_m": 0.1,
                "order": "y-major, x fastest: index = iy * 17 + ix (base yaw frame, centred on the base)",
                "offset_m": observations.SCAN_OFFSET,
                "clip": [-1.0, 1.0],
            },
        },
        "action": {
            "size": len(robot.JOINT_NAMES),
            "scale": ec.action_scale,
            "offset": robot.DEFAULT_JOINT_POS.tolist(),
            "joint_pos_target": "offset + scale * actions (the ONNX output joint_pos_targets); no clipping",
        },
        "joint_order": list(robot.JOINT_NAMES),
        "default_joint_pos": dict(zip(robot.JOINT_NAMES, robot.DEFAULT_JOINT_POS.tolist())),
        "control": {
            "dt": ec.control_dt, "sim_dt": ec.sim_dt, "decimation": ec.decimation,
            "pd": {"kp": ec.kp, "kd": ec.kd, "effort_limit": ec.effort_limit,
                   "saturation_effort": ec.saturation_effort, "velocity_limit": ec.velocity_limit},
        },
    }


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def verification_observations(cfg: config_lib.Config, policy_params: dict) -> np.ndarray:
    """f32[VERIFY_STEPS, VERIFY_ENVS, O] policy observations of real env states."""
    from jax_pipeline.play import rollout

    prog = rollout.program(cfg, VERIFY_ENVS)
    t = cfg.env.terrain
    assignment = rollout.spread(VERIFY_ENVS, t.num_types, t.num_levels, cfg.eval.commands)
    return rollout.rollout(prog, policy_params, assignment, VERIFY_STEPS, cfg.eval.seed)["obs"]


def export_checkpoint(cfg: config_lib.Config, checkpoint_dir: str | Path, out_dir: str | Path,
                      provenance: dict[str, Any]) -> dict[str, Any]:
    """Export the teacher of ``checkpoint_dir`` (``RUN_DIR/checkpoints/iter_NNNNNN``) into the
    existing, empty ``out_dir``; returns policy.json's content."""
    from jax_pipeline.play import load_policy_params

    ckpt = Path(checkpoint_dir)
    state_dir, params = load_policy_params(cfg, ckpt)
    policy = TeacherMLP(params, cfg.env.action_scale, robot.DEFAULT_JOINT_POS)
    obs = verification_observations(cfg, params)
    hashes = {"checkpoint_state_sha256": _sha256(state_dir / "state.msgpack")}
    if (ckpt / "manifest.json").is_file():
        hashes["checkpoint_manifest_sha256"] = _sha256(ckpt / "manifest.json")
    meta = {
        **interface_meta(cfg),
        "provenance": {**provenance, **hashes},
        "verification_source": (
            f"{VERIFY_ENVS} envs × {VERIFY_STEPS} control steps of the deterministic policy in the "
            f"evaluation env (envs spread over the terrain grid and eval.commands, eval.seed "
            f"{cfg.eval.seed}, observation noise × {cfg.eval.clean_noise_scale})"),
    }
    return write_export(out_dir, policy, obs, meta)
