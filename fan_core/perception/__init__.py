"""Perception: descriptors, segmentation, queries, detection, tracking, re-detection."""
