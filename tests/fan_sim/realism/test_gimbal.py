"""The gimbal in the simulator: MuJoCo's camera (renders, segmentation, ground truth)
is where fan_core's `CameraMount` puts it, on both mounts."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from fan_core.types import matrix_to_quat
from fan_sim.builders import scenario_from_targets, still_target
from fan_sim.scenario import ScenarioError
from fan_sim.world import World


def _world(mount: dict[str, Any] | None) -> World:
    camera: dict[str, Any] = {} if mount is None else {"mount": mount}
    sc = scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])], camera=camera)
    return World(sc, external_motors=True, segmentation=False)


def _tilted(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    r, p, y = (math.radians(v) for v in (roll_deg, pitch_deg, yaw_deg))
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    return matrix_to_quat(rz @ ry @ rx)


def _same_pose(world: World, angles: tuple[float, float] | None) -> float:
    mj = world.camera_pose()
    state = world.imu()
    ours = world.mount.camera_pose(state.position, state.quaternion, angles)
    np.testing.assert_allclose(ours.position, mj.position, atol=1e-6)
    return float(np.max(np.abs(ours.rotation() - mj.rotation())))


@pytest.mark.parametrize("mount", [None, {"type": "gimbal"},
                                   {"type": "gimbal", "pitch_limit_deg": 10.0}])
@pytest.mark.parametrize("attitude", [(0.0, 15.0, 0.0), (8.0, -12.0, 50.0), (-25.0, 40.0, -90.0)])
def test_fan_core_pose_is_mujocos_camera_pose(mount: dict[str, Any] | None,
                                              attitude: tuple[float, float, float]) -> None:
    with _world(mount) as w:
        w.place_vehicle((1.0, -2.0, 4.0), quaternion=_tilted(*attitude))  # gimbal settled
        assert _same_pose(w, None) < 1e-6
        w.set_motor_commands([0.3, 0.0, 0.3, 0.0])  # tumbling: the lag shows
        w.step_until(0.1)
        assert _same_pose(w, w.gimbal_angles()) < 1e-6


def test_gimbaled_camera_looks_down_at_15_deg_pitch_rigid_does_not() -> None:
    off = {}
    for name, mount in (("rigid", None), ("gimbal", {"type": "gimbal"})):
        with _world(mount) as w:
            w.place_vehicle((0.0, 0.0, 4.0), quaternion=_tilted(0.0, 15.0, 30.0))
            axis = w.camera_pose().rotation()[:, 2]
            off[name] = math.degrees(math.acos(-float(axis[2])))
    assert off["gimbal"] < 1.0
    assert off["rigid"] == pytest.approx(15.0, abs=1e-6)


def test_gimbal_lags_the_body_in_the_world() -> None:
    with _world({"type": "gimbal", "time_constant_s": 0.2}) as w:
        w.place_vehicle((0.0, 0.0, 4.0))
        assert w.gimbal_angles() == (0.0, 0.0)
        w.set_motor_commands([0.2, 0.0, 0.2, 0.0])  # roll / pitch up fast
        w.step_until(0.2)
        lagged = w.gimbal_angles()
        assert lagged is not None
        settled = w.mount.gimbal.command(w.imu().quaternion)  # type: ignore[union-attr]
        assert 0.05 < abs(lagged[0]) + abs(lagged[1]) < 0.9 * (abs(settled[0]) + abs(settled[1]))


def test_bad_mount_names_the_field() -> None:
    with pytest.raises(ScenarioError, match=r"camera\.mount\.type"):
        scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])],
                              camera={"mount": {"type": "gimbal3"}})
