"""Plane extraction on synthetic ray-cast scans with known planes and clutter."""

from __future__ import annotations

import numpy as np
import pytest

from features_scenes import (
    Cylinder,
    Scene,
    corridor,
    courtyard,
    rect_from_corners,
    scan_scene,
)
from sigmaslam.datasets.scan import Scan
from sigmaslam.errors import ParameterError
from sigmaslam.features.extract import (
    ExtractionSettings,
    PlaneExtractor,
    extract_planes,
    merge_coplanar_segments,
)
from sigmaslam.features.noise import RangeNoise

MAX_ANGLE_DEG = 2.0
MAX_DIST_M = 0.05


def score(scan, planes, min_visible=150):
    """Match extracted planes to true rectangles by majority of their points; angle/distance errors.

    Returns (recall, precision, matches) where matches maps rectangle -> list of (angle°, |Δd|).
    """
    visible = np.flatnonzero(np.bincount(scan.truth[scan.truth >= 0], minlength=len(scan.planes))
                             >= min_visible)
    matches: dict[int, list[tuple[float, float]]] = {}
    good = 0
    for p in planes:
        t = scan.truth[p.point_indices]
        major = np.bincount(t + 1).argmax() - 1
        if major < 0 or np.mean(t == major) < 0.9:
            continue
        true = scan.planes[major]
        ang = np.degrees(np.arccos(min(1.0, abs(true[:3] @ p.normal))))
        dd = abs(p.d - true[3])
        if ang < MAX_ANGLE_DEG and dd < MAX_DIST_M:
            good += 1
            matches.setdefault(int(major), []).append((ang, dd))
    recall = np.mean([v in matches for v in visible])
    precision = good / max(len(planes), 1)
    return recall, precision, matches


@pytest.fixture(scope="module")
def court():
    return scan_scene(courtyard(), noise=0.02, seed=1)


def test_courtyard_organized_recovers_every_plane_and_rejects_clutter(court):
    planes = extract_planes(court.points, court.grid_shape, court.valid)
    recall, precision, matches = score(court, planes)
    assert recall == 1.0
    assert precision == 1.0
    assert all(len(v) == 1 for v in matches.values())  # one segment per plane: no fragments
    errs = np.array([m[0] for m in matches.values()])
    assert errs[:, 0].max() < 0.5 and errs[:, 1].max() < 0.02  # degrees, metres
    # clutter (trunks, crowns, people, car, bush) stays out of the planes
    in_plane = np.zeros(len(court.points), bool)
    for p in planes:
        in_plane[p.point_indices] = True
    clutter = court.truth < 0
    assert clutter.sum() > 500
    assert in_plane[clutter].mean() < 0.02
    # most plane points are assigned
    assert in_plane[~clutter].mean() > 0.9


def test_feature_contents_are_consistent(court):
    planes = PlaneExtractor().extract(Scan(0, court.points, np.eye(4), court.grid_shape, court.valid))
    assert planes and [p.n_points for p in planes] == sorted((p.n_points for p in planes), reverse=True)
    for p in planes:
        assert np.linalg.norm(p.normal) == pytest.approx(1.0)
        assert p.d > 0  # normal toward the sensor at the origin
        assert abs(p.normal @ p.centroid + p.d) < 1e-9
        assert len(p.point_indices) == p.n_points
        np.testing.assert_allclose(court.points[p.point_indices].mean(axis=0), p.centroid, atol=1e-9)
        assert np.abs(p.hull @ p.normal + p.d).max() < 1e-9  # hull vertices on the plane
        assert p.area > 0 and p.hull.shape[0] >= 3
        assert p.covariance.shape == (4, 4) and np.allclose(p.covariance, p.covariance.T)
        assert np.linalg.eigvalsh(p.covariance)[0] > -1e-15
        assert p.rms < 0.03
        assert np.trace(p.scatter) > 0
        assert p.vector.shape == (4,)


