"""The evaluation protocol of one checkpoint: six conditions → summary.json, conditions.csv, diagnostics.csv.

Paper Sec. 3 "Evaluation protocol" / docs/evaluation.md: the final checkpoint's deterministic policy on
the grid of :mod:`~jax_pipeline.evaluation.grid` (clean/noise × v), success over completed episodes,
and the safety-critic diagnostics of Sec. 3.2 over the clean conditions — per clean condition and
pooled over all of them (``diagnostics.clean_pooled``: one number per seed for the paper's Table 3).
The file formats are documented in docs/evaluation.md; `psc report` reads them.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from jax_pipeline import config
from jax_pipeline.evaluation import diagnostics, episodes, grid

SUMMARY_VERSION = 1

# The CSV columns, from the registry psc's fake evaluation writes them from too (diagnostics.json).
CONDITION_COLUMNS: tuple[str, ...] = tuple(diagnostics.REGISTRY["conditions_csv"])
DIAGNOSTIC_COLUMNS: tuple[str, ...] = tuple(diagnostics.REGISTRY["diagnostics_csv"])


def resolve_checkpoint(checkpoint_dir: str | Path) -> tuple[Path, Path | None]:
    """(directory the Python state was saved in, the checkpoint's manifest.json or None).

    Accepts ``RUN_DIR/checkpoints/iter_NNNNNN`` (Python state under ``python/``) or the state
    directory itself.
    """
    ckpt = Path(checkpoint_dir)
    if not ckpt.is_dir():
        raise FileNotFoundError(f"checkpoint directory {ckpt} does not exist")
    state_dir = ckpt / "python" if (ckpt / "python").is_dir() else ckpt
    manifest = ckpt / "manifest.json"
    return state_dir, manifest if manifest.is_file() else None


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def config_summary(cfg: config.Config) -> dict:
    """What a reader needs to know the evaluation was the same across runs."""
    ev = cfg.eval
    return {
        "seed": cfg.seed,
        "method": cfg.curriculum.method,
        "eval": {
            "num_envs": ev.num_envs,
            "steps": ev.steps,
            "timeout_s": ev.timeout_s,
            "seed": ev.seed,
            "noise_multiplier": ev.noise_multiplier,
            "clean_noise_scale": ev.clean_noise_scale,
            "nominal_noise_scale": cfg.env.noise_scale,
            "occupancy": list(ev.occupancy),
            "horizon": ev.horizon,
            "commands": [list(c) for c in ev.commands],
            "pushes": ev.pushes,
        },
        "terrain": {"num_levels": cfg.env.terrain.num_levels, "num_types": cfg.env.terrain.num_types,
                    "seed": cfg.env.terrain.seed},
        "control_dt": cfg.env.control_dt,
        "safety_discount": cfg.env.safety.discount,
        "safety_critic": {"num_quantiles": cfg.safety_critic.num_quantiles,
                          "alpha": cfg.safety_critic.alpha},
        "solver": {"iterations": cfg.env.solver_iterations, "ls_iterations": cfg.env.ls_iterations},
    }


def condition_record(cond: grid.Condition, steps: int, stats: dict) -> dict:
    return {
        "noisy": cond.noisy,
        "occupancy": cond.occupancy,
        "noise_scale": cond.noise_scale,
        "num_envs": cond.num_envs,
        "steps": steps,
        "level_counts": list(cond.level_counts),
        "assignment_sha256": cond.assignment_sha256,
        **stats,
    }


def _fmt(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def conditions_csv(conditions: dict[str, dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CONDITION_COLUMNS)
    for name, c in conditions.items():
        causes = c["failure_causes"]
        row = dict(c, condition=name, base_contact_failures=causes.get("base_contact"),
                   physics_failures=causes.get("physics_failure"))
        w.writerow([_fmt(row.get(col)) for col in CONDITION_COLUMNS])
    return buf.getvalue()


def diagnostics_csv(summary: dict) -> str:
    """One row per (clean condition or ``clean_pooled``, metric)."""
    per_condition = {name: c["diagnostics"] for name, c in summary["conditions"].items()
                     if "diagnostics" in c}
    if "diagnostics" in summary:
        per_condition["clean_pooled"] = summary["diagnostics"]["clean_pooled"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(DIAGNOSTIC_COLUMNS)
    for name, diag in per_condition.items():
        for metric in diagnostics.METRICS:
            row = dict(diag[metric], condition=name, metric=metric)
            w.writerow([_fmt(row.get(col)) for col in DIAGNOSTIC_COLUMNS])
    return buf.getvalue()


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


NO_CRITIC = "the run has no safety critic (safety_critic.enabled = false)"


def no_critic_diagnostics() -> dict:
    return {name: {"value": None, "reason": NO_CRITIC} for name in diagnostics.METRICS}


def terrain_kinds(cfg: config.Config) -> tuple[np.ndarray, tuple[str, ...], tuple[int, ...]]:
    """(kind index of each terrain column i32[T], the kind names, columns per kind): the T columns
    grouped by sub-terrain kind (env.terrain.proportions decides how many columns each has)."""
    from jax_pipeline.env.terrain import TERRAIN_TYPES, column_types  # late: imports the env package

    kinds = np.asarray(column_types(cfg.env.terrain), dtype=np.int64)
    columns = tuple(int((kinds == k).sum()) for k in range(len(TERRAIN_TYPES)))
    return kinds, tuple(TERRAIN_TYPES), columns


def command_indices(command: np.ndarray, commands) -> np.ndarray:
    """i32[N]: the index in ``eval.commands`` of each env's command row (the grid assigned them)."""
    table = np.asarray(commands, dtype=np.float32).reshape(-1, 3)
    dist = np.abs(np.asarray(command, dtype=np.float32)[:, None, :] - table[None]).sum(-1)
    index = dist.argmin(axis=1)
    if dist.size and not np.all(dist[np.arange(len(index)), index] == 0):
        raise ValueError("an env's command is not one of eval.commands")
    return index.astype(np.int32)


def condition_result(cfg: config.Config, cond: grid.Condition, streams: dict,
                     has_critic: bool = True) -> tuple[dict, dict | None]:
    """(summary record, diagnostics state table or None) of one condition's [S, N] streams."""
    kinds, kind_names, kind_columns = terrain_kinds(cfg)
    stats = episodes.outcome_statistics(
        streams["terminated"], streams["truncated"], streams["collision"], streams["contact"],
        level=cond.level, num_levels=cfg.env.terrain.num_levels, control_dt=cfg.env.control_dt,
        physics_failure=streams.get("physics_failure"),
        terrain_kind=kinds[cond.terrain_type], kind_names=kind_names, kind_columns=kind_columns,
        command_index=command_indices(cond.command, cfg.eval.commands),
        commands=tuple(tuple(c) for c in cfg.eval.commands),
        off_tiles=streams.get("off_tiles"),
    )
    record = condition_record(cond, int(streams["terminated"].shape[0]), stats)
    table = None
    if not cond.noisy and not has_critic:
        record["diagnostics"] = no_critic_diagnostics()
    elif not cond.noisy:
        table = diagnostics.state_table(streams, cfg.eval.horizon, cfg.env.safety.discount)
        record["diagnostics"] = diagnostics.critic_diagnostics(table)
    return record, table


def summarize(cfg: config.Config, checkpoint: dict, records: dict[str, dict], tables: list[dict],
              seconds: dict[str, float]) -> dict:
    """The summary.json object (docs/evaluation.md) from the per-condition records and tables."""
    summary = {
        "summary_version": SUMMARY_VERSION,
        "checkpoint_id": checkpoint["id"],
        "checkpoint_manifest_sha256": checkpoint.get("manifest_sha256"),
        "checkpoint": checkpoint,
        "config": config_summary(cfg),
        "conditions": records,
        "mean_success_pct": _mean([c["success_pct"] for c in records.values()]),
    }
    clean = [name for name, c in records.items() if not c["noisy"]]
    if tables:
        summary["diagnostics"] = {
            "clean_pooled": diagnostics.critic_diagnostics(diagnostics.pool_tables(tables)),
            "pooled_conditions": clean,
        }
    elif clean:
        summary["diagnostics"] = {"clean_pooled": no_critic_diagnostics(), "pooled_conditions": clean}
    summary["seconds"] = seconds
    return summary


def _progress(name: str, record: dict) -> None:
    """One line per finished condition on stderr (an evaluation at paper scale takes minutes)."""
    pct = record["success_pct"]
    print(f"eval {name}: {record['episodes']} episodes, success "
          f"{'n/a' if pct is None else f'{pct:.2f} %'}, {record['seconds']:.1f} s",
          file=sys.stderr, flush=True)


def _mean(values: list) -> float | None:
    vals = [v for v in values if v is not None]
    return sum(vals) / len(vals) if vals else None


def write_outputs(summary: dict, out_dir: str | Path) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _write_atomic(out / "conditions.csv", conditions_csv(summary["conditions"]))
    _write_atomic(out / "diagnostics.csv", diagnostics_csv(summary))
    _write_atomic(out / "summary.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")


def evaluate(config_json: str, checkpoint_dir: str, out_dir: str, checkpoint_id: str) -> dict:
    """api.evaluate: restore the checkpoint's params, run every condition, write the outputs."""
    from jax_pipeline.evaluation import rollout  # JAX / MJX only past this point

    cfg = config.from_json(config_json)
    # psc validated [eval] with the key to change (cli/src/config.rs); only the invariants here
    assert cfg.eval.num_envs >= 1 and cfg.eval.steps >= 1 and cfg.eval.occupancy, "unvalidated [eval]"
    state_dir, manifest = resolve_checkpoint(checkpoint_dir)
    checkpoint = {
        "id": checkpoint_id,
        "dir": str(Path(checkpoint_dir).resolve()),
        "manifest_sha256": file_sha256(manifest) if manifest else None,
    }
    if manifest:
        try:
            meta = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"checkpoint manifest {manifest} is not readable JSON: {err}") from err
        for key in ("iteration", "env_steps"):
            if isinstance(meta, dict) and key in meta:
                checkpoint[key] = meta[key]
    t0 = time.perf_counter()
    evaluator = rollout.Evaluator(cfg, state_dir)
    seconds = {"load": time.perf_counter() - t0}
    records, tables = {}, []
    for cond in grid.conditions(cfg):
        t0 = time.perf_counter()
        streams = evaluator.run(cond)
        # Per condition, so only one condition's [S, N] streams are on the host at a time.
        records[cond.name], table = condition_result(cfg, cond, streams, evaluator.has_safety_critic)
        if table is not None:
            tables.append(table)
        seconds[cond.name] = time.perf_counter() - t0
        records[cond.name]["seconds"] = seconds[cond.name]
        _progress(cond.name, records[cond.name])
    summary = summarize(cfg, checkpoint, records, tables, seconds)
    write_outputs(summary, out_dir)
    return summary
