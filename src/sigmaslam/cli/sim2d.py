"""``sigmaslam sim2d``: the paper's 2D Monte Carlo study (§4.1) of EKF, UKF, CKF and RSPKF SLAM."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import click

from ..choices import ASSOCIATIONS, MODES, RULE_NAMES
from .config_options import config_options, dump_text, given, resolve, sim2d_file_format

#: click parameter -> configuration key (docs/configuration.md); a flag given wins over the config
SIM2D_FLAGS = {"filters": "filter.names", "runs": "study.runs", "seed": "study.seed", "map_file": "study.map",
               "mode": "filter.mode", "association": "association.kind", "workers": "execution.workers",
               "dask_address": "execution.dask", "chunk_size": "study.chunk_size", "loops": "sim.loops",
               "crlb": "outputs.crlb", "no_figures": "outputs.figures"}

_SIM_FLAGS = {
    "speed": "Vehicle speed V (m/s).",
    "dt": "Time between controls (s).",
    "observation_interval": "Time between observations (s); a whole number of control steps.",
    "wheelbase": "Wheelbase L (m).",
    "max_steer": "Largest steering angle (deg).",
    "max_steer_rate": "Largest steering rate (deg/s).",
    "sigma_speed": "Speed control noise, standard deviation (m/s).",
    "sigma_steer": "Steering control noise, standard deviation (deg).",
    "sigma_range": "Range noise, standard deviation (m).",
    "sigma_bearing": "Bearing noise, standard deviation (deg).",
    "max_range": "Sensor range (m).",
    "fov": "Sensor field of view (deg).",
}


def _sim_options(f):
    for name, help_text in reversed(_SIM_FLAGS.items()):
        f = click.option(f"--{name.replace('_', '-')}", name, type=float, default=None, help=help_text)(f)
    return f


@click.command()
@click.option("--filters", default="ekf,ukf,ckf,rspkf", show_default=True,
              help=f"Comma-separated filters out of {', '.join(RULE_NAMES)}.")
@click.option("--runs", type=click.IntRange(min=1), default=50, show_default=True, help="Monte Carlo runs.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of all simulated noise.")
@click.option("--map", "map_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Map file (LANDMARK/WAYPOINT/START lines); default: the built-in map.")
@click.option("--mode", type=click.Choice(MODES), default="partial", show_default=True,
              help="Partial-state (O(n²)) or full-state (the paper's literal form) transforms.")
@click.option("--association", type=click.Choice(ASSOCIATIONS), default="known",
              show_default=True, help="Data association: given ids, nearest neighbour, or JCBB.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Worker processes (default: the number of cores).")
@click.option("--dask", "dask_address", default=None, metavar="ADDRESS|local",
              help="Run the chunks on a dask.distributed scheduler ('local' starts one on loopback).")
@click.option("--chunk-size", type=click.IntRange(min=1), default=50, show_default=True,
              help="Runs per batched chunk with known association (rspkf results depend on it, not on "
                   "--workers); data-driven association runs one run per task.")
@click.option("--loops", type=click.IntRange(min=1), default=None, help="Times the route is driven.")
@_sim_options
@click.option("--fresh", is_flag=True, help="Ignore checkpoints of an interrupted run with these settings.")
@click.option("--crlb/--no-crlb", default=False, show_default=True,
              help="Also compute the posterior Cramér-Rao bound of the study (docs/crlb.md).")
@click.option("--no-figures", is_flag=True, help="Skip the figures.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder (replaced atomically when the study finishes); required unless "
                   "--dump-config.")
@config_options
@click.pass_context
def sim2d(ctx: click.Context, filters: str, runs: int, seed: int, map_file: Path | None, mode: str,
          association: str, workers: int | None, dask_address: str | None, chunk_size: int,
          loops: int | None, fresh: bool, crlb: bool, no_figures: bool, out: Path | None,
          config_file: Path | None, params: tuple[str, ...], dump_config: bool,
          **sim_flags: float | None) -> None:
    """Monte Carlo study of 2D point-landmark SLAM on the paper's simulator.

    Every filter sees the same simulated noise in run i (common random numbers), so the summary
    reports paired differences with their own confidence intervals. With known association all
    runs of a chunk advance as one batched state. Finished chunks are checkpointed next to OUT and
    an interrupted study resumes where it stopped.

    Settings: defaults < --config (TOML, or JSON for another suffix; docs/configuration.md: a
    file with only the simulator names, at the top level or in [sim], is read too) < --param < the
    options given. OUT gets config.toml, the resolved configuration.

    \b
    Example:
      sigmaslam sim2d --runs 50 --out results/sim2d && sigmaslam report results/sim2d
    """
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ..errors import ParameterError
    from ..outputs import atomic_output_dir
    from ..sim.config import sim_layout
    from ..sim.montecarlo import summarize
    from ..sim.study import add_crlb, run_study, write_study
    from .configs import Sim2DConfig

    names = [f.strip().lower() for f in filters.split(",") if f.strip()]
    unknown = [f for f in names if f not in RULE_NAMES]
    if unknown:
        raise ParameterError(f"unknown filter(s) {', '.join(unknown)}: choose from {', '.join(RULE_NAMES)}")
    values = {"filters": names, "runs": runs, "seed": seed,
              "map_file": None if map_file is None else str(map_file), "mode": mode,
              "association": association, "workers": workers, "dask_address": dask_address,
              "chunk_size": chunk_size, "loops": loops, "crlb": crlb, "no_figures": not no_figures,
              **sim_flags}
    flags = given(ctx, {**SIM2D_FLAGS, **{name: f"sim.{name}" for name in _SIM_FLAGS}}, values)
    config = resolve(Sim2DConfig, config_file, params, flags, upgrade=sim_layout,
                     fmt=None if config_file is None else sim2d_file_format(config_file))
    if dump_config:
        click.echo(dump_text(config, "sim2d"), nl=False)
        return
    if out is None:
        raise click.UsageError("Missing option '--out'.")
    settings = config.study_settings()
    runs, mode, association = config.study.runs, config.filter.mode, config.association.kind
    names, workers, dask_address = list(config.filter.names), config.execution.workers, config.execution.dask
    crlb, figures = config.outputs.crlb, config.outputs.figures
    out = out.absolute()
    checkpoints = out.parent / f".{out.name}.checkpoints"
    if fresh and checkpoints.exists():
        shutil.rmtree(checkpoints)
    n_workers = workers or os.cpu_count() or 1

    err = Console(stderr=True)
    t_start = time.perf_counter()
    columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
    with Progress(*columns, console=err, transient=False) as progress:
        bar = progress.add_task(f"sim2d {mode}/{association}", total=runs * len(names))
        resumed = 0

        def on_chunk(result, from_checkpoint: bool) -> None:
            nonlocal resumed
            resumed += len(result.runs) if from_checkpoint else 0
            progress.advance(bar, len(result.runs))

        path, results = run_study(settings, checkpoints, workers=n_workers, dask=dask_address,
                                  on_chunk=on_chunk)
    if resumed:
        err.print(f"resumed {resumed} finished runs from {checkpoints}")
    summary = summarize(results)
    bound = add_crlb(settings, path, results, summary) if crlb else None
    cpu = sum(e["cpu_seconds"] for e in summary["filters"].values())
    summary["execution"] = {"run_seconds": time.perf_counter() - t_start, "chunk_cpu_seconds": cpu,
                            "workers": n_workers, "dask": dask_address, "resumed_runs": resumed}
    with atomic_output_dir(out) as tmp:
        write_study(tmp, settings, path, results, summary, figures=figures, bound=bound)
        (tmp / "config.toml").write_text(dump_text(config, "sim2d"), encoding="utf-8")
    shutil.rmtree(checkpoints, ignore_errors=True)
    _print_summary(summary, out)
    err.print(f"finished in {time.perf_counter() - t_start:.1f} s "
              f"(runs {summary['execution']['run_seconds']:.1f} s on {n_workers} worker(s), "
              f"{cpu:.1f} s of CPU time in the chunks)")


def _print_summary(summary: dict, out: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="2D SLAM Monte Carlo summary")
    for col in ["filter", "runs", "pos. err. mean [m]", "pos. err. max [m]", "heading mean [°]",
                "NEES avg (3)", "in 95% band", "map err. [m]", "µs / run step"]:
        table.add_column(col, justify="right" if col != "filter" else "left")
    for name, e in summary["filters"].items():
        table.add_row(
            name, str(e["runs"]), f"{e['position_error']['curve_mean']:.3f}",
            f"{e['position_error']['curve_max']:.3f}", f"{e['heading_error_deg']['curve_mean']:.3f}",
            f"{e['nees']['time_average']:.2f}", f"{100 * e['nees']['fraction_inside_95']:.0f}%",
            f"{e['map_error']['mean']:.3f}", f"{1e6 * e['seconds_per_run_step']:.1f}",
        )
    con = Console()
    con.print(table)
    for p in summary["paired"]:
        con.print(p["sentence"])
    if "crlb" in summary:
        ratios = ", ".join(f"{n} {e['crlb']['ratio_rms']:.2f}" for n, e in summary["filters"].items())
        con.print(f"PCRB: position RMSE bound {summary['crlb']['position_rmse_bound']['time_rms']:.3f} m "
                  f"(time-RMS); filter RMSE / bound: {ratios}")
    con.print(summary["verdict"])
    con.print(f"results in {out}")
