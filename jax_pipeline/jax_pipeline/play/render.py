"""Videos of recorded rollouts, rendered by MuJoCo's own renderer (``mujoco.Renderer``).

The GL backend is MuJoCo's choice from ``MUJOCO_GL`` at ``import mujoco`` (``osmesa`` for CPU
software rendering, ``egl`` on a GPU machine); ``psc play`` sets it before the interpreter starts.
:func:`check_gl` tries a tiny offscreen context first, so a machine without a working backend gets
one message naming what to install before any rollout runs.

The scene is the env's own MJCF (``robot.robot_xml``) with visuals added (sky, light, a checker
texture on the terrain, colours) and the heightfield cropped to the region the robot visits plus a
margin — the full paper-scale terrain (1201 × 2001 samples) takes ~1 s per frame in OSMesa, the crop
~0.1 s. The camera tracks the base (smoothed position, a front-side view following the smoothed
heading); a text overlay (Pillow) shows command, velocity, safety cost, terrain cell and time.
"""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from jax_pipeline import config as config_lib
from jax_pipeline.env import robot
from jax_pipeline.env.terrain import TERRAIN_TYPES, TYPE_PARAMETER, Terrain

CROP_MARGIN_M = 6.0
CAMERA_DISTANCE = 3.2
CAMERA_ELEVATION = -25.0
CAMERA_AZIMUTH_OFFSET = 120.0  # camera direction relative to the heading: a front-side 3/4 view
SMOOTHING = 0.08  # per-frame EMA weight of the camera's target position and heading


class RenderUnavailable(config_lib.ConfigError):
    """No GL backend MuJoCo can render with on this machine (a set-up problem, not a bug)."""


def install_hint() -> str:
    return ("on a CPU machine install OSMesa (Debian/Ubuntu: `apt-get install libosmesa6 "
            "libgl1-mesa-dri`) and set MUJOCO_GL=osmesa; on an NVIDIA GPU machine MUJOCO_GL=egl "
            "needs the driver's EGL library (libEGL_nvidia, or `apt-get install libegl1`)")


def check_gl() -> str:
    """The GL backend in use (``MUJOCO_GL``); raises :class:`RenderUnavailable` if MuJoCo cannot
    create an offscreen context with it."""
    gl = os.environ.get("MUJOCO_GL", "")
    try:
        import mujoco

        model = mujoco.MjModel.from_xml_string(
            '<mujoco><worldbody><geom type="sphere" size="0.1"/></worldbody></mujoco>')
        renderer = mujoco.Renderer(model, 16, 16)
        try:
            renderer.update_scene(mujoco.MjData(model))
            renderer.render()
        finally:
            renderer.close()
    except Exception as e:  # noqa: BLE001 - every backend fails differently (ImportError, RuntimeError, …)
        raise RenderUnavailable(
            f"MuJoCo cannot render here (MUJOCO_GL={gl or '<unset>'}: {type(e).__name__}: {e}); "
            f"{install_hint()}") from e
    return gl or "default"


def _crop(terrain: Terrain, xy: np.ndarray, margin: float) -> tuple[slice, slice]:
    """Sample ranges of the heightfield covering the points ``xy`` f32[K, 2] plus ``margin`` m."""
    h = terrain.scale
    nx, ny = terrain.heights.shape
    lo = np.floor((xy.min(0) - margin) / h).astype(int)
    hi = np.ceil((xy.max(0) + margin) / h).astype(int) + 1
    x0, y0 = max(0, lo[0]), max(0, lo[1])
    x1, y1 = min(nx, max(hi[0], x0 + 2)), min(ny, max(hi[1], y0 + 2))
    return slice(x0, x1), slice(y0, y1)


def scene_xml(cfg: config_lib.Config, terrain: Terrain, sx: slice, sy: slice, width: int,
              height: int) -> tuple[str, np.ndarray]:
    """(MJCF of the render scene, normalized hfield data) for the heightfield crop (sx, sy)."""
    heights = terrain.heights[sx, sy]
    nx, ny = heights.shape
    hmin, hmax = float(heights.min()), float(heights.max())
    zrange = max(hmax - hmin, 1e-3)
    rx, ry = (nx - 1) * terrain.scale / 2, (ny - 1) * terrain.scale / 2
    cx, cy = sx.start * terrain.scale + rx, sy.start * terrain.scale + ry
    xml = robot.robot_xml(cfg.env, hfield_nrow=ny, hfield_ncol=nx, hfield_size=(rx, ry, zrange, 1.0),
                          hfield_pos=(cx, cy, hmin))
    additions = {
        "<compiler": (
            f'<visual><global offwidth="{width}" offheight="{height}"/>'
            '<quality shadowsize="4096"/><headlight ambient="0.45 0.45 0.45" diffuse="0.45 0.45 0.45"/>'
            "</visual>\n  <compiler"),
        "<asset>": (
            '<asset>\n    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.9" '
            'rgb2="0.95 0.97 1" width="256" height="256"/>\n'
            '    <texture name="checker" type="2d" builtin="checker" rgb1="0.52 0.55 0.5" '
            'rgb2="0.68 0.7 0.64" width="256" height="256"/>\n'
            '    <material name="ground" texture="checker" texrepeat="1 1" texuniform="true" '
            'reflectance="0"/>'),
        'type="hfield" hfield="terrain"': 'type="hfield" hfield="terrain" material="ground"',
        "<worldbody>": ('<worldbody>\n    <light name="sun" directional="true" castshadow="true" '
                        'pos="0 0 20" dir="-0.4 -0.3 -1" diffuse="0.6 0.6 0.6"/>'),
    }
    for anchor, text in additions.items():
        if xml.count(anchor) != 1:
            raise RuntimeError(f"render scene: the env's MJCF has {xml.count(anchor)} × {anchor!r}")
        xml = xml.replace(anchor, text)
    data = ((heights - hmin) / zrange).T.ravel().astype(np.float32)
    return xml, data


