"""Data that flows through fan_core: frames in, detections through, commands out.

Conventions (see README "Frames and units"):
- World frame is ENU (x east, y north, z up), metres. NED/FRD appear only in the
  MAVLink adapter and the sitl bridge.
- Body frame is FLU (x forward, y left, z up).
- Camera frame is OpenCV's: x right, y down, z along the optical axis.
- Quaternions are (w, x, y, z), rotating body vectors into the world frame.
- Every timestamp is seconds in the clock of its source (simulated time in simulation).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np
import numpy.typing as npt

# Rotation maths lives in fan_core.geometry; these names stay importable from here.
from fan_core.geometry import FloatArray as FloatArray
from fan_core.geometry import matrix_to_quat as matrix_to_quat
from fan_core.geometry import quat_to_matrix, quat_to_yaw

BoolArray = npt.NDArray[np.bool_]
ImageU8 = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels for an image of `width` x `height`."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_fovy(cls, fovy_deg: float, width: int, height: int) -> CameraIntrinsics:
        """Square pixels, principal point at the image centre (MuJoCo's camera model)."""
        f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
        return cls(fx=f, fy=f, cx=width / 2.0, cy=height / 2.0, width=width, height=height)

    def matrix(self) -> FloatArray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_cam: FloatArray) -> FloatArray:
        """(N, 3) points in the camera frame -> (N, 2) pixel coordinates (u, v)."""
        p = np.atleast_2d(points_cam)
        return np.stack(
            [self.fx * p[:, 0] / p[:, 2] + self.cx, self.fy * p[:, 1] / p[:, 2] + self.cy], axis=1
        )

    def ray(self, u: float, v: float) -> FloatArray:
        """Unit-depth ray (z = 1) in the camera frame through pixel (u, v)."""
        return np.array([(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0])


@dataclass(frozen=True)
class Pose:
    """A rigid transform: position (3,) and quaternion (w, x, y, z) into the world frame."""

    position: FloatArray
    quaternion: FloatArray

    def rotation(self) -> FloatArray:
        return quat_to_matrix(self.quaternion)


@dataclass(frozen=True)
class Frame:
    """One camera image with what is needed to interpret it.

    `camera_pose` maps the camera frame (OpenCV axes) into the world frame at the
    moment of exposure. On hardware it comes from telemetry and the mount's extrinsics.
    """

    image: ImageU8  # (H, W, 3) RGB
    timestamp: float
    intrinsics: CameraIntrinsics
    camera_pose: Pose | None = None
    index: int = 0


class FlightMode(str, Enum):
    """What the vehicle is doing, as far as the follower needs to know."""

    DISARMED = "disarmed"
    TAKEOFF = "takeoff"
    HOLD = "hold"
    VELOCITY = "velocity"  # following velocity setpoints (PX4: OFFBOARD)
    LANDING = "landing"
    LANDED = "landed"
    FAILSAFE = "failsafe"  # link lost or autopilot failsafe: the follower must not command


@dataclass(frozen=True)
class VehicleState:
    """Telemetry handed to the follower: ENU world frame, FLU body, SI units."""

    timestamp: float
    position: FloatArray  # (3,)
    velocity: FloatArray  # (3,)
    quaternion: FloatArray  # (4,) w, x, y, z body -> world
    mode: FlightMode = FlightMode.DISARMED

    @property
    def yaw(self) -> float:
        return quat_to_yaw(self.quaternion)


@dataclass(frozen=True)
class VelocityCommand:
    """Horizontal + vertical velocity in the ENU world frame, and a yaw target.

    `yaw` (rad, ENU: 0 = east, counter-clockwise positive) holds a heading;
    `yaw_rate` (rad/s) is used instead when `yaw` is None.

    `plan` (optional, (n, 3) m/s ENU): the velocities to fly after this one, one every
    `plan_step_s` from when the command reaches the vehicle, linearly interpolated (a
    follower whose perception results come seconds apart flies along its prediction
    between them instead of hovering). The vehicle flies `velocity_at(elapsed)`; the
    stale-command timeout counts from the plan's end (`plan_s`).
    """

    timestamp: float
    velocity: FloatArray  # (3,) m/s, ENU
    yaw: float | None = None
    yaw_rate: float = 0.0
    plan: FloatArray | None = None  # (n, 3) m/s, ENU, at plan_step_s, 2 plan_step_s, ...
    plan_step_s: float = 0.1

    @property
    def plan_s(self) -> float:
        """How long the command flies by itself (s): the plan's length, 0 without."""
        return 0.0 if self.plan is None else len(self.plan) * self.plan_step_s

    def velocity_at(self, elapsed_s: float) -> FloatArray:
        """The velocity to fly `elapsed_s` after the command reached the vehicle: along
        the plan, its last velocity after its end."""
        v0 = np.asarray(self.velocity, dtype=float)
        if self.plan is None or not len(self.plan) or elapsed_s <= 0.0:
            return v0
        x = elapsed_s / self.plan_step_s
        i = int(x)
        if i >= len(self.plan):
            return np.asarray(self.plan[-1], dtype=float)
        before = v0 if i == 0 else np.asarray(self.plan[i - 1], dtype=float)
        return before + (x - i) * (np.asarray(self.plan[i], dtype=float) - before)


@dataclass
class Detections:
    """N candidate objects in one frame. The single type that flows from detection
    through tracking to the follower (after supervision's `Detections`).

    masks: (N, H, W) bool; boxes: (N, 4) float xyxy in pixels; scores: (N,) cosine
    similarity or tracker confidence; labels: (N,) index into `label_names`.
    """

    masks: BoolArray
    boxes: FloatArray
    scores: FloatArray
    labels: npt.NDArray[np.int64]
    label_names: tuple[str, ...] = ()
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.scores)
        if not (len(self.masks) == len(self.boxes) == len(self.labels) == n):
            raise ValueError(
                f"Detections: masks ({len(self.masks)}), boxes ({len(self.boxes)}), "
                f"scores ({n}) and labels ({len(self.labels)}) must have the same length"
            )

    @classmethod
    def empty(cls, height: int, width: int, label_names: tuple[str, ...] = ()) -> Detections:
        return cls(
            masks=np.zeros((0, height, width), dtype=bool),
            boxes=np.zeros((0, 4)),
            scores=np.zeros(0),
            labels=np.zeros(0, dtype=np.int64),
            label_names=label_names,
        )

    @classmethod
    def from_masks(
        cls,
        masks: BoolArray,
        scores: FloatArray,
        labels: npt.NDArray[np.int64],
        label_names: tuple[str, ...] = (),
    ) -> Detections:
        boxes = np.array([mask_to_box(m) for m in masks]).reshape(-1, 4)
        return cls(np.asarray(masks, dtype=bool), boxes, np.asarray(scores, dtype=float),
                   np.asarray(labels, dtype=np.int64), label_names)

    def __len__(self) -> int:
        return len(self.scores)

    def __getitem__(self, index: int | slice | npt.NDArray[np.bool_] | npt.NDArray[np.int64]
                    ) -> Detections:
        idx = np.atleast_1d(np.arange(len(self))[index])
        return Detections(
            self.masks[idx], self.boxes[idx], self.scores[idx], self.labels[idx],
            self.label_names, {k: v[idx] for k, v in self.extras.items()},
        )

    @property
    def areas(self) -> npt.NDArray[np.int64]:
        return self.masks.sum(axis=(1, 2))

    def with_label(self, name: str) -> Detections:
        """The detections labelled `name` (empty when the name is unknown)."""
        if name not in self.label_names:
            return self[np.zeros(len(self), dtype=bool)]
        return self[self.labels == self.label_names.index(name)]


def mask_to_box(mask: BoolArray) -> FloatArray:
    """Tight xyxy box of a boolean mask (pixel edges, so a 1-pixel mask is 1 wide)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return np.zeros(4)
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)


def mask_iou(a: BoolArray, b: BoolArray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0
