"""`psc export`'s Python side: ONNX graph + safetensors + policy.json, verified against JAX.

One freshly initialized quickstart checkpoint; its verification observations come from the real MJX
env (the rollout program `psc play` shares, 16 envs). A corrupted graph — one weight off by 1e-3, a
graph the checker rejects, a recurrent graph that drops its state — must be refused with the
numbers, and nothing written. A GRU student (``GRUStudent``) is verified on the student observations
of the same env states (the clean policy terms without the base linear velocity: what the student's
observation is in the clean conditions), its hidden state threaded and zeroed at the rollout's real
episode starts; corrupting its recurrence must be refused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

import jax
import jax.numpy as jnp
import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper
from safetensors.numpy import load_file

from jax_pipeline import config
from jax_pipeline.env import observations, robot
from jax_pipeline.distill import student as student_lib
from jax_pipeline.export import (ExportablePolicy, ExportVerificationError, GRUStudent, TeacherMLP, verify,
                                 write_export)
from jax_pipeline.export.checkpoint_export import export_checkpoint, student_interface_meta, verification_rollout
from jax_pipeline.play import load_policy_params

# The real MJX env on CPU: compiles for minutes on a cold cache (docs/testing.md).
pytestmark = pytest.mark.slow





@pytest.fixture(scope="module")
def teacher_rollout(checkpoint):
    """(observations f32[100, 16, 235], episode starts bool[100, 16], the teacher policy)."""
    cfg, ckpt, _ = checkpoint
    _, params = load_policy_params(cfg, ckpt)
    obs, first = verification_rollout(cfg, params)
    return obs, first, TeacherMLP(params, cfg.env.action_scale, robot.DEFAULT_JOINT_POS)


@pytest.fixture(scope="module")
def observations_and_policy(teacher_rollout):
    obs, _, policy = teacher_rollout
    return obs, policy


def test_export_of_a_checkpoint(checkpoint, tmp_path):
    cfg, ckpt, session = checkpoint
    out = tmp_path / "export"
    out.mkdir()
    doc = export_checkpoint(cfg, ckpt, out, {"config_sha256": "c0ffee", "checkpoint": "iter_000000"})
    assert sorted(p.name for p in out.iterdir()) == ["policy.json", "policy.onnx", "policy.safetensors"]
    on_disk = json.loads((out / "policy.json").read_text())
    assert on_disk == json.loads(json.dumps(doc))
    v = doc["verification"]
    assert v["observations"] == 1600 >= 1000 and v["onnx_checker"] == "passed"
    assert set(v["max_abs_diff"]) == {"actions", "joint_pos_targets"}
    assert all(0.0 <= d <= 1e-5 for d in v["max_abs_diff"].values()), v
    for name in ("policy.onnx", "policy.safetensors"):
        assert doc["sha256"][name] == hashlib.sha256((out / name).read_bytes()).hexdigest()
    prov = doc["provenance"]
    assert prov["config_sha256"] == "c0ffee" and prov["checkpoint"] == "iter_000000"
    assert prov["checkpoint_manifest_sha256"] == hashlib.sha256((ckpt / "manifest.json").read_bytes()).hexdigest()
    assert prov["checkpoint_state_sha256"] == hashlib.sha256(
        (ckpt / "python" / "state.msgpack").read_bytes()).hexdigest()

    # The observation layout tiles 0..235 in the env's order, with the env's noise widths.
    terms = doc["observation"]["terms"]
    assert [t["name"] for t in terms] == [n for n, _, _ in observations.POLICY_TERMS]
    assert terms[0]["slice"][0] == 0 and terms[-1]["slice"][1] == doc["observation"]["size"] == 235
    assert all(a["slice"][1] == b["slice"][0] for a, b in zip(terms, terms[1:]))
    assert [t["noise"] for t in terms] == [w for _, _, w in observations.POLICY_TERMS]
    assert doc["observation"]["normalization"] is None and doc["observation"]["history_length"] == 1
    assert doc["joint_order"] == list(robot.JOINT_NAMES)
    assert doc["action"]["offset"] == robot.DEFAULT_JOINT_POS.tolist()
    assert doc["action"]["scale"] == cfg.env.action_scale and doc["control"]["dt"] == pytest.approx(0.02)
    assert doc["policy"]["kind"] == "mlp_teacher" and doc["policy"]["hidden"] == list(cfg.ppo.hidden)

    # The written files, read back by their own libraries, are the session's policy.
    params = jax.device_get(session.state.params["policy"])
    weights = load_file(str(out / "policy.safetensors"))
    assert np.array_equal(weights["mlp.hidden_0.kernel"], params["params"]["mlp"]["hidden_0"]["kernel"])
    assert np.array_equal(weights["log_std"], params["params"]["log_std"])
    sess = ort.InferenceSession(str(out / "policy.onnx"), providers=["CPUExecutionProvider"])
    obs = np.random.default_rng(0).normal(size=(64, 235)).astype(np.float32)
    actions, targets = sess.run(["actions", "joint_pos_targets"], {"obs": obs})
    mean, _ = session.networks.policy.apply(params, jnp.asarray(obs))
    assert np.max(np.abs(actions - np.asarray(mean))) <= 1e-5
    assert np.allclose(targets, robot.DEFAULT_JOINT_POS + cfg.env.action_scale * actions, atol=1e-6)


class _OneWeightOff(TeacherMLP):
    """The teacher whose ONNX graph has one output bias off by 1e-4 (ten times the tolerance)."""

    def onnx_model(self):
        model = super().onnx_model()
        last = f"layer{len(self.hidden)}.bias"
        for init in model.graph.initializer:
            if init.name == last:
                b = numpy_helper.to_array(init).copy()
                b[3] += 1e-4
                init.CopyFrom(numpy_helper.from_array(b, init.name))
        return model


class _Unchecked(TeacherMLP):
    """A graph whose first layer reads a tensor nothing defines."""

    def onnx_model(self):
        model = super().onnx_model()
        model.graph.node[0].input[1] = "no_such_tensor"
        return model


def test_a_corrupted_export_is_refused(observations_and_policy, tmp_path):
    obs, good = observations_and_policy
    assert obs.shape == (100, 16, 235) and np.isfinite(obs).all()
    assert np.std(obs[:, :, 12:24]) > 0, "real, varying joint states"
    out = tmp_path / "export"
    out.mkdir()
    bad = _OneWeightOff(good.params, good.action_scale, good.default_joint_pos)
    with pytest.raises(ExportVerificationError) as err:
        write_export(out, bad, obs, {})
    msg = str(err.value)
    assert "1600 observations" in msg and "tolerance 1e-05" in msg and "nothing was written" in msg
    worst = float(msg.split("actions ")[1].split(",")[0])
    assert worst == pytest.approx(1e-4, rel=0.05)
    with pytest.raises(ExportVerificationError, match="onnx.checker rejects"):
        write_export(out, _Unchecked(good.params, good.action_scale, good.default_joint_pos), obs, {})
    with pytest.raises(ExportVerificationError, match="only 160 observations"):
        write_export(out, good, obs[:10], {})
    assert list(out.iterdir()) == []
    # The same policy, uncorrupted, passes on the same observations.
    report = verify(good.onnx_model(), good, obs)
    assert max(report["max_abs_diff"].values()) <= 1e-5


class _LeakyRecurrent(ExportablePolicy):
    """A small recurrent policy, h' = tanh(obs·Wx + h·Wh), action = h'·Wo: what a distilled
    student looks like to the exporter (hidden state as explicit input and output)."""

    kind = "test_recurrent"
    state_inputs = (("h", 8),)

    def __init__(self, obs_size: int, action_size: int, forget_state: bool = False):
        rng = np.random.default_rng(1)
        self.obs_size, self.action_size = obs_size, action_size
        self.wx = (rng.normal(size=(obs_size, 8)) * 0.1).astype(np.float32)
        self.wh = (rng.normal(size=(8, 8)) * 0.5).astype(np.float32)
        # Outputs of a real policy's size (|a| ≲ 1): with N(0, 1) weights the actions reached ±5 and
        # float32's summation-order differences between XLA and onnxruntime (≈ 3e-6 relative)
        # exceeded the verifier's 1e-5 absolute tolerance on some CPUs (1.48e-5 on the 2-core VM).
        self.wo = (rng.normal(size=(8, action_size)) * 0.25).astype(np.float32)
        self.forget_state = forget_state

    def jax_step(self, obs, state):
        h = jnp.tanh(obs @ self.wx + state["h"] @ self.wh)
        a = h @ self.wo
        return {"actions": a, "joint_pos_targets": a}, {"h": h}

    def onnx_model(self):
        f = TensorProto.FLOAT
        h_in = "zero_h" if self.forget_state else "h"
        nodes = [
            helper.make_node("MatMul", ["obs", "wx"], ["xa"]),
            helper.make_node("MatMul", [h_in, "wh"], ["ha"]),
            helper.make_node("Add", ["xa", "ha"], ["pre"]),
            helper.make_node("Tanh", ["pre"], ["h_out"]),
            helper.make_node("MatMul", ["h_out", "wo"], ["actions"]),
            helper.make_node("Identity", ["actions"], ["joint_pos_targets"]),
        ]
        inits = [numpy_helper.from_array(self.wx, "wx"), numpy_helper.from_array(self.wh, "wh"),
                 numpy_helper.from_array(self.wo, "wo")]
        if self.forget_state:
            nodes.insert(0, helper.make_node("Mul", ["h", "zero"], ["zero_h"]))
            inits.append(numpy_helper.from_array(np.zeros(1, np.float32), "zero"))
        graph = helper.make_graph(
            nodes, "recurrent",
            [helper.make_tensor_value_info("obs", f, ["batch", self.obs_size]),
             helper.make_tensor_value_info("h", f, ["batch", 8])],
            [helper.make_tensor_value_info("actions", f, ["batch", self.action_size]),
             helper.make_tensor_value_info("joint_pos_targets", f, ["batch", self.action_size]),
             helper.make_tensor_value_info("h_out", f, ["batch", 8])],
            initializer=inits)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
        model.ir_version = 8
        return model

    def tensors(self):
        return {"wx": self.wx, "wh": self.wh, "wo": self.wo}

    def describe(self):
        return {"kind": self.kind, "recurrent": True, "state_inputs": [["h", 8]]}


def test_recurrent_policies_verify_with_their_state_threaded(observations_and_policy, tmp_path):
    obs, _ = observations_and_policy
    good = _LeakyRecurrent(235, 12)
    out = tmp_path / "rnn"
    out.mkdir()
    doc = write_export(out, good, obs, {})
    assert [i["name"] for i in doc["onnx"]["inputs"]] == ["obs", "h"]
    assert [o["name"] for o in doc["onnx"]["outputs"]] == ["actions", "joint_pos_targets", "h_out"]
    assert max(doc["verification"]["max_abs_diff"].values()) <= 1e-5
    # A graph that ignores its state input matches at t = 0 (h = 0) and fails from t = 1 on.
    forgetful = _LeakyRecurrent(235, 12, forget_state=True)
    verify(forgetful.onnx_model(), forgetful, obs[:1], min_observations=1)
    with pytest.raises(ExportVerificationError, match="does not reproduce"):
        verify(forgetful.onnx_model(), forgetful, obs)
    onnx.checker.check_model(onnx.load(str(out / "policy.onnx")))


@pytest.fixture(scope="module")
def student(checkpoint, teacher_rollout):
    """A small GRU student (fresh weights), its config and student observations of real env states."""
    cfg, _, _ = checkpoint
    cfg = dataclasses.replace(cfg, distill=config.DistillConfig(gru_size=16, head_hidden=(32,)))
    module = student_lib.make_student(16, (32,), 12)
    params = student_lib.init_student(module, jax.random.PRNGKey(3))
    obs, first, _ = teacher_rollout
    student_obs = np.ascontiguousarray(obs[..., student_lib.PROPRIO.start:])
    assert student_obs.shape == (100, 16, student_lib.STUDENT_OBS_SIZE)
    return cfg, module, params, student_obs, first


def test_student_export_threads_and_resets_the_hidden_state(student, tmp_path):
    cfg, module, params, obs, first = student
    assert first[1:].any(), "the rollout has episode starts after t = 0 (falls of the untrained teacher)"
    policy = GRUStudent(params, cfg.env.action_scale, robot.DEFAULT_JOINT_POS)
    out = tmp_path / "student"
    out.mkdir()
    doc = write_export(out, policy, obs, {"kind": "student", **student_interface_meta(cfg)}, episode_starts=first)
    assert [i["name"] for i in doc["onnx"]["inputs"]] == ["obs", "hidden_in"]
    assert [o["name"] for o in doc["onnx"]["outputs"]] == ["actions", "joint_pos_targets", "hidden_out"]
    assert doc["onnx"]["inputs"][1]["shape"] == ["batch", 16]
    v = doc["verification"]
    assert v["observations"] == 1600 and v["state_resets"] == int(first[1:].sum())
    assert set(v["max_abs_diff"]) == {"actions", "joint_pos_targets", "hidden_out"}
    assert all(0.0 <= d <= 1e-5 for d in v["max_abs_diff"].values()), v
    assert doc["policy"]["kind"] == "gru_student" and doc["policy"]["gru_size"] == 16
    assert doc["recurrent_state"]["size"] == 16 and "zeros" in doc["recurrent_state"]["reset"]
    terms = doc["observation"]["terms"]
    assert [(t["name"], t["size"]) for t in terms] == list(student_lib.STUDENT_OBS_LAYOUT)
    assert terms[0]["slice"][0] == 0 and terms[-1]["slice"][1] == doc["observation"]["size"] == 232
    assert all(a["slice"][1] == b["slice"][0] for a, b in zip(terms, terms[1:]))
    noise = doc["observation"]["perception_noise"]
    assert noise["model"] == cfg.distill.scan_noise_model == "miki2022"
    assert noise["z"]["noisy"] == list(cfg.distill.scan_z_noisy)

    # The file on disk, run like a robot would (hidden fed back, zeroed at episode starts),
    # reproduces training's own unroll of the student over the same sequence.
    sess = ort.InferenceSession(str(out / "policy.onnx"), providers=["CPUExecutionProvider"])
    h = np.zeros((16, 16), np.float32)
    got = []
    for t in range(obs.shape[0]):
        h = np.where(first[t][:, None], 0.0, h).astype(np.float32)
        a, _, h = sess.run(["actions", "joint_pos_targets", "hidden_out"], {"obs": obs[t], "hidden_in": h})
        got.append(a)
    want, _ = student_lib.unroll(module, params, jnp.asarray(obs), jnp.asarray(first), jnp.zeros((16, 16)))
    assert np.max(np.abs(np.stack(got) - np.asarray(want))) <= 1e-5
    weights = load_file(str(out / "policy.safetensors"))
    assert np.array_equal(weights["gru.hn.kernel"], np.asarray(params["params"]["gru"]["hn"]["kernel"]))
    assert "gru.hr.bias" not in weights and "head.output.bias" in weights


class _RecurrentWeightOff(GRUStudent):
    """The student whose graph has one recurrent (h → z) weight off by 1e-2: identical at t = 0,
    where the hidden state is zero, and wrong once the state is fed back."""

    def onnx_model(self):
        model = super().onnx_model()
        for init in model.graph.initializer:
            if init.name == "gru.hz.kernel":
                w = numpy_helper.to_array(init).copy()
                w[:, 0] += 1e-2
                init.CopyFrom(numpy_helper.from_array(w, init.name))
        return model


class _IgnoresHidden(GRUStudent):
    """A graph that reads zeros instead of hidden_in (a student exported without its memory)."""

    def onnx_model(self):
        model = super().onnx_model()
        model.graph.initializer.append(numpy_helper.from_array(np.zeros(1, np.float32), "zero"))
        for node in model.graph.node:
            node.input[:] = ["hidden_zeroed" if i == "hidden_in" else i for i in node.input]
        model.graph.node.insert(0, helper.make_node("Mul", ["hidden_in", "zero"], ["hidden_zeroed"]))
        return model


def test_a_corrupted_student_export_is_refused(student, tmp_path):
    cfg, _, params, obs, first = student
    out = tmp_path / "student"
    out.mkdir()
    for kind in (_RecurrentWeightOff, _IgnoresHidden):
        bad = kind(params, cfg.env.action_scale, robot.DEFAULT_JOINT_POS)
        # One step from the zero state cannot tell the corruption apart ...
        verify(bad.onnx_model(), bad, obs[:1], min_observations=1)
        # ... the sequence through real observations does.
        with pytest.raises(ExportVerificationError) as err:
            write_export(out, bad, obs, {}, episode_starts=first)
        msg = str(err.value)
        assert "does not reproduce" in msg and "hidden_out" in msg and "nothing was written" in msg, msg
        assert float(msg.split("hidden_out ")[1].split(" ")[0].rstrip(",;")) > 1e-5, msg
    assert list(out.iterdir()) == []
