"""A session that replays step results psc generated, for the rust-side benchmark.

`psc bench-rust-side --python` (docs/perf_rust_side.md) measures what the run loop spends between
two `Session.step` calls, the transfer of the step result through the embedded interpreter and
`bridge.py` included. It generates each iteration's arrays in Rust (cli/src/backend/synthetic.rs)
and hands them to this session once, as the bridge would have returned them (a JSON header and one
little-endian blob per array); `step` then returns them in turn, as numpy arrays of the registry's
dtypes, like `DeviceSession.step` after its device→host copy. Only numpy is used.
"""

import json
import time

import numpy as np


def _arrays(header: str, blobs) -> dict:
    """One step result's dict from its header and blobs (booleans back to `np.bool_`)."""
    out: dict = {"episodes": {}}
    for entry, blob in zip(json.loads(header)["arrays"], blobs, strict=True):
        a = np.frombuffer(blob, dtype=entry["dtype"]).reshape(entry["shape"])
        if entry["dtype"] == "|u1":
            a = a.astype(np.bool_)
        name = entry["name"]
        if name.startswith("episodes/"):
            out["episodes"][name.removeprefix("episodes/")] = a
        else:
            out[name] = a
    return out


class ReplaySession:
    """`spec_json` the spec to announce; `batches` a list of (header JSON, [bytes]) step results;
    `step_seconds` how long each step sleeps (stands for the device's iteration)."""

    def __init__(self, spec_json: str, batches, step_seconds: float = 0.0) -> None:
        self._step_seconds = step_seconds
        self._spec = json.loads(spec_json)
        self._batches = [_arrays(h, blobs) for h, blobs in batches]
        self._next = 0

    def spec(self) -> dict:
        return self._spec

    def step(self, plan: dict) -> dict:
        start = time.perf_counter()
        time.sleep(self._step_seconds)
        out = dict(self._batches[self._next % len(self._batches)])
        self._next += 1
        out["python_seconds"] = time.perf_counter() - start
        return out

    def save(self, path: str) -> None:
        with open(f"{path}/replay.json", "w") as f:
            json.dump({"next": self._next}, f)

    def restore(self, path: str) -> None:
        raise NotImplementedError("a replay session is not resumable")
