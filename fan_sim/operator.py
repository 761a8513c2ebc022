"""The user, simulated: clicks on the objects that queries name (`on = "<object>"`) in
the reference frame, and clicks on the target when the pipeline waits for a human
(tracking level "human"). On hardware a person does both; fan_core only sees clicks.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from fan_core.config import QuerySpec
from fan_core.follower import FollowerStep
from fan_core.mission import MissionError, MissionObserver
from fan_core.perception.pipeline import TargetPipeline
from fan_core.types import Frame
from fan_sim.frame_source import SimFrameSource
from fan_sim.world import TargetTruth, World


class ObjectNotInView(MissionError):
    """A query names an object that the reference frame does not show."""


def resolve_object_queries(world: World, queries: Sequence[QuerySpec], reference: Frame
                           ) -> tuple[QuerySpec, ...]:
    """The simulated user clicks on (or boxes) the objects that queries name with `on`,
    in the reference frame (the world is at its time)."""
    resolved = []
    for q in queries:
        if q.on is None:
            resolved.append(q)
            continue
        where: dict[str, Any] | None
        if q.kind == "box":
            box = world.project_box(q.on)
            where = {"box": tuple(float(x) for x in box)} if box is not None else None
        else:
            uv = world.project(q.on)
            where = {"pixel": (float(uv[0]), float(uv[1]))} if uv is not None else None
        if where is None:
            raise ObjectNotInView(
                f"query {q.label!r}: {q.on!r} is not in the camera's view at the reference "
                f"frame (t = {reference.timestamp:.2f} s); move the vehicle's start or the "
                f"object, or give the query as a pixel")
        resolved.append(q.model_copy(update={"on": None, **where}))
    return tuple(resolved)


class SimulatedOperator(MissionObserver):
    """The human in the loop: when the pipeline waits for a click (tracking level
    "human"), click on the target's centre once it has been in plain view for
    `reaction_s` of simulated time."""

    def __init__(self, source: SimFrameSource, target_name: str, reaction_s: float = 0.5,
                 min_pixels: int = 30) -> None:
        self.source = source
        self.target_name = target_name
        self.reaction_s = reaction_s
        self.min_pixels = min_pixels
        self.clicks = 0
        self._pipeline: TargetPipeline | None = None
        self._visible_since: float | None = None

    def on_reference(self, frame: Frame, perception: TargetPipeline) -> None:
        self._pipeline = perception

    def on_step(self, frame: Frame, step: FollowerStep) -> None:
        if self._pipeline is not None and self.source.last is not None:
            self.observe(self._pipeline, self.source.last.truth_of(self.target_name),
                         frame.timestamp)

    def observe(self, pipeline: TargetPipeline, truth: TargetTruth, t: float) -> None:
        visible = (truth.center_px is not None and not truth.occluded
                   and (truth.pixel_count or 0) >= self.min_pixels)
        if not (pipeline.waiting_for_human and visible):
            self._visible_since = None
            return
        if self._visible_since is None:
            self._visible_since = t
        if t - self._visible_since >= self.reaction_s and truth.center_px is not None:
            u, v = truth.center_px
            pipeline.provide_click(u, v)
            self.clicks += 1
            self._visible_since = None
