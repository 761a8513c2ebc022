"""The cover: patch means, the image's border, the tolerance, the motion of a refused report."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.control.servo import CameraMount
from fan_core.estimation.cover import (
    CoverWatch,
    Seen,
    cover_tolerance,
    find_passage,
    patch_colour,
    same_cover,
    same_cover_in_other_light,
    unlike_ground,
)
from fan_core.estimation.measurement import ground_points, project_ground
from fan_core.geometry import yaw_to_quat
from fan_core.types import CameraIntrinsics


def _image() -> np.ndarray:
    image = np.zeros((40, 60, 3), np.uint8)
    image[:, :30] = (255, 0, 0)
    image[:, 30:] = (0, 0, 255)
    return image


@pytest.mark.parametrize("pixel,radius,expected", [
    ((10.0, 20.0), 3.0, (1.0, 0.0, 0.0)),         # inside the red half
    ((45.0, 20.0), 3.0, (0.0, 0.0, 1.0)),         # inside the blue half
    ((29.0, 20.0), 2.0, (0.6, 0.0, 0.4)),         # astride: 3 of 5 columns red
    ((10.0, 20.0), 0.2, (1.0, 0.0, 0.0)),         # a radius under a pixel is one pixel's
])
def test_patch_colour_is_the_mean_rgb_of_the_square(pixel, radius, expected):
    np.testing.assert_allclose(patch_colour(_image(), pixel, radius), expected, atol=1e-9)


@pytest.mark.parametrize("pixel", [(1.0, 20.0), (58.5, 20.0), (10.0, 0.5), (10.0, 39.0),
                                   (-5.0, 20.0), (math.nan, 20.0), (10.0, math.inf)])
def test_a_patch_not_wholly_in_the_image_has_no_colour(pixel):
    assert patch_colour(_image(), pixel, 3.0) is None


@pytest.mark.parametrize("delta,tolerance,same", [
    (0.0, 0.06, True), (0.05, 0.06, True), (0.07, 0.06, False), (0.3, 0.06, False),
    (0.3, 0.5, True),
])
def test_same_cover_is_an_rms_difference_within_the_tolerance(delta, tolerance, same):
    cover = np.array([0.7, 0.7, 0.76])
    assert same_cover(cover, cover + delta, tolerance) is same


@pytest.mark.parametrize("colour,same", [
    ((0.106, 0.108, 0.111), True),  # the roof 5 % darker further on
    ((0.075, 0.089, 0.059), False),  # the grass beside it: 0.042 off, within 0.06
    ((0.150, 0.024, 0.022), False),  # the car
])
def test_a_dark_cover_has_a_tolerance_in_proportion(colour, same):
    """At dusk a tunnel's roof is a fifth as bright as by day: a fixed RMS tolerance took
    the grass beside it for the roof (a brick on it for the car coming out)."""
    roof = np.array([0.112, 0.114, 0.117])
    assert same_cover(roof, np.array(colour), 0.06) is same


@pytest.mark.parametrize("cover,tolerance", [((0.7, 0.7, 0.76), 0.06), ((0.25, 0.25, 0.25), 0.06),
                                             ((0.1, 0.1, 0.1), 0.024), ((0.0, 0.0, 0.0), 0.0)])
def test_the_tolerance_holds_for_a_daylit_cover_and_shrinks_with_the_dark(cover, tolerance):
    assert cover_tolerance(np.array(cover), 0.06) == pytest.approx(tolerance)


@pytest.mark.parametrize("dt,moved,verdict", [
    (0.3, (0.3, 0.0), True),     # on along the prediction at its speed: the target
    (0.3, (0.12, 0.02), False),  # 0.4 of its speed: not the target
    (0.3, (0.0, 0.0), False),    # stays put: a parked twin
    (0.3, (0.0, 0.3), False),    # across the predicted motion
    (0.1, (0.1, 0.0), None),     # too soon to tell
    (0.3, (3.0, 0.0), None),     # beyond its reach: another object
])
def test_a_report_refused_off_the_cover_is_judged_by_its_motion(dt, moved, verdict):
    """A report refused while the prediction lies on the cover (nothing of the cover
    behind it) is the target after all when it moves on as the target is predicted to
    (it came out unseen while its prediction lagged), a look-alike when it does not."""
    watch = CoverWatch(refused=Seen(10.0, np.zeros(2)))
    velocity = np.array([1.0, 0.0])
    assert watch.moves_as_predicted(10.0 + dt, np.array(moved), velocity, 0.3) is verdict
    if verdict is not None:  # refusing it again settles it: a look-alike unless it moved on
        assert watch.refuse(10.0 + dt, np.array(moved), velocity, 0.3) is (not verdict)


GRASS = np.array([0.347, 0.430, 0.318])


@pytest.mark.parametrize("colour,unlike", [
    (GRASS, False),
    (GRASS * 1.2, False),  # the same grass 1 m away under paper_dino's light drift
    (GRASS * 0.7, False),  # in a cloud's shadow
    (GRASS * 1.7, True),  # brighter than light alone makes it
    (GRASS * 0.55, True),
    (np.array([0.692, 0.692, 0.757]), True),  # the tunnel's roof
    (np.array([0.43, 0.43, 0.43]), True),  # grey, as bright as the grass: another hue
    (np.array([0.35, 0.41, 0.33]), False),  # a hue within the tolerance
])
def test_a_cover_differs_from_the_ground_in_hue_or_beyond_what_light_does(
        colour: np.ndarray, unlike: bool) -> None:
    assert unlike_ground(GRASS, colour, 0.06) is unlike


@pytest.mark.parametrize("ground,colour,unlike", [
    (np.zeros(3), np.zeros(3), False),  # black on black
    (np.zeros(3), np.full(3, 0.3), True),  # a lit cover over a black ground
    (np.full(3, 0.01), np.full(3, 0.015), False),
])
def test_black_has_no_hue_only_brightness(ground: np.ndarray, colour: np.ndarray,
                                          unlike: bool) -> None:
    assert unlike_ground(ground, colour, 0.06) is unlike


@pytest.mark.parametrize("colour,same", [
    ((0.743, 0.734, 0.761), True),  # a tunnel's roof 13 % brighter further on (paper_dino)
    ((0.516, 0.548, 0.549), True),  # ... and 20 % darker
    ((0.347, 0.43, 0.318), False),  # the grass
    ((0.95, 0.97, 1.0), False),  # 1.45x brighter: beyond what light does to the cover
    ((0.01, 0.01, 0.01), False),  # black has no hue
])
def test_the_cover_in_other_light_keeps_its_hue(colour, same):
    roof = np.array([0.641, 0.658, 0.689])
    assert not same_cover(roof, np.array(colour), 0.06)  # by RMS alone none is the roof
    assert same_cover_in_other_light(roof, np.array(colour), 0.06) is same


@pytest.mark.parametrize("passage", [True, False])
def test_only_a_passages_roof_is_seen_in_other_light(passage):
    """Flown along, a tunnel's roof drifts brighter: still the cover where it is a passage;
    a cover of unknown shape (a canopy, whose edge a turning car comes out by) keeps the
    plain tolerance."""
    roof, brighter = np.array([0.641, 0.658, 0.689]), np.array([0.743, 0.734, 0.761])

    def colour_of(xy):
        if 0.1 < xy[0] < 1.0:
            return roof
        return brighter if xy[0] >= 1.0 else GRASS
    watch = CoverWatch()
    v = np.array([1.0, 0.0])
    watch.see_ground(np.zeros(2), v, 0.3, colour_of)
    watch.hide(0.0)
    watch.watch(0.3, 0.3 * v, v, 0.3, colour_of, 0.06)  # the cover's colour taken
    assert watch.cover is not None
    watch.axis = v if passage else None
    watch.watch(0.5, 0.5 * v, v, 0.3, colour_of, 0.06)  # on the roof as it was
    watch.watch(1.5, 1.5 * v, v, 0.3, colour_of, 0.06)
    assert watch.covered is not None
    assert (watch.covered.timestamp == 1.5) is passage


def _hidden_watch(colour_of, position=(0.0, 0.0), velocity=(1.0, 0.0), size_m=0.3):
    """A CoverWatch whose last complete view was at `position`, moving at `velocity`, on a
    ground whose colour at a point is `colour_of(xy)`; hidden at t = 0 and watched at the
    prediction 0.3 s on (1 m/s: 0.3 m ahead)."""
    watch = CoverWatch()
    p, v = np.array(position, float), np.array(velocity, float)
    watch.see_ground(p, v, size_m, colour_of)
    watch.hide(0.0)
    for t in (0.1, 0.3):
        watch.watch(t, p + v * t, v, size_m, colour_of, 0.06)
    return watch


ROOF = np.array([0.69, 0.70, 0.72])
CAR = np.array([0.65, 0.17, 0.16])
SHADE = np.array([0.08, 0.08, 0.09])


@pytest.mark.parametrize("name,colour_of,cover", [
    # The tunnel's roof from 0.1 m ahead of the last complete view: a cover.
    ("roof ahead", lambda xy: ROOF if xy[0] > 0.1 else GRASS, True),
    # Grass all round, 1.2x brighter ahead (other light): no cover.
    ("brighter grass", lambda xy: GRASS * 1.2 if xy[0] > 0.1 else GRASS, False),
    # The estimate ran ahead of the car (paper_dino): a target size behind it is the car
    # itself, the estimate's own patch half car, half grass, two sizes behind the grass;
    # the grass ahead is no cover.
    ("car behind", lambda xy: CAR if -0.45 < xy[0] < -0.15 else
     (0.5 * (CAR + GRASS) if abs(xy[0]) < 0.1 else GRASS), False),
    # The prediction lies on the target itself (lost in plain view): no cover.
    ("on the target", lambda xy: CAR if abs(xy[0] - 0.3) < 0.2 or abs(xy[0]) < 0.1
     else GRASS, False),
])
def test_the_cover_is_unlike_the_ground_behind_and_the_target(name, colour_of, cover):
    assert (_hidden_watch(colour_of).cover is not None) is cover, name



@pytest.mark.parametrize("hidden_velocity,cover", [
    (None, False),  # behind the view's own estimate: near rest, no direction, no ground
    ((1.2, 0.0), True),  # behind the hidden prediction's heading: the grass, so a cover
])
def test_the_ground_is_taken_behind_the_direction_the_target_went_under(hidden_velocity,
                                                                       cover):
    """Under latency the last complete view's estimate may be one of its swings, near
    rest (`paper_dino`: 0.14 m/s for a 1.2 m/s car going under a diagonal tunnel); the
    prediction goes on at the steady velocity, and so is the ground taken behind it."""
    def colour_of(xy):
        return ROOF if xy[0] > 0.1 else GRASS
    watch = CoverWatch()
    watch.see_ground(np.zeros(2), np.array([0.1, 0.1]), 0.3, colour_of)
    watch.hide(0.0, None if hidden_velocity is None else np.array(hidden_velocity))
    for t in (0.1, 0.3):
        watch.watch(t, np.array([1.2 * t, 0.0]), np.array([1.2, 0.0]), 0.3, colour_of, 0.06)
    assert (watch.cover is not None) is cover

# -- the cover's shape: a passage ------------------------------------------------------

K = CameraIntrinsics.from_fovy(60.0, 320, 240)
POSE = CameraMount.downward().camera_pose(np.array([0.3, -0.2, 4.0]), yaw_to_quat(0.4))


def _roof_image(inside, noise: float = 0.0) -> np.ndarray:
    """The ground seen from 4 m: ROOF where `inside(x, y)` (arrays of world xy), grass
    elsewhere, with Gaussian pixel noise of `noise` (0-1) standard deviation."""
    v, u = np.mgrid[0:K.height, 0:K.width]
    xy = ground_points(np.stack([u.ravel(), v.ravel()], axis=1).astype(float), K, POSE)
    on = inside(xy[:, 0], xy[:, 1]).reshape(K.height, K.width)
    image = np.where(on[..., None], ROOF, GRASS) + \
        np.random.default_rng(0).normal(0.0, noise, (K.height, K.width, 3))
    return (np.clip(image, 0.0, 1.0) * 255.0).round().astype(np.uint8)


def _rectangle(length: float, width: float, yaw_deg: float, centre=(0.5, 0.1)):
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))

    def inside(x, y):
        dx, dy = x - centre[0], y - centre[1]
        return (np.abs(c * dx + s * dy) <= length / 2) & (np.abs(-s * dx + c * dy) <= width / 2)
    return inside


def _passage(inside, seed=(0.5, 0.1), heading_deg: float = 20.0, noise: float = 0.0):
    a = math.radians(heading_deg)
    pixel = project_ground(np.array(seed), K, POSE)
    assert pixel is not None
    return find_passage(_roof_image(inside, noise), pixel, ROOF, 2.0, 0.06,
                        lambda px: ground_points(px, K, POSE), np.array([math.cos(a),
                                                                         math.sin(a)]), 0.3)


@pytest.mark.parametrize("noise", [0.0, 0.03])
@pytest.mark.parametrize("heading_deg,sign", [(20.0, 1.0), (35.0, 1.0), (58.0, 1.0),
                                              (200.0, -1.0)])
def test_a_tunnels_roof_driven_along_is_a_passage(heading_deg, sign, noise):
    """A 6 x 0.72 m roof at 20 deg, partly out of the image: its axis, along the motion
    (a car driving the other way gets it reversed; one whose estimate lags a corner
    just before, 38 deg off), and its width's spread."""
    got = _passage(_rectangle(6.0, 0.72, 20.0), heading_deg=heading_deg, noise=noise)
    assert got is not None
    axis = sign * np.array([math.cos(math.radians(20.0)), math.sin(math.radians(20.0))])
    assert math.degrees(math.acos(min(float(got.axis @ axis), 1.0))) < 1.5
    assert got.across_std_m == pytest.approx(0.72 / math.sqrt(12.0), rel=0.1)
    normal = np.array([-axis[1], axis[0]])
    assert abs(float(normal @ (got.centre - np.array([0.5, 0.1])))) < 0.03


