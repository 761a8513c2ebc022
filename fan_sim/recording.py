"""Rerun recording of a closed-loop run: the scene in 3-D, camera frames with masks, time
series, the follower's state and the run's events, and the layout a viewer opens with.

Open the .rrd with `rerun FILE` (docs/recording.md shows what it looks like). Entity layout,
on timeline sim_time:
  world/follower                      vehicle pose (Transform3D); /shape its frame and rotors
  world/target/<name>                 every target's pose (Transform3D); /shape its geometry
  world/tunnels/<name>                tunnels (static, see-through)
  world/distractors/<name>            distractors (static)
  world/trajectories/*                full paths (LineStrips3D), written at the end
  world/camera                        camera pose (Transform3D)
  world/camera/image                  Pinhole + RGB frame (JPEG-compressed to keep files small)
  world/camera/image/predicted        predicted target mask (SegmentationImage, class 1)
  world/camera/image/ground_truth     ground-truth target mask (class 2)
  world/camera/image/box              predicted target box and its confidence (Boxes2D)
  series/<group>/<name>               scalars: errors, command, detection (see SERIES)
  state/follower|tracking|target      lanes of the state strip (StateChange)
  events/<kind>                       losses, false locks, occlusions (TextLog)
  log/state                           follower state changes (TextLog)
The file also carries the blueprint (`blueprint()`): the viewer opens with that layout.
"""

from __future__ import annotations

import math
import queue
import threading
import uuid
from array import array
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import cv2
import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.encodings import ChannelDatatype, ImageFormat

from fan_core.geometry import matrix_to_quat, rotate
from fan_core.types import BoolArray, CameraIntrinsics, Detections, FloatArray, Frame, Pose
from fan_sim.scene import target_body_name
from fan_sim.vehicle.params import VEHICLE_BODY

if TYPE_CHECKING:
    from fan_sim.world import World

APPLICATION_ID = "fan"  # one id for every run: the viewer gives all runs the same layout
TIMELINE = "sim_time"

BACKGROUND_CLASS = 0
PREDICTED_CLASS = 1
GROUND_TRUTH_CLASS = 2
# Mask tints: partly transparent, unlike each other and unlike the targets' and distractors'
# paint (red, blue, white, yellow, clay, green); the background is fully transparent so
# that only mask pixels are tinted.
MASK_COLORS: dict[int, tuple[int, int, int, int]] = {
    BACKGROUND_CLASS: (0, 0, 0, 0),
    PREDICTED_CLASS: (255, 0, 255, 120),  # magenta
    GROUND_TRUTH_CLASS: (0, 255, 255, 110),  # cyan
}
OUTLINE_COLOR = (0, 255, 255)  # the ground truth's outline, over both tints
# The viewer writes the box's label in the box colour on a light plate: dark reads best.
BOX_COLOR = (110, 0, 130)
FOLLOWER_COLOR = (255, 200, 0)
TARGET_COLOR = (220, 40, 40)

# series key (as given to log_step) -> (group, legend name, colour); a key not listed goes
# to the group named by its prefix ("group/name") or to "other".
SERIES: dict[str, tuple[str, str, tuple[int, int, int]]] = {
    "tracking_error_m": ("errors", "tracking error (m)", (230, 120, 20)),
    "servo_error_m": ("errors", "servo error (m)", (40, 140, 230)),
    "command/vx": ("command", "vx (m/s)", (230, 60, 60)),
    "command/vy": ("command", "vy (m/s)", (60, 190, 60)),
    "command/vz": ("command", "vz (m/s)", (70, 110, 240)),
    "confidence": ("detection", "confidence", (240, 200, 40)),
    "mask_iou": ("detection", "mask IoU", (0, 200, 200)),
    "target_occluded": ("detection", "occluded (0/1)", (170, 170, 170)),
}
PLOTS: dict[str, str] = {  # group -> plot title, in the layout's order
    "errors": "errors (m)",
    "command": "velocity command (m/s)",
    "detection": "detection quality",
}

