"""Query encoding: clicks, boxes, example images with masks, text; QuerySet checks."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from fan_core.config import PerceptionConfig, QuerySpec
from fan_core.perception.descriptors.color import ColorDescriptor
from fan_core.perception.query import (
    QuerySet,
    box_to_mask,
    check_prompt,
    encode_queries,
    prompt_mask,
    snap_click,
    snap_target_click,
)
from fan_core.perception.segmentation.classical import ClassicalSegmenter
from fan_core.types import mask_iou


@pytest.fixture(scope="module")
def backend() -> ColorDescriptor:
    return ColorDescriptor()


def _car_vector(backend: ColorDescriptor, image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return backend.describe(image).pool(mask)


def test_click_on_the_car_matches_the_car(scene, backend, click_specs) -> None:
    image, masks = scene()
    qs = encode_queries(click_specs, image, backend)
    assert qs.labels == ("target", "ground", "tunnel")
    assert qs.target_label == "target" and qs.target_index == 0
    assert qs.vectors.shape == (3, 96)
    np.testing.assert_allclose(np.linalg.norm(qs.vectors, axis=1), 1.0, atol=1e-5)
    car = _car_vector(backend, image, masks["car"])
    assert float(qs.target_vector @ car) > 0.8  # the pooled car includes its mixed edge cells
    assert float(qs.vectors[1] @ car) < 0.3 and float(qs.vectors[2] @ car) < 0.3


@pytest.mark.parametrize("use_segmenter", [False, True])
def test_box_query(scene, backend, use_segmenter: bool) -> None:
    image, masks = scene()
    # A loose box: about half of it is ground.
    spec = QuerySpec(label="target", kind="box", box=(44.0, 110.0, 76.0, 130.0))
    seg = ClassicalSegmenter() if use_segmenter else None
    qs = encode_queries([spec], image, backend, seg)
    cos = float(qs.target_vector @ _car_vector(backend, image, masks["car"]))
    # Pooled over the whole box the ground dilutes the query; the prompted mask does not.
    assert cos > (0.95 if use_segmenter else 0.6)


def test_click_with_segmenter_pools_the_object(scene, backend) -> None:
    image, masks = scene()
    spec = QuerySpec(label="target", kind="click", pixel=(60.0, 120.0))
    qs = encode_queries([spec], image, backend, ClassicalSegmenter())
    assert float(qs.target_vector @ _car_vector(backend, image, masks["car"])) > 0.95


def test_example_image_with_mask(tmp_path: Path, scene, backend) -> None:
    image, masks = scene()
    cv2.imwrite(str(tmp_path / "car.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tmp_path / "car_mask.png"), masks["car"].astype(np.uint8) * 255)
    spec = QuerySpec(label="target", kind="image", image=Path("car.png"),
                     mask=Path("car_mask.png"))
    qs = encode_queries([spec], None, backend, base_dir=tmp_path)
    # The example image is a different frame (car elsewhere): the query still matches.
    other, other_masks = scene(car_x=250.0, car_y=60.0)
    assert float(qs.target_vector @ _car_vector(backend, other, other_masks["car"])) > 0.9


def test_example_image_without_mask_is_the_whole_image(tmp_path: Path, backend) -> None:
    red = np.full((40, 40, 3), (200, 40, 40), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "red.png"), cv2.cvtColor(red, cv2.COLOR_RGB2BGR))
    qs = encode_queries([QuerySpec(label="t", kind="image", image=tmp_path / "red.png")], None,
                        backend)
    assert float(qs.target_vector @ backend.describe(red).features[3, 3]) > 0.99


def test_several_examples_of_one_label_are_averaged(scene, backend) -> None:
    image, _ = scene()
    specs = [QuerySpec(label="target", kind="click", pixel=(60.0, 120.0)),
             QuerySpec(label="target", kind="click", pixel=(30.0, 30.0))]
    qs = encode_queries(specs, image, backend)
    one = encode_queries(specs[:1], image, backend).target_vector
    two = encode_queries(specs[1:], image, backend).target_vector
    assert qs.labels == ("target",)
    np.testing.assert_allclose(qs.target_vector, (one + two) / np.linalg.norm(one + two),
                               atol=1e-5)
    assert PerceptionConfig(queries=tuple(specs)).queries == tuple(specs)  # allowed in config


def test_target_label_defaults_to_first_when_no_target(scene, backend) -> None:
    image, _ = scene()
    specs = [QuerySpec(label="car", kind="click", pixel=(60.0, 120.0)),
             QuerySpec(label="ground", kind="click", pixel=(30.0, 30.0))]
    assert encode_queries(specs, image, backend).target_label == "car"
    assert encode_queries(specs, image, backend, target_label="ground").target_index == 1


@pytest.mark.parametrize(("spec", "reference", "error", "message"), [
    (QuerySpec(label="target", kind="click", on="rc_car"), True, ValueError, "rc_car"),
    (QuerySpec(label="target", kind="box", on="rc_car"), True, ValueError, "box"),
    (QuerySpec(label="target", kind="click", pixel=(400.0, 10.0)), True, ValueError, "outside"),
    (QuerySpec(label="target", kind="click", pixel=(10.0, 10.0)), False, ValueError,
     "reference image"),
    (QuerySpec(label="target", kind="box", box=(50.0, 50.0, 40.0, 60.0)), True, ValueError,
     "x1 > x0"),
    (QuerySpec(label="target", kind="text", text="a red car"), True, ValueError, "text encoder"),
    (QuerySpec(label="target", kind="image", image=Path("/nonexistent/car.png")), False,
     FileNotFoundError, "does not exist"),
])
def test_bad_specs_have_clear_errors(scene, backend, spec, reference: bool, error, message: str
                                     ) -> None:
    image, _ = scene()
    with pytest.raises(error, match=message):
        encode_queries([spec], image if reference else None, backend)


def test_bad_example_masks(tmp_path: Path, backend) -> None:
    img = np.full((20, 30, 3), 100, dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    cv2.imwrite(str(tmp_path / "small.png"), np.full((10, 10), 255, np.uint8))
    cv2.imwrite(str(tmp_path / "empty.png"), np.zeros((20, 30), np.uint8))
    (tmp_path / "junk.png").write_text("not an image")
    for mask, message in (("small.png", "must match"), ("empty.png", "empty"),
                          ("missing.png", "does not exist")):
        spec = QuerySpec(label="t", kind="image", image=tmp_path / "a.png", mask=tmp_path / mask)
        with pytest.raises((ValueError, FileNotFoundError), match=message):
            encode_queries([spec], None, backend)
    with pytest.raises(ValueError, match="not an image"):
        encode_queries([QuerySpec(label="t", kind="image", image=tmp_path / "junk.png")], None,
                       backend)
    with pytest.raises(ValueError, match="no query specs"):
        encode_queries([], None, backend)


def test_queryset_validation_and_replace() -> None:
    v = np.eye(3, 8, dtype=np.float32) * 2.0
    qs = QuerySet(("a", "b", "c"), v, "b")
    np.testing.assert_allclose(np.linalg.norm(qs.vectors, axis=1), 1.0)
    assert qs.environment_vectors.shape == (2, 8)
    new = qs.replace("b", np.ones(8))
    assert float(new.target_vector @ (np.ones(8) / np.sqrt(8))) == pytest.approx(1.0)
    assert float(qs.target_vector[1]) == pytest.approx(1.0)  # the original is unchanged
    with pytest.raises(ValueError, match="2 labels but 3"):
        QuerySet(("a", "b"), v, "a")
    with pytest.raises(ValueError, match="not among"):
        QuerySet(("a", "b", "c"), v, "z")
    with pytest.raises(ValueError, match="unique"):
        QuerySet(("a", "a", "c"), v, "a")
    with pytest.raises(ValueError, match="non-zero"):
        QuerySet(("a",), np.zeros((1, 8)), "a")
    with pytest.raises(KeyError, match="no query labelled"):
        qs.index("z")


def test_prompt_mask_is_the_object_cut_to_the_box(scene) -> None:
    """The one click/box -> mask path that queries and the pipeline's human prompts share."""
    image, masks = scene()
    seg = ClassicalSegmenter()
    click = prompt_mask(seg, image, point=(60.0, 120.0))
    assert click is not None and mask_iou(click, masks["car"]) > 0.8
    tight = (50.0, 112.0, 70.0, 128.0)  # inside the car (48..72 x 114..126)
    inside = box_to_mask(tight, *image.shape[:2])
    assert (seg.segment_prompt(image, box=np.array(tight)) & ~inside).sum() > 30
    boxed = prompt_mask(seg, image, box=tight)
    assert boxed is not None and not (boxed & ~inside).any()
    assert mask_iou(boxed, masks["car"] & inside) > 0.9


