"""Deployable policy exports (`psc export`): ONNX graph, raw weights, metadata, and their verification.

The boundary between the parts (docs/export.md):

- :mod:`.policies` — an :class:`~.policies.ExportablePolicy` is one policy as the exporter sees
  it: a JAX step function ``(obs, state) -> (outputs, state)``, its ONNX graph, its named weight
  tensors and a description. :class:`~.policies.TeacherMLP` is the PPO teacher (stateless MLP),
  :class:`~.policies.GRUStudent` the distilled student, whose ``state_inputs`` name its hidden
  state; its ONNX graph takes the state as an input and returns the next state as an output, and
  verification threads it through time.
- :mod:`.graph` — ONNX graphs built with ``onnx.helper`` from numpy weights.
- :mod:`.verify` — ``onnx.checker`` plus onnxruntime against the JAX policy on recorded
  observations; :class:`~.verify.ExportVerificationError` carries the numbers.
- :mod:`.bundle` — writes ``policy.onnx``, ``policy.safetensors`` and ``policy.json`` into a
  directory, after verification succeeded (nothing is written otherwise).
"""

from jax_pipeline.export.bundle import write_export
from jax_pipeline.export.policies import ExportablePolicy, GRUStudent, TeacherMLP
from jax_pipeline.export.verify import ExportVerificationError, verify

__all__ = ["ExportVerificationError", "ExportablePolicy", "GRUStudent", "TeacherMLP", "verify", "write_export"]
