"""``sigmaslam slam2d LOG``: point-landmark SLAM on a recorded 2D log (docs/formats.md)."""

from __future__ import annotations

import contextlib
from pathlib import Path

import click

from ..choices import ALIGNMENTS
from ..errors import ParameterError
from .config_options import config_options, dump_text, given, resolve

#: click parameter -> configuration key (docs/configuration.md); a flag given wins over the config
SLAM2D_FLAGS = {"filter_": "filter.name", "association": "association.kind", "mode": "filter.mode",
                "control_noise": "noise.control", "observation_noise": "noise.observation",
                "initial_noise": "noise.initial", "wheelbase": "model.wheelbase", "max_dt": "model.max_dt",
                "seed": "filter.seed", "no_figures": "outputs.figures", "align": "evaluation.align"}


def _floats(text: str | None, name: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        return tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError:
        raise ParameterError(f"--{name}: expected comma-separated numbers, got {text!r}") from None


@click.command()
@click.argument("log", type=click.Path(path_type=Path), required=False)
@click.option("--filter", "filter_", default=None, help="ekf, ukf, ckf or rspkf  [default: rspkf]")
@click.option("--association", default=None,
              help="known (OBS ids), nn or jcbb  [default: known when every OBS has an id, else nn]")
@click.option("--mode", default=None, help="partial (O(n²), default) or full state transforms")
@click.option("--control-noise", default=None,
              help="control standard deviations, comma-separated (overrides NOISE control); for "
                   "ODOM_VW/ODOM_STEER a density per √s (noise.control_unit)")
@click.option("--observation-noise", default=None, help="range (m), bearing (rad) standard deviations")
@click.option("--initial-noise", default=None, help="initial pose x, y (m), θ (rad) standard deviations")
@click.option("--wheelbase", type=float, default=None, help="bicycle wheelbase L in m for ODOM_STEER  [4]")
@click.option("--max-dt", type=float, default=None, help="longest step for held commands, s  [0.1]")
@click.option("--seed", type=click.IntRange(min=0), default=None, help="seed of the stochastic rule  [0]")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="result folder  [default: results/<log name>-<filter>]")
@click.option("--no-figures", is_flag=True, help="skip the PNG figures")
@click.option("--robot", type=int, default=None, help="robot number (1-5) when LOG is an MRCLAM folder")
@click.option("--align", type=click.Choice(ALIGNMENTS), default=None,
              help="alignment of the estimate to the truth before the APE: none, se3, sim3  [none]")
@click.option("--rerun", "rerun_spawn", is_flag=True,
              help="show the run live in the rerun viewer (needs the 'rerun' extra)")
@click.option("--rerun-save", type=click.Path(dir_okay=False, path_type=Path), default=None,
              metavar="FILE.rrd", help="write a rerun recording of the run to FILE.rrd")
@config_options
@click.pass_context
def slam2d(ctx: click.Context, log: Path | None, filter_: str | None, association: str | None,
           mode: str | None, control_noise: str | None, observation_noise: str | None,
           initial_noise: str | None, wheelbase: float | None, max_dt: float | None, seed: int | None,
           out: Path | None, no_figures: bool, robot: int | None, align: str | None,
           rerun_spawn: bool, rerun_save: Path | None, config_file: Path | None, params: tuple[str, ...],
           dump_config: bool) -> None:
    """Run SLAM on the 2D log LOG and write trajectory, map, metrics, figures and config.toml.

    Settings: defaults < --config (TOML, docs/configuration.md; the older flat layout of keys such
    as filter = "ekf" is read too) < --param < the options given.

    \b
    Example:
      sigmaslam slam2d log.txt --filter ukf --out results/log-ukf
    """
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from ..datasets.logs import open_log2d
    from ..gaussian import RULE_NAMES
    from ..pipeline.slam2d import run_slam2d
    from ..pipeline.slam2d_metrics import evaluate_slam2d
    from ..pipeline.slam2d_outputs import write_slam2d_outputs
    from .configs import Slam2DConfig, slam2d_layout

    if filter_ is not None and filter_.lower() not in (*RULE_NAMES, "sif"):
        raise ParameterError(f"unknown filter {filter_.lower()!r}: choose one of {', '.join(RULE_NAMES)}")
    values = {
        "filter_": None if filter_ is None else filter_.lower(), "association": association, "mode": mode,
        "control_noise": _floats(control_noise, "control-noise"),
        "observation_noise": _floats(observation_noise, "observation-noise"),
        "initial_noise": _floats(initial_noise, "initial-noise"),
        "wheelbase": wheelbase, "max_dt": max_dt, "seed": seed, "no_figures": not no_figures,
        "align": align,
    }
    config = resolve(Slam2DConfig, config_file, params, given(ctx, SLAM2D_FLAGS, values),
                     upgrade=slam2d_layout, fmt="toml")
    if dump_config:
        click.echo(dump_text(config, "slam2d"), nl=False)
        return
    if log is None:
        raise click.UsageError("Missing argument 'LOG'.")
    settings = config.settings()
    data = open_log2d(log, robot=robot)
    out = out if out is not None else Path("results") / f"{log.stem}-{settings.filter}"
    columns = (TextColumn("[bold]{task.description}"), BarColumn(),
               TextColumn("{task.completed}/{task.total}"),
               TimeRemainingColumn())
    viewer = contextlib.nullcontext(None)
    if rerun_spawn or rerun_save is not None:
        from ..pipeline.rerun_slam2d import Slam2DRerunLogger

        viewer = Slam2DRerunLogger(data, settings.filter, spawn=rerun_spawn, save=rerun_save)
    with Progress(*columns, transient=True, console=Console(stderr=True)) as bar, viewer as observer:
        task = bar.add_task(f"slam2d {settings.filter}", total=None)
        result = run_slam2d(data, settings, progress=lambda done, total: bar.update(task, completed=done,
                                                                                      total=total),
                            observer=observer)
    metrics = evaluate_slam2d(data, result, config.evaluation.align)
    folder = write_slam2d_outputs(out, data, result, metrics, figures=config.outputs.figures,
                                  config_toml=dump_text(config, "slam2d"), robot=robot)
    n_lm = len(result.landmark_ids)
    click.echo(f"{settings.filter} on {log.name}: {result.times.size} steps, {n_lm} landmarks, "
               f"{result.runtime:.2f} s filter time")
    if metrics is not None:
        nees = metrics["nees"]
        click.echo(f"  ATE {metrics['ate_rmse']:.3f} m · final error {metrics['final_position_error']:.3f} m"
                   f" · max error {metrics['position_error']['max']:.3f} m · NEES {nees['time_average']:.2f}"
                   f" (dof 3, {100 * nees['fraction_inside']:.0f}% of steps inside the 95% band)")
    cons, health = result.consistency, result.covariance_health
    if cons.get("diverged"):
        click.echo(f"  warning: the NIS check flags divergence at {len(cons['diverged_steps'])} time stamps "
                   f"(from t = {cons['diverged_steps'][0]:g} s); see health.json")
    if health.get("repairs"):
        click.echo(f"  {health['repairs']} covariance repairs of {health['checks']} checks")
    click.echo(f"results in {folder}")
