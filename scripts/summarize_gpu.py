"""Summarize a scripts/gpu_check.sh stage as a Markdown table (printed; the script tees it to $OUT).

Reads what the stage left in its runs folder: the benchmark scripts' text output, the
`metrics.jsonl` of each `psc train` run, and the sampled GPU memory. Only the standard library, so
it runs anywhere.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

WARMUP = 3  # iterations dropped from timing: the first includes XLA compilation


def load_jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line:
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                pass  # a line cut by a kill mid-write
    return rows


def metric(row: dict, name: str) -> float | None:
    if name in row:
        return row[name]
    inner = row.get("metrics")
    if isinstance(inner, dict):
        return inner.get(name)
    return None


def train_row(path: Path) -> dict | None:
    rows = load_jsonl(path)
    timed = rows[WARMUP:] if len(rows) > WARMUP + 1 else rows[1:]
    if not timed:
        return None
    it_s = statistics.median(r["iteration_seconds"] for r in timed)
    py_s = statistics.median(r["python_seconds"] for r in timed)
    rust_s = statistics.median(r["rust_seconds"] for r in timed)
    steps = timed[-1]["env_steps"] - timed[-2]["env_steps"] if len(timed) > 1 else None
    return {
        "iterations": len(rows),
        "steps_per_s": statistics.median(r["steps_per_s"] for r in timed),
        "iteration_s": it_s,
        "python_s": py_s,
        "rust_s": rust_s,
        "rust_pct": 100.0 * rust_s / it_s if it_s else float("nan"),
        "steps_per_iteration": steps,
    }


def peak_mem(path: Path) -> str:
    if not path.exists():
        return "n/a"
    vals = [int(v) for v in path.read_text().split() if v.strip().isdigit()]
    return f"{max(vals)} MiB" if vals else "n/a"


def text(runs: Path, name: str) -> None:
    p = runs / name
    print(f"### {name}\n```\n{p.read_text().strip() if p.exists() else 'missing'}\n```")


def train(runs: Path) -> None:
    print("\n| method | envs | env steps/s | s/iteration | Python step s | Rust + transfer s | Rust % |")
    print("|---|---|---|---|---|---|---|")
    for method in ("baseline", "psc"):
        for n in (4096, 8192):
            r = train_row(runs / f"metrics_{method}_{n}.jsonl")
            if r is None:
                print(f"| {method} | {n} | missing | | | | |")
                continue
            print(f"| {method} | {n} | {r['steps_per_s']:,.0f} | {r['iteration_s']:.3f} | {r['python_s']:.3f} "
                  f"| {r['rust_s']:.4f} | {r['rust_pct']:.2f} |")


def learn(runs: Path) -> None:
    names = ("episode/terrain_level", "episode/tracking", "reward/track_lin_vel_xy", "episode/length",
             "episode/return", "loss/safety")
    for method in ("baseline", "psc"):
        rows = load_jsonl(runs / f"learn_{method}.jsonl")
        print(f"\n### {method}: {len(rows)} iterations, "
              f"{rows[-1]['env_steps'] if rows else 0:,} env steps")
        if not rows:
            continue
        print("| iteration | env steps | " + " | ".join(names) + " |")
        print("|---" * (len(names) + 2) + "|")
        k = max(1, len(rows) // 8)
        for r in rows[::k] + ([rows[-1]] if (len(rows) - 1) % k else []):
            vals = []
            for n in names:
                v = metric(r, n)
                vals.append("" if v is None else f"{v:.4g}")
            print(f"| {r['iteration']} | {r['env_steps']:,} | " + " | ".join(vals) + " |")


def warp_physics(runs: Path, backends: tuple[str, ...] = ("jax", "warp")) -> None:
    """The bench tables of both backends, and the peak memory of each (backend, envs) process."""
    for b in backends:
        text(runs, f"physics_{b}.txt")
    print("\n| backend | envs | peak GPU memory |\n|---|---|---|")
    for f in sorted(runs.glob("mem_physics_*_*.txt")):
        _, _, b, n = f.stem.split("_")
        print(f"| {b} | {n} | {peak_mem(f)} |")


def warp_train(runs: Path) -> None:
    print("\n| backend | envs | env steps/s | s/iteration | first iteration s (compiles) | Rust % | peak GPU memory |")
    print("|---|---|---|---|---|---|---|")
    for f in sorted(runs.glob("metrics_*_psc_*.jsonl"), key=lambda p: (p.stem.split("_")[1], int(p.stem.split("_")[-1]))):
        b, n = f.stem.split("_")[1], f.stem.split("_")[-1]
        rows, r = load_jsonl(f), train_row(f)
        if r is None:
            print(f"| {b} | {n} | missing | | | | |")
            continue
        print(f"| {b} | {n} | {r['steps_per_s']:,.0f} | {r['iteration_s']:.3f} | {rows[0]['iteration_seconds']:.1f} "
              f"| {r['rust_pct']:.2f} | {peak_mem(runs / f'mem_train_{b}_{n}.txt')} |")


def warp_learn(runs: Path) -> None:
    names = ("episode/terrain_level", "episode/tracking", "episode/terminated", "episode/return",
             "episode/length", "env/physics_failures")
    print("\n| backend | iterations | env steps | " + " | ".join(names) + " (mean of the last 10 %) |")
    print("|---" * (len(names) + 3) + "|")
    for b in ("jax", "warp"):
        rows = load_jsonl(runs / f"learn_{b}.jsonl")
        if not rows:
            print(f"| {b} | missing |" + " |" * (len(names) + 1))
            continue
        tail = rows[-max(1, len(rows) // 10):]
        vals = []
        for n in names:
            v = [metric(r, n) for r in tail if metric(r, n) is not None]
            vals.append(f"{statistics.mean(v):.4g}" if v else "")
        print(f"| {b} | {len(rows)} | {rows[-1]['env_steps']:,} | " + " | ".join(vals) + " |")


def solver(runs: Path) -> None:
    """scripts/gpu_solver.sh: per solver setting S/L, the paper grid of one model, the env alone and
    the whole loop (env steps/s), and the eval's seconds per condition."""
    import re

    def key(p: Path, prefix: str) -> tuple[int, int]:
        s, l = p.name[len(prefix):].split(".")[0].split("-")
        return int(s), int(l)

    settings = sorted({key(p, p.name.split("_")[0] + "_") for p in runs.glob("*_*-*")
                       if re.fullmatch(r"(eval|physics|train)_\d+-\d+(\.txt)?", p.name)})
    conds = ("clean_v1", "clean_v2", "clean_v3", "noise_v1", "noise_v2", "noise_v3")
    print("| solver / ls | " + " | ".join(conds) + " | mean | eval s/condition | physics env steps/s "
          "| whole loop env steps/s | loop s/iteration |")
    print("|---" * (len(conds) + 6) + "|")
    for s, l in settings:
        cells = [""] * len(conds) + [""] * 2
        ev = runs / f"eval_{s}-{l}" / "summary.json"
        if ev.exists():
            d = json.loads(ev.read_text())
            for i, c in enumerate(conds):
                v = d["conditions"].get(c, {}).get("success_pct")
                cells[i] = "" if v is None else f"{v:.2f}"
            m = d.get("mean_success_pct")
            cells[len(conds)] = "" if m is None else f"{m:.2f}"
            secs = d.get("seconds") or {}
            per = [v for k, v in secs.items() if k in conds[1:]] if isinstance(secs, dict) else []
            cells[len(conds) + 1] = f"{statistics.mean(per):.1f}" if per else ""
        phys = ""
        pt = runs / f"physics_{s}-{l}.txt"
        if pt.exists():
            rows = [r for r in pt.read_text().splitlines() if r.startswith("| ") and r[2:3].isdigit()]
            phys = rows[-1].split("|")[4].strip() if rows else ""
        tr = train_row(runs / f"train_{s}-{l}" / "metrics.jsonl")
        loop = (f"{tr['steps_per_s']:,.0f} | {tr['iteration_s']:.3f}" if tr else " | ")
        print(f"| {s} / {l} | " + " | ".join(cells) + f" | {phys} | {loop} |")


def profile(runs: Path) -> None:
    for f in sorted(runs.glob("profile_*_*.md")):
        text(runs, f.name)


def main(argv: list[str]) -> int:
    runs, stages = Path(argv[0]), argv[1:]
    for stage in stages:
        if stage in ("physics", "iteration"):
            text(runs, f"{stage}.txt")
        elif stage == "brax":
            text(runs, "brax_peer.txt")
        elif stage == "train":
            train(runs)
        elif stage == "learn":
            learn(runs)
        elif stage == "warp_physics":
            warp_physics(runs)
        elif stage == "warp_train":
            warp_train(runs)
        elif stage == "warp_learn":
            warp_learn(runs)
        elif stage == "profile":
            profile(runs)
        elif stage == "solver":
            solver(runs)
            return 0
    tag = "_".join(stages)
    print(f"\npeak GPU memory (nvidia-smi, whole call): {peak_mem(runs / f'gpu_mem_{tag}.txt')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
