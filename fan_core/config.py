"""Typed, validated configuration of the follower (perception, tracking, servo).

These sections appear inside scenario files (fan_sim) and in hardware configs alike.
Unknown fields are errors, so a typo never silently falls back to a default.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    model_validator,
)

# Largest pixel coordinate a query may give (an 8K frame is 7680 wide).
MAX_PIXEL = 10_000.0

# The choices of each option, named once: the fields below, the CLI's choices and
# fan_sim's RunOptions all use these (typing.get_args gives the values).
DescriptorName = Literal["color", "dino", "dinov2", "clip"]
DetectorName = Literal["pixel", "mask", "majority", "kmeans"]
SegmenterName = Literal["classical", "sam"]
Dtype = Literal["float32", "float16", "bfloat16"]
RedetectionName = Literal["auto", "tracker", "human"]
ServoKind = Literal["p", "pid"]


class StrictModel(BaseModel):
    """The base of every configuration model (follower config, scenario files).

    Unknown fields are errors, models are immutable, and no float may be NaN or
    infinite. Numbers and booleans are declared with pydantic's `StrictFloat` (an int
    is accepted), `StrictInt` and `StrictBool`, so `"320"`, `"yes"` or `true` is never
    silently converted into a number or a flag; containers stay lax, so the lists a TOML
    file gives fill tuple fields. Every numeric field has a lower and an upper bound
    (tests/fan_core/test_config.py checks both rules for every model).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


_Strict = StrictModel  # the former name, for code written against it

# A pixel coordinate of a query on the reference frame.
Pixel = Annotated[StrictFloat, Field(ge=0.0, le=MAX_PIXEL)]


class QuerySpec(StrictModel):
    """One labelled query. Exactly the field that matches `kind` must be given.

    kind = "click": `pixel` (u, v) on the reference frame, or (simulation only) `on`,
      the name of a scene object the simulated user clicks on (its projected centre).
    kind = "box": `box` (x0, y0, x1, y1) on the reference frame, or `on` as above.
    kind = "image": `image`, a path to an example RGB image, and `mask`, a path to a
      binary mask of the object in it (non-zero = object); without a mask, the object the
      segmenter finds inside a uniform border of background, else the whole image.
    kind = "text": `text`, needs a descriptor backend with a text encoder (CLIP).
    """

    label: str = Field(min_length=1, description="what the query names (target_label, "
                       "ground, tunnel, ...); queries sharing a label are averaged")
    kind: Literal["click", "box", "image", "text"] = Field(description="how it is given")
    pixel: tuple[Pixel, Pixel] | None = Field(
        None, description="click: `[u, v]` on the reference frame")
    box: tuple[Pixel, Pixel, Pixel, Pixel] | None = Field(
        None, description="box: `[x0, y0, x1, y1]` on the reference frame, x1 > x0, y1 > y0")
    on: str | None = Field(
        None, description="click or box, simulation only: the scene object the simulated "
        "user clicks on (its projected centre) or boxes")
    image: Path | None = Field(
        None, description="image: an example RGB image (relative to the scenario file)")
    mask: Path | None = Field(
        None, description="image: a binary mask of the object in it (non-zero = object); "
        "default: the object inside the image's border where that is uniform background "
        "(a crop with a margin), else the whole image")
    text: str | None = Field(None, description="text: needs the `clip` descriptor")

    @model_validator(mode="after")
    def _check_kind_fields(self) -> QuerySpec:
        given = {
            "click": self.pixel is not None or self.on is not None,
            "box": self.box is not None or self.on is not None,
            "image": self.image is not None,
            "text": bool(self.text),
        }
        if not given[self.kind]:
            need = {"click": "'pixel' or 'on'", "box": "'box' or 'on'", "image": "'image'",
                    "text": "'text'"}[self.kind]
            raise ValueError(f"query {self.label!r} of kind {self.kind!r} needs {need}")
        return self


