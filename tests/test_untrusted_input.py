"""Untrusted input never runs code or escapes (issue 7, part 6).

Datasets and configs come from strangers. Checked here:

* the source never unpickles (every ``np.load`` passes ``allow_pickle=False``; no pickle, marshal,
  shelve, dill, joblib, ``torch.load``), never ``eval``/``exec``s, loads YAML only with
  ``yaml.safe_load`` and has no archive extraction (``extractall``) or shell command; the scanner
  is itself tested on a bad snippet, so the check can fail;
* a pickled ``.npy`` point file or Monte Carlo checkpoint is refused without running its payload;
* :func:`sigmaslam.outputs.safe_child` refuses names that leave the output folder (``..``,
  absolute paths, symlinks), and a failed run leaves neither a half-written folder nor damage to
  an earlier result; an ``--out`` that is a symlink is replaced, its target untouched;
* text from data files (the dataset folder name, the result folder name) is escaped in
  ``report.html``: a scan folder whose path reads ``<script>alert(1)</script>`` runs through
  ``sigmaslam run`` and the report without injecting markup.
"""

from __future__ import annotations

import ast
import contextlib
import io
import os
import pickle
import re
from pathlib import Path

import numpy as np
import pytest

from sigmaslam.errors import InputError, SigmaslamError
from sigmaslam.outputs import atomic_output_dir, safe_child

SRC = Path(__file__).parents[1] / "src" / "sigmaslam"

# --------------------------------------------------------------------------------------------
# static scan of the package source
# --------------------------------------------------------------------------------------------

UNSAFE_MODULES = {"pickle", "cPickle", "_pickle", "marshal", "shelve", "dill", "cloudpickle", "joblib"}
UNSAFE_CALLS = {"eval", "exec", "__import__"}
UNSAFE_ATTRS = {
    ("yaml", "load"), ("yaml", "unsafe_load"), ("yaml", "full_load"), ("yaml", "load_all"),
    ("torch", "load"), ("pd", "read_pickle"), ("pandas", "read_pickle"), ("os", "system"),
    ("os", "popen"),
}


def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return ""


def unsafe_constructs(source: str, filename: str = "<src>") -> list[str]:
    """Every construct of ``source`` that could run code from, or write outside of, untrusted data."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        where = f"{filename}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Import | ast.ImportFrom):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            for name in names:
                if name.split(".")[0] in UNSAFE_MODULES:
                    found.append(f"{where}: imports {name}")
        if not isinstance(node, ast.Call):
            continue
        name = _dotted(node.func)
        parts = tuple(name.split("."))
        kwargs = {k.arg: k.value for k in node.keywords}
        if name in UNSAFE_CALLS:
            found.append(f"{where}: calls {name}()")
        if len(parts) >= 2 and parts[-2:] in UNSAFE_ATTRS:
            found.append(f"{where}: calls {name}()")
        if parts[-1] == "load" and parts[0] in ("np", "numpy"):
            flag = kwargs.get("allow_pickle")
            if not (isinstance(flag, ast.Constant) and flag.value is False):
                found.append(f"{where}: {name}() without allow_pickle=False")
        if parts[-1] in ("extractall", "extract") and parts[0] not in ("re",):
            found.append(f"{where}: archive {name}()")
        shell = kwargs.get("shell")
        if isinstance(shell, ast.Constant) and shell.value is True:
            found.append(f"{where}: {name}(shell=True)")
    return found


def test_the_scanner_finds_unsafe_constructs():
    bad = (
        "import pickle\nimport numpy as np\nimport yaml\nimport subprocess\n"
        "a = np.load('x.npy')\nb = np.load('x.npy', allow_pickle=True)\nc = eval('1')\n"
        "d = yaml.load(open('f'))\ne = yaml.safe_load(open('f'))\nf = np.load('y', allow_pickle=False)\n"
        "import tarfile\ntarfile.open('a').extractall('.')\nsubprocess.run('ls', shell=True)\n"
    )
    found = unsafe_constructs(bad)
    assert len(found) == 7, found
    assert any("imports pickle" in f for f in found) and any("eval()" in f for f in found)
    assert sum("allow_pickle" in f for f in found) == 2
    assert not any(":9:" in f or ":10:" in f for f in found)  # safe_load and allow_pickle=False pass


def test_package_source_never_unpickles_evals_or_extracts():
    files = sorted(SRC.rglob("*.py"))
    assert len(files) > 30
    found = [f for p in files
             for f in unsafe_constructs(p.read_text(encoding="utf-8"), str(p.relative_to(SRC)))]
    assert not found, "\n".join(found)


def test_yaml_if_used_is_safe_load_only():
    uses = [(p, m.group(0)) for p in SRC.rglob("*.py")
            for m in re.finditer(r"yaml\.\w+\(", p.read_text(encoding="utf-8"))]
    assert all(call == "yaml.safe_load(" for _, call in uses), uses


# --------------------------------------------------------------------------------------------
# pickled payloads are refused, not run
# --------------------------------------------------------------------------------------------

class _Payload:
    """Unpickling this creates a marker file: proof that code ran."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _pickled_array(marker: Path) -> np.ndarray:
    arr = np.empty(2, dtype=object)
    arr[0] = _Payload(str(marker))
    arr[1] = 1.0
    return arr


