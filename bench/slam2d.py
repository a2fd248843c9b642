"""Thin script: ``python bench/slam2d.py [--quick]`` prints the slam2d benchmark (same as
``sigmaslam bench slam2d``)."""

from __future__ import annotations

import sys

from sigmaslam.benchmarks.machine import describe_machine
from sigmaslam.benchmarks.slam2d import run

if __name__ == "__main__":
    print(f"Machine: {describe_machine()}\n")
    print(run(quick="--quick" in sys.argv[1:]))
