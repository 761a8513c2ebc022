"""The held-out family (family.py) against issue #10's targets: scenarios nobody tuned
on. One short run in the default suite (a 2 m/s car on 1.2 m corners, 15 s); `-m slow`
flies the whole family at full length. A scenario the
follower does not meet yet is a strict xfail with its measured values (the bounds stay
at the issue's targets), so a fix shows up as an XPASS.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from fan_sim.expect import evaluate_expectations
from fan_sim.realism.config import RealismSection
from fan_sim.runner import RunOptions, apply_options, run_scenario
from fan_testing.examples import named_by_example

from .family import family

FAMILY = family()

# Measured on this branch (full length, seed 0); see docs/tracking.md, *Held out*.
NOT_YET: dict[str, str] = {
    "brick_thrown": "in view 0.877 (>= 0.95), tracking error 0.82 m (<= 0.3): throws out "
                    "of the image, and a gate miss mid-throw taken for an occlusion",
    "drone_3mps_below": "in view 0.918, tracking error 0.86 m: the drone leaves the image "
                        "as following starts, then 3 m/s against the 4 m/s clamp, lost "
                        "again at the edge in its turns (no catch-up while it turns)",
    "slalom_2p5mps": "in view 0.898, tracking error 0.99 m: lost in the 1 m hairpin at "
                     "the east end (fast_car's class, docs/tracking.md, Limits)",
    "square_linear_1p5mps": "tracking error 0.32 m (<= 0.3): each instant 90 degree turn "
                            "a 1.5 m/s step the vehicle's velocity loop lags",
    "drone_3mps": "in view 0.853, tracking error 0.73 m: under way at 3 m/s as following "
                  "starts, 3 m below the camera, chased, lost and found at the image's "
                  "edge for 6 s (no catch-up while it turns) while the search climbs; "
                  "held from 3 m up, then 0.05-0.3 m (1.24 m before the search climbed)",
    "drone_3p2mps_depth4": "in view 0.877, tracking error 0.88 m: 3.2 m/s, 4 m below, "
                           "lost at the edge in its turns as drone_3mps (2.70 m, in view "
                           "0.786 before the chase)",
    "drone_3mps_loop_depth3": "in view 0.947, tracking error 0.63 m: the shipped loop's "
                              "corners at 3 m/s, 3 m below (1.46 m, in view 0.859 before "
                              "the chase)",
    "drone_under_corner_tree": "in view 0.941, tracking error 0.32 m: hidden 1.4 s in the "
                               "loop's corner, it turns 60 degrees unseen while its "
                               "prediction goes straight on (0.353 m, 0.936 before the "
                               "turn's heading)",
    "drone_under_wide_tree": "in view 0.947, tracking error 0.38 m: a 1.8 m canopy over "
                             "the corner's end hides the drone as the turn ends (10.3 m, "
                             "in view 0.137, never found again before the turn's heading)",
    "drone_under_tree_twin": "11 false-lock frames, tracking error 0.38 m: a look-alike "
                             "drone parked 1.3 m past the canopy's edge, out of view when the "
                             "drone went under, comes into view while it is hidden and is "
                             "taken for it (the canopy seen 1.4 m below the camera lies "
                             "behind it in the image, so it seems to come out from under); "
                             "let go after its 0.3 s probation, at rest (785 frames, 5.21 m "
                             "before it)",
    "car_under_corner_tree": "in view 0.932, tracking error 0.55 m: the 2 m/s car hidden "
                             "mid-corner under a tree (8.60 m, in view 0.207, never found "
                             "again before the turn's heading)",
    "tunnel_turn_back": "in view 0.936 (>= 0.95), tracking error 0.72 m: the follower flies "
                        "on over the tunnel's far end with the prediction; the car comes out "
                        "where it went in, 3.5 m behind, out of the image for 1.4 s",
    "night_rc_car": "1 false-lock frame (0): the reported mask on the tunnel's roof as the "
                    "car goes under (4.41 m, in view 0.329 before the segmenter's "
                    "exposure gain: the click on the car took the whole frame)",
    "drone_stops_under_tree": "tracking error 0.38 m (<= 0.3), 1 false-lock frame, in view "
                              "0.976: the drone hovers 2 s under the canopy, the follower "
                              "back over its edge, comes out from under it at 2 m/s in 1 s "
                              "(8.01 m, never found again before the search over the cover); "
                              "the frame: its mask on the canopy as it goes under again",
    "drone_stops_at_tree_edge": "in view 0.896, tracking error 0.43 m: the drone brakes at "
                                "the canopy's edge and is taken again behind the coasting "
                                "follower, which the tilt budget keeps from braking (0.38 m, "
                                "in view 0.935 before the stopped verdict)",
}


def _failed(name: str, duration: float | None, tmp: Path) -> list[str]:
    sc, full = FAMILY[name]
    s = run_scenario(sc, tmp, RunOptions(duration_s=duration or full, progress=False,
                                         record=False)).summary
    assert s["completed"]
    return [f"{r.metric} {r.bound} measured {r.measured}"
            for r in evaluate_expectations(sc.expectations, s) if not r.passed]


def _short(name: str, tmp: Path, realism: RealismSection | None = None) -> dict[str, Any]:
    """The summary of 15 s of following of a family scenario (under `realism`)."""
    sc, _ = FAMILY[name]
    if realism is not None:
        sc = sc.model_copy(update={"realism": realism})
    return run_scenario(sc, tmp, RunOptions(duration_s=15.0, progress=False,
                                            record=False)).summary



def _realistic(name: str, seed: int, tmp: Path) -> dict[str, Any]:
    """The summary of a family scenario's whole run under `paper_dino` with `seed`."""
    sc, full = FAMILY[name]
    sc = apply_options(sc, RunOptions(realism="paper_dino", seed=seed))
    return run_scenario(sc, tmp, RunOptions(duration_s=full, progress=False,
                                            record=False)).summary

