"""Descriptor memory (stored every tau frames, mean as query) and automatic re-detection."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.config import FollowerConfig, PerceptionConfig, TrackingConfig
from fan_core.perception.descriptors.base import DescriptorMap
from fan_core.perception.factory import build_pipeline
from fan_core.perception.pipeline import PerceptionState
from fan_core.perception.redetection import DescriptorMemory
from fan_core.types import mask_iou
from fan_testing.synthetic import Blob, as_frame


def _dmap(vectors: list[np.ndarray]) -> list[DescriptorMap]:
    return [DescriptorMap(np.tile(v.astype(np.float32), (2, 2, 1)), (8, 8)) for v in vectors]


@pytest.mark.parametrize(("tau", "frames", "stored"), [(1, 7, 7), (5, 7, 2), (5, 11, 3),
                                                       (3, 3, 1)])
def test_stores_every_tau_frames(tau: int, frames: int, stored: int) -> None:
    memory = DescriptorMemory(tau=tau, size=50)
    dmaps = _dmap([np.eye(4)[i % 4] for i in range(frames)])
    flags = [memory.observe(d, np.ones((8, 8), bool)) for d in dmaps]
    assert len(memory) == stored
    assert flags[0] and sum(flags) == stored  # frames 0, tau, 2 tau, ...
    assert [i for i, f in enumerate(flags) if f] == list(range(0, frames, tau))


def test_query_is_the_mean_of_the_last_size_stored() -> None:
    memory = DescriptorMemory(tau=1, size=2)
    for d in _dmap([np.eye(3)[0], np.eye(3)[1], np.eye(3)[2]]):
        memory.observe(d, np.ones((8, 8), bool))
    assert len(memory) == 2
    np.testing.assert_allclose(memory.query(), np.array([0, 1, 1]) / np.sqrt(2), atol=1e-6)
    memory.clear()
    assert len(memory) == 0
    with pytest.raises(ValueError, match="nothing stored"):
        memory.query()
    with pytest.raises(ValueError, match="tau"):
        DescriptorMemory(tau=0)


def test_empty_mask_is_not_stored() -> None:
    memory = DescriptorMemory(tau=1)
    assert not memory.observe(_dmap([np.eye(3)[0]])[0], np.zeros((8, 8), bool))
    assert len(memory) == 0


@pytest.mark.parametrize("level", ["auto", "tracker"])
def test_reacquires_the_target_not_a_distractor(scene, click_specs, level: str) -> None:
    """The car is hidden for a while (taken out of view), then reappears; a look-alike of a
    different shade sits in view all along. The same car is reacquired, never the other."""
    coral = Blob("coral", (215, 95, 50), (250.0, 200.0), (24.0, 12.0), 0.0)  # cos 0.37
    ref, _ = scene(extra=(coral,))
    cfg = FollowerConfig(perception=PerceptionConfig(queries=click_specs, alpha=0.5),
                         tracking=TrackingConfig(redetection=level, tau=2))
    pipe = build_pipeline(cfg, ref)
    states = []
    for i in range(60):
        hidden = 20 <= i < 35
        x = 60.0 + 1.5 * i
        image, masks = scene(car_x=None if hidden else x, extra=(coral,))
        out = pipe.process(as_frame(image, i))
        states.append(out.state)
        if len(out.target):
            assert not (out.target.masks[0] & masks["coral"]).any()
            assert mask_iou(out.target.masks[0], masks["car"]) >= 0.8
        if i >= 36:
            assert out.state is PerceptionState.TRACKING  # back one frame after reappearing
    assert PerceptionState.LOST in states and PerceptionState.REDETECTING in states
    assert len(pipe.memory) >= 5


def test_memory_query_separates_the_target_from_the_near_colour(scene, click_specs) -> None:
    coral = Blob("coral", (215, 95, 50), (250.0, 200.0), (24.0, 12.0), 0.0)
    image, masks = scene(extra=(coral,))
    cfg = FollowerConfig(perception=PerceptionConfig(queries=click_specs, alpha=0.5))
    pipe = build_pipeline(cfg, image)
    for i in range(12):
        pipe.process(as_frame(scene(car_x=60.0 + i, extra=(coral,))[0], i))
    dmap = pipe.backend.describe(image)
    q = pipe.memory.query()
    assert float(dmap.pool(masks["car"]) @ q) > 0.85
    assert float(dmap.pool(masks["coral"]) @ q) < 0.5
