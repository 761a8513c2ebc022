"""How the closed loop's cost grows with the work (prints figures, asserts nothing).

    python benchmarks/bench_scaling.py [--seconds 10] [--lengths 30 60 120]

Figures (issue #14, item 3), each against the world alone measured in the same run:
- the default scenario at 320x240, 640x480 and 1280x720: real-time factor of the world
  alone (vehicle hovering, targets moving, RGB + segmentation at the camera rate) and of
  the following loop with recording on, and the loop's cost over the world's;
- 1, 3 and 10 targets at 320x240 (the extra ones are drones circling the loop at 1.5 m,
  seen by the camera and segmented like the car, never followed);
- memory against run length: peak RSS of whole runs (recording on) of --lengths
  simulated seconds, each in a fresh process, and the growth per simulated minute
  (benchmarks/bench_metrics.py --soak samples one long run instead).
Timings come from whatever else runs on the machine too: the load average is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout
os.environ.setdefault("MUJOCO_GL", "egl")

from bench_closed_loop import run_once  # noqa: E402 - the loop's timers
from bench_sim import closed_sim, with_camera  # noqa: E402 - the world-alone figure

from fan_sim.scenario import Scenario, load_scenario, parse_scenario  # noqa: E402

RESOLUTIONS = ((320, 240), (640, 480), (1280, 720))
TARGET_COUNTS = (1, 3, 10)


def with_extra_targets(scenario: Scenario, extra: int) -> Scenario:
    """The scenario plus `extra` drones on circles around the loop (not followed)."""
    data = scenario.model_dump(mode="json", exclude_none=True)
    for k in range(extra):
        cx, cy = -4.5 + 9.0 * (k % 5) / 4.0, (-1.0 if k < 5 else 1.0) * 1.2
        ring = [[cx + 0.8 * dx, cy + 0.8 * dy] for dx, dy in
                ((1, 0), (0.7, 0.7), (0, 1), (-0.7, 0.7), (-1, 0), (-0.7, -0.7), (0, -1),
                 (0.7, -0.7))]
        data["targets"].append({"name": f"extra{k}", "kind": "drone", "motion": {
            "type": "path", "closed": True, "speed_mps": 0.8, "height_m": 1.5,
            "waypoints": ring}})
    return parse_scenario(data, f"<{scenario.scenario.name} with {extra} extra targets>")


def loop_rtf(scenario: Scenario, seconds: float) -> float:
    """Real-time factor of the following loop alone (take-off excluded), recording on."""
    _, spent, _ = run_once(scenario, seconds, record=True)
    return seconds / spent["follow loop"]


def row(label: str, scenario: Scenario, seconds: float) -> None:
    world, _, _ = closed_sim(scenario, True, seconds)
    loop = loop_rtf(scenario, seconds)
    print(f"  {label:12s} world alone {world:6.2f}x   loop + recording {loop:6.2f}x   "
          f"loop / world cost {world / loop:5.2f}")


_PEAK = """
import json, resource, sys, tempfile
from pathlib import Path
from fan_sim import runner
from fan_sim.scenario import load_scenario
with tempfile.TemporaryDirectory() as tmp:
    runner.run_scenario(load_scenario("rc_car"), Path(tmp), runner.RunOptions(
        duration_s=float(sys.argv[1]), record=True, progress=False, land=False))
print(json.dumps(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss))
"""


def peak_rss_mb(seconds: float) -> float:
    done = subprocess.run([sys.executable, "-c", _PEAK, str(seconds)], check=True,
                          capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parents[1])
    return json.loads(done.stdout.strip().splitlines()[-1]) / 1024.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0,
                        help="simulated seconds of following per figure")
    parser.add_argument("--lengths", type=float, nargs="*", default=[30.0, 60.0, 120.0],
                        help="run lengths (simulated s) for the memory figure")
    args = parser.parse_args()
    base = load_scenario("rc_car")
    print(f"scaling of the closed loop: rc_car, {args.seconds:g} s per figure; "
          f"{os.cpu_count()} CPUs, {platform.processor() or platform.machine()}, load "
          f"average {os.getloadavg()[0]:.1f}\n\nresolution (1 target):")
    for w, h in RESOLUTIONS:
        row(f"{w}x{h}", with_camera(base, w, h), args.seconds)
    print("\ntargets (320x240):")
    for n in TARGET_COUNTS:
        row(f"{n} target{'s' if n > 1 else ''}", with_extra_targets(base, n - 1), args.seconds)
    if args.lengths:
        print("\nmemory against run length (recording on, each run a fresh process):")
        peaks = [(s, peak_rss_mb(s)) for s in args.lengths]
        for s, mb in peaks:
            print(f"  {s:6.0f} s   peak RSS {mb:7.1f} MB")
        (s0, m0), (s1, m1) = peaks[0], peaks[-1]
        if s1 > s0:
            print(f"  growth {60.0 * (m1 - m0) / (s1 - s0):.2f} MB per simulated minute "
                  f"({s0:.0f} s to {s1:.0f} s)")


if __name__ == "__main__":
    main()
