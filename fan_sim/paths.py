"""Where the MJCF scenes and the scenario files live.

Both default to folders beside the package (the repository root holds scenes/ and
scenarios/); the environment variables FAN_SCENES_DIR and FAN_SCENARIOS_DIR point
elsewhere, e.g. for an installed copy or a private set of scenarios.
"""

from __future__ import annotations

import os
from pathlib import Path

SCENES_ENV = "FAN_SCENES_DIR"
SCENARIOS_ENV = "FAN_SCENARIOS_DIR"


def repo_root() -> Path:
    return Path(__file__).resolve().parents[1]


def scenes_dir() -> Path:
    return Path(os.environ.get(SCENES_ENV) or repo_root() / "scenes")


def scenarios_dir() -> Path:
    return Path(os.environ.get(SCENARIOS_ENV) or repo_root() / "scenarios")
