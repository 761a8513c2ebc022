"""`fan run --realism PROFILE`: the profile reaches the run; a bad one, or one with a
live vehicle, is refused with exit 2 before anything flies."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from fan_sim import cli, runner
from fan_sim.runner import RunOptions, RunResult
from fan_testing.cli import run_fan as _run


@pytest.fixture
def flights(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Any, Path, RunOptions]]:
    calls: list[tuple[Any, Path, RunOptions]] = []

    def fake_run(scenario: Any, out: Path, options: RunOptions) -> RunResult:
        calls.append((scenario, out, options))
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps({"completed": True}))
        return RunResult({"completed": True}, out, True)

    monkeypatch.setattr(cli, "run_scenario", fake_run)
    return calls


def test_the_profile_reaches_the_run(capsys: pytest.CaptureFixture[str], flights: list,
                                     tmp_path: Path) -> None:
    code, _ = _run(capsys, "rc_car", "--out", str(tmp_path / "o"), "--realism", "paper_sam",
                   "--quiet")
    assert code == 0
    ((scenario, _, options),) = flights
    realism = runner.apply_options(scenario, options).realism
    assert realism.profile == "paper_sam" and realism.latency.perception == "sam_dino"


@pytest.mark.parametrize("args,message", [
    (["--realism", "jetson"], "--realism: invalid choice: 'jetson'"),
    (["--realism", "paper_dino", "--vehicle", "mavlink", "--connect", "udpin:0.0.0.0:14550",
      "--camera", "0"], "--realism is for the simulator"),
])
def test_bad_uses_are_refused(capsys: pytest.CaptureFixture[str], flights: list,
                              tmp_path: Path, args: list[str], message: str) -> None:
    code, err = _run(capsys, "rc_car", "--out", str(tmp_path / "o"), *args)
    assert code == 2 and not flights and message in err
    assert not (tmp_path / "o").exists()
