"""Benchmarks behind ``sigmaslam bench``: each table module has ``run(quick=False) -> str`` (Markdown).

They compare side by side in one process (ratios against a baseline), and state the machine.
``consistency3d`` is a grid of runs with options of its own (``run_grid(grid, out)``), written
into a folder and resumable.
"""
