"""`fan`: run closed-loop following scenarios, list and check scenarios.

    fan run [SCENARIO] [--out DIR] [--controller p|pid] [--duration S] ...
    fan sim [SCENARIO] [--speed X] [--no-px4] ...   (fan_sim/simulator.py)
    fan scenarios
    fan check SCENARIO
    fan sweep SPEC | fan tune SPEC | fan plot DIR   (fan_sim/sweep/cli.py)

Errors in what the user gave (a scenario, a flag, a query's file, an output folder)
print one message and exit with status 2, before anything flies; a failure while
running exits with status 1. SIGINT (Ctrl-C) and SIGTERM stop the run at the next frame
(on a real vehicle: and land), write the summary (completed false) and the recording,
and exit with 130 / 143; a repeated signal does not cut that short. Nothing prints a
traceback unless FAN_DEBUG=1 is set.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from datetime import datetime
from pathlib import Path
from typing import NoReturn

from fan_core.config import (
    DescriptorName,
    DetectorName,
    Dtype,
    RedetectionName,
    SegmenterName,
    ServoKind,
)
from fan_core.io.stream import StreamError, StreamSettings, stream_address
from fan_core.mission import MissionError
from fan_core.perception.errors import BackendError
from fan_core.preflight import PreflightError
from fan_core.stop import Interrupted, StopRequest, stop_on_signals
from fan_core.vehicle.mavlink_settings import MavlinkSettingsError
from fan_sim.expect import evaluate_expectations, format_expectations, never_acquired_hint
from fan_sim.outdir import OutDirError, check_out_dir
from fan_sim.realism.profiles import ProfileName
from fan_sim.runner import (
    RunOptions,
    VehicleKind,
    VehicleUnavailable,
    apply_options,
    choices,
    format_summary,
    run_scenario,
)
from fan_sim.scenario import (
    DEFAULT_SCENARIO,
    Scenario,
    ScenarioError,
    available_scenarios,
    load_scenario,
)
from fan_sim.simulator import SimulatorOptions, SimulatorSetupError
from fan_sim.sweep import cli as sweep_cli
from fan_sim.sweep.spec import SweepError

EXIT_USAGE = 2
EXIT_FAILURE = 1
VEHICLES = (*choices(VehicleKind), "mavlink")


class UsageError(Exception):
    """Bad input from the user; str() says what and how to fix it."""


def _number(*, integer: bool = False, minimum: float | None = None,
            exclusive: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number (>= or > minimum); argparse names the flag."""

    def parse(text: str) -> float:
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not {'a whole number' if integer else 'a number'}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if minimum is not None and (value <= minimum if exclusive else value < minimum):
            raise argparse.ArgumentTypeError(
                f"{text} must be {'>' if exclusive else '>='} {minimum:g}")
        return value

    return parse


