"""The paper's two alternative mask classifiers (its comparison section, Tables III-IV).

Both label the segmenter's candidate masks like MaskDetector (SAM+DINO), but replace
the mean-pooled descriptor of a mask:

- Majority voting: every pixel of the mask is assigned its most similar query, and the
  mask takes the label chosen most often. Pixels are counted through the descriptor
  grid: each cell votes with the fraction of it the mask covers.
- K-means: the mask's descriptors are clustered into K representatives; each is
  matched to its most similar query, and the mask takes the label most representatives
  agree on (ties: the label whose representatives cover more of the mask).

Scores are cosines, so `alpha` keeps the meaning it has in the other detectors:
majority voting scores a mask by the mean cosine of its pixels with the winning query,
K-means by the (weighted) mean cosine of the representatives that voted for it. Masks
scoring below alpha stay unlabelled and are dropped.
"""

from __future__ import annotations

from abc import abstractmethod

import numpy as np
import numpy.typing as npt

from fan_core.perception.descriptors.base import DescriptorMap, F32Array, normalize
from fan_core.perception.detection.base import (
    Detector,
    check_inputs,
    grid_coverage,
    similarity,
)
from fan_core.perception.query import QuerySet
from fan_core.perception.segmentation.base import Segmenter
from fan_core.types import BoolArray, Detections, ImageU8

IntArray = npt.NDArray[np.int64]


class _VotingDetector(Detector):
    """Shared candidate handling: segment, size filter, per-mask labelling, keep, sort."""

    def __init__(self, segmenter: Segmenter, alpha: float = 0.6, min_area_px: int = 20,
                 all_labels: bool = False) -> None:
        who = type(self).__name__
        if not -1.0 <= alpha <= 1.0:
            raise ValueError(f"{who}: alpha is a cosine in [-1, 1], got {alpha}")
        if min_area_px < 1:
            raise ValueError(f"{who}: min_area_px must be >= 1, got {min_area_px}")
        self.segmenter = segmenter
        self.alpha = alpha
        self.min_area_px = min_area_px
        self.all_labels = all_labels

    def detect(self, image: ImageU8, dmap: DescriptorMap, queries: QuerySet) -> Detections:
        check_inputs(image, dmap, queries, f"{type(self).__name__}.detect")
        masks = np.asarray(self.segmenter.segment(image), dtype=bool)
        return self.classify(masks, dmap, queries)

    def classify(self, masks: BoolArray, dmap: DescriptorMap, queries: QuerySet) -> Detections:
        """Label candidate masks (N, H, W); keeps those labelled (the target by default)."""
        big_h, big_w = dmap.image_size
        if len(masks) == 0:
            return Detections.empty(big_h, big_w, queries.labels)
        if masks.shape[1:] != (big_h, big_w):
            raise ValueError(
                f"{type(self).__name__}: the segmenter returned masks of {masks.shape[1:]} for "
                f"an image of {(big_h, big_w)}; masks must have the frame's size"
            )
        masks = masks[masks.reshape(len(masks), -1).sum(axis=1) >= self.min_area_px]
        if len(masks) == 0:
            return Detections.empty(big_h, big_w, queries.labels)
        cover = grid_coverage(dmap, masks)  # (cells, N)
        sims = similarity(dmap, queries.vectors)  # (cells, m)
        labels = np.full(len(masks), -1, dtype=np.int64)
        scores = np.zeros(len(masks))
        shares = np.zeros(len(masks))
        for j in range(len(masks)):
            cells, weights = mask_cells(cover[:, j])
            label, score, share = self.vote(dmap.features.reshape(-1, dmap.dim)[cells],
                                            sims[cells], weights, queries)
            if score >= self.alpha:
                labels[j], scores[j], shares[j] = label, score, share
        keep = labels >= 0 if self.all_labels else labels == queries.target_index
        order = np.flatnonzero(keep)[np.argsort(-scores[keep], kind="stable")]
        det = Detections.from_masks(masks[order], scores[order], labels[order], queries.labels)
        det.extras["vote_share"] = shares[order]
        return det

    @abstractmethod
    def vote(self, feats: F32Array, sims: F32Array, weights: F32Array, queries: QuerySet
             ) -> tuple[int, float, float]:
        """(label, score, share of the vote) for one mask's cells: their descriptors,
        their cosines with every query and the fraction of each cell the mask covers."""


def mask_cells(cover: F32Array) -> tuple[IntArray, F32Array]:
    """Grid cells a mask touches and the fraction of each it covers (its pixel votes)."""
    cells = np.flatnonzero(cover > 0)
    if len(cells) == 0:  # a mask too small for the area resampling: its best cell
        cells = np.array([int(np.argmax(cover))])
        return cells, np.ones(1, dtype=np.float32)
    return cells, cover[cells].astype(np.float32)


