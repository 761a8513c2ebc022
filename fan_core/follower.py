"""The follower: frames in, velocity commands out, through perception and a world-frame
estimate of the target.

States (see `FollowerState`):

    IDLE --start()--> TAKEOFF --vehicle holds at altitude--> ACQUIRE
    ACQUIRE --target detected--> FOLLOW --target lost--> LOST --re-detected--> FOLLOW
    any airborne state --finish()--> LANDING --touchdown--> DONE
    any state --vehicle FAILSAFE--> FAILSAFE (the follower stops commanding)

Each frame: the camera pose from the vehicle's state and the `CameraMount` (on every
path: simulation, SITL, hardware); the target estimator (fan_core.estimation, a Kalman
filter of the target's ground position and velocity) predicted to the frame's time and
projected into the image as a `TargetPrior`, which tells perception where to look and
which candidates can be the target (its motion gate) and which are known look-alikes;
the measurement (the tilt-corrected ray through the mask centroid, met with the target's
plane) gated by the same estimate and fused; then the servo on the estimated offset,
with the estimated velocity as feedforward (where the reports are clean and dense, from a
second estimate fed their measured noise, which follows a turn sooner than the gates'
noise model lets the first) and the tilt budget that keeps the target in
view (fan_core.control.view), released for a catch-up where holding the target in view
would keep the follower behind it (fan_core.control.catch_up). When perception's results
come `[servo] plan_min_period_s` or more apart, each command carries a plan: the servo's
velocities along the prediction until the next result is due, which the vehicle flies in
the meantime.

While the target is lost (and on a frame where the tracker misses it), the follower flies
along the predicted track (`FollowerStep.predicted`) for at most `[tracking] coast_s` and
`coast_m` since the last sighting - for a hidden target, since its prediction last lay on
what hid it (a long tunnel's roof, along whose axis it is held: fan_core.estimation.cover);
beyond that it hovers at the follow altitude - a zero-velocity setpoint, not a mode
change, so PX4 stays in OFFBOARD - and re-detection searches the whole frame, still
refusing the look-alikes it knows. A measurement that the motion gate refuses is counted
(`FollowerStep.rejected`, `Follower.rejected_jumps`) and not followed - unless it lies
where the target was last seen, half a second ago at most: the target stopped harder than
its prediction could (the prior's rest gate, `TargetPrior.rest_px`). A moving target
taken again off its prediction after it hid is on probation: a report that stays put is
a look-alike at rest, and the track goes back to what it was (`Follower._put_on_probation`).
docs/tracking.md describes all of it.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Protocol

import numpy as np

from fan_core.config import ServoConfig, TrackingConfig
from fan_core.control.catch_up import outlook, worth_release
from fan_core.control.mount import GimbalModel
from fan_core.control.servo import (
    CameraMount,
    PlanLimit,
    Servo,
    lagged_step,
    turn_feedforward,
)
from fan_core.control.view import ViewBudget
from fan_core.estimation.cover import CoverWatch, find_passage, patch_colour
from fan_core.estimation.measurement import (
    ground_measurement,
    ground_point,
    ground_points,
    ground_scale,
    pixels_per_metre,
    project_covariance,
)
from fan_core.estimation.target_filter import (
    FilterParams,
    GroundMeasurement,
    TargetEstimate,
    TargetFilter,
)
from fan_core.estimation.vehicle_history import ClockMap, VehicleHistory
from fan_core.perception.detection.masks import describe_mask, touches_border
from fan_core.perception.pipeline import PerceptionState
from fan_core.perception.prior import Lookalike, TargetPrior
from fan_core.types import (
    CameraIntrinsics,
    Detections,
    FlightMode,
    FloatArray,
    Frame,
    ImageU8,
    Pose,
    VehicleState,
    VelocityCommand,
)
from fan_core.vehicle.base import MAX_PLAN_S, Vehicle

_DEFAULT_TRACKING = TrackingConfig()
_MAX_LOOKALIKES = 8
_LOOKALIKE_UNSEEN_CHECKS = 2  # unseen this many looks' time, a look-alike is hidden
_FF_MAX_NOISE_M = 0.01  # the feedforward's own estimate on reports cleaner than this (m)
_FF_MAX_PERIOD_S = 0.05  # ... and coming at least this often
_WHITE_SPAN_S = 0.2  # three reports within this span measure the white noise
_WHITE_RATE = 0.1  # weight of each residual in its running mean
_WHITE_MIN_N = 10  # residuals before the noise is known
_WHITE_MIN_SCALE = 0.01  # the measured noise is taken down to this share of the model's
_STOP_WITHIN_S = 0.5  # a refused report where the target was seen this recently: it stopped
_CLEAN_WITHIN_S = 1.0  # a complete view older than this before a loss is not used
_MAX_ACCEL_MPS2 = 10.0  # beyond a car's braking, a drone's 35 degree tilt (7 m/s^2)
_VELOCITY_SLACK_MPS = 1.0  # the estimate's velocity swings this much under paper_dino
_MANOEUVRE_RATE = 0.5  # weight of each innovation in the manoeuvre detector's running mean
# A smaller bias is the mask's centroid sliding over a 3-D target as the tilted view turns
# (its top and a side: up to 0.1 m on the RC car under paper_dino), not a manoeuvre.
_MANOEUVRE_MIN_M = 0.15
_STEADY_S = 1.0  # the complete views' velocities averaged for a hidden target's motion
_STEADY_OFF = 0.3  # m/s, and this share of the average: the last estimate is off it
_STEADY_SPEED_OFF = 0.08  # the last speed off the mean by this share (at least 1 m/s's)
# A steady turn in those views: at least this many, at this mean speed (slower, the
# headings are the estimate's noise), their headings this close (RMS, rad) to a line in
# time, turning at least this fast (rad/s).
_TURN_MIN_VIEWS = 8
_TURN_MIN_SPEED_MPS = 0.3
_TURN_MAX_RESIDUAL = math.radians(10.0)
_TURN_MIN_RATE = math.radians(10.0)
_LEAD_WINDOW = 15  # frames over which perception's period is averaged
_MAX_LEAD_S = 2.0  # frames further apart are a pause, not perception's period
_PLAN_STEP_S = 0.1  # between a plan's commands
_PLAN_SPAN = 1.25  # a plan covers this many perception periods (a late result included)
_DETECT_WINDOW = 5  # detector frames over which a re-detection's cost is averaged
_HELD_MPS = 0.05  # the budget changed the command by more than this: it holds it back
_CATCH_UP_GAIN = 0.2  # a release must close the gap by this fraction of the held one's
# A target accelerating more than this (m/s^2) is turning or braking: its prediction is not
# what it will do (the straight-on roll-out of a car entering a 1 m corner flew past it).
_MANOEUVRE_MPS2 = 1.0
_OFF_COVER_S = 0.3  # a hidden prediction this long off its cover, unseen, is off the target
# ... and, off a cover that is no passage, in plain view this long (or this many
# re-detections), it is not followed on: the target stopped or turned under the cover.
_UNSEEN_S = 0.5
_UNSEEN_DETECTS = 3
_MOVING_MPS = 0.5  # a target predicted faster than this moves
_PARKED_SHARE = 0.5  # ... and a look-alike slower than this share of its speed is parked
# A moving hidden target taken again is on probation this long: a report that has moved
# less than _PROBATION_SHARE of the predicted speed since is a look-alike at rest. Lower
# than _PARKED_SHARE: a car sliding out of a tunnel shows a part whose centroid moves at
# half its speed.
_PROBATION_S = 0.3
_PROBATION_SHARE = 0.25
_PROBATION_SIZES = 2.0  # ... unless within this many target sizes of the prediction
_COVER_PATCH = 0.35  # the cover's patch (fan_core.estimation.cover): target sizes, half-width
_PASSAGE_SPEED_STD = 0.01  # m/s: across a tunnel's axis, the car inside does not move


class FollowerState(str, Enum):
    IDLE = "idle"
    TAKEOFF = "takeoff"
    ACQUIRE = "acquire"
    FOLLOW = "follow"
    LOST = "lost"
    LANDING = "landing"
    DONE = "done"
    FAILSAFE = "failsafe"


class PerceptionStep(Protocol):
    """What the follower needs of one perception result (fan_core.perception.pipeline's
    PerceptionOutput documents each field)."""

    target: Detections
    state: PerceptionState
    centroid: tuple[float, float] | None
    visible_fraction: float
    size_px: float
    rejected: int
    lookalikes: tuple[Lookalike, ...]
    detector_ran: bool


class Perception(Protocol):
    def process(self, frame: Frame, prior: TargetPrior | None = None) -> PerceptionStep: ...

    def drop(self) -> None: ...


@dataclass(frozen=True)
class FollowerStep:
    """What the follower did with one frame, for logging and metrics.

    estimate: the target estimate the command used (None without a track). predicted:
    the command followed the prediction, not a measurement of this frame (a missed frame
    or a coast through an occlusion). rejected: target reports refused by the motion gate
    or as a known look-alike in this frame."""

    timestamp: float
    state: FollowerState
    perception: PerceptionStep | None
    target_pixel: tuple[float, float] | None
    error: FloatArray | None  # world xy, target minus vehicle (m)
    command: VelocityCommand | None
    estimate: TargetEstimate | None = None
    predicted: bool = False
    rejected: int = 0
    prior: TargetPrior | None = None


@dataclass
class _Sighting:
    timestamp: float
    position: FloatArray


@dataclass
class _Probation:
    """A moving target taken again after it hid (`Follower._put_on_probation`): when, where,
    its predicted speed then, and the track as it was before (restored if the report
    turns out to be a look-alike at rest)."""

    timestamp: float
    floor: FloatArray  # the report's ray met with the ground (`_recast`)
    speed_mps: float
    behind: bool  # on the way from the last sighting to the prediction
    before: _Track
    cut: bool  # the report's mask was cut by the image's border


class _Verdict(Enum):
    """A probation's end (`Follower._end_probation`)."""

    MOVING = "moving"  # the target
    STOPPED = "stopped"  # the target, stopped while hidden
    LOOKALIKE = "look-alike"  # a look-alike at rest: let go


@dataclass
class _Lookalike:
    """A tracked object like the target that is not it. sure: seen while the target was
    tracked elsewhere in the same frame. Otherwise it was seen outside the target's motion
    gate while the target was hidden: it is not the target as long as that gate can be
    trusted (within the coast bounds) - a target that reappears far from its prediction
    would be taken for one too, so beyond the bounds only sure ones are refused."""

    filter: TargetFilter
    size_m: float
    last_seen: float
    sure: bool
    # At rest on the ground (found so by a probation): its report there (world xy), cast
    # onto the target's plane anew from each camera pose (`Follower._cast_grounded`).
    floor: GroundMeasurement | None = None

    def seen(self, m: GroundMeasurement) -> None:
        """Seen again at `m`: its estimate follows it."""
        self.filter.update(m)
        self.last_seen = m.timestamp


