"""``sigmaslam bench NAME``: run a benchmark and print its Markdown table.

The table benchmarks of :data:`BENCHMARKS` (and ``all`` of them) take ``--quick`` and ``--out FILE``;
the benchmarks of :data:`COMMANDS` have options of their own (e.g. ``consistency3d``, a grid of runs
written into a folder).
"""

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

#: benchmarks with options of their own: name -> (module, click command attribute); not part of ``all``
COMMANDS: dict[str, tuple[str, str]] = {
    "consistency3d": ("sigmaslam.cli.bench_consistency3d", "consistency3d"),
}


def _table_command(name: str) -> click.Command:
    @click.command(name=name)
    @click.option("--quick", is_flag=True, help="Smaller sizes and fewer repeats (a smoke run).")
    @click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
                  help="Also write the Markdown result to this file.")
    def table(quick: bool, out: Path | None) -> None:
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

    table.help = (f"Run the {name} benchmark" if name != "all" else "Run every table benchmark") + \
        " and print its Markdown tables with ratios."
    return table


class BenchGroup(click.Group):
    """The benchmarks as subcommands, each module imported only when its benchmark runs."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted([*BENCHMARKS, *COMMANDS, "all"])

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in COMMANDS:
            module, attr = COMMANDS[cmd_name]
            return getattr(importlib.import_module(module), attr)
        if cmd_name in BENCHMARKS or cmd_name == "all":
            return _table_command(cmd_name)
        return None

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(n, "every table benchmark (not " + ", ".join(COMMANDS) + ")" if n == "all"
                 else "own options: see --help" if n in COMMANDS else "table (--quick, --out FILE)")
                for n in self.list_commands(ctx)]
        with formatter.section("Benchmarks"):
            formatter.write_dl(rows)


@click.group(cls=BenchGroup, context_settings={"token_normalize_func": str.lower})
def bench() -> None:
    """Run benchmark NAME (or all) and print the results as Markdown tables with ratios.

    \b
    Examples:
      sigmaslam bench planar3d --quick
      sigmaslam bench fixedcost --out fixedcost.md
      sigmaslam bench consistency3d --seeds 0-4 --out results/consistency3d
    """
