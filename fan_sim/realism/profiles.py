"""The `[realism]` profiles and the paper's perception rates.

A profile is a table of settings of the `[realism]` section (fan_sim.realism.config):
`profile = "paper_dino"` puts them under whatever the scenario file sets itself (the
file's fields win). docs/realism.md shows the table (config.profile_table(), kept current by
tests/fan_sim/realism/test_config.py). New realism models add their settings here, under
their own key (e.g. "wind"), and their fields to the section.

The perception rates are the paper's (Maalouf et al., *Follow Anything*), measured on an
NVIDIA GeForce RTX 2070 laptop GPU, table "Runtime in frames per second (FPS) for the
detection phase of the system" (table:compete), and, for the baselines, the text of the
ablation (majority voting 0.32 FPS, K-means 0.03 FPS, frame size not given).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Literal

BackendName = Literal["dino_solo", "fastsam_dino", "sam_dino", "majority_dino", "kmeans_dino"]


@dataclass(frozen=True)
class BackendRate:
    """Frames per second of one of the paper's pipelines at its two frame sizes."""

    what: str
    fps_320x240: float
    fps_640x480: float

    def latency_s(self, width: int, height: int) -> float:
        """Seconds per frame (1 / fps) at `width` x `height`: linear in the pixel count
        between the paper's two sizes, the nearer size's figure outside them."""
        lo, hi = 320 * 240, 640 * 480
        share = min(max((width * height - lo) / (hi - lo), 0.0), 1.0)
        fps = self.fps_320x240 + share * (self.fps_640x480 - self.fps_320x240)
        return 1.0 / fps


BACKENDS: dict[str, BackendRate] = {
    "dino_solo": BackendRate("Ours with just DINO (no SAM or FastSAM): DINO-SOLO", 15.67, 14.37),
    "fastsam_dino": BackendRate("Ours with FastSAM", 9.153, 9.172),
    "sam_dino": BackendRate("Ours with SAM (SAM + DINO)", 0.601, 0.536),
    "majority_dino": BackendRate("majority voting baseline (size not given)", 0.32, 0.32),
    "kmeans_dino": BackendRate("K-means baseline (size not given)", 0.03, 0.03),
}

# `latency.tracking`: the paper's trackers between detections (table "Runtime in frames
# per second (FPS) for all of the used models", table:FPS), each with the DINO features
# it stores of the tracked object on every frame for re-detection ("At every frame, we
# store the DINO features representing the tracked object"): DINO 16bit + traced at
# 320x240 (17.46 FPS), DINO 16bit at 640x480 (11.55; traced is not given there).
TrackerName = Literal["deaot_dino", "siammask_dino"]


def _in_turn(*fps: float) -> float:
    """Frames per second of stages that run one after the other."""
    return 1.0 / sum(1.0 / f for f in fps)


TRACKERS: dict[str, BackendRate] = {
    "deaot_dino": BackendRate("DeAOT tracking + DINO features",
                              _in_turn(28.74, 17.46), _in_turn(17.13, 11.55)),
    "siammask_dino": BackendRate("SiamMask tracking + DINO features",
                                 _in_turn(50.3, 17.46), _in_turn(49.2, 11.55)),
}

# `latency.perception = "auto"`: the paper's pipeline that the scenario's detector stands
# for (the weights-free colour descriptor and classical segmenter stand for DINO and SAM).
AUTO_BACKEND: dict[str, str] = {
    "pixel": "dino_solo",
    "mask": "sam_dino",
    "majority": "majority_dino",
    "kmeans": "kmeans_dino",
}

# What a small GPS + baro + magnetometer EKF (PX4's EKF2, no RTK) gives a companion
# computer: the magnitudes are typical values, assumed (docs/realism.md, *Estimated pose*).
_EKF_GPS: dict[str, Any] = {
    "rate_hz": 50.0,
    "lag_s": 0.02,
    "position_drift_m": 0.3,
    "altitude_drift_m": 0.2,
    "drift_tau_s": 30.0,
    "position_noise_m": 0.02,
    "velocity_noise_mps": 0.05,
    "attitude_drift_deg": 0.5,
    "yaw_drift_deg": 1.5,
    "attitude_tau_s": 10.0,
    "attitude_noise_deg": 0.1,
}

# A small daylight camera streaming over a lossy link (assumed magnitudes).
_CAMERA: dict[str, Any] = {
    "drop_rate": 0.02,
    "drop_burst_frames": 2.0,
    "read_noise_dn": 2.0,
    "full_well_e": 5000.0,
    "exposure_s": 0.008,
    "exposure_std_ev": 0.15,
    "exposure_tau_s": 5.0,
    "white_balance_std": 0.03,
    "white_balance_tau_s": 10.0,
}

def merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`base` with `over` on top, table by table (over's values win)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merged(out[key], value)
        else:
            out[key] = value
    return out


PROFILES: dict[str, dict[str, Any]] = {
    # Today's behaviour: every model off (the section's defaults).
    "ideal": {},
    # The paper's fast pipeline: DINO-SOLO's latency, a lossy link, sensor noise, motion
    # blur, exposure and white-balance drift, the estimated pose.
    "paper_dino": {
        "pose": "estimated",
        "latency": {"perception": "dino_solo"},
        "camera": dict(_CAMERA),
        "estimator": dict(_EKF_GPS),
    },
    # The same with the paper's SAM + DINO pipeline on every frame (0.6 FPS: 1.7 s).
    "paper_sam": {
        "pose": "estimated",
        "latency": {"perception": "sam_dino"},
        "camera": dict(_CAMERA),
        "estimator": dict(_EKF_GPS),
    },
}
# The paper's system around SAM + DINO: 1.7 s on the frames it detects on (the first
# detection, re-detections, look-alike checks), DeAOT with the DINO features it keeps
# (10.9 FPS, 92 ms) on the frames it only tracks.
PROFILES["paper_sam_deaot"] = merged(copy.deepcopy(PROFILES["paper_sam"]),
                                     {"latency": {"tracking": "deaot_dino"}})
ProfileName = Literal["ideal", "paper_dino", "paper_sam", "paper_sam_deaot"]

# What a profile sets outside the [realism] section: models that live in other sections
# (the wind is `[world.wind]`, fan_sim.realism.wind). Laid under the file's own settings,
# as the [realism] ones are (fan_sim.scenario.Scenario).
_WIND_3 = {"world": {"wind": {"speed_mps": 3.0, "gusts": True}}}  # steady plus Dryden gusts
OTHER_SECTIONS: dict[str, dict[str, Any]] = {
    "ideal": {},
    "paper_dino": _WIND_3,
    "paper_sam": _WIND_3,
    "paper_sam_deaot": _WIND_3,
}


def lookup(data: dict[str, Any], dotted: str) -> Any:
    """data["a"]["b"] for "a.b" (None where a table is missing)."""
    for key in dotted.split("."):
        if not isinstance(data, dict):
            return None
        data = data.get(key)  # type: ignore[assignment]
    return data


def assign(data: dict[str, Any], dotted: str, value: Any) -> None:
    *tables, last = dotted.split(".")
    for key in tables:
        data = data.setdefault(key, {})
    data[last] = value


def flat_settings(profile: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"camera.drop_rate": 0.02, ...}: a profile's settings by dotted field path."""
    out: dict[str, Any] = {}
    for key, value in profile.items():
        if isinstance(value, dict):
            out.update(flat_settings(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out
