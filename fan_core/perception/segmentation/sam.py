"""SAM (Segment Anything) as the paper's Seg: automatic masks and prompted masks.

Automatic masks follow SAM's automatic mask generator with the paper's setting
points_per_side = 16: a 16 x 16 grid of single-point prompts over the frame, three
candidate masks per point, kept when the predicted IoU >= 0.88 and the stability
score (IoU of the mask thresholded at logit +1 and -1) >= 0.95, then box NMS at 0.7.
A click gives the most confident of the three masks of that point; a box gives the
single box-prompted mask.

The image encoder runs once per call (1024-pixel longest side for SAM ViT-B); the
prompts are decoded in batches. Preprocessing follows SamProcessor (resize of the
longest side, ImageNet normalisation, zero padding to a square) but is done here in
torch, since transformers' default SAM image processor needs torchvision, which does
not install beside the pinned torch.

Weights come from a local transformers SamModel checkpoint (facebook/sam-vit-base),
see fan_core.perception.checkpoints and docs/backends.md.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from fan_core.perception.checkpoints import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    Accelerate,
    BackendError,
    DTypeName,
    Runtime,
    accelerate,
    channel_tensor,
    check_rgb,
    open_checkpoint,
)
from fan_core.perception.segmentation.base import Segmenter
from fan_core.types import BoolArray, FloatArray, ImageU8

DEFAULT_REPO = "facebook/sam-vit-base"


class SamSegmenter(Segmenter):
    """Segment Anything from a local checkpoint.

    points_per_side: grid of point prompts for automatic masks (the paper: 16).
    points_per_batch: point prompts decoded per forward pass of the mask decoder (default
      64 on CUDA as in SAM, 16 on the CPU, where larger batches thrash memory: SAM's
      decoder holds a copy of the image embedding per point).
    pred_iou_thresh, stability_score_thresh, stability_score_offset, box_nms_thresh:
      SAM's automatic mask generator filters, with its defaults.
    min_mask_area: masks with fewer pixels are dropped.
    """

    name = "sam"

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        *,
        points_per_side: int = 16,
        points_per_batch: int | None = None,
        pred_iou_thresh: float = 0.88,
        stability_score_thresh: float = 0.95,
        stability_score_offset: float = 1.0,
        box_nms_thresh: float = 0.7,
        min_mask_area: int = 1,
        device: str = "cpu",
        dtype: DTypeName = "float32",
        accelerate: Accelerate = "none",
        cache_dir: Path | None = None,
    ) -> None:
        self.runtime = Runtime(device=device, dtype=dtype, accelerate=accelerate)
        if points_per_batch is None:
            points_per_batch = 64 if self.runtime.torch_device().type == "cuda" else 16
        if points_per_side < 1 or points_per_batch < 1:
            raise BackendError(
                f"SAM points_per_side ({points_per_side}) and points_per_batch "
                f"({points_per_batch}) must be >= 1"
            )
        loaded = open_checkpoint(checkpoint, what="SAM", default_repo=DEFAULT_REPO,
                                 model_types=("sam",), model_class="SamModel",
                                 runtime=self.runtime, cache_dir=cache_dir)
        self.checkpoint = loaded.path
        self._model = loaded.model
        self.points_per_side = points_per_side
        self.points_per_batch = points_per_batch
        self.pred_iou_thresh = pred_iou_thresh
        self.stability_score_thresh = stability_score_thresh
        self.stability_score_offset = stability_score_offset
        self.box_nms_thresh = box_nms_thresh
        self.min_mask_area = min_mask_area
        pre = loaded.preprocessor
        side = int(self._model.config.vision_config.image_size)
        self.longest_edge = int(pre.get("size", {}).get("longest_edge", side))
        pad = pre.get("pad_size", {"height": side, "width": side})
        self.pad_size = (int(pad["height"]), int(pad["width"]))
        mean, std = loaded.normalization(IMAGENET_MEAN, IMAGENET_STD)
        self._mean, self._std = channel_tensor(mean), channel_tensor(std)
        self._encoder = _ImageEncoder(self._model)
        self._compiled: Any = None
        # The last frame's embeddings and automatic masks: SAM+CLIP asks for the masks of
        # a frame twice (CLIP's crops, then the detector) and a click query re-prompts the
        # same frame; recomputing would double SAM's seconds per frame.
        self._memo_key: bytes | None = None
        self._memo_embeddings: torch.Tensor | None = None
        self._memo_masks: BoolArray | None = None

    # -- the Segmenter interface ---------------------------------------------------------

    def segment(self, image: ImageU8) -> BoolArray:
        """Automatic masks (N, H, W), most confident first."""
        check_rgb(image, "SAM")
        h, w = image.shape[:2]
        embeddings, resized = self._embed(image)
        if self._memo_masks is not None:
            return self._memo_masks.copy()
        points = self.point_grid(h, w) * self._scale(h, w)
        masks, scores = [], []
        for start in range(0, len(points), self.points_per_batch):
            m, s = self._automatic_batch(embeddings, points[start : start + self.points_per_batch],
                                         resized, (h, w))
            masks.append(m)
            scores.append(s)
        all_masks = np.concatenate(masks) if masks else np.zeros((0, h, w), dtype=bool)
        all_scores = np.concatenate(scores) if scores else np.zeros(0)
        keep = box_nms(masks_to_boxes(all_masks), all_scores, self.box_nms_thresh)
        self._memo_masks = all_masks[keep]
        return self._memo_masks.copy()

    def segment_prompt(
        self, image: ImageU8, point: tuple[float, float] | None = None,
        box: FloatArray | None = None,
    ) -> BoolArray:
        """One (H, W) mask for a click (u, v), a box (x0, y0, x1, y1), or both."""
        check_rgb(image, "SAM")
        if point is None and box is None:
            raise ValueError("SAM segment_prompt needs a point (u, v) or a box (x0, y0, x1, y1)")
        h, w = image.shape[:2]
        embeddings, resized = self._embed(image)
        dev, dt = self.runtime.torch_device(), self.runtime.torch_dtype()
        scale = self._scale(h, w)
        kwargs: dict[str, torch.Tensor] = {}
        if point is not None:
            pt = np.asarray(point, dtype=np.float32).reshape(1, 1, 1, 2) * scale
            kwargs["input_points"] = torch.from_numpy(pt).to(dev, dt)
            kwargs["input_labels"] = torch.ones((1, 1, 1), dtype=torch.long, device=dev)
        if box is not None:
            bx = np.asarray(box, dtype=np.float32).reshape(1, 1, 4) * np.tile(scale, 2)
            if not (bx[..., 2] > bx[..., 0]).all() or not (bx[..., 3] > bx[..., 1]).all():
                raise ValueError(
                    f"SAM box {list(box)} must be (x0, y0, x1, y1) with x1 > x0 and y1 > y0"
                )
            kwargs["input_boxes"] = torch.from_numpy(bx).to(dev, dt)
        multimask = box is None  # a lone click is ambiguous: take the best of three
        with torch.inference_mode():
            out = self._model(image_embeddings=embeddings, multimask_output=multimask, **kwargs)
        logits, iou = out.pred_masks[0, 0], out.iou_scores[0, 0]  # (k, h', w'), (k,)
        best = int(torch.argmax(iou.float()))
        full = self._upscale(logits[best : best + 1], resized, (h, w))
        return (full[0] > 0).cpu().numpy()

    # -- pieces ----------------------------------------------------------------------------

    def point_grid(self, height: int, width: int) -> FloatArray:
        """(n*n, 2) (u, v) pixel prompts at the centres of an n x n grid over the frame."""
        n = self.points_per_side
        offsets = (np.arange(n) + 0.5) / n
        uu, vv = np.meshgrid(offsets * width, offsets * height)
        return np.stack([uu.ravel(), vv.ravel()], axis=1)

    def resized_size(self, height: int, width: int) -> tuple[int, int]:
        """Frame size after SamProcessor's resize of the longest side to `longest_edge`."""
        scale = self.longest_edge / max(height, width)
        return int(height * scale + 0.5), int(width * scale + 0.5)

    def preprocess(self, image: ImageU8) -> torch.Tensor:
        """(1, 3, pad_h, pad_w) normalised, resized, zero-padded pixel values."""
        h, w = image.shape[:2]
        rh, rw = self.resized_size(h, w)
        dev = self.runtime.torch_device()
        x = torch.from_numpy(np.ascontiguousarray(image)).to(dev).permute(2, 0, 1)[None].float()
        if (rh, rw) != (h, w):
            x = F.interpolate(x, size=(rh, rw), mode="bilinear", align_corners=False,
                              antialias=rh < h)
        x = (x / 255.0 - self._mean.to(dev)) / self._std.to(dev)
        ph, pw = self.pad_size
        x = F.pad(x, (0, pw - rw, 0, ph - rh))
        return x.to(self.runtime.torch_dtype())

    def _scale(self, h: int, w: int) -> FloatArray:
        rh, rw = self.resized_size(h, w)
        return np.array([rw / w, rh / h], dtype=np.float32)

    def _embed(self, image: ImageU8) -> tuple[torch.Tensor, tuple[int, int]]:
        """Image embeddings of `image`, reused when it is the previous call's frame."""
        resized = self.resized_size(*image.shape[:2])
        key = _fingerprint(image)
        if key == self._memo_key and self._memo_embeddings is not None:
            return self._memo_embeddings, resized
        pixels = self.preprocess(image)
        if self._compiled is None:
            self._compiled = accelerate(self._encoder, pixels, self.runtime.accelerate)
        with torch.inference_mode():
            emb = self._compiled(pixels)
        self._memo_key, self._memo_embeddings, self._memo_masks = key, emb, None
        return emb, resized

    def _automatic_batch(
        self, embeddings: torch.Tensor, points: FloatArray, resized: tuple[int, int],
        size: tuple[int, int],
    ) -> tuple[BoolArray, FloatArray]:
        dev, dt = self.runtime.torch_device(), self.runtime.torch_dtype()
        pts = torch.from_numpy(points.astype(np.float32)).to(dev, dt).view(1, -1, 1, 2)
        labels = torch.ones(pts.shape[:3], dtype=torch.long, device=dev)
        with torch.inference_mode():
            out = self._model(image_embeddings=embeddings, input_points=pts, input_labels=labels,
                              multimask_output=True)
            logits = out.pred_masks[0].flatten(0, 1)  # (P*3, h', w')
            iou = out.iou_scores[0].flatten().float()
            keep = iou >= self.pred_iou_thresh
            if not bool(keep.any()):
                return np.zeros((0, *size), dtype=bool), np.zeros(0)
            full = self._upscale(logits[keep], resized, size).float()
            stability = stability_score(full, self.stability_score_offset)
            stable = stability >= self.stability_score_thresh
            masks = full[stable] > 0
            scores = iou[keep][stable]
            area_ok = masks.flatten(1).sum(dim=1) >= self.min_mask_area
        return masks[area_ok].cpu().numpy(), scores[area_ok].cpu().numpy().astype(float)

    def _upscale(
        self, logits: torch.Tensor, resized: tuple[int, int], size: tuple[int, int]
    ) -> torch.Tensor:
        """Low-res logits over the padded square -> logits at the frame size.

        SamProcessor upsamples to the padded size, crops the resized frame and resizes to
        the frame; cropping the low-res logits first gives the same frame at a fraction
        of the memory (a batch of 192 masks at 1024 x 1024 would need 800 MB).
        """
        lh, lw = logits.shape[-2:]
        ph, pw = self.pad_size
        crop_h = max(1, int(np.ceil(resized[0] * lh / ph)))
        crop_w = max(1, int(np.ceil(resized[1] * lw / pw)))
        low = logits[:, :crop_h, :crop_w].float()[:, None]
        return F.interpolate(low, size=size, mode="bilinear", align_corners=False)[:, 0]