def test_a_short_held_out_run_meets_the_targets(tmp_path: Path) -> None:
    """15 s of following: a 2 m/s car's first corners (1.2 m radius)."""
    assert _failed("car_2mps_r1p2", 15.0, tmp_path) == []


def test_a_thrown_brick_is_taken_where_it_lands(tmp_path: Path) -> None:
    """Thrown 1.5-2.5 m at a time (peaks of 3-8 m/s), the brick stops harder than the
    estimate can follow and lies where it was last seen, outside the prediction's gate:
    the rest gate takes it there (15 s: tracking error 0.77 m, in view 0.88, lost 2.8 s,
    the losses throws out of the image; before it 1.91 m, 0.72 and 7.1 s, the brick
    refused where it lay, taken for hidden and coasted away from)."""
    s = _short("brick_thrown", tmp_path)
    assert s["target_in_view_fraction"] >= 0.85
    assert s["lost_time_s"] <= 4.0
    assert s["tracking_error_mean_m"] <= 1.2
    assert s["false_lock_frames"] == 0


@pytest.mark.parametrize("catch_up_out_s", [0.8, 0.0])
def test_a_drone_pulling_away_is_caught_up(tmp_path: Path, catch_up_out_s: float) -> None:
    """A 2.5 m/s drone already under way when following starts, 3 m below the camera
    (a small footprint), at the image's edge: the tilt budget alone holds the vehicle
    behind it (9 s: tracking error 1.54 m, the drone kept at the image's edge, in view
    1.00; 2.17 m before the feedforward on the measured noise, 3.3 m and 0.87 before the
    tracker's confidence followed the ground scale); released for a catch-up
    (fan_core.control.catch_up) the gap closes within a second, the drone out of the
    image for 0.3 s (0.43 m, in view 0.97)."""
    sc, _ = FAMILY["drone_2p5mps"]
    sc = sc.model_copy(update={"servo": sc.servo.model_copy(
        update={"catch_up_out_s": catch_up_out_s})})
    s = run_scenario(sc, tmp_path, RunOptions(duration_s=9.0, progress=False,
                                              record=False)).summary
    if catch_up_out_s > 0:
        assert s["tracking_error_mean_m"] <= 0.6
        assert s["target_in_view_fraction"] >= 0.95
    else:
        assert s["tracking_error_mean_m"] >= 1.2
    assert s["false_lock_frames"] == 0


