"""The PX4 launcher with a stand-in bin/px4 (a shell script): arguments, environment,
working directory, and stopping the whole process group."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from sitl.launcher import LauncherError, Px4Process, find_build_dir

FAKE_PX4 = """#!/bin/sh
# Stand-in for PX4: record how it was started, start a child like rcS does, wait.
env | grep '^PX4_' | sort > "$PWD/env.txt"
echo "$@" > "$PWD/args.txt"
sleep 300 &
echo $! > "$PWD/child.pid"
trap 'echo stopped > "$PWD/stopped.txt"; kill $!; exit 0' INT
wait
"""


@pytest.fixture
def build_dir(tmp_path: Path) -> Path:
    build = tmp_path / "build"
    (build / "bin").mkdir(parents=True)
    (build / "etc/init.d-posix/airframes").mkdir(parents=True)
    (build / "etc/init.d-posix/rcS").write_text("#!/bin/sh\n")
    (build / "etc/init.d-posix/airframes/10016_none_iris").write_text("#!/bin/sh\n")
    px4 = build / "bin/px4"
    px4.write_text(FAKE_PX4)
    px4.chmod(0o755)
    return build


def wait_file(path: Path, timeout_s: float = 5.0) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.is_file() and path.read_text().strip():
            return path.read_text()
        time.sleep(0.02)
    raise AssertionError(f"{path} was not written")


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_start_passes_airframe_params_and_workdir_then_stops_the_group(build_dir, tmp_path,
                                                                      monkeypatch) -> None:
    monkeypatch.setenv("PX4_PARAM_STALE", "1")  # from the caller's shell: must not leak in
    work = tmp_path / "run" / "px4"
    with Px4Process(build_dir, work, instance=2, params={"COM_OBL_RC_ACT": 4}) as px4:
        env = wait_file(work / "env.txt")
        args = wait_file(work / "args.txt").split()
        child = int(wait_file(work / "child.pid"))
        assert px4.running and alive(child)
    assert "PX4_SIM_MODEL=none_iris" in env and "PX4_SYS_AUTOSTART=10016" in env
    assert "PX4_PARAM_COM_OBL_RC_ACT=4" in env  # the caller's value over the default 5
    assert "PX4_PARAM_COM_RC_IN_MODE=4" in env and "PX4_PARAM_STALE" not in env
    assert args == ["-d", "-w", str(work.resolve()), "-i", "2", str(build_dir.resolve() / "etc")]
    assert (work / "stopped.txt").read_text().strip() == "stopped"  # SIGINT first: clean
    assert not px4.running
    deadline = time.monotonic() + 2.0
    while alive(child) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not alive(child)


def test_a_process_ignoring_sigint_is_killed(build_dir, tmp_path) -> None:
    (build_dir / "bin/px4").write_text("#!/bin/sh\ntrap '' INT TERM\nwhile :; do sleep 1; done\n")
    px4 = Px4Process(build_dir, tmp_path / "px4")
    px4.start()
    time.sleep(0.2)
    started = time.monotonic()
    px4.stop(timeout_s=0.3)
    assert not px4.running and px4.returncode == -signal.SIGKILL
    assert time.monotonic() - started < 5.0
    px4.stop()  # twice is fine


def test_stale_parameter_files_are_removed(build_dir, tmp_path) -> None:
    work = tmp_path / "px4"
    work.mkdir()
    (work / "parameters.bson").write_bytes(b"old")
    with Px4Process(build_dir, work):
        pass
    assert not (work / "parameters.bson").exists()


def test_build_dir_from_the_environment_and_errors(build_dir, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("PX4_BUILD_DIR", str(build_dir))
    assert find_build_dir() == build_dir.resolve()
    monkeypatch.delenv("PX4_BUILD_DIR")
    with pytest.raises(LauncherError, match="PX4_BUILD_DIR"):
        find_build_dir()
    with pytest.raises(LauncherError, match="bin/px4 is missing"):
        find_build_dir(tmp_path / "nowhere")
    (build_dir / "etc/init.d-posix/airframes/10016_none_iris").unlink()
    with pytest.raises(LauncherError, match="10016_none_iris"):
        find_build_dir(build_dir)
