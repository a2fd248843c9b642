"""``--format`` of ``sigmaslam run`` and ``sigmaslam planes``, and the times of time-named point files
reaching the result folder's TUM files."""

from __future__ import annotations

import numpy as np

from sigmaslam.cli.main import main
from sigmaslam.datasets.pointfiles import write_pcd
from sigmaslam.datasets.trajectory import read_tum

RNG = np.random.default_rng(8)
NAMES = ["frame_20121214T142255.900000.pcd", "frame_20121214T142256.150000.pcd",
         "frame_20121214T142256.400000.pcd"]


def _room(offset: float) -> np.ndarray:
    """Points on the six faces of a 10 × 8 × 3 m room (1 cm noise) seen from x = offset."""
    faces = []
    for axis, value in ((0, -5.0), (0, 5.0), (1, -4.0), (1, 4.0), (2, -1.0), (2, 2.0)):
        pts = RNG.uniform([-5, -4, -1], [5, 4, 2], (500, 3))
        pts[:, axis] = value + RNG.normal(0, 0.01, 500)
        faces.append(pts)
    return np.vstack(faces) - [offset, 0, 0]


def _folder(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for k, name in enumerate(NAMES):
        write_pcd(folder / name, _room(0.2 * k))
    return folder


def test_run_with_format_writes_the_times_of_the_file_names(tmp_path, capsys):
    folder = _folder(tmp_path)
    out = tmp_path / "out"
    assert main(["run", str(folder), "--format", "points", "--filter", "ekf", "--workers", "0",
                 "--no-figures", "--out", str(out)]) == 0
    t0 = 1355494975.0  # 2012-12-14 14:22:55 UTC
    expected = t0 + np.array([0.9, 1.15, 1.4])
    for name in ("trajectory.tum", "odometry.tum"):
        times, _ = read_tum(out / name)
        np.testing.assert_allclose(times, expected, rtol=0, atol=4 * np.spacing(t0))
    assert 'format = "points"' in (out / "config.toml").read_text()


def test_format_errors_and_planes(tmp_path, capsys):
    folder = _folder(tmp_path)
    assert main(["planes", str(folder), "--format", "points", "--scan", "1", "--no-figure",
                 "--out", str(tmp_path / "p")]) == 0
    assert (tmp_path / "p" / "planes.json").is_file()
    capsys.readouterr()
    assert main(["planes", str(folder), "--format", "lidar9", "--out", str(tmp_path / "q")]) == 2
    err = capsys.readouterr().err
    assert "unknown dataset format 'lidar9'" in err and "kitti" in err and "Traceback" not in err
    assert main(["run", str(folder), "--format", "uos", "--out", str(tmp_path / "r")]) == 2
    assert "Traceback" not in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["run", str(empty), "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert "cannot tell the dataset format; name one with --format" in err
    assert not (tmp_path / "q").exists() and not (tmp_path / "r").exists()
