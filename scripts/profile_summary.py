#!/usr/bin/env python3
"""Top XLA ops by time in a jax.profiler trace (docs/gpu.md "Profiling an iteration").

    python3 scripts/profile_summary.py DIR [--top N] [--by op|module|scope] [--depth K]

DIR is a PSC_PROFILE_DIR (or any `jax.profiler.trace(..., create_perfetto_trace=True)` directory);
the newest `perfetto_trace.json.gz` under it is read (standard library only). Counted: the events
of executed XLA ops (those with an `hlo_op` argument), on the device processes (`/device:…`) when
the trace has any, else on the host (a CPU run). Grouped by
  op      the HLO op (fusion, custom call, …) — default
  module  the jitted program (`hlo_module`)
  scope   the first K (default 3) parts of the op's JAX name stack (`tf_op`/`long_name`, where the
          trace has it; else the op) — which part of the program the time went to
Prints a Markdown table: total ms, share of all counted op time, calls, mean µs.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import sys
from pathlib import Path


def newest_trace(root: Path) -> Path:
    found = sorted(root.rglob("perfetto_trace.json.gz"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise FileNotFoundError(f"no perfetto_trace.json.gz under {root} (was the trace written?)")
    return found[-1]


def op_events(events: list[dict]) -> tuple[list[dict], list[str]]:
    """The XLA-op events to count and the names of the processes they come from."""
    names = {e["pid"]: e["args"]["name"] for e in events
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    ops = [e for e in events if e.get("ph") == "X" and "hlo_op" in e.get("args", {})]
    device = {pid for pid, n in names.items() if n.startswith("/device:")}
    on_device = [e for e in ops if e["pid"] in device]
    chosen = on_device if on_device else ops
    return chosen, sorted({names.get(e["pid"], str(e["pid"])) for e in chosen})


def key_of(event: dict, by: str, depth: int) -> str:
    args = event["args"]
    if by == "module":
        return args.get("hlo_module", "?")
    if by == "scope":
        stack = args.get("tf_op") or args.get("long_name") or ""
        parts = [p for p in stack.split("/") if p]
        return "/".join(parts[:depth]) if parts else args["hlo_op"]
    return args["hlo_op"]


def summarize(path: Path, by: str = "op", top: int = 25, depth: int = 3) -> str:
    with gzip.open(path, "rt") as f:
        events = json.load(f)["traceEvents"]
    ops, procs = op_events(events)
    if not ops:
        raise ValueError(f"{path}: no XLA op events (no `hlo_op` arguments) in the trace")
    total = collections.Counter()
    calls = collections.Counter()
    for e in ops:
        k = key_of(e, by, depth)
        total[k] += float(e.get("dur", 0.0))
        calls[k] += 1
    all_us = sum(total.values())
    span_us = max(e["ts"] + e.get("dur", 0.0) for e in ops) - min(e["ts"] for e in ops)
    lines = [
        f"trace: {path}",
        f"processes: {', '.join(procs)}; {len(ops)} op events; op time {all_us / 1e3:,.1f} ms "
        f"over a {span_us / 1e3:,.1f} ms span (streams overlap: op time can exceed the span)",
        "",
        f"| # | {by} | ms | share | calls | mean µs |",
        "|---:|---|---:|---:|---:|---:|",
    ]
    for i, (k, us) in enumerate(total.most_common(top), 1):
        lines.append(f"| {i} | `{k}` | {us / 1e3:,.2f} | {us / all_us:.1%} | {calls[k]} | "
                     f"{us / calls[k]:,.1f} |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--by", choices=("op", "module", "scope"), default="op")
    ap.add_argument("--depth", type=int, default=3)
    a = ap.parse_args(argv)
    if a.top < 1 or a.depth < 1:
        print("profile_summary: --top and --depth must be ≥ 1", file=sys.stderr)
        return 2
    try:
        print(summarize(newest_trace(a.dir), a.by, a.top, a.depth))
    except (FileNotFoundError, ValueError) as e:
        print(f"profile_summary: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
