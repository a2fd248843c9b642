"""``sigmaslam run DATASET``: planar SLAM on a scan dataset, with a progress bar and a result folder."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from ..choices import ALIGNMENTS, MODES, MOTIONS
from .config_options import config_options, dump_text, given, resolve

if TYPE_CHECKING:
    from ..datasets.range_image import SpinningLidar

FILTER_CHOICES = ["rspkf", "ukf", "ckf", "ekf"]


def _progress_bar(shown: bool = True):
    """A rich progress bar and a ``progress(stage, done, total)`` callback driving it; with
    ``shown`` false (the output is not a terminal) a null context and a callback that does nothing,
    without importing rich."""
    if not shown:
        return contextlib.nullcontext(), lambda stage, done, total: None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn("{task.description:>8}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[rate]}"), TimeRemainingColumn(), transient=False)
    tasks: dict[str, int] = {}
    started: dict[str, float] = {}

    first: dict[str, int] = {}

    def progress(stage: str, done: int, total: int | None) -> None:
        import time

        if stage not in tasks:  # the rate counts from here: the scans done since the first report
            tasks[stage] = bar.add_task(stage, total=total, rate="")
            started[stage], first[stage] = time.perf_counter(), done
        elapsed = time.perf_counter() - started[stage]
        # no rate before a scan has been timed over a measurable interval (the first report
        # comes right after its first scan: done/elapsed was millions of scans per second)
        timed = elapsed >= 0.05 and done > first[stage]
        rate = f"{(done - first[stage]) / elapsed:.1f} scans/s" if timed else ""
        bar.update(tasks[stage], completed=done, rate=rate)

    return bar, progress


#: the loaders that can put unorganized clouds on a spinning-lidar range image
ORGANIZING_FORMATS = ("kitti", "points", "rosbag")


def open_configured_scans(path: Path, data):
    """The scan dataset at ``path`` as a run's ``[data]`` section (``data``, a
    :class:`~sigmaslam.cli.configs.RunDataSettings`) asks for it: its format, ROS topics, range-image
    options (:func:`open_scans`) and, with ``perturb_odometry_seed``, the odometry made by perturbing
    its reference poses (:class:`~sigmaslam.datasets.perturbed.PerturbedOdometry`)."""
    scans = open_scans(path, data.format, data.points_topic, data.odom_topic, data.organize, data.lidar())
    if data.perturb_odometry_seed is not None:
        from ..datasets.perturbed import PerturbedOdometry

        scans = PerturbedOdometry(scans, data.perturb_odometry_seed)
    return scans


def open_scans(path: Path, format: str | None = None, points_topic: str | None = None,
               odom_topic: str | None = None, organize: str = "auto",
               lidar: SpinningLidar | None = None):
    """Open a scan dataset with the registered loader ``format`` (``--format``), or the detected one.

    ``points_topic`` and ``odom_topic`` are for ROS bags (``--points-topic``, ``--odom-topic``);
    ``organize`` and ``lidar`` (a :class:`~sigmaslam.datasets.range_image.SpinningLidar`) are
    ``data.organize`` and the ``data.lidar_*`` keys.
    """
    from ..datasets.range_image import SpinningLidar
    from ..datasets.registry import detect_format, open_dataset
    from ..errors import ParameterError

    name = format or detect_format(path)
    options = {k: v for k, v in (("points_topic", points_topic), ("odom_topic", odom_topic)) if v is not None}
    if options and name != "rosbag":
        names = ", ".join("--" + k.replace("_", "-") for k in options)
        raise ParameterError(f"{names}: {path} is not a ROS bag or MCAP file")
    if (organize != "auto" or lidar is not None) and name not in ORGANIZING_FORMATS:
        raise ParameterError(f"data.organize, data.lidar_*: {path} is a {name} dataset; only "
                             f"{', '.join(ORGANIZING_FORMATS)} clouds are put on a range image")
    if name == "kitti":
        options.update(organize=organize != "none", lidar=lidar)
    elif name in ORGANIZING_FORMATS and (organize == "spinning" or lidar is not None):
        options["lidar"] = lidar if lidar is not None else SpinningLidar()
    return open_dataset(path, format, **options)


#: click parameter -> configuration key (docs/configuration.md); a flag given wins over the config
RUN_FLAGS = {"filter_name": "filter.name", "filters": "filter.names", "mode": "filter.mode",
             "motion": "model.motion", "seed": "filter.seed", "max_scans": "data.max_scans",
             "n_max": "filter.n_max", "no_figures": "outputs.figures", "workers": "execution.workers",
             "dataset_format": "data.format", "align": "evaluation.align",
             "registered_scans": "outputs.registered_scans", "voxel_size": "outputs.voxel_size",
             "odometry": "odometry.source", "points_topic": "data.points_topic",
             "odom_topic": "data.odom_topic"}


def filter_list(text: str) -> list[str]:
    """``--filters``: 'all' or a comma list, checked against the known filters."""
    from ..errors import ParameterError

    names = FILTER_CHOICES if text.strip().lower() == "all" else [
        f.strip().lower() for f in text.split(",") if f.strip()]
    bad = [f for f in names if f not in FILTER_CHOICES]
    if bad:
        raise ParameterError(f"unknown filter(s) {', '.join(bad)}: choose from {', '.join(FILTER_CHOICES)}")
    return list(names)


@click.command()
@click.argument("dataset", type=click.Path(exists=True, path_type=Path), required=False)
@click.option("--filter", "filter_name", type=click.Choice(FILTER_CHOICES, case_sensitive=False),
              default="rspkf", show_default=True, help="Moment-matching rule of the filter.")
@click.option("--filters", "filters", default=None, metavar="LIST",
              help="Several filters on the same planes: 'all' or a comma list (e.g. ukf,rspkf).")
@click.option("--mode", type=click.Choice(MODES), default="partial", show_default=True,
              help="partial: rule on vehicle + observed landmarks (O(n²)); full: on the whole state.")
@click.option("--motion", type=click.Choice(MOTIONS), default="manifold", show_default=True,
              help="Formulation: manifold (pose on SO(3)×R³, planes on S²×R, tangent covariances), se3 "
                   "(exact composition on roll/pitch/yaw, 4-D planes) or euler (the paper's eq 30).")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Result folder (replaced atomically at the end); required unless --dump-config.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the stochastic rule.")
@click.option("--max-scans", type=int, default=None, help="Process only the first N scans.")
@click.option("--format", "dataset_format", default=None, metavar="NAME",
              help="Dataset format, a registered loader: points, uos, depth, kitti (docs/datasets.md); "
                   "default: detected from the folder's content.")
@click.option("--n-max", type=int, default=10, show_default=True, help="RSPKF iterations N_max.")
@click.option("--no-figures", is_flag=True, help="Skip the PNG figures.")
@click.option("--workers", type=click.IntRange(min=0), default=None,
              help="Processes reading and extracting the next scans while the filter runs "
                   "(0: all in one process; default: one per CPU). Same results either way.")
@click.option("--align", type=click.Choice(ALIGNMENTS), default="none", show_default=True,
              help="Alignment of the estimate to the truth before the APE in metrics.json.")
@click.option("--registered-scans", is_flag=True,
              help="Also write registered_scans.ply: the scans moved by the estimated poses, voxel-averaged.")
@click.option("--voxel-size", type=float, default=0.1, show_default=True,
              help="Voxel edge (m) of registered_scans.ply and of the scans logged to rerun.")
@click.option("--rerun", "rerun_spawn", is_flag=True,
              help="Show the run live in the rerun viewer (needs the 'rerun' extra).")
@click.option("--rerun-save", type=click.Path(dir_okay=False, path_type=Path), default=None,
              metavar="FILE.rrd", help="Write a rerun recording of the run to FILE.rrd.")
@click.option("--odometry", "odometry", default="dataset", show_default=True, metavar="SOURCE",
              help="Motion between scans: dataset (its own odometry), constant-velocity, kiss-icp, "
                   "or a TUM/KITTI poses file (interpolated to the scan stamps or matched by index).")
@click.option("--points-topic", default=None, metavar="TOPIC",
              help="ROS bags: the sensor_msgs/PointCloud2 topic (when there are several).")
@click.option("--odom-topic", default=None, metavar="TOPIC",
              help="ROS bags: the nav_msgs/Odometry topic or /tf (when there are several).")
@config_options
@click.pass_context
def run(ctx: click.Context, dataset: Path | None, filter_name: str, filters: str | None, mode: str,
        motion: str, out: Path | None, seed: int, max_scans: int | None, dataset_format: str | None,
        n_max: int, no_figures: bool, workers: int | None, align: str, registered_scans: bool,
        voxel_size: float, rerun_spawn: bool, rerun_save: Path | None, odometry: str,
        points_topic: str | None, odom_topic: str | None, config_file: Path | None,
        params: tuple[str, ...], dump_config: bool) -> None:
    """Planar-landmark SLAM on DATASET (a folder of 3DTK uos scans, or any registered format).

    Writes the estimated trajectory (TUM, KITTI), the plane map (JSON), metrics.json when the
    dataset has ground truth, the association log, the paper's figures 3, 5, 6 and 7 and the
    resolved configuration (config.toml) to OUT. Settings: defaults < --config < --param < flags.
    --filter runs one filter, --filters several on the same planes (not both).

    \b
    Examples:
      sigmaslam synth --world campus --scans 120 --out campus
      sigmaslam run campus --out results/campus-rspkf
      sigmaslam run campus --filters all --out results/campus-all && sigmaslam report results/campus-all
    """
    from click.core import ParameterSource

    from ..pipeline.figure_pool import figure_pool_or_none

    # the figure process starts first: it imports matplotlib and the drawing code on the other CPU
    # while this one imports the pipeline and runs the filter (closed below if the configuration
    # turns figures off)
    pool = None if no_figures or dump_config else figure_pool_or_none()
    if pool is not None:
        ctx.call_on_close(pool.close)

    from ..errors import ParameterError
    from ..pipeline import run_filters, run_planar_slam, write_comparison, write_run
    from ..pipeline.controls import apply_odometry_source
    from ..pipeline.ply import RegisteredScans
    from .configs import RunConfig

    if filters is not None and ctx.get_parameter_source("filter_name") is ParameterSource.COMMANDLINE:
        raise ParameterError(f"--filter {filter_name} and --filters {filters} given together: use --filter "
                             "for one filter or --filters for several")

    values = {"filter_name": filter_name.lower(), "filters": filter_list(filters) if filters else [],
              "mode": mode, "motion": motion, "seed": seed, "max_scans": max_scans, "n_max": n_max,
              "no_figures": not no_figures, "workers": workers, "dataset_format": dataset_format,
              "align": align, "registered_scans": registered_scans, "voxel_size": voxel_size,
              "odometry": odometry, "points_topic": points_topic, "odom_topic": odom_topic}
    config = resolve(RunConfig, config_file, params, given(ctx, RUN_FLAGS, values))
    if dump_config:
        click.echo(dump_text(config, "run"), nl=False)
        return
    if dataset is None:
        raise click.UsageError("Missing argument 'DATASET'.")
    if out is None:
        raise click.UsageError("Missing option '--out'.")
    if pool is not None and not config.outputs.figures:
        pool.close()
        pool = None
    if config.data.perturb_odometry_seed is not None and config.odometry.source != "dataset":
        raise ParameterError("data.perturb_odometry_seed makes the odometry: it cannot be combined with "
                             f"--odometry {config.odometry.source}")
    scans = open_configured_scans(dataset, config.data)
    settings = config.slam_settings()
    max_scans, workers, figures = config.data.max_scans, config.execution.workers, config.outputs.figures
    extractor = config.extractor()
    toml = dump_text(config, "run")
    bar, progress = _progress_bar(sys.stdout.isatty())
    description = str(dataset)
    outputs, align = config.outputs, config.evaluation.align
    registered = RegisteredScans(scans, outputs.voxel_size) if outputs.registered_scans else None
    viewer = contextlib.nullcontext(None)
    if rerun_spawn or rerun_save is not None:
        from ..pipeline.rerun_log import RerunLogger
        from ..pipeline.run import dataset_ground_truth

        viewer = RerunLogger(scans, spawn=rerun_spawn, save=rerun_save, voxel_size=outputs.voxel_size,
                             ground_truth=dataset_ground_truth(scans))
    with bar, viewer as observer:
        scans, prior = apply_odometry_source(scans, config.odometry, max_scans, progress)
        common = dict(settings=settings, extractor=extractor, max_scans=max_scans, progress=progress,
                      description=description, workers=workers, align=align, observer=observer,
                      motion_prior=prior)
        if config.filter.names:
            results = run_filters(scans, list(config.filter.names), **common)
        else:
            result = run_planar_slam(scans, settings.filter, **common)
    if config.filter.names:
        write_comparison(results, out, figures=figures, config_toml=toml, registered=registered, pool=pool)
        click.echo((out / "comparison.md").read_text(encoding="utf-8"))
        for r in results:
            click.echo(constraints_line(r))
            click.echo(consistency_line(r))
    else:
        write_run(result, out, figures=figures, config_toml=toml, registered=registered, pool=pool)
        if result.metrics:
            m = result.metrics
            click.echo(f"{result.filter}: position error mean {m['position_error']['mean']:.3f} m, "
                       f"max {m['position_error']['max']:.3f} m; rotation error mean "
                       f"{m['rotation_error']['mean_deg']:.2f} deg "
                       f"(odometry only: max {m['odometry_position_error']['max']:.3f} m)")
        click.echo(constraints_line(result))
        click.echo(consistency_line(result))
    click.echo(f"results in {out}")


def consistency_line(result) -> str:
    """One console line: NIS against its χ² band, divergence (if any) and covariance repairs."""
    from ..pipeline.constraints import scan_ranges

    c, h = result.consistency, result.covariance_health
    if not c:
        return f"{result.filter}: no consistency record"
    frac = c.get("fraction_outside")
    text = (f"{result.filter}: NIS above its 95% bound in "
            f"{'–' if frac is None else f'{100 * frac:.0f}%'} of the scans with updates")
    if c["diverged"]:
        text += f"; DIVERGING (NIS persistently too large) at scans {scan_ranges(c['diverged_steps'])}"
    return text + f"; {h.get('repairs', 0)} covariance repairs in {h.get('checks', 0)} checks"


def constraints_line(result) -> str:
    """One console line: which scans' planes left a pose direction unobserved (translation or rotation
    rank < 3), with the most common unobserved directions."""
    from collections import Counter

    from ..pipeline.constraints import scan_ranges, underconstrained

    bad = underconstrained(result.constraints)
    if not bad:
        return f"{result.filter}: every scan's planes constrain all six pose directions"
    kinds = Counter(c.describe() for c in result.constraints if c.scan in set(bad) and not c.anchor)
    common = "; ".join(f"{n}× {text}" for text, n in kinds.most_common(3))
    return (f"{result.filter}: {len(bad)} of {len(result.scans)} scans had too few plane constraints "
            f"(scans {scan_ranges(bad)}); unobserved: {common}")
