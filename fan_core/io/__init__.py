"""Input from live sources (cameras, streams) for use on hardware."""

from fan_core.io.video import LatestFrameReader, VideoSourceError

__all__ = ["LatestFrameReader", "VideoSourceError"]
