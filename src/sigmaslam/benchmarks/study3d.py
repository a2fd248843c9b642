"""``sigmaslam study3d``: the paper's 3D claim (RSPKF more accurate than UKF and CKF, §4.2, Figs 6-7)
as a paired, multi-seed study over regimes (issue 15).

Every world × seed is synthesized and its planes extracted once
(:func:`~.world_runs.synthesize_and_extract`). Each :class:`Regime` of the grid is a transformation
of those inputs (the odometry, the planes) or of the filter's settings (Q, motion formulation, the
RSPKF's iterations), never a new extraction, so for one seed every filter and every regime sees the
same scans, the same extracted planes and, within a regime, the same odometry (common random
numbers); the RSPKF's own draws come from its seeded generator (``SlamSettings.seed``). A regime
that changes only the RSPKF's settings (``nmax1``, ``nmax50``, ``adaptive``) reuses the other
filters' runs of ``base``, which are the same runs.

The transformations (:func:`apply_regime`):

* ``odometry_scale`` c: the odometry errors of the data are scaled by c: with U_k the true and Ũ_k
  the measured increment, the error E_k = U_k⁻¹ Ũ_k (translation τ_k, rotation vector ω_k) becomes
  (c τ_k, c ω_k) (:func:`scale_odometry_errors`), and the filter's Q is scaled by c² (its
  ``odometry_sigma`` by c), so the filter stays as well tuned as at c = 1;
* ``heavy``: the odometry is drawn again from the truth with :data:`HEAVY_ODOMETRY`, a biased,
  heavier-tailed, slip-prone version of the worlds' error model (paper Fig 3), with Q left as it is
  (Gaussian, the default σ);
* ``outage`` K: no planes in K scans from scan ⌊N/3⌋ on (:func:`outage_scans`), dead reckoning;
* ``keep_fraction`` f: each extracted plane of each scan is kept with probability f (a seeded draw
  per world × seed, the same for every filter);
* ``motion``, ``n_max``, ``n_min``, ``eps``: the settings of :class:`~sigmaslam.pipeline.SlamSettings`.

Per regime, pooled over every world × seed (the pairs), :func:`summarize` gives the paired
differences RSPKF − each other filter of the time-averaged and the maximum position error and of the
time-averaged and maximum rotation error, with their Student-t 95 % intervals
(:func:`~sigmaslam.eval.metrics.paired_difference`), the verdict of the 2D study's wording
(:func:`sigmaslam.sim.summary.verdict`, on the time-averaged position error and on the maximum),
and per filter the NEES (time average, fraction of scans in the one-run band) and the covariance
repairs. ``OUT/results.json`` and ``OUT/table.md`` are rewritten atomically after every world ×
seed; finished runs are read back, not run again (resume, :func:`~.world_runs.reusable`).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..choices import RULE_NAMES
from ..datasets.odometry_errors import OdometryErrorModel
from ..datasets.worlds import WORLDS
from ..errors import ParameterError
from ..eval.metrics import paired_difference
from ..geometry import integrate_increments, make_pose, odometry_increments, so3_exp
from ..jobs import run_jobs
from ..outputs import atomic_write_text, json_safe
from ..pipeline import SlamSettings
from ..pipeline.scans import ScanPlanes
from ..sim.summary import verdict
from . import world_runs
from .machine import describe_machine
from .world_runs import (
    CONFIDENCE,
    WorldSeedGrid,
    check_names,
    earlier_sessions,
    fmt,
    nees_band,
    nees_numbers,
    now,
    read_run,
    reusable,
    run_and_write,
    stats,
    synthesize_and_extract,
    table,
)

#: the study's name in ``results.json`` (how a resumable ``--out`` folder and the report recognise it)
NAME = "study3d"
REFERENCE = "rspkf"

#: the heavier odometry error of the ``heavy`` regime: twice the scale bias, three times the yaw bias
#: and its drift, Student-t with 2 degrees of freedom (infinite variance), twice the noise scales and
#: a slip every 10 scans, three times as large
HEAVY_ODOMETRY = OdometryErrorModel(
    scale_bias=0.05, yaw_bias=float(np.deg2rad(0.27)), yaw_bias_walk=float(np.deg2rad(0.006)),
    translation_noise=0.016, rotation_noise=float(np.deg2rad(0.16)), attitude_noise=float(np.deg2rad(0.04)),
    dof=2.0, slip_rate=0.1, slip_translation=0.18, slip_yaw=float(np.deg2rad(3.0)))
#: the draws of the study's own transformations (sparse maps, heavy odometry), per world × seed
_SPARSE_STREAM, _HEAVY_STREAM = 0x5FA3, 0x4EA7


@dataclass(frozen=True)
class Regime:
    """One cell of the regime grid: a transformation of the inputs and settings (module docstring)."""

    name: str
    description: str
    odometry_scale: float = 1.0
    heavy: bool = False
    outage: int = 0
    keep_fraction: float = 1.0
    motion: str = "manifold"
    n_max: int = 10
    n_min: int | None = None
    eps: float | None = None

    @property
    def changes_inputs(self) -> bool:
        """Whether the regime changes the odometry or the planes the filters see."""
        return self.odometry_scale != 1.0 or self.heavy or self.outage > 0 or self.keep_fraction < 1.0

    @property
    def rspkf_only(self) -> bool:
        """Whether only the RSPKF's settings differ from ``base`` (the other filters' runs are base's)."""
        return (not self.changes_inputs and self.motion == "manifold"
                and (self.n_max, self.n_min, self.eps) != (10, None, None))

    def settings(self, filter_name: str, base: SlamSettings | None = None) -> SlamSettings:
        """The settings of ``filter_name`` in this regime: ``base`` (None: the defaults of
        ``sigmaslam run``) with the motion, the RSPKF's iterations and Q's σ × :attr:`odometry_scale`."""
        base = SlamSettings() if base is None else base
        noise = replace(base.noise, odometry_sigma=tuple(float(s * self.odometry_scale)
                                                         for s in base.noise.odometry_sigma))
        out = replace(base, filter=filter_name, motion=self.motion, noise=noise)
        if filter_name == REFERENCE:
            out = replace(out, n_max=self.n_max, n_min=self.n_min, eps=self.eps)
        return out