class MajorityVotingDetector(_VotingDetector):
    """Each pixel votes for its most similar query; the mask takes the most voted label.

    score: the mask's mean (pixel-weighted) cosine with the winning query.
    extras["vote_share"]: the fraction of the mask's pixels that voted for it.
    """

    name = "majority"

    def vote(self, feats: F32Array, sims: F32Array, weights: F32Array, queries: QuerySet
             ) -> tuple[int, float, float]:
        m = len(queries.labels)
        ballots = np.bincount(np.argmax(sims, axis=1), weights=weights, minlength=m)
        label = int(np.argmax(ballots))  # ties: the first query, deterministic
        total = float(weights.sum())
        score = float(weights @ sims[:, label]) / total
        return label, score, float(ballots[label]) / total


class KMeansDetector(_VotingDetector):
    """K representatives per mask (weighted K-means on its descriptors) vote on the label.

    k: representatives per mask (the paper: K > 1; fewer when the mask has fewer cells).
    score: the weighted mean cosine of the winning label's representatives with it.
    extras["vote_share"]: the fraction of the representatives that voted for it.
    """

    name = "kmeans"

    def __init__(self, segmenter: Segmenter, alpha: float = 0.6, min_area_px: int = 20,
                 all_labels: bool = False, k: int = 3, iterations: int = 20, seed: int = 0
                 ) -> None:
        super().__init__(segmenter, alpha, min_area_px, all_labels)
        if k < 2:
            raise ValueError(f"KMeansDetector: k must be >= 2 (the paper's K > 1), got {k}")
        if iterations < 1:
            raise ValueError(f"KMeansDetector: iterations must be >= 1, got {iterations}")
        self.k = k
        self.iterations = iterations
        self.seed = seed

    def vote(self, feats: F32Array, sims: F32Array, weights: F32Array, queries: QuerySet
             ) -> tuple[int, float, float]:
        centres, sizes = kmeans(feats, weights, self.k, self.iterations, self.seed)
        rep_sims = normalize(centres) @ queries.vectors.T  # (K, m)
        rep_labels = np.argmax(rep_sims, axis=1)
        m = len(queries.labels)
        counts = np.bincount(rep_labels, minlength=m).astype(float)
        mass = np.bincount(rep_labels, weights=sizes, minlength=m)
        # most representatives first; among equal counts, the label covering more pixels
        label = int(np.lexsort((-mass, -counts))[0])
        voters = rep_labels == label
        score = float(sizes[voters] @ rep_sims[voters, label] / sizes[voters].sum())
        return label, score, float(voters.sum()) / len(rep_labels)


def kmeans(points: F32Array, weights: F32Array, k: int, iterations: int, seed: int
           ) -> tuple[F32Array, F32Array]:
    """Weighted K-means (k-means++ seeding from a fixed seed, Lloyd iterations).

    Returns the centres (k', d) and the weight each holds (k',), k' = min(k, distinct
    points); empty clusters are dropped.
    """
    points = np.asarray(points, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    distinct = len(np.unique(points.round(6), axis=0))
    k = max(1, min(k, distinct))
    rng = np.random.default_rng(seed)
    centres = _kmeans_pp(points, weights, k, rng)
    assign = np.zeros(len(points), dtype=np.int64)
    for it in range(iterations):
        d2 = (centres**2).sum(axis=1)[None, :] - 2.0 * points @ centres.T  # + |p|^2, constant
        new_assign = np.argmin(d2, axis=1)
        if it > 0 and np.array_equal(new_assign, assign):
            break
        assign = new_assign
        for c in range(k):
            members = assign == c
            if members.any():
                centres[c] = np.average(points[members], axis=0, weights=weights[members])
    sizes = np.bincount(assign, weights=weights, minlength=k)
    used = sizes > 0
    return centres[used].astype(np.float32), sizes[used].astype(np.float32)


def _kmeans_pp(points: np.ndarray, weights: np.ndarray, k: int, rng: np.random.Generator
               ) -> np.ndarray:
    """k-means++ seeding, with each point's chance also scaled by its weight."""
    first = int(rng.choice(len(points), p=weights / weights.sum()))
    centres = [points[first]]
    d2 = ((points - centres[0]) ** 2).sum(axis=1)
    for _ in range(1, k):
        p = d2 * weights
        if p.sum() <= 0:
            break
        idx = int(rng.choice(len(points), p=p / p.sum()))
        centres.append(points[idx])
        d2 = np.minimum(d2, ((points - points[idx]) ** 2).sum(axis=1))
    return np.array(centres)
