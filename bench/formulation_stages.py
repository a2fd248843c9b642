"""``python bench/formulation_stages.py FOLDER [FILTER] [REPEATS]``: filter time per scan and per
stage (predict, associate, update, augment; ms) of the ``manifold`` and ``se3`` formulations on the
same extracted planes of a scan folder, the runs of the two alternating, medians of REPEATS (3)."""

from __future__ import annotations

import os
import sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from sigmaslam.datasets.uos import UosDataset  # noqa: E402
from sigmaslam.pipeline import SlamSettings, run_planar_slam  # noqa: E402
from sigmaslam.pipeline.run import extract_all  # noqa: E402

STAGES = ("predict", "associate", "update", "augment", "filter")


def main(folder: str, filter_name: str = "ekf", repeats: int = 3) -> None:
    ds = UosDataset(folder)
    sequence = extract_all(ds, workers=0)
    runs: dict[str, list[dict[str, float]]] = {}
    for _ in range(repeats):
        for motion in ("manifold", "se3"):
            r = run_planar_slam(sequence, filter_name, settings=SlamSettings(motion=motion))
            runs.setdefault(motion, []).append({k: float(np.mean(r.timings[k])) * 1e3 for k in STAGES})
    for motion, rows in runs.items():
        print(motion, filter_name, {k: round(float(np.median([row[k] for row in rows])), 2) for k in STAGES})


if __name__ == "__main__":
    main(sys.argv[1], *sys.argv[2:3], *(int(v) for v in sys.argv[3:4]))