#: the regime grid, in the order of the tables and figures
REGIMES: dict[str, Regime] = {r.name: r for r in (
    Regime("base", "the defaults: odometry errors × 1, manifold motion, RSPKF N_max = 10"),
    Regime("odo3", "odometry errors × 3 in the data, Q × 9", odometry_scale=3.0),
    Regime("odo10", "odometry errors × 10 in the data, Q × 100", odometry_scale=10.0),
    Regime("heavy", "biased heavy-tailed odometry (Student-t 2 dof, slips every 10 scans), Q left Gaussian",
           heavy=True),
    Regime("outage10", "no planes for 10 scans (from scan N/3)", outage=10),
    Regime("outage30", "no planes for 30 scans (from scan N/3)", outage=30),
    Regime("sparse50", "half of the extracted planes of every scan dropped", keep_fraction=0.5),
    Regime("sparse25", "three quarters of the extracted planes of every scan dropped", keep_fraction=0.25),
    Regime("euler", "the paper's Euler-angle motion (eq 30), 4-D planes", motion="euler"),
    Regime("nmax1", "RSPKF with N_max = 1 iteration", n_max=1),
    Regime("nmax50", "RSPKF with N_max = 50 iterations", n_max=50),
    Regime("adaptive", "RSPKF with the adaptive stop (n_min = 5, ε = 5e-3, N_max = 50)", n_max=50, n_min=5,
           eps=5e-3),
)}
DEFAULT_FILTERS = ("ekf", "ukf", "ckf", "rspkf")
DEFAULT_SEEDS = tuple(range(20))
#: ``--quick``: a smoke study (when the options are not given)
QUICK = {"worlds": ("hall",), "seeds": (0, 1, 2), "scans": 30, "regimes": ("base", "odo3", "outage10")}
#: the paired metrics: key of a row, label, unit
METRICS = (("position_error_mean", "time-averaged position error", "m"),
           ("position_error_max", "max position error", "m"),
           ("rotation_error_mean_deg", "time-averaged rotation error", "deg"),
           ("rotation_error_max_deg", "max rotation error", "deg"))


