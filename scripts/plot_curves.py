"""Learning curves of one or more runs as one PNG: mean terrain level, tracking reward, episode length
and safety cost against the iteration.

    python scripts/plot_curves.py OUT.png LABEL=RUN_DIR/metrics.jsonl[.gz] ...
    python scripts/plot_curves.py OUT.png student=S/metrics.jsonl teacher=S/metrics.jsonl@teacher

A `@teacher` suffix reads a student's teacher probes (`teacher/*`, docs/distillation.md) in place
of its `episode/*` (the safety-cost panel has no probe counterpart and stays empty for it).

Reads psc's metrics.jsonl (or a gzipped copy, as kept in docs/data/). Curves are smoothed with a
moving average over SMOOTH iterations (env variable, default 10); the episode panels skip
iterations in which no episode ended (small CPU runs with long episodes have many).
"""

from __future__ import annotations

import gzip
import json
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

PANELS = (
    ("episode/terrain_level", "mean terrain level"),
    ("episode/tracking", "tracking reward (per s, max 1)"),
    ("episode/length", "episode length (control steps)"),
    ("cost/total", "safety cost per step"),
)


def load(path: str) -> list[dict]:
    opener = gzip.open if path.endswith(".gz") else open
    with opener(path, "rt") as f:
        return [json.loads(line) for line in f if line.strip()]


def smooth(y: np.ndarray, k: int = 10) -> np.ndarray:
    """Trailing moving average over k values, NaNs skipped."""
    ok = np.isfinite(y)
    c = np.cumsum(np.insert(np.where(ok, y, 0.0), 0, 0.0))
    n = np.cumsum(np.insert(ok.astype(float), 0, 0.0))
    lo = np.maximum(np.arange(1, len(y) + 1) - k, 0)
    hi = np.arange(1, len(y) + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (c[hi] - c[lo]) / (n[hi] - n[lo])


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    out, runs = argv[0], [a.split("=", 1) for a in argv[1:]]
    k = int(os.environ.get("SMOOTH", "10"))
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.3))
    for label, spec in runs:
        path, _, prefix = spec.partition("@")
        rows = load(path)
        if prefix:  # teacher/terrain_level → episode/terrain_level, …; nothing else of the run
            rows = [{"iteration": r["iteration"], "episode/count": r.get(f"{prefix}/count", 1),
                     **{"episode/" + k.split("/", 1)[1]: v for k, v in r.items() if k.startswith(prefix + "/")}}
                    for r in rows]
        it = np.array([r["iteration"] for r in rows])
        for ax, (key, title) in zip(axes, PANELS):
            y = np.array([r.get(key, np.nan) for r in rows], dtype=float)
            if key.startswith("episode/"):
                y[np.array([r.get("episode/count", 1) for r in rows]) == 0] = np.nan
            ax.plot(it, smooth(y, k), label=label, lw=1.4)
            ax.set_title(title, fontsize=10)
            ax.set_xlabel("iteration")
            ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
