"""Where a pytest run's time goes: per test, wall time and XLA compiles (a pytest plugin).

Load it with `-p pytest_compile_report` (scripts/ on PYTHONPATH; docs/testing.md). Per test (its
setup, call and teardown together, so a module fixture counts for the first test that uses it):

- `wall_s`: the test's wall time;
- `compiles`: XLA executables built in this process (JAX's backend-compile event; a persistent
  cache hit counts in `cache_hits`, not here), `compile_s` their time, `trace_s` the time spent
  tracing and lowering to MLIR (in this process);
- `new_cache_files`: entries added to `$JAX_COMPILATION_CACHE_DIR` while the test ran, which also
  counts the compiles of `psc` child processes (`new_programs` in the JSON lines names those that
  took ≥ 3 s, with the seconds JAX stored) (only compiles longer than JAX's
  `jax_persistent_cache_min_compile_time_secs`, 1 s by default, 0 under psc, are stored there);
  under pytest-xdist it includes what the other workers added meanwhile.

Compile counts do not depend on the machine's load, times do. At the end the slowest tests are
printed (`PSC_COMPILE_REPORT_TOP`, default 40) with the totals; `PSC_COMPILE_REPORT=FILE` also appends
one JSON line per test to FILE (under pytest-xdist each worker appends its own lines), and
`python scripts/pytest_compile_report.py FILE...` prints the table of such files, and
`python scripts/pytest_compile_report.py --cache DIR` the programs in a compilation cache directory
with the compile time JAX stored for each. The integration tests' `run_psc` (tests/conftest.py)
appends one JSON line per `psc` process to `$PSC_TEST_TIMES` when it is set;
`python scripts/pytest_compile_report.py --psc-times FILE` prints those processes, slowest first.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

_BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"
_TRACE = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration")
_CACHE_HIT = "/jax/compilation_cache/cache_hits"
_CACHE_SAVED = "/jax/compilation_cache/compile_time_saved_sec"

_current: dict | None = None
_records: list[dict] = []
_listening = False


def _listen() -> None:
    """Register JAX's monitoring listeners once (JAX imported on first use)."""
    global _listening
    if _listening:
        return
    try:
        from jax import monitoring
    except ImportError:
        return
    _listening = True
    hits_pending = [0]

    def on_duration(event: str, duration: float, **_kw) -> None:
        if _current is None:
            return
        if event == _BACKEND_COMPILE:
            # A persistent-cache hit also passes through the backend-compile timer: it is a hit
            # when a hit event came since the last compile event.
            if hits_pending[0]:
                hits_pending[0] -= 1
                _current["cache_load_s"] += duration
            else:
                _current["compiles"] += 1
                _current["compile_s"] += duration
        elif event in _TRACE:
            _current["trace_s"] += duration

    def on_event(event: str, **_kw) -> None:
        if event == _CACHE_HIT and _current is not None:
            _current["cache_hits"] += 1
            hits_pending[0] += 1

    monitoring.register_event_duration_secs_listener(on_duration)
    monitoring.register_event_listener(on_event)


def _cache_names() -> set[str]:
    d = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if not d or not os.path.isdir(d):
        return set()
    return {name for name in os.listdir(d) if name.endswith("-cache")}


def _stored_compile_s(name: str, cache_dir: str | None = None) -> int | None:
    """The compile seconds JAX stored with a cache entry (whole seconds, as measured when it was
    compiled; None: unreadable or zstd-compressed, with the zstandard package)."""
    import zlib

    try:
        blob = zlib.decompress(Path(cache_dir or os.environ["JAX_COMPILATION_CACHE_DIR"], name).read_bytes())
    except (OSError, zlib.error):
        return None
    return int.from_bytes(blob[:4], "big")


_controller = False


def pytest_configure(config) -> None:
    global _controller
    # The pytest-xdist controller replays its workers' start/finish hooks: only workers record.
    _controller = bool(getattr(config.option, "numprocesses", None)) and not hasattr(config, "workerinput")
    _listen()


def pytest_runtest_logstart(nodeid, location) -> None:  # noqa: ARG001
    global _current
    if _controller:
        return
    _listen()  # the test modules have imported JAX by now
    _current = {"test": nodeid, "wall_s": 0.0, "compiles": 0, "compile_s": 0.0, "trace_s": 0.0,
                "cache_hits": 0, "cache_load_s": 0.0, "new_cache_files": 0,
                "_t0": time.perf_counter(), "_files0": _cache_names()}


