"""Per-pixel descriptor backends (the paper's Desc)."""

from fan_core.perception.descriptors.base import DescriptorBackend, DescriptorMap

__all__ = ["DescriptorBackend", "DescriptorMap"]
