"""The `[realism]` section of a scenario file (docs/scenarios.md, docs/realism.md).

    [realism]
    profile = "paper_dino"       # a documented set of the settings below
    [realism.latency]
    perception = 0.15            # a field given here wins over the profile's

Every model is off by default (profile "ideal"): a scenario without the section runs
exactly as before the section existed. A profile is a table of settings
(fan_sim.realism.profiles.PROFILES) laid under the file's own fields. New models add a
sub-section (`[realism.wind]`, ...) as a field of `RealismSection` and their settings to
the profiles.
"""

from __future__ import annotations

import copy
from typing import Annotated, Any, Literal, get_args

from pydantic import (
    Field,
    ModelWrapValidatorHandler,
    StrictFloat,
    StrictInt,
    ValidationError,
    ValidationInfo,
    ValidatorFunctionWrapHandler,
    field_validator,
    model_validator,
)

from fan_core.config import StrictModel
from fan_sim.realism.profiles import (
    OTHER_SECTIONS,
    PROFILES,
    ProfileName,
    assign,
    flat_settings,
    lookup,
    merged,
)
from fan_sim.realism.wind import WindSection

PoseSource = Literal["truth", "estimated"]
# A latency by name: the paper's pipelines (profiles.BackendName), "auto" or "measured".
LatencyName = Literal["auto", "measured", "dino_solo", "fastsam_dino", "sam_dino",
                      "majority_dino", "kmeans_dino"]
# A tracking latency by name: the paper's trackers (profiles.TrackerName).
TrackingName = Literal["deaot_dino", "siammask_dino"]


LatencySeconds = Annotated[StrictFloat, Field(ge=0.0, le=10.0)]
FullWell = Annotated[StrictFloat, Field(ge=100.0, le=1e6)]


class LatencySection(StrictModel):
    """How long perception takes: the command computed from a frame taken at t is applied
    at t + latency (plus transport), and frames that arrive meanwhile are dropped."""

    perception: LatencySeconds | LatencyName = Field(
        0.0, description="seconds per frame; or a pipeline of the paper (`dino_solo` "
        "63.8 ms, `fastsam_dino`, `sam_dino` 1.66 s, `majority_dino`, `kmeans_dino`, at "
        "the camera's size), `auto` (the one the scenario's detector stands for), or "
        "`measured` (this machine's compute time of each frame x `measured_factor`, not "
        "deterministic)")
    jitter_s: StrictFloat = Field(
        0.0, ge=0.0, le=5.0,
        description="standard deviation of each frame's latency (lognormal around "
        "the value above, seeded); not with `measured`")
    measured_factor: StrictFloat = Field(
        1.0, ge=0.01, le=1000.0,
        description="`measured`: the compute time is scaled by this (a slower "
        "target computer)")
    tracking: LatencySeconds | TrackingName | None = Field(
        None, description="staged: a frame that perception only tracks (the detector did "
        "not run: no detection, re-detection or look-alike check) takes this instead of "
        "`perception` (seconds, or the paper's tracker with the DINO features it keeps: "
        "`deaot_dino` 92 ms, `siammask_dino` 77 ms at 320x240); unset: every frame takes "
        "`perception`. Not with `measured`")

    @field_validator("perception", "tracking", mode="wrap")
    @classmethod
    def _one_message(cls, value: Any, handler: ValidatorFunctionWrapHandler,
                     info: ValidationInfo) -> Any:
        try:
            return handler(value)
        except ValidationError:
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                raise ValueError("seconds must be a finite number within 0..10") from None
            kinds = LatencyName if info.field_name == "perception" else TrackingName
            names = ", ".join(f"{n!r}" for n in get_args(kinds))
            raise ValueError(f"give seconds (0..10) or one of {names}") from None

    @model_validator(mode="after")
    def _check(self) -> LatencySection:
        if self.perception == "measured" and self.jitter_s > 0.0:
            raise ValueError("jitter_s is for a given latency; `measured` latencies vary "
                             "by themselves: set jitter_s = 0")
        if self.perception == "measured" and self.tracking is not None:
            raise ValueError("tracking is a staged latency beside a given one; `measured` "
                             "times every frame as it runs: unset tracking")
        return self


