"""The `[expect]` section: bounds parsed and checked at load, evaluated against a
summary, printed, and turned into `fan run`'s exit status."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from fan_sim import cli
from fan_sim.expect import (
    DEFAULT_EXPECT,
    Expectation,
    evaluate_expectations,
    expectation_summary,
    format_expectations,
    known_metrics,
    never_acquired_hint,
    parse_expect,
)
from fan_sim.scenario import ScenarioError, load_scenario

SUMMARY = {
    "completed": True,
    "tracking_error_mean_m": 0.25,
    "target_in_view_fraction": 0.97,
    "false_lock_frames": 3,
    "occlusion_stats": {"count": 2, "reacquired_after_s_max": 1.4,
                        "reacquired_after_s_mean": None},
}


@pytest.mark.parametrize("raw,op,value", [
    ("<= 0.3", "<=", 0.3), (">=0.95", ">=", 0.95), ("< 1e-2", "<", 0.01), (" > -1 ", ">", -1.0),
    ("== 4", "==", 4.0), (0, "==", 0.0), (2.5, "==", 2.5),
])
def test_bounds_parse(raw: object, op: str, value: float) -> None:
    (e,) = parse_expect({"tracking_error_mean_m": raw})
    assert (e.metric, e.op, e.value) == ("tracking_error_mean_m", op, value)


def test_nested_bounds_are_dotted() -> None:
    got = parse_expect({"occlusion_stats": {"reacquired_after_s_max": "<= 1.0", "count": ">= 1"}})
    assert got == (Expectation("occlusion_stats.reacquired_after_s_max", "<=", 1.0),
                   Expectation("occlusion_stats.count", ">=", 1.0))


@pytest.mark.parametrize("section,message", [
    ({"tracking_eror_mean_m": "<= 0.3"}, "unknown metric 'tracking_eror_mean_m'; known: "),
    ({"occlusion_stats": {"max": 1}}, "unknown metric 'occlusion_stats.max'; known in "),
    ({"occlusion_stats": "<= 1"}, "(a table: [expect.occlusion_stats])"),
    ({"frames": {"count": 1}}, "[expect.frames] is not a table of metrics"),
    ({"false_lock_frames": "= 0"}, "bound '= 0' is not '<op> <number>'"),
    ({"false_lock_frames": "<= zero"}, "is not '<op> <number>'"),
    ({"false_lock_frames": True}, "a bound is a number or a string"),
    ({"false_lock_frames": float("nan")}, "must be a finite number"),
])
def test_bad_sections_say_what_is_wrong(section: dict, message: str) -> None:
    with pytest.raises(ValueError) as err:
        parse_expect(section)
    assert message in str(err.value)


def test_unknown_metric_in_a_file_names_file_field_and_known_metrics(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    text = Path(load_scenario("brick").source).read_text()
    path.write_text(text + '\n[expect]\ntracking_eror_mean_m = "<= 0.3"\n')
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert str(path) in msg and "expect: unknown metric 'tracking_eror_mean_m'" in msg
    assert all(m in msg for m in known_metrics())
    assert cli.main(["check", str(path)]) == cli.EXIT_USAGE


def test_evaluate_against_a_summary() -> None:
    expect = parse_expect({
        "tracking_error_mean_m": "<= 0.3", "target_in_view_fraction": ">= 0.98",
        "false_lock_frames": 0, "lost_time_s": "<= 1",  # lost_time_s absent: not measured
        "occlusion_stats": {"reacquired_after_s_max": "<= 1.0",
                            "reacquired_after_s_mean": "<= 1.0", "count": ">= 1"}})
    results = {r.metric: r for r in evaluate_expectations(expect, SUMMARY)}
    assert [m for m, r in results.items() if not r.passed] == [
        "target_in_view_fraction", "false_lock_frames", "occlusion_stats.reacquired_after_s_max"]
    assert results["tracking_error_mean_m"].measured == 0.25
    assert results["false_lock_frames"].bound == "== 0"
    assert results["lost_time_s"].measured is None and results["lost_time_s"].passed
    assert results["occlusion_stats.reacquired_after_s_mean"].passed  # None: not measured
    verdict = expectation_summary(expect, SUMMARY)
    assert verdict["passed"] is False and len(verdict["expectations"]) == 7
    assert verdict["expectations"][2] == {"metric": "false_lock_frames", "bound": "== 0",
                                          "measured": 3.0, "passed": False}


def test_a_run_that_did_not_complete_fails_even_without_bounds() -> None:
    assert expectation_summary((), {"completed": True}) == {"expectations": [], "passed": True}
    (result,) = evaluate_expectations((), {"completed": False})
    assert result.metric == "completed" and not result.passed
    assert "did not complete" in format_expectations([result])


def test_format_lists_each_bound_with_its_measured_value() -> None:
    results = evaluate_expectations(parse_expect({
        "tracking_error_mean_m": "<= 0.3", "false_lock_frames": 0}), SUMMARY)
    text = format_expectations(results)
    lines = text.splitlines()
    assert lines[0].startswith("PASS  tracking_error_mean_m <= 0.3") and "measured 0.25" in lines[0]
    assert lines[1].startswith("FAIL  false_lock_frames == 0") and "measured 3" in lines[1]
    assert lines[-1] == "expectations: 1 failed (2 checked)"
    quiet = format_expectations(results, failed_only=True).splitlines()
    assert len(quiet) == 2 and quiet[0].startswith("FAIL")


def test_fan_run_prints_the_bounds_and_exits_1_when_one_fails(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A 1 s run of the brick with a bound it cannot meet and one it meets."""
    path = tmp_path / "brick_expect.toml"
    text = Path(load_scenario("brick").source).read_text()
    path.write_text(text + '\n[expect]\ntracking_error_mean_m = "<= 0.0001"\n'
                           'false_lock_frames = 0\n')
    out = tmp_path / "out"
    code = cli.main(["run", str(path), "--duration", "1", "--no-record", "--quiet",
                     "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == cli.EXIT_FAILURE
    assert "FAIL  tracking_error_mean_m <= 0.0001" in printed
    assert "PASS" not in printed  # --quiet: only what failed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True and summary["passed"] is False
    assert [e["passed"] for e in summary["expectations"]] == [False, True]
    assert summary["expectations"][0]["measured"] == pytest.approx(
        summary["tracking_error_mean_m"])


def test_a_scenario_without_expect_is_held_to_the_defaults(tmp_path: Path) -> None:
    brick = load_scenario("brick")  # ships without an [expect] section
    assert brick.expect_source == "defaults"
    assert brick.expectations == parse_expect(DEFAULT_EXPECT)
    assert {e.metric for e in brick.expectations} >= {
        "target_in_view_fraction", "tracked_fraction", "lost_longest_s", "false_lock_frames",
        "occlusion_stats.never_reacquired"}
    path = tmp_path / "no_bounds.toml"
    path.write_text(Path(brick.source).read_text() + "\n[expect]\n")  # empty: no bounds
    mine = load_scenario(path)
    assert mine.expect_source == "scenario" and mine.expectations == ()


@pytest.mark.parametrize("change,failed", [
    ({}, []),
    ({"tracked_fraction": 0.54, "lost_longest_s": 13.6},  # the target in view, not followed
     ["tracked_fraction", "lost_longest_s"]),
    ({"false_lock_frames": 120}, ["false_lock_frames"]),  # a look-alike took the track
    ({"target_in_view_fraction": 0.4}, ["target_in_view_fraction"]),  # it outran the drone
    ({"occlusion_stats": {"count": 2, "never_reacquired": 1, "reacquired_after_s_max": 9.0}},
     ["occlusion_stats.never_reacquired", "occlusion_stats.reacquired_after_s_max"]),
])
def test_the_default_bounds_fail_a_follow_that_lost_or_mistook_the_target(
        change: dict, failed: list[str]) -> None:
    good = {"completed": True, "target_in_view_fraction": 1.0, "tracked_fraction": 0.98,
            "lost_longest_s": 0.6, "false_lock_frames": 0, "tracking_error_mean_m": 2.0,
            "occlusion_stats": {"count": 1, "never_reacquired": 0,
                                "reacquired_after_s_max": 0.4}}
    results = evaluate_expectations(parse_expect(DEFAULT_EXPECT), {**good, **change})
    assert [r.metric for r in results if not r.passed] == failed


def test_fan_run_fails_a_lost_follow_of_a_scenario_without_bounds(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A car that drives out of the image at 2 m/s, a follower held to 0.05 m/s: no
    [expect] section, and still `fan run` exits 1 and says why."""
    text = Path(load_scenario("brick").source).read_text()
    head, _, _ = text.partition("[targets.motion]")
    path = tmp_path / "outrun.toml"
    path.write_text(head.replace('kind = "brick"', 'kind = "rc_car"') + (
        '[targets.motion]\ntype = "path"\nspeed_mps = 2.0\nstart_s = 6.0\nclosed = false\n'
        'waypoints = [[0.0, 0.0], [30.0, 0.0]]\n\n[perception]\ntarget_label = "brick"\n\n'
        '[[perception.queries]]\nlabel = "brick"\nkind = "click"\non = "brick"\n\n'
        '[[perception.queries]]\nlabel = "ground"\nkind = "click"\npixel = [40.0, 40.0]\n\n'
        '[servo]\nmax_speed_mps = 0.05\n'))
    out = tmp_path / "out"
    code = cli.main(["run", str(path), "--duration", "6", "--no-record", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == cli.EXIT_FAILURE
    assert "fan's defaults" in printed and "FAIL  target_in_view_fraction >= 0.9" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["expect_source"] == "defaults" and summary["passed"] is False
    assert summary["target_in_view_fraction"] < 0.9


def test_fan_run_says_what_to_check_when_the_target_was_never_acquired(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The brick named by an example image of something else (a plain green patch): in
    view all along, never followed; `fan run` exits 1 and names the query to check."""
    cv2.imwrite(str(tmp_path / "green.png"), np.full((20, 20, 3), (40, 200, 40), np.uint8))
    text = Path(load_scenario("brick").source).read_text()
    head, _, _ = text.partition("[[perception.queries]]")
    path = tmp_path / "wrong_example.toml"
    path.write_text(head + '[[perception.queries]]\nlabel = "brick"\nkind = "image"\n'
                    'image = "green.png"\n\n[[perception.queries]]\nlabel = "ground"\n'
                    'kind = "click"\npixel = [40.0, 40.0]\n')
    code = cli.main(["run", str(path), "--duration", "2", "--no-record", "--quiet",
                     "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == cli.EXIT_FAILURE
    assert "the target was never acquired (in view 100% of the visible time" in err
    assert "its image query matched nothing" in err and "alpha (now 0.6)" in err


@pytest.mark.parametrize("states,in_view,kind,hint", [
    ({"acquire": 60}, 1.0, "click", "a click on the target"),
    ({"acquire": 60}, 0.5, None, "the click or box that names the target"),
    ({"acquire": 30, "follow": 30}, 1.0, "image", None),  # followed for a while
    ({"acquire": 60}, 0.0, "image", None),  # never in view: nothing to acquire
])
def test_the_never_acquired_hint(states: dict, in_view: float, kind: str | None,
                                 hint: str | None) -> None:
    summary = {"frames": 60, "follower_states": states, "target_in_view_fraction": in_view}
    got = never_acquired_hint(summary, kind, 0.6)
    assert (got is None) if hint is None else (got is not None and hint in got)
