"""Automatic re-detection from descriptors stored along the track (paper, "Re-detecting a
lost object"): every tau-th tracked frame i, the mean descriptor of the tracked mask
v_i is stored; once the target is lost, the query is the mean of the stored set
V = {v_0, v_tau, v_2tau, ...}, matched against the whole frame.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from fan_core.perception.descriptors.base import DescriptorMap, F32Array, normalize
from fan_core.types import BoolArray


class DescriptorMemory:
    """The last `size` descriptors of the tracked object, one stored every `tau` frames."""

    def __init__(self, tau: int = 5, size: int = 50) -> None:
        if tau < 1:
            raise ValueError(f"DescriptorMemory: tau must be >= 1, got {tau}")
        if size < 1:
            raise ValueError(f"DescriptorMemory: size must be >= 1, got {size}")
        self.tau = tau
        self.size = size
        self._stored: deque[F32Array] = deque(maxlen=size)
        self._frames = 0

    def __len__(self) -> int:
        return len(self._stored)

    def observe(self, dmap: DescriptorMap, mask: BoolArray) -> bool:
        """Count one tracked frame; on frames 0, tau, 2 tau, ... store the mask's mean
        descriptor. Returns whether it stored."""
        store = self._frames % self.tau == 0 and bool(mask.any())
        self._frames += 1
        if store:
            self._stored.append(dmap.pool(mask))
        return store

    def add(self, vector: F32Array) -> None:
        """Store a descriptor now (e.g. the query or a human-given example)."""
        self._stored.append(normalize(np.asarray(vector, dtype=np.float32)))

    def query(self) -> F32Array:
        """The re-detection query: the normalised mean of the stored descriptors."""
        if not self._stored:
            raise ValueError(
                "DescriptorMemory.query: nothing stored yet; observe() a tracked mask first")
        return normalize(np.mean(np.stack(self._stored), axis=0))

    def clear(self) -> None:
        self._stored.clear()
        self._frames = 0