class CameraFaultsSection(StrictModel):
    """What the camera and its link do to the images the follower sees (never to the
    ground truth that metrics use)."""

    transport_latency_s: StrictFloat = Field(
        0.0, ge=0.0, le=2.0,
        description="each frame arrives this long after it was taken (its timestamp "
        "stays the capture time)")
    drop_rate: StrictFloat = Field(
        0.0, ge=0.0, le=0.5,
        description="long-run fraction of frames the link loses (Gilbert-Elliott)")
    drop_burst_frames: StrictFloat = Field(
        1.0, ge=1.0, le=50.0,
        description="mean length of a run of lost frames: 1 = never two in a row, "
        "1 / (1 - drop_rate) = independent losses, more = bursts")
    read_noise_dn: StrictFloat = Field(
        0.0, ge=0.0, le=50.0,
        description="Gaussian read noise, standard deviation in 8-bit levels")
    full_well_e: FullWell | None = Field(
        None, description="shot (Poisson) noise: electrons collected at full white "
        "(255); fewer = noisier; none = no shot noise")
    exposure_s: StrictFloat = Field(
        0.0, ge=0.0, le=0.1,
        description="exposure time: motion blur from the camera's motion during it "
        "(at most the frame period); 0 = none")
    exposure_std_ev: StrictFloat = Field(
        0.0, ge=0.0, le=3.0,
        description="auto-exposure drift: standard deviation of the image gain in "
        "stops (EV), a mean-reverting random walk")
    exposure_tau_s: StrictFloat = Field(
        5.0, ge=0.1, le=3600.0,
        description="correlation time of the exposure drift")
    exposure_step_ev: StrictFloat = Field(
        0.0, ge=0.0, le=3.0,
        description="size of sudden exposure steps (stops, random sign)")
    exposure_step_rate_hz: StrictFloat = Field(
        0.0, ge=0.0, le=10.0,
        description="how often exposure steps happen (Poisson, per second)")
    white_balance_std: StrictFloat = Field(
        0.0, ge=0.0, le=0.5,
        description="white-balance drift: standard deviation of the log gains of "
        "red and blue against green, mean-reverting")
    white_balance_tau_s: StrictFloat = Field(
        10.0, ge=0.1, le=3600.0,
        description="correlation time of the white-balance drift")
    jpeg_quality: Annotated[StrictInt, Field(ge=1, le=100)] | None = Field(
        None, description="JPEG-compress each frame at this quality (OpenCV); none = no "
        "compression")
    h264_bitrate_kbps: Annotated[StrictInt, Field(ge=20, le=100_000)] | None = Field(
        None, description="H.264-encode the frames at this bitrate (libx264 through PyAV, "
        "`pip install 'fan[stream]'`; ultrafast, zerolatency, no B-frames, the stream's "
        "settings) and decode them; none = no H.264; not with jpeg_quality")
    h264_gop: StrictInt = Field(
        15, ge=1, le=300,
        description="H.264: frames from one key frame to the next (a lost or poor key "
        "frame shows for at most this many)")

    @model_validator(mode="after")
    def _one_codec(self) -> CameraFaultsSection:
        if self.jpeg_quality is not None and self.h264_bitrate_kbps is not None:
            raise ValueError("a camera link carries one codec: set jpeg_quality or "
                             "h264_bitrate_kbps, not both")
        return self


class EstimatorSection(StrictModel):
    """The state estimate the follower reads with `pose = "estimated"` (in-process
    vehicle; under PX4 it is EKF2's own output and these are not used)."""

    rate_hz: StrictFloat = Field(
        50.0, ge=1.0, le=1000.0,
        description="telemetry rate: the estimate is a sample, held until the next")
    lag_s: StrictFloat = Field(
        0.0, ge=0.0, le=1.0,
        description="age of the estimate when the follower reads it")
    position_drift_m: StrictFloat = Field(
        0.0, ge=0.0, le=5.0,
        description="horizontal position error, each axis: standard deviation of a "
        "slow mean-reverting drift (GPS-grade: 0.1-0.5 m)")
    altitude_drift_m: StrictFloat = Field(
        0.0, ge=0.0, le=2.0,
        description="vertical position error (baro drift), the same way")
    drift_tau_s: StrictFloat = Field(
        30.0, ge=0.1, le=3600.0,
        description="correlation time of the position drifts")
    position_noise_m: StrictFloat = Field(
        0.0, ge=0.0, le=1.0,
        description="white noise on each position axis, per sample")
    velocity_noise_mps: StrictFloat = Field(
        0.0, ge=0.0, le=2.0,
        description="white noise on each velocity axis, per sample")
    attitude_drift_deg: StrictFloat = Field(
        0.0, ge=0.0, le=10.0,
        description="roll and pitch error: standard deviation of a mean-reverting "
        "drift")
    yaw_drift_deg: StrictFloat = Field(
        0.0, ge=0.0, le=30.0,
        description="heading error (magnetometer), the same way")
    attitude_tau_s: StrictFloat = Field(
        10.0, ge=0.1, le=3600.0,
        description="correlation time of the attitude drifts")
    attitude_noise_deg: StrictFloat = Field(
        0.0, ge=0.0, le=5.0,
        description="white noise on roll, pitch and yaw, per sample")