@dataclass
class _Track:
    """The followed target: its estimator, the last sighting, its size on the ground."""

    filter: TargetFilter
    last_seen: _Sighting | None = None
    size_m: float = 0.0
    noise: FloatArray = field(default_factory=lambda: np.zeros((2, 2)))
    clean: TargetFilter | None = None  # the estimate after the last complete view
    # (time, velocity) of the estimates after the complete views of the last _STEADY_S.
    steady: deque[tuple[float, FloatArray]] = field(default_factory=deque)
    # Covariance matching (`Follower._matched`): mean squared innovation, its expected
    # value under the model, and the measurement variance added (m^2).
    innovation: float = 0.0
    expected: float = 0.0
    extra_noise: float = 0.0
    # Manoeuvre detection (`Follower._manoeuvre`): running mean of the whitened innovations.
    bias: FloatArray = field(default_factory=lambda: np.zeros(2))
    bias_m: FloatArray = field(default_factory=lambda: np.zeros(2))  # the same in metres
    search_since: float | None = None  # when the search beyond the coast bounds began
    at_border: bool = False  # the last accepted view was cut by the image's edge
    cover: CoverWatch = field(default_factory=CoverWatch)  # what hid it, if anything
    # The feedforward's own estimate (`[tracking] feedforward_measured_noise`), fed the
    # reports the gates accept with their measured noise; None: hidden, or off.
    ff_filter: TargetFilter | None = None
    # The reports' white noise (`Follower._note_noise`): the last accepted reports
    # (time, position), the running mean of the squared residual per axis (m^2) and how
    # many residuals it holds.
    recent: deque[tuple[float, FloatArray]] = field(default_factory=lambda: deque(maxlen=3))
    white: float = 0.0
    white_n: int = 0

    def new_motion(self) -> None:
        """A new motion (a new filter, or hidden): the manoeuvre detector's running means,
        the feedforward's own estimate and the white noise's neighbours start again (the
        noise itself is the reports', kept)."""
        self.bias, self.bias_m = np.zeros(2), np.zeros(2)
        self.ff_filter = None
        self.recent.clear()


