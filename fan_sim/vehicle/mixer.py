"""Control allocation for a quadrotor: body torques + collective thrust -> rotor thrusts.

Built from the rotor geometry the way PX4's control allocator builds its effectiveness
matrix (rotor positions, thrust axis, KM), then inverted; PX4 uses the pseudo-inverse,
which for four rotors is the inverse. Saturation is handled like PX4 without airmode:
roll/pitch first (shifting the collective thrust to make room, scaling the torques
only when they alone exceed the motors' range), then as much yaw as still fits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fan_sim.vehicle.params import QuadParams


@dataclass(frozen=True)
class Mixer:
    """Rows of the allocation matrix as tuples of floats, for scalar-speed evaluation."""

    roll: tuple[float, float, float, float]  # motor thrust per N*m of roll torque
    pitch: tuple[float, float, float, float]
    yaw: tuple[float, float, float, float]
    thrust: tuple[float, float, float, float]  # per N of collective thrust
    max_thrust: float  # per motor, N

    @classmethod
    def from_params(cls, params: QuadParams) -> Mixer:
        effectiveness = np.array(
            [
                [y for _, y in params.rotor_xy],  # roll torque (FLU x) per N of rotor thrust
                [-x for x, _ in params.rotor_xy],  # pitch torque (FLU y)
                list(params.rotor_km),  # yaw torque about up
                [1.0] * 4,  # collective thrust
            ]
        )
        inverse = np.linalg.inv(effectiveness)
        cols = [tuple(float(v) for v in inverse[:, j]) for j in range(4)]
        return cls(cols[0], cols[1], cols[2], cols[3], params.max_thrust_n)  # type: ignore[arg-type]

    def mix(self, tau_x: float, tau_y: float, tau_z: float, thrust: float
            ) -> tuple[float, float, float, float]:
        """Motor commands in [0, 1] for the wanted torques (N*m, FLU) and thrust (N).

        Unrolled over the four motors: this runs at the control rate in pure Python.
        """
        fmax = self.max_thrust
        r, p, y, t = self.roll, self.pitch, self.yaw, self.thrust
        a0 = r[0] * tau_x + p[0] * tau_y
        a1 = r[1] * tau_x + p[1] * tau_y
        a2 = r[2] * tau_x + p[2] * tau_y
        a3 = r[3] * tau_x + p[3] * tau_y
        lo, hi = min(a0, a1, a2, a3), max(a0, a1, a2, a3)
        if hi - lo > fmax:  # roll/pitch alone exceed the range: scale them down
            k = fmax / (hi - lo)
            a0, a1, a2, a3 = a0 * k, a1 * k, a2 * k, a3 * k
        a0 += t[0] * thrust
        a1 += t[1] * thrust
        a2 += t[2] * thrust
        a3 += t[3] * thrust
        # Shift the collective so every rotor is in range (uniform: t[i] are all 1/4).
        lo, hi = min(a0, a1, a2, a3), max(a0, a1, a2, a3)
        shift = -lo if lo < 0.0 else (fmax - hi if hi > fmax else 0.0)
        base = (a0 + shift, a1 + shift, a2 + shift, a3 + shift)
        # Add as much yaw as fits in the room left on every motor.
        scale = 1.0
        for i in range(4):
            dy = y[i] * tau_z
            b = base[i]
            if dy > 0.0 and b + dy > fmax:
                scale = min(scale, (fmax - b) / dy)
            elif dy < 0.0 and b + dy < 0.0:
                scale = min(scale, -b / dy)
        sz = (scale if scale > 0.0 else 0.0) * tau_z
        inv = 1.0 / fmax
        u0 = (base[0] + y[0] * sz) * inv
        u1 = (base[1] + y[1] * sz) * inv
        u2 = (base[2] + y[2] * sz) * inv
        u3 = (base[3] + y[3] * sz) * inv
        return (_unit(u0), _unit(u1), _unit(u2), _unit(u3))


def _unit(v: float) -> float:
    return 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)
