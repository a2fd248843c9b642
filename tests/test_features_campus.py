"""Plane extraction on the synthetic campus: recall and precision against world.json and the ray labels."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sigmaslam.benchmarks.planes import campus_scans
from sigmaslam.datasets.campus import generate_campus
from sigmaslam.datasets.uos import UosDataset
from sigmaslam.features.extract import PlaneExtractor, extract_planes
from sigmaslam.features.scoring import ExtractionScore, planes_in_sensor_frame, score_extraction


def _score(planes, labels, true, groups):
    return score_extraction([p.point_indices for p in planes], np.array([p.normal for p in planes]),
                            np.array([p.d for p in planes]), labels, true, groups)


def test_campus_folder_planes_match_world_json(tmp_path):
    """Through the files a user has: uos scans, world.json, groundtruth.txt and the label files."""
    folder = generate_campus(tmp_path / "campus", n_scans=3, seed=0, labels=True, workers=1)
    world = json.loads((folder / "world.json").read_text())
    dataset = UosDataset(folder)
    truth = dataset.ground_truth
    assert truth is not None and len(dataset) == 3
    n_w = np.array([p["n"] for p in world["planes"]])
    d_w = np.array([p["d"] for p in world["planes"]])
    groups = {p["id"]: p["group"] for p in world["planes"]}
    total = ExtractionScore()
    extractor = PlaneExtractor()
    for i in range(len(dataset)):
        scan = dataset[i]
        assert scan.grid_shape is not None
        labels = np.load(folder / f"scan{scan.index:03d}.labels.npy").astype(np.int64)[scan.valid]
        n_l, d_l = planes_in_sensor_frame(n_w, d_w, truth[i])
        true = {p["id"]: (n_l[k], d_l[k]) for k, p in enumerate(world["planes"])}
        total = total + _score(extractor.extract(scan), labels, true, groups)
    assert total.visible >= 12
    assert total.recall >= 0.9
    assert total.precision >= 0.9
    assert total.on_clutter == 0
    assert np.median(total.angle_errors) < 0.2 and max(total.angle_errors) < 1.0
    assert np.median(total.distance_errors) < 0.02


@pytest.fixture(scope="module")
def loop_scans():
    return campus_scans(6)


def test_campus_loop_recall_precision_and_clutter(loop_scans):
    """Scans spread over the whole loop: façades, sloped ground patches, walls; clutter rejected."""
    total = ExtractionScore()
    for s in loop_scans:
        total = total + _score(extract_planes(s.points, s.grid_shape, s.valid), s.labels,
                               s.true_planes, s.groups)
    assert total.recall >= 0.9
    assert total.precision >= 0.9
    assert total.on_clutter <= len(loop_scans) // 2  # car bodies are genuinely planar: rarely kept
    assert total.fragments <= 2 * len(loop_scans)
    assert np.median(total.angle_errors) < 0.5 and np.median(total.distance_errors) < 0.02


def test_campus_unorganized_cloud(loop_scans):
    """The same scans without the scanner grid (kd-tree neighbourhoods)."""
    total = ExtractionScore()
    for s in loop_scans[:3]:
        total = total + _score(extract_planes(s.points), s.labels, s.true_planes, s.groups)
    assert total.recall >= 0.75
    assert total.precision >= 0.85


def test_scoring_counts_matches_fragments_and_clutter():
    labels = np.array([0] * 200 + [1] * 150 + [1000] * 80 + [-1] * 10)
    true = {0: (np.array([0.0, 0.0, 1.0]), 1.0), 1: (np.array([1.0, 0.0, 0.0]), 5.0),
            2: (np.array([0.0, 1.0, 0.0]), 3.0)}
    segs = [np.arange(0, 100), np.arange(100, 200), np.arange(200, 350), np.arange(350, 430)]
    normals = np.array([[0, 0, 1.0], [0, 0, -1.0], [0.0, 0.2, 1.0], [0, 1.0, 0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.array([1.01, -1.02, 5.0, 2.0])  # the second is the first plane, flipped
    s = score_extraction(segs, normals, offsets, labels, true)
    assert s.visible == 2  # plane 2 has no points
    assert s.extracted == 4 and s.matched == 2 and s.fragments == 1 and s.on_clutter == 1
    assert s.recall == 0.5 and s.precision == 0.5  # segment 3 has plane 1's points but a wrong normal
    n_l, d_l = planes_in_sensor_frame([[0, 0, 1.0]], [-2.0], np.diag([1.0, 1.0, 1.0, 1.0]))
    assert d_l[0] == 2.0 and n_l[0, 2] == -1.0  # oriented toward the sensor
