"""The camera's link to perception: when each frame arrives, which are lost, and which
one perception takes, as the latest-frame reader on the drone would give it.

Camera frame k is taken at k x period and arrives `transport_s` later, unless the link
loses it. Losses come from a Gilbert-Elliott channel: a two-state Markov chain, Good and
Bad, that loses a frame with probability k in Good and h in Bad and moves Good -> Bad
with probability p and Bad -> Good with probability r per frame. With k = 0 and h = 1
(Gilbert's model, what `from_rate` builds) the long-run loss rate is p / (p + r) and a
run of lost frames lasts 1 / r frames on average.
"""

from __future__ import annotations

import math

import numpy as np

from fan_sim.realism.timeline import TIME_EPS


class GilbertElliott:
    def __init__(self, p: float, r: float, rng: np.random.Generator, k: float = 0.0,
                 h: float = 1.0) -> None:
        for name, value in (("p", p), ("r", r), ("k", k), ("h", h)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"GilbertElliott: {name} is a probability in [0, 1], got "
                                 f"{value}")
        if p + r <= 0.0:
            raise ValueError("GilbertElliott: p + r must be > 0 (the chain must move)")
        self.p, self.r, self.k, self.h = p, r, k, h
        self._rng = rng
        # Start in the long-run state distribution, so the rate holds from the first frame.
        self.bad = bool(rng.random() < p / (p + r))
        self._uniforms = np.empty(0)  # drawn in blocks: one call per frame costs more
        self._next = 0

    @classmethod
    def from_rate(cls, rate: float, mean_burst: float, rng: np.random.Generator
                  ) -> GilbertElliott:
        """Gilbert's model with long-run loss `rate` (< 1) and mean run length `mean_burst`
        (>= 1 frames: 1 = never two in a row, 1 / (1 - rate) = independent losses)."""
        if not 0.0 <= rate < 1.0:
            raise ValueError(f"drop rate must be in [0, 1), got {rate}")
        if mean_burst < 1.0:
            raise ValueError(f"mean burst length must be >= 1 frame, got {mean_burst}")
        r = 1.0 / mean_burst
        return cls(p=rate * r / (1.0 - rate), r=r, rng=rng)

    @property
    def loss_rate(self) -> float:
        """Long-run fraction of frames lost."""
        return (self.p * self.h + self.r * self.k) / (self.p + self.r)

    def lost(self) -> bool:
        """One frame through the channel: lost or not; then the state moves on."""
        if self._next + 2 > len(self._uniforms):
            self._uniforms, self._next = self._rng.random(2048), 0
        u_loss, u_move = self._uniforms[self._next], self._uniforms[self._next + 1]
        self._next += 2
        lost = bool(u_loss < (self.h if self.bad else self.k))
        self.bad = bool(u_move >= self.r) if self.bad else bool(u_move < self.p)
        return lost


class FrameArrivals:
    """When each camera frame arrives and which perception gets (`choose`)."""

    def __init__(self, period_s: float, transport_s: float = 0.0,
                 channel: GilbertElliott | None = None) -> None:
        self.period_s = period_s
        self.transport_s = transport_s
        self.channel = channel
        self._lost: dict[int, bool] = {}
        self._drawn_to: int | None = None  # the newest frame the channel has seen

    def capture_time(self, k: int) -> float:
        return k * self.period_s

    def arrival(self, k: int) -> float:
        return k * self.period_s + self.transport_s

    def first_tick(self, t: float) -> int:
        """The first camera frame taken at or after `t`."""
        return math.ceil(t / self.period_s - 1e-9)

    def last_tick_before(self, t: float) -> int:
        """The last camera frame taken before `t`."""
        return math.ceil(t / self.period_s - 1e-9) - 1

    def lost(self, k: int) -> bool:
        """Whether the link loses frame k (frames go through the channel in order)."""
        if self.channel is None:
            return False
        if self._drawn_to is None:
            self._drawn_to = k - 1
        while self._drawn_to < k:
            self._drawn_to += 1
            self._lost[self._drawn_to] = self.channel.lost()
        return self._lost.get(k, False)

    def choose(self, after: int, free_at: float) -> tuple[int, float, list[int]]:
        """The frame perception takes when it is free at `free_at`, having taken frame
        `after` last: as the latest-frame reader, the newest frame that has arrived by
        then, or else the first to arrive later. Returns (frame, when perception starts
        on it, the arrived frames it replaced in the buffer of one)."""
        newest: int | None = None
        replaced: list[int] = []
        k = after + 1
        while True:
            if not self.lost(k):
                if self.arrival(k) > free_at + TIME_EPS:
                    break
                if newest is not None:
                    replaced.append(newest)
                newest = k
            k += 1
        self._forget(after)
        if newest is not None:
            return newest, free_at, replaced
        return k, self.arrival(k), replaced

    def lost_between(self, a: int, b: int) -> int:
        """Frames the link lost strictly between frames a and b."""
        return sum(self.lost(k) for k in range(a + 1, b))

    def _forget(self, upto: int) -> None:
        for k in [k for k in self._lost if k <= upto]:
            del self._lost[k]