@dataclass(frozen=True)
class StudyGrid(WorldSeedGrid):
    """The runs of the study: every world × seed × regime × filter (``n_scans`` None: whole routes)."""

    worlds: tuple[str, ...] = tuple(WORLDS)
    seeds: tuple[int, ...] = DEFAULT_SEEDS
    filters: tuple[str, ...] = DEFAULT_FILTERS
    regimes: tuple[str, ...] = tuple(REGIMES)
    n_scans: int | None = None
    settings: SlamSettings = field(default_factory=SlamSettings)
    """The settings every regime starts from (``sigmaslam study3d --config / --param``); each regime
    then sets the filter, the motion, the RSPKF's iterations and scales Q (:meth:`Regime.settings`)."""

    def __post_init__(self) -> None:
        self.check_worlds_seeds_scans()
        check_names("--filters", self.filters, RULE_NAMES)
        check_names("--regimes", self.regimes, tuple(REGIMES))
        if REFERENCE not in self.filters or len(self.filters) < 2:
            raise ParameterError(f"--filters: the study compares rspkf with other filters; got "
                                 f"{','.join(self.filters)}")

    def n_runs(self) -> int:
        """How many distinct filter runs the grid makes (runs shared with ``base`` counted once)."""
        per_pair = 0
        for name in self.regimes:
            per_pair += 1 if REGIMES[name].rspkf_only else len(self.filters)
        if any(REGIMES[r].rspkf_only for r in self.regimes) and "base" not in self.regimes:
            per_pair += len(self.filters) - 1
        return per_pair * len(self.worlds) * len(self.seeds)


# --------------------------------------------------------------------------- the transformations


def scale_odometry_errors(odometry: np.ndarray, truth: np.ndarray, factor: float) -> np.ndarray:
    """Odometry poses ``(N, 4, 4)`` whose per-step errors are ``factor`` times those of ``odometry``.

    With U_k = T_{k−1}⁻¹ T_k the true and Ũ_k the measured increment, the error E_k = U_k⁻¹ Ũ_k has
    translation τ_k and rotation vector ω_k; the new increment is U_k · (exp(c ω_k), c τ_k), dead
    reckoned from the first odometry pose. ``factor`` 1 gives the same poses (to round-off)."""
    U = odometry_increments(truth)
    E = np.linalg.inv(U) @ odometry_increments(odometry)
    omega = Rotation.from_matrix(E[:, :3, :3]).as_rotvec()
    scaled = make_pose(so3_exp(factor * omega), factor * E[:, :3, 3])
    return integrate_increments(odometry[0], U @ scaled)


