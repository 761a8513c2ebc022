"""Rendering and ground truth: frames carry the right intrinsics, camera pose, time and
segmentation; projections agree with where the targets appear."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.types import quat_to_matrix
from fan_sim.builders import scenario_from_targets as make_scenario
from fan_sim.builders import still_target as still
from fan_sim.scenario import Scenario, load_scenario
from fan_sim.world import World, WorldError


@pytest.fixture(scope="module")
def three_targets() -> Scenario:
    return make_scenario([
        still("car", "rc_car", [1.5, 0.8], 30.0),
        still("drone", "drone", [-1.0, -0.5, 1.5], -20.0),
        still("brick", "brick", [0.5, -1.2], 70.0),
    ], tunnels=[{"name": "tunnel", "position": [-1.5, 1.2]}])


@pytest.fixture(scope="module")
def world(three_targets: Scenario) -> World:
    w = World(three_targets)
    yield w
    w.close()


def tilted(angle: float, axis: tuple[float, float, float]) -> np.ndarray:
    a = np.asarray(axis) / np.linalg.norm(axis)
    return np.array([math.cos(angle / 2), *(math.sin(angle / 2) * a)])


CLEAR = [-8.0, -8.0]  # the vehicle's start, clear of the objects (the tests place it)
POSES = [
    ((0.0, 0.0, 4.0), math.pi / 2, None),
    ((0.3, -0.2, 4.5), 0.4, None),
    ((0.3, -0.2, 4.5), 0.0, tilted(0.15, (0.6, 0.8, 0.0))),  # banked as in fast flight
]


@pytest.mark.parametrize("position,yaw,quat", POSES)
def test_targets_appear_where_the_reported_camera_projects_them(
        world: World, position: tuple[float, float, float], yaw: float,
        quat: np.ndarray | None) -> None:
    """Mask centroid vs the target centre projected through the frame's own intrinsics
    and camera pose (OpenCV axes): within 3 px."""
    world.place_vehicle(position, yaw=yaw, quaternion=quat)
    sim = world.render()
    frame = sim.frame
    rot = quat_to_matrix(frame.camera_pose.quaternion)
    for truth in sim.truth:
        mask = sim.mask(truth.name)
        assert mask.sum() > 30, f"{truth.name} should be in view"
        ys, xs = np.nonzero(mask)
        centroid = np.array([xs.mean() + 0.5, ys.mean() + 0.5])  # pixel centres
        p_cam = rot.T @ (world.target_center(truth.name) - frame.camera_pose.position)
        uv = frame.intrinsics.project(p_cam[None])[0]
        assert np.linalg.norm(centroid - uv) < 3.0, truth.name
        assert truth.center_px == pytest.approx(tuple(uv), abs=1e-6)
        assert world.project(truth.name) == pytest.approx(tuple(uv), abs=1e-6)
        x0, y0, x1, y1 = world.project_box(truth.name)
        assert x0 <= xs.min() + 1 and y0 <= ys.min() + 1
        assert x1 >= xs.max() and y1 >= ys.max()


def test_segmentation_ids_are_the_object_bodies(world: World) -> None:
    world.place_vehicle((0.0, 0.0, 4.0), yaw=math.pi / 2)
    sim = world.render()
    seg = sim.segmentation
    assert seg.dtype == np.int32 and seg.shape == (240, 320)
    # Targets 1..3 in order, then the tunnel; 0 is the ground.
    assert sim.object_names == ("car", "drone", "brick", "tunnel")
    assert set(np.unique(seg)) == {0, 1, 2, 3, 4}
    assert sim.object_name(4) == "tunnel" and sim.object_name(0) == "ground"
    ys, xs = np.nonzero(seg == 4)
    assert np.linalg.norm([xs.mean() - world.project("tunnel")[0],
                           ys.mean() - world.project("tunnel")[1]]) < 6.0
    for k, truth in enumerate(sim.truth):
        assert truth.label == k + 1 and truth.name == world.target_names[k]
        assert truth.pixel_count == int((seg == truth.label).sum())
        # Each label's pixels are where its own body projects, not another target's.
        ys, xs = np.nonzero(seg == truth.label)
        centroid = np.array([xs.mean(), ys.mean()])
        dists = [np.linalg.norm(centroid - np.array(world.project(n))) for n in world.target_names]
        assert int(np.argmin(dists)) == k
    # The tunnel and the vehicle's own frame are not targets; colours differ per kind.
    image = sim.frame.image
    colours = [image[seg == t.label].mean(axis=0) for t in sim.truth]
    for i in range(3):
        for j in range(i + 1, 3):
            assert np.abs(colours[i] - colours[j]).max() > 40


def test_frame_metadata(world: World) -> None:
    world.place_vehicle((1.0, 2.0, 4.0), yaw=0.0)
    sim = world.render()
    frame = sim.frame
    assert frame.image.shape == (240, 320, 3) and frame.image.dtype == np.uint8
    assert frame.timestamp == world.time
    k = frame.intrinsics
    assert (k.width, k.height, k.cx, k.cy) == (320, 240, 160.0, 120.0)
    assert k.fy == pytest.approx(120.0 / math.tan(math.radians(30.0)))
    rot = quat_to_matrix(frame.camera_pose.quaternion)
    assert rot[:, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-9)  # optical axis down
    assert rot[:, 1] == pytest.approx([-1.0, 0.0, 0.0], abs=1e-9)  # image down = backward
    assert frame.camera_pose.position == pytest.approx([1.0, 2.0, 3.96])
    rgb_only = world.render(segmentation=False)
    assert rgb_only.segmentation is None and rgb_only.truth[0].pixel_count is None
    with pytest.raises(WorldError, match="without segmentation"):
        rgb_only.mask("car")


def test_tunnel_hides_a_car_inside() -> None:
    sc = make_scenario([still("car", "rc_car", [0.0, 0.0], 0.0),
                        still("beside", "rc_car", [0.0, 0.8], 0.0)],
                       tunnels=[{"name": "tunnel", "position": [0.0, 0.0]}],
                       vehicle={"start": CLEAR})
    with World(sc) as world:
        for pos in [(0.0, 0.0, 4.0), (1.2, -1.0, 4.0), (-1.5, 1.0, 3.0)]:
            world.place_vehicle(pos, yaw=0.3)
            sim = world.render()
            inside, beside = sim.truth
            assert inside.in_tunnel and inside.occluded and inside.pixel_count == 0
            assert inside.in_view  # where it is, but not seen
            assert not beside.in_tunnel and beside.pixel_count > 100
        assert world.tunnel_name("car") == "tunnel" and world.tunnel_name("beside") is None
        assert world.project("tunnel") is not None


def test_advance_frame_follows_the_camera_clock() -> None:
    sc = load_scenario("rc_car")
    with World(sc, segmentation=False) as world:
        stamps = [world.advance_frame().frame.timestamp for _ in range(31)]
        steps = np.round(np.array(stamps) / world.physics_dt).astype(int)
        expected = np.floor(np.arange(31) / sc.camera.rate_hz / world.physics_dt + 1e-6)
        assert np.array_equal(steps, expected.astype(int))
        # Moving targets are where their trajectory says at the frame's time.
        world.step_until(10.0)
        sim = world.render()
        assert sim.truth[0].pose.position == pytest.approx(
            world.target_pose("car", sim.frame.timestamp).position)
        assert np.linalg.norm(world.target_velocity("car")) == pytest.approx(1.0, abs=0.02)


def test_camera_settings_come_from_the_scenario() -> None:
    sc = make_scenario([still("brick", "brick", [0.0, 0.0])],
                       camera={"width": 640, "height": 480, "fovy_deg": 75.0})
    with World(sc) as world:
        world.place_vehicle((0.0, 0.0, 3.0))
        sim = world.render()
        assert sim.frame.image.shape == (480, 640, 3)
        assert sim.frame.intrinsics.fy == pytest.approx(240.0 / math.tan(math.radians(37.5)))
        uv = world.project("brick")
        assert uv == pytest.approx((320.0, 240.0), abs=0.5)
        assert sim.truth[0].pixel_count > 200


def test_unknown_object_names_are_errors(world: World) -> None:
    with pytest.raises(KeyError, match="no object 'carr'"):
        world.project("carr")
    with pytest.raises(KeyError, match="no target 'carr'"):
        world.target_pose("carr")


def test_segmentation_with_more_than_255_scene_geoms() -> None:
    """Segment ids then need all three colour channels; labels must stay right."""
    clutter = [{"name": f"pebble{i}", "shape": "sphere", "size": [0.03],
                "position": [-3.0 + 0.2 * (i % 30), -3.0 + 0.2 * (i // 30)]} for i in range(270)]
    sc = make_scenario([still("brick", "brick", [0.4, 0.4])], distractors=clutter)
    with World(sc) as world:
        world.place_vehicle((0.0, 0.0, 4.0))
        sim = world.render()
        # The brick is 1, every pebble has its own id after it.
        assert sim.object_names[0] == "brick" and len(sim.object_names) == 271
        labels = set(np.unique(sim.segmentation))
        assert 1 in labels and len(labels) > 200 and max(labels) <= 271
        ys, xs = np.nonzero(sim.segmentation == 1)
        centroid = np.array([xs.mean() + 0.5, ys.mean() + 0.5])
        assert np.linalg.norm(centroid - np.array(world.project("brick"))) < 3.0


def _post_scenario(height: float) -> Scenario:
    """A car with a post (a box) 0.45 m east of it; seen from 1 m east of the car, 1.8 m
    up, the post hides the car's east side, more of it the taller the post."""
    return make_scenario([still("car", "rc_car", [0.0, 0.0], 90.0)],
                         distractors=[{"name": "post", "shape": "box", "position": [0.45, 0.0],
                                       "size": [0.3, 0.6, height]}])


