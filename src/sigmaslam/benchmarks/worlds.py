"""Plane extraction recall / precision on a generated world folder (``sigmaslam synth --labels``).

For a folder written by ``sigmaslam synth --world W --labels``: every ``step``-th scan is read as
the pipeline reads it (:class:`~sigmaslam.datasets.uos.UosDataset`, the organized grid of
``metadata.json``), its planes are extracted with the default
:class:`~sigmaslam.features.extract.ExtractionSettings`, and scored against the true planes of
``world.json`` seen from the true pose, with the per-ray labels
(:func:`~sigmaslam.features.scoring.score_extraction`, coplanar planes as one group). Nothing is
tuned to the world: the extractor runs with its defaults.

For a finished run of such a folder (``sigmaslam run FOLDER --out RUN``, optionally followed by
``sigmaslam reference RUN --true-association``), :func:`map_row` adds the map's truth
(:func:`~sigmaslam.reference.truth.map_truth`: landmarks, distinct true planes seen, duplicates,
wrong matches; each landmark's region is its hull in ``map.json``, in the estimated world
frame) and the position errors of the filter, the odometry and, when the reference was
solved, the oracle (true association through the batch reference).

``python -m sigmaslam.benchmarks.worlds FOLDER [STEP]`` prints one Markdown row of the extraction
score; ``python -m sigmaslam.benchmarks.worlds FOLDER STEP RUN...`` one row per run with the
extraction score, the errors and the map's truth.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ..features.extract import ExtractionSettings, extract_planes
from ..features.scoring import ExtractionScore, planes_in_sensor_frame, score_extraction
from ..reference.truth import MapTruth, map_truth


def score_folder(folder: str | Path, step: int = 10) -> tuple[ExtractionScore, int]:
    """Summed extraction score over scans ``0, step, 2·step, …`` of a labelled world folder, and the count."""
    from ..datasets.trajectory import read_tum
    from ..datasets.uos import UosDataset

    folder = Path(folder)
    world = json.loads((folder / "world.json").read_text(encoding="utf-8"))
    _, truth = read_tum(folder / "groundtruth.txt")
    n_w = np.array([p["n"] for p in world["planes"]])
    d_w = np.array([p["d"] for p in world["planes"]])
    groups = {int(p["id"]): int(p.get("group", p["id"])) for p in world["planes"]}
    ds = UosDataset(folder)
    total, count = ExtractionScore(), 0
    params = ExtractionSettings()
    for k in range(0, len(ds), step):
        scan = ds[k]
        labels = np.load(folder / f"scan{scan.index:03d}.labels.npy", allow_pickle=False).astype(np.int64)
        labels = labels[scan.valid.reshape(-1)] if scan.valid is not None else labels[labels != -1]
        found = extract_planes(scan.points, scan.grid_shape, scan.valid, params)
        n_l, d_l = planes_in_sensor_frame(n_w, d_w, truth[scan.index])
        true = {int(p["id"]): (n_l[i], float(d_l[i])) for i, p in enumerate(world["planes"])}
        total = total + score_extraction([p.point_indices for p in found],
                                         np.array([p.normal for p in found]).reshape(-1, 3),
                                         np.array([p.d for p in found]), labels, true, groups)
        count += 1
    return total, count


def map_row(run_dir: str | Path, folder: str | Path) -> dict:
    """The errors and the map truth of one finished run folder ``run_dir`` of world ``folder``.

    Keys: ``filter``, ``mean`` / ``max`` position error of the filter, ``odometry_mean`` /
    ``odometry_max``, ``oracle_mean`` / ``oracle_max`` (None without ``reference/reference.json``
    solved with ``--true-association``), ``ratio_max`` (filter max / oracle max) and ``truth``
    (the :class:`~sigmaslam.reference.truth.MapTruth`).
    """
    from ..datasets.trajectory import read_tum

    run_dir, folder = Path(run_dir), Path(folder)
    info = json.loads((run_dir / "run.json").read_text(encoding="utf-8"))
    metrics = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
    world = json.loads((folder / "world.json").read_text(encoding="utf-8"))
    landmarks = json.loads((run_dir / "map.json").read_text(encoding="utf-8")).get("planes", [])
    n_landmarks = len(landmarks)
    regions = {int(p["id"]): np.asarray(p["hull"], dtype=float).reshape(-1, 3)
               for p in landmarks if p.get("hull") is not None}
    decisions = [json.loads(line) for line in
                 (run_dir / "associations.jsonl").read_text(encoding="utf-8").splitlines() if line.strip()]
    scans = np.load(run_dir / "states.npz", allow_pickle=False)["scans"]
    truth = read_tum(run_dir / "groundtruth.tum")[1]
    mt: MapTruth = map_truth(decisions, info.get("landmark_merges", []), truth, scans, world, n_landmarks,
                             regions=regions)
    pos = metrics["position_error"]
    odo = metrics.get("odometry_position_error", {})
    row = {"filter": info.get("filter"), "mean": pos["mean"], "max": pos["max"],
           "odometry_mean": odo.get("mean"), "odometry_max": odo.get("max"),
           "oracle_mean": None, "oracle_max": None, "ratio_max": None, "truth": mt}
    ref = run_dir / "reference" / "reference.json"
    if ref.is_file():
        block = json.loads(ref.read_text(encoding="utf-8")).get("true_association")
        if block:
            e = block["batch"]["position_error"]
            row.update(oracle_mean=e["mean"], oracle_max=e["max"], ratio_max=pos["max"] / e["max"])
    return row


def _f(v: float | None, fmt: str = ".2f") -> str:
    return "–" if v is None else format(v, fmt)


if __name__ == "__main__":
    folder = Path(sys.argv[1])
    step = int(sys.argv[2]) if len(sys.argv) > 2 else 10
    s, n = score_folder(folder, step)
    extraction = (f"{n} | {s.visible / n:.1f} | {s.recall:.2f} | {s.precision:.2f} "
                  f"| {s.fragments / n:.1f} | {s.on_clutter / n:.1f}")
    if len(sys.argv) <= 3:
        print(f"| {folder.name} | {extraction} |")
    for run in sys.argv[3:]:
        r = map_row(run, folder)
        t = r["truth"]
        print(f"| {folder.name} | {Path(run).name} | {extraction} | {_f(r['mean'])} / {_f(r['max'])} "
              f"| {_f(r['oracle_mean'])} / {_f(r['oracle_max'])} | {_f(r['ratio_max'])} "
              f"| {_f(r['odometry_mean'], '.1f')} / {_f(r['odometry_max'], '.1f')} "
              f"| {t.landmarks} | {t.true_planes} | {t.landmarks_per_plane:.2f} | {t.duplicates} "
              f"({t.extra_landmarks} + {t.clutter_landmarks}) "
              f"| {t.wrong_matches} / {t.labelled} | {t.joined} | {t.unlabelled} | {t.merges} |")
