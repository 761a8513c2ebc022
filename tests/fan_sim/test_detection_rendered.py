"""fan_core's weights-free perception on frames rendered by the simulator, scored against
the ground-truth segmentation: detection IoU, no false positives on distractors or the
tunnel, re-detection of the car after a tunnel pass."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from fan_core.config import FollowerConfig, PerceptionConfig, QuerySpec, TrackingConfig
from fan_core.perception.descriptors.color import ColorDescriptor
from fan_core.perception.detection import MaskDetector, PixelDetector
from fan_core.perception.factory import build_pipeline
from fan_core.perception.pipeline import PerceptionState
from fan_core.perception.query import QuerySet, encode_queries, example_object
from fan_core.perception.segmentation.classical import ClassicalSegmenter
from fan_core.types import mask_iou
from fan_sim.builders import scenario_from_targets, still_target
from fan_sim.scenario import Scenario, load_scenario
from fan_sim.world import World
from fan_testing.examples import write_example

TARGETS = ("car", "drone", "brick")


@pytest.fixture(scope="module")
def scene() -> Scenario:
    """The three targets standing still, a tunnel and look-alikes of other colours."""
    return scenario_from_targets(
        [still_target("car", "rc_car", [1.2, 0.7], 30.0),
         still_target("drone", "drone", [-1.1, -0.4, 1.2], -20.0),
         still_target("brick", "brick", [0.6, -1.0], 70.0)],
        tunnels=[{"name": "tunnel", "position": [-1.2, 1.3]}],
        distractors=[
            {"name": "blue_car", "shape": "rc_car", "position": [-0.2, 0.9], "yaw_deg": 10.0,
             "color": [0.1, 0.2, 0.85]},
            {"name": "barrel", "shape": "cylinder", "position": [1.6, -0.9],
             "size": [0.18, 0.4], "color": [0.2, 0.6, 0.3]},
        ])


@pytest.fixture(scope="module")
def world(scene: Scenario) -> World:
    w = World(scene)
    yield w
    w.close()


@pytest.fixture(scope="module")
def queries(world: World) -> QuerySet:
    """Clicks on each target, the ground and the tunnel, on a reference frame from 4 m."""
    world.place_vehicle((0.0, 0.0, 4.0), yaw=math.pi / 2)
    ref = world.render(segmentation=False).frame.image
    specs = [QuerySpec(label=name, kind="click", pixel=world.project(name))
             for name in (*TARGETS, "tunnel")]
    specs.append(QuerySpec(label="ground", kind="click", pixel=(300.0, 230.0)))
    return encode_queries(specs, ref, ColorDescriptor(), ClassicalSegmenter())


POSES = [  # position, yaw: other places, headings and heights than the reference
    ((0.0, 0.0, 4.0), math.pi / 2),
    ((0.4, -0.3, 4.5), 0.5),
    ((-0.3, 0.2, 3.5), -0.8),
    ((0.2, 0.1, 4.2), 2.5),
]


@pytest.mark.parametrize("detector", ["pixel", "mask"])
@pytest.mark.parametrize(("position", "yaw"), POSES)
def test_each_target_detected_with_iou(world: World, queries: QuerySet, detector: str,
                                       position: tuple[float, float, float], yaw: float) -> None:
    world.place_vehicle(position, yaw=yaw)
    sim = world.render(segmentation=True)
    image = sim.frame.image
    backend = ColorDescriptor()
    dmap = backend.describe(image)
    det_ = PixelDetector(alpha=0.5) if detector == "pixel" else MaskDetector(
        ClassicalSegmenter(), alpha=0.5)
    for name in TARGETS:
        truth = sim.mask(name)
        assert truth.sum() > 50, f"{name} should be in view"
        q = QuerySet(queries.labels, queries.vectors, name)
        det = det_.detect(image, dmap, q)
        assert len(det) == 1, f"{name}: {len(det)} detections"
        assert mask_iou(det.masks[0], truth) >= 0.7, name
        # Nothing of it lies on another target.
        others = np.logical_or.reduce([sim.mask(n) for n in TARGETS if n != name])
        assert (det.masks[0] & others).sum() <= 5


def test_distractors_and_tunnel_are_not_detected(world: World, queries: QuerySet) -> None:
    """The blue car (the red car's shape) and the tunnel in view, no target: nothing is
    detected for any target's query."""
    world.place_vehicle((-0.8, 1.2, 2.0), yaw=math.pi / 2)
    sim = world.render(segmentation=True)
    assert all(sim.truth_of(n).pixel_count == 0 for n in TARGETS)
    for name in ("blue_car", "tunnel"):
        assert world.project(name) is not None, f"{name} should be in view"
    image = sim.frame.image
    dmap = ColorDescriptor().describe(image)
    for name in TARGETS:
        q = QuerySet(queries.labels, queries.vectors, name)
        for det_ in (PixelDetector(alpha=0.5), MaskDetector(ClassicalSegmenter(), alpha=0.5)):
            assert len(det_.detect(image, dmap, q)) == 0, name


@pytest.fixture(scope="module")
def tunnel_pass() -> list[tuple[float, np.ndarray, np.ndarray, bool]]:
    """The default scenario's first tunnel pass (25.4-26.9 s), seen by a camera hovering
    4 m above the tunnel: (time, image, car mask, car hidden) at 30 Hz from 23.5 s."""
    sc = load_scenario("rc_car")
    frames = []
    with World(sc) as w:
        w.place_vehicle((1.5, -1.8, 4.0), yaw=math.pi / 2)
        w.step_until(23.5)
        while w.time < 29.0:
            sim = w.advance_frame(segmentation=True)
            truth = sim.truth_of("car")
            frames.append((sim.frame.timestamp, sim.frame, sim.mask("car"), truth.occluded))
    return frames


@pytest.mark.parametrize("level", ["auto", "tracker"])
def test_reacquired_after_the_tunnel(tunnel_pass, level: str) -> None:
    """LOST while hidden (never a mask on the tunnel or ground), reacquired within 1 s of
    the car leaving the tunnel, with the same object (IoU)."""
    t0, first, mask0, _ = tunnel_pass[0]
    ys, xs = np.nonzero(mask0)
    specs = (QuerySpec(label="car", kind="click", pixel=(float(xs.mean()), float(ys.mean()))),
             QuerySpec(label="ground", kind="click", pixel=(10.0, 10.0)))
    cfg = FollowerConfig(perception=PerceptionConfig(queries=specs, target_label="car",
                                                     alpha=0.6),
                         tracking=TrackingConfig(redetection=level))
    pipe = build_pipeline(cfg, first.image)
    hidden_from = hidden_to = reacquired = None
    states = set()
    for t, frame, truth, hidden in tunnel_pass[1:]:
        out = pipe.process(frame)
        states.add(out.state)
        if hidden and hidden_from is None:
            hidden_from = t
        if not hidden and hidden_from is not None and hidden_to is None:
            hidden_to = t
        if len(out.target):
            mask = out.target.masks[0]
            assert (mask & ~truth).sum() <= max(10, 0.2 * mask.sum()), f"off the car at {t:.2f}"
            if hidden_to is not None and reacquired is None:
                reacquired = t
                assert mask_iou(mask, truth) >= 0.5
        if hidden:
            assert len(out.target) == 0 or truth.any()
    assert hidden_from is not None and hidden_to is not None
    assert PerceptionState.LOST in states
    assert reacquired is not None and reacquired - hidden_to <= 1.0


@pytest.fixture(scope="module")
def red_lookalike() -> World:
    """The red car and a red box of its size beside it (distractors' `red_box`)."""
    sc = scenario_from_targets(
        [still_target("car", "rc_car", [1.2, -1.0], 90.0)],
        distractors=[{"name": "red_box", "shape": "box", "position": [-0.5, 0.5],
                      "size": [0.3, 0.3, 0.2], "color": [0.85, 0.08, 0.08]}])
    w = World(sc)
    yield w
    w.close()


def _example_of_the_car(world: World, path: Path, margin_px: int, with_mask: bool
                        ) -> QuerySpec:
    """A crop of the car, `margin_px` of ground around it, seen from another place (3 m,
    turned 30 degrees) than the frames it is looked for in."""
    world.place_vehicle((1.0, 0.6, 3.0), yaw=math.radians(30.0))
    return write_example(world.render(segmentation=True), "car", path, margin_px, with_mask)


@pytest.mark.parametrize("with_mask", [True, False])
def test_a_target_named_by_an_example_image_is_told_from_a_plain_lookalike(
        red_lookalike: World, tmp_path: Path, with_mask: bool) -> None:
    """The first detection from an example image, the car and a plain red box in view:
    per cell the box is redder than the car (its mean cell cosine 0.81 against the car's
    0.76 in `distractors`), pooled the car is more like the example (its windows and
    wheels count). Without a mask the crop's ground margin is left out of the example."""
    spec = _example_of_the_car(red_lookalike, tmp_path / "car.png", 6, with_mask)
    red_lookalike.place_vehicle((0.0, 0.0, 4.0), yaw=math.pi / 2)
    sim = red_lookalike.render(segmentation=True)
    box = sim.object_mask("red_box")
    assert sim.mask("car").sum() > 100 and box.sum() > 100, "both should be in view"
    ground = QuerySpec(label="ground", kind="click", pixel=(300.0, 230.0))
    cfg = FollowerConfig(perception=PerceptionConfig(queries=(spec, ground),
                                                     target_label="car"))
    pipe = build_pipeline(cfg, sim.frame.image)
    out = pipe.process(sim.frame)
    assert out.state is PerceptionState.TRACKING
    assert mask_iou(out.target.masks[0], sim.mask("car")) > 0.7
    assert not (out.target.masks[0] & box).any()


@pytest.mark.parametrize("margin_px", [4, 10])
def test_an_example_without_a_mask_is_the_object_in_it(red_lookalike: World, tmp_path: Path,
                                                       margin_px: int) -> None:
    """A crop with a margin of ground: the object found in it is the car's mask (IoU), and
    the query is what the car's own mask gives; a tight crop is the object whole."""
    backend, seg = ColorDescriptor(), ClassicalSegmenter()
    masked = _example_of_the_car(red_lookalike, tmp_path / "car.png", margin_px, True)
    plain = masked.model_copy(update={"mask": None})
    assert masked.mask is not None
    image = cv2.cvtColor(cv2.imread(str(masked.image)), cv2.COLOR_BGR2RGB)
    truth = cv2.imread(str(masked.mask), cv2.IMREAD_GRAYSCALE) > 0
    found = example_object(image, backend.describe(image), seg)
    assert found is not None and mask_iou(found, truth) > 0.9
    with_mask = encode_queries([masked], None, backend).target_vector
    assert float(encode_queries([plain], None, backend, seg).target_vector @ with_mask) > 0.98
    inner = image[margin_px + 2:-margin_px - 2, margin_px + 2:-margin_px - 2]
    assert example_object(inner, backend.describe(inner), seg) is None
