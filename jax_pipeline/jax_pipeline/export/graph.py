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
    if not layers:
        raise ValueError("an MLP needs at least one layer")
    inits, nodes = [], []
    x = obs_name
    for i, (kernel, bias) in enumerate(layers):
        kernel = np.asarray(kernel, np.float32)
        bias = np.asarray(bias, np.float32)
        if kernel.ndim != 2 or bias.shape != (kernel.shape[1],):
            raise ValueError(f"layer {i}: kernel {kernel.shape} and bias {bias.shape} do not match")
        last = i == len(layers) - 1
        w, b = f"layer{i}.kernel", f"layer{i}.bias"
        inits += [numpy_helper.from_array(kernel, w), numpy_helper.from_array(bias, b)]
        pre = "actions" if last else f"layer{i}.pre"
        nodes.append(helper.make_node("Gemm", [x, w, b], [pre], name=f"layer{i}.gemm"))
        if not last:
            x = f"layer{i}.out"
            nodes.append(helper.make_node("Elu", [pre], [x], name=f"layer{i}.elu", alpha=1.0))
    action_size = int(np.asarray(layers[-1][0]).shape[1])
    offset = np.asarray(action_offset, np.float32).reshape(action_size)
    inits += [
        numpy_helper.from_array(np.asarray([action_scale], np.float32), "action_scale"),
        numpy_helper.from_array(offset, "action_offset"),
    ]
    nodes += [
        helper.make_node("Mul", ["actions", "action_scale"], ["scaled_actions"], name="scale"),
        helper.make_node("Add", ["scaled_actions", "action_offset"], ["joint_pos_targets"], name="offset"),
    ]
    obs_size = int(np.asarray(layers[0][0]).shape[0])
    graph = helper.make_graph(
        nodes,
        "psc_policy",
        [_value_info(obs_name, obs_size)],
        [_value_info("actions", action_size), _value_info("joint_pos_targets", action_size)],
        initializer=inits,
        doc_string=doc,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name=PRODUCER)
    # Keep the IR version at what the opset needs, so older runtimes load the file.
    model.ir_version = 8
    return model
