"""Example images of a simulated object, as a user would crop them for an image query."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from fan_core.config import QuerySpec
from fan_sim.scenario import Scenario
from fan_sim.truth import SimFrame
from fan_sim.world import World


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


def named_by_example(scenario: Scenario, folder: Path, with_mask: bool = False) -> Scenario:
    """`scenario` with its target given as an example image instead of its query: a crop
    of it (6 px of its surroundings) seen at the start from elsewhere (0.6 m aside, 1.5-3 m
    above it, turned 30 degrees), written to `folder`."""
    with World(scenario) as world:
        at = world.target_center(scenario.target_name)
        world.place_vehicle((at[0] + 0.5, at[1] + 0.3, max(3.0, at[2] + 1.5)),
                            yaw=math.radians(30.0))
        example = write_example(world.render(segmentation=True), scenario.target_name,
                                folder / "example.png", 6, with_mask,
                                label=scenario.perception.target_label)
    perception = scenario.perception
    queries = tuple(example if q.label == example.label else q for q in perception.queries)
    return scenario.model_copy(update={"perception": perception.model_copy(
        update={"queries": queries})})
