"""``sigmaslam calibrate SOURCE --out FILE.toml``: estimate the noise of a 2D log (a slam2d config)
or of a scan dataset (a run config).

For a 2D log the estimation is :func:`sigmaslam.eval.calibration.calibrate_with_truth` (residuals
against the truth, robust scales) or :func:`sigmaslam.pipeline.calibrate2d.calibrate_likelihood`
(maximum likelihood of the filter's innovations); for a scan dataset (any folder ``sigmaslam run``
reads) :mod:`sigmaslam.pipeline.calibrate_scans`. This module reads the data, prints and writes the
file. Method and file: docs/calibration.md.
"""

from __future__ import annotations

import dataclasses
import shlex
import sys
from pathlib import Path

import click

from ..errors import ParameterError
from .config_options import given, resolve
from .slam2d import _floats

#: click parameter -> slam2d configuration key of the base configuration
CALIBRATE_FLAGS = {"control_noise": "noise.control", "observation_noise": "noise.observation",
                   "initial_noise": "noise.initial", "max_dt": "model.max_dt"}
#: click parameter -> run configuration key of the base configuration (scan datasets)
SCAN_FLAGS = {"dataset_format": "data.format", "max_scans": "data.max_scans"}
#: the options that only a 2D log takes, and those only a scan dataset takes
LOG_ONLY = ("robot", "window", "control_noise", "observation_noise", "initial_noise", "max_dt",
            "odometry_bias")
SCANS_ONLY = ("dataset_format", "max_scans", "fold_bias", "fit_floors", "estimate")
METHODS = ("auto", "truth", "likelihood")


def is_scan_dataset(source: Path, dataset_format: str | None) -> bool:
    """Whether ``source`` is a scan dataset (a format is named, or a scan loader recognises it)
    rather than a 2D log or an MRCLAM folder."""
    from ..datasets.registry import detect_format
    from ..errors import InputError

    if dataset_format is not None:
        return True
    if not source.exists():
        return False  # the 2D reader says that the file is missing
    try:
        detect_format(source)
    except InputError:
        return False
    return True


