"""fan_sim.truth: targets are where their trajectories say, every object has its own
segmentation id, tunnels hold what is in them, and a target's visible fraction is the
share of it that nothing hides (a half- or quarter-hidden brick)."""

from __future__ import annotations

import numpy as np
import pytest

from fan_core.geometry import quat_to_yaw
from fan_core.types import CameraIntrinsics, Frame, Pose
from fan_sim.builders import scenario_from_targets, still_target
from fan_sim.physics import Physics, WorldError
from fan_sim.scene import target_body_name
from fan_sim.truth import OCCLUDED_BELOW, GroundTruth, SimFrame, TargetTruth
from fan_sim.world import World

EAST = {"name": "car", "kind": "rc_car",
        "motion": {"type": "path", "waypoints": [[0.0, 0.0], [10.0, 0.0]], "closed": False,
                   "interpolation": "linear", "speed_mps": 2.0, "accel_mps2": 50.0}}


def _parts(**sections: object) -> tuple[Physics, GroundTruth]:
    sc = scenario_from_targets(
        [EAST, still_target("brick", "brick", [3.0, 4.0], 90.0)],
        tunnels=[{"name": "tunnel", "position": [6.0, 0.0]}],
        distractors=[{"name": "post", "shape": "box", "position": [-3.0, 0.0],
                      "size": [0.3, 0.3, 0.5]}],
        occluders=[{"type": "box", "name": "sign", "position": [0.0, -4.0],
                    "size": [1.0, 0.2, 0.5], "elevation_m": 1.0}], **sections)
    physics = Physics(sc)
    return physics, GroundTruth(physics.model, physics.data, sc, physics.tunnels)


def test_targets_follow_their_trajectories() -> None:
    physics, truth = _parts()
    # 50 m/s^2 to 2 m/s: 0.04 s and 0.04 m of ramp, then 2 m/s east.
    pose = truth.target_pose("car", 3.0)
    assert pose.position == pytest.approx([0.04 + 2.0 * 2.96, 0.0, 0.0], abs=1e-9)
    assert quat_to_yaw(pose.quaternion) == pytest.approx(0.0, abs=1e-12)
    assert truth.target_velocity("car", 3.0) == pytest.approx([2.0, 0.0, 0.0], abs=1e-9)
    assert truth.target_velocity("brick", 3.0) == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    assert quat_to_yaw(truth.target_pose("brick", 0.0).quaternion) == pytest.approx(np.pi / 2)
    with pytest.raises(KeyError, match="no target 'bus'; targets are \\['car', 'brick'\\]"):
        truth.target_pose("bus", 0.0)


def test_placing_the_targets_moves_their_bodies_and_centres() -> None:
    physics, truth = _parts()
    truth.place_targets(3.0)
    physics.update_kinematics()
    body = physics.model.body(target_body_name("car", "rc_car")).id
    assert physics.data.xpos[body] == pytest.approx([5.96, 0.0, 0.0], abs=1e-9)
    centre = truth.object_center("car")
    corners = truth.object_corners("car")
    assert corners.shape == (8, 3)
    assert centre == pytest.approx(corners.mean(axis=0), abs=1e-12)
    assert truth.tunnel_at(centre) == "tunnel"  # the 3 m tunnel at x = 6 holds it
    truth.place_targets(0.0)
    physics.update_kinematics()
    assert truth.tunnel_at(truth.object_center("car")) is None


def test_every_object_has_its_own_segmentation_id() -> None:
    physics, truth = _parts()
    assert truth.object_names == ("car", "brick", "tunnel", "post", "sign")
    m = physics.model
    bodies = [target_body_name("car", "rc_car"), target_body_name("brick", "brick"),
              "tunnel", "post", "sign"]
    for label, body in enumerate(bodies, start=1):
        geoms = np.flatnonzero(m.body_rootid[m.geom_bodyid] == m.body(body).id)
        assert len(geoms) > 0 and np.all(truth.geom_labels[geoms] == label)
    vehicle = np.flatnonzero(m.body_rootid[m.geom_bodyid] == physics.vehicle_body_id)
    assert np.all(truth.geom_labels[vehicle] == 0)  # the vehicle is no object
    assert np.count_nonzero(truth.geom_labels) == sum(
        np.count_nonzero(m.body_rootid[m.geom_bodyid] == m.body(b).id) for b in bodies)


