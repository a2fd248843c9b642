"""Benchmarks behind ``sigmaslam bench``: each module has ``run(quick=False) -> str`` (Markdown).

They compare side by side in one process (ratios against a baseline), and state the machine.
"""
