"""Build the perception pieces named in a PerceptionConfig.

The open-set backends (DINO, CLIP, SAM, the voting detectors) are imported only when
selected, so the default weights-free pipeline never imports torch or transformers.
A class that defines `from_config(cfg)` (detectors: `from_config(cfg, segmenter)`) is
built by it; otherwise the config's fields are mapped onto its constructor here.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fan_core.config import FollowerConfig, PerceptionConfig, QuerySpec, TrackingConfig
from fan_core.perception.descriptors.base import DescriptorBackend
from fan_core.perception.detection.base import Detector
from fan_core.perception.pipeline import TargetPipeline
from fan_core.perception.query import QuerySet, encode_queries, snap_target_click
from fan_core.perception.segmentation.base import Segmenter
from fan_core.types import ImageU8

_DESCRIPTORS = {
    "color": "fan_core.perception.descriptors.color:ColorDescriptor",
    "dino": "fan_core.perception.descriptors.dino:DinoBackend",
    "dinov2": "fan_core.perception.descriptors.dino:DinoBackend",
    "clip": "fan_core.perception.descriptors.clip:ClipBackend",
}
_SEGMENTERS = {
    "classical": "fan_core.perception.segmentation.classical:ClassicalSegmenter",
    "sam": "fan_core.perception.segmentation.sam:SamSegmenter",
}
_DETECTORS = {
    "pixel": "fan_core.perception.detection.pixel:PixelDetector",
    "mask": "fan_core.perception.detection.mask_level:MaskDetector",
    "majority": "fan_core.perception.detection.voting:MajorityVotingDetector",
    "kmeans": "fan_core.perception.detection.voting:KMeansDetector",
}
# Detectors that classify the segmenter's masks (need a Seg).
_NEEDS_SEGMENTER = {"mask", "majority", "kmeans"}


def _load(table: dict[str, str], option: str, value: str) -> Any:
    if value not in table:
        raise ValueError(
            f"perception.{option} = {value!r} is not known; allowed: {sorted(table)}")
    module, attr = table[value].split(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except ImportError as exc:
        raise ImportError(
            f"perception.{option} = {value!r} needs {module} ({exc}); install the optional "
            "dependencies (torch, transformers) or choose descriptor 'color'") from exc


def _runtime(cfg: PerceptionConfig) -> dict[str, Any]:
    return {"device": cfg.device, "dtype": cfg.dtype,
            "accelerate": "compile" if cfg.compile else "none"}


def build_descriptor(cfg: PerceptionConfig, segmenter: Segmenter | None = None
                     ) -> DescriptorBackend:
    """The descriptor backend; CLIP gets the segmenter for mask-crop descriptors when the
    detector classifies masks (the paper's SAM+CLIP)."""
    cls = _load(_DESCRIPTORS, "descriptor", cfg.descriptor)
    if hasattr(cls, "from_config"):
        return cls.from_config(cfg)
    if cfg.descriptor == "color":
        return cls(stride=cfg.stride)
    if cfg.descriptor in ("dino", "dinov2"):
        return cls(cfg.checkpoint, variant=cfg.descriptor, **_runtime(cfg))
    crops = segmenter if cfg.detector in _NEEDS_SEGMENTER else None
    return cls(cfg.checkpoint, segmenter=crops, **_runtime(cfg))


def build_segmenter(cfg: PerceptionConfig) -> Segmenter:
    cls = _load(_SEGMENTERS, "segmenter", cfg.segmenter)
    if hasattr(cls, "from_config"):
        return cls.from_config(cfg)
    if cfg.segmenter == "classical":
        return cls(min_area_px=cfg.min_area_px)
    return cls(cfg.segmenter_checkpoint, min_mask_area=cfg.min_area_px, **_runtime(cfg))


def build_detector(cfg: PerceptionConfig, segmenter: Segmenter | None = None) -> Detector:
    cls = _load(_DETECTORS, "detector", cfg.detector)
    if cfg.detector in _NEEDS_SEGMENTER and segmenter is None:
        segmenter = build_segmenter(cfg)
    if hasattr(cls, "from_config"):
        return cls.from_config(cfg, segmenter)
    if cfg.detector == "pixel":
        return cls(alpha=cfg.alpha, min_area_px=cfg.min_area_px, refine=cfg.refine_masks)
    if cfg.detector == "mask":
        return cls(segmenter, alpha=cfg.alpha, min_area_px=cfg.min_area_px,
                   refine=cfg.refine_masks)
    return cls(segmenter, alpha=cfg.alpha, min_area_px=cfg.min_area_px)


@dataclass(frozen=True)
class PerceptionModels:
    """The configured segmenter, descriptor backend and detector, loaded once."""

    segmenter: Segmenter
    backend: DescriptorBackend
    detector: Detector


def build_models(config: FollowerConfig | PerceptionConfig) -> PerceptionModels:
    """Load the models a configuration names. Call it before take-off: a missing or
    corrupt checkpoint then fails on the ground, not in the air."""
    perception = config.perception if isinstance(config, FollowerConfig) else config
    segmenter = build_segmenter(perception)
    return PerceptionModels(segmenter, build_descriptor(perception, segmenter),
                            build_detector(perception, segmenter))


def build_pipeline(
    config: FollowerConfig | PerceptionConfig,
    reference_image: ImageU8 | None = None,
    queries: Sequence[QuerySpec] | QuerySet | None = None,
    *,
    tracking: TrackingConfig | None = None,
    base_dir: Path | None = None,
    seed_target: bool = True,
    models: PerceptionModels | None = None,
) -> TargetPipeline:
    """A TargetPipeline from configuration.

    queries: specs to encode on `reference_image` (default: config's perception.queries,
    whose 'on' fields the simulator must have resolved to pixels / boxes), an already
    encoded QuerySet, or none at all (then the pipeline waits for provide_click/_box).
    The segmenter built here also turns clicks and boxes (queries and human prompts)
    into masks; for the pixel detector it is used for nothing else.
    seed_target: when the target's query is a click or box on `reference_image`, track
    that object from the first frame (TargetPipeline.seed) rather than detect anew.
    models: already loaded by `build_models` (else loaded here).
    """
    if isinstance(config, FollowerConfig):
        perception, tracking = config.perception, tracking or config.tracking
    else:
        perception = config
    models = models or build_models(perception)
    segmenter, backend, detector = models.segmenter, models.backend, models.detector
    specs = perception.queries if queries is None else queries
    if reference_image is not None and not isinstance(specs, QuerySet):
        specs = snap_target_click(specs, perception.target_label, reference_image, backend,
                                  perception.click_snap)
    if isinstance(specs, QuerySet):
        encoded: QuerySet | None = specs
    elif specs:
        encoded = encode_queries(specs, reference_image, backend, segmenter,
                                 target_label=perception.target_label, base_dir=base_dir)
    else:
        encoded = None
    pipe = TargetPipeline(backend, detector, encoded, tracking, alpha=perception.alpha,
                          min_area_px=perception.min_area_px, segmenter=segmenter,
                          refine_masks=perception.refine_masks,
                          target_label=perception.target_label)
    if seed_target and reference_image is not None and not isinstance(specs, QuerySet):
        target = [q for q in specs if q.label == pipe.target_label]
        if len(target) == 1 and (target[0].pixel is not None or target[0].box is not None):
            pipe.seed(reference_image, point=target[0].pixel, box=target[0].box)
    return pipe
