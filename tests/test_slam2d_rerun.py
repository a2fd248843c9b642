"""``sigmaslam slam2d --rerun-save``: the recording of a 2D run reads back (pipeline/rerun_slam2d.py)."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest

from sigmaslam.cli.main import main
from sigmaslam.datasets.log2d import read_log2d
from sigmaslam.pipeline.rerun_slam2d import covariance_ellipses
from sigmaslam.pipeline.slam2d import Slam2DSettings, run_slam2d

EXAMPLE = resources.files("sigmaslam") / "data" / "example2d.log"


def test_ellipses_are_the_k_sigma_curves():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(5, 2, 2))
    P = A @ np.swapaxes(A, 1, 2)
    c = rng.normal(size=(5, 2))
    poly = covariance_ellipses(c, P, k=2.0, n=32)
    assert poly.shape == (5, 33, 2)
    np.testing.assert_array_equal(poly[:, 0], poly[:, -1])  # closed
    d = poly - c[:, None, :]
    m = np.einsum("mni,mij,mnj->mn", d, np.linalg.inv(P), d)  # every vertex: dᵀP⁻¹d = k²
    np.testing.assert_allclose(m, 4.0, rtol=1e-10)


def test_the_observer_sees_every_stamp_and_changes_nothing(tmp_path):
    log = tmp_path / "example2d.log"
    log.write_text("".join(EXAMPLE.read_text(encoding="utf-8").splitlines(keepends=True)[:200]))
    data = read_log2d(log)
    seen = []

    def observer(k, t, state):
        seen.append((k, t, state.x[:3].copy()))
        state.x[:3].sum()  # reading only

    plain = run_slam2d(data, Slam2DSettings(filter="ckf"))
    observed = run_slam2d(data, Slam2DSettings(filter="ckf"), observer=observer)
    np.testing.assert_array_equal(observed.poses, plain.poses)
    assert [k for k, _, _ in seen] == list(range(plain.times.size))
    np.testing.assert_array_equal([t for _, t, _ in seen], plain.times)
    np.testing.assert_array_equal(np.array([x for _, _, x in seen]), plain.poses)


def test_slam2d_recording_of_the_example_log_reads_back(tmp_path):
    pytest.importorskip("rerun")
    from test_run_outputs import rrd_entities

    log = tmp_path / "example2d.log"  # its first 22 s (about 220 time stamps), to keep the test short
    log.write_text("".join(EXAMPLE.read_text(encoding="utf-8").splitlines(keepends=True)[:630]))
    out, rrd = tmp_path / "s", tmp_path / "s.rrd"
    assert main(["slam2d", str(log), "--filter", "ekf", "--out", str(out), "--no-figures",
                 "--rerun-save", str(rrd)]) == 0
    assert {"map2d/ekf/vehicle", "map2d/ekf/ellipse", "map2d/ekf/path", "map2d/ekf/landmarks",
            "map2d/ekf/landmarks/ellipses", "map2d/truth/path", "map2d/truth/landmarks"} <= rrd_entities(rrd)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["example2d.log", "s", "s.rrd"]  # renamed into place
    assert main(["slam2d", str(log), "--out", str(out), "--rerun-save", str(tmp_path / "no" / "x.rrd")]) == 2
    assert (out / "trajectory.tum").is_file()  # the earlier result is kept