@pytest.mark.parametrize("name,inside,seed,heading_deg", [
    # a bridge's deck, driven under across its span, or nearly so
    ("across", _rectangle(6.0, 0.72, 20.0), (0.5, 0.1), 110.0),
    ("diagonally", _rectangle(6.0, 0.72, 20.0), (0.5, 0.1), 70.0),
    # a canopy: round
    ("round", lambda x, y: (x - 0.5) ** 2 + (y - 0.1) ** 2 <= 1.0, (0.5, 0.1), 20.0),
    # a roof of 2 m: wide enough for a 0.3 m car to turn under
    ("wide", _rectangle(6.0, 2.0, 20.0), (0.5, 0.1), 20.0),
    # the prediction is not on it
    ("off it", _rectangle(6.0, 0.72, 20.0), (0.5, 1.5), 20.0),
])
def test_what_is_no_passage(name, inside, seed, heading_deg):
    assert _passage(inside, seed=seed, heading_deg=heading_deg) is None, name


# -- a prediction that ran out from under the cover ------------------------------------

def _watched_through(exit_x: float = 2.0, speed: float = 1.7, in_view=lambda xy: True,
                     passage: bool = True, band_m: float = 0.0):
    """A CoverWatch over a 0.72 m wide roof from x = 0.1 to `exit_x` (grass elsewhere),
    hidden at t = 0 and watched every 1/30 s at a prediction going on at `speed` along x,
    held at rest where `overran` says; `in_view(xy)`: whether a point's colour can be taken. Returns
    the watch and what `overran` said on each frame (t, point or None). `passage`: the
    roof is known as one (its axis x), else a cover of unknown shape. `band_m`: a dark
    band that wide past the roof's end (a tunnel's side in shade), neither roof nor grass."""
    def colour_of(xy):
        if not in_view(xy):
            return None
        if 0.1 < xy[0] < exit_x and abs(xy[1]) < 0.36:
            return ROOF
        return SHADE if exit_x <= xy[0] < exit_x + band_m else GRASS
    watch = CoverWatch()
    p, v = np.zeros(2), np.array([speed, 0.0])
    watch.see_ground(p, v, 0.3, colour_of)
    watch.hide(0.0)
    watch.axis = np.array([1.0, 0.0]) if passage else None
    said = []
    for k in range(1, 90):
        t = k / 30.0
        p = p + v / 30.0
        watch.watch(t, p, v, 0.3, colour_of, 0.06)
        point = watch.overran(t, p, 0.3, colour_of, 0.06)
        said.append((t, point))
        if point is not None:  # held there, at rest (TargetFilter.hold)
            p, v = point.copy(), np.zeros(2)
    return watch, said