def test_extracted_covariance_is_consistent_with_the_true_plane(court):
    """NEES of the true plane in the fit's tangent coordinates stays within a loose χ²(3) bound."""
    planes = extract_planes(court.points, court.grid_shape, court.valid)
    nees = []
    for p in planes:
        t = court.truth[p.point_indices]
        assert np.mean(t == t[0]) > 0.9 and t[0] >= 0
        true = court.planes[t[0]]
        w, V = np.linalg.eigh(p.covariance[:3, :3])
        B = np.zeros((4, 3))
        B[:3, :2], B[3, 2] = V[:, 1:], 1.0  # tangent directions of n, and d
        e = B.T @ (np.r_[p.normal, p.d] - true)
        nees.append(e @ np.linalg.solve(B.T @ p.covariance @ B, e))
    assert np.median(nees) < 7.8  # χ²(3) 95 % point; the median of χ²(3) is 2.4
    assert max(nees) < 40.0


def test_unorganized_cloud_gives_the_same_planes(court):
    rng = np.random.default_rng(7)
    perm = rng.permutation(len(court.points))
    shuffled = court.points[perm]
    planes = extract_planes(shuffled)
    for p in planes:  # map indices back to the organized order for scoring
        p.point_indices = perm[p.point_indices]
    recall, precision, _ = score(court, planes)
    assert recall == 1.0
    assert precision >= 0.85


def test_corridor_floor_ceiling_and_walls():
    sc = scan_scene(corridor(), rows=120, cols=300, noise=0.01, seed=2)
    planes = extract_planes(sc.points, sc.grid_shape, sc.valid)
    recall, precision, matches = score(sc, planes, min_visible=100)
    assert recall == 1.0 and precision == 1.0
    assert set(matches) == {0, 1, 2, 3, 4}


def test_bent_ground_is_split_into_its_two_planes():
    """Two ground planes meeting at a 5° slope change form one smooth region; it is split."""
    h = -1.0
    slope = np.radians(5.0)
    far = np.array([20.0 * np.cos(slope), 0.0, 20.0 * np.sin(slope)])
    rects = [
        rect_from_corners([-10, -10, h], [4, -10, h], [-10, 10, h]),
        rect_from_corners([4, -10, h], np.array([4, -10, h]) + far, [4, 10, h]),
    ]
    sc = scan_scene(Scene(rects), rows=70, cols=240, noise=0.02, el_range=(-60, -2), seed=3)
    planes = extract_planes(sc.points, sc.grid_shape, sc.valid)
    recall, precision, matches = score(sc, planes)
    assert recall == 1.0 and precision == 1.0
    assert len(planes) == 2


def test_wall_cut_by_an_occluder_is_merged():
    """A pole in front of a wall cuts its grid region in two; the pieces are one plane."""
    h = -1.0
    rects = [
        rect_from_corners([-3, -8, h], [12, -8, h], [-3, 8, h]),           # ground
        rect_from_corners([10, -8, h], [10, 8, h], [10, -8, h + 4]),       # wall
    ]
    scene = Scene(rects, [Cylinder(5.0, 0.0, 0.12, h, h + 5.0)])
    sc = scan_scene(scene, rows=80, cols=200, noise=0.02, az_range=(-60, 60), seed=4)
    planes = extract_planes(sc.points, sc.grid_shape, sc.valid)
    assert len(planes) == 2  # ground and wall; nothing on the pole
    wall = [p for p in planes if abs(p.normal[0]) > 0.99]
    assert len(wall) == 1
    ys = sc.points[wall[0].point_indices, 1]
    assert ys.min() < -3 and ys.max() > 3  # both sides of the pole
    # without the merge step the wall comes out in two pieces
    labels = np.full(len(sc.points), -1)
    left = np.flatnonzero((sc.truth == 1) & (sc.points[:, 1] < -1.0))
    right = np.flatnonzero((sc.truth == 1) & (sc.points[:, 1] > 1.0))
    labels[left], labels[right] = 0, 1
    sigma = RangeNoise.given(sc.points, 0.02, 0.0, 0.005)
    merged = merge_coplanar_segments(sc.points, labels, sigma, ExtractionSettings(merge_gap=3.0))
    assert merged[left[0]] == merged[right[0]] >= 0
    apart = merge_coplanar_segments(sc.points, labels, sigma, ExtractionSettings(merge_gap=0.3))
    assert apart[left[0]] != apart[right[0]]


def test_pure_clutter_gives_no_planes():
    rng = np.random.default_rng(5)
    pts = rng.uniform(-5, 5, size=(5000, 3))
    assert extract_planes(pts) == []
    assert extract_planes(np.zeros((0, 3))) == []


