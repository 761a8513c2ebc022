"""TargetPrior: the follower's prediction as a gate in pixels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.perception.prior import TargetPrior


def test_mahalanobis_gate_of_an_elongated_covariance():
    prior = TargetPrior((100.0, 50.0), np.diag([16.0 ** 2, 4.0 ** 2]), gate_sigma=3.0)
    assert prior.positioned and prior.radius_px == pytest.approx(48.0)
    assert prior.distance((148.0, 50.0)) == pytest.approx(3.0)
    assert prior.contains((147.0, 50.0)) and not prior.contains((100.0, 63.0))
    assert prior.distance((100.0, 62.0)) == pytest.approx(3.0)


def test_without_a_position_everything_is_inside_but_look_alikes_are_refused():
    prior = TargetPrior(avoid_px=((10.0, 10.0, 5.0),), px_per_m=50.0)
    assert not prior.positioned and math.isinf(prior.radius_px)
    assert prior.contains((1e4, -1e4)) and prior.distance((3.0, 4.0)) == 0.0
    assert prior.avoided((13.0, 14.0)) and not prior.avoided((16.0, 10.0))
    assert not prior.accepts((12.0, 12.0)) and prior.accepts((40.0, 40.0))


def test_a_split_part_is_refused_only_by_a_look_alike_nearer_to_it_than_to_the_rest():
    """The twin's remembered place (learnt while the two were one mask) lies between the
    car's part (100, 50) and the twin's (100, 63), nearer the twin: its 12 px disc covers
    both, and the car's part is still accepted, as a lone centroid there is not."""
    prior = TargetPrior((100.0, 50.0), np.eye(2) * 16.0, gate_sigma=4.0,
                        avoid_px=((100.0, 58.0, 12.0),))
    assert not prior.accepts((100.0, 50.0))
    assert prior.accepts_split((100.0, 50.0), (100.0, 63.0))
    # Nearer the part than the rest: the part is the look-alike.
    assert not prior.accepts_split((100.0, 56.0), (100.0, 70.0))
    assert not prior.accepts_split((100.0, 70.0), (100.0, 63.0))  # outside the gate


@pytest.mark.parametrize("point,inside", [
    ((100.0, 50.0), True),   # the prediction
    ((60.0, 50.0), True),    # where the target was last seen (the rest gate's centre)
    ((60.0, 57.0), True),    # 3.5 sigma off the rest gate
    ((60.0, 59.0), False),   # 4.5 sigma off it
    ((78.0, 50.0), False),   # between the two, outside both
    ((20.0, 50.0), False),   # as far beyond the sighting
])
def test_the_rest_gate_is_a_second_gate_at_the_last_sighting(point, inside):
    """A target that braked harder than its prediction: the prediction ran 40 px on from
    where it was last seen, 8 sigma; the rest gate takes a report there too, not between."""
    prior = TargetPrior((100.0, 50.0), np.eye(2) * 25.0, gate_sigma=4.0,
                        rest_px=((60.0, 50.0), np.eye(2) * 4.0))
    assert prior.contains(point) is inside
    assert prior.accepts(point) is inside


def test_the_search_radius_reaches_over_the_rest_gate():
    prior = TargetPrior((100.0, 50.0), np.eye(2) * 25.0, gate_sigma=4.0,
                        rest_px=((60.0, 50.0), np.eye(2) * 4.0))
    assert prior.radius_px == pytest.approx(40.0 + 4.0 * 2.0)
    assert TargetPrior((100.0, 50.0), np.eye(2) * 25.0, gate_sigma=4.0).radius_px == \
        pytest.approx(20.0)
    near = TargetPrior((100.0, 50.0), np.eye(2) * 25.0, rest_px=((98.0, 50.0), np.eye(2)))
    assert near.radius_px == pytest.approx(20.0)  # inside the main gate: no wider


@pytest.mark.parametrize("point,accepted", [
    ((100.0, 50.0), True),    # the prediction, admitted
    ((110.0, 50.0), False),   # inside the gate, but the follower's check refuses it
    ((160.0, 50.0), False),   # admitted, but outside the gate
])
def test_the_followers_own_check_refuses_inside_the_gate(point, accepted):
    """`admits` (while the target is hidden: does a candidate come out from under the
    cover?) refuses on its own; without it every pixel is admitted."""
    prior = TargetPrior((100.0, 50.0), np.eye(2) * 100.0, gate_sigma=4.0,
                        admits=lambda p: p[0] < 105.0)
    assert prior.accepts(point) is accepted
    assert prior.admitted((110.0, 50.0)) is False
    assert TargetPrior((100.0, 50.0), np.eye(2) * 100.0).admitted((110.0, 50.0))
    assert prior.accepts_split((110.0, 50.0), (130.0, 50.0)) is False
    assert prior.accepts_split((100.0, 50.0), (130.0, 50.0)) is True