@pytest.mark.parametrize("height,lo,hi", [(0.3, 1.0, 1.0), (0.5, 0.6, 0.9), (0.6, 0.3, 0.6),
                                          (0.8, 0.0, 0.0)])
def test_visible_fraction_of_a_target_behind_a_box(height: float, lo: float, hi: float) -> None:
    with World(_post_scenario(height)) as world:
        world.place_vehicle((1.0, 0.0, 1.8), yaw=math.pi / 2)
        sim = world.render()
        car = sim.truth_of("car")
        assert lo <= car.visible_fraction <= hi
        if car.pixel_count:  # what it would cover, post or not
            assert car.unoccluded_pixel_count > 1000
            assert car.pixel_count == pytest.approx(car.visible_fraction
                                                    * car.unoccluded_pixel_count, abs=1)
        else:  # wholly hidden: no second render needed to know it
            assert car.unoccluded_pixel_count is None
        assert car.occluded is (car.visible_fraction < 0.5)
        assert car.hidden_by == (None if height <= 0.3 else "post")
        assert not car.in_tunnel  # no tunnel: the old test would call it unoccluded
        assert np.count_nonzero(sim.segmentation == sim.object_names.index("post") + 1) > 500


def test_visibility_outside_the_image_comes_from_rays() -> None:
    """Out of the image, a car in a tunnel is hidden and one beside it is not."""
    sc = make_scenario([still("car", "rc_car", [0.0, 0.0], 0.0),
                        still("beside", "rc_car", [0.0, 0.8], 0.0)],
                       tunnels=[{"name": "tunnel", "position": [0.0, 0.0]}],
                       vehicle={"start": CLEAR})
    with World(sc) as world:
        world.place_vehicle((0.0, 8.0, 4.0), yaw=0.0)
        sim = world.render()
        inside, beside = sim.truth
        assert inside.pixel_count == 0 and beside.pixel_count == 0
        assert inside.unoccluded_pixel_count == 0
        assert inside.visible_fraction == 0.0 and inside.occluded
        assert inside.hidden_by == "tunnel"
        assert beside.visible_fraction == 1.0 and not beside.occluded