def test_pickled_npy_point_file_is_refused_without_running_it(tmp_path):
    from sigmaslam.datasets.pointfiles import read_point_file

    marker = tmp_path / "pwned"
    path = tmp_path / "scan.npy"
    np.save(path, _pickled_array(marker), allow_pickle=True)
    with pytest.raises(InputError) as err:
        read_point_file(path)
    assert "scan.npy" in str(err.value)
    assert not marker.exists()
    with open(path, "rb") as fh:  # the file really carries a payload: plain pickle would run it
        fh.seek(128)
        with contextlib.suppress(Exception):
            pickle.load(fh)
    assert marker.exists()


def test_pickled_study_checkpoint_is_recomputed_not_run(tmp_path):
    study = pytest.importorskip("sigmaslam.sim.study")
    marker = tmp_path / "pwned"
    path = tmp_path / "chunk.npz"
    np.savez(path, position_error=_pickled_array(marker))
    assert study._load(path) is None  # an unreadable checkpoint means: run the chunk again
    assert not marker.exists()


# --------------------------------------------------------------------------------------------
# outputs stay under --out
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["..", "../x", "a/../../b", "/etc/passwd", "/", "../../../../tmp/evil"])
def test_safe_child_refuses_names_leaving_the_folder(tmp_path, name):
    with pytest.raises(SigmaslamError):
        safe_child(tmp_path / "out", name)


@pytest.mark.parametrize("name", ["a", "a/b.txt", "a/../b", "./c", "<script>alert(1)<", "ünï cødé"])
def test_safe_child_accepts_names_inside(tmp_path, name):
    root = tmp_path / "out"
    child = safe_child(root, name)
    assert root.resolve() in child.parents


def test_safe_child_refuses_a_symlink_out_of_the_folder(tmp_path):
    root = tmp_path / "out"
    root.mkdir()
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (root / "link").symlink_to(outside)
    with pytest.raises(SigmaslamError):
        safe_child(root, "link/file.txt")


def test_out_symlink_is_replaced_and_its_target_untouched(tmp_path):
    target = tmp_path / "precious"
    target.mkdir()
    (target / "thesis.tex").write_text("years of work")
    link = tmp_path / "out"
    link.symlink_to(target)
    with atomic_output_dir(link) as tmp:
        (tmp / "result.txt").write_text("new")
    assert (target / "thesis.tex").read_text() == "years of work"
    assert sorted(p.name for p in target.iterdir()) == ["thesis.tex"]
    assert not link.is_symlink() and (link / "result.txt").read_text() == "new"


