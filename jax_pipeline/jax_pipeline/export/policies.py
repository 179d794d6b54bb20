"""The policies the exporter knows: one interface, one implementation per kind of network.

An :class:`ExportablePolicy` gives the exporter everything it needs and nothing else:

- ``jax_step(obs, state) -> (outputs, state)``: the reference, as the training code computes it;
  ``outputs`` maps each ONNX output name (``actions``, ``joint_pos_targets``) to f32[N, A];
  ``state`` is a dict of the recurrent state (empty for a feed-forward policy);
- ``onnx_model()``: the graph; its inputs are ``obs`` plus one input per ``state_inputs`` entry,
  its outputs the ``outputs`` names plus, for each state input, the next state
  (:func:`state_output_name`: ``x_in`` → ``x_out``, any other ``x`` → ``x_out``);
- ``initial_state(batch)``: the recurrent state at an episode start (zeros);
- ``tensors()``: the raw weights by name (written as safetensors);
- ``describe()``: the architecture for ``policy.json``.

:class:`TeacherMLP` is the PPO teacher; :class:`GRUStudent` the distilled student (``psc
distill``), whose ``state_inputs`` is its GRU hidden state (``hidden_in`` f32[N, H] in,
``hidden_out`` out). ``export.verify`` / ``export.write_export`` handle both the same way.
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


def state_output_name(name: str) -> str:
    """The ONNX output carrying the next value of the state input ``name``."""
    return (name[:-3] if name.endswith("_in") else name) + "_out"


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

    @property
    def state_outputs(self) -> tuple[str, ...]:
        return tuple(state_output_name(name) for name, _ in self.state_inputs)


class TeacherMLP(ExportablePolicy):
    """The PPO teacher: the Gaussian policy's mean MLP (``learner.networks.GaussianPolicy``).

    ``params`` is the policy's variables dict as the TrainingState holds it
    (``{"params": {"mlp": {"hidden_i": {kernel, bias}, "output": ...}, "log_std": f32[A]}}``, or
    ``"std"`` for ``ppo.std_param = "scalar"``; the export writes log σ either way).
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
        out["log_std"] = np.asarray(nets.policy_log_std(self.params), np.float32)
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
            "log_std": np.asarray(nets.policy_log_std(self.params), np.float32).tolist(),
        }


class GRUStudent(ExportablePolicy):
    """The distilled student (``distill.student.StudentPolicy``): a ``flax.linen.GRUCell`` hidden
    state updated from the student observation, then an ELU MLP head on ``[obs, h']``.

    ``params`` is the student's variables dict (``{"params": {"gru": {ir, iz, in, hr, hz, hn},
    "head": {"hidden_i", "output"}}}``); the reference step is the deployment boundary
    ``distill.student.student_apply``. The state is ``hidden_in`` f32[N, H], zeros at an episode
    start; the graph returns ``hidden_out`` for the next step.
    """

    kind = "gru_student"

    def __init__(self, params: dict, action_scale: float, default_joint_pos: np.ndarray):
        from jax_pipeline.distill import student as student_lib

        self.params = jax.tree.map(lambda x: np.asarray(x, np.float32), jax.device_get(params))
        self.module = student_lib.student_from_params(self.params)
        p = self.params["params"]
        self.gru_size = int(self.module.gru_size)
        self.head_hidden = list(self.module.head_hidden)
        self.head_names = [f"hidden_{i}" for i in range(len(self.head_hidden))] + ["output"]
        self.obs_size = int(p["gru"]["ir"]["kernel"].shape[0])
        self.action_size = int(self.module.action_size)
        self.state_inputs = (("hidden_in", self.gru_size),)
        self.action_scale = float(action_scale)
        self.default_joint_pos = np.asarray(default_joint_pos, np.float32).reshape(self.action_size)

    def head_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        head = self.params["params"]["head"]
        return [(head[n]["kernel"], head[n]["bias"]) for n in self.head_names]

    def jax_step(self, obs, state):
        from jax_pipeline.distill import student as student_lib

        action, hidden = student_lib.student_apply(self.params, jnp.asarray(obs, jnp.float32),
                                                   jnp.asarray(state["hidden_in"], jnp.float32))
        targets = jnp.asarray(self.default_joint_pos) + self.action_scale * action
        return {"actions": action, "joint_pos_targets": targets}, {"hidden_in": hidden}

    def onnx_model(self) -> onnx.ModelProto:
        return graph.gru_policy_model(
            self.params["params"]["gru"], self.head_layers(), self.action_scale, self.default_joint_pos,
            doc="PSC distilled student: GRU belief state + MLP head on the student observation; "
                "feed hidden_out back as hidden_in, zeros at an episode start",
        )

    def tensors(self) -> dict[str, np.ndarray]:
        gru = self.params["params"]["gru"]
        out = {}
        for gate in graph.GRU_GATES:
            for leaf in ("kernel", "bias"):
                if leaf in gru[gate]:
                    out[f"gru.{gate}.{leaf}"] = gru[gate][leaf]
        for name, (kernel, bias) in zip(self.head_names, self.head_layers()):
            out[f"head.{name}.kernel"] = kernel
            out[f"head.{name}.bias"] = bias
        return out

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "recurrent": True,
            "state_inputs": [[name, width] for name, width in self.state_inputs],
            "state_outputs": list(self.state_outputs),
            "gru_size": self.gru_size,
            "gru": "flax.linen.GRUCell: r = σ(x·W_ir + b_ir + h·W_hr), z = σ(x·W_iz + b_iz + h·W_hz), "
                   "n = tanh(x·W_in + b_in + r ⊙ (h·W_hn + b_hn)), h' = (1 − z) ⊙ n + z ⊙ h",
            "head_hidden": self.head_hidden,
            "head_input": "[obs, h'] (the observation, then the updated hidden state)",
            "activation": "elu",
            "layers": [f"gru.{g}" for g in graph.GRU_GATES] + [f"head.{n}" for n in self.head_names],
            "layer_rule": "y = x @ kernel + bias (gru.hr and gru.hz have no bias); elu after every "
                          "head layer but the last",
            "output": "deterministic action (the head's output)",
        }
