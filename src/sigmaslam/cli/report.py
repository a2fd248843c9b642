"""``sigmaslam report RUNS``: the self-contained HTML report of any result folder (report.folders)."""

from __future__ import annotations

from pathlib import Path

import click


@click.command()
@click.argument("runs", type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="HTML file to write  [default: RUNS/report.html]")
@click.option("--title", default=None, help="Heading of the report  [default: by the folder's kind]")
def report(runs: Path, out: Path | None, title: str | None) -> None:
    """Write one self-contained report.html for the result folder RUNS: a run (one filter or
    --filters), a slam2d or a sim2d folder (its table, paired differences and verdict, figures,
    settings, and the 3D map of a planar run).

    \b
    Examples:
      sigmaslam report results/campus-all
      sigmaslam report results/sim2d --out sim2d.html
    """
    from ..report.folders import folder_report
    from ..report.html import write_report

    path = write_report(out if out is not None else runs / "report.html", folder_report(runs, title=title))
    click.echo(f"report: {path.absolute()}")
