"""Ground truth of a scenario: where the targets are (their trajectories), which objects
the scene has and their segmentation ids, tunnels, and how much of each target the
camera sees (visible fraction, occlusion, who hides it).

Every object (targets, tunnels, distractors, occluders) has its own id in the
segmentation render: target k is k + 1, then the tunnels, the distractors and the
occluders in scenario order (`object_names[id - 1]`). The targets are kinematic (mocap)
bodies: `place_targets` puts them where their trajectories say at a time, so they cost
nothing between frames and never touch the physics. Reads of the model's state expect
its kinematics current (fan_sim.world brings them there).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from fan_core.geometry import yaw_to_quat
from fan_core.types import BoolArray, FloatArray, Frame, Pose
from fan_sim.camera import SimCamera
from fan_sim.physics import WorldError
from fan_sim.render import Int32Image
from fan_sim.scenario import Scenario
from fan_sim.scene import TunnelBox, local_box_corners, target_body_name
from fan_sim.targets.motion import Trajectory, make_trajectory

# A target is occluded when less than this share of it can be seen (other objects hide
# the rest); the metrics' occlusion intervals and "visible again" use the same line.
OCCLUDED_BELOW = 0.5
# Below this many pixels of a target in the image (as if nothing hid it), its visible
# fraction comes from rays to points on it instead of from pixel counts.
MIN_FRACTION_PIXELS = 20
# Geom groups the camera renders (the renderer hides group 3: the vehicle's own frame).
VISIBLE_GROUPS = np.array([1, 1, 1, 0, 1, 1], dtype=np.uint8)
# Ray targets per axis on the top face of a target's box (3 x 3 = 9 rays), shrunk
# towards its centre so that they fall on the body rather than on the box's corners.
_RAY_GRID = np.array([-0.35, 0.0, 0.35])


@dataclass(frozen=True)
class TargetTruth:
    """Ground truth of one target at a frame's time."""

    name: str
    kind: str
    label: int  # its id in SimFrame.segmentation (target index + 1)
    pose: Pose
    center_px: tuple[float, float] | None  # projection of its centre, None if outside
    in_view: bool  # the centre projects inside the image
    in_tunnel: bool  # its centre is inside a tunnel: hidden from above
    pixel_count: int | None  # visible pixels (None when segmentation was not rendered)
    # Share of the target that no other object hides from the camera, in [0, 1]: visible
    # pixels over the pixels it would cover with nothing in front of it, or, when less
    # than MIN_FRACTION_PIXELS of it would be in the image (or without segmentation),
    # the share of 9 rays from the camera to points on it that nothing blocks. So it is
    # known when the target is outside the image too (nothing hides it: 1.0).
    visible_fraction: float = 1.0
    # Pixels it would cover in this image with nothing in front of it; None when not
    # measured (no segmentation, or wholly in the image and none of it seen).
    unoccluded_pixel_count: int | None = None
    hidden_by: str | None = None  # the object hiding most of what is hidden of it

    @property
    def occluded(self) -> bool:
        """Hidden by other objects (any: a tunnel, a box, another target), whether or not
        it is in the image."""
        return self.visible_fraction < OCCLUDED_BELOW


@dataclass(frozen=True)
class SimFrame:
    frame: Frame
    # (H, W) object ids: 0 = ground (and the vehicle), k + 1 = target k, then the
    # tunnels and the distractors in scenario order; `object_names[id - 1]` names them.
    segmentation: Int32Image | None
    truth: tuple[TargetTruth, ...]
    object_names: tuple[str, ...] = ()

    def object_name(self, label: int) -> str:
        """The name of the object with segmentation id `label` ("ground" for 0)."""
        return self.object_names[label - 1] if label > 0 else "ground"

    def truth_of(self, name: str) -> TargetTruth:
        for t in self.truth:
            if t.name == name:
                return t
        raise KeyError(f"no target {name!r}; targets are {[t.name for t in self.truth]}")

    def mask(self, name: str) -> BoolArray:
        """Ground-truth (H, W) mask of one target; needs segmentation."""
        self.truth_of(name)  # a target's, or a KeyError naming the targets
        return self.object_mask(name)

    def object_mask(self, name: str) -> BoolArray:
        """Ground-truth (H, W) mask of any named object (target, tunnel, distractor,
        occluder); needs segmentation."""
        if name not in self.object_names:
            raise KeyError(f"no object {name!r}; objects are {list(self.object_names)}")
        if self.segmentation is None:
            raise WorldError("this frame was rendered without segmentation; render with "
                             "segmentation=True to get ground-truth masks")
        return self.segmentation == self.object_names.index(name) + 1


