"""``sigmaslam planes``: JSON and figure from a uos scan; user errors as one line and exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from features_scenes import courtyard, ray_directions, scan_scene
from sigmaslam.cli.main import main
from sigmaslam.datasets.uos import write_points, write_pose
from sigmaslam.features.records import plane_from_record


@pytest.fixture(scope="module")
def uos_folder(tmp_path_factory):
    """One courtyard scan as a uos folder, "no return" rays kept in the file (an organized grid)."""
    rows, cols = 60, 180
    sc = scan_scene(courtyard(), rows=rows, cols=cols, noise=0.02, az_range=(-90.0, 90.0), seed=6)
    full = ray_directions(rows, cols, (-50.0, 40.0), (-90.0, 90.0)) * 32.767  # the no-return value
    full[sc.valid] = sc.points
    folder = tmp_path_factory.mktemp("uos")
    write_points(folder / "scan000.3d", full, decimals=2)
    write_pose(folder / "scan000.pose", np.eye(4))
    return folder, sc


def test_planes_command_writes_json_and_figure(uos_folder, tmp_path):
    folder, sc = uos_folder
    out = tmp_path / "planes"
    assert main(["planes", str(folder), "--scan", "0", "--out", str(out)]) == 0
    result = json.loads((out / "planes.json").read_text())
    assert result["grid_shape"] == [60, 180]
    assert result["n_points"] == len(sc.points)
    planes = [plane_from_record(r) for r in result["planes"]]
    assert len(planes) >= 4
    ground = planes[0]
    np.testing.assert_allclose(ground.normal, [0, 0, 1], atol=0.01)
    assert ground.d == pytest.approx(1.0, abs=0.02)
    assert all(p.d > 0 and p.covariance.shape == (4, 4) for p in planes)
    png = (out / "planes.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    # a parameter override reaches the extractor
    out2 = tmp_path / "planes2"
    assert main(["planes", str(folder / "scan000.3d"), "--out", str(out2), "--unorganized",
                 "--param", "min_area=50", "--no-figure"]) == 0
    result2 = json.loads((out2 / "planes.json").read_text())
    assert result2["params"]["min_area"] == 50.0 and result2["grid_shape"] is None
    assert 0 < len(result2["planes"]) < len(planes)
    assert all(r["area"] >= 50 for r in result2["planes"])
    assert not (out2 / "planes.png").exists()


@pytest.mark.parametrize("args, message", [
    (["--scan", "5"], "out of range"),
    (["--param", "nonsense=1"], "KEY=VALUE"),
    (["--param", "window=4"], "odd"),
    (["--param", "min_area=big"], "not a number"),
])
def test_planes_command_user_errors(uos_folder, tmp_path, capsys, args, message):
    folder, _ = uos_folder
    out = tmp_path / "bad"
    assert main(["planes", str(folder), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()
