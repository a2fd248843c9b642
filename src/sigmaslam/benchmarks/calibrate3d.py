"""Benchmark ``calibrate3d``: planar SLAM with the default noise against calibrated ``run`` configs.

``python -m sigmaslam.benchmarks.calibrate3d DATA CAL OUT --worlds campus,urban,hall --seeds 0-4
--filters ekf --variants default,both,odometry,measurement``

``DATA/WORLD-SEED`` are worlds written by ``sigmaslam synth --world WORLD --seed SEED``;
``CAL/WORLD-VARIANT.toml`` the files ``sigmaslam calibrate`` wrote for each variant other than
``default`` (docs/benchmarks.md, "calibrate3d", has the commands). Each dataset is read and its
planes extracted once, with the default extractor (``sigmaslam run``'s; a calibration written on
the default configuration changes only ``[noise]``); each variant's ``[noise]`` is read and checked
as ``sigmaslam run --config FILE`` does (:func:`file_noise`), and its run is
:func:`~sigmaslam.pipeline.run_planar_slam` with ``SlamSettings(filter, noise)`` (``SlamSettings()``
is ``sigmaslam run``'s default configuration, ``tests/test_consistency3d.py``): the numbers are
those of ``sigmaslam run DATA/WORLD-SEED --filter F --workers 0 --config FILE``. Per run: mean and max
position error, the vehicle NEES time average and the share of scans k ≥ 1 inside its 95 % band
(:func:`~sigmaslam.benchmarks.world_runs.nees_numbers`, as ``consistency3d``), the NIS share inside
its bound. ``OUT/results.json`` and ``OUT/table.md`` are rewritten after every dataset.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from ..outputs import atomic_write_text, json_safe
from ..pipeline import NoiseSettings, SlamSettings
from .world_runs import fmt, nees_band, nees_numbers, parse_list, parse_seeds, table


def file_noise(config_file: Path) -> NoiseSettings:
    """The ``[noise]`` of a ``run`` configuration file, checked as ``sigmaslam run --config`` checks it."""
    from .. import config as config_tree

    mapping = config_tree.read_mapping(config_file, fmt="toml")
    return config_tree.apply(NoiseSettings(), mapping.get("noise", {}), str(config_file), "noise.")


def run_variant(sequence: list, truth, config_file: Path | None, filter_name: str) -> dict:
    """One planar SLAM run of the extracted ``sequence`` with the ``[noise]`` of ``config_file``
    (None: the defaults), the other settings ``sigmaslam run``'s defaults (``SlamSettings()``), and
    filter ``filter_name``: its numbers."""
    from ..pipeline import run_planar_slam
    from ..pipeline.calibrate2d import nis_inside

    noise = NoiseSettings() if config_file is None else file_noise(config_file)
    settings = SlamSettings(filter=filter_name, noise=noise)
    c0 = time.process_time()
    result = run_planar_slam(sequence, filter_name, settings=settings, ground_truth=truth, workers=0)
    cpu = time.process_time() - c0
    m = result.metrics
    nees = nees_numbers(m["nees"]["per_scan"], nees_band())
    return {"position_mean": m["position_error"]["mean"], "position_max": m["position_error"]["max"],
            "nees_average": nees["time_average"], "nees_inside": nees["fraction_inside"],
            "nees_above": nees["fraction_above"], "nis_inside": nis_inside(result.consistency),
            "filter_cpu_s": cpu}


def rows_table(results: list[dict]) -> str:
    """The Markdown table: one row per world × seed × filter, the variants side by side."""
    variants = list(dict.fromkeys(r["variant"] for r in results))
    keys = list(dict.fromkeys((r["world"], r["seed"], r["filter"]) for r in results))
    by = {(r["world"], r["seed"], r["filter"], r["variant"]): r for r in results}
    head = ["world", "seed", "filter"] + [f"{v}: mean / max pos. [m], NEES avg, in band %" for v in variants]
    rows = []
    for w, s, f in keys:
        row = [w, str(s), f]
        for v in variants:
            r = by.get((w, s, f, v))
            row.append("–" if r is None else
                       f"{fmt(r['position_mean'], '.3f')} / {fmt(r['position_max'], '.3f')}, "
                       f"{fmt(r['nees_average'], '.2f')}, {fmt(100 * r['nees_inside'], '.0f')}")
        rows.append(row)
    return table(head, rows)


def main(argv: list[str] | None = None) -> int:
    from ..datasets.registry import open_dataset
    from ..pipeline.run import dataset_ground_truth, extract_all

    ap = argparse.ArgumentParser(prog="python -m sigmaslam.benchmarks.calibrate3d")
    ap.add_argument("data", type=Path)
    ap.add_argument("cal", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--worlds", default="campus,urban,hall")
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--filters", default="ekf")
    ap.add_argument("--variants", default="default,both,odometry,measurement")
    args = ap.parse_args(argv)
    worlds, filters = parse_list(args.worlds, "--worlds"), parse_list(args.filters, "--filters")
    variants, seeds = parse_list(args.variants, "--variants"), parse_seeds(args.seeds)
    args.out.mkdir(parents=True, exist_ok=True)
    results: list[dict] = []
    for world in worlds:
        for seed in seeds:
            dataset = open_dataset(args.data / f"{world}-{seed}")
            sequence = extract_all(dataset, workers=0)
            truth = dataset_ground_truth(dataset)
            for filter_name in filters:
                for variant in variants:
                    cfg = None if variant == "default" else args.cal / f"{world}-{variant}.toml"
                    row = run_variant(sequence, truth, cfg, filter_name)
                    results.append({"world": world, "seed": seed, "filter": filter_name, "variant": variant,
                                    **row, "load_average": list(os.getloadavg())})
                    print(f"{world} {seed} {filter_name} {variant}: {row}", flush=True)
            atomic_write_text(args.out / "results.json", json.dumps(json_safe(results), indent=1))
            atomic_write_text(args.out / "table.md", rows_table(results) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