class RealismSection(StrictModel):
    """`[realism]`: every model between the simulator and the follower; off by default."""

    profile: ProfileName = Field(
        "ideal", description="a set of the settings below (docs/realism.md, *Profiles*); "
        "fields given in the file win over it")
    pose: PoseSource = Field(
        "truth", description="the vehicle state the follower reads: MuJoCo's `truth`, or "
        "`estimated` (estimator noise, drift and lag, `[realism.estimator]`; under PX4 "
        "EKF2's own estimate either way)")
    latency: LatencySection = Field(LatencySection(), description="`[realism.latency]`")
    camera: CameraFaultsSection = Field(
        CameraFaultsSection(), description="`[realism.camera]`")
    estimator: EstimatorSection = Field(
        EstimatorSection(), description="`[realism.estimator]`")

    @model_validator(mode="wrap")
    @classmethod
    def _apply_profile(cls, data: Any, handler: ModelWrapValidatorHandler[RealismSection]
                       ) -> RealismSection:
        if not isinstance(data, dict):
            return handler(data)  # an instance, or a mistake pydantic reports
        name = data.get("profile", "ideal")
        base = PROFILES.get(name) if isinstance(name, str) else None
        return handler(merged(copy.deepcopy(base), data) if base else data)

    @property
    def active(self) -> bool:
        """Any model on: otherwise the run takes the plain, ideal path."""
        mine = self.model_dump(exclude={"profile"})
        return mine != RealismSection().model_dump(exclude={"profile"})

    def with_profile(self, name: str) -> RealismSection:
        """This section with profile `name` under the settings in which it differs from
        its own profile (what its file set itself)."""
        own = RealismSection.model_validate({"profile": self.profile}).model_dump()
        return RealismSection.model_validate(
            {**_changes(own, self.model_dump()), "profile": name})


def under_profile(data: Any) -> Any:
    """Scenario data with its profile's settings of other sections (the wind) laid under
    the file's own; anything else is returned as it is (validation reports it)."""
    if not isinstance(data, dict) or not isinstance(data.get("realism", {}), dict):
        return data
    name = data.get("realism", {}).get("profile", "ideal")
    extra = OTHER_SECTIONS.get(name) if isinstance(name, str) else None
    return merged(copy.deepcopy(extra), data) if extra else data


def switch_profile(data: dict[str, Any], name: str, defaults: dict[str, Any]
                   ) -> dict[str, Any]:
    """Scenario data (a full dump) with [realism] profile `name` instead of its own: the
    section as `RealismSection.with_profile` gives it, and each setting the profiles give
    another section takes the new profile's value (or its default) where it still holds
    the old profile's (or the default). `defaults`: the sections' defaults, by name."""
    realism = RealismSection.model_validate(data["realism"])
    out = copy.deepcopy(data)
    out["realism"] = realism.with_profile(name).model_dump()
    old, new = flat_settings(OTHER_SECTIONS[realism.profile]), flat_settings(OTHER_SECTIONS[name])
    for key in set(old) | set(new):
        default = lookup(defaults, key)
        if lookup(out, key) == old.get(key, default):
            assign(out, key, new.get(key, default))
    return out


def _changes(base: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    """The entries of `new` that differ from `base`, table by table."""
    out: dict[str, Any] = {}
    for key, value in new.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            sub = _changes(base[key], value)
            if sub:
                out[key] = sub
        elif base.get(key) != value:
            out[key] = value
    return out


# The defaults of the other sections' settings the profiles give (for the table).
_OTHER_DEFAULTS = flat_settings({"world": {"wind": WindSection().model_dump()}})


def profile_table() -> str:
    """The profiles as a markdown table (docs/realism.md): one row per setting a profile
    changes, its default, and each profile's value (`-`: the default)."""
    defaults = flat_settings(RealismSection().model_dump())
    settings = {name: flat_settings(p) for name, p in PROFILES.items()}
    for name, other in OTHER_SECTIONS.items():  # outside [realism]: written in full
        settings[name].update({f"[{k.rsplit('.', 1)[0]}] {k.rsplit('.', 1)[1]}": v
                               for k, v in flat_settings(other).items()})
    defaults.update({f"[{k.rsplit('.', 1)[0]}] {k.rsplit('.', 1)[1]}": _OTHER_DEFAULTS.get(k)
                     for other in OTHER_SECTIONS.values() for k in flat_settings(other)})
    keys = sorted({k for s in settings.values() for k in s},
                  key=lambda k: (k.startswith("["), k.count("."), k.split(".")[0], k))
    names = list(PROFILES)
    lines = ["| setting | default | " + " | ".join(f"`{n}`" for n in names) + " |",
             "|---|---|" + "---|" * len(names)]
    for key in keys:
        cells = [_cell(settings[n][key]) if key in settings[n] else "-" for n in names]
        lines.append(f"| `{key}` | {_cell(defaults[key])} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _cell(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    return f"`{value:g}`" if isinstance(value, float) else f"`{value}`"
