"""fan_sim.camera: world points land on the pixels a pinhole camera under the vehicle puts
them (worked out by hand from scenes/quadrotor.xml's mount), boxes are clipped, points
behind the camera project nowhere, and the pose is the mount's (rigid or on a gimbal)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.geometry import matrix_to_quat, quat_to_matrix, yaw_to_quat
from fan_sim.builders import scenario_from_targets, still_target
from fan_sim.camera import SimCamera
from fan_sim.physics import Physics

W, H = 640, 480
F = 0.5 * H / math.tan(math.radians(30.0))  # fovy 60 deg
DEPTH = 4.0  # the camera hangs 0.04 m under the body: a body at 4.04 m sees the ground at 4 m
BODY_Z = DEPTH + 0.04


def parts(mount: dict | None = None) -> tuple[Physics, SimCamera]:
    camera: dict = {"width": W, "height": H}
    if mount is not None:
        camera["mount"] = mount
    sc = scenario_from_targets([still_target("brick", "brick", [9.0, 9.0])], camera=camera)
    physics = Physics(sc, external_motors=True)
    return physics, SimCamera(physics.model, physics.data, sc,
                              np.zeros(physics.model.ngeom, dtype=np.int32))


def expected_pixel(yaw: float, dx: float, dy: float, depth: float) -> tuple[float, float]:
    """A level body at heading `yaw`: the camera's x is the body's -y, its y the body's
    -x, and it looks down; (dx, dy) is the point's world offset from the camera."""
    bx = math.cos(yaw) * dx + math.sin(yaw) * dy  # the offset in the body frame
    by = -math.sin(yaw) * dx + math.cos(yaw) * dy
    return W / 2 + F * -by / depth, H / 2 + F * -bx / depth


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, math.radians(-30.0)])
@pytest.mark.parametrize("offset", [(0.0, 0.0), (1.0, 0.5), (-1.5, 0.25), (0.3, -2.0)])
def test_a_ground_point_projects_to_the_pinhole_pixel(yaw: float,
                                                      offset: tuple[float, float]) -> None:
    physics, camera = parts()
    physics.place_vehicle((2.0, -1.0, BODY_Z), yaw=yaw)
    point = np.array([2.0 + offset[0], -1.0 + offset[1], 0.0])
    uv = camera.project_point(point)
    assert uv is not None
    assert uv == pytest.approx(expected_pixel(yaw, *offset, DEPTH), abs=1e-9)


def test_the_optical_axis_is_the_principal_point_at_any_height() -> None:
    physics, camera = parts()
    physics.place_vehicle((0.0, 0.0, 7.54), yaw=1.0)
    assert camera.project_point(np.array([0.0, 0.0, 0.0])) == pytest.approx((W / 2, H / 2),
                                                                           abs=1e-9)
    np.testing.assert_allclose(camera.position(), [0.0, 0.0, 7.5], atol=1e-12)


@pytest.mark.parametrize("point", [(0.0, 0.0, 5.0),  # above the camera: behind it
                                   (0.0, 0.0, BODY_Z - 0.04),  # in its optical centre
                                   (9.0, 0.0, 0.0),  # far outside the image
                                   (0.0, 3.1, 0.0)])  # just beyond the left edge (u = -2.2)
def test_points_behind_or_outside_project_nowhere(point: tuple[float, float, float]) -> None:
    physics, camera = parts()
    physics.place_vehicle((0.0, 0.0, BODY_Z))
    assert camera.project_point(np.array(point)) is None


def test_a_square_on_the_ground_gives_its_box_clipped_to_the_image() -> None:
    physics, camera = parts()
    physics.place_vehicle((0.0, 0.0, BODY_Z))
    square = np.array([[x, y, 0.0] for x in (-0.5, 0.5) for y in (-0.25, 0.25)])
    half_u, half_v = F * 0.25 / DEPTH, F * 0.5 / DEPTH
    assert camera.project_box(square) == pytest.approx(
        (W / 2 - half_u, H / 2 - half_v, W / 2 + half_u, H / 2 + half_v), abs=1e-9)
    # Shifted 3 m to the south (-y: the image's right), it leaves through the right edge.
    box = camera.project_box(square - [0.0, 3.0, 0.0])
    assert box is not None
    assert box[0] == pytest.approx(W / 2 + F * 2.75 / DEPTH, abs=1e-9) and box[2] == W
    assert camera.project_box(square - [0.0, 9.0, 0.0]) is None  # wholly outside
    assert camera.project_box(square + [0.0, 0.0, 6.0]) is None  # behind the camera


def test_image_boxes_carry_the_depths_and_cover_the_image_when_behind() -> None:
    physics, camera = parts()
    physics.place_vehicle((0.0, 0.0, BODY_Z))
    near = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.5]])  # depths 4 and 3.5
    behind = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 5.0]])
    boxes = camera.image_boxes(np.stack([near, behind]))
    x0, y0, x1, y1, z0, z1 = boxes[0]
    assert (z0, z1) == pytest.approx((3.5, 4.0), abs=1e-12)
    assert (x0, x1) == pytest.approx((W / 2, W / 2), abs=1e-9)
    assert (y0, y1) == pytest.approx((H / 2 - F / 3.5, H / 2), abs=1e-9)
    assert list(boxes[1, :4]) == [-np.inf, -np.inf, np.inf, np.inf]


def test_the_pose_is_the_mounts_on_a_tilted_body() -> None:
    physics, camera = parts()
    q = np.array([0.97, 0.12, -0.2, 0.08])
    q /= np.linalg.norm(q)
    physics.place_vehicle((1.0, 2.0, 3.0), quaternion=q)
    want = physics.mount.camera_pose(np.array([1.0, 2.0, 3.0]), q)
    got = camera.pose()
    np.testing.assert_allclose(got.position, want.position, atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(got.quaternion), quat_to_matrix(want.quaternion),
                               atol=1e-12)


def test_a_gimbal_keeps_the_camera_level_under_a_tilted_body() -> None:
    """Aimed by the physics' gimbal, the camera looks straight down at the body's heading:
    a ground point lands on the level camera's pixel."""
    physics, camera = parts({"type": "gimbal", "time_constant_s": 0.0})
    yaw = 0.4
    tilt = np.array([math.cos(0.1), math.sin(0.1), 0.0, 0.0])  # 11.5 deg of roll
    q = quat_to_matrix(yaw_to_quat(yaw)) @ quat_to_matrix(tilt)
    physics.place_vehicle((0.0, 0.0, BODY_Z), quaternion=matrix_to_quat(q))
    physics.aim_camera()
    physics.update_kinematics()
    c = camera.position()
    level = quat_to_matrix(yaw_to_quat(yaw)) @ physics.mount.rotation
    np.testing.assert_allclose(quat_to_matrix(camera.pose().quaternion), level, atol=1e-12)
    point = c + np.array([1.0, 0.5, -c[2]])
    assert camera.project_point(point) == pytest.approx(
        expected_pixel(yaw, 1.0, 0.5, float(c[2])), abs=1e-9)
