"""The six-condition evaluation grid: occupancy counts, cell/command layout, assignment hash."""

from __future__ import annotations

import hashlib
from fractions import Fraction

import numpy as np
import pytest

from jax_pipeline import config
from jax_pipeline.evaluation import grid

PAPER_COMMANDS = config.EvalConfig().commands

# Hand-computed largest-remainder counts for N = 1000 envs over L = 10 levels (docs/evaluation.md).
# v = 2: quotas 1000·(ℓ+1)/55 → floors 18 36 54 72 90 109 127 145 163 181 (sum 995); the 5 leftover
# envs go to the largest remainders .909 (ℓ4) .818 (ℓ9) .727 (ℓ3) .636 (ℓ8) .545 (ℓ2).
# v = 3: quotas 1000·(ℓ+1)²/385 → floors 2 10 23 41 64 93 127 166 210 259 (sum 995); leftovers to
# .935 (ℓ4) .740 (ℓ9) .597 (ℓ0) .558 (ℓ3) .506 (ℓ5).
PAPER_COUNTS = {
    1: (100, 100, 100, 100, 100, 100, 100, 100, 100, 100),
    # hand-computed: N·(ℓ+1)^(v−1)/Σ for the paper's ℓ = 1 … 10, largest remainders get the leftovers
    2: (31, 46, 62, 77, 92, 108, 123, 138, 154, 169),
    3: (8, 18, 32, 49, 71, 97, 127, 160, 198, 240),  # top level 24.0 % (0-based ℓ gave 26.0 %)
}


@pytest.mark.parametrize("v", [1, 2, 3])
def test_level_counts_paper_scale(v):
    counts = grid.level_counts(v, 10, 1000)
    assert counts == PAPER_COUNTS[v]
    assert sum(counts) == 1000
    # Every count is within one env of its exact quota N·p_v(ℓ).
    for c, p in zip(counts, grid.occupancy_weights(v, 10)):
        assert abs(c - 1000 * p) < 1


def test_occupancy_weights_exact():
    w = grid.occupancy_weights(2, 3)
    assert w == [Fraction(2, 9), Fraction(3, 9), Fraction(4, 9)]
    assert sum(grid.occupancy_weights(3, 10)) == 1


def test_level_counts_quickstart_and_ties():
    # Quickstart: 36 envs on 3 levels (paper ℓ = 1, 2, 3). v = 2: 36·(2,3,4)/9 = (8, 12, 16) exactly;
    # v = 3: 36·(4,9,16)/29 = 4.97, 11.17, 19.86 → floors (4, 11, 19), the two largest remainders
    # (.97, .86) get the leftovers → (5, 11, 20).
    assert grid.level_counts(1, 3, 36) == (12, 12, 12)
    assert grid.level_counts(2, 3, 36) == (8, 12, 16)
    assert grid.level_counts(3, 3, 36) == (5, 11, 20)
    # Equal remainders go to the lower level: 4 envs uniform over 3 levels → (2, 1, 1).
    assert grid.level_counts(1, 3, 4) == (2, 1, 1)
    assert grid.level_counts(1, 3, 5) == (2, 2, 1)


def test_assignment_layout_paper_scale():
    level, ttype, cmd = grid.assign(1000, 10, 20, PAPER_COMMANDS, 2)
    assert level.dtype == np.int32 and ttype.dtype == np.int32 and cmd.dtype == np.float32
    assert cmd.shape == (1000, 3)
    # Contiguous level blocks with the documented counts.
    assert np.all(np.diff(level) >= 0)
    assert tuple(np.bincount(level, minlength=10)) == PAPER_COUNTS[2]
    # Types cycle by env index: each of the 20 types holds exactly 50 envs.
    assert np.array_equal(ttype, np.arange(1000) % 20)
    # Every 100 consecutive envs hold each (type, command) pair exactly once.
    table = np.asarray(PAPER_COMMANDS, np.float32)
    cmd_idx = np.array([np.flatnonzero((table == c).all(1))[0] for c in cmd])
    for start in range(0, 1000, 100):
        pairs = set(zip(ttype[start:start + 100].tolist(), cmd_idx[start:start + 100].tolist()))
        assert len(pairs) == 100
    # Commands cycle fast: within every level block of ≥ 5 envs each command is used.
    for ell in range(10):
        block = cmd_idx[level == ell]
        counts = np.bincount(block, minlength=5)
        assert counts.max() - counts.min() <= 1 + len(block) // 20


def test_assignment_command_formula_first_envs():
    _, ttype, cmd = grid.assign(25, 1, 20, PAPER_COMMANDS, 1)
    table = np.asarray(PAPER_COMMANDS, np.float32)
    # c_i = (k + ⌊k/20⌋) mod 5: envs 0..19 → 0,1,2,3,4,0,…; envs 20..24 → 1,2,3,4,0.
    want = [i % 5 for i in range(20)] + [1, 2, 3, 4, 0]
    assert np.array_equal(cmd, table[want])
    assert ttype[20] == 0


def test_assignment_sha256_canonical_bytes():
    level, ttype, cmd = grid.assign(36, 3, 6, PAPER_COMMANDS, 3)
    blob = (
        b"psc-eval-assignment-v1 n=36\n"
        + level.astype("<i4").tobytes()
        + ttype.astype("<i4").tobytes()
        + cmd.astype("<f4").tobytes()
    )
    assert grid.assignment_sha256(level, ttype, cmd) == hashlib.sha256(blob).hexdigest()
    # Any change in one env's cell changes the hash.
    other = ttype.copy()
    other[5] = (other[5] + 1) % 6
    assert grid.assignment_sha256(level, other, cmd) != grid.assignment_sha256(level, ttype, cmd)
    with pytest.raises(ValueError, match="shapes disagree"):
        grid.assignment_sha256(level, ttype[:-1], cmd)


def test_conditions_paper_config():
    cfg = config.Config()
    conds = grid.conditions(cfg)
    assert [c.name for c in conds] == [
        "clean_v1", "clean_v2", "clean_v3", "noise_v1", "noise_v2", "noise_v3"
    ]
    # Clean = uncorrupted policy observations (the first landing evaluated "clean" at 1× training noise)
    assert [c.noise_scale for c in conds] == [0.0, 0.0, 0.0, 2.0, 2.0, 2.0]
    old_reading = grid.conditions(config.from_dict({"eval": {"clean_noise_scale": 1.0}}))
    assert [c.noise_scale for c in old_reading] == [1.0, 1.0, 1.0, 2.0, 2.0, 2.0]
    for c in conds:
        assert c.num_envs == 1000
        assert c.level_counts == PAPER_COUNTS[c.occupancy]
    # Clean and noisy conditions of the same v share the assignment; different v do not.
    by_name = {c.name: c.assignment_sha256 for c in conds}
    assert by_name["clean_v2"] == by_name["noise_v2"]
    assert len({by_name[f"clean_v{v}"] for v in (1, 2, 3)}) == 3
    # Deterministic: a second build gives identical hashes.
    assert [c.assignment_sha256 for c in grid.conditions(cfg)] == list(by_name.values())


def test_conditions_reject_bad_config():
    cfg = config.from_dict({"eval": {"occupancy": [1, 1]}})
    with pytest.raises(ValueError, match="repeated"):
        grid.conditions(cfg)
    with pytest.raises(ValueError, match="commands is empty"):
        grid.assign(4, 2, 2, (), 1)
