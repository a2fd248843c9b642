"""TUM and KITTI trajectories as evo reads them; matching a ground-truth file to scans."""

from __future__ import annotations

import numpy as np
import pytest

from sigmaslam.datasets.trajectory import (
    read_kitti,
    read_trajectory,
    read_tum,
    scan_ground_truth,
    write_kitti,
    write_tum,
)
from sigmaslam.errors import InputError
from sigmaslam.geometry import make_pose, rpy_to_matrix


def _poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return make_pose(rpy_to_matrix(rng.uniform(-3, 3, (n, 3))), rng.uniform(-50, 50, (n, 3)))


def test_tum_round_trip_and_layout(tmp_path):
    T = _poses(20)
    t = np.linspace(1.5e9, 1.5e9 + 19.0, 20)
    write_tum(tmp_path / "a.txt", T, t)
    lines = (tmp_path / "a.txt").read_text().splitlines()
    assert lines[0].startswith("#")
    assert all(len(line.split(" ")) == 8 for line in lines[1:])  # single spaces, as evo splits
    t2, T2 = read_tum(tmp_path / "a.txt")
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_allclose(T2, T, atol=1e-12)
    q = np.array([line.split()[4:] for line in lines[1:]], dtype=float)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    assert (q[:, 3] >= 0).all()


def test_kitti_round_trip_is_exact(tmp_path):
    T = _poses(15, 1)
    write_kitti(tmp_path / "k.txt", T)
    lines = (tmp_path / "k.txt").read_text().splitlines()
    assert len(lines) == 15 and all(len(line.split(" ")) == 12 for line in lines)
    np.testing.assert_array_equal(read_kitti(tmp_path / "k.txt"), T)


def test_format_detected_by_columns(tmp_path):
    T = _poses(4, 2)
    write_kitti(tmp_path / "k.txt", T)
    write_tum(tmp_path / "t.txt", T)
    k, t = read_trajectory(tmp_path / "k.txt"), read_trajectory(tmp_path / "t.txt")
    assert k.format == "kitti" and k.timestamps is None
    assert t.format == "tum" and t.timestamps.tolist() == [0.0, 1.0, 2.0, 3.0]
    np.testing.assert_allclose(k.poses, t.poses, atol=1e-12)


def test_bad_trajectory_lines(tmp_path):
    f = tmp_path / "gt.txt"
    f.write_text("0 1 2 3 0 0 0 1\n1 1 2 3 0 0 1\n")
    with pytest.raises(InputError) as err:
        read_tum(f)
    assert err.value.line == 2 and str(f) in str(err.value)
    f.write_text("1 2 3 4 5\n")
    with pytest.raises(InputError, match="8 or 12"):
        read_trajectory(f)


def test_ground_truth_matching_rules(tmp_path):
    T = _poses(6, 3)
    write_tum(tmp_path / "tum.txt", T, [0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    np.testing.assert_allclose(scan_ground_truth(tmp_path / "tum.txt", [1, 4]), T[[1, 4]], atol=1e-12)
    write_kitti(tmp_path / "kitti.txt", T)
    np.testing.assert_array_equal(scan_ground_truth(tmp_path / "kitti.txt", [3, 5, 9, 11, 20, 30]), T)
    np.testing.assert_array_equal(scan_ground_truth(tmp_path / "kitti.txt", [0, 2, 5]), T[[0, 2, 5]])
    with pytest.raises(InputError, match="cannot be matched"):
        scan_ground_truth(tmp_path / "kitti.txt", [0, 9])
    write_tum(tmp_path / "times.txt", T, np.arange(6) * 0.1 + 100.05)  # real timestamps: row order
    np.testing.assert_allclose(scan_ground_truth(tmp_path / "times.txt", range(6)), T, atol=1e-12)