class Follower:
    """Drives a `Vehicle` from the target that perception reports in each frame.

    `perception` may be set after take-off: queries are usually encoded on a frame taken
    at the follow altitude. `tracking` (the `[tracking]` section) defaults to the
    perception pipeline's own (`perception.tracking`), else to the defaults.
    """

    def __init__(
        self,
        vehicle: Vehicle,
        perception: Perception | None,
        servo: ServoConfig,
        altitude_m: float,
        mount: CameraMount | None = None,
        altitude_gain: float = 1.0,
        tracking: TrackingConfig | None = None,
        result_ready: Callable[[Frame], None] | None = None,
    ) -> None:
        """`result_ready`: called when perception's result for a frame exists, before the
        follower reads the vehicle's state again to cast it (FrameSource.result_ready: a
        simulator lets perception's latency pass there)."""
        self.vehicle = vehicle
        self.perception = perception
        self.result_ready = result_ready
        self.servo_config = servo
        self.servo = Servo(servo)
        self.altitude_m = altitude_m
        self.mount = mount or CameraMount.downward()
        self.altitude_gain = altitude_gain
        self.state = FollowerState.IDLE
        self.rejected_jumps = 0
        self._tracking = tracking
        self._track: _Track | None = None
        self._probation: _Probation | None = None
        self._lookalikes: list[_Lookalike] = []
        self._yaw: float | None = None
        self._hold_z = altitude_m
        self._climb = 0.0  # the altitude band's climb above _hold_z (m)
        self._band_time: float | None = None
        self._history: VehicleHistory | None = None
        self._clock = ClockMap()
        self._gimbal: GimbalModel | None = None
        self._last_frame_t: float | None = None
        self._frame_intervals: deque[float] = deque(maxlen=_LEAD_WINDOW)
        # Intervals after the frames the detector ran on: what a re-detection costs.
        self._detect_intervals: deque[float] = deque(maxlen=_DETECT_WINDOW)
        self._detected_last = False  # the detector ran on the last frame
        # The last command sent with a plan, and when (vehicle clock) it takes effect.
        self._planned: tuple[float, VelocityCommand] | None = None
        self._release_until = -math.inf  # the tilt budget is released for a catch-up
        self._chase_until = -math.inf  # ... for a target escaping either way, coasts included

    @property
    def tracking(self) -> TrackingConfig:
        if self._tracking is not None:
            return self._tracking
        cfg = getattr(self.perception, "tracking", None)
        return cfg if isinstance(cfg, TrackingConfig) else _DEFAULT_TRACKING

    @property
    def estimate(self) -> TargetEstimate | None:
        """The target estimate after the last frame (None before the first sighting)."""
        track = self._track
        return track.filter.estimate() if track is not None and track.filter.initialized \
            else None

    # -- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        """Ask the vehicle to take off to the follow altitude."""
        self.vehicle.takeoff(self.altitude_m)
        self.state = FollowerState.TAKEOFF

    def finish(self) -> None:
        """Stop following and land."""
        if self.state not in (FollowerState.DONE, FollowerState.FAILSAFE):
            self.vehicle.land()
            self.state = FollowerState.LANDING

    def poll(self) -> FollowerState:
        """Advance the states that depend on the vehicle alone (take-off, landing, failsafe)."""
        vs = self._read_state()
        if vs.mode is FlightMode.FAILSAFE:
            self.state = FollowerState.FAILSAFE
        elif self.state is FollowerState.TAKEOFF and self._reached_altitude(vs):
            # Hold the altitude and heading the vehicle reached: its own notion of
            # "altitude_m above the take-off point" (local frames differ in their origin).
            self._yaw = vs.yaw
            self._hold_z = float(vs.position[2])
            self.state = FollowerState.ACQUIRE
        elif self.state is FollowerState.LANDING and vs.mode in (
            FlightMode.LANDED, FlightMode.DISARMED
        ):
            self.state = FollowerState.DONE
        return self.state

    @property
    def airborne_and_ready(self) -> bool:
        return self.state in (FollowerState.ACQUIRE, FollowerState.FOLLOW, FollowerState.LOST)

    # -- per frame ---------------------------------------------------------------------
    def on_frame(self, frame: Frame) -> FollowerStep:
        """Run perception on `frame` and command the vehicle accordingly."""
        self.poll()
        if not self.airborne_and_ready:
            return FollowerStep(frame.timestamp, self.state, None, None, None, None)
        if self.perception is None:
            raise RuntimeError("Follower.on_frame: no perception pipeline is set; set "
                               "`follower.perception` once the queries are encoded")
        t = frame.timestamp
        self._note_frame_time(t)
        vs = self._read_state()
        self._clock.observe(t, vs.timestamp)
        # Always the vehicle's state and the mount: what hardware has (never a simulator's
        # exact pose), so the simulated path is the flying one; at the frame's capture
        # time (on the vehicle's clock), not at whatever time the telemetry read happens
        # to be.
        tv = self._clock.to_vehicle(t)
        pose = self._camera_pose(vs, tv)
        self._cast_grounded(pose, t)
        prior = self._prior(frame.image, frame.intrinsics, pose, t)
        result = self.perception.process(frame, prior=prior)
        vs, pose = self._after_perception(frame, vs, pose, tv)
        self._detected_last = bool(result.detector_ran)
        pixel = _centroid(result)
        rejected = result.rejected
        accepted = False
        if pixel is not None:
            m = self._measure(result, pixel, frame.intrinsics, pose, t)
            if m is not None:
                ppm = pixels_per_metre(m.position, frame.intrinsics, pose,
                                       self.servo_config.target_height_m)
                if self._emerges(frame.image, frame.intrinsics, pose, m, t):
                    accepted = self._fuse(m, result, ppm, pose)
                else:
                    self._refuse_off_cover(m, result, ppm, t)
                rejected += int(not accepted)
        self._observe_lookalikes(result, frame.intrinsics, pose, t, prior)
        if accepted:
            self._watch_ground(frame.image, frame.intrinsics, pose, result)
        else:
            self._watch_cover(frame.image, frame.intrinsics, pose, t)
        self.rejected_jumps += rejected
        return self._act(frame, vs, result, prior, pixel if accepted else None, accepted,
                         rejected)

    # -- the vehicle's state -------------------------------------------------------------
    def _after_perception(self, frame: Frame, vs: VehicleState, pose: Pose, tv: float
                          ) -> tuple[VehicleState, Pose]:
        """The state and the capture pose again once perception is done: the telemetry
        of the meantime covers the capture time, which the first read's had to be
        extrapolated to over the stream's age (20 ms of it cast a 3 m/s car 5-15 cm off
        while the vehicle tilted; its tracking error 0.19 -> 2.2 m). The prior keeps the
        first pose, the clock map the first read (the freshest against the frame)."""
        if self.result_ready is not None:
            self.result_ready(frame)
        newer = self._read_state()
        if newer.timestamp == vs.timestamp:
            return vs, pose
        return newer, self._camera_pose(newer, tv)

    def _read_state(self) -> VehicleState:
        vs = self.vehicle.state()
        cfg = self.tracking
        if cfg.pose_at_capture:
            if self._history is None:
                self._history = VehicleHistory()
            self._history.max_extrapolation_s = cfg.pose_extrapolation_s
            for sample in self.vehicle.states_since(self._history.newest_time):
                self._history.add(sample)
            self._history.add(vs)
            if self.mount.gimbal is not None:
                if self._gimbal is None:
                    self._gimbal = GimbalModel(self.mount.gimbal)
                self._gimbal.advance(vs.timestamp, self._attitude_at)
        return vs

    def _attitude_at(self, t: float) -> FloatArray:
        assert self._history is not None
        state = self._history.at(t)
        assert state is not None
        return state.quaternion

    def _state_at(self, t: float) -> VehicleState | None:
        """The vehicle's state at the frame's capture time `t` (None: not kept)."""
        return self._history.at(t) if self._history is not None and \
            self.tracking.pose_at_capture else None

    def _camera_pose(self, latest: VehicleState, t: float) -> Pose:
        """The camera's pose at the capture time `t`: the vehicle's state then (`latest`,
        the state read, where none is kept for `t`); on a gimbal, with the joints' angles
        modelled from the attitudes read (they lag the attitude); without a model, where
        they settle."""
        state = self._state_at(t) or latest
        angles = self._gimbal.angles_at(t, self._attitude_at) \
            if self._gimbal is not None and self.tracking.pose_at_capture else None
        return self.mount.camera_pose(state.position, state.quaternion, angles)

    # -- estimation --------------------------------------------------------------------
    def _new_filter(self) -> TargetFilter:
        cfg = self.tracking
        return TargetFilter(FilterParams(accel_std_mps2=cfg.accel_std_mps2,
                                         accel_time_s=cfg.accel_time_s,
                                         hidden_accel_std_mps2=cfg.hidden_accel_std_mps2,
                                         max_speed_mps=cfg.max_speed_mps))

    def _lookalike_filter(self, m: GroundMeasurement) -> TargetFilter:
        """A look-alike's estimator, started at `m` (its velocity unknown)."""
        f = self._new_filter()
        f.initialize(m, velocity_std_mps=0.5 * self.tracking.max_speed_mps)
        return f

    def _lookalike_noise_px(self, size_px: float) -> float:
        """A look-alike's centroid noise (px): `centroid_noise` of its size, at least half
        a pixel."""
        return max(self.tracking.centroid_noise * size_px, 0.5)

    def _measure(self, result: PerceptionStep, pixel: tuple[float, float],
                 intrinsics: CameraIntrinsics, pose: Pose, t: float
                 ) -> GroundMeasurement | None:
        """The target's ground position, with a noise of `centroid_noise` target sizes
        and, for a partly hidden target, the offset of its hidden part's centre: the
        hidden fraction of a size (a car's half length is 0.7 sizes, all hidden), as one
        standard deviation, with room to spare since the offset is a bias, not noise."""
        size_px = result.size_px or _mask_size_px(result.target)
        hidden = 1.0 - min(max(result.visible_fraction, 0.0), 1.0)
        noise_px = size_px * math.hypot(self.tracking.centroid_noise, hidden)
        return ground_measurement(pixel, t, intrinsics, pose,
                                  self.servo_config.target_height_m, max(noise_px, 0.5))

    def _fuse(self, m: GroundMeasurement, result: PerceptionStep, ppm: float | None,
              pose: Pose) -> bool:
        """Gate the measurement on the prediction and fuse it; False: refused. `pose`:
        the camera's when the frame was taken."""
        cfg = self.tracking
        track = self._track
        complete = result.visible_fraction >= cfg.min_visible_fraction
        if track is None or not track.filter.initialized:
            track = self._track = _Track(self._new_filter())
            track.filter.initialize(m)
        elif self._searching(m.timestamp):
            if not self._reachable(track, m):
                return False
            self._restart(track, m)  # its old motion ended
        elif (verdict := self._end_probation(m, result, ppm, pose)) is _Verdict.LOOKALIKE:
            return False
        elif verdict is _Verdict.STOPPED:
            self._restart(track, m)  # it stopped while hidden: a new motion, at rest
        else:
            # One prediction to the report's time for the gates and the noise matching.
            pred = self._gate_estimate(track, m.timestamp)
            padded = GroundMeasurement(m.timestamp, m.position,
                                       m.covariance + self._gate_floor(track))
            if self._on_parked_lookalike(track, m, pred):
                self._drop(result)
                return False
            if pred.gate(padded) <= cfg.gate_sigma ** 2 and \
                    self._manoeuvrable(track, m, pred):
                self._put_on_probation(track, m, pred, pose, _cut_by_border(result.target))
                matched = self._matched(track, m, pred)
                track.filter.manoeuvre = self._manoeuvre(track, matched, pred)
                track.filter.update(matched)
                self._update_ff_filter(track, matched, complete)
            elif self._stopped(track, m):
                self._restart(track, m)
            else:
                self._drop(result)
                return False
        size_px = result.size_px or _mask_size_px(result.target)
        if ppm is not None and size_px > 0:
            track.size_m = size_px / ppm
        track.noise = m.covariance
        self._note_noise(track, m)
        track.at_border = _cut_by_border(result.target)
        track.last_seen = _Sighting(m.timestamp, m.position.copy())
        track.search_since = None
        if complete:
            track.clean = track.filter.copy()
            track.steady.append((m.timestamp, track.filter.estimate().velocity))
            while track.steady and track.steady[0][0] < m.timestamp - _STEADY_S:
                track.steady.popleft()
        self._forget_lookalikes_at(m.position, track.size_m)
        return True

    def _put_on_probation(self, track: _Track, m: GroundMeasurement, pred: TargetEstimate,
                          pose: Pose, cut: bool) -> None:
        """A hidden target predicted moving, taken again at `m` more than
        _PROBATION_SIZES target sizes off its prediction: on probation until its reports
        show it moving (`_end_probation`). What hid it may also hide a look-alike's
        ground behind it: a drone parked 1.3 m past a tree's canopy, first seen while the
        drone was still under it, had the canopy's image behind it (a target coming out,
        `_emerges`) and lay within the hidden gate; it was followed for the rest of the
        run. Nearer, it is where the target would be, and may have stopped there (under
        `paper_dino`, cars sliding out of a tunnel, one stopping as it came out, were
        0.19-0.43 m off the prediction and moved 0.04-0.07 m in 0.3 s; the twins 0.9-3.2
        m). `pred`: the track's prediction at the report's time; `cut`: the report's mask
        was cut by the image's border."""
        if not (track.filter.hidden or self.state is FollowerState.LOST) or \
                track.last_seen is None:
            return  # the common case: every accepted report comes here
        speed = float(np.linalg.norm(pred.velocity))
        floor = _recast(m.position, pose, self.servo_config.target_height_m, 0.0)
        reach = _PROBATION_SIZES * track.size_m
        if speed < _MOVING_MPS or floor is None or \
                float(np.linalg.norm(m.position - pred.position)) <= reach:
            return
        behind = _off_segment_m(m.position, track.last_seen.position, pred.position) <= reach
        self._probation = _Probation(m.timestamp, floor, speed, behind, copy.deepcopy(track),
                                     cut)

    def _end_probation(self, m: GroundMeasurement, result: PerceptionStep,
                       ppm: float | None, pose: Pose) -> _Verdict | None:
        """`_PROBATION_S` after a hidden target was taken again (the first report then, up
        to twice that: later, what it did meanwhile is not known), has the report moved
        by less than `_PROBATION_SHARE` of the speed predicted then? Then, where it lies
        on the way from the last sighting to the prediction, the target stopped there
        (`STOPPED`: a car that stopped under a tree, seen at rest from the follower
        coasting on, 1.66 m behind the prediction); aside, it was a look-alike at rest
        (`LOOKALIKE`): the track is as it was before, still hidden, the report is kept as
        a look-alike and perception searches again. In any direction: a target may come
        out turned. On the ground, not on the target's plane: a drone parked on the
        ground, cast to the height the target flies at, moves with the camera (a third of
        its speed, 4.6 m up for a drone at 1.5 m); on the ground it stays put. From a
        complete view: a mask cut by the image's border moves as the object comes into
        view (under `paper_dino` a drone parked past a tree's canopy, first seen 0.39 of it
        at the border, moved so 0.3 s on and was followed for the rest of the run), so the
        probation starts over from each cut report until one is whole. None: no verdict on
        this report."""
        p = self._probation
        if p is None:
            return None
        floor = _recast(m.position, pose, self.servo_config.target_height_m, 0.0)
        if floor is None:
            return None
        if p.cut:
            self._probation = replace(p, timestamp=m.timestamp, floor=floor,
                                      cut=_cut_by_border(result.target))
            return None
        dt = m.timestamp - p.timestamp
        if dt < _PROBATION_S:
            return None
        self._probation = None
        if dt > 2.0 * _PROBATION_S:
            return None
        if float(np.linalg.norm(floor - p.floor)) >= _PROBATION_SHARE * p.speed_mps * dt:
            return _Verdict.MOVING  # in any direction: it may have turned while hidden
        if p.behind:
            return _Verdict.STOPPED
        self._track = p.before
        self.state = FollowerState.LOST  # as it was: lost, not newly (no second hide)
        self._drop(result)
        self._keep_lookalike(m, result, ppm, m.timestamp, floor)
        return _Verdict.LOOKALIKE

    def _update_ff_filter(self, track: _Track, m: GroundMeasurement, complete: bool) -> None:
        """Fuse `m` into the feedforward's own estimate (started from the gates', after a
        new track or a hidden stretch) with the reports' measured white noise, where
        that is below the noise model's. Not for a partial view (`complete` False): its
        noise carries the hidden part's offset, a bias the white noise does not show
        (on the model's it took a car sliding out of a tunnel 0.13 -> 0.20 m)."""
        if not self.tracking.feedforward_measured_noise:
            return
        if track.ff_filter is None:
            track.ff_filter = track.filter.copy()
            return
        model = float(np.trace(m.covariance)) / 2.0
        scale = 1.0
        if complete and track.white_n >= _WHITE_MIN_N and model > 0.0:
            scale = float(np.clip(track.white / model, _WHITE_MIN_SCALE, 1.0))
        track.ff_filter.update(GroundMeasurement(m.timestamp, m.position, scale * m.covariance))

    def _note_noise(self, track: _Track, m: GroundMeasurement) -> None:
        """The reports' white noise, from how far each lies off the line through its two
        neighbours (accepted reports within _WHITE_SPAN_S): noise moves it by sqrt(1.5)
        sigma on each axis, a manoeuvre by a * dt^2 / 2 only (2.5 mm at 4.5 m/s^2 and
        30 Hz), where the innovations take a turn for noise. Masks alone are 2 mm
        noisy at 4 m; an estimated pose (GPS and EKF) adds 3-4 cm, about what the noise
        model assumes. Kept only for `feedforward_measured_noise`, its one reader."""
        if not self.tracking.feedforward_measured_noise:
            return
        track.recent.append((m.timestamp, m.position.copy()))
        if len(track.recent) < 3:
            return
        (t0, p0), (t1, p1), (t2, p2) = track.recent
        if t2 - t0 > _WHITE_SPAN_S or t2 <= t0:
            return
        r = p1 - (p0 + (p2 - p0) * (t1 - t0) / (t2 - t0))
        variance = float(r @ r) / 3.0  # 1.5 sigma^2 on each of the two axes
        a = _WHITE_RATE if track.white_n else 1.0
        track.white = (1.0 - a) * track.white + a * variance
        track.white_n += 1

    def _restart(self, track: _Track, m: GroundMeasurement) -> None:
        """The target's old motion ended: a new estimate from `m`, at rest."""
        track.filter = self._new_filter()
        track.filter.initialize(m)
        track.steady.clear()
        track.new_motion()

    def _stopped(self, track: _Track, m: GroundMeasurement) -> bool:
        """A report the motion gate refused that lies where the target was last seen, not
        on a known look-alike: the target stopped harder than the motion model's
        manoeuvres let the estimate follow (a shoved brick: 5 m/s to rest within 0.2 s),
        and the prediction ran on without it. Refused, it was taken for hidden and
        predicted on, away from the brick lying in plain view (lost for the rest of the
        run). Within _STOP_WITHIN_S of the sighting, within the gate's floor of it."""
        since = _recent_sighting(track, m.timestamp)
        if since is None:
            return False
        floor = self._gate_floor(track)
        d = m.position - since.position
        d2 = float(d @ np.linalg.solve(m.covariance + track.noise + floor, d))
        return d2 <= self.tracking.gate_sigma ** 2 and self._nearest_lookalike(m) is None

    def _searching(self, t: float) -> bool:
        """Lost in plain view (not hidden) and beyond the coast bounds: the prediction no
        longer says where the target is (a pushed brick stops, a car turned), only where
        it could have gone since its last sighting."""
        track = self._track
        return track is not None and track.last_seen is not None and \
            not track.filter.hidden and self.state is FollowerState.LOST and \
            not self._may_coast(t)

    def _search_spot(self, track: _Track, t: float) -> FloatArray | None:
        """Where to look for a target lost beyond the coast bounds (world xy; None: hover).
        Hidden, where its prediction ran out from under what hid it in view and the
        target was not seen there (`_coasts`): over the last point the prediction lay on
        the cover, at once - it stopped or turned under it (a drone hovering 2 s under a
        tree's canopy came out behind the follower, which hovered 4.6 m off its loop for
        the rest of the run); else where the coast ended (a prediction drifted off a
        tunnel's side says nothing of where the car inside is). Lost in plain view or at
        the image's edge, first a hover where the coast ended, `search_hover_s` (a target
        that moves on is usually seen again there), then over the last sighting, the
        centre of the search disc (a target that stopped just out of the image is then in
        it)."""
        if track.last_seen is None or self.state is not FollowerState.LOST or \
                self._coasts(t):
            return None
        covered = track.cover.covered
        if track.filter.hidden:
            return None if covered is None or track.cover.bare_for(t) <= 0.0 else \
                covered.position
        if track.search_since is None:
            track.search_since = t
        if t - track.search_since < self.tracking.search_hover_s:
            return None
        return track.last_seen.position

    def _reach_m(self, track: _Track, t: float) -> float:
        """How far the target can be from its last sighting: the gate's floor plus its
        top speed times the time since."""
        assert track.last_seen is not None
        since = max(t - track.last_seen.timestamp, 0.0)
        return _gate_radius_m(self.tracking, track) + self.tracking.max_speed_mps * since

    def _manoeuvrable(self, track: _Track, m: GroundMeasurement,
                      pred: TargetEstimate) -> bool:
        """Could the target have got to `m` from the prediction since its last sighting, at
        _MAX_ACCEL_MPS2 and with the estimate's velocity off by _VELOCITY_SLACK_MPS? A
        bound in metres beside the Mahalanobis gate, which a swollen covariance widens:
        under latency and an estimated pose, two frames after a car went into a tunnel a
        twin parked 0.9 m behind it passed a 4-sigma gate and was followed for good.
        `pred`: the track's prediction at the report's time."""
        assert track.last_seen is not None
        dt = max(m.timestamp - track.last_seen.timestamp, 0.0)
        noise_m = math.sqrt(max(float(np.linalg.eigvalsh(m.covariance)[-1]), 0.0))
        reach = _gate_radius_m(self.tracking, track) + \
            self.tracking.gate_sigma * noise_m + \
            (_VELOCITY_SLACK_MPS + 0.5 * _MAX_ACCEL_MPS2 * dt) * dt
        return float(np.linalg.norm(m.position - pred.position)) <= reach

    def _drop(self, result: PerceptionStep) -> None:
        """A refused report: perception's track, if it has one, is not the target (search
        again)."""
        if result.state is PerceptionState.TRACKING and self.perception is not None:
            self.perception.drop()

    def _reachable(self, track: _Track, m: GroundMeasurement) -> bool:
        assert track.last_seen is not None
        gap = float(np.linalg.norm(m.position - track.last_seen.position))
        return gap <= self._reach_m(track, m.timestamp)

    def _matched(self, track: _Track, m: GroundMeasurement,
                 pred: TargetEstimate) -> GroundMeasurement:
        """`m` with the noise its innovations show beyond the model's (covariance
        matching): the pixel noise model knows nothing of the telemetry's position and
        attitude noise, which enters every measurement and, differentiated, the velocity
        and acceleration the feedforward adds. Isotropic, at most `noise_match_max_m`.
        `pred`: the track's prediction at the measurement's time."""
        cfg = self.tracking
        if cfg.noise_match_rate <= 0:
            return m
        nu = m.position - pred.position
        a = cfg.noise_match_rate
        expected = float(np.trace(pred.position_covariance + m.covariance)) + \
            2.0 * track.extra_noise
        track.innovation = (1 - a) * track.innovation + a * float(nu @ nu)
        track.expected = (1 - a) * track.expected + a * expected
        excess = 0.5 * (track.innovation - track.expected)
        track.extra_noise = float(np.clip(track.extra_noise + excess, 0.0,
                                          cfg.noise_match_max_m ** 2))
        return GroundMeasurement(m.timestamp, m.position,
                                 m.covariance + track.extra_noise * np.eye(2))

    def _manoeuvre(self, track: _Track, m: GroundMeasurement, pred: TargetEstimate) -> float:
        """The factor on the acceleration model for this update: a running mean of the
        whitened innovations that lies beyond `manoeuvre_sigma` of its own spread is a
        bias, not noise (noise averages out): the prediction runs off the target, as it
        does in a turn at speed when the model's manoeuvres are small against the
        measurements' noise. Measured, `car_3mps_r3` under paper_dino: innovations of
        2-4 standard deviations, all outwards of the turn, for five frames; the sixth lay
        outside the gate and the car was lost in plain view. A larger acceleration
        widens the gate and lets the estimate follow the turn; the factor falls back as
        the innovations do (they are whitened by the widened prediction). Not for a
        bias under _MANOEUVRE_MIN_M, nor while a known look-alike is within the widest
        gate the factor could give."""
        cfg = self.tracking
        if cfg.manoeuvre_max_scale <= 1.0:
            return 1.0
        nu = m.position - pred.position
        s = pred.position_covariance + m.covariance
        a = _MANOEUVRE_RATE
        track.bias = (1.0 - a) * track.bias + a * np.linalg.solve(np.linalg.cholesky(s), nu)
        track.bias_m = (1.0 - a) * track.bias_m + a * nu
        sigmas = math.sqrt(float(track.bias @ track.bias) * (2.0 - a) / a)
        factor = float(np.clip(sigmas / cfg.manoeuvre_sigma, 1.0, cfg.manoeuvre_max_scale))
        if factor <= 1.0 or float(np.linalg.norm(track.bias_m)) < _MANOEUVRE_MIN_M:
            return 1.0
        # Never where the widened gate could take a known look-alike (under paper_dino a
        # twin crossing the target's path in a corner was followed for 64 frames).
        reach = _gate_radius_m(cfg, track) + cfg.gate_sigma * cfg.manoeuvre_max_scale * \
            math.sqrt(max(float(np.linalg.eigvalsh(s)[-1]), 0.0))
        near = any(float(np.linalg.norm(k.filter.peek(m.timestamp).position - pred.position))
                   <= reach for k in self._lookalikes)
        return 1.0 if near else factor

    def _gate_floor(self, track: _Track) -> FloatArray:
        """Extra gate variance: `gate_min_m` and half the target's size, in quadrature, as a
        radius of gate_sigma standard deviations."""
        cfg = self.tracking
        radius = _gate_radius_m(cfg, track)
        return (radius / cfg.gate_sigma) ** 2 * np.eye(2)

    def _prior(self, image: ImageU8, intrinsics: CameraIntrinsics, pose: Pose,
               t: float) -> TargetPrior:
        """The estimate predicted to the frame and projected: where perception looks."""
        cfg = self.tracking
        h = self.servo_config.target_height_m
        track = self._track
        if track is None or not track.filter.initialized:
            below = pose.position[:2]
            return TargetPrior(gate_sigma=cfg.gate_sigma,
                               avoid_px=self._avoid_zones(intrinsics, pose, t, None),
                               px_per_m=pixels_per_metre(below, intrinsics, pose, h))
        searching = self._searching(t)
        est = self._gate_estimate(track, t)  # its position is the prediction's either way
        avoid = self._avoid_zones(intrinsics, pose, t, est.position)
        if searching:
            assert track.last_seen is not None
            centre_m = track.last_seen.position
            cov = (self._reach_m(track, t) / cfg.gate_sigma) ** 2 * np.eye(2)
        else:
            centre_m = est.position
            cov = est.position_covariance + track.noise + self._gate_floor(track)
        got = project_covariance(centre_m, cov, intrinsics, pose, h)
        ppm = pixels_per_metre(centre_m, intrinsics, pose, h)
        if got is None:
            return TargetPrior(gate_sigma=cfg.gate_sigma, px_per_m=ppm, avoid_px=avoid)
        centre, cov_px = got
        rest = None if searching else self._rest(track, centre_m, intrinsics, pose, t)
        return TargetPrior(centre, cov_px, cfg.gate_sigma, ppm, avoid, rest,
                           self._emergence_check(image, intrinsics, pose, t))

    def _emergence_check(self, image: ImageU8, intrinsics: CameraIntrinsics, pose: Pose,
                         t: float) -> Callable[[tuple[float, float]], bool] | None:
        """`_emergence` on a candidate's pixel, for perception (`TargetPrior.admits`): a
        look-alike waiting in the open by a tunnel's exit is then never reported as the
        target, not even for the frames its watch takes to see it stay put
        (`_watch_refused`): refused after perception had reported it, a twin parked by
        the exit was the reported target for 9 frames as it came into view."""
        emerges = self._emergence(image, intrinsics, pose, t)
        if emerges is None:
            return None
        h = self.servo_config.target_height_m

        def admits(pixel: tuple[float, float]) -> bool:
            point = ground_point(pixel, intrinsics, pose, h)
            return point is None or emerges(point)
        return admits

    def _gate_estimate(self, track: _Track, t: float) -> TargetEstimate:
        """The prediction the gate and the prior take at `t`: the filter's, or, for a
        hidden target whose prediction left what hid it more than _OFF_COVER_S ago and
        was not seen there, the spread of the model's own manoeuvres over the hidden time
        (`TargetFilter.peek_unseen`): it turned or stopped under the cover. The hidden
        prediction's small manoeuvres keep the gate tight while it lies on the cover;
        beyond, they never took a car that turned under a canopy and came out 1-1.6 m
        off the straight-on path (under `paper_dino`: never found again, 7.2 m)."""
        covered = track.cover.covered
        if track.filter.hidden and covered is not None and \
                t - covered.timestamp > _OFF_COVER_S:
            return track.filter.peek_unseen(t)
        return track.filter.peek(t)

    def _rest(self, track: _Track, predicted: FloatArray, intrinsics: CameraIntrinsics,
              pose: Pose, t: float) -> tuple[tuple[float, float], FloatArray] | None:
        """The prior's second gate (`TargetPrior.rest_px`): the last sighting, where
        `_stopped` takes a refused report, while the prediction has run off it."""
        since = _recent_sighting(track, t)
        if since is None or float(np.linalg.norm(predicted - since.position)) <= \
                _gate_radius_m(self.tracking, track):
            return None
        cov = 2.0 * track.noise + self._gate_floor(track)
        return project_covariance(since.position, cov, intrinsics, pose,
                                  self.servo_config.target_height_m)

    # -- look-alikes -------------------------------------------------------------------
    def _observe_lookalikes(self, result: PerceptionStep, intrinsics: CameraIntrinsics,
                            pose: Pose, t: float, prior: TargetPrior) -> None:
        """Track what perception reports as like the target but not it: seen while the
        target is tracked elsewhere in the same frame, it surely is not the target; seen
        outside the motion gate while the target is hidden, it is not the target then,
        nor later while tracked on as the same object (a twin that drives or waits where
        the target will come out). Known ones are updated whenever seen. One refused only
        as not coming out from under the cover is watched first (`_watch_refused`)."""
        cfg = self.tracking
        h = self.servo_config.target_height_m
        sure = result.state is PerceptionState.TRACKING and len(result.target) > 0
        for look in result.lookalikes:
            noise_px = self._lookalike_noise_px(math.sqrt(look.area_px))
            m = ground_measurement(look.centroid, t, intrinsics, pose, h, noise_px)
            if m is None or not self._watch_refused(look, m, prior, t):
                continue
            known = self._nearest_lookalike(m)
            ppm = pixels_per_metre(m.position, intrinsics, pose, h)
            size_m = math.sqrt(look.area_px) / ppm if ppm else 0.0
            if known is not None:
                known.seen(m)
                known.size_m = size_m or known.size_m
                known.sure = known.sure or sure
            elif len(self._lookalikes) < _MAX_LOOKALIKES:
                self._lookalikes.append(_Lookalike(self._lookalike_filter(m), size_m, t, sure))
        self._lookalikes = [k for k in self._lookalikes
                            if t - k.last_seen <= cfg.lookalike_memory_s]
        self._hide_unseen_lookalikes(t)

    def _watch_refused(self, look: Lookalike, m: GroundMeasurement, prior: TargetPrior,
                       t: float) -> bool:
        """Is perception's look-alike `look` (on the ground at `m`) one to remember? Not
        yet where the emergence check alone refused it (inside the gate, not on a known
        look-alike): it is watched (`CoverWatch.refuse`) and remembered once it stays put
        or goes elsewhere; one that moves on as the target would is admitted then (the
        target, come out unseen while its prediction lagged)."""
        track = self._track
        # Not hidden any more (the target taken again this frame): seen beside it, the
        # look-alike is surely not it.
        if prior.admits is None or track is None or not track.filter.hidden or \
                not prior.contains(look.centroid) or prior.avoided(look.centroid) or \
                prior.admitted(look.centroid):
            return True
        return self._stays_off_cover(m.position, t)

    def _hide_unseen_lookalikes(self, t: float) -> None:
        """A look-alike unseen for two whole-frame looks' time (`lookalike_check_s`) is
        hidden or out of view, and its motion since is unknown: it is held where it was
        last seen, at rest, its uncertainty growing (`TargetFilter.hide`). Its last
        manoeuvre, extrapolated, ran it away: a twin 3 m behind the car in a tunnel, last
        seen at 1.5 m/s accelerating as it went under, was predicted onto the car 2 s
        later, and the car's own reports were refused there. Held where it was predicted
        a look's time after instead, a tunnel's roof at night, seen in pieces as
        look-alikes, was followed after the car came out (under `paper_dino`)."""
        unseen_s = _LOOKALIKE_UNSEEN_CHECKS * self.tracking.lookalike_check_s
        for k in self._lookalikes:
            if t - k.last_seen > unseen_s and not k.filter.hidden and k.floor is None:
                k.filter.hide(np.zeros(2))  # hidden until seen again (its next update)

    def _cast_grounded(self, pose: Pose, t: float) -> None:
        """The look-alikes at rest on the ground, cast onto the target's plane from the
        camera at `pose` (at `t`): where the target's reports of them lie from here. A
        drone parked on the ground, seen as a drone flying 1.5 m up, lies a third of the
        camera's travel further on each time it is seen; taken again on the next lap, it
        was 0.2 m off its own record."""
        h = self.servo_config.target_height_m
        for k in self._lookalikes:
            if k.floor is None:
                continue
            at = _recast(k.floor.position, pose, 0.0, h)
            if at is not None:
                k.filter = self._lookalike_filter(GroundMeasurement(t, at, k.floor.covariance))

    def _nearest_lookalike(self, m: GroundMeasurement) -> _Lookalike | None:
        cfg = self.tracking
        best, best_d2 = None, math.inf
        for k in self._lookalikes:
            floor = (max(cfg.gate_min_m, 0.5 * k.size_m) / cfg.gate_sigma) ** 2 * np.eye(2)
            d2 = k.filter.gate(GroundMeasurement(m.timestamp, m.position, m.covariance + floor))
            if d2 <= cfg.gate_sigma ** 2 and d2 < best_d2:
                best, best_d2 = k, d2
        return best

    def _on_parked_lookalike(self, track: _Track, m: GroundMeasurement,
                             pred: TargetEstimate) -> bool:
        """Is `m` a parked look-alike's place, the target moving and predicted elsewhere?
        Then it is the look-alike, however wide the gate (measured: a car coming out of a
        tunnel 0.8 m beside a twin parked past the exit, the tracker's mask slid onto the
        twin, the gate, widened by the hidden time, took it, and the twin was followed
        from then on while the car was recorded as the look-alike). `pred`: the track's
        prediction at the report's time."""
        k = self._nearest_lookalike(m)
        if k is None:
            return False
        look = k.filter.peek(m.timestamp)
        speed = float(np.linalg.norm(pred.velocity))
        # "Parked" against the target's speed: under paper_dino a twin at rest is
        # estimated at up to 0.45 m/s (the pose's noise, differentiated).
        if speed < _MOVING_MPS or float(np.linalg.norm(look.velocity)) > _PARKED_SHARE * speed:
            return False
        size = max(track.size_m, k.size_m)
        # On its very spot (its gate, 4 sigma of a noisy estimate, took the car 0.8 m off).
        if float(np.linalg.norm(m.position - look.position)) > 0.5 * size:
            return False
        return float(np.linalg.norm(pred.position - look.position)) > size

    def _forget_lookalikes_at(self, position: FloatArray, size_m: float) -> None:
        """A look-alike where the target now is was the target after all."""
        keep = []
        for k in self._lookalikes:
            est = k.filter.estimate()
            if float(np.linalg.norm(est.position - position)) > 0.5 * max(size_m, k.size_m):
                keep.append(k)
        self._lookalikes = keep

    def _avoid_zones(self, intrinsics: CameraIntrinsics, pose: Pose, t: float,
                     target: FloatArray | None) -> tuple[tuple[float, float, float], ...]:
        """Known look-alikes projected into the frame: (u, v, radius), the radius half
        their size plus their uncertainty, at most their size (`_zone_m`; `target`: the
        target's predicted position at `t`, None without a track). Beyond the coast
        bounds (the prediction no longer trusted) only the sure ones; while the target is
        followed, not those held unseen (`_hide_unseen_lookalikes`): the looks over the
        whole frame did not find them in the open, and held on the target's way a zone
        refused the target's own reports."""
        if not self._lookalikes:
            return ()  # the common case: no prediction to check
        h = self.servo_config.target_height_m
        # A target lost in plain view (pushed, or manoeuvring past its gate) is as
        # untrusted beyond the bounds as a hidden one: else the target itself, once
        # recorded as a look-alike outside a run-away prediction, is avoided for good.
        track = self._track
        trusted = track is None or self._may_coast(t)
        target_size_m = track.size_m if track is not None else 0.0
        zones = []
        following = self.state is FollowerState.FOLLOW
        for k in self._lookalikes:
            if not (k.sure or trusted) or (k.filter.hidden and following):
                continue
            est = k.filter.peek(t)
            ppm = pixels_per_metre(est.position, intrinsics, pose, h)
            got = project_covariance(est.position, est.position_covariance, intrinsics, pose, h)
            if got is None or ppm is None:
                continue
            (u, v), cov_px = got
            spread_m = 2.0 * math.sqrt(max(float(np.linalg.eigvalsh(cov_px)[-1]), 0.0)) / ppm
            radius_m = self._zone_m(k, est.position, spread_m, target, target_size_m)
            zones.append((u, v, radius_m * ppm))
        return tuple(zones)

    def _zone_m(self, k: _Lookalike, place: FloatArray, spread_m: float,
                target: FloatArray | None, target_size_m: float) -> float:
        """A look-alike's avoided radius (m) about its estimate `place`: half its size plus
        its uncertainty (`spread_m`), at most its size; where the target (`target_size_m`
        across) is predicted at `target`, clear of it, at least `gate_min_m` (a report that
        near is taken for the look-alike, `_nearest_lookalike`), up to half the two's sizes
        together (nearer, they would overlap). Capped at its own size, a small brick's zone
        was 4 px, and its centroid, jumping 5 px under an estimated pose at dusk, was
        reported as the car coming out of a tunnel; grown where the target is predicted, a
        drone recorded as its own look-alike was avoided (`drone_up_down` under
        `paper_dino` seed 2: 0.48 -> 1.44 m)."""
        near = min(math.hypot(0.5 * k.size_m, spread_m), k.size_m)
        if target is None:
            return near
        apart = 0.5 * (k.size_m + target_size_m)
        if float(np.linalg.norm(place - target)) < apart + 0.5 * target_size_m:
            return near
        return max(near, min(self.tracking.gate_min_m, apart))

    # -- command -----------------------------------------------------------------------
    def _act(self, frame: Frame, vs: VehicleState, result: PerceptionStep,
             prior: TargetPrior, pixel: tuple[float, float] | None, accepted: bool,
             rejected: int) -> FollowerStep:
        t = frame.timestamp
        track = self._track
        est: TargetEstimate | None = None
        predicted = False
        if accepted and track is not None:
            self.state = FollowerState.FOLLOW
            est = track.filter.estimate()
        elif track is not None and track.filter.initialized and self._coasts(t):
            if self.state is FollowerState.FOLLOW and result.state is not PerceptionState.TRACKING:
                self.state = FollowerState.LOST
                self._probation = None  # no motion to judge
                if not self._left_view(frame.intrinsics, prior):
                    self._hide(track)
            est, predicted = track.filter.peek(t), True
        elif self.state is FollowerState.FOLLOW:
            self.state = FollowerState.LOST
        error: FloatArray | None = None
        plan: FloatArray | None = None
        effect = 0.0  # (vehicle clock) when the command takes effect, where it has a plan
        if est is not None and track is not None:
            # Where the target and the vehicle will be when the command takes effect.
            lead = self._lead_s()
            ahead = track.filter.peek(t + lead) if lead > 0 else est
            ahead_s = self._clock.to_vehicle(t) + lead - vs.timestamp
            vehicle_xy, vehicle_v = self._vehicle_ahead(vs, ahead_s)
            error = ahead.position - vehicle_xy
            ff = self._feedforward(self._feedforward_from(track, ahead, predicted))
            limit = self._view_limit(frame.intrinsics, vs, ahead, track if not predicted
                                     else None, t, t + lead, (vehicle_xy, vehicle_v))
            xy = self.servo.update(error, t, feedforward=ff, limit=limit)
            self._band(t, frame.intrinsics, prior, held=self.servo.limited)
            plan = self._plan(track, t + lead, (vehicle_xy, vehicle_v), xy, predicted,
                              frame.intrinsics, vs)
            effect = self._clock.to_vehicle(t) + lead
        elif track is not None and (spot := self._search_spot(track, t)) is not None:
            error = spot - vs.position[:2]
            xy = self.servo.update(error, t)
        else:
            self.servo.pause(t)
            xy = np.zeros(2)
        if est is None:
            self._search_band(t, track)
        command = self._command(t, vs, xy, plan)
        self.vehicle.send_velocity(command)
        self._planned = None if plan is None else (effect, command)
        return FollowerStep(t, self.state, result, pixel, error, command, est, predicted,
                            rejected, prior)

    def _hide(self, track: _Track) -> None:
        """The target went behind something: predict it straight on from its last complete
        view. Sliding under a tunnel, its visible part's centroid slowed down and lagged;
        those measurements are undone (a target that only looked smaller, seen from
        another angle, never disappears and keeps them)."""
        clean = track.clean
        steady = None
        if clean is not None and track.last_seen is not None and \
                track.last_seen.timestamp - clean.timestamp <= _CLEAN_WITHIN_S:
            track.filter = clean.copy()
            steady = _steady_velocity(track)
        track.filter.hide(steady)
        track.new_motion()
        track.cover.hide(track.filter.timestamp, track.filter.estimate().velocity)

    def _watch_ground(self, image: ImageU8, intrinsics: CameraIntrinsics, pose: Pose,
                      result: PerceptionStep) -> None:
        """In a complete view: the ground behind the target, what a cover must differ
        from (fan_core.estimation.cover)."""
        track = self._track
        if track is None or self.tracking.coast_cover_s <= 0.0 or \
                result.visible_fraction < self.tracking.min_visible_fraction:
            return
        est = track.filter.estimate()
        track.cover.see_ground(est.position, est.velocity, track.size_m,
                               self._colour_at(image, intrinsics, pose))

    def _watch_cover(self, image: ImageU8, intrinsics: CameraIntrinsics, pose: Pose,
                     t: float) -> None:
        """While the target is hidden: does its prediction still lie on what hid it, and
        has it run out of a passage's end unseen (then it is held there)?"""
        track = self._track
        if track is None or not track.filter.hidden or self.tracking.coast_cover_s <= 0.0:
            return
        est = track.filter.peek(t)
        colour_at = self._colour_at(image, intrinsics, pose)
        if track.cover.watch(t, est.position, est.velocity, track.size_m, colour_at,
                             self.tracking.cover_tolerance):
            self._shape_cover(track, image, intrinsics, pose, est)
            return
        end = track.cover.overran(t, est.position, track.size_m, colour_at,
                                  self.tracking.cover_tolerance)
        if end is not None and track.cover.axis is not None:
            # Not seen coming out where the prediction did, in view: it is still inside,
            # short of the end (a car that slowed in a tunnel and came out 4 s late was
            # searched for 5 m beyond the exit, out of sight of it, for good).
            track.filter.predict(t)
            speed = abs(float(est.velocity @ track.cover.axis))
            track.filter.hold(end, track.cover.axis, track.size_m, 0.5 * speed)

    def _shape_cover(self, track: _Track, image: ImageU8, intrinsics: CameraIntrinsics,
                     pose: Pose, est: TargetEstimate) -> None:
        """Once, as the cover's colour is taken: is it a passage (`find_passage`: a
        tunnel's roof)? Then the hidden target drives along its axis and lies across it
        where the roof does: the prediction straight on no longer drifts off it by the
        heading's error at the entry (under `paper_dino` 0.14 m/s across a 12 m tunnel:
        off its roof within 3 s, the coast ended half-way, the car never found again)."""
        assert track.cover.cover is not None
        h = self.servo_config.target_height_m
        got = ground_scale(est.position, intrinsics, pose, h)
        if got is None or not got[1]:
            return
        pixel, ppm = got
        passage = find_passage(
            image, pixel, track.cover.cover, _patch_radius_px(track.size_m, ppm),
            self.tracking.cover_tolerance,
            lambda px: ground_points(px, intrinsics, pose, h), est.velocity, track.size_m)
        if passage is not None:
            track.cover.axis = passage.axis
            track.filter.constrain_across(passage.centre, passage.axis,
                                          passage.across_std_m, _PASSAGE_SPEED_STD)

    def _emerges(self, image: ImageU8, intrinsics: CameraIntrinsics, pose: Pose,
                 m: GroundMeasurement, t: float) -> bool:
        """May the report `m` be the target (`_emergence`)?"""
        emerges = self._emergence(image, intrinsics, pose, t)
        return emerges is None or emerges(m.position)

    def _emergence(self, image: ImageU8, intrinsics: CameraIntrinsics, pose: Pose,
                   t: float) -> Callable[[FloatArray], bool] | None:
        """While the prediction lies on what hid the target, the target can only be seen
        coming out from under it (`CoverWatch.emerges`): a look-alike waiting in the open
        beyond a long tunnel's exit is not taken for it, however wide the gate has grown.
        The check of a ground point this frame; None where there is none to make (not
        hidden, or the prediction off its cover)."""
        track = self._track
        if track is None or not track.filter.hidden or not track.cover.on_cover(t):
            return None
        velocity = track.filter.peek(t).velocity
        colour_at = self._colour_at(image, intrinsics, pose)
        cover, size_m, tolerance = track.cover, track.size_m, self.tracking.cover_tolerance
        return lambda point: cover.emerges(t, point, velocity, size_m, colour_at, tolerance)

    def _colour_at(self, image: ImageU8, intrinsics: CameraIntrinsics,
                   pose: Pose) -> Callable[[FloatArray], FloatArray | None]:
        """Ground point -> the mean colour about its pixel, over _COVER_PATCH target sizes
        in half-width (None: behind the camera or not wholly in the image)."""
        track = self._track
        assert track is not None
        size_m = track.size_m
        h = self.servo_config.target_height_m

        def colour(point: FloatArray) -> FloatArray | None:
            got = ground_scale(point, intrinsics, pose, h)
            if got is None or not got[1]:
                return None
            pixel, ppm = got
            return patch_colour(image, pixel, _patch_radius_px(size_m, ppm))
        return colour

    def _refuse_off_cover(self, m: GroundMeasurement, result: PerceptionStep,
                          ppm: float | None, t: float) -> None:
        """Not the target (`_emerges`): search on. Watched, one that stays put is kept as
        a look-alike, so it is avoided when the target does come out beside it; one that
        moves on as the target would is taken for it then (`CoverWatch.refuse`)."""
        self._drop(result)
        if self._stays_off_cover(m.position, t):
            self._keep_lookalike(m, result, ppm, t)

    def _stays_off_cover(self, position: FloatArray, t: float) -> bool:
        """A report refused as not coming out from under the cover, watched
        (`CoverWatch.refuse`): has it stayed put or gone elsewhere (a look-alike)?"""
        track = self._track
        assert track is not None
        return track.cover.refuse(t, position, track.filter.peek(t).velocity, track.size_m)

    def _keep_lookalike(self, m: GroundMeasurement, result: PerceptionStep,
                        ppm: float | None, t: float, floor: FloatArray | None = None) -> None:
        """The target report `m` is a look-alike that stays put: known from now on (or
        seen again, where it is known); `floor`: its ray met with the ground, where it
        was found at rest there (`_Lookalike.floor`)."""
        # As a look-alike's report, with its centroid's noise, not the target's allowance
        # for a hidden part: a small object reads as a mostly hidden target, and updated
        # with that noise a brick's estimate stayed where its velocity had carried it,
        # off the brick.
        size_px = result.size_px or _mask_size_px(result.target)
        if ppm:
            noise_m = self._lookalike_noise_px(size_px) / ppm
            m = GroundMeasurement(m.timestamp, m.position, noise_m ** 2 * np.eye(2))
        known = self._nearest_lookalike(m)
        if known is None and len(self._lookalikes) < _MAX_LOOKALIKES:
            known = _Lookalike(self._lookalike_filter(m), size_px / ppm if ppm else 0.0, t,
                               False)
            self._lookalikes.append(known)
        elif known is not None:
            # Seen to stay put again: its estimate stays where it is (else its spread,
            # grown unseen, soon matches reports anywhere).
            known.seen(m)
        if known is not None and floor is not None:
            known.floor = GroundMeasurement(t, floor, m.covariance)

    def _left_view(self, intrinsics: CameraIntrinsics, prior: TargetPrior) -> bool:
        """Was the target lost at (or beyond) the image's border rather than hidden? Then
        its manoeuvre is real (it turned out of view) and is kept in the prediction. Its
        last view cut by the edge says so too: the prediction's centre may lie a little
        inside while the target drives out (measured: a car at 2.8 m/s leaving by the top,
        its predicted centre 12 pixels in, was taken as hidden and rewound to a view from
        the corner before, 0.7 s old; the prediction ran off the road)."""
        if prior.center_px is None or (self._track is not None and self._track.at_border):
            return True
        u, v = prior.center_px
        pad = 0.5 * self._track.size_m * (prior.px_per_m or 0.0) if self._track else 0.0
        return bool(u < pad or v < pad or u > intrinsics.width - pad
                    or v > intrinsics.height - pad)

    def _may_coast(self, t: float) -> bool:
        """Within the coast bounds: time and distance since the last sighting, and, for a
        target that left the image rather than hid, the prediction's uncertainty."""
        track = self._track
        if track is None or track.last_seen is None:
            return False
        cfg = self.tracking
        since_t, since_xy = self._coast_origin(track, t)
        if t - since_t > cfg.coast_s:
            return False
        est = track.filter.peek(t)
        if not track.filter.hidden and est.position_std_m > cfg.coast_std_m:
            return False  # it left the image manoeuvring: its prediction soon says little
        ahead = est.position - since_xy
        return float(np.linalg.norm(ahead)) <= cfg.coast_m

    def _coasts(self, t: float) -> bool:
        """Does the follower fly along the prediction? Within the coast bounds, but not
        once a hidden target's prediction has lain in plain view off what hid it (no
        passage: there `CoverWatch.overran` holds it back) for `_unseen_s`, the target not
        seen there: it stopped or turned under the cover. The prediction still gates
        re-detection and look-alikes as within the bounds."""
        if not self._may_coast(t):
            return False
        track = self._track
        assert track is not None
        return not track.filter.hidden or track.cover.axis is not None or \
            track.cover.bare_for(t) <= self._unseen_s()

    def _unseen_s(self) -> float:
        """How long a hidden target's prediction may lie in plain view off its cover, the
        target not seen there, before the coast ends (s): _UNSEEN_S, or _UNSEEN_DETECTS
        re-detections where they cost more (a target coming out is seen in one)."""
        return max(_UNSEEN_S, _UNSEEN_DETECTS * self._redetect_s())

    def _coast_origin(self, track: _Track, t: float) -> tuple[float, FloatArray]:
        """Where the coast's bounds count from: the last sighting, or, while a hidden
        target's prediction still lies on what hid it (within `coast_cover_s` of the
        sighting), the last time it did."""
        assert track.last_seen is not None
        since = track.last_seen
        covered = track.cover.covered
        if track.filter.hidden and covered is not None and \
                covered.timestamp > since.timestamp and \
                t - since.timestamp <= self.tracking.coast_cover_s:
            return covered.timestamp, covered.position
        return since.timestamp, since.position

    def _note_frame_time(self, t: float) -> None:
        """Perception's period as the follower sees it: the interval between the frames
        it is given (behind a latest-frame reader, its processing time)."""
        last = self._last_frame_t
        self._last_frame_t = t
        if last is not None and 0.0 < t - last <= _MAX_LEAD_S:
            self._frame_intervals.append(t - last)
            if self._detected_last:
                self._detect_intervals.append(t - last)

    def _redetect_s(self) -> float:
        """What a re-detection costs as measured (s): the mean interval after the last
        frames the detector ran on (behind a latest-frame reader, its processing time);
        unknown (inf) before the first."""
        d = self._detect_intervals
        return sum(d) / len(d) if d else math.inf

    def _period_s(self) -> float:
        """Perception's period as measured (s; 0 before two frames)."""
        if not self._frame_intervals:
            return 0.0
        return min(sum(self._frame_intervals) / len(self._frame_intervals), _MAX_LEAD_S)

    def _lead_s(self) -> float:
        """How far ahead of the frame's capture its command takes effect (s): the
        configured `[servo] latency_s`, or (auto) perception's period as measured."""
        cfg = self.servo_config.latency_s
        return self._period_s() if cfg == "auto" else float(cfg)

    def _vehicle_ahead(self, vs: VehicleState, ahead_s: float) -> tuple[FloatArray, FloatArray]:
        """Where the vehicle will be `ahead_s` after its state `vs`, and its velocity then
        (world xy): on at its velocity, or, while it flies a plan sent before, along that
        plan (reached with the velocity loop's lag, `velocity_time_constant_s`)."""
        if self._planned is None or ahead_s <= 0.0 or vs.mode is not FlightMode.VELOCITY:
            return vs.position[:2] + vs.velocity[:2] * ahead_s, vs.velocity[:2]
        effect, command = self._planned
        tau = self.servo_config.velocity_time_constant_s
        n = max(1, math.ceil(ahead_s / _PLAN_STEP_S))
        dt = ahead_s / n
        here, v = vs.position[:2].copy(), vs.velocity[:2].copy()
        for i in range(n):
            elapsed = vs.timestamp + (i + 0.5) * dt - effect
            wanted = command.velocity_at(elapsed)[:2] if elapsed >= 0.0 else v
            here, v = lagged_step(here, v, wanted, dt, tau)
        return here, v

    def _plan(self, track: _Track, start: float, vehicle: tuple[FloatArray, FloatArray],
              xy: FloatArray, coasting: bool, intrinsics: CameraIntrinsics,
              vs: VehicleState) -> FloatArray | None:
        """The commands until the next result is due, when results come
        `plan_min_period_s` or more apart: the servo along the prediction from `start`
        (when this command takes effect), one every _PLAN_STEP_S, as far as the
        prediction is better than `[tracking] coast_std_m` (beyond, flying on a guess
        loses more than hovering: measured at 1.7 s, docs/realism.md) and, while
        coasting, the coast bound. `vehicle`: its xy and velocity at `start`. (n, 2)
        world xy m/s, or None."""
        period = self._period_s()
        if period <= 0.0 or period < self.servo_config.plan_min_period_s:
            return None
        span = min(_PLAN_SPAN * period, MAX_PLAN_S)
        if coasting and track.last_seen is not None:
            since_t, _ = self._coast_origin(track, start)
            span = min(span, since_t + self.tracking.coast_s - start)
        n = int(span / _PLAN_STEP_S + 1e-9)
        if n < 1:
            return None
        targets = self._predicted(track, start, n)
        if not targets:
            return None
        return self.servo.plan(vehicle[0], vehicle[1], xy, targets, _PLAN_STEP_S,
                               self._plan_limit(intrinsics, vs))

    def _predicted(self, track: _Track, start: float, n: int
                   ) -> list[tuple[FloatArray, FloatArray | None]]:
        """The target's predicted position and feedforward every _PLAN_STEP_S after
        `start`, at most `n`, as far as the prediction is better than `[tracking]
        coast_std_m` (beyond, it says little: the vehicle stops instead)."""
        ahead = track.filter.copy()
        targets: list[tuple[FloatArray, FloatArray | None]] = []
        for i in range(1, n + 1):
            est = ahead.predict(start + i * _PLAN_STEP_S)
            if est.position_std_m > self.tracking.coast_std_m:
                break
            targets.append((est.position, self._feedforward(est)))
        return targets

    def _feedforward_from(self, track: _Track, calm: TargetEstimate,
                          predicted: bool) -> TargetEstimate:
        """The estimate the feedforward takes: the gates' (`calm`, predicted to when the
        command lands), or, while the target is seen in reports that come densely (at
        least every _FF_MAX_PERIOD_S) and clean (white noise under _FF_MAX_NOISE_M), the
        motion of the estimate fed their measured noise (`_update_ff_filter`): it follows
        a turn sooner. Not on noisy or sparse reports: an estimate with 8x the
        manoeuvres took the default rc_car from 0.31 to 0.73 m under paper_dino's
        estimated pose (its noise is partly slow drift, which the white noise misses),
        and car_3mps_r3 from 0.55 to 0.67 m under DINO's latency alone."""
        if predicted or track.ff_filter is None or track.white_n < _WHITE_MIN_N or \
                track.white > _FF_MAX_NOISE_M ** 2 or self._period_s() > _FF_MAX_PERIOD_S:
            return calm
        measured = track.ff_filter.peek(calm.timestamp)
        return replace(calm, velocity=measured.velocity, acceleration=measured.acceleration)

    def _feedforward(self, est: TargetEstimate) -> FloatArray:
        """The target's velocity, led by the vehicle's velocity lag (its acceleration times
        `feedforward_lead_s`) and turned along its turn (`feedforward_turn_s`), so the
        vehicle's velocity meets the target's in a turn rather than after it."""
        cfg = self.servo_config
        return turn_feedforward(est.velocity, est.acceleration, cfg.feedforward_lead_s,
                                cfg.feedforward_turn_s)

    def _view_budget(self, intrinsics: CameraIntrinsics) -> ViewBudget | None:
        cfg = self.servo_config
        if not cfg.keep_in_view:
            return None
        return ViewBudget(intrinsics, self.mount, cfg.view_margin, cfg.velocity_time_constant_s)

    def _view_limit(self, intrinsics: CameraIntrinsics, vs: VehicleState,
                    est: TargetEstimate, track: _Track | None, t: float, start: float,
                    vehicle: tuple[FloatArray, FloatArray]
                    ) -> Callable[[FloatArray], FloatArray] | None:
        """The tilt budget on this frame's command; released for a catch-up
        (fan_core.control.catch_up) while the target is in sight (`track`, None while
        coasting) and holding it in view would keep the follower behind: until
        `_release_until` while in sight. A release for a target that escapes either way
        (no roll-out has it back in view) lasts until `_chase_until`, through the coast
        that follows: the chase is what brings it back, and the budget on the lagging
        prediction's pixel held the vehicle near rest while the target was gone."""
        cfg = self.servo_config
        budget = self._view_budget(intrinsics)
        if budget is None or t < self._chase_until:
            return None
        target = np.array([est.position[0], est.position[1], cfg.target_height_m])
        velocity, position, yaw = vs.velocity[:2].copy(), vs.position.copy(), vs.yaw

        def limit(command: FloatArray) -> FloatArray:
            held = budget.limit(command, velocity, target, position, yaw)
            if track is None or cfg.catch_up_out_s <= 0.0 or \
                    float(np.linalg.norm(held - command)) <= _HELD_MPS:
                return held
            if t < self._release_until or \
                    self._release(track, start, vehicle, command, held, budget, vs):
                return command
            return held
        return limit

    def _release(self, track: _Track, start: float, vehicle: tuple[FloatArray, FloatArray],
                 command: FloatArray, held: FloatArray, budget: ViewBudget,
                 vs: VehicleState) -> bool:
        """Whether to release the budget for a catch-up (and until when: the free
        roll-out's excursion out of view and back)."""
        cfg = self.servo_config
        # Without a fix: out of the image, then a re-detection (1.7 s with SAM: never).
        max_out_s = cfg.catch_up_out_s - self._redetect_s()
        if max_out_s <= 0.0 or \
                float(np.linalg.norm(track.filter.estimate().acceleration)) > _MANOEUVRE_MPS2:
            return False
        steps = int(cfg.catch_up_horizon_s / _PLAN_STEP_S + 1e-9)
        targets = self._predicted(track, start, steps)
        if len(targets) < 2:
            return False
        z, yaw, height = float(vs.position[2]), vs.yaw, cfg.target_height_m
        plan_limit = self._plan_limit_for(budget, vs)
        kept = outlook(self.servo, budget, vehicle[0], vehicle[1], z, yaw, held, targets,
                       _PLAN_STEP_S, height, plan_limit)
        free = outlook(self.servo, budget, vehicle[0], vehicle[1], z, yaw, command, targets,
                       _PLAN_STEP_S, height, None)
        if not worth_release(kept, free, _CATCH_UP_GAIN, max_out_s):
            return False
        if free.back_in_s is None:
            self._chase_until = start + cfg.catch_up_horizon_s
        else:
            self._release_until = start + free.back_in_s
        return True

    def _plan_limit(self, intrinsics: CameraIntrinsics, vs: VehicleState) -> PlanLimit | None:
        budget = self._view_budget(intrinsics)
        return None if budget is None else self._plan_limit_for(budget, vs)

    def _plan_limit_for(self, budget: ViewBudget, vs: VehicleState) -> PlanLimit:
        """The tilt budget along a plan: the rolled-out vehicle at its present height and
        heading."""
        z, yaw, height = float(vs.position[2]), vs.yaw, self.servo_config.target_height_m

        def limit(command: FloatArray, here: FloatArray, velocity: FloatArray,
                  target: FloatArray) -> FloatArray:
            return budget.limit(command, velocity, np.array([target[0], target[1], height]),
                                np.array([here[0], here[1], z]), yaw)
        return limit

    # -- helpers -----------------------------------------------------------------------
    def _reached_altitude(self, vs: VehicleState) -> bool:
        # The vehicle decides when its take-off is complete: it then holds (mode HOLD).
        return vs.mode is FlightMode.HOLD

    def _band(self, t: float, intrinsics: CameraIntrinsics, prior: TargetPrior,
              held: bool) -> None:
        """The altitude band (`[servo] climb_m`): climb while the target is near the
        image's edge or the tilt budget holds the command back, descend otherwise."""
        near = held
        if prior.center_px is not None:
            u, v = prior.center_px
            du = abs(u - 0.5 * intrinsics.width) / (0.5 * intrinsics.width)
            dv = abs(v - 0.5 * intrinsics.height) / (0.5 * intrinsics.height)
            near = near or max(du, dv) > self.servo_config.climb_edge
        self._band_step(t, 1.0 if near else -1.0)

    def _search_band(self, t: float, track: _Track | None) -> None:
        """Lost beyond the coast bounds: the altitude band climbs, to widen the view the
        target is looked for in (a stopped car came out of a canopy's shade at the image's
        edge, a drone turned back under it). Before the first sighting it holds: the
        follow altitude is where the reference view was taken."""
        lost = track is not None and track.last_seen is not None and \
            self.state is FollowerState.LOST
        self._band_step(t, 1.0 if lost else 0.0)

    def _band_step(self, t: float, direction: float) -> None:
        """Move the band at `climb_rate_mps` in `direction` (1 up, -1 down, 0 hold) over
        the time since its last step, within 0..climb_m. Its clock runs on every frame,
        so a step after a loss does not take the whole time lost at once."""
        cfg = self.servo_config
        last, self._band_time = self._band_time, t
        if cfg.climb_m <= 0 or last is None or direction == 0.0:
            return
        step = cfg.climb_rate_mps * max(t - last, 0.0) * direction
        self._climb = min(max(self._climb + step, 0.0), cfg.climb_m)

    def _command(self, timestamp: float, vs: VehicleState, xy: FloatArray,
                 plan: FloatArray | None = None) -> VelocityCommand:
        vz = self.altitude_gain * (self._hold_z + self._climb - float(vs.position[2]))
        vz = float(np.clip(vz, -1.0, 1.0))
        knots = None
        if plan is not None:
            # The height error closes along the plan as the altitude hold's P would.
            decay = np.exp(-self.altitude_gain * _PLAN_STEP_S * np.arange(1, len(plan) + 1))
            knots = np.column_stack([plan, vz * decay])
        return VelocityCommand(timestamp=timestamp, velocity=np.array([xy[0], xy[1], vz]),
                               yaw=self._yaw, plan=knots, plan_step_s=_PLAN_STEP_S)


