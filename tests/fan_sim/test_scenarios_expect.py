"""The shipped scenarios that fan is judged on, flown in closed loop and held to their own
`[expect]` bounds (issue #10's targets: in view >= 0.95 of the visible time, no false
lock, reacquired <= 1.0 s after the target is visible again, tracking error mean
<= 0.3 m on fast targets).

The default suite flies shortened versions: long enough for each scenario's event (the
tunnel exit, the twin's crossing, a lap of the fast loop, two stops). `-m slow` flies
them at full length. A scenario whose bounds the follower does not meet yet is marked
`xfail(strict=True)` with the measured values: the bound stays at the target, and the
mark must go when the follower meets it (the test then fails as XPASS).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from fan_sim.expect import METRICS, NESTED_METRICS, evaluate_expectations, format_expectations
from fan_sim.runner import RunOptions, RunResult, run_scenario
from fan_sim.scenario import Scenario, TunnelSpec, load_scenario


def _tunnel_on_the_first_straight(sc: Scenario) -> Scenario:
    """rc_car_640 shortened: its tunnel moved onto the straight the car starts on (the
    car's centre is inside at 9.6-11.1 s instead of 25.4 s), so a 9 s run covers a
    tunnel pass at 640x480 for a quarter of the cost."""
    tunnel = TunnelSpec(name="tunnel", position=(-0.5, 1.8), length_m=1.5)
    return sc.model_copy(update={"tunnels": [tunnel]})


# name: (follow seconds of the shortened run, how the scenario is shortened besides)
SHORT: dict[str, tuple[float, Callable[[Scenario], Scenario] | None]] = {
    "fast_car": (10.0, None),  # accelerates at 8 s, then a lap of tight turns
    "stop_go": (14.0, None),  # two stops and pull-aways
    "fast_drone": (10.0, None),
    "long_tunnel": (18.0, None),  # out of the 4 m tunnel at 21.1 s, turning away
    "two_tunnels": (23.0, None),  # out of the second tunnel at 27.1 s
    "twin_crossing": (23.0, None),  # the twin crosses at 26.4 s, the car is out at 26.9 s
    "twin_parked": (23.0, None),  # out of the tunnel at 26.9 s, beside the twin
    "rc_car_640": (9.0, _tunnel_on_the_first_straight),
}
FULL = [*SHORT, "rc_car"]

# Where the follower misses its bounds today (issue #10's follower as of this branch):
# the measured values, and the mark that keeps the test honest until it meets them
# (strict: an XPASS fails the suite, so the mark must then go). The bounds stay at the
# issue's targets.
NOT_YET_SHORT: dict[str, str] = {
    "fast_car": "measured target_in_view_fraction 0.873 (>= 0.95), tracking_error_mean_m "
                "0.86 m (<= 0.3) over the short run (rigid camera, 1 m corners at 2.8 m/s; "
                "docs/tracking.md, Limits)",
    "rc_car_640": "measured tracking_error_mean_m 0.295 m (<= 0.15) over the short run",
}
NOT_YET_FULL: dict[str, str] = {
    "fast_car": "measured tracking_error_mean_m 0.85 m (<= 0.3), target_in_view_fraction "
                "0.938 (>= 0.95) over the 40 s",
}


def _marks(name: str, not_yet: dict[str, str]) -> list[pytest.MarkDecorator]:
    if name in not_yet:
        return [pytest.mark.xfail(strict=True, reason=not_yet[name])]
    return []


_RUNS: dict[tuple[str, bool], RunResult] = {}


def _run(tmp_path_factory: pytest.TempPathFactory, name: str, short: bool) -> RunResult:
    key = (name, short)
    if key not in _RUNS:
        sc = load_scenario(name)
        duration = None
        if short:
            duration, shorten = SHORT[name]
            sc = shorten(sc) if shorten else sc
        out = Path(tmp_path_factory.mktemp(f"{name}-{'short' if short else 'full'}"))
        _RUNS[key] = run_scenario(sc, out, RunOptions(duration_s=duration, progress=False,
                                                      record=False))
    return _RUNS[key]


def _check(result: RunResult, scenario: Scenario) -> None:
    assert result.completed
    assert scenario.expectations, f"{scenario.scenario.name} ships without [expect] bounds"
    results = evaluate_expectations(scenario.expectations, result.summary)
    assert result.summary["passed"] is all(r.passed for r in results)
    failed = [" ".join(line.split())  # one line each: "FAIL metric <= x measured y"
              for line in format_expectations(results, failed_only=True).splitlines()[:-1]]
    assert not failed, f"{scenario.scenario.name}: " + "; ".join(failed)


@pytest.mark.parametrize("name", [pytest.param(n, marks=_marks(n, NOT_YET_SHORT))
                                  for n in SHORT])
def test_shortened_scenario_meets_its_bounds(tmp_path_factory: pytest.TempPathFactory,
                                             name: str) -> None:
    result = _run(tmp_path_factory, name, short=True)
    _check(result, load_scenario(name))


@pytest.mark.slow
@pytest.mark.parametrize("name", [pytest.param(n, marks=_marks(n, NOT_YET_FULL))
                                  for n in FULL])
def test_full_scenario_meets_its_bounds(tmp_path_factory: pytest.TempPathFactory,
                                        name: str) -> None:
    result = _run(tmp_path_factory, name, short=False)
    _check(result, load_scenario(name))


def test_the_shortened_runs_cover_their_event(tmp_path_factory: pytest.TempPathFactory
                                              ) -> None:
    """The tunnel scenarios' short runs include a tunnel pass that ended (so the
    reacquisition bound was tested), and the twin was in view at the crossing."""
    for name in ("long_tunnel", "two_tunnels", "twin_crossing", "twin_parked", "rc_car_640"):
        s = _run(tmp_path_factory, name, short=True).summary
        ended = [o for o in s["occlusions"] if o["end_s"] is not None]
        assert ended, f"{name}: no occlusion ended within the shortened run"
        assert all(o["hidden_by"] and o["hidden_by"].startswith("tunnel") for o in ended)
        assert max(o["end_s"] - o["start_s"] for o in ended) > 1.0  # really hidden a while
    two = _run(tmp_path_factory, "two_tunnels", short=True).summary
    assert {o["hidden_by"] for o in two["occlusions"]} == {"tunnel_west", "tunnel_east"}


def test_every_numeric_summary_key_can_be_bounded(tmp_path_factory: pytest.TempPathFactory
                                                  ) -> None:
    """expect.METRICS lists exactly the summary's numeric keys (docs/metrics.md too)."""
    s = _run(tmp_path_factory, "fast_car", short=True).summary
    skip = {"seed", "sim_duration_s", "wall_time_s"}  # run facts, not outcomes to bound
    numeric = {k for k, v in s.items() if isinstance(v, (int, float))
               and not isinstance(v, bool)} - skip
    assert numeric == set(METRICS)
    assert set(s["occlusion_stats"]) == set(NESTED_METRICS["occlusion_stats"])
    doc = (Path(__file__).resolve().parents[2] / "docs" / "metrics.md").read_text()
    assert all(f"`{k}`" in doc for k in [*METRICS, *(f"occlusion_stats.{k}" for k in
                                                      NESTED_METRICS["occlusion_stats"])])