def test_a_prediction_run_out_from_under_the_cover_in_view_is_held_at_its_edge():
    """The prediction leaves the roof at its exit (x = 2 m) and the target is not seen
    there: 2 target sizes beyond the last point on the roof (0.6 m, 0.35 s at 1.7 m/s),
    that point is given back, once, and the prediction held there lies on the roof from
then on (the coast goes on); a report at the exit
    with the roof behind it then comes out from under it though the held prediction is
    at rest, one in the open beside it does not."""
    watch, said = _watched_through()
    held = [(t, p) for t, p in said if p is not None]
    assert len(held) == 1
    t, point = held[0]
    assert 1.95 <= point[0] < 2.0 + 0.3 and point[1] == 0.0
    assert 2.0 + 0.6 <= 1.7 * t <= 2.0 + 0.3 + 0.6 + 1.7 / 30.0
    # Held at the roof's edge, the prediction lies on it from then on: the coast goes on.
    assert watch.covered is not None and watch.covered.timestamp == said[-1][0]
    assert watch.covered.position[0] == point[0]
    def colour_of(xy):
        return ROOF if 0.1 < xy[0] < 2.0 and abs(xy[1]) < 0.36 else GRASS
    at_rest = np.zeros(2)
    assert watch.emerges(t + 0.1, np.array([2.2, 0.0]), at_rest, 0.3, colour_of, 0.06)
    assert not watch.emerges(t + 0.1, np.array([2.2, 0.8]), at_rest, 0.3, colour_of, 0.06)


