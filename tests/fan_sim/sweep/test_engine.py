"""Running a sweep: the table and its columns, failed and timed-out points, resume,
determinism, and the command line's answers to bad input."""

from __future__ import annotations

import json
import multiprocessing
import shutil
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest

from fan_sim.cli import main
from fan_sim.sweep.engine import SweepOutcome, run_sweep
from fan_sim.sweep.executor import LocalExecutor
from fan_sim.sweep.spec import SweepError, SweepSpec, load_sweep
from fan_sim.sweep.table import JOURNAL, NONDETERMINISTIC, read_journal

OUT_OF_VIEW = "[30.0, 30.0]"


def _table(outcome: SweepOutcome) -> pd.DataFrame:
    assert outcome.table is not None
    return pd.read_parquet(outcome.table)


def test_table_has_a_row_per_point_with_axes_metrics_and_status(tiny_sweep: SweepOutcome
                                                                ) -> None:
    assert (tiny_sweep.total, tiny_sweep.ran, tiny_sweep.skipped) == (4, 4, 0)
    assert tiny_sweep.failed == 2
    table = _table(tiny_sweep)
    assert list(table["index"]) == [0, 1, 2, 3]
    head = ["index", "point_id", "base", "servo.kp", "vehicle.start", "seed", "controller",
            "status", "error", "run_dir", "elapsed_s", "node"]
    assert list(table.columns[:len(head)]) == head
    for metric in ("tracking_error_mean_m", "following_error_mean_m", "detection_tp",
                   "mask_iou_mean", "frames", "occlusions_n", "follower_states.follow"):
        assert metric in table.columns
    csv = pd.read_csv(tiny_sweep.out_dir / "results.csv")
    assert list(csv.columns) == list(table.columns) and len(csv) == 4

    ok = table[table["status"] == "ok"]
    assert sorted(ok["servo.kp"]) == [1.0, 2.5]
    assert (ok["vehicle.start"] == "[0.0, -0.5]").all()
    assert ok["error"].isna().all()
    # 1 s of following at 30 Hz; the brick stays in view and is tracked.
    assert ok["frames"].between(28, 31).all()
    assert (ok["tracking_error_mean_m"] < 1.0).all()
    assert (ok["detection_tp"] >= 0.8 * ok["frames"]).all()
    assert (ok["seed"] == 7).all() and (ok["controller"] == "p").all()

    failed = table[table["status"] == "failed"]
    assert (failed["vehicle.start"] == OUT_OF_VIEW).all()
    assert failed["error"].str.contains("query 'brick'.*not in the camera's view",
                                        regex=True).all()
    assert failed["tracking_error_mean_m"].isna().all()


def test_failed_points_keep_their_log_and_ok_points_their_run(tiny_sweep: SweepOutcome
                                                             ) -> None:
    table = _table(tiny_sweep)
    for _, row in table.iterrows():
        run = Path(row["run_dir"])
        assert run.parent == tiny_sweep.out_dir / "points" and run.name == row["point_id"]
        assert json.loads((run / "point.json").read_text())["point_id"] == row["point_id"]
        assert not (run / "recording.rrd").exists()  # sweeps do not record by default
        if row["status"] == "failed":
            assert "Traceback" in (run / "log.txt").read_text()
        else:
            summary = json.loads((run / "summary.json").read_text())
            assert summary["tracking_error_mean_m"] == pytest.approx(
                row["tracking_error_mean_m"])


def test_timed_out_points_are_killed_and_recorded(tiny_spec: SweepSpec, tmp_path: Path
                                                  ) -> None:
    outcome = run_sweep(tiny_spec, tmp_path / "sweep",
                        LocalExecutor(workers=2, timeout_s=0.3), progress=False)
    table = _table(outcome)
    assert outcome.failed == 4 and len(table) == 4
    assert (table["error"] == "timed out after 0.3 s").all()
    assert table["elapsed_s"].between(0.3, 10.0).all()
    assert not multiprocessing.active_children()  # every point's process was killed


def test_resume_runs_only_the_rest(tiny_sweep: SweepOutcome, tiny_spec: SweepSpec,
                                   tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    shutil.copytree(tiny_sweep.out_dir, out)
    journal = out / JOURNAL
    lines = journal.read_text().splitlines()
    dropped = json.loads(lines[0])["point_id"]
    # An interrupted sweep: one point's line missing, a torn line at the end.
    journal.write_text("\n".join(lines[1:]) + '\n{"point_id": "tor')
    with pytest.raises(SweepError, match="already holds a sweep; pass --resume"):
        run_sweep(tiny_spec, out, LocalExecutor(2), progress=False)
    again = run_sweep(tiny_spec, out, LocalExecutor(2), resume=True, progress=False)
    assert (again.ran, again.skipped, again.total) == (1, 3, 4)
    records = read_journal(journal)
    assert len(records) == 4 and records[dropped]["status"] in ("ok", "failed")
    retried = run_sweep(tiny_spec, out, LocalExecutor(2), resume=True, retry_failed=True,
                        progress=False)
    assert (retried.ran, retried.skipped) == (2, 2)  # the two failed points, again
    assert len(_table(retried)) == 4


def test_same_spec_same_table(tiny_sweep: SweepOutcome, tiny_spec: SweepSpec,
                              tmp_path: Path) -> None:
    second = run_sweep(tiny_spec, tmp_path / "again", LocalExecutor(workers=2),
                       progress=False)
    a, b = _table(tiny_sweep), _table(second)
    keep = [c for c in a.columns if c not in NONDETERMINISTIC]
    assert keep == [c for c in b.columns if c not in NONDETERMINISTIC]
    pd.testing.assert_frame_equal(a[keep], b[keep])
    assert a["tracking_error_mean_m"].notna().sum() == 2


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_answers_bad_input_with_one_message(spec_file: Callable[..., Path],
                                                tiny_sweep: SweepOutcome,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    spec = spec_file()
    code, out, _ = _cli(["sweep", str(spec), "--dry-run"], capsys)
    assert code == 0 and out.strip().endswith("4 points") and len(out.splitlines()) == 5
    bad = spec_file('[sweep]\nname = "t"\nscenarios = ["brick"]\n[axes]\n"servo.kq" = [1]\n',
                    "bad.toml")
    for argv, expected in [
        (["sweep", str(bad)], "no field 'kq' at servo"),
        (["sweep", str(spec), "--out", str(tiny_sweep.out_dir)], "already holds a sweep"),
        (["sweep", str(spec), "--workers", "0", "--out", str(spec.parent / "new")],
         "--workers must be >= 1"),
        (["sweep", str(spec), "--timeout", "-1"], "--timeout must be > 0"),
        (["plot", str(spec.parent)], "holds no run"),
    ]:
        code, _, err = _cli(argv, capsys)
        assert code == 2, argv
        assert err.startswith("fan: ") and expected in err and "Traceback" not in err, err
    journal = read_journal(tiny_sweep.out_dir / JOURNAL)
    assert len(journal) == 4  # the refused sweep left the existing one as it was


def test_spec_must_validate_before_anything_runs(spec_file: Callable[..., Path],
                                                 tmp_path: Path) -> None:
    with pytest.raises(SweepError):
        load_sweep(spec_file('[sweep]\nname = "t"\nscenarios = ["brick"]\n[axes]\n'
                             '"vehicle.altitude_m" = [4.0, 1000.0]\n'))
    assert not (tmp_path / "runs").exists()