def _fmt(x: float | None, digits: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def _summary(name: str, ev: dict | None) -> str:
    if ev is None:
        return f"{name}: not evaluated (no starting noise: pass --control-noise and --observation-noise)"
    text = (f"{name}: log-likelihood {ev['log_likelihood']:.1f} over {ev['updated_stamps']} updated stamps, "
            f"NIS inside its 95% bound at {100 * ev['nis_inside']:.1f}% of them"
            if ev["nis_inside"] is not None else f"{name}: no update")
    if "held_out" in ev:
        text += f"; held-out log-likelihood {ev['held_out']['log_likelihood']:.1f}"
    return text


@click.command()
@click.argument("source", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="the configuration file to write (TOML): slam2d for a log, run for a scan dataset")
@click.option("--robot", type=int, default=None, help="robot number (1-5) when SOURCE is an MRCLAM folder")
@click.option("--method", type=click.Choice(METHODS), default="auto", show_default=True,
              help="truth: residuals against TRUTH/LANDMARK records; likelihood: maximum likelihood of the "
                   "filter's innovations; auto: truth when the log has it")
@click.option("--window", type=float, default=1.0, show_default=True,
              help="truth method: window (s) over which held commands are compared with the truth")
@click.option("--robust", type=click.Choice(("trimmed", "mad")), default="trimmed", show_default=True,
              help="robust scale of the residuals")
@click.option("--filter", "filter_", default="ekf", show_default=True,
              help="filter of the likelihood fit and of the before/after evaluation")
@click.option("--max-evaluations", type=click.IntRange(min=1), default=None,
              help="likelihood method: most filter runs of the fit  [2D log: 40; scans: 30]")
@click.option("--fit-fraction", type=float, default=0.7, show_default=True,
              help="likelihood method: fitted share of the log's time span (the rest is held out)")
@click.option("--control-noise", default=None, help="starting control σ (the likelihood fit's start and "
                                                     "the 'before' evaluation)")
@click.option("--observation-noise", default=None, help="starting range, bearing σ")
@click.option("--initial-noise", default=None, help="initial pose x, y (m), θ (rad) σ")
@click.option("--max-dt", type=float, default=None, help="longest step for held commands, s  [0.1]")
@click.option("--odometry-bias/--no-odometry-bias", default=False, show_default=True,
              help="truth method, ODOM_VW: switch on the turn-rate bias state (model.turn_rate_bias); its "
                   "calibrated prior and random walk are written either way")
@click.option("--format", "dataset_format", default=None, metavar="NAME",
              help="scan datasets: the format, as 'sigmaslam run --format' (default: detected)")
@click.option("--max-scans", type=click.IntRange(min=1), default=None,
              help="scan datasets: use only the first N scans")
@click.option("--fold-bias/--no-fold-bias", default=True, show_default=True,
              help="scan datasets, truth method: write the odometry σ as √(σ² + bias²) (the filter has "
                   "no bias state) or the spread alone")
@click.option("--fit-floors/--no-fit-floors", default=True, show_default=True,
              help="scan datasets, truth method: fit a factor on the measurement floors with the "
                   "inflation, or keep the floors and fit the inflation alone")
@click.option("--estimate", type=click.Choice(("both", "odometry", "measurement")), default="both",
              show_default=True, help="scan datasets, truth method: which part of [noise] to estimate")
@click.option("--no-evaluate", is_flag=True, help="skip the before/after filter runs")
@click.option("--config", "config_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="base slam2d (log) or run (scans) configuration (TOML); the written file is it with "
                   "[noise] calibrated")
@click.option("--param", "params", multiple=True, metavar="SECTION.KEY=VALUE",
              help="set one key of the base configuration (repeatable)")
@click.pass_context
def calibrate(ctx: click.Context, source: Path, out: Path, robot: int | None, method: str, window: float,
              robust: str, filter_: str, max_evaluations: int | None, fit_fraction: float,
              control_noise: str | None, observation_noise: str | None, initial_noise: str | None,
              max_dt: float | None, odometry_bias: bool, dataset_format: str | None, max_scans: int | None,
              fold_bias: bool, fit_floors: bool, estimate: str, no_evaluate: bool, config_file: Path | None,
              params: tuple[str, ...]) -> None:
    """Estimate the noise of SOURCE, a 2D log (a slam2d config) or a scan dataset (a run config).

    2D log: the control and observation noise. With truth in SOURCE (TRUTH poses, LANDMARK
    positions, OBS ids) from residuals against the truth; without, from the maximum likelihood of
    the filter's innovations. Read the result with 'sigmaslam slam2d SOURCE --config FILE.toml'.

    Scan dataset (any folder 'sigmaslam run' reads): the [noise] of planar SLAM. With truth poses
    the odometry σ from the odometry errors, and with true planes (a synthetic world.json) the
    measurement inflation and floors from the planes' residuals; without truth, maximum likelihood
    of the filter's innovations over three scale factors. Read it with 'sigmaslam run SOURCE
    --config FILE.toml'.

    \b
    Examples:
      sigmaslam calibrate log.txt --out noise.toml
      sigmaslam slam2d log.txt --config noise.toml --out results/log
      sigmaslam synth --world urban --scans 120 --seed 10 --out urban10
      sigmaslam calibrate urban10 --out urban.toml
      sigmaslam run urban-other-seed --config urban.toml --out results/urban
    """
    from click.core import ParameterSource

    from .. import config as config_tree
    from ..datasets.logs import open_log2d
    from ..eval.calibration import calibrate_with_truth
    from ..gaussian import RULE_NAMES
    from ..outputs import atomic_write_text
    from ..pipeline.calibrate2d import calibrate_likelihood, evaluate_noise
    from .configs import Slam2DConfig, slam2d_layout

    def given_options(names: tuple[str, ...]) -> list[str]:
        return ["--" + n.replace("_", "-") for n in names
                if ctx.get_parameter_source(n) is ParameterSource.COMMANDLINE]

    if out.is_dir():
        raise ParameterError(f"--out {out}: is a folder; give the configuration file to write")
    if is_scan_dataset(source, dataset_format):
        if bad := given_options(LOG_ONLY):
            raise ParameterError(f"{', '.join(bad)}: options of a 2D log; {source} is a scan dataset")
        _calibrate_scans(ctx, source, out, method, robust, filter_, max_evaluations or 30, fit_fraction,
                         {"dataset_format": dataset_format, "max_scans": max_scans}, fold_bias, fit_floors,
                         estimate, no_evaluate, config_file, params)
        return
    if bad := given_options(SCANS_ONLY):
        raise ParameterError(f"{', '.join(bad)}: options of a scan dataset; {source} is a 2D log")
    max_evaluations = max_evaluations or 40
    name = filter_.lower()
    if name not in (*RULE_NAMES, "sif"):
        raise ParameterError(f"unknown filter {name!r}: choose one of {', '.join(RULE_NAMES)}")
    values = {"control_noise": _floats(control_noise, "control-noise"),
              "observation_noise": _floats(observation_noise, "observation-noise"),
              "initial_noise": _floats(initial_noise, "initial-noise"), "max_dt": max_dt}
    base = resolve(Slam2DConfig, config_file, params, given(ctx, CALIBRATE_FLAGS, values),
                   upgrade=slam2d_layout, fmt="toml")
    log = open_log2d(source, robot=robot)
    has_truth = log.has_truth and bool(log.landmarks) and any(i in log.landmarks for i in log.observation_id
                                                                if i is not None)
    if method == "auto":
        method = "truth" if has_truth else "likelihood"
    settings = dataclasses.replace(base.settings(), filter=name)
    have_start = (settings.control_noise or log.noise.get("control")) is not None and \
                 (settings.observation_noise or log.noise.get("observation")) is not None
    if method == "truth":
        cal = calibrate_with_truth(log, window=window, method=robust)
        split = None
    else:
        if not have_start:
            raise ParameterError(f"{source}: the likelihood method scales starting values: add NOISE records "
                                 "to the log or pass --control-noise and --observation-noise")
        cal = calibrate_likelihood(log, settings, fit_fraction=fit_fraction, max_evaluations=max_evaluations)
        split = cal.details["split_time"]
    bias = cal.details.get("turn_rate_bias")
    if odometry_bias and bias is None:
        raise ParameterError(f"{source}: --odometry-bias needs the truth method on ODOM_VW odometry")
    bias_keys = {} if bias is None else {
        "turn_rate_bias": odometry_bias or base.model.turn_rate_bias, "turn_rate_bias_mean": bias["mean"],
        "turn_rate_bias_sigma": bias["sigma"], "turn_rate_bias_density": bias["density"]}
    calibrated = dataclasses.replace(settings, control_noise=cal.control, observation_noise=cal.observation,
                                     control_unit=cal.control_unit, **bias_keys)
    if not no_evaluate:
        cal.before = evaluate_noise(log, settings, split) if have_start else None
        cal.after = evaluate_noise(log, calibrated, split)

    tree = dataclasses.replace(base, noise=dataclasses.replace(
        base.noise, control=cal.control, observation=cal.observation, control_unit=cal.control_unit),
        model=dataclasses.replace(base.model, **bias_keys))
    args = sys.argv[1:] or ["calibrate"]
    command = " ".join(shlex.quote(a) for a in ["sigmaslam", *args])
    header = [f"slam2d configuration written by: {command}",
              f"source: {log.source}" + (f" (robot {robot})" if robot is not None else ""),
              f"method: {method} (docs/calibration.md); only [noise] control and observation"
              + (" and [model] turn_rate_bias_mean, _sigma, _density" if bias_keys else "")
              + " were estimated,",
              "the other keys are the base configuration's"]
    header += cal.explanation
    if not no_evaluate:
        header += [_summary(f"before ({name})", cal.before), _summary(f"after ({name})", cal.after)]
    header.append("read it with: sigmaslam slam2d SOURCE --config THIS_FILE")
    text = config_tree.dump(tree, header="\n".join(header))
    atomic_write_text(out, text)

    click.echo(f"calibrate ({method}) on {Path(log.source).name}" + (f" robot {robot}" if robot else ""))
    for line in cal.explanation:
        click.echo(f"  {line}")
    if method == "truth" and cal.details.get("whiteness_density_by_window"):
        rows = ", ".join(f"T={w} s: " + "/".join(f"{v:.3g}" for v in vals)
                         for w, vals in cal.details["whiteness_density_by_window"].items())
        click.echo(f"  control density by window (white noise: constant): {rows}")
    if method == "likelihood":
        d = cal.details
        click.echo(f"  {d['evaluations']} filter runs ({d['filter']}) on the first "
                   f"{100 * d['fit_fraction']:.0f}% of the log; "
                   + ("converged" if d["converged"] else f"stopped: {d['optimizer_message']}"))
    if not no_evaluate:
        click.echo(f"  {_summary('before', cal.before)}")
        click.echo(f"  {_summary('after', cal.after)}")
    click.echo(f"config in {out}")


def _scan_summary(name: str, ev: dict | None) -> str:
    if ev is None:
        return f"{name}: not evaluated"
    nis = ev["nis_inside"]
    text = (f"{name}: log-likelihood {ev['log_likelihood']:.1f} over {ev['updated_scans']} updated scans, "
            f"NIS inside its 95% bound at {'n/a' if nis is None else f'{100 * nis:.1f}%'} of them")
    if "nees" in ev:
        n = ev["nees"]
        text += (f"; vehicle NEES time average {n['time_average']:.2f} (χ²₆: 6), inside its 95% band at "
                 f"{100 * n['fraction_inside']:.1f}% of {n['n_scans']} scans; position error mean "
                 f"{ev['position_error']['mean']:.3f} m, max {ev['position_error']['max']:.3f} m")
    if ev.get("diverged"):
        text += "; DIVERGING"
    if "held_out" in ev:
        text += f"; held-out log-likelihood {ev['held_out']['log_likelihood']:.1f}"
    return text


def _calibrate_scans(ctx: click.Context, source: Path, out: Path, method: str, robust: str, filter_: str,
                     max_evaluations: int, fit_fraction: float, values: dict, fold_bias: bool,
                     fit_floors: bool, estimate: str, no_evaluate: bool, config_file: Path | None,
                     params: tuple[str, ...]) -> None:
    """``sigmaslam calibrate`` of a scan dataset: read, extract once, calibrate, evaluate, write."""
    import json

    from click.core import ParameterSource

    from .. import config as config_tree
    from ..errors import InputError
    from ..outputs import atomic_write_text
    from ..pipeline.calibrate_scans import (
        calibrate_scans_likelihood,
        calibrate_scans_with_truth,
        evaluate_scan_noise,
    )
    from ..pipeline.planar import FILTERS
    from ..pipeline.run import dataset_ground_truth, extract_all
    from .configs import RunConfig
    from .run import open_configured_scans

    name = filter_.lower()
    if name not in FILTERS:
        raise ParameterError(f"unknown filter {name!r}: choose one of {', '.join(FILTERS)}")
    if not out.parent.is_dir():  # before the extraction and the filter runs, not after
        raise InputError(out, f"the folder {out.parent} does not exist")
    base = resolve(RunConfig, config_file, params, given(ctx, SCAN_FLAGS, values))
    if base.odometry.source != "dataset":
        raise ParameterError(f"odometry.source = {base.odometry.source}: the calibration is of the "
                             "dataset's own odometry (odometry.source = dataset)")
    scans = open_configured_scans(source, base.data)
    truth = dataset_ground_truth(scans)
    if method == "auto":
        method = "truth" if truth is not None else "likelihood"
    if method == "likelihood" and ctx.get_parameter_source("estimate") is ParameterSource.COMMANDLINE:
        raise ParameterError("--estimate: the likelihood method fits all three scale factors")
    if method == "truth" and truth is None:
        raise InputError(source, "no ground-truth poses: the truth method needs them "
                                 "(use --method likelihood)")
    sequence = extract_all(scans, base.extractor(), base.data.max_scans, workers=0)
    settings = dataclasses.replace(base.slam_settings(), filter=name)
    world_file = source / "world.json" if source.is_dir() else None
    world = None
    if method == "truth" and world_file is not None and world_file.is_file():
        try:
            world = json.loads(world_file.read_text(encoding="utf-8"))
        except ValueError as exc:
            raise InputError(world_file, f"not JSON ({exc})") from None
    split = None
    if method == "truth":
        planes = None
        if world is not None and estimate != "odometry":
            from ..reference.truth import plane_residuals

            planes = plane_residuals([(item.index, item.planes) for item in sequence], truth, world,
                                     base.noise, base.association.min_points)
        cal = calibrate_scans_with_truth(sequence, truth, base.noise, planes, robust, fold_bias, fit_floors,
                                         estimate)
    else:
        cal = calibrate_scans_likelihood(sequence, settings, fit_fraction, max_evaluations)
        split = cal.details["split_scan"]
    if not no_evaluate:
        cal.before = evaluate_scan_noise(sequence, settings, truth, split)
        after = dataclasses.replace(settings, noise=cal.noise)
        cal.after = evaluate_scan_noise(sequence, after, truth, split)

    tree = dataclasses.replace(base, noise=cal.noise)
    args = sys.argv[1:] or ["calibrate"]
    command = " ".join(shlex.quote(a) for a in ["sigmaslam", *args])
    header = [f"run configuration written by: {command}",
              f"source: {source} ({len(sequence)} scans)",
              f"method: {method} (docs/calibration.md, 'Scan datasets'); only [noise] "
              + ", ".join(cal.estimated) + " were estimated,", "the other keys are the base configuration's"]
    header += cal.explanation
    if not no_evaluate:
        header += [_scan_summary(f"before ({name})", cal.before), _scan_summary(f"after ({name})", cal.after)]
    header.append("read it with: sigmaslam run DATASET --config THIS_FILE")
    atomic_write_text(out, config_tree.dump(tree, header="\n".join(header)))

    click.echo(f"calibrate ({method}) on {source} ({len(sequence)} scans)")
    for line in cal.explanation:
        click.echo(f"  {line}")
    if method == "likelihood":
        d = cal.details
        click.echo(f"  {d['evaluations']} filter runs ({d['filter']}) on the first {d['split_scan']} scans; "
                   + ("converged" if d["converged"] else f"stopped: {d['optimizer_message']}"))
    if not no_evaluate:
        click.echo(f"  {_scan_summary('before', cal.before)}")
        click.echo(f"  {_scan_summary('after', cal.after)}")
    click.echo(f"config in {out}")
