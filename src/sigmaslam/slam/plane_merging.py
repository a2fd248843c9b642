"""Duplicate plane landmarks: find two landmarks that are the same plane, condition on it, keep one.

A plane mapped twice (after drift, or from two segments of one infinite plane that the extent test
kept apart) splits its evidence between two landmarks and keeps a loop from closing. Two landmarks
``a`` (kept, the older) and ``b`` are tested with the difference of the planes in minimal
coordinates at ``a``'s normal,

    r(m_a, m_b) = [Bᵀ (n_b − n_a), d_b − d_a]        (3 components, B the tangent basis at n̂_a),

which is linear in the landmarks (``B`` is held fixed at the estimate), with the joint covariance
of the two landmark blocks (their cross-covariance included): the pair is the same plane when
``d² = rᵀ (J P_ab Jᵀ)⁻¹ r < χ²₃(p)`` (J = ∂r/∂(m_a, m_b)) and their normals agree within
``max_normal_angle``, and — with ``extent_margin`` set — their extents touch: the two hulls, put
on ``a``'s plane, come within ``extent_margin`` metres of each other (the association's extent test,
so two pieces of one infinite plane far apart, or two nearly coplanar facets of a bent ground that
only meet at a seam far from where either was seen, stay apart as the association keeps them).
With ``coplanar_probability`` set, the extent test is instead whether one plane explains both over
the union of their extents, touching or not: at every vertex ``p`` of either hull the difference of
the two planes' signed distances,

    δ(p) = (n_b·p + d_b) − (n_a·p + d_a),     σ²(p) = J_p P_ab J_pᵀ   (J_p = ∂δ(p)/∂(m_a, m_b)),

must lie within ``√χ²₁(coplanar_probability)`` standard deviations: the planes must agree at the
corners of the region both were seen over, where two planes that differ part most. Two pieces of
one wall far apart pass it; two facets of a bent ground, or the sides of two cars parked in a row,
whose planes the χ²₃ test cannot tell apart with the landmarks' wide covariances, fail it where
their planes part (docs/benchmarks.md, "merging over the union of the extents").
Merging conditions the whole state on ``r = 0`` — a measurement update of the
pseudo-measurement ``z = 0`` of ``r`` with a noise of ``equality_sigma²`` (the equality is enforced
to that standard deviation; it keeps the innovation covariance positive definite when the two
landmarks are already nearly identical) — by the engine's rule on the two landmark blocks, the rest
of the state following by regression (O(n²)), exact for every rule since ``r`` is linear; then
landmark ``b`` is removed (marginalized) and ``a``'s unit normal restored.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..filter import update
from ..linalg import solve_psd
from ..quantiles import chi2
from .engine import SlamEngine
from .plane_map import PlaneMap, convex_polygon, plane_coordinates, polygon_distance
from .planes import tangent_basis
from .state import SlamState

Array = NDArray[np.float64]

__all__ = ["COPLANAR_PROBABILITY", "PlaneLandmarkMap", "PlaneMerging", "merge_planes", "merged_into",
           "plane_difference_jacobian"]

#: the χ²₁ probability of :meth:`PlaneMerging.coplanar` at each hull vertex (√χ²₁(0.99) = 2.58 σ)
COPLANAR_PROBABILITY = 0.99


def plane_difference_jacobian(n_keep: Array) -> Array:
    """``J = ∂r/∂(m_a, m_b)`` (3 × 8) of the minimal-coordinate difference at the kept normal."""
    B = tangent_basis(n_keep)  # (3, 2)
    J = np.zeros((3, 8))
    J[:2, :3], J[:2, 4:7] = -B.T, B.T
    J[2, 3], J[2, 7] = -1.0, 1.0
    return J


def chart_difference(engine: SlamEngine, state: SlamState, keep: int, drop: int):
    """On S² × R: ``r(δ_a, δ_b) = (m_b ⊞ δ_b) ⊟ (m_a ⊞ δ_a)`` on the tangent points of the two blocks,
    ``r(0) = m_b ⊟ m_a`` (3 components)."""
    M = engine.landmark_manifold
    ma, mb = np.array(state.landmark(keep)), np.array(state.landmark(drop))
    k = M.tangent_size

    def difference(D: Array) -> Array:
        return M.local(M.retract(mb, D[..., k:]), M.retract(ma, D[..., :k]))

    return difference


def merge_planes(engine: SlamEngine, state: SlamState, keep: int, drop: int,
                 equality_sigma: float = 1e-6) -> None:
    """Condition ``state`` on landmarks ``keep`` and ``drop`` being one plane, then remove ``drop``
    (see the module docstring). In place. On S² × R the difference is the chart difference
    (:func:`chart_difference`), through the engine's rule, and the means are retracted."""
    indices = state.indices([keep, drop], with_vehicle=False)
    if getattr(engine, "on_manifold", False):
        delta = np.zeros(state.tangent_dim)
        update(engine.rule, delta, state.P, chart_difference(engine, state, keep, drop), np.zeros(3),
               equality_sigma**2 * np.eye(3), indices=indices, health=engine.health)
        engine.apply_correction(state, delta, [keep, drop])
        state.remove(drop)
        return
    J = plane_difference_jacobian(state.landmark(keep)[:3])

    def difference(X: Array) -> Array:
        return X @ J.T

    update(engine.rule, state.x, state.P, difference, np.zeros(3), equality_sigma**2 * np.eye(3),
           indices=indices, health=engine.health)
    state.remove(drop)
    constrain = getattr(engine.observation, "constrain", None)
    if constrain is not None:
        constrain(state.x, state.P, state.landmark_slice(keep).start)


