"""Fuzzing the scenario loader (issue 9): any mutation of a shipped scenario either loads
into a scenario that flies (take-off, reference frame, 2 s of following) without error,
or is refused at load with a ScenarioError, which `fan check` reports with exit status
2 and no traceback.

Mutations: a number becomes NaN, infinite, huge, negative, zero or a scaled copy; a value
becomes a string, a bool, a list or a table; a key is deleted or an unknown one added;
a list element (a target, a query, a waypoint) is duplicated or removed; a field left
at its default is set. The default suite runs a fixed (derandomized) handful; `-m slow`
explores more.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import signal
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path
from types import FrameType
from typing import Annotated, Any, get_args, get_origin

import pytest
import tomli_w
from annotated_types import Ge, Gt, Le, Lt
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel
from pydantic.fields import FieldInfo

from fan_core.mission import MissionError
from fan_sim.cli import EXIT_USAGE, main
from fan_sim.paths import scenarios_dir
from fan_sim.runner import RunOptions, run_scenario
from fan_sim.scenario import Scenario, ScenarioError, available_scenarios, load_scenario

Path_ = tuple[str | int, ...]
RUN_WALL_LIMIT_S = 90.0  # a run that takes longer than this hangs

SPECIAL_VALUES: list[Any] = [
    math.nan, math.inf, -math.inf, 1e300, -1e300, 1e12, -1e12, 0, 0.0, -1, -1.0, 1e-9,
    -1e-9, 2**63 - 1, "320", "yes", "", True, False, [], [1.0], [1.0, 2.0, 3.0, 4.0], {},
    {"x": 1.0},
]
SCALES = [-1.0, 0.5, 2.0, 10.0, 1000.0]


def shipped(name: str) -> dict[str, Any]:
    return tomllib.loads((scenarios_dir() / f"{name}.toml").read_text(encoding="utf-8"))


def nodes(data: Any, path: Path_ = ()) -> Iterator[Path_]:
    """Every path below `data` (tables, arrays and values)."""
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(
        data, list) else ()
    for key, value in items:
        yield (*path, key)
        yield from nodes(value, (*path, key))


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for a in get_args(annotation) for m in _models_in(a)]


def model_fields(model: type[BaseModel], data: Any, path: Path_ = ()
                 ) -> Iterator[tuple[Path_, FieldInfo]]:
    """Every field the models know for this data, also those left at their default."""
    for name, info in model.model_fields.items():
        if info.exclude:
            continue
        yield (*path, name), info
        value = data.get(name) if isinstance(data, dict) else None
        subs = _models_in(info.annotation)
        if isinstance(value, list):
            for i, item in enumerate(value):
                for sub in _matching(subs, item):
                    yield from model_fields(sub, item, (*path, name, i))
        elif value is None or isinstance(value, dict):
            for sub in _matching(subs, value or {}):
                yield from model_fields(sub, value or {}, (*path, name))


def _matching(models: list[type[BaseModel]], item: Any) -> list[type[BaseModel]]:
    """The member of a discriminated union (motion) that the item's `type` picks."""
    if len(models) <= 1 or not isinstance(item, dict):
        return models
    for m in models:
        tag = m.model_fields.get("type")
        if tag is not None and item.get("type") in get_args(tag.annotation):
            return [m]
    return []


def extremes(annotation: Any, metadata: list[Any]) -> Iterator[tuple[Path_, float]]:
    """(index path, value) of the smallest and largest value each number may take."""
    if get_origin(annotation) is Annotated:
        base, *extra = get_args(annotation)
        more = [m for e in extra for m in (e.metadata if isinstance(e, FieldInfo) else [e])]
        yield from extremes(base, metadata + more)
    elif annotation in (float, int):
        lo = [m.ge for m in metadata if isinstance(m, Ge)] + [
            m.gt + max(1e-6, abs(m.gt) * 1e-6) for m in metadata if isinstance(m, Gt)]
        hi = [m.le for m in metadata if isinstance(m, Le)] + [
            m.lt - max(1e-6, abs(m.lt) * 1e-6) for m in metadata if isinstance(m, Lt)]
        for v in lo[:1] + hi[:1]:
            yield (), int(v) if annotation is int else float(v)
    elif get_origin(annotation) is tuple:
        args = get_args(annotation)
        items = [args[0], args[0]] if Ellipsis in args else list(args)
        for i, item in enumerate(items):
            for sub, v in extremes(item, []):
                yield (i, *sub), v
    elif type(None) in get_args(annotation):
        for a in get_args(annotation):
            yield from extremes(a, metadata)


