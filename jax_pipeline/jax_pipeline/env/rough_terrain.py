"""RoughTerrainEnv: the MJX rough-terrain quadruped (docs/environment.md; docs/architecture.md "Environment ↔ learner").

Responsible for putting the pieces together into one batched, jit-compatible ``init``/``step``:
MJX physics (``decimation`` substeps in a ``lax.scan``, per-env physical parameters as batched
``mjx.Model`` fields), the geometric base-contact test and thigh/shank contact forces in every
substep, rewards, safety cost, terminations, episode accumulators, and auto-reset with the curriculum
context, event replay, commands and the non-replayable reset noise.

Shapes: N envs (``cfg.env.num_envs``); all arrays in ``EnvState`` and ``StepOutput`` lead with N.
Order inside ``step`` (as Isaac Lab's ManagerBasedRLEnv): physics → rewards, cost, terminations at the
reached state → episode records → reset of done envs (progression → context → events → pose →
command) → command timers and heading control → interval pushes → observations.
"""

from __future__ import annotations

import mujoco
import numpy as np
from flax import struct

import jax
import jax.numpy as jnp

from jax_pipeline.config import Config
from jax_pipeline.env import commands as cmds
from jax_pipeline.env import contexts, events, observations, physics, robot
from jax_pipeline.env.physics import mjx
from jax_pipeline.env.rewards import REWARD_NAMES, reward_terms
from jax_pipeline.env.safety import COST_NAMES, cost_terms
from jax_pipeline.env.terrain import Terrain, generate, height_at
from jax_pipeline.env.types import Dims, EpisodeInfo, EvalAssignment, PlanArrays, StepOutput

# Reset noise (non-replayable; Isaac Lab's reset_base / reset_robot_joints).
RESET_POS_XY = 0.5
RESET_VEL = 0.5
RESET_JOINT_SCALE = (0.5, 1.5)
# Spawn height above the highest terrain point under the feet: the default stance is 0.60 m, the
# straightest reset legs (joint scale 0.5) reach 0.637 m, so every reset starts just above ground.
SPAWN_HEIGHT = 0.65
_FOOTPRINT = np.stack(np.meshgrid(np.linspace(-0.45, 0.45, 5), np.linspace(-0.35, 0.35, 5),
                                  indexing="ij"), -1).reshape(-1, 2).astype(np.float32)
_MAX_QVEL = 1e3  # beyond this the simulation has blown up (m/s, rad/s)
_LONG_AGO = 100.0  # "time since the last push" before the first push of an episode


@struct.dataclass
class Context:
    terrain_type: jax.Array  # i32[N]
    level: jax.Array  # i32[N]
    bucket: jax.Array  # i32[N]
    graduated: jax.Array  # bool[N] (permanent once set)


@struct.dataclass
class Command:
    command: jax.Array  # f32[N, 3] (vx, vy, ωz) in the base frame
    heading: jax.Array  # f32[N] heading target
    standing: jax.Array  # bool[N]
    timer: jax.Array  # f32[N] seconds to the next resample


@struct.dataclass
class Events:
    model_fields: dict  # batched mjx.Model fields, see events.model_fields
    friction: jax.Array  # f32[N]
    added_mass: jax.Array  # f32[N]
    com_offset: jax.Array  # f32[N, 3]
    push_schedule: jax.Array  # f32[N, 3, 3] rows (interval, dvx, dvy)
    push_index: jax.Array  # i32[N] next row of the schedule
    push_timer: jax.Array  # f32[N] seconds to the next push
    last_push: jax.Array  # f32[N, 2]
    since_push: jax.Array  # f32[N]


@struct.dataclass
class Episode:
    length: jax.Array  # i32[N] control steps so far
    ret: jax.Array  # f32[N]
    safety_return: jax.Array  # f32[N] Σ γ_c^t c_t so far
    discount: jax.Array  # f32[N] γ_c^t of the next step
    collisions: jax.Array  # i32[N]
    contacts: jax.Array  # i32[N]
    graduated: jax.Array  # bool[N] env was graduated when the episode started
    spawn_xy: jax.Array  # f32[N, 2]
    payload: jax.Array  # f32[N, E, P]
    replayed_slot: jax.Array  # i32[N, E]


@struct.dataclass
class Pin:
    """Evaluation pinning (EvalAssignment); inactive in training."""

    active: jax.Array  # bool[N]
    level: jax.Array  # i32[N]
    terrain_type: jax.Array  # i32[N]
    command: jax.Array  # f32[N, 3]


