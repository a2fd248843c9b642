"""Atomic result folders: renamed only on success, earlier results kept on failure, leftovers of
killed runs removed, paths kept inside the output folder."""

import os
import subprocess
import sys

import pytest

from sigmaslam.errors import SigmaslamError
from sigmaslam.outputs import atomic_output_dir, remove_stale_partials, safe_child


def test_success_renames_and_replaces(tmp_path):
    out = tmp_path / "res"
    with atomic_output_dir(out) as tmp:
        (tmp / "a.txt").write_text("1")
    assert (out / "a.txt").read_text() == "1"
    with atomic_output_dir(out) as tmp:
        (tmp / "b.txt").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [".sigmaslam-output", "b.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["res"]


def test_failure_keeps_the_previous_results(tmp_path):
    out = tmp_path / "res"
    with atomic_output_dir(out) as tmp:
        (tmp / "a.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_output_dir(out) as tmp:
        (tmp / "a.txt").write_text("half")
        raise RuntimeError("boom")
    assert (out / "a.txt").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["res"]


def test_leftover_of_a_killed_run_is_removed(tmp_path):
    out = tmp_path / "res"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)
    stale = tmp_path / f".res.partial-{pid}-abc"
    stale.mkdir()
    (stale / "half.txt").write_text("x")
    alive = tmp_path / f".res.partial-{os.getpid()}-def"  # a run still going: kept
    alive.mkdir()
    assert remove_stale_partials(out) == [stale]
    assert not stale.exists() and alive.exists()


def test_safe_child_refuses_escapes(tmp_path):
    assert safe_child(tmp_path, "a/b.txt") == (tmp_path / "a" / "b.txt").resolve()
    for bad in ("../x", "/etc/passwd", "a/../../x"):
        with pytest.raises(SigmaslamError):
            safe_child(tmp_path, bad)


def test_only_results_or_empty_folders_are_replaced(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with atomic_output_dir(empty) as tmp:
        (tmp / "r.txt").write_text("1")
    assert (empty / ".sigmaslam-output").is_file()
    with atomic_output_dir(empty) as tmp:  # an earlier result: replaced
        (tmp / "r.txt").write_text("2")
    assert (empty / "r.txt").read_text() == "2"
    a_file = tmp_path / "file.txt"
    a_file.write_text("keep")
    with pytest.raises(SigmaslamError, match="not a folder"), atomic_output_dir(a_file):
        pass
    assert a_file.read_text() == "keep"


def test_a_run_never_replaces_a_dataset_and_vice_versa(tmp_path):
    data = tmp_path / "campus"
    with atomic_output_dir(data, kind="dataset") as tmp:
        (tmp / "scan000.3d").write_text("1 2 3\n")
    with pytest.raises(SigmaslamError, match="sigmaslam dataset folder"), atomic_output_dir(data):
        pass
    assert (data / "scan000.3d").is_file()
    with atomic_output_dir(data, kind="dataset") as tmp:  # regenerating a dataset is fine
        (tmp / "scan000.3d").write_text("4 5 6\n")
    res = tmp_path / "res"
    with atomic_output_dir(res) as tmp:
        (tmp / "a.txt").write_text("1")
    with pytest.raises(SigmaslamError, match="sigmaslam result folder"):
        with atomic_output_dir(res, kind="dataset"):
            pass


def test_cli_refuses_a_dataset_as_out_before_any_work(tmp_path, capsys):
    from sigmaslam.cli.main import main

    data = tmp_path / "campus"
    with atomic_output_dir(data, kind="dataset") as tmp:
        (tmp / "scan000.3d").write_text("not even a valid scan\n")
    assert main(["run", str(data), "--out", str(data), "--filter", "ekf"]) == 2
    err = capsys.readouterr().err
    assert "refusing to replace" in err and "dataset folder" in err and err.count("\n") == 1
    assert (data / "scan000.3d").read_text() == "not even a valid scan\n"
