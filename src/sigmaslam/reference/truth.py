"""True association for synthetic data: which true plane of ``world.json`` each measured plane is.

A measured plane ``[n_L, d_L]`` is put in the world frame with the *true* pose of its scan (eq 32:
``n_W = R n_L``, ``d_W = d_L − n_Wᵀp``; centroid and hull ``R x + p``, eq 33). It is labelled with
the true plane whose normal is within ``max_angle`` degrees, whose ``d`` is within ``max_distance``
metres, and whose polygon is within ``max_gap`` metres of the measured hull (or, without a hull, of
the measured centroid) in the plane's own 2D coordinates, so two walls on one infinite plane but far
apart stay apart; among several, the smallest ``|Δd| + gap`` wins. Planes matching no true plane
(clutter, a segment bridging a corner) get ``None``. :func:`plane_residuals` gives the labelled
planes' residuals against their true planes (the measurement part of ``sigmaslam calibrate``).

:func:`map_truth` counts, for a finished run, the duplicate landmarks and the wrong matches against
those labels. Two true planes that one plane explains within the sensor's noise over the region a
landmark covers (a gently bent ground made of planar facets, seen over a few metres) are one plane
*for that landmark*: its measurements on either are not wrong matches, and the two count as one true
plane seen. The rule, with ``k = coplanar_sigmas`` (3): the normals are within ``max_angle`` and the
region's points, put on one plane, are within ``k σ`` of the other, σ the sensor's point noise along
the beam at the landmark's typical range (``world.json`` ``scanner``: a lidar's ``range_noise``, a
depth camera's ``depth_noise_k r²``). Facets that diverge by more over the landmark's extent stay
distinct: a landmark spanning them is a compromise plane, and its minority measurements are wrong
matches.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..eval.scan_calibration import PlaneResiduals, floor_matrix
from ..features.scoring import planes_in_sensor_frame
from ..slam.manifolds import OrientedPlane
from ..slam.plane_map import convex_polygon, plane_coordinates, polygon_distance
from ..slam.plane_merging import merged_into
from ..slam.planes import level_planes

Array = NDArray[np.float64]


def world_planes(world: dict) -> tuple[Array, Array, list[Array]]:
    """``(ids (P,), planes [n, d] (P, 4), polygons)`` of a ``world.json`` dict."""
    rows = world.get("planes", [])
    ids = np.array([int(p["id"]) for p in rows], dtype=int)
    planes = np.array([[*p["n"], p["d"]] for p in rows], dtype=float).reshape(-1, 4)
    polygons = [np.asarray(p["polygon"], dtype=float).reshape(-1, 3) for p in rows]
    return ids, planes, polygons


def label_planes(
    z: Sequence[ArrayLike],
    centroids: Sequence[ArrayLike],
    true_pose: ArrayLike,
    world: dict,
    hulls: Sequence[ArrayLike] | None = None,
    max_angle: float = 5.0,
    max_distance: float = 0.25,
    max_gap: float = 0.5,
) -> list[int | None]:
    """True plane id (or None) of each measured plane ``z[i] = [n_L, d_L]`` (sensor frame)."""
    ids, true_planes, polygons = world_planes(world)
    if not len(z) or not len(ids):
        return [None] * len(z)
    T = np.asarray(true_pose, dtype=float)
    R, p = T[:3, :3], T[:3, 3]
    Z = np.asarray(z, dtype=float).reshape(-1, 4)
    n_w = Z[:, :3] @ R.T
    n_w /= np.linalg.norm(n_w, axis=1, keepdims=True)
    d_w = Z[:, 3] - n_w @ p
    cos = n_w @ true_planes[:, :3].T  # (M, P)
    dd = np.abs(d_w[:, None] - true_planes[None, :, 3])
    near = (cos > np.cos(np.deg2rad(max_angle))) & (dd < max_distance)
    out: list[int | None] = []
    for i in range(len(Z)):
        if hulls is not None and hulls[i] is not None:
            shape_w = np.asarray(hulls[i], dtype=float).reshape(-1, 3) @ R.T + p
        else:
            shape_w = (R @ np.asarray(centroids[i], dtype=float) + p)[None]
        best, best_score = None, np.inf
        for j in np.flatnonzero(near[i]):
            plane = true_planes[j]
            gap = polygon_distance(convex_polygon(plane_coordinates(shape_w, plane)),
                                   convex_polygon(plane_coordinates(polygons[j], plane)))
            score = dd[i, j] + gap
            if gap <= max_gap and score < best_score:
                best, best_score = int(ids[j]), score
        out.append(best)
    return out


@dataclass
class MapTruth:
    """How a run's plane map compares with the true planes (:func:`map_truth`).

    Attributes:
        landmarks: landmarks in the final map (after merges).
        true_planes: distinct true planes seen: the coplanar ``group`` s of ``world.json`` (one
            infinite plane, however far apart its pieces) that some used measurement belongs to,
            with groups one plane explains over a landmark's region (``joined``) counted once.
        duplicates: ``landmarks − true_planes`` (negative: distinct planes shared a landmark).
        wrong_matches: used measurements (``match`` or ``new``) whose true plane differs from the
            majority true plane of their (final) landmark, and is not one plane with it over the
            landmark's region.
        labelled: used measurements with a true plane; ``unlabelled``: without one (clutter, a
            segment across an edge), left out of the counts above.
        shared: landmarks whose measurements come from more than one true plane (after joining).
        merges: landmark merges of the run.
        clutter_landmarks: landmarks none of whose used measurements has a true plane (curved
            clutter, segments across an edge): part of ``duplicates``, not a plane mapped twice.
        extra_landmarks: landmarks beyond the first of each true plane (by majority): the planes
            mapped twice.
        joined: pairs of distinct true planes found to be one plane within the noise over the
            region of a landmark holding measurements of both.
    """

    landmarks: int
    true_planes: int
    duplicates: int
    wrong_matches: int
    labelled: int
    unlabelled: int
    shared: int
    merges: int
    clutter_landmarks: int = 0
    extra_landmarks: int = 0
    joined: int = 0

    @property
    def landmarks_per_plane(self) -> float:
        """``landmarks / true_planes`` (the acceptance asks ≤ 1.1)."""
        return self.landmarks / self.true_planes if self.true_planes else float("nan")

    def to_dict(self) -> dict:
        return {**asdict(self), "landmarks_per_plane": self.landmarks_per_plane}


def sensor_sigma(world: dict, ranges: ArrayLike) -> Array:
    """The point noise σ (m) along the beam at ``ranges`` of the sensor ``world["scanner"]`` declares.

    A lidar: its ``range_noise``; a depth camera: ``depth_noise_k r²`` (the range taken as the
    depth). NaN when the world declares neither.
    """
    r = np.asarray(ranges, dtype=float)
    scanner = world.get("scanner") if isinstance(world.get("scanner"), dict) else {}
    if scanner.get("type") == "depth camera" and "depth_noise_k" in scanner:
        return float(scanner["depth_noise_k"]) * r**2
    if "range_noise" in scanner:
        return np.full(r.shape, float(scanner["range_noise"]))
    return np.full(r.shape, np.nan)


def one_plane_over(a: ArrayLike, b: ArrayLike, points: ArrayLike, tolerance: float,
                   max_angle: float) -> bool:
    """Whether the planes ``a = [n, d]`` and ``b`` are one plane over ``points`` ``(M, 3)``.

    True when the normals (taken toward the same side) are within ``max_angle`` degrees and every
    point, projected onto ``a``, lies within ``tolerance`` metres of ``b``.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a[:3] @ b[:3] < 0.0:
        b = -b
    if a[:3] @ b[:3] < np.cos(np.deg2rad(max_angle)):
        return False
    X = np.asarray(points, dtype=float).reshape(-1, 3)
    if not len(X) or not np.isfinite(tolerance):
        return False
    on_a = X - (X @ a[:3] + a[3])[:, None] * a[:3]
    return bool(np.max(np.abs(on_a @ b[:3] + b[3])) <= tolerance)


