"""Class-agnostic segmenters (the paper's Seg)."""

from fan_core.perception.segmentation.base import Segmenter

__all__ = ["Segmenter"]
