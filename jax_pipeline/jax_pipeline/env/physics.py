"""The physics backend of the env, ``env.physics`` (docs/environment.md "Physics backends").

Responsible for importing MJX, checking the requested backend, putting the compiled ``MjModel`` on
the device for it and allocating its ``mjx.Data``:

- ``"jax"``: MJX's JAX implementation (the default; what every measurement before mujoco-mjx 4.x used).
- ``"warp"``: MuJoCo Warp through MJX (``impl="warp"``): the same model and the same ``mjx.step``
  calls, run by Warp kernels on the GPU (or on the CPU, slowly). Needs the ``warp-lang`` wheel, which
  the default install leaves out (docs/environment.md says why).

mujoco-mjx prints a line when it cannot import warp-lang; that is expected with ``"jax"``, so the
import is silenced here and the line is kept for the error a ``"warp"`` run gets.
"""

from __future__ import annotations

import contextlib
import io

import mujoco

import jax
import jax.numpy as jnp

with contextlib.redirect_stdout(io.StringIO()) as _import_log:
    from mujoco import mjx
    from mujoco.mjx import warp as _mjx_warp

BACKENDS = ("jax", "warp")
_WARP_IMPORT_LOG = _import_log.getvalue().strip()

# MuJoCo Warp's sphere–heightfield collision keeps at most 4 contacts per pair (the deepest and up to
# three spread around it); only the robot's spheres collide, and only with the terrain, so a world
# holds at most 4 contacts per collision sphere, each 4 pyramid rows (condim 3).
WARP_CONTACTS_PER_SPHERE = 4
PYRAMID_ROWS = 4


def check_backend(name: str) -> None:
    """Refuse an unknown backend, or ``"warp"`` without a usable warp-lang (one clear message)."""
    if name not in BACKENDS:
        raise ValueError(f'env.physics must be "jax" or "warp" (got {name!r})')
    if name == "warp" and not _mjx_warp.WARP_INSTALLED:
        detail = f" (mujoco-mjx reports: {_WARP_IMPORT_LOG})" if _WARP_IMPORT_LOG else ""
        raise RuntimeError(
            'env.physics = "warp" needs the warp-lang package in the run\'s venv: '
            f"pip install warp-lang==1.20.1{detail}. Use env.physics = \"jax\" without it."
        )


def warp_capacity(m: mujoco.MjModel) -> tuple[int, int]:
    """(contacts, constraint rows) one world can need under Warp: every collision sphere at its
    per-pair maximum (the robot's collision geoms are spheres; env.robot)."""
    spheres = int(((m.geom_contype | m.geom_conaffinity) != 0).sum()) - 1  # less the terrain
    contacts = WARP_CONTACTS_PER_SPHERE * spheres
    return contacts, PYRAMID_ROWS * contacts


def put_model(m: mujoco.MjModel, backend: str) -> mjx.Model:
    """The device model for ``backend`` (refused by check_backend where it cannot run).

    Under Warp the solver-iteration warnings are off: ``env.solver_iterations`` is the chosen
    budget (the JAX implementation stops there silently too); the overflow warnings stay on.
    """
    check_backend(backend)
    if backend == "jax":
        return mjx.put_model(m, impl="jax")
    import warp as wp
    from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

    wp.config.log_level = wp.LOG_WARNING  # no kernel-load lines in the run log
    mx = mjx.put_model(m, impl="warp")
    flags = int(mx.opt._impl.warn_overflow) & ~int(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
    return mx.replace(opt=mx.opt.replace(_impl=mx.opt._impl.replace(warn_overflow=flags)))


def make_data(m: mujoco.MjModel, mx: mjx.Model, backend: str, num_envs: int) -> mjx.Data:
    """One env's initial ``mjx.Data`` (unbatched; ``batch`` gives all N).

    Warp's contacts live in one pool shared by all envs (``naconmax`` in all, ``njmax`` rows per
    env): both are sized for this model's worst case (warp_capacity) times ``num_envs``, so no
    contact is ever dropped.
    """
    if backend == "jax":
        return mjx.make_data(mx)
    contacts, rows = warp_capacity(m)
    return mjx.make_data(m, impl="warp", naconmax=num_envs * contacts, njmax=rows)


def batch(data: mjx.Data, backend: str, num_envs: int) -> mjx.Data:
    """N copies of one env's data. Under Warp only the per-env fields get the N axis (the contact
    pool is already sized for all envs): mapping a constant over N lets MJX's batching rules of its
    Warp data decide which."""
    if backend == "jax":
        return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (num_envs,) + jnp.shape(x)), data)
    return jax.vmap(lambda _: data)(jnp.arange(num_envs))
