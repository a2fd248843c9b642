"""Test helper: write scans as a KITTI odometry sequence (velodyne/NNNNNN.bin, calib.txt, times.txt,
poses.txt), as the KITTI devkit lays them out."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sigmaslam.datasets.trajectory import write_kitti

# Velodyne -> camera 0 as in KITTI: camera z forward = Velodyne x, camera x right = -y, camera y down = -z,
# with the Velodyne 0.27 m behind and 0.08 m above the camera (in camera coordinates, the lever arm)
TR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27], [0.0, 0.0, 0.0, 1.0]])


def write_sequence(folder: Path, scans, truth: np.ndarray, times: np.ndarray) -> Path:
    """Write ``scans`` (each with ``points`` and ``extra['reflectance']`` or none) as a sequence.

    ``truth`` ``(N, 4, 4)`` are the Velodyne poses; poses.txt holds them as camera-0 poses
    ``Tr · T_velo · Tr⁻¹`` (the reader turns them back).
    """
    (folder / "velodyne").mkdir(parents=True)
    for k, scan in enumerate(scans):
        data = np.zeros((len(scan.points), 4), dtype="<f4")
        data[:, :3] = scan.points
        data[:, 3] = scan.extra.get("reflectance", 0.0)
        data.tofile(folder / "velodyne" / f"{k:06d}.bin")
    (folder / "calib.txt").write_text("Tr: " + " ".join(repr(float(v)) for v in TR[:3].ravel()) + "\n",
                                      encoding="utf-8")
    (folder / "times.txt").write_text("".join(f"{t:e}\n" for t in times), encoding="utf-8")
    write_kitti(folder / "poses.txt", TR @ np.asarray(truth) @ np.linalg.inv(TR))
    return folder
