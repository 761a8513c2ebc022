"""PX4-style cascaded multicopter controller: velocity -> attitude -> body rates -> motors.

- Velocity (world ENU): PI on the velocity error -> acceleration setpoint, tilt-limited,
  -> thrust vector F = m (a + g e_z) (PX4's MulticopterPositionControl, MPC_*_VEL_*).
- Attitude: the body z axis is steered onto F's direction (reduced attitude, PX4
  prioritises tilt over heading the same way) and yaw separately -> rate setpoints
  (MC_ROLL_P / MC_PITCH_P / MC_YAW_P).
- Rates (body FLU): PI on the rate error scaled by the inertia -> torques
  (MC_*RATE_P / _I), plus gyroscopic compensation.
- Mixer: torques + collective thrust -> motor commands (fan_sim.vehicle.mixer).

Everything is scalar Python on floats: the controller runs at 250 Hz inside a
simulation that must run many times faster than real time, and small numpy calls
cost more than this arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fan_sim.vehicle.mixer import Mixer
from fan_sim.vehicle.params import QuadParams


@dataclass(frozen=True)
class ControllerGains:
    vel_p_xy: float = 2.5  # 1/s
    vel_i_xy: float = 0.6  # 1/s^2
    vel_p_z: float = 4.0
    vel_i_z: float = 2.0
    vel_i_limit: float = 3.0  # m/s^2 of integral action
    vel_i_band: float = 0.5  # m/s: integrate the velocity error only when it is smaller
    att_p_rp: float = 7.0  # 1/s
    att_p_yaw: float = 2.8
    rate_p_rp: float = 22.0  # 1/s (rate error -> angular acceleration)
    rate_i_rp: float = 6.0
    rate_p_yaw: float = 9.0
    rate_i_yaw: float = 2.0
    rate_i_limit: float = 3.0  # rad/s^2 of integral action
    max_rate_rp: float = 3.8  # rad/s (PX4 MC_ROLLRATE_MAX 220 deg/s)
    max_rate_yaw: float = 1.6  # rad/s
    max_tilt_rad: float = math.radians(35.0)
    max_accel_up: float = 6.0  # m/s^2 above hover
    max_accel_down: float = 4.0  # m/s^2 below hover


class CascadedController:
    """One instance per vehicle; `update` is called at the control rate."""

    def __init__(self, params: QuadParams, gains: ControllerGains | None = None) -> None:
        self.params = params
        self.gains = gains or ControllerGains()
        self.mixer = Mixer.from_params(params)
        self.reset()

    def reset(self) -> None:
        self._ivx = self._ivy = self._ivz = 0.0
        self._irx = self._iry = self._irz = 0.0

    def update(
        self,
        dt: float,
        quat: tuple[float, float, float, float],
        vel: tuple[float, float, float],
        omega: tuple[float, float, float],
        vel_sp: tuple[float, float, float],
        yaw_sp: float,
        yaw_rate_ff: float = 0.0,
    ) -> tuple[float, float, float, float]:
        """Motor commands in [0, 1] for a world velocity setpoint and a heading.

        quat: (w, x, y, z) body -> world; vel: world m/s; omega: body FLU rad/s.
        """
        g, p = self.gains, self.params
        grav = p.gravity
        # --- velocity loop -> acceleration setpoint (world) ---
        ex, ey, ez = vel_sp[0] - vel[0], vel_sp[1] - vel[1], vel_sp[2] - vel[2]
        lim = g.vel_i_limit
        # Integrate only near the setpoint: during a large step the P term does the work,
        # and an integral charged while accelerating would overshoot and decay slowly.
        if ex * ex + ey * ey < g.vel_i_band * g.vel_i_band:
            self._ivx = _clamp(self._ivx + g.vel_i_xy * ex * dt, lim)
            self._ivy = _clamp(self._ivy + g.vel_i_xy * ey * dt, lim)
        if abs(ez) < g.vel_i_band:
            self._ivz = _clamp(self._ivz + g.vel_i_z * ez * dt, lim)
        ax = g.vel_p_xy * ex + self._ivx
        ay = g.vel_p_xy * ey + self._ivy
        az = min(max(g.vel_p_z * ez + self._ivz, -g.max_accel_down), g.max_accel_up)
        # Tilt limit: horizontal acceleration at most (g + az) tan(max_tilt).
        fz = grav + az
        ah_max = fz * math.tan(g.max_tilt_rad)
        ah = math.hypot(ax, ay)
        if ah > ah_max:
            k = ah_max / ah
            ax, ay = ax * k, ay * k
        fx, fy = ax, ay  # thrust vector per unit mass
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        zdx, zdy, zdz = fx / fn, fy / fn, fz / fn
        # --- attitude ---
        qw, qx, qy, qz = quat
        # Rotation matrix body -> world (rows r0, r1, r2).
        r00 = 1 - 2 * (qy * qy + qz * qz)
        r01 = 2 * (qx * qy - qw * qz)
        r02 = 2 * (qx * qz + qw * qy)
        r10 = 2 * (qx * qy + qw * qz)
        r11 = 1 - 2 * (qx * qx + qz * qz)
        r12 = 2 * (qy * qz - qw * qx)
        r20 = 2 * (qx * qz - qw * qy)
        r21 = 2 * (qy * qz + qw * qx)
        r22 = 1 - 2 * (qx * qx + qy * qy)
        # Desired z axis in body coordinates: R^T zd.
        bx = r00 * zdx + r10 * zdy + r20 * zdz
        by = r01 * zdx + r11 * zdy + r21 * zdz
        # Tilt error: e_z x zd_body (its z component is zero) -> roll/pitch rates.
        wsx = _clamp(-by * g.att_p_rp, g.max_rate_rp)
        wsy = _clamp(bx * g.att_p_rp, g.max_rate_rp)
        yaw = math.atan2(r10, r00)
        yaw_err = (yaw_sp - yaw + math.pi) % (2.0 * math.pi) - math.pi
        wsz = _clamp(g.att_p_yaw * yaw_err + yaw_rate_ff, g.max_rate_yaw)
        # --- rate loop -> torques ---
        wx, wy, wz = omega
        erx, ery, erz = wsx - wx, wsy - wy, wsz - wz
        ilim = g.rate_i_limit
        self._irx = _clamp(self._irx + g.rate_i_rp * erx * dt, ilim)
        self._iry = _clamp(self._iry + g.rate_i_rp * ery * dt, ilim)
        self._irz = _clamp(self._irz + g.rate_i_yaw * erz * dt, ilim)
        jx, jy, jz = p.inertia
        tx = jx * (g.rate_p_rp * erx + self._irx) + (jz - jy) * wy * wz
        ty = jy * (g.rate_p_rp * ery + self._iry) + (jx - jz) * wz * wx
        tz = jz * (g.rate_p_yaw * erz + self._irz) + (jy - jx) * wx * wy
        # Collective thrust: the part of F along the current body z.
        thrust = p.mass_kg * (fx * r02 + fy * r12 + fz * r22)
        thrust = min(max(thrust, 0.0), 4.0 * p.max_thrust_n)
        return self.mixer.mix(tx, ty, tz, thrust)


def _clamp(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)