class PerceptionConfig(StrictModel):
    descriptor: DescriptorName = Field(
        "color", description="per-pixel descriptor backend (color: weights-free)")
    detector: DetectorName = Field(
        "pixel", description="pixel: DINO-SOLO; mask: Seg masks x mean descriptor; "
        "majority / kmeans: the paper's baselines on Seg masks")
    segmenter: SegmenterName = Field(
        "classical", description="class-agnostic masks for the mask-level detectors and clicks")
    alpha: StrictFloat = Field(0.6, ge=-1.0, le=1.0, description="cosine threshold")
    target_label: str = Field("target", description="the label of the query to follow")
    queries: tuple[QuerySpec, ...] = Field((), description="[[perception.queries]] entries")
    min_area_px: StrictInt = Field(
        20, ge=1, le=1_000_000, description="smallest detection kept (pixels)")
    click_snap: StrictFloat = Field(
        0.06, ge=0.0, le=0.5, description="a target click that lands on the background "
        "beside a small object moves onto it when the object is within this fraction of "
        "the image's smaller side (query.snap_click; 0: the click as given)")
    stride: StrictInt = Field(
        4, ge=1, le=64, description="descriptor grid stride in pixels (color backend)")
    refine_masks: StrictBool = Field(
        True, description="re-decide the edges of grid-resolution masks on the frame's pixels")
    checkpoint: Path | None = Field(
        None, description="descriptor backend checkpoint (dino, dinov2, clip)")
    segmenter_checkpoint: Path | None = Field(None, description="SAM checkpoint")
    device: str = Field("cpu", description="torch device of the open-set backends")
    dtype: Dtype = Field(
        "float32", description="precision of the open-set backends")
    compile: StrictBool = Field(False, description="torch.compile the open-set backends")

    @model_validator(mode="after")
    def _target_among_queries(self) -> PerceptionConfig:
        labels = [q.label for q in self.queries]
        if self.queries and self.target_label not in labels:
            raise ValueError(
                f"target_label {self.target_label!r} is not among the query labels {labels}"
            )
        # Several queries may share a label (several examples of one object): they are
        # averaged into one query descriptor.
        return self

    @property
    def target_query(self) -> QuerySpec | None:
        """The (first) query that names the target; None without queries (a human names
        it live)."""
        return next((q for q in self.queries if q.label == self.target_label), None)


