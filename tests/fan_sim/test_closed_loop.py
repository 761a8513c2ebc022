"""Closed-loop following in the simulator: the acceptance tests of the follower.

Each run is shared by the tests that read its summary (module-scoped fixtures). The
default scenario is shortened to include its first tunnel pass (the car is inside at
25.4-26.9 s, following starts at about 6 s); the full-length runs are marked slow.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from fan_sim.expect import evaluate_expectations
from fan_sim.runner import RunOptions, RunResult, run_scenario
from fan_sim.scenario import load_scenario
from fan_testing.examples import named_by_example

# Follow long enough for the car to leave the tunnel and be reacquired.
TUNNEL_PASS_S = 24.0


def _run(tmp_path_factory: pytest.TempPathFactory, name: str, **options: object) -> RunResult:
    out = tmp_path_factory.mktemp(f"{name}-{options.get('controller', 'default')}")
    opts = RunOptions(progress=False, record=False, **options)  # type: ignore[arg-type]
    return run_scenario(load_scenario(name), Path(out), opts)


@pytest.fixture(scope="module")
def car_p(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    return _run(tmp_path_factory, "rc_car", controller="p", duration_s=TUNNEL_PASS_S)


@pytest.fixture(scope="module")
def car_pid(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    return _run(tmp_path_factory, "rc_car", controller="pid", duration_s=TUNNEL_PASS_S)


def _tunnel_passes(summary: dict) -> list[dict]:
    return [o for o in summary["occlusions"] if o["end_s"] is not None]


def test_car_followed_with_p(car_p: RunResult) -> None:
    s = car_p.summary
    assert car_p.completed
    assert s["following_error_mean_m"] <= 0.30
    assert s["detection_fp"] == 0
    assert s["target_in_view_fraction"] >= 0.9


def test_car_reacquired_after_tunnel(car_p: RunResult, car_pid: RunResult) -> None:
    for result in (car_p, car_pid):
        passes = _tunnel_passes(result.summary)
        assert len(passes) >= 1, "the shortened run must include a tunnel pass"
        for occlusion in passes:
            assert occlusion["end_s"] - occlusion["start_s"] > 1.0  # really hidden a while
            assert occlusion["reacquired_after_s"] is not None
            assert occlusion["reacquired_after_s"] <= 1.0


def test_default_scenario_meets_its_bounds_over_a_tunnel_pass(car_p: RunResult) -> None:
    """rc_car's own [expect] section (issue #10: with feedforward, tracking error mean
    <= 0.15 m), on the shortened run; the controller is the scenario's own, p."""
    sc = load_scenario("rc_car")
    assert sc.servo.kind == "p" and sc.servo.feedforward and sc.expectations
    results = evaluate_expectations(sc.expectations, car_p.summary)
    failed = [f"{r.metric} {r.bound}: {r.measured}" for r in results if not r.passed]
    assert not failed, failed


def test_p_and_pid_with_feedforward_both_meet_the_bound(car_p: RunResult,
                                                        car_pid: RunResult) -> None:
    """With feedforward (the default) the target's velocity is in the command, so the
    integral has little left to do: both controllers track within the default
    scenario's 0.15 m (PID is compared with P without feedforward, -m slow)."""
    for result in (car_p, car_pid):
        assert result.summary["detection_fp"] == 0
        assert result.summary["tracking_error_mean_m"] <= 0.15


@pytest.mark.slow
def test_pid_tracks_closer_than_p_without_feedforward(tmp_path: Path) -> None:
    """Without feedforward the P controller lags by v / kp; PID's integral removes most
    of that lag."""
    errors = {}
    for kind in ("p", "pid"):
        sc = load_scenario("rc_car")
        sc = sc.model_copy(update={"servo": sc.servo.model_copy(
            update={"kind": kind, "feedforward": False})})
        result = run_scenario(sc, tmp_path / kind, RunOptions(
            duration_s=TUNNEL_PASS_S, progress=False, record=False))
        assert result.summary["detection_fp"] == 0
        errors[kind] = result.summary["tracking_error_mean_m"]
    assert errors["pid"] < errors["p"]


def test_summary_has_the_documented_keys(car_p: RunResult) -> None:
    keys = {"scenario", "seed", "sim_duration_s", "wall_time_s", "real_time_factor",
            "following_error_mean_m", "tracking_error_mean_m", "tracking_error_p95_m",
            "target_in_view_fraction", "detection_tp", "detection_fp", "mask_iou_mean",
            "occlusions"}
    assert keys <= set(car_p.summary)
    assert (car_p.out_dir / "summary.json").is_file()
    assert car_p.summary["detection_tp"] > 0.8 * car_p.summary["frames"]


@pytest.mark.parametrize("name,duration",
                         [("drone", 20.0), ("brick", 20.0), ("distractors", 26.0)])
def test_other_targets_followed(tmp_path_factory: pytest.TempPathFactory, name: str,
                                duration: float) -> None:
    result = _run(tmp_path_factory, name, duration_s=duration)
    s = result.summary
    assert result.completed
    assert s["detection_fp"] == 0
    assert s["following_error_mean_m"] <= 0.30
    assert s["target_in_view_fraction"] >= 0.9
    # The scenario's own [expect] bounds (brick ships none), on the same run.
    failed = [e for e in s["expectations"] if not e["passed"]]
    assert s["passed"] and not failed, failed


