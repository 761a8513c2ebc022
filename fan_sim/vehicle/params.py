"""Physical parameters of the simulated quadrotor, read from the compiled MuJoCo model
so the controller and mixer always match the MJCF (scenes/quadrotor.xml)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

VEHICLE_BODY = "vehicle"
MOTOR_NAMES = ("motor1", "motor2", "motor3", "motor4")
CAMERA_NAME = "downcam"


@dataclass(frozen=True)
class QuadParams:
    mass_kg: float
    inertia: tuple[float, float, float]  # principal, body FLU, kg m^2
    gravity: float  # m/s^2, positive
    max_thrust_n: float  # per motor at command 1
    rotor_xy: tuple[tuple[float, float], ...]  # FLU, m, motors 1..4
    rotor_km: tuple[float, ...]  # yaw torque about up per N of thrust, motors 1..4

    @property
    def hover_command(self) -> float:
        return self.mass_kg * self.gravity / (4.0 * self.max_thrust_n)

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> QuadParams:
        body = model.body(VEHICLE_BODY)
        xy, km, fmax = [], [], []
        for name in MOTOR_NAMES:
            act = model.actuator(name)
            site = model.site(int(act.trnid[0]))
            if int(site.bodyid[0]) != body.id:
                raise ValueError(f"actuator {name} acts on site {site.name!r}, not on the "
                                 f"{VEHICLE_BODY!r} body; check scenes/quadrotor.xml")
            gear = np.asarray(act.gear, dtype=float)
            xy.append((float(site.pos[0]), float(site.pos[1])))
            km.append(float(gear[5] / gear[2]))
            fmax.append(float(act.gainprm[0] * gear[2]))
        if max(fmax) - min(fmax) > 1e-9:
            raise ValueError(f"motors must share one maximum thrust, got {fmax}")
        return cls(
            mass_kg=float(model.body_subtreemass[body.id]),
            inertia=tuple(float(v) for v in body.inertia),  # type: ignore[arg-type]
            gravity=float(-model.opt.gravity[2]),
            max_thrust_n=fmax[0],
            rotor_xy=tuple(xy),
            rotor_km=tuple(km),
        )
