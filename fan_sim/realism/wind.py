"""Wind: a steady wind plus Dryden turbulence, acting on the vehicle body as aerodynamic
force and a small torque (docs/realism.md, *Wind*).

Turbulence: the Dryden model in the low-altitude form of MIL-F-8785C (section 3.7.2.3)
and MIL-HDBK-1797 (appendix A, 4.9.2): with h the height and W20 the wind speed at 20 ft
(6.1 m), in feet,

    L_w = h,  L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = 0.1 W20,  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4

(h clamped to 10..1000 ft, the range the form is given for), and the forming filters

    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u / V) s)
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v / V) s) / (1 + (L_v / V) s)^2

(H_w as H_v with L_w, sigma_w), driven by seeded white noise. u is along the mean wind,
v across it, w up. V is the speed at which the frozen turbulence field passes the
vehicle: for a multicopter near hover that is the mean wind speed (at least 1 m/s). The
filters are discretised exactly at the physics rate (zero-order hold of the state, the
noise's covariance by Van Loan's method) and their gains set so that the stationary
standard deviation of each component is exactly sigma.

Force: the vehicle's drag in moving air less its drag in still air, with MuJoCo's own
inertia-box drag (the arena sets an air density, so MuJoCo already applies the still-air
drag of the vehicle's velocity): F_i = -1/2 rho A_i (|r_i| r_i - |v_i| v_i) on each axis i
of the vehicle's equivalent inertia box (A_i: the box's face across axis i), r = v - wind,
v the vehicle's velocity. So the total aerodynamic force is the box drag of the
air-relative velocity. For the 1.5 kg iris (box 0.47 x 0.47 x 0.11 m) at rho 1.2 that is
0.031 N/(m/s)^2 sideways and 0.13 N/(m/s)^2 vertically: 0.28 N in a 3 m/s wind. The torque
is that force at the centre of pressure, CP_OFFSET_M above the centre of mass (the rotors
and the frame sit above it), so a side wind tilts the vehicle a little as on hardware.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from pydantic import Field, StrictBool, StrictFloat

from fan_core.config import StrictModel
from fan_core.types import FloatArray

FT = 0.3048  # metres per foot
# Centre of pressure above the centre of mass, body frame (metres); an assumed value.
CP_OFFSET_M = 0.03
# Slowest speed the turbulence field is taken to pass the vehicle at (m/s): the
# Dryden filters' time constants are L / V.
MIN_PASSING_SPEED_MPS = 1.0


class WindSection(StrictModel):
    """The wind over the arena: steady, plus Dryden gusts scaled from the wind at 6 m."""

    speed_mps: StrictFloat = Field(
        0.0, ge=0.0, le=30.0, description="steady horizontal wind speed; 0 = still air")
    direction_deg: StrictFloat = Field(
        0.0, ge=-360.0, le=360.0,
        description="where the wind blows TO, ENU (0 = toward east, 90 = toward north)")
    gusts: StrictBool = Field(
        True, description="Dryden turbulence (MIL-F-8785C low-altitude) on top of the "
        "steady wind")
    w20_mps: StrictFloat | None = Field(
        None, ge=0.0, le=40.0,
        description="wind speed at 6 m (20 ft) that sets the gusts' intensity "
        "(sigma_w = 0.1 w20); default: speed_mps (light: 7.7, moderate: 15.4, severe: 23)")

    @property
    def active(self) -> bool:
        return self.speed_mps > 0.0 or (self.gusts and (self.w20_mps or 0.0) > 0.0)


def dryden_scales(altitude_m: float, w20_mps: float) -> tuple[FloatArray, FloatArray]:
    """(sigma_u, sigma_v, sigma_w) in m/s and (L_u, L_v, L_w) in metres at `altitude_m`
    (MIL-F-8785C low altitude; the height is clamped to 10..1000 ft)."""
    h = min(max(altitude_m / FT, 10.0), 1000.0)
    base = 0.177 + 0.000823 * h
    length_uv = h / base**1.2 * FT
    sigma_w = 0.1 * w20_mps
    sigma_uv = sigma_w / base**0.4
    return (np.array([sigma_uv, sigma_uv, sigma_w]),
            np.array([length_uv, length_uv, h * FT]))


def _expm(a: FloatArray) -> FloatArray:
    """Matrix exponential of a small matrix (scaling and squaring of a Taylor series)."""
    norm = float(np.max(np.sum(np.abs(a), axis=1)))
    squarings = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    s = a / 2.0**squarings
    out = np.eye(len(a))
    term = np.eye(len(a))
    for k in range(1, 20):
        term = term @ s / k
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


class _FormingFilter:
    """One Dryden component: a linear filter of white noise, exact at step `dt`, with its
    output scaled to a stationary standard deviation of exactly `sigma`."""

    def __init__(self, a: FloatArray, b: FloatArray, c: FloatArray, sigma: float,
                 dt: float) -> None:
        n = len(a)
        # Van Loan: the discrete transition and the covariance of the noise it adds.
        block = np.zeros((2 * n, 2 * n))
        block[:n, :n] = -a
        block[:n, n:] = np.outer(b, b)
        block[n:, n:] = a.T
        e = _expm(block * dt)
        self.phi = e[n:, n:].T
        q = self.phi @ e[:n, n:]
        q = 0.5 * (q + q.T)
        self.noise = np.linalg.cholesky(q + 1e-18 * np.eye(n))
        # Stationary state covariance P = phi P phi^T + Q, then the output gain.
        kron = np.eye(n * n) - np.kron(self.phi, self.phi)
        p = np.linalg.solve(kron, q.reshape(-1)).reshape(n, n)
        var = float(c @ p @ c)
        self.c = c * (sigma / math.sqrt(var)) if var > 0 else c * 0.0
        self.p = p
        self.state = np.zeros(n)

    def start(self, rng: np.random.Generator) -> None:
        """A state drawn from the stationary distribution: gusts from the first step."""
        self.state = np.linalg.cholesky(self.p + 1e-18 * np.eye(len(self.p))) @ \
            rng.standard_normal(len(self.p))



def _first_order(time_constant: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """1 / (1 + T s) as (A, B, C)."""
    return (np.array([[-1.0 / time_constant]]), np.array([1.0 / time_constant]),
            np.array([1.0]))


def _second_order(time_constant: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(1 + sqrt(3) T s) / (1 + T s)^2 as (A, B, C): two first-order lags in series, x1
    and x2 = x1 / (1 + T s); the output sqrt(3) x1 + (1 - sqrt(3)) x2."""
    t = time_constant
    a = np.array([[-1.0 / t, 0.0], [1.0 / t, -1.0 / t]])
    return a, np.array([1.0 / t, 0.0]), np.array([math.sqrt(3.0), 1.0 - math.sqrt(3.0)])


