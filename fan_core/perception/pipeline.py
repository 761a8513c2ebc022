"""The perception state machine: detect -> track -> lost -> re-detect, one frame at a time.

    DETECTING --target found--> TRACKING --tracker declares lost--> LOST
    LOST --next frame--> REDETECTING (auto: whole-frame detection with the memory's query;
                                      tracker: the tracker's own widening gated search)
    LOST (human: waits) --provide_click / provide_box--> TRACKING
    REDETECTING --found--> TRACKING

A click or box given with provide_click / provide_box is used at the next frame in any
state (it also gives the first target when no queries were encoded). Time comes from the
frames' timestamps only.

`process(frame, prior)`: the follower passes where its world-frame estimate expects the
target (fan_core.perception.prior.TargetPrior). Tracking and re-detection then accept
only candidates inside that motion gate and never one on a known look-alike; every
`lookalike_check_s` while tracking, the detector also looks over the whole frame and
reports the objects like the target that are not it (`PerceptionOutput.lookalikes`),
which is how the follower learns where the look-alikes are.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import Enum

import cv2
import numpy as np

from fan_core.config import TrackingConfig
from fan_core.perception.descriptors.base import DescriptorBackend, DescriptorMap
from fan_core.perception.detection.base import Detector, grid_components, similarity
from fan_core.perception.detection.masks import FrameMask, describe_mask, frame_mask
from fan_core.perception.prior import Lookalike, TargetPrior
from fan_core.perception.query import (
    QuerySet,
    box_to_mask,
    check_prompt,
    click_descriptor,
    prompt_mask,
)
from fan_core.perception.redetection import DescriptorMemory
from fan_core.perception.segmentation.base import Segmenter
from fan_core.perception.tracking import MaskTracker, Parts, TrackerParams
from fan_core.types import BoolArray, Detections, FloatArray, Frame, ImageU8

# A look-alike split off the target's detection is at most this many times the target's
# expected area: a twin is about its size.
_TWIN_MAX_AREA = 2.0


class PerceptionState(str, Enum):
    DETECTING = "detecting"
    TRACKING = "tracking"
    LOST = "lost"
    REDETECTING = "redetecting"


@dataclass
class PerceptionOutput:
    """One frame of perception. `target` holds 0 or 1 entries (mask, box, score =
    confidence, extras["cosine"]); `candidates` what the detector found when it ran
    (else the target); `descriptors` the frame's DescriptorMap, for logging.

    centroid: the target mask's centroid (u, v), computed once, here. visible_fraction:
    its area over the whole target's (below 1: partly hidden, so the centroid is off the
    target's centre). size_px: the whole target's apparent size (sqrt of its area).
    rejected: candidates like the target that the motion gate or a known look-alike
    refused this frame (a jump not taken). lookalikes: objects like the target seen this
    frame that are not it. detector_ran: the detector ran on this frame (a detection, a
    re-detection or a look-alike check), not the tracker alone: the slow stage of the
    paper's pipelines (SAM with the mask detectors), which the simulator's staged latency
    charges (fan_sim.realism.latency)."""

    timestamp: float
    frame_index: int
    state: PerceptionState
    target: Detections
    candidates: Detections
    confidence: float
    descriptors: DescriptorMap
    predicted_centroid: tuple[float, float] | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    centroid: tuple[float, float] | None = None
    visible_fraction: float = 1.0
    size_px: float = 0.0
    rejected: int = 0
    lookalikes: tuple[Lookalike, ...] = ()
    detector_ran: bool = False


@dataclass(frozen=True)
class _Prompt:
    point: tuple[float, float] | None = None
    box: FloatArray | None = None


@dataclass
class _Previous:
    image: ImageU8
    dmap: DescriptorMap
    timestamp: float | None  # None: unknown (a seed without a time)


class TargetPipeline:
    """Descriptors -> detection -> tracking -> re-detection for one target.

    queries: the encoded QuerySet (target + environment), or None to wait for a human
      click / box (provide_click / provide_box) that names the target.
    tracking: TrackingConfig (re-detection level, tau, memory size, tracker gates).
    segmenter: turns human clicks / boxes into masks (else a descriptor "magic wand").
    """

    def __init__(
        self,
        backend: DescriptorBackend,
        detector: Detector,
        queries: QuerySet | None,
        tracking: TrackingConfig | None = None,
        *,
        alpha: float = 0.6,
        min_area_px: int = 20,
        segmenter: Segmenter | None = None,
        refine_masks: bool = True,
        target_label: str = "target",
    ) -> None:
        self.backend = backend
        self.detector = detector
        self.queries = queries
        self.tracking = tracking or TrackingConfig()
        self.alpha = alpha
        self.min_area_px = min_area_px
        self.segmenter = segmenter
        self.refine_masks = refine_masks
        self.target_label = queries.target_label if queries is not None else target_label
        self.tracker = MaskTracker(TrackerParams(self.tracking, alpha=alpha,
                                                 min_area_px=min_area_px, refine=refine_masks))
        self.memory = DescriptorMemory(self.tracking.tau, self.tracking.memory_size)
        self.state = PerceptionState.DETECTING
        self._prompt: _Prompt | None = None
        self._previous: _Previous | None = None
        self.last: PerceptionOutput | None = None  # the last frame's output
        self._last_lookalike_check: float | None = None

    # -- human in the loop ----------------------------------------------------------

    def provide_click(self, u: float, v: float) -> None:
        """The target is under pixel (u, v) of the last frame shown; used at the next frame."""
        self._prompt = _Prompt(point=(float(u), float(v)))

    def provide_box(self, box: FloatArray | tuple[float, float, float, float]) -> None:
        """The target is inside box (x0, y0, x1, y1) of the last frame; used at the next frame."""
        b = np.asarray(box, dtype=float)
        if b.shape != (4,) or not (b[2] > b[0] and b[3] > b[1]):
            raise ValueError(f"provide_box: expected (x0, y0, x1, y1) with x1 > x0, y1 > y0; "
                             f"got {box}")
        self._prompt = _Prompt(box=b)

    def seed(self, image: ImageU8, point: tuple[float, float] | None = None,
             box: FloatArray | tuple[float, float, float, float] | None = None,
             timestamp: float | None = None) -> None:
        """Start from a click or box on `image` (the reference frame the queries were made
        on): the next process() tracks that very object instead of detecting the best
        match anew, which could be a look-alike elsewhere in view."""
        if (point is None) == (box is None):
            raise ValueError("seed: give exactly one of point (u, v) or box (x0, y0, x1, y1)")
        if box is not None:
            self.provide_box(box)
        else:
            assert point is not None
            self.provide_click(*point)
        self._previous = _Previous(image, self.backend.describe(image), timestamp)

    @property
    def waiting_for_human(self) -> bool:
        """True while only a click or box can bring the target back."""
        return self._prompt is None and (
            self.queries is None or (self.state is PerceptionState.LOST
                                     and self.tracking.redetection == "human"))

    def reset(self) -> None:
        """Forget the target and the memory; detect again from the queries."""
        self.tracker.reset()
        self.memory.clear()
        self.state = PerceptionState.DETECTING
        self._prompt = None
        self._previous = None
        self._last_lookalike_check = None

    # -- per frame -------------------------------------------------------------------

    def process(self, frame: Frame, prior: TargetPrior | None = None) -> PerceptionOutput:
        """One frame. prior: where the follower expects the target (None: perception on
        its own, with the tracker's image-space motion model)."""
        image, t = frame.image, frame.timestamp
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        dmap = self.backend.describe(image)
        timings["descriptors"] = _ms(t0)
        big_h, big_w = image.shape[:2]
        names = self.queries.labels if self.queries is not None else (self.target_label,)
        empty = Detections.empty(big_h, big_w, names)
        out = PerceptionOutput(t, frame.index, self.state, empty, empty, 0.0, dmap,
                               timings_ms=timings)
        if self._prompt is not None:
            self._apply_prompt(image, dmap, t)
        if self.state is PerceptionState.TRACKING:
            self._track(image, dmap, t, out, prior)
        elif self.state is PerceptionState.DETECTING:
            self._detect(image, dmap, t, out, self.queries, prior=prior)
        else:
            self._redetect(image, dmap, t, out, prior)
        self._previous = _Previous(image, dmap, t)
        out.state = self.state
        self.last = out
        return out

    def drop(self) -> None:
        """The follower refuses the tracked object (its motion contradicts the target's):
        search again from the next frame, keeping the memory and the appearance."""
        if self.state is PerceptionState.TRACKING and self.tracker.active:
            self.state = PerceptionState.LOST

    def _detect(self, image: ImageU8, dmap: DescriptorMap, t: float, out: PerceptionOutput,
                queries: QuerySet | None, redetecting: bool = False,
                prior: TargetPrior | None = None) -> None:
        if queries is None:
            return
        t0 = time.perf_counter()
        det = self.detector.detect(image, dmap, queries)
        out.timings_ms["detection"] = _ms(t0)
        out.detector_ran = True
        out.candidates = det
        det = det[det.labels == queries.target_index] if len(det) else det
        det = det[det.areas >= self._min_area(redetecting, prior)] if len(det) else det
        if len(det) == 0:
            return
        described = [describe_mask(m) for m in det.masks]
        centroids = [d.centroid for d in described]
        keep = list(range(len(det)))
        if redetecting and self.tracking.auto_search == "gated":
            keep = self._gated(keep, centroids, t, prior)
        elif prior is not None:
            keep = [i for i in keep
                    if not prior.avoided(centroids[i]) and prior.admitted(centroids[i])]
        parts = self._split_refused(described, keep, t, prior) if redetecting else {}
        keep = sorted(keep + list(parts))
        refused = [i for i in range(len(det)) if i not in keep]
        out.lookalikes = tuple(Lookalike(centroids[i], float(det.areas[i])) for i in refused) \
            + tuple(Lookalike(p.rest.centroid, float(p.rest.area)) for p in parts.values()
                    if p.rest.area >= self._min_area(True, prior))
        # A jump refused: the best-looking candidate was not the target's motion.
        out.rejected = int(bool(refused) and refused[0] == 0)
        if not keep:
            return
        k = keep[0] if redetecting else _most_alike(det, keep, dmap, queries)
        mask, box, score = det.masks[k], det.boxes[k], float(det.scores[k])
        if k in parts:
            target = parts[k].target
            mask, box, centroids[k] = target.mask, target.box, target.centroid
        # A re-detected target is often a sliver (coming out of a tunnel): its appearance
        # is the memory's clean mean, not the sliver's edge-mixed descriptor.
        appearance = queries.target_vector if redetecting else None
        full = self.tracker.expected_area_for(prior) if redetecting else None
        self.tracker.start(mask, dmap, t, anchor=self._anchor(), appearance=appearance,
                           full_area=full, px_per_m=prior.px_per_m if prior else None)
        self.memory.observe(dmap, mask)
        self.state = PerceptionState.TRACKING
        self._last_lookalike_check = t
        self._set_target(out, mask, box, score, score, centroids[k])

    def _min_area(self, redetecting: bool, prior: TargetPrior | None) -> float:
        """The detectors' floor; re-detecting, also a fraction of the target's size."""
        if not redetecting or self.tracker.full_area_px <= 0:
            return float(self.min_area_px)
        return max(float(self.min_area_px),
                   self.tracking.redetect_min_area * self.tracker.expected_area_for(prior))

    def _split_refused(self, described: list[FrameMask], keep: list[int], t: float,
                       prior: TargetPrior | None) -> dict[int, Parts]:
        """Refused candidates that are a look-alike merged with the target (much larger
        than it; their centroid lies between the two): split by the target's last shape
        near the prediction, those whose target part is inside the motion gate."""
        if not self.tracker.full_area_px or (prior is not None and not prior.positioned):
            return {}
        pred = prior.center_px if prior is not None else self.tracker.predict(t)
        assert pred is not None
        parts: dict[int, Parts] = {}
        for i, fm in enumerate(described):
            if i in keep:
                continue
            split = self.tracker.separate(fm, pred, prior)
            if split is None:
                continue
            if prior is not None:
                inside = prior.accepts_split(split.target.centroid, split.rest.centroid)
            else:
                inside = bool(self._gated([0], [split.target.centroid], t, None))
            if inside:
                parts[i] = split
        return parts

    def _gated(self, keep: list[int], centroids: list[tuple[float, float]], t: float,
               prior: TargetPrior | None) -> list[int]:
        """The candidates inside the motion gate: the prior's, else the tracker's own."""
        if prior is not None:
            return [i for i in keep if prior.accepts(centroids[i])]
        (pu, pv), radius = self.tracker.search_gate(t)
        return [i for i in keep if np.hypot(centroids[i][0] - pu, centroids[i][1] - pv) <= radius]

    def _track(self, image: ImageU8, dmap: DescriptorMap, t: float, out: PerceptionOutput,
               prior: TargetPrior | None) -> None:
        t0 = time.perf_counter()
        res = self.tracker.update(image, dmap, self.queries, t, prior)
        out.timings_ms["tracking"] = _ms(t0)
        out.predicted_centroid = res.predicted
        out.rejected = res.rejected
        if res.lost:
            self.state = PerceptionState.LOST
            return
        if res.found is None:
            return
        if res.confidence >= self.tracking.min_confidence:
            self.memory.observe(dmap, res.found.mask)
        self._set_target(out, res.found.mask, res.found.box, res.confidence, res.score,
                         res.found.centroid)
        out.candidates = out.target
        self._look_for_lookalikes(image, dmap, t, out)

    def _look_for_lookalikes(self, image: ImageU8, dmap: DescriptorMap, t: float,
                             out: PerceptionOutput) -> None:
        """Every lookalike_check_s, the objects like the target elsewhere in the frame."""
        period = self.tracking.lookalike_check_s
        if period <= 0 or self.queries is None or not len(out.target):
            return
        if self._last_lookalike_check is not None and t - self._last_lookalike_check < period:
            return
        self._last_lookalike_check = t
        t0 = time.perf_counter()
        det = self.detector.detect(image, dmap, self.queries)
        out.timings_ms["lookalikes"] = _ms(t0)
        out.detector_ran = True
        det = det[det.labels == self.queries.target_index] if len(det) else det
        min_area = max(float(self.min_area_px),
                       self.tracking.redetect_min_area * self.tracker.full_area_px)
        target = out.target.masks[0]
        tracked = float(target.sum())
        full = self.tracker.full_area_px
        # The target's part the tracked mask misses (of the area it is expected to have).
        missing = max(full - tracked, 0.0)
        found = []
        for mask, area in zip(det.masks, det.areas, strict=True):
            if area < min_area:
                continue
            inter = float((mask & target).sum())
            if inter > 0.2 * area or inter > 0.5 * tracked:
                # The target's own detection (one holding most of the tracked mask), or the
                # target and a look-alike touching it (one mask): what lies off the
                # target's grown mask, beyond its own missing part, is the look-alike if
                # it is about the target's size. Much more is the target's own larger mask:
                # at dusk the lit half of a car was tracked, the whole car detected.
                rest = _largest(mask & ~_grown(target, out.size_px))
                beyond = rest.area - missing
                if max(min_area, 0.5 * full) <= beyond <= _TWIN_MAX_AREA * full:
                    found.append(Lookalike(rest.centroid, float(rest.area)))
                continue
            found.append(Lookalike(describe_mask(mask).centroid, float(area)))
        out.lookalikes = tuple(found)

    def _redetect(self, image: ImageU8, dmap: DescriptorMap, t: float, out: PerceptionOutput,
                  prior: TargetPrior | None) -> None:
        level = self.tracking.redetection
        if level == "human":
            out.predicted_centroid = self.tracker.predict(t)
            return
        self.state = PerceptionState.REDETECTING
        if level == "tracker":
            t0 = time.perf_counter()
            res = self.tracker.search(image, dmap, self.queries, t, prior)
            out.timings_ms["tracking"] = _ms(t0)
            out.predicted_centroid = res.predicted
            out.rejected = res.rejected
            if res.found is not None:
                self.memory.observe(dmap, res.found.mask)
                self.state = PerceptionState.TRACKING
                self._last_lookalike_check = t
                self._set_target(out, res.found.mask, res.found.box, res.confidence,
                                 res.score, res.found.centroid)
                out.candidates = out.target
            return
        out.predicted_centroid = (prior.center_px if prior is not None and prior.positioned
                                  else self.tracker.predict(t))
        self._detect(image, dmap, t, out, self._memory_queries(), redetecting=True,
                     prior=prior)

    def _memory_queries(self) -> QuerySet | None:
        """The queries with the target's vector replaced by the memory's mean descriptor."""
        if len(self.memory) == 0:
            return self.queries
        if self.queries is None:
            return QuerySet.single(self.memory.query(), self.target_label)
        return self.queries.replace(self.target_label, self.memory.query())

    def _anchor(self) -> np.ndarray | None:
        if self.queries is not None:
            return self.queries.target_vector
        return self.memory.query() if len(self.memory) else None

    def _set_target(self, out: PerceptionOutput, mask: BoolArray, box: FloatArray,
                    confidence: float, cosine: float, centroid: tuple[float, float]) -> None:
        names = self.queries.labels if self.queries is not None else (self.target_label,)
        label = names.index(self.target_label)
        det = Detections(mask[None], np.asarray(box, dtype=float)[None], np.array([confidence]),
                         np.array([label], dtype=np.int64), names)
        det.extras["cosine"] = np.array([cosine])
        out.target = det
        out.confidence = float(confidence)
        out.centroid = centroid
        out.visible_fraction = self.tracker.visible_fraction
        out.size_px = self.tracker.size_px

    # -- prompts -----------------------------------------------------------------------

    def _apply_prompt(self, image: ImageU8, dmap: DescriptorMap, t: float) -> None:
        """Start tracking from the pending click / box, resolved on the frame it was made
        on (the previous one) when there is one."""
        prompt, self._prompt = self._prompt, None
        assert prompt is not None
        src = self._previous or _Previous(image, dmap, t)
        mask = self._prompt_mask(src.image, src.dmap, prompt)
        if not mask.any():
            return
        vector = src.dmap.pool(mask)
        # The person says what the target is: that replaces the target's query.
        if self.queries is None:
            self.queries = QuerySet.single(vector, self.target_label)
        else:
            self.queries = self.queries.replace(self.target_label, vector)
        self.tracker.start(mask, src.dmap, t if src.timestamp is None else src.timestamp,
                           anchor=vector)
        self.memory.add(vector)
        self.state = PerceptionState.TRACKING

    def _prompt_mask(self, image: ImageU8, dmap: DescriptorMap, prompt: _Prompt) -> BoolArray:
        """The click's / box's object: the segmenter's mask (query.prompt_mask, as for the
        queries), else the descriptor wand."""
        check_prompt("provide_click", image.shape[:2], point=prompt.point)
        if self.segmenter is not None:
            mask = prompt_mask(self.segmenter, image, point=prompt.point, box=prompt.box)
            if mask is not None:
                return mask
        return self._wand(image, dmap, prompt)

    def _wand(self, image: ImageU8, dmap: DescriptorMap, prompt: _Prompt) -> BoolArray:
        """Without a segmenter: the cells like the clicked one (cos >= alpha) that connect to
        it (inside the box, for a box), upsampled and refined."""
        big_h, big_w = image.shape[:2]
        if prompt.point is not None:
            u, v = prompt.point
        else:
            assert prompt.box is not None
            u, v = (prompt.box[0] + prompt.box[2]) / 2, (prompt.box[1] + prompt.box[3]) / 2
        h, w = dmap.grid_size
        similar = (similarity(dmap, click_descriptor(dmap, u, v)[None])[:, 0]
                   >= self.alpha).reshape(h, w)
        if prompt.box is not None:
            similar &= dmap.grid_mask(box_to_mask(prompt.box, big_h, big_w))
        comp, n, _ = grid_components(similar, 1)
        row, col = dmap.grid_index(u, v)
        if n == 0 or comp[row, col] == 0:
            if prompt.box is not None:
                return box_to_mask(prompt.box, big_h, big_w)
            grid = np.zeros((h, w), dtype=bool)
            grid[row, col] = True
        else:
            grid = comp == comp[row, col]
        return frame_mask(grid, dmap, image if self.refine_masks else None).mask


def _most_alike(det: Detections, keep: list[int], dmap: DescriptorMap,
                queries: QuerySet) -> int:
    """The first detection of a target named by its appearance alone (an example image,
    a text): the candidate whose mask, pooled, is most like the query. The detector ranks
    by the mean cosine of its cells, which favours a plain patch of the target's main
    colour (a red box) over the target itself, whose wheels and windows the pooled
    descriptor counts as the example's did."""
    if len(keep) == 1:
        return keep[0]
    query = queries.vectors[queries.target_index]
    return max(keep, key=lambda i: float(dmap.pool(det.masks[i]) @ query))


def _grown(mask: BoolArray, size_px: float) -> BoolArray:
    """`mask` grown by a tenth of the target's size (at least 2 pixels): its edge pixels
    that a detection's refinement drew differently are not a look-alike."""
    r = max(2, int(round(0.1 * size_px)))
    return cv2.dilate(mask.view(np.uint8), cv2.getStructuringElement(
        cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))).astype(bool)


def _largest(mask: BoolArray) -> FrameMask:
    """The largest connected part of a mask: scattered bits are not one object."""
    n, comp, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
    if n <= 2:
        return describe_mask(mask)
    return describe_mask(comp == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])))


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3