def heavy_odometry(odometry: np.ndarray, truth: np.ndarray, seed: int) -> np.ndarray:
    """Odometry poses drawn again from the truth with :data:`HEAVY_ODOMETRY` (seeded by ``seed``),
    dead reckoned from the first odometry pose."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, _HEAVY_STREAM]))
    return integrate_increments(odometry[0], HEAVY_ODOMETRY.corrupt(odometry_increments(truth), rng))


def outage_scans(n_scans: int, k: int) -> range:
    """The scans without planes in an outage of ``k`` scans: ``k`` scans from ⌊N/3⌋ on (scan 0,
    the anchor, keeps its planes), cut at the last scan."""
    start = max(1, n_scans // 3)
    return range(start, min(n_scans, start + k))


def apply_regime(regime: Regime, sequence: Sequence[ScanPlanes], truth: np.ndarray,
                 seed: int) -> list[ScanPlanes]:
    """The scans the filters see in ``regime``: ``sequence`` with its odometry poses and planes
    transformed (module docstring); the given objects are not changed."""
    seq = list(sequence)
    n = len(seq)
    if regime.odometry_scale != 1.0 or regime.heavy:
        odo = np.array([s.odometry_pose for s in seq])
        odo = (heavy_odometry(odo, truth[:n], seed) if regime.heavy
               else scale_odometry_errors(odo, truth[:n], regime.odometry_scale))
        seq = [replace(s, odometry_pose=T) for s, T in zip(seq, odo)]
    if regime.keep_fraction < 1.0:
        rng = np.random.default_rng(np.random.SeedSequence([seed, _SPARSE_STREAM]))
        keep = [rng.random(len(s.planes)) < regime.keep_fraction for s in seq]
        seq = [replace(s, planes=[p for p, k in zip(s.planes, m) if k]) for s, m in zip(seq, keep)]
    if regime.outage > 0:
        dark = set(outage_scans(n, regime.outage))
        seq = [replace(s, planes=[]) if i in dark else s for i, s in enumerate(seq)]
    return seq


# --------------------------------------------------------------------------- runs


def source_regime(regime: str, filter_name: str) -> str:
    """The regime whose run of ``filter_name`` this regime uses: ``base`` for the other filters of an
    RSPKF-only regime, else itself."""
    return "base" if REGIMES[regime].rspkf_only and filter_name != REFERENCE else regime


def run_folder(out: Path, world: str, seed: int, n_scans: int, regime: str, filter_name: str) -> Path:
    """``OUT/runs/WORLD-seedS-Nscans/REGIME/FILTER``: where one run's result folder goes."""
    pair = f"{world}-seed{seed}-{n_scans}scans"
    return out / "runs" / pair / source_regime(regime, filter_name) / filter_name


def run_row(folder: Path, regime: str, band: tuple[float, float]) -> dict:
    """The numbers of one finished run folder (``metrics.json``, ``run.json``, ``bench.json``)."""
    metrics, info, bench = read_run(folder)
    nees = nees_numbers(metrics["nees"]["per_scan"], band)
    health = info.get("covariance_health") or {}
    return {"world": bench["world"], "seed": bench["seed"], "regime": regime, "filter": bench["filter"],
            "n_scans": int(metrics["n_scans"]),
            "position_error_mean": metrics["position_error"]["mean"],
            "position_error_max": metrics["position_error"]["max"],
            "rotation_error_mean_deg": metrics["rotation_error"]["mean_deg"],
            "rotation_error_max_deg": metrics["rotation_error"]["max_deg"],
            "nees_time_average": nees["time_average"], "nees_fraction_inside": nees["fraction_inside"],
            "covariance_repairs": health.get("repairs"),
            "filter_cpu_seconds": bench["filter_cpu_seconds"],
            "extract_cpu_seconds": bench["extract_cpu_seconds"]}


def run_world(out: Path, world: str, seed: int, n_scans: int, filters: Sequence[str],
              regimes: Sequence[str], base: SlamSettings | None = None) -> list[dict]:
    """All runs of one world × seed: synthesize and extract once (only when a run is missing), then
    for every regime transform the inputs and run each filter with the regime's settings from
    ``base`` (None: the defaults); the rows of every run, read back."""
    cells = [(r, f) for r in regimes for f in filters]
    todo = {}
    for r, f in cells:
        source = source_regime(r, f)
        settings = REGIMES[source].settings(f, base)
        if (source, f) not in todo and not reusable(run_folder(out, world, seed, n_scans, source, f),
                                                    settings):
            todo[(source, f)] = settings
    if todo:
        sequence, truth, extract_cpu = synthesize_and_extract(world, seed, n_scans, NAME)
        inputs: dict[str, list[ScanPlanes]] = {}
        for (r, f), settings in todo.items():
            if r not in inputs:
                inputs[r] = apply_regime(REGIMES[r], sequence, truth, seed)
            bench = {"benchmark": NAME, "world": world, "seed": seed, "n_scans": n_scans, "regime": r,
                     "filter": f, "extract_cpu_seconds": extract_cpu}
            run_and_write(run_folder(out, world, seed, n_scans, r, f), inputs[r], truth, settings,
                          f"{world} seed {seed} ({r})", bench)
    band = nees_band()
    rows = []
    for r, f in cells:
        folder = run_folder(out, world, seed, n_scans, r, f)
        rows.append({**run_row(folder, r, band), "folder": folder.relative_to(out).as_posix()})
    return rows


