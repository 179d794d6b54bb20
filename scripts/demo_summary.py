"""Print the demo's success table: the quickstart cohort's runs next to the shipped model.

    python scripts/demo_summary.py RUNS_DIR MODEL_EVAL_DIR

Reads `RUNS_DIR/quickstart/<method>/seed_<s>/eval/summary.json` (what `psc sweep
sweeps/quickstart.toml --out RUNS_DIR` wrote) and `MODEL_EVAL_DIR/summary.json` (`psc eval
models/… --out MODEL_EVAL_DIR`). Standard library only.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__)
        return 2
    runs, model = Path(argv[0]) / "quickstart", Path(argv[1]) / "summary.json"
    rows = []
    for summary in sorted(runs.glob("*/seed_*/eval/summary.json")):
        s = json.loads(summary.read_text())
        rows.append((f"quickstart {summary.parts[-4]} {summary.parts[-3]}", s["checkpoint"]["iteration"],
                     s["mean_success_pct"]))
    if model.is_file():
        s = json.loads(model.read_text())
        rows.append((f"shipped {Path(s['checkpoint']['dir']).parents[1].name}", s["checkpoint"]["iteration"],
                     s["mean_success_pct"]))
    print(f"{'policy':<52} {'iterations':>10} {'mean success %':>15}")
    for name, it, pct in rows:
        print(f"{name:<52} {it:>10} {pct:>15.2f}")
    print("(six conditions, 300 control steps, 4 s episodes each; the quickstart runs on their 3 x 6 terrain\n"
          " with 36 envs, the shipped model — trained at paper scale — on the paper's 10 x 20 terrain with 200 envs)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
