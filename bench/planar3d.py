"""Thin script: ``python bench/planar3d.py [--quick]`` prints the planar3d benchmark (same as
``sigmaslam bench planar3d``)."""

from __future__ import annotations

import os
import sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from sigmaslam.benchmarks.machine import describe_machine  # noqa: E402
from sigmaslam.benchmarks.planar3d import run  # noqa: E402

if __name__ == "__main__":
    print(f"Machine: {describe_machine()}\n")
    print(run(quick="--quick" in sys.argv[1:]))