class _Parser(argparse.ArgumentParser):
    """Bad flags get one line naming the flag (argparse would print the whole usage)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fan", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="fly a scenario in closed loop and write its results")
    run.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                     help=f"scenario name (see `fan scenarios`) or path to a .toml file "
                          f"(default: {DEFAULT_SCENARIO})")
    run.add_argument("--out", type=Path, default=None,
                     help="output folder (default: a new folder under runs/)")
    run.add_argument("--controller", choices=choices(ServoKind), default=None,
                     help="servo controller (default: the scenario's)")
    run.add_argument("--duration", type=_number(minimum=0, exclusive=True),
                     default=None, metavar="S",
                     help="seconds to follow (default: the scenario's)")
    run.add_argument("--seed", type=_number(integer=True, minimum=0), default=None,
                     help="override the scenario's seed (>= 0)")
    run.add_argument("--vehicle", choices=VEHICLES, default="sim",
                     help="sim: in-process vehicle (default); px4: PX4 SITL in lockstep with "
                          "the simulator; mavlink: an external vehicle (hardware, or a SITL "
                          "started elsewhere) at --connect, with the camera at --camera")
    run.add_argument("--connect", default=None, metavar="URL",
                     help="with --vehicle mavlink: udpin:127.0.0.1:14540 (SITL), "
                          "udpin:0.0.0.0:14550 (telemetry over IP), serial:/dev/ttyUSB0:57600")
    run.add_argument("--camera", default=None, metavar="SOURCE",
                     help="with --vehicle mavlink: camera index, device, stream URL or file; "
                          "its intrinsics come from the scenario's [camera] section")
    run.add_argument("--px4-build", type=Path, default=None, metavar="DIR",
                     help="PX4 SITL build folder holding bin/px4 and etc/ "
                          "(default: $PX4_BUILD_DIR)")
    run.add_argument("--descriptor", choices=choices(DescriptorName), default=None,
                     help="descriptor backend (default: the scenario's)")
    run.add_argument("--detector", choices=choices(DetectorName), default=None,
                     help="detector (default: the scenario's)")
    run.add_argument("--checkpoint", type=Path, default=None,
                     help="local checkpoint folder for dino/dinov2/clip (docs/backends.md)")
    run.add_argument("--segmenter", choices=choices(SegmenterName), default=None,
                     help="segmenter for the mask-level detectors (default: the scenario's)")
    run.add_argument("--segmenter-checkpoint", type=Path, default=None,
                     help="local SAM checkpoint folder")
    run.add_argument("--device", default=None, help="torch device for dino/clip/sam: cpu, cuda")
    run.add_argument("--dtype", choices=choices(Dtype), default=None,
                     help="precision of dino/clip/sam")
    run.add_argument("--redetection", choices=choices(RedetectionName), default=None,
                     help="re-detection after a loss (default: the scenario's)")
    run.add_argument("--realism", choices=choices(ProfileName), default=None,
                     help="a [realism] profile (docs/realism.md) under the scenario's own "
                          "[realism] fields (default: the scenario's)")
    run.add_argument("--watchdog", type=_number(minimum=0, exclusive=True),
                     default=None, metavar="S",
                     help="wall-clock seconds after which the run is stopped as hung "
                          "(default: 60 + 10 x (duration + take-off and landing timeouts))")
    run.add_argument("--no-record", action="store_true", help="do not write a rerun .rrd")
    run.add_argument("--image-every", type=_number(integer=True, minimum=1),
                     default=3, metavar="N",
                     help="log camera images and masks every N frames (default: 3)")
    run.add_argument("--quiet", action="store_true", help="no progress bar, no summary table")
    run.add_argument("--force", action="store_true",
                     help="write into --out even if it already holds a run")

    sim = sub.add_parser("sim", help="run a scenario's world as PX4's simulator, with the "
                                     "camera on UDP (fly it from another program)")
    sim.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                     help=f"scenario name or path to a .toml file (default: {DEFAULT_SCENARIO})")
    sim.add_argument("--out", type=Path, default=None,
                     help="output folder: summary.json, truth.jsonl, recording.rrd, "
                          "camera.sdp/.json, px4/ (default: a new folder under runs/)")
    sim.add_argument("--speed", type=_number(minimum=0, exclusive=True), default=1.0,
                     metavar="X", help="simulated seconds per wall-clock second (default 1)")
    sim.add_argument("--duration", type=_number(minimum=0, exclusive=True), default=None,
                     metavar="S", help="stop S simulated seconds after PX4 arms "
                                       "(default: run until Ctrl-C)")
    sim.add_argument("--no-px4", action="store_true",
                     help="start no PX4: wait for a PX4 SITL started elsewhere to connect to "
                          "TCP 4560")
    sim.add_argument("--px4-build", type=Path, default=None, metavar="DIR",
                     help="PX4 SITL build folder (default: $PX4_BUILD_DIR)")
    sim.add_argument("--stream", default="udp://127.0.0.1:5600", metavar="URL",
                     help="where the camera's H.264 RTP stream goes (default "
                          "udp://127.0.0.1:5600, PX4/QGroundControl's video port)")
    sim.add_argument("--instance", type=_number(integer=True, minimum=0), default=0,
                     metavar="N", help="PX4 instance: ports 4560+N (simulator), 14540+N "
                                       "(offboard), ... (default 0)")
    sim.add_argument("--connect-timeout", type=_number(minimum=0, exclusive=True),
                     default=60.0, metavar="S",
                     help="how long to wait for PX4 to connect (default 60 s)")
    sim.add_argument("--no-record", action="store_true", help="do not write a rerun .rrd")
    sim.add_argument("--quiet", action="store_true", help="no progress lines, no summary")
    sim.add_argument("--force", action="store_true",
                     help="write into --out even if it already holds a run")

    sub.add_parser("scenarios", help="list the scenarios that ship with fan")
    check = sub.add_parser("check", help="validate a scenario file and print it")
    check.add_argument("scenario", help="scenario name or path")
    sweep_cli.add_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "sim":
            return _cmd_sim(args)
        if args.command == "scenarios":
            for name in available_scenarios():
                marker = " (default)" if name == DEFAULT_SCENARIO else ""
                print(f"{name:16s} {load_scenario(name).scenario.description}{marker}")
            return 0
        if args.command == "check":
            scenario = load_scenario(args.scenario)
            print(json.dumps(scenario.model_dump(mode="json"), indent=2))
            return 0
        if args.command in sweep_cli.COMMANDS:
            return sweep_cli.handle(args)
    except (ScenarioError, UsageError, PreflightError, OutDirError, BackendError,
            VehicleUnavailable, SweepError, MavlinkSettingsError, StreamError,
            SimulatorSetupError) as exc:
        _debug_traceback()
        print(f"fan: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Interrupted as exc:
        print(f"fan: stopped by {exc}", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print("fan: interrupted", file=sys.stderr)
        return 130
    except MissionError as exc:
        _debug_traceback()
        print(f"fan: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except Exception as exc:  # noqa: BLE001 - one message at the top, never a traceback
        _debug_traceback()
        print(f"fan: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    return EXIT_USAGE


def _debug_traceback() -> None:
    if os.environ.get("FAN_DEBUG") == "1":
        import traceback

        traceback.print_exc()


def _cmd_run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    live = args.vehicle == "mavlink"
    if live and (not args.connect or args.camera is None):
        raise UsageError("--vehicle mavlink needs --connect URL and --camera SOURCE")
    if not live and (args.connect or args.camera):
        raise UsageError("--connect and --camera are for --vehicle mavlink")
    if live and args.realism:
        raise UsageError("--realism is for the simulator; a live vehicle and camera are "
                         "real already")
    stop = StopRequest()
    options = RunOptions(
        controller=args.controller, duration_s=args.duration, seed=args.seed,
        vehicle="sim" if live else args.vehicle, px4_build=args.px4_build,
        descriptor=args.descriptor, detector=args.detector, checkpoint=args.checkpoint,
        segmenter=args.segmenter, segmenter_checkpoint=args.segmenter_checkpoint,
        device=args.device, dtype=args.dtype, redetection=args.redetection,
        realism=args.realism, record=not args.no_record, image_every=args.image_every,
        progress=not args.quiet, watchdog_s=args.watchdog, stop=stop)
    # Every input is checked before anything flies or is written: the overrides and
    # --out here, the queries, models and vehicle by the runner (run_scenario, run_live).
    updated = apply_options(scenario, options)
    out = args.out or _default_out(scenario.scenario.name + ("-live" if live else ""))
    check_out_dir(out, args.force)
    with stop_on_signals(stop):
        completed = _fly_live(args, updated, out, stop) if live else \
            _fly_sim(args, scenario, out, options)
    if stop.exit_code is not None:
        print(f"fan: stopped by {stop.reason}; results in {out}/", file=sys.stderr)
        return stop.exit_code
    return 0 if completed else EXIT_FAILURE


def _cmd_sim(args: argparse.Namespace) -> int:
    from fan_sim.simulator import run_simulator

    scenario = load_scenario(args.scenario)
    if args.stream.endswith(".sdp"):
        raise UsageError("--stream takes udp://HOST:PORT (fan sim writes camera.sdp itself)")
    host, port = stream_address(args.stream)
    stop = StopRequest()
    options = SimulatorOptions(
        speed=args.speed, duration_s=args.duration, px4=not args.no_px4,
        px4_build=args.px4_build, record=not args.no_record,
        stream=StreamSettings(host=host, port=port, fps=scenario.camera.rate_hz),
        connect_timeout_s=args.connect_timeout, instance=int(args.instance), stop=stop,
        on_ready=None if args.quiet else lambda: print(
            f"fan sim: PX4 connected; camera on {args.stream} ({out / 'camera.sdp'}); "
            f"fly it on udp 14540 (offboard) / 14550 (QGroundControl); Ctrl-C stops",
            file=sys.stderr, flush=True))
    out = args.out or _default_out(scenario.scenario.name + "-simulator")
    check_out_dir(out, args.force)
    with stop_on_signals(stop):
        summary = run_simulator(scenario, out, options)
    if not args.quiet:
        print(format_summary(summary))
    if stop.exit_code is not None:
        print(f"fan: stopped by {stop.reason}; results in {out}/", file=sys.stderr)
        return stop.exit_code
    return 0 if summary["completed"] else EXIT_FAILURE


def _fly_sim(args: argparse.Namespace, scenario: Scenario, out: Path,
             options: RunOptions) -> bool:
    result = run_scenario(scenario, out, options)
    if not args.quiet:
        print(format_summary(result.summary))
        print(f"\nresults in {out}/ (summary.json"
              + (", recording.rrd: open with `rerun " + str(out / "recording.rrd") + "`)"
                 if options.record else ")"))
    # The scenario's [expect] bounds (fan's defaults where it has none): each with its
    # measured value; one failed: exit 1.
    checks = evaluate_expectations(scenario.expectations, result.summary)
    if checks:
        if scenario.expect_source == "defaults" and not args.quiet:
            print("\nexpectations: fan's defaults (the scenario has no [expect] section; "
                  "docs/metrics.md)")
        print(format_expectations(checks, failed_only=args.quiet))
    target = scenario.perception.target_query
    hint = never_acquired_hint(result.summary, target.kind if target else None,
                               scenario.perception.alpha)
    if hint:
        print(hint, file=sys.stderr)
    return result.completed and all(c.passed for c in checks)


def _fly_live(args: argparse.Namespace, scenario: Scenario, out: Path,
              stop: StopRequest) -> bool:
    from fan_sim.hardware import LiveRunOptions, run_live

    summary = run_live(scenario, out, LiveRunOptions(
        connect=args.connect, camera=args.camera, record=not args.no_record,
        image_every=args.image_every, watchdog_s=args.watchdog, stop=stop))
    if not args.quiet:
        print(json.dumps(summary, indent=2))
    return bool(summary["completed"])


def _default_out(name: str) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{name}-{stamp}"
    out, k = base, 1
    while out.exists():
        out, k = Path(f"{base}-{k}"), k + 1
    return out


if __name__ == "__main__":
    sys.exit(main())