# --------------------------------------------------------------------------- statistics


def summarize(rows: Sequence[dict], grid: StudyGrid, confidence: float = CONFIDENCE) -> list[dict]:
    """Per regime, pooled over the world × seed pairs both filters ran: the paired differences RSPKF −
    each other filter of every metric of :data:`METRICS`, the verdicts (2D study's wording) on the
    time-averaged and on the max position error, and per filter the mean, min and max of the errors,
    the NEES and the repairs over the runs."""
    index = {(r["regime"], r["filter"], r["world"], r["seed"]): r for r in rows}
    others = [f for f in grid.filters if f != REFERENCE]
    out = []
    for regime in grid.regimes:
        pairs = [(w, s) for w in grid.worlds for s in grid.seeds]
        entry: dict = {"regime": regime, "description": REGIMES[regime].description, "paired": {},
                       "filters": {}}
        for key, label, unit in METRICS:
            diffs = []
            for b in others:
                common = [p for p in pairs if (regime, REFERENCE, *p) in index and (regime, b, *p) in index]
                d = paired_difference([index[(regime, REFERENCE, *p)][key] for p in common],
                                      [index[(regime, b, *p)][key] for p in common], confidence,
                                      (REFERENCE, b))
                mean_b = float(np.mean([index[(regime, b, *p)][key] for p in common])) if common else np.nan
                diffs.append({"metric": f"{label} ({unit})", **d.to_dict(), "sentence": d.sentence(unit),
                              "relative": d.mean / mean_b if mean_b else float("nan")})
            entry["paired"][key] = diffs
        entry["verdict"] = verdict(entry["paired"]["position_error_mean"], REFERENCE)
        entry["verdict_max"] = verdict(entry["paired"]["position_error_max"], REFERENCE)
        entry["rspkf_better"] = _beats(entry["paired"]["position_error_mean"]) or _beats(
            entry["paired"]["position_error_max"])
        for f in grid.filters:
            runs = [index[(regime, f, *p)] for p in pairs if (regime, f, *p) in index]
            entry["filters"][f] = {"runs": len(runs), **{k: stats(r[k] for r in runs) for k in (
                "position_error_mean", "position_error_max", "rotation_error_mean_deg",
                "rotation_error_max_deg",
                "nees_time_average", "nees_fraction_inside", "covariance_repairs")}}
        out.append(entry)
    return out


def summarize_by_world(rows: Sequence[dict], grid: StudyGrid,
                       confidence: float = CONFIDENCE) -> dict[str, list[dict]]:
    """:func:`summarize` of each world alone (its seeds paired), so that an effect of one world is
    not hidden by the pooling over worlds; empty for a one-world grid."""
    if len(grid.worlds) < 2:
        return {}
    return {w: summarize(rows, replace(grid, worlds=(w,)), confidence) for w in grid.worlds}


def _beats(paired: Sequence[dict]) -> bool:
    """Whether RSPKF − UKF and RSPKF − CKF are both present with intervals entirely below 0."""
    hi = {p["name_b"]: p["ci"][1] for p in paired}
    return all(b in hi and hi[b] is not None and np.isfinite(hi[b]) and hi[b] < 0 for b in ("ukf", "ckf"))


def _size(s: dict) -> str:
    p = next((p for p in s["paired"]["position_error_mean"] if p["name_b"] == "ukf"), None)
    if p is None:
        return s["regime"]
    return f"{s['regime']} (RSPKF − UKF {p['mean']:+.3g} m, {100 * p['relative']:+.2g} % of UKF's error)"


