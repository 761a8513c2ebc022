"""Start and stop a PX4 SITL binary for one run.

The build folder is the one `make px4_sitl_<variant>` leaves (it holds bin/px4 and
etc/); give it as `build_dir`, or set PX4_BUILD_DIR. PX4 runs as daemon (`-d`, no
shell on stdin) in its own process group, with its working directory (parameters,
dataman, ulog logs) inside the run's output folder and its console in px4.log there.
It is stopped with SIGINT (PX4's clean shutdown), then SIGTERM, then SIGKILL of the
whole group; also when Python exits, on SIGTERM, and (through PR_SET_PDEATHSIG, where
`setpriv` exists) when this process dies without cleaning up.
"""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import signal
import subprocess
import threading
from collections.abc import Mapping
from pathlib import Path
from types import FrameType, TracebackType

log = logging.getLogger(__name__)

PX4_BUILD_ENV = "PX4_BUILD_DIR"
AIRFRAME_ID = 10016
AIRFRAME_MODEL = "none_iris"

# What a run without RC, GCS or a pilot needs (see docs/px4.md for each).
DEFAULT_PARAMS: dict[str, float | int] = {
    "COM_RC_IN_MODE": 4,  # no manual control source: no RC-loss failsafe, no RC arming check
    "COM_OBL_RC_ACT": 5,  # offboard setpoints lost -> Hold (the default ends in Return)
    "COM_OF_LOSS_T": 1.0,  # s of simulated time without setpoints before that
    "NAV_DLL_ACT": 0,  # no GCS data link: no action
    "SDLOG_MODE": 0,  # ulog from arming to disarming, not from boot
    # Thrust ramp at take-off 1 s instead of 3 s: airborne about as soon as the in-process
    # vehicle, so a scenario's timeline (a target that starts moving) fits both.
    "MPC_TKO_RAMP_T": 1.0,
}


class LauncherError(RuntimeError):
    """PX4 could not be started; the message names the path or the setting to fix."""


def find_build_dir(build_dir: Path | str | None = None) -> Path:
    """`build_dir`, else $PX4_BUILD_DIR; it must hold bin/px4 and etc/init.d-posix/rcS."""
    if build_dir is None:
        env = os.environ.get(PX4_BUILD_ENV)
        if not env:
            raise LauncherError(f"no PX4 build given: pass --px4-build DIR or set "
                                f"{PX4_BUILD_ENV} to a PX4 SITL build folder (the one holding "
                                f"bin/px4 and etc/, e.g. PX4-Autopilot/build/px4_sitl_default)")
        build_dir = env
    path = Path(build_dir).expanduser().resolve()
    for need in ("bin/px4", "etc/init.d-posix/rcS"):
        if not (path / need).is_file():
            raise LauncherError(f"PX4 build {path}: {need} is missing; point to the folder "
                                f"`make px4_sitl_default` (or a px4_sitl variant) built")
    if not (path / "etc/init.d-posix/airframes" / f"{AIRFRAME_ID}_{AIRFRAME_MODEL}").is_file():
        raise LauncherError(f"PX4 build {path}: airframe {AIRFRAME_ID}_{AIRFRAME_MODEL} is not "
                            f"in etc/init.d-posix/airframes; build a px4_sitl target")
    return path


class Px4Process:
    """One PX4 SITL instance (a context manager); `start()` returns without waiting."""

    def __init__(self, build_dir: Path | str | None, work_dir: Path, instance: int = 0,
                 params: Mapping[str, float | int] | None = None) -> None:
        self.build_dir = find_build_dir(build_dir)
        self.work_dir = Path(work_dir).resolve()
        self.instance = instance
        self.params = {**DEFAULT_PARAMS, **(params or {})}
        self.log_path = self.work_dir / "px4.log"
        self._proc: subprocess.Popen[bytes] | None = None
        self._previous_sigterm: object = None

    def command(self) -> list[str]:
        cmd = [str(self.build_dir / "bin/px4"), "-d", "-w", str(self.work_dir),
               "-i", str(self.instance), str(self.build_dir / "etc")]
        setpriv = shutil.which("setpriv")
        # PX4 dies with us even if we are SIGKILLed (the parent-death signal survives exec).
        return [setpriv, "--pdeathsig", "TERM", *cmd] if setpriv else cmd

    def environment(self) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_PARAM_")}
        env.update(PX4_SIM_MODEL=AIRFRAME_MODEL, PX4_SYS_AUTOSTART=str(AIRFRAME_ID))
        env.pop("PX4_SIMULATOR", None)  # not sihsim/gz: rcS starts simulator_mavlink
        for name, value in self.params.items():
            env[f"PX4_PARAM_{name}"] = str(value)  # rcS applies these after the airframe
        return env

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self._proc is None else self._proc.poll()

    def start(self) -> None:
        if self._proc is not None:
            raise LauncherError("this PX4 process was already started")
        self.work_dir.mkdir(parents=True, exist_ok=True)
        # A fresh parameter file each run: PX4 otherwise keeps the last run's values.
        for stale in ("parameters.bson", "parameters_backup.bson"):
            (self.work_dir / stale).unlink(missing_ok=True)
        with open(self.log_path, "wb") as log_file:
            try:
                self._proc = subprocess.Popen(
                    self.command(), cwd=self.work_dir, env=self.environment(),
                    stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT,
                    start_new_session=True)
            except OSError as exc:
                raise LauncherError(f"cannot run {self.build_dir / 'bin/px4'}: {exc}") from exc
        atexit.register(self.stop)
        self._catch_sigterm()
        log.info("PX4 SITL started (pid %d), log %s", self._proc.pid, self.log_path)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop PX4 and everything in its process group. Safe to call twice."""
        proc = self._proc
        if proc is None:
            return
        if proc.poll() is None:
            for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 2.0),
                                (signal.SIGKILL, 2.0)):
                try:
                    os.killpg(proc.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    proc.wait(wait_s)
                    break
                except subprocess.TimeoutExpired:
                    continue
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # leftovers (px4-* clients) of the group
        except ProcessLookupError:
            pass
        atexit.unregister(self.stop)
        self._restore_sigterm()
        log.info("PX4 SITL stopped (exit code %s)", proc.returncode)

    def log_tail(self, lines: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def _catch_sigterm(self) -> None:
        # SIGTERM would end Python without running context managers: turn it into an
        # exception so the run stops PX4 and writes its summary. Main thread only.
        if threading.current_thread() is not threading.main_thread():
            return

        def on_sigterm(signum: int, frame: FrameType | None) -> None:
            raise KeyboardInterrupt(f"signal {signum}")

        self._previous_sigterm = signal.signal(signal.SIGTERM, on_sigterm)

    def _restore_sigterm(self) -> None:
        if self._previous_sigterm is not None and \
                threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self._previous_sigterm)  # type: ignore[arg-type]
            self._previous_sigterm = None

    def __enter__(self) -> Px4Process:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

