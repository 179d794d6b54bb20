"""A tiny stand-in for `RoughTerrainEnv` for the learner's unit tests.

It implements the documented env interface (docs/architecture.md, "Environment ↔ learner") with
closed-form point-mass dynamics instead of MJX, so the iteration's bookkeeping (episode records,
accumulators across iterations, occupancy, resets, plan sampling, save/restore) is tested in
seconds. Episodes truncate after `episode_steps` steps or terminate when the point leaves the box.
Not used outside tests.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jax_pipeline.env.types import Dims, EpisodeInfo, PlanArrays, StepOutput
from jax_pipeline.learner import episodes


@struct.dataclass
class ToyState:
    pos: jax.Array  # f32[N, 2]
    start: jax.Array  # f32[N, 2]
    command: jax.Array  # f32[N, 3]
    steps: jax.Array  # i32[N]
    level: jax.Array  # i32[N]
    bucket: jax.Array  # i32[N]
    ret: jax.Array  # f32[N]
    safety_return: jax.Array  # f32[N]
    discount: jax.Array  # f32[N] γ_c^t
    collisions: jax.Array  # i32[N]
    contacts: jax.Array  # i32[N]
    graduated: jax.Array  # bool[N]
    payload: jax.Array  # f32[N, E, P]
    replayed_slot: jax.Array  # i32[N, E]
    rng: jax.Array
    obs: jax.Array  # f32[N, 6]
    critic_obs: jax.Array  # f32[N, 8]


class ToyEnv:
    obs_size = 6
    critic_obs_size = 8
    action_size = 2
    reward_names = ("track_lin_vel_xy", "action_rate")
    cost_names = ("ori", "dist", "und")
    event_names = ("friction", "push")
    payload_sizes = (1, 3)

    def __init__(self, cfg, episode_steps: int = 7, box: float = 1.5):
        self.num_envs = cfg.env.num_envs
        t, l, b = cfg.env.terrain.num_types, cfg.env.terrain.num_levels, cfg.env.commands.num_buckets
        self.dims = Dims(t, l, b, 2, cfg.curriculum.event_buffer_size, 3)
        self.episode_steps = episode_steps
        self.box = box
        self.dt = cfg.env.control_dt
        self.gamma_c = cfg.env.safety.discount
        self.terrain_type = (jnp.arange(self.num_envs) * t) // self.num_envs

    # observations: [pos, command_xy, pos − command_xy]; critic adds [time fraction, friction]
    def _obs(self, s: ToyState) -> tuple[jax.Array, jax.Array]:
        cmd = s.command[:, :2]
        obs = jnp.concatenate([s.pos, cmd, s.pos - cmd], axis=-1)
        extra = jnp.stack([s.steps / self.episode_steps, s.payload[:, 0, 0]], axis=-1)
        return obs, jnp.concatenate([obs, extra.astype(jnp.float32)], axis=-1)

    def _draw_episodes(self, rng, plan: PlanArrays, n: int):
        d = self.dims
        k_ctx, k_cmd, k_rep, k_slot, k_fresh, k_pos = jax.random.split(rng, 6)
        logits = jnp.log(plan.ctx_probs[self.terrain_type].reshape(n, d.l * d.b) + 1e-20)
        flat = jax.random.categorical(k_ctx, logits)
        level, bucket = flat // d.b, flat % d.b
        speed = (bucket + jax.random.uniform(k_cmd, (n,))) / d.b
        command = jnp.stack([speed, jnp.zeros(n), jnp.zeros(n)], axis=-1)
        ctx = (self.terrain_type * d.l + level) * d.b + bucket
        probs = plan.evt_probs.reshape(-1, d.e, d.r)[ctx]  # [n, E, R]
        has = probs.sum(-1) > 0
        replay = has & (jax.random.uniform(k_rep, (n, d.e)) < plan.evt_replay_prob)
        slot = jax.random.categorical(k_slot, jnp.log(probs + 1e-20))  # [n, E]
        stored = plan.evt_payload.reshape(-1, d.e, d.r, d.p)[ctx]  # [n, E, R, P]
        stored = jnp.take_along_axis(stored, slot[:, :, None, None], axis=2)[:, :, 0]
        fresh = jax.random.uniform(k_fresh, (n, d.e, d.p))
        payload = jnp.where(replay[..., None], stored, fresh)
        replayed_slot = jnp.where(replay, slot, -1).astype(jnp.int32)
        pos = 0.1 * jax.random.normal(k_pos, (n, 2))
        return level.astype(jnp.int32), bucket.astype(jnp.int32), command, payload, replayed_slot, pos, ctx

    def init(self, rng, plan: PlanArrays, assignment=None, noise_scale=None) -> ToyState:  # noqa: ARG002
        n = self.num_envs
        rng, key = jax.random.split(rng)
        level, bucket, command, payload, slot, pos, _ = self._draw_episodes(key, plan, n)
        z = jnp.zeros(n, jnp.float32)
        zi = jnp.zeros(n, jnp.int32)
        s = ToyState(pos, pos, command, zi, level, bucket, z, z, jnp.ones(n), zi, zi,
                     jnp.zeros(n, bool), payload, slot, rng, jnp.zeros((n, 6)), jnp.zeros((n, 8)))
        obs, critic_obs = self._obs(s)
        return s.replace(obs=obs, critic_obs=critic_obs)

    def step(self, s: ToyState, action, plan: PlanArrays, noise_scale=None):  # noqa: ARG002
        n, d = self.num_envs, self.dims
        pos = s.pos + 0.2 * jnp.tanh(action) * (0.5 + s.payload[:, 0, :1])
        err = jnp.sum(jnp.square(pos - s.command[:, :2]), -1)
        terms = {
            "track_lin_vel_xy": jnp.exp(-err / 0.25) * self.dt,
            "action_rate": -0.01 * jnp.sum(jnp.square(action), -1) * self.dt,
        }
        reward = terms["track_lin_vel_xy"] + terms["action_rate"]
        radius = jnp.max(jnp.abs(pos), -1)
        contact = radius > 1.0
        terminated = radius > self.box
        costs = {
            "ori": jnp.maximum(radius - 1.0, 0.0),
            "dist": 0.1 * contact.astype(jnp.float32),
            "und": contact.astype(jnp.float32),
        }
        cost = costs["ori"] + costs["dist"] + costs["und"]
        steps = s.steps + 1
        truncated = (steps >= self.episode_steps) & ~terminated
        done = terminated | truncated
        ret = s.ret + reward
        safety_return = s.safety_return + s.discount * cost
        collisions = s.collisions + terminated.astype(jnp.int32)
        contacts = s.contacts + contact.astype(jnp.int32)
        reached = s.replace(pos=pos, steps=steps)
        _, final_critic_obs = self._obs(reached)
        context = (self.terrain_type * d.l + s.level) * d.b + s.bucket
        info = dict(
            terrain_type=self.terrain_type.astype(jnp.int32), level=s.level, bucket=s.bucket,
            length=steps, ret=ret, distance=jnp.linalg.norm(pos - s.start, axis=-1),
            command=s.command, safety_return=safety_return, collisions=collisions,
            contacts=contacts, graduated=s.graduated, payload=s.payload,
            replayed_slot=s.replayed_slot,
        )
        # An EpisodeInfo attribute the toy does not model (a new registry field): its zero.
        for f in episodes.FIELDS:
            attr = f.get("attr", f["name"])
            if f["from"] == "episode" and attr not in info:
                axes = [{"E": s.payload.shape[1], "P": s.payload.shape[2]}.get(a, a) for a in f["shape"]]
                info[attr] = jnp.zeros((n, *axes), episodes.HOST_DTYPES[f["name"]])
        info = EpisodeInfo(**info)
        rng, key = jax.random.split(s.rng)
        level, bucket, command, payload, slot, new_pos, new_ctx = self._draw_episodes(key, plan, n)

        def pick(new, old):
            mask = done.reshape((n,) + (1,) * (old.ndim - 1))
            return jnp.where(mask, new, old)

        z = jnp.zeros(n, jnp.float32)
        zi = jnp.zeros(n, jnp.int32)
        nxt = ToyState(
            pos=pick(new_pos, pos), start=pick(new_pos, s.start), command=pick(command, s.command),
            steps=pick(zi, steps), level=pick(level, s.level), bucket=pick(bucket, s.bucket),
            ret=pick(z, ret), safety_return=pick(z, safety_return),
            discount=pick(jnp.ones(n), s.discount * self.gamma_c),
            collisions=pick(zi, collisions), contacts=pick(zi, contacts),
            graduated=s.graduated, payload=pick(payload, s.payload),
            replayed_slot=pick(slot, s.replayed_slot), rng=rng, obs=s.obs, critic_obs=s.critic_obs,
        )
        obs, critic_obs = self._obs(nxt)
        nxt = nxt.replace(obs=obs, critic_obs=critic_obs)
        out = StepOutput(
            reward=reward, reward_terms=terms, cost=cost, cost_terms=costs,
            terminated=terminated, truncated=truncated, final_critic_obs=final_critic_obs,
            collision=terminated, contact=contact, context=context.astype(jnp.int32),
            reset_context=jnp.where(done, new_ctx, -1).astype(jnp.int32), episode=info,
            level=s.level.astype(jnp.float32), physics_failure=jnp.zeros(n, bool),
        )
        return nxt, out
