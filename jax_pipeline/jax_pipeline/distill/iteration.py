"""One DAgger distillation iteration as one jittable function, and the state it carries.

    rollout (scan T steps): the student acts on its own observation (perception noise, GRU belief);
      the teacher labels every visited state with its deterministic action on its clean observation;
      the env executes the teacher's action with probability β (DAgger mixing), else the student's;
      the safety critic reads every visited state (CVaR / mean readouts for the curriculum)
      →  epochs × minibatches of envs: the GRU unrolled over the whole rollout from the hidden state
         carried into it, masked per-dimension MSE to the teacher's actions, clip + Adam; one
         safety-critic step on the same envs' transitions (if ``distill.safety_critic_learning``)
      →  episode records, occupancy / resets per context, metrics vector (the learner's format).

`make_distill_iteration(cfg, env, student, safety)` returns
``iteration(state, plan, teacher_policy, beta_schedule) -> (state, IterationOutput)``; the teacher's
parameters and the β schedule (:func:`beta_schedule`) are arguments (not compiled in), so one
compiled program serves every teacher of the same sizes and every β schedule.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jax_pipeline import config as config_lib
from jax_pipeline.distill import perception as perception_lib
from jax_pipeline.distill import student as student_lib
from jax_pipeline.distill import teacher as teacher_lib
from jax_pipeline.env.types import PlanArrays
from jax_pipeline.learner import episodes as episodes_lib
from jax_pipeline.learner import metrics as metrics_lib
from jax_pipeline.learner import networks as nets
from jax_pipeline.learner import safety_critic as sc
from jax_pipeline.learner import update as update_lib
from jax_pipeline.learner.iteration import TRACKING_TERM, IterationOutput

# The probes' episode means logged as teacher/* (names of metrics.episode_stats).
TEACHER_STATS = ("return", "length", "terminated", "tracking")
# Metrics of a distillation iteration, before the learner's shared tail (metrics.TAIL_METRICS),
# from the list psc reads too (learner/metric_names.json); its teacher/* are TEACHER_STATS.
HEAD_METRICS = tuple(metrics_lib.NAMES["distill_head"])


def device_metric_names(reward_names, cost_names) -> tuple[str, ...]:
    return (HEAD_METRICS + tuple(f"reward/{n}" for n in reward_names) + ("reward/total",)
            + tuple(f"cost/{n}" for n in cost_names) + ("cost/total",) + metrics_lib.TAIL_METRICS)


def metric_names(reward_names, cost_names) -> tuple[str, ...]:
    return device_metric_names(reward_names, cost_names)


@struct.dataclass
class DistillState:
    params: dict  # {"student", "safety", "safety_target"} (safety ones None without a critic)
    opt_state: Any  # Adam state of the student
    safety_opt_state: Any  # Adam state of the safety critic (None without one)
    env_state: Any
    hidden: jax.Array  # f32[N, G] the student's hidden state carried into the next step
    perception: perception_lib.PerceptionState
    accumulators: episodes_lib.EpisodeAccumulators
    iteration: jax.Array  # i32[]
    rng: jax.Array


def student_optimizer(d: config_lib.DistillConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(d.max_grad_norm), optax.adam(d.learning_rate, eps=1e-8))


def safety_optimizer(cfg: config_lib.Config) -> optax.GradientTransformation:
    return update_lib.make_optimizer(cfg.ppo.max_grad_norm)


def init_distill_state(cfg: config_lib.Config, env: Any, student: student_lib.StudentPolicy,
                       teacher_params: dict, plan: PlanArrays, rng: jax.Array) -> DistillState:
    """A fresh student (params from ``rng``), the teacher's safety critic and its target, zero Adam
    moments, every env reset under ``plan``. ``teacher_params`` may be shape structs (templates)."""
    rng, k_net, k_env = jax.random.split(rng, 3)
    params = {"student": student_lib.init_student(student, k_net),
              "safety": teacher_params["safety"], "safety_target": teacher_params["safety_target"]}
    safety_opt = None
    if params["safety"] is not None:
        safety_opt = safety_optimizer(cfg).init(params["safety"])
    n = env.num_envs
    return DistillState(
        params=params,
        opt_state=student_optimizer(cfg.distill).init(params["student"]),
        safety_opt_state=safety_opt,
        env_state=env.init(k_env, plan),
        hidden=student_lib.initial_hidden(n, student.gru_size),
        perception=perception_lib.init_perception(n, cfg.distill),
        accumulators=episodes_lib.init_accumulators(n),
        iteration=jnp.asarray(0, jnp.int32),
        rng=rng,
    )


def beta_schedule(d: config_lib.DistillConfig) -> jax.Array:
    """f32[2] (beta_start, beta_iterations): the β schedule as the iteration's argument, a value
    and not a compiled-in constant (students that differ only in it share one program)."""
    return jnp.asarray([d.beta_start, d.beta_iterations], jnp.float32)


def beta_at(iteration: jax.Array, schedule: jax.Array) -> jax.Array:
    """β_i = beta_start · max(0, 1 − i / beta_iterations) (0 throughout if beta_iterations is 0),
    for ``schedule`` = :func:`beta_schedule`."""
    start, iterations = schedule[0], schedule[1]
    frac = 1.0 - iteration.astype(jnp.float32) / jnp.where(iterations > 0, iterations, 1.0)
    return jnp.where(iterations > 0, start * jnp.clip(frac, 0.0, 1.0), 0.0).astype(jnp.float32)


def probe_envs(num_envs: int, every: int) -> jax.Array:
    """bool[N]: the teacher-driven probe envs, i % every == every − 1 (none if ``every`` is 0).
    Spread over the env index, so over every terrain type (τ_i = ⌊i·T/N⌋) alike."""
    idx = jnp.arange(num_envs)
    if every <= 0:
        return jnp.zeros((num_envs,), bool)
    return idx % every == every - 1


def masked_action_mse(student_action: jax.Array, teacher_action: jax.Array, mask: jax.Array
                      ) -> tuple[jax.Array, jax.Array]:
    """(mean over unmasked samples of the per-dimension squared error, averaged over dimensions;
    per-dimension means f32[A]). ``mask`` f32/bool[...] over the samples; the teacher's action is a
    constant. An empty mask gives 0."""
    err = jnp.square(student_action - jax.lax.stop_gradient(teacher_action))
    m = mask.astype(jnp.float32)[..., None]
    per_dim = jnp.sum(err * m, axis=tuple(range(err.ndim - 1))) / jnp.maximum(jnp.sum(m), 1.0)
    return jnp.mean(per_dim), per_dim


class _Rollout(NamedTuple):
    obs: jax.Array  # f32[T, N, 232] student observation
    first: jax.Array  # bool[T, N] the observation opens an episode
    loss_mask: jax.Array  # bool[T, N]
    teacher_action: jax.Array  # f32[T, N, 12]
    student_action: jax.Array  # f32[T, N, 12] (under the rollout's params)
    used_teacher: jax.Array  # bool[T, N]
    critic_obs: jax.Array  # f32[T, N, C]
    cvar: jax.Array  # f32[T, N]
    mean_readout: jax.Array
    missing: jax.Array  # f32[T, N] fraction of scan points at the fill value
    step: Any  # StepOutput [T, N]


def make_distill_iteration(cfg: config_lib.Config, env: Any, student: student_lib.StudentPolicy,
                           safety: nets.SafetyCritic | None):
    d = cfg.distill
    num_steps, num_envs = d.steps_per_env, env.num_envs
    num_mb = d.minibatches
    if num_envs % num_mb:
        raise config_lib.ConfigError(f"distill.minibatches = {num_mb} must divide env.num_envs = {num_envs}")
    dims = env.dims
    num_contexts = dims.t * dims.l * dims.b
    capacity = episodes_lib.episode_capacity(num_envs, num_steps)
    tail_count = sc.cvar_tail_count(cfg.safety_critic.alpha, cfg.safety_critic.num_quantiles)
    reward_names, cost_names = tuple(env.reward_names), tuple(env.cost_names)
    names = device_metric_names(reward_names, cost_names)
    scale, dt = cfg.env.noise_scale, cfg.env.control_dt
    learn_safety = safety is not None and d.safety_critic_learning
    safety_nets = nets.Networks(policy=None, value=None, safety=safety, obs_size=0,
                                critic_obs_size=0, action_size=0)
    safety_cfg = cfg
    s_opt = student_optimizer(d)
    probe = probe_envs(num_envs, d.teacher_probe_every)
    student_envs = ~probe

    def rollout(state: DistillState, plan, teacher_policy, key, beta):
        params = state.params
        curriculum = perception_lib.curriculum_at(state.iteration, d)

        def one_step(carry, k):
            env_state, hidden, percept = carry
            k_scan, k_mix = jax.random.split(k)
            first = env_state.episode.length == 0
            scan, percept = perception_lib.observe_scan(k_scan, env, env_state.data.qpos, percept, first,
                                                        d, scale, dt, curriculum)
            obs = student_lib.student_observation(env_state.obs, scan)
            s_action, hidden = student.apply(params["student"], obs, student_lib.reset_hidden(hidden, first))
            t_action = teacher_lib.teacher_action(teacher_policy, env_state.critic_obs)
            used_teacher = (jax.random.uniform(k_mix, (num_envs,)) < beta) | probe
            action = jnp.where(used_teacher[:, None], t_action, s_action)
            if safety is not None:
                q = safety.apply(params["safety"], env_state.critic_obs)
                cvar, mean_r = sc.cvar_readout(q, tail_count), sc.mean_readout(q)
            else:
                cvar = mean_r = jnp.zeros((num_envs,), jnp.float32)
            critic_obs = env_state.critic_obs
            loss_mask = env_state.episode.length >= d.loss_mask_steps
            env_state, out = env.step(env_state, action, plan)
            missing = jnp.mean((scan == d.scan_fill_value).astype(jnp.float32), axis=-1)
            rec = _Rollout(obs=obs, first=first, loss_mask=loss_mask, teacher_action=t_action,
                           student_action=s_action, used_teacher=used_teacher, critic_obs=critic_obs,
                           cvar=cvar, mean_readout=mean_r, missing=missing, step=out)
            return (env_state, hidden, percept), rec

        keys = jax.random.split(key, num_steps)
        (env_state, hidden, percept), traj = jax.lax.scan(
            one_step, (state.env_state, state.hidden, state.perception), keys)
        return env_state, hidden, percept, traj

    def student_loss(student_params, obs, first, mask, teacher_action, hidden0):
        actions, _ = student_lib.unroll(student, student_params, obs, first, hidden0)
        loss, per_dim = masked_action_mse(actions, teacher_action, mask)
        return loss, per_dim

    def minibatch_step(carry, idx, traj: _Rollout, hidden0):
        params, opt_state, safety_opt = carry
        take = lambda x: jnp.take(x, idx, axis=1)  # noqa: E731 - [T, N, ...] → [T, n, ...]
        (loss, _), grads = jax.value_and_grad(student_loss, has_aux=True)(
            params["student"], take(traj.obs), take(traj.first), take(traj.loss_mask),
            take(traj.teacher_action), jnp.take(hidden0, idx, axis=0))
        updates, opt_state = s_opt.update(grads, opt_state, params["student"])
        new_params = {**params, "student": optax.apply_updates(params["student"], updates)}
        metrics = {"loss": loss, "grad_norm": optax.tree.norm(grads)}
        if learn_safety:
            flat = lambda x: take(x).reshape((-1,) + x.shape[2:])  # noqa: E731
            batch = update_lib.SafetyBatch(critic_obs=flat(traj.critic_obs),
                                           next_critic_obs=flat(traj.step.final_critic_obs),
                                           cost=flat(traj.step.cost), terminated=flat(traj.step.terminated))
            s_params, s_target, safety_opt, s_metrics = update_lib.safety_update(
                params["safety"], params["safety_target"], safety_opt, jnp.float32(d.safety_learning_rate),
                safety_nets, batch, safety_cfg)
            new_params["safety"], new_params["safety_target"] = s_params, s_target
            metrics.update(s_metrics)
        return (new_params, opt_state, safety_opt), metrics

    def iteration(state: DistillState, plan: PlanArrays, teacher_policy: dict, schedule: jax.Array):
        rng, k_roll, k_perm = jax.random.split(state.rng, 3)
        beta = beta_at(state.iteration, schedule)
        env_state, hidden, percept, traj = rollout(state, plan, teacher_policy, k_roll, beta)
        step = traj.step
        ended = step.terminated | step.truncated
        # The curriculum (episode records, occupancy, resets) and the episode/* metrics see the
        # student's envs only; the teacher's probe envs give the teacher/* metrics.
        done = ended & student_envs
        probe_done = ended & probe

        # --- the student's error on the visited states, before the update ---------------------
        per_step_mse = jnp.mean(jnp.square(traj.student_action - traj.teacher_action), axis=-1)
        mse, per_dim = masked_action_mse(traj.student_action, traj.teacher_action, traj.loss_mask)

        # --- epochs × minibatches of envs ------------------------------------------------------
        perm = jax.random.permutation(k_perm, num_envs).reshape(num_mb, -1)

        def one_epoch(carry, _):
            return jax.lax.scan(lambda c, idx: minibatch_step(c, idx, traj, state.hidden), carry, perm)

        carry0 = (state.params, state.opt_state, state.safety_opt_state)
        (params, opt_state, safety_opt), learn = jax.lax.scan(one_epoch, carry0, None, length=d.epochs)
        learn = jax.tree.map(jnp.mean, learn)

        # --- episode records (the registry's distillation fields, learner/episode_fields.json:
        # action_mse, the episode-mean action MSE, where training has abs_gae; it rides in the
        # accumulator slot training uses for |GAE|) ---------------------------------------------
        tracking = step.reward_terms.get(TRACKING_TERM, jnp.zeros_like(step.reward))
        per_step = {"cvar": traj.cvar, "mean": traj.mean_readout, "abs_gae": per_step_mse,
                    "tracking": tracking}
        accumulators, episode_means, _ = episodes_lib.accumulate(state.accumulators, per_step, ended)
        info = step.episode
        fields = episodes_lib.record_fields("distill", info, step, episode_means)
        records, count = episodes_lib.compact_records(done, fields, capacity)
        off = jnp.int32(num_contexts)  # out of range: context_counts drops it
        teacher_stats = metrics_lib.episode_stats(step, info, probe_done, episode_means, dt)
        occupancy, resets = episodes_lib.context_counts(jnp.where(student_envs, step.context, off),
                                                        jnp.where(student_envs, step.reset_context, -1),
                                                        num_contexts)

        values = {
            "distill/action_mse": mse,
            "distill/action_mse_max_dim": jnp.max(per_dim),
            "distill/loss": learn["loss"],
            "distill/loss_masked_fraction": 1.0 - jnp.mean(traj.loss_mask.astype(jnp.float32)),
            "distill/beta": beta,
            "distill/teacher_action_fraction": jnp.mean(traj.used_teacher.astype(jnp.float32)),
            "distill/grad_norm": learn["grad_norm"],
            "distill/scan_missing_fraction": jnp.mean(traj.missing),
            "distill/probe_fraction": jnp.mean(probe.astype(jnp.float32)),
            "teacher/count": jnp.sum(probe_done.astype(jnp.float32)),
            **{f"teacher/{k}": v for k, v in teacher_stats.items() if k in TEACHER_STATS},
            "teacher/terrain_level": metrics_lib.masked_mean(step.level, jnp.broadcast_to(probe, step.level.shape)),
            **metrics_lib.rollout_metrics(step, traj, info, done, episode_means, learn, count, capacity,
                                          dt, reward_names, cost_names, envs=student_envs),
        }

        new_state = DistillState(params=params, opt_state=opt_state, safety_opt_state=safety_opt,
                                 env_state=env_state, hidden=hidden, perception=percept,
                                 accumulators=accumulators, iteration=state.iteration + 1, rng=rng)
        shape = (dims.t, dims.l, dims.b)
        out = IterationOutput(metrics=metrics_lib.assemble(values, names), episodes=records,
                              episode_count=count, occupancy=occupancy.reshape(shape),
                              resets=resets.reshape(shape))
        return new_state, out

    return iteration