class DrydenGusts:
    """Gust velocity (u along the mean wind, v across it, w up) in m/s, one sample per
    physics step. The three filters run as one 5-state linear system (one matrix product
    a step); the noise is drawn in blocks."""

    _BLOCK = 1024

    def __init__(self, altitude_m: float, w20_mps: float, passing_speed_mps: float,
                 dt: float, rng: np.random.Generator) -> None:
        self.sigma, self.length = dryden_scales(altitude_m, w20_mps)
        speed = max(passing_speed_mps, MIN_PASSING_SPEED_MPS)
        self.time_constants = self.length / speed
        filters = [
            _FormingFilter(*_first_order(self.time_constants[0]), float(self.sigma[0]), dt),
            _FormingFilter(*_second_order(self.time_constants[1]), float(self.sigma[1]), dt),
            _FormingFilter(*_second_order(self.time_constants[2]), float(self.sigma[2]), dt),
        ]
        self._phi = np.zeros((5, 5))
        self._noise = np.zeros((5, 5))
        self._out = np.zeros((3, 5))
        start = 0
        for k, f in enumerate(filters):
            n = len(f.state)
            span = slice(start, start + n)
            self._phi[span, span] = f.phi
            self._noise[span, span] = f.noise
            self._out[k, span] = f.c
            f.start(rng)
            start += n
        self._state = np.concatenate([f.state for f in filters])
        self._rng = rng
        self._draws = np.empty((0, 5))
        self._next = 0

    def step(self) -> FloatArray:
        if self._next >= len(self._draws):
            self._draws = self._rng.standard_normal((self._BLOCK, 5)) @ self._noise.T
            self._next = 0
        self._state = self._phi @ self._state + self._draws[self._next]
        self._next += 1
        return self._out @ self._state


