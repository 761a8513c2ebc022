"""Typed, validated configuration of the follower (perception, tracking, servo).

These sections appear inside scenario files (fan_sim) and in hardware configs alike.
Unknown fields are errors, so a typo never silently falls back to a default.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

# The choices of each option, named once: the fields below, the CLI's choices and
# fan_sim's RunOptions all use these (typing.get_args gives the values).
DescriptorName = Literal["color", "dino", "dinov2", "clip"]
DetectorName = Literal["pixel", "mask", "majority", "kmeans"]
SegmenterName = Literal["classical", "sam"]
Dtype = Literal["float32", "float16", "bfloat16"]
RedetectionName = Literal["auto", "tracker", "human"]
ServoKind = Literal["p", "pid"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class QuerySpec(_Strict):
    """One labelled query. Exactly the field that matches `kind` must be given.

    kind = "click": `pixel` (u, v) on the reference frame, or (simulation only) `on`,
      the name of a scene object the simulated user clicks on (its projected centre).
    kind = "box": `box` (x0, y0, x1, y1) on the reference frame, or `on` as above.
    kind = "image": `image`, a path to an example RGB image, and `mask`, a path to a
      binary mask of the object in it (non-zero = object); without a mask the whole
      image is the object.
    kind = "text": `text`, needs a descriptor backend with a text encoder (CLIP).
    """

    label: str = Field(min_length=1)
    kind: Literal["click", "box", "image", "text"]
    pixel: tuple[float, float] | None = None
    box: tuple[float, float, float, float] | None = None
    on: str | None = None
    image: Path | None = None
    mask: Path | None = None
    text: str | None = None

    @model_validator(mode="after")
    def _check_kind_fields(self) -> QuerySpec:
        given = {
            "click": self.pixel is not None or self.on is not None,
            "box": self.box is not None or self.on is not None,
            "image": self.image is not None,
            "text": bool(self.text),
        }
        if not given[self.kind]:
            need = {"click": "'pixel' or 'on'", "box": "'box' or 'on'", "image": "'image'",
                    "text": "'text'"}[self.kind]
            raise ValueError(f"query {self.label!r} of kind {self.kind!r} needs {need}")
        return self


class PerceptionConfig(_Strict):
    descriptor: DescriptorName = Field(
        "color", description="per-pixel descriptor backend (color: weights-free)")
    detector: DetectorName = Field(
        "pixel", description="pixel: DINO-SOLO; mask: Seg masks x mean descriptor; "
        "majority / kmeans: the paper's baselines on Seg masks")
    segmenter: SegmenterName = Field(
        "classical", description="class-agnostic masks for the mask-level detectors and clicks")
    alpha: float = Field(0.6, ge=-1.0, le=1.0, description="cosine threshold")
    target_label: str = Field("target", description="the label of the query to follow")
    queries: tuple[QuerySpec, ...] = Field((), description="[[perception.queries]] entries")
    min_area_px: int = Field(20, ge=1, description="smallest detection kept (pixels)")
    stride: int = Field(4, ge=1, description="descriptor grid stride in pixels (color backend)")
    refine_masks: bool = Field(
        True, description="re-decide the edges of grid-resolution masks on the frame's pixels")
    checkpoint: Path | None = Field(
        None, description="descriptor backend checkpoint (dino, dinov2, clip)")
    segmenter_checkpoint: Path | None = Field(None, description="SAM checkpoint")
    device: str = Field("cpu", description="torch device of the open-set backends")
    dtype: Dtype = Field(
        "float32", description="precision of the open-set backends")
    compile: bool = Field(False, description="torch.compile the open-set backends")

    @model_validator(mode="after")
    def _target_among_queries(self) -> PerceptionConfig:
        labels = [q.label for q in self.queries]
        if self.queries and self.target_label not in labels:
            raise ValueError(
                f"target_label {self.target_label!r} is not among the query labels {labels}"
            )
        # Several queries may share a label (several examples of one object): they are
        # averaged into one query descriptor.
        return self


class TrackingConfig(_Strict):
    redetection: RedetectionName = Field(
        "auto", description="when lost: auto (stored descriptors), tracker (its own gated "
        "search) or human (wait for provide_click / provide_box)")
    tau: int = Field(5, ge=1, description="store the target's descriptor every tau frames")
    memory_size: int = Field(50, ge=1, description="stored descriptors kept (newest)")
    lost_after_frames: int = Field(3, ge=1, description="missed frames before LOST")
    min_confidence: float = Field(
        0.5, ge=0.0, le=1.0,
        description="confidence = cosine to the target x visible fraction of its expected area")
    gate_scale: float = Field(2.0, gt=0.0, description="gate radius in target sizes")
    gate_min_px: float = Field(16.0, ge=0.0, description="gate radius added to the above")
    appearance_rate: float = Field(0.1, ge=0.0, le=1.0, description="appearance model EMA rate")
    max_coast_s: float = Field(
        0.3, ge=0.0, description="motion-model extrapolation when lost: image motion mixes the "
        "target's with the camera's, so beyond a few frames the gate's growth does better")
    search_growth_px_s: float = Field(
        80.0, ge=0.0, description="growth of the re-detection gate while lost (pixels/s)")
    auto_search: Literal["gated", "frame"] = Field(
        "gated", description="auto re-detection: accept candidates only inside the gate "
        "around where the target was lost, widening at search_growth_px_s (a look-alike "
        "elsewhere is not taken while the target is away), or anywhere in the frame (the "
        "paper's)")


class ServoConfig(_Strict):
    kind: ServoKind = Field(
        "p", description="p uses kp alone; pid adds ki and kd (so a file can hold both)")
    kp: float = Field(1.0, ge=0.0, description="1/s: m/s of command per metre of offset")
    ki: float = Field(0.0, ge=0.0, description="1/s^2, pid only")
    kd: float = Field(0.0, ge=0.0, description="s (unitless gain on m/s), pid only")
    integral_limit: float = Field(1.0, ge=0.0, description="m*s, anti-windup clamp")
    filter_cutoff_hz: float = Field(5.0, gt=0.0, description="low-pass on the command")
    max_speed_mps: float = Field(3.0, gt=0.0, description="horizontal speed clamp")
    max_accel_mps2: float = Field(
        6.0, gt=0.0, description="slew limit on the command: bounds the tilt that tips the "
        "rigidly mounted camera away from the target")
    target_height_m: float = Field(0.0, ge=0.0, description="target height above ground")


class FollowerConfig(_Strict):
    perception: PerceptionConfig = PerceptionConfig()
    tracking: TrackingConfig = TrackingConfig()
    servo: ServoConfig = ServoConfig()
