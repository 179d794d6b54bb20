"""The failure probe's parts (evaluation/probe.py): variant parsing, cell assignment and the
classification of a failure from hand-made trajectories (no env: each case is written out)."""

from pathlib import Path

import numpy as np
import pytest

from jax_pipeline import config as config_lib
from jax_pipeline.evaluation import probe

ROOT = Path(__file__).resolve().parents[2]
DT = 0.02


def test_variants_parse_and_refuse():
    v = probe.Variant.parse("obs=0+act=1")
    assert (v.obs, v.act, v.last, v.term) == (0.0, 1.0, 0.0, "")
    assert probe.Variant.parse("projected_gravity=2").term == "projected_gravity"
    assert probe.Variant.parse("obs=2").label() == "obs=2"
    assert probe.Variant.parse("act=0.5+last=0.1").label() == "obs=0+act=0.5+last=0.1"
    for bad in ("act", "noise=1", "velocity_command=2", "last_action=1", ""):
        with pytest.raises(ValueError):
            probe.Variant.parse(bad)


def test_term_slices_follow_the_observation_layout():
    assert probe._term_slice("base_lin_vel")[:2] == (0, 3)
    assert probe._term_slice("projected_gravity") == (6, 9, 0.05)
    assert probe._term_slice("height_scan")[:2] == (48, 235)
    assert probe.LAST_ACTION == slice(*probe._term_slice("last_action")[:2])


def test_assignment_cycles_over_the_chosen_cells():
    cfg = config_lib.from_toml(ROOT / "configs" / "anymal_d_rough.toml")
    level, column = probe.assignment(cfg, ["pyramid_stairs"], [6, 7], 10)
    from jax_pipeline.env.terrain import TERRAIN_TYPES, column_types

    kinds = column_types(cfg.env.terrain)
    stairs = [c for c in range(len(kinds)) if TERRAIN_TYPES[kinds[c]] == "pyramid_stairs"]
    assert set(column) == set(stairs) and set(level) == {6, 7}
    assert list(zip(level[:len(stairs) * 2], column)) == [(lv, c) for lv in (6, 7) for c in stairs][:10]
    with pytest.raises(ValueError, match="unknown terrain"):
        probe.assignment(cfg, ["lava"], [6], 4)
    with pytest.raises(ValueError, match="outside"):
        probe.assignment(cfg, ["boxes"], [10], 4)


def _episode(steps, speed, tilt_from=None, slip=False):
    """One env's records: walks along x at `speed` m/s; tilts (pitch) from step `tilt_from` on;
    with `slip`, foot 0 slides at 1 m/s while in contact."""
    t = np.arange(steps)
    pos = np.stack([speed * t * DT, np.zeros(steps), np.full(steps, 0.6)], -1)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (steps, 1))
    if tilt_from is not None:
        angle = np.clip((t - tilt_from) * 0.1, 0.0, 1.5)  # rad about y
        quat = np.stack([np.cos(angle / 2), np.zeros(steps), np.sin(angle / 2), np.zeros(steps)], -1)
    feet = np.zeros((steps, 4, 3))  # stance feet stay where they are
    if slip:
        feet[:, 0, 0] = t * DT * 1.0
    flags = np.zeros((steps, 12))
    flags[:, :4] = 1.0
    flags[-5:, 8] = 1.0  # LF shank in the last steps
    rec = {"pos": pos[:, None], "quat": quat[:, None], "feet": feet[:, None], "flags": flags[:, None],
           "saturated": np.full((steps, 1), 0.25), "level": np.full((steps, 1), 7),
           "type": np.zeros((steps, 1), int)}
    return rec


@pytest.mark.parametrize("case, kind", [
    (dict(speed=0.05), "stall"),
    (dict(speed=0.5, tilt_from=180), "tumble"),
    (dict(speed=0.5, slip=True), "slip"),
    (dict(speed=0.5), "other"),
])
def test_classify_hand_made_failures(case, kind):
    steps = 200
    f = probe.classify(_episode(steps, **case), 0, 0, steps - 1, DT, 0.5)
    assert f["kind"] == kind
    assert f["t_s"] == pytest.approx(steps * DT)
    assert f["touched_last_1s"] == ["LF_SHANK"]
    assert f["saturated_last_2s"] == pytest.approx(0.25)
    assert f["commanded_m_last_2s"] == pytest.approx(0.5 * 101 * DT, rel=1e-6)