def finding(summary: Sequence[dict], by_world: dict[str, list[dict]] | None = None) -> str:
    """The regimes, if any, in which RSPKF is significantly more accurate than UKF and CKF, with the
    size of the difference (d̄ of the time-averaged position error, and relative to UKF's mean); with
    ``by_world`` (:func:`summarize_by_world`), also the world × regime cells where it is."""
    wins = [s for s in summary if s["rspkf_better"]]
    if not wins:
        text = ("In no regime of this study is RSPKF significantly more accurate than both UKF and CKF "
                "(time-averaged or max position error, 95 % paired intervals): the paper's claim is not "
                "supported here.")
    else:
        text = ("RSPKF is significantly more accurate than both UKF and CKF (95 % paired intervals below 0) "
                f"in: {'; '.join(_size(s) for s in wins)}; in every other regime of the grid the claim is "
                "not supported.")
    cells = [f"{w}: {_size(s)}" for w, entries in (by_world or {}).items()
             for s in entries if s["rspkf_better"]]
    if by_world:
        text += (" World by world, it is in: " + "; ".join(cells) + "." if cells else
                 " World by world, in no world × regime cell.")
    return text


# --------------------------------------------------------------------------- tables


def _ci(p: dict, spec: str = "+.3g") -> str:
    lo, hi = p["ci"]
    if lo is None or not np.isfinite(lo):
        return f"{fmt(p['mean'], spec)} (no interval)"
    return f"{fmt(p['mean'], spec)} [{lo:{spec}} … {hi:{spec}}]"


def world_table(by_world: dict[str, list[dict]]) -> str:
    """Per world × regime: RSPKF − UKF (time-averaged and max position error, with intervals), and
    whether RSPKF beats both UKF and CKF there."""
    body = []
    for w, entries in by_world.items():
        for s in entries:
            cell = {k: next((p for p in s["paired"][k] if p["name_b"] == "ukf"), None)
                    for k in ("position_error_mean", "position_error_max")}
            if cell["position_error_mean"] is None or not cell["position_error_mean"]["n"]:
                continue
            mean, top = cell["position_error_mean"], cell["position_error_max"]
            body.append([w, s["regime"], str(mean["n"]), _ci(mean), _ci(top),
                         "yes" if s["rspkf_better"] else "no"])
    return table(["world", "regime", "pairs", "Δ time-avg pos. RSPKF − UKF [m]",
                  "Δ max pos. RSPKF − UKF [m]", "RSPKF below UKF and CKF"], body)


def markdown(summary: Sequence[dict], grid: StudyGrid,
             by_world: dict[str, list[dict]] | None = None) -> str:
    """The tables: per regime the paired differences with intervals and verdicts, then per regime ×
    filter the mean errors, NEES and repairs, then (``by_world``) per world × regime, then the
    finding."""
    others = [f for f in grid.filters if f != REFERENCE]
    head = ["regime", "pair", "Δ time-avg pos. [m]", "Δ max pos. [m]", "Δ time-avg rot. [deg]",
            "Δ max rot. [deg]", "pairs"]
    body = []
    for s in summary:
        for i, b in enumerate(others):
            cells = [s["paired"][k][i] for k, _, _ in METRICS]
            body.append([s["regime"], f"rspkf − {b}", *(_ci(c) for c in cells), str(cells[0]["n"])])
    verdicts = "\n".join(f"* **{s['regime']}** ({s['description']}): {s['verdict']} On the max position "
                         f"error: {s['verdict_max'].split(' here: ', 1)[-1]}" for s in summary)
    per = []
    for s in summary:
        for f in grid.filters:
            e = s["filters"][f]
            per.append([s["regime"], f, str(e["runs"]), fmt(e["position_error_mean"]["mean"], ".3f"),
                        fmt(e["position_error_max"]["mean"], ".3f"),
                        fmt(e["rotation_error_max_deg"]["mean"], ".2f"),
                        fmt(e["nees_time_average"]["mean"], ".2f"),
                        fmt(100 * e["nees_fraction_inside"]["mean"], ".0f"),
                        fmt(e["covariance_repairs"]["mean"], ".1f")])
    scans = "each world's whole route" if grid.n_scans is None else f"the first {grid.n_scans} scans"
    lo, hi = nees_band()
    return (f"### study3d: RSPKF against the other filters, paired over {len(grid.worlds)} world(s) × "
            f"{len(grid.seeds)} seed(s) ({', '.join(grid.worlds)}; {scans})\n\n"
            f"Paired differences RSPKF − filter, d̄ with its 95 % Student-t interval over the world × seed "
            f"pairs (< 0: RSPKF lower):\n\n{table(head, body)}\n\nVerdicts (time-averaged position error; "
            f"then the max position error):\n\n{verdicts}\n\nPer filter (means over the runs; NEES: time "
            f"average of the 6-dof vehicle NEES, and % of scans in its one-run band "
            f"[{lo:.2f}, {hi:.2f}]):\n\n"
            + table(["regime", "filter", "runs", "time-avg pos. [m]", "max pos. [m]", "max rot. [deg]",
                     "NEES avg", "NEES in band [%]", "cov. repairs"], per)
            + ("" if not by_world else "\n\nPer world (its seeds paired; the pooled intervals above can hide "
               "an effect of one world):\n\n" + world_table(by_world))
            + f"\n\n**Finding.** {finding(summary, by_world)}\n")


