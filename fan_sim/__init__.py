"""fan_sim: the MuJoCo world, targets, camera, ground truth and scenarios of fan.

MuJoCo picks its OpenGL backend when it is first imported; off-screen EGL is the
default here (a user's MUJOCO_GL, e.g. osmesa, wins).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