def test_a_prediction_run_out_of_view_is_not_held():
    """The prediction runs out of the image while on the roof: the target may be under
    the roof's part out of view, or have come out there unseen; nothing is held."""
    _, said = _watched_through(in_view=lambda xy: xy[0] < 1.5)
    assert all(p is None for _, p in said)


def test_a_prediction_still_on_the_cover_is_not_held():
    _, said = _watched_through(exit_x=10.0)
    assert all(p is None for _, p in said)


def test_a_cover_that_is_no_passage_holds_nothing():
    """A canopy or a bridge's deck can be left by any side: the prediction leaving it
    says nothing of where the target is (measured: a prediction off a bridge's side,
    held there, while the car came out at the deck's end 1.7 m away)."""
    _, said = _watched_through(passage=False)
    assert all(p is None for _, p in said)


@pytest.mark.parametrize("passage", [False, True])
def test_a_prediction_run_out_from_under_the_cover_in_view_lies_bare(passage):
    """Off the roof's end (x = 2 m, 1.7 m/s: 1.18 s) on the grass in view, the prediction
    lies bare from the first frame that has it (and a target size to either side) off the
    roof; on a passage `overran` holds it back on the roof instead, so it never does."""
    watch, said = _watched_through(passage=passage)
    t_end = said[-1][0]
    if passage:
        assert watch.bare_for(t_end) == 0.0
        return
    bare_since = t_end - watch.bare_for(t_end)
    assert 2.0 / 1.7 <= bare_since <= 2.0 / 1.7 + 1.0 / 30.0
    assert watch.covered is not None and watch.covered.position[0] < 2.0


@pytest.mark.parametrize("name,kwargs", [
    ("still on the roof", {"exit_x": 10.0}),
    ("off the roof out of view", {"in_view": lambda xy: xy[0] < 1.9, "passage": False}),
])
def test_a_prediction_not_seen_off_the_cover_does_not_lie_bare(name, kwargs):
    watch, said = _watched_through(**kwargs)
    assert watch.bare_for(said[-1][0]) == 0.0, name


@pytest.mark.parametrize("band_m,bare", [(0.0, True), (0.3, True), (1.0, False)])
def test_only_a_prediction_run_straight_from_the_cover_onto_the_ground_lies_bare(band_m, bare):
    """A dark band `band_m` wide (a tunnel's side in shade: neither the roof nor the
    ground) between the roof's end (x = 2 m) and the grass: crossed within 0.3 s at 1.7
    m/s, the prediction ran out from under the roof; 1 m wide (0.59 s), it drifted off it
    onto something else, and where it then meets the grass says nothing of the target."""
    watch, said = _watched_through(passage=False, band_m=band_m)
    assert (watch.bare_for(said[-1][0]) > 0.0) is bare
