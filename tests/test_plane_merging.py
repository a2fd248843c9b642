"""Duplicate plane landmarks: the equality test and the exact merge (condition on equality, remove one)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from sigmaslam.filter import CovarianceHealth
from sigmaslam.gaussian import make_rule
from sigmaslam.slam.plane_map import LandmarkExtent, PlaneMap
from sigmaslam.slam.plane_merging import PlaneMerging, merge_planes, plane_difference_jacobian
from sigmaslam.slam.state import SlamState

EPS = np.finfo(float).eps


def random_spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.1 * np.eye(n))


def two_plane_state(rng: np.random.Generator, offset: float) -> SlamState:
    """Vehicle (6) + landmark 0 + landmark 1 (the same wall, or ``offset`` m apart) + landmark 2."""
    n = np.array([0.6, 0.8, 0.0])
    planes = [np.r_[n, -4.0], np.r_[n, -4.0 + offset], np.array([0.0, 0.0, 1.0, 0.3])]
    s = SlamState.initial(np.zeros(6), random_spd(rng, 6, 1e-4))
    for lid, m in enumerate(planes):
        cross = 1e-6 * rng.normal(size=(s.dim, 4))
        s.append(lid, m + rng.normal(0, 1e-3, 4), random_spd(rng, 4, 1e-4), cross)
    s.P[...] = 0.5 * (s.P + s.P.T) + 1e-6 * np.eye(s.dim)  # a valid joint covariance
    return s


@pytest.mark.parametrize("rule", ["ekf", "ukf", "ckf", "rspkf"])
def test_merge_is_the_exact_gaussian_conditional(rule):
    """r is linear in the two landmarks, so every rule gives the exact conditional of the joint Gaussian
    on r = 0 (with the equality noise), and removing the merged landmark is its marginal."""
    rng = np.random.default_rng(3)
    s = two_plane_state(rng, 0.0)
    x, P = s.x.copy(), s.P.copy()
    sigma = 1e-6
    J = plane_difference_jacobian(s.landmark(0)[:3])
    idx = s.indices([0, 1], with_vehicle=False)
    H = np.zeros((3, s.dim))
    H[:, idx] = J
    S = H @ P @ H.T + sigma**2 * np.eye(3)
    K = P @ H.T @ np.linalg.inv(S)
    x_ref = x - K @ (H @ x)
    P_ref = P - K @ S @ K.T
    keep = np.r_[0:idx[4], idx[-1] + 1:s.dim]  # everything but landmark 1
    engine = SimpleNamespace(rule=make_rule(rule, rng=np.random.default_rng(0)), health=CovarianceHealth(),
                             observation=SimpleNamespace())  # no unit-norm restoration: compare exactly
    merge_planes(engine, s, 0, 1, equality_sigma=sigma)
    assert s.landmark_ids == [0, 2]
    scale = np.abs(P).max()
    # the regression form (a solve with the two landmarks' block P_ss, then S) and the full-matrix
    # form differ by round-off amplified by the condition numbers of those solves
    amplification = s.dim * EPS * (np.linalg.cond(S) + np.linalg.cond(P[np.ix_(idx, idx)]))
    tol = 10 * amplification * scale
    np.testing.assert_allclose(s.P, P_ref[np.ix_(keep, keep)], rtol=0, atol=tol)
    np.testing.assert_allclose(s.x, x_ref[keep], rtol=0, atol=10 * amplification * np.abs(x).max())
    # the kept plane now carries the evidence of both: its variance is below either one's
    assert np.all(np.diag(s.landmark_cov(0)) <= np.diag(P[np.ix_(idx[:4], idx[:4])]) + tol)


def test_duplicates_found_and_distinct_parallel_planes_kept():
    rng = np.random.default_rng(5)
    policy = PlaneMerging(probability=0.999)
    same = two_plane_state(rng, 0.0)
    assert [(a, b) for a, b, _ in policy.duplicates(same, [1])] == [(0, 1)]
    apart = two_plane_state(rng, 0.5)  # parallel walls 0.5 m apart, σ_d ≈ 1 cm
    assert policy.duplicates(apart, [1]) == []
    assert policy.duplicates(same, []) == []  # only pairs with a landmark the step touched


def test_duplicates_need_touching_extents_when_a_margin_is_set():
    """Two pieces of one plane are merged only once their hulls come within the margin."""
    rng = np.random.default_rng(5)
    same = two_plane_state(rng, 0.0)
    n = same.landmark(0)[:3]
    u = np.cross(n, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    on_plane = -same.landmark(0)[3] * n  # a point of landmark 0's plane

    def patch(shift: float) -> np.ndarray:
        return on_plane + np.array([(a + shift) * u + b * v for a, b in ((0, 0), (2, 0), (2, 2), (0, 2))])

    pm = PlaneMap()
    for lid, shift in ((0, 0.0), (1, 2.0 + 3.0), (2, 0.0)):
        h = patch(shift)
        pm.extents[lid] = LandmarkExtent(h.mean(axis=0), np.eye(3) * 0.1, h, 100, 0, 0)
    policy = PlaneMerging(probability=0.999, extent_margin=1.0)
    assert policy.duplicates(same, [1], pm) == []          # 3 m apart on the plane
    assert [(a, b) for a, b, _ in policy.duplicates(same, [1])] == [(0, 1)]   # no extents: χ² alone
    h = patch(2.0 + 0.8)
    pm.extents[1] = LandmarkExtent(h.mean(axis=0), np.eye(3) * 0.1, h, 100, 0, 0)
    assert [(a, b) for a, b, _ in policy.duplicates(same, [1], pm)] == [(0, 1)]   # 0.8 m ≤ 1 m
    assert [(a, b) for a, b, _ in PlaneMerging(0.999).duplicates(same, [1], pm)] == [(0, 1)]


def test_merge_keeps_the_unit_normal_and_pools_the_extents():
    from sigmaslam.slam.planes import PlaneObservation

    rng = np.random.default_rng(9)
    s = two_plane_state(rng, 0.0)
    engine = SimpleNamespace(rule=make_rule("ukf"), health=CovarianceHealth(), observation=PlaneObservation())
    merge_planes(engine, s, 0, 1)
    assert abs(np.linalg.norm(s.landmark(0)[:3]) - 1.0) < 1e-12
    pm = PlaneMap()
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    pm.extents[0] = LandmarkExtent(np.array([0.5, 0.5, 0]), np.eye(3) * 0.1, square, 100, 3, 9, 2)
    moved = square + np.array([5.0, 0.0, 0.0])
    pm.extents[1] = LandmarkExtent(np.array([5.5, 0.5, 0]), np.eye(3) * 0.1, moved, 300, 1, 4, 1)
    ext = pm.absorb(0, 1, np.array([0.0, 0.0, 1.0, 0.0]))
    assert 1 not in pm and ext.n_points == 400 and (ext.first_scan, ext.last_scan) == (1, 9)
    np.testing.assert_allclose(ext.centroid, [0.5 * 0.25 + 5.5 * 0.75, 0.5, 0.0])
    assert np.ptp(ext.hull[:, 0]) == pytest.approx(6.0) and ext.n_observations == 3


def test_the_reference_follows_chains_of_merges():
    from sigmaslam.reference.runs import follow_merges

    log = [{"scan": 0, "landmark": 4}, {"scan": 1, "landmark": 7}, {"scan": 2, "landmark": None},
           {"scan": 3, "landmark": 2}]
    merges = [{"landmark": 4, "merged": 7}, {"landmark": 2, "merged": 4}]  # 7 → 4, later 4 → 2
    assert [d["landmark"] for d in follow_merges(log, merges)] == [2, 2, None, 2]
    assert follow_merges(log, []) == log


def test_a_scan_whose_matched_landmark_was_merged_reports_its_constraints():
    """The constrained directions of a scan use the kept landmark when a match was merged away."""
    from sigmaslam.pipeline.planar import PlanarSlam, SlamSettings
    from sigmaslam.slam.association import Association, Decision
    from sigmaslam.slam.step import StepOutcome

    slam = PlanarSlam(SlamSettings(filter="ekf", merge_probability=0.999), np.eye(4))
    slam.state.append(0, np.array([0.0, 0.0, 1.0, 0.5]), 1e-4 * np.eye(4), np.zeros((6, 4)))
    merge = {"kind": "merge", "landmark": 0, "merged": 1, "mahalanobis2": 0.1}
    prior = slam.state.P[:6, :6].copy()
    matched = Association([Decision(0, "match", 1, 0.5)])
    outcome = StepOutcome(matched, vehicle_prior=prior, map_events=[merge])
    c = slam.constraints(outcome, scan=3)  # landmark 1 is gone: its constraint is landmark 0's (a floor)
    assert c.scan == 3 and c.n_used == 1 and c.translation_rank == 1



#: √χ²₁(0.99), the coplanar test's limit per hull corner
COPLANAR_LIMIT = 2.5758293035489004


def tilted_pair(k: float, x0: float, sigma: float = 1e-3, manifold: bool = False):
    """Landmark 0: the plane z = 0; landmark 1: the same plane turned by θ = k √2 σ about the y axis,
    so that with independent covariances σ² I (4-D; on S² × R σ² I₃ in the tangent) the χ²₃ value of
    the pair is d² = sin²θ / 2σ² ≈ k². Hulls: 1 m squares on z = 0 at x ∈ [x0, x0 + 1] (landmark 0)
    and [x0 + 4, x0 + 5] (landmark 1), 3 m apart."""
    theta = k * np.sqrt(2.0) * sigma
    size = 3 if manifold else 4
    s = SlamState.initial(np.zeros(6), 1e-6 * np.eye(6))
    planes = (np.array([0.0, 0.0, 1.0, 0.0]), np.array([np.sin(theta), 0.0, np.cos(theta), 0.0]))
    for lid, m in enumerate(planes):
        s.append(lid, m, sigma**2 * np.eye(size), np.zeros((s.tangent_dim, size)))
    pm = PlaneMap()
    for lid, a in ((0, x0), (1, x0 + 4.0)):
        h = np.array([[a, 0, 0], [a + 1, 0, 0], [a + 1, 1, 0], [a, 1, 0]], float)
        pm.extents[lid] = LandmarkExtent(h.mean(axis=0), np.eye(3) * 0.1, h, 100, 0, 0)
    return s, pm


def corner_ratios(s: SlamState, pm: PlaneMap, manifold: bool) -> np.ndarray:
    """|δ(p)| / σ(p) at the hull corners, written out: δ = h_p·(m_1 − m_0), σ² = Σ h_p T C Tᵀ h_pᵀ."""
    from sigmaslam.slam.manifolds import OrientedPlane

    V = np.vstack([pm.extents[0].hull, pm.extents[1].hull])
    H = np.c_[V, np.ones(len(V))]
    delta = H @ (s.landmark(1) - s.landmark(0))
    var = np.zeros(len(V))
    for lid in (0, 1):
        T = OrientedPlane().embedding(s.landmark(lid)) if manifold else np.eye(4)
        var += np.einsum("vi,ij,vj->v", H, T @ s.landmark_cov(lid) @ T.T, H)
    return np.abs(delta) / np.sqrt(var)


@pytest.mark.parametrize("manifold", [False, True])
def test_coplanar_test_merges_pieces_apart_but_not_planes_that_part_over_their_extents(manifold):
    """Every pair passes the χ²₃ test (d² ≈ k² < χ²₃(0.999) = 16.27). Far from the pivot the corner
    ratio tends to k, so with k = 2.2 one plane explains both pieces, 3 m apart, which the touching
    test refuses; with k = 3.3 at 10-15 m from the pivot the planes have parted beyond 2.58 σ. The
    decisions match the corner ratios written out (4-D planes, and S² × R through the embedding)."""
    from sigmaslam.slam.manifolds import OrientedPlane

    policy = PlaneMerging(probability=0.999, coplanar_probability=0.99)
    if manifold:
        policy.engine = SimpleNamespace(on_manifold=True, landmark_manifold=OrientedPlane())
    outcomes = set()
    for k in (1.0, 2.2, 2.8, 3.3):
        for x0 in (-0.5, 0.0, 2.0, 10.0):
            s, pm = tilted_pair(k, x0, manifold=manifold)
            if not manifold:
                # r = [Bᵀ(n_1 − n_0), 0] = [sin θ, 0, 0]: d² = sin²θ / 2σ² = k² (sin θ / θ)²
                theta = k * np.sqrt(2.0) * 1e-3
                d2 = (k * np.sin(theta) / theta) ** 2
                assert policy.mahalanobis2(s, 0, 1) == pytest.approx(d2, rel=1e-9)
            expected = bool(np.all(corner_ratios(s, pm, manifold) <= COPLANAR_LIMIT))
            assert policy.coplanar(s, pm, 0, 1) is expected
            assert ([(a, b) for a, b, _ in policy.duplicates(s, [1], pm)] == [(0, 1)]) is expected
            outcomes.add(expected)
    assert outcomes == {True, False}
    s, pm = tilted_pair(2.2, 0.0, manifold=manifold)
    assert policy.coplanar(s, pm, 0, 1)
    touching = PlaneMerging(probability=0.999, extent_margin=1.0, engine=policy.engine)
    assert touching.duplicates(s, [1], pm) == []
    s, pm = tilted_pair(3.3, 10.0, manifold=manifold)
    assert not policy.coplanar(s, pm, 0, 1)
    assert np.max(corner_ratios(s, pm, manifold)) > 3.2


def test_landmarks_seen_in_fewer_scans_than_min_observations_are_not_merged():
    """A landmark observed in one scan only is no merge candidate until it is observed again."""
    s, pm = tilted_pair(1.0, 0.0)
    policy = PlaneMerging(probability=0.999, coplanar_probability=0.99, min_observations=2)
    assert policy.duplicates(s, [1], pm) == []          # both seen once (LandmarkExtent's default)
    pm.extents[0].n_observations = 5
    assert policy.duplicates(s, [1], pm) == []          # landmark 1 still seen once
    pm.extents[1].n_observations = 2
    assert [(a, b) for a, b, _ in policy.duplicates(s, [1], pm)] == [(0, 1)]
    assert [(a, b) for a, b, _ in policy.duplicates(s, [1])] == [(0, 1)]   # no extents: not applied


def test_min_observations_below_one_is_a_configuration_error():
    from sigmaslam.cli.configs import RunMapSettings
    from sigmaslam.errors import ParameterError

    with pytest.raises(ParameterError, match="merge_min_observations must be at least 1, got 0"):
        RunMapSettings(merge_min_observations=0)