@struct.dataclass
class EnvState:
    data: mjx.Data  # batched [N]
    obs: jax.Array  # f32[N, 235] policy observation (noisy)
    critic_obs: jax.Array  # f32[N, C] critic observation (clean + privileged)
    rng: jax.Array  # PRNG key
    context: Context
    command: Command
    events: Events
    episode: Episode
    last_action: jax.Array  # f32[N, 12]
    air_time: jax.Array  # f32[N, 4] current air phase per foot
    contact_flags: jax.Array  # f32[N, 12] foot, thigh, shank contact of the last step
    pin: Pin


@struct.dataclass
class _NewEpisode:
    context: Context
    command: Command
    events: Events
    episode: Episode
    qpos: jax.Array
    qvel: jax.Array


def contact_forces_world(pyramid: jax.Array, friction: jax.Array, frame: jax.Array) -> jax.Array:
    """World-frame force of condim-3 pyramidal contacts, f32[C, 3], acting on each contact's geom2.

    Args:
      pyramid: f32[C, 4] the contact's efc_force rows (edges n ± μ₁t₁, n ± μ₂t₂, in that order).
      friction: f32[C, 2] tangential friction coefficients μ₁, μ₂.
      frame: f32[C, 3, 3] rows = normal, t₁, t₂ in world coordinates.
    The contact-frame force is (Σ f, μ₁(f₀ − f₁), μ₂(f₂ − f₃)), MuJoCo's pyramid decoding
    (mj_contactForce; compared against it in tests/test_env_parts.py)."""
    local = jnp.stack([pyramid.sum(-1), friction[:, 0] * (pyramid[:, 0] - pyramid[:, 1]),
                       friction[:, 1] * (pyramid[:, 2] - pyramid[:, 3])], -1)
    return jnp.einsum("ci,cij->cj", local, frame)


def _select(mask: jax.Array, a, b):
    """Per-env choice between two pytrees: a where mask (bool[N]) else b."""
    def pick(x, y):
        return jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y)
    return jax.tree_util.tree_map(pick, a, b)


