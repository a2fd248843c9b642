"""Reading and extraction in worker processes: same results as in-process, clean shutdown on every path."""

from __future__ import annotations

import multiprocessing
import os
import pickle
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from sigmaslam.datasets.campus import generate_campus
from sigmaslam.datasets.uos import UosDataset
from sigmaslam.errors import InputError, MissingExtraError, ParameterError, SigmaslamError
from sigmaslam.pipeline import SlamSettings, run_planar_slam
from sigmaslam.pipeline.run import extract_all, extract_sequence, resolve_workers
from sigmaslam.pipeline.stream import default_workers


@pytest.fixture(scope="module")
def campus(tmp_path_factory):
    return generate_campus(tmp_path_factory.mktemp("workers") / "campus", n_scans=6, seed=0, workers=1)


def _no_children(timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while multiprocessing.active_children():
        if time.monotonic() > end:
            return False
        time.sleep(0.05)
    return True


def test_results_are_identical_with_and_without_workers(campus):
    ds = UosDataset(campus)
    seen = []
    a = run_planar_slam(ds, "rspkf", settings=SlamSettings(n_max=10), workers=0)
    b = run_planar_slam(ds, "rspkf", settings=SlamSettings(n_max=10), workers=2,
                        progress=lambda stage, done, total: seen.append((stage, done, total)))
    assert np.array_equal(a.scans, b.scans) and len(a.scans) == 6
    assert np.array_equal(a.x_vehicle, b.x_vehicle) and np.array_equal(a.P_vehicle, b.P_vehicle)
    assert a.landmarks.keys() == b.landmarks.keys()
    for k in a.landmarks:
        assert np.array_equal(a.landmarks[k][0], b.landmarks[k][0])
    assert list(a.decisions) == list(b.decisions)
    assert np.array_equal(a.timings["n_planes"], b.timings["n_planes"])
    assert seen == [("rspkf", k, 6) for k in range(1, 7)]  # progress in order, once per scan
    # read and extract are timed in the worker, per scan
    assert np.all(b.timings["read"] > 0) and np.all(b.timings["extract"] > 0)
    assert _no_children()


def test_extract_all_and_sequence_with_workers_keep_order(campus):
    ds = UosDataset(campus)
    serial = extract_all(ds, workers=0)
    parallel = extract_all(ds, workers=2)
    assert [s.index for s in parallel] == [s.index for s in serial] == list(range(6))
    for s, p in zip(serial, parallel):
        assert np.array_equal(s.odometry_pose, p.odometry_pose)
        assert len(s.planes) == len(p.planes) > 0
        for x, y in zip(s.planes, p.planes):
            assert np.array_equal(x.vector, y.vector) and np.array_equal(x.covariance, y.covariance)
            assert y.point_indices is None  # stripped in the worker: only small records travel
    assert [s.index for s in extract_sequence(ds, max_scans=4, workers=3)] == [0, 1, 2, 3]
    assert _no_children()


def test_a_bad_scan_file_in_a_worker_is_the_same_one_line_error(tmp_path, campus):
    folder = tmp_path / "bad"
    folder.mkdir()
    for f in campus.iterdir():
        (folder / f.name).write_bytes(f.read_bytes())
    lines = (folder / "scan003.3d").read_text().splitlines()
    lines[41] = "12.0 oops 3.0"
    (folder / "scan003.3d").write_text("\n".join(lines) + "\n")
    ds = UosDataset(folder)
    errors = []
    for workers in (0, 2):
        done: list[int] = []
        with pytest.raises(InputError) as info:
            run_planar_slam(ds, "ekf", workers=workers, progress=lambda s, k, n, done=done: done.append(k))
        errors.append(str(info.value))
        assert done == [1, 2, 3]  # the scans before the bad one were filtered, in order
        assert info.value.line == 42 and "\n" not in str(info.value)
    assert errors[0] == errors[1] and "scan003.3d:42:" in errors[0]
    assert _no_children()


def test_keyboard_interrupt_stops_the_workers(campus):
    def progress(stage, done, total):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_planar_slam(UosDataset(campus), "ekf", workers=2, progress=progress)
    assert _no_children()


def test_workers_of_a_killed_run_exit_by_themselves(campus, tmp_path):
    """A run killed with SIGKILL cannot stop its workers: they notice the lost parent and exit."""
    pids = tmp_path / "pids"
    script = textwrap.dedent(f"""
        import multiprocessing, os, signal
        from sigmaslam.datasets.uos import UosDataset
        from sigmaslam.pipeline import run_planar_slam

        def progress(stage, done, total):
            if done == 2:
                children = multiprocessing.active_children()
                open({str(pids)!r}, "w").write(" ".join(str(p.pid) for p in children))
                os.kill(os.getpid(), signal.SIGKILL)

        run_planar_slam(UosDataset({str(campus)!r}), "ekf", workers=2, progress=progress)
    """)
    proc = subprocess.run([sys.executable, "-c", script], timeout=60)
    assert proc.returncode == -9
    workers = [int(p) for p in pids.read_text().split()]
    assert len(workers) == 2

    def alive(pid: int) -> bool:
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().split()[2] != "Z"
        except FileNotFoundError:
            return False

    if not os.path.isdir("/proc"):
        pytest.skip("needs /proc")
    end = time.monotonic() + 10
    while any(alive(p) for p in workers) and time.monotonic() < end:
        time.sleep(0.1)
    assert not any(alive(p) for p in workers)


def test_worker_counts():
    assert resolve_workers([1, 2, 3], None) == 0  # a plain list: in-process unless asked
    assert resolve_workers([1, 2, 3], 2) == 2
    assert resolve_workers(iter([1, 2]), 2) == 0  # not indexable: in-process
    with pytest.raises(ParameterError):
        resolve_workers([1], -1)
    assert default_workers(2) == 0
    assert default_workers(100) in (0, *range(2, 1 + (os.cpu_count() or 1)))


def test_user_errors_survive_the_trip_from_a_worker():
    for err in (InputError("a/scan001.3d", "not a line of numbers: 'x'", line=7), InputError(None, "bad"),
                MissingExtraError("numba", "fast", "the compiled filter"), ParameterError("bad n_max"),
                SigmaslamError("no scans")):
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is type(err) and str(back) == str(err)
    back = pickle.loads(pickle.dumps(InputError("a/scan001.3d", "bad", line=7)))
    assert (back.path, back.line, back.message) == ("a/scan001.3d", 7, "bad")
