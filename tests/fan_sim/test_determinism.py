"""The same scenario and seed give identical trajectories; a new seed changes the random
parts (the hand-moved brick)."""

from __future__ import annotations

import numpy as np

from fan_core.types import VelocityCommand
from fan_sim.scenario import load_scenario
from fan_sim.world import World


def fly_scripted(world: World, seconds: float = 8.0) -> np.ndarray:
    """Take off, then a velocity pattern at the camera rate; rows of vehicle and target
    state at each frame."""
    world.vehicle.takeoff(world.scenario.vehicle.altitude_m)
    rows = []
    while world.time < seconds:
        sim = world.advance_frame(segmentation=False)
        t = sim.frame.timestamp
        if t > 4.0:
            v = np.array([np.sin(t), np.cos(0.7 * t), 0.1 * np.sin(2 * t)])
            world.vehicle.send_velocity(VelocityCommand(t, v, yaw_rate=0.3))
        targets = [x for tr in sim.truth for x in (*tr.pose.position, *tr.pose.quaternion)]
        rows.append([t, *world.data.qpos, *world.data.qvel, *world.data.ctrl, *targets])
    return np.array(rows)


def test_same_scenario_same_trajectory() -> None:
    sc = load_scenario("rc_car")
    # 10 s: velocity commands fly once the take-off (6 s here) has ended in HOLD.
    a = fly_scripted(World(sc, segmentation=False), 10.0)
    b = fly_scripted(World(sc, segmentation=False), 10.0)
    assert a.shape == b.shape and len(a) > 200
    assert np.array_equal(a, b)
    assert np.ptp(a[:, 1]) > 1.0  # the vehicle did fly around


def test_reset_replays_the_run() -> None:
    world = World(load_scenario("brick"), segmentation=False)
    a = fly_scripted(world, 12.0)
    world.reset()
    b = fly_scripted(world, 12.0)
    assert np.array_equal(a, b)


def test_brick_pushes_depend_on_the_seed() -> None:
    sc = load_scenario("brick")
    other = sc.model_copy(update={"scenario": sc.scenario.model_copy(update={"seed": 8})})

    def brick_track(scenario) -> np.ndarray:  # noqa: ANN001 - a Scenario
        world = World(scenario, segmentation=False)
        return np.array([world.target_pose("brick", t).position for t in np.arange(0, 30, 0.5)])

    a, a2, b = brick_track(sc), brick_track(sc), brick_track(other)
    assert np.array_equal(a, a2)
    assert np.abs(a - b).max() > 0.2
    assert np.linalg.norm(a[-1] - a[0]) > 0.3  # it was pushed around
