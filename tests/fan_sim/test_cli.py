"""`fan run`: bad input is refused with one message naming it and exit 2, before anything
flies or is written; an output folder that holds a run is never overwritten unasked."""

from __future__ import annotations

import errno
import json
import re
import tempfile
from pathlib import Path
from typing import Any, get_args

import numpy as np
import pytest

from fan_core.config import DescriptorName, DetectorName, PerceptionConfig
from fan_sim import cli, runner
from fan_sim.runner import RunOptions, RunResult
from fan_testing.cli import run_fan as _run


@pytest.fixture
def flights(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Any, Path, RunOptions]]:
    """Replaces the closed loop: records each call and writes a completed summary."""
    calls: list[tuple[Any, Path, RunOptions]] = []

    def fake_run(scenario: Any, out: Path, options: RunOptions) -> RunResult:
        calls.append((scenario, out, options))
        out.mkdir(parents=True, exist_ok=True)
        summary = {"scenario": scenario.scenario.name, "completed": True}
        (out / "summary.json").write_text(json.dumps(summary))
        return RunResult(summary, out, True)

    monkeypatch.setattr(cli, "run_scenario", fake_run)
    return calls


@pytest.mark.parametrize("args,flag", [
    (["--duration", "nan"], "--duration"),
    (["--duration", "inf"], "--duration"),
    (["--duration", "-3"], "--duration"),
    (["--duration", "5000"], "--duration"),  # beyond the scenario's 3600 s limit
    (["--seed", "-1"], "--seed"),
    (["--seed", "1.5"], "--seed"),
    (["--image-every", "0"], "--image-every"),
    (["--watchdog", "inf"], "--watchdog"),
    (["--descriptor", "sift"], "--descriptor"),
])
def test_bad_overrides_name_the_flag_and_exit_2(
        capsys: pytest.CaptureFixture[str], flights: list, tmp_path: Path, args: list[str],
        flag: str) -> None:
    code, err = _run(capsys, "rc_car", "--out", str(tmp_path / "out"), *args)
    assert code == 2 and not flights
    assert len(err.strip().splitlines()) == 1, err
    assert flag in err and "Traceback" not in err
    assert "pydantic" not in err and "validation error" not in err.lower()
    assert not (tmp_path / "out").exists()


def test_the_cli_choices_are_the_configs() -> None:
    run = next(a for a in cli.build_parser()._subparsers._group_actions[0].choices["run"]
               ._actions if "--descriptor" in a.option_strings)
    assert tuple(run.choices) == get_args(DescriptorName)
    assert get_args(PerceptionConfig.model_fields["descriptor"].annotation) == \
        get_args(DescriptorName)
    assert "majority" in get_args(DetectorName)


def test_overrides_reach_the_run(capsys: pytest.CaptureFixture[str], flights: list,
                                 tmp_path: Path) -> None:
    code, _ = _run(capsys, "rc_car", "--out", str(tmp_path / "o"), "--duration", "7.5",
                   "--seed", "4", "--redetection", "human", "--watchdog", "90", "--quiet")
    assert code == 0
    ((scenario, out, options),) = flights
    updated = runner.apply_options(scenario, options)
    assert updated.scenario.duration_s == 7.5 and updated.scenario.seed == 4
    assert updated.tracking.redetection == "human" and options.watchdog_s == 90.0
    assert options.stop is not None


def _file(tmp_path: Path) -> Path:
    path = tmp_path / "notes.txt"
    path.write_text("a file, not a folder")
    return path


