"""``sigmaslam bench consistency3d``: vehicle NEES, accuracy and speed of planar SLAM by motion choice
on the synthetic worlds (:mod:`sigmaslam.benchmarks.consistency3d`)."""

from __future__ import annotations

from pathlib import Path

import click

from ..choices import MOTIONS


@click.command()
@click.option("--worlds", default="campus,urban,hall", show_default=True, metavar="LIST",
              help="Synthetic worlds (sigmaslam synth --world), a comma list.")
@click.option("--seeds", default=None, metavar="SEEDS",
              help="Seeds of the worlds: a range A-B, a comma list (0,3,5-7), or a count N (0 … N-1). "
                   "[default: 0-4; --quick: 0-1]")
@click.option("--scans", "scans", default=None, metavar="N|all",
              help="Scans per world: N (the first N) or all (each world's whole route: campus 468, "
                   "urban 287, hall 263). [default: all; --quick: 30]")
@click.option("--filters", default="rspkf,ekf", show_default=True, metavar="LIST",
              help="Filters, a comma list of ekf, ukf, ckf, rspkf.")
@click.option("--motions", default=",".join(MOTIONS), show_default=True, metavar="LIST",
              help="Motion formulations to compare (SlamSettings.motion / [model] motion), a comma list.")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder of the runs, results.json and table.md; runs already in it are not redone.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Processes, one world × seed each (default: one per CPU; 1: in this process).")
@click.option("--quick", is_flag=True, help="A smoke run: 30 scans of seeds 0 and 1 unless given.")
@click.option("--config", "configs", multiple=True, metavar="WORLD=FILE",
              help="Run WORLD from the settings of a `sigmaslam run` configuration file (e.g. one "
                   "`sigmaslam calibrate` wrote on another seed) instead of the defaults; repeatable.")
def consistency3d(worlds: str, seeds: str | None, scans: str | None, filters: str, motions: str, out: Path,
                  workers: int | None, quick: bool, configs: tuple[str, ...]) -> None:
    """NEES consistency, accuracy and speed of each filter × motion on every world × seed.

    Each world × seed is synthesized and its planes extracted once; every filter × motion runs on
    the same planes (default settings of `sigmaslam run`, or of a world's --config file, only the
    filter and motion changed). Prints and writes OUT/table.md and OUT/results.json.

    \b
    Examples:
      sigmaslam bench consistency3d --quick --out /tmp/c3d
      sigmaslam bench consistency3d --motions se3,euler --workers 1 --out results/consistency3d
      sigmaslam calibrate urban10 --out urban.toml && \\
        sigmaslam bench consistency3d --worlds urban --config urban=urban.toml --out results/c3d-urban
    """
    from ..benchmarks import consistency3d as c3d
    from ..benchmarks.world_runs import parse_scans
    from ..errors import ParameterError
    from .config_options import resolve
    from .configs import RunConfig

    bases = []
    for item in configs:
        world, sep, file = item.partition("=")
        if not sep or not world.strip() or not file.strip():
            raise ParameterError(f"--config {item!r}: expected WORLD=FILE")
        bases.append((world.strip(), resolve(RunConfig, Path(file.strip()), (), {}).slam_settings()))

    grid = c3d.Grid(
        worlds=c3d.parse_list(worlds, "--worlds"),
        seeds=(c3d.parse_seeds(seeds) if seeds is not None
               else c3d.QUICK_SEEDS if quick else c3d.DEFAULT_SEEDS),
        filters=c3d.parse_list(filters, "--filters"),
        motions=c3d.parse_list(motions, "--motions"),
        n_scans=parse_scans(scans) if scans is not None else (c3d.QUICK_SCANS if quick else None),
        bases=tuple(bases),
    )
    n_runs = len(grid.worlds) * len(grid.seeds) * len(grid.filters) * len(grid.motions)
    click.echo(f"consistency3d: {n_runs} runs ({len(grid.worlds)} worlds × {len(grid.seeds)} seeds × "
               f"{len(grid.filters)} filters × {len(grid.motions)} motions) into {out}", err=True)

    def progress(label: str, done: int, total: int, seconds: float) -> None:
        click.echo(f"  {label} done ({done}/{total}, {seconds:.0f} s)", err=True)

    click.echo(c3d.run_grid(grid, out, workers, progress))

