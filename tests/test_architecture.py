"""The architecture's import rules, enforced by import-linter (pyproject.toml
[tool.importlinter]): fan_core, the code that flies, never imports mujoco, fan_sim or
sitl; sitl never imports fan_sim (it reaches the world through sitl.port); fan_sim never
imports sitl (it finds PX4 by the `fan.vehicles` entry point); the World's parts
(fan_sim.physics, .camera, .truth) never import the World.

A second, independent check reads every module's imports with `ast`, so the rule for
fan_core holds even where import-linter is not installed.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN_IN_CORE = ("mujoco", "fan_sim", "sitl")


def lint_imports(contract: str) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("lint-imports")
    if exe is None:
        pytest.skip("import-linter is not installed (pip install -e '.[dev]')")
    # This checkout's packages, not an installed copy.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get(
        "PYTHONPATH", "")])}
    return subprocess.run([exe, "--no-cache", "--contract", contract], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)


def test_core_never_imports_the_simulator_or_the_bridge() -> None:
    proc = lint_imports("core")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 kept, 0 broken" in proc.stdout


def test_sitl_reaches_the_simulator_only_through_its_port() -> None:
    proc = lint_imports("sitl")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 kept, 0 broken" in proc.stdout


def test_fan_sim_finds_px4_by_its_entry_point_not_by_import() -> None:
    proc = lint_imports("sim")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 kept, 0 broken" in proc.stdout


def test_the_world_is_its_parts_and_the_parts_do_not_know_it() -> None:
    """fan_sim.world composes fan_sim.truth, .camera and .physics; none imports the World,
    the camera and the physics not each other, the physics not the truth."""
    proc = lint_imports("world")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 kept, 0 broken" in proc.stdout


def test_the_contracts_catch_a_violation(tmp_path: Path) -> None:
    """A copy of fan_core with one `import mujoco` breaks the contract, naming the line."""
    if shutil.which("lint-imports") is None:
        pytest.skip("import-linter is not installed")
    for package in ("fan_core", "fan_sim", "sitl"):
        shutil.copytree(ROOT / package, tmp_path / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    probe = tmp_path / "fan_core" / "geometry.py"
    probe.write_text(probe.read_text() + "\nimport mujoco  # the violation\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    proc = subprocess.run([str(shutil.which("lint-imports")), "--no-cache", "--contract",
                           "core"], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1
    assert "fan_core.geometry -> mujoco" in proc.stdout


def imported_modules(path: Path) -> set[str]:
    """Every module a file imports, at any depth (inside functions, TYPE_CHECKING too)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
    return found


def test_no_fan_core_module_imports_the_simulator() -> None:
    files = sorted((ROOT / "fan_core").rglob("*.py"))
    assert len(files) > 30
    offenders = [f"{f.relative_to(ROOT)} imports {m}" for f in files
                 for m in sorted(imported_modules(f))
                 if m.split(".")[0] in FORBIDDEN_IN_CORE]
    assert offenders == []