def test_a_target_hides_another() -> None:
    """Any occluder counts: a drone hovering over a car hides it from above."""
    sc = make_scenario([still("car", "rc_car", [0.0, 0.0], 0.0),
                        still("drone", "drone", [0.0, 0.0, 1.0], 0.0)])
    with World(sc) as world:
        world.place_vehicle((0.0, 0.0, 4.0))
        car = world.render().truth_of("car")
        assert car.hidden_by == "drone"
        assert 0.0 < car.visible_fraction < 0.9


def test_the_extra_render_only_when_another_object_may_hide_the_target(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The default loop: the car alone in the image costs no second render, nor does
    the car wholly inside the tunnel; the car half in it does."""
    with World(load_scenario("rc_car")) as world:
        renderer = world.camera.renderer
        calls = []
        original = renderer.render_alone
        monkeypatch.setattr(renderer, "render_alone",
                            lambda data, label: calls.append(label) or original(data, label))
        for t, hidden, renders in ((12.0, False, 0), (25.2, False, 1), (26.0, True, 0),
                                   (27.0, False, 1)):
            world.step_until(t)
            x, y, _ = world.target_pose("car").position
            world.place_vehicle((x, y, 4.0), yaw=math.pi / 2)
            calls.clear()
            car = world.render().truth_of("car")
            assert car.occluded is hidden
            assert len(calls) == renders
            assert (car.hidden_by == "tunnel") is (t > 25.0)
