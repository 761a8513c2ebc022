"""The [realism] section: profiles laid under the file's fields, strict values with one
clear message each, every field documented, the profile table in the docs current."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from pydantic import BaseModel

from fan_core.config import StrictModel
from fan_sim.paths import repo_root, scenarios_dir
from fan_sim.realism.config import (
    CameraFaultsSection,
    EstimatorSection,
    LatencySection,
    RealismSection,
    profile_table,
)
from fan_sim.realism.profiles import PROFILES, flat_settings
from fan_sim.runner import RunOptions, apply_options
from fan_sim.scenario import ScenarioError, load_scenario
from fan_testing.models import lax_scalars, unbounded_numbers

SECTIONS: dict[str, type[BaseModel]] = {
    "[realism]": RealismSection, "[realism.latency]": LatencySection,
    "[realism.camera]": CameraFaultsSection, "[realism.estimator]": EstimatorSection}


def _scenario_with(tmp_path: Path, realism: str) -> Path:
    text = (scenarios_dir() / "rc_car.toml").read_text() + "\n" + realism
    path = tmp_path / "mine.toml"
    path.write_text(text)
    return path


def test_no_section_is_the_ideal_profile() -> None:
    realism = load_scenario("rc_car").realism
    assert realism.profile == "ideal" and not realism.active
    assert realism == RealismSection()


@pytest.mark.parametrize("name", [n for n in PROFILES if n != "ideal"])
def test_a_profile_sets_its_table(name: str) -> None:
    realism = RealismSection.model_validate({"profile": name})
    assert realism.active
    dumped = flat_settings(realism.model_dump())
    for key, value in flat_settings(PROFILES[name]).items():
        assert dumped[key] == value, key


def test_fields_of_the_file_win_over_the_profile(tmp_path: Path) -> None:
    path = _scenario_with(tmp_path, '[realism]\nprofile = "paper_dino"\npose = "truth"\n'
                                    '[realism.camera]\ndrop_rate = 0.1\n')
    realism = load_scenario(path).realism
    assert realism.pose == "truth" and realism.camera.drop_rate == 0.1
    assert realism.latency.perception == "dino_solo"  # the profile's
    assert realism.camera.read_noise_dn == PROFILES["paper_dino"]["camera"]["read_noise_dn"]
    # Another profile (fan run --realism) keeps what the file set.
    other = realism.with_profile("paper_sam")
    assert other.latency.perception == "sam_dino" and other.camera.drop_rate == 0.1
    assert other.pose == "truth"
    ideal = realism.with_profile("ideal")
    assert ideal.camera.drop_rate == 0.1 and ideal.camera.read_noise_dn == 0.0


def test_the_run_option_picks_a_profile() -> None:
    sc = apply_options(load_scenario("rc_car"), RunOptions(realism="paper_dino"))
    assert sc.realism.profile == "paper_dino" and sc.realism.pose == "estimated"
    assert sc.realism == RealismSection(profile="paper_dino")
    assert sc.world.wind.speed_mps == 3.0 and sc.world.wind.gusts  # outside [realism]
    # Dumped and validated again (what every override does), nothing changes.
    assert RealismSection.model_validate(sc.realism.model_dump()) == sc.realism
    assert type(sc).model_validate(sc.model_dump()) == sc.model_copy(update={"source": None})
    back = apply_options(sc, RunOptions(realism="ideal"))
    assert not back.realism.active and back.world.wind.speed_mps == 0.0


def test_a_profile_sets_the_wind_under_the_files_own(tmp_path: Path) -> None:
    """The wind lives in [world.wind]; the realistic profiles set 3 m/s with gusts there,
    unless the file gives its own wind."""
    assert load_scenario(_scenario_with(tmp_path, '[realism]\nprofile = "paper_sam"\n')
                         ).world.wind.speed_mps == 3.0
    text = (scenarios_dir() / "rc_car.toml").read_text().replace(
        "[world]\n", "[world]\nwind = { speed_mps = 1.0 }\n")
    path = tmp_path / "windy.toml"
    path.write_text(text + '\n[realism]\nprofile = "paper_dino"\n')
    sc = load_scenario(path)
    assert sc.world.wind.speed_mps == 1.0 and sc.realism.profile == "paper_dino"
    # Another profile leaves the file's own wind alone.
    assert apply_options(sc, RunOptions(realism="ideal")).world.wind.speed_mps == 1.0


@pytest.mark.parametrize("text,where,problem", [
    ('[realism]\nprofile = "jetson"\n', "realism.profile", "'ideal', 'paper_dino'"),
    ('[realism.latency]\nperception = "fast"\n', "realism.latency.perception",
     "give seconds (0..10) or one of 'auto', 'measured', 'dino_solo'"),
    ('[realism.latency]\nperception = 11.0\n', "realism.latency.perception",
     "within 0..10"),
    ('[realism.latency]\nperception = "measured"\njitter_s = 0.01\n', "realism.latency",
     "set jitter_s = 0"),
    ('[realism.camera]\ndrop_rate = "0.02"\n', "realism.camera.drop_rate", "valid number"),
    ('[realism.camera]\ndrop_rate = 0.9\n', "realism.camera.drop_rate", "0.5"),
    ('[realism.camera]\njpeg_quality = 80.5\n', "realism.camera.jpeg_quality", "integer"),
    ('[realism.camera]\nnoise = 2.0\n', "realism.camera.noise", "unknown field"),
    ('[realism.estimator]\nrate_hz = nan\n', "realism.estimator.rate_hz", "finite"),
    ('[realism]\npose = "gps"\n', "realism.pose", "'truth' or 'estimated'"),
])
def test_bad_values_are_refused_with_one_message(tmp_path: Path, text: str, where: str,
                                                 problem: str) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario(_scenario_with(tmp_path, text))
    lines = [ln for ln in str(info.value).splitlines()[1:] if ln.strip()]
    assert len(lines) == 1, lines
    assert lines[0].strip().startswith(where + ":") and problem in lines[0]


@pytest.mark.parametrize("model", list(SECTIONS.values()), ids=lambda m: m.__name__)
def test_every_number_is_strict_and_bounded(model: type[BaseModel]) -> None:
    """No string or bool becomes a number; every number has a lower and an upper bound;
    the strict base (unknown fields refused, values finite, frozen)."""
    assert issubclass(model, StrictModel)
    assert lax_scalars(model) == []
    assert unbounded_numbers(model) == []


def test_every_field_is_documented() -> None:
    """docs/scenarios.md has a table row for every field of every realism section."""
    text = (repo_root() / "docs" / "scenarios.md").read_text()
    for heading, model in SECTIONS.items():
        start = text.index(f"### `{heading}`")
        end = text.find("\n#", start)
        block = text[start:end if end >= 0 else None]
        documented = set(re.findall(r"^\| `(\w+)`", block, flags=re.M))
        assert documented == set(model.model_fields), heading


def test_the_profile_table_in_the_docs_is_current() -> None:
    text = (repo_root() / "docs" / "realism.md").read_text()
    assert profile_table() in text, "regenerate: python -c 'from fan_sim.realism.config " \
        "import profile_table; print(profile_table())'"


def test_shipped_scenarios_keep_todays_behaviour() -> None:
    """Their metrics stay what they were: no realism unless a file asks for it."""
    for path in scenarios_dir().glob("*.toml"):
        if "realism" not in tomllib.loads(path.read_text()):
            assert not load_scenario(path).realism.active, path.name


def test_latency_names_are_the_backends_and_two_modes() -> None:
    from typing import get_args

    from fan_sim.realism.config import LatencyName
    from fan_sim.realism.profiles import BACKENDS, BackendName

    assert set(get_args(LatencyName)) == {"auto", "measured", *BACKENDS}
    assert set(get_args(BackendName)) == set(BACKENDS)
