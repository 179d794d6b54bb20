"""Time the evaluation protocol on this device: a fresh (untrained) Session's checkpoint, evaluated
with a config's ``[eval]`` section, per condition wall time and env steps/s.

    python -m jax_pipeline.evaluation.bench CONFIG.toml [OUT_DIR] [key=value ...]

The untrained policy falls quickly, so episodes are short, but the physics per control step is the
same as for a trained one: the numbers measure the evaluation's cost, not a policy's quality.
Overrides use the config's dotted keys (``env.num_envs=1000`` keeps the throw-away training state
small; it does not change the evaluation).
"""

from __future__ import annotations

import json
import platform
import sys
import tempfile
import time
from pathlib import Path


def _parse_override(text: str):
    key, _, raw = text.partition("=")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key, value


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    import jax

    from jax_pipeline import api, config

    path = argv[0]
    out_dir = Path(argv[1]) if len(argv) > 1 and "=" not in argv[1] else None
    overrides = dict(_parse_override(a) for a in argv[1:] if "=" in a)
    cfg = config.from_toml(path, overrides)
    config_json = json.dumps(config.to_dict(cfg))
    t0 = time.perf_counter()
    session = api.Session(config_json)
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Path(tmp) / "iter_000000"
        (ckpt / "python").mkdir(parents=True)
        session.save(str(ckpt / "python"))
        setup = time.perf_counter() - t0
        t0 = time.perf_counter()
        eval_dir = out_dir or Path(tmp) / "eval"
        summary = api.evaluate(config_json, str(ckpt), str(eval_dir), "iter_000000")
        total = time.perf_counter() - t0
    ev = cfg.eval
    steps = ev.num_envs * ev.steps
    result = {
        "device": str(jax.devices()[0]),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "config": path,
        "overrides": overrides,
        "eval": {"num_envs": ev.num_envs, "steps": ev.steps, "conditions": len(summary["conditions"])},
        "session_setup_s": setup,
        "evaluate_total_s": total,
        "load_s": summary["seconds"]["load"],
        "conditions": {
            name: {"seconds": c["seconds"], "env_steps_per_s": steps / c["seconds"],
                   "episodes": c["episodes"], "success_pct": c["success_pct"]}
            for name, c in summary["conditions"].items()
        },
    }
    print(json.dumps(result, indent=1))
    if out_dir:
        (out_dir / "eval_bench.json").write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