def _gate_radius_m(cfg: TrackingConfig, track: _Track) -> float:
    """The motion gate's floor (m): `gate_min_m` and half the target's size in quadrature."""
    return math.hypot(cfg.gate_min_m, 0.5 * track.size_m)


def _recent_sighting(track: _Track, t: float) -> _Sighting | None:
    """The last sighting, if at most _STOP_WITHIN_S before `t`: where the rest gate lies."""
    since = track.last_seen
    return since if since is not None and t - since.timestamp <= _STOP_WITHIN_S else None


def _steady_velocity(track: _Track) -> FloatArray | None:
    """The velocity to predict a hidden target on with: the mean of the complete views'
    estimates over their last _STEADY_S where the last estimate is well off it, else the
    last one at their mean speed where its speed alone is off (None: the last estimate).
    Under latency and an estimated pose the estimate swings about the target's velocity
    (a 1.2 m/s car: 0.5-1.8 m/s from one 0.2 s to the next), and a tunnel's entrance
    caught at a low swing (0.04 m/s) left the car unfound at the exit. Ideal views slow
    down instead as the target slides under (a view 0.8 visible is still complete): a
    1.2 m/s car went under a bridge at 0.99 m/s, and came out 1.4 m ahead of its
    prediction; the mean speed keeps the last direction, where the mean velocity would
    turn a car that came out of a corner 1 s before back into it. Views in a steady turn
    (`_turn_heading`) give the heading of the line through them at the last, at their
    mean speed."""
    # `steady` ends with the last complete view's velocity (appended with `clean`) and
    # holds the _STEADY_S before it.
    recent = [v for _, v in track.steady]
    if len(recent) < 2:
        return None
    speed = float(np.mean([np.linalg.norm(v) for v in recent]))
    heading = _turn_heading(track) if speed >= _TURN_MIN_SPEED_MPS else None
    if heading is not None:
        return speed * np.array([math.cos(heading), math.sin(heading)])
    last = recent[-1]
    mean = np.mean(recent, axis=0)
    off = float(np.linalg.norm(last - mean))
    if off > max(_STEADY_OFF, _STEADY_OFF * float(np.linalg.norm(mean))):
        return mean
    last_speed = float(np.linalg.norm(last))
    if last_speed > 0.0 and abs(last_speed - speed) > _STEADY_SPEED_OFF * max(speed, 1.0):
        return last * (speed / last_speed)
    return None


