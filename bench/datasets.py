"""Thin script: ``python bench/datasets.py [--quick]`` prints the datasets benchmark (same as
``sigmaslam bench datasets``)."""

from __future__ import annotations

import sys

from sigmaslam.benchmarks.datasets import run
from sigmaslam.benchmarks.machine import describe_machine

if __name__ == "__main__":
    print(f"Machine: {describe_machine()}\n")
    print(run(quick="--quick" in sys.argv[1:]))
