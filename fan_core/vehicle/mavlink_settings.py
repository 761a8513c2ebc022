"""How the MAVLink adapter reaches the vehicle and how it flies it: a validated model.

Strict (no "50" for 50, no True for 1), every number finite and bounded; an invalid value
raises `MavlinkSettingsError` naming the field, the value and what is allowed.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from pydantic_core import ErrorDetails
from pymavlink.dialects.v20 import common as mavlink2

from fan_core.vehicle.mavlink_link import parse_connection
from fan_core.vehicle.setpoints import Geofence, SpeedLimits

_WHY = {
    "setpoint_rate_hz": "PX4 needs > 2 Hz; 20-50 Hz keeps OFFBOARD safe",
    "heartbeat_timeout_s": "PX4 sends a HEARTBEAT every second",
}

_TYPE_NAMES = {"float_type": "a number", "int_type": "an integer", "string_type": "a string",
               "bool_type": "true or false", "tuple_type": "a tuple"}


class MavlinkSettingsError(ValueError):
    """An invalid MavlinkSettings value; the message names the field."""


class MavlinkSettings(BaseModel):
    """Distances in metres, times in seconds, rates in Hz; ENU for `origin_enu`."""

    model_config = ConfigDict(strict=True, frozen=True, extra="forbid", allow_inf_nan=False)

    connection: str = "udpin:127.0.0.1:14540"
    target_system: int = Field(1, ge=1, le=255)
    target_component: int = Field(1, ge=1, le=255)
    # None: the vehicle's system id (a companion computer on the vehicle).
    source_system: int | None = Field(None, ge=1, le=255)
    source_component: int = Field(mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER, ge=1, le=255)
    setpoint_rate_hz: float = Field(50.0, ge=20.0, le=500.0)
    # LOCAL_POSITION_NED is requested at this rate, ATTITUDE at twice it.
    telemetry_rate_hz: float = Field(50.0, gt=0.0, le=500.0)
    heartbeat_timeout_s: float = Field(3.0, gt=1.0, le=60.0)
    command_timeout_s: float = Field(0.5, gt=0.0, le=10.0)
    extrapolate_s: float = Field(0.1, ge=0.0, le=1.0)
    prestream_s: float = Field(1.2, gt=0.0, le=10.0)
    retry_s: float = Field(0.5, gt=0.0, le=10.0)
    request_deadline_s: float = Field(15.0, gt=0.0, le=600.0)
    ready_deadline_s: float = Field(120.0, gt=0.0, le=3600.0)
    climb_speed: float = Field(1.0, gt=0.0, le=10.0)
    position_gain: float = Field(1.5, gt=0.0, le=10.0)  # 1/s: velocity per metre of error
    altitude_tolerance: float = Field(0.2, gt=0.0, le=5.0)
    max_speed_xy: float = Field(5.0, gt=0.0, le=30.0)
    max_speed_up: float = Field(2.0, gt=0.0, le=10.0)
    max_speed_down: float = Field(1.0, gt=0.0, le=10.0)
    max_yaw_rate: float = Field(1.5, gt=0.0, le=10.0)
    geofence_radius: float = Field(100.0, gt=0.0, le=10_000.0)  # horizontal, from take-off
    geofence_max_altitude: float = Field(30.0, gt=0.0, le=1_000.0)  # above the take-off point
    origin_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)  # where PX4's local origin is
    # A path may be given as text (it is checked when the key is loaded).
    signing_key_file: Path | None = Field(None, strict=False)
    signing_key_env: str | None = Field(None, min_length=1)
    signing_link_id: int = Field(0, ge=0, le=255)

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise MavlinkSettingsError(_describe(exc)) from None

    @field_validator("connection")
    @classmethod
    def _connection(cls, value: str) -> str:
        parse_connection(value)
        return value

    @field_validator("origin_enu")
    @classmethod
    def _origin(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(abs(x) > 1e6 for x in value):
            raise ValueError("each coordinate must be within +-1e6 m")
        return value

    @field_validator("signing_key_env")
    @classmethod
    def _one_key_source(cls, value: str | None, info: Any) -> str | None:
        if value is not None and info.data.get("signing_key_file") is not None:
            raise ValueError("give signing_key_file or signing_key_env, not both")
        return value

    def replace(self, **changes: Any) -> MavlinkSettings:
        """A copy with `changes`, validated like a new model."""
        return MavlinkSettings(**{**self.model_dump(), **changes})

    @property
    def speed_limits(self) -> SpeedLimits:
        return SpeedLimits(self.max_speed_xy, self.max_speed_up, self.max_speed_down,
                           self.max_yaw_rate)

    @property
    def geofence(self) -> Geofence:
        return Geofence(self.geofence_radius, self.geofence_max_altitude)


def _describe(exc: ValidationError) -> str:
    return "MavlinkSettings: " + "; ".join(_describe_one(e) for e in exc.errors())


def _describe_one(error: ErrorDetails) -> str:
    field = ".".join(str(p) for p in error["loc"]) or "(settings)"
    ctx = error.get("ctx") or {}
    kind = error["type"]
    bounds = {"greater_than_equal": (">=", "ge"), "greater_than": (">", "gt"),
              "less_than_equal": ("<=", "le"), "less_than": ("<", "lt")}
    if kind in bounds:
        op, key = bounds[kind]
        what = f"must be {op} {ctx[key]}"
    elif kind == "finite_number":
        what = "must be a finite number"
    elif kind in _TYPE_NAMES:
        what = f"must be {_TYPE_NAMES[kind]}, not {type(error['input']).__name__}"
    elif kind == "extra_forbidden":
        return f"{field}: unknown setting (see MavlinkSettings for the accepted names)"
    elif kind == "value_error":
        what = str(ctx.get("error", error["msg"]))
    else:
        what = error["msg"]
    why = f" ({_WHY[field]})" if field in _WHY else ""
    return f"{field} = {error['input']!r}: {what}{why}"


def load_signing_key(settings: MavlinkSettings) -> bytes | None:
    """The 32-byte MAVLink 2 signing key, from a file or an environment variable.

    Accepted: 64 hex characters (file or variable) or a file of exactly 32 raw bytes.
    Errors never show the key.
    """
    if settings.signing_key_file is not None:
        path = Path(settings.signing_key_file)
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise ValueError(f"signing key file {path}: cannot read it ({exc.strerror})") from exc
        source = f"signing key file {path}"
    elif settings.signing_key_env is not None:
        text = os.environ.get(settings.signing_key_env)
        if not text:
            raise ValueError(f"signing key: environment variable {settings.signing_key_env} "
                             f"is not set (export 64 hex characters)")
        raw = text.encode()
        source = f"environment variable {settings.signing_key_env}"
    else:
        return None
    if len(raw) == 32:
        return raw
    text = raw.decode("ascii", errors="replace").strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    raise ValueError(f"{source}: expected 64 hex characters or 32 raw bytes "
                     f"(got {len(raw)} bytes); make one with `openssl rand -hex 32`")