@dataclass
class PlaneMerging:
    """The map-management policy that merges duplicate plane landmarks (see the module docstring).

    Attributes:
        probability: χ²₃ probability of the equality test.
        max_normal_angle: degrees; landmarks whose normals differ more are never the same plane.
        max_distance: metres; a cheap pre-selection on ``|d_a − d_b|`` before the χ² test.
        equality_sigma: the standard deviation to which the merge enforces the equality.
        extent_margin: metres; with extents given, only landmarks whose hulls come this close on
            the kept plane are merged; None: the χ² test alone.
        coplanar_probability: with extents given, merge only landmarks one plane explains over the
            union of their hulls, at this χ²₁ probability per hull vertex (:meth:`coplanar`); it
            replaces the touching test of ``extent_margin``. None: not used.
        min_observations: with extents given, only landmarks each observed in at least this many
            scans are merged. A landmark seen once may be a curved surface fitted once (a car's
            cabin, a bush), whose wide covariance lets its plane agree with anything nearby.
    """

    probability: float = 0.999
    max_normal_angle: float = 10.0
    max_distance: float = 1.0
    equality_sigma: float = 1e-6
    extent_margin: float | None = None
    coplanar_probability: float | None = None
    min_observations: int = 1
    #: the engine whose formulation the test uses (set by :class:`PlaneLandmarkMap`; None: 4-D planes)
    engine: SlamEngine | None = None

    def touching(self, extents: PlaneMap, keep: int, drop: int, plane: Array) -> bool:
        """Whether the hulls of ``keep`` and ``drop`` come within ``extent_margin`` on ``plane``."""
        if self.extent_margin is None or keep not in extents or drop not in extents:
            return True
        a, b = extents.extents[keep].hull, extents.extents[drop].hull
        if not len(a) or not len(b):
            return True
        P = convex_polygon(plane_coordinates(a, plane))
        Q = convex_polygon(plane_coordinates(b, plane))
        return polygon_distance(P, Q) <= self.extent_margin

    def coplanar(self, state: SlamState, extents: PlaneMap, keep: int, drop: int) -> bool:
        """Whether one plane explains ``keep`` and ``drop`` over the union of their hulls: at every hull
        vertex ``p`` of both, ``|δ(p)| ≤ √χ²₁(coplanar_probability) σ(p)`` (module docstring), with
        the joint covariance of the two landmark blocks."""
        a, b = extents.extents[keep].hull, extents.extents[drop].hull
        V = np.vstack([np.reshape(a, (-1, 3)), np.reshape(b, (-1, 3))])
        if not len(V):
            return True
        idx = state.indices([keep, drop], with_vehicle=False)
        delta, J = self._vertex_differences(state, keep, drop, V)
        s2 = np.einsum("vi,ij,vj->v", J, state.P[np.ix_(idx, idx)], J)
        limit = float(chi2.ppf(self.coplanar_probability, 1))
        return bool(np.all(delta**2 <= limit * s2))

    def _vertex_differences(self, state: SlamState, keep: int, drop: int, V: Array) -> tuple[Array, Array]:
        """``δ(p)`` at the points ``V`` ``(M, 3)`` and its Jacobian ``(M, 2k)`` with respect to the two
        landmark blocks: ``δ(p) = h_p · ([n_b, d_b] − [n_a, d_a])`` with ``h_p = [p, 1]``, so
        ``J_p = [−h_p, h_p]`` on 4-D planes and ``[−h_p T_a, h_p T_b]`` on S² × R (``T`` the
        embedding ``∂(m ⊞ δ)/∂δ`` at δ = 0)."""
        ma, mb = np.array(state.landmark(keep)), np.array(state.landmark(drop))
        H = np.c_[V, np.ones(len(V))]
        delta = H @ (mb[:4] - ma[:4])
        if self.engine is None or not self.engine.on_manifold:
            return delta, np.c_[-H, H]
        M = self.engine.landmark_manifold
        return delta, np.c_[-H @ M.embedding(ma), H @ M.embedding(mb)]

    def duplicates(self, state: SlamState, touched: list[int],
                   extents: PlaneMap | None = None) -> list[tuple[int, int, float]]:
        """Pairs ``(keep, drop, d²)`` among the landmarks, each pair with one of ``touched`` (the
        landmarks a step matched or created), most similar first, each landmark in at most one pair;
        with ``extents``, only pairs whose extents touch (:meth:`touching`)."""
        ids = state.landmark_ids
        if len(ids) < 2 or not touched:
            return []
        M = np.array([state.landmark(lid) for lid in ids])  # (L, 4)
        pos = {lid: j for j, lid in enumerate(ids)}
        gate = float(chi2.ppf(self.probability, 3))
        cos_max = np.cos(np.deg2rad(self.max_normal_angle))
        found = []
        for t in dict.fromkeys(touched):
            if t not in pos:
                continue
            j = pos[t]
            close = (M[:, :3] @ M[j, :3] > cos_max) & (np.abs(M[:, 3] - M[j, 3]) < self.max_distance)
            close[j] = False
            for i in np.nonzero(close)[0]:
                keep, drop = (ids[i], t) if ids[i] < t else (t, ids[i])
                d2 = self.mahalanobis2(state, keep, drop)
                if d2 < gate and (extents is None or self.extents_agree(state, extents, keep, drop)):
                    found.append((d2, keep, drop))
        pairs, used = [], set()
        for d2, keep, drop in sorted(found):
            if keep in used or drop in used:
                continue
            used.update((keep, drop))
            pairs.append((keep, drop, d2))
        return pairs

    def extents_agree(self, state: SlamState, extents: PlaneMap, keep: int, drop: int) -> bool:
        """The extent part of the test: both observed in ``min_observations`` scans, and
        :meth:`coplanar` with ``coplanar_probability``, else :meth:`touching` (true where an extent
        is unknown)."""
        if keep not in extents or drop not in extents:
            return True
        seen = min(extents.extents[keep].n_observations, extents.extents[drop].n_observations)
        if seen < self.min_observations:
            return False
        if self.coplanar_probability is not None:
            return self.coplanar(state, extents, keep, drop)
        return self.touching(extents, keep, drop, state.landmark(keep))

    def mahalanobis2(self, state: SlamState, keep: int, drop: int) -> float:
        """``d² = rᵀ (J P_ab Jᵀ)⁻¹ r`` of the two landmarks' difference (on S² × R the chart difference
        with ``J`` its central differences at δ = 0)."""
        idx = state.indices([keep, drop], with_vehicle=False)
        Pab = state.P[np.ix_(idx, idx)]
        if self.engine is not None and self.engine.on_manifold:
            diff = chart_difference(self.engine, state, keep, drop)
            h = 1e-6
            E = np.eye(len(idx)) * h
            r = diff(np.zeros(len(idx)))
            J = ((diff(E) - diff(-E)) / (2 * h)).T
        else:
            J = plane_difference_jacobian(state.landmark(keep)[:3])
            r = J @ state.x[idx]
        S = J @ Pab @ J.T
        return float(r @ solve_psd(S, r))

    def merge(self, engine: SlamEngine, state: SlamState, touched: list[int],
              extents: PlaneMap | None = None) -> list[tuple[int, int, float]]:
        """Merge every duplicate pair found among ``touched`` and the others; returns the pairs."""
        pairs = self.duplicates(state, touched, extents)
        for keep, drop, _ in pairs:
            merge_planes(engine, state, keep, drop, self.equality_sigma)
        return pairs


