"""Success accounting on a scripted episode stream (episodes cut by the cutoff are excluded)."""

from __future__ import annotations

import numpy as np
import pytest

from jax_pipeline.evaluation import episodes
from test_diagnostics import scripted_streams


def test_outcome_statistics_scripted():
    st = scripted_streams()
    out = episodes.outcome_statistics(
        st["terminated"], st["truncated"], st["collision"], st["contact"],
        level=np.array([0, 1]), num_levels=2, control_dt=0.02,
    )
    # Complete episodes: A (terminated), C (timeout), D (terminated); B runs into the cutoff.
    assert out["episodes"] == 3
    assert out["failures"] == 2 and out["successes"] == 1
    assert out["success_pct"] == pytest.approx(100 / 3)
    assert out["failure_causes"] == {"base_contact": 2, "physics_failure": 0}
    assert out["incomplete_at_cutoff"] == 1
    # Collisions at (3, env 0) and (9, env 1); contacts in complete episodes: (2, 1) and (5, 1) —
    # the contact at (6, env 0) belongs to the truncated episode B and is not counted.
    assert out["mean_collisions"] == pytest.approx(2 / 3)
    assert out["mean_contacts"] == pytest.approx(2 / 3)
    # Lengths 4, 5, 5 control steps.
    assert out["mean_episode_steps"] == pytest.approx(14 / 3)
    assert out["mean_episode_s"] == pytest.approx(14 / 3 * 0.02)
    assert out["episodes_by_level"] == [1, 2]
    assert out["success_pct_by_level"] == [0.0, 50.0]


def test_terminated_at_timeout_is_a_failure():
    term = np.array([[False], [True]])
    trunc = np.array([[False], [True]])
    z = np.zeros((2, 1), bool)
    out = episodes.outcome_statistics(term, trunc, z, z)
    assert out["episodes"] == 1 and out["failures"] == 1 and out["success_pct"] == 0.0


def test_failure_causes_split_by_terminal_step():
    # env 0: base contact at step 1; env 1: blown-up physics at step 2 (terminated, no collision);
    # env 2: terminated with neither flag (an env that terminates for another reason).
    term = np.zeros((3, 3), bool)
    term[1, 0] = term[2, 1] = term[0, 2] = True
    coll = np.zeros((3, 3), bool)
    coll[1, 0] = True
    phys = np.zeros((3, 3), bool)
    phys[2, 1] = True
    z = np.zeros((3, 3), bool)
    out = episodes.outcome_statistics(term, z, coll, z, physics_failure=phys)
    assert out["failures"] == 3
    assert out["failure_causes"] == {"base_contact": 1, "physics_failure": 1, "other": 1}


def test_no_complete_episode():
    z = np.zeros((5, 4), bool)
    out = episodes.outcome_statistics(z, z, z, z, level=np.zeros(4, int), num_levels=1)
    assert out["episodes"] == 0
    assert out["success_pct"] is None and out["mean_collisions"] is None
    assert out["incomplete_at_cutoff"] == 4
    assert out["success_pct_by_level"] == [None]


def test_streams_must_share_shape():
    with pytest.raises(ValueError, match=r"\[S, N\]"):
        episodes.steps_to_event(np.zeros((3, 2), bool), np.zeros((3, 3), bool))
