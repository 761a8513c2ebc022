"""Example images of a simulated object, as a user would crop them for an image query."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from fan_core.config import QuerySpec
from fan_sim.truth import SimFrame


def write_example(sim: SimFrame, name: str, path: Path, margin_px: int,
                  with_mask: bool = True, label: str | None = None) -> QuerySpec:
    """Crop `name` out of a rendered frame with `margin_px` of its surroundings, write it
    to `path` (and its mask beside it, `<stem>_mask.png`), and return the image query."""
    mask = sim.object_mask(name)
    if not mask.any():
        raise ValueError(f"write_example: {name!r} is not in view in this frame")
    ys, xs = np.nonzero(mask)
    h, w = mask.shape
    y0, x0 = max(int(ys.min()) - margin_px, 0), max(int(xs.min()) - margin_px, 0)
    y1, x1 = min(int(ys.max()) + margin_px + 1, h), min(int(xs.max()) + margin_px + 1, w)
    image = sim.frame.image[y0:y1, x0:x1]
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    mask_path = None
    if with_mask:
        mask_path = path.with_name(path.stem + "_mask.png")
        cv2.imwrite(str(mask_path), mask[y0:y1, x0:x1].astype(np.uint8) * 255)
    return QuerySpec(label=label or name, kind="image", image=path, mask=mask_path)
