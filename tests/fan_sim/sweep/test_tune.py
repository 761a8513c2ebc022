"""fan tune: a few Optuna trials through the executor, a [servo] snippet that loads, a
study that resumes, a variant with an unknown field skipped."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest
import tomllib

from fan_core.config import ServoConfig
from fan_sim.sweep.executor import LocalExecutor
from fan_sim.sweep.spec import SweepError

optuna = pytest.importorskip("optuna")
pytest.importorskip("matplotlib")

from fan_sim.tune import load_tune, parse_tune, run_tune  # noqa: E402

TUNE = """
[tune]
name = "tiny"
scenarios = ["brick"]
seeds = [1]
heldout_seeds = [2]
duration_s = 2.0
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


def test_tune_writes_gains_report_and_resumes(spec_file: Callable[..., Path],
                                              tmp_path: Path) -> None:
    out = tmp_path / "tune"
    spec = load_tune(spec_file(TUNE.format(trials=2), "tune.toml"))
    report = run_tune(spec, out, LocalExecutor(workers=2, timeout_s=120.0), progress=False)
    text = report.read_text()
    assert "variant `p_gainless` was skipped: servo.no_such_gain" in text
    assert "valid: filter_cutoff_hz" in text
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
    more = load_tune(spec_file(TUNE.format(trials=3), "tune3.toml"))
    run_tune(more, out, LocalExecutor(workers=2, timeout_s=120.0), resume=True,
             progress=False)
    study = optuna.load_study(study_name="tiny:p", storage=f"sqlite:///{out / 'study.db'}")
    assert len(study.trials) == 3  # one more trial, the first two kept
    assert len(pd.read_csv(out / "trials.csv")) == 3


def test_an_objective_metric_that_no_summary_has_is_an_error(
        spec_file: Callable[..., Path], tmp_path: Path) -> None:
    text = TUNE.format(trials=1).replace("tracking_error_mean_m = 1.0", "no_such_metric = 1.0")
    spec = load_tune(spec_file(text, "bad.toml"))
    with pytest.raises(SweepError, match=r"\['no_such_metric'\] are not in the run summaries"):
        run_tune(spec, tmp_path / "t", LocalExecutor(workers=1), progress=False)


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
