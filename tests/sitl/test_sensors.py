"""sitl.sensors: the geodetic mapping the bridge sends PX4, and its inverse."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.sensors import GeoReference


@pytest.mark.parametrize("point", [(0.0, 0.0, 0.0), (12.5, -7.25, 3.5), (-400.0, 250.0, 60.0)])
def test_local_undoes_geodetic(point: tuple[float, float, float]) -> None:
    geo = GeoReference()
    np.testing.assert_allclose(geo.local(*geo.geodetic(np.array(point))), point, atol=1e-6)
