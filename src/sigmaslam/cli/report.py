"""``sigmaslam report RUNS``: the self-contained HTML report of a ``sigmaslam run --filters`` folder."""

from __future__ import annotations

from pathlib import Path

import click


@click.command()
@click.argument("runs", type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="HTML file to write  [default: RUNS/report.html]")
@click.option("--title", default="sigmaslam: planar SLAM comparison", show_default=True,
              help="Heading of the report.")
def report(runs: Path, out: Path | None, title: str) -> None:
    """Write one self-contained report.html (table, figures, 3D map) for the comparison folder RUNS."""
    from ..report.html import write_report
    from ..report.planar import planar_report

    path = write_report(out if out is not None else runs / "report.html", planar_report(runs, title=title))
    click.echo(f"report: {path.absolute()}")
