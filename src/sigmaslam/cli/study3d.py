"""``sigmaslam study3d``: the paired, multi-seed planar SLAM study of the paper's 3D claim over a grid
of regimes (:mod:`sigmaslam.benchmarks.study3d`, docs/study3d.md)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from ..benchmarks.study3d import DEFAULT_FILTERS, QUICK, REGIMES
from .config_options import config_options, dump_text, resolve

if TYPE_CHECKING:  # the trees are imported when the command runs (``--help`` stays fast)
    from ..pipeline import SlamSettings
    from .configs import RunConfig

#: the ``run`` configuration's sections the study cannot take: it synthesizes its worlds and extracts
#: their planes once with the defaults (shared by every run, so a resume can reuse them), evaluates
#: and writes its own way
NOT_IN_STUDY = ("extraction", "sensor", "data", "odometry", "execution", "evaluation", "outputs")
#: the keys each regime or ``--filters`` sets
SET_BY_STUDY = {"filter.name": "--filters", "model.motion": "the regimes (euler)",
                "filter.n_max": "the regimes (nmax1, nmax50, adaptive)",
                "filter.n_min": "the regimes (adaptive)", "filter.eps": "the regimes (adaptive)"}


def study_settings(config: RunConfig) -> SlamSettings:
    """The :class:`~sigmaslam.pipeline.SlamSettings` every regime starts from, from a resolved ``run``
    configuration; a :class:`~sigmaslam.errors.ParameterError` for a key the study does not take."""
    from ..errors import ParameterError
    from .configs import RunConfig

    default = RunConfig()
    for section in NOT_IN_STUDY:
        if getattr(config, section) != getattr(default, section):
            raise ParameterError(f"study3d: the [{section}] settings do not apply to the study (it "
                                 "synthesizes its worlds and extracts their planes with the defaults)")
    for key, by in SET_BY_STUDY.items():
        section, name = key.split(".")
        if getattr(getattr(config, section), name) != getattr(getattr(default, section), name):
            raise ParameterError(f"study3d: {key} is set by {by}, not by --config or --param")
    return config.slam_settings()


@click.command()
@click.option("--worlds", default=None, metavar="LIST",
              help="Synthetic worlds, a comma list of campus, urban, hall. "
                   "[default: all three; --quick: hall]")
@click.option("--seeds", default=None, metavar="SEEDS",
              help="Seeds: a range A-B, a comma list (0,3,5-7) or a count N (0 … N-1). "
                   "[default: 20; --quick: 0-2]")
@click.option("--scans", default=None, metavar="N|all",
              help="Scans per world: the first N, or all (each whole route). [default: all; --quick: 30]")
@click.option("--filters", default=",".join(DEFAULT_FILTERS), show_default=True, metavar="LIST",
              help="Filters, a comma list; must hold rspkf and at least one other.")
@click.option("--regimes", default=None, metavar="LIST",
              help=f"Regimes, a comma list of {', '.join(REGIMES)}. [default: all; --quick: "
                   f"{','.join(QUICK['regimes'])}]")
@click.option("--out", default=None, type=click.Path(file_okay=False, path_type=Path),
              help="Folder of the runs, results.json, table.md and figures; runs already in it are "
                   "not redone; required unless --dump-config.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Processes, one world × seed each (default: one per CPU; 1: in this process).")
@click.option("--dask", "dask_address", default=None, metavar="ADDRESS|local",
              help="Run the world × seed jobs on a dask.distributed scheduler ('local' starts one).")
@click.option("--no-figures", is_flag=True, help="Skip the figures.")
@click.option("--quick", is_flag=True, help="A smoke study: hall, seeds 0-2, 30 scans, three regimes, "
                                            "unless given.")
@config_options
def study3d(worlds: str | None, seeds: str | None, scans: str | None, filters: str, regimes: str | None,
            out: Path | None, workers: int | None, dask_address: str | None, no_figures: bool, quick: bool,
            config_file: Path | None, params: tuple[str, ...], dump_config: bool) -> None:
    """RSPKF against EKF, UKF and CKF on planar SLAM: paired over worlds × seeds, per regime.

    Each world × seed is synthesized and its planes extracted once; every regime transforms those
    inputs (odometry, planes) or the settings, and every filter runs on the same inputs. Writes
    OUT/results.json, OUT/table.md (paired differences with 95 % intervals, verdicts, NEES,
    repairs) and OUT/figures; `sigmaslam report OUT` makes its HTML page. --config and --param set
    the SLAM settings every regime starts from (the filter, model, noise, association and map
    sections of `sigmaslam run`'s configuration, docs/configuration.md).

    \b
    Examples:
      sigmaslam study3d --quick --out /tmp/s3d
      sigmaslam study3d --worlds campus --seeds 10 --scans 120 --regimes base,odo10,heavy --out s3d
      sigmaslam study3d --out results/study3d          # the full study (docs/study3d.md)
      sigmaslam study3d --param map.merge_probability=none --out s3d-no-merging
    """
    from ..benchmarks import study3d as s3d
    from ..benchmarks.world_runs import parse_list, parse_scans, parse_seeds
    from .configs import RunConfig

    config = resolve(RunConfig, config_file, params, {})
    if dump_config:
        click.echo(dump_text(config, "study3d"), nl=False)
        return
    if out is None:
        raise click.UsageError("Missing option '--out'.")

    grid = s3d.StudyGrid(
        worlds=parse_list(worlds, "--worlds") if worlds is not None
        else QUICK["worlds"] if quick else s3d.StudyGrid.worlds,
        seeds=parse_seeds(seeds) if seeds is not None else QUICK["seeds"] if quick else s3d.DEFAULT_SEEDS,
        filters=parse_list(filters, "--filters"),
        regimes=parse_list(regimes, "--regimes") if regimes is not None
        else QUICK["regimes"] if quick else tuple(REGIMES),
        n_scans=parse_scans(scans) if scans is not None else (QUICK["scans"] if quick else None),
        settings=study_settings(config),
    )
    s3d.check_out(out)
    click.echo(f"study3d: {grid.n_runs()} runs ({len(grid.worlds)} worlds × {len(grid.seeds)} seeds × "
               f"{len(grid.filters)} filters × {len(grid.regimes)} regimes, runs shared with base counted "
               f"once) into {out}", err=True)

    def progress(label: str, done: int, total: int, seconds: float) -> None:
        click.echo(f"  {label} done ({done}/{total}, {seconds:.0f} s)", err=True)

    click.echo(s3d.run_study(grid, out, workers, dask_address, not no_figures, progress))