def map_truth(
    decisions: Sequence[dict],
    merges: Sequence[dict],
    truth: ArrayLike,
    scans: ArrayLike,
    world: dict,
    n_landmarks: int,
    regions: Mapping[int, ArrayLike] | None = None,
    coplanar_sigmas: float = 3.0,
    max_angle: float = 5.0,
) -> MapTruth:
    """Duplicates and wrong matches of a run against ``world.json``.

    ``decisions`` is the association log (each used decision records ``z``, ``centroid``); each
    used measurement is labelled with :func:`label_planes` at the true pose ``truth[k]`` of its
    scan (``scans[k]`` the scan index), its landmark is followed through ``merges`` to the one it
    ended in, and the true planes are compared as coplanar groups. ``regions`` maps a final
    landmark id to world points of the region it covers (its hull in ``map.json``); without one,
    the true world positions of its measurements' centroids. Within a landmark, two groups that
    are one plane over that region within ``coplanar_sigmas`` σ of the sensor's noise
    (:func:`one_plane_over`, :func:`sensor_sigma` at the median range of its measurements'
    centroids) count as one (the module's rule).
    """
    group = {int(p["id"]): int(p.get("group", p["id"])) for p in world.get("planes", [])}
    plane_of = {int(p["id"]): np.array([*p["n"], p["d"]], dtype=float) for p in world.get("planes", [])}
    final = merged_into(merges)
    k_of = {int(s): k for k, s in enumerate(np.asarray(scans, dtype=int))}
    T = np.asarray(truth, dtype=float)
    by_scan: dict[int, list[dict]] = {}
    for d in decisions:
        if d.get("kind") in ("match", "new") and d.get("landmark") is not None and int(d["scan"]) in k_of:
            by_scan.setdefault(int(d["scan"]), []).append(d)
    members: dict[int, list[int]] = {}
    where: dict[int, list[Array]] = {}   # true world centroids of each landmark's labelled measurements
    ranges: dict[int, list[float]] = {}
    used: set[int] = set()
    unlabelled = 0
    for scan, ds in by_scan.items():
        Tk = T[k_of[scan]]
        labels = label_planes([d["z"] for d in ds], [d["centroid"] for d in ds], Tk, world)
        for d, lab in zip(ds, labels):
            lid = final(int(d["landmark"]))
            used.add(lid)
            if lab is None:
                unlabelled += 1
                continue
            c = np.asarray(d["centroid"], dtype=float)
            members.setdefault(lid, []).append(group.get(lab, lab))
            where.setdefault(lid, []).append(Tk[:3, :3] @ c + Tk[:3, 3])
            ranges.setdefault(lid, []).append(float(np.linalg.norm(c)))
    parent: dict[int, int] = {}

    def root(g: int) -> int:
        while parent.get(g, g) != g:
            g = parent[g]
        return g

    wrong, shared, joined, seen = 0, 0, 0, set()
    tops: list[int] = []   # each landmark's majority class
    for lid, labs in members.items():
        values = sorted(set(labs))
        seen.update(values)
        cls = {v: v for v in values}   # each group's class within this landmark
        if len(values) > 1:
            region = regions.get(lid) if regions is not None else None
            pts = np.asarray(region if region is not None and len(region) else where[lid], dtype=float)
            tol = coplanar_sigmas * float(sensor_sigma(world, np.median(ranges[lid])))
            for i, a in enumerate(values):
                for b in values[i + 1:]:
                    if cls[b] == b and one_plane_over(plane_of[a], plane_of[b], pts, tol, max_angle):
                        cls[b] = cls[a]
                        joined += 1
                        ra, rb = root(a), root(b)
                        if ra != rb:
                            parent[max(ra, rb)] = min(ra, rb)
        c_values, counts = np.unique([cls[v] for v in labs], return_counts=True)
        tops.append(int(c_values[np.argmax(counts)]))
        wrong += int(len(labs) - counts.max())
        shared += int(len(c_values) > 1)
    majority: dict[int, int] = {}
    for top in tops:
        majority[root(top)] = majority.get(root(top), 0) + 1
    n_true = len({root(g) for g in seen})
    return MapTruth(landmarks=int(n_landmarks), true_planes=n_true,
                    duplicates=int(n_landmarks) - n_true, wrong_matches=wrong,
                    labelled=sum(len(v) for v in members.values()), unlabelled=unlabelled,
                    shared=shared, merges=len(merges), clutter_landmarks=len(used - set(members)),
                    extra_landmarks=sum(c - 1 for c in majority.values()), joined=joined)


