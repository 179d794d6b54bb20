"""Per-episode accumulators across iterations, record compaction and per-context counts."""

import jax.numpy as jnp
import numpy as np

from jax_pipeline.learner import episodes


def _per_step(x):
    x = jnp.asarray(x, jnp.float32)
    return {k: x * (i + 1) for i, k in enumerate(episodes.ACCUMULATED)}


def test_accumulate_spans_iterations():
    # 1 env, episodes: [1, 2, 3 | done] [4, 5 | done in iteration 2] [6 ...]
    acc = episodes.init_accumulators(1)
    x1 = [[1.0], [2.0], [3.0]]
    d1 = jnp.array([[False], [False], [True]])
    acc, means, steps = episodes.accumulate(acc, _per_step(x1), d1)
    assert float(means["cvar"][2, 0]) == 2.0 and int(steps[2, 0]) == 3
    assert float(means["abs_gae"][2, 0]) == 6.0  # ×3 for the third signal
    assert int(acc.steps[0]) == 0 and float(acc.sums["cvar"][0]) == 0.0

    x2 = [[4.0], [5.0], [6.0]]
    d2 = jnp.array([[False], [False], [False]])
    acc, _, _ = episodes.accumulate(acc, _per_step(x2), d2)
    assert int(acc.steps[0]) == 3 and float(acc.sums["cvar"][0]) == 15.0
    x3 = [[7.0], [8.0]]
    d3 = jnp.array([[True], [False]])
    acc, means, steps = episodes.accumulate(acc, _per_step(x3), d3)
    # episode 2 spans two calls: (4 + 5 + 6 + 7) / 4
    assert float(means["cvar"][0, 0]) == 5.5 and int(steps[0, 0]) == 4
    assert int(acc.steps[0]) == 1 and float(acc.sums["mean"][0]) == 16.0


def test_compact_records_order_and_overflow():
    done = jnp.array([[False, True, False], [True, False, True], [False, True, False]])  # [T=3, N=3]
    value = jnp.arange(9.0).reshape(3, 3)
    vec = jnp.stack([value, -value], axis=-1)
    records, count = episodes.compact_records(done, {"v": value, "w": vec}, capacity=3)
    assert int(count) == 4
    # (step, env) order: (0,1) (1,0) (1,2) | (2,1) overflows
    np.testing.assert_array_equal(records["v"], [1.0, 3.0, 5.0])
    np.testing.assert_array_equal(records["env"], [1, 0, 2])
    np.testing.assert_array_equal(records["w"][:, 1], [-1.0, -3.0, -5.0])
    records, count = episodes.compact_records(done, {"v": value}, capacity=6)
    np.testing.assert_array_equal(records["v"][:4], [1.0, 3.0, 5.0, 7.0])


def test_context_counts():
    context = jnp.array([[0, 5], [5, 5]])
    reset = jnp.array([[-1, 2], [-1, -1]])
    occupancy, resets = episodes.context_counts(context, reset, 6)
    np.testing.assert_array_equal(occupancy, [1, 0, 0, 0, 0, 3])
    np.testing.assert_array_equal(resets, [0, 0, 1, 0, 0, 0])  # −1 never lands in the last context
    assert occupancy.dtype == jnp.float32 and resets.dtype == jnp.int32


def test_capacity():
    assert episodes.episode_capacity(8192, 24) == episodes.EPISODE_CAPACITY_PER_ENV * 8192
    assert episodes.episode_capacity(10, 2) == 20
