"""Frames per second of the open-set backends and detectors, beside the paper's table.

Real-size architectures with random weights (DINO ViT-S/8 at stride 4, CLIP ViT-B/32,
SAM ViT-B with points_per_side = 16), written as checkpoints and loaded through the
real loading code, so the timings mean what they would with the published weights
(except where the number of masks matters, see below). Prints, never asserts.

    PYTHONPATH=. python benchmarks/bench_backends.py              # CPU (+ CUDA if present)
    PYTHONPATH=. python benchmarks/bench_backends.py --iters 3 --native --dinov2

Each row: 1 warm-up call (it also traces / compiles), then --iters timed calls on
different frames (SAM reuses the embeddings of an identical frame, which would flatter
it). DINO resizes frames to a 224-pixel shorter side as in the paper's code, and SAM to
a 1024-pixel longest side, so 320x240 and 640x480 cost about the same.

Detector rows are composed from stage times (SAM and DINO from the model rows, the
classification timed on its own): SAM takes most of a minute per frame on two CPU
cores, and random SAM weights pass none of its quality filters, so the per-mask work
(pooling, voting, K-means, CLIP crops) is timed on --masks synthetic candidate masks.
The paper measured on an RTX 2070 laptop GPU (its Tables I and II, and the comparison
section for majority voting and K-means).
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fan_testing.synthetic import Blob, render

SIZES = ((240, 320), (480, 640))
# Paper, Table I (models alone) and Table II (detection), RTX 2070: (320x240, 640x480).
PAPER: dict[str, tuple[float | None, float | None]] = {
    "DINO fp32": (4.76, 4.68),
    "DINO fp32 traced": (6.27, None),
    "DINO 16-bit": (10.63, 11.55),
    "DINO 16-bit traced": (17.46, 17.44),
    "SAM fp32 (pps 16)": (0.71, 0.58),
    "SAM 16-bit (pps 16)": (0.97, 0.71),
    "CLIP fp32 (frame)": (7.81, 7.65),
    "CLIP 16-bit (frame)": (21.12, 20.21),
    "DINO-SOLO": (15.67, 14.37),
    "SAM+DINO": (0.601, 0.536),
    "majority voting": (0.32, None),
    "K-means": (0.03, None),
}


@dataclass
class Row:
    name: str
    size: tuple[int, int]
    fps: float
    note: str = ""


def frames(height: int, width: int, n: int) -> list[np.ndarray]:
    """n different synthetic frames (a car, a brick and a drone on grass)."""
    out = []
    for i in range(n):
        s = width / 320.0
        blobs = [
            Blob("car", (200, 40, 40), (90 * s + 7 * i, 80 * s), (50 * s, 26 * s), 20.0),
            Blob("brick", (230, 200, 40), (220 * s, 170 * s - 5 * i), (30 * s, 18 * s)),
            Blob("drone", (40, 40, 40), (250 * s, 60 * s), (28 * s, 28 * s), 45.0),
        ]
        out.append(render(blobs, height, width, seed=i)[0])
    return out


def time_fps(fn: Callable[[np.ndarray], object], images: list[np.ndarray]) -> float:
    fn(images[0])  # warm-up: first-call allocation, tracing, compilation
    t0 = time.perf_counter()
    for img in images[1:]:
        fn(img)
    return (len(images) - 1) / (time.perf_counter() - t0)


def write_checkpoints(root: Path, kinds: list[str]) -> dict[str, Path]:
    from fan_testing.random_checkpoints import write_random_checkpoint

    paths = {}
    for kind in kinds:
        path = root / f"{kind}-real"
        if not (path / "model.safetensors").is_file():
            t0 = time.perf_counter()
            write_random_checkpoint(kind, path, size="real")  # type: ignore[arg-type]
            print(f"  wrote random real-size {kind} checkpoint in {time.perf_counter() - t0:.0f} s",
                  flush=True)
        paths[kind] = path
    return paths


def half_dtype(device: str) -> str:
    """The paper's "16-bit": float16 on CUDA; bfloat16 on CPUs, where fp16 matmuls are slow."""
    return "float16" if device.startswith("cuda") else "bfloat16"