def test_a_drone_escaping_either_way_is_chased(tmp_path: Path) -> None:
    """A 3 m/s drone already under way, 3 m below the camera: at the image's edge no
    roll-out, held or free, has it back in view within the catch-up's horizon, and the
    budget held the vehicle near rest while it left, and again on the coast after each
    loss (the lagging prediction's pixel still inside: 15 s, tracking error 4.0 m, in
    view 0.45, lost 8.5 s). Chased free where that loses it nearer, through the coast
    (fan_core.control.catch_up): 2.3 m, in view 0.69, lost 4.7 s."""
    s = _short("drone_3mps", tmp_path)
    assert s["tracking_error_mean_m"] <= 3.0
    assert s["target_in_view_fraction"] >= 0.6
    assert s["lost_time_s"] <= 6.5
    assert s["false_lock_frames"] == 0


@pytest.mark.parametrize("coast_cover_s", [20.0, 0.0])
def test_a_slow_car_is_coasted_through_a_long_tunnel(tmp_path: Path,
                                                     coast_cover_s: float) -> None:
    """An 8 m tunnel hides a 1.2 m/s car for 6.7 s, more than coast_s (3 s): coasting on
    while the prediction lies on the tunnel's roof (fan_core.estimation.cover), the
    follower is over the car as it comes out (the turn after the exit in view); with the
    3 s bound alone it hovers 3.7 m behind the car as it comes out, and the car turns
    away unseen."""
    sc, _ = FAMILY["tunnel_8m_turn"]
    sc = sc.model_copy(update={"tracking": sc.tracking.model_copy(
        update={"coast_cover_s": coast_cover_s})})
    s = run_scenario(sc, tmp_path, RunOptions(duration_s=21.0, progress=False,
                                              record=False)).summary
    (occlusion,) = [o for o in s["occlusions"] if o["end_s"]]
    if coast_cover_s > 0:
        assert occlusion["reacquired_after_s"] is not None
        assert occlusion["reacquired_after_s"] <= 0.5
        assert s["target_in_view_fraction"] >= 0.95
    else:
        assert occlusion["reacquired_after_s"] is None
        assert s["target_in_view_fraction"] <= 0.9
    assert s["false_lock_frames"] == 0


def test_a_car_that_slowed_in_a_tunnel_is_waited_for_at_the_exit(tmp_path: Path) -> None:
    """A car at 2 m/s slows to 0.8 m/s inside an 8 m tunnel and comes out 4.4 s after its
    straight-on prediction: not seen coming out where the prediction did, the follower
    holds it at the exit (fan_core.estimation.cover, `overran`) and is over the car as it
    comes out. Before, it coasted on 5 m beyond the exit, hovered there out of sight of
    it and never found the car again (in view 0.38)."""
    sc, _ = FAMILY["tunnel_8m_slowdown"]
    s = run_scenario(sc, tmp_path, RunOptions(duration_s=22.0, progress=False,
                                              record=False)).summary
    (occlusion,) = [o for o in s["occlusions"] if o["end_s"]]
    assert occlusion["reacquired_after_s"] is not None
    assert occlusion["reacquired_after_s"] <= 0.5
    assert s["target_in_view_fraction"] >= 0.95
    assert s["false_lock_frames"] == 0