class Wind:
    """The air's velocity over the arena (world ENU) through time: `step()` once per
    physics step. Seeded: the same seed gives the same gusts."""

    def __init__(self, section: WindSection, altitude_m: float, dt: float, seed: int) -> None:
        self.section = section
        heading = math.radians(section.direction_deg)
        self._along = np.array([math.cos(heading), math.sin(heading), 0.0])
        self._across = np.array([-math.sin(heading), math.cos(heading), 0.0])
        self.steady = section.speed_mps * self._along
        w20 = section.speed_mps if section.w20_mps is None else section.w20_mps
        self._gusts: DrydenGusts | None = None
        if section.gusts and w20 > 0.0:
            rng = np.random.default_rng(np.random.SeedSequence([seed, 0x57494E44]))
            self._gusts = DrydenGusts(altitude_m, w20, section.speed_mps, dt, rng)
        self.velocity = self.steady.copy()

    @property
    def gusts(self) -> DrydenGusts | None:
        return self._gusts

    def step(self) -> FloatArray:
        """The wind for the next physics step (m/s, world ENU)."""
        if self._gusts is not None:
            u, v, w = self._gusts.step()
            self.velocity = self.steady + u * self._along + v * self._across
            self.velocity[2] = w
        return self.velocity


class WindLoad:
    """The wind's force and torque on one free body (through `xfrc_applied`): the
    difference between MuJoCo's inertia-box drag in the moving air and in still air."""

    def __init__(self, model: mujoco.MjModel, body_id: int) -> None:
        if model.opt.density <= 0.0:
            raise ValueError("wind needs an air density: set <option density=\"1.2\"/> in "
                             "the arena (scenes/arena.xml)")
        joint = int(model.body_jntadr[body_id])
        if joint < 0 or model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"wind acts on a free body; body {body_id} has no free joint")
        self.body_id = body_id
        self._qa, self._va = int(model.jnt_qposadr[joint]), int(model.jnt_dofadr[joint])
        self._ipos = np.asarray(model.body_ipos[body_id], dtype=float).copy()
        box_in_body = np.empty(9)
        mujoco.mju_quat2Mat(box_in_body, np.asarray(model.body_iquat[body_id], dtype=float))
        self._box_in_body = box_in_body.reshape(3, 3)
        self._offset = bool(np.any(self._ipos != 0.0))
        mass = float(model.body_mass[body_id])
        inertia = np.asarray(model.body_inertia[body_id], dtype=float)
        # MuJoCo's equivalent inertia box (engine_passive.c, mj_inertiaBoxFluidModel).
        self.box = np.sqrt(np.maximum(
            (inertia.sum() - 2.0 * inertia) / mass * 6.0, mujoco.mjMINVAL))
        box = self.box
        areas = np.array([box[1] * box[2], box[0] * box[2], box[0] * box[1]])
        self.coefficients = 0.5 * float(model.opt.density) * areas  # N / (m/s)^2, box axes
        self._coef = self.coefficients.tolist()
        aligned = np.allclose(self._box_in_body, np.eye(3), atol=1e-12)
        self._box_rows = None if aligned else self._box_in_body.tolist()

    def wrench(self, data: mujoco.MjData, wind: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(force, torque) in the world frame on the body's centre of mass in `wind`
        (m/s, world), from the current qpos / qvel."""
        out = self.wrench6(data, wind)
        return np.array(out[:3]), np.array(out[3:])

    def wrench6(self, data: mujoco.MjData, wind: FloatArray) -> list[float]:
        """`wrench` as 6 floats (force, torque), in scalar arithmetic: it runs every
        physics step, and numpy's per-call cost on 3-vectors is most of the time."""
        qa, va = self._qa, self._va
        w, x, y, z = data.qpos[qa + 3:qa + 7].tolist()
        body = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
                (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
                (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
        b = self._box_rows
        rot = body if b is None else [  # inertia box axes -> world
            [body[i][0] * b[0][j] + body[i][1] * b[1][j] + body[i][2] * b[2][j]
             for j in range(3)] for i in range(3)]
        vw = data.qvel[va:va + 3].tolist()
        if self._offset:  # the free joint's rate is body-local; velocity at the CoM
            om = [sum(body[i][k] * float(data.qvel[va + 3 + k]) for k in range(3))
                  for i in range(3)]
            arm = [sum(body[i][k] * float(self._ipos[k]) for k in range(3)) for i in range(3)]
            vw = [vw[i] + c for i, c in enumerate(_cross3(om, arm))]
        air = wind.tolist()
        local = []
        for i in range(3):
            v = rot[0][i] * vw[0] + rot[1][i] * vw[1] + rot[2][i] * vw[2]
            r = v - (rot[0][i] * air[0] + rot[1][i] * air[1] + rot[2][i] * air[2])
            local.append(-self._coef[i] * (abs(r) * r - abs(v) * v))
        force = [rot[i][0] * local[0] + rot[i][1] * local[1] + rot[i][2] * local[2]
                 for i in range(3)]
        cp = [body[i][2] * CP_OFFSET_M for i in range(3)]
        return force + _cross3(cp, force)


def _cross3(a: list[float], b: list[float]) -> list[float]:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
