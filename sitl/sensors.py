"""What PX4's sensors would read on the simulated vehicle: IMU, magnetometer, barometer,
GPS, with seeded noise. Inputs are the simulator's (ENU world, FLU body); outputs are in
PX4's frames and units (FRD body, NED world, gauss, hPa, degrees).

EKF2 misbehaves on perfect data (it over-trusts it and its innovation checks fail on the
first real disturbance), so every channel carries white noise and the IMU a slowly
wandering bias, of the size a hobby-grade IMU, baro and GPS show.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fan_core.types import FloatArray, quat_to_matrix
from fan_core.vehicle.frames import ENU_FROM_NED, FLU_FROM_FRD, enu_to_ned, flu_to_frd

EARTH_RADIUS_M = 6_378_137.0
SEA_LEVEL_PA = 101_325.0
SEA_LEVEL_K = 288.15
LAPSE_K_PER_M = 0.0065


@dataclass(frozen=True)
class GeoReference:
    """Where the simulator's world origin is on Earth, and the magnetic field there.

    The field must be the one PX4's own world magnetic model gives for this place
    (src/lib/world_magnetic_model), or EKF2 sees a heading error the size of the
    difference. The defaults are PX4's default SITL home (Zurich) and the values PX4's
    table gives there: declination 3.41 deg, inclination 63.16 deg, 0.4824 gauss.
    """

    latitude_deg: float = 47.397742
    longitude_deg: float = 8.545594
    altitude_m: float = 488.0
    declination_deg: float = 3.4056
    inclination_deg: float = 63.1572
    field_gauss: float = 0.48239

    def field_ned(self) -> FloatArray:
        d, i = math.radians(self.declination_deg), math.radians(self.inclination_deg)
        return self.field_gauss * np.array([math.cos(i) * math.cos(d),
                                            math.cos(i) * math.sin(d), math.sin(i)])

    def geodetic(self, position_enu: FloatArray) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of a world point (flat Earth: arenas are small)."""
        east, north, up = (float(v) for v in position_enu)
        lat = self.latitude_deg + math.degrees(north / EARTH_RADIUS_M)
        lon = self.longitude_deg + math.degrees(
            east / (EARTH_RADIUS_M * math.cos(math.radians(self.latitude_deg))))
        return lat, lon, self.altitude_m + up

    def local(self, latitude_deg: float, longitude_deg: float, altitude_m: float) -> FloatArray:
        """The world point (ENU, m) of a geodetic position: `geodetic`'s inverse."""
        north = math.radians(latitude_deg - self.latitude_deg) * EARTH_RADIUS_M
        east = math.radians(longitude_deg - self.longitude_deg) * EARTH_RADIUS_M * \
            math.cos(math.radians(self.latitude_deg))
        return np.array([east, north, altitude_m - self.altitude_m])


@dataclass(frozen=True)
class NoiseModel:
    """Standard deviations per sample (white) and bias random walks (per sqrt(s))."""

    accel_std: float = 0.03  # m/s^2
    accel_bias_walk: float = 0.001  # m/s^2 / sqrt(s)
    gyro_std: float = 0.003  # rad/s
    gyro_bias_walk: float = 0.0001  # rad/s / sqrt(s)
    mag_std: float = 0.002  # gauss
    baro_std_m: float = 0.05  # metres of altitude
    gps_position_std: float = 0.05  # m, white, on top of the slow error below
    gps_drift_std: float = 0.3  # m, first-order Gauss-Markov error (horizontal)
    gps_drift_tau_s: float = 30.0
    gps_velocity_std: float = 0.05  # m/s
    gps_eph_m: float = 0.8  # what the receiver reports as its accuracy
    gps_epv_m: float = 1.2

    @classmethod
    def none(cls) -> NoiseModel:
        """No noise at all (tests that check units and frames exactly)."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.01, 0.01)


@dataclass(frozen=True)
class ImuReading:
    accel_frd: FloatArray  # m/s^2 specific force (about -9.81 on z at rest)
    gyro_frd: FloatArray  # rad/s
    mag_frd: FloatArray  # gauss
    pressure_hpa: float
    pressure_altitude_m: float
    temperature_c: float


@dataclass(frozen=True)
class GpsReading:
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    velocity_ned: FloatArray  # m/s
    eph_m: float
    epv_m: float


def pressure_pa(altitude_m: float) -> float:
    """International Standard Atmosphere (troposphere)."""
    return SEA_LEVEL_PA * (1.0 - LAPSE_K_PER_M * altitude_m / SEA_LEVEL_K) ** 5.25588


def pressure_altitude_m(pressure: float) -> float:
    return SEA_LEVEL_K / LAPSE_K_PER_M * (1.0 - (pressure / SEA_LEVEL_PA) ** (1.0 / 5.25588))


def body_to_ned_frd(quaternion_enu_flu: FloatArray) -> FloatArray:
    """Rotation matrix of the FRD body in NED from the FLU body's quaternion in ENU."""
    return ENU_FROM_NED @ quat_to_matrix(quaternion_enu_flu) @ FLU_FROM_FRD


class SensorModel:
    """Turns ideal simulator state into noisy PX4 sensor readings, deterministically."""

    def __init__(self, geo: GeoReference, noise: NoiseModel, seed: int) -> None:
        self.geo = geo
        self.noise = noise
        self._rng = np.random.default_rng(seed)
        self._accel_bias = np.zeros(3)
        self._gyro_bias = np.zeros(3)
        self._gps_drift = np.zeros(3)
        self._field_ned = geo.field_ned()

    def _white(self, std: float, n: int = 3) -> FloatArray:
        return self._rng.normal(0.0, std, n) if std > 0.0 else np.zeros(n)

    def imu(self, accel_flu: FloatArray, gyro_flu: FloatArray, quaternion_enu_flu: FloatArray,
            position_enu: FloatArray, dt: float) -> ImuReading:
        n = self.noise
        self._accel_bias += self._white(n.accel_bias_walk * math.sqrt(dt))
        self._gyro_bias += self._white(n.gyro_bias_walk * math.sqrt(dt))
        mag_frd = body_to_ned_frd(quaternion_enu_flu).T @ self._field_ned
        baro_error = float(self._white(n.baro_std_m, 1)[0])
        altitude = self.geo.altitude_m + float(position_enu[2]) + baro_error
        pressure = pressure_pa(altitude)
        return ImuReading(
            accel_frd=flu_to_frd(accel_flu) + self._accel_bias + self._white(n.accel_std),
            gyro_frd=flu_to_frd(gyro_flu) + self._gyro_bias + self._white(n.gyro_std),
            mag_frd=mag_frd + self._white(n.mag_std),
            pressure_hpa=pressure / 100.0,
            pressure_altitude_m=pressure_altitude_m(pressure),
            temperature_c=SEA_LEVEL_K - LAPSE_K_PER_M * altitude - 273.15,
        )

    def gps(self, position_enu: FloatArray, velocity_enu: FloatArray, dt: float) -> GpsReading:
        n = self.noise
        decay = math.exp(-dt / n.gps_drift_tau_s)
        walk = n.gps_drift_std * math.sqrt(1.0 - decay * decay)
        self._gps_drift = decay * self._gps_drift + self._white(walk) * np.array([1.0, 1.0, 1.5])
        measured = np.asarray(position_enu, dtype=float) + self._gps_drift + self._white(
            n.gps_position_std)
        lat, lon, alt = self.geo.geodetic(measured)
        velocity = enu_to_ned(velocity_enu) + self._white(n.gps_velocity_std)
        return GpsReading(lat, lon, alt, velocity, n.gps_eph_m, n.gps_epv_m)
