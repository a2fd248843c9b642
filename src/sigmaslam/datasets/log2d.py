"""Reader and writer of sigmaslam's plain-text 2D SLAM log (``docs/formats.md``).

One record per line, whitespace-separated, the first token its type, ``#`` starts a comment::

    ODOM_VW    t v w             unicycle command (m/s, rad/s), held until the next ODOM_VW
    ODOM_STEER t V gamma         bicycle command (m/s, rad), held until the next ODOM_STEER
    ODOM_DELTA t dx dy dtheta    odometry increment since the previous ODOM_DELTA, robot frame
    OBS        t range bearing [id]   range (m) and bearing (rad, from the heading); id optional
    TRUTH      t x y theta       ground-truth pose (optional)
    LANDMARK   id x y            true landmark position (optional)
    NOISE      name value...     noise setting: control, observation, initial (standard deviations)

A log uses one odometry type. Times are seconds; each record type's times must not decrease.
Every malformed line raises :class:`~sigmaslam.errors.InputError` with the file and line number.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError

Array = NDArray[np.float64]

__all__ = ["NOISE_NAMES", "ODOMETRY_KINDS", "Log2D", "read_log2d", "write_log2d"]

#: record type -> odometry kind, and the number of values after the time
ODOMETRY_KINDS: dict[str, tuple[str, int]] = {
    "ODOM_VW": ("vw", 2),
    "ODOM_STEER": ("steer", 2),
    "ODOM_DELTA": ("delta", 3),
}

#: NOISE names -> accepted numbers of values (standard deviations in m, m/s, rad, rad/s)
NOISE_NAMES: dict[str, tuple[int, ...]] = {
    "control": (2, 3),      # per control component: [v, w], [V, gamma] or [dx, dy, dtheta]
    "observation": (2,),    # [range, bearing]
    "initial": (3,),        # initial pose [x, y, theta]
}


@dataclass
class Log2D:
    """The content of one 2D log, as arrays in the file's order.

    Attributes:
        source: the file it was read from (for messages and reports).
        odometry_kind: ``"vw"``, ``"steer"``, ``"delta"`` or ``None`` (no odometry).
        odometry_t, odometry_u: times ``(K,)`` and controls/increments ``(K, 2|3)``.
        observation_t, observation_z: times ``(N,)`` and ``[range, bearing]`` ``(N, 2)``.
        observation_id: ``N`` landmark ids (strings) or ``None`` where the record had none.
        truth_t, truth_pose: times ``(T,)`` and poses ``[x, y, θ]`` ``(T, 3)``.
        landmarks: true map, id -> ``[x, y]``.
        noise: NOISE settings, name -> standard deviations.
    """

    source: str = ""
    odometry_kind: str | None = None
    odometry_t: Array = field(default_factory=lambda: np.zeros(0))
    odometry_u: Array = field(default_factory=lambda: np.zeros((0, 2)))
    observation_t: Array = field(default_factory=lambda: np.zeros(0))
    observation_z: Array = field(default_factory=lambda: np.zeros((0, 2)))
    observation_id: list[str | None] = field(default_factory=list)
    truth_t: Array = field(default_factory=lambda: np.zeros(0))
    truth_pose: Array = field(default_factory=lambda: np.zeros((0, 3)))
    landmarks: dict[str, Array] = field(default_factory=dict)
    noise: dict[str, tuple[float, ...]] = field(default_factory=dict)

    @property
    def has_truth(self) -> bool:
        return self.truth_t.size > 0

    @property
    def all_ids_known(self) -> bool:
        """True when every observation carries a landmark id (known association possible)."""
        return len(self.observation_id) > 0 and all(i is not None for i in self.observation_id)


def _numbers(tokens: list[str], path: str, line: int, what: str) -> list[float]:
    try:
        vals = [float(t) for t in tokens]
    except ValueError:
        raise InputError(path, f"{what}: expected numbers, got {' '.join(tokens)!r}", line=line) from None
    if not all(math.isfinite(v) for v in vals):
        raise InputError(path, f"{what}: values must be finite", line=line)
    return vals


def read_log2d(path: str | os.PathLike[str]) -> Log2D:
    """Parse a 2D log file (format in the module docstring and ``docs/formats.md``)."""
    path_s = os.fspath(path)
    try:
        with open(path_s, encoding="utf-8") as fh:
            lines = fh.read().split("\n")  # universal newlines; \x0c, \u2028 ... are not line ends
    except FileNotFoundError:
        raise InputError(path_s, "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path_s, f"cannot read log ({exc})") from None

    kind: str | None = None
    kind_line = 0
    odo_t: list[float] = []
    odo_u: list[list[float]] = []
    obs_t: list[float] = []
    obs_z: list[list[float]] = []
    obs_id: list[str | None] = []
    tru_t: list[float] = []
    tru_p: list[list[float]] = []
    landmarks: dict[str, Array] = {}
    noise: dict[str, tuple[float, ...]] = {}
    last_time: dict[str, float] = {}

    def check_time(rtype: str, t: float, ln: int) -> None:
        prev = last_time.get(rtype)
        if prev is not None and t < prev:
            raise InputError(path_s, f"{rtype} time {t:g} goes back (previous {prev:g})", line=ln)
        last_time[rtype] = t

    for ln, raw in enumerate(lines, start=1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        tok = text.split()
        rtype = tok[0].upper()
        args = tok[1:]
        if rtype in ODOMETRY_KINDS:
            k, nvals = ODOMETRY_KINDS[rtype]
            if kind is not None and k != kind:
                raise InputError(path_s, f"{rtype} mixed with the odometry type of line {kind_line}; "
                                         "a log uses one odometry type", line=ln)
            if len(args) != 1 + nvals:
                raise InputError(path_s, f"{rtype} needs {1 + nvals} numbers (t and {nvals} values), "
                                         f"got {len(args)}", line=ln)
            vals = _numbers(args, path_s, ln, rtype)
            check_time("odometry", vals[0], ln)
            kind, kind_line = k, kind_line or ln
            odo_t.append(vals[0])
            odo_u.append(vals[1:])
        elif rtype == "OBS":
            if len(args) not in (3, 4):
                raise InputError(path_s, f"OBS needs t range bearing [id], got {len(args)} fields", line=ln)
            t, r, b = _numbers(args[:3], path_s, ln, "OBS")
            if r < 0.0:
                raise InputError(path_s, f"OBS range must be >= 0, got {r:g}", line=ln)
            check_time("OBS", t, ln)
            obs_t.append(t)
            obs_z.append([r, b])
            obs_id.append(args[3] if len(args) == 4 else None)
        elif rtype == "TRUTH":
            if len(args) != 4:
                raise InputError(path_s, f"TRUTH needs t x y theta, got {len(args)} fields", line=ln)
            vals = _numbers(args, path_s, ln, "TRUTH")
            check_time("TRUTH", vals[0], ln)
            tru_t.append(vals[0])
            tru_p.append(vals[1:])
        elif rtype == "LANDMARK":
            if len(args) != 3:
                raise InputError(path_s, f"LANDMARK needs id x y, got {len(args)} fields", line=ln)
            lid = args[0]
            if lid in landmarks:
                raise InputError(path_s, f"LANDMARK id {lid!r} given twice", line=ln)
            landmarks[lid] = np.array(_numbers(args[1:], path_s, ln, "LANDMARK"))
        elif rtype == "NOISE":
            if not args:
                raise InputError(path_s, "NOISE needs a name and values", line=ln)
            name = args[0].lower()
            if name not in NOISE_NAMES:
                raise InputError(path_s, f"unknown NOISE name {args[0]!r} "
                                         f"(known: {', '.join(NOISE_NAMES)})", line=ln)
            vals = _numbers(args[1:], path_s, ln, f"NOISE {name}")
            if len(vals) not in NOISE_NAMES[name]:
                counts = " or ".join(str(c) for c in NOISE_NAMES[name])
                raise InputError(path_s, f"NOISE {name} needs {counts} values, got {len(vals)}", line=ln)
            if any(v < 0.0 for v in vals):
                raise InputError(path_s, f"NOISE {name}: standard deviations must be >= 0", line=ln)
            noise[name] = tuple(vals)
        else:
            raise InputError(path_s, f"unknown record type {tok[0]!r} (expected ODOM_VW, ODOM_STEER, "
                                     "ODOM_DELTA, OBS, TRUTH, LANDMARK or NOISE)", line=ln)

    nu = 3 if kind == "delta" else 2
    if "control" in noise and kind is not None and len(noise["control"]) != nu:
        raise InputError(path_s, f"NOISE control has {len(noise['control'])} values but the "
                                 f"{kind} odometry has {nu} components")
    return Log2D(
        source=path_s,
        odometry_kind=kind,
        odometry_t=np.asarray(odo_t, dtype=float),
        odometry_u=np.asarray(odo_u, dtype=float).reshape(-1, nu),
        observation_t=np.asarray(obs_t, dtype=float),
        observation_z=np.asarray(obs_z, dtype=float).reshape(-1, 2),
        observation_id=obs_id,
        truth_t=np.asarray(tru_t, dtype=float),
        truth_pose=np.asarray(tru_p, dtype=float).reshape(-1, 3),
        landmarks=landmarks,
        noise=noise,
    )


def write_log2d(path: str | os.PathLike[str], log: Log2D, header: str = "") -> None:
    """Write ``log`` in the text format, records merged in time order (odometry before OBS at equal t).

    ``header`` lines are written as ``#`` comments first. Numbers are written with 10 significant
    digits (small files; a round trip is exact to ~1e-10 relative).
    """
    rows: list[tuple[float, int, str]] = []
    odo_name = {"vw": "ODOM_VW", "steer": "ODOM_STEER", "delta": "ODOM_DELTA"}.get(log.odometry_kind or "")

    def f(x: float) -> str:
        return f"{x:.10g}"

    for t, u in zip(log.odometry_t, log.odometry_u):
        rows.append((float(t), 1, f"{odo_name} {f(t)} " + " ".join(f(v) for v in u)))
    for t, z, lid in zip(log.observation_t, log.observation_z, log.observation_id):
        tail = "" if lid is None else f" {lid}"
        rows.append((float(t), 2, f"OBS {f(t)} {f(z[0])} {f(z[1])}{tail}"))
    for t, p in zip(log.truth_t, log.truth_pose):
        rows.append((float(t), 0, f"TRUTH {f(t)} {f(p[0])} {f(p[1])} {f(p[2])}"))
    rows.sort(key=lambda r: (r[0], r[1]))
    out = [f"# {h}" if h else "#" for h in header.splitlines()]
    out += [f"NOISE {name} " + " ".join(f(v) for v in vals) for name, vals in log.noise.items()]
    out += [f"LANDMARK {lid} {f(p[0])} {f(p[1])}" for lid, p in log.landmarks.items()]
    out += [r[2] for r in rows]
    with open(os.fspath(path), "w", encoding="utf-8") as fh:
        fh.write("\n".join(out) + "\n")
