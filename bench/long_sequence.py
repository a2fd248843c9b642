"""Thin script: ``python bench/long_sequence.py [--quick]`` prints the long-sequence memory benchmark
(same as ``sigmaslam bench long``)."""

from __future__ import annotations

import sys

from sigmaslam.benchmarks.long_sequence import run
from sigmaslam.benchmarks.machine import describe_machine

if __name__ == "__main__":
    print(f"Machine: {describe_machine()}\n")
    print(run(quick="--quick" in sys.argv[1:]))