def test_a_drone_that_stopped_under_a_canopy_is_looked_for_there(tmp_path: Path) -> None:
    """The 2 m/s drone goes under a tree's canopy at 9.1 s and hovers there 2 s: its
    prediction runs on out from under the canopy into plain view, where the drone is
    not. The follower stops coasting there, flies back over the canopy's edge (where the
    prediction last lay on it) and takes the drone as it comes out. Before, it coasted
    on and hovered 4.6 m off the loop, out of sight of it, for the rest of the run
    (tracked 0.19 of the visible time, lost 11.3 s, tracking error 6.38 m; now 0.93, 0.33 s
    at most, 0.64 m)."""
    sc, _ = FAMILY["drone_stops_under_tree"]
    s = run_scenario(sc, tmp_path, RunOptions(duration_s=16.0, progress=False,
                                              record=False)).summary
    assert s["tracked_fraction"] >= 0.9
    assert s["target_in_view_fraction"] >= 0.9
    assert s["lost_longest_s"] <= 0.5
    assert s["tracking_error_mean_m"] <= 1.0
    assert s["false_lock_frames"] == 0


def test_a_car_half_in_shadow_is_not_its_own_lookalike(tmp_path: Path) -> None:
    """At dusk (a low, weak sun) perception tracked the car's lit part (70 px of 330)
    and the look-alike check then found the whole car, 3-4 times that, around it: taken
    for the car and a twin touching it, the rest was a sure look-alike at the car's
    place, the car refused there and given up for hidden (15 s of the shipped
    look-alikes: 5.08 m, in view 0.344, lost 14.5 s). A look-alike split off the target
    is about its size: 0.16 m, in view 0.993."""
    s = _short("distractors_dusk", tmp_path)
    assert s["target_in_view_fraction"] >= 0.95
    assert s["lost_time_s"] <= 1.0
    assert s["tracking_error_mean_m"] <= 0.4
    assert s["false_lock_frames"] == 0