class PlaneLandmarkMap:
    """The map management of planar SLAM (the step's map stage): the landmark extents (eq 33) and,
    with a :class:`PlaneMerging` policy, the merging of duplicate landmarks.

    ``record`` returns one event per merge: ``{"kind": "merge", "landmark": keep, "merged": drop,
    "mahalanobis2": d²}``.
    """

    def __init__(self, plane_map: PlaneMap, engine: SlamEngine, merging: PlaneMerging | None = None):
        self.extents = plane_map
        self.engine = engine
        self.merging = merging
        if merging is not None:
            merging.engine = engine

    def record(self, state: SlamState, association, new_ids: list[int], measurements) -> list[dict]:
        self.extents.record(state, association, new_ids, measurements)
        if self.merging is None:
            return []
        touched = [lid for _, lid in association.matches] + list(new_ids)
        pairs = self.merging.merge(self.engine, state, touched, self.extents)
        for keep, drop, _ in pairs:
            self.extents.absorb(keep, drop, state.landmark(keep))
        return [{"kind": "merge", "landmark": keep, "merged": drop, "mahalanobis2": round(float(d2), 4)}
                for keep, drop, d2 in pairs]


def merged_into(merges: Sequence[dict]) -> Callable[[int], int]:
    """The landmark id each id ended in, from a run's merge events (``{"landmark": keep,
    "merged": drop}``, in order, as :class:`PlaneLandmarkMap` records them): a kept landmark may
    itself be merged later, so the chain is followed to its end."""
    into = {int(m["merged"]): int(m["landmark"]) for m in merges}

    def final(lid: int) -> int:
        while lid in into:
            lid = into[lid]
        return lid

    return final