def bench_models(ck: dict[str, Path], device: str, size: tuple[int, int], iters: int,
                 native: bool, dinov2: bool) -> tuple[list[Row], dict[str, float]]:
    """Rows of the paper's Table I, and the seconds per frame of DINO fp32 and SAM fp32
    (the detectors' stages)."""
    from fan_core.perception.descriptors.clip import ClipBackend
    from fan_core.perception.descriptors.dino import DinoBackend
    from fan_core.perception.segmentation.sam import SamSegmenter

    imgs = frames(*size, iters + 1)
    half = half_dtype(device)
    rows = []
    for label, dtype, acc in (("DINO fp32", "float32", "none"),
                              ("DINO fp32 traced", "float32", "trace"),
                              ("DINO 16-bit", half, "none"),
                              ("DINO 16-bit traced", half, "trace")):
        dino = DinoBackend(ck["dino"], device=device, dtype=dtype, accelerate=acc)  # type: ignore[arg-type]
        grid = dino.grid_size(*size)
        rows.append(Row(label, size, time_fps(dino.describe, imgs),
                        f"{dtype}, grid {grid[0]}x{grid[1]}"))
        del dino
    stages = {"dino": 1.0 / rows[0].fps}
    if native:
        dino = DinoBackend(ck["dino"], device=device, load_size=None)
        grid = dino.grid_size(*size)
        rows.append(Row("DINO fp32 native size", size, time_fps(dino.describe, imgs),
                        f"no resize, grid {grid[0]}x{grid[1]} = {grid[0] * grid[1]} tokens"))
        del dino
    if dinov2:
        v2 = DinoBackend(ck["dinov2"], variant="dinov2", device=device)
        grid = v2.grid_size(*size)
        rows.append(Row("DINOv2-S/14 fp32", size, time_fps(v2.describe, imgs),
                        f"stride 7, grid {grid[0]}x{grid[1]}"))
        del v2
    for label, dtype in (("SAM fp32 (pps 16)", "float32"), ("SAM 16-bit (pps 16)", half)):
        sam = SamSegmenter(ck["sam"], device=device, dtype=dtype)  # type: ignore[arg-type]
        counts: list[int] = []
        fps = time_fps(lambda im, s=sam, c=counts: c.append(len(s.segment(im))), imgs)
        rows.append(Row(label, size, fps, f"{dtype}, {counts[-1]} masks (paper filters)"))
        stages.setdefault("sam", 1.0 / fps)
        del sam
    for label, dtype in (("CLIP fp32 (frame)", "float32"), ("CLIP 16-bit (frame)", half)):
        clip = ClipBackend(ck["clip"], device=device, dtype=dtype)  # type: ignore[arg-type]
        h, w = size
        whole = np.array([[0.0, 0.0, float(w), float(h)]])
        rows.append(Row(label, size, time_fps(lambda im, c=clip, b=whole: c.describe_crops(im, b),
                                              imgs), f"{dtype}, one 224x224 crop"))
        del clip
    return rows, stages


def candidate_masks(image: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """n candidate masks standing in for SAM's (random weights pass none of its filters):
    random ellipses from 1/40 to 1/4 of the frame's side, as SAM's parts and objects."""
    h, w = image.shape[:2]
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:h, 0:w]
    masks = np.zeros((n, h, w), dtype=bool)
    for i in range(n):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        ry, rx = rng.uniform(h / 40, h / 4), rng.uniform(w / 40, w / 4)
        masks[i] = ((ys - cy) / ry) ** 2 + ((xs - cx) / rx) ** 2 <= 1.0
    return masks


