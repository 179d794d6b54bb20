"""The six-condition evaluation grid (paper Sec. 3 "Evaluation protocol"; docs/evaluation.md).

A condition is (observation noise, terrain occupancy v). Noise: ``clean`` multiplies the nominal
policy-observation noise ranges (``cfg.env.noise_scale``, 1.0 by default) by
``cfg.eval.clean_noise_scale`` (0.0: uncorrupted observations, as Isaac Lab's play configs), ``noise``
by ``cfg.eval.noise_multiplier`` (2.0: "Observation noise doubles the nominal policy-observation noise
ranges"). Occupancy: env levels follow

    p_v(ℓ) ∝ (ℓ + 1)^(v − 1),   ℓ = 1 … L (the paper's 1-based levels; grid row i = ℓ − 1),

so v = 1 is uniform over levels and larger v puts more envs on harder levels.

Everything here is deterministic numpy: the same config gives, for every method and seed, the same
env → (level, terrain type, command) assignment, and :func:`assignment_sha256` lets anyone check
that two evaluations used identical cells and commands.

Assignment of N envs on the L × T grid with C commands (docs/evaluation.md):

1. exact per-level counts n_ℓ from p_v by largest-remainder (Hamilton) rounding in exact rational
   arithmetic: n_ℓ = ⌊N·p_v(ℓ)⌋, then the N − Σ⌊·⌋ leftover envs go one each to the levels with
   the largest fractional parts N·p_v(ℓ) − ⌊N·p_v(ℓ)⌋, ties to the lower level;
2. envs are laid out in contiguous level blocks in env-index order (block ℓ = 0 first);
3. terrain type τ_i = i mod T and command c_i = (k + ⌊k / lcm(T, C)⌋) mod C with k = i mod (T·C):
   types cycle through each level block, commands cycle fast inside every block, and every run of
   T·C consecutive envs holds each (type, command) pair exactly once.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from fractions import Fraction

import numpy as np

from jax_pipeline.config import Config

ASSIGNMENT_HASH_HEADER = "psc-eval-assignment-v1"


def occupancy_weights(v: int, num_levels: int) -> list[Fraction]:
    """Exact p_v(ℓ) ∝ (ℓ + 1)^(v − 1) with the paper's 1-based levels ℓ ∈ {1 … L} (psc.tex
    Sec. 3, ℓ ∈ {1, …, L}): index i = 0 … L − 1 gets (i + 2)^(v − 1); normalized, sums to exactly 1."""
    if num_levels < 1:
        raise ValueError(f"num_levels must be >= 1, got {num_levels}")
    raw = [Fraction(i + 2) ** (v - 1) for i in range(num_levels)]
    total = sum(raw)
    return [w / total for w in raw]


def level_counts(v: int, num_levels: int, num_envs: int) -> tuple[int, ...]:
    """Envs per level: largest-remainder rounding of N·p_v(ℓ), leftover ties to the lower level.

    The counts sum to ``num_envs`` exactly. Example (paper scale, N = 1000, L = 10):
    v = 1 → 100 each; v = 2 → (31, 46, 62, 77, 92, 108, 123, 138, 154, 169);
    v = 3 → (8, 18, 32, 49, 71, 97, 127, 160, 198, 240).
    """
    if num_envs < 0:
        raise ValueError(f"num_envs must be >= 0, got {num_envs}")
    quotas = [num_envs * p for p in occupancy_weights(v, num_levels)]
    counts = [math.floor(q) for q in quotas]
    leftover = num_envs - sum(counts)
    # Stable sort on descending remainder: equal remainders keep level order (lower level first).
    order = sorted(range(num_levels), key=lambda ell: -(quotas[ell] - counts[ell]))
    for ell in order[:leftover]:
        counts[ell] += 1
    return tuple(counts)


def assign(
    num_envs: int,
    num_levels: int,
    num_types: int,
    commands: tuple[tuple[float, float, float], ...],
    v: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Env → cell and command for occupancy v (module docstring, steps 1–3).

    Returns ``level i32[N]``, ``terrain_type i32[N]``, ``command f32[N, 3]``.
    """
    if num_types < 1:
        raise ValueError(f"num_types must be >= 1, got {num_types}")
    if len(commands) < 1:
        raise ValueError("eval.commands is empty: give at least one (vx, vy, wz) command")
    counts = level_counts(v, num_levels, num_envs)
    level = np.repeat(np.arange(num_levels, dtype=np.int32), counts)
    idx = np.arange(num_envs, dtype=np.int64)
    terrain_type = (idx % num_types).astype(np.int32)
    n_cmd = len(commands)
    period = math.lcm(num_types, n_cmd)
    k = idx % (num_types * n_cmd)
    cmd_index = (k + k // period) % n_cmd
    table = np.asarray(commands, dtype=np.float32).reshape(n_cmd, 3)
    command = table[cmd_index]
    return level, terrain_type, command


def assignment_sha256(level: np.ndarray, terrain_type: np.ndarray, command: np.ndarray) -> str:
    """sha256 (hex) of the canonical bytes of an env → (level, type, command) assignment.

    Canonical bytes = ASCII ``"psc-eval-assignment-v1 n=<N>\\n"`` ‖ level as int32 little-endian
    [N] ‖ terrain_type as int32 LE [N] ‖ command as float32 LE [N, 3] in row-major order.
    """
    level = np.asarray(level)
    n = level.shape[0]
    if np.shape(terrain_type) != (n,) or np.shape(command) != (n, 3):
        raise ValueError(
            f"assignment shapes disagree: level {level.shape}, terrain_type "
            f"{np.shape(terrain_type)}, command {np.shape(command)} (want [N], [N], [N, 3])"
        )
    h = hashlib.sha256()
    h.update(f"{ASSIGNMENT_HASH_HEADER} n={n}\n".encode("ascii"))
    h.update(np.ascontiguousarray(level, dtype="<i4").tobytes())
    h.update(np.ascontiguousarray(terrain_type, dtype="<i4").tobytes())
    h.update(np.ascontiguousarray(command, dtype="<f4").tobytes())
    return h.hexdigest()


@dataclasses.dataclass(frozen=True, eq=False)
class Condition:
    """One evaluation condition: its noise scale and its fixed per-env cells and commands."""

    name: str  # clean_v1 … noise_v3
    noisy: bool
    occupancy: int  # v
    noise_scale: float  # env.noise_scale used for the policy observations
    level_counts: tuple[int, ...]
    level: np.ndarray  # i32[N]
    terrain_type: np.ndarray  # i32[N]
    command: np.ndarray  # f32[N, 3]

    @property
    def num_envs(self) -> int:
        return int(self.level.shape[0])

    @property
    def assignment_sha256(self) -> str:
        return assignment_sha256(self.level, self.terrain_type, self.command)

    def eval_assignment(self):
        """The env's :class:`~jax_pipeline.env.types.EvalAssignment` pytree (device arrays)."""
        import jax.numpy as jnp

        from jax_pipeline.env.types import EvalAssignment

        return EvalAssignment(
            level=jnp.asarray(self.level, dtype=jnp.int32),
            terrain_type=jnp.asarray(self.terrain_type, dtype=jnp.int32),
            command=jnp.asarray(self.command, dtype=jnp.float32),
        )


def condition_name(noisy: bool, v: int) -> str:
    return f"{'noise' if noisy else 'clean'}_v{v}"


def conditions(cfg: Config) -> list[Condition]:
    """The grid in report order: clean_v1 … clean_vK, then noise_v1 … noise_vK."""
    ev = cfg.eval
    terrain = cfg.env.terrain
    if len(set(ev.occupancy)) != len(ev.occupancy):
        raise ValueError(f"eval.occupancy has repeated entries: {list(ev.occupancy)}")
    if ev.noise_multiplier < 0:
        raise ValueError(f"eval.noise_multiplier must be >= 0, got {ev.noise_multiplier}")
    out = []
    for noisy in (False, True):
        scale = cfg.env.noise_scale * (ev.noise_multiplier if noisy else ev.clean_noise_scale)
        for v in ev.occupancy:
            level, terrain_type, command = assign(
                ev.num_envs, terrain.num_levels, terrain.num_types, ev.commands, v
            )
            out.append(
                Condition(
                    name=condition_name(noisy, v),
                    noisy=noisy,
                    occupancy=v,
                    noise_scale=float(scale),
                    level_counts=level_counts(v, terrain.num_levels, ev.num_envs),
                    level=level,
                    terrain_type=terrain_type,
                    command=command,
                )
            )
    return out
