"""Observers of a simulated mission: they watch the loop with the simulator's ground
truth, they do not drive it.

A `SimObserver` gets, for every frame of following, the `SimFrame` (image, exact camera
pose, ground-truth segmentation and targets), what the follower did with it, and the
vehicle's true pose. Metrics (fan_sim.metrics.MetricsRecorder), the rerun recording
(`RecordingObserver`) and per-frame traces implement it; `SimObservers` hands them the
mission's steps (fan_core.mission.MissionObserver), in the order registered.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
from tqdm import tqdm

from fan_core.follower import FollowerStep
from fan_core.mission import MissionObserver, MissionPhase
from fan_core.types import BoolArray, Frame, Pose
from fan_sim.frame_source import SimFrameSource
from fan_sim.metrics import score_frame
from fan_sim.recording import Recorder, TimelineEvents
from fan_sim.world import SimFrame, World


class SimObserver(Protocol):
    def on_frame(self, sim: SimFrame, step: FollowerStep, vehicle_pose: Pose) -> object:
        """One frame of following; vehicle_pose is the ground truth (World.vehicle_pose).
        What it returns is ignored (MetricsRecorder returns the frame's score)."""
        ...


class SimObservers(MissionObserver):
    """Feeds the mission's steps, with the ground truth, to sim observers."""

    def __init__(self, world: World, source: SimFrameSource,
                 observers: Sequence[SimObserver]) -> None:
        self.world = world
        self.source = source
        self.observers = list(observers)

    def on_step(self, frame: Frame, step: FollowerStep) -> None:
        sim = self.source.last
        assert sim is not None and sim.frame.index == frame.index, "frame source out of step"
        pose = self.source.last_vehicle_pose()
        for o in self.observers:
            o.on_frame(sim, step, pose)


class RecordingObserver:
    """Logs every frame of following to a rerun `Recorder`."""

    def __init__(self, recorder: Recorder, target_name: str) -> None:
        self.recorder = recorder
        self.target_name = target_name
        self.timeline = TimelineEvents()
        self._intrinsics_logged = False

    def on_frame(self, sim: SimFrame, step: FollowerStep, vehicle_pose: Pose) -> None:
        if not self._intrinsics_logged:
            self.recorder.log_intrinsics(sim.frame.intrinsics)
            self._intrinsics_logged = True
        name = self.target_name
        truth = sim.truth_of(name)
        truth_mask = sim.mask(name)
        target = step.perception.target if step.perception is not None else None
        predicted = target.masks[0] if target is not None and len(target) else None
        error, command = step.error, step.command
        position = vehicle_pose.position
        scalars = {
            "tracking_error_m": float(np.linalg.norm(position[:2] - truth.pose.position[:2])),
            "servo_error_m": float(np.linalg.norm(error)) if error is not None else np.nan,
            "command/vx": float(command.velocity[0]) if command else np.nan,
            "command/vy": float(command.velocity[1]) if command else np.nan,
            "command/vz": float(command.velocity[2]) if command else np.nan,
            "mask_iou": _iou(predicted, truth_mask),
            "confidence": float(target.scores[0])
            if target is not None and predicted is not None else np.nan,
            "target_occluded": float(truth.occluded),
        }
        t, segmentation = sim.frame.timestamp, sim.segmentation
        assert segmentation is not None  # sim.mask() above has checked it
        score = score_frame(predicted, segmentation, truth.label, sim.object_names,
                            not truth.occluded, truth.pixel_count)
        lanes, events = self.timeline.update(t, step.state.value, truth.occluded,
                                             bool(truth_mask.any()), score.reported,
                                             score.true_positive, score.false_lock)
        for kind, text in events:
            self.recorder.log_event(t, kind, text)
        self.recorder.log_step(sim.frame, vehicle_pose, {tr.name: tr.pose for tr in sim.truth},
                               step.state.value, scalars, target=target,
                               ground_truth_mask=truth_mask, camera_pose=sim.frame.camera_pose,
                               lanes=lanes)


def _iou(predicted: BoolArray | None, truth: BoolArray) -> float:
    """IoU of the reported and the true mask; NaN when nothing was reported."""
    if predicted is None or not predicted.any():
        return float("nan")
    inter = np.logical_and(predicted, truth).sum()
    union = predicted.sum() + truth.sum() - inter
    return float(inter / union) if union else 0.0


class ProgressBar(MissionObserver):
    """Simulated seconds of following and the follower state, on the terminal."""

    def __init__(self, total_s: float, name: str, enabled: bool = True) -> None:
        self.total = round(total_s, 1)
        self.name = name
        self.enabled = enabled
        self._bar: tqdm | None = None
        self._start = 0.0

    def on_phase(self, phase: MissionPhase, t: float) -> None:
        if phase is MissionPhase.FOLLOW and self.enabled:
            self._start = t
            self._bar = tqdm(total=self.total, unit="sim s", desc=self.name, leave=False)
        elif phase is not MissionPhase.FOLLOW:
            self.close()

    def on_step(self, frame: Frame, step: FollowerStep) -> None:
        if self._bar is not None:
            self._bar.n = min(round(frame.timestamp - self._start, 1), self.total)
            self._bar.set_postfix_str(step.state.value, refresh=frame.index % 15 == 0)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
