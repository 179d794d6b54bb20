"""Verification of an ONNX export against the JAX policy it was made from.

Two checks, both required before anything is written (``bundle.write_export``):

1. ``onnx.checker.check_model(full_check=True)``: the graph is well-formed and its shapes infer;
2. onnxruntime (CPU) against ``policy.jax_step`` on recorded observations ``obs f32[T, N, O]``
   (T steps of N envs): the time axis is walked in order and a recurrent policy's state is fed
   back on both sides (each side its own: ONNX's ``*_out`` into ONNX, JAX's into JAX), reset to
   the initial state where an episode starts (``episode_starts``), so the same function verifies
   feed-forward and recurrent policies. Every output (and every next state) must agree within
   ``tolerance`` in max absolute difference.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
import onnx

from jax_pipeline.export.policies import ExportablePolicy

DEFAULT_TOLERANCE = 1e-5
MIN_OBSERVATIONS = 1000


class ExportVerificationError(RuntimeError):
    """The export does not reproduce the JAX policy (or is not a valid ONNX model)."""


def _session(model_bytes: bytes):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    return ort.InferenceSession(model_bytes, sess_options=opts, providers=["CPUExecutionProvider"])


def verify(
    model: onnx.ModelProto,
    policy: ExportablePolicy,
    obs: np.ndarray,
    tolerance: float = DEFAULT_TOLERANCE,
    min_observations: int = MIN_OBSERVATIONS,
    episode_starts: np.ndarray | None = None,
) -> dict[str, Any]:
    """Check ``model`` against ``policy`` on ``obs`` f32[T, N, O]; returns the report (for
    policy.json) or raises :class:`ExportVerificationError` with the numbers. ``episode_starts``
    bool[T, N]: observation t of env n opens an episode, its state is reset before it (a
    recurrent policy's deployment rule; None: only at t = 0)."""
    import onnxruntime as ort

    obs = np.asarray(obs, np.float32)
    if obs.ndim != 3 or obs.shape[-1] != policy.obs_size:
        raise ValueError(f"verification observations must be [T, N, {policy.obs_size}], got {obs.shape}")
    steps, batch = obs.shape[:2]
    count = steps * batch
    if episode_starts is not None:
        episode_starts = np.asarray(episode_starts, bool)
        if episode_starts.shape != (steps, batch):
            raise ValueError(f"episode_starts must be [{steps}, {batch}], got {episode_starts.shape}")
    if count < min_observations:
        raise ExportVerificationError(
            f"only {count} observations to verify the export on; at least {min_observations} are needed")
    if not np.all(np.isfinite(obs)):
        raise ExportVerificationError("the verification observations contain NaN or Inf")
    try:
        onnx.checker.check_model(model, full_check=True)
    except (onnx.checker.ValidationError, onnx.shape_inference.InferenceError) as e:
        raise ExportVerificationError(f"onnx.checker rejects the graph: {e}") from e
    model_bytes = model.SerializeToString()
    try:
        sess = _session(model_bytes)
    except Exception as e:  # noqa: BLE001 - onnxruntime raises its own exception types
        raise ExportVerificationError(f"onnxruntime cannot load the graph: {type(e).__name__}: {e}") from e

    state_names = [name for name, _ in policy.state_inputs]
    want_inputs = ["obs", *state_names]
    state_outputs = list(policy.state_outputs)
    want_outputs = [*policy.output_names, *state_outputs]
    got_inputs = [i.name for i in sess.get_inputs()]
    got_outputs = [o.name for o in sess.get_outputs()]
    if got_inputs != want_inputs or got_outputs != want_outputs:
        raise ExportVerificationError(
            f"the graph has inputs {got_inputs} and outputs {got_outputs}; expected {want_inputs} "
            f"and {want_outputs}")

    step_fn = jax.jit(policy.jax_step)
    initial = {k: np.asarray(v) for k, v in policy.initial_state(batch).items()}
    jax_state, ort_state = dict(initial), dict(initial)
    worst = {name: 0.0 for name in want_outputs}
    nonfinite = 0
    resets = 0
    for t in range(steps):
        if episode_starts is not None and t > 0 and state_names and episode_starts[t].any():
            start = episode_starts[t][:, None]
            resets += int(episode_starts[t].sum())
            jax_state = {n: np.where(start, initial[n], jax_state[n]) for n in state_names}
            ort_state = {n: np.where(start, initial[n], ort_state[n]) for n in state_names}
        ref, jax_state = step_fn(obs[t], jax_state)
        ref = {k: np.asarray(v) for k, v in ref.items()}
        jax_state = {k: np.asarray(v) for k, v in jax_state.items()}
        got = sess.run(want_outputs, {"obs": obs[t], **ort_state})
        got = dict(zip(want_outputs, got))
        ort_state = {n: got[o] for n, o in zip(state_names, state_outputs)}
        expected = {**ref, **{o: jax_state[n] for n, o in zip(state_names, state_outputs)}}
        for name in want_outputs:
            if got[name].shape != expected[name].shape:
                raise ExportVerificationError(
                    f"output {name}: onnxruntime gives shape {got[name].shape}, JAX {expected[name].shape}")
            diff = np.abs(got[name].astype(np.float64) - expected[name].astype(np.float64))
            nonfinite += int(np.sum(~np.isfinite(diff)))
            worst[name] = max(worst[name], float(np.nanmax(diff)) if diff.size else 0.0)
    report = {
        "observations": int(count),
        "steps": int(steps),
        "batch": int(batch),
        "tolerance": float(tolerance),
        **({"state_resets": resets} if state_names else {}),
        "max_abs_diff": worst,
        "onnx_checker": "passed",
        "onnxruntime": ort.__version__,
        "onnx": onnx.__version__,
    }
    failed = {k: v for k, v in worst.items() if not v <= tolerance}
    if nonfinite or failed:
        numbers = ", ".join(f"{k} {v:.3g}" for k, v in worst.items())
        raise ExportVerificationError(
            f"onnxruntime does not reproduce the JAX policy on {count} observations: max abs "
            f"difference {numbers} (tolerance {tolerance:g})"
            + (f"; {nonfinite} non-finite differences" if nonfinite else "")
            + "; nothing was written")
    return report
