"""True association for synthetic data: which true plane of ``world.json`` each measured plane is.

A measured plane ``[n_L, d_L]`` is put in the world frame with the *true* pose of its scan (eq 32:
``n_W = R n_L``, ``d_W = d_L − n_Wᵀp``; centroid and hull ``R x + p``, eq 33). It is labelled with
the true plane whose normal is within ``max_angle`` degrees, whose ``d`` is within ``max_distance``
metres, and whose polygon is within ``max_gap`` metres of the measured hull (or, without a hull, of
the measured centroid) in the plane's own 2D coordinates, so two walls on one infinite plane but far
apart stay apart; among several, the smallest ``|Δd| + gap`` wins. Planes matching no true plane
(clutter, a segment bridging a corner) get ``None``.

:func:`map_truth` counts, for a finished run, the duplicate landmarks and the wrong matches against
those labels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..slam.plane_map import convex_polygon, plane_coordinates, polygon_distance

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
            infinite plane, however far apart its pieces) that some used measurement belongs to.
        duplicates: ``landmarks − true_planes`` (negative: distinct planes shared a landmark).
        wrong_matches: used measurements (``match`` or ``new``) whose true plane differs from the
            majority true plane of their (final) landmark.
        labelled: used measurements with a true plane; ``unlabelled``: without one (clutter, a
            segment across an edge), left out of the counts above.
        shared: landmarks whose measurements come from more than one true plane.
        merges: landmark merges of the run.
        clutter_landmarks: landmarks none of whose used measurements has a true plane (car bodies,
            segments across an edge): part of ``duplicates``, not a plane mapped twice.
        extra_landmarks: landmarks beyond the first of each true plane (by majority): the planes
            mapped twice.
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

    @property
    def landmarks_per_plane(self) -> float:
        """``landmarks / true_planes`` (the acceptance asks ≤ 1.1)."""
        return self.landmarks / self.true_planes if self.true_planes else float("nan")

    def to_dict(self) -> dict:
        return {**asdict(self), "landmarks_per_plane": self.landmarks_per_plane}


def map_truth(
    decisions: Sequence[dict],
    merges: Sequence[dict],
    truth: ArrayLike,
    scans: ArrayLike,
    world: dict,
    n_landmarks: int,
) -> MapTruth:
    """Duplicates and wrong matches of a run against ``world.json``.

    ``decisions`` is the association log (each used decision records ``z``, ``centroid``); each
    used measurement is labelled with :func:`label_planes` at the true pose ``truth[k]`` of its
    scan (``scans[k]`` the scan index), its landmark is followed through ``merges`` to the one it
    ended in, and the true planes are compared as coplanar groups.
    """
    group = {int(p["id"]): int(p.get("group", p["id"])) for p in world.get("planes", [])}
    into = {int(m["merged"]): int(m["landmark"]) for m in merges}

    def final(lid: int) -> int:
        while lid in into:
            lid = into[lid]
        return lid

    k_of = {int(s): k for k, s in enumerate(np.asarray(scans, dtype=int))}
    T = np.asarray(truth, dtype=float)
    by_scan: dict[int, list[dict]] = {}
    for d in decisions:
        if d.get("kind") in ("match", "new") and d.get("landmark") is not None and int(d["scan"]) in k_of:
            by_scan.setdefault(int(d["scan"]), []).append(d)
    members: dict[int, list[int]] = {}
    used: set[int] = set()
    unlabelled = 0
    for scan, ds in by_scan.items():
        labels = label_planes([d["z"] for d in ds], [d["centroid"] for d in ds], T[k_of[scan]], world)
        for d, lab in zip(ds, labels):
            used.add(final(int(d["landmark"])))
            if lab is None:
                unlabelled += 1
            else:
                members.setdefault(final(int(d["landmark"])), []).append(group.get(lab, lab))
    wrong, shared, seen = 0, 0, set()
    majority: dict[int, int] = {}
    for labs in members.values():
        values, counts = np.unique(labs, return_counts=True)
        majority[int(values[np.argmax(counts)])] = majority.get(int(values[np.argmax(counts)]), 0) + 1
        wrong += int(len(labs) - counts.max())
        shared += int(len(values) > 1)
        seen.update(int(v) for v in values)
    return MapTruth(landmarks=int(n_landmarks), true_planes=len(seen),
                    duplicates=int(n_landmarks) - len(seen), wrong_matches=wrong,
                    labelled=sum(len(v) for v in members.values()), unlabelled=unlabelled,
                    shared=shared, merges=len(merges), clutter_landmarks=len(used - set(members)),
                    extra_landmarks=sum(c - 1 for c in majority.values()))
