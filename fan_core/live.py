"""Following on a live vehicle: the mission (fan_core.mission) with a live camera, the
wall clock and any `Vehicle` (MAVLink, usually).

Each frame of following is the newest one (older ones are dropped by the reader). A
stop (Ctrl-C: `fan run --vehicle mavlink` sets the stop request) ends following and
lands, and so does an error while airborne; the vehicle's own failsafes (PX4: offboard
loss -> COM_OBL_RC_ACT) cover a process that dies outright.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from fan_core.clock import WallClock
from fan_core.config import FollowerConfig
from fan_core.control.servo import CameraMount
from fan_core.io.video import LatestFrameReader
from fan_core.mission import Mission, MissionObserver, MissionOptions, MissionReport
from fan_core.perception.factory import PerceptionModels
from fan_core.stop import StopRequest
from fan_core.vehicle.base import Vehicle


def live_options(altitude_m: float, duration_s: float, *, query_base_dir: Path | None = None,
                 takeoff_timeout_s: float = 90.0, landing_timeout_s: float = 90.0,
                 wall_limit_s: float | None = None) -> MissionOptions:
    """Mission options for a real vehicle: wall-clock polling, land after any abort."""
    return MissionOptions(altitude_m=altitude_m, duration_s=duration_s,
                          takeoff_timeout_s=takeoff_timeout_s,
                          landing_timeout_s=landing_timeout_s, poll_interval_s=0.05,
                          land=True, land_on_abort=True, wall_limit_s=wall_limit_s,
                          query_base_dir=query_base_dir)


def live_mission(vehicle: Vehicle, reader: LatestFrameReader, config: FollowerConfig,
                 options: MissionOptions, *, mount: CameraMount | None = None,
                 observers: Sequence[MissionObserver] = (), stop: StopRequest | None = None,
                 models: PerceptionModels | None = None) -> Mission:
    """The mission on a started reader, on the reader's clock (the wall clock)."""
    return Mission(vehicle, reader, WallClock(reader.clock), config, options, mount=mount,
                   observers=observers, stop=stop, models=models)


def check_camera(reader: LatestFrameReader) -> None:
    """The camera delivers a frame of the configured size (raises VideoSourceError), so
    a dead or mis-sized camera is found on the ground."""
    reader.reference_frame()


def fly_live(vehicle: Vehicle, reader: LatestFrameReader, config: FollowerConfig,
             options: MissionOptions, *, mount: CameraMount | None = None,
             observers: Sequence[MissionObserver] = (), stop: StopRequest | None = None,
             ) -> MissionReport:
    """Check the camera, then fly one mission."""
    mission = live_mission(vehicle, reader, config, options, mount=mount,
                           observers=observers, stop=stop)
    check_camera(reader)
    return mission.run()
