"""The policies the exporter knows: one interface, one implementation per kind of network.

An :class:`ExportablePolicy` gives the exporter everything it needs and nothing else:

- ``jax_step(obs, state) -> (outputs, state)``: the reference, as the training code computes it;
  ``outputs`` maps each ONNX output name (``actions``, ``joint_pos_targets``) to f32[N, A];
  ``state`` is a dict of the recurrent state (empty for a feed-forward policy);
- ``onnx_model()``: the graph; its inputs are ``obs`` plus one input per ``state_inputs`` entry,
  its outputs the ``outputs`` names plus, for each state input ``x``, the next state ``x_out``;
- ``initial_state(batch)``: the recurrent state at an episode start (zeros);
- ``tensors()``: the raw weights by name (written as safetensors);
- ``describe()``: the architecture for ``policy.json``.

:class:`TeacherMLP` is the PPO teacher. A recurrent (e.g. distilled student) policy implements the
same interface with a non-empty ``state_inputs`` (hidden state f32[N, H] in and out), and
``export.verify`` / ``export.write_export`` handle it unchanged.
"""

from __future__ import annotations

import abc
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import onnx

from jax_pipeline.export import graph
from jax_pipeline.learner import networks as nets


class ExportablePolicy(abc.ABC):
    """One policy as the exporter sees it (see the module docstring)."""

    kind: str
    obs_size: int
    action_size: int
    # (name, width) of each recurrent state tensor; () for a feed-forward policy.
    state_inputs: tuple[tuple[str, int], ...] = ()
    output_names: tuple[str, ...] = ("actions", "joint_pos_targets")

    @abc.abstractmethod
    def jax_step(self, obs: jax.Array, state: dict[str, jax.Array]) -> tuple[dict[str, jax.Array], dict[str, jax.Array]]:
        """(outputs by name f32[N, A], next state) for observations f32[N, obs_size]."""

    @abc.abstractmethod
    def onnx_model(self) -> onnx.ModelProto:
        """The ONNX graph of ``jax_step``."""

    @abc.abstractmethod
    def tensors(self) -> dict[str, np.ndarray]:
        """The weights by name (float32 numpy arrays)."""

    @abc.abstractmethod
    def describe(self) -> dict[str, Any]:
        """Architecture metadata for policy.json."""

    def initial_state(self, batch: int) -> dict[str, np.ndarray]:
        return {name: np.zeros((batch, width), np.float32) for name, width in self.state_inputs}


class TeacherMLP(ExportablePolicy):
    """The PPO teacher: the Gaussian policy's mean MLP (``learner.networks.GaussianPolicy``).

    ``params`` is the policy's variables dict as the TrainingState holds it
    (``{"params": {"mlp": {"hidden_i": {kernel, bias}, "output": ...}, "log_std": f32[A]}}``).
    The policy acts on raw observations: the learner has no observation normalizer, so the graph
    has none either.
    """

    kind = "mlp_teacher"

    def __init__(self, params: dict, action_scale: float, default_joint_pos: np.ndarray):
        self.params = jax.tree.map(lambda x: np.asarray(x, np.float32), jax.device_get(params))
        mlp = self.params["params"]["mlp"]
        self.hidden = nets._hidden_sizes(mlp)
        self.layer_names = [f"hidden_{i}" for i in range(len(self.hidden))] + ["output"]
        self.obs_size = int(mlp[self.layer_names[0]]["kernel"].shape[0])
        self.action_size = int(mlp["output"]["kernel"].shape[1])
        self.action_scale = float(action_scale)
        self.default_joint_pos = np.asarray(default_joint_pos, np.float32).reshape(self.action_size)

    def layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        mlp = self.params["params"]["mlp"]
        return [(mlp[n]["kernel"], mlp[n]["bias"]) for n in self.layer_names]

    def jax_step(self, obs, state):
        mean = nets.policy_apply(self.params, jnp.asarray(obs, jnp.float32), deterministic=True)
        targets = jnp.asarray(self.default_joint_pos) + self.action_scale * mean
        return {"actions": mean, "joint_pos_targets": targets}, state

    def onnx_model(self) -> onnx.ModelProto:
        return graph.mlp_policy_model(
            self.layers(), self.action_scale, self.default_joint_pos,
            doc="PSC teacher policy: deterministic action (Gaussian mean) of raw observations",
        )

    def tensors(self) -> dict[str, np.ndarray]:
        out = {}
        for name, (kernel, bias) in zip(self.layer_names, self.layers()):
            out[f"mlp.{name}.kernel"] = kernel
            out[f"mlp.{name}.bias"] = bias
        out["log_std"] = self.params["params"]["log_std"]
        return out

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "recurrent": False,
            "state_inputs": [],
            "hidden": list(self.hidden),
            "activation": "elu",
            "layers": [f"mlp.{n}" for n in self.layer_names],
            "layer_rule": "y = x @ kernel + bias, elu after every layer but the last",
            "output": "deterministic action = the Gaussian's mean; std = exp(log_std) (training only)",
            "log_std": self.params["params"]["log_std"].tolist(),
        }
