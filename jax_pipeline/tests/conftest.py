"""Process-wide settings for the pipeline tests.

MuJoCo picks its GL backend from MUJOCO_GL when `mujoco` is first imported, which happens while the
test modules are collected; the render tests need the software (OSMesa) backend on CPU machines,
as `psc play` sets it. An explicit MUJOCO_GL is kept.
"""

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")