@pytest.mark.parametrize("where,match", [
    (lambda tmp: _file(tmp), "is a file, not a folder"),
    (lambda tmp: _file(tmp) / "run", "lies under .*notes.txt, which is a file"),
    (lambda tmp: Path("/proc/fan-run"), "is in /proc, a virtual file system"),
    (lambda tmp: Path("/sys/kernel/fan"), "is in /sys, a virtual file system"),
])
def test_unusable_out_is_refused_before_flying(
        capsys: pytest.CaptureFixture[str], flights: list, tmp_path: Path, where: Any,
        match: str) -> None:
    for record in ([], ["--no-record"]):
        code, err = _run(capsys, "rc_car", "--out", str(where(tmp_path)), *record)
        assert code == 2 and not flights
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
        assert re.search(match, err), err


def test_a_read_only_out_is_refused_before_flying(
        capsys: pytest.CaptureFixture[str], flights: list, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    # The tests run as root, so a chmod'ed folder would be writable: fail the write the way
    # a read-only mount does.
    def read_only(*args: Any, **kwargs: Any) -> Any:
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    code, err = _run(capsys, "rc_car", "--out", str(tmp_path / "out"), "--no-record")
    assert code == 2 and not flights
    assert "cannot write in" in err and "Read-only file system" in err


@pytest.mark.parametrize("holding,match", [
    ({"summary.json": {"completed": True}}, "already holds a completed run"),
    ({"summary.json": {"completed": False}, "recording.rrd": None},
     r"already holds a failed or interrupted run \(completed: false\)"),
    ({"recording.rrd": None}, "holds a recording.rrd without a summary.json"),
])
def test_a_folder_holding_a_run_needs_force(
        capsys: pytest.CaptureFixture[str], flights: list, tmp_path: Path,
        holding: dict[str, Any], match: str) -> None:
    out = tmp_path / "out"
    out.mkdir()
    for name, content in holding.items():
        (out / name).write_text(json.dumps(content) if content is not None else "rrd")
    before = {p.name: p.read_text() for p in out.iterdir()}
    code, err = _run(capsys, "rc_car", "--out", str(out))
    assert code == 2 and not flights
    assert re.search(match, err) and "--force" in err, err
    assert {p.name: p.read_text() for p in out.iterdir()} == before  # untouched
    code, _ = _run(capsys, "rc_car", "--out", str(out), "--force", "--quiet")
    assert code == 0 and len(flights) == 1


def _scenario_with(tmp_path: Path, query: str) -> Path:
    text = (Path(__file__).parents[2] / "scenarios" / "live_click.toml").read_text()
    head, _, _ = text.partition("[[perception.queries]]")
    path = tmp_path / "custom.toml"
    path.write_text(head + query + '\n[[perception.queries]]\nlabel = "ground"\nkind = '
                    '"click"\npixel = [20.0, 220.0]\n')
    return path


@pytest.mark.parametrize("vehicle", [[], ["--vehicle", "mavlink", "--connect",
                                          "udpin:127.0.0.1:14999", "--camera", "0"]])
@pytest.mark.parametrize("query,match", [
    ('[[perception.queries]]\nlabel = "brick"\nkind = "image"\nimage = "brick.png"\n',
     "example image .*brick.png does not exist"),
    ('[[perception.queries]]\nlabel = "brick"\nkind = "image"\nimage = "corrupt.png"\n',
     "corrupt.png is not an image OpenCV can read"),
    ('[[perception.queries]]\nlabel = "brick"\nkind = "click"\npixel = [400.0, 85.0]\n',
     r"pixel \[400.0, 85.0\] lies outside the 320x240 camera image"),
])
def test_bad_query_inputs_are_refused_before_take_off(
        capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        vehicle: list[str], query: str, match: str) -> None:
    from fan_core.vehicle import mavlink
    from fan_sim import hardware

    def never(*args: Any, **kwargs: Any) -> Any:
        pytest.fail("built a world, opened a camera or connected with a bad input")

    monkeypatch.setattr(runner, "World", never)
    monkeypatch.setattr(hardware, "open_camera", never)
    monkeypatch.setattr(mavlink, "MavlinkVehicle", never)
    (tmp_path / "corrupt.png").write_bytes(b"\x89PNG but not really")
    out = tmp_path / "out"
    code, err = _run(capsys, str(_scenario_with(tmp_path, query)), "--out", str(out),
                     *vehicle)
    assert code == 2
    assert re.search(match, err), err
    assert not out.exists()  # nothing written: a rerun into --out is not blocked


def test_a_good_example_image_beside_the_scenario_is_accepted(
        capsys: pytest.CaptureFixture[str], flights: list, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    import cv2

    cv2.imwrite(str(tmp_path / "brick.png"), np.full((20, 20, 3), 90, np.uint8))
    path = _scenario_with(tmp_path, '[[perception.queries]]\nlabel = "brick"\nkind = '
                                    '"image"\nimage = "brick.png"\n')
    monkeypatch.chdir(Path(__file__).parent)  # relative to the scenario, not to here
    code, err = _run(capsys, str(path), "--out", str(tmp_path / "out"), "--quiet")
    assert code == 0, err
    assert len(flights) == 1


@pytest.mark.parametrize("connect,camera,match", [
    ("udp:127.0.0.1:14540", "0", "write udpin:127.0.0.1:14540 to listen .* or "
                                 "udpout:127.0.0.1:14540 to send"),
    ("udpin:127.0.0.1:99999", "0", "expected udpin:HOST:PORT with a port in 0..65535"),
    ("udpin:127.0.0.1:14999", "missing.mp4", "--camera 'missing.mp4' does not exist"),
])
def test_a_bad_link_or_camera_is_refused_before_anything_is_written(
        capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        connect: str, camera: str, match: str) -> None:
    from fan_core.vehicle import mavlink
    from fan_sim import hardware

    def never(*args: Any, **kwargs: Any) -> Any:
        pytest.fail("opened a camera or connected with a bad input")

    monkeypatch.setattr(hardware, "open_camera", never)
    monkeypatch.setattr(mavlink, "MavlinkVehicle", never)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    code, err = _run(capsys, "live_click", "--out", str(out), "--vehicle", "mavlink",
                     "--connect", connect, "--camera", camera)
    assert code == 2
    assert re.search(match, err), err
    assert "Traceback" not in err
    assert not out.exists()  # fix the flag and rerun into the same --out


@pytest.mark.parametrize("vehicle", [[], ["--vehicle", "mavlink", "--connect",
                                          "udpin:127.0.0.1:14999", "--camera", "0"]])
def test_a_bad_checkpoint_writes_nothing(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                         vehicle: list[str]) -> None:
    out = tmp_path / "out"
    code, err = _run(capsys, "live_click", "--descriptor", "dino", "--checkpoint",
                     str(tmp_path / "missing"), "--out", str(out), *vehicle)
    assert code == 2 and "missing" in err
    assert not out.exists()  # fix the checkpoint and rerun into the same --out


def test_px4_without_sitl_is_a_clear_error(capsys: pytest.CaptureFixture[str],
                                           monkeypatch: pytest.MonkeyPatch,
                                           tmp_path: Path) -> None:
    monkeypatch.setattr(runner, "entry_points", lambda group: [])
    code, err = _run(capsys, "rc_car", "--vehicle", "px4", "--out", str(tmp_path / "o"))
    assert code == 2 and "pip install -e ." in err and "fan.vehicles" in err
    assert not (tmp_path / "o").exists()


def test_a_px4_build_that_is_not_one_writes_nothing(capsys: pytest.CaptureFixture[str],
                                                    tmp_path: Path) -> None:
    """Found before --out is written: fix the path and rerun into the same folder."""
    (tmp_path / "build").mkdir()
    out = tmp_path / "o"
    code, err = _run(capsys, "rc_car", "--vehicle", "px4", "--px4-build",
                     str(tmp_path / "build"), "--out", str(out))
    assert code == 2 and "bin/px4 is missing" in err and str(tmp_path / "build") in err
    assert not out.exists()
