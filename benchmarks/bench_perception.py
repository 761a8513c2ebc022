"""Per-frame cost of the weights-free perception (prints figures, asserts nothing).

    python benchmarks/bench_perception.py [--source synthetic|sim] [--frames 200]

For 320x240 and 640x480 frames of a moving target (a synthetic top-down scene, or frames
rendered by the simulator's default scenario with the camera kept over the car), it
prints the median and 90th percentile milliseconds of:
- descriptors: ColorDescriptor.describe (stride 4);
- pixel detection: PixelDetector (DINO-SOLO path) on those descriptors;
- mask detection: MaskDetector with the ClassicalSegmenter (segmenter included);
- tracking: MaskTracker.update;
- pipeline: TargetPipeline.process in the TRACKING state (descriptors + tracking +
  bookkeeping), the per-frame cost in closed loop, and in the DETECTING state.
Beside them the paper's figure: DINO-SOLO detection at 15.67 fps (63.8 ms) for 320x240
on an RTX 2070. Target of issue #3: descriptors + detection + tracking <= 2 ms at 320x240.
Timings are wall-clock on this machine, which may be shared: compare runs made together.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from fan_core.config import FollowerConfig, PerceptionConfig, QuerySpec  # noqa: E402
from fan_core.perception.descriptors.color import ColorDescriptor  # noqa: E402
from fan_core.perception.detection import MaskDetector, PixelDetector  # noqa: E402
from fan_core.perception.factory import build_pipeline  # noqa: E402
from fan_core.perception.pipeline import PerceptionState  # noqa: E402
from fan_core.perception.query import QuerySet, encode_queries  # noqa: E402
from fan_core.perception.segmentation.classical import ClassicalSegmenter  # noqa: E402
from fan_core.perception.tracking import MaskTracker, TrackerParams  # noqa: E402
from fan_core.types import Frame, ImageU8  # noqa: E402
from fan_testing.synthetic import Blob, as_frame, ground_texture, render  # noqa: E402

PAPER_DINO_SOLO_FPS = 15.67  # 320x240, RTX 2070 (Follow Anything, table of speeds)


def synthetic_frames(width: int, height: int, n: int
                     ) -> tuple[list[ImageU8], tuple[QuerySpec, ...]]:
    """A red car crossing textured ground past a grey tunnel, blue and orange look-alikes."""
    s = width / 320.0
    ground = ground_texture(height, width, seed=1)
    tunnel = Blob("tunnel", (128, 128, 132), (230 * s, 120 * s), (40 * s, 80 * s), 0.0, True)
    others = [Blob("blue", (40, 60, 200), (250 * s, 40 * s), (24 * s, 12 * s), 10.0),
              Blob("orange", (230, 130, 40), (60 * s, 200 * s), (24 * s, 12 * s), -20.0)]
    images = []
    for i in range(n):
        u = (60 + 100 * np.sin(i / 40.0) + 100) * s
        v = (120 + 40 * np.cos(i / 30.0)) * s
        car = Blob("car", (200, 40, 40), (u, v), (24 * s, 12 * s), 20 * np.sin(i / 25.0))
        images.append(render([car, *others, tunnel], ground=ground)[0])
    first_u, first_v = (60 + 100) * s, (120 + 40) * s
    specs = (QuerySpec(label="target", kind="click", pixel=(first_u, first_v)),
             QuerySpec(label="ground", kind="click", pixel=(10 * s, 10 * s)),
             QuerySpec(label="tunnel", kind="click", pixel=(230 * s, 120 * s)))
    return images, specs


def sim_frames(width: int, height: int, n: int) -> tuple[list[ImageU8], tuple[QuerySpec, ...]]:
    """Frames of the default scenario, the camera kept 4 m above the moving car."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from fan_sim.scenario import load_scenario
    from fan_sim.world import World

    sc = load_scenario()
    camera = sc.camera.model_copy(update={"width": width, "height": height})
    sc = sc.model_copy(update={"camera": camera})
    world = World(sc, segmentation=False)
    world.step_until(8.0)  # the car is under way
    images = []
    specs: tuple[QuerySpec, ...] = ()
    for _ in range(n):
        x, y, _ = world.target_pose(sc.target_name).position
        world.place_vehicle((x + 0.3, y - 0.2, sc.vehicle.altitude_m), yaw=np.pi / 2)
        world.step_until(world.time + world.frame_period)
        images.append(world.render().frame.image)
        if not specs:
            uv = world.project(sc.target_name)
            assert uv is not None, "the car is not in view of the benchmark camera"
            specs = (QuerySpec(label="target", kind="click", pixel=(float(uv[0]), float(uv[1]))),
                     QuerySpec(label="ground", kind="click", pixel=(10.0, 10.0)))
    world.close()
    return images, specs