# The state strip: lane -> {value: colour}. Values not listed get the viewer's colours.
LANES: dict[str, dict[str, tuple[int, int, int]]] = {
    "follower": {"takeoff": (120, 120, 120), "acquire": (80, 140, 230), "follow": (60, 180, 75),
                 "lost": (230, 60, 50), "landing": (120, 120, 120), "done": (90, 90, 90),
                 "failsafe": (200, 0, 200)},
    "tracking": {"on target": (60, 180, 75), "false lock": (230, 60, 50),
                 "no report": (110, 110, 110)},
    "target": {"visible": (60, 180, 75), "occluded": (240, 150, 30),
               "out of view": (110, 110, 110)},
}
EVENT_LEVELS = {"lost": rr.TextLogLevel.WARN, "false_lock": rr.TextLogLevel.WARN,
                "occlusion": rr.TextLogLevel.INFO}
# Per-frame columns are written in chunks of this much simulated time (or this many
# frames, whichever comes first), so that the recorder's memory does not grow with the
# run's length (issue #9) while rerun still gets one call per series per chunk.
FLUSH_EVERY_S = 10.0
FLUSH_EVERY_FRAMES = 1024
# Logged camera frames per column chunk: at most this many, and at most this many bytes
# of JPEGs and masks (a 320x240 camera reaches the frames first, larger ones the bytes).
# Fewer, larger chunks: rerun's memory grows with the chunks written (docs/recording.md,
# *Memory over long runs*).
IMAGE_BATCH_FRAMES = 90
IMAGE_BATCH_BYTES = 16_000_000
# The trajectories' points kept for the whole paths at the end: beyond this many, every
# other one goes and from then on every other frame's (memory bounded on any run length).
PATH_MAX_POINTS = 20_000


# ---------------------------------------------------------------------------- the scene
ShapeKind = Literal["box", "cylinder", "capsule", "ellipsoid"]
Role = Literal["target", "tunnel", "distractor", "vehicle"]


@dataclass(frozen=True)
class Shape:
    """One primitive in its object's frame. `size`: box and ellipsoid: half sizes (3,);
    cylinder and capsule (axis z): radius and half length (2,)."""

    kind: ShapeKind
    center: FloatArray
    quaternion: FloatArray  # (w, x, y, z)
    size: FloatArray
    color: tuple[int, int, int]


@dataclass(frozen=True)
class SceneObject:
    """A thing to draw in the 3-D view. Targets and the vehicle move (their poses come
    with log_step); tunnels and distractors stay at `pose`."""

    name: str
    role: Role
    pose: Pose
    shapes: tuple[Shape, ...]


_MJ_SHAPES: dict[int, ShapeKind] = {
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
}

_PLURAL = {"box": "boxes", "cylinder": "cylinders", "capsule": "capsules",
           "ellipsoid": "ellipsoids"}


def scene_objects(world: World) -> list[SceneObject]:
    """Every target, tunnel and distractor of the world's scenario and the vehicle, with
    their MuJoCo geometry (the model as built, not the live state: no side effect)."""
    sc, model = world.scenario, world.model
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    bodies: list[tuple[str, Role, str]] = [
        (t.name, "target", target_body_name(t.name, t.kind)) for t in sc.targets]
    bodies += [(t.name, "tunnel", t.name) for t in sc.tunnels]
    bodies += [(d.name, "distractor", d.name if d.shape in ("box", "cylinder", "sphere")
                else target_body_name(d.name, d.shape)) for d in sc.distractors]
    bodies.append(("follower", "vehicle", VEHICLE_BODY))
    return [_object_of(model, data, name, role, model.body(body).id)
            for name, role, body in bodies]


def _object_of(model: mujoco.MjModel, data: mujoco.MjData, name: str, role: Role,
               body: int) -> SceneObject:
    rot_b, pos_b = data.xmat[body].reshape(3, 3), data.xpos[body]
    shapes = []
    for g in range(model.ngeom):
        kind = _MJ_SHAPES.get(int(model.geom_type[g]))
        if kind is None or not _descends(model, int(model.geom_bodyid[g]), body):
            continue
        rot = rot_b.T @ data.geom_xmat[g].reshape(3, 3)
        quat = matrix_to_quat(rot)
        size = np.array(model.geom_size[g], dtype=float)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
            size = np.full(3, size[0])
        elif kind in ("cylinder", "capsule"):
            size = size[:2]
        mat = int(model.geom_matid[g])
        rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g]
        color = (int(255 * rgba[0]), int(255 * rgba[1]), int(255 * rgba[2]))
        shapes.append(Shape(kind, rot_b.T @ (data.geom_xpos[g] - pos_b), quat, size, color))
    return SceneObject(name, role, Pose(pos_b.copy(), data.xquat[body].copy()), tuple(shapes))


