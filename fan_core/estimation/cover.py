"""What hid the target: the occluder's look where the target went under it.

A car in a tunnel, under a bridge or a canopy is predicted straight on (fan_core.estimation
.target_filter, `hide`), for a bounded time and distance (`[tracking] coast_s`, `coast_m`).
A long tunnel hides a slow car for longer than any fixed bound a user would set for a
target lost in the open (an 8 m tunnel at 1.2 m/s: 6.7 s). But while the prediction still
lies on what hid the target, the target is most likely still under it: the coast's bounds
then count from there. "On what hid it" is judged by colour: the mean colour of a patch
about the prediction's pixel, against the same patch just after the target went under,
which must be unlike the ground in the target's last complete view (`unlike_ground`: in
hue, or beyond what light alone does to its brightness).
A prediction that leaves the cover (the tunnel's exit, the canopy's edge) looks like the
ground again, and from there the usual bounds apply.

A cover long and narrow along the target's motion (a tunnel's roof: `find_passage`) says
which way the target can go under it: the follower holds the hidden prediction on its
axis, which a heading a few degrees off at the entry would otherwise leave within
seconds.

A prediction that runs out of a passage's end in view, the target not seen there, ran
ahead of it (a car that slowed or stopped inside): `CoverWatch.overran` says where it
left the cover, and the follower holds the hidden prediction there, still inside.

The cover is an identity cue too: while the prediction lies on it, the target can only
come out from under it (`CoverWatch.emerges`); a report in the open is refused and
watched, taken when it moves on as the target would, kept as a look-alike when it stays
put (`CoverWatch.refuse`). `CoverWatch` holds one track's state; the follower gives it
the colours (`ColourAt`) and the prediction.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from fan_core.types import FloatArray, ImageU8


def patch_colour(image: ImageU8, pixel: tuple[float, float],
                 radius_px: float) -> FloatArray | None:
    """Mean RGB (0-1) of the pixels whose centres lie in the square of half-width
    `radius_px` about `pixel` (at least the one under it); None when the square is not
    wholly inside the image (half a patch is half the ground's)."""
    h, w = image.shape[:2]
    u, v = pixel
    r = max(radius_px, 0.5)
    if not (math.isfinite(u) and math.isfinite(v)):
        return None
    u0, u1 = math.ceil(u - r), math.floor(u + r) + 1
    v0, v1 = math.ceil(v - r), math.floor(v + r) + 1
    if u0 < 0 or v0 < 0 or u1 > w or v1 > h:
        return None
    patch = image[v0:v1, u0:u1, :3]
    return np.asarray(patch.reshape(-1, 3).mean(axis=0), dtype=float) / 255.0


def same_cover(cover: FloatArray, colour: FloatArray, tolerance: float) -> bool:
    """Is `colour` the cover's (RMS difference over the channels, 0-1, within
    `cover_tolerance`)?"""
    rms = float(np.sqrt(np.mean((np.asarray(colour) - np.asarray(cover)) ** 2)))
    return rms <= cover_tolerance(cover, tolerance)


def cover_tolerance(cover: FloatArray, tolerance: float) -> float:
    """The RMS difference from the `cover`'s colour within which a colour is the cover's:
    `tolerance` for a cover as bright as daylit ground (_LIT) or brighter, in proportion
    below. Light scales every colour alike, so a fixed tolerance widens with the dark: at
    dusk a tunnel's roof (mean 0.11) and the grass beside it (0.07) lay 0.04 apart, the
    grass was taken for the roof, and a brick on it for the car coming out."""
    return tolerance * min(1.0, float(np.mean(cover)) / _LIT)


def same_cover_in_other_light(cover: FloatArray, colour: FloatArray, tolerance: float) -> bool:
    """Is `colour` the cover's as the light or the exposure changes it: its hue (as
    `unlike_ground` takes it) within `tolerance`, its brightness within _COVER_LIGHT_RATIO?"""
    c, k = np.asarray(cover, dtype=float), np.asarray(colour, dtype=float)
    bc, bk = float(c.mean()), float(k.mean())
    if bc <= _DARK or bk <= _DARK or max(bc, bk) > _COVER_LIGHT_RATIO * min(bc, bk):
        return False
    return _hue_off(c, bc, k, bk) <= tolerance


def unlike_ground(ground: FloatArray, colour: FloatArray, tolerance: float) -> bool:
    """Can `colour` be a cover over the `ground` (both mean RGB, 0-1), not the same ground
    in other light? Shade, a cloud's shadow or the exposure scale all channels alike, so
    the ground elsewhere keeps its hue and changes its brightness (measured under
    `paper_dino`: 1.2x brighter 1 m away, hue within 0.001): a cover differs in hue
    (chromaticity, each channel over their mean, RMS beyond `tolerance`) or is more than
    _LIGHT_RATIO brighter or darker."""
    g = np.asarray(ground, dtype=float)
    c = np.asarray(colour, dtype=float)
    bg, bc = float(g.mean()), float(c.mean())
    if bg <= _DARK or bc <= _DARK:  # black has no hue: brightness alone tells
        return max(bg, bc) > _LIGHT_RATIO * max(min(bg, bc), _DARK)
    if max(bg, bc) > _LIGHT_RATIO * min(bg, bc):
        return True
    return _hue_off(c, bc, g, bg) > tolerance


def _hue_off(a: FloatArray, brightness_a: float, b: FloatArray, brightness_b: float) -> float:
    """How far apart two colours' hues are: the RMS over the channels of each channel over
    the colour's mean brightness (chromaticity)."""
    return float(np.sqrt(np.mean((a / brightness_a - b / brightness_b) ** 2)))


ColourAt = Callable[[FloatArray], FloatArray | None]
"""A ground point (world xy) -> the mean colour of the patch about its pixel (`patch_colour`
over the cover's patch), None where it cannot be taken."""

_AFTER_S = 0.2  # the cover's colour is taken this long after the target went under
_MIN_SPEED_MPS = 0.2  # slower, "behind the target" is not a direction
_RECENT_S = 0.2  # the prediction lay on the cover this recently: it still does
_EXIT_S = 0.3  # ... and on the ground this soon after it last did: it ran out from under it
_MOVING_AFTER_S = 0.25  # a refused report's motion is judged after this long
_REACH_M = 0.3  # beyond its motion's reach (and this), a report is another object
_LIGHT_RATIO = 1.6  # light alone changes the ground's brightness by less than this
# ... and a passage's by less than this, as its roof is judged (short of _LIGHT_RATIO: a
# cover of the ground's hue differs from it in brightness by more than _LIGHT_RATIO).
_COVER_LIGHT_RATIO = 1.3
_DARK = 0.02  # mean RGB below this: too dark for a hue
_LIT = 0.25  # mean RGB of a cover in daylight, at least (0.26-0.56 in the shipped scenes)
# A passage: a cover this many times longer than wide (a tunnel's roof, not a canopy),
# no wider than this many target sizes (too narrow to turn under), its axis within this
# angle of the target's motion (driven along, not across as under a bridge's deck; a car
# at 2 m/s going in 0.7 m after a corner was estimated 30 degrees off the tunnel's axis).
_PASSAGE_RATIO = 3.0
_PASSAGE_SIZES = 4.0
_PASSAGE_COS = math.cos(math.radians(45.0))
_PASSAGE_SAMPLES = 2000  # the cover's pixels taken to the ground for its shape, at most
_PASSAGE_MIN_PIXELS = 20  # fewer of the cover in view: too little of it to have a shape
# A prediction this many target sizes beyond the last point it lay on a passage, that point
# in view and the target not seen: it ran ahead of the target (a target coming out is
# seen within a size or so of the cover's end).
_OVERRUN_SIZES = 2.0


PixelsToGround = Callable[[FloatArray], FloatArray]
"""Pixels (N x 2, u v) -> their ground points (N x 2 world xy, NaN where none)."""


@dataclass(frozen=True)
class Passage:
    """A cover the target can only drive along (a tunnel's roof seen from above): its
    axis (world xy, unit, along the target's motion), a point on it, and the spread of
    the cover across it (m, standard deviation: a uniform width w gives w / sqrt(12))."""

    centre: FloatArray
    axis: FloatArray
    across_std_m: float


def find_passage(image: ImageU8, seed_px: tuple[float, float], cover: FloatArray,
                 radius_px: float, tolerance: float, to_ground: PixelsToGround,
                 velocity: FloatArray, size_m: float) -> Passage | None:
    """The cover about `seed_px` as a passage, or None where it is not one.

    The cover is the connected region of pixels whose patch (`patch_colour` over
    `radius_px`) is the cover's colour (`same_cover`), taken to the ground; its principal
    axes give its length and width. A passage is long (_PASSAGE_RATIO), narrow against the
    target (_PASSAGE_SIZES x `size_m`) and lies along its `velocity` (_PASSAGE_COS)."""
    speed = float(np.linalg.norm(velocity))
    h, w = image.shape[:2]
    u, v = round(seed_px[0]), round(seed_px[1])
    if speed < _MIN_SPEED_MPS or not (0 <= u < w and 0 <= v < h):
        return None
    side = 2 * math.floor(max(radius_px, 0.5)) + 1
    mean = cv2.blur(image[..., :3], (side, side)).astype(np.float32) / 255.0
    rms = np.sqrt(np.mean((mean - np.asarray(cover, dtype=np.float32)) ** 2, axis=2))
    mask = (rms <= cover_tolerance(cover, tolerance)).astype(np.uint8)
    if not mask[v, u]:
        return None
    # A patch astride the cover's edge is not its colour: the edge lies up to a patch
    # beyond the mask, which the patch's own square gives back.
    mask = cv2.dilate(mask, np.ones((side, side), np.uint8))
    _, labels = cv2.connectedComponents(mask, connectivity=4)
    rows, cols = np.nonzero(labels == labels[v, u])
    if len(rows) < _PASSAGE_MIN_PIXELS:
        return None
    step = max(1, len(rows) // _PASSAGE_SAMPLES)
    pixels = np.stack([cols[::step], rows[::step]], axis=1).astype(float)
    points = to_ground(pixels)
    points = points[np.isfinite(points).all(axis=1)]
    if len(points) < _PASSAGE_MIN_PIXELS:
        return None
    centre = points.mean(axis=0)
    spread, axes = np.linalg.eigh(np.cov(points.T))  # ascending
    across, along = math.sqrt(max(float(spread[0]), 0.0)), math.sqrt(max(float(spread[1]), 0.0))
    axis = axes[:, 1]
    cos = float(axis @ velocity) / speed
    if along < _PASSAGE_RATIO * across or math.sqrt(12.0) * across > _PASSAGE_SIZES * size_m \
            or abs(cos) < _PASSAGE_COS:
        return None
    return Passage(centre, axis * math.copysign(1.0, cos), across)


@dataclass
class Seen:
    timestamp: float
    position: FloatArray


@dataclass
class CoverWatch:
    """One track's cover: the ground's colour behind the target in its complete views (and
    the target's own), the cover's colour once it went under, the last time its prediction
    lay on the cover (`covered`), and the first refusal of a report off the cover
    (`refused`)."""

    # The ground behind the target in that view, one and two target sizes back (where
    # the estimate runs ahead of the target, the first falls on the target itself).
    ground: tuple[FloatArray, ...] = ()
    target: FloatArray | None = None  # the target's own colour in that view
    hid_at: float | None = None
    cover: FloatArray | None = None
    covered: Seen | None = None
    refused: Seen | None = None
    # The cover's axis where it is a passage (world xy, unit, along the hidden motion: set
    # by whoever shapes it, `find_passage`), and whether the prediction was held back at
    # its end (`overran`): at rest there, the prediction's own motion has no direction.
    axis: FloatArray | None = None
    held: bool = False
    # Since when the prediction, off the cover, has lain in view on ground like the one
    # the target went under from (`bare_for`).
    bare: float | None = None
    # The last complete view, kept until the target hides: its ground is only needed
    # then, and taking it costs a projection (~0.2 ms) on every frame otherwise.
    _view: tuple[FloatArray, FloatArray, float, ColourAt] | None = None

    def hide(self, t: float, velocity: FloatArray | None = None) -> None:
        """The target went under something at `t`: the ground behind it in its last
        complete view, and the target itself there, are what the cover must differ from.
        "Behind" is against `velocity` where given (the direction the hidden prediction
        goes: the view's own estimate may be one of its swings, under latency near rest)."""
        if self._view is not None:
            position, seen, size_m, colour_at = self._view
            heading = seen if velocity is None else np.asarray(velocity, dtype=float)
            points = [behind(position, heading, k * size_m) for k in (1.0, 2.0)]
            colours = [None if p is None else colour_at(p) for p in points]
            if colours[0] is not None:
                self.ground = tuple(c for c in colours if c is not None)
            self.target = colour_at(position)
            self._view = None
        self.hid_at, self.cover, self.covered, self.refused = t, None, None, None
        self.axis, self.held, self.bare = None, False, None

    def see_ground(self, position: FloatArray, velocity: FloatArray, size_m: float,
                   colour_at: ColourAt) -> None:
        """A complete view: the ground a target size behind the moving target (`colour_at`
        on this view's image), taken if the target hides next."""
        self._view = (np.asarray(position, dtype=float).copy(),
                      np.asarray(velocity, dtype=float).copy(), size_m, colour_at)

    def watch(self, t: float, position: FloatArray, velocity: FloatArray, size_m: float,
              colour_at: ColourAt, tolerance: float) -> bool:
        """A frame while hidden, the prediction at `position`: the cover's colour once it is
        well under, then whether the prediction still lies on it - or beside it, up to a
        target size across its motion (a prediction straight on drifts across a tunnel's
        roof by the heading's error, the car inside does not). True on the frame the
        cover's colour is taken."""
        if self.hid_at is None:
            return False
        velocity = self._heading(velocity)
        if self.cover is None:
            colour = colour_at(position)
            # A cover that looks like the ground it hides (or like it in other light)
            # cannot be told from it; one that looks like the target is the target (lost
            # in plain view with the prediction on it).
            if colour is not None and t - self.hid_at >= _AFTER_S and self.ground and \
                    all(unlike_ground(g, colour, tolerance) for g in self.ground) and \
                    (self.target is None or unlike_ground(self.target, colour, tolerance)):
                self.cover = colour
                return True
            return False
        colours = []
        for point in across(position, velocity, size_m):
            colour = colour_at(point)
            if self._on_cover(colour, tolerance):  # the usual case: no more points taken
                self.covered = Seen(t, np.asarray(position, dtype=float).copy())
                self.bare = None
                return False
            colours.append(colour)
        if self.covered is not None and self.bare is None and \
                t - self.covered.timestamp <= _EXIT_S and \
                all(c is not None and self._like_ground(c, tolerance) for c in colours):
            self.bare = t
        return False

    def bare_for(self, t: float) -> float:
        """How long since the prediction ran out from under the cover in view, straight
        onto ground like the one the target went under from, up to a target size to
        either side (s; 0 while it lies on the cover, or did not leave it so): a target
        that came out there would be in plain view. Not where the prediction drifted off
        the cover onto something else first (a tunnel's side, out of the image)."""
        return 0.0 if self.bare is None else max(t - self.bare, 0.0)

    def overran(self, t: float, position: FloatArray, size_m: float, colour_at: ColourAt,
                tolerance: float) -> FloatArray | None:
        """A frame while hidden under a passage, the target not seen, after `watch`: has
        the prediction (at `position`) run out of the passage's end onto the ground (the
        colour of the ground the target went under from, in some light: `unlike_ground`;
        up to a target size to either side, as `watch` looks for the cover), _OVERRUN_SIZES
        target sizes along the axis beyond the last point it lay on the cover, that point
        in view too? Then the target did not come out there: it is still inside, slower
        than predicted or stopped. Returns that point (where the prediction lies on the
        cover again, now), else None. A cover that is no passage can be left by any side
        (a car that turned under a canopy), so no side says the target is still under it."""
        last, axis = self.covered, self.axis
        if self.cover is None or axis is None or last is None or last.timestamp >= t:
            return None
        ahead = float((np.asarray(position, dtype=float) - last.position) @ axis)
        if ahead < _OVERRUN_SIZES * size_m or colour_at(last.position) is None:
            return None
        # Not merely off the cover's colour: a roof in shade (under `paper_dino` 0.13 off
        # the colour taken, grey against green grass) is still the roof, and so is its
        # edge, where an estimated pose casts the prediction a target size aside.
        for point in across(position, axis, size_m):
            here = colour_at(point)
            if here is None or not self._like_ground(here, tolerance):
                return None
        self.covered = Seen(t, last.position.copy())
        self.held = True
        return last.position

    def on_cover(self, t: float) -> bool:
        """Does the hidden target's prediction lie on the cover (it did within _RECENT_S)?
        Then the target can only be seen coming out from under it (`emerges`)."""
        return self.cover is not None and self.covered is not None and \
            t - self.covered.timestamp <= _RECENT_S

    def emerges(self, t: float, position: FloatArray, velocity: FloatArray, size_m: float,
                colour_at: ColourAt, tolerance: float) -> bool:
        """May a report at `position` be the target? While the prediction lies on the
        cover the target can only be seen coming out from under it: the cover lies a
        target size behind it (against the predicted `velocity`), or, refused before, it
        has since moved on as the target would (`moves_as_predicted`). True where it
        cannot be told (no cover, the prediction off it, too slow, out of the image)."""
        if not self.on_cover(t):
            return True
        point = behind(position, self._heading(velocity), size_m)
        colour = None if point is None else colour_at(point)
        return colour is None or self._on_cover(colour, tolerance) or \
            self.moves_as_predicted(t, position, velocity, size_m) is True

    def refuse(self, t: float, position: FloatArray, velocity: FloatArray,
               size_m: float) -> bool:
        """A report `emerges` refused: remembered and watched. True when it has stayed put
        or gone elsewhere (`moves_as_predicted` False): a look-alike to avoid."""
        verdict = self.moves_as_predicted(t, position, velocity, size_m)
        if verdict is None:
            if self.refused is None or t - self.refused.timestamp >= _MOVING_AFTER_S:
                self.refused = Seen(t, np.asarray(position, dtype=float).copy())
            return False
        self.refused = None
        return not verdict

    def moves_as_predicted(self, t: float, position: FloatArray, velocity: FloatArray,
                           size_m: float) -> bool | None:
        """Has the refused report (the same object: within reach of its first refusal)
        moved along the predicted `velocity` at half its speed or more, over at least
        _MOVING_AFTER_S? True: it is the target, come out unseen while its prediction
        lagged; False: it stays put or goes elsewhere (a parked twin); None: not the same
        object, or too soon to tell."""
        first = self.refused
        speed = float(np.linalg.norm(velocity))
        if first is None or speed < _MIN_SPEED_MPS:
            return None
        dt = t - first.timestamp
        moved = np.asarray(position, dtype=float) - first.position
        if float(np.linalg.norm(moved)) > size_m + 2.0 * speed * dt + _REACH_M:
            return None
        if dt < _MOVING_AFTER_S:
            return None
        return float(moved @ velocity) / (speed * dt) >= 0.5 * speed

    def _heading(self, velocity: FloatArray) -> FloatArray:
        """The hidden motion: `velocity`, or, held at rest at the passage's end, its axis
        (at _MIN_SPEED_MPS)."""
        if not self.held or self.axis is None or \
                float(np.linalg.norm(velocity)) >= _MIN_SPEED_MPS:
            return velocity
        return self.axis * _MIN_SPEED_MPS

    def _like_ground(self, colour: FloatArray, tolerance: float) -> bool:
        """Is `colour` the ground's the target went under from, in some light?"""
        return not all(unlike_ground(g, colour, tolerance) for g in self.ground)

    def _on_cover(self, colour: FloatArray | None, tolerance: float) -> bool:
        """Is `colour` the cover's? A passage's also in other light: flown along, a
        tunnel's roof drifted 13-26 % brighter and darker under `paper_dino` (0.085-0.13
        off the colour taken), the prediction no longer lay on the cover, and a twin by
        the exit was taken while the car was still inside."""
        if colour is None or self.cover is None:
            return False
        return same_cover(self.cover, colour, tolerance) or \
            (self.axis is not None and same_cover_in_other_light(self.cover, colour, tolerance))


def behind(position: FloatArray, velocity: FloatArray, size_m: float) -> FloatArray | None:
    """The ground point `size_m` behind `position`, against `velocity` (None when that is
    too slow to have a direction)."""
    speed = float(np.linalg.norm(velocity))
    if speed < _MIN_SPEED_MPS:
        return None
    return np.asarray(position, dtype=float) - np.asarray(velocity) / speed * size_m


def across(position: FloatArray, velocity: FloatArray, size_m: float) -> list[FloatArray]:
    """`position`, then points half and one `size_m` to either side of the motion
    (`position` alone when it is too slow to have a direction)."""
    speed = float(np.linalg.norm(velocity))
    p = np.asarray(position, dtype=float)
    if speed < _MIN_SPEED_MPS:
        return [p]
    side = np.array([-velocity[1], velocity[0]]) / speed * size_m
    return [p + k * side for k in (0.0, 0.5, -0.5, 1.0, -1.0)]
