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
