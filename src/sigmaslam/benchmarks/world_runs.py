"""The skeleton shared by the world × seed benchmarks of planar SLAM (``consistency3d``, ``study3d``).

Each of them synthesizes a world × seed once (:func:`synthesize_and_extract`: the world as
``sigmaslam synth`` writes it, its planes as ``sigmaslam run`` extracts them), runs several
settings on the same extracted planes (common random numbers) and writes one result folder per run
(:func:`run_and_write`: ``metrics.json``, ``run.json`` and the benchmark's ``bench.json``, in one
atomic rename). A folder that is complete and was made with the same settings is read back, not
run again (:func:`reusable`), so an interrupted benchmark resumes where it stopped. The jobs
(one world × seed each) run through :func:`sigmaslam.jobs.run_jobs` (in this process, on a local
process pool or on Dask). Also here: the command-line list parsers, the one-run NEES band and its
numbers, the refusal to write into a foreign folder, and the Markdown table helpers.
"""

from __future__ import annotations

import datetime
import json
import os
import tempfile
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from ..datasets.registry import open_dataset
from ..datasets.worlds import WORLDS, default_scans, generate_world
from ..errors import ParameterError, SigmaslamError
from ..eval.metrics import chi2_band, nees_in_band
from ..outputs import atomic_output_dir, json_safe
from ..pipeline import SlamSettings, run_planar_slam
from ..pipeline.outputs import write_run_files
from ..pipeline.run import extract_all

#: the vehicle state's degrees of freedom and the band's confidence (issue 13)
NEES_DOF = 6
CONFIDENCE = 0.95
#: the NEES is counted from this scan on: scan 0 is the anchor, the filter's given first pose (its
#: error is 0 by construction, an ε of 0 that says nothing about the filter)
FIRST_SCAN = 1
#: a run folder is complete when it holds these (written last, in one atomic rename)
RUN_FILES = ("metrics.json", "run.json", "bench.json")


def parse_list(text: str, option: str) -> tuple[str, ...]:
    """A comma list (``--worlds``, ``--filters``, ``--motions``) as a tuple of lower-case names."""
    names = tuple(v.strip().lower() for v in text.split(",") if v.strip())
    if not names:
        raise ParameterError(f"{option}: empty list {text!r}")
    return names


def check_names(option: str, given: Sequence[str], known: Sequence[str]) -> None:
    """Raise unless ``given`` is a non-empty list of distinct names out of ``known``."""
    if not given:
        raise ParameterError(f"{option}: empty list")
    bad = [v for v in given if v not in known]
    if bad:
        raise ParameterError(f"{option}: unknown {', '.join(bad)}; choose from {', '.join(known)}")
    if len(set(given)) != len(given):
        raise ParameterError(f"{option}: {', '.join(given)} names one twice")


def parse_seeds(text: str) -> tuple[int, ...]:
    """``--seeds``: a range ``A-B`` (inclusive), a comma list of seeds and ranges (``0,3,5-7``), or a
    single number N meaning a count: seeds ``0 … N−1``."""
    text = text.strip()
    if text.isdigit():
        n = int(text)
        if n < 1:
            raise ParameterError(f"--seeds: a count must be ≥ 1, got {text} (seed 0 alone: 0-0)")
        return tuple(range(n))
    seeds: list[int] = []
    for part in text.split(","):
        a, sep, b = part.strip().partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError:
            raise ParameterError(f"--seeds: {text!r} is not a count, a range A-B or a comma list") from None
        if hi < lo:
            raise ParameterError(f"--seeds: empty range {part.strip()!r}")
        seeds.extend(range(lo, hi + 1))
    return tuple(seeds)


