"""Plane data association: chi2 gate + extent test + one measurement per landmark per scan."""

from __future__ import annotations

import numpy as np
import pytest

from sigmaslam.features.plane import PlaneFeature
from sigmaslam.geometry import rpy_to_matrix
from sigmaslam.slam.plane_association import AssociationSettings, associate_planes
from sigmaslam.slam.plane_map import PlaneMap, merge_scatter, polygon_distance
from sigmaslam.slam.planes import PlaneObservation, plane_measurement_noise, tangent_basis


def wall_feature(xv, plane_w, corner_a, corner_b, height=3.0, rng=None):
    """The PlaneFeature a sensor at xv measures of the vertical rectangle corner_a→corner_b (world)."""
    rng = rng or np.random.default_rng(0)
    a, b = np.asarray(corner_a, float), np.asarray(corner_b, float)
    s = rng.uniform(0, 1, (400, 1))
    h = rng.uniform(0, height, (400, 1))
    pts_w = a + s * (b - a) + h * np.array([0, 0, 1.0])
    R, p = rpy_to_matrix(xv[3:]), xv[:3]
    pts = (pts_w - p) @ R
    z = PlaneObservation()(xv, plane_w)
    T = tangent_basis(z[:3])
    cov = np.zeros((4, 4))
    cov[:3, :3] = 1e-6 * T @ T.T
    cov[3, 3] = 1e-6
    up = np.array([0, 0, height])
    corners_w = np.array([a, b, b + up, a + up])
    return PlaneFeature(normal=z[:3], d=float(z[3]), covariance=cov, centroid=pts.mean(0),
                        scatter=np.cov(pts.T), hull=(corners_w - p) @ R, n_points=400, rms=0.01)


def predicted(xv, Pv, planes, Pm):
    obs = PlaneObservation()
    zhat = obs(xv, planes)
    L = len(planes)
    C = np.zeros((4 * L, 4 * L))
    for j in range(L):
        Hv, Hm = obs.jacobian(xv, planes[j])
        C[4 * j:4 * j + 4, 4 * j:4 * j + 4] = Hv @ Pv @ Hv.T + Hm @ Pm @ Hm.T
    return zhat, C


def run(xv_true, xv_est, Pv, plane_map, lids, planes, features):
    z = np.array([f.vector for f in features])
    R = np.array([plane_measurement_noise(f.covariance) for f in features])
    zhat, C = predicted(xv_est, Pv, planes, np.eye(4) * 1e-6)
    return associate_planes(xv_est, features, z, R, lids, planes, zhat, C, plane_map,
                            AssociationSettings(extent_margin=1.0))


# the infinite plane x = 10 (normal toward the origin side)
WALL_PLANE = np.array([-1.0, 0.0, 0.0, 10.0])


def test_two_distant_walls_on_the_same_infinite_plane_stay_apart():
    x0 = np.array([0.0, 2.5, 0.0, 0.0, 0.0, 0.0])
    pm = PlaneMap()
    fa = wall_feature(x0, WALL_PLANE, [10, 0, 0], [10, 5, 0])
    pm.add(0, x0, fa, WALL_PLANE, 0)
    x1 = np.array([0.0, 22.5, 0.0, 0.0, 0.0, 0.1])
    fb = wall_feature(x1, WALL_PLANE, [10, 20, 0], [10, 25, 0])
    Pv = np.diag([0.05, 0.05, 0.01, 1e-4, 1e-4, 1e-3])
    res = run(x1, x1, Pv, pm, [0], WALL_PLANE[None], [fb])
    assert res.new == [0] and res.matches == []
    d = res.decisions[0]
    assert d.candidates_gated == 1 and d.candidates_extent == 0  # same infinite plane, far extents
    assert d.reason == "gated but extents apart"
    # the first wall seen again from nearby is matched
    fa2 = wall_feature(x1 * [1, 0.2, 1, 1, 1, 1], WALL_PLANE, [10, 0.5, 0], [10, 4, 0])
    res2 = run(x1, x1 * [1, 0.2, 1, 1, 1, 1], Pv, pm, [0], WALL_PLANE[None], [fa2])
    assert res2.matches == [(0, 0)]


