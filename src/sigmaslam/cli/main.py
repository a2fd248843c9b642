"""The ``sigmaslam`` command: a click group whose subcommands are loaded lazily.

Each subcommand lives in a module of its own under :mod:`sigmaslam.cli`; :data:`COMMANDS` maps the
command name to ``module:attribute``. Importing a subcommand only when it runs keeps ``--help`` and
``--version`` fast. Every :class:`~sigmaslam.errors.SigmaslamError` and every :class:`OSError` (a
path that cannot be read or written) becomes a one-line ``error: PATH: reason`` and exit status 2.
"""

from __future__ import annotations

import gc
import importlib
import os
import sys

# SLAM works on many small matrices: a multi-threaded BLAS only adds synchronization (measured here:
# a 601×30 by 30×30 product took 10.8 ms with 2 OpenBLAS threads on a busy 2-core machine, 0.19 ms
# with one). Parallelism comes from worker processes instead. Set before numpy is first imported;
# an explicit setting in the environment wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import click  # noqa: E402

from .. import __version__  # noqa: E402
from ..errors import SigmaslamError  # noqa: E402

#: subcommand name -> (module, attribute, one-line help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "bench": ("sigmaslam.cli.bench", "bench", "Run a benchmark (see docs/benchmarks.md)."),
    "calibrate": ("sigmaslam.cli.calibrate", "calibrate",
                  "Estimate a 2D log's control and observation noise; write a slam2d config."),
    "demo": ("sigmaslam.cli.demo", "demo",
             "Synthetic campus, all four filters, one self-contained report.html."),
    "report": ("sigmaslam.cli.report", "report",
               "HTML report of a result folder (run, run --filters, slam2d, sim2d, study3d)."),
    "planes": ("sigmaslam.cli.planes", "planes", "Extract the planes of one scan: planes.json and a figure."),
    "reference": ("sigmaslam.cli.reference", "reference",
                  "Batch smoothing reference (GTSAM) of a finished run."),
    "run": ("sigmaslam.cli.run", "run",
            "Planar-landmark 3D SLAM on a scan dataset (trajectory, map, metrics)."),
    "slam2d": ("sigmaslam.cli.slam2d", "slam2d",
               "Point-landmark SLAM on a recorded 2D log (docs/formats.md)."),
    "sim2d": ("sigmaslam.cli.sim2d", "sim2d",
              "Monte Carlo study of 2D SLAM on the paper's simulator (§4.1)."),
    "study3d": ("sigmaslam.cli.study3d", "study3d",
                "Paired multi-seed planar SLAM study of RSPKF against the other filters, per regime."),
    "synth": ("sigmaslam.cli.synth", "synth",
              "Write a synthetic world (campus, urban, hall): uos scans, ground truth, world.json."),
}


#: commands whose ``--out`` is a folder: checked before any work starts, so that a run never ends
#: with "refusing to replace" after minutes of computation (see sigmaslam.outputs)
OUT_FOLDER_KINDS: dict[str, str] = {"run": "result", "sim2d": "result", "slam2d": "result",
                                    "demo": "result", "planes": "result", "synth": "dataset"}


def _check_out_first(command: click.Command, kind: str) -> click.Command:
    import functools

    from ..outputs import check_replaceable, check_writable_parent

    if getattr(command, "_out_checked", False) or command.callback is None:
        return command
    original = command.callback

    @functools.wraps(original)
    def checked(*args, **kwargs):
        if kwargs.get("out") is not None:
            check_replaceable(kwargs["out"], kind)
            check_writable_parent(kwargs["out"])
        return original(*args, **kwargs)

    command.callback = checked
    command._out_checked = True
    return command


class LazyGroup(click.Group):
    """A click group that imports a subcommand's module only when the subcommand is used."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS:
            return None
        module, attr, _ = COMMANDS[cmd_name]
        command = getattr(importlib.import_module(module), attr)
        if cmd_name in OUT_FOLDER_KINDS:
            command = _check_out_first(command, OUT_FOLDER_KINDS[cmd_name])
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, COMMANDS[name][2]) for name in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="sigmaslam")
def cli() -> None:
    """sigmaslam: feature-based SLAM with EKF, UKF, CKF and randomized sigma-point filters.

    \b
    Examples:
      sigmaslam demo --scans 60
      sigmaslam synth --world campus --scans 120 --out campus
      sigmaslam run campus --filters all --out results/campus && sigmaslam report results/campus
      python -m sigmaslam sim2d --runs 20 --out results/sim2d
    """


def os_error_text(exc: OSError) -> str:
    """``PATH: reason`` of an :class:`OSError` (its file name and ``strerror``; both files of a
    failed rename), or its message when it names no file."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename is None:
        return reason
    names = [exc.filename] + ([exc.filename2] if getattr(exc, "filename2", None) else [])
    return " -> ".join(os.fsdecode(n) for n in names) + f": {reason}"


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the CLI, turning user errors into one line on stderr and exit status 2.

    Called without ``argv`` (the ``sigmaslam`` script, ``python -m sigmaslam``) the process ends
    next, and every file is written and closed: the objects alive then are frozen
    (``gc.freeze``), so the interpreter's last cyclic collection does not traverse the whole heap
    of numpy, scipy and the results (0.1-0.15 s of a short run; docs/benchmarks.md, "fixedcost").
    """
    code = _run(argv)
    if argv is None:
        gc.freeze()
    return code


def _run(argv: list[str] | None) -> int:
    try:
        cli.main(args=argv, prog_name="sigmaslam", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        return 130
    except click.ClickException as exc:
        exc.show()
        return 2
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except SigmaslamError as exc:
        click.echo(f"error: {exc}", err=True)
        return 2
    except OSError as exc:  # a path that cannot be read or written: one line, not a traceback
        click.echo(f"error: {os_error_text(exc)}", err=True)
        return 2
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
