"""`fan`: run closed-loop following scenarios, list and check scenarios.

    fan run [SCENARIO] [--out DIR] [--controller p|pid] [--duration S] ...
    fan scenarios
    fan check SCENARIO

Errors in what the user gave (a scenario, a flag, an output folder) print one message
and exit with status 2; a failure while running exits with status 1. Neither prints a
traceback unless FAN_DEBUG=1 is set.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

from fan_core.live import LiveRunError
from fan_core.perception.errors import BackendError
from fan_sim.scenario import (
    DEFAULT_SCENARIO,
    Scenario,
    ScenarioError,
    available_scenarios,
    load_scenario,
)

EXIT_USAGE = 2
EXIT_FAILURE = 1


if TYPE_CHECKING:
    from fan_core.follower import FollowerStep
    from fan_core.types import Frame


class UsageError(Exception):
    """Bad input from the user; str() says what and how to fix it."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fan", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="fly a scenario in closed loop and write its results")
    run.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                     help=f"scenario name (see `fan scenarios`) or path to a .toml file "
                          f"(default: {DEFAULT_SCENARIO})")
    run.add_argument("--out", type=Path, default=None,
                     help="output folder (default: a new folder under runs/)")
    run.add_argument("--controller", choices=["p", "pid"], default=None,
                     help="servo controller (default: the scenario's)")
    run.add_argument("--duration", type=float, default=None, metavar="S",
                     help="simulated seconds to follow (default: the scenario's)")
    run.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    run.add_argument("--vehicle", choices=["sim", "px4", "mavlink"], default="sim",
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
    run.add_argument("--descriptor", choices=["color", "dino", "dinov2", "clip"], default=None,
                     help="descriptor backend (default: the scenario's)")
    run.add_argument("--detector", choices=["pixel", "mask", "majority", "kmeans"],
                     default=None, help="detector (default: the scenario's)")
    run.add_argument("--checkpoint", type=Path, default=None,
                     help="local checkpoint folder for dino/dinov2/clip (docs/backends.md)")
    run.add_argument("--segmenter", choices=["classical", "sam"], default=None,
                     help="segmenter for the mask-level detectors (default: the scenario's)")
    run.add_argument("--segmenter-checkpoint", type=Path, default=None,
                     help="local SAM checkpoint folder")
    run.add_argument("--device", default=None, help="torch device for dino/clip/sam: cpu, cuda")
    run.add_argument("--dtype", choices=["float32", "float16", "bfloat16"], default=None,
                     help="precision of dino/clip/sam")
    run.add_argument("--no-record", action="store_true", help="do not write a rerun .rrd")
    run.add_argument("--image-every", type=int, default=3, metavar="N",
                     help="log camera images and masks every N frames (default: 3)")
    run.add_argument("--quiet", action="store_true", help="no progress bar, no summary table")
    run.add_argument("--force", action="store_true",
                     help="write into --out even if it already holds a run")

    sub.add_parser("scenarios", help="list the scenarios that ship with fan")
    check = sub.add_parser("check", help="validate a scenario file and print it")
    check.add_argument("scenario", help="scenario name or path")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "scenarios":
            for name in available_scenarios():
                marker = " (default)" if name == DEFAULT_SCENARIO else ""
                print(f"{name:16s} {load_scenario(name).scenario.description}{marker}")
            return 0
        if args.command == "check":
            scenario = load_scenario(args.scenario)
            print(json.dumps(scenario.model_dump(mode="json"), indent=2))
            return 0
    except (ScenarioError, UsageError, LiveRunError, BackendError) as exc:
        _debug_traceback()
        print(f"fan: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("fan: interrupted", file=sys.stderr)
        return 130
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
    from fan_sim.runner import RunOptions, format_summary, run_scenario

    scenario = load_scenario(args.scenario)
    if args.vehicle == "mavlink":
        return _cmd_live(args, scenario)
    if args.connect or args.camera:
        raise UsageError("--connect and --camera are for --vehicle mavlink")
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration must be > 0 seconds, got {args.duration}")
    if args.image_every < 1:
        raise UsageError(f"--image-every must be >= 1, got {args.image_every}")
    out = args.out or _default_out(scenario.scenario.name)
    _check_out(out, args.force)
    options = RunOptions(
        controller=args.controller, duration_s=args.duration, seed=args.seed,
        vehicle=args.vehicle, px4_build=args.px4_build, descriptor=args.descriptor,
        detector=args.detector, checkpoint=args.checkpoint, segmenter=args.segmenter,
        segmenter_checkpoint=args.segmenter_checkpoint, device=args.device, dtype=args.dtype,
        record=not args.no_record,
        image_every=args.image_every, progress=not args.quiet,
    )
    result = run_scenario(scenario, out, options)
    if not args.quiet:
        print(format_summary(result.summary))
        print(f"\nresults in {out}/ (summary.json"
              + (", recording.rrd: open with `rerun " + str(out / "recording.rrd") + "`)"
                 if options.record else ")"))
    return 0 if result.completed else EXIT_FAILURE


def _cmd_live(args: argparse.Namespace, scenario: Scenario) -> int:
    """Fly an external vehicle over MAVLink from a live camera."""
    import signal

    from fan_core.io.video import LatestFrameReader
    from fan_core.live import LiveFollower, LiveOptions, check_live_queries
    from fan_core.types import CameraIntrinsics
    from fan_core.vehicle.mavlink import MavlinkSettings, MavlinkVehicle
    from fan_sim.recording import Recorder

    if not args.connect or args.camera is None:
        raise UsageError("--vehicle mavlink needs --connect URL and --camera SOURCE")
    check_live_queries(scenario.perception.queries)
    cam = scenario.camera
    intrinsics = CameraIntrinsics.from_fovy(cam.fovy_deg, cam.width, cam.height)
    out = args.out or _default_out(f"{scenario.scenario.name}-live")
    _check_out(out, args.force)
    out.mkdir(parents=True, exist_ok=True)
    options = LiveOptions(altitude_m=scenario.vehicle.altitude_m,
                          duration_s=args.duration or scenario.scenario.duration_s)
    recorder = None if args.no_record else Recorder(out / "recording.rrd", "live",
                                                    image_every=args.image_every)
    with LatestFrameReader(args.camera, intrinsics) as reader, \
            MavlinkVehicle(MavlinkSettings(connection=args.connect)) as vehicle:
        live = LiveFollower(vehicle, reader, scenario.follower_config(), options)
        # Ctrl-C: stop following and land (a second Ctrl-C ends the process; PX4's
        # offboard-loss failsafe then takes over).
        def on_interrupt(signum: int, frame: object) -> None:
            live.stop()
            signal.signal(signal.SIGINT, previous)

        previous = signal.signal(signal.SIGINT, on_interrupt)
        try:
            def log(frame: Frame, step: FollowerStep) -> None:
                if recorder is not None:
                    vs = vehicle.state()
                    target = step.perception.target if step.perception is not None else None
                    recorder.log_step(frame, vs.position, {}, step.state.value, {}, target)
            summary = live.run(log)
        finally:
            signal.signal(signal.SIGINT, previous)
            if recorder is not None:
                recorder.close()
    summary = {"scenario": scenario.scenario.name, "vehicle": "mavlink", **summary}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0


def _default_out(name: str) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{name}-{stamp}"
    out, k = base, 1
    while out.exists():
        out, k = Path(f"{base}-{k}"), k + 1
    return out


def _check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file, not a folder; give a folder path")
    if (out / "summary.json").exists() and not force:
        raise UsageError(f"--out {out} already holds a run (summary.json); choose another "
                         f"folder or pass --force to overwrite it")


if __name__ == "__main__":
    sys.exit(main())