def test_plane_seen_again_after_a_loop_is_reassociated_despite_drift():
    rng = np.random.default_rng(4)
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    walls = {  # id: (plane, corners)
        0: (np.array([-1.0, 0, 0, 10.0]), ([10, -3, 0], [10, 3, 0])),
        1: (np.array([-1.0, 0, 0, 13.0]), ([13, -6, 0], [13, 6, 0])),  # a parallel wall 3 m behind
        2: (np.array([0.0, -1.0, 0, 8.0]), ([0, 8, 0], [9, 8, 0])),
    }
    pm = PlaneMap()
    for lid, (pl, (a, b)) in walls.items():
        pm.add(lid, x0, wall_feature(x0, pl, a, b, rng=rng), pl, 0)
    # back near the start after a loop: the estimate has drifted 0.4 m and 3 degrees in yaw
    x_true = np.array([0.5, -0.5, 0.0, 0.0, 0.0, 0.2])
    x_est = x_true + np.array([0.4, -0.3, 0.05, 0.0, 0.0, np.deg2rad(3)])
    Pv = np.diag([0.3, 0.3, 0.05, 1e-4, 1e-4, np.deg2rad(3) ** 2])
    planes = np.array([walls[k][0] for k in sorted(walls)])
    feats = [wall_feature(x_true, walls[k][0], *walls[k][1], rng=rng) for k in (2, 0)]
    res = run(x_true, x_est, Pv, pm, sorted(walls), planes, feats)
    assert sorted(res.matches) == [(0, 2), (1, 0)]
    assert res.new == []
    # with an overconfident vehicle covariance the gate rejects the drifted pose: the test can fail
    res_tight = run(x_true, x_est, Pv * 1e-4, pm, sorted(walls), planes, feats)
    assert res_tight.matches == []


def test_one_measurement_per_landmark_second_piece_only_extends_it():
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    pm = PlaneMap()
    pm.add(0, x0, wall_feature(x0, WALL_PLANE, [10, -4, 0], [10, 4, 0]), WALL_PLANE, 0)
    pieces = [wall_feature(x0, WALL_PLANE, [10, -4, 0], [10, -1, 0]),
              wall_feature(x0, WALL_PLANE, [10, 0, 0], [10, 6, 0])]
    Pv = np.diag([0.05, 0.05, 0.01, 1e-4, 1e-4, 1e-3])
    res = run(x0, x0, Pv, pm, [0], WALL_PLANE[None], pieces)
    assert len(res.matches) == 1 and len(res.extent_only) == 1 and res.new == []
    # merging the extent grows the hull to cover the new piece
    i, lid = res.extent_only[0]
    pm.merge(lid, x0, pieces[i], WALL_PLANE, 1)
    y = pm.extents[0].hull[:, 1]
    assert y.max() > 5.9 and y.min() < -3.9
    assert np.allclose(pm.extents[0].hull @ WALL_PLANE[:3] + WALL_PLANE[3], 0.0, atol=1e-9)


def test_merge_scatter_matches_pooled_points_and_polygon_distance():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(300, 3)), rng.normal(2.0, 0.5, size=(100, 3))
    n, G, C = merge_scatter(300, a.mean(0), np.cov(a.T, bias=True), 100, b.mean(0), np.cov(b.T, bias=True))
    both = np.vstack([a, b])
    assert n == 400 and np.allclose(G, both.mean(0)) and np.allclose(C, np.cov(both.T, bias=True))
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])
    assert polygon_distance(sq, sq + np.array([3.0, 0])) == 2.0
    assert polygon_distance(sq, sq + np.array([0.5, 0.5])) == 0.0
    assert np.isclose(polygon_distance(sq, sq + np.array([2.0, 2.0])), np.sqrt(2.0))


def test_opposite_walls_at_equal_distance_are_not_confused():
    # the sensor halfway between two parallel walls: both planes have d = 5, normals opposite
    x0 = np.zeros(6)
    pm = PlaneMap()
    left, right = np.array([0.0, -1.0, 0, 5.0]), np.array([0.0, 1.0, 0, 5.0])  # y = 5 and y = -5
    pm.add(0, x0, wall_feature(x0, left, [-3, 5, 0], [3, 5, 0]), left, 0)
    pm.add(1, x0, wall_feature(x0, right, [-3, -5, 0], [3, -5, 0]), right, 0)
    feats = [wall_feature(x0, right, [-3, -5, 0], [3, -5, 0]), wall_feature(x0, left, [-3, 5, 0], [3, 5, 0])]
    Pv = np.diag([0.05, 0.05, 0.01, 1e-4, 1e-4, 1e-3])
    res = run(x0, x0, Pv, pm, [0, 1], np.array([left, right]), feats)
    assert sorted(res.matches) == [(0, 1), (1, 0)]


