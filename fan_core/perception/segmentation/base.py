"""The Seg interface: frame -> class-agnostic candidate masks; prompt -> one mask."""

from __future__ import annotations

from abc import ABC, abstractmethod

from fan_core.types import BoolArray, FloatArray, ImageU8


class Segmenter(ABC):
    name: str = "segmenter"

    @abstractmethod
    def segment(self, image: ImageU8) -> BoolArray:
        """Candidate masks (N, H, W) for an RGB uint8 image; they may overlap."""

    @abstractmethod
    def segment_prompt(
        self, image: ImageU8, point: tuple[float, float] | None = None,
        box: FloatArray | None = None,
    ) -> BoolArray:
        """One (H, W) mask for the object under a click (u, v) or inside a box (xyxy)."""
