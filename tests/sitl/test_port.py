"""sitl reaches the simulator only through `sitl.port.SimulatorPort`, and fan_sim's World
satisfies it structurally (no isinstance, no base class); fan_sim finds the PX4 session
through the `fan.vehicles` entry point instead of importing sitl."""

from __future__ import annotations

import ast
import importlib
import inspect
import math
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from sitl import port as port_module
from sitl.port import ImuReading, RunSection, ScenarioView, SimulatorPort, VehicleSection

ROOT = Path(__file__).resolve().parents[2]


def members(protocol: type) -> dict[str, object]:
    """The protocol's own members: name -> property or function."""
    return {name: value for name, value in vars(protocol).items()
            if not name.startswith("_") and (isinstance(value, property) or callable(value))}


def assert_satisfies(obj: object, protocol: type) -> None:
    """Every member of `protocol` is on `obj`: properties as values, methods as callables
    that take the protocol's parameters (by name and number)."""
    for name, member in members(protocol).items():
        assert hasattr(obj, name), f"{type(obj).__name__} lacks {protocol.__name__}.{name}"
        value = getattr(obj, name)
        if isinstance(member, property):
            assert not inspect.ismethod(value), f"{name}: a property/attribute, not a method"
            continue
        assert callable(value), f"{type(obj).__name__}.{name} is not callable"
        wanted = list(inspect.signature(member).parameters)[1:]  # without self
        got = inspect.signature(value).parameters
        assert len(got) == len(wanted), f"{name}{tuple(got)} vs {protocol.__name__}{wanted}"


def test_the_world_satisfies_the_port(world) -> None:  # noqa: ANN001
    assert_satisfies(world, SimulatorPort)
    assert_satisfies(world.scenario, ScenarioView)
    assert_satisfies(world.scenario.scenario, RunSection)
    assert_satisfies(world.scenario.vehicle, VehicleSection)
    imu = world.imu()
    assert_satisfies(imu, ImuReading)
    # And the values are what the port promises: units, shapes, the clock.
    assert world.external_motors is True and world.time == 0.0
    assert world.physics_dt == pytest.approx(0.004)
    world.set_motor_commands(np.zeros(4))
    world.step()
    assert world.time == pytest.approx(world.physics_dt)
    imu = world.imu()
    assert imu.accel.shape == imu.gyro.shape == imu.position.shape == (3,)
    assert np.linalg.norm(world.imu().quaternion) == pytest.approx(1.0)
    assert imu.accel[2] == pytest.approx(9.81, abs=0.3)  # specific force, FLU, at rest
    assert isinstance(world.scenario.scenario.seed, int)
    assert math.isfinite(world.scenario.vehicle.max_speed_mps)
    world.reset()
    assert world.time == 0.0


def test_the_port_is_the_worlds_physics(scenario) -> None:  # noqa: ANN001
    """fan_sim.physics.Physics alone is the port (the World only passes it through): a
    simulator for PX4 needs no camera and no ground truth."""
    from fan_sim.physics import Physics

    physics = Physics(scenario, external_motors=True)
    assert_satisfies(physics, SimulatorPort)
    physics.set_motor_commands(np.zeros(4))
    for _ in range(10):
        physics.step()
    assert physics.time == pytest.approx(10 * physics.physics_dt)
    assert physics.imu().accel[2] == pytest.approx(9.81, abs=0.3)


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
    return names


@pytest.mark.parametrize("path", sorted((ROOT / "sitl").glob("*.py")), ids=lambda p: p.name)
def test_sitl_never_imports_fan_sim(path: Path) -> None:
    bad = {m for m in imported_modules(path) if m == "fan_sim" or m.startswith("fan_sim.")}
    assert not bad, f"{path.name} imports {sorted(bad)}: use sitl.port.SimulatorPort"


def test_importing_the_session_loads_no_simulator() -> None:
    code = ("import sys, sitl.session, sitl.bridge; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('fan_sim', 'mujoco')))")
    import subprocess

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT, timeout=120).stdout.strip()
    assert out == "[]"


def test_the_px4_vehicle_is_registered_as_an_entry_point() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    target = project["project"]["entry-points"]["fan.vehicles"]["px4"]
    module_name, _, attr = target.partition(":")
    factory = getattr(importlib.import_module(module_name), attr)
    from sitl.session import Px4Session

    assert factory is Px4Session
    params = list(inspect.signature(factory).parameters)[:3]
    assert params == ["port", "run_dir", "build_dir"]
    assert hasattr(factory, "__enter__") and hasattr(factory, "__exit__")
    assert isinstance(inspect.getattr_static(factory, "vehicle"), property)
    assert callable(factory.step)


def test_port_module_names_only_fan_core_types() -> None:
    assert imported_modules(Path(port_module.__file__)) <= {"__future__", "typing",
                                                            "fan_core.types"}


def test_the_session_refuses_a_port_whose_motors_it_cannot_drive(scenario, tmp_path) -> None:  # noqa: ANN001
    from fan_sim.world import World
    from sitl.session import Px4Session, SessionError

    with World(scenario, segmentation=False) as world:
        with pytest.raises(SessionError, match="external_motors=True"):
            Px4Session(world, tmp_path / "px4", None)