def test_world_point_covariance_is_the_first_order_spread_of_transferred_points():
    """J P Jᵀ of R(x_v) q + p against the sample covariance of transferred points (small P: first
    order holds; tolerance: the sample covariance's standard error, 5 σ)."""
    from sigmaslam.geometry import rpy_to_matrix
    from sigmaslam.slam.plane_association import world_point_covariance

    rng = np.random.default_rng(4)
    xv = np.array([3.0, -2.0, 0.5, 0.1, -0.2, 1.3])
    A = rng.standard_normal((6, 6)) * 0.01
    P = A @ A.T + np.diag([1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-5])
    q = np.array([[8.0, 2.0, -1.0], [0.5, 12.0, 3.0]])
    C = world_point_covariance(xv, P, q)
    n = 40000
    X = rng.multivariate_normal(xv, P, size=n)
    W = np.einsum("nab,kb->nka", rpy_to_matrix(X[:, 3:6]), q) + X[:, None, :3]
    for k in range(len(q)):
        S = np.cov(W[:, k].T)
        se = np.sqrt((C[k] ** 2 + np.outer(np.diag(C[k]), np.diag(C[k]))) / n)
        assert np.all(np.abs(S - C[k]) <= 5 * se + 1e-3 * np.abs(C[k]).max())


def test_scan_reach_is_the_farthest_plane_point():
    """The association's default candidate range: the farthest hull vertex of the scan's planes
    (the centroid for a plane without a hull), whatever the sensor."""
    from types import SimpleNamespace

    from sigmaslam.slam.plane_association import scan_reach

    far_wall = SimpleNamespace(centroid=np.array([60.0, 0.0, 2.0]),
                               hull=np.array([[60.0, -30.0, 0.0], [60.0, 30.0, 0.0], [60.0, 0.0, 80.0]]))
    no_hull = SimpleNamespace(centroid=np.array([0.0, 3.0, 4.0]), hull=None)
    assert scan_reach([far_wall, no_hull]) == pytest.approx(100.0)
    assert scan_reach([no_hull]) == pytest.approx(5.0)
    assert scan_reach([]) == 0.0


def _hungarian_pairs(feasible, cost) -> set:
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(np.where(feasible, cost, 1e12))
    keep = feasible[rows, cols]
    return set(zip(rows[keep].tolist(), cols[keep].tolist()))


def _gating_patterns(rng, n: int, largest: int):
    for _ in range(n):
        m, k = rng.integers(1, largest + 1, size=2)
        feasible = rng.random((m, k)) < rng.uniform(0.05, 0.9)
        yield feasible, rng.uniform(-5.0, 20.0, size=(m, k))  # d² + ln det S can be negative


def test_one_to_one_is_the_hungarian_assignment():
    """``one_to_one`` keeps the feasible pairs of scipy's least-cost assignment on random gating
    patterns of every density and size up to 12 × 12: only disjoint pairs, conflicts few enough to
    enumerate and conflicts left to scipy all occur."""
    from sigmaslam.slam import plane_association as pa

    rng = np.random.default_rng(7)
    paths = {"disjoint": 0, "enumerated": 0, "hungarian": 0}
    for feasible, cost in _gating_patterns(rng, 600, 12):
        got_rows, got_cols = pa.one_to_one(feasible, cost)
        assert set(zip(np.asarray(got_rows).tolist(), np.asarray(got_cols).tolist())) == \
            _hungarian_pairs(feasible, cost)
        assert np.all(np.diff(got_rows) > 0) and len(set(got_cols.tolist())) == len(got_cols)
        _, rows, cols = pa.conflicts(feasible)
        size = pa.search_size(feasible[np.ix_(rows, cols)])
        paths["disjoint" if len(rows) == 0 else "enumerated" if size <= pa.SEARCH_LIMIT else "hungarian"] += 1
    assert min(paths.values()) > 20, paths  # every path was exercised


def test_one_to_one_needs_no_scipy_optimize_for_small_conflicts(monkeypatch):
    """Conflicts of up to :data:`SEARCH_LIMIT` assignments are solved without scipy.optimize (its
    import costs a run ~0.1 s): with it made unimportable the answers are the Hungarian ones."""
    import sys

    from sigmaslam.slam import plane_association as pa

    rng = np.random.default_rng(11)
    cases = [(f, c, _hungarian_pairs(f, c)) for f, c in _gating_patterns(rng, 200, 4)]  # ≤ 5⁴ assignments
    monkeypatch.setitem(sys.modules, "scipy.optimize", None)  # any import of it now fails
    for feasible, cost, expected in cases:
        _, r, c = pa.conflicts(feasible)
        assert pa.search_size(feasible[np.ix_(r, c)]) <= pa.SEARCH_LIMIT
        rows, cols = pa.one_to_one(feasible, cost)
        assert set(zip(rows.tolist(), cols.tolist())) == expected
