"""Detectors: pixel-level (DINO-SOLO) and mask-level (Seg x Desc)."""

from fan_core.perception.detection.base import Detector
from fan_core.perception.detection.mask_level import MaskDetector
from fan_core.perception.detection.pixel import PixelDetector

__all__ = ["Detector", "MaskDetector", "PixelDetector"]
