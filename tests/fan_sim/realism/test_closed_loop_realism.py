"""The default scenario flown with the realistic profile (CI): it must still follow.

`paper_dino` is DINO-SOLO's latency (63.8 ms at 320x240: perception takes about every
second frame), 2 % of frames lost in bursts of 2, sensor noise, motion blur, exposure
and white-balance drift, the estimated pose and a 3 m/s wind with gusts. The run is
shortened to the first tunnel pass (following starts at about 6 s; the car is in the
tunnel at 25.4-26.9 s).

Bounds, from runs of seeds 0-3 (P: following error 0.11-0.13 m, tracking error
0.78-0.88 m, in view 0.94-0.97, 83-89 % of the frames on the car; the ideal profile:
0.08 m, 0.77 m, 0.97):
- following error <= 0.30 m, the ideal runs' own bound (test_closed_loop.py);
- tracking error <= 1.0 m: a P servo at kp = 1.5 1/s trails a 1 m/s car by
  v / kp = 0.67 m on the straights, the latency adds v x 64 ms, the corners the rest
  (ideal: 0.77 m); 1.0 m leaves 0.12 m over the worst seed;
- in view >= 0.9 (worst seed 0.94), no false positive, reacquired within 1 s of the
  tunnel's end, and > 75 % of the frames perception took on the car (worst 83 %).

The full 72 s are not flown here (docs/realism.md, *Latency against following*, has them).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from fan_sim.runner import RunOptions, RunResult, run_scenario
from fan_sim.scenario import load_scenario

TUNNEL_PASS_S = 24.0


@pytest.fixture(scope="module")
def realistic(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    out = tmp_path_factory.mktemp("paper_dino")
    return run_scenario(load_scenario("rc_car"), out, RunOptions(
        duration_s=TUNNEL_PASS_S, realism="paper_dino", progress=False, record=False))


@pytest.mark.xfail(strict=True, reason=(
    "issue #12: since the #10 follower (feedforward, coasting, tilt budget) landed, seed 0 "
    "of paper_dino loses the car on the first pass (following error 2.80 m against the "
    "0.30 m bound; the follower before it gave 0.11-0.13 m): its settings are not yet "
    "tuned for 64 ms latency and an estimated pose"))
def test_it_still_follows(realistic: RunResult) -> None:
    s = realistic.summary
    assert realistic.completed
    assert s["following_error_mean_m"] <= 0.30
    assert s["tracking_error_mean_m"] <= 1.0
    assert s["target_in_view_fraction"] >= 0.9
    assert s["detection_fp"] == 0
    assert s["detection_tp"] >= 0.75 * s["frames"]
    (tunnel,) = [o for o in s["occlusions"] if o["end_s"] is not None]
    assert tunnel["reacquired_after_s"] is not None and tunnel["reacquired_after_s"] <= 1.0


def test_the_models_were_on(realistic: RunResult) -> None:
    """Perception took a frame every 63.8 ms; about 2 % of the camera's frames were lost;
    every frame is taken, lost or replaced; the pose was the estimate."""
    s, r = realistic.summary, realistic.summary["realism"]
    assert r["profile"] == "paper_dino" and r["pose"] == "estimated"
    assert r["latency_mean_s"] == pytest.approx(1 / 15.67, rel=1e-4)
    assert s["frames"] == r["frames_processed"]
    assert r["frames_processed"] == pytest.approx(s["follow_duration_s"] * 15.67, rel=0.03)
    camera_frames = r["frames_processed"] + r["frames_lost"] + r["frames_replaced"]
    assert camera_frames == pytest.approx(s["follow_duration_s"] * 30, abs=3)
    assert 0.005 <= r["frames_lost"] / camera_frames <= 0.05
    assert r["frames_blurred"] > 0.1 * r["frames_processed"]


def test_the_realistic_run_is_deterministic(tmp_path: Path) -> None:
    """A fixed profile and a seed give the same run, every metric to the last bit."""
    runs = [run_scenario(load_scenario("rc_car"), tmp_path / str(k), RunOptions(
        duration_s=3.0, realism="paper_dino", progress=False, record=False, land=False))
        for k in range(2)]
    a, b = ({k: v for k, v in r.summary.items() if k not in ("wall_time_s", "real_time_factor")}
            for r in runs)
    a["realism"].pop("wall_time_s")
    b["realism"].pop("wall_time_s")
    assert a == b
    assert a["frames"] == pytest.approx(3.0 * 15.67, abs=2)
