"""Cost of the honest metrics (prints figures, asserts nothing).

    python benchmarks/bench_metrics.py [--seconds 24] [--scenarios rc_car twin_parked ...]
                                       [--frames 108000] [--soak 1800]
                                       [--soak-cases no-record record]

Figures, per scenario, on a world whose vehicle is put over the followed target every
frame (so the target passes its tunnels and look-alikes as in a run):
- ms per frame of World.render (RGB + segmentation + ground truth with each target's
  visible fraction) against the renderer alone (RGB + segmentation) on the same states,
  alternating frame by frame; the ratio; and the share of frames that needed the second
  segmentation pass (another object overlapping the target) or rays (target partly
  outside the image);
- microseconds per frame of MetricsRecorder.on_frame on those frames;
and, once, summary() time after a synthetic 3600 s feed (108 000 frames) and the
memory the recorder keeps of its last tenth (tracemalloc); with --soak S, the RSS of an
S-second closed-loop rc_car run without and with recording (each in its own process),
sampled every 10 simulated seconds: slope and growth after the first minute, against the
issue's 5 % (issue #9; docs/recording.md, "Memory over long runs").
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
import tracemalloc
from dataclasses import dataclass
from pathlib import Path
from typing import cast

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from fan_core.follower import FollowerState, FollowerStep, PerceptionStep  # noqa: E402
from fan_core.perception.pipeline import PerceptionState  # noqa: E402
from fan_core.types import Detections, Frame, Pose  # noqa: E402
from fan_sim.metrics import MetricsRecorder  # noqa: E402
from fan_sim.scenario import load_scenario  # noqa: E402
from fan_sim.world import SimFrame, TargetTruth, World  # noqa: E402


@dataclass
class _Perception:  # the part of a PerceptionStep that the metrics read
    target: Detections
    state: PerceptionState = PerceptionState.TRACKING


def _step(sim: SimFrame, name: str) -> FollowerStep:
    mask = sim.mask(name)
    h, w = mask.shape
    target = Detections(mask[None], np.zeros((1, 4)), np.ones(1), np.zeros(1, np.int64)) \
        if mask.any() else Detections.empty(h, w)
    return FollowerStep(sim.frame.timestamp, FollowerState.FOLLOW,
                        cast(PerceptionStep, _Perception(target)), None, None, None)


def scenario_costs(name: str, seconds: float) -> None:
    sc = load_scenario(name)
    target = sc.target_name
    world = World(sc)
    renderer = world.camera.renderer  # the renderer alone is the baseline
    counts = {"alone": 0, "rays": 0}
    alone, rays = renderer.render_alone, world.ground_truth._ray_visibility  # noqa: SLF001

    def count_alone(data, label):  # noqa: ANN001, ANN202
        counts["alone"] += 1
        return alone(data, label)

    def count_rays(k, camera):  # noqa: ANN001, ANN202
        counts["rays"] += 1
        return rays(k, camera)

    renderer.render_alone = count_alone  # type: ignore[method-assign]
    world.ground_truth._ray_visibility = count_rays  # type: ignore[method-assign]  # noqa: SLF001
    metrics = MetricsRecorder(target)
    start = 6.0  # as a run: following starts after take-off
    world.step_until(start)
    full, base, score = [], [], []
    while world.time < start + seconds:
        world.step_until(world.next_frame_time())
        x, y, _ = world.target_pose(target).position
        world.place_vehicle((x - 0.3, y, sc.vehicle.altitude_m), yaw=math.radians(90.0))
        t0 = time.perf_counter()
        renderer.render(world.data, True)
        t1 = time.perf_counter()
        sim = world.render()
        t2 = time.perf_counter()
        step = _step(sim, target)
        t3 = time.perf_counter()
        metrics.on_frame(sim, step, world.vehicle_pose())
        t4 = time.perf_counter()
        base.append(t1 - t0)
        full.append(t2 - t1)
        score.append(t4 - t3)
        world.step_until(world.time + world.physics_dt)
    world.close()
    n = len(full)
    b, f = statistics.median(base) * 1e3, statistics.median(full) * 1e3
    mean_b, mean_f = statistics.fmean(base) * 1e3, statistics.fmean(full) * 1e3
    print(f"{name:14s} {n:5d} frames: World.render {f:.2f} ms (mean {mean_f:.2f}) vs renderer "
          f"alone {b:.2f} ms (mean {mean_b:.2f}): ratio of means {mean_f / mean_b:.3f}; "
          f"second pass in {100 * counts['alone'] / n:.1f} % of frames, rays in "
          f"{100 * counts['rays'] / n:.1f} %; on_frame {statistics.median(score) * 1e6:.0f} us")


def long_feed(frames: int) -> None:
    """A synthetic hour: summary() time and the memory the recorder holds."""
    h, w = 24, 32
    seg = np.zeros((h, w), np.int32)
    seg[4:10, 4:12] = 1
    mask = seg == 1
    step = FollowerStep(0.0, FollowerState.FOLLOW, cast(PerceptionStep, _Perception(Detections(
        mask[None], np.zeros((1, 4)), np.ones(1), np.zeros(1, np.int64)))), None, None, None)
    from fan_core.types import CameraIntrinsics

    k = CameraIntrinsics.from_fovy(60.0, w, h)
    image = np.zeros((h, w, 3), np.uint8)
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    t = np.arange(frames) / 30.0
    target = np.stack([3 * np.cos(t), 3 * np.sin(t)], 1)
    follower = np.stack([3.1 * np.cos(t - 0.4), 3.1 * np.sin(t - 0.4)], 1)
    rec = MetricsRecorder("car")
    window = int(frames * 0.9)  # trace the last tenth: what the recorder keeps of it
    held = 0
    started = time.perf_counter()
    for i in range(frames):
        if i == window:
            tracemalloc.start()
        truth = TargetTruth("car", "rc_car", 1, Pose(np.array([*target[i], 0.0]), quat),
                            (8.0, 7.0), True, False, 48)
        rec.on_frame(SimFrame(Frame(image, t[i], k, None), seg, (truth,), ("car",)), step,
                     Pose(np.array([*follower[i], 4.0]), quat))
    held, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    fed = time.perf_counter() - started
    started = time.perf_counter()
    rec.summary()
    print(f"synthetic feed of {frames} frames ({frames / 30:.0f} s): fed in {fed:.1f} s, "
          f"summary() {1e3 * (time.perf_counter() - started):.1f} ms; of the last "
          f"{frames - window} frames the recorder keeps {held} bytes (the per-sample "
          f"recorder it replaces kept about 250 bytes a frame: "
          f"{(frames - window) * 250 / 1e3:.0f} KB)")


def _rss_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


SOAK_SAMPLE_S = 10.0  # RSS every 10 simulated seconds
SOAK_WARMUP_S = 60.0  # the first minute of following is not judged (caches, allocators)
SOAK_LIMIT = 0.05  # issue #9: flat within 5 % after the first minute


def soak_samples(name: str, seconds: float, record: bool) -> tuple[list[tuple[float, int]], int]:
    """RSS (KB) of this process every SOAK_SAMPLE_S simulated seconds of an S-second
    closed-loop run, with or without the rerun recording (to a temporary folder), and
    the recording's size in bytes (0 without)."""
    import tempfile

    from fan_sim import observers, runner

    samples: list[tuple[float, int]] = []
    original = observers.SimObservers.on_step

    def on_step(self, frame, step):  # noqa: ANN001, ANN202 - sampling beside the run
        original(self, frame, step)
        if not samples or frame.timestamp - samples[-1][0] >= SOAK_SAMPLE_S:
            samples.append((frame.timestamp, _rss_kb()))

    observers.SimObservers.on_step = on_step  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as out:
            runner.run_scenario(load_scenario(name), Path(out), runner.RunOptions(
                duration_s=seconds, record=record, progress=False, land=False))
            rrd = Path(out) / "recording.rrd"
            size = rrd.stat().st_size if rrd.exists() else 0
    finally:
        observers.SimObservers.on_step = original  # type: ignore[method-assign]
    return samples, size


