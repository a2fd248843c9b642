"""Filters vs the batch smoothing reference on the campus: ``python bench/reference.py [--quick]``."""

from __future__ import annotations

import sys

from sigmaslam.benchmarks.machine import describe_machine
from sigmaslam.benchmarks.reference import run

if __name__ == "__main__":
    print(f"Machine: {describe_machine()}\n")
    print(run(quick="--quick" in sys.argv[1:]))
