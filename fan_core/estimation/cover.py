"""What hid the target: the occluder's look where the target went under it.

A car in a tunnel, under a bridge or a canopy is predicted straight on (fan_core.estimation
.target_filter, `hide`), for a bounded time and distance (`[tracking] coast_s`, `coast_m`).
A long tunnel hides a slow car for longer than any fixed bound a user would set for a
target lost in the open (an 8 m tunnel at 1.2 m/s: 6.7 s). But while the prediction still
lies on what hid the target, the target is most likely still under it: the coast's bounds
then count from there. "On what hid it" is judged by colour: the mean colour of a patch
about the prediction's pixel, against the same patch just after the target went under.
A prediction that leaves the cover (the tunnel's exit, the canopy's edge) looks like the
ground again, and from there the usual bounds apply.
"""

from __future__ import annotations

import math

import numpy as np

from fan_core.types import FloatArray, ImageU8


def patch_colour(image: ImageU8, pixel: tuple[float, float],
                 radius_px: float) -> FloatArray | None:
    """Mean RGB (0-1) of the pixels whose centres lie in the square of half-width
    `radius_px` about `pixel` (at least the one under it); None when the square is not
    wholly inside the image (half a patch is half the ground's)."""
    h, w = image.shape[:2]
    u, v = pixel
    r = max(radius_px, 0.5)
    if not (math.isfinite(u) and math.isfinite(v)):
        return None
    u0, u1 = math.ceil(u - r), math.floor(u + r) + 1
    v0, v1 = math.ceil(v - r), math.floor(v + r) + 1
    if u0 < 0 or v0 < 0 or u1 > w or v1 > h:
        return None
    patch = image[v0:v1, u0:u1, :3]
    return np.asarray(patch.reshape(-1, 3).mean(axis=0), dtype=float) / 255.0


def same_cover(cover: FloatArray, colour: FloatArray, tolerance: float) -> bool:
    """Is `colour` the cover's (RMS difference over the channels, 0-1, within
    `tolerance`)?"""
    return float(np.sqrt(np.mean((np.asarray(colour) - np.asarray(cover)) ** 2))) <= tolerance