class RoughTerrainEnv:
    """The batched MJX rough-terrain quadruped. See docs/architecture.md for the interface.

    Args:
      cfg: the run config.
      episode_length_s: episode timeout in seconds; default ``cfg.env.episode_length_s``
        (evaluation passes ``cfg.eval.timeout_s``).
      terrain: a pre-built terrain (tests); default generated from ``cfg.env.terrain``.
      num_envs: number of envs; default ``cfg.env.num_envs`` (evaluation passes ``cfg.eval.num_envs``).
    """

    def __init__(self, cfg: Config, episode_length_s: float | None = None,
                 terrain: Terrain | None = None, num_envs: int | None = None):
        ec = cfg.env
        events.check_replayable(ec.events.replayable)
        if ec.decimation < 1 or ec.sim_dt <= 0:
            raise ValueError("env.decimation must be ≥ 1 and env.sim_dt > 0")
        self.cfg = cfg
        self.num_envs = int(num_envs if num_envs is not None else ec.num_envs)
        if self.num_envs < 1:
            raise ValueError("the number of envs must be at least 1")
        self.control_dt = ec.sim_dt * ec.decimation
        self.episode_length_s = float(episode_length_s if episode_length_s is not None else ec.episode_length_s)
        self.episode_steps = int(round(self.episode_length_s / self.control_dt))
        if self.episode_steps < 1:
            raise ValueError(f"episode length {self.episode_length_s} s is shorter than one control step")
        self.terrain = terrain if terrain is not None else generate(ec.terrain)

        self.event_names = tuple(ec.events.replayable)
        self.payload_sizes = tuple(events.PAYLOAD_SIZES[n] for n in self.event_names)
        self.dims = Dims(t=self.terrain.num_types, l=self.terrain.num_levels, b=ec.commands.num_buckets,
                         e=len(self.event_names), r=cfg.curriculum.event_buffer_size,
                         p=max(self.payload_sizes, default=1))
        self.reward_names = REWARD_NAMES
        self.cost_names = COST_NAMES
        self.obs_size = observations.POLICY_OBS_SIZE
        self.critic_obs_size = observations.CRITIC_OBS_SIZE
        self.action_size = len(robot.JOINT_NAMES)
        self.joint_names = robot.JOINT_NAMES
        self.default_joint_pos = robot.DEFAULT_JOINT_POS.copy()
        self.obs_layout = tuple((name, size) for name, size, _ in observations.POLICY_TERMS)
        self.critic_obs_layout = self.obs_layout + observations.PRIVILEGED_TERMS

        self.physics = ec.physics
        physics.check_backend(self.physics)
        self.mj_model = self._build_model()
        self._mx = physics.put_model(self.mj_model, self.physics)
        self._data0 = physics.make_data(self.mj_model, self._mx, self.physics, self.num_envs)
        m = self.mj_model
        body = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)  # noqa: E731
        self._base_id = body("base")
        self._foot_ids = np.array([body(n) for n in robot.FOOT_BODIES])
        self._und_ids = np.array([body(n) for n in robot.THIGH_BODIES + robot.SHANK_BODIES])
        self._geom_body = jnp.asarray(m.geom_bodyid, dtype=jnp.int32)
        colliding = (m.geom_contype | m.geom_conaffinity) != 0
        if not np.all(m.geom_condim[colliding] == 3) or m.opt.cone != mujoco.mjtCone.mjCONE_PYRAMIDAL:
            raise RuntimeError("the contact-force readout assumes pyramidal condim-3 contacts only")
        if self.physics == "jax":
            # Rows of efc_force holding each contact's 4 pyramid forces (their sum is the normal force).
            contact = self._data0._impl.contact
            self._efc_rows = np.asarray(contact.efc_address)[:, None] + np.arange(4)[None]
        self._nominal = {k: jnp.asarray(getattr(m, k), dtype=jnp.float32) for k in events.MODEL_FIELDS}
        self._heights = jnp.asarray(self.terrain.heights)
        self._origins = jnp.asarray(self.terrain.origins)
        self._tau = jnp.asarray(contexts.terrain_type_of_env(self.num_envs, self.terrain.num_types))
        self._default = jnp.asarray(robot.DEFAULT_JOINT_POS)
        self._base_points = jnp.asarray(robot.BASE_SAMPLE_POINTS)

    # ----------------------------------------------------------------------------------------------
    # Model

    def _build_model(self) -> mujoco.MjModel:
        t = self.terrain
        nx, ny = t.heights.shape
        hmin, hmax = float(t.heights.min()), float(t.heights.max())
        zrange = max(hmax - hmin, 1e-3)
        rx, ry = (nx - 1) * t.scale / 2, (ny - 1) * t.scale / 2
        xml = robot.robot_xml(self.cfg.env, hfield_nrow=ny, hfield_ncol=nx,
                              hfield_size=(rx, ry, zrange, 1.0), hfield_pos=(rx, ry, hmin))
        model = mujoco.MjModel.from_xml_string(xml)
        # MuJoCo stores hfield rows along y, columns along x; heights[i, j] is x first.
        model.hfield_data[:] = ((t.heights - hmin) / zrange).T.ravel()
        return model

    # ----------------------------------------------------------------------------------------------
    # Public helpers

    def height_scan_shifted(self, qpos: jax.Array, offset: jax.Array,
                            point_offset: jax.Array | None = None) -> jax.Array:
        """The policy's height scan f32[N, 187] read as if the base stood at its position plus
        ``offset`` f32[N, 3] (x, y, z in the world frame): the scan of a map that is misregistered by
        ``offset`` (the student's perception model, jax_pipeline.distill.perception). A zero offset
        gives the clean scan of the observation. ``point_offset`` f32[N, 187, 3] (optional) moves
        each sample point on its own (observations.height_scan)."""
        rot = observations.quat_to_mat(qpos[:, 3:7])
        return observations.height_scan(self._heights, self.terrain.scale, qpos[:, :3] + offset,
                                        observations.yaw_of(rot), point_offset)

    def _check_plan(self, plan: PlanArrays) -> None:
        d = self.dims
        want = {"ctx_probs": (d.t, d.l, d.b), "evt_payload": (d.t, d.l, d.b, d.e, d.r, d.p),
                "evt_probs": (d.t, d.l, d.b, d.e, d.r), "evt_replay_prob": ()}
        for name, shape in want.items():
            got = tuple(getattr(plan, name).shape)
            if got != shape:
                raise ValueError(f"plan.{name} has shape {got}, the env expects {shape} (dims {d})")

    # ----------------------------------------------------------------------------------------------
    # Physics (contact forces per env, vmapped, or from Warp's pool; the substep loop over the batch)

    def _body_contact_forces(self, d: mjx.Data) -> jax.Array:
        """Norm of the net contact force on every body, f32[nbody] (Isaac Lab's ContactSensor
        `net_forces_w` norm): each contact's 3-D force (normal and friction) from its 4 pyramid rows
        of efc_force, in world coordinates, summed per body."""
        c = d._impl.contact
        b1 = self._geom_body[jnp.maximum(c.geom1, 0)]
        b2 = self._geom_body[jnp.maximum(c.geom2, 0)]
        on_geom1 = b1 != 0  # the terrain belongs to the world body 0; the other geom's body counts
        world = contact_forces_world(d._impl.efc_force[self._efc_rows], c.friction[:, :2], c.frame)
        world = jnp.where(on_geom1[:, None], -world, world)
        body = jnp.where(on_geom1, b1, b2)
        net = jax.ops.segment_sum(world, body, num_segments=self.mj_model.nbody)
        return jnp.linalg.norm(net, axis=-1)

    def _body_contact_forces_warp(self, d: mjx.Data) -> jax.Array:
        """As _body_contact_forces, for all N envs at once under Warp, f32[N, nbody]."""
        return jnp.linalg.norm(self._body_contact_force_vectors_warp(d), axis=-1)

    def _body_contact_force_vectors_warp(self, d: mjx.Data) -> jax.Array:
        """Net world-frame contact force on every body of every env under Warp, f32[N, nbody, 3]:
        Warp keeps the contacts of all envs in one pool (``contact__worldid`` names each one's env,
        the first ``nacon`` entries are live) and the pyramid rows per env (``efc__force``
        f32[N, njmax])."""
        w = d._impl
        world = w.contact__worldid
        live = (jnp.arange(world.shape[0]) < w.nacon[0]) & (w.contact__efc_address[:, 0] >= 0)
        rows = jnp.maximum(w.contact__efc_address[:, :4], 0)
        pyramid = w.efc__force[world[:, None], rows]
        b1 = self._geom_body[jnp.maximum(w.contact__geom[:, 0], 0)]
        b2 = self._geom_body[jnp.maximum(w.contact__geom[:, 1], 0)]
        on_geom1 = b1 != 0
        force = contact_forces_world(pyramid, w.contact__friction[:, :2], w.contact__frame)
        force = jnp.where((on_geom1 & live)[:, None], -force, jnp.where(live[:, None], force, 0.0))
        nbody = self.mj_model.nbody
        net = jax.ops.segment_sum(force, world * nbody + jnp.where(on_geom1, b1, b2),
                                  num_segments=self.num_envs * nbody)
        return net.reshape(self.num_envs, nbody, 3)

    def _base_touches(self, qpos: jax.Array) -> jax.Array:
        """Geometric base contact: any sample point of the base box at or below the terrain."""
        rot = observations.quat_to_mat(qpos[3:7])
        pts = qpos[:3] + self._base_points @ rot.T
        return jnp.any(pts[:, 2] <= height_at(self._heights, self.terrain.scale, pts[:, :2]))

    def _physics(self, fields: dict, d: mjx.Data, target: jax.Array):
        """One control step of all N envs towards the joint targets f32[N, 12]: ``decimation``
        substeps in a scan, each recomputing the actuator torques (robot.actuator_torques) and
        making one vmapped mjx.step (under Warp, one launch for all envs).

        Returns the reached data, base contact in any substep (bool[N]), thigh/shank contact >
        threshold in any substep (bool[N, 8]), the norms of the feet's net contact forces in the last
        substep (f32[N, 4]). The two physics backends differ only in where the contact forces are
        read: per env from its own contacts (MJX, ``_body_contact_forces``, vmapped) or from Warp's
        pool of all envs' contacts (``_body_contact_forces_warp``).
        """
        env_cfg = self.cfg.env
        thr = env_cfg.safety.contact_threshold
        step = jax.vmap(lambda f, dd: mjx.step(self._mx.tree_replace(f), dd))
        body_forces = (jax.vmap(self._body_contact_forces) if self.physics == "jax"
                       else self._body_contact_forces_warp)

        def substep(carry, _):
            d, base_hit, und_hit = carry
            torque = robot.actuator_torques(env_cfg, target, d.qpos[:, 7:], d.qvel[:, 6:])
            d = step(fields, d.replace(ctrl=torque))
            force = body_forces(d)
            und_hit = und_hit | (force[:, self._und_ids] > thr)
            base_hit = base_hit | jax.vmap(self._base_touches)(d.qpos)
            return (d, base_hit, und_hit), force[:, self._foot_ids]

        n = self.num_envs
        init = (d, jnp.zeros(n, bool), jnp.zeros((n, len(self._und_ids)), bool))
        (d, base_hit, und_hit), foot_force = jax.lax.scan(substep, init, None, length=env_cfg.decimation)
        return d, base_hit, und_hit, foot_force[-1]

    # ----------------------------------------------------------------------------------------------
    # Episodes

    def _spawn_height(self, xy: jax.Array, yaw: jax.Array) -> jax.Array:
        c, s = jnp.cos(yaw)[:, None], jnp.sin(yaw)[:, None]
        fx, fy = _FOOTPRINT[:, 0][None], _FOOTPRINT[:, 1][None]
        pts = jnp.stack([xy[:, 0:1] + c * fx - s * fy, xy[:, 1:2] + s * fx + c * fy], -1)
        return height_at(self._heights, self.terrain.scale, pts).max(-1) + SPAWN_HEIGHT

    def _new_episodes(self, key: jax.Array, ctx: Context, distance: jax.Array, command_xy_norm: jax.Array,
                      plan: PlanArrays, pin: Pin, first: bool) -> _NewEpisode:
        """Draw a new episode for every env (the caller keeps it where an episode ended)."""
        ec = self.cfg.env
        n, d = self.num_envs, self.dims
        k_ctx, k_bucket, k_fresh, k_choice, k_pose, k_cmd = jax.random.split(key, 6)
        if first:
            level = contexts.initial_levels(k_ctx, n, ec.terrain.max_init_level, d.l)
            bucket = jax.random.randint(k_bucket, (n,), 0, d.b, dtype=jnp.int32)
            graduated = jnp.zeros(n, bool)
        else:
            draw = contexts.next_contexts(k_ctx, ctx.terrain_type, ctx.level, ctx.graduated, distance,
                                          command_xy_norm, plan.ctx_probs,
                                          ec.terrain.promote_fraction * self.terrain.tile_size,
                                          self.episode_length_s,
                                          graduate=self.cfg.curriculum.method != "baseline")
            level, bucket, graduated = draw.level, draw.bucket, draw.graduated
        tau = jnp.where(pin.active, pin.terrain_type, self._tau)
        level = jnp.where(pin.active, pin.level, level)
        bucket = jnp.where(pin.active, cmds.bucket_of(pin.command[:, :2], ec.commands), bucket)
        graduated = graduated & ~pin.active
        context = Context(terrain_type=tau, level=level, bucket=bucket, graduated=graduated)

        fresh = events.draw_fresh(k_fresh, n, ec.events)
        # Replay only where prioritized allocation applies (graduated envs, paper Sec. 2.5), unless
        # curriculum.replay_before_graduation restores replay from the first episode on.
        eligible = None if self.cfg.curriculum.replay_before_graduation else graduated
        choice = events.choose_events(k_choice, fresh, self.event_names, (tau, level, bucket),
                                      plan.evt_payload, plan.evt_probs, plan.evt_replay_prob, eligible)
        p = choice.payloads
        schedule = events.push_schedule(p["push"])
        ev = Events(
            model_fields=events.model_fields(p, self._nominal, self._base_id),
            friction=p["friction"][:, 0], added_mass=p["base_mass"][:, 0], com_offset=p["base_com"],
            push_schedule=schedule, push_index=jnp.zeros(n, jnp.int32), push_timer=schedule[:, 0, 0],
            last_push=jnp.zeros((n, 2)), since_push=jnp.full(n, _LONG_AGO),
        )

        k_xy, k_yaw, k_vel, k_joint = jax.random.split(k_pose, 4)
        origin = self._origins[level, tau]
        xy = origin[:, :2] + jax.random.uniform(k_xy, (n, 2), minval=-RESET_POS_XY, maxval=RESET_POS_XY)
        yaw = jax.random.uniform(k_yaw, (n,), minval=-jnp.pi, maxval=jnp.pi)
        z = self._spawn_height(xy, yaw)
        joints = self._default * jax.random.uniform(k_joint, (n, self.action_size),
                                                    minval=RESET_JOINT_SCALE[0], maxval=RESET_JOINT_SCALE[1])
        qpos = jnp.concatenate([xy, z[:, None], observations.yaw_quat(yaw), joints], -1)
        base_vel = jax.random.uniform(k_vel, (n, 6), minval=-RESET_VEL, maxval=RESET_VEL)
        qvel = jnp.concatenate([base_vel, jnp.zeros((n, self.action_size))], -1)

        cd = cmds.sample_commands(k_cmd, bucket, ec.commands)
        lin = jnp.where(pin.active[:, None], pin.command[:, :2], cd.lin_vel)
        command = Command(command=jnp.concatenate([lin, jnp.zeros((n, 1))], -1), heading=cd.heading,
                          standing=cd.standing & ~pin.active, timer=jnp.full(n, ec.commands.resample_s))

        episode = Episode(
            length=jnp.zeros(n, jnp.int32), ret=jnp.zeros(n), safety_return=jnp.zeros(n),
            discount=jnp.ones(n), collisions=jnp.zeros(n, jnp.int32), contacts=jnp.zeros(n, jnp.int32),
            graduated=graduated, spawn_xy=xy, payload=choice.payload, replayed_slot=choice.replayed_slot,
        )
        return _NewEpisode(context=context, command=command, events=ev, episode=episode, qpos=qpos, qvel=qvel)

    def _angular_command(self, command: Command, pin: Pin, yaw: jax.Array) -> Command:
        """Heading control for ω_z (training); the pinned command's ω_z in evaluation."""
        wz = cmds.heading_control(command.heading, yaw, command.standing, self.cfg.env.commands)
        wz = jnp.where(pin.active, pin.command[:, 2], wz)
        return command.replace(command=command.command.at[:, 2].set(wz))

    # ----------------------------------------------------------------------------------------------
    # Observations

    def _observe(self, qpos, qvel, command, last_action, contact_flags, ev: Events):
        """(clean policy terms f32[N, 235], critic obs f32[N, C]) of a state."""
        rot = observations.quat_to_mat(qpos[:, 3:7])
        lin_b = jnp.einsum("nji,nj->ni", rot, qvel[:, :3])  # Rᵀ v
        grav_b = -rot[:, 2, :]  # Rᵀ (0, 0, −1)
        scan = observations.height_scan(self._heights, self.terrain.scale, qpos[:, :3], observations.yaw_of(rot))
        clean = observations.policy_terms(lin_b, qvel[:, 3:6], grav_b, command, qpos[:, 7:] - self._default,
                                          qvel[:, 6:], last_action, scan)
        push_state = jnp.concatenate([
            ev.last_push, jnp.minimum(ev.since_push, 1.0)[:, None],
            (ev.push_timer / self.cfg.env.events.push_interval_s[1])[:, None]], -1)
        critic = observations.critic_terms(clean, ev.friction, ev.added_mass, ev.com_offset, contact_flags,
                                           push_state)
        return clean, critic

    # ----------------------------------------------------------------------------------------------
    # init / step

    # What a compact checkpoint keeps of mjx.Data: the integration state. Everything else in it is
    # recomputed by the next mjx.step from these before it is read.
    _DATA_KEPT = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "time", "mocap_pos", "mocap_quat")

    @classmethod
    def checkpoint_drop(cls, path: str) -> bool:
        """Whether a compact checkpoint leaves out the EnvState leaf at `path` (a keystr relative to
        the EnvState): MJX's derived quantities, both observations and the per-env model fields,
        which `rebuild` recomputes from what is kept."""
        if path.startswith(".data."):
            return path.rsplit(".", 1)[-1] not in cls._DATA_KEPT
        return path in (".obs", ".critic_obs") or path.startswith(".events.model_fields")

    def rebuild(self, state: EnvState) -> EnvState:
        """Recompute what `checkpoint_drop` left out of `state` (the rest is from a checkpoint):
        the per-env model fields from the event values, the critic observation exactly and the
        policy observation with fresh noise (key fold_in(state.rng, 1); the env's own key sequence
        continues unchanged). The derived mjx.Data fields are the template's; the next step
        overwrites them before reading them."""
        ev = state.events
        payloads = {"friction": ev.friction[:, None], "base_mass": ev.added_mass[:, None], "base_com": ev.com_offset}
        ev = ev.replace(model_fields=events.model_fields(payloads, self._nominal, self._base_id))
        d = state.data
        clean, critic = self._observe(d.qpos, d.qvel, state.command.command, state.last_action,
                                      state.contact_flags, ev)
        obs = observations.corrupt(jax.random.fold_in(state.rng, 1), clean, self.cfg.env.noise_scale)
        return state.replace(events=ev, obs=obs, critic_obs=critic)

    def init(self, rng: jax.Array, plan: PlanArrays, assignment: EvalAssignment | None = None,
             noise_scale: jax.Array | None = None) -> EnvState:
        """Reset every env. ``assignment`` (evaluation) pins each env's cell and command;
        ``noise_scale`` (evaluation: f32[], the condition's) replaces ``env.noise_scale`` for the
        policy observation (see ``step``)."""
        self._check_plan(plan)
        n = self.num_envs
        if assignment is None:
            pin = Pin(active=jnp.zeros(n, bool), level=jnp.zeros(n, jnp.int32),
                      terrain_type=jnp.zeros(n, jnp.int32), command=jnp.zeros((n, 3)))
        else:
            pin = Pin(active=jnp.ones(n, bool), level=jnp.asarray(assignment.level, jnp.int32),
                      terrain_type=jnp.asarray(assignment.terrain_type, jnp.int32),
                      command=jnp.asarray(assignment.command, jnp.float32))
        k_new, k_noise, k_next = jax.random.split(rng, 3)
        ctx0 = Context(terrain_type=self._tau, level=jnp.zeros(n, jnp.int32), bucket=jnp.zeros(n, jnp.int32),
                       graduated=jnp.zeros(n, bool))
        new = self._new_episodes(k_new, ctx0, jnp.zeros(n), jnp.zeros(n), plan, pin, first=True)
        data = physics.batch(self._data0, self.physics, n)
        data = data.replace(qpos=new.qpos, qvel=new.qvel, ctrl=jnp.zeros((n, self.action_size)))
        yaw = observations.yaw_of(observations.quat_to_mat(new.qpos[:, 3:7]))
        command = self._angular_command(new.command, pin, yaw)
        zeros_a = jnp.zeros((n, self.action_size))
        flags = jnp.zeros((n, 12))
        clean, critic = self._observe(new.qpos, new.qvel, command.command, zeros_a, flags, new.events)
        scale = self.cfg.env.noise_scale if noise_scale is None else noise_scale
        obs = observations.corrupt(k_noise, clean, scale)
        return EnvState(data=data, obs=obs, critic_obs=critic, rng=k_next, context=new.context, command=command,
                        events=new.events, episode=new.episode, last_action=zeros_a,
                        air_time=jnp.zeros((n, 4)), contact_flags=flags, pin=pin)

    def _advance_commands(self, key: jax.Array, command: Command, bucket: jax.Array, done: jax.Array,
                          pin: Pin, qpos: jax.Array) -> Command:
        """One control step of the commands: resampling inside the bucket when the timer runs out
        (not for envs that just reset, nor pinned ones), then heading control for ω_z."""
        ec, dt = self.cfg.env, self.control_dt
        timer = jnp.where(done, command.timer, command.timer - dt)
        resample = (timer <= 0.0) & ~done & ~pin.active
        draw = cmds.sample_commands(key, bucket, ec.commands)
        command = command.replace(
            command=command.command.at[:, :2].set(jnp.where(resample[:, None], draw.lin_vel, command.command[:, :2])),
            heading=jnp.where(resample, draw.heading, command.heading),
            standing=jnp.where(resample, draw.standing, command.standing),
            timer=jnp.where(resample, ec.commands.resample_s, timer))
        yaw = observations.yaw_of(observations.quat_to_mat(qpos[:, 3:7]))
        return self._angular_command(command, pin, yaw)

    def _advance_pushes(self, ev: Events, qvel: jax.Array, done: jax.Array) -> tuple[Events, jax.Array]:
        """Interval pushes: where an env's push timer runs out, its scheduled Δv_xy is added to the
        base velocity (Isaac Lab's push_by_setting_velocity) and the next push is armed."""
        n, dt = self.num_envs, self.control_dt
        push_timer = jnp.where(done, ev.push_timer, ev.push_timer - dt)
        fire = (push_timer <= 1e-6) & ~done
        row = ev.push_schedule[jnp.arange(n), ev.push_index]  # (interval, dvx, dvy)
        qvel = qvel.at[:, :2].add(jnp.where(fire[:, None], row[:, 1:3], 0.0))
        next_index = jnp.where(fire, (ev.push_index + 1) % events.PUSHES_PER_PAYLOAD, ev.push_index)
        ev = ev.replace(
            push_index=next_index,
            push_timer=jnp.where(fire, ev.push_schedule[jnp.arange(n), next_index, 0], push_timer),
            last_push=jnp.where(fire[:, None], row[:, 1:3], ev.last_push),
            since_push=jnp.where(fire, 0.0, jnp.where(done, ev.since_push, ev.since_push + dt)))
        return ev, qvel

    def step(self, state: EnvState, action: jax.Array, plan: PlanArrays,
             noise_scale: jax.Array | None = None) -> tuple[EnvState, StepOutput]:
        """One control step for all envs (action f32[N, 12]); done envs are reset inside (auto-reset).
        ``noise_scale``: None (training) reads ``env.noise_scale``, a constant of the program; the
        evaluation passes its condition's scale as a traced f32[], so its clean and noisy
        conditions share one compiled program."""
        self._check_plan(plan)
        ec = self.cfg.env
        dt, thr = self.control_dt, ec.safety.contact_threshold
        k_reset, k_cmd, k_noise, k_next = jax.random.split(state.rng, 4)
        action = jnp.asarray(action, jnp.float32)

        # --- physics -----------------------------------------------------------------------------
        target = self._default + ec.action_scale * action
        data, base_hit, und_hit, foot_force = self._physics(state.events.model_fields, state.data, target)

        # --- the reached state: rewards, cost, terminations ------------------------------------------
        qpos, qvel = data.qpos, data.qvel
        rot = observations.quat_to_mat(qpos[:, 3:7])
        lin_b = jnp.einsum("nji,nj->ni", rot, qvel[:, :3])
        ang_b = qvel[:, 3:6]
        grav_b = -rot[:, 2, :]
        foot_contact = foot_force > thr
        thigh_contact, shank_contact = und_hit[:, :4], und_hit[:, 4:]
        first_contact = foot_contact & (state.air_time > 0)
        air_time = jnp.where(foot_contact, 0.0, state.air_time + dt)
        terms = reward_terms(ec.rewards, dt, command=state.command.command, base_lin_vel=lin_b, base_ang_vel=ang_b,
                             joint_torque=data.actuator_force, joint_acc=data.qacc[:, 6:], action=action,
                             last_action=state.last_action, first_contact=first_contact,
                             air_time_at_touchdown=state.air_time, thigh_contact=thigh_contact)
        # A blown-up physics state ends the episode; nothing non-finite may leave the step.
        failure = ~(jnp.all(jnp.isfinite(qpos), -1) & jnp.all(jnp.isfinite(qvel), -1)
                    & jnp.all(jnp.abs(qvel) < _MAX_QVEL, -1))
        zero_failed = lambda x: jnp.where(failure.reshape(failure.shape + (1,) * (x.ndim - 1)), 0.0, x)  # noqa: E731
        terms = {k: zero_failed(v) for k, v in terms.items()}
        reward = sum(terms.values())
        costs = cost_terms(ec.safety, grav_b[:, 2], qpos[:, :3], robot.leg_link_origins(qpos), und_hit)
        costs = {k: zero_failed(v) for k, v in costs.items()}
        cost = sum(costs.values())
        base_hit = base_hit & ~failure
        terminated = base_hit | failure
        ep = state.episode
        length = ep.length + 1
        truncated = (length >= self.episode_steps) & ~terminated
        done = terminated | truncated
        contact = jnp.any(und_hit, axis=-1)
        flags = jnp.concatenate([foot_contact, thigh_contact, shank_contact], -1).astype(jnp.float32)
        _, final_critic = self._observe(qpos, qvel, state.command.command, action, flags, state.events)
        final_critic = zero_failed(final_critic)

        # --- episode accumulators and the record of the episodes that end here ----------------------
        ep = ep.replace(length=length, ret=ep.ret + reward, safety_return=ep.safety_return + ep.discount * cost,
                        discount=ep.discount * ec.safety.discount,
                        collisions=ep.collisions + base_hit.astype(jnp.int32),
                        contacts=ep.contacts + contact.astype(jnp.int32))
        distance = zero_failed(jnp.linalg.norm(qpos[:, :2] - ep.spawn_xy, axis=-1))
        ctx = state.context
        info = EpisodeInfo(terrain_type=ctx.terrain_type, level=ctx.level, bucket=ctx.bucket, length=ep.length,
                           ret=ep.ret, distance=distance, command=state.command.command,
                           safety_return=ep.safety_return, collisions=ep.collisions, contacts=ep.contacts,
                           graduated=ep.graduated, payload=ep.payload, replayed_slot=ep.replayed_slot)
        d = self.dims
        step_context = contexts.flat_context(ctx.terrain_type, ctx.level, ctx.bucket, d.l, d.b)

        # --- auto-reset ------------------------------------------------------------------------------
        cmd_norm = jnp.linalg.norm(state.command.command[:, :2], axis=-1)
        new = self._new_episodes(k_reset, ctx, distance, cmd_norm, plan, state.pin, first=False)
        context = _select(done, new.context, ctx)
        episode = _select(done, new.episode, ep)
        ev = _select(done, new.events, state.events)
        command = _select(done, new.command, state.command)
        qpos = jnp.where(done[:, None], new.qpos, qpos)
        qvel = jnp.where(done[:, None], new.qvel, qvel)
        reset_context = jnp.where(
            done, contexts.flat_context(context.terrain_type, context.level, context.bucket, d.l, d.b), -1)

        command = self._advance_commands(k_cmd, command, context.bucket, done, state.pin, qpos)
        ev, qvel = self._advance_pushes(ev, qvel, done)

        # --- next observation ---------------------------------------------------------------------------
        last_action = jnp.where(done[:, None], 0.0, action)
        flags = jnp.where(done[:, None], 0.0, flags)
        air_time = jnp.where(done[:, None], 0.0, air_time)
        data = data.replace(qpos=qpos, qvel=qvel,
                            qacc_warmstart=jnp.where(done[:, None], 0.0, data.qacc_warmstart))
        clean, critic = self._observe(qpos, qvel, command.command, last_action, flags, ev)
        obs = observations.corrupt(k_noise, clean, ec.noise_scale if noise_scale is None else noise_scale)

        new_state = EnvState(data=data, obs=obs, critic_obs=critic, rng=k_next, context=context, command=command,
                             events=ev, episode=episode, last_action=last_action, air_time=air_time,
                             contact_flags=flags, pin=state.pin)
        out = StepOutput(reward=reward, reward_terms=terms, cost=cost, cost_terms=costs, terminated=terminated,
                         truncated=truncated, final_critic_obs=final_critic, collision=base_hit, contact=contact,
                         context=step_context, reset_context=reset_context, episode=info,
                         level=context.level.astype(jnp.float32), physics_failure=failure)
        return new_state, out
