"""Building the weights-free perception from configuration; lazy imports; clear errors."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import fan_core
from fan_core.config import FollowerConfig, PerceptionConfig, QuerySpec, TrackingConfig
from fan_core.perception.descriptors.color import ColorDescriptor
from fan_core.perception.detection import MaskDetector, PixelDetector
from fan_core.perception.factory import (
    build_descriptor,
    build_detector,
    build_pipeline,
    build_segmenter,
)
from fan_core.perception.pipeline import PerceptionState
from fan_core.perception.segmentation.classical import ClassicalSegmenter
from fan_core.types import mask_iou
from fan_testing.synthetic import as_frame


def test_defaults_are_weights_free() -> None:
    cfg = PerceptionConfig()
    backend = build_descriptor(cfg)
    assert isinstance(backend, ColorDescriptor) and backend.stride == 4
    assert isinstance(build_segmenter(cfg), ClassicalSegmenter)
    det = build_detector(cfg)
    assert isinstance(det, PixelDetector) and det.alpha == cfg.alpha
    assert isinstance(build_detector(cfg.model_copy(update={"detector": "mask"})), MaskDetector)
    assert build_descriptor(PerceptionConfig(stride=2)).stride == 2


@pytest.mark.parametrize("detector", ["pixel", "mask"])
def test_pipeline_from_follower_config(scene, click_specs, detector: str) -> None:
    ref, masks = scene()
    cfg = FollowerConfig(
        perception=PerceptionConfig(detector=detector, queries=click_specs, alpha=0.5),
        tracking=TrackingConfig(redetection="tracker", tau=3, lost_after_frames=4))
    pipe = build_pipeline(cfg, ref)
    assert pipe.queries is not None and pipe.queries.labels == ("target", "ground", "tunnel")
    assert pipe.tracking.redetection == "tracker" and pipe.memory.tau == 3
    assert pipe.tracker.params.tracking.lost_after_frames == 4
    out = pipe.process(as_frame(ref, 0))
    assert out.state is PerceptionState.TRACKING and len(out.target) == 1


def test_queries_argument_overrides_the_config(scene, click_specs) -> None:
    ref, _ = scene()
    cfg = PerceptionConfig(queries=click_specs)
    one = (QuerySpec(label="target", kind="click", pixel=(60.0, 120.0)),)
    assert build_pipeline(cfg, ref, one).queries.labels == ("target",)
    encoded = build_pipeline(cfg, ref).queries
    assert build_pipeline(cfg, None, encoded).queries is encoded
    assert build_pipeline(PerceptionConfig(), None).queries is None  # waits for a click


def test_unknown_option_names_the_allowed_values() -> None:
    cfg = PerceptionConfig.model_construct(descriptor="sift", detector="pixel",
                                           segmenter="classical")
    with pytest.raises(ValueError, match=r"perception.descriptor = 'sift'.*'color'"):
        build_descriptor(cfg)


def test_unresolved_on_query_is_a_clear_error(scene) -> None:
    ref, _ = scene()
    cfg = PerceptionConfig(queries=(QuerySpec(label="target", kind="click", on="rc_car"),))
    with pytest.raises(ValueError, match="simulator resolves 'on'"):
        build_pipeline(cfg, ref)


def test_color_pipeline_imports_no_torch() -> None:
    code = textwrap.dedent("""
        import sys
        import numpy as np
        from fan_core.config import PerceptionConfig, QuerySpec
        from fan_core.perception.factory import build_pipeline
        from fan_testing.synthetic import as_frame
        img = np.zeros((48, 64, 3), np.uint8); img[10:20, 10:30] = (200, 40, 40)
        q = (QuerySpec(label="target", kind="click", pixel=(20, 15)),)
        pipe = build_pipeline(PerceptionConfig(queries=q, detector="mask"), img)
        pipe.process(as_frame(img, 0))
        heavy = [m for m in ("torch", "transformers", "mujoco") if m in sys.modules]
        assert not heavy, heavy
    """)
    root = str(Path(fan_core.__file__).resolve().parent.parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [root, *filter(None, [os.environ.get("PYTHONPATH")])])}
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120, env=env)


@pytest.mark.parametrize("snap,on_brick", [(0.06, True), (0.0, False)])
def test_a_near_miss_click_is_tracked_on_its_object(snap: float, on_brick: bool) -> None:
    """The target's click 11 px below a 9x9 brick on grass (the vehicle a few tenths of a
    metre off where the pixel expects it): snapped, the pipeline tracks the brick; as
    given, it tracks the grass (a mask over most of the image)."""
    rng = np.random.default_rng(0)
    image = np.clip(rng.normal([90, 140, 70], 8, (240, 320, 3)), 0, 255).astype(np.uint8)
    image[80:89, 156:165] = [200, 60, 40]
    queries = (QuerySpec(label="brick", kind="click", pixel=(160.0, 95.0)),
               QuerySpec(label="ground", kind="click", pixel=(20.0, 220.0)))
    cfg = PerceptionConfig(queries=queries, target_label="brick", click_snap=snap)
    out = build_pipeline(cfg, image).process(as_frame(image, 0))
    brick = np.zeros((240, 320), dtype=bool)
    brick[80:89, 156:165] = True
    found = len(out.target) == 1 and mask_iou(out.target.masks[0], brick) > 0.5
    assert found is on_brick