# --------------------------------------------------------------------------- driver


def check_out(out: Path) -> None:
    """Raise unless ``out`` is absent, empty or an earlier ``study3d`` folder."""
    world_runs.check_out(out, NAME)


def _write(out: Path, grid: StudyGrid, rows: list[dict],
           sessions: list[dict]) -> tuple[list[dict], dict[str, list[dict]]]:
    """Rewrite ``results.json`` and ``table.md`` from ``rows``; the summary, pooled and by world."""
    summary = summarize(rows, grid)
    by_world = summarize_by_world(rows, grid)
    sessions[-1].update(finished=now(), load_average_end=list(os.getloadavg()))
    done = {"benchmark": NAME, "machine": describe_machine(), "grid": asdict(grid),
            "regimes": {r: asdict(REGIMES[r]) for r in grid.regimes}, "band": list(nees_band()),
            "heavy_odometry": HEAVY_ODOMETRY.to_json(), "sessions": sessions, "rows": rows,
            "summary": summary, "by_world": by_world, "finding": finding(summary, by_world)}
    atomic_write_text(out / "results.json", json.dumps(json_safe(done), indent=1) + "\n")
    text = markdown(summary, grid, by_world)
    atomic_write_text(out / "table.md", f"Machine: {describe_machine()}\n\n{text}")
    return summary, by_world


def run_study(grid: StudyGrid, out: str | os.PathLike[str], workers: int | None = None,
              dask: str | None = None, figures: bool = True,
              progress: Callable[[str, int, int, float], None] | None = None) -> str:
    """Run (or resume) the study ``grid`` into ``out``; return its Markdown (also ``out/table.md``).

    ``workers`` processes run the world × seed pairs (None: one per CPU; 1: in this process);
    ``dask`` runs them on a Dask cluster instead (``"local"`` or a scheduler's address).
    ``figures``: draw ``OUT/figures`` (:mod:`.study3d_figures`) at the end.
    """
    out = Path(out)
    check_out(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = grid.jobs()
    n_workers = min(len(jobs), os.cpu_count() or 1) if workers is None else max(1, int(workers))
    sessions = [*earlier_sessions(out), {"started": now(), "workers": n_workers, "dask": dask,
                                         "load_average_start": list(os.getloadavg())}]
    rows: list[dict] = []
    _write(out, grid, rows, sessions)
    started = time.perf_counter()
    done = [0]

    def finished(i: int, new: list[dict]) -> None:
        rows.extend(new)
        _write(out, grid, rows, sessions)
        done[0] += 1
        if progress is not None:
            progress(f"{jobs[i][0]} seed {jobs[i][1]}", done[0], len(jobs), time.perf_counter() - started)

    args = [(out, w, s, grid.scans(w), grid.filters, grid.regimes, grid.settings) for w, s in jobs]
    run_jobs(run_world, args, finished, n_workers, dask, purpose="running study3d on Dask (--dask)")
    summary, by_world = _write(out, grid, rows, sessions)
    if figures:
        from .study3d_figures import draw_figures  # matplotlib: only when figures are drawn

        draw_figures(out, grid, rows, summary, by_world)
    return (out / "table.md").read_text(encoding="utf-8")
