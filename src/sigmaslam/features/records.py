"""Plane features as plain JSON-ready records (lists and numbers), and back."""

from __future__ import annotations

import numpy as np

from .plane import PlaneFeature


def plane_to_record(plane: PlaneFeature) -> dict:
    """One :class:`PlaneFeature` as a dict of lists/numbers (point indices left out)."""
    return {
        "normal": plane.normal.tolist(),
        "d": float(plane.d),
        "covariance": plane.covariance.tolist(),
        "centroid": plane.centroid.tolist(),
        "scatter": plane.scatter.tolist(),
        "hull": plane.hull.tolist(),
        "n_points": int(plane.n_points),
        "rms": float(plane.rms),
        "area": float(plane.area),
    }


def plane_from_record(record: dict) -> PlaneFeature:
    """The inverse of :func:`plane_to_record` (without point indices)."""
    return PlaneFeature(
        normal=np.asarray(record["normal"], dtype=float),
        d=float(record["d"]),
        covariance=np.asarray(record["covariance"], dtype=float).reshape(4, 4),
        centroid=np.asarray(record["centroid"], dtype=float),
        scatter=np.asarray(record["scatter"], dtype=float).reshape(3, 3),
        hull=np.asarray(record["hull"], dtype=float).reshape(-1, 3),
        n_points=int(record["n_points"]),
        rms=float(record["rms"]),
        area=float(record.get("area", float("nan"))),
    )