def timed(fn: Callable[[int], object], n: int) -> list[float]:
    fn(0)  # warm-up (allocations, lazy tables)
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        fn(i)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def row(name: str, ms: list[float]) -> str:
    """Median (fps from it), 90th percentile and minimum: on a shared machine the minimum
    shows the cost without interference, the median what a loop sees."""
    med, p90, low = float(np.median(ms)), float(np.percentile(ms, 90)), float(np.min(ms))
    return (f"  {name:<36} {med:7.3f} ms  (p90 {p90:7.3f}, min {low:6.3f})"
            f"  {1e3 / med:6.0f} fps")


def bench(images: list[ImageU8], specs: tuple[QuerySpec, ...]) -> Iterator[str]:
    n = len(images)
    backend = ColorDescriptor()
    segmenter = ClassicalSegmenter()
    queries: QuerySet = encode_queries(specs, images[0], backend, segmenter)
    dmaps = [backend.describe(im) for im in images]
    frames: list[Frame] = [as_frame(im, i) for i, im in enumerate(images)]

    desc = timed(lambda i: backend.describe(images[i]), n)
    pixel = PixelDetector(alpha=0.5)
    pix = timed(lambda i: pixel.detect(images[i], dmaps[i], queries), n)
    masker = MaskDetector(segmenter, alpha=0.5)
    msk = timed(lambda i: masker.detect(images[i], dmaps[i], queries), max(10, n // 5))
    first = pixel.detect(images[0], dmaps[0], queries)
    tracker = MaskTracker(TrackerParams(alpha=0.5))
    tracker.start(first.masks[0], dmaps[0], 0.0, anchor=queries.target_vector)
    trk = timed(lambda i: tracker.update(images[i], dmaps[i], queries, frames[i].timestamp), n)

    cfg = FollowerConfig(perception=PerceptionConfig(queries=specs, alpha=0.5))
    pipe = build_pipeline(cfg, images[0])
    states: dict[str, int] = {}

    def step(i: int) -> None:
        out = pipe.process(frames[i])
        states[out.state.value] = states.get(out.state.value, 0) + 1

    full = timed(step, n)
    tracking_share = states.get(PerceptionState.TRACKING.value, 0) / (n + 1)
    detecting = build_pipeline(cfg, images[0], seed_target=False)
    det_only = timed(lambda i: (detecting.reset(), detecting.process(frames[i])), n)

    yield row("descriptors (color, stride 4)", desc)
    yield row("pixel detection (DINO-SOLO path)", pix)
    yield row("mask detection (classical Seg)", msk)
    yield row("tracking (MaskTracker.update)", trk)
    total = float(np.median(desc) + np.median(pix) + np.median(trk))
    yield f"  {'descriptors + pixel det. + tracking':<36} {total:7.3f} ms  (sum of medians)"
    yield row("pipeline, tracking frames", full) + f"  [{tracking_share:.0%} TRACKING]"
    yield row("pipeline, detecting every frame", det_only)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--source", choices=["synthetic", "sim"], default="synthetic")
    parser.add_argument("--frames", type=int, default=200)
    args = parser.parse_args()
    print(f"perception benchmark ({args.source} frames, {args.frames} per size) on "
          f"{platform.machine()} with {os.cpu_count()} CPUs; python {platform.python_version()}")
    print(f"paper: DINO-SOLO detection {PAPER_DINO_SOLO_FPS} fps = "
          f"{1e3 / PAPER_DINO_SOLO_FPS:.1f} ms/frame at 320x240 on an RTX 2070")
    make = synthetic_frames if args.source == "synthetic" else sim_frames
    for width, height in ((320, 240), (640, 480)):
        images, specs = make(width, height, args.frames)
        print(f"{width}x{height}:")
        for line in bench(images, specs):
            print(line)


if __name__ == "__main__":
    main()
