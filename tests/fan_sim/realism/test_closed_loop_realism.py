"""The default scenario flown with the realistic profile (CI).

`paper_dino` is DINO-SOLO's latency (63.8 ms at 320x240: perception takes about every
second frame), 2 % of frames lost in bursts of 2, sensor noise, motion blur, exposure
and white-balance drift, the estimated pose and a 3 m/s wind with gusts. The runs are
shortened to the first tunnel pass (following starts at about 6 s; the car is in the
tunnel at 25.4-26.9 s).

The follower as the scenario configures it (P with the target-velocity feedforward)
casts each frame with the vehicle's state at the frame's capture time, predicts the
target and itself to when the command takes effect, and matches the measurement noise
to its innovations (docs/tracking.md, *Latency and telemetry*), and releases the tilt
budget for a catch-up (*Catch-up*), and casts each frame once perception's result exists
(*The state once the result exists*). Measured over seeds 0-3 (2026-12-24): following
error 0.178 / 0.175 / 0.169 / 0.168 m, tracking error 0.238 / 0.242 / 0.236 / 0.245 m,
in view 0.991 / 0.989 / 1.000 / 1.000 (cast when perception started: 0.178 / 0.204 /
0.185 / 0.222 m, 0.246 / 0.278 / 0.273 / 0.359 m; without the catch-up seed 1 ended 2 m
behind the car after the tunnel's exit, 0.429 m of following error); without those (the
follower before) it lost the car: in view 0.18-0.48, tracking error 4.7-10 m. Without
the feedforward the P servo follows too (following error 0.119-0.128 m, tracking error
0.63-0.69 m: it trails a 1 m/s car by v / kp = 0.67 m). Bounds:
- following error <= 0.30 m, the ideal runs' own bound (test_closed_loop.py);
- tracking error <= 0.5 m with the feedforward, <= 0.9 m without (the P lag, plus
  v x 64 ms of latency);
- in view >= 0.95, no false positive, reacquired within 1 s of the tunnel's end, and
  >= 90 % of the frames perception took on the car.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from fan_sim.realism.config import RealismSection
from fan_sim.runner import RunOptions, RunResult, apply_options, run_scenario
from fan_sim.scenario import load_scenario

TUNNEL_PASS_S = 24.0


def _fly(out: Path, feedforward: bool, duration_s: float = TUNNEL_PASS_S,
         land: bool = True, seed: int | None = None) -> RunResult:
    sc = apply_options(load_scenario("rc_car"), RunOptions(realism="paper_dino", seed=seed))
    sc = sc.model_copy(update={"servo": sc.servo.model_copy(update={"feedforward": feedforward})})
    return run_scenario(sc, out, RunOptions(duration_s=duration_s, progress=False,
                                            record=False, land=land))


@pytest.fixture(scope="module")
def realistic(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    return _fly(tmp_path_factory.mktemp("paper_dino"), feedforward=False)


def _follows(result: RunResult, tracking_bound_m: float) -> None:
    s = result.summary
    assert result.completed
    assert s["following_error_mean_m"] <= 0.30
    assert s["tracking_error_mean_m"] <= tracking_bound_m
    assert s["target_in_view_fraction"] >= 0.95
    assert s["detection_fp"] == 0
    assert s["detection_tp"] >= 0.9 * s["frames"]
    (tunnel,) = [o for o in s["occlusions"] if o["end_s"] is not None]
    assert tunnel["reacquired_after_s"] is not None and tunnel["reacquired_after_s"] <= 1.0


def test_it_still_follows(realistic: RunResult) -> None:
    _follows(realistic, tracking_bound_m=0.9)


def test_the_scenarios_own_follower_still_follows(tmp_path: Path) -> None:
    _follows(_fly(tmp_path, feedforward=True), tracking_bound_m=0.5)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_scenarios_own_follower_follows_over_seeds(tmp_path: Path, seed: int) -> None:
    _follows(_fly(tmp_path, feedforward=True, seed=seed), tracking_bound_m=0.5)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 2])
def test_the_whole_scenario_keeps_the_car_through_both_tunnel_passes(
        tmp_path: Path, seed: int) -> None:
    """72 s, two tunnel passes. Seed 2 found the cover test taking the ground for a cover:
    a prediction heading off the tunnel onto ground 1.2x brighter under the profile's
    light drift (same hue) "lay on the cover" and coasted away for 7 s (following error
    5.44 m, in view 0.695); with the hue test 0.211 m, 0.985."""
    s = _fly(tmp_path, feedforward=True, duration_s=72.0, seed=seed).summary
    assert s["following_error_mean_m"] <= 0.30
    assert s["target_in_view_fraction"] >= 0.95
    tunnels = [o for o in s["occlusions"] if o["hidden_by"] == "tunnel" and o["end_s"]]
    assert len(tunnels) == 2
    assert all(o["reacquired_after_s"] is not None and o["reacquired_after_s"] <= 1.0
               for o in tunnels)


@pytest.mark.parametrize("latency_s,tracking_bound_m", [(0.15, 0.35), (0.5, 0.7)])
def test_slower_pipelines_keep_the_car(tmp_path: Path, latency_s: float,
                                       tracking_bound_m: float) -> None:
    """Perception latency alone (every other model off), 150 ms and 500 ms, the
    scenario's P servo with the feedforward, to the end of the first tunnel pass: the
    car stays in view and is found again at the tunnel's exit (docs/realism.md, the
    latency table: 0.166 and 0.304 m over the full 72 s; over this run 0.23 and 0.39 m,
    in view 1.000 and 0.978; 0.48 m, in view 1.000, at 500 ms without the plans between
    results)."""
    sc = load_scenario("rc_car")
    sc = sc.model_copy(update={"realism": RealismSection(latency={"perception": latency_s})})
    s = run_scenario(sc, tmp_path, RunOptions(duration_s=TUNNEL_PASS_S, progress=False,
                                              record=False)).summary
    assert s["completed"]
    assert s["target_in_view_fraction"] >= 0.95
    assert s["tracking_error_mean_m"] <= tracking_bound_m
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
    runs = [_fly(tmp_path / str(k), feedforward=True, duration_s=3.0, land=False)
            for k in range(2)]
    a, b = ({k: v for k, v in r.summary.items() if k not in ("wall_time_s", "real_time_factor")}
            for r in runs)
    a["realism"].pop("wall_time_s")
    b["realism"].pop("wall_time_s")
    assert a == b
    assert a["frames"] == pytest.approx(3.0 * 15.67, abs=2)


def test_a_low_bitrate_h264_link_keeps_the_car(tmp_path: Path) -> None:
    """H.264 at 100 kbit/s (blocky, smeared: ~36 dB on this scene) and nothing else, to
    the end of the first tunnel pass: measured 0.131 m, in view 1.000, 1 of 682 masks
    mostly off the car and none on another object (200 kbit/s: 0.120 m; 50 kbit/s:
    0.135 m; which frame, if any, comes out off the car changes with the trajectory)."""
    pytest.importorskip("av")
    sc = load_scenario("rc_car")
    sc = sc.model_copy(update={"realism": RealismSection(camera={"h264_bitrate_kbps": 100})})
    s = run_scenario(sc, tmp_path, RunOptions(duration_s=TUNNEL_PASS_S, progress=False,
                                              record=False)).summary
    assert s["completed"] and s["realism"]["h264_bitrate_kbps"] == 100
    assert 40 <= s["realism"]["h264_spent_kbps"] <= 130
    assert s["tracking_error_mean_m"] <= 0.2
    assert s["target_in_view_fraction"] >= 0.95 and s["false_lock_frames"] == 0
    assert s["detection_fp"] <= 0.005 * (s["detection_tp"] + s["detection_fp"])
    (tunnel,) = [o for o in s["occlusions"] if o["end_s"] is not None]
    assert tunnel["reacquired_after_s"] is not None and tunnel["reacquired_after_s"] <= 1.0


def _staged(out: Path, lookalike_check_s: float) -> dict:
    sc = apply_options(load_scenario("rc_car"), RunOptions(realism="paper_sam_deaot"))
    sc = sc.model_copy(update={"tracking": sc.tracking.model_copy(
        update={"lookalike_check_s": lookalike_check_s})})
    return run_scenario(sc, out, RunOptions(duration_s=TUNNEL_PASS_S, progress=False,
                                            record=False)).summary


def test_the_papers_sam_system_tracks_between_its_slow_detections(tmp_path: Path) -> None:
    """`paper_sam_deaot`: SAM + DINO's 1.66 s on the frames the detector runs on, DeAOT's
    92 ms on those the tracker alone handles. With look-alike checks off (each is a
    detection) the car is kept and found again at the tunnel's exit, the detector running
    on a few frames; every 0.5 s, the checks make most frames detections and the car is
    lost (measured: tracking error 0.43 m, in view 0.986, 3 of 223 frames detected;
    with the checks 4.4 m, 0.235, 15 of 18; SAM on every frame, `paper_sam`: 4.2 m, 0.29)."""
    s = _staged(tmp_path / "off", 0.0)
    realism = s["realism"]
    assert s["completed"] and realism["profile"] == "paper_sam_deaot"
    assert s["target_in_view_fraction"] >= 0.95
    assert s["tracking_error_mean_m"] <= 0.8
    assert realism["frames_detector"] <= 0.05 * realism["frames_processed"]
    (tunnel,) = [o for o in s["occlusions"] if o["end_s"] is not None]
    assert tunnel["reacquired_after_s"] is not None and tunnel["reacquired_after_s"] <= 1.0
    checked = _staged(tmp_path / "checks", 0.5)["realism"]
    assert checked["frames_detector"] > 0.5 * checked["frames_processed"]
