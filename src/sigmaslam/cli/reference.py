"""``sigmaslam reference RUN_DIR``: the batch smoothing reference (GTSAM) of a finished run."""

from __future__ import annotations

from pathlib import Path

import click


def _run_dirs(paths: tuple[Path, ...]) -> list[Path]:
    """The run folders: each given folder, or the per-filter folders of a ``--filters`` comparison."""
    out: list[Path] = []
    for p in paths:
        if (p / "comparison.json").is_file() and not (p / "run.json").is_file():
            out += sorted(d for d in p.iterdir() if d.is_dir() and (d / "run.json").is_file())
        else:
            out.append(p)
    return out


def _fmt(v, fmt: str = "{:.3f}") -> str:
    return "–" if v is None else fmt.format(v)


def summary_table(rows: list[tuple[str, dict]]) -> str:
    """Markdown: per run, filter vs batch reference errors, their ratio, and time per step."""
    head = ["run", "filter", "filter mean / max pos. [m]", "reference mean / max pos. [m]",
            "ratio mean / max", "filter rot. mean [deg]", "reference rot. mean [deg]",
            "true-assoc. reference mean / max pos. [m]", "filter ms/step", "batch ms/step", "iSAM2 ms/step"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, s in rows:
        fe = s.get("filter_errors", {})
        angle = "rotation" if "rotation_error" in fe else "heading"
        block = s.get("filter_association") or s.get("true_association") or {}
        ref = block.get("batch", {})
        ratio = block.get("ratio_filter_to_batch", {})
        ta = s.get("true_association", {}).get("batch", {}) if "filter_association" in s else {}
        fms = s.get("filter_ms_per_scan", s.get("filter_ms_per_step"))

        def pos(e: dict) -> str:
            p = e.get("position_error", {})
            return f"{_fmt(p.get('mean'))} / {_fmt(p.get('max'))}" if p else "–"

        cells = [
            name, str(s.get("filter")), pos(fe), pos(ref),
            f"{_fmt(ratio.get('position_mean'), '{:.2f}')} / {_fmt(ratio.get('position_max'), '{:.2f}')}",
            _fmt(fe.get(f"{angle}_error", {}).get("mean_deg"), "{:.2f}"),
            _fmt(ref.get(f"{angle}_error", {}).get("mean_deg"), "{:.2f}"),
            pos(ta), _fmt(fms, "{:.2f}"), _fmt(ref.get("ms_per_step"), "{:.2f}"),
            _fmt(block.get("isam2", {}).get("ms_per_step"), "{:.2f}"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


@click.command()
@click.argument("run_dirs", nargs=-1, required=True,
                type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--incremental", is_flag=True, help="Also solve incrementally with iSAM2, timing each step.")
@click.option("--true-association", is_flag=True,
              help="Also solve with the ground-truth association (synthetic campus world.json; 2D: log ids).")
@click.option("--dataset", type=click.Path(exists=True, path_type=Path), default=None,
              help="The run's dataset (3D) or log (2D) if it moved since the run.")
@click.option("--robust", type=click.Choice(("huber", "cauchy", "tukey")), default=None,
              help="M-estimator on the measurement factors (GTSAM noiseModel.Robust); written to "
                   "RUN_DIR/reference_KIND/.")
@click.option("--robust-k", type=float, default=None,
              help="Its threshold in σ of the factor's whitened error  "
                   "[huber 1.345, cauchy 2.3849, tukey 4.6851]")
@click.option("--robot", type=int, default=None,
              help="The robot of a 2D run on an MRCLAM folder, if the run did not record it.")
def reference(run_dirs: tuple[Path, ...], incremental: bool, true_association: bool,
              dataset: Path | None, robust: str | None, robust_k: float | None, robot: int | None) -> None:
    """Batch smoothing reference (GTSAM) of finished runs: the same problem as one least-squares solve.

    RUN_DIRS are folders written by `sigmaslam run` (planar 3D), by `sigmaslam run --filters ...`
    (every filter's folder) or by `sigmaslam slam2d`. Writes RUN_DIR/reference/ (trajectory, map,
    reference.json) and adds the reference errors, the ratios filter / reference and the run times to
    RUN_DIR/metrics.json. With --robust the measurement factors get that M-estimator (the noise is
    still the run's) and the results go to RUN_DIR/reference_KIND/ and metrics.json's
    "reference_KIND". Needs the optional extra: pip install 'sigmaslam[gtsam]'.

    \b
    Example:
      sigmaslam reference results/campus-all --incremental
      sigmaslam reference results/mrclam-r1 --robust huber
    """
    from ..errors import ParameterError
    from ..reference import reference_run
    from ..reference.folder import reference_name
    from ..reference.smoother import RobustKernel, gtsam_module

    if robust is None and robust_k is not None:
        raise ParameterError("--robust-k needs --robust huber|cauchy|tukey")
    kernel = None if robust is None else RobustKernel(robust, robust_k)
    gtsam_module()  # fail early, with the extra's name, before any work
    rows = []
    for d in _run_dirs(run_dirs):
        s = reference_run(d, incremental=incremental, true_association=true_association, dataset=dataset,
                          robust=kernel, robot=robot)
        rows.append((d.name, s))
        click.echo(f"{d}: reference written to {d / reference_name(kernel)}")
    click.echo(summary_table(rows))
