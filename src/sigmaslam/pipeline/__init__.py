"""The planar SLAM pipeline (app layer): scans in, trajectory, map, metrics and figures out.

``run_planar_slam(dataset, "rspkf") -> RunResult`` runs one filter; ``write_run(result, out)``
writes its folder; ``run_filters`` shares one plane extraction between several filters and
``write_comparison`` writes their folders and the comparison table.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

#: public name -> the submodule that defines it. Loaded on first use (PEP 562), so that importing
#: one submodule (``pipeline.figure_pool``, ``pipeline.stream``) does not import the whole pipeline
#: and scipy with it: the command line forks its figure process before that import.
_WHERE = {
    "write_comparison": "outputs", "write_run": "outputs",
    "FILTERS": "planar", "NoiseSettings": "planar", "PlanarSlam": "planar", "SlamSettings": "planar",
    "RunResult": "run", "extract_sequence": "run", "run_filters": "run", "run_planar_slam": "run",
    "ScanPlanes": "scans",
}

if TYPE_CHECKING:
    from .outputs import write_comparison, write_run
    from .planar import FILTERS, NoiseSettings, PlanarSlam, SlamSettings
    from .run import RunResult, extract_sequence, run_filters, run_planar_slam
    from .scans import ScanPlanes


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))


__all__ = [
    "FILTERS",
    "NoiseSettings",
    "PlanarSlam",
    "RunResult",
    "ScanPlanes",
    "SlamSettings",
    "extract_sequence",
    "run_filters",
    "run_planar_slam",
    "write_comparison",
    "write_run",
]
