"""Duplicates and wrong matches of a plane map against the true planes (reference/truth.map_truth)."""

from __future__ import annotations

import numpy as np

from sigmaslam.reference.truth import map_truth

WORLD = {"planes": [
    {"id": 0, "n": [0, 0, 1], "d": 0.0, "group": 0,
     "polygon": [[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]]},
    # two façades on the infinite plane x = 10, far apart: one geometric plane (group 1)
    {"id": 1, "n": [-1, 0, 0], "d": 10.0, "group": 1,
     "polygon": [[10, 0, 0], [10, 5, 0], [10, 5, 5], [10, 0, 5]]},
    {"id": 2, "n": [-1, 0, 0], "d": 10.0, "group": 1,
     "polygon": [[10, 40, 0], [10, 45, 0], [10, 45, 5], [10, 40, 5]]},
    {"id": 3, "n": [0, -1, 0], "d": 20.0, "group": 3,
     "polygon": [[0, 20, 0], [5, 20, 0], [5, 20, 5], [0, 20, 5]]},
]}

GROUND = {"z": [0, 0, 1, 1.5], "centroid": [3, 0, -1.5]}       # sensor 1.5 m above the ground
FACADE_A = {"z": [-1, 0, 0, 10.0], "centroid": [10, 2, 1]}
FACADE_B = {"z": [-1, 0, 0, 10.0], "centroid": [10, 42, 1]}
WALL = {"z": [0, -1, 0, 20.0], "centroid": [2, 20, 1]}
CLUTTER = {"z": [0.6, 0.8, 0, 3.0], "centroid": [1, 1, 1]}


def _d(scan, m, kind, lid, plane):
    return {"scan": scan, "measurement": m, "kind": kind, "landmark": lid, **plane}


def test_counts_duplicates_wrong_matches_and_coplanar_groups():
    T = np.eye(4)
    T[2, 3] = 1.5
    truth = np.stack([T, T, T])
    decisions = [
        _d(0, 0, "new", 10, GROUND), _d(0, 1, "new", 11, FACADE_A), _d(0, 2, "new", 13, CLUTTER),
        _d(1, 0, "match", 10, GROUND), _d(1, 1, "new", 12, FACADE_B),  # B: a duplicate of group 1
        _d(1, 2, "match", 11, WALL),                                   # a wrong match
        _d(2, 0, "match", 11, FACADE_A), _d(2, 1, "discard", None, WALL),
        _d(2, 2, "extent", 10, GROUND),                                # neither used
    ]
    t = map_truth(decisions, [], truth, [0, 1, 2], WORLD, n_landmarks=4)
    assert (t.labelled, t.unlabelled) == (6, 1)
    assert t.true_planes == 3            # ground, the façade plane (one group), the wall
    assert t.duplicates == 1 and t.wrong_matches == 1 and t.shared == 1
    assert t.landmarks_per_plane == 4 / 3
    assert (t.clutter_landmarks, t.extra_landmarks) == (1, 1)   # landmark 13; 12 maps group 1 again
    # merging 12 into 11 removes the duplicate: the façade pieces share one landmark, not an error
    merged = map_truth(decisions, [{"landmark": 11, "merged": 12}], truth, [0, 1, 2], WORLD, 3)
    assert (merged.duplicates, merged.wrong_matches, merged.merges) == (0, 1, 1)
    assert (merged.clutter_landmarks, merged.extra_landmarks) == (1, 0)


def _facets(slope: float) -> dict:
    """Two ground facets meeting at x = 0: z = 0 for x < 0, z = slope·x beyond (a gently bent ground)."""
    n1 = np.array([-slope, 0.0, 1.0]) / np.hypot(slope, 1.0)
    return {"scanner": {"range_noise": 0.025}, "planes": [
        {"id": 0, "n": [0, 0, 1], "d": 0.0, "group": 0,
         "polygon": [[-50, -50, 0], [0, -50, 0], [0, 50, 0], [-50, 50, 0]]},
        {"id": 1, "n": n1.tolist(), "d": 0.0, "group": 1,
         "polygon": [[0, -50, 0], [50, -50, 50 * slope], [50, 50, 50 * slope], [0, 50, 0]]},
    ]}


def _ground_at(x: float, slope: float) -> tuple[np.ndarray, dict]:
    """Sensor 1.5 m above the ground at (x, 0), level; its measurement of the facet under it."""
    z = slope * max(x, 0.0)
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, z + 1.5]
    n = np.array([-slope, 0.0, 1.0]) / np.hypot(slope, 1.0) if x > 0 else np.array([0.0, 0.0, 1.0])
    return T, {"z": [*n, float(n @ T[:3, 3] - n[2] * z - n[0] * x)], "centroid": [0.0, 0.0, -1.5]}


def test_facets_are_one_plane_only_where_the_sensor_cannot_tell_them_apart():
    """The rule of reference.truth: two facets are one plane for a landmark when over its region
    they are within 3σ of the sensor (3 × 2.5 cm), and stay distinct when they diverge more."""
    slope = 0.01
    world = _facets(slope)
    (Ta, za), (Tb, zb) = _ground_at(-1.0, slope), _ground_at(1.0, slope)
    decisions = [_d(0, 0, "new", 5, za), _d(1, 0, "match", 5, zb), _d(2, 0, "match", 5, za)]
    truth = np.stack([Ta, Tb, Ta])
    # region 4 m across the seam: the facets differ by 1 cm there, one plane within the noise
    small = {5: np.array([[-2.0, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]])}
    t = map_truth(decisions, [], truth, [0, 1, 2], world, 1, regions=small)
    assert (t.wrong_matches, t.true_planes, t.joined, t.shared) == (0, 1, 1, 0)
    # region 40 m across: they differ by 20 cm at its end, so the landmark is a compromise plane
    big = {5: np.array([[-20.0, -2, 0], [20, -2, 0], [20, 2, 0], [-20, 2, 0]])}
    t = map_truth(decisions, [], truth, [0, 1, 2], world, 1, regions=big)
    assert (t.wrong_matches, t.true_planes, t.joined, t.shared) == (1, 2, 0, 1)
    # the rule off (0 σ): distinct whatever the region
    t = map_truth(decisions, [], truth, [0, 1, 2], world, 1, regions=small, coplanar_sigmas=0.0)
    assert t.wrong_matches == 1


def test_sensor_sigma_from_the_worlds_scanner():
    from sigmaslam.reference.truth import sensor_sigma

    np.testing.assert_allclose(sensor_sigma({"scanner": {"range_noise": 0.03}}, [1.0, 50.0]), [0.03, 0.03])
    depth = {"scanner": {"type": "depth camera", "depth_noise_k": 1.425e-3}}
    np.testing.assert_allclose(sensor_sigma(depth, [2.0, 4.0]), [1.425e-3 * 4, 1.425e-3 * 16])
    assert np.isnan(sensor_sigma({}, 3.0))  # no declared sensor: no plane pair is ever joined
