"""MJX rough-terrain quadruped environment (docs/environment.md; docs/architecture.md "Environment ↔ learner").

``RoughTerrainEnv(cfg)`` is the batched, jit-compatible environment; the pytrees it exchanges with the
learner are in ``types``; ``render_terrain`` draws the generated terrain.
"""

from jax_pipeline.env.rough_terrain import EnvState, RoughTerrainEnv
from jax_pipeline.env.terrain import Terrain, generate as generate_terrain, render_terrain
from jax_pipeline.env.types import Dims, EpisodeInfo, EvalAssignment, PlanArrays, StepOutput

__all__ = [
    "Dims",
    "EnvState",
    "EpisodeInfo",
    "EvalAssignment",
    "PlanArrays",
    "RoughTerrainEnv",
    "StepOutput",
    "Terrain",
    "generate_terrain",
    "render_terrain",
]
