"""The realism models put together around a world: the vehicle the follower talks to,
the frame source and the clock of a simulated mission (fan_sim.runner).

    rig = build_rig(scenario, world, vehicle, px4=False)
    Mission(rig.vehicle, rig.source, rig.clock, ...)

With every model off (profile "ideal", `RealismSection.active` false) the rig is the
plain `SimFrameSource` and `SimClock` and the vehicle itself: runs are exactly those of
a simulator without realism. Otherwise:

    follower -> DelayedCommands -> EstimatedPose -> vehicle     (latency, estimated pose)
    follower <- RealismFrameSource <- world                     (latency, link, faults)
    mission  -> TimelineClock -> Timeline -> world              (events between frames)

Random streams: one per model, each seeded from the scenario's seed and the model's
number below, so changing one model's settings leaves the others' draws as they were.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from fan_core.clock import Clock
from fan_core.mission import MissionObserver
from fan_core.perception.pipeline import TargetPipeline
from fan_core.types import Frame
from fan_core.vehicle.base import Vehicle
from fan_sim.frame_source import SimClock, SimFrameSource
from fan_sim.realism.camera import CameraFaults
from fan_sim.realism.estimator import EstimatedPose
from fan_sim.realism.latency import DelayedCommands, PerceptionLatency, PerceptionTimer
from fan_sim.realism.link import FrameArrivals, GilbertElliott
from fan_sim.realism.source import RealismFrameSource
from fan_sim.realism.timeline import CostMeter, Timeline, TimelineClock
from fan_sim.scenario import Scenario
from fan_sim.world import World

STREAMS = {"latency": 1, "link": 2, "photometric": 3, "noise": 4, "estimator": 5}


def stream(seed: int, name: str) -> np.random.Generator:
    """The random stream of one model for a scenario seed."""
    return np.random.default_rng([seed, STREAMS[name]])


@dataclass
class Rig:
    vehicle: Vehicle
    source: SimFrameSource
    clock: Clock
    summary: Callable[[], dict[str, Any]] | None = None  # None: no realism on
    observer: MissionObserver | None = None  # for the mission's observers, if any


class StageProbe(MissionObserver):
    """Tells a staged latency (`[realism.latency] tracking`) whether the detector ran on
    the frame perception processed last: the pipeline is the mission's, known once the
    queries are encoded."""

    def __init__(self, timer: PerceptionTimer) -> None:
        self.timer = timer

    def on_reference(self, frame: Frame, perception: TargetPipeline) -> None:
        self.timer.detector_ran = lambda: perception.last is None or perception.last.detector_ran


def build_rig(scenario: Scenario, world: World, vehicle: Vehicle, *, px4: bool = False,
              force: bool = False) -> Rig:
    """The follower's vehicle, frame source and clock for `scenario`'s `[realism]`.
    `px4`: the vehicle is PX4's (its state is EKF2's estimate already). `force`: build
    the realism path even with every model off (tests of its exactness)."""
    cfg = scenario.realism
    if not (cfg.active or force):
        return Rig(vehicle, SimFrameSource(world), SimClock(world))
    seed = scenario.scenario.seed
    cam = scenario.camera
    timeline = Timeline(world)
    meter = CostMeter()
    latency = PerceptionLatency.from_config(cfg.latency, scenario.perception.detector,
                                            cam.width, cam.height, stream(seed, "latency"))
    timer = PerceptionTimer(latency)
    faults_cfg = cfg.camera
    channel = GilbertElliott.from_rate(faults_cfg.drop_rate, faults_cfg.drop_burst_frames,
                                       stream(seed, "link")) if faults_cfg.drop_rate > 0 else None
    arrivals = FrameArrivals(world.frame_period, faults_cfg.transport_latency_s, channel)
    faults = CameraFaults(faults_cfg, world.intrinsics, world.frame_period,
                          stream(seed, "photometric"), stream(seed, "noise")) \
        if CameraFaults.needed(faults_cfg) else None
    source = RealismFrameSource(world, timeline, timer, arrivals, faults, meter)
    estimated = cfg.pose == "estimated" and not px4
    inner: Vehicle = EstimatedPose(vehicle, timeline, cfg.estimator, stream(seed, "estimator"),
                                   meter) if estimated else vehicle
    follower_vehicle = DelayedCommands(inner, timeline, timer)

    def summary() -> dict[str, Any]:
        mean = timer.total_s / timer.frames if timer.frames else 0.0
        return {
            "profile": cfg.profile,
            "pose": ("estimated (EKF2)" if px4 else "estimated") if cfg.pose == "estimated"
            else "truth",
            "latency_mean_s": round(mean, 6),
            **({"frames_detector": timer.detector_frames} if latency.staged else {}),
            **source.counts(),
            "frames_blurred": faults.blurred if faults is not None else 0,
            **_codec_summary(faults, world.time),
            "commands_delivered": follower_vehicle.delivered,
            # Wall time in the models (not deterministic, like the run's wall_time_s).
            "wall_time_s": round(meter.total_s, 4),
        }

    return Rig(follower_vehicle, source, TimelineClock(timeline), summary,
               StageProbe(timer) if latency.staged else None)


def _codec_summary(faults: CameraFaults | None, t: float) -> dict[str, Any]:
    """The H.264 link's setting and the bitrate its encoder spent over the run."""
    if faults is None or faults.h264 is None or t <= 0:
        return {}
    return {"h264_bitrate_kbps": faults.cfg.h264_bitrate_kbps,
            "h264_spent_kbps": round(faults.h264.bytes * 8 / t / 1000, 1)}
