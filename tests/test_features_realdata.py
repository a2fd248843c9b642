"""Plane extraction on the three real 3DTK indoor scans: floor, ceiling and walls (skipped when absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shared_data import indoor_scans
from sigmaslam.datasets.uos import UosDataset
from sigmaslam.features.extract import PlaneExtractor


def _indoor() -> Path | None:
    return indoor_scans()


pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(_indoor() is None, reason="../shared/data/3dtk-indoor not available"),
]


@pytest.fixture(scope="module")
def dataset():
    return UosDataset(_indoor())


@pytest.mark.parametrize("i", [0, 1, 2])
def test_real_scan_has_floor_ceiling_and_two_walls(dataset, i):
    scan = dataset[i]
    assert scan.grid_shape is not None  # the organized path is exercised
    planes = PlaneExtractor().extract(scan)
    big = [p for p in planes if p.area >= 1.0 and p.n_points >= 100]
    # z is up in sigmaslam's frame: the floor's normal points up (toward the sensor above it),
    # the ceiling's down; walls are vertical
    floor = [p for p in big if p.normal[2] > 0.98]
    ceiling = [p for p in big if p.normal[2] < -0.98]
    walls = [p for p in big if abs(p.normal[2]) < 0.1]
    assert floor and ceiling
    # at least two distinct walls: different orientation or offset
    distinct = {(round(float(np.degrees(np.arctan2(p.normal[1], p.normal[0]))) / 20), round(p.d))
                for p in walls}
    assert len(distinct) >= 2
    # the floor lies below the sensor, the ceiling above it, at a plausible indoor height
    f, c = max(floor, key=lambda p: p.n_points), max(ceiling, key=lambda p: p.n_points)
    assert 0.2 < f.d < 1.5 and 1.0 < c.d < 3.5
    assert 1.8 < f.d + c.d < 4.0
    for p in planes:
        assert p.d > 0 and p.rms < 0.05
        assert np.isfinite(p.covariance).all()
