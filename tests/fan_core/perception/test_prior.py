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
