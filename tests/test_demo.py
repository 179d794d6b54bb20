"""The demo (`make demo`): on its task the curricula act, so PSC's allocation is not the Baseline's.

`test_demo_psc_and_baseline_allocations_differ` runs a smaller variant of sweeps/demo.toml (one
seed, 16 envs, 6 iterations, no evaluation) on the real JAX pipeline and reads it with
scripts/demo_summary.py, as `make demo` does. The summary's event statistic is checked by hand
on made-up records (no psc).
"""

from __future__ import annotations

import importlib.util
import json
import sys

import pytest

from conftest import REPO, read_jsonl, run_psc

spec = importlib.util.spec_from_file_location("demo_summary", REPO / "scripts" / "demo_summary.py")
demo_summary = importlib.util.module_from_spec(spec)
spec.loader.exec_module(demo_summary)

SMALL = ("--set", "env.num_envs=16", "--set", "run.iterations=6", "--set", "run.checkpoint_every=6")


def record(iteration, length, safety_return, *, graduated=False, payload=0.5, replayed=None, level=0):
    return {"iteration": iteration, "terrain_type": 0, "level": level, "bucket": 0, "length": length,
            "safety_return": safety_return, "graduated": graduated,
            "events": {"friction": {"payload": [payload], "replayed_slot": replayed}}}


def test_event_shares_hand_computed():
    # Ten fresh episodes with G^c = 0..9: the top decile is G^c ≥ 9 (payload 0.9). In the late
    # window (iteration ≥ 5): a replay of payload 0.9 (30 steps), a replay of payload 0.1 (10 steps),
    # a fresh draw (60 steps, graduated). A replay in another context is another realization.
    fresh = [record(0, 5, float(g), payload=g / 10) for g in range(10)]
    late = [record(5, 30, 0.0, graduated=True, payload=0.9, replayed=2),
            record(5, 10, 0.0, graduated=True, payload=0.1, replayed=0),
            record(6, 60, 1.0, graduated=True, payload=0.77)]
    shares = demo_summary.event_shares(fresh + late, first=5)
    assert shares == pytest.approx({"graduated": 1.0, "replayed": 0.4, "top_decile_events": 0.3})
    # Before the window nothing counts; the Baseline's fresh draws alone give 0.
    assert demo_summary.event_shares(fresh, first=5)["replayed"] == 0.0
    assert demo_summary.event_shares(fresh, first=0) == {"graduated": 0.0, "replayed": 0.0,
                                                          "top_decile_events": 0.0}
    assert demo_summary.late_window(15) == 14 and demo_summary.late_window(5) == 5


@pytest.mark.slow  # the real JAX pipeline: XLA compiles
def test_demo_psc_and_baseline_allocations_differ(psc, tmp_path):
    spec_file = tmp_path / "demo.toml"
    spec_file.write_text(f'name = "demo"\nbase = "{REPO / "configs/demo.toml"}"\nseeds = [13]\neval = false\n'
                         '[methods.baseline]\n"curriculum.method" = "baseline"\n'
                         '[methods.psc]\n"curriculum.method" = "psc"\n')
    run_psc(psc, "sweep", str(spec_file), "--out", str(tmp_path / "runs"), *SMALL,
            env={"VIRTUAL_ENV": sys.prefix})
    cohort = tmp_path / "runs" / "demo"
    runs = {m: cohort / m / "seed_13" for m in ("baseline", "psc")}
    episodes = {m: read_jsonl(r / "episodes.jsonl") for m, r in runs.items()}
    occupancy = {m: [line["occupancy"] for line in read_jsonl(r / "allocation.jsonl")] for m, r in runs.items()}
    # The demo task graduates PSC's envs within the first iterations; the Baseline's never graduate.
    assert any(e["graduated"] for e in episodes["psc"])
    assert not any(e["graduated"] for e in episodes["baseline"])
    # Same seed: the two runs are the same run until an env graduates, then PSC's table and replay
    # move its envs elsewhere.
    assert occupancy["psc"][0] == occupancy["baseline"][0]
    assert occupancy["psc"][-1] != occupancy["baseline"][-1]
    summary = demo_summary.cohort_summary(cohort)
    psc_row, base_row = summary["psc"]["13"], summary["baseline"]["13"]
    assert psc_row["allocation"] != base_row["allocation"]
    assert psc_row["tv_vs_baseline_of_means"] > 0.0 and base_row["tv_vs_baseline_of_means"] == 0.0
    assert psc_row["graduated"] > 0.0 and base_row["graduated"] == 0.0
    assert base_row["replayed"] == 0.0 and any(
        ev["replayed_slot"] is not None for e in episodes["psc"] for ev in e["events"].values())
    # The printed table names both methods and points to the paper-scale results.
    out = run_summary(tmp_path / "runs", tmp_path / "no_model_eval")
    assert "baseline" in out and "psc" in out and "models/psc_anymal_d_fixed_task_seed13_it3000" in out
    assert json.loads(run_summary(tmp_path / "runs", tmp_path, "--json"))["psc"]["13"]["graduated"] > 0


def run_summary(*args) -> str:
    import subprocess

    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "demo_summary.py"), *map(str, args)],
                          capture_output=True, text=True, check=True)
    return proc.stdout
