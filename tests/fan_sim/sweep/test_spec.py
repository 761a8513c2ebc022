"""Sweep files: validation errors name the file and the field; grid and random expansion;
stable point ids."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from fan_sim.scenario import load_scenario
from fan_sim.sweep.fields import FieldPathError, get_field, set_field
from fan_sim.sweep.spec import SweepError, load_sweep, point_id

HEAD = '[sweep]\nname = "t"\nscenarios = ["rc_car"]\n'


@pytest.mark.parametrize("body,expected", [
    ('[axes]\n"targets.car.motion.speed_m" = [1.0]\n',
     ["axis 'targets.car.motion.speed_m'", "no field 'speed_m' at targets.car.motion",
      "speed_mps"]),
    ('[axes]\n"targets.truck.motion.speed_mps" = [1.0]\n',
     ["no object named 'truck' in targets", "valid names: car"]),
    ('[axes]\n"servo.kpp" = [1.0]\n', ["no field 'kpp' at servo", "kind, kp"]),
    ('[axes]\n"servo.kp" = 2.0\n', ["axes.servo.kp: give a list of values"]),
    ('[axes]\n"servo.kp" = { range = [3.0, 1.0] }\n', ["min 3.0 > max 1.0"]),
    ('[axes]\n"servo.kp" = { range = [1.0, 3.0] }\n', ["a grid needs the number of values",
                                                         "num = N"]),
    ('[axes]\n"targets.car.motion.speed_mps" = [1.0, -2.0]\n',
     ["speed_mps = -2.0 (scenario rc_car): invalid scenario",
      "targets[0].motion.speed_mps: Input should be greater than or equal to 0"]),
    ('[axes]\n"servo.kind" = ["p", "pd"]\n', ["servo.kind = 'pd'", "'p' or 'pid'"]),
    ('sampling = "random"\n', ["needs samples = N"]),
    ('samplez = 3\n', ["sweep.samplez: unknown field"]),
    ('seeds = [0, 1]\n[axes]\n"scenario.seed" = [2]\n', ["not both"]),
    ('[axes]\n"servo.kp" = [1.0, 1.0]\n', ["are the same run"]),
    ('[axes]\n"targets" = [1.0]\n', ["targets is a table or list"]),
])
def test_invalid_sweeps_are_explained(spec_file: Callable[..., Path], body: str,
                                      expected: list[str]) -> None:
    head, _, axes = body.partition("[axes]")
    path = spec_file(HEAD + head + ("[axes]" + axes if axes else ""))
    with pytest.raises(SweepError) as err:
        load_sweep(path)
    message = str(err.value)
    assert str(path) in message
    for text in expected:
        assert text in message, message


def test_unknown_scenario_and_bad_toml(spec_file: Callable[..., Path]) -> None:
    with pytest.raises(SweepError, match="scenario 'nope' not found"):
        load_sweep(spec_file('[sweep]\nname = "t"\nscenarios = ["nope"]\n'))
    with pytest.raises(SweepError, match="not valid TOML"):
        load_sweep(spec_file('[sweep\nname = "t"\n'))
    with pytest.raises(SweepError, match="not found"):
        load_sweep(Path("/nonexistent/sweep.toml"))


def test_grid_is_the_product_of_axes_and_seeds(spec_file: Callable[..., Path]) -> None:
    spec = load_sweep(spec_file(HEAD + 'seeds = [0, 1, 2]\n[axes]\n'
                                'tunnels.tunnel.length_m = [1.0, 2.0]\n'
                                '"servo.kp" = { range = [1.0, 2.0], num = 4 }\n'
                                'servo.kind = ["p", "pid"]\n'))
    points = spec.points()
    assert len(points) == 2 * 4 * 2 * 3
    assert sorted({p.params["servo.kp"] for p in points}) == pytest.approx(
        [1.0, 4 / 3, 5 / 3, 2.0], abs=1e-5)
    assert [p.index for p in points] == list(range(len(points)))
    first = points[0].scenario
    assert first.tunnels[0].length_m == 1.0 and first.servo.kind == "p"
    assert {p.scenario.scenario.seed for p in points} == {0, 1, 2}


def test_random_sampling_is_seeded(spec_file: Callable[..., Path]) -> None:
    text = (HEAD + 'sampling = "random"\nsamples = 7\nseed = {seed}\n[axes]\n'
            '"servo.kp" = {{ range = [0.5, 4.0], log = true }}\n'
            '"targets.car.motion.speed_mps" = {{ range = [0.5, 2.0] }}\n'
            'tracking.redetection = ["auto", "tracker"]\n')
    a = load_sweep(spec_file(text.format(seed=3), "a.toml")).points()
    b = load_sweep(spec_file(text.format(seed=3), "b.toml")).points()
    c = load_sweep(spec_file(text.format(seed=4), "c.toml")).points()
    assert len(a) == 7
    assert [p.point_id for p in a] == [p.point_id for p in b]
    assert [p.point_id for p in a] != [p.point_id for p in c]
    kps = [p.params["servo.kp"] for p in a]
    assert all(0.5 <= k <= 4.0 for k in kps) and len(set(kps)) == 7


def test_point_ids_are_stable(spec_file: Callable[..., Path]) -> None:
    one = load_sweep(spec_file(HEAD + '[axes]\n"servo.kp" = [1.0, 2.0]\n'
                               'servo.kind = ["p", "pid"]\n', "one.toml")).points()
    swapped = load_sweep(spec_file(HEAD + '[axes]\nservo.kind = ["p", "pid"]\n'
                                   '"servo.kp" = [1.0, 2.0]\n', "two.toml")).points()
    assert len({p.point_id for p in one}) == 4
    # The order of the axes does not matter: the id comes from the resolved scenario.
    assert {p.point_id for p in one} == {p.point_id for p in swapped}
    base = load_scenario("rc_car")
    assert point_id(base) == point_id(load_scenario("rc_car"))
    assert point_id(base) != point_id(base, land=False)
    assert len(point_id(base)) == 12


def test_field_paths_by_name_and_index() -> None:
    data = load_scenario("rc_car").model_dump()
    assert get_field(data, "targets.car.motion.speed_mps") == 1.0
    assert get_field(data, "targets.0.motion.speed_mps") == 1.0
    set_field(data, "tunnels.tunnel.length_m", 3.0)
    assert data["tunnels"][0]["length_m"] == 3.0
    with pytest.raises(FieldPathError, match="valid: accel_mps2, closed"):
        get_field(data, "targets.car.motion.nope")
    with pytest.raises(FieldPathError, match="is a value"):
        get_field(data, "servo.kp.x")
    with pytest.raises(FieldPathError, match="not a dotted field path"):
        get_field(data, "servo..kp")
