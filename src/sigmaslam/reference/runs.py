"""Which factors a finished planar run implies: its odometry, its plane measurements, its decisions.

:func:`filter_association_problem` keeps exactly the measurements the filter used (``match`` and
``new`` decisions of the association log; a plane that only extended a landmark's extent, or was
discarded, adds no factor), with the filter's landmark ids. :func:`true_association_problem` uses
every measured plane that gets a true plane id (:mod:`sigmaslam.reference.truth`), with the true
ids as landmarks: the same odometry and noise, only the association differs. A gap between the two
references is the price of association mistakes; a gap between the filter and the
filter-association reference is the price of filtering (linearization, no re-linearization of the
past).

The measurements come from the association log, which records each plane's ``z = [n_L, d_L]``, its
noise ``R`` and its centroid as the filter used them. For older logs without them, pass the run's
re-extracted planes (``sequence``): the noise is then rebuilt by the filter's own code with the
run's noise settings (after the ``min_points`` filter), and the number of planes per scan must
match the log. A scan whose decisions are flagged ``slip_recovery`` (the filter re-predicted it
with its odometry noise inflated by ``slip_inflation``) gets that inflated ``Q`` here too.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..geometry import state_to_pose
from ..slam.plane_merging import merged_into
from ..slam.planes import plane_measurements
from .problem import PlanarProblem, noise_settings, planar_problem
from .truth import label_planes

Array = NDArray[np.float64]

USED = ("match", "new")


def apply_slip_recovery(problem: PlanarProblem, decisions: Sequence[dict], scans: Array,
                        settings: dict) -> None:
    """Scale ``Q_k`` by ``slip_inflation²`` for the scans whose decisions say ``slip_recovery``: the
    filter predicted those steps again with the wider odometry noise, so the reference uses it too."""
    k_of = {int(s): k for k, s in enumerate(np.asarray(scans, dtype=int))}
    slipped = {k_of[int(d["scan"])] for d in decisions if d.get("slip_recovery") and int(d["scan"]) in k_of}
    factor = float(settings.get("noise", {}).get("slip_inflation", 1.0)) ** 2
    for k in slipped:
        if k >= 1:
            problem.odometry_covariance[k - 1] *= factor


@dataclass
class Measurement:
    """One measured plane of one scan: ``z = [n_L, d_L]``, its noise R, centroid and hull (if known)."""

    z: Array
    R: Array
    centroid: Array
    hull: Array | None = None


def follow_merges(decisions: Sequence[dict], merges: Sequence[dict]) -> list[dict]:
    """The association log with every landmark id replaced by the landmark it was finally merged into
    (``merges``: the run's ``landmark_merges``, in order; a kept landmark may itself be merged later),
    so a batch reference sees one variable per plane, as the filter ended with."""
    if not merges:
        return list(decisions)
    final = merged_into(merges)
    return [{**d, "landmark": final(int(d["landmark"]))} if d.get("landmark") is not None else d
            for d in decisions]


def logged(decisions: Sequence[dict]) -> bool:
    """True when every decision records its measurement (``z``, ``R``, ``centroid``)."""
    return bool(decisions) and all("z" in d and "R" in d and "centroid" in d for d in decisions)


def measurements_from_sequence(sequence: Sequence, settings: dict) -> list[list[Measurement]]:
    """Per scan, every plane the filter saw (``min_points`` applied), with R as the filter builds it
    (:func:`~sigmaslam.slam.planes.plane_measurements` with the run's noise settings)."""
    noise = noise_settings(settings)
    min_points = int(settings.get("min_points", 0))
    out = []
    for item in sequence:
        planes = [p for p in item.planes if p.n_points >= min_points]
        z, R = plane_measurements(planes, noise)
        out.append([Measurement(zi, Ri, np.asarray(p.centroid, dtype=float), np.asarray(p.hull, dtype=float))
                    for zi, Ri, p in zip(z, R, planes)])
    return out


def measurements_from_log(decisions: Sequence[dict], scans: Array) -> list[list[Measurement]]:
    """Per scan, the measurements recorded in the association log, in measurement order."""
    k_of = {int(s): k for k, s in enumerate(scans)}
    out: list[dict[int, Measurement]] = [{} for _ in scans]
    for d in decisions:
        k = k_of.get(int(d["scan"]))
        if k is not None:
            out[k][int(d["measurement"])] = Measurement(np.asarray(d["z"], dtype=float),
                                                        np.asarray(d["R"], dtype=float),
                                                        np.asarray(d["centroid"], dtype=float))
    return [[m[i] for i in sorted(m)] for m in out]


def scan_measurements(decisions: Sequence[dict], scans: Array, settings: dict,
                      sequence: Sequence | None = None, source: str | None = None) -> list[list[Measurement]]:
    """The measurements of every scan: from the log when it records them, else from ``sequence``."""
    scans = np.asarray(scans, dtype=int)
    if logged(decisions):
        return measurements_from_log(decisions, scans)
    if sequence is None:
        raise InputError(source, "the association log does not record the measurements (an older run): "
                                 "re-extract the planes (pass the dataset)")
    got = np.array([int(s.index) for s in sequence])
    if len(got) != len(scans) or np.any(got != scans):
        raise InputError(source, f"the dataset's scans (n = {len(got)}) do not match the run's "
                                 f"(n = {len(scans)})")
    meas = measurements_from_sequence(sequence, settings)
    counts = np.zeros(len(scans), dtype=int)
    k_of = {int(s): k for k, s in enumerate(scans)}
    for d in decisions:
        if int(d["scan"]) in k_of:
            counts[k_of[int(d["scan"])]] += 1
    bad = [k for k, m in enumerate(meas) if len(m) != counts[k]]
    if bad:
        k = bad[0]
        raise InputError(source, f"scan {int(scans[k])}: the run logged {counts[k]} decisions but the "
                                 f"dataset gives {len(meas[k])} planes (other extraction settings or code?)")
    return meas


def filter_association_problem(
    odometry_poses: Array,
    scans: Array,
    x_vehicle: Array,
    landmarks: dict[int, Array],
    decisions: list[dict],
    settings: dict,
    sequence: Sequence | None = None,
    source: str | None = None,
) -> PlanarProblem:
    """The problem of a run with the filter's own association.

    Args:
        odometry_poses: ``(T, 4, 4)`` the scans' ``.pose`` estimates (the odometry).
        scans: ``(T,)`` the run's scan numbers; x_vehicle ``(T, 6)`` its estimates (initial values).
        landmarks: id → the filter's final ``[n_W, d_W]`` (initial values).
        decisions: the association log (one dict per measured plane: scan, measurement, kind, landmark).
        settings: the run's settings dict; sequence: re-extracted planes for logs without measurements.
        source: where the decisions came from (for messages).
    """
    scans = np.asarray(scans, dtype=int)
    meas_by_scan = scan_measurements(decisions, scans, settings, sequence, source)
    k_of = {int(s): k for k, s in enumerate(scans)}
    meas, dropped = [], {"extent_only": 0, "other": 0}
    for row, d in enumerate(decisions):
        kind = d.get("kind")
        if kind not in USED:
            dropped["extent_only" if kind == "extent" else "other"] += 1
            continue
        k = k_of.get(int(d["scan"]))
        i = int(d["measurement"])
        if k is None or i >= len(meas_by_scan[k]) or d.get("landmark") is None:
            raise InputError(source, f"decision for scan {d['scan']} measurement {i} matches no measured "
                                     "plane", line=row + 1)
        m = meas_by_scan[k][i]
        meas.append((k, int(d["landmark"]), m.z, m.R))
    problem = planar_problem(odometry_poses, state_to_pose(np.asarray(x_vehicle, dtype=float)), meas,
                             landmarks, settings, association="filter", dropped=dropped)
    apply_slip_recovery(problem, decisions, scans, settings)
    return problem


def true_association_problem(
    odometry_poses: Array,
    scans: Array,
    x_vehicle: Array,
    decisions: list[dict],
    truth: Array,
    world: dict,
    settings: dict,
    sequence: Sequence | None = None,
    source: str | None = None,
) -> PlanarProblem:
    """The problem with the true association: every plane that gets a true id is a factor.

    Each plane the filter saw is labelled with :func:`~sigmaslam.reference.truth.label_planes` at
    the true pose ``truth[k]`` against the ``world.json`` dict ``world`` (by its hull when the
    planes were re-extracted, else by its centroid). One factor per true plane per scan (the
    filter's rule too). Landmarks start from their first measurement at the filter's pose (eq 32).
    """
    scans = np.asarray(scans, dtype=int)
    meas_by_scan = scan_measurements(decisions, scans, settings, sequence, source)
    meas, unlabelled, repeated = [], 0, 0
    for k, (ms, T) in enumerate(zip(meas_by_scan, np.asarray(truth, dtype=float))):
        labels = label_planes([m.z for m in ms], [m.centroid for m in ms], T, world,
                              hulls=[m.hull for m in ms] if ms and ms[0].hull is not None else None)
        taken: set[int] = set()
        for m, true_id in zip(ms, labels):
            if true_id is None:
                unlabelled += 1
            elif true_id in taken:
                repeated += 1
            else:
                taken.add(true_id)
                meas.append((k, int(true_id), m.z, m.R))
    problem = planar_problem(odometry_poses, state_to_pose(np.asarray(x_vehicle, dtype=float)), meas, None,
                             settings, association="true",
                             dropped={"unlabelled": unlabelled, "repeated_in_scan": repeated})
    apply_slip_recovery(problem, decisions, scans, settings)
    return problem
