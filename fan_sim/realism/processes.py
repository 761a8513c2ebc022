"""Small pieces the realism models share: a mean-reverting random walk and the
quaternion of a small rotation."""

from __future__ import annotations

import math

import numpy as np

from fan_core.types import FloatArray


class OrnsteinUhlenbeck:
    """A mean-reverting random walk around 0 with stationary standard deviation `std`
    and correlation time `tau_s`, sampled exactly every `dt_s` (x' = a x + b n with
    a = exp(-dt / tau), b = std sqrt(1 - a^2)); starts in its stationary distribution."""

    def __init__(self, std: float, tau_s: float, dt_s: float, rng: np.random.Generator,
                 size: int = 1) -> None:
        self.a = math.exp(-dt_s / tau_s)
        self.b = std * math.sqrt(1.0 - self.a ** 2)
        self._rng = rng
        self.value = std * rng.standard_normal(size)

    def step(self, normal: FloatArray | None = None) -> FloatArray:
        """The next sample; `normal`: the standard normal draws to use (one per value)."""
        if normal is None:
            normal = self._rng.standard_normal(len(self.value))
        self.value = self.a * self.value + self.b * normal
        return self.value


def rotation_vector_quat(angles: FloatArray) -> FloatArray:
    """Quaternion (w, x, y, z) of the rotation vector `angles` (rad)."""
    theta = float(np.linalg.norm(angles))
    if theta < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = angles / theta
    return np.concatenate([[math.cos(theta / 2)], math.sin(theta / 2) * axis])