def test_a_late_telemetry_stream_is_read_when_the_result_exists(tmp_path: Path) -> None:
    """DINO-SOLO's latency (64 ms) and a telemetry stream 20 ms old (50 Hz, no other
    error), a 2.5 m/s car on 1.5 m corners, 15 s: the follower reads the state again once
    perception's result exists and casts the frame with the stream interpolated at its
    capture (0.62 m, in view 0.991); read when perception started, the pose was
    extrapolated over the stream's age and cast the car 5-15 cm off while the vehicle
    tilted: 1.70 m, in view 0.932."""
    late = {"rate_hz": 50.0, "lag_s": 0.02, "position_drift_m": 0.0, "altitude_drift_m": 0.0,
            "position_noise_m": 0.0, "velocity_noise_mps": 0.0, "attitude_drift_deg": 0.0,
            "yaw_drift_deg": 0.0, "attitude_noise_deg": 0.0}
    realism = RealismSection.model_validate({"pose": "estimated", "estimator": late,
                                             "latency": {"perception": "dino_solo"}})
    s = _short("car_2p5mps_r1p5", tmp_path, realism)
    assert s["target_in_view_fraction"] >= 0.97
    assert s["tracking_error_mean_m"] <= 0.9
    assert s["false_lock_frames"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("name", [
    pytest.param(n, marks=[pytest.mark.xfail(strict=True, reason=NOT_YET[n])]
                 if n in NOT_YET else []) for n in FAMILY])
def test_held_out_scenario_meets_the_targets(tmp_path: Path, name: str) -> None:
    assert _failed(name, None, tmp_path) == []


@pytest.mark.slow
@pytest.mark.parametrize("name", ["twin_convoy", "twin_parallel", "asphalt_twin_crossing",
                                  "tunnel_8m_turn", "car_2p5mps_r1p5", "drone_2p5mps",
                                  "drone_under_tree"])
def test_a_target_named_by_an_example_image_meets_the_targets(tmp_path: Path,
                                                               name: str) -> None:
    """No click says where the target is: the first detection takes what looks most like
    the example, and following goes on as from a click (0.11-0.23 m, in view 0.99-1.00;
    `twin_convoy` lost the car for 5 s behind its twin's run-away prediction, 55 false-
    lock frames, before look-alikes unseen were held)."""
    sc = named_by_example(FAMILY[name][0], tmp_path)
    s = run_scenario(sc, tmp_path / "run", RunOptions(duration_s=FAMILY[name][1],
                                                      progress=False, record=False)).summary
    assert [r.metric for r in evaluate_expectations(sc.expectations, s) if not r.passed] == []


@pytest.mark.slow
@pytest.mark.parametrize("name", ["tunnel_6m_turn", "bridge_7m_turn", "tunnel_8m_turn",
                                  "tunnel_12m_straight"])
def test_a_long_occlusion_is_bridged_under_the_realistic_profile(tmp_path: Path,
                                                                 name: str) -> None:
    """paper_dino (seed 0): the estimate's velocity swings about the car's (0.5-1.8 m/s for
    1.2 m/s); caught at a low swing (0.04 m/s) as the car went under, the 6 m tunnel and the
    bridge were never reacquired (in view 0.588 / 0.561) until the hidden car was predicted
    on at the complete views' mean velocity. Its heading is off too: into the 12 m tunnel
    at 0.14 m/s across the axis, the prediction left the roof within 3 s, the coast ended
    half-way and the car was never found again (in view 0.535) until the roof's axis held
    the prediction on it (`find_passage`)."""
    s = _realistic(name, 0, tmp_path)
    assert s["target_in_view_fraction"] >= 0.95
    assert s["false_lock_frames"] == 0
    hidden = [o for o in s["occlusions"] if o["end_s"] is not None]
    assert hidden and all(o["reacquired_after_s"] is not None and
                          o["reacquired_after_s"] <= 1.0 for o in hidden)


@pytest.mark.slow
def test_a_diagonal_tunnel_is_bridged_under_the_realistic_profile(tmp_path: Path) -> None:
    """paper_dino seed 0, the 12 m tunnel turned 45 degrees: the car's last complete view
    had its estimate at 0.14 m/s (a swing), the ground behind it had no direction, no cover
    was taken and the coast ended 3 s into the 10 s hidden: never found again (in view
    0.546). The ground is taken behind the hidden prediction's heading (`CoverWatch.hide`):
    reacquired at once, in view 0.950 (the prediction's speed, 0.97 m/s for 1.2, still
    leaves the car 2.3 m ahead at the exit: not issue #10's targets yet)."""
    s = _realistic("tunnel_12m_yaw45", 0, tmp_path)
    assert s["target_in_view_fraction"] >= 0.9
    assert s["lost_time_s"] <= 3.0
    assert s["false_lock_frames"] == 0
    (tunnel,) = [o for o in s["occlusions"] if o["end_s"] is not None]
    assert tunnel["reacquired_after_s"] is not None and tunnel["reacquired_after_s"] <= 1.0


@pytest.mark.slow
def test_twins_by_the_exit_are_not_taken_under_the_realistic_profile(tmp_path: Path) -> None:
    """paper_dino seed 0, twins parked 0.75 m either side of the path past a 6 m tunnel's
    exit: the roof's grey drifted 13 % brighter along it, the prediction no longer lay on
    the cover, and the twin past the exit was taken while the car was inside (204
    false-lock frames, never reacquired, in view 0.68). With the passage's roof also in
    other light the twin is refused while the car is inside; as the car comes out 0.8 m
    from it, the tracker's mask slides onto the twin, which a report on a parked
    look-alike's spot, the moving target predicted elsewhere, no longer takes
    (`Follower._on_parked_lookalike`): 5 frames, reacquired at once, in view 0.992; none
    since look-alikes unseen are held where last seen."""
    s = _realistic("twins_flank_exit", 0, tmp_path)
    assert s["target_in_view_fraction"] >= 0.95
    assert s["false_lock_frames"] == 0
    assert s["tracking_error_mean_m"] <= 0.5
    (tunnel,) = [o for o in s["occlusions"] if o["end_s"] is not None]
    assert tunnel["reacquired_after_s"] is not None and tunnel["reacquired_after_s"] <= 1.0


@pytest.mark.slow
def test_a_twin_by_the_tunnels_entrance_is_not_taken_under_the_realistic_profile(
        tmp_path: Path) -> None:
    """paper_dino seed 1: two frames after the car went under, its twin parked 0.9 m behind
    the entrance passed the swollen 4-sigma gate and was followed for the rest of the run
    (162 false-lock frames, the car never reacquired, in view 0.764); bounded by what the
    car can do in that time (`Follower._manoeuvrable`): 24 frames of perception's reports
    on the twin, refused, the car reacquired 0.13 s after it came out; with the frames
    cast once their result exists (the telemetry interpolated, not extrapolated) none."""
    s = _realistic("twin_parked_entrance", 1, tmp_path)
    assert s["target_in_view_fraction"] >= 0.95
    assert s["false_lock_frames"] == 0
    (tunnel,) = [o for o in s["occlusions"] if o["end_s"] is not None]
    assert tunnel["reacquired_after_s"] is not None and tunnel["reacquired_after_s"] <= 1.0


@pytest.mark.slow
def test_a_car_that_turned_under_a_canopy_is_found_again_under_the_realistic_profile(
        tmp_path: Path) -> None:
    """paper_dino seed 1, trees over two corners at 2 m/s: the car turned north under the
    second canopy and came out 1-1.6 m off its straight-on prediction, outside the hidden
    prediction's tight gate and prior, and was never found again (7.24 m, in view 0.419,
    lost 16.4 s). Once the prediction has left the cover unseen, the gate and the prior
    take the manoeuvre model's spread over the hidden time (`Follower._gate_estimate`):
    every pass reacquired, 1.66 m, in view 0.879, lost 3.2 s (the follower still lags the
    car at the image's edge between the trees: not issue #10's targets yet)."""
    s = _realistic("canopies_2mps", 1, tmp_path)
    assert s["target_in_view_fraction"] >= 0.85
    assert s["lost_time_s"] <= 5.0
    assert s["false_lock_frames"] == 0
    hidden = [o for o in s["occlusions"] if o["end_s"] is not None]
    assert len(hidden) >= 3 and all(o["reacquired_after_s"] is not None for o in hidden)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_look_alikes_at_dusk_are_not_taken_under_the_realistic_profile(tmp_path: Path,
                                                                       seed: int) -> None:
    """paper_dino, the shipped look-alikes at dusk (a frame's mean 0.09 of 1, by day 0.34).
    Seed 2: the click on the car took the whole frame (the segmenter's Lab thresholds
    squeezed by the dark), the ground was followed all run (5.39 m, in view 0.353).
    Seeds 0 / 1: the tunnel's roof and the grass lay 0.04 apart, within the cover's fixed
    tolerance, so a brick beside the tunnel was taken for the car coming out (144 / 159
    false-lock frames, never reacquired, in view 0.775 / 0.777); the brick refused, its
    avoided zone was 4 px across and its estimate, updated with a hidden car's noise,
    stayed off it, and perception reported it again on 3-11 frames. Now: 0.23-0.26 m, in
    view >= 0.991."""
    s = _realistic("distractors_dusk", seed, tmp_path)
    assert s["target_in_view_fraction"] >= 0.95
    assert s["false_lock_frames"] == 0
    assert s["tracking_error_mean_m"] <= 0.35
    (tunnel,) = [o for o in s["occlusions"] if o["end_s"] is not None]
    assert tunnel["reacquired_after_s"] is not None and tunnel["reacquired_after_s"] <= 1.0
