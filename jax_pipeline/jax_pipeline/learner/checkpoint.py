"""Serializing the TrainingState and exporting the policy (docs/learner.md, "Checkpoint format").

A checkpoint directory (the `python/` part of RUN_DIR/checkpoints/iter_NNNNNN/) holds
- `state.msgpack`: flax.serialization msgpack of {"0": leaf_0, "1": leaf_1, ...}, the leaves of the
  whole TrainingState pytree in `jax.tree_util` flatten order (params, Adam states, learning rate,
  env state incl. its RNG and physics, episode accumulators, iteration, learner RNG) — exact bytes,
  so a restored run continues bitwise;
- `state.json`: format tag, API version, iteration, the treedef as text and every leaf's shape and
  dtype, checked against the restoring session before any byte is used.

A *compact* checkpoint (`run.compact_checkpoints = true`) leaves out the leaves for which
`drop(path)` is true — what the env can recompute from the rest (`env.checkpoint_drop`: MJX's
derived quantities, observations, per-env model fields): 17 MB instead of 225 MB at 8192 envs, so a
run dir can travel between short GPU jobs. Their metadata says `"dropped": true`; `restore_state`
fills them from the template and the env's `rebuild` recomputes them (`Session.restore`).

Flattening instead of `flax.serialization.to_state_dict` keeps this independent of which pytree
classes the env state uses (mjx.Data etc.); typed PRNG keys are stored as their key data.

An exported policy directory holds `policy.msgpack` (flax.serialization.to_bytes of the policy's
variables {"params": {"mlp": {"hidden_i": {kernel, bias}, "output": ...}, "log_std": f32[A]}}) and
`policy.json` (sizes, activation, action scale, default pose, observation layout).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

STATE_FORMAT = "psc-training-state-v1"


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt or written for a different configuration."""


def _is_key(x: Any) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _treedef_text(treedef: Any) -> str:
    """The treedef as text without object addresses (static pytree metadata such as MJX's
    array-hash wrappers prints as `<... object at 0x...>`, which differs between processes)."""
    return re.sub(r" at 0x[0-9a-fA-F]+", "", str(treedef))


def _leaf_meta(x: Any) -> dict:
    if _is_key(x):
        data = jax.random.key_data(x)
        return {"shape": list(data.shape), "dtype": str(data.dtype), "key_impl": str(jax.random.key_impl(x))}
    arr = np.asarray(x)
    return {"shape": list(arr.shape), "dtype": str(arr.dtype)}


def save_state(state: Any, path: str | Path, extra: dict | None = None,
               drop: Callable[[str], bool] | None = None) -> None:
    """Write `state` into the (existing, empty) directory `path`, without the leaves whose
    `jax.tree_util.keystr` path makes `drop` true."""
    path = Path(path)
    if not path.is_dir():
        raise CheckpointError(f"save: {path} is not an existing directory")
    if any(path.iterdir()):
        raise CheckpointError(f"save: {path} is not empty; give an empty directory")
    with_path, treedef = jax.tree_util.tree_flatten_with_path(state)
    dropped = [drop is not None and drop(jax.tree_util.keystr(p)) for p, _ in with_path]
    leaves = [x for _, x in with_path]
    kept = {i: x for i, x in enumerate(leaves) if not dropped[i]}
    host = jax.device_get({str(i): jax.random.key_data(x) if _is_key(x) else x for i, x in kept.items()})
    payload = {k: np.asarray(x) for k, x in host.items()}
    meta = {
        "format": STATE_FORMAT,
        "treedef": _treedef_text(treedef),
        "leaves": [{**_leaf_meta(x), **({"dropped": True} if d else {})} for x, d in zip(leaves, dropped)],
        "compact": any(dropped),
        **(extra or {}),
    }
    (path / "state.msgpack").write_bytes(serialization.msgpack_serialize(payload))
    (path / "state.json").write_text(json.dumps(meta, indent=1) + "\n")


