"""fan_sim.physics: stepping lands on the physics clock exactly, the controller runs at its
decimation, a stepper owns time, and the motor / IMU port does what PX4 needs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.types import FlightMode, quat_to_matrix
from fan_sim.builders import scenario_from_targets, still_target
from fan_sim.physics import Physics, WorldError
from fan_sim.scenario import Scenario

WINDY = {"wind": {"speed_mps": 3.0, "direction_deg": 30.0}}  # steady + gusts


def brick(**sections: object) -> Scenario:
    return scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])], **sections)


@pytest.mark.parametrize("t", [0.0, 0.004, 0.0099, 0.01, 1.0, 1.2345, 2.5])
@pytest.mark.parametrize("external", [False, True])
def test_step_until_stops_before_the_step_that_would_pass_t(t: float, external: bool) -> None:
    physics = Physics(brick(), external_motors=external)
    physics.step_until(t)
    dt = physics.physics_dt
    assert dt == pytest.approx(0.004)  # the default 250 Hz
    assert physics.steps == math.floor(t / dt + 1e-6)
    assert physics.time == pytest.approx(physics.steps * dt, abs=1e-12)
    assert physics.time <= t + 1e-9 < physics.time + dt


@pytest.mark.parametrize("world", [{}, WINDY], ids=["still air", "wind"])
def test_step_until_is_the_same_as_stepping_one_at_a_time(world: dict) -> None:
    """The batched path (controller every decimation steps, mj_step over the rest) and
    single steps give the same state to the bit, from any phase of the decimation."""
    sc = brick(world={"physics_rate_hz": 1000.0, "control_rate_hz": 250.0, **world})
    a, b = Physics(sc), Physics(sc)
    for p in (a, b):
        p.vehicle.takeoff(2.0)
    for goal in (0.007, 0.5, 1.5025, 3.0):  # 7, 500, 1502, 3000 steps: phases 3, 0, 2, 0
        b.step_until(goal)
        while a.steps < b.steps:
            a.step()
        assert a.steps == b.steps
        np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
        np.testing.assert_array_equal(a.data.qvel, b.data.qvel)
        np.testing.assert_array_equal(a.wind_wrench(), b.wind_wrench())
    assert b.vehicle_pose().position[2] > 1.0  # it did fly


def test_the_controller_runs_every_decimation_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    physics = Physics(brick(world={"physics_rate_hz": 1250.0, "control_rate_hz": 250.0}))
    calls: list[float] = []
    original = physics.vehicle.control_step
    monkeypatch.setattr(physics.vehicle, "control_step",
                        lambda dt: calls.append(dt) or original(dt))
    physics.step_until(0.2)  # 250 steps: control ticks at steps 0, 5, ..., 245
    assert physics.steps == 250 and len(calls) == 50
    assert calls[0] == pytest.approx(5 * 0.0008) == physics.control_dt
    for _ in range(3):  # steps 250, 251, 252: one tick (250)
        physics.step()
    assert len(calls) == 51


def test_a_stepper_owns_time_and_must_step_exactly_once() -> None:
    physics = Physics(brick(), external_motors=True)
    seen: list[int] = []
    physics.set_stepper(lambda: (seen.append(physics.steps), physics.step()))
    physics.step_until(0.02)
    assert seen == [0, 1, 2, 3, 4] and physics.steps == 5
    physics.set_stepper(lambda: (physics.step(), physics.step()))
    with pytest.raises(WorldError, match="advanced the world by 2 steps, not 1"):
        physics.step_until(0.1)
    physics.set_stepper(None)
    physics.step_until(0.1)
    assert physics.steps == 25


def test_reset_replays_the_same_run_to_the_bit() -> None:
    physics = Physics(brick(world=WINDY))
    physics.vehicle.takeoff(2.0)
    physics.step_until(1.5)
    first = physics.data.qpos.copy(), physics.wind_velocity()
    physics.reset()
    assert physics.steps == 0 and physics.time == 0.0
    assert physics.vehicle.state().mode is FlightMode.DISARMED
    physics.vehicle.takeoff(2.0)
    physics.step_until(1.5)
    np.testing.assert_array_equal(physics.data.qpos, first[0])
    np.testing.assert_array_equal(physics.wind_velocity(), first[1])


@pytest.mark.parametrize("commands,expected", [
    ([-1.0, 0.5, 2.0, 0.25], [0.0, 0.5, 1.0, 0.25]),
    ((0.0, 0.0, 0.0, 0.0), [0.0, 0.0, 0.0, 0.0]),
    (np.ones(4), [1.0, 1.0, 1.0, 1.0]),
])
def test_motor_commands_are_clipped_to_0_1(commands: object, expected: list[float]) -> None:
    physics = Physics(brick(), external_motors=True)
    physics.set_motor_commands(commands)  # type: ignore[arg-type]
    np.testing.assert_array_equal(physics.motor_commands(), expected)


@pytest.mark.parametrize("commands,message", [
    ([0.1, 0.2, 0.3], "needs 4 finite values"),
    ([0.1, math.nan, 0.3, 0.4], "needs 4 finite values"),
])
def test_bad_motor_commands_are_refused(commands: list[float], message: str) -> None:
    physics = Physics(brick(), external_motors=True)
    with pytest.raises(WorldError, match=message):
        physics.set_motor_commands(commands)


def test_the_in_process_vehicle_keeps_its_motors() -> None:
    physics = Physics(brick())
    with pytest.raises(WorldError, match="external_motors=True"):
        physics.set_motor_commands([0.5] * 4)
    with pytest.raises(WorldError, match="no in-process vehicle"):
        _ = Physics(brick(), external_motors=True).vehicle


def test_imu_at_rest_reads_gravity_and_the_arena_field_in_the_body() -> None:
    physics = Physics(brick(), external_motors=True)
    yaw = math.radians(30.0)
    physics.place_vehicle((1.0, 2.0, 3.0), yaw=yaw)
    physics.step()  # in free fall for one step: the specific force is ~0
    imu = physics.imu()
    assert np.linalg.norm(imu.accel) < 0.05
    assert imu.time == pytest.approx(physics.physics_dt)
    np.testing.assert_allclose(imu.mag, quat_to_matrix(imu.quaternion).T
                               @ physics.model.opt.magnetic, atol=1e-12)
    assert imu.velocity[2] == pytest.approx(-9.81 * physics.physics_dt, rel=1e-3)
    physics.reset()  # on the ground
    for _ in range(50):
        physics.step()
    assert physics.imu().accel[2] == pytest.approx(9.81, abs=0.05)


@pytest.mark.parametrize("z,mode", [(0.5, FlightMode.HOLD), (None, FlightMode.DISARMED)])
def test_placing_the_vehicle_holds_it_in_the_air(z: float | None, mode: FlightMode) -> None:
    physics = Physics(brick())
    rest = float(physics.model.body_pos[physics.vehicle_body_id][2])
    physics.place_vehicle((0.0, 0.0, rest if z is None else z), yaw=math.pi / 2)
    assert physics.vehicle.state().mode is mode
    pose = physics.vehicle_pose()
    np.testing.assert_allclose(pose.quaternion, [math.cos(math.pi / 4), 0.0, 0.0,
                                                 math.sin(math.pi / 4)], atol=1e-12)
    np.testing.assert_array_equal(physics.vehicle_velocity(), np.zeros(3))
