"""fan_sim: the MuJoCo world, targets, camera, ground truth and scenarios of fan.

MuJoCo picks its OpenGL backend when it is first imported; off-screen EGL is the
default here (a user's MUJOCO_GL, e.g. osmesa, wins). Both variables must be set before
mujoco and numpy are first imported, hence here.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
# The per-frame matrix products are small: a threaded BLAS on a busy machine makes them
# slower, not faster (torch keeps its own thread pool).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