class _ImageEncoder(nn.Module):
    """pixel_values -> SAM image embeddings (the part worth tracing)."""

    model: Any

    def __init__(self, model: Any) -> None:
        super().__init__()
        self.model = model

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        return self.model.get_image_embeddings(pixel_values)


def _fingerprint(image: ImageU8) -> bytes:
    """Identity of a frame's content (about 1 ms for 640 x 480)."""
    digest = hashlib.blake2b(np.ascontiguousarray(image).tobytes(), digest_size=16)
    return repr(image.shape).encode() + digest.digest()


def stability_score(logits: torch.Tensor, offset: float, threshold: float = 0.0) -> torch.Tensor:
    """SAM's stability: |logits > t + offset| / |logits > t - offset| per mask (N,)."""
    inter = (logits > threshold + offset).flatten(1).sum(dim=1).float()
    union = (logits > threshold - offset).flatten(1).sum(dim=1).float()
    return torch.where(union > 0, inter / union.clamp(min=1), torch.zeros_like(union))


def masks_to_boxes(masks: BoolArray) -> FloatArray:
    """(N, H, W) masks -> (N, 4) xyxy pixel-edge boxes (zeros for empty masks)."""
    n = len(masks)
    boxes = np.zeros((n, 4))
    if n == 0:
        return boxes
    rows, cols = np.asarray(masks.any(axis=2)), np.asarray(masks.any(axis=1))
    for i in range(n):
        ys, xs = np.flatnonzero(rows[i]), np.flatnonzero(cols[i])
        if len(xs):
            boxes[i] = (xs[0], ys[0], xs[-1] + 1, ys[-1] + 1)
    return boxes


def box_nms(boxes: FloatArray, scores: FloatArray, iou_thresh: float) -> np.ndarray:
    """Greedy non-maximum suppression; indices of kept boxes, best score first."""
    order = np.argsort(-np.asarray(scores), kind="stable")
    boxes = np.asarray(boxes, dtype=float)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    keep: list[int] = []
    while len(order):
        i, rest = order[0], order[1:]
        keep.append(int(i))
        x0 = np.maximum(boxes[i, 0], boxes[rest, 0])
        y0 = np.maximum(boxes[i, 1], boxes[rest, 1])
        x1 = np.minimum(boxes[i, 2], boxes[rest, 2])
        y1 = np.minimum(boxes[i, 3], boxes[rest, 3])
        inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
        union = area[i] + area[rest] - inter
        iou = np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)
        order = rest[iou <= iou_thresh]
    return np.array(keep, dtype=np.int64)
