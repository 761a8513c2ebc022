"""Speed of the simulator alone (prints figures, asserts nothing).

    python benchmarks/bench_sim.py [--scenario rc_car] [--seconds 20]

Figures:
- physics steps/s: mj_step alone, and with the built-in controller at its rate;
- render ms/frame at 320x240 and 640x480, RGB alone and RGB + segmentation;
- real-time factor of the sim alone: the vehicle hovering, targets moving, the camera
  at the scenario's rate, RGB + segmentation (and RGB alone);
- the whole step per frame (physics to the next camera tick + render + ground truth)
  over the rendering alone (RGB + segmentation at the same resolution);
- realism (docs/realism.md): render ms/frame at 320x240 with shadows off and on, with a
  ground texture made by code and the sun of `[world.light]`; physics steps/s with the
  built-in controller in still air and in 3 m/s wind with gusts.
Targets of issue #2: >= 5x real time at 320x240 with segmentation on a 2-core machine,
and the whole step <= 1.25x the rendering alone.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout
# MuJoCo picks its GL backend on import; sorted imports put mujoco before fan_sim.
os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

from fan_sim.scenario import Scenario, load_scenario  # noqa: E402
from fan_sim.world import World  # noqa: E402


def with_camera(scenario: Scenario, width: int, height: int) -> Scenario:
    camera = scenario.camera.model_copy(update={"width": width, "height": height})
    return scenario.model_copy(update={"camera": camera})


def hovering_world(scenario: Scenario, segmentation: bool) -> World:
    """At altitude above the start, holding, with the targets already under way."""
    world = World(scenario, segmentation=segmentation)
    v = scenario.vehicle
    world.place_vehicle((v.start[0], v.start[1], v.altitude_m), yaw=0.0)
    world.step_until(8.0)  # past the targets' start delays
    world.render()  # GL context and lookup tables made outside the timed part
    return world


def physics_rates(scenario: Scenario, seconds: float) -> tuple[float, float]:
    world = World(scenario, segmentation=False)
    v = scenario.vehicle
    world.place_vehicle((v.start[0], v.start[1], v.altitude_m))
    n = int(seconds / world.physics_dt)
    started = time.perf_counter()
    world.step_until(world.time + seconds)
    with_controller = n / (time.perf_counter() - started)
    started = time.perf_counter()
    mujoco.mj_step(world.model, world.data, n)
    alone = n / (time.perf_counter() - started)
    return alone, with_controller


def render_ms(scenario: Scenario, segmentation: bool, frames: int) -> float:
    world = hovering_world(scenario, segmentation)
    renderer = world.camera.renderer  # the renderer alone is the point
    times = []
    for _ in range(frames):
        started = time.perf_counter()
        renderer.render(world.data, segmentation)
        times.append(time.perf_counter() - started)
    world.close()
    return statistics.median(times) * 1e3


def closed_sim(scenario: Scenario, segmentation: bool, seconds: float
               ) -> tuple[float, float, float]:
    """(real-time factor, ms per frame for the whole step, ms per frame rendering alone),
    the two per-frame figures measured in alternating blocks on the same world."""
    world = hovering_world(scenario, segmentation)
    renderer = world.camera.renderer
    block = max(int(scenario.camera.rate_hz), 1)
    full, render, sim_time, wall = [], [], 0.0, 0.0
    while sim_time < seconds:
        t0, started = world.time, time.perf_counter()
        for _ in range(block):
            world.advance_frame()
        elapsed = time.perf_counter() - started
        full.append(elapsed / block)
        sim_time += world.time - t0
        wall += elapsed
        started = time.perf_counter()
        for _ in range(block):
            renderer.render(world.data, segmentation)
        render.append((time.perf_counter() - started) / block)
    world.close()
    return sim_time / wall, statistics.median(full) * 1e3, statistics.median(render) * 1e3


def with_world(scenario: Scenario, **fields: object) -> Scenario:
    return scenario.model_copy(update={"world": scenario.world.model_validate(
        {**scenario.world.model_dump(), **fields})})


def realism_costs(scenario: Scenario, frames: int) -> None:
    small = with_camera(scenario, 320, 240)
    lit = {"ground": {"type": "grass"}, "light": {"cloud_depth": 0.5}}
    figures = {}
    for name, fields in (("checker, shadows off", {"shadows": False}),
                         ("checker, shadows on", {"shadows": True}),
                         ("grass + sun, shadows off", {**lit, "shadows": False}),
                         ("grass + sun, shadows on", {**lit, "shadows": True})):
        figures[name] = render_ms(with_world(small, **fields), False, frames)
    base = figures["checker, shadows off"]
    for name, ms in figures.items():
        print(f"render 320x240 RGB, {name}: {ms:.2f} ms/frame ({ms / base:.2f}x)")
    _, still = physics_rates(small, 10.0)
    _, windy = physics_rates(with_world(small, wind={"speed_mps": 3.0}), 10.0)
    print(f"physics with the controller: {still:,.0f} steps/s in still air, {windy:,.0f} "
          f"steps/s in 3 m/s wind with gusts ({still / windy:.2f}x the time)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="rc_car")
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds")
    parser.add_argument("--frames", type=int, default=200)
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    print(f"fan_sim benchmark: scenario {scenario.scenario.name}, physics "
          f"{scenario.world.physics_rate_hz:g} Hz, control {scenario.world.control_rate_hz:g} Hz,"
          f" camera {scenario.camera.rate_hz:g} Hz; mujoco {mujoco.__version__}, "
          f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}, {os.cpu_count()} CPUs, "
          f"{platform.processor() or platform.machine()}; load average "
          f"{os.getloadavg()[0]:.1f} (other processes on the cores slow every figure)")
    alone, ctrl = physics_rates(scenario, 10.0)
    print(f"physics: {alone:,.0f} steps/s (mj_step alone), {ctrl:,.0f} steps/s with the "
          f"built-in controller")
    for w, h in ((320, 240), (640, 480)):
        sc = with_camera(scenario, w, h)
        rgb = render_ms(sc, False, args.frames)
        seg = render_ms(sc, True, args.frames)
        print(f"render {w}x{h}: RGB {rgb:.2f} ms/frame, RGB+seg {seg:.2f} ms/frame")
    for seg in (True, False):
        rtf, full, render = closed_sim(with_camera(scenario, 320, 240), seg, args.seconds)
        what = "RGB+seg" if seg else "RGB    "
        print(f"sim alone 320x240 {what}: {rtf:.1f}x real time; whole step {full:.2f} ms/frame"
              f" vs render alone {render:.2f} ms/frame: ratio {full / render:.3f}")
    realism_costs(scenario, args.frames)
    print("targets: >= 5x real time with RGB+seg; ratio <= 1.25; "
          f"load average now {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
