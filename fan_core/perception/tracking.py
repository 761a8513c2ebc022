"""Mask tracking on the descriptor grid, with a motion gate and an honest LOST.

Each frame, grid cells are labelled "target" where the tracker's appearance model (the
mean descriptor of the tracked mask, slowly updated) or its fixed anchor (the query) is
at least `alpha` similar and beats every environment query (ground, tunnel, ...).
Among the connected components, the tracker keeps those that overlap the previous mask
moved by a constant-velocity prediction of the centroid, or else the best one inside a
gate around that prediction.

confidence = (mean cosine to the appearance) x min(1, area / expected area). When the
object slides into a tunnel its visible area shrinks and then vanishes, so confidence
falls below `min_confidence`; after `lost_after_frames` such frames the tracker declares
the target LOST instead of latching onto the tunnel or the ground (those cells match
their own queries, or nothing, never the target's appearance).

Where the target should be comes, when the follower gives one, from its world-frame
estimate projected into this frame (`TargetPrior`: a centre and a covariance in pixels,
and known look-alikes to avoid): components are taken only inside that Mahalanobis gate,
so neither a look-alike crossing nearby nor one waiting at a tunnel's exit takes the
track. Without a prior (perception on its own) the motion model lives in image
coordinates (pixels, pixels/s, timestamps of the frames) and the gate is sized in target
sizes (the square root of its expected area), so it scales with the image and the
altitude; it widens while the target is lost.

A look-alike touching the target is one component with it, centred between the two.
A component much larger than the target (`split_ratio` times its whole area, or its
largest view) that overlaps the prediction is split by the target's last shape placed
near the prediction (split.py); the target's part is what is tracked and reported, and
the motion gate is applied to it, not to the pair.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from fan_core.config import TrackingConfig
from fan_core.perception.descriptors.base import DescriptorMap, F32Array, normalize
from fan_core.perception.detection.base import cell_area_px, close_gaps, grid_components
from fan_core.perception.detection.masks import (
    FrameMask,
    describe_mask,
    frame_mask,
    touches_border,
)
from fan_core.perception.linalg import rows_matmul
from fan_core.perception.prior import TargetPrior
from fan_core.perception.query import QuerySet
from fan_core.perception.split import Template, split_merged
from fan_core.types import BoolArray, FloatArray, ImageU8

_Gate = Callable[[tuple[float, float] | FloatArray], bool]  # is a centroid the target's?


@dataclass(frozen=True)
class TrackerParams:
    """The tracker's settings: the `[tracking]` section as it is (gates, confidence, LOST,
    appearance rate; see fan_core/config.py) and what it takes from perception.

    alpha: cosine threshold of a target cell. min_area_px: the detectors' noise floor.
    refine: sharpen masks on the frame's pixels (detection/masks.py).
    area_rate / velocity_smoothing: EMA rates of the expected area and the image-space
    velocity; partial_s: how long a smaller view of the target counts as partly hidden
    (internals)."""

    tracking: TrackingConfig = TrackingConfig()
    alpha: float = 0.6
    min_area_px: int = 20
    refine: bool = True
    area_rate: float = 0.2
    velocity_smoothing: float = 0.5
    partial_s: float = 0.3
    split_ratio: float = 1.3
    split_search: float = 0.5


@dataclass(frozen=True)
class TrackResult:
    """One frame of tracking: the mask found (None: nothing), its mean cosine to the
    appearance model, the confidence, the predicted centroid, whether the tracker now
    declares the target lost, and how many jumps the motion gate refused."""

    found: FrameMask | None
    score: float
    confidence: float
    predicted: tuple[float, float]
    lost: bool
    rejected: int = 0  # target-like components the motion gate refused (a jump not taken)

    @property
    def mask(self) -> BoolArray | None:
        return self.found.mask if self.found is not None else None

    @property
    def box(self) -> FloatArray | None:
        return self.found.box if self.found is not None else None

    @property
    def centroid(self) -> tuple[float, float] | None:
        return self.found.centroid if self.found is not None else None


@dataclass(frozen=True)
class Parts:
    """A merged mask split (MaskTracker.separate): the target's part and the rest."""

    target: FrameMask
    rest: FrameMask