def nees_band(dof: int = NEES_DOF, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The two-sided ``confidence`` band of one run's NEES ε_k ~ χ²(dof):
    [χ²⁻¹_dof((1 − c)/2), χ²⁻¹_dof((1 + c)/2)] (:func:`~sigmaslam.eval.metrics.chi2_band`, M = 1)."""
    return chi2_band(dof, 1, confidence)


def nees_numbers(per_scan: Sequence[float | None], band: tuple[float, float],
                 first: int = FIRST_SCAN) -> dict:
    """:func:`~sigmaslam.eval.metrics.nees_in_band` from scan ``first`` (:data:`FIRST_SCAN`) on."""
    return nees_in_band(per_scan, band, first)


def parse_scans(text: str) -> int | None:
    """``--scans``: a number of scans, or ``all`` / ``route`` (None: each world's whole route)."""
    if text.strip().lower() in ("all", "route"):
        return None
    try:
        return int(text)
    except ValueError:
        raise ParameterError(f"--scans: {text!r} is not a number of scans or 'all'") from None


class WorldSeedGrid:
    """What the grids of these benchmarks share (a mixin of their frozen dataclasses, which hold
    ``worlds``, ``seeds`` and ``n_scans``): the checks of the seeds and the number of scans, the
    scans of a world and the world × seed jobs."""

    worlds: tuple[str, ...]
    seeds: tuple[int, ...]
    n_scans: int | None

    def check_worlds_seeds_scans(self) -> None:
        """Raise unless the worlds are known, the seeds distinct and ≥ 0, and ``n_scans`` None or ≥ 2."""
        check_names("--worlds", self.worlds, WORLDS)
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise ParameterError(f"--seeds: need distinct seeds ≥ 0, got {list(self.seeds)}")
        if self.n_scans is not None and self.n_scans < 2:
            raise ParameterError(f"--scans: need at least 2 scans, got {self.n_scans}")

    def scans(self, world: str) -> int:
        """The number of scans of ``world`` in this grid."""
        return default_scans(world) if self.n_scans is None else self.n_scans

    def jobs(self) -> list[tuple[str, int]]:
        """The world × seed pairs, longest world first (so parallel workers finish together)."""
        pairs = [(w, s) for w in self.worlds for s in self.seeds]
        return sorted(pairs, key=lambda p: -self.scans(p[0]))


# --------------------------------------------------------------------------- runs


def reusable(folder: Path, settings: SlamSettings) -> bool:
    """Whether ``folder`` holds a finished run (all of :data:`RUN_FILES`) made with ``settings`` (its
    ``run.json`` records them): a run of other settings, e.g. after a default changed, is redone."""
    if not all((folder / f).is_file() for f in RUN_FILES):
        return False
    try:
        stored = json.loads((folder / "run.json").read_text(encoding="utf-8")).get("settings")
    except ValueError:
        return False
    return stored == json_safe(settings.to_dict())


def read_run(folder: Path) -> tuple[dict, dict, dict]:
    """``metrics.json``, ``run.json`` and ``bench.json`` of a finished run folder."""
    return tuple(json.loads((folder / name).read_text(encoding="utf-8")) for name in RUN_FILES)


def synthesize_and_extract(world: str, seed: int, n_scans: int,
                           prefix: str) -> tuple[list, np.ndarray, float]:
    """Synthesize ``world`` × ``seed`` (``n_scans`` scans) in a temporary folder and extract its
    planes in this process: the :class:`~sigmaslam.pipeline.scans.ScanPlanes` of every scan, the true
    poses ``(n_scans, 4, 4)`` and the CPU seconds of the extraction."""
    with tempfile.TemporaryDirectory(prefix=f"{prefix}-{world}-{seed}-") as tmp:
        folder = generate_world(world, Path(tmp) / world, n_scans, seed, workers=1)
        dataset = open_dataset(folder)
        c0 = time.process_time()
        sequence = extract_all(dataset, workers=0)
        extract_cpu = time.process_time() - c0
        truth = np.asarray(dataset.ground_truth, dtype=float)
    return sequence, truth, extract_cpu


def run_and_write(folder: Path, sequence: list, truth: np.ndarray, settings: SlamSettings, description: str,
                  bench: dict) -> None:
    """Run planar SLAM with ``settings`` on the extracted ``sequence`` and write its result folder
    (no figures) with ``bench.json``: ``bench`` plus the filter's CPU seconds, the time it finished
    and the load average."""
    c0 = time.process_time()
    result = run_planar_slam(sequence, settings.filter, settings=settings, ground_truth=truth,
                             description=description, workers=0)
    cpu = time.process_time() - c0
    record = {**bench, "filter_cpu_seconds": cpu, "finished": now(), "load_average": list(os.getloadavg())}
    with atomic_output_dir(folder) as tmp_run:
        write_run_files(result, tmp_run, figures=False)
        (tmp_run / "bench.json").write_text(json.dumps(json_safe(record), indent=1), encoding="utf-8")


# --------------------------------------------------------------------------- folders and tables


def check_out(out: Path, name: str) -> None:
    """Raise unless ``out`` is absent, an empty folder, or an earlier folder of benchmark ``name``
    (its ``results.json`` says so): nothing else is ever written into."""
    if not out.exists():
        return
    if not out.is_dir():
        raise SigmaslamError(f"{out}: exists and is not a folder; choose another output folder")
    results = out / "results.json"
    if results.is_file():
        try:
            if json.loads(results.read_text(encoding="utf-8")).get("benchmark") == name:
                return
        except (ValueError, AttributeError):
            pass
    elif not any(out.iterdir()):
        return
    raise SigmaslamError(f"{out}: refusing to write into it: it is not an earlier {name} folder "
                         "(no results.json of it); choose a new output folder")


def now() -> str:
    """The current UTC time, ISO 8601 to the second."""
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def earlier_sessions(out: Path) -> list[dict]:
    """The ``sessions`` (invocations) recorded in ``out/results.json``, none when it is unreadable."""
    try:
        return list(json.loads((out / "results.json").read_text(encoding="utf-8")).get("sessions", []))
    except (OSError, ValueError):
        return []


def stats(values: Iterable[float | None]) -> dict:
    """Mean, min, max and count of the finite values."""
    v = np.array([np.nan if x is None else x for x in values], dtype=float)
    v = v[np.isfinite(v)]
    if not v.size:
        return {"mean": float("nan"), "min": float("nan"), "max": float("nan"), "n": 0}
    return {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}


def fmt(v: float | None, spec: str) -> str:
    """``v`` formatted with ``spec``, or an en dash when it is missing or not finite."""
    return "–" if v is None or not np.isfinite(v) else format(v, spec)


def table(head: list[str], rows: list[list[str]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
