"""MavlinkSettings: strict, finite and bounded; every error names the field."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from fan_core.vehicle.mavlink_settings import MavlinkSettings, MavlinkSettingsError


def test_defaults_are_valid_and_frozen() -> None:
    s = MavlinkSettings()
    assert s.connection == "udpin:127.0.0.1:14540" and s.setpoint_rate_hz == 50.0
    with pytest.raises(Exception, match="frozen"):
        s.setpoint_rate_hz = 10.0  # type: ignore[misc]


@pytest.mark.parametrize(("changes", "message"), [
    ({"setpoint_rate_hz": 5.0}, "setpoint_rate_hz = 5.0: must be >= 20"),
    ({"setpoint_rate_hz": math.nan}, "setpoint_rate_hz = nan: must be a finite number"),
    ({"max_speed_xy": math.inf}, "max_speed_xy = inf: must be a finite number"),
    ({"max_speed_xy": 1e300}, "max_speed_xy = 1e+300: must be <= 30"),
    ({"geofence_radius": 0.0}, "geofence_radius = 0.0: must be > 0"),
    ({"command_timeout_s": -1.0}, "command_timeout_s = -1.0: must be > 0"),
    ({"heartbeat_timeout_s": 0.5}, "heartbeat_timeout_s = 0.5: must be > 1"),
    ({"target_system": 0}, "target_system = 0: must be >= 1"),
    ({"target_system": 256}, "target_system = 256: must be <= 255"),
    ({"setpoint_rate_hz": "50"}, "setpoint_rate_hz = '50': must be a number, not str"),
    ({"target_system": True}, "target_system = True: must be an integer, not bool"),
    ({"origin_enu": [0.0, 0.0, 0.0]}, "origin_enu = [0.0, 0.0, 0.0]: must be a tuple"),
    ({"origin_enu": (0.0, math.nan, 0.0)}, "origin_enu.1 = nan: must be a finite number"),
    ({"origin_enu": (0.0, 2e6, 0.0)}, "within +-1e6 m"),
    ({"connection": "tcp:localhost:5760"}, "accepted forms"),
    ({"connection": "udpout::14550"}, "udpout needs a destination host"),
    ({"signing_key_file": Path("k"), "signing_key_env": "K"}, "not both"),
    ({"setpoint_hz": 50.0}, "setpoint_hz: unknown setting"),
])
def test_invalid_values_name_the_field(changes: dict, message: str) -> None:
    with pytest.raises(MavlinkSettingsError) as err:
        MavlinkSettings(**changes)
    text = str(err.value)
    assert message in text, text
    assert "pydantic" not in text and "errors.pydantic.dev" not in text
    assert isinstance(err.value, ValueError)


def test_replace_validates_like_a_new_model() -> None:
    s = MavlinkSettings().replace(max_speed_xy=3.0, origin_enu=(1.0, 2.0, 3.0))
    assert s.max_speed_xy == 3.0 and s.origin_enu == (1.0, 2.0, 3.0)
    with pytest.raises(MavlinkSettingsError, match="max_speed_xy = -1.0"):
        s.replace(max_speed_xy=-1.0)


def test_a_key_file_may_be_given_as_text() -> None:
    assert MavlinkSettings(signing_key_file="key.hex").signing_key_file == Path("key.hex")  # type: ignore[arg-type]
