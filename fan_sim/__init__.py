"""fan_sim: the MuJoCo world, targets, camera, ground truth and scenarios of fan.

MuJoCo picks its OpenGL backend when it is first imported; off-screen EGL is the
default here (a user's MUJOCO_GL, e.g. osmesa, wins), so it is set before anything
imports mujoco.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy  # noqa: E402 - loads the BLAS that the limit below applies to
from threadpoolctl import ThreadpoolController  # noqa: E402

# The per-frame matrix products are small: a threaded BLAS on a busy machine makes them
# slower, not faster (torch keeps its own thread pool). Unlike OPENBLAS_NUM_THREADS,
# this holds even when numpy was imported before fan_sim.
ThreadpoolController().select(internal_api="openblas").limit(limits=1)
del numpy