def test_bad_parameters_and_input_are_reported():
    with pytest.raises(ParameterError):
        ExtractionSettings(window=4)
    with pytest.raises(ParameterError):
        ExtractionSettings(edge_angle=-1.0)
    with pytest.raises(ParameterError):
        ExtractionSettings(noise_quantile=1.5)
    with pytest.raises(ParameterError):
        extract_planes(np.zeros((10, 2)))
    with pytest.raises(ParameterError):
        extract_planes(np.full((100, 3), np.nan))
    with pytest.raises(ParameterError, match="grid"):
        extract_planes(np.ones((100, 3)), grid_shape=(10, 11))
    with pytest.raises(ParameterError, match="valid mask"):
        extract_planes(np.ones((100, 3)), grid_shape=(10, 11), valid=np.ones(110, bool))


def test_range_noise_is_estimated_per_scan_and_projected_on_normals(court):
    """σ_r is recovered from the local planes (2 cm in the scene); σ_⊥ = σ_r |nᵀu| floored."""
    from sigmaslam.features.neighbourhoods import GridMoments, grid_index
    from sigmaslam.features.noise import RangeNoise

    index = grid_index(len(court.points), court.grid_shape, court.valid)
    local = GridMoments(court.points, index).planes(5)
    est = RangeNoise.estimate(court.points, local, 25, 0.25, 8, 0.005)
    assert 0.015 < np.median(est.sigma_r) < 0.025
    given = RangeNoise.given(court.points, 0.02, 0.001, 0.005)
    r = np.linalg.norm(court.points, axis=1)
    np.testing.assert_allclose(given.sigma_r, 0.02 + 0.001 * r)
    head_on = given.beam.copy()  # a normal along the beam sees the full range noise
    np.testing.assert_allclose(given.along(head_on), np.maximum(given.sigma_r, 0.005))
    grazing = np.cross(given.beam, [0.0, 0.0, 1.0])  # perpendicular to the beam: only the floor
    ok = np.linalg.norm(grazing, axis=1) > 0.5
    grazing[ok] /= np.linalg.norm(grazing[ok], axis=1, keepdims=True)
    np.testing.assert_allclose(given.along(grazing[ok], np.flatnonzero(ok)), 0.005, atol=1e-12)


def test_full_turn_grids_are_joined_across_their_seam():
    from sigmaslam.features.neighbourhoods import grid_index, wrapping_axes

    full = scan_scene(courtyard(), rows=40, cols=120, az_range=(-180.0, 180.0), seed=8)
    half = scan_scene(courtyard(), rows=40, cols=120, az_range=(-90.0, 90.0), seed=8)
    for sc, expected in ((full, (False, True)), (half, (False, False))):
        index = grid_index(len(sc.points), sc.grid_shape, sc.valid)
        assert wrapping_axes(sc.points, index) == expected


def test_grid_edges_computed_on_the_grid_are_the_per_edge_ones():
    """The vectorized step 3 of organized scans gives the same pairs, in the same order, as testing
    every grid-adjacent pair (with and without wrapping seams)."""
    from sigmaslam.features.extract import coplanar_edges, grid_coplanar_edges, planar_points, range_noise
    from sigmaslam.features.neighbourhoods import GridMoments, grid_edges, grid_index, wrapping_axes

    full = scan_scene(courtyard(), rows=40, cols=120, az_range=(-180.0, 180.0), seed=8)
    params = ExtractionSettings()
    index = grid_index(len(full.points), full.grid_shape, full.valid)
    assert index.min() < 0  # some cells have no point
    local = GridMoments(full.points, index).planes(params.window)
    noise = range_noise(full.points, local, params, params.window**2)
    sigma = noise.along(local.normal)
    planar = planar_points(local, sigma, params)
    assert wrapping_axes(full.points, index, noise.beam) == wrapping_axes(full.points, index) == (False, True)
    for wrap in ((False, False), (True, False), (False, True), (True, True)):
        fast = grid_coplanar_edges(full.points, local, planar, index, wrap, sigma, params)
        slow = coplanar_edges(full.points, local, planar, *grid_edges(index, wrap), sigma, params)
        assert len(slow[0]) > 1000
        np.testing.assert_array_equal(fast[0], slow[0])
        np.testing.assert_array_equal(fast[1], slow[1])


