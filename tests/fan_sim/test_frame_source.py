"""The simulator's side of the mission loop: the camera mount read from the MJCF, the
frame source that gives fan_core no camera pose, and a clock that notices when
simulated time stops."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fan_core.types import quat_to_matrix
from fan_sim.frame_source import SimClock, SimFrameSource, SimulationStuck
from fan_sim.scenario import load_scenario
from fan_sim.scene import camera_mount
from fan_sim.world import World


def _quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


@pytest.fixture(scope="module")
def world() -> World:
    w = World(load_scenario("rc_car"))
    yield w
    w.close()


@pytest.mark.parametrize("roll,pitch,yaw", [(0.0, 0.0, 0.0), (0.35, -0.25, 1.2),
                                            (-0.6, 0.5, -2.8)])
def test_the_mount_gives_mujocos_camera_pose_from_the_vehicle_state(
        world: World, roll: float, pitch: float, yaw: float) -> None:
    """What fan_core computes from telemetry and the mount is where MuJoCo renders from."""
    world.place_vehicle((1.2, -0.7, 3.5), quaternion=_quat(roll, pitch, yaw))
    state = world.vehicle.state()
    pose = camera_mount(world.model).camera_pose(state.position, state.quaternion)
    truth = world.camera_pose()
    assert np.abs(pose.position - truth.position).max() < 1e-9
    assert np.abs(quat_to_matrix(pose.quaternion) - quat_to_matrix(truth.quaternion)).max() \
        < 1e-9
    # The camera sits 4 cm below the body origin, along the body's own -z.
    assert np.linalg.norm(truth.position - state.position) == pytest.approx(0.04, abs=1e-12)


def test_frames_for_fan_core_carry_no_camera_pose(world: World) -> None:
    world.reset()
    source = SimFrameSource(world)
    reference = source.reference_frame()
    assert reference.camera_pose is None and reference.timestamp == 0.0
    assert source.last is not None and source.last.segmentation is None
    frames = [source.next_frame(until=0.1) for _ in range(4)]
    assert [f.timestamp for f in frames[:3] if f] == pytest.approx([0.0, 1 / 30, 2 / 30],
                                                                   abs=world.physics_dt)
    assert frames[3] is None  # the tick at 0.1 s is not before `until`
    last = source.last
    assert all(f is not None and f.camera_pose is None for f in frames[:3])
    # Ground truth stays with the simulator: exact pose and segmentation, same image.
    assert last.frame.camera_pose is not None and last.segmentation is not None
    assert last.frame.image is frames[2].image and last.frame.index == frames[2].index


def test_a_simulation_whose_time_stops_is_an_error(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """A NaN start makes MuJoCo reset the physics on every step: time stays at one step.
    (Scenario validation refuses NaN at load; this builds past it.)"""
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the warnings to MUJOCO_LOG.TXT here
    sc = load_scenario("rc_car")
    bad = sc.model_copy(update={"vehicle": sc.vehicle.model_copy(
        update={"start": (math.nan, 0.0)})})
    with World(bad) as world:
        world.vehicle.takeoff(4.0)
        with pytest.raises(SimulationStuck, match="MuJoCo reset the simulation 1 time"):
            SimClock(world).wait_until(1 / 30)
        assert world.time < 1 / 30 - world.physics_dt