def soak_verdict(samples: list[tuple[float, int]]) -> tuple[float, float, bool] | None:
    """(slope in KB per simulated second, largest growth over the RSS at the end of the
    first minute as a fraction, within SOAK_LIMIT) from the samples after the first
    minute; None when there are too few."""
    later = [(t, kb) for t, kb in samples if t >= samples[0][0] + SOAK_WARMUP_S]
    if len(later) < 2:
        return None
    ts, kbs = np.array(later, dtype=float).T
    slope = float(np.polyfit(ts, kbs, 1)[0])
    growth = float((kbs.max() - kbs[0]) / kbs[0])
    return slope, growth, growth <= SOAK_LIMIT


def soak(name: str, seconds: float, cases: list[str]) -> None:
    """Each case in a fresh interpreter (so one run's heap does not hide the next's):
    RSS start and end, slope and growth after the first minute, pass/fail against 5 %."""
    import json
    import subprocess

    for case in cases:
        started = time.perf_counter()
        result = subprocess.run([sys.executable, __file__, "--soak-case", case, "--soak",
                                 str(seconds), "--scenarios", name], check=True,
                                capture_output=True, text=True)
        data = json.loads(result.stdout.strip().splitlines()[-1])
        samples = [(float(t), int(kb)) for t, kb in data["samples"]]
        wall = time.perf_counter() - started
        label = "with recording" if case == "record" else "without recording"
        verdict = soak_verdict(samples) if samples else None
        if verdict is None:
            print(f"soak {name} {seconds:.0f} s {label}: too short for a slope "
                  f"({len(samples)} samples)")
            continue
        slope, growth, ok = verdict
        first = next(s for s in samples if s[0] >= samples[0][0] + SOAK_WARMUP_S)
        size = f", recording {data['rrd_bytes'] / 1e6:.0f} MB" if case == "record" else ""
        print(f"soak {name} {seconds:.0f} s {label} ({wall:.0f} s wall{size}): RSS "
              f"{samples[0][1] / 1e3:.0f} MB at {samples[0][0]:.0f} s, {first[1] / 1e3:.0f} MB "
              f"at {first[0]:.0f} s, {samples[-1][1] / 1e3:.0f} MB at {samples[-1][0]:.0f} s; "
              f"after the first minute: slope {slope:.2f} KB per simulated second, largest "
              f"growth {100 * growth:.2f} % -> {'PASS' if ok else 'FAIL'} (limit "
              f"{100 * SOAK_LIMIT:.0f} %)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=24.0, help="simulated seconds each")
    parser.add_argument("--scenarios", nargs="*",
                        default=["rc_car", "twin_parked", "distractors", "long_tunnel"])
    parser.add_argument("--frames", type=int, default=108_000,
                        help="synthetic feed length (0: none)")
    parser.add_argument("--soak", type=float, default=0.0, metavar="S",
                        help="also fly rc_car for S simulated seconds, with and without "
                             "recording, and report RSS growth")
    parser.add_argument("--soak-cases", nargs="+", choices=["record", "no-record"],
                        default=["no-record", "record"], help="which soak runs (default both)")
    parser.add_argument("--soak-case", choices=["record", "no-record"],
                        help=argparse.SUPPRESS)  # one soak run, in the child process
    args = parser.parse_args()
    if args.soak_case:
        import json

        samples, size = soak_samples(args.scenarios[0], args.soak, args.soak_case == "record")
        print(json.dumps({"samples": samples, "rrd_bytes": size}))
        return
    print(f"fan_sim metrics benchmark: {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f} (other processes on the cores slow every figure)")
    for name in args.scenarios:
        scenario_costs(name, args.seconds)
    if args.frames:
        long_feed(args.frames)
    if args.soak:
        soak("rc_car", args.soak, args.soak_cases)
    print(f"load average now {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