def test_local_planes_match_a_direct_eigen_decomposition(court):
    """Integral-image windows against an explicit PCA of the same window's points."""
    from sigmaslam.features.neighbourhoods import GridMoments, grid_index, grid_neighbours_of

    index = grid_index(len(court.points), court.grid_shape, court.valid)
    moments = GridMoments(court.points, index)
    ids = np.arange(0, len(court.points), 97)
    for window in (3, 5, 9):
        local = moments.planes(window, subset=ids)
        table = grid_neighbours_of(index, ids, window, moments.where)
        for k, row in enumerate(table):
            q = court.points[row[row >= 0]]
            w, V = np.linalg.eigh(np.cov(q.T, bias=True) * len(q))
            assert local.count[k] == len(q)
            np.testing.assert_allclose(local.mean[k], q.mean(axis=0), atol=1e-9)
            np.testing.assert_allclose(local.eigenvalues[k], w, rtol=1e-6, atol=1e-9)
            if w[1] > 10 * w[0] + 1e-9:
                assert abs(abs(local.normal[k] @ V[:, 0]) - 1.0) < 1e-6


def test_range_bands_are_the_sorted_bands_with_and_without_ties():
    from sigmaslam.features.noise import _range_bands

    rng = np.random.default_rng(5)
    for trial in range(60):
        n, bands = int(rng.integers(80, 3000)), int(rng.integers(1, 12))
        r = rng.random(n) * 30.0
        if trial % 2:
            r = np.round(r, 1)  # many ties, some across band boundaries
        ids = np.sort(rng.choice(10 * n, n, replace=False))
        want = np.array_split(ids[np.argsort(r, kind="stable")], bands)
        got = _range_bands(ids, r, bands)
        assert len(got) == len(want) == bands
        for a, b in zip(want, got):
            np.testing.assert_array_equal(np.sort(a), np.sort(b))


def test_ring_lidar_ground_is_found():
    """A 16-ring spinning lidar over flat ground: the ground's grid windows span metres across
    rings and centimetres along them (λ1/λ2 ≈ 1e-4), yet they fix a normal to well within the
    noise, so the ground is one plane at the right height."""
    rng = np.random.default_rng(3)
    az = np.radians(np.arange(1800) * 0.2)
    el = np.radians(np.linspace(-15.0, 15.0, 16))
    A, EL = np.meshgrid(az, el, indexing="ij")
    u = np.stack([np.cos(EL) * np.cos(A), np.cos(EL) * np.sin(A), np.sin(EL)], axis=-1).reshape(-1, 3)
    h, sigma_r = 1.8, 0.03
    down = u[:, 2] < -1e-6
    r = np.where(down, h / np.maximum(-u[:, 2], 1e-12), np.inf)
    valid = down & (r < 100.0)
    pts = u[valid] * (r[valid] + sigma_r * rng.standard_normal(int(valid.sum())))[:, None]
    planes = extract_planes(pts, (1800, 16), valid)
    assert len(planes) == 1
    g = planes[0]
    np.testing.assert_allclose(np.abs(g.normal), [0, 0, 1], atol=np.radians(1.0))
    assert g.d == pytest.approx(h, abs=0.05)
    assert g.n_points >= 0.9 * valid.sum()


def test_a_plane_through_the_sensor_is_not_a_plane_feature():
    """Points on a plane that contains the sensor (every ray grazes it: a rotating scanner's sweep,
    two depth-image columns along a wall seen edge-on) are rejected by ``max_incidence``; the wall
    beside them is kept, and with the test off (90°) both are planes."""
    rng = np.random.default_rng(11)
    u, v = rng.uniform(2.0, 6.0, 4000), rng.uniform(-2.0, 2.0, 4000)
    fan = np.column_stack([u, v, 0.005 * rng.standard_normal(4000)])                   # z = 0: d = 0
    wall = np.column_stack([8.0 + 0.005 * rng.standard_normal(4000), rng.uniform(-3, 3, 4000),
                            rng.uniform(-1.0, 2.0, 4000)])                               # x = 8: d = 8
    points = np.vstack([fan, wall])
    kept = extract_planes(points)
    assert [round(abs(p.d)) for p in kept] == [8]
    both = extract_planes(points, params=ExtractionSettings(max_incidence=90.0))
    assert sorted(round(abs(p.d)) for p in both) == [0, 8]


def test_max_incidence_must_be_an_angle_up_to_90():
    for bad in (0.0, -5.0, 91.0, float("nan")):
        with pytest.raises(ParameterError, match="max_incidence"):
            ExtractionSettings(max_incidence=bad)
