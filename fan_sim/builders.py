"""Scenarios built in code rather than read from a file (tests, notebooks, scripts).

    scenario = scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])],
                                     camera={"width": 640, "height": 480})

Everything goes through the same validation as a scenario file.
"""

from __future__ import annotations

from typing import Any

from fan_sim.scenario import Scenario, parse_scenario


def scenario_from_targets(targets: list[dict[str, Any]], name: str = "inline",
                          duration_s: float = 30.0, seed: int = 0,
                          **sections: Any) -> Scenario:
    """A scenario with these [[targets]] tables and any other sections given by keyword
    (world=..., camera=..., vehicle=..., tunnels=[...], distractors=[...], perception=...)."""
    data: dict[str, Any] = {"scenario": {"name": name, "duration_s": duration_s, "seed": seed},
                            "targets": targets}
    data.update(sections)
    return parse_scenario(data, f"<scenario {name!r} built in code>")


def still_target(name: str, kind: str, position: list[float], yaw_deg: float = 0.0
                 ) -> dict[str, Any]:
    """A [[targets]] table for a target standing still ([x, y], or [x, y, z] for a drone)."""
    return {"name": name, "kind": kind,
            "motion": {"type": "still", "position": position, "yaw_deg": yaw_deg}}