def _turn_heading(track: _Track) -> float | None:
    """The heading (rad) at the last complete view where those of the last _STEADY_S
    turn steadily (a line in time fits their headings, turning fast enough), else None.
    In a steady turn their mean lags the last heading by half the turn: a 2 m/s drone
    rounding a corner under a tree was predicted 16 degrees outside it (the line's heading
    at the last view 81, the mean 64, the drone's own 80), and flown out of sight of
    where it came out. The last view's own heading (78 there) follows a turn's end less
    well (`drone_under_tree` 0.230 -> 0.328 m)."""
    if len(track.steady) < _TURN_MIN_VIEWS:
        return None
    times = np.array([t for t, _ in track.steady]) - track.steady[-1][0]
    headings = np.unwrap([math.atan2(float(v[1]), float(v[0])) for _, v in track.steady])
    design = np.stack([np.ones_like(times), times], axis=1)
    (at_last, rate), *_ = np.linalg.lstsq(design, headings, rcond=None)
    residual = float(np.sqrt(np.mean((headings - design @ np.array([at_last, rate])) ** 2)))
    if residual > _TURN_MAX_RESIDUAL or abs(float(rate)) < _TURN_MIN_RATE:
        return None
    return float(at_last)


def _off_segment_m(point: FloatArray, a: FloatArray, b: FloatArray) -> float:
    """The distance (m) from `point` to the segment from `a` to `b`."""
    ab = b - a
    length2 = float(ab @ ab)
    k = 0.0 if length2 <= 0.0 else float(np.clip((point - a) @ ab / length2, 0.0, 1.0))
    return float(np.linalg.norm(point - (a + k * ab)))