class TrackingConfig(StrictModel):
    """Tracking, re-detection, the world-frame target estimator, coasting and identity.

    Sizes are on the ground (metres), in standard deviations of the estimator, or
    relative to the target's own apparent size: none is in pixels, so a 320x240 and a
    1280x720 camera, at 4 m or at 8 m, behave alike (docs/tracking.md).
    """

    redetection: RedetectionName = Field(
        "auto", description="when lost: auto (stored descriptors), tracker (its own gated "
        "search) or human (wait for provide_click / provide_box)")
    tau: StrictInt = Field(
        5, ge=1, le=10_000, description="store the target's descriptor every tau frames")
    memory_size: StrictInt = Field(
        50, ge=1, le=10_000, description="stored descriptors kept (newest)")
    lost_after_frames: StrictInt = Field(
        3, ge=1, le=10_000, description="missed frames before LOST")
    min_confidence: StrictFloat = Field(
        0.5, ge=0.0, le=1.0,
        description="confidence = cosine to the target x visible fraction of its expected area")
    appearance_rate: StrictFloat = Field(0.1, ge=0.0, le=1.0,
        description="appearance model EMA rate")
    auto_search: Literal["gated", "frame"] = Field(
        "gated", description="auto re-detection: accept candidates only inside the motion "
        "gate (the estimator's prediction, widening while the target is away; a look-alike "
        "elsewhere is not taken), or anywhere in the frame (the paper's)")
    redetect_min_area: StrictFloat = Field(
        0.15, ge=0.0, le=1.0, description="a re-detected candidate must show at least this "
        "fraction of the target's expected area (a sliver at a tunnel's exit is enough)")
    # -- the world-frame estimator (fan_core/estimation) -----------------------------
    accel_std_mps2: StrictFloat = Field(
        2.0, gt=0.0, le=50.0, description="estimator: how hard the target manoeuvres, the standard "
        "deviation of its acceleration (m/s^2; Singer model)")
    accel_time_s: StrictFloat = Field(
        0.5, gt=0.0, le=60.0,
        description="estimator: how long a manoeuvre lasts, the time constant "
        "of the target's acceleration (s)")
    hidden_accel_std_mps2: StrictFloat = Field(
        0.5, gt=0.0, le=50.0,
        description="estimator: the same while the target is hidden (a car in a "
        "tunnel drives on): how fast the prediction's uncertainty, hence the search gate, "
        "widens")
    max_speed_mps: StrictFloat = Field(
        5.0, gt=0.0, le=30.0, description="estimator: the target's top speed; bounds the velocity "
        "uncertainty, so a long search widens at this speed at most")
    feedforward_measured_noise: StrictBool = Field(
        True, description="the feedforward's own estimate of the target's motion, fed the "
        "accepted reports with their measured white noise instead of the noise model's "
        "(centroid_noise), where that is under 1 cm and they come at least every 50 ms: "
        "the model bounds the worst frames, for the gates, and is 10x a clean mask's "
        "typical noise, which the feedforward follows a turn sooner on")
    centroid_noise: StrictFloat = Field(
        0.05, gt=0.0, le=1.0,
        description="estimator: standard deviation of the mask centroid, as a "
        "fraction of the target's size (the square root of its area); a partly hidden target "
        "adds its hidden part's offset")
    min_visible_fraction: StrictFloat = Field(
        0.8, ge=0.0, le=1.0, description="when the target disappears behind something, the "
        "estimate falls back to its last view at least this complete: sliding under a tunnel, "
        "its visible part's centroid slows down and lags")
    # -- gates (identity of motion) --------------------------------------------------
    gate_sigma: StrictFloat = Field(
        4.0, gt=0.0, le=100.0,
        description="a track update or re-detection is the target only within "
        "this many standard deviations of the estimator's prediction (Mahalanobis gate)")
    gate_min_m: StrictFloat = Field(
        0.3, ge=0.0, le=100.0, description="smallest radius of the motion gate on the ground (m)")
    gate_scale: StrictFloat = Field(
        3.0, gt=0.0, le=100.0,
        description="without a world prior (perception on its own): gate radius "
        "in target sizes around the image-space prediction")
    search_growth: StrictFloat = Field(
        5.0, ge=0.0, le=1000.0,
        description="without a world prior: growth of the re-detection gate "
        "while lost, in target sizes per second")
    image_prediction_s: StrictFloat = Field(
        0.3, ge=0.0, le=60.0,
        description="without a world prior: how far ahead the image-space motion "
        "model extrapolates; image motion mixes the target's with the camera's")
    # -- through occlusion -----------------------------------------------------------
    coast_s: StrictFloat = Field(
        3.0, ge=0.0, le=600.0,
        description="while lost, fly along the predicted track for at most this "
        "long (s) after the last sighting; then hover and search the whole frame (a "
        "hidden target whose prediction ran out from under what hid it in plain view, the "
        "target not seen there: 0.5 s after, over the last point it lay on the cover)")
    coast_m: StrictFloat = Field(
        6.0, ge=0.0, le=1000.0, description="... and at most this far (m) from the last sighting")
    coast_std_m: StrictFloat = Field(
        1.0, gt=0.0, le=100.0,
        description="... and, for a target that left the image (rather than one "
        "hidden, predicted straight on), while its predicted position is better than this (m, "
        "standard deviation): a target that turned out of view is soon anywhere")
    coast_cover_s: StrictFloat = Field(
        20.0, ge=0.0, le=600.0,
        description="... but while a hidden target's prediction still lies on what hid it "
        "(the same colour as where it went under: a long tunnel), coast_s and coast_m "
        "count from there, for at most this long (s) after the last sighting (0: never)")
    cover_tolerance: StrictFloat = Field(
        0.06, gt=0.0, le=1.0,
        description="... the prediction lies on the cover while the mean colour about it "
        "differs from the cover's by at most this (RMS over R, G, B in 0-1; in proportion "
        "for a cover darker than daylit ground, mean 0.25); a cover "
        "differs from the ground in hue by more than this (RMS of each channel over the "
        "channels' mean) or in brightness by more than 1.6x")
    search_hover_s: StrictFloat = Field(
        3.0, ge=0.0, le=600.0,
        description="a target lost in plain view (not hidden), beyond the coast bounds: "
        "hover where the coast ended this long (s), then fly over its last sighting")
    # -- identity of appearance (look-alikes) ----------------------------------------
    lookalike_check_s: StrictFloat = Field(
        0.5, ge=0.0, le=600.0,
        description="while tracking, look over the whole frame this often (s) for "
        "objects like the target; a re-detection in a known look-alike's place is refused "
        "(0: never look)")
    lookalike_memory_s: StrictFloat = Field(
        30.0, ge=0.0, le=3600.0, description="a look-alike not seen for this long (s) is forgotten")
    noise_match_rate: StrictFloat = Field(
        0.05, ge=0.0, le=1.0, description="estimator: covariance matching, the weight of each "
        "innovation in the running mean that sets the measurement noise the model misses (the "
        "telemetry's pose noise); 0: off")
    noise_match_max_m: StrictFloat = Field(
        0.15, ge=0.0, le=10.0, description="estimator: at most this much (m, standard "
        "deviation) is added to the measurement noise by covariance matching")
    manoeuvre_sigma: StrictFloat = Field(
        3.0, gt=0.0, le=100.0, description="estimator: manoeuvre detection; the running mean "
        "of the innovations (whitened) beyond this many of its own standard deviations is a "
        "manoeuvre the model did not expect (a turn at speed), and scales up the "
        "acceleration model in proportion")
    manoeuvre_max_scale: StrictFloat = Field(
        1.0, ge=1.0, le=20.0, description="estimator: ... by at most this factor (1: off, the "
        "default: under paper_dino it kept fast targets in some runs and lost others, "
        "docs/tracking.md)")
    # -- the camera's pose -------------------------------------------------------------
    pose_at_capture: StrictBool = Field(
        True, description="cast each frame with the vehicle's state at the frame's capture "
        "time (its timestamp), interpolated between the states the follower read, not the "
        "state read when perception starts on it: telemetry and processing are not in step "
        "with the camera")
    pose_extrapolation_s: StrictFloat = Field(
        0.1, ge=0.0, le=1.0, description="a capture time after the newest state read (telemetry "
        "older than the frame) is extrapolated along the velocity and the angular rate by at "
        "most this (s)")


