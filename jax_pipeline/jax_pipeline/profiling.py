"""Profile hook: a ``jax.profiler`` trace of a few training iterations (docs/gpu.md "Profiling an iteration").

Set in the environment of ``psc train`` (or of anything that drives ``api.Session.step``):

    PSC_PROFILE_DIR=DIR          trace into DIR (TensorBoard/XProf layout: DIR/plugins/profile/RUN/),
                                 with a Perfetto JSON beside the XPlane file
    PSC_PROFILE_ITERATIONS=N     iterations to trace (default 5)
    PSC_PROFILE_SKIP=K           iterations before the trace starts (default 1: the compiling one)

Tracing records and changes no result; the traced iterations' wall times include its overhead.
``scripts/profile_summary.py DIR`` lists the top ops by time.
"""

from __future__ import annotations

import atexit
import os
import sys

import jax


def _count(environ, name: str, default: int, least: int) -> int:
    text = environ.get(name, "")
    if text == "":
        return default
    try:
        value = int(text)
    except ValueError:
        value = least - 1
    if value < least:
        raise ValueError(f"{name} must be a whole number ≥ {least} (got {text!r})")
    return value


class IterationProfiler:
    """Starts the trace before iteration SKIP + 1 and stops it after iteration SKIP + N (or at exit)."""

    def __init__(self, environ=None):
        environ = os.environ if environ is None else environ
        self.dir = environ.get("PSC_PROFILE_DIR", "")
        self.iterations = _count(environ, "PSC_PROFILE_ITERATIONS", 5, 1)
        self.skip = _count(environ, "PSC_PROFILE_SKIP", 1, 0)
        self.done = 0
        self.tracing = False

    def before(self) -> None:
        if self.dir and not self.tracing and self.done == self.skip:
            os.makedirs(self.dir, exist_ok=True)
            jax.profiler.start_trace(self.dir, create_perfetto_trace=True)
            self.tracing = True
            atexit.register(self._stop)

    def after(self) -> None:
        self.done += 1
        if self.tracing and self.done == self.skip + self.iterations:
            self._stop()

    def _stop(self) -> None:
        if self.tracing:
            self.tracing = False
            jax.profiler.stop_trace()
            traced = self.done - self.skip
            print(f"profile: {traced} iteration(s) after the first {self.skip} traced into {self.dir} "
                  f"(scripts/profile_summary.py {self.dir})", file=sys.stderr, flush=True)
