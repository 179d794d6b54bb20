"""Deployable policy exports (`psc export`): ONNX graph, raw weights, metadata, and their verification.

The boundary between the parts (docs/export.md):

- :mod:`.policies` — an :class:`~.policies.ExportablePolicy` is one policy as the exporter sees
  it: a JAX step function ``(obs, state) -> (outputs, state)``, its ONNX graph, its named weight
  tensors and a description. :class:`~.policies.TeacherMLP` is the PPO teacher (stateless MLP). A
  recurrent policy is another implementation of the same interface whose ``state_inputs`` name
  its hidden state; the ONNX graph then takes the state as inputs and returns the next state as
  outputs, and verification threads it through time.
- :mod:`.graph` — ONNX graphs built with ``onnx.helper`` from numpy weights.
- :mod:`.verify` — ``onnx.checker`` plus onnxruntime against the JAX policy on recorded
  observations; :class:`~.verify.ExportVerificationError` carries the numbers.
- :mod:`.bundle` — writes ``policy.onnx``, ``policy.safetensors`` and ``policy.json`` into a
  directory, after verification succeeded (nothing is written otherwise).
"""

from jax_pipeline.export.bundle import write_export
from jax_pipeline.export.policies import ExportablePolicy, TeacherMLP
from jax_pipeline.export.verify import ExportVerificationError, verify

__all__ = ["ExportVerificationError", "ExportablePolicy", "TeacherMLP", "verify", "write_export"]