def _descends(model: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body != ancestor and body > 0:
        body = int(model.body_parentid[body])
    return body == ancestor


def _xyzw(wxyz: Iterable[float]) -> list[float]:
    w, x, y, z = (float(v) for v in wxyz)
    return [x, y, z, w]


# ---------------------------------------------------------------------------- events
@dataclass
class TimelineEvents:
    """Lanes of the state strip and events (losses, false locks, occlusions) from what
    the runner knows at each frame. `update` returns the lanes' values and the events
    that happened at this frame, as (kind, text) for `Recorder.log_event`."""

    _lanes: dict[str, str] = field(default_factory=dict)
    _since: dict[str, float] = field(default_factory=dict)

    def update(self, t: float, state: str, occluded: bool, visible: bool, reported: bool,
               on_target: bool, false_lock_object: str | None = None
               ) -> tuple[dict[str, str], list[tuple[str, str]]]:
        lanes = {
            "follower": state,
            "tracking": ("on target" if on_target else "false lock") if reported
            else "no report",
            "target": "occluded" if occluded else "visible" if visible else "out of view",
        }
        events: list[tuple[str, str]] = []
        on = "" if false_lock_object is None else f" on {false_lock_object}"
        for lane, value, kind, start, end in (
                ("follower", "lost", "lost", "target lost", "target found again after"),
                ("tracking", "false lock", "false_lock", f"false lock: the mask lies off the "
                 f"target{on}", "false lock ended after"),
                ("target", "occluded", "occlusion", "target occluded", "occlusion ended after")):
            was = self._lanes.get(lane)
            if value == lanes[lane] != was:
                events.append((kind, start))
                self._since[kind] = t
            elif was == value != lanes[lane]:
                events.append((kind, f"{end} {t - self._since.pop(kind, t):.2f} s"))
        self._lanes = lanes
        return lanes, events


# ---------------------------------------------------------------------------- layout
def eye_for(points: FloatArray) -> rrb.EyeControls3D:
    """A 3-D eye that frames `points` (N, 3): from the side across their longer
    horizontal extent, 40 degrees above the horizon."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    center = (lo + hi) / 2
    target = np.array([center[0], center[1], min(center[2], 1.0)])
    extent = hi - lo
    across = np.array([0.0, -1.0, 0.0]) if extent[0] >= extent[1] else np.array([1.0, 0, 0])
    distance = 0.9 * max(float(extent[:2].max()), 8.0)
    elevation = np.radians(40.0)
    offset = distance * (np.cos(elevation) * across + np.array([0, 0, np.sin(elevation)]))
    return rrb.EyeControls3D(kind="Orbital", position=target + offset, look_target=target,
                             eye_up=[0.0, 0.0, 1.0])


def blueprint(groups: Sequence[str] = tuple(PLOTS), eye: rrb.EyeControls3D | None = None
              ) -> rrb.Blueprint:
    """The layout a recording opens with: a large 3-D view and the camera (masks over
    the image) on top, one plot per series group over the whole run below, and the state
    strip with the events at the bottom. `eye`: where the 3-D view looks from (default:
    the viewer frames the scene)."""
    whole_run = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                     end=rrb.TimeRangeBoundary.infinite())
    plots = [rrb.TimeSeriesView(origin=f"series/{g}", name=PLOTS.get(g, g),
                                time_ranges=whole_run,
                                axis_x=rrb.TimeAxis(link="LinkToGlobal"),
                                plot_legend=rrb.PlotLegend("LeftTop"))
             for g in groups]
    camera = rrb.Spatial2DView(origin="world/camera/image",
                               name="camera: predicted (magenta), ground truth (cyan)")
    world = rrb.Spatial3DView(origin="world", name="3-D: follower, targets, scene",
                              line_grid=rrb.LineGrid3D(spacing=1.0), eye_controls=eye)
    strip = rrb.Horizontal(
        rrb.StateTimelineView(origin="state", name="follower / tracking / target",
                              time_ranges=whole_run),
        _event_log(), column_shares=[3, 2])
    rows: list[rrb.Container | rrb.View] = [rrb.Horizontal(world, camera, column_shares=[3, 2])]
    shares = [6.0]
    if plots:
        rows.append(rrb.Horizontal(*plots))
        shares.append(3.0)
    rows.append(strip)
    shares.append(2.3)  # room for the strip's three lanes
    return rrb.Blueprint(
        rrb.Vertical(*rows, row_shares=shares),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
    )


def _event_log() -> rrb.TextLogView:
    """Events and state changes: sim time, level and text (the entity path says little
    that the text does not)."""
    enc = rrb.encodings
    return rrb.TextLogView(origin="/", contents=["events/**", "log/**"], name="events",
                           columns=rrb.TextLogColumns(
                               timeline_columns=[enc.TimelineColumn(TIMELINE),
                                                 enc.TimelineColumn("log_time", visible=False)],
                               text_log_columns=[enc.TextLogColumn("LogLevel"),
                                                 enc.TextLogColumn("Body"),
                                                 enc.TextLogColumn("EntityPath", visible=False)]))


def series_entity(key: str) -> str:
    """series/<group>/<name> for a series key given to `Recorder.log_step`."""
    if key in SERIES:
        group = SERIES[key][0]
        return f"series/{group}/{key.removeprefix(group + '/')}"
    if "/" in key:
        return f"series/{key}"
    return f"series/other/{key}"


# ---------------------------------------------------------------------------- recorder
class Recorder:
    """Writes one run to an .rrd file.

    Per-frame numbers (poses, scalars, lanes) are buffered and written as columns every
    `flush_every_s` simulated seconds (or FLUSH_EVERY_FRAMES frames) and at `close()`:
    one rerun call per series and chunk instead of one per frame, and memory that stays
    flat over a long run. Of the per-frame values only the trajectories' points are kept
    to the end (three floats a frame and body, for the full paths written at `close()`).
    Images and masks,
    every `image_every` frames, go to a writer thread that JPEG-encodes and logs them
    (OpenCV's encoder releases the GIL), so they cost the loop little more than a queue
    put. Both keep the recorder off the closed loop's critical path. The blueprint is
    written at `close()`, when the recorded series groups are known.

    `run_name` names the recording in the viewer; each file is its own recording (a
    random recording id), so that several runs open side by side.
    """

    def __init__(self, path: Path, run_name: str, image_every: int = 1,
                 jpeg_quality: int = 75, flush_every_s: float = FLUSH_EVERY_S) -> None:
        if image_every < 1:
            raise ValueError(f"Recorder: image_every must be >= 1, got {image_every}")
        if not flush_every_s > 0:
            raise ValueError(f"Recorder: flush_every_s must be > 0, got {flush_every_s}")
        self.flush_every_s = flush_every_s
        self.path = path
        self.image_every = image_every
        self.jpeg_quality = jpeg_quality
        self._rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
        self._rec.save(str(path))
        self._rec.send_recording_name(run_name)
        self._last_state: str | None = None
        # The chunk being collected (written by _flush_columns, then emptied) ...
        self._rows = 0
        self._chunk_start = math.nan
        self._poses: dict[str, list[tuple[float, FloatArray, FloatArray | None]]] = {}
        self._camera: list[tuple[float, FloatArray, FloatArray]] = []
        self._scalars: dict[str, tuple[list[float], list[float]]] = {}
        self._lanes: dict[str, tuple[list[float], list[str]]] = {}
        # ... and what the end needs of the whole run: the paths (flat x, y, z), each
        # lane's last value, the series seen, and the extent of everything for the eye.
        self._paths: dict[str, _Path] = {}
        self._lane_last: dict[str, str] = {}
        self._series_seen: set[str] = set()
        self._lo = np.full(3, np.inf)
        self._hi = np.full(3, -np.inf)
        self._log_static()
        self._closed = False
        self._queue: queue.Queue[tuple | None] = queue.Queue(maxsize=32)
        self._writer = threading.Thread(target=self._write_images, name="rerun-images",
                                        daemon=True)
        self._writer.start()

    def _log_static(self) -> None:
        rec = self._rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        names = {BACKGROUND_CLASS: "background", PREDICTED_CLASS: "predicted",
                 GROUND_TRUTH_CLASS: "ground truth"}
        rec.log("world/camera/image",
                rr.AnnotationContext([rr.AnnotationInfo(id=k, label=names[k], color=c)
                                      for k, c in MASK_COLORS.items()]),
                static=True)
        rec.log("world/follower", rr.Points3D([[0.0, 0.0, 0.0]], colors=[FOLLOWER_COLOR],
                                              radii=[0.06]), static=True)
        for key, (_, name, color) in SERIES.items():
            rec.log(series_entity(key), rr.SeriesLines(names=[name], colors=[color],
                                                       widths=[1.5]), static=True)
        for lane, colors in LANES.items():
            rec.log(f"state/{lane}", rr.StateConfiguration(
                values=list(colors), colors=list(colors.values())), static=True)

    @property
    def pending_frames(self) -> int:
        """Frames whose per-frame columns are buffered, not yet written (at most one
        chunk: `flush_every_s` of simulated time or FLUSH_EVERY_FRAMES)."""
        return self._rows

    def log_intrinsics(self, intrinsics: CameraIntrinsics) -> None:
        self._rec.log(
            "world/camera/image",
            rr.Pinhole(image_from_camera=intrinsics.matrix(),
                       resolution=[intrinsics.width, intrinsics.height],
                       camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=1.0),
            static=True,
        )

    def log_scene(self, objects: Iterable[SceneObject]) -> None:
        """Static geometry: tunnels and distractors where they are, targets' and the
        vehicle's shapes in their own frames (they move with the poses from log_step)."""
        for obj in objects:
            if obj.role in ("tunnel", "distractor"):
                self._extend(np.array(obj.pose.position, float))
            if obj.role == "target":
                entity = f"world/target/{obj.name}"
                self._rec.log(entity, rr.Points3D([[0.0, 0.0, 0.0]], colors=[TARGET_COLOR],
                                                  radii=[0.03], labels=[obj.name]),
                              static=True)
            elif obj.role == "vehicle":
                entity = "world/follower"
            else:
                entity = f"world/{obj.role}s/{obj.name}"
                self._rec.log(entity, rr.Transform3D(
                    translation=obj.pose.position,
                    quaternion=rr.Quaternion(xyzw=_xyzw(obj.pose.quaternion))),
                    static=True)
            label = obj.name if obj.role in ("tunnel", "distractor") else None
            fill = (rr.components.FillMode.TransparentFillMajorWireframe if obj.role == "tunnel"
                    else rr.components.FillMode.Solid)
            self._log_shapes(f"{entity}/shape", obj.shapes, fill, label)

    def _log_shapes(self, entity: str, shapes: Sequence[Shape], fill: rr.components.FillMode,
                    label: str | None) -> None:
        labels = [label] if label else None
        for kind in ("box", "cylinder", "capsule", "ellipsoid"):
            some = [s for s in shapes if s.kind == kind]
            if not some:
                continue
            colors = [s.color for s in some]
            quats = [_xyzw(s.quaternion) for s in some]
            centers = np.array([s.center for s in some])
            sizes = np.array([s.size for s in some])
            if kind == "box":
                arch: Any = rr.Boxes3D(centers=centers, half_sizes=sizes, quaternions=quats,
                                       colors=colors, fill_mode=fill, labels=labels)
            elif kind == "ellipsoid":
                arch = rr.Ellipsoids3D(centers=centers, half_sizes=sizes, quaternions=quats,
                                       colors=colors, fill_mode=fill, labels=labels)
            elif kind == "cylinder":
                arch = rr.Cylinders3D(centers=centers, radii=sizes[:, 0],
                                      lengths=2 * sizes[:, 1], quaternions=quats,
                                      colors=colors, fill_mode=fill, labels=labels)
            else:  # capsule: rerun's runs from its origin along +z
                axis = np.array([rotate(s.quaternion, np.array([0, 0, s.size[1]]))
                                 for s in some])
                arch = rr.Capsules3D(translations=centers - axis, radii=sizes[:, 0],
                                     lengths=2 * sizes[:, 1], quaternions=quats,
                                     colors=colors, fill_mode=fill, labels=labels)
            self._rec.log(f"{entity}/{_PLURAL[kind]}", arch, static=True)
            labels = None  # one label per object

    def log_step(
        self,
        frame: Frame,
        follower_position: FloatArray | Pose,
        target_positions: Mapping[str, FloatArray | Pose],
        state: str,
        scalars: Mapping[str, float],
        target: Detections | None = None,
        ground_truth_mask: BoolArray | None = None,
        camera_pose: Pose | None = None,
        lanes: Mapping[str, str] | None = None,
    ) -> None:
        """One frame. Positions may be poses (then the shapes turn with them). The camera
        pose for the frustum is `camera_pose`, else the frame's; none: no frustum update.
        `lanes`: values of the state strip's lanes besides the follower's state."""
        t = frame.timestamp
        if self._rows and (t - self._chunk_start >= self.flush_every_s
                           or self._rows >= FLUSH_EVERY_FRAMES):
            self._flush_columns()  # a chunk spans [start, start + flush_every_s)
        if self._rows == 0:
            self._chunk_start = t
        self._rows += 1
        self._add_pose("follower", t, follower_position)
        for name, pos in target_positions.items():
            self._add_pose(f"target/{name}", t, pos)
        cam = camera_pose if camera_pose is not None else frame.camera_pose
        if cam is not None:
            self._camera.append((t, np.array(cam.position, float),
                                 np.array(cam.quaternion, float)))
        for key, value in scalars.items():
            if np.isfinite(value):
                times, values = self._scalars.setdefault(key, ([], []))
                times.append(t)
                values.append(float(value))
                self._series_seen.add(key)
        for lane, lane_value in {"follower": state, **(lanes or {})}.items():
            if self._lane_last.get(lane) != lane_value:
                lane_times, lane_values = self._lanes.setdefault(lane, ([], []))
                lane_times.append(t)
                lane_values.append(lane_value)
                self._lane_last[lane] = lane_value
        if state != self._last_state:
            self._rec.set_time(TIMELINE, duration=t)
            self._rec.log("log/state", rr.TextLog(f"follower state: {state}"))
            self._last_state = state
        if frame.index % self.image_every == 0:
            self._images(frame, target, ground_truth_mask)

    def log_event(self, t: float, kind: str, text: str,
                  level: str | None = None) -> None:
        """An event on the timeline (entity events/<kind>): a loss, a false lock, an
        occlusion... `level` defaults to WARN for losses and false locks, else INFO."""
        if not kind.replace("_", "").isalnum():
            raise ValueError(f"Recorder.log_event: kind {kind!r} must be letters, digits "
                             f"and '_' (it names the entity events/<kind>)")
        self._rec.set_time(TIMELINE, duration=t)
        self._rec.log(f"events/{kind}", rr.TextLog(
            text, level=level or EVENT_LEVELS.get(kind, rr.TextLogLevel.INFO)))

    def _add_pose(self, name: str, t: float, value: FloatArray | Pose) -> None:
        item: tuple[float, FloatArray, FloatArray | None]
        if isinstance(value, Pose):
            item = (t, np.array(value.position, float), np.array(value.quaternion, float))
        else:
            item = (t, np.array(value, float), None)
        self._poses.setdefault(name, []).append(item)
        self._paths.setdefault(name, _Path()).add(item[1][:3])
        self._extend(item[1])

    def _extend(self, point: FloatArray) -> None:
        self._lo = np.minimum(self._lo, point)
        self._hi = np.maximum(self._hi, point)

    def _images(self, frame: Frame, target: Detections | None,
                ground_truth_mask: BoolArray | None) -> None:
        predicted = None
        if target is not None and len(target):
            k = int(target.labels[0])
            name = target.label_names[k] if 0 <= k < len(target.label_names) else "target"
            predicted = (target.masks[0], target.boxes[:1].copy(),
                         f"{name} {float(target.scores[0]):.2f}")
        self._queue.put((frame.timestamp, frame.image, predicted, ground_truth_mask))

    def _write_images(self) -> None:
        batch = _ImageBatch()
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
        while (item := self._queue.get()) is not None:
            t, image, predicted, truth = item
            ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), params)
            batch.add(t, jpeg.tobytes() if ok else None, predicted, truth)
            if len(batch) >= IMAGE_BATCH_FRAMES or batch.nbytes >= IMAGE_BATCH_BYTES:
                batch.send(self._rec)
                batch = _ImageBatch()
        batch.send(self._rec)

    def _flush_columns(self) -> None:
        """Write the chunk collected since the last flush and start a new one."""
        rec = self._rec
        for name, items in self._poses.items():
            times = rr.TimeColumn(TIMELINE, duration=[i[0] for i in items])
            pos = np.array([i[1] for i in items])
            quats = [i[2] for i in items]
            if all(q is not None for q in quats):
                columns = rr.Transform3D.columns(
                    translation=pos, quaternion=np.array(quats)[:, [1, 2, 3, 0]])
            else:
                columns = rr.Transform3D.columns(translation=pos)
            rec.send_columns(f"world/{name}", indexes=[times], columns=columns)
        if self._camera:
            stamps = [c[0] for c in self._camera]
            p = [c[1] for c in self._camera]
            xyzw = np.array([c[2] for c in self._camera])[:, [1, 2, 3, 0]]
            rec.send_columns("world/camera",
                             indexes=[rr.TimeColumn(TIMELINE, duration=stamps)],
                             columns=rr.Transform3D.columns(translation=np.array(p),
                                                            quaternion=xyzw))
        for key, (t, v) in self._scalars.items():
            rec.send_columns(series_entity(key), indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                             columns=rr.Scalars.columns(scalars=v))
        for lane, (t, s) in self._lanes.items():
            rec.send_columns(f"state/{lane}", indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                             columns=rr.StateChange.columns(state=s))
        self._rows = 0
        self._poses, self._camera, self._scalars, self._lanes = {}, [], {}, {}

    def _trajectories(self) -> None:
        colors = {"follower": FOLLOWER_COLOR}
        for name, path in self._paths.items():
            pos = path.points()
            if len(pos) > 1:
                self._rec.log(f"world/trajectories/{name}",
                              rr.LineStrips3D([pos], colors=[colors.get(name, TARGET_COLOR)]),
                              static=True)

    def _groups(self) -> list[str]:
        present = {series_entity(k).split("/")[1] for k in self._series_seen}
        return [g for g in PLOTS if g in present] + sorted(present - set(PLOTS))

    def close(self) -> None:
        """Write the queued images, the buffered series, trajectories and the layout;
        flush the file and finish it (rerun writes the footer that `rerun rrd verify`
        checks). The run ends through here on every path, a stop by a signal included;
        idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._writer.is_alive():
                self._queue.put(None)
                self._writer.join()
            if self._rows:
                self._flush_columns()
            self._trajectories()
            eye = eye_for(np.array([self._lo, self._hi])) if np.all(self._lo <= self._hi) \
                else None
            self._rec.send_blueprint(blueprint(self._groups(), eye), make_active=True,
                                     make_default=True)
        finally:
            self._rec.flush()
            self._rec.disconnect()


class _Path:
    """A trajectory's points for the whole path drawn at the end, in bounded memory: every
    `stride`-th point offered (and always the last), the stride doubling (and every other
    point kept dropped) whenever PATH_MAX_POINTS are kept."""

    def __init__(self, max_points: int = PATH_MAX_POINTS) -> None:
        self.max_points = max(2, max_points)
        self.stride = 1
        self._flat: array[float] = array("d")
        self._offered = 0
        self._last: FloatArray | None = None

    def add(self, point: FloatArray) -> None:
        self._last = np.asarray(point, dtype=float)[:3]
        if self._offered % self.stride == 0:
            if len(self._flat) >= 3 * self.max_points:
                kept = np.frombuffer(self._flat, dtype=float).reshape(-1, 3)[::2]
                self._flat = array("d", kept.ravel().tolist())
                self.stride *= 2
            if self._offered % self.stride == 0:
                self._flat.extend(self._last.tolist())
        self._offered += 1

    def points(self) -> FloatArray:
        """(n, 3): the kept points and the last one offered."""
        pos = np.frombuffer(self._flat, dtype=float).reshape(-1, 3)
        if self._last is not None and (not len(pos) or not np.array_equal(pos[-1], self._last)):
            pos = np.vstack([pos, self._last])
        return pos


class _ImageBatch:
    """Camera frames, masks, boxes and outlines of up to IMAGE_BATCH_FRAMES frames (and
    IMAGE_BATCH_BYTES), sent as one column chunk per entity (and one of clears where a
    frame has none): one rerun call per entity and batch instead of five log calls a
    frame, far fewer chunks in the file (the batcher's wall-clock ticks made a chunk of
    nearly every logged frame), and memory flat over a long run (docs/recording.md,
    *Memory over long runs*)."""

    def __init__(self) -> None:
        self.frames = 0
        self.nbytes = 0  # of the JPEGs and masks held
        self.jpegs: list[tuple[float, bytes]] = []
        self.predicted: list[tuple[float, BoolArray, FloatArray, str]] = []
        self.truth: list[tuple[float, BoolArray, list[FloatArray]]] = []
        self.no_target: list[float] = []  # frames without a prediction: clear it
        self.no_outline: list[float] = []  # truth masks without an outline: clear it

    def __len__(self) -> int:
        return self.frames

    def add(self, t: float, jpeg: bytes | None, predicted: tuple | None,
            truth: BoolArray | None) -> None:
        self.frames += 1
        if jpeg is not None:
            self.jpegs.append((t, jpeg))
            self.nbytes += len(jpeg)
        if predicted is not None:
            mask, box, label = predicted
            self.nbytes += mask.nbytes
            self.predicted.append((t, mask, np.asarray(box, float)[0], label))
        else:
            self.no_target.append(t)
        if truth is not None:
            self.nbytes += truth.nbytes
            strips = _outline(truth)
            self.truth.append((t, truth, strips))
            if not strips:
                self.no_outline.append(t)

    def send(self, rec: rr.RecordingStream) -> None:
        if self.jpegs:
            n = len(self.jpegs)
            rec.send_columns("world/camera/image", indexes=[_times(self.jpegs)],
                             columns=rr.EncodedImage.columns(
                                 blob=[j for _, j in self.jpegs], media_type=["image/jpeg"] * n,
                                 opacity=[1.0] * n, draw_order=[0.0] * n))
        if self.predicted:
            rows = self.predicted
            _send_masks(rec, "world/camera/image/predicted", [(t, m) for t, m, _, _ in rows],
                        PREDICTED_CLASS, draw_order=2.0)
            boxes = np.array([b for _, _, b, _ in rows])
            n = len(rows)
            rec.send_columns("world/camera/image/box", indexes=[_times(rows)],
                             columns=rr.Boxes2D.columns(
                                 centers=(boxes[:, :2] + boxes[:, 2:]) / 2,
                                 half_sizes=(boxes[:, 2:] - boxes[:, :2]) / 2,
                                 labels=[lb for *_, lb in rows], colors=[BOX_COLOR] * n,
                                 radii=[1.0] * n, show_labels=[True] * n))
        for entity in ("world/camera/image/predicted", "world/camera/image/box"):
            _send_clears(rec, entity, self.no_target)
        if self.truth:
            _send_masks(rec, "world/camera/image/ground_truth",
                        [(t, m) for t, m, _ in self.truth], GROUND_TRUTH_CLASS, draw_order=1.0)
            # Its outline too: where both masks agree, the tints blend into one colour,
            # and the outline still shows where the truth ends.
            outlined = [(t, strips) for t, _, strips in self.truth if strips]
            if outlined:
                counts = [len(strips) for _, strips in outlined]
                per_strip = rr.LineStrips2D.columns(
                    strips=[s for _, strips in outlined for s in strips],
                    colors=[OUTLINE_COLOR] * sum(counts), radii=[0.4] * sum(counts))
                per_frame = rr.LineStrips2D.columns(draw_order=[3.0] * len(outlined))
                rec.send_columns("world/camera/image/ground_truth/outline",
                                 indexes=[_times(outlined)],
                                 columns=[*per_strip.partition(counts), *per_frame])
            _send_clears(rec, "world/camera/image/ground_truth/outline", self.no_outline)


def _times(rows: Sequence[tuple]) -> rr.TimeColumn:
    return rr.TimeColumn(TIMELINE, duration=[r[0] for r in rows])


def _send_masks(rec: rr.RecordingStream, entity: str, rows: list[tuple[float, BoolArray]],
                class_id: int, draw_order: float) -> None:
    h, w = rows[0][1].shape
    fmt = ImageFormat(width=w, height=h, channel_datatype=ChannelDatatype.U8)
    n = len(rows)
    rec.send_columns(entity, indexes=[_times(rows)], columns=rr.SegmentationImage.columns(
        buffer=[(m.view(np.uint8) * class_id).reshape(-1) for _, m in rows], format=[fmt] * n,
        opacity=[1.0] * n, draw_order=[draw_order] * n))


def _send_clears(rec: rr.RecordingStream, entity: str, times: list[float]) -> None:
    if times:
        rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=times)],
                         columns=rr.Clear.columns(is_recursive=[False] * len(times)))


def _outline(mask: BoolArray) -> list[FloatArray]:
    """The mask's outer contours as closed pixel strips (pixel centres)."""
    contours, _ = cv2.findContours(mask.view(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    return [np.vstack([c[:, 0, :], c[:1, 0, :]]).astype(np.float64) + 0.5
            for c in contours if len(c) > 1]
