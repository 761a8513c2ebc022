"""Cost of the realism models: their share of the closed loop's wall time at 320x240.

Prints, does not assert. Runs the default scenario (320x240, camera at 30 Hz) for
--duration simulated seconds of following, in one process and in turns (--repeats):

  ideal        no realism (the baseline)
  paper_dino   the realistic profile: DINO-SOLO latency (perception takes about every
               second frame), lost frames, noise, blur, drift, estimated pose, and the
               3 m/s gusty wind it sets in [world.wind]
  faults only  the profile without its latency: every frame processed, as in the ideal
               run, so the wall times compare frame for frame
  + jpeg 80    faults only, and JPEG at quality 80

For each: the wall time, the frames perception took, the wall time inside the models
(timed where they run: camera faults, frame scheduling, estimator samples, and the
wind's gusts and force in every physics step) and its share of the run's wall time, and,
against the ideal run, the extra wall time per frame taken (everything realism adds,
timed or not). Target (issue 12): the models <= 15 % of the
loop's wall time. The machine's load makes single figures noisy: repeat and take the
medians.

    python benchmarks/bench_realism.py [--duration 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import fan_sim  # noqa: F401 - sets MUJOCO_GL before mujoco loads
from fan_sim import runner
from fan_sim.realism.config import RealismSection
from fan_sim.realism.rig import Rig, build_rig
from fan_sim.realism.wind import Wind, WindLoad
from fan_sim.scenario import Scenario, load_scenario

TARGET_SHARE = 0.15


def variants(scenario: Scenario) -> dict[str, Scenario]:
    profile = runner.apply_options(scenario, runner.RunOptions(realism="paper_dino"))
    no_latency = profile.realism.model_copy(update={"latency": RealismSection().latency})
    jpeg = no_latency.model_copy(update={"camera": no_latency.camera.model_copy(
        update={"jpeg_quality": 80})})
    return {"ideal": scenario, "paper_dino": profile,
            "faults only": profile.model_copy(update={"realism": no_latency}),
            "+ jpeg 80": profile.model_copy(update={"realism": jpeg})}


def _timed(spent: dict[str, float], fn: Any) -> Any:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            spent["wind"] += time.perf_counter() - t0
    return wrapper


def run_once(scenario: Scenario, duration: float) -> dict[str, Any]:
    rigs: list[Rig] = []
    spent: dict[str, float] = defaultdict(float)

    def keep(*args: Any, **kwargs: Any) -> Rig:
        rig = build_rig(*args, **kwargs)
        rigs.append(rig)
        return rig

    originals = [(runner, "build_rig", runner.build_rig), (Wind, "step", Wind.step),
                 (WindLoad, "wrench6", WindLoad.wrench6)]
    runner.build_rig = keep  # type: ignore[assignment]
    Wind.step = _timed(spent, Wind.step)  # type: ignore[method-assign]
    WindLoad.wrench6 = _timed(spent, WindLoad.wrench6)  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            started = time.perf_counter()
            result = runner.run_scenario(scenario, Path(tmp), runner.RunOptions(
                duration_s=duration, record=False, progress=False, land=False))
            wall = time.perf_counter() - started
    finally:
        for owner, name, fn in originals:
            setattr(owner, name, fn)
    s = result.summary
    meter = getattr(rigs[0].source, "meter", None) if rigs else None
    costs: dict[str, float] = dict(meter.seconds) if meter is not None else {}
    costs.update(spent)
    return {"wall": s["wall_time_s"], "total": wall, "frames": s["frames"], "costs": costs,
            "following": s["following_error_mean_m"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    scenario = load_scenario("rc_car")
    cam = scenario.camera
    print(f"rc_car {cam.width}x{cam.height} @ {cam.rate_hz:g} Hz, {args.duration:g} s of "
          f"following, {args.repeats} repeat(s), medians; wall = the run's wall_time_s "
          f"(from a built world, incl. take-off)")
    runs: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for _ in range(args.repeats):
        for name, sc in variants(scenario).items():
            runs[name].append(run_once(sc, args.duration))
    base = runs["ideal"]
    base_per_frame = statistics.median(r["wall"] / r["frames"] for r in base)
    print(f"\n{'variant':<12} {'wall s':>7} {'frames':>6} {'ms/frame':>8} {'models s':>8} "
          f"{'share':>6} {'extra ms/frame vs ideal':>24}  models' split (ms/frame)")
    for name, rs in runs.items():
        wall = statistics.median(r["wall"] for r in rs)
        frames = statistics.median(r["frames"] for r in rs)
        models = statistics.median(sum(r["costs"].values()) for r in rs)
        share = statistics.median(sum(r["costs"].values()) / r["wall"] for r in rs)
        per_frame = statistics.median(r["wall"] / r["frames"] for r in rs)
        split = {k: statistics.median(r["costs"].get(k, 0.0) / r["frames"] for r in rs) * 1e3
                 for k in sorted({k for r in rs for k in r["costs"]})}
        extra = (per_frame - base_per_frame) * 1e3
        print(f"{name:<12} {wall:7.2f} {frames:6.0f} {per_frame * 1e3:8.2f} {models:8.3f} "
              f"{share:6.1%} {extra:+24.2f}  "
              + ", ".join(f"{k} {v:.2f}" for k, v in split.items()))
    share = statistics.median(sum(r["costs"].values()) / r["wall"] for r in runs["paper_dino"])
    print(f"\nrealistic profile: models {share:.1%} of the loop's wall time "
          f"(target <= {TARGET_SHARE:.0%}): {'met' if share <= TARGET_SHARE else 'NOT met'}")


if __name__ == "__main__":
    main()
