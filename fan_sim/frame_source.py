"""The simulator's side of the mission loop (fan_core.mission): a frame source that
renders the world's camera and a clock that steps the world.

fan_core gets the camera image, its timestamp (simulated time) and intrinsics, and no
camera pose: it computes the pose from the vehicle's state and the camera mount, as on
hardware. The exact pose, the ground-truth segmentation and the targets' truth stay in
the `SimFrame` (`SimFrameSource.last`) for metrics and recording.

Under PX4 SITL the world's stepper is the lockstep bridge (World.set_stepper), so the
same clock steps PX4 too.
"""

from __future__ import annotations

from dataclasses import replace

import mujoco

from fan_core.mission import MissionError
from fan_core.types import CameraIntrinsics, Frame, Pose
from fan_sim.world import SimFrame, World


class SimulationStuck(MissionError):
    """Simulated time does not advance as it was asked to."""


def _check_reached(world: World, t: float, what: str) -> None:
    """After stepping towards `t` the world stops within one physics step before it;
    further behind, MuJoCo has reset the simulation (it does so on unstable physics)."""
    if world.time >= t - 1.5 * world.physics_dt:
        return
    # MuJoCo resets the data when a position, velocity or acceleration is NaN, inf or
    # huge (mj_checkPos / Vel / Acc); which check fires depends on the bad input.
    warning = world.data.warning
    resets = sum(int(warning[w].number) for w in (
        mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
        mujoco.mjtWarning.mjWARN_BADQACC))
    why = (f"MuJoCo reset the simulation {resets} time(s) because its physics became "
           f"unstable (NaN, inf or huge positions, velocities or accelerations)"
           if resets else "the world did not step")
    raise SimulationStuck(
        f"simulated time stopped advancing while {what}: the world is at t = "
        f"{world.time:.4f} s after stepping to {t:.4f} s ({why}); check the scenario's "
        f"vehicle start, tunnels and camera rate for values that cannot be simulated")


class SimClock:
    """Simulated time; letting time pass steps the world (and PX4, in lockstep)."""

    def __init__(self, world: World) -> None:
        self.world = world

    def now(self) -> float:
        return self.world.time

    def wait_until(self, t: float) -> None:
        self.world.step_until(t)
        _check_reached(self.world, t, "waiting")


class SimFrameSource:
    """Renders the world's camera at its rate; `last` is the newest SimFrame."""

    def __init__(self, world: World, segmentation: bool = True) -> None:
        self.world = world
        self.segmentation = segmentation
        self.last: SimFrame | None = None

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.world.intrinsics

    def reference_frame(self) -> Frame:
        """The camera image now (the world is already at the reference time)."""
        self.last = self.world.render(segmentation=False)
        return _for_core(self.last)

    def next_frame(self, until: float) -> Frame | None:
        """Step to the next camera tick and render it; None when that tick is not
        before `until`."""
        t = self.world.next_frame_time()
        if t >= until - 1e-9:
            return None
        self.last = self.world.advance_frame(segmentation=self.segmentation)
        _check_reached(self.world, t, "rendering the next frame")
        return _for_core(self.last)

    def result_ready(self, frame: Frame) -> None:
        """Perception takes no simulated time here (no latency model)."""

    def last_vehicle_pose(self) -> Pose:
        """The vehicle's true pose when `last` was taken (the world is still there; a
        source with latency, fan_sim.realism, keeps it from then)."""
        return self.world.vehicle_pose()


def _for_core(sim: SimFrame) -> Frame:
    # Perception and the servo take the camera pose from the vehicle's state and the
    # mount, as on hardware; MuJoCo's exact pose is ground truth, kept in the SimFrame.
    return replace(sim.frame, camera_pose=None)
