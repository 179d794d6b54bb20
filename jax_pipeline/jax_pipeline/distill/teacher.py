"""The teacher: a trained run's policy (deterministic mean) and safety critic, frozen in a file.

`psc distill` copies the teacher's parameters out of its checkpoint once (:func:`extract`) into
``STUDENT_RUN/teacher/params.msgpack`` (flax msgpack of {"policy", "safety", "safety_target"},
numpy leaves) plus ``teacher.json`` (sizes); the student's sessions read that file
(:func:`load`), so a student run dir does not depend on the teacher's run dir staying in place.

The teacher acts on its own observation of the state *without* corruption: the clean policy terms,
which are the first 235 entries of the env's critic observation (env.observations.critic_terms).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from jax_pipeline import config as config_lib
from jax_pipeline.env import observations
from jax_pipeline.learner import checkpoint as ckpt_lib
from jax_pipeline.learner import networks as nets

PARAMS_FILE = "params.msgpack"
META_FILE = "teacher.json"
TEACHER_FORMAT = "psc-teacher-v1"
ACTION_SIZE = 12


def _params_template(cfg: config_lib.Config) -> dict:
    networks = nets.make_networks(cfg, observations.POLICY_OBS_SIZE, observations.CRITIC_OBS_SIZE,
                                  ACTION_SIZE)
    return jax.eval_shape(lambda: nets.init_params(networks, jax.random.PRNGKey(0)))


def extract(teacher_config_json: str, state_dir: str | Path, out_dir: str | Path) -> dict:
    """Read the parameters of the teacher checkpoint ``state_dir`` (a checkpoint's ``python/``,
    full, compact or parameters-only) and write them into the existing empty ``out_dir``.

    The params are the leading leaves of a saved TrainingState (it flattens ``params`` first, in
    sorted key order); each is checked against the shapes the teacher's config builds. Raises
    ConfigError for a teacher whose networks do not fit this env's observation layout."""
    cfg = config_lib.from_json(teacher_config_json)
    if cfg.distill is not None:
        raise config_lib.ConfigError("the teacher is itself a student (its config has [distill]); "
                                     "distill from a trained teacher run")
    state_dir, out_dir = Path(state_dir), Path(out_dir)
    meta = json.loads((state_dir / "state.json").read_text())
    if meta.get("format") != ckpt_lib.STATE_FORMAT:
        raise ckpt_lib.CheckpointError(f"{state_dir}/state.json has format {meta.get('format')!r}")
    template = _params_template(cfg)
    leaves, treedef = jax.tree_util.tree_flatten(template)
    saved = meta["leaves"]
    if len(saved) < len(leaves):
        raise config_lib.ConfigError(f"{state_dir} holds {len(saved)} leaves, fewer than the "
                                     f"{len(leaves)} parameters its config builds")
    for i, leaf in enumerate(leaves):
        want = {"shape": list(leaf.shape), "dtype": str(leaf.dtype)}
        got = {k: saved[i].get(k) for k in ("shape", "dtype")}
        if got != want or saved[i].get("dropped"):
            raise config_lib.ConfigError(
                f"teacher checkpoint {state_dir}: parameter leaf {i} is {got}, its config builds "
                f"{want} — a teacher of another observation layout or network, or not a training state")
    payload = serialization.msgpack_restore((state_dir / "state.msgpack").read_bytes())
    params = jax.tree_util.tree_unflatten(treedef, [np.asarray(payload[str(i)]) for i in range(len(leaves))])
    params = {k: params[k] for k in ("policy", "safety", "safety_target")}
    (out_dir / PARAMS_FILE).write_bytes(serialization.msgpack_serialize(params))
    info = {
        "format": TEACHER_FORMAT,
        "obs_size": observations.POLICY_OBS_SIZE,
        "critic_obs_size": observations.CRITIC_OBS_SIZE,
        "action_size": ACTION_SIZE,
        "policy_hidden": list(cfg.ppo.hidden),
        "safety_critic": None if params["safety"] is None else {
            "hidden": list(cfg.safety_critic.hidden), "num_quantiles": cfg.safety_critic.num_quantiles},
        "iteration": meta.get("iteration"),
    }
    (out_dir / META_FILE).write_text(json.dumps(info, indent=1) + "\n")
    return info


def load(teacher_dir: str | Path) -> dict:
    """{"policy", "safety", "safety_target"} as device arrays (safety ones None without a critic)."""
    path = Path(teacher_dir) / PARAMS_FILE
    if not path.is_file():
        raise ckpt_lib.CheckpointError(f"{path} is missing: a student run dir holds its teacher there")
    params = serialization.msgpack_restore(path.read_bytes())
    out = {}
    for k in ("policy", "safety", "safety_target"):
        v = params.get(k)
        out[k] = None if v is None else jax.tree.map(jnp.asarray, v)
    return out


def teacher_action(policy_params: dict, critic_obs: jax.Array) -> jax.Array:
    """The teacher's deterministic action (Gaussian mean) on its clean observation of the state."""
    return nets.policy_apply(policy_params, critic_obs[..., : observations.POLICY_OBS_SIZE],
                             deterministic=True)
