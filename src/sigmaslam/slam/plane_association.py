"""Plane data association: which measured plane is which landmark, or a new one.

Three tests, in order, for every pair (measured plane i, landmark j):

1. **χ² gate on the innovation.** ``ν = z_i − ẑ_j`` with ``S = C_jj + R_i`` (``C_jj`` the
   linearized covariance of the predicted observation, eq 31, ``R_i`` the measurement noise). A
   unit normal has only two degrees of freedom, so ``ν`` and ``S`` are taken in the minimal
   coordinates ``Bᵢᵀ = blockdiag(Tᵢᵀ, 1)`` (``Tᵢ`` the tangent basis at the measured normal) and
   ``d² = νᵀ B (Bᵀ S B)⁻¹ Bᵀ ν`` is compared with the χ²(3) quantile.
2. **Extent test.** The segment's centroid and hull are put in the world frame (eq 33) and then
   in 2D coordinates of the landmark's current plane. The pair passes when the centroid lies in the
   landmark's scatter ellipse (semi-axes ``√(3λ)``, the half-length of a uniform segment of
   variance λ, grown by the margin) or the two convex hulls are closer than the margin. The margin
   is ``extent_margin``, optionally plus the in-plane uncertainty of where the segment lands, from
   the vehicle's covariance (``extent_pose_probability``, off by default): the segment's world centroid
   ``R(x_v) c + p`` has covariance ``J P_vv Jᵀ`` (J its Jacobian in x_v), whose largest in-plane
   standard deviation σ is scaled by ``sqrt(χ²₂(extent_pose_probability))``. A plane seen again
   after drift is then re-found instead of mapped twice, while two walls on the same infinite
   plane but farther apart than the pose uncertainty explains still fail this test.
3. **One measurement per landmark per scan**: the Hungarian assignment on the negative
   log-likelihood ``d² + ln det S`` among the pairs that passed both tests (``d²`` alone would
   prefer the least certain landmark). A measurement that passed both tests only for landmarks
   already taken by a better measurement is another piece of the same plane: its extent is merged,
   but it does not update the filter twice.
4. **New landmark or discard.** An unmatched measurement inside the wider new-landmark gate of a
   landmark whose extent it overlaps is ambiguous and discarded; every other one is a new landmark.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry import rpy_to_matrix
from ..quantiles import chi2
from .association import Association, Decision
from .manifolds import RotationTranslation, skew
from .observations import Measurements, PredictedObservations
from .plane_map import PlaneMap, polygon_distance
from .planes import tangent_basis, transfer_extent, vehicle_rotation
from .state import SlamState

Array = NDArray[np.float64]


@dataclass
class AssociationSettings:
    """Parameters of :func:`associate_planes`.

    Attributes:
        gate_probability: probability mass inside the χ²(3) innovation gate.
        new_landmark_probability: the wider gate: a plane that matches nothing but lies inside
            it (and overlaps the landmark's extent) is discarded as ambiguous rather than mapped
            twice.
        extent_margin: metres by which the scatter ellipse is grown and within which two hulls
            count as touching (covers doorways, occlusion gaps and drift of the extents) ...
        extent_pose_probability: ... plus ``sqrt(χ²₂(p))`` in-plane standard deviations of the
            segment's world position from the vehicle's covariance (None, the default: the fixed
            margin; 0.999 cost the campus 0.19 m of maximum error at seed 0 and changed nothing on
            the urban world, docs/benchmarks.md "duplicates").
        max_normal_angle: degrees; measured and predicted normals further apart never match.
        prefilter_distance: metres; landmarks whose predicted d differs more from every measured
            one (or whose normal is further than ``max_normal_angle``) are not candidates, which
            keeps the linearized joint prediction small.
        weak_information: τ of the do-no-harm update (:class:`~sigmaslam.slam.degenerate.DoNoHarm`):
            pose directions where a scan's matches carry less than τ times the prior's information
            are not moved by its update, and a match that disagrees beyond ``gate_probability``
            along them is discarded; None (the default): plain updates. See docs/noise.md for why
            it is off by default (it costs the full campus loop accuracy).
    """

    gate_probability: float = 0.999
    new_landmark_probability: float = 1.0 - 1e-6
    extent_margin: float = 1.0
    extent_pose_probability: float | None = None
    max_normal_angle: float = 45.0
    prefilter_distance: float = 3.0
    weak_information: float | None = None

    @property
    def gate(self) -> float:
        """d² threshold of the association gate (χ²(3) quantile)."""
        return float(chi2.ppf(self.gate_probability, 3))

    @property
    def new_landmark_gate(self) -> float:
        """d² below which an unmatched plane is discarded instead of starting a new landmark."""
        return float(chi2.ppf(self.new_landmark_probability, 3))


def innovation_mahalanobis(z: Array, noises: Array, zhat: Array, C: Array,
                           max_normal_angle: float = 45.0) -> tuple[Array, Array]:
    """Squared Mahalanobis distances ``d²[i, j]`` of measured planes to predicted ones (3 dof), and
    ``ln det S₃[i, j]`` of the innovation covariances in the same minimal coordinates.

    Pairs whose measured and predicted normals differ by more than ``max_normal_angle`` degrees
    get ``d² = ∞`` (the minimal coordinates are only valid near the predicted normal, and two faces
    of a wall or two opposite walls at equal distance differ only in the normal's sign).

    Args:
        z: ``(M, 4)`` measured planes ``[n_L, d_L]``; noises: ``(M, 4, 4)`` their noise R.
        zhat: ``(L, 4)`` predicted observations; C: ``(4L, 4L)`` their joint covariance (only the
            diagonal 4×4 blocks are used).
    """
    M, L = len(z), len(zhat)
    if M == 0 or L == 0:
        return np.zeros((M, L)), np.zeros((M, L))
    blocks = C.reshape(L, 4, L, 4)[np.arange(L), :, np.arange(L), :]  # (L, 4, 4)
    B = np.zeros((M, 4, 3))
    B[:, :3, :2] = tangent_basis(z[:, :3])
    B[:, 3, 2] = 1.0
    nu = z[:, None, :] - zhat[None, :, :]  # (M, L, 4)
    S = blocks[None] + noises[:, None]  # (M, L, 4, 4)
    nu3 = np.einsum("mki,mlk->mli", B, nu)
    S3 = np.einsum("mki,mlkj,mjh->mlih", B, S, B)
    sol = np.linalg.solve(S3, nu3[..., None])[..., 0]
    d2 = np.einsum("mli,mli->ml", nu3, sol)
    # the tangent projection is blind to a flipped normal (ν purely radial): such pairs never match
    facing = np.einsum("mi,li->ml", z[:, :3], zhat[:, :3]) > np.cos(np.deg2rad(max_normal_angle))
    return np.where(facing, d2, np.inf), np.linalg.slogdet(S3)[1]


def world_point_covariance(xv: ArrayLike, vehicle_cov: ArrayLike, points: ArrayLike) -> Array:
    """``(K, 3, 3)`` first-order covariances of the world points ``R(x_v) q_k + p`` (eq 33) for the
    sensor-frame points ``q_k`` ``(K, 3)``, from the vehicle covariance ``P_vv`` (6 × 6, ``x_v =
    [p, roll, pitch, yaw]``): ``J_k P_vv J_kᵀ`` with ``J_k = [I | ∂R/∂θ_i q_k]`` (the derivative
    of the rotation by central differences of the angles); for a mean ``[p, q]`` with a tangent
    covariance, ``J_k = [I | −R [q_k]×]``."""
    xv = np.asarray(xv, dtype=float)
    q = np.asarray(points, dtype=float).reshape(-1, 3)
    J = np.zeros((len(q), 3, 6))
    J[:, :, :3] = np.eye(3)
    if xv.shape[-1] == RotationTranslation.mean_size:  # tangent [δp, δθ], R = R̂ Exp(δθ): −R̂ [q]×
        J[:, :, 3:] = -vehicle_rotation(xv) @ skew(q)
    else:
        h = 1e-6
        steps = np.eye(3) * h
        dR = (rpy_to_matrix(xv[3:6] + steps) - rpy_to_matrix(xv[3:6] - steps)) / (2 * h)  # (3, 3, 3)
        J[:, :, 3:] = np.einsum("iab,kb->kai", dR, q)
    P = np.asarray(vehicle_cov, dtype=float)[:6, :6]
    return np.einsum("kai,ij,kbj->kab", J, P, J)


def plausible(z: Array, zhat: Array, max_normal_angle: float, max_distance: float) -> Array:
    """Cheap pre-selection before the χ² gate: ``mask[j]`` is True when some measured plane has a
    normal within ``max_normal_angle`` degrees of landmark j's predicted normal and a distance d
    within ``max_distance`` metres of its predicted one (predicted from the means only)."""
    if len(z) == 0 or len(zhat) == 0:
        return np.zeros(len(zhat), dtype=bool)
    close_n = z[:, :3] @ zhat[:, :3].T
    close = (close_n > np.cos(np.deg2rad(max_normal_angle))) & (
        np.abs(z[:, 3:4] - zhat[None, :, 3]) < max_distance)
    return np.any(close, axis=0)


def extent_overlap(
    plane: Array, landmark_extent, centroid_w: Array, hull_w: Array, margin: float
) -> tuple[bool, float, float]:
    """Extent test of a world-frame segment against a landmark, in the landmark plane's coordinates.

    Returns ``(passed, ellipse_value, hull_distance)`` where ``ellipse_value ≤ 1`` means the
    centroid lies in the grown scatter ellipse and ``hull_distance`` is in metres.
    """
    Bt = tangent_basis(plane[:3])
    G = landmark_extent.centroid @ Bt
    g = np.asarray(centroid_w) @ Bt
    C2 = Bt.T @ landmark_extent.scatter @ Bt
    lam, E = np.linalg.eigh(0.5 * (C2 + C2.T))
    semi = np.sqrt(3.0 * np.maximum(lam, 0.0)) + margin
    ellipse = float(np.sum(((E.T @ (g - G)) / semi) ** 2))
    if ellipse <= 1.0:
        return True, ellipse, float("nan")
    # both hulls are convex polygons in order on (nearly) this plane: their projections stay convex
    P = landmark_extent.hull @ Bt
    Q = np.asarray(hull_w) @ Bt
    dist = polygon_distance(P, Q)
    return dist <= margin, ellipse, dist


def associate_planes(
    xv: ArrayLike,
    features: list,
    z: ArrayLike,
    noises: ArrayLike,
    landmark_ids: list[int],
    landmark_planes: ArrayLike,
    zhat: ArrayLike,
    C: ArrayLike,
    plane_map: PlaneMap,
    settings: AssociationSettings | None = None,
    vehicle_cov: ArrayLike | None = None,
) -> Association:
    """Associate the measured planes of one scan with the landmarks (see the module docstring).

    Args:
        xv: ``(6,)`` predicted vehicle mean (for eq 33).
        features: the measured :class:`~sigmaslam.features.plane.PlaneFeature` list (sensor frame).
        z: ``(M, 4)`` their ``[n_L, d_L]``; noises: ``(M, 4, 4)`` their measurement noise R.
        landmark_ids: the L candidate landmarks; landmark_planes: ``(L, 4)`` their ``[n_W, d_W]``.
        zhat, C: predicted observations ``(L, 4)`` and joint covariance ``(4L, 4L)`` of the
            candidates (the engine's linearized ``predict_observations``, without R).
        plane_map: the landmark extents.
        vehicle_cov: ``(6, 6)`` predicted vehicle covariance, which widens the extent test by the
            uncertainty of where each segment lands (``extent_pose_probability``); None: the
            fixed ``extent_margin``.
    """
    settings = settings or AssociationSettings()
    z = np.asarray(z, dtype=float).reshape(-1, 4)
    noises = np.asarray(noises, dtype=float).reshape(-1, 4, 4)
    zhat = np.asarray(zhat, dtype=float).reshape(-1, 4)
    landmark_planes = np.asarray(landmark_planes, dtype=float).reshape(-1, 4)
    M, L = len(z), len(landmark_ids)
    d2, logdet = innovation_mahalanobis(z, noises, zhat, np.asarray(C, dtype=float),
                                        settings.max_normal_angle)
    gated = d2 <= settings.gate
    near = d2 <= settings.new_landmark_gate  # the wider gate: inside it, never a new landmark
    feasible = np.zeros((M, L), dtype=bool)  # gated and extents overlap
    nearby = np.zeros((M, L), dtype=bool)  # inside the wide gate and extents overlap
    pairs = np.nonzero(near)
    spread = None  # (M, 3, 3) covariances of the segments' world centroids
    if vehicle_cov is not None and settings.extent_pose_probability is not None and len(pairs[0]):
        spread = world_point_covariance(xv, vehicle_cov, [f.centroid for f in features])
        scale = float(np.sqrt(chi2.ppf(settings.extent_pose_probability, 2)))
    for i, j in zip(*pairs):
        feat = features[i]
        G, _, H = transfer_extent(xv, feat.centroid, feat.scatter, feat.hull)
        ext = plane_map.extents[landmark_ids[j]]
        margin = settings.extent_margin
        if spread is not None:
            Bt = tangent_basis(landmark_planes[j, :3])
            margin += scale * float(np.sqrt(max(np.linalg.eigvalsh(Bt.T @ spread[i] @ Bt)[-1], 0.0)))
        nearby[i, j] = extent_overlap(landmark_planes[j], ext, G, H, margin)[0]
    feasible = nearby & gated

    result = Association()
    assigned: dict[int, int] = {}
    if feasible.any():
        # negative log-likelihood: d² + ln det S (d² alone would favour the least certain landmark)
        rows, cols = one_to_one(feasible, d2 + logdet)
        assigned = {int(i): int(j) for i, j in zip(rows, cols)}
    for i in range(M):
        n_gated, n_ext = int(gated[i].sum()), int(feasible[i].sum())
        best = float(d2[i].min()) if L else None
        best = None if best is not None and not np.isfinite(best) else best
        if i in assigned:
            j = assigned[i]
            kind, j_lm, reason = "match", j, "passed gate and extent test"
        elif n_ext > 0:
            j = int(np.argmin(np.where(feasible[i], d2[i], np.inf)))
            kind, j_lm, reason = "extent", j, "landmark already updated by a closer measurement"
        elif nearby[i].any():
            j = int(np.argmin(np.where(nearby[i], d2[i], np.inf)))
            kind, j_lm, reason = "discard", j, "between the gate and the new-landmark gate"
        else:
            reason = ("no landmark in view" if L == 0 else
                      "outside the chi2 gate" if n_gated == 0 else "gated but extents apart")
            result.decisions.append(Decision(i, "new", None, best, reason, n_gated, n_ext))
            continue
        result.decisions.append(Decision(i, kind, landmark_ids[j_lm], float(d2[i, j_lm]), reason,
                                         n_gated, n_ext))
    return result


#: the most assignments :func:`one_to_one` enumerates (∏ over the conflicting rows of the row's
#: feasible pairs + 1) before it hands the conflicting pairs to the Hungarian method
SEARCH_LIMIT = 4096


def one_to_one(feasible: NDArray[np.bool_], cost: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """The feasible pairs ``(i, j)`` of the assignment of least total ``cost`` that pairs as many
    rows with columns as it can, each at most once: the pairs scipy's ``linear_sum_assignment``
    (the Hungarian method) keeps on ``cost`` with 1e12 for infeasible pairs, sorted by row.

    A feasible pair whose row and column have no other feasible pair is in the assignment. The
    other, conflicting, pairs (a few per scan) are assigned exactly by enumerating their
    assignments (most pairs first, then least cost) when they number at most
    :data:`SEARCH_LIMIT`, else by scipy's method; scipy.optimize (~0.1 s of CPU to import) is
    imported only then.
    """
    alone, rows_c, cols_c = conflicts(feasible)
    rows, cols = np.nonzero(alone)
    if len(rows_c) == 0:
        return rows, cols
    f = feasible[rows_c][:, cols_c]
    c = cost[rows_c][:, cols_c]
    if search_size(f) <= SEARCH_LIMIT:
        r, k = _enumerated_assignment(f, c)
    else:
        from scipy.optimize import linear_sum_assignment

        r, k = linear_sum_assignment(np.where(f, c, 1e12))
        keep = f[r, k]
        r, k = r[keep], k[keep]
    rows, cols = np.concatenate([rows, rows_c[r]]), np.concatenate([cols, cols_c[k]])
    order = np.argsort(rows, kind="stable")
    return rows[order], cols[order]


def conflicts(feasible: NDArray[np.bool_]) -> tuple[NDArray[np.bool_], NDArray, NDArray]:
    """The pairs alone in their row and column (a mask), and the rows and columns of the others."""
    alone = feasible & (feasible.sum(axis=1) == 1)[:, None] & (feasible.sum(axis=0) == 1)[None, :]
    rest = feasible & ~alone
    return alone, np.flatnonzero(rest.any(axis=1)), np.flatnonzero(rest.any(axis=0))


def search_size(feasible: NDArray[np.bool_]) -> float:
    """How many assignments the enumeration of ``feasible`` visits at most: ∏ (row's pairs + 1)."""
    return float(np.prod(feasible.sum(axis=1) + 1.0))


def _enumerated_assignment(feasible: NDArray[np.bool_], cost: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """The assignment of one small component by enumeration: each row paired with one of its
    feasible, unused columns or with none; the most pairs, then the least total cost."""
    options = [np.flatnonzero(row).tolist() for row in feasible]
    n_rows = len(options)
    chosen = [-1] * n_rows
    best: dict = {"count": -1, "total": np.inf, "chosen": list(chosen)}
    used: set[int] = set()

    def visit(i: int, count: int, total: float) -> None:
        if count + (n_rows - i) < best["count"]:
            return
        if i == n_rows:
            if count > best["count"] or (count == best["count"] and total < best["total"]):
                best.update(count=count, total=total, chosen=list(chosen))
            return
        for j in options[i]:
            if j not in used:
                used.add(j)
                chosen[i] = j
                visit(i + 1, count + 1, total + float(cost[i, j]))
                used.discard(j)
        chosen[i] = -1
        visit(i + 1, count, total)

    visit(0, 0, 0.0)
    rows = [i for i, j in enumerate(best["chosen"]) if j >= 0]
    return np.asarray(rows, dtype=np.intp), np.asarray([best["chosen"][i] for i in rows], dtype=np.intp)


def scan_reach(features: list) -> float:
    """The farthest distance from the sensor of any measured plane: its hull's farthest vertex (its
    centroid when it has no hull); 0 without planes."""
    far = 0.0
    for f in features:
        hull = getattr(f, "hull", None)
        pts = np.asarray(hull, dtype=float).reshape(-1, 3) if hull is not None and len(hull) else None
        if pts is None:
            pts = np.asarray(f.centroid, dtype=float).reshape(1, 3)
        far = max(far, float(np.sqrt(np.max(np.einsum("ki,ki->k", pts, pts)))))
    return far


class PlaneGating:
    """The associator of planar SLAM (:func:`associate_planes`) for a :class:`~sigmaslam.slam.step.SlamStep`.

    Candidates are the landmarks whose extent comes within ``sensor_range`` of the vehicle's
    position and that :func:`plausible` keeps for some measured plane (from the means only).
    ``sensor_range`` None: the scan's own reach, the farthest hull vertex (or centroid) of its
    measured planes plus ``extent_margin``, so a far façade a long-range lidar sees is compared with
    its landmark whatever the sensor.
    """

    uses_moments = True

    def __init__(self, observation, plane_map: PlaneMap, settings: AssociationSettings | None = None,
                 sensor_range: float | None = None):
        self.observation = observation
        self.map = plane_map
        self.settings = settings or AssociationSettings()
        self.sensor_range = sensor_range

    def candidates(self, state: SlamState, measurements: Measurements) -> list[int]:
        ids = state.landmark_ids
        if not ids:
            return []
        p = state.x[:3]
        reach = self.sensor_range
        if reach is None:
            reach = scan_reach(measurements.features) + self.settings.extent_margin
        centres = np.array([self.map.extents[lid].centroid for lid in ids])
        radii = np.array([self.map.extents[lid].radius for lid in ids])
        near = np.linalg.norm(centres - p, axis=1) - radii <= reach
        ids = [lid for lid, ok in zip(ids, near) if ok]
        if not ids:
            return []
        lm = np.array([state.x[state.landmark_slice(lid)] for lid in ids])
        mean_z = self.observation(state.x[: state.vehicle_size], lm)
        keep = plausible(np.asarray(measurements.z, dtype=float), mean_z, self.settings.max_normal_angle,
                         self.settings.prefilter_distance)
        return [lid for lid, k in zip(ids, keep) if k]

    def __call__(self, predicted: PredictedObservations, measurements: Measurements) -> Association:
        return associate_planes(predicted.vehicle, list(measurements.features), measurements.z,
                                measurements.R, predicted.ids, predicted.landmarks, predicted.zhat,
                                predicted.C, self.map, self.settings, predicted.vehicle_cov)
