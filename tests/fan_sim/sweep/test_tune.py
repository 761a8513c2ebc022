"""fan tune: a few Optuna trials through the executor, a [servo] snippet that loads, a
variant with an unknown field skipped, a study that resumes (slow)."""

from __future__ import annotations

import re
import tomllib
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest

from fan_core.config import ServoConfig
from fan_sim.sweep.executor import LocalExecutor
from fan_sim.sweep.spec import SweepError

optuna = pytest.importorskip("optuna")
pytest.importorskip("matplotlib")

from fan_sim.tune import (  # noqa: E402
    DEFAULT_WEIGHTS,
    Objective,
    load_tune,
    parse_tune,
    run_tune,
)

TUNE = """
[tune]
name = "tiny"
scenarios = ["brick"]
seeds = [1]
heldout_seeds = [2]
duration_s = 1.0
trials = {trials}
batch = 2
timeout_s = 120.0

[objective]
tracking_error_mean_m = 1.0

[[variants]]
name = "p"
set = {{ "servo.kind" = "p" }}
space = {{ "servo.kp" = {{ range = [0.5, 3.0], log = true }} }}

[[variants]]
name = "p_gainless"
set = {{ "servo.kind" = "p", "servo.no_such_gain" = 1.0 }}
space = {{ "servo.kp" = {{ range = [0.5, 3.0] }} }}
"""


def test_tune_writes_gains_and_a_report(spec_file: Callable[..., Path],
                                              tmp_path: Path) -> None:
    out = tmp_path / "tune"
    spec = load_tune(spec_file(TUNE.format(trials=2), "tune.toml"))
    report = run_tune(spec, out, LocalExecutor(workers=2, timeout_s=120.0), progress=False)
    text = report.read_text()
    assert "variant `p_gainless` was skipped: servo.no_such_gain" in text
    assert re.search(r"valid: [^\n]*\bfilter_cutoff_hz\b[^\n]*\bkp\b", text), text
    study = optuna.load_study(study_name="tiny:p", storage=f"sqlite:///{out / 'study.db'}")
    assert [t.state.name for t in study.trials] == ["COMPLETE", "COMPLETE"]
    best = study.best_trial
    assert 0.5 <= best.params["servo.kp"] <= 3.0
    assert best.value == pytest.approx(best.user_attrs["tracking_error_mean_m"])
    assert 0.0 < best.value < 1.5

    servo = ServoConfig.model_validate(tomllib.loads((out / "p_servo.toml").read_text())["servo"])
    assert servo.kind == "p" and servo.kp == pytest.approx(best.params["servo.kp"], rel=1e-5)
    assert tomllib.loads((out / "best_servo.toml").read_text())["servo"]["kind"] == "p"

    heldout = pd.read_csv(out / "heldout.csv")
    assert list(heldout["variant"]) == ["untuned", "p"]
    assert (heldout["failed"] == 0).all() and heldout["heldout_objective"].notna().all()
    for name in ("study.png", "heldout.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
        assert (out / name).stat().st_size > 10_000

    with pytest.raises(SweepError, match="already holds a study"):
        run_tune(spec, out, LocalExecutor(workers=2), progress=False)


@pytest.mark.slow
def test_a_study_resumes(spec_file: Callable[..., Path], tmp_path: Path) -> None:
    out = tmp_path / "tune"
    run_tune(load_tune(spec_file(TUNE.format(trials=1), "one.toml")), out,
             LocalExecutor(workers=2, timeout_s=120.0), progress=False)
    with pytest.raises(SweepError, match="holds no study"):
        run_tune(load_tune(spec_file(TUNE.format(trials=2), "two.toml")), tmp_path / "new",
                 LocalExecutor(workers=2), resume=True, progress=False)
    run_tune(load_tune(spec_file(TUNE.format(trials=2), "two.toml")), out,
             LocalExecutor(workers=2, timeout_s=120.0), resume=True, progress=False)
    study = optuna.load_study(study_name="tiny:p", storage=f"sqlite:///{out / 'study.db'}")
    assert [t.state.name for t in study.trials] == ["COMPLETE", "COMPLETE"]  # one more
    assert len(pd.read_csv(out / "trials.csv")) == 2


def test_objective_metrics_are_checked_against_a_summary() -> None:
    summary = {"tracking_error_mean_m": 0.5, "detection_fp": 2, "completed": True,
               "follower_states": {"follow": 50, "lost": 10},
               "occlusions": [{"start_s": 1.0, "end_s": 2.0, "reacquired_after_s": 0.3}]}
    explicit = Objective({"no_such_metric": 1.0, "tracking_error_mean_m": 1.0}, True)
    with pytest.raises(SweepError, match=r"\['no_such_metric'\] are not in the run summ"):
        explicit.settle(summary, "tune.toml")
    defaults = Objective(dict(DEFAULT_WEIGHTS), False)
    defaults.settle(summary, "tune.toml")
    assert defaults.weights == {"tracking_error_mean_m": 1.0}  # the others left out
    assert len(defaults.notes) == 2 and "lost_time_s" in defaults.notes[0]
    flat = Objective({"tracking_error_mean_m": 1.0, "follower_states.lost": 0.01,
                      "follower_states.acquire": 1.0, "reacquired_after_max_s": 2.0}, True)
    flat.settle(summary, "tune.toml")  # table column names work, a state never entered too
    other = dict(summary, tracking_error_mean_m=0.7, follower_states={"follow": 60})
    # means over the two points: 0.6 m, 5 lost frames, 0 acquire frames, 0.3 s
    assert flat.value([summary, other]) == pytest.approx(0.6 + 0.05 + 0.0 + 0.6)


@pytest.mark.parametrize("edit,expected", [
    (("trials = 2", "trials = 0"), "tune.trials"),
    (("heldout_seeds = [2]", "heldout_seeds = [1]"), "also training seeds"),
    (('name = "p"\n', 'name = "p_gainless"\n'), "variant names must be unique"),
    (("[objective]\ntracking_error_mean_m = 1.0", "[objective]"), "[objective] is empty"),
    (('"servo.kp" = { range = [0.5, 3.0], log = true }', '"servo.kp" = { range = [0.0, 3.0], '
      'log = true }'), "a log range needs min > 0"),
])
def test_invalid_tune_files(edit: tuple[str, str], expected: str) -> None:
    text = TUNE.format(trials=2).replace(*edit)
    assert text != TUNE.format(trials=2)
    with pytest.raises(SweepError, match="tune.toml") as err:
        parse_tune(tomllib.loads(text), "tune.toml")
    assert expected in str(err.value)