class ServoConfig(StrictModel):
    kind: ServoKind = Field(
        "p", description="p uses kp alone; pid adds ki and kd (so a file can hold both)")
    kp: StrictFloat = Field(1.0, ge=0.0, le=20.0,
        description="1/s: m/s of command per metre of offset")
    ki: StrictFloat = Field(0.0, ge=0.0, le=20.0, description="1/s^2, pid only")
    kd: StrictFloat = Field(0.0, ge=0.0, le=10.0, description="s (unitless gain on m/s), pid only")
    integral_limit: StrictFloat = Field(1.0, ge=0.0, le=100.0, description="m*s, anti-windup clamp")
    integral_band_m: StrictFloat = Field(
        0.5, gt=0.0, le=100.0, description="pid with feedforward: the integral learns errors "
        "within this (m) only, the residual the feedforward misses, not an approach")
    feedforward: StrictBool = Field(
        True, description="add the estimated target velocity (led by the vehicle's velocity "
        "lag, feedforward_lead_s) to the P / PID command: a target at constant speed "
        "is followed without lag")
    filter_cutoff_hz: StrictFloat = Field(5.0, gt=0.0, le=1e6,
        description="low-pass on the command")
    max_speed_mps: StrictFloat = Field(3.0, gt=0.0, le=30.0, description="horizontal speed clamp")
    max_accel_mps2: StrictFloat = Field(
        10.0, gt=0.0, le=1e6,
        description="slew limit on the command (m/s^2); keeping the target in "
        "view is the tilt budget's job (keep_in_view)")
    keep_in_view: StrictBool = Field(
        True, description="tilt budget: limit the acceleration (hence the tilt of the rigid "
        "camera) so that the target's predicted position stays inside the image margin")
    view_margin: StrictFloat = Field(
        0.05, ge=0.0, lt=1.0, description="tilt budget: the margin, as a fraction of the "
        "image's half width / height kept free at each edge")
    velocity_time_constant_s: StrictFloat = Field(
        0.4, gt=0.0, le=10.0, description="how fast the vehicle reaches a commanded velocity (its "
        "velocity loop's time constant; PX4 about 1 / MPC_XY_VEL_P_ACC): the tilt budget's "
        "model of the vehicle (the feedforward's lead is feedforward_lead_s)")
    target_height_m: StrictFloat = Field(0.0, ge=0.0, le=100.0,
        description="target height above ground")
    climb_m: StrictFloat = Field(
        3.0, ge=0.0, le=50.0, description="altitude band: climb up to this much (m) above "
        "the follow altitude while the target is near the image's edge (climb_edge), the "
        "tilt budget holds the command back or the search for a target lost beyond the "
        "coast bounds goes on, to widen the view; back down when it is safe (0: off)")
    climb_rate_mps: StrictFloat = Field(
        0.5, gt=0.0, le=10.0, description="altitude band: how fast it climbs and descends (m/s)")
    climb_edge: StrictFloat = Field(
        0.6, gt=0.0, lt=1.0, description="altitude band: the target counts as near the edge "
        "beyond this fraction of the image's half width / height from its centre")
    feedforward_lead_s: StrictFloat = Field(
        0.55, ge=0.0, le=10.0, description="the feedforward leads the target's velocity by "
        "its acceleration times this (s): the vehicle's whole velocity lag behind a command "
        "(its velocity loop, velocity_time_constant_s, plus its attitude loop and the "
        "command's low-pass), so its velocity meets the target's in a turn")
    feedforward_turn_s: StrictFloat = Field(
        0.4, ge=0.0, le=2.0, description="in a turn, the feedforward is turned by the "
        "target's turn rate (normal acceleration / speed) times this (s): the command's delay "
        "and the estimate's lag behind the turn, led along the curved path, not the chord "
        "(0: the straight lead only)")
    catch_up_out_s: StrictFloat = Field(
        0.9, ge=0.0, le=5.0, description="catch-up: the tilt budget is released when holding "
        "the target in view would keep the follower behind and a roll-out without it closes "
        "the gap with the target without a fix for at most this (s): out of the image, then "
        "a re-detection (its cost as measured), back in view by catch_up_horizon_s; where "
        "neither roll-out has it back by then, when the free one ends a fifth nearer (a chase, "
        "kept for catch_up_horizon_s through the coast after the loss) (0: never released)")
    catch_up_horizon_s: StrictFloat = Field(
        2.0, gt=0.0, le=5.0, description="catch-up: how far ahead (s) the two roll-outs, with "
        "and without the tilt budget, are compared")
    latency_s: Literal["auto"] | Annotated[StrictFloat, Field(ge=0.0, le=2.0)] = Field(
        "auto", description="how long after a frame's capture its command takes effect (s): "
        "the servo acts on the target and the vehicle predicted that far ahead. auto: "
        "perception's period as the follower sees it, the mean interval between the frames "
        "it gets (behind a latest-frame reader, its processing time); 0: no prediction")
    plan_min_period_s: StrictFloat = Field(
        0.2, ge=0.0, le=1e6, description="when perception's period (the mean interval "
        "between the frames the follower gets) is at least this (s), each command carries a "
        "plan: the P / PID servo's velocities along the target's prediction until the next "
        "result is due, as far as the prediction is better than [tracking] coast_std_m, "
        "which the vehicle flies in the meantime instead of holding one velocity and then "
        "hovering when it goes stale (a large value: never)")


class FollowerConfig(StrictModel):
    perception: PerceptionConfig = PerceptionConfig()
    tracking: TrackingConfig = TrackingConfig()
    servo: ServoConfig = ServoConfig()