def _get(data: Any, path: Path_) -> Any:
    for key in path:
        data = data[key]
    return data


def _set(data: Any, path: Path_, value: Any) -> bool:
    """Set a value, creating the tables on the way; False where the path cannot exist."""
    for i, key in enumerate(path[:-1]):
        if isinstance(data, dict) and key not in data:
            if isinstance(path[i + 1], int):
                return False  # an element of a list that is not there
            data[key] = {}
        if isinstance(data, dict) or (isinstance(data, list) and isinstance(key, int)
                                      and key < len(data)):
            data = data[key]  # type: ignore[index]
        else:
            return False
    if isinstance(data, dict):
        data[path[-1]] = value
        return True
    if isinstance(data, list) and isinstance(path[-1], int) and path[-1] < len(data):
        data[path[-1]] = value
        return True
    return False


def _settable(data: Any, path: Path_) -> bool:
    return _set(copy.deepcopy(data), path, 0.0)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


OPS = ("value", "scale", "field", "extreme", "delete", "add", "duplicate")


@st.composite
def mutants(draw: st.DrawFn, ops: tuple[str, ...] = OPS
            ) -> tuple[str, dict[str, Any], list[str]]:
    """(scenario name, mutated data, what was done): one or two mutations of `ops`; one
    that cannot apply (an empty list to scale) falls back on setting a special value."""
    name = draw(st.sampled_from(available_scenarios()))
    data = shipped(name)
    done: list[str] = []
    for _ in range(draw(st.integers(1, 2))):
        existing = list(nodes(data))
        fields = list(model_fields(Scenario, data))
        limits = [((*p, *sub), v) for p, info in fields
                  for sub, v in extremes(info.annotation, list(info.metadata))]
        op = draw(st.sampled_from(ops))
        if op == "scale" and any(_is_number(_get(data, p)) for p in existing):
            path = draw(st.sampled_from([p for p in existing if _is_number(_get(data, p))]))
            value = _get(data, path) * draw(st.sampled_from(SCALES))
            _set(data, path, value)
            done.append(f"scale {path} to {value!r}")
        elif op == "field":  # also the fields left at their default
            path = draw(st.sampled_from([p for p, _ in fields if _settable(data, p)]))
            value = copy.deepcopy(draw(st.sampled_from(SPECIAL_VALUES)))
            _set(data, path, value)
            done.append(f"set {path} = {value!r}")
        elif op == "extreme" and limits:
            path, value = draw(st.sampled_from([(p, v) for p, v in limits
                                                if _settable(data, p)]))
            _set(data, path, value)
            done.append(f"set {path} = {value!r} (a bound)")
        elif op == "delete":
            path = draw(st.sampled_from(existing))
            del _get(data, path[:-1])[path[-1]]
            done.append(f"delete {path}")
        elif op == "add":
            tables = [()] + [p for p in existing if isinstance(_get(data, p), dict)]
            path = draw(st.sampled_from(tables))
            _get(data, path)["surplus_field"] = 1.0
            done.append(f"add {(*path, 'surplus_field')}")
        elif op == "duplicate" and any(isinstance(p[-1], int) for p in existing):
            path = draw(st.sampled_from([p for p in existing if isinstance(p[-1], int)]))
            parent = _get(data, path[:-1])
            parent.insert(int(path[-1]), copy.deepcopy(parent[path[-1]]))
            done.append(f"duplicate {path}")
        else:
            path = draw(st.sampled_from(existing))
            value = copy.deepcopy(draw(st.sampled_from(SPECIAL_VALUES)))
            _set(data, path, value)
            done.append(f"set {path} = {value!r}")
    return name, data, done


