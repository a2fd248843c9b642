"""``sigmaslam bench NAME``: run a benchmark and print its Markdown table."""

from __future__ import annotations

import importlib
from pathlib import Path

import click

#: benchmark name -> module under sigmaslam.benchmarks
BENCHMARKS: dict[str, str] = {
    "crlb": "crlb",
    "datasets": "datasets",
    "filters": "filters",
    "fixedcost": "fixedcost",
    "long": "long_sequence",
    "planar3d": "planar3d",
    "planes": "planes",
    "realdata": "realdata",
    "reference": "reference",
    "slam2d": "slam2d",
}


@click.command()
@click.argument("name", type=click.Choice([*sorted(BENCHMARKS), "all"], case_sensitive=False))
@click.option("--quick", is_flag=True, help="Smaller sizes and fewer repeats (a smoke run).")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the Markdown result to this file.")
def bench(name: str, quick: bool, out: Path | None) -> None:
    """Run benchmark NAME (or all) and print the results as Markdown tables with ratios.

    \b
    Examples:
      sigmaslam bench planar3d --quick
      sigmaslam bench fixedcost --out fixedcost.md
    """
    from ..benchmarks.machine import describe_machine

    names = sorted(BENCHMARKS) if name == "all" else [name]
    parts = [f"Machine: {describe_machine()}\n"]
    click.echo(parts[0])
    for n in names:
        module = importlib.import_module(f"sigmaslam.benchmarks.{BENCHMARKS[n]}")
        text = module.run(quick=quick)
        click.echo(text)
        parts.append(text)
    if out is not None:
        out.write_text("\n".join(parts), encoding="utf-8")
