"""Policy and critic observations, the height scan, and the small rotation helpers they need.

Responsible for the observation layout (docs/environment.md "Observations"): the policy's 235 terms with
Isaac Lab's uniform noise, the critic's uncorrupted terms plus privileged extras, and the height scan
read by bilinear lookup in the terrain height array (MJX rays do not hit heightfields).

Frames: MuJoCo's free joint gives the base's linear velocity in the world frame (qvel[0:3]) and its
angular velocity in the base frame (qvel[3:6]); quaternions are (w, x, y, z).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jax_pipeline.env.terrain import height_at

# Height scan: 17 × 11 points over 1.6 × 1.0 m at 0.1 m, yaw-aligned, centred on the base.
# Order as Isaac Lab's GridPattern (meshgrid "xy"): y-major, x fastest: index = iy·17 + ix.
SCAN_X = np.linspace(-0.8, 0.8, 17)
SCAN_Y = np.linspace(-0.5, 0.5, 11)
SCAN_POINTS = np.stack(np.meshgrid(SCAN_X, SCAN_Y, indexing="xy"), axis=-1).reshape(-1, 2).astype(np.float32)
SCAN_OFFSET = 0.5

# (name, size, uniform noise half-width at noise_scale 1) — the concatenation order of the policy obs.
POLICY_TERMS = (
    ("base_lin_vel", 3, 0.1),
    ("base_ang_vel", 3, 0.2),
    ("projected_gravity", 3, 0.05),
    ("velocity_command", 3, 0.0),
    ("joint_pos", 12, 0.01),
    ("joint_vel", 12, 1.5),
    ("last_action", 12, 0.0),
    ("height_scan", len(SCAN_POINTS), 0.1),
)
POLICY_OBS_SIZE = sum(s for _, s, _ in POLICY_TERMS)  # 235
# Privileged extras appended to the (uncorrupted) policy terms for the value and safety critics.
PRIVILEGED_TERMS = (
    ("friction", 1),
    ("added_mass", 1),
    ("com_offset", 3),
    ("foot_contact", 4),
    ("thigh_contact", 4),
    ("shank_contact", 4),
    ("push_state", 4),  # last push Δv_xy, time since it (clipped to 1 s), time to the next / 15 s
)
CRITIC_OBS_SIZE = POLICY_OBS_SIZE + sum(s for _, s in PRIVILEGED_TERMS)  # 256
_NOISE = np.concatenate([np.full(s, w, np.float32) for _, s, w in POLICY_TERMS])


def quat_to_mat(q: jax.Array) -> jax.Array:
    """Rotation matrices f32[..., 3, 3] (body → world) of unit quaternions (w, x, y, z)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def yaw_of(rot: jax.Array) -> jax.Array:
    """Heading (world yaw of the base x axis) from rotation matrices f32[..., 3, 3]."""
    return jnp.arctan2(rot[..., 1, 0], rot[..., 0, 0])


def yaw_quat(yaw: jax.Array) -> jax.Array:
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)], -1)


def height_scan(heights: jax.Array, scale: float, base_pos: jax.Array, yaw: jax.Array,
                point_offset: jax.Array | None = None) -> jax.Array:
    """Isaac Lab's height scan: clip(base z − terrain z − 0.5, −1, 1) at the yaw-aligned grid, f32[N, 187].
    ``point_offset`` f32[N, 187, 3] (optional) moves every sample point on its own: x, y in the
    grid's yaw-aligned frame, z added to the reading before the clip."""
    c, s = jnp.cos(yaw)[:, None], jnp.sin(yaw)[:, None]
    px, py = SCAN_POINTS[:, 0][None], SCAN_POINTS[:, 1][None]
    bz = base_pos[:, 2:3]
    if point_offset is not None:
        px, py, bz = px + point_offset[..., 0], py + point_offset[..., 1], bz + point_offset[..., 2]
    xy = jnp.stack([base_pos[:, 0:1] + c * px - s * py, base_pos[:, 1:2] + s * px + c * py], axis=-1)
    return jnp.clip(bz - height_at(heights, scale, xy) - SCAN_OFFSET, -1.0, 1.0)


def policy_terms(base_lin_vel, base_ang_vel, projected_gravity, command, joint_pos_rel, joint_vel,
                 last_action, scan) -> jax.Array:
    """Concatenate the clean policy terms, f32[N, 235]. Layout (offsets):
    [0:3] base lin vel (base frame) | [3:6] base ang vel (base frame) | [6:9] projected gravity |
    [9:12] command (vx, vy, ωz) | [12:24] joint pos − default | [24:36] joint vel |
    [36:48] last action | [48:235] height scan (17 × 11, x fastest)."""
    return jnp.concatenate([base_lin_vel, base_ang_vel, projected_gravity, command, joint_pos_rel,
                            joint_vel, last_action, scan], axis=-1)


def corrupt(key: jax.Array, clean: jax.Array, noise_scale: float | jax.Array) -> jax.Array:
    """Isaac Lab's additive uniform noise U(−w, w)·noise_scale per term; the height scan is re-clipped
    to [−1, 1] after the noise (Isaac Lab applies noise before the term's clip). ``noise_scale`` is
    a Python number (a constant of the program: 0 draws nothing) or a traced f32[] (evaluation's
    one program for all conditions: at 0 the noise is drawn and is exactly zero)."""
    if isinstance(noise_scale, (int, float)) and noise_scale == 0.0:
        return clean
    noise = jax.random.uniform(key, clean.shape, minval=-1.0, maxval=1.0) * (_NOISE * noise_scale)
    noisy = clean + noise
    scan_start = POLICY_OBS_SIZE - len(SCAN_POINTS)
    return noisy.at[:, scan_start:].set(jnp.clip(noisy[:, scan_start:], -1.0, 1.0))


def critic_terms(clean_policy: jax.Array, friction, added_mass, com_offset, contact_flags,
                 push_state) -> jax.Array:
    """Critic observation f32[N, 256]. Layout (offsets): [0:235] the clean policy terms |
    [235] friction μ | [236] added base mass (kg) | [237:240] base CoM offset (m) |
    [240:244] foot contact | [244:248] thigh contact | [248:252] shank contact (0/1, legs LF RF LH RH) |
    [252:256] push state (last Δv_x, Δv_y, time since that push clipped to 1 s, time to next / 15 s)."""
    return jnp.concatenate([clean_policy, friction[:, None], added_mass[:, None], com_offset,
                            contact_flags, push_state], axis=-1)