@contextlib.contextmanager
def wall_limit(seconds: float) -> Iterator[None]:
    """Raise TimeoutError in the main thread after `seconds` of wall time (a hang)."""
    def on_alarm(signum: int, frame: FrameType | None) -> None:
        raise TimeoutError(f"the run took more than {seconds:.0f} s of wall time")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def check_mutant(data: dict[str, Any], folder: Path, fly: bool) -> str:
    """Load the mutant as a file; refused: `fan check` exits 2 without a traceback;
    loaded: every value is finite, and (fly) it flies 2 s of following."""
    path = folder / "mutant.toml"
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    try:
        scenario = load_scenario(path)
    except ScenarioError as err:
        assert str(path) in str(err)
        stderr = io.StringIO()
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
            assert main(["check", str(path)]) == EXIT_USAGE
        assert "Traceback" not in stderr.getvalue() and str(path) in stderr.getvalue()
        return "refused"
    bad = [v for v in _numbers(scenario.model_dump()) if not math.isfinite(v)]
    assert not bad, f"loaded with non-finite values {bad}"
    if not fly:
        return "loaded"
    options = RunOptions(duration_s=2.0, record=False, progress=False, land=False)
    with wall_limit(RUN_WALL_LIMIT_S):
        try:
            result = run_scenario(scenario, folder / "run", options)
        except MissionError as err:
            # A designed, explained failure of a valid scenario (the clicked object is
            # out of view at the reference frame): not a crash.
            assert "not in the camera's view" in str(err), err
            return "run error"
    assert result.completed
    period = 1.0 / scenario.camera.rate_hz  # following ends on the last frame before 2 s
    assert 2.0 - period - 1e-6 <= result.summary["follow_duration_s"] <= 2.0 + 1e-6
    return "flew"


def _numbers(value: Any) -> Iterator[float]:
    if isinstance(value, dict):
        for v in value.values():
            yield from _numbers(v)
    elif isinstance(value, list):
        for v in value:
            yield from _numbers(v)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        yield float(value)


FUZZ = dict(suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
            deadline=None)


# The default suite: many mutants loaded (cheap), and a few flown where the values sit
# at their documented bounds (a bound that the run cannot fly with is a defect: an
# altitude the take-off timeout cannot reach, a pixel outside a smaller image). `-m slow`
# flies any mutant.
@settings(max_examples=200, derandomize=True, **FUZZ)
@given(mutants())
def test_mutants_load_or_are_refused(tmp_path_factory: pytest.TempPathFactory,
                                     mutant: tuple[str, dict[str, Any], list[str]]) -> None:
    """Refused with exit 2 and no traceback, or loaded with finite values only."""
    check_mutant(mutant[1], tmp_path_factory.mktemp("mutant"), fly=False)


@settings(max_examples=6, derandomize=True, **FUZZ)
@given(mutants(ops=("extreme",)))
def test_values_at_their_bounds_fly(tmp_path_factory: pytest.TempPathFactory,
                                    mutant: tuple[str, dict[str, Any], list[str]]) -> None:
    check_mutant(mutant[1], tmp_path_factory.mktemp("mutant"), fly=True)


@pytest.mark.slow
@settings(max_examples=150, **FUZZ)
@given(mutants())
def test_mutants_fly_or_are_refused_explored(tmp_path_factory: pytest.TempPathFactory,
                                             mutant: tuple[str, dict[str, Any], list[str]]
                                             ) -> None:
    check_mutant(mutant[1], tmp_path_factory.mktemp("mutant"), fly=True)


def test_cli_check_refuses_without_traceback(tmp_path: Path) -> None:
    """The real command line, in its own process: exit 2, one message, no traceback."""
    data = shipped("rc_car")
    data["camera"] = {"rate_hz": 1e-9}
    data["vehicle"]["start"] = [math.nan, 1e12]
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    proc = subprocess.run([sys.executable, "-m", "fan_sim.cli", "check", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == EXIT_USAGE
    assert "Traceback" not in proc.stderr
    assert "camera.rate_hz" in proc.stderr and "greater than or equal to 1" in proc.stderr
    assert "vehicle.start[0]: Input should be a finite number" in proc.stderr
    assert "vehicle.start[1]: Input should be less than or equal to 1000" in proc.stderr
