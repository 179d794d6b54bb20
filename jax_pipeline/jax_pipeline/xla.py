"""`jit_long_running`: `jax.jit` of a program that runs for thousands of steps, at XLA's full optimization.

XLA compiles at backend optimization level 3 unless `XLA_FLAGS` says otherwise. The test suite
says otherwise (`make test` and `make test-fast` export `XLA_FLAGS=--xla_backend_optimization_level=0`,
docs/testing.md): on CPU the MJX env's programs then compile in roughly half the time and run two
to three times slower, which pays for the suite's many programs that run a few iterations or steps
each. A program built here keeps level 3 whatever `XLA_FLAGS` says, because it runs long even
there: the evaluation rollout of a teacher (the suite evaluates the quickstart grid, thousands of
steps per condition) and the standing tests' 20-s rollouts. The student's evaluation
(`distill/evaluation.py`) is not built here: the suite evaluates students on 40-step grids but in
one sweep, so its compile is the larger share. Without such flags (every run, sweep and GPU job)
the level is the one XLA would use anyway.

The level is a compile option, which JAX hashes into its persistent-cache keys; processes that run
with the same `XLA_FLAGS` (the suite's pytest processes and their `psc` children) share entries.
"""

from __future__ import annotations

from typing import Any, Callable

import jax

# XLA's default (DebugOptions' xla_backend_optimization_level).
FULL_OPTIMIZATION = {"xla_backend_optimization_level": 3}


def jit_long_running(fun: Callable, **kwargs: Any) -> Callable:
    """`jax.jit(fun, **kwargs)`, compiled at XLA's full backend optimization level."""
    return jax.jit(fun, compiler_options=FULL_OPTIMIZATION, **kwargs)