def plane_residuals(scans: Sequence[tuple[int, Sequence]], truth: ArrayLike, world: dict, noise,
                    min_points: int = 0) -> PlaneResiduals:
    """The residuals (:class:`~sigmaslam.eval.scan_calibration.PlaneResiduals`) of the measured
    planes of ``scans`` (``(index, planes)`` pairs, planes as the extractor returns them) against the
    true planes of ``world`` (a ``world.json`` dict) seen from the true poses ``truth[index]``, with
    the fit and floor covariances of ``noise``: ``z ⊟ z_true`` on the tangent of S² × R at the true
    plane put in the sensor frame (eq 31), the innovation coordinates of the manifold filter
    (:mod:`sigmaslam.eval.scan_calibration`, docs/calibration.md). Planes with fewer than
    ``min_points`` points (``association.min_points``) are left out, as the filter leaves them out."""
    truth = np.asarray(truth, dtype=float)
    ids, true_planes, _ = world_planes(world)
    M = OrientedPlane()
    res, fit, floor, scan_of, level = [], [], [], [], []
    measured = 0
    for index, planes in scans:
        planes = [p for p in planes if p.n_points >= min_points]
        measured += len(planes)
        if not planes or not len(ids) or index >= len(truth):
            continue
        z = np.array([p.vector for p in planes], dtype=float)
        labels = label_planes(z, [p.centroid for p in planes], truth[index], world, [p.hull for p in planes])
        keep = [i for i, lab in enumerate(labels) if lab is not None]
        if not keep:
            continue
        rows = np.array([int(np.flatnonzero(ids == labels[i])[0]) for i in keep])
        n_l, d_l = planes_in_sensor_frame(true_planes[rows, :3], true_planes[rows, 3], truth[index])
        zt = np.concatenate([n_l, d_l[:, None]], axis=1)
        zk = z[keep]
        zt *= np.where(np.sum(zt[:, :3] * zk[:, :3], axis=1) < 0.0, -1.0, 1.0)[:, None]
        B = M.basis(zt)
        res.append(M.local(zk, zt, basis=B))
        fit.append(M.chart_noise(np.array([planes[i].covariance for i in keep], dtype=float), zt, basis=B))
        floor.append(M.chart_noise(floor_matrix(zk, noise), zt, basis=B))
        scan_of.append(np.full(len(keep), index))
        level.append(level_planes(zk))
    if not res:
        return PlaneResiduals(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3, 3)),
                              np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool), measured)
    return PlaneResiduals(np.concatenate(res), np.concatenate(fit), np.concatenate(floor),
                          np.concatenate(scan_of).astype(np.int64), np.concatenate(level), measured)
