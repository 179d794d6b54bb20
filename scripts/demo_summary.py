"""Print what the demo shows: per curriculum, where the late env steps went; then the shipped model.

    python scripts/demo_summary.py RUNS_DIR MODEL_EVAL_DIR

Reads the demo cohort `psc sweep sweeps/demo.toml --out RUNS_DIR` wrote: its report's
`RUNS_DIR/demo/report/figures_data.json` (the late-training allocation A_{ℓ,τ} per run, the data of
`psc report`'s ΔA figure) and each run's `episodes.jsonl`, `config.resolved.toml` and
`eval/summary.json`; and `MODEL_EVAL_DIR/summary.json` (`psc eval --model … --out MODEL_EVAL_DIR`).
Standard library only.

Per method (mean over its seeds; each seed's value in the JSON of `--json`), over the late
iterations — the last 10 % of iterations, the window of psc report's ΔA:

- graduated: share of env steps in episodes of envs that had cleared the top level (whose contexts
  the method's table draws; the Baseline never graduates, Isaac Lab's rule goes on);
- top level: share of env steps on the hardest contexts (the top level ℓ = L − 1, every terrain
  type and command bucket): Σ_τ A_{L−1,τ} of the report;
- TV vs Baseline: the total-variation distance ½ Σ_{ℓ,τ} |Ā − Ā^Baseline| of the seed-mean allocations;
- replayed: share of env steps in episodes that re-ran a stored event realization (Sec. 2.5);
- top-decile events: share of env steps in episodes that re-ran a realization whose first episode
  was in the top decile of the run's freshly drawn episodes by realized safety return G_0^c — the
  risky events. Fresh draws alone give 0 (the Baseline); a replay uniform over the buffer gives
  about a tenth of `replayed` (LP); a risk-prioritized one more.
"""

from __future__ import annotations

import json
import math
import sys
import tomllib
from pathlib import Path

COHORT = "demo"
ORDER = ("baseline", "plr", "lp", "psc")
PAPER_SCALE = ("Paper scale: this demo shows the allocation mechanism, not its effect (16 iterations teach no\n"
               "policy to walk). For results look at the shipped GPU teacher\n"
               "models/psc_anymal_d_fixed_task_seed13_it3000 (above; its paper-protocol evaluation in its eval/)\n"
               "and the committed comparison runs in results/comparison/ (`psc report results/comparison`).")


def late_window(last_iteration: int) -> int:
    """First iteration of the late window: the last 10 % of iterations 0..=last (at least one), as
    `psc report` takes it (cli/src/report/figures.rs `read_allocation`)."""
    window = max(1, math.ceil((last_iteration + 1) * 0.1))
    return last_iteration + 1 - window


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def event_shares(episodes: list[dict], first: int) -> dict[str, float]:
    """graduated, replayed and top-decile-event shares of the env steps of the episodes completed in
    iterations ≥ ``first`` (see the module docstring)."""
    fresh = sorted(e["safety_return"] for e in episodes
                   if all(ev.get("replayed_slot") is None for ev in e["events"].values()))
    top = fresh[min(len(fresh) - 1, math.floor(0.9 * len(fresh)))] if fresh else math.inf
    first_score: dict[tuple, float] = {}  # (context, event, payload) → G_0^c of its first episode
    steps = graduated = replayed = risky = 0
    for e in episodes:  # in completion order, so a realization's first episode comes first
        context = (e["terrain_type"], e["level"], e["bucket"])
        is_replay = is_risky = False
        for name, ev in e["events"].items():
            key = (context, name, tuple(ev["payload"]))
            if ev.get("replayed_slot") is None:
                first_score.setdefault(key, e["safety_return"])
            else:
                is_replay = True
                is_risky |= first_score.get(key, -math.inf) >= top
        if e["iteration"] >= first:
            n = e["length"]
            steps += n
            graduated += n * bool(e["graduated"])
            replayed += n * is_replay
            risky += n * is_risky
    steps = max(steps, 1)
    return {"graduated": graduated / steps, "replayed": replayed / steps, "top_decile_events": risky / steps}


def total_variation(a: list[list[float]], b: list[list[float]]) -> float:
    return 0.5 * sum(abs(x - y) for ra, rb in zip(a, b) for x, y in zip(ra, rb))


def mean_matrix(ms: list[list[list[float]]]) -> list[list[float]]:
    return [[sum(m[i][j] for m in ms) / len(ms) for j in range(len(ms[0][0]))] for i in range(len(ms[0]))]


