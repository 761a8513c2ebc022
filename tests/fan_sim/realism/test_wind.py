"""Wind: MuJoCo-consistent drag of the air-relative velocity, Dryden gust statistics,
hover in wind, the PX4 path's IMU, determinism and the `[world.wind]` section."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np
import pytest

from fan_sim.builders import scenario_from_targets, still_target
from fan_sim.realism.wind import DrydenGusts, WindLoad, dryden_scales
from fan_sim.scenario import ScenarioError
from fan_sim.world import World


def _world(wind: dict[str, Any] | None, seed: int = 0, external: bool = False) -> World:
    sections: dict[str, Any] = {} if wind is None else {"world": {"wind": wind}}
    sc = scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])], seed=seed,
                               **sections)
    return World(sc, external_motors=external, segmentation=False)


@pytest.mark.parametrize(("vel", "omega", "wind"), [
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (3.0, 0.0, 0.0)),
    ((1.0, -0.5, 0.3), (0.2, 0.1, -0.3), (3.0, 1.0, -0.4)),
    ((-2.0, 4.0, -1.0), (0.0, 0.0, 1.0), (0.0, -6.0, 0.5)),
])
def test_wind_force_is_mujocos_drag_in_moving_air_less_still_air(
        vel: tuple[float, ...], omega: tuple[float, ...], wind: tuple[float, ...]) -> None:
    with _world(None) as w:
        m, d = w.model, w.data
        q = np.array([0.97, 0.1, -0.1, 0.2])
        d.qpos[3:7] = q / np.linalg.norm(q)
        d.qpos[2] = 4.0
        d.qvel[0:3], d.qvel[3:6] = vel, omega
        mujoco.mj_forward(m, d)
        still = d.qfrc_passive[0:3].copy()
        m.opt.wind[:] = wind
        mujoco.mj_forward(m, d)
        moving = d.qfrc_passive[0:3].copy()
        force, torque = WindLoad(m, m.body("vehicle").id).wrench(d, np.array(wind))
    np.testing.assert_allclose(force, moving - still, atol=1e-9)
    # The torque is the force at the centre of pressure: perpendicular to it, small.
    assert abs(float(force @ torque)) < 1e-9
    assert np.linalg.norm(torque) <= 0.031 * np.linalg.norm(force)


def test_drag_coefficient_of_the_iris() -> None:
    with _world(None) as w:
        load = WindLoad(w.model, w.model.body("vehicle").id)
    np.testing.assert_allclose(load.box, [0.47, 0.47, 0.11], atol=1e-6)
    np.testing.assert_allclose(load.coefficients, [0.0310, 0.0310, 0.1325], atol=1e-4)


@pytest.mark.parametrize("direction_deg", [0.0, 90.0, 30.0, -135.0])
def test_steady_wind_force_on_a_level_vehicle_at_rest(direction_deg: float) -> None:
    with _world({"speed_mps": 3.0, "direction_deg": direction_deg, "gusts": False},
                external=True) as w:
        w.place_vehicle((0.0, 0.0, 4.0))
        forces = []
        for _ in range(50):
            w.step()
            forces.append(w.wind_wrench()[:3])
    a = math.radians(direction_deg)
    wx, wy = 3.0 * math.cos(a), 3.0 * math.sin(a)
    expected = 0.03102 * np.array([abs(wx) * wx, abs(wy) * wy, 0.0])
    mean = np.mean(forces, axis=0)
    assert np.linalg.norm(mean - expected) < 0.05 * np.linalg.norm(expected)


@pytest.mark.parametrize(("altitude_m", "w20", "sigma", "length"), [
    (4.0, 3.0, (0.5857, 0.3), (29.76, 4.0)),        # our flights: 13 ft
    (1.0, 3.0, (0.5889, 0.3), (23.05, 3.048)),      # below 10 ft: clamped to 10 ft
    (304.8, 15.4, (1.54, 1.54), (304.8, 304.8)),    # 1000 ft: isotropic
])
def test_dryden_scales_of_mil_f_8785c(altitude_m: float, w20: float,
                                      sigma: tuple[float, float],
                                      length: tuple[float, float]) -> None:
    s, ln = dryden_scales(altitude_m, w20)
    np.testing.assert_allclose([s[0], s[2]], sigma, rtol=2e-3)
    np.testing.assert_allclose([ln[0], ln[2]], length, rtol=2e-3)
    assert s[0] == s[1] and ln[0] == ln[1]


def _autocorrelation(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.mean(x[:-lag] * x[lag:]) / np.mean(x * x))


def test_dryden_gusts_have_the_model_sigma_and_correlation() -> None:
    """Over a long seeded sample each component's standard deviation is Dryden's sigma
    within 15 %, and its autocorrelation near one time constant T = L / V is Dryden's:
    exp(-tau / T) along the wind, (1 - tau / 2T) exp(-tau / T) across it and up."""
    dt = 0.05  # the discretisation is exact, so a coarse step gives the same statistics
    gusts = DrydenGusts(4.0, 6.0, 6.0, dt, np.random.default_rng(7))
    x = np.array([gusts.step() for _ in range(int(3000 / dt))])
    np.testing.assert_allclose(x.std(axis=0), gusts.sigma, rtol=0.15)
    for k in range(3):
        t = gusts.time_constants[k]
        lag = round(t / dt)
        tau = lag * dt
        expected = math.exp(-tau / t) * (1.0 if k == 0 else 1.0 - tau / (2.0 * t))
        assert abs(_autocorrelation(x[:, k], lag) - expected) < 0.06, k


def test_hover_holds_position_in_3_mps_wind_with_gusts() -> None:
    """Measured: 0.05 m worst over 25 s (seeds 0-2: 0.048, 0.027, 0.037 m); 6 m/s: 0.2 m."""
    with _world({"speed_mps": 3.0, "direction_deg": 30.0}) as w:
        w.place_vehicle((0.0, 0.0, 4.0))
        errors, heights = [], []
        while w.time < 15.0:
            w.step_until(w.time + 0.02)
            p = w.vehicle_pose().position
            if w.time > 5.0:
                errors.append(math.hypot(p[0], p[1]))
                heights.append(p[2])
    assert 0.005 < max(errors) < 0.15  # it is pushed, and it holds
    assert max(abs(h - 4.0) for h in heights) < 0.15


def test_px4_path_imu_feels_the_wind() -> None:
    """External motors (the PX4 bridge): the world applies the wind itself and the
    accelerometer reads its force."""
    readings = []
    for wind in (None, {"speed_mps": 3.0, "gusts": False}):
        with _world(wind, external=True) as w:
            w.place_vehicle((0.0, 0.0, 4.0))
            hover = 1.5 * 9.81 / (4 * 7.3575)
            w.set_motor_commands([hover] * 4)
            w.step_until(0.2)
            readings.append(w.imu().accel)
    lateral = readings[1][0] - readings[0][0]
    assert lateral == pytest.approx(0.03102 * 9.0 / 1.5, rel=0.05)


def test_wind_is_deterministic_with_the_seed() -> None:
    def run(seed: int) -> np.ndarray:
        with _world({"speed_mps": 3.0}, seed=seed) as w:
            w.place_vehicle((0.0, 0.0, 4.0))
            out = []
            for _ in range(5):
                w.step_until(w.time + 0.5)
                out.append(np.concatenate([w.wind_velocity(), w.vehicle_pose().position]))
            return np.array(out)

    a, b, c = run(3), run(3), run(4)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a[:, :3] - c[:, :3]).max() > 0.01


def test_no_wind_section_means_still_air() -> None:
    with _world(None) as w:
        w.place_vehicle((0.0, 0.0, 4.0))
        w.step_until(0.5)
        assert not w.wind_wrench().any() and not w.wind_velocity().any()


@pytest.mark.parametrize(("wind", "field"), [
    ({"speed_mps": -1.0}, "world.wind.speed_mps"),
    ({"speed_mps": 3.0, "gust": True}, "world.wind.gust"),
    ({"w20_mps": 99.0}, "world.wind.w20_mps"),
])
def test_bad_wind_section_names_the_field(wind: dict[str, Any], field: str) -> None:
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])],
                              world={"wind": wind})
