"""Closed-loop speed: real-time factor of the whole loop and where a frame's time goes.

Prints, does not assert. Runs the default scenario (320x240, camera at 30 Hz) for
--duration simulated seconds of following, with and without the rerun recording,
and splits the per-frame wall time into physics + control, rendering (RGB + ground-
truth segmentation), perception, and the rest (follower, metrics, recording).

    python benchmarks/bench_closed_loop.py [--duration 20] [--scenario rc_car]

Target (issue #3): >= 4x real time at 320x240 / 30 Hz on a 2-core machine, with
perception per frame well under the render time. For comparison, the paper reports
DINO-SOLO detection at 15.67 fps for 320x240 on an RTX 2070 (a 0.5x real-time budget
at 30 Hz).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import fan_sim  # noqa: F401 - sets MUJOCO_GL before mujoco loads
from fan_core.mission import Mission
from fan_core.perception.pipeline import TargetPipeline
from fan_sim import runner
from fan_sim.scenario import DEFAULT_SCENARIO, Scenario, load_scenario
from fan_sim.world import World

PAPER_DINO_SOLO_FPS_320 = 15.67


def _timed(table: dict[str, float], key: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            table[key] += time.perf_counter() - t0
    return wrapper


def run_once(scenario: str | Scenario, duration: float, record: bool
             ) -> tuple[dict[str, Any], dict[str, float], int]:
    """One run (a scenario or its name) with the loop's stages wrapped in timers; the
    wrappers are removed after."""
    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    spent: dict[str, float] = defaultdict(float)
    patched = [(World, "step_until", "physics+control"), (World, "render", "render"),
               (TargetPipeline, "process", "perception"),
               (Mission, "_follow", "follow loop")]
    originals = [(cls, name, getattr(cls, name)) for cls, name, _ in patched]
    for cls, name, key in patched:
        setattr(cls, name, _timed(spent, key, getattr(cls, name)))
    try:
        with tempfile.TemporaryDirectory() as tmp:
            options = runner.RunOptions(duration_s=duration, record=record, progress=False,
                                        land=False)
            result = runner.run_scenario(scenario, Path(tmp), options)
    finally:
        for cls, name, fn in originals:
            setattr(cls, name, fn)
    return result.summary, spent, int(result.summary.get("frames", 0))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO)
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    args = parser.parse_args()
    print(f"closed loop: scenario {args.scenario}, {args.duration:.0f} s of following\n")
    for record in (False, True):
        summary, spent, frames = run_once(args.scenario, args.duration, record)
        loop = spent.pop("follow loop")
        other = loop - sum(v for k, v in spent.items())
        rtf = args.duration / loop
        print(f"recording {'on ' if record else 'off'}: following loop real-time factor "
              f"{rtf:.2f}x ({frames} frames, {loop / frames * 1e3:.2f} ms/frame; whole run "
              f"incl. take-off: {summary['real_time_factor']:.2f}x)")
        for key, value in [*spent.items(), ("follower+metrics+recording", other)]:
            print(f"    {key:28s} {value / frames * 1e3:6.2f} ms/frame  "
                  f"({100 * value / loop:4.1f} %)")
        perception = spent["perception"] / frames
        render = spent["render"] / frames
        print(f"    perception / render          {perception / render:6.2f}")
        print(f"    perception alone             {1 / perception:6.1f} fps   (paper, DINO-SOLO "
              f"on an RTX 2070: {PAPER_DINO_SOLO_FPS_320} fps)\n")


if __name__ == "__main__":
    main()
