"""ONNX graphs of the exported policies, built with ``onnx.helper`` from numpy weights.

Every graph has a dynamic leading batch axis named ``batch`` and float32 tensors throughout. The
weights are graph initializers (no external data), so ``policy.onnx`` is self-contained.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

# Opset 17 is read by every onnxruntime since 1.12 and by the common embedded runtimes.
OPSET = 17
PRODUCER = "psc"


def _value_info(name: str, width: int) -> onnx.ValueInfoProto:
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, ["batch", width])


def _dense_layers(layers: Sequence[tuple[np.ndarray, np.ndarray]], x: str, prefix: str, out: str,
                  inits: list, nodes: list) -> int:
    """Append the nodes of an ELU MLP (``y = x @ kernel + bias``, ELU with α = 1 after every layer
    but the last) reading ``x`` and writing ``out``; returns the output width."""
    if not layers:
        raise ValueError("an MLP needs at least one layer")
    for i, (kernel, bias) in enumerate(layers):
        kernel = np.asarray(kernel, np.float32)
        bias = np.asarray(bias, np.float32)
        if kernel.ndim != 2 or bias.shape != (kernel.shape[1],):
            raise ValueError(f"layer {i}: kernel {kernel.shape} and bias {bias.shape} do not match")
        last = i == len(layers) - 1
        w, b = f"{prefix}layer{i}.kernel", f"{prefix}layer{i}.bias"
        inits += [numpy_helper.from_array(kernel, w), numpy_helper.from_array(bias, b)]
        pre = out if last else f"{prefix}layer{i}.pre"
        nodes.append(helper.make_node("Gemm", [x, w, b], [pre], name=f"{prefix}layer{i}.gemm"))
        if not last:
            x = f"{prefix}layer{i}.out"
            nodes.append(helper.make_node("Elu", [pre], [x], name=f"{prefix}layer{i}.elu", alpha=1.0))
    return int(np.asarray(layers[-1][0]).shape[1])


def _action_targets(action_size: int, action_scale: float, action_offset: np.ndarray,
                    inits: list, nodes: list) -> None:
    """``joint_pos_targets = action_offset + action_scale · actions``."""
    offset = np.asarray(action_offset, np.float32).reshape(action_size)
    inits += [
        numpy_helper.from_array(np.asarray([action_scale], np.float32), "action_scale"),
        numpy_helper.from_array(offset, "action_offset"),
    ]
    nodes += [
        helper.make_node("Mul", ["actions", "action_scale"], ["scaled_actions"], name="scale"),
        helper.make_node("Add", ["scaled_actions", "action_offset"], ["joint_pos_targets"], name="offset"),
    ]


def _model(nodes: list, inits: list, inputs: list, outputs: list, doc: str) -> onnx.ModelProto:
    graph = helper.make_graph(nodes, "psc_policy", inputs, outputs, initializer=inits, doc_string=doc)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name=PRODUCER)
    # Keep the IR version at what the opset needs, so older runtimes load the file.
    model.ir_version = 8
    return model


def mlp_policy_model(
    layers: Sequence[tuple[np.ndarray, np.ndarray]],
    action_scale: float,
    action_offset: np.ndarray,
    *,
    activation: str = "elu",
    obs_name: str = "obs",
    doc: str = "",
) -> onnx.ModelProto:
    """A feed-forward policy: ``obs f32[batch, O]`` → ``actions f32[batch, A]`` (the network's
    output, the Gaussian mean) and ``joint_pos_targets = action_offset + action_scale · actions``.

    ``layers`` are ``(kernel f32[in, out], bias f32[out])`` in order, ``y = x @ kernel + bias``,
    with ``activation`` after every layer but the last (``elu`` with α = 1, as ``flax.linen.elu``).
    """
    if activation != "elu":
        raise ValueError(f"unsupported activation {activation!r} (the learner's MLPs use elu)")
    inits: list = []
    nodes: list = []
    action_size = _dense_layers(layers, obs_name, "", "actions", inits, nodes)
    _action_targets(action_size, action_scale, action_offset, inits, nodes)
    obs_size = int(np.asarray(layers[0][0]).shape[0])
    return _model(nodes, inits, [_value_info(obs_name, obs_size)],
                  [_value_info("actions", action_size), _value_info("joint_pos_targets", action_size)], doc)


GRU_GATES = ("ir", "iz", "in", "hr", "hz", "hn")


def gru_policy_model(
    gru: dict[str, dict[str, np.ndarray]],
    head: Sequence[tuple[np.ndarray, np.ndarray]],
    action_scale: float,
    action_offset: np.ndarray,
    *,
    obs_name: str = "obs",
    hidden_in: str = "hidden_in",
    hidden_out: str = "hidden_out",
    doc: str = "",
) -> onnx.ModelProto:
    """A recurrent policy: a GRU cell with ``flax.linen.GRUCell``'s equations, then an ELU MLP head
    on ``[obs, h']``. Inputs ``obs f32[batch, O]`` and ``hidden_in f32[batch, H]``; outputs
    ``actions``, ``joint_pos_targets`` (as :func:`mlp_policy_model`) and ``hidden_out f32[batch, H]``.

    ``gru`` holds flax's dense layers by name, ``{"ir"|"iz"|"in": {kernel f32[O, H], bias f32[H]},
    "hr"|"hz": {kernel f32[H, H]}, "hn": {kernel f32[H, H], bias f32[H]}}``::

        r  = σ(x·W_ir + b_ir + h·W_hr)
        z  = σ(x·W_iz + b_iz + h·W_hz)
        n  = tanh(x·W_in + b_in + r ⊙ (h·W_hn + b_hn))
        h' = (1 − z) ⊙ n + z ⊙ h

    Built from MatMul/Gemm and elementwise ops in that order, so a runtime evaluates the same
    float32 expression as JAX. (ONNX's own ``GRU`` operator with ``linear_before_reset = 1`` and
    zero recurrence biases for r and z is the same function, but its kernels differ per runtime.)
    """
    missing = [g for g in GRU_GATES if g not in gru]
    if missing:
        raise ValueError(f"GRU parameters lack {missing}")
    w = {g: np.asarray(gru[g]["kernel"], np.float32) for g in GRU_GATES}
    obs_size, hidden = w["ir"].shape
    for g in GRU_GATES:
        want = (obs_size if g.startswith("i") else hidden, hidden)
        if w[g].shape != want:
            raise ValueError(f"GRU kernel {g}: shape {w[g].shape}, expected {want}")
    inits: list = [numpy_helper.from_array(w[g], f"gru.{g}.kernel") for g in GRU_GATES]
    for g in ("ir", "iz", "in", "hn"):
        b = np.asarray(gru[g]["bias"], np.float32)
        if b.shape != (hidden,):
            raise ValueError(f"GRU bias {g}: shape {b.shape}, expected ({hidden},)")
        inits.append(numpy_helper.from_array(b, f"gru.{g}.bias"))
    inits.append(numpy_helper.from_array(np.ones(1, np.float32), "gru.one"))
    x, h = obs_name, hidden_in

    def node(op, ins, out):
        nodes.append(helper.make_node(op, ins, [out], name=out))
        return out

    nodes: list = []
    gates = {}
    for g in ("r", "z"):
        xi = node("Gemm", [x, f"gru.i{g}.kernel", f"gru.i{g}.bias"], f"gru.x{g}")
        hi = node("MatMul", [h, f"gru.h{g}.kernel"], f"gru.h{g}")
        gates[g] = node("Sigmoid", [node("Add", [xi, hi], f"gru.{g}.pre")], f"gru.{g}")
    xn = node("Gemm", [x, "gru.in.kernel", "gru.in.bias"], "gru.xn")
    hn = node("Gemm", [h, "gru.hn.kernel", "gru.hn.bias"], "gru.hn")
    n = node("Tanh", [node("Add", [xn, node("Mul", [gates["r"], hn], "gru.r_hn")], "gru.n.pre")], "gru.n")
    keep = node("Mul", [node("Sub", ["gru.one", gates["z"]], "gru.one_minus_z"), n], "gru.new_part")
    node("Add", [keep, node("Mul", [gates["z"], h], "gru.old_part")], hidden_out)
    node("Concat", [x, hidden_out], "head.in")
    nodes[-1].attribute.append(helper.make_attribute("axis", 1))
    action_size = _dense_layers(head, "head.in", "head.", "actions", inits, nodes)
    _action_targets(action_size, action_scale, action_offset, inits, nodes)
    return _model(
        nodes, inits, [_value_info(obs_name, obs_size), _value_info(hidden_in, hidden)],
        [_value_info("actions", action_size), _value_info("joint_pos_targets", action_size),
         _value_info(hidden_out, hidden)], doc)