def restore_state(template: Any, path: str | Path) -> Any:
    """Read a state written by `save_state`; `template` is a state of the same configuration (its
    structure, shapes and dtypes must match exactly). Leaves a compact checkpoint left out are the
    template's (see `dropped_leaves`)."""
    path = Path(path)
    meta_file, data_file = path / "state.json", path / "state.msgpack"
    for f in (meta_file, data_file):
        if not f.is_file():
            raise CheckpointError(f"restore: {f} is missing (not a learner checkpoint directory?)")
    try:
        meta = json.loads(meta_file.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"restore: {meta_file} is not valid JSON ({e})") from e
    if meta.get("format") != STATE_FORMAT:
        raise CheckpointError(
            f"restore: {meta_file} has format {meta.get('format')!r}, expected {STATE_FORMAT!r}"
        )
    if meta.get("params_only"):
        raise CheckpointError(
            f"restore: {path} holds parameters only (a shipped model): it can be evaluated, "
            "not resumed or trained on"
        )
    leaves, treedef = jax.tree_util.tree_flatten(template)
    if meta["treedef"] != _treedef_text(treedef) or len(meta["leaves"]) != len(leaves):
        raise CheckpointError(
            f"restore: {path} holds a state of a different structure ({len(meta['leaves'])} leaves, "
            f"this session has {len(leaves)}); was it written with another config or version?"
        )
    expected = [_leaf_meta(x) for x in leaves]
    for i, (want, got) in enumerate(zip(expected, meta["leaves"])):
        if want != {k: v for k, v in got.items() if k != "dropped"}:
            raise CheckpointError(
                f"restore: leaf {i} is {got} in the checkpoint but {want} in this session "
                "(different config: num_envs, network sizes, ...?)"
            )
    try:
        payload = serialization.msgpack_restore(data_file.read_bytes())
    except Exception as e:  # msgpack raises several unrelated types on corrupt input
        raise CheckpointError(f"restore: {data_file} is corrupt ({type(e).__name__}: {e})") from e
    restored = []
    for i, (leaf, want) in enumerate(zip(leaves, expected)):
        if meta["leaves"][i].get("dropped"):
            restored.append(leaf)
            continue
        arr = payload.get(str(i))
        if arr is None or list(np.shape(arr)) != want["shape"] or str(np.asarray(arr).dtype) != want["dtype"]:
            raise CheckpointError(f"restore: {data_file} leaf {i} is missing or malformed")
        if _is_key(leaf):
            restored.append(jax.random.wrap_key_data(jnp.asarray(arr), impl=jax.random.key_impl(leaf)))
        else:
            restored.append(jnp.asarray(arr))
    return jax.tree_util.tree_unflatten(treedef, restored)


def check_params_structure(template: Any, meta: dict, what: str) -> int:
    """The number of parameter leaves of ``template`` (a full state, or its ``jax.eval_shape``)
    after checking that the saved state's ``meta`` (its state.json) has the template's structure up
    to the end of the params subtree — the state's leading field, so those are the saved leaves
    0 … n−1. The rest (the optimizer; the env state, whose mjx.Data fields change with the MuJoCo
    version) is not compared: what reads only the parameters reads a state saved under another
    MuJoCo too. Raises CheckpointError naming ``what``."""
    with_path, treedef = jax.tree_util.tree_flatten_with_path(template)
    n_params = len(jax.tree_util.tree_leaves(template.params))
    if any(p[0] != jax.tree_util.GetAttrKey("params") for p, _ in with_path[:n_params]):
        raise CheckpointError("the state template does not flatten its params first")
    full_text = _treedef_text(treedef)
    params_text = _treedef_text(jax.tree_util.tree_structure(template.params))
    params_text = params_text.removeprefix("PyTreeDef(").removesuffix(")")
    at = full_text.find(params_text)
    if (at < 0 or not str(meta.get("treedef", "")).startswith(full_text[: at + len(params_text)])
            or len(meta.get("leaves", [])) < n_params):
        raise CheckpointError(f"{what} holds a training state of a different structure than this "
                              "config builds — use the run's own config.resolved.toml")
    return n_params


def params_only(template: Any, src: str | Path, dst: str | Path) -> dict:
    """Copy the checkpoint in `src` into the (existing, empty) directory `dst` keeping only the
    parameters (policy, value, safety critic and its target): a shipped model, a few MB (of a
    checkpoint saved under another MuJoCo too: see `check_params_structure`). The other
    leaves are marked dropped and `state.json` says `"params_only": true`, so `restore_state`
    refuses it (nothing to resume from) while evaluation, which reads parameters only, loads it.
    `template` is a full state (or its `jax.eval_shape`) of the checkpoint's config."""
    src, dst = Path(src), Path(dst)
    meta = json.loads((src / "state.json").read_text())
    if meta.get("format") != STATE_FORMAT:
        raise CheckpointError(f"{src}/state.json has format {meta.get('format')!r}, expected {STATE_FORMAT!r}")
    keep = set(range(check_params_structure(template, meta, str(src))))
    payload = serialization.msgpack_restore((src / "state.msgpack").read_bytes())
    missing = [i for i in keep if str(i) not in payload or meta["leaves"][i].get("dropped")]
    if missing:
        raise CheckpointError(f"{src} lacks parameter leaves {missing[:5]}")
    if any(dst.iterdir()):
        raise CheckpointError(f"params_only: {dst} is not empty")
    kept = {str(i): payload[str(i)] for i in sorted(keep)}
    leaves = [{**m, **({} if i in keep else {"dropped": True})} for i, m in enumerate(meta["leaves"])]
    out = {**meta, "leaves": leaves, "compact": True, "params_only": True}
    (dst / "state.msgpack").write_bytes(serialization.msgpack_serialize(kept))
    (dst / "state.json").write_text(json.dumps(out, indent=1) + "\n")
    nbytes = sum(np.asarray(v).nbytes for v in kept.values())
    return {"leaves": len(kept), "bytes": int(nbytes)}


def is_compact(path: str | Path) -> bool:
    """Whether the checkpoint in `path` left out recomputable leaves (see `save_state`)."""
    try:
        return bool(json.loads((Path(path) / "state.json").read_text()).get("compact", False))
    except (OSError, json.JSONDecodeError):
        return False