def test_out_naming_a_folder_of_user_files_is_refused(tmp_path):
    user = tmp_path / "my-data"
    user.mkdir()
    (user / "notes.txt").write_text("not a result folder")
    with pytest.raises(SigmaslamError, match="refusing to replace"), atomic_output_dir(user) as tmp:
        (tmp / "result.txt").write_text("new")
    assert (user / "notes.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["my-data"]


# --------------------------------------------------------------------------------------------
# text from data is escaped in report.html
# --------------------------------------------------------------------------------------------

EVIL = "<script>alert(1)</script>"


def _cli(argv: list[str]) -> tuple[int, str]:
    from sigmaslam.cli.main import main

    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        status = main(argv)
    return status, err.getvalue()


def _write_dataset(folder: Path, n: int = 3) -> None:
    from sigmaslam.datasets import uos
    from sigmaslam.datasets.trajectory import write_tum
    from sigmaslam.geometry import make_pose, rot_z

    rng = np.random.default_rng(0)
    poses = make_pose(rot_z(np.linspace(0, 0.2, n)), np.column_stack([np.arange(n) * 0.5, np.zeros((n, 2))]))
    folder.mkdir(parents=True)
    for k in range(n):
        # a floor and two walls, in the sensor frame (right-handed, metres)
        floor = np.column_stack([rng.uniform(-6, 6, 400), rng.uniform(-6, 6, 400), np.full(400, -1.0)])
        wall = np.column_stack([np.full(300, 7.0), rng.uniform(-6, 6, 300), rng.uniform(-1, 2, 300)])
        side = np.column_stack([rng.uniform(-6, 6, 300), np.full(300, 5.0), rng.uniform(-1, 2, 300)])
        uos.write_points(folder / uos.scan_file_name(k), np.vstack([floor, wall, side]))
        uos.write_pose(folder / uos.scan_file_name(k, ".pose"), poses[k])
    write_tum(folder / "groundtruth.txt", poses)
    (folder / "metadata.json").write_text('{"name": "</title><img src=x onerror=alert(2)>"}',
                                          encoding="utf-8")


def test_script_tag_in_the_dataset_path_is_escaped_in_report_html(tmp_path):
    report_html = pytest.importorskip("sigmaslam.report.html")
    report_planar = pytest.importorskip("sigmaslam.report.planar")
    # "/" cannot be part of a file name: the folder "script>" inside "<script>alert(1)<" spells it
    dataset = tmp_path / "<script>alert(1)<" / "script>"
    _write_dataset(dataset)
    assert EVIL in str(dataset)
    out = tmp_path / f"runs {EVIL.replace('/', '')}"
    status, err = _cli(["run", str(dataset), "--filters", "ekf,ukf", "--out", str(out), "--no-figures"])
    assert status == 0, err
    report = report_planar.planar_report(out)
    page = report_html.write_report(tmp_path / "report.html", report).read_text(encoding="utf-8")
    assert EVIL not in page and "<script>alert(1)<" not in page
    assert "<img src=x" not in page
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page  # shown, as text
    assert len(re.findall(r"<script\b", page)) == 2  # only the viewer and the inline scene data
    assert not re.search(r"(src|href)\s*=\s*['\"]?(https?:)?//", page)
    # the comparison folder itself holds no file outside --out
    assert all(out.resolve() in p.resolve().parents for p in out.rglob("*"))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".runs")]


def test_report_of_a_missing_or_forged_folder_is_a_user_error(tmp_path):
    report_planar = pytest.importorskip("sigmaslam.report.planar")
    forged = tmp_path / "forged"
    forged.mkdir()
    (forged / "comparison.json").write_text("{not json", encoding="utf-8")
    with pytest.raises(InputError) as err:
        report_planar.planar_report(forged)
    assert "comparison.json" in str(err.value)
    assert os.fspath(forged) in str(err.value)


def test_run_with_out_equal_to_the_dataset_keeps_the_scans(tmp_path):
    dataset = tmp_path / "data"
    _write_dataset(dataset, n=2)
    status, err = _cli(["run", str(dataset), "--out", str(dataset), "--filter", "ekf", "--no-figures"])
    assert (dataset / "scan000.3d").is_file(), f"the dataset is gone (status {status}: {err.strip()})"
    assert status == 2 and "refusing to replace" in err and err.count("\n") == 1
