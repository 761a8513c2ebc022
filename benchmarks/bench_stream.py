"""The camera stream's cost and latency (fan_core/io/stream.py), on this machine.

    python benchmarks/bench_stream.py [--frames 150] [--fps 30]

For 320x240 and 640x480 frames of the default scenario (rendered by MuJoCo, the scene
shifted a pixel per frame so that every frame differs), sent to a StreamReader on
localhost at --fps:
  - glass-to-follower latency: from the moment the simulator has the rendered frame to
    the moment `reader.read()` hands it to the consumer (the follower's next frame),
    median and p95, matched by a barcode in the frame's corner;
  - frame rate held: frames received per second at the consumer over the run;
  - encode CPU: ms of process CPU per frame (libx264 ultrafast/zerolatency, one thread),
    beside the MuJoCo render of the same frame (the baseline, measured in the same run);
  - image error: PSNR of the decoded frames.
"""

from __future__ import annotations

import argparse
import os
import threading
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from fan_core.io.stream import StreamReader, StreamSender, StreamSettings  # noqa: E402
from fan_core.types import CameraIntrinsics  # noqa: E402
from fan_sim.scenario import DEFAULT_SCENARIO, load_scenario  # noqa: E402
from fan_sim.world import World  # noqa: E402

BITS = 12


def _barcode(image: np.ndarray, n: int) -> None:
    for b in range(BITS):
        image[0:16, 16 * b:16 * (b + 1)] = 255 if (n >> b) & 1 else 0


def _read_barcode(image: np.ndarray) -> int:
    return sum(1 << b for b in range(BITS) if image[8, 16 * b + 8].mean() > 128)


def _scene(width: int, height: int) -> tuple[np.ndarray, float]:
    """A rendered frame at the follow altitude and the CPU ms one render costs."""
    scenario = load_scenario(DEFAULT_SCENARIO)
    camera = scenario.camera.model_copy(update={"width": width, "height": height})
    scenario = scenario.model_copy(update={"camera": camera})
    with World(scenario, segmentation=False) as world:
        world.place_vehicle((0.0, 0.0, scenario.vehicle.altitude_m))
        image = world.render().frame.image
        cpu = time.process_time()
        for _ in range(20):
            world.render()
        render_ms = 1000 * (time.process_time() - cpu) / 20
    return image, render_ms


def measure(width: int, height: int, frames: int, fps: float) -> dict[str, float]:
    scene, render_ms = _scene(width, height)
    k = CameraIntrinsics.from_fovy(60.0, width, height)
    sent: dict[int, float] = {}
    got: list[tuple[float, int, float]] = []
    with StreamReader("udp://127.0.0.1:0", k) as reader:
        def consume() -> None:
            while (frame := reader.read(timeout_s=1.0)) is not None:
                n = _read_barcode(frame.image)
                mse = np.mean((frame.image[16:].astype(float) - shifted[n % 256][16:]) ** 2)
                got.append((time.monotonic(), n, 10 * np.log10(255 ** 2 / max(mse, 1e-9))))

        shifted = [np.roll(scene, s, axis=1) for s in range(256)]
        consumer = threading.Thread(target=consume)
        consumer.start()
        with StreamSender(StreamSettings(port=reader.port, fps=fps), width, height) as sender:
            t0 = time.monotonic()
            for n in range(frames):
                image = shifted[n % 256].copy()
                _barcode(image, n)
                sent[n] = time.monotonic()
                sender.send(image, n / fps)
                time.sleep(max(0.0, t0 + (n + 1) / fps - time.monotonic()))
            encode_ms = 1000 * sender.encode_s / sender.frames
            kbps = 8 * sender.bytes_sent / (frames / fps) / 1000
        consumer.join()
    latency = np.array([t - sent[n] for t, n, _ in got if n in sent]) * 1000
    span = got[-1][0] - got[0][0] if len(got) > 1 else float("nan")
    return {"received": len(got), "latency_median_ms": float(np.median(latency)),
            "latency_p95_ms": float(np.percentile(latency, 95)),
            "fps_held": (len(got) - 1) / span, "encode_cpu_ms": encode_ms,
            "render_cpu_ms": render_ms, "psnr_min_db": min(p for _, _, p in got),
            "kbit_per_s": kbps}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--fps", type=float, default=30.0)
    args = parser.parse_args()
    print(f"{args.frames} frames at {args.fps:g} fps, localhost; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"{'size':>8} {'recv':>5} {'lat med':>8} {'lat p95':>8} {'fps':>6} {'encode':>8} "
          f"{'render':>8} {'enc/rnd':>7} {'PSNR min':>8} {'kbit/s':>7}")
    for width, height in ((320, 240), (640, 480)):
        r = measure(width, height, args.frames, args.fps)
        print(f"{width}x{height:<4} {r['received']:5d} {r['latency_median_ms']:6.1f}ms "
              f"{r['latency_p95_ms']:6.1f}ms {r['fps_held']:6.1f} {r['encode_cpu_ms']:6.2f}ms "
              f"{r['render_cpu_ms']:6.2f}ms {r['encode_cpu_ms'] / r['render_cpu_ms']:7.2f} "
              f"{r['psnr_min_db']:7.1f}dB {r['kbit_per_s']:7.0f}")


if __name__ == "__main__":
    main()
