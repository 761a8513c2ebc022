"""Real-time factor with PX4 SITL in lockstep (simulated seconds per wall second).

    PX4_BUILD_DIR=.../build/px4_sitl_default python benchmarks/bench_px4.py

Prints, on this machine:
  1. lockstep only: PX4 + bridge + MuJoCo, hovering, no camera;
  2. the closed loop with perception (fan_sim.runner.run_scenario, default scenario):
     the in-process vehicle and PX4, the same scenario and duration.
Anchors: another MuJoCo-PX4 bridge reports 5-18x real time; PX4's CI runs SITL at 10x.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from fan_core.types import FlightMode  # noqa: E402
from fan_sim.runner import RunOptions, run_scenario  # noqa: E402
from fan_sim.scenario import DEFAULT_SCENARIO, load_scenario  # noqa: E402
from fan_sim.world import World  # noqa: E402
from sitl.launcher import find_build_dir  # noqa: E402
from sitl.session import Px4Session  # noqa: E402


def lockstep_hover(build: Path, hover_s: float, out: Path) -> dict[str, float]:
    scenario = load_scenario(DEFAULT_SCENARIO)
    world = World(scenario, external_motors=True, segmentation=False)
    started = time.perf_counter()
    with Px4Session(world, out / "hover", build) as session:
        ready = time.perf_counter()
        vehicle = session.vehicle
        vehicle.takeoff(scenario.vehicle.altitude_m)
        while vehicle.state().mode is not FlightMode.HOLD and world.time < 30.0:
            session.step()
        t0, w0 = world.time, time.perf_counter()
        while world.time < t0 + hover_s:
            session.step()
        hover_wall = time.perf_counter() - w0
        assert session.bridge is not None
        late = session.bridge.late_steps
    return {"startup_wall_s": ready - started, "warmup_sim_s": session.bridge.time_offset,
            "hover_rtf": hover_s / hover_wall, "steps_per_s": hover_s / world.physics_dt
            / hover_wall, "late_steps": late}


def closed_loop(vehicle: str, build: Path, duration_s: float, out: Path) -> dict[str, float]:
    scenario = load_scenario(DEFAULT_SCENARIO)
    result = run_scenario(scenario, out / vehicle, RunOptions(
        vehicle=vehicle, px4_build=build, duration_s=duration_s, record=False,
        progress=False))  # type: ignore[arg-type]
    s = result.summary
    return {"rtf": s["real_time_factor"], "sim_s": s["sim_duration_s"],
            "wall_s": s["wall_time_s"], "tracking_error_mean_m": s.get("tracking_error_mean_m",
                                                                       float("nan"))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--px4-build", type=Path, default=None,
                        help="PX4 SITL build folder (default: $PX4_BUILD_DIR)")
    parser.add_argument("--hover-s", type=float, default=20.0)
    parser.add_argument("--duration-s", type=float, default=30.0,
                        help="follow duration of the closed-loop runs")
    parser.add_argument("--skip-loop", action="store_true", help="lockstep figure only")
    args = parser.parse_args()
    build = find_build_dir(args.px4_build)
    print(f"PX4 build: {build}  (cores: {os.cpu_count()})")
    with tempfile.TemporaryDirectory(prefix="bench_px4_") as tmp:
        out = Path(tmp)
        hover = lockstep_hover(build, args.hover_s, out)
        print(f"PX4 start-up: {hover['startup_wall_s']:.1f} s wall, "
              f"{hover['warmup_sim_s']:.1f} s simulated until ready to arm")
        print(f"1. lockstep only (PX4 + bridge + MuJoCo, hover, no camera): "
              f"{hover['hover_rtf']:.1f}x real time ({hover['steps_per_s']:.0f} steps/s, "
              f"late steps {hover['late_steps']})")
        if not args.skip_loop:
            for vehicle in ("sim", "px4"):
                r = closed_loop(vehicle, build, args.duration_s, out)
                print(f"2. closed loop with perception, vehicle={vehicle}: {r['rtf']:.2f}x "
                      f"real time ({r['sim_s']:.1f} s simulated in {r['wall_s']:.1f} s; "
                      f"tracking error {r['tracking_error_mean_m']:.2f} m)")
    print("anchors: another MuJoCo-PX4 bridge 5-18x real time; PX4's CI runs SITL at 10x")


if __name__ == "__main__":
    main()