def _covered(size: list[float], position: list[float]) -> World:
    """A brick under the camera (1 m above it) and a plate 0.5 m up whose edges run
    through the camera's centre line: it hides exactly the part of the brick on its side
    of those edges, whatever the perspective."""
    sc = scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])],
                               camera={"width": 320, "height": 240},
                               occluders=[{"type": "box", "name": "plate", "size": size,
                                           "position": position, "elevation_m": 0.5}],
                               vehicle={"start": [-8.0, -8.0]})  # placed below
    world = World(sc)
    world.place_vehicle((0.0, 0.0, 1.04))
    return world


@pytest.mark.parametrize("size,position,fraction", [
    ([1.0, 2.0, 0.02], [0.5, 0.0], 0.5),  # x > 0: half of it
    ([1.0, 1.0, 0.02], [0.5, 0.5], 0.75),  # x > 0 and y > 0: a quarter
    ([1.0, 1.0, 0.02], [2.0, 2.0], 1.0),  # beside it: nothing
])
def test_the_visible_fraction_of_a_partly_hidden_brick(size: list[float], position: list[float],
                                                      fraction: float) -> None:
    with _covered(size, position) as world:
        brick = world.render().truth_of("brick")
    assert brick.visible_fraction == pytest.approx(fraction, abs=0.02)
    assert brick.unoccluded_pixel_count is not None and brick.unoccluded_pixel_count > 1000
    assert brick.pixel_count == pytest.approx(fraction * brick.unoccluded_pixel_count, rel=0.04)
    assert brick.hidden_by == (None if fraction == 1.0 else "plate")
    assert brick.occluded is (fraction < OCCLUDED_BELOW)


def test_the_hidden_half_is_the_plates_side() -> None:
    """The pixels the plate hides are those of the brick's east half (image top: the
    camera's y is the body's -x)."""
    with _covered([1.0, 2.0, 0.02], [0.5, 0.0]) as world:
        sim = world.render()
        u, v = world.project_point(np.zeros(3))
    rows = np.nonzero(sim.mask("brick"))[0]
    assert rows.min() >= int(v) - 1  # nothing of it above the centre row
    assert sim.object_name(int(sim.segmentation[int(v) - 5, int(u)])) == "plate"


def _truth(fraction: float) -> TargetTruth:
    pose = Pose(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    return TargetTruth(name="car", kind="rc_car", label=1, pose=pose, center_px=None,
                       in_view=False, in_tunnel=False, pixel_count=None,
                       visible_fraction=fraction)


@pytest.mark.parametrize("fraction,occluded", [(0.0, True), (0.4999, True), (0.5, False),
                                               (1.0, False)])
def test_occluded_below_half_visible(fraction: float, occluded: bool) -> None:
    assert _truth(fraction).occluded is occluded


def test_a_frame_without_segmentation_has_no_masks() -> None:
    k = CameraIntrinsics.from_fovy(60.0, 32, 24)
    frame = Frame(image=np.zeros((24, 32, 3), np.uint8), timestamp=0.0, intrinsics=k)
    sim = SimFrame(frame=frame, segmentation=None, truth=(_truth(1.0),),
                   object_names=("car", "tunnel"))
    assert sim.object_name(0) == "ground" and sim.object_name(2) == "tunnel"
    assert sim.truth_of("car").label == 1
    with pytest.raises(WorldError, match="segmentation=True"):
        sim.mask("car")
    with pytest.raises(KeyError, match="no target 'bus'"):
        sim.truth_of("bus")
