"""The extractor's fast helpers give exactly what the plain computations they replace give."""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from features_scenes import courtyard, scan_scene
from sigmaslam.features.extract import (
    ExtractionSettings,
    _come_close,
    _largest_component,
    _refit,
    _segment_graph,
    range_noise,
    widen_dense_windows,
)
from sigmaslam.features.fit import _weighted_moments, fit_planes_labelled
from sigmaslam.features.neighbourhoods import GridMoments, grid_index, grid_neighbours_of


def _largest_component_plain(edges, members):
    """The members of the largest connected piece of ``edges`` among them (the first of equals)."""
    i, j = edges
    n = len(members)
    lut = np.full(int(max(members.max(), i.max(initial=0), j.max(initial=0))) + 1, -1)
    lut[members] = np.arange(n)
    li, lj = lut[i], lut[j]
    keep = (li >= 0) & (lj >= 0)
    sub = csr_matrix((np.ones(int(keep.sum())), (li[keep], lj[keep])), shape=(n, n))
    _, comp = connected_components(sub, directed=False)
    return members[comp == np.argmax(np.bincount(comp))]


def test_largest_component_matches_the_plain_subgraph():
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(1, 60))
        members = np.sort(rng.choice(1000, n, replace=False))
        m = int(rng.integers(0, 2 * n))
        edges = (members[rng.integers(0, n, m)], members[rng.integers(0, n, m)])
        graph = _segment_graph(edges, members)
        inside = np.flatnonzero(rng.random(n) < rng.random())
        if len(inside) == 0:
            continue
        got = members[_largest_component(graph, n, inside)]
        assert np.array_equal(got, _largest_component_plain(edges, members[inside]))


def test_refit_matches_a_full_fit():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(500, 3)) * 10.0
    labels = rng.integers(-1, 6, 500)
    fits = fit_planes_labelled(points, labels, 6)
    moved = labels.copy()
    moved[rng.random(500) < 0.1] = -1
    moved[(labels == 2) & (rng.random(500) < 0.5)] = 4
    changed = np.zeros(6, dtype=bool)
    changed[np.unique(np.concatenate([labels[moved != labels], moved[moved != labels]]))[1:]] = True
    got, want = _refit(points, moved, 6, fits, changed), fit_planes_labelled(points, moved, 6)
    for name in ("normal", "d", "centroid", "scatter", "eigenvalues", "eigenvectors", "n_points", "rms"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name


def test_come_close_matches_the_full_query():
    rng = np.random.default_rng(2)
    for _ in range(200):
        pa = rng.random((int(rng.integers(1, 300)), 3)) * rng.uniform(0.1, 5.0, 3)
        pb = rng.random((int(rng.integers(1, 300)), 3)) * rng.uniform(0.1, 5.0, 3) + rng.uniform(-3, 6, 3)
        gap = float(rng.uniform(0.01, 1.0))
        want = bool(np.any(np.isfinite(cKDTree(pa).query(pb, k=1, distance_upper_bound=gap)[0])))
        got = _come_close(pa, pb, (pa.min(axis=0), pa.max(axis=0)), (pb.min(axis=0), pb.max(axis=0)), gap)
        assert got == want


def test_grid_neighbours_of_matches_the_window():
    rng = np.random.default_rng(3)
    for _ in range(50):
        rows, cols = (int(v) for v in rng.integers(1, 12, 2))
        valid = rng.random(rows * cols) < 0.7
        n = int(valid.sum())
        if n == 0:
            continue
        index = grid_index(n, (rows, cols), valid)
        ids = rng.integers(0, n, 20)
        for window in (3, 5):
            r = window // 2
            got = grid_neighbours_of(index, ids, window)
            for row, p in zip(got, ids):
                ri, ci = np.argwhere(index == p)[0]
                want = [index[a, b] if 0 <= a < rows and 0 <= b < cols else -1
                        for a in range(ri - r, ri + r + 1) for b in range(ci - r, ci + r + 1)]
                assert list(row) == want


def test_weighted_moments_match_the_plain_products():
    """Σ σ² J Jᵀ with J = [a1, a2, 1], as the plain loop over the stacked J computes it, to the bit."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        K, M = int(rng.integers(1, 3000)), int(rng.integers(1, 12))
        lab = rng.integers(0, M, K)
        s2, a1, a2 = rng.uniform(1e-6, 1e-2, K), rng.normal(0, 5, K), rng.normal(0, 2, K)
        J = np.stack([a1, a2, np.ones(K)], axis=1)
        plain = np.empty((M, 3, 3))
        for i in range(3):
            for j in range(i, 3):
                plain[:, i, j] = plain[:, j, i] = np.bincount(lab, s2 * J[:, i] * J[:, j], minlength=M)
        np.testing.assert_array_equal(_weighted_moments(lab, s2, a1, a2, M), plain)


def test_widening_rechecks_only_the_widened_windows():
    """widen_dense_windows equals the plain version that re-tests every point before each widening."""
    sc = scan_scene(courtyard(), noise=0.02, seed=1)
    params = ExtractionSettings()
    index = grid_index(len(sc.points), sc.grid_shape, sc.valid)
    moments = GridMoments(sc.points, index)
    local = moments.planes(params.window)
    noise = range_noise(sc.points, local, params, params.window**2)
    plain = moments.planes(params.window)
    limit = np.tan(np.radians(params.max_normal_error))
    widened = []
    for window in (2 * params.window - 1, 4 * params.window - 3):
        weak = np.flatnonzero(noise.along(plain.normal) > limit * np.sqrt(plain.eigenvalues[:, 1]))
        widened.append(len(weak))
        if len(weak) == 0:
            break
        wide = moments.planes(window, subset=weak)
        for name in ("normal", "mean", "rms", "eigenvalues", "count"):
            getattr(plain, name)[weak] = getattr(wide, name)
    assert len(widened) == 2 and widened[1] > 0  # dense windows near the sensor, widened twice
    got = widen_dense_windows(moments, local, noise, params)
    for name in ("normal", "mean", "rms", "eigenvalues", "count"):
        np.testing.assert_array_equal(getattr(got, name), getattr(plain, name))