@dataclass(frozen=True)
class _Object:
    body_id: int
    center: FloatArray  # (3,) body frame
    corners: FloatArray  # (8, 3) body frame


class GroundTruth:
    """The targets, objects and tunnels of one scenario's model, and what the camera
    sees of them."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, scenario: Scenario,
                 tunnels: list[TunnelBox]) -> None:
        self._model, self._data = model, data
        self._scenario = scenario
        self.tunnels = tunnels
        self._targets = list(scenario.targets)
        self._target_bodies = [model.body(target_body_name(t.name, t.kind)).id
                               for t in self._targets]
        self._mocap = [int(model.body_mocapid[b]) for b in self._target_bodies]
        self._objects = self._index_objects()
        # Segmentation ids: dict order of _objects (targets, tunnels, distractors) + 1.
        self.object_names: tuple[str, ...] = tuple(self._objects)
        self.geom_labels = self._make_geom_labels()
        self._object_body_ids = np.array([o.body_id for o in self._objects.values()])
        self._object_corners = np.stack([o.corners for o in self._objects.values()])
        self._trajectories: list[Trajectory] = []
        self.reset()

    def _index_objects(self) -> dict[str, _Object]:
        m = self._model
        bodies = {t.name: b for t, b in zip(self._targets, self._target_bodies, strict=True)}
        for t in self._scenario.tunnels:
            bodies[t.name] = m.body(t.name).id
        for d in self._scenario.distractors:
            name = d.name if d.shape in ("box", "cylinder", "sphere") else \
                target_body_name(d.name, d.shape)
            bodies[d.name] = m.body(name).id
        for o in self._scenario.occluders:
            bodies[o.name] = m.body(o.name).id
        out = {}
        for name, b in bodies.items():
            corners = local_box_corners(m, b)
            out[name] = _Object(b, corners.mean(axis=0), corners)
        return out

    def _make_geom_labels(self) -> npt.NDArray[np.int32]:
        """Segmentation id per geom: its object's (the body it hangs from under the world)."""
        m = self._model
        root_label = np.zeros(m.nbody, dtype=np.int32)
        for label, obj in enumerate(self._objects.values(), start=1):
            root_label[obj.body_id] = label
        return root_label[m.body_rootid[m.geom_bodyid]].astype(np.int32)

    def reset(self) -> None:
        """The targets' trajectories afresh: the same random draws as any other run of
        this scenario and seed."""
        seed = self._scenario.scenario.seed
        self._trajectories = [make_trajectory(t, seed, k) for k, t in enumerate(self._targets)]

    # ------------------------------------------------------------------ targets
    @property
    def target_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self._targets)

    def _target_index(self, name: str) -> int:
        for k, t in enumerate(self._targets):
            if t.name == name:
                return k
        raise KeyError(f"no target {name!r}; targets are {list(self.target_names)}")

    def target_pose(self, name: str, t: float) -> Pose:
        """Pose of a target's body (its origin: on the ground for ground targets) at
        time t."""
        x, y, z, yaw = self._trajectories[self._target_index(name)].pose(t)
        return Pose(np.array([x, y, z]), yaw_to_quat(yaw))

    def target_velocity(self, name: str, t: float) -> FloatArray:
        """World velocity of a target at time t (central difference of its trajectory)."""
        h = 1e-3
        traj = self._trajectories[self._target_index(name)]
        a, b = traj.pose(max(t - h, 0.0)), traj.pose(t + h)
        return (np.array(b[:3]) - np.array(a[:3])) / (t + h - max(t - h, 0.0))

    def place_targets(self, t: float) -> None:
        """Every target's mocap body where its trajectory is at time t (the kinematics
        follow at the next mj_kinematics)."""
        d = self._data
        for traj, mocap in zip(self._trajectories, self._mocap, strict=True):
            x, y, z, yaw = traj.pose(t)
            d.mocap_pos[mocap] = (x, y, z)
            d.mocap_quat[mocap] = yaw_to_quat(yaw)

    # ------------------------------------------------------------------ objects
    def _object(self, name: str) -> _Object:
        try:
            return self._objects[name]
        except KeyError:
            raise KeyError(f"no object {name!r}; objects are {sorted(self._objects)}") from None

    def object_center(self, name: str) -> FloatArray:
        """World position of the centre of a target's (or any object's) geometry."""
        obj = self._object(name)
        d = self._data
        return d.xpos[obj.body_id] + d.xmat[obj.body_id].reshape(3, 3) @ obj.center

    def object_corners(self, name: str) -> FloatArray:
        """(8, 3) world corners of the box around a named object's geometry."""
        obj = self._object(name)
        b = obj.body_id
        return self._data.xpos[b] + obj.corners @ self._data.xmat[b].reshape(3, 3).T

    def tunnel_at(self, point: FloatArray) -> str | None:
        """The name of the tunnel whose inner volume holds `point`, or None."""
        x, y, z = (float(v) for v in point)
        for tb in self.tunnels:
            if tb.contains(x, y, z):
                return tb.name
        return None

    # ------------------------------------------------------------------ visibility
    def frame_truth(self, camera: SimCamera, seg: Int32Image | None
                    ) -> tuple[TargetTruth, ...]:
        """Every target's truth in the image the camera rendered last (`seg`: its
        segmentation, None when rendered without).

        A target's `visible_fraction` costs a second segmentation render only where
        another object's image box overlaps the target's (then the target is drawn
        alone to count the pixels it would cover); otherwise the segmentation's own
        count is the unoccluded count, and a target outside the image is tested with
        9 rays.
        """
        counts = None if seg is None else [
            int(np.count_nonzero(seg == k + 1)) for k in range(len(self._targets))]
        boxes = self._object_boxes(camera)
        return tuple(self._truth(k, camera, counts, boxes, seg)
                     for k in range(len(self._targets)))

    def _truth(self, k: int, camera: SimCamera, counts: list[int] | None, boxes: FloatArray,
               seg: Int32Image | None) -> TargetTruth:
        t = self._targets[k]
        d = self._data
        b = self._target_bodies[k]
        obj = self._objects[t.name]
        center = d.xpos[b] + d.xmat[b].reshape(3, 3) @ obj.center
        px = camera.project_point(center)
        cx, cy, cz = (float(v) for v in center)
        pixels = None if counts is None else counts[k]
        fraction, unoccluded, hider = self._visibility(k, camera, pixels, boxes, seg)
        return TargetTruth(
            name=t.name, kind=t.kind, label=k + 1,
            pose=Pose(d.xpos[b].copy(), d.xquat[b].copy()),
            center_px=px, in_view=px is not None,
            in_tunnel=any(tb.contains(cx, cy, cz) for tb in self.tunnels),
            pixel_count=pixels, visible_fraction=fraction, unoccluded_pixel_count=unoccluded,
            hidden_by=None if hider is None else self.object_names[hider - 1],
        )

    def _object_boxes(self, camera: SimCamera) -> FloatArray:
        """(n_objects, 6) image box of every object now (SimCamera.image_boxes)."""
        d = self._data
        rot = d.xmat[self._object_body_ids].reshape(-1, 3, 3)
        world = d.xpos[self._object_body_ids][:, None, :] + np.einsum(
            "nij,nkj->nki", rot, self._object_corners)
        return camera.image_boxes(world)

    def _visibility(self, k: int, camera: SimCamera, pixels: int | None, boxes: FloatArray,
                    seg: Int32Image | None) -> tuple[float, int | None, int | None]:
        """(visible fraction, unoccluded pixel count in the image, id of the object
        hiding most of the hidden part or None) of target k; see TargetTruth."""
        x0, y0, x1, y1, _, _ = boxes[k]
        w, h = camera.intrinsics.width, camera.intrinsics.height
        outside = x1 <= 0 or y1 <= 0 or x0 >= w or y0 >= h
        in_front = self._may_hide(k, boxes)
        if not len(in_front):  # nothing can be in front of it
            return 1.0, 0 if outside and pixels is not None else pixels, None
        if pixels is None or seg is None or outside:
            fraction, hider = self._ray_visibility(k, camera)
            return fraction, None if pixels is None else 0, hider
        partly_outside = x0 < 0 or y0 < 0 or x1 > w or y1 > h
        if pixels == 0 and not partly_outside and (x1 - x0) * (y1 - y0) >= 4 * MIN_FRACTION_PIXELS:
            # Wholly inside the image, big enough to show, and not a pixel of it seen
            # (in a tunnel, say): hidden, without a second render to count what is hidden.
            hider = self._ray_visibility(k, camera)[1]
            nearest = int(in_front[np.argmin(boxes[in_front, 4])]) + 1
            return 0.0, None, hider if hider is not None else nearest
        alone = camera.render_alone(k + 1) == k + 1
        unoccluded = int(np.count_nonzero(alone))
        if partly_outside or unoccluded < MIN_FRACTION_PIXELS:
            # The pixels in the image would speak for that part of it alone (its end
            # still under a tunnel's roof, say), or are too few: ask the rays.
            fraction, hider = self._ray_visibility(k, camera)
            return fraction, unoccluded, hider
        in_front = np.bincount(seg[alone], minlength=k + 2)
        in_front[k + 1] = 0
        hider = int(np.argmax(in_front)) if in_front.any() else 0
        return min(pixels / unoccluded, 1.0), unoccluded, hider or None

    @staticmethod
    def _may_hide(k: int, boxes: FloatArray) -> npt.NDArray[np.intp]:
        """Indices of the objects whose image box (unclipped: also outside the image)
        overlaps target k's and reaches nearer the camera than the far side of the
        target: those that may hide some of it."""
        x0, y0, x1, y1, _, far = boxes[k]
        b = boxes
        hit = ((b[:, 0] < x1) & (b[:, 2] > x0) & (b[:, 1] < y1) & (b[:, 3] > y0)
               & (b[:, 4] < far))
        hit[k] = False
        return np.flatnonzero(hit)

    def _ray_visibility(self, k: int, camera: SimCamera) -> tuple[float, int | None]:
        """Share of 9 rays from the camera to points on the top of target k's box that
        no other geom blocks (a ray that misses the target's mesh but meets nothing on
        the way to the point counts as seen), and the id of the object blocking most."""
        d = self._data
        b = self._target_bodies[k]
        corners = self._objects[self._targets[k].name].corners
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        gx, gy = np.meshgrid(_RAY_GRID, _RAY_GRID)
        local = np.stack([mid[0] + 2 * gx.ravel() * half[0], mid[1] + 2 * gy.ravel() * half[1],
                          np.full(gx.size, hi[2])], axis=1)
        points = d.xpos[b] + local @ d.xmat[b].reshape(3, 3).T
        origin = camera.position()
        vec = points - origin
        dist_to = np.linalg.norm(vec, axis=1)
        geomid = np.empty(len(points), dtype=np.int32)
        dist = np.empty(len(points))
        mujoco.mj_multiRay(self._model, d, origin, (vec / dist_to[:, None]).ravel(),
                           VISIBLE_GROUPS, 1, -1, geomid, dist, None, len(points),
                           float(dist_to.max()) + 1.0)
        labels = self.geom_labels[np.maximum(geomid, 0)]
        blocked = (geomid >= 0) & (dist < dist_to - 1e-3) & (labels != k + 1)
        if not blocked.any():
            return 1.0, None
        hider = int(np.bincount(labels[blocked]).argmax())
        return float(1.0 - blocked.mean()), hider or None
