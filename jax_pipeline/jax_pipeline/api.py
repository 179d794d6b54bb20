"""The module Rust imports (docs/architecture.md, "Python API").

API_VERSION must equal the CLI's `psc::API_VERSION`; Rust refuses to start on a mismatch.
"""

from __future__ import annotations

API_VERSION: int = 1


# ---------------------------------------------------------------------------------------------
# Evaluation and report figures (branch `evalrep`; `psc eval`, `psc report`).
# ---------------------------------------------------------------------------------------------


def evaluate(config_json: str, checkpoint_dir: str, out_dir: str, checkpoint_id: str) -> dict:
    """Run the six-condition evaluation of one checkpoint and write ``out_dir`` (RUN_DIR/eval/).

    ``config_json``: the run's resolved config (with any ``eval.*`` overrides) as JSON;
    ``checkpoint_dir``: ``RUN_DIR/checkpoints/iter_NNNNNN`` (holding ``python/`` and
    ``manifest.json``) or directly the directory ``Session.save`` wrote; ``checkpoint_id``: the
    name Rust reports (e.g. ``iter_003000``). Writes ``summary.json``, ``conditions.csv``,
    ``diagnostics.csv`` and returns the summary (docs/evaluation.md).
    """
    from jax_pipeline.evaluation import protocol

    return protocol.evaluate(config_json, checkpoint_dir, out_dir, checkpoint_id)


def report_figures(data_json: str, out_dir: str) -> list[str]:
    """Training curves and the PSC − LP allocation heatmap for `psc report`; returns PNG paths.

    ``data_json``: ``{"curves": {method: {seed: {"iteration": [...], metric: [...]}}},
    "allocation": {method: {seed: [[A over levels × types]]}}, "metrics": [names]}``.
    """
    import json

    from jax_pipeline.report import figures

    return figures.make_figures(json.loads(data_json), out_dir)
