"""The hull prefilter (sigmaslam.features.hull) leaves qhull's hull of a segment as it was."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull, QhullError

import sigmaslam.features.hull as hull_module
from sigmaslam.features.extract import plane_hull
from sigmaslam.features.fit import fit_plane
from sigmaslam.features.hull import extreme_polygon, hull_candidates

EPS = np.finfo(float).eps


def _point_sets(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """Planar point sets of ``n`` points: dense, skewed, thin, on a lattice, on a circle, degenerate."""
    angle = rng.uniform(0, 2 * np.pi, n)
    radius = 5.0 * np.sqrt(rng.uniform(0, 1, n))
    lattice = np.stack(np.meshgrid(np.arange(40.0), np.arange(25.0)), axis=-1).reshape(-1, 2)
    sets = {
        "square": rng.uniform(-5, 5, (n, 2)),
        "disc": np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1),
        "dense centre": rng.standard_normal((n, 2)) * rng.uniform(0.1, 3.0, (n, 1)),
        "thin": rng.uniform(-5, 5, (n, 2)) * [1.0, 1e-3],
        "rotated strip": rng.uniform(-5, 5, (n, 2)) * [1.0, 0.05] @ [[0.6, 0.8], [-0.8, 0.6]],
        "lattice": lattice[rng.permutation(len(lattice))[:n]],
        "circle": np.stack([np.cos(angle), np.sin(angle)], axis=1),
        "collinear": np.outer(rng.uniform(-3, 3, n), [0.6, 0.8]) + np.array([1.0, 2.0]),
        "duplicates": rng.uniform(-1, 1, (3, 2))[rng.integers(0, 3, n)],
        "one point": np.tile([[2.0, -1.0]], (n, 1)),
    }
    return sets


def _hull(uv: np.ndarray) -> tuple[np.ndarray, float] | None:
    try:
        h = ConvexHull(uv)
    except (QhullError, ValueError):
        return None
    return uv[h.vertices], float(h.volume)


def _check_same_hull(uv: np.ndarray) -> None:
    keep = hull_candidates(np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1]))
    assert np.all(np.diff(keep) > 0)
    full, part = _hull(uv), _hull(uv[keep])
    if full is None:  # degenerate: nothing may be dropped, so qhull fails alike
        assert part is None and len(keep) == len(uv)
        return
    assert part is not None
    # the same vertices in the same order (the start vertex included) ...
    np.testing.assert_array_equal(part[0], full[0])
    # ... and the same area, to the round-off of summing one term per hull edge
    assert abs(part[1] - full[1]) <= 4 * len(full[0]) * EPS * full[1]


@pytest.mark.parametrize("n", [600, 3000])
def test_prefilter_keeps_qhull_hull(n):
    rng = np.random.default_rng(n)
    for _ in range(5):
        for uv in _point_sets(rng, n).values():
            _check_same_hull(uv)


def test_prefilter_on_tiny_and_degenerate_sets(monkeypatch):
    monkeypatch.setattr(hull_module, "MIN_POINTS", 0)  # exercise the test itself on small sets
    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 4, 5, 8, 9, 17, 40):
        for uv in _point_sets(rng, n).values():
            _check_same_hull(uv)


def test_prefilter_drops_most_points_of_a_dense_segment():
    """Not a correctness property but the point of the prefilter: the interior goes."""
    rng = np.random.default_rng(3)
    uv = rng.uniform(-5, 5, (20000, 2))
    keep = hull_candidates(uv[:, 0].copy(), uv[:, 1].copy())
    assert len(keep) < 0.05 * len(uv)
    full = ConvexHull(uv)
    assert set(full.vertices) <= set(keep)  # every hull vertex is kept


def test_extreme_polygon_is_counter_clockwise():
    rng = np.random.default_rng(5)
    for _ in range(50):
        uv = rng.standard_normal((200, 2)) @ rng.standard_normal((2, 2))
        P = extreme_polygon(uv[:, 0].copy(), uv[:, 1].copy())
        e = np.roll(P, -1, axis=0) - P
        turn = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        assert np.all(turn >= -1e-12 * np.max(np.abs(P)) ** 2)


def test_plane_hull_matches_the_hull_of_all_points():
    rng = np.random.default_rng(11)
    for _ in range(20):
        n = int(rng.integers(300, 4000))
        uv = rng.uniform(-4, 4, (n, 2)) * rng.uniform(0.2, 1.0, 2)
        R = np.linalg.qr(rng.standard_normal((3, 3)))[0]
        p = uv @ R[:2] + 1e-3 * rng.standard_normal((n, 1)) * R[2] + rng.uniform(-20, 20, 3)
        fit = fit_plane(p)
        got, area = plane_hull(p, fit, 0)
        e1, e2, c = fit.eigenvectors[0, :, 2], fit.eigenvectors[0, :, 1], fit.centroid[0]
        q = p - c
        ref = ConvexHull(np.stack([q @ e1, q @ e2], axis=1))
        v = np.stack([q @ e1, q @ e2], axis=1)[ref.vertices]
        np.testing.assert_array_equal(got, c + v[:, :1] * e1 + v[:, 1:] * e2)
        assert abs(area - ref.volume) <= 4 * len(v) * EPS * ref.volume
