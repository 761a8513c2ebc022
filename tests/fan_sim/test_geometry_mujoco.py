"""fan_core.geometry against MuJoCo's mju_* functions, which world.py and scene.py called
before: the simulator's numbers are unchanged (1e-12) by the switch. Here, not beside
fan_core's tests, because importing mujoco first would fix its GL backend before
fan_sim sets MUJOCO_GL."""

from __future__ import annotations

import mujoco
import numpy as np
from hypothesis import given, settings

from fan_core import geometry as g
from fan_testing.strategies import quaternions


@settings(max_examples=150, deadline=None)
@given(quaternions())
def test_matches_mujoco(q: np.ndarray) -> None:
    flat = np.zeros(9)
    mujoco.mju_quat2Mat(flat, q)
    r = g.quat_to_matrix(q)
    assert np.allclose(r, flat.reshape(3, 3), atol=1e-12, rtol=0.0)
    mj_q = np.zeros(4)
    mujoco.mju_mat2Quat(mj_q, r.reshape(-1))
    ours = g.matrix_to_quat(r)
    # mju_mat2Quat does not fix the sign; the rotation is the same.
    assert np.allclose(ours, mj_q, atol=1e-12, rtol=0.0) or np.allclose(
        ours, -mj_q, atol=1e-12, rtol=0.0)
    assert ours[0] >= 0.0
