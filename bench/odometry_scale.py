"""``python bench/odometry_scale.py FOLDER [SCALE]``: a planar run (EKF, default settings) on a
synthetic world folder as it is and with its odometry increments' translations divided by SCALE
(default 1.025, the scale bias of the synthetic worlds' odometry error model), to measure how much
of the error the scale bias causes; prints max position error, NEES average and NEES in band."""

from __future__ import annotations

import dataclasses
import os
import sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from sigmaslam.datasets.uos import UosDataset  # noqa: E402
from sigmaslam.eval.metrics import chi2_band  # noqa: E402
from sigmaslam.geometry import relative_pose  # noqa: E402
from sigmaslam.pipeline import SlamSettings, run_planar_slam  # noqa: E402
from sigmaslam.pipeline.run import extract_all  # noqa: E402


def main(folder: str, scale: float = 1.025) -> None:
    ds = UosDataset(folder)
    seq = extract_all(ds, workers=0)
    T = np.array([s.odometry_pose for s in seq])
    U = relative_pose(T[:-1], T[1:])
    U[:, :3, 3] /= scale
    corrected = [T[0]]
    for u in U:
        corrected.append(corrected[-1] @ u)
    band = chi2_band(6, 1)
    rescaled = [dataclasses.replace(s, odometry_pose=T_k) for s, T_k in zip(seq, corrected, strict=True)]
    for name, s in (("as given", seq), (f"translations / {scale}", rescaled)):
        r = run_planar_slam(s, "ekf", settings=SlamSettings(), ground_truth=ds.ground_truth)
        n = np.array(r.metrics["nees"]["per_scan"][1:])
        print(f"{name}: max position error {r.metrics['position_error']['max']:.3f} m, NEES average "
              f"{n.mean():.2f}, in band {np.mean((n >= band[0]) & (n <= band[1])):.2f}")


if __name__ == "__main__":
    main(sys.argv[1], *(float(v) for v in sys.argv[2:3]))