def cohort_summary(cohort: Path) -> dict:
    """Per method and seed: the shares above, the late window and the mean success."""
    figures = json.loads((cohort / "report" / "figures_data.json").read_text())
    allocation = figures["allocation"]
    methods: dict[str, dict] = {}
    for run in sorted(cohort.glob("*/seed_*")):
        label, seed = run.parent.name, run.name.removeprefix("seed_")
        if seed not in allocation.get(label, {}):
            continue
        a = allocation[label][seed]  # A[ℓ][τ], summing to 1
        cfg = tomllib.loads((run / "config.resolved.toml").read_text())
        episodes = read_jsonl(run / "episodes.jsonl")
        last = max(json.loads(line)["iteration"] for line in
                   (run / "allocation.jsonl").read_text().splitlines() if line.strip())
        first = late_window(last)
        row = {"top_level": sum(a[-1]), "allocation": a, "late_iterations": [first, last],
               "num_levels": cfg["env"]["terrain"]["num_levels"], **event_shares(episodes, first)}
        summary = run / "eval" / "summary.json"
        if summary.is_file():
            row["success_pct"] = json.loads(summary.read_text())["mean_success_pct"]
        methods.setdefault(label, {})[seed] = row
    base = methods.get("baseline")
    base_mean = mean_matrix([r["allocation"] for r in base.values()]) if base else None
    for label, seeds in methods.items():
        mean = mean_matrix([r["allocation"] for r in seeds.values()])
        seeds_tv = total_variation(mean, base_mean) if base_mean else None
        for r in seeds.values():
            r["tv_vs_baseline_of_means"] = seeds_tv
    return methods


def mean(values: list[float | None]) -> float | None:
    vs = [v for v in values if v is not None]
    return sum(vs) / len(vs) if vs else None


def print_table(methods: dict, model: Path) -> None:
    labels = sorted(methods, key=lambda m: (ORDER.index(m) if m in ORDER else len(ORDER), m))
    any_run = next(iter(next(iter(methods.values())).values()))
    first, last = any_run["late_iterations"]
    seeds = sorted({s for m in methods.values() for s in m})
    print(f"Demo cohort ({COHORT}: configs/demo.toml, seeds {', '.join(seeds)}): where the env steps of the "
          f"late iterations {first}–{last} went\n(the last 10 %, psc report's ΔA window; mean over seeds, "
          f"[per seed])")
    pct = lambda x: "    —" if x is None else f"{100 * x:5.1f}"  # noqa: E731
    head = (f"{'method':<10} {'graduated %':>12} {'top level %':>12} {'TV vs Baseline':>15} {'replayed %':>11} "
            f"{'top-decile events %':>20} {'success %':>10}")
    print(head)
    for label in labels:
        rows = [methods[label][s] for s in sorted(methods[label])]
        col = lambda k: mean([r.get(k) for r in rows])  # noqa: E731
        per_seed = lambda k: "[" + " ".join(pct(r[k]).strip() for r in rows) + "]"  # noqa: E731
        tv = rows[0]["tv_vs_baseline_of_means"]
        success = col("success_pct")
        print(f"{label:<10} {pct(col('graduated')):>12} {pct(col('top_level')):>12} "
              f"{'—' if tv is None or label == 'baseline' else f'{tv:.3f}':>15} {pct(col('replayed')):>11} "
              f"{pct(col('top_decile_events')):>20} {'—' if success is None else f'{success:.1f}':>10}")
        print(f"{'':<10} {per_seed('graduated'):>12} {per_seed('top_level'):>12} {'':>15} "
              f"{per_seed('replayed'):>11} {per_seed('top_decile_events'):>20}")
    levels = any_run["num_levels"]
    print(f"graduated: steps of envs past the top level, whose contexts the method's table draws (the Baseline\n"
          f"  never graduates); top level: steps on the hardest contexts (level {levels - 1} of 0–{levels - 1}, "
          f"every type and command);\n  TV: ½ Σ|Ā − Ā_Baseline| over (level, type); replayed: steps of episodes "
          f"re-running a stored event realization;\n  top-decile events: of those, the ones whose first "
          f"episode was in the run's top decile of safety return G^c")
    summary = model / "summary.json"
    if summary.is_file():
        s = json.loads(summary.read_text())
        name = Path(s["checkpoint"]["dir"]).parents[1].name
        print(f"shipped {name} (iteration {s['checkpoint']['iteration']}): mean success "
              f"{s['mean_success_pct']:.2f} % on a CPU-sized grid (six conditions of the paper's 10 x 20 "
              f"terrain, 4 s episodes)")
    print(PAPER_SCALE)


def main(argv: list[str]) -> int:
    as_json = "--json" in argv
    args = [a for a in argv if a != "--json"]
    if len(args) != 2:
        print(__doc__)
        return 2
    cohort, model = Path(args[0]) / COHORT, Path(args[1])
    if not (cohort / "report" / "figures_data.json").is_file():
        print(f"{cohort}/report/figures_data.json is missing: run `psc sweep sweeps/demo.toml --out {args[0]}` "
              "first", file=sys.stderr)
        return 1
    methods = cohort_summary(cohort)
    if as_json:
        print(json.dumps(methods, indent=1))
    else:
        print_table(methods, model)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
