"""Plane extraction benchmark (same as ``sigmaslam bench planes``): ``python bench/planes.py [--quick]``."""

import sys

from sigmaslam.benchmarks.machine import describe_machine
from sigmaslam.benchmarks.planes import run

if __name__ == "__main__":
    print(f"Machine: {describe_machine()}\n")
    print(run(quick="--quick" in sys.argv[1:]))
