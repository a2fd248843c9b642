"""Result folders that are never left half-written.

:func:`atomic_output_dir` yields a temporary sibling folder; only when the block finishes without an
exception is it renamed to the requested name (an existing folder of that name is replaced then,
not before). An interrupted or failed run therefore leaves any earlier results untouched.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from .errors import SigmaslamError

#: written into every folder sigmaslam writes, naming its kind ("result" or "dataset"); only an
#: empty folder or one of the same kind is ever replaced
MARKER = ".sigmaslam-output"
KINDS = ("result", "dataset")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def remove_stale_partials(out: Path) -> list[Path]:
    """Delete ``.NAME.partial-PID-*`` folders next to ``out`` whose process no longer exists (left
    by a run killed with SIGKILL, which cannot clean up after itself). Returns what was removed."""
    removed = []
    for cand in out.parent.glob(f".{out.name}.partial-*"):
        parts = cand.name[len(f".{out.name}.partial-"):].split("-", 1)
        if cand.is_dir() and parts[0].isdigit() and not _pid_alive(int(parts[0])):
            shutil.rmtree(cand, ignore_errors=True)
            removed.append(cand)
    return removed


def _fresh_dir(parent: Path, prefix: str) -> Path:
    """Create a new, uniquely named folder ``parent/prefix…`` with the user's umask (``mkdtemp``
    would make it ``drwx------`` whatever the umask; a result folder is meant to be shared)."""
    for _ in range(100):
        path = parent / f"{prefix}{os.urandom(4).hex()}"
        try:
            os.mkdir(path)  # mode 0o777, less the umask
        except FileExistsError:
            continue
        return path
    raise FileExistsError(f"{parent}: no free name for a temporary folder {prefix}…")


def _marker_kind(folder: Path) -> str | None:
    try:
        first = (folder / MARKER).read_text(encoding="utf-8").split(maxsplit=1)
    except OSError:
        return None
    return first[0] if first and first[0] in KINDS else "result"


def check_replaceable(out: str | os.PathLike[str], kind: str = "result") -> None:
    """Raise unless ``out`` is absent, an empty folder, or an earlier sigmaslam folder of ``kind``
    (a run never replaces a dataset — not even a generated one — nor any folder of the user's)."""
    out = Path(out)
    if out.is_symlink() or not out.exists():
        return  # replacing a link never touches what it points to
    if not out.is_dir():
        raise SigmaslamError(f"{out}: exists and is not a folder; choose another output path")
    found = _marker_kind(out)
    if found == kind or (found is None and not any(out.iterdir())):
        return
    what = f"a sigmaslam {found} folder" if found else f"not a sigmaslam {kind} folder (no {MARKER} in it)"
    raise SigmaslamError(f"{out}: refusing to replace it: it is {what}; choose a new output folder")


def check_writable_parent(out: str | os.PathLike[str]) -> None:
    """Raise unless ``out`` could be created: its nearest existing ancestor must be a folder this
    process may write into (checked before a command's work starts, so that a run does not fail
    at its end on a path it could never write)."""
    parent = Path(out).absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise SigmaslamError(f"{parent}: is not a folder, so {out} cannot be created")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise SigmaslamError(f"{parent}: not writable (Permission denied), so {out} cannot be created")


@contextlib.contextmanager
def atomic_output_dir(out: str | os.PathLike[str], kind: str = "result") -> Iterator[Path]:
    """Yield a fresh temporary folder next to ``out``; rename it to ``out`` on success.

    The temporary folder is named ``.NAME.partial-PID-…``; leftovers of killed runs (dead PID) are
    removed when the next run starts. An existing ``out`` is replaced only if it is an empty folder
    or an earlier result (it holds the :data:`MARKER` file every result folder gets): ``--out`` naming
    a dataset or any folder of the user's files is refused before anything runs.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown output kind {kind!r}")
    out = Path(out).absolute()
    check_replaceable(out, kind)
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SigmaslamError(f"{parent}: cannot create output folder ({exc.strerror})") from exc
    remove_stale_partials(out)
    try:
        tmp = _fresh_dir(parent, f".{out.name}.partial-{os.getpid()}-")
    except OSError as exc:
        raise SigmaslamError(f"{parent}: cannot write the output folder there ({exc.strerror})") from exc
    try:
        yield tmp
        (tmp / MARKER).write_text(f"{kind}\nwritten by sigmaslam; only a new {kind} replaces it\n",
                                  encoding="utf-8")
        check_replaceable(out, kind)  # the folder may have appeared while the run went on
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=parent))
        os.replace(out, old / "previous")
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def json_safe(value):
    """``value`` ready for strict JSON: NaN and ±inf become ``None``, numpy scalars and arrays become
    Python numbers and lists, tuples become lists (recursively)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {(k if isinstance(k, str | int | float | bool) else str(k)): json_safe(v)
                for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        return json_safe(value.tolist())
    return value


def safe_child(root: str | os.PathLike[str], name: str) -> Path:
    """Return ``root/name``, refusing names that would escape ``root`` (``..``, absolute paths)."""
    root_p = Path(root).resolve()
    child = (root_p / name).resolve()
    if root_p != child and root_p not in child.parents:
        raise SigmaslamError(f"refusing to write outside the output folder: {name!r}")
    return child


def software_versions() -> dict:
    """What produced a result: sigmaslam, Python and numpy versions and the numerical backend
    (compiled kernels or numpy only), for the ``run.json`` / ``settings.json`` of every run."""
    # lazy: the CLI imports this module to check ``--out`` before a command runs (and for
    # ``--help``); numpy and platform cost ~80 ms there (compiled no longer imports numba itself)
    import platform

    import numpy as np

    from . import __version__, compiled

    return {"sigmaslam": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "numerics": compiled.describe()}


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same folder renamed over it, so
    ``path`` holds either its old content or the whole new text, never a part. Refuses a folder."""
    return atomic_write_bytes(path, [text.encode("utf-8")])


def file_mode() -> int:
    """The permission bits of a new file under the process's umask (0o666 without the umask's bits):
    what ``open`` would give, for files made by ``tempfile.mkstemp`` (always 0o600) and renamed."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write_bytes(path: str | os.PathLike[str], chunks: Iterable[bytes]) -> Path:
    """Write the byte ``chunks`` one after the other to ``path`` through a temporary file in the
    same folder renamed over it (as :func:`atomic_write_text`); a chunk may be any buffer (bytes,
    a contiguous numpy array). Refuses a folder."""
    path = Path(path)
    if path.is_dir():
        raise SigmaslamError(f"{path}: is a folder; give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise SigmaslamError(f"{path}: the folder {parent} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.partial-", dir=parent)
    except OSError as exc:
        raise SigmaslamError(f"{path}: cannot write it ({exc.strerror})") from exc
    try:
        with os.fdopen(fd, "wb") as fh:
            for chunk in chunks:
                fh.write(chunk)
        os.chmod(tmp, file_mode())  # mkstemp makes it 0600; a written file follows the umask
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path