@pytest.mark.parametrize(("point", "box", "message"), [
    ((320.0, 10.0), None, r"point \(320.0, 10.0\) lies outside the image of 320x240"),
    ((-0.5, 10.0), None, "outside"),
    (None, (10.0, 10.0, 5.0, 20.0), "x1 > x0 and y1 > y0"),
    (None, (330.0, 10.0, 340.0, 20.0), "outside"),
])
def test_check_prompt_refuses(point, box, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        check_prompt("provide_click", (240, 320), point=point, box=box)
    check_prompt("ok", (240, 320), point=(319.0, 239.0), box=(0.0, 0.0, 320.0, 240.0))


def _grass_with_a_brick(rng_seed: int = 0) -> np.ndarray:
    """320x240 noisy grass, a 9x9 red brick centred on (160, 84), a 60x60 blue mat."""
    rng = np.random.default_rng(rng_seed)
    image = np.clip(rng.normal([90, 140, 70], 8, (240, 320, 3)), 0, 255).astype(np.uint8)
    image[80:89, 156:165] = [200, 60, 40]
    image[150:210, 20:80] = [60, 60, 200]
    return image


@pytest.mark.parametrize("click,moved", [
    ((160, 95), True),  # 11 px below the brick's centre, on grass: onto the brick
    ((152, 90), True),  # below and left of it
    ((160, 84), False),  # on the brick
    ((50, 180), False),  # inside the mat, larger than the snapping radius
    ((250, 200), False),  # grass, nothing near
    ((160, 115), False),  # grass, the brick 31 px away: beyond the radius
], ids=["below", "diagonal", "on-it", "large-object", "nothing-near", "too-far"])
def test_snap_click_moves_a_near_miss_onto_the_small_object(click: tuple[int, int],
                                                            moved: bool) -> None:
    dmap = ColorDescriptor().describe(_grass_with_a_brick())
    u, v = snap_click(dmap, *click, radius_px=14.4)  # 0.06 of 240 px
    if moved:
        assert abs(u - 160) <= 4.5 and abs(v - 84) <= 4.5  # inside the brick
    else:
        assert (u, v) == click


def test_only_the_target_click_snaps_and_the_query_then_describes_it() -> None:
    image = _grass_with_a_brick()
    backend = ColorDescriptor()
    specs = [QuerySpec(label="brick", kind="click", pixel=(160.0, 95.0)),
             QuerySpec(label="ground", kind="click", pixel=(160.0, 96.0))]
    snapped = snap_target_click(specs, "brick", image, backend, 0.06)
    assert snapped[1] == specs[1]  # the background's example stays where it was given
    u, v = snapped[0].pixel  # type: ignore[misc]
    assert abs(u - 160) <= 4.5 and abs(v - 84) <= 4.5
    assert snap_target_click(specs, "brick", image, backend, 0.0) == tuple(specs)
    # Encoded, the snapped query is the brick's colour: it matches the brick's cells and
    # not the grass (the unsnapped one is the grass).
    dmap = backend.describe(image)
    for spec, on_brick in ((snapped[0], True), (specs[0], False)):
        q = encode_queries([spec], image, backend).vectors[0]
        assert (float(dmap.at_pixel(160, 84) @ q) > 0.9) is on_brick
        assert (float(dmap.at_pixel(250, 200) @ q) > 0.9) is not on_brick