@pytest.mark.parametrize("with_mask", [True, False])
def test_a_car_named_by_an_example_image_among_lookalikes(tmp_path: Path,
                                                          with_mask: bool) -> None:
    """`distractors` with the car given as a crop of it from elsewhere (3 m up, turned 30
    degrees, 6 px of ground around it) instead of a click: no click says where it is, and
    a red box and a blue car are in view as following starts. Taken by its cells'
    similarity the red box was followed (5.2 m, 1200 false-lock frames over the run); the
    crop pooled whole, ground and all, took the blue car."""
    sc = named_by_example(load_scenario("distractors"), tmp_path, with_mask)
    s = run_scenario(sc, tmp_path / "run", RunOptions(duration_s=14.0, progress=False,
                                                      record=False)).summary
    assert s["false_lock_frames"] == 0
    assert s["tracking_error_mean_m"] <= 0.3  # 0.16 m: the approach counts
    assert s["target_in_view_fraction"] >= 0.99


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["p", "pid"])
def test_full_default_scenario(tmp_path_factory: pytest.TempPathFactory, controller: str
                               ) -> None:
    result = _run(tmp_path_factory, "rc_car", controller=controller)
    s = result.summary
    passes = _tunnel_passes(s)
    assert len(passes) == 2
    assert all(o["reacquired_after_s"] is not None and o["reacquired_after_s"] <= 1.0
               for o in passes)
    assert s["detection_fp"] == 0
    assert s["following_error_mean_m"] <= 0.30


def test_human_in_the_loop_redetection(tmp_path: Path) -> None:
    """Tracking level "human": the simulated operator clicks on the car 0.5 s after it
    leaves the tunnel; following resumes from that click."""
    sc = load_scenario("rc_car")
    sc = sc.model_copy(update={"tracking": sc.tracking.model_copy(
        update={"redetection": "human"})})
    result = run_scenario(sc, tmp_path, RunOptions(duration_s=TUNNEL_PASS_S, progress=False,
                                                   record=False))
    s = result.summary
    assert s["operator_clicks"] >= 1
    (occlusion,) = _tunnel_passes(s)
    assert occlusion["reacquired_after_s"] is not None
    assert 0.5 <= occlusion["reacquired_after_s"] <= 1.0
    assert s["detection_fp"] == 0


# twin_crossing: two moving targets, a visibility-based occlusion log and the new metrics.
@pytest.mark.parametrize("name", ["rc_car", "drone", "brick", "distractors", "live_click",
                                  "twin_crossing"])
def test_closed_loop_is_deterministic(tmp_path: Path, name: str) -> None:
    """The same scenario and seed give the same run: every metric, to the last bit."""
    runs = [run_scenario(load_scenario(name), tmp_path / str(k),
                         RunOptions(duration_s=3.0, progress=False, record=False, land=False))
            for k in range(2)]
    a, b = ({k: v for k, v in r.summary.items() if k not in ("wall_time_s", "real_time_factor")}
            for r in runs)
    assert a == b
    assert a["frames"] == 90


def test_a_hung_run_is_stopped_by_the_wall_clock_watchdog(tmp_path: Path) -> None:
    from fan_core.mission import MissionError

    started = time.perf_counter()
    with pytest.raises(MissionError, match="wall-clock watchdog of 0.3 s while trying to"):
        run_scenario(load_scenario("rc_car"), tmp_path, RunOptions(
            duration_s=20.0, progress=False, record=False, watchdog_s=0.3))
    assert time.perf_counter() - started < 3.0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["completed"] is False and "watchdog" in summary["error"]
    assert summary["sim_duration_s"] < 10.0  # of 6 s climbing and 20 s following


def test_a_run_whose_simulated_time_stops_ends_with_an_error(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """MuJoCo resets unstable physics (here a NaN start, which validation also refuses)
    and time stays at one step: the take-off deadline alone would never fire."""
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the warnings to MUJOCO_LOG.TXT here
    from fan_sim import runner
    from fan_sim.frame_source import SimulationStuck

    # Past validation, which refuses the NaN (run_scenario validates the options again).
    monkeypatch.setattr(runner, "apply_options", lambda scenario, options: scenario)

    sc = load_scenario("rc_car")
    bad = sc.model_copy(update={"vehicle": sc.vehicle.model_copy(
        update={"start": (float("nan"), 0.0)})})
    with pytest.raises(SimulationStuck, match="simulated time stopped advancing"):
        run_scenario(bad, tmp_path, RunOptions(progress=False, record=False))
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["completed"] is False and summary["sim_duration_s"] < 0.01


def test_px4_is_found_through_its_entry_point(monkeypatch: pytest.MonkeyPatch,
                                              tmp_path: Path) -> None:
    from importlib.metadata import EntryPoint

    from fan_sim import runner

    def fake_entry_points(group: str) -> list[EntryPoint]:
        assert group == "fan.vehicles"
        return [EntryPoint(name="px4", value="collections:OrderedDict", group=group)]

    monkeypatch.setattr(runner, "entry_points", fake_entry_points)
    from collections import OrderedDict

    assert runner.vehicle_session_factory("px4") is OrderedDict
    # Without it: a clear error before anything is written.
    monkeypatch.setattr(runner, "entry_points", lambda group: [])
    out = tmp_path / "out"
    with pytest.raises(runner.VehicleUnavailable, match="pip install -e"):
        run_scenario(load_scenario("rc_car"), out, RunOptions(vehicle="px4", progress=False))
    assert not out.exists()


def test_fan_sim_never_imports_sitl() -> None:
    """PX4 comes in through the fan.vehicles entry point, so fan_sim works without sitl."""
    import ast

    import fan_sim

    root = Path(fan_sim.__file__).parent
    offenders = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[0] == "sitl"]
    assert offenders == []
