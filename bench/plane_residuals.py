"""``python bench/plane_residuals.py FOLDER [--plain | --weighted]``: each labelled plane of a
synthetic world folder (``sigmaslam synth ... --labels``) against its true plane at the true pose,
normalised by its own fit covariance only (no inflation, no floors), per class of true plane.

Prints, per class (wall, ground, box, column): the planes, the quartiles of r² = eᵀ C⁻¹ e (χ²₃:
1.21 / 2.37 / 4.11), the share beyond χ²₃'s 95 % quantile (5 % when consistent), and per tangent
component (two normal tilts, distance) the mean and root-mean-square of e / σ (0 and 1 when
consistent; the standard error of a mean is 1/√n); for the walls the median point count, depth,
incidence, first image column and share of points labelled with another surface of the planes
beyond and within the 95 % quantile. ``--plain``: the plain fit of all points
(``sensor.adjusted_fit = false``); ``--weighted``: ``sensor.weighted_fit = true``. docs/noise.md,
"The plane's (n, d)", has the hall's numbers.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

from sigmaslam.cli.configs import RunConfig  # noqa: E402
from sigmaslam.datasets.uos import UosDataset  # noqa: E402
from sigmaslam.features.extract import PlaneExtractor  # noqa: E402
from sigmaslam.pipeline.run import dataset_ground_truth  # noqa: E402
from sigmaslam.reference.truth import label_planes, planes_in_sensor_frame, world_planes  # noqa: E402
from sigmaslam.slam.manifolds import OrientedPlane  # noqa: E402


def plane_rows(folder: Path, weighted: bool, adjust: bool) -> list[dict]:
    """One row per labelled plane: its class, r², e / σ per component and its pixels' statistics."""
    world = json.loads((folder / "world.json").read_text(encoding="utf-8"))
    scans = UosDataset(folder)
    truth = dataset_ground_truth(scans)
    base = RunConfig()
    s = base.sensor
    extract = PlaneExtractor(base.extraction, s.resolve, s.flatness_probability, weighted, adjust).extract
    ids, true_planes, _ = world_planes(world)
    kinds = {int(p["id"]): p["kind"] for p in world["planes"]}
    M = OrientedPlane()
    rows = []
    for scan in scans:
        planes = [p for p in extract(scan) if p.n_points >= base.association.min_points]
        if not planes:
            continue
        ray_labels = np.load(folder / f"scan{scan.index:03d}.labels.npy")
        pixel = np.flatnonzero(scan.valid)
        z = np.array([p.vector for p in planes])
        labels = label_planes(z, [p.centroid for p in planes], truth[scan.index], world,
                              [p.hull for p in planes])
        for plane, zi, label in zip(planes, z, labels):
            if label is None:
                continue
            r = int(np.flatnonzero(ids == label)[0])
            n_l, d_l = planes_in_sensor_frame(true_planes[r:r + 1, :3], true_planes[r:r + 1, 3],
                                              truth[scan.index])
            zt = np.concatenate([n_l, d_l[:, None]], axis=1)
            zt *= 1.0 if zt[0, :3] @ zi[:3] >= 0 else -1.0
            B = M.basis(zt)
            e = M.local(zi[None], zt, basis=B)[0]
            C = M.chart_noise(plane.covariance[None], zt, basis=B)[0]
            pts = scan.points[plane.point_indices]
            pix = pixel[plane.point_indices]
            u = pts / np.linalg.norm(pts, axis=1, keepdims=True)
            rows.append({"kind": kinds[int(label)], "r2": float(e @ np.linalg.solve(C, e)),
                         "e_over_sigma": (e / np.sqrt(np.diag(C))).tolist(), "n": plane.n_points,
                         "depth": float(np.median(pts[:, 0])),
                         "incidence": float(np.degrees(np.median(np.arccos(np.abs(u @ zt[0, :3]))))),
                         "first_column": int(np.min(pix % scan.grid_shape[1])),
                         "mixed": float(np.mean(ray_labels[pix] != label))})
    return rows


def main(argv: list[str]) -> None:
    folder = Path(argv[0])
    rows = plane_rows(folder, "--weighted" in argv, "--plain" not in argv)
    upper = stats.chi2.ppf(0.95, 3)
    print("class | planes | r² quartiles | beyond 95 % | mean e/σ (tilt 1, tilt 2, d) | rms e/σ")
    for kind in sorted({r["kind"] for r in rows}):
        sel = [r for r in rows if r["kind"] == kind]
        r2 = np.array([r["r2"] for r in sel])
        e = np.array([r["e_over_sigma"] for r in sel])
        q = " / ".join(f"{v:.2f}" for v in np.quantile(r2, [0.25, 0.5, 0.75]))
        mean = ", ".join(f"{v:+.2f}" for v in e.mean(axis=0))
        rms = ", ".join(f"{v:.2f}" for v in np.sqrt(np.mean(e**2, axis=0)))
        print(f"{kind} | {len(sel)} | {q} | {np.mean(r2 > upper):.0%} | {mean} | {rms}")
    walls = [r for r in rows if r["kind"] == "wall"]
    if walls:
        far = np.array([r["r2"] > upper for r in walls])
        print("walls beyond / within 95 %: median " + ", ".join(
            f"{k} {np.median([r[k] for r, f in zip(walls, far) if f]) if far.any() else float('nan'):.3g}"
            f" / {np.median([r[k] for r, f in zip(walls, far) if not f]):.3g}"
            for k in ("n", "depth", "incidence", "first_column", "mixed")))


if __name__ == "__main__":
    main(sys.argv[1:])