@dataclass
class _Component:
    index: int  # label in `labels`
    labels: np.ndarray  # (h, w) component image shared by all components of a frame
    background: np.ndarray  # (h, w) cells surely not the target (for refinement), shared
    area_px: float
    centroid: np.ndarray
    score: float

    @property
    def grid_mask(self) -> BoolArray:
        return self.labels == self.index


class MaskTracker:
    """Tracks one object's mask. start() it from a detection, then update() every frame."""

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = params or TrackerParams()
        self._active = False
        self._lost = False
        self.appearance: F32Array | None = None
        self._anchor: F32Array | None = None
        self._grid_mask: BoolArray | None = None
        self._centroid = np.zeros(2)
        self._velocity = np.zeros(2)
        self._image_size = (1, 1)
        self._expected_area = 0.0  # what confidence compares with (grows out of a tunnel)
        self._full_area = 0.0  # the whole target's area: its size, and the visible fraction
        self._t_last = 0.0
        self._t_lost = 0.0
        self._weak_frames = 0
        self._visible = 1.0
        self._px_per_m: float | None = None  # ground scale when the area was learnt
        self._scale: float | None = None  # ground scale the expected area is at
        self._partial: tuple[float, float] | None = None  # since when, at what area
        self._template: Template | None = None  # the target's shape, last confirmed
        self._peak: tuple[float, float | None] = (0.0, None)  # largest whole area, its scale

    # -- state ------------------------------------------------------------------------

    @property
    def active(self) -> bool:
        return self._active

    @property
    def lost(self) -> bool:
        return self._lost

    @property
    def expected_area_px(self) -> float:
        return self._expected_area

    @property
    def velocity_px_s(self) -> tuple[float, float]:
        return float(self._velocity[0]), float(self._velocity[1])

    def start(self, mask: BoolArray, dmap: DescriptorMap, timestamp: float,
              anchor: F32Array | None = None, appearance: F32Array | None = None,
              full_area: float | None = None, px_per_m: float | None = None) -> None:
        """Begin tracking `mask` (H, W).

        anchor: a fixed descriptor of the target (the query): cells like it always count
          as target, and the appearance model only learns observations similar to it.
        appearance: the initial appearance model (default: the mask's mean descriptor;
          give the memory's query when `mask` is a sliver, e.g. at a tunnel exit).
        full_area: the target's whole area (pixels) when `mask` shows only part of it
          (default: the mask's); px_per_m: the ground scale it was measured at.
        """
        if not mask.any():
            raise ValueError("MaskTracker.start: the mask is empty; start from a detection")
        self.appearance = normalize(appearance) if appearance is not None else dmap.pool(mask)
        self._anchor = normalize(anchor) if anchor is not None else self.appearance.copy()
        self._grid_mask = dmap.grid_mask(mask)
        self._image_size = dmap.image_size
        ys, xs = np.nonzero(mask)
        self._centroid = np.array([xs.mean() + 0.5, ys.mean() + 0.5])
        self._velocity = np.zeros(2)
        self._expected_area = float(len(xs))
        self._full_area = float(max(len(xs), full_area or 0.0))
        self._visible = min(1.0, len(xs) / self._full_area)
        self._px_per_m = self._scale = px_per_m
        self._partial = None
        self._template = Template.of(mask)
        self._peak = (self._full_area, px_per_m)
        self._t_last = timestamp
        self._weak_frames = 0
        self._active, self._lost = True, False

    def reset(self) -> None:
        """Forget the target (the next call must be start())."""
        self._active = self._lost = False
        self.appearance = self._anchor = self._grid_mask = None
        self._template = None
        self._weak_frames = 0

    @property
    def size_px(self) -> float:
        """The target's apparent size: the square root of its whole area (pixels)."""
        return float(np.sqrt(max(self._full_area, 1.0)))

    @property
    def full_area_px(self) -> float:
        return self._full_area

    def predict(self, timestamp: float) -> tuple[float, float]:
        """Centroid (u, v) extrapolated at constant image velocity (at most
        image_prediction_s ahead), kept inside the frame: image motion includes the
        camera's own, so a long coast can point far off; a target that left the view
        comes back at its edge."""
        dt = float(np.clip(timestamp - self._t_last, 0.0,
                           self.params.tracking.image_prediction_s))
        c = self._centroid + self._velocity * dt
        big_h, big_w = self._image_size
        return float(np.clip(c[0], 0.0, big_w - 1.0)), float(np.clip(c[1], 0.0, big_h - 1.0))

    def search_gate(self, timestamp: float) -> tuple[tuple[float, float], float]:
        """Without a world prior, where to look for the target while it is lost: the
        image-space prediction and a radius that widens by `search_growth` target sizes
        per second from the moment it was lost."""
        radius = self._gate_radius() + self.params.tracking.search_growth * self.size_px * max(
            timestamp - self._t_lost, 0.0)
        return self.predict(timestamp), float(radius)

    # -- per frame -----------------------------------------------------------------

    def update(self, image: ImageU8, dmap: DescriptorMap, queries: QuerySet | None,
               timestamp: float, prior: TargetPrior | None = None) -> TrackResult:
        """Track into this frame (environment vectors of `queries` compete for cells).

        prior: the follower's prediction of where the target is in this frame; when it has
        a position, it replaces the image-space motion model and its gate."""
        if not self._active:
            raise RuntimeError("MaskTracker.update: not tracking; call start() first")
        self._rescale(prior)
        pred, radius, gate = self._gate(timestamp, prior)
        comps = self._components(dmap, queries, pred, radius)
        chosen, rejected, merged = self._associate(comps, np.array(pred), radius, gate, dmap,
                                                   self._split_floor(prior))
        if not chosen:
            return self._weak(None, 0.0, 0.0, pred, timestamp, rejected)
        grid_mask = np.isin(chosen[0].labels, [c.index for c in chosen])
        score = sum(c.score * c.area_px for c in chosen) / sum(c.area_px for c in chosen)
        fm = frame_mask(grid_mask, dmap, image if self.params.refine else None,
                        chosen[0].background)
        # Cut by the image border, the object is not hidden but partly out of view: its
        # visible area says nothing about occlusion (nor its centroid about its motion).
        at_border = fm.area > 0 and touches_border(fm.box, dmap.image_size)
        part = None if at_border else self.separate(fm, pred, prior)
        if part is not None:
            fm, grid_mask = part.target, dmap.grid_mask(part.target.mask)
        if _jumped(fm, part, merged, at_border, gate, prior):
            return self._weak(None, 0.0, 0.0, pred, timestamp, 1)
        ratio = fm.area / max(self._expected_area, 1.0)
        confidence = float(score * (1.0 if at_border else min(1.0, ratio)))
        if fm.area == 0 or confidence < self.params.tracking.min_confidence:
            return self._weak(fm if fm.area else None, score, confidence, pred, timestamp,
                              rejected)
        self._confirm(fm, grid_mask, dmap, 0.0 if at_border else ratio, timestamp)
        if prior is not None and prior.px_per_m is not None:
            self._px_per_m = prior.px_per_m
        return TrackResult(fm, float(score), confidence, pred, False, rejected)

    @property
    def visible_fraction(self) -> float:
        """Area of the last confirmed mask over the expected area (1: all of it in view)."""
        return self._visible

    def search(self, image: ImageU8, dmap: DescriptorMap, queries: QuerySet | None,
               timestamp: float, prior: TargetPrior | None = None) -> TrackResult:
        """The tracker's own re-detection while lost: the best target-like component inside
        the gate (the prior's, else a circle around the image-space prediction that widens
        with the time since the loss), at least `redetect_min_area` of the target's size."""
        if self.appearance is None:
            raise RuntimeError("MaskTracker.search: never started; call start() first")
        gate: _Gate
        if prior is not None and prior.positioned:
            assert prior.center_px is not None
            pred, radius, gate = prior.center_px, prior.radius_px, prior.accepts
        elif prior is not None:  # no position: the whole frame, but never a look-alike
            pred, radius = self.predict(timestamp), float(max(dmap.image_size))
            gate = _not_avoided(prior)
        else:
            pred, radius = self.search_gate(timestamp)
            gate = _within(pred, radius)
        min_area = max(self.params.min_area_px,
                       self.params.tracking.redetect_min_area * self._expected_area_for(prior))
        comps = [c for c in self._components(dmap, queries, pred, radius)
                 if c.area_px >= min_area]
        gated = [c for c in comps if gate(c.centroid)]
        rejected = int(bool(comps) and not gated)
        if not gated:
            return TrackResult(None, 0.0, 0.0, pred, True, rejected)
        best = max(gated, key=lambda c: c.score)
        fm = frame_mask(best.grid_mask, dmap, image if self.params.refine else None,
                        best.background)
        if fm.area == 0:
            return TrackResult(None, 0.0, 0.0, pred, True, rejected)
        self.start(fm.mask, dmap, timestamp, self._anchor, self.appearance,
                   full_area=self._expected_area_for(prior),
                   px_per_m=prior.px_per_m if prior is not None else self._px_per_m)
        return TrackResult(fm, best.score, best.score, pred, False, rejected)

    def expected_area_for(self, prior: TargetPrior | None) -> float:
        """The target's whole area (pixels) in a frame with this prior's ground scale
        (the altitude may have changed since it was last seen)."""
        return self._expected_area_for(prior)

    def separate(self, fm: FrameMask, pred: tuple[float, float],
                 prior: TargetPrior | None) -> Parts | None:
        """A mask much larger than the target (a look-alike touching it: one component)
        split into the target's part, placed by the target's last shape near `pred`, and
        the rest; None when the mask is not that large or nothing outside that shape is
        look-alike-sized (split.py)."""
        p = self.params
        if self._template is None or fm.area <= self._split_floor(prior):
            return None
        split = split_merged(fm.mask, self._template, pred, p.split_search * self.size_px)
        if split is None:
            return None
        target, rest = describe_mask(split.target), describe_mask(split.rest)
        return Parts(target, rest) if target.area else None

    # -- internals --------------------------------------------------------------------

    def _components(self, dmap: DescriptorMap, queries: QuerySet | None,
                    centre: tuple[float, float], radius: float) -> list[_Component]:
        """Target-like components of the grid within `radius` (pixels, plus the target's
        size and a margin for refinement) of `centre`: the tracker never needs the rest
        of the frame, and the region of interest makes tracking several times cheaper."""
        assert self.appearance is not None and self._anchor is not None
        (h, w), (big_h, big_w) = dmap.grid_size, dmap.image_size
        reach = min(radius, 4.0 * max(big_h, big_w)) + 1.5 * self.size_px
        r0, r1 = _span(centre[1], reach, big_h, h)
        c0, c1 = _span(centre[0], reach, big_w, w)
        if r1 <= r0 or c1 <= c0:
            return []
        feats = dmap.features[r0:r1, c0:c1].reshape(-1, dmap.dim)
        env = queries.environment_vectors if queries is not None else np.zeros((0, dmap.dim))
        vectors = np.vstack([self.appearance[None, :], self._anchor[None, :], env])
        sims = rows_matmul(feats, vectors.astype(np.float32).T)
        s_t = np.maximum(sims[:, 0], sims[:, 1])
        target = s_t >= self.params.alpha
        background = s_t < 0.5 * self.params.alpha
        if sims.shape[1] > 2:
            # Column by column: numpy's max(axis=1) over a few columns is ~20x slower.
            best_env = sims[:, 2].copy()
            for k in range(3, sims.shape[1]):
                np.maximum(best_env, sims[:, k], out=best_env)
            target &= s_t >= best_env
            background |= best_env > s_t
        rh, rw = r1 - r0, c1 - c0
        sub, n, stats = grid_components(close_gaps(target.reshape(rh, rw)), 1)
        if n == 0:
            return []
        flat = sub.ravel()
        sums = np.bincount(flat, weights=s_t, minlength=n + 1)[1:]
        rows, cols = np.divmod(np.arange(rh * rw), rw)
        cu = np.bincount(flat, weights=(cols + c0 + 0.5) * big_w / w, minlength=n + 1)[1:]
        cv = np.bincount(flat, weights=(rows + r0 + 0.5) * big_h / h, minlength=n + 1)[1:]
        areas = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
        comp = np.zeros((h, w), dtype=np.int64)
        comp[r0:r1, c0:c1] = sub
        bg = np.zeros((h, w), dtype=bool)
        bg[r0:r1, c0:c1] = background.reshape(rh, rw)
        cell = cell_area_px(dmap)
        return [_Component(k + 1, comp, bg, areas[k] * cell,
                           np.array([cu[k] / areas[k], cv[k] / areas[k]]), sums[k] / areas[k])
                for k in range(n)]

    def _gate_radius(self) -> float:
        return float(self.params.tracking.gate_scale * self.size_px)

    def _gate(self, timestamp: float, prior: TargetPrior | None
              ) -> tuple[tuple[float, float], float, _Gate]:
        """Predicted centroid, the radius to look within, and the gate's test."""
        if prior is not None and prior.positioned:
            assert prior.center_px is not None
            return prior.center_px, prior.radius_px, prior.accepts
        pred, radius = self.predict(timestamp), self._gate_radius()
        if prior is not None:
            inside = _within(pred, radius)
            return pred, radius, lambda c: inside(c) and not prior.avoided(c)
        return pred, radius, _within(pred, radius)

    def _rescale(self, prior: TargetPrior | None) -> None:
        """Carry the area that confidence compares with over to this frame's ground scale
        (the prior's `px_per_m` where the target is predicted). A rigid camera tilting
        with the vehicle sweeps the target across the image, and a pinhole stretches what
        it sees off its axis: measured, a car 0.4 m from under a 30 degree tilted camera,
        at the image's edge, showed 470 pixels and 230 at the centre 0.5 s later (the
        scale 71 -> 49 px/m); compared with the area learnt at the edge, its confidence
        fell below `min_confidence` and it was lost in plain view.

        The whole area behind the visible fraction is not carried over: the occlusion
        logic downstream (the follower's `min_visible_fraction`, the cover's ground) was
        measured with it as learnt, and carried over, a car sliding under a bridge towards
        the image's centre looked whole for longer, its lagging centroid was taken for a
        complete view and the bridge for ground (under paper_dino: never found again)."""
        if prior is None or prior.px_per_m is None:
            return
        if self._scale is not None and self._scale > 0.0:
            self._expected_area *= (prior.px_per_m / self._scale) ** 2
        self._scale = prior.px_per_m

    def _expected_area_for(self, prior: TargetPrior | None) -> float:
        if prior is None or prior.px_per_m is None or self._px_per_m is None:
            return self._full_area
        return self._full_area * (prior.px_per_m / self._px_per_m) ** 2

    def _split_floor(self, prior: TargetPrior | None) -> float:
        """The area above which a mask is the target merged with something: split_ratio
        times the target's whole area, or its largest whole view (a target half hidden for
        a while has learnt the half as its size; coming out, it grows back, not merges)."""
        scale = prior.px_per_m if prior is not None else None
        return self.params.split_ratio * max(self._expected_area_for(prior),
                                             self._peak_at(scale), 1.0)

    def _peak_at(self, px_per_m: float | None) -> float:
        area, scale = self._peak
        return area if px_per_m is None or scale is None else area * (px_per_m / scale) ** 2

    def _associate(self, comps: list[_Component], pred: np.ndarray, radius: float,
                   gate: _Gate, dmap: DescriptorMap, merged_area: float
                   ) -> tuple[list[_Component], int, bool]:
        """Components overlapping the previous mask moved to the prediction (one cell of
        slack), else the best gated one by score, size and distance. Also counts a jump
        the gate refused: nothing inside it, a target-sized component outside. The flag:
        a component much larger than the target, overlapping the prediction but centred
        outside the gate, was taken - a look-alike merged with the target, to be split
        (its centroid lies between them)."""
        if not comps:
            return [], 0, False
        assert self._grid_mask is not None
        moved = _shift(self._grid_mask, pred - self._centroid, dmap)
        moved = cv2.dilate(moved.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        hit = set(np.unique(comps[0].labels[moved]).tolist())
        gated = [c for c in comps if gate(c.centroid)]
        overlapping = [c for c in gated if c.index in hit]
        if overlapping:
            return overlapping, 0, False
        oversize = [c for c in comps if c.index in hit and c.area_px > merged_area]
        if oversize and self._template is not None:
            return oversize, 0, True
        expected = max(self._expected_area, 1.0)
        if not gated:
            big = [c for c in comps if c.area_px >= 0.5 * expected]
            return [], int(bool(big)), False

        def merit(c: _Component) -> float:
            d = np.linalg.norm(c.centroid - pred) / max(radius, 1.0)
            return c.score * min(1.0, c.area_px / expected) * float(np.exp(-d * d))

        return [max(gated, key=merit)], 0, False

    def _confirm(self, fm: FrameMask, grid_mask: BoolArray, dmap: DescriptorMap,
                 ratio: float, timestamp: float) -> None:
        p = self.params
        centroid = np.array(fm.centroid)
        dt = timestamp - self._t_last
        if ratio >= 0.95 and dt > 0:  # a partly hidden object's centroid is not its motion
            v = (centroid - self._centroid) / dt
            self._velocity = p.velocity_smoothing * self._velocity + (1 - p.velocity_smoothing) * v
        if 1.0 <= ratio <= 1.25:
            self._expected_area = float(fm.area)
        elif ratio >= 0.7:
            # Below 0.7 it is occlusion (or the border), not a change of size; far above 1
            # it may be a look-alike touching the target: learn either slowly.
            self._expected_area += p.area_rate * (min(fm.area, 1.5 * self._expected_area)
                                                  - self._expected_area)
        if ratio > 0.0:  # not cut by the border: the whole target's area may be learnt
            self._learn_full_area(float(fm.area), timestamp, max(dt, 0.0))
            if self._full_area > self._peak_at(self._px_per_m):
                self._peak = (self._full_area, self._px_per_m)
        self._visible = min(1.0, fm.area / max(self._full_area, 1.0))
        observed = dmap.pool(grid_mask)
        assert self.appearance is not None and self._anchor is not None
        rate = p.tracking.appearance_rate
        if float(observed @ self._anchor) >= p.alpha:
            self.appearance = normalize((1 - rate) * self.appearance + rate * observed)
        self._grid_mask = grid_mask
        self._template = Template.of(fm.mask, fm.box)
        self._centroid = centroid
        self._t_last = timestamp
        self._weak_frames = 0

    def _learn_full_area(self, area: float, timestamp: float, dt: float) -> None:
        """The whole target's area follows a larger area at once (up to 1.25x a frame: more
        is a look-alike touching it, learnt at area_rate) and decays towards a smaller one
        with the time constant partial_s; a smaller view that has stopped shrinking for
        partial_s is the target's size now. An occlusion (the view shrinking as the target
        slides under something) thus shows as a visible fraction below 1, while a change
        of perspective (tilted, the camera sees a car's sides) is learnt."""
        p = self.params
        full = max(self._full_area, 1.0)
        if area >= full:
            self._full_area = area if area <= 1.25 * full else \
                full + p.area_rate * (min(area, 1.5 * full) - full)
            self._partial = None
            return
        if area >= 0.9 * full:
            self._partial = None
        elif self._partial is None or area < 0.9 * self._partial[1]:
            self._partial = (timestamp, area)  # (still) shrinking: restart the clock
        if self._partial is not None and timestamp - self._partial[0] > p.partial_s:
            self._full_area, self._partial = area, None
            return
        self._full_area = full + (1.0 - float(np.exp(-dt / p.partial_s))) * (area - full)

    def _weak(self, fm: FrameMask | None, score: float, confidence: float,
              pred: tuple[float, float], timestamp: float, rejected: int = 0) -> TrackResult:
        """A frame without a confident match: count it; declare lost after enough of them."""
        self._weak_frames += 1
        if self._weak_frames >= self.params.tracking.lost_after_frames and not self._lost:
            self._lost = True
            self._t_lost = timestamp
        return TrackResult(fm, float(score), float(confidence), pred, self._lost, rejected)


def _jumped(fm: FrameMask, part: Parts | None, merged: bool, at_border: bool, gate: _Gate,
            prior: TargetPrior | None) -> bool:
    """Is what would be reported outside the motion gate? A merged component taken only to
    be split is a jump unless split with its target part inside the gate. Otherwise the
    gate passed the grid component, not what refinement kept of it: of a component
    bridging the target and a look-alike, the refined mask keeps the parts touching its
    eroded core, which can be the look-alike's alone."""
    if merged:
        return part is None or not _split_gated(part, gate, prior)
    return part is None and not at_border and fm.area > 0 and not gate(fm.centroid)


def _split_gated(part: Parts, gate: _Gate, prior: TargetPrior | None) -> bool:
    """Is a split's target part the target's (TargetPrior.accepts_split with a prior)?"""
    if prior is not None and prior.positioned:
        return prior.accepts_split(part.target.centroid, part.rest.centroid)
    return gate(part.target.centroid)


def _within(centre: tuple[float, float], radius: float) -> _Gate:
    c = np.asarray(centre, dtype=float)
    return lambda p: bool(np.linalg.norm(np.asarray(p) - c) <= radius)


def _not_avoided(prior: TargetPrior) -> _Gate:
    return lambda p: not prior.avoided(p)


def _shift(grid_mask: BoolArray, delta_px: np.ndarray, dmap: DescriptorMap) -> BoolArray:
    """A grid mask moved by delta_px (image pixels), rounded to whole cells."""
    (h, w), (big_h, big_w) = dmap.grid_size, dmap.image_size
    dc, dr = int(round(delta_px[0] * w / big_w)), int(round(delta_px[1] * h / big_h))
    if dc == 0 and dr == 0:
        return grid_mask
    out = np.zeros_like(grid_mask)
    if abs(dr) >= h or abs(dc) >= w:
        return out
    src = grid_mask[max(-dr, 0): h - max(dr, 0), max(-dc, 0): w - max(dc, 0)]
    out[max(dr, 0): max(dr, 0) + src.shape[0], max(dc, 0): max(dc, 0) + src.shape[1]] = src
    return out


def _span(centre_px: float, reach_px: float, size_px: int, cells: int) -> tuple[int, int]:
    """Grid cells [lo, hi) covering centre +- reach (pixels), with two cells of margin."""
    scale = cells / size_px
    lo = int(np.floor((centre_px - reach_px) * scale)) - 2
    hi = int(np.ceil((centre_px + reach_px) * scale)) + 2
    return max(lo, 0), min(hi, cells)