def _recast(point: FloatArray, pose: Pose, from_m: float, to_m: float) -> FloatArray | None:
    """Where the camera's ray through `point` (world xy, at height `from_m`) crosses
    height `to_m` (None when the camera is not above both): a report cast to the ground
    (`to_m` 0) and back."""
    camera = pose.position
    if camera[2] <= max(from_m, to_m):
        return None
    return np.asarray(camera[:2] + (point - camera[:2]) * (camera[2] - to_m) /
                      (camera[2] - from_m), dtype=float)


def _patch_radius_px(size_m: float, ppm: float) -> float:
    """The cover's patch (fan_core.estimation.cover): _COVER_PATCH target sizes in
    half-width, a pixel at least."""
    return max(_COVER_PATCH * size_m * ppm, 1.0)


def _centroid(result: PerceptionStep) -> tuple[float, float] | None:
    """The target's mask centroid as perception computed it (from its mask otherwise)."""
    if not len(result.target):
        return None
    if result.centroid is not None:
        return (float(result.centroid[0]), float(result.centroid[1]))
    fm = describe_mask(result.target.masks[0])
    if fm.area:
        return fm.centroid
    x0, y0, x1, y1 = result.target.boxes[0]
    return 0.5 * (x0 + x1), 0.5 * (y0 + y1)


def _cut_by_border(target: Detections) -> bool:
    if len(target) == 0:
        return False
    _, height, width = target.masks.shape
    return touches_border(target.boxes[0], (height, width))


def _mask_size_px(target: Detections) -> float:
    return math.sqrt(float(target.masks[0].sum())) if len(target) else 0.0