def pytest_runtest_logfinish(nodeid, location) -> None:  # noqa: ARG001
    global _current
    if _current is None or _current["test"] != nodeid:
        return
    rec = _current
    _current = None
    rec["wall_s"] = time.perf_counter() - rec.pop("_t0")
    new = sorted(_cache_names() - rec.pop("_files0"))
    rec["new_cache_files"] = len(new)
    # The programs that took ≥ 3 s to compile, by name (jitted function + key prefix) and seconds.
    big = [(n, _stored_compile_s(n)) for n in new]
    rec["new_programs"] = [f"{n.rsplit('-', 2)[0]}-{n.rsplit('-', 2)[1][:6]}:{s}s" for n, s in big if s and s >= 3]
    rec["worker"] = os.environ.get("PYTEST_XDIST_WORKER", "main")
    _records.append(rec)
    path = os.environ.get("PSC_COMPILE_REPORT")
    if path:
        with open(path, "a") as f:
            f.write(json.dumps(rec) + "\n")


def table(records: list[dict], top: int) -> str:
    cols = ("wall_s", "compiles", "compile_s", "trace_s", "cache_hits", "new_cache_files")
    rows = sorted(records, key=lambda r: -r["wall_s"])[:top]
    out = [f"{'wall_s':>8} {'compiles':>8} {'compile_s':>9} {'trace_s':>8} {'hits':>5} {'new_cache':>9}  test"]
    for r in rows:
        out.append(f"{r['wall_s']:8.1f} {r['compiles']:8d} {r['compile_s']:9.1f} {r['trace_s']:8.1f} "
                   f"{r['cache_hits']:5d} {r['new_cache_files']:9d}  {r['test']}")
    total = {c: sum(r[c] for r in records) for c in cols}
    out.append(f"{total['wall_s']:8.1f} {total['compiles']:8d} {total['compile_s']:9.1f} {total['trace_s']:8.1f} "
               f"{total['cache_hits']:5d} {total['new_cache_files']:9d}  TOTAL over {len(records)} tests"
               " (wall summed over workers)")
    return "\n".join(out)


def pytest_terminal_summary(terminalreporter) -> None:
    if not _records:
        return
    top = int(os.environ.get("PSC_COMPILE_REPORT_TOP", "40"))
    terminalreporter.write_sep("=", "time and XLA compiles per test (pytest_compile_report)")
    terminalreporter.write_line(table(_records, top))


def cache_table(cache_dir: str) -> str:
    """The programs in a persistent compilation cache by jitted function: entries and the compile
    seconds JAX stored with each."""
    from collections import defaultdict

    per_fn: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for name in os.listdir(cache_dir):
        if not name.endswith("-cache") or (secs := _stored_compile_s(name, cache_dir)) is None:
            continue
        fn = name.rsplit("-", 2)[0]
        per_fn[fn][0] += 1
        per_fn[fn][1] += secs
    rows = sorted(per_fn.items(), key=lambda kv: -kv[1][1])
    out = [f"{'compile_s':>9} {'entries':>7}  jitted function"]
    out += [f"{secs:9d} {n:7d}  {fn}" for fn, (n, secs) in rows]
    out.append(f"{sum(v[1] for _, v in rows):9d} {sum(v[0] for _, v in rows):7d}  TOTAL")
    return "\n".join(out)


def _read_lines(*paths: str) -> list[dict]:
    return [json.loads(line) for p in paths for line in Path(p).read_text().splitlines() if line]


def psc_times_table(path: str, top: int) -> str:
    """The `psc` processes of an integration run ($PSC_TEST_TIMES lines), slowest first, with totals."""
    recs = _read_lines(path)
    rows = sorted(recs, key=lambda r: -r["seconds"])
    out = [f"{'seconds':>8} {'exit':>4}  command  test"]
    out += [f"{r['seconds']:8.1f} {r['code']:4d}  {r['command']:8} {r['test'].split('::')[-1]}" for r in rows[:top]]
    over = [r for r in recs if r["seconds"] >= 3]
    out.append(f"{sum(r['seconds'] for r in recs):8.1f}       TOTAL over {len(recs)} processes "
               f"({len(over)} of them ≥ 3 s: {sum(r['seconds'] for r in over):.1f} s)")
    return "\n".join(out)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--cache"]:
        print(cache_table(sys.argv[2]))
    elif sys.argv[1:2] == ["--psc-times"]:
        print(psc_times_table(sys.argv[2], int(os.environ.get("PSC_COMPILE_REPORT_TOP", "40"))))
    else:
        print(table(_read_lines(*sys.argv[1:]), int(os.environ.get("PSC_COMPILE_REPORT_TOP", "40"))))