def bench_detectors(ck: dict[str, Path], device: str, size: tuple[int, int], iters: int,
                    stages: dict[str, float], n_masks: int) -> list[Row]:
    """Detection fps composed from stage times, as the pipeline runs them in sequence.

    SAM (paper filters) and DINO fp32 come from the model rows; the mask classification
    and CLIP's crops are timed here on `n_masks` candidate masks, since random SAM
    weights give almost none. fps = 1 / (SAM + descriptors + classification).
    """
    from fan_core.perception.descriptors.clip import ClipBackend
    from fan_core.perception.descriptors.dino import DinoBackend
    from fan_core.perception.detection.mask_level import MaskDetector
    from fan_core.perception.detection.pixel import PixelDetector
    from fan_core.perception.detection.voting import KMeansDetector, MajorityVotingDetector
    from fan_core.perception.query import QuerySet
    from fan_core.perception.segmentation.base import Segmenter

    class Given(Segmenter):
        """The candidate masks of the current frame (the classification is what is timed)."""

        masks = np.zeros((0, 1, 1), dtype=bool)

        def segment(self, image: np.ndarray) -> np.ndarray:
            return self.masks

        def segment_prompt(self, image, point=None, box=None):  # type: ignore[no-untyped-def]
            raise NotImplementedError("not used by the benchmark")

    imgs = frames(*size, iters + 1)
    h, w = size
    dino = DinoBackend(ck["dino"], device=device)
    given = Given()
    clip = ClipBackend(ck["clip"], device=device, segmenter=given)
    maps = [dino.describe(im) for im in imgs]
    rng = np.random.default_rng(0)
    pick = [maps[0].at_pixel(rng.uniform(0, w), rng.uniform(0, h)) for _ in range(3)]
    labels = ("target", "ground", "other")
    dq = QuerySet(labels, np.stack(pick), "target")
    cq = QuerySet(labels, np.stack([clip.describe_text(t) for t in
                                    ("a red toy car", "grass", "a brick")]), "target")
    detectors = {"SAM+DINO": MaskDetector(given, alpha=0.35),
                 "majority voting": MajorityVotingDetector(given, alpha=0.35),
                 "K-means": KMeansDetector(given, alpha=0.35, k=3)}
    pixel = PixelDetector(alpha=0.4)

    candidates = [candidate_masks(im, n_masks, seed=i) for i, im in enumerate(imgs)]

    def per_frame(fn: Callable[[int], object]) -> float:
        given.masks = candidates[0]
        fn(0)  # warm-up
        t0 = time.perf_counter()
        for i in range(1, len(imgs)):
            given.masks = candidates[i]
            fn(i)
        return (time.perf_counter() - t0) / (len(imgs) - 1)

    t = {"pixel": per_frame(lambda i: pixel.detect(imgs[i], maps[i], dq))}
    for name, det in detectors.items():
        t[name] = per_frame(lambda i, d=det: d.detect(imgs[i], maps[i], dq))
    mask_det = detectors["SAM+DINO"]
    t["clip"] = per_frame(lambda i: mask_det.detect(imgs[i], clip.describe(imgs[i]), cq))
    sam, dn = stages["sam"], stages["dino"]
    rows = [Row("DINO-SOLO", size, 1.0 / (dn + t["pixel"]),
                f"DINO {dn:.2f} s + pixel detector {t['pixel'] * 1e3:.0f} ms")]
    for name in detectors:
        rows.append(Row(name, size, 1.0 / (sam + dn + t[name]),
                        f"SAM {sam:.1f} s + DINO {dn:.2f} s + {n_masks} masks classified in "
                        f"{t[name] * 1e3:.0f} ms"))
    rows.append(Row("SAM+CLIP", size, 1.0 / (sam + t["clip"]),
                    f"SAM {sam:.1f} s + {n_masks} CLIP crops and classification "
                    f"{t['clip']:.2f} s, text queries"))
    return rows


def report(rows: list[Row], device: str) -> None:
    print(f"\n== {device} ==")
    print(f"{'row':26s} {'size':>8s} {'fps':>8s} {'paper fps':>10s}  notes")
    for r in rows:
        paper = PAPER.get(r.name, (None, None))[0 if r.size == SIZES[0] else 1]
        p = f"{paper:.2f}" if paper is not None else "-"
        print(f"{r.name:26s} {r.size[1]}x{r.size[0]:<4d} {r.fps:8.3f} {p:>10s}  {r.note}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--iters", type=int, default=1, help="timed frames per row (default 1)")
    parser.add_argument("--checkpoints", type=Path, default=None,
                        help="folder to keep the random checkpoints in (default: a temp dir)")
    parser.add_argument("--device", action="append", default=None,
                        help="cpu and/or cuda (default: cpu, plus cuda when available)")
    parser.add_argument("--size", choices=["320x240", "640x480"], action="append", default=None)
    parser.add_argument("--native", action="store_true",
                        help="also DINO at the frame's own size (640x480: ~19k tokens, slow)")
    parser.add_argument("--dinov2", action="store_true", help="also DINOv2-S/14")
    parser.add_argument("--no-detectors", action="store_true")
    parser.add_argument("--masks", type=int, default=32,
                        help="candidate masks per frame for the detector rows (default 32)")
    args = parser.parse_args()
    import torch

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    devices = args.device or (["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
    sizes = [s for s in SIZES if args.size is None or f"{s[1]}x{s[0]}" in args.size]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads, "
          f"{platform.processor() or platform.machine()}"
          + (f", {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ""))
    kinds = ["dino", "clip", "sam"] + (["dinov2"] if args.dinov2 else [])
    with tempfile.TemporaryDirectory() as tmp:
        root = args.checkpoints or Path(tmp)
        ck = write_checkpoints(root, kinds)
        for device in devices:
            rows: list[Row] = []
            for size in sizes:
                part, stages = bench_models(ck, device, size, args.iters, args.native,
                                            args.dinov2)
                if not args.no_detectors:
                    part += bench_detectors(ck, device, size, args.iters, stages, args.masks)
                print(f"  {device} {size[1]}x{size[0]} done", flush=True)
                rows += part
            report(rows, device)
    print("\npaper: NVIDIA RTX 2070 laptop GPU (Tables I, II and the comparison section);"
          " '16-bit' here is float16 on CUDA, bfloat16 on the CPU")


if __name__ == "__main__":
    main()