def _overlay(frame: np.ndarray, lines: list[str], alert: bool) -> np.ndarray:
    from PIL import Image, ImageDraw, ImageFont

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img, "RGBA")
    size = max(11, frame.shape[0] // 28)
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType
        font = ImageFont.load_default()
    pad, step = 6, size + 4
    width = max(draw.textlength(line, font=font) for line in lines)
    draw.rectangle([0, 0, width + 2 * pad, len(lines) * step + 2 * pad],
                   fill=(120, 0, 0, 170) if alert else (0, 0, 0, 140))
    for i, line in enumerate(lines):
        draw.text((pad, pad + i * step), line, font=font, fill=(255, 255, 255, 255))
    return np.asarray(img)


def _frames(cfg: config_lib.Config, terrain: Terrain, traj: dict[str, np.ndarray], env: int,
            width: int, height: int, info: dict[str, Any]) -> Iterable[np.ndarray]:
    import mujoco

    from jax_pipeline.play.rollout import base_frame_velocity

    qpos = traj["qpos"][:, env].astype(np.float64)
    sx, sy = _crop(terrain, np.concatenate([traj["qpos0"][env:env + 1, :2], qpos[:, :2]]), CROP_MARGIN_M)
    xml, hdata = scene_xml(cfg, terrain, sx, sy, width, height)
    model = mujoco.MjModel.from_xml_string(xml)
    model.hfield_data[:] = hdata
    base_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base")
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == base_id:
            model.geom_rgba[g] = (0.93, 0.55, 0.12, 1.0)
        elif model.geom_bodyid[g] != 0:
            model.geom_rgba[g] = (0.22, 0.23, 0.26, 1.0)
    data = mujoco.MjData(model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.elevation = CAMERA_DISTANCE, CAMERA_ELEVATION
    vel = base_frame_velocity(traj["qpos"][:, env], traj["qvel"][:, env])
    dt = info["control_dt"]
    target, heading = None, None
    renderer = mujoco.Renderer(model, height, width)
    try:
        for t in range(qpos.shape[0]):
            data.qpos[:] = qpos[t]
            mujoco.mj_kinematics(model, data)
            w, x, y, z = qpos[t, 3:7]
            yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            respawn = bool(traj["terminated"][t, env])
            if target is None or respawn:
                target, heading = qpos[t, :3].copy(), yaw
            else:
                target += SMOOTHING * (qpos[t, :3] - target)
                heading += SMOOTHING * math.remainder(yaw - heading, 2 * math.pi)
            cam.lookat[:] = target
            cam.azimuth = math.degrees(heading) + CAMERA_AZIMUTH_OFFSET
            renderer.update_scene(data, camera=cam)
            pixels = renderer.render()
            cmd = traj["command"][t, env]
            v = vel[t]
            lines = [
                f"command  vx {cmd[0]:+.2f}  vy {cmd[1]:+.2f} m/s   wz {cmd[2]:+.2f} rad/s",
                f"velocity vx {v[0]:+.2f}  vy {v[1]:+.2f} m/s   speed {math.hypot(v[0], v[1]):.2f} m/s",
                f"safety cost {traj['safety_cost'][t, env]:.2f}  (ori {traj['cost_ori'][t, env]:.2f}, "
                f"dist {traj['cost_dist'][t, env]:.2f}, und {traj['cost_und'][t, env]:.0f})",
                f"terrain {info['terrain_type_name']} (type {info['terrain_type']}), level "
                f"{info['level']} ({info['parameter_name']} {info['parameter']:.2f})",
                f"t {(t + 1) * dt:5.2f} s   {info['label']}" + ("   FELL: respawn" if respawn else ""),
            ]
            yield _overlay(pixels, lines, respawn)
    finally:
        renderer.close()


def write_video(path: str | Path, cfg: config_lib.Config, terrain: Terrain, traj: dict[str, np.ndarray],
                info: dict[str, Any], env: int = 0, width: int = 640, height: int = 360) -> dict[str, Any]:
    """Render env ``env`` of ``traj`` (one frame per control step, fps = 1 / control_dt) into the
    MP4 ``path`` (H.264, yuv420p, through imageio-ffmpeg's bundled ffmpeg)."""
    import imageio_ffmpeg

    if width % 8 or height % 8:
        raise config_lib.ConfigError(f"video size {width}×{height} must be a multiple of 8")
    fps = 1.0 / info["control_dt"]
    writer = imageio_ffmpeg.write_frames(
        str(path), (width, height), fps=fps, codec="libx264", pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p", macro_block_size=8, quality=7, ffmpeg_log_level="error",
        output_params=["-f", "mp4"])
    with warnings.catch_warnings():
        # Starting ffmpeg forks a process that only execs: CPython's warning about forking a
        # multithreaded (JAX) process does not apply.
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        writer.send(None)
    count = 0
    try:
        for frame in _frames(cfg, terrain, traj, env, width, height, info):
            writer.send(np.ascontiguousarray(frame))
            count += 1
    finally:
        writer.close()
    return {"frames": count, "fps": fps, "width": width, "height": height, "env": env}


def terrain_cell_info(terrain: Terrain, terrain_type: int, level: int) -> dict[str, Any]:
    name = TERRAIN_TYPES[int(terrain.tile_type[terrain_type])]
    return {
        "terrain_type": int(terrain_type),
        "terrain_type_name": name,
        "level": int(level),
        "parameter_name": TYPE_PARAMETER[name][0],
        "parameter": float(terrain.parameter[level, terrain_type]),
        "difficulty": float(terrain.difficulty[level, terrain_type]),
    }
