"""``sigmaslam demo``: the synthetic campus, all four filters, one self-contained ``report.html``.

What ``make demo`` runs. The campus (scans, odometry ``.pose`` files, ground truth) is generated
once and cached; the plane extraction is shared by the filters; the result folder holds the
comparison run folders (``runs/``) and ``report.html``.
"""

from __future__ import annotations

import inspect
import time
from pathlib import Path

import click

from ..choices import RULE_NAMES

FILTERS = RULE_NAMES


def ensure_campus(scans: int | None, seed: int, cache: Path | None) -> Path:
    """The cached synthetic campus folder (generated on first use) via the datasets' campus builder.

    Passes only the options the builder accepts (scan count, seed, cache folder).
    """
    from ..datasets import campus

    builder = campus.ensure_default_campus
    accepted = inspect.signature(builder).parameters
    kwargs: dict = {}
    for names, value in ((("n_scans", "scans"), scans), (("seed",), seed),
                         (("cache_dir", "cache", "root"), cache)):
        if value is None:
            continue
        for name in names:
            if name in accepted:
                kwargs[name] = value
                break
    return Path(builder(**kwargs))


def _batch_reference(runs: Path, names: list[str], dataset: Path) -> list[str]:
    """Solve each filter's problem with the GTSAM batch reference (issue 6) when GTSAM is installed;
    return notes for the report (what was done, or how to get it)."""
    from ..errors import MissingExtraError

    try:
        from ..reference.folder import planar_reference

        for name in names:
            click.echo(f"reference: batch smoothing of the {name.upper()} run (GTSAM) ...")
            planar_reference(runs / name, incremental=True, true_association=True, dataset=dataset)
    except MissingExtraError as exc:
        return [f"The batch smoothing reference was skipped: {exc}."]
    return []


@click.command()
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("results/demo"),
              show_default=True, help="Result folder: report.html and the run folders (runs/).")
@click.option("--scans", type=click.IntRange(min=2), default=None,
              help="Number of campus scans to use  [default: the whole campus, 468]")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the stochastic rule (the campus itself is the cached default one).")
@click.option("--filters", default="all", show_default=True, help="'all' or a list like ukf,rspkf.")
@click.option("--cache", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Where the generated campus is cached  [default: the datasets' cache folder]")
def demo(out: Path, scans: int | None, seed: int, filters: str, cache: Path | None) -> None:
    """Run all four filters on the synthetic campus and write one self-contained report.html.

    \b
    Example:
      sigmaslam demo --scans 60 --out results/demo
    """
    from ..errors import ParameterError
    from ..outputs import atomic_output_dir
    from ..pipeline import SlamSettings, run_filters, write_comparison
    from ..pipeline.figure_pool import figure_pool_or_none
    from ..report.html import write_report
    from ..report.planar import planar_report
    from .run import _progress_bar, open_scans

    names = list(FILTERS) if filters.strip().lower() == "all" else [
        f.strip().lower() for f in filters.split(",") if f.strip()]
    bad = [f for f in names if f not in FILTERS]
    if bad or not names:
        raise ParameterError(f"unknown filter(s) {', '.join(bad) or '(none)'}: "
                             f"choose from {', '.join(FILTERS)}")
    if scans is not None and scans < 2:
        raise ParameterError("--scans must be at least 2")
    t0 = time.perf_counter()
    click.echo("campus: preparing the synthetic dataset (generated once, then cached) ...")
    root = ensure_campus(scans, 0, cache)
    click.echo(f"campus: {root} ({time.perf_counter() - t0:.1f} s)")
    dataset = open_scans(root)
    settings = SlamSettings(seed=seed)
    pool = figure_pool_or_none()  # imports matplotlib while the filters run; draws the figures
    if pool is not None:
        click.get_current_context().call_on_close(pool.close)
    bar, progress = _progress_bar()
    t1 = time.perf_counter()
    with bar:
        results = run_filters(dataset, names, settings=settings, max_scans=scans, progress=progress,
                              description=f"synthetic campus ({root.name})")
    t_run = time.perf_counter() - t1
    with atomic_output_dir(out) as tmp:
        write_comparison(results, tmp / "runs", pool=pool)
        notes = _batch_reference(tmp / "runs", names, root)
        report = planar_report(
            tmp / "runs",
            title="sigmaslam demo: planar SLAM on the synthetic campus with EKF, UKF, CKF and RSPKF",
            extra_settings={"seed": seed, "campus": str(root),
                            "wall time (extraction + 4 filters) [s]": round(t_run, 1)},
            notes=notes,
        )
        write_report(tmp / "report.html", report)
    report_path = (out / "report.html").absolute()
    for row in report.rows:
        click.echo(f"  {row.name:>14}: max position error {row.max_position:.3f} m, "
                   f"mean {row.mean_position:.3f} m")
    click.echo(f"report: {report_path}")
    click.echo(f"open it with:  xdg-open {report_path}   (works offline)")
