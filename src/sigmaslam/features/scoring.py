"""How well extracted planes match the true planes of a labelled scan: recall, precision, errors.

A labelled scan gives, for every point, the id of the surface its ray hit: a true plane's id, a
clutter id, or a negative number (no hit). An extracted plane *matches* the true plane that
holds the majority of its points when at least ``min_purity`` of its points are on that plane,
its normal is within ``max_angle`` degrees and its offset d within ``max_distance`` metres of the
true ``(n, d)`` (both in the sensor frame, oriented toward the sensor). Planes that share one
geometric plane (a ``group``) count as one: matching either matches the group.

- **recall**: the fraction of *visible* true groups (at least ``min_visible`` points) matched by
  at least one extracted plane;
- **precision**: the fraction of extracted planes that match a true plane;
- **fragments**: extracted planes beyond the first matching the same group;
- **on clutter**: extracted planes whose majority of points lies on clutter.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


@dataclass
class ExtractionScore:
    """Match counts and errors of one scan (or, summed with ``+``, of many)."""

    visible: int = 0
    found: int = 0
    extracted: int = 0
    matched: int = 0
    fragments: int = 0
    on_clutter: int = 0
    angle_errors: list[float] = field(default_factory=list)
    distance_errors: list[float] = field(default_factory=list)

    @property
    def recall(self) -> float:
        return self.found / self.visible if self.visible else float("nan")

    @property
    def precision(self) -> float:
        return self.matched / self.extracted if self.extracted else float("nan")

    def __add__(self, other: ExtractionScore) -> ExtractionScore:
        return ExtractionScore(
            self.visible + other.visible, self.found + other.found, self.extracted + other.extracted,
            self.matched + other.matched, self.fragments + other.fragments,
            self.on_clutter + other.on_clutter, self.angle_errors + other.angle_errors,
            self.distance_errors + other.distance_errors,
        )


def planes_in_sensor_frame(
    normals_world: ArrayLike, d_world: ArrayLike, pose: ArrayLike
) -> tuple[Array, Array]:
    """World planes ``nᵀx + d = 0`` seen from sensor pose ``pose`` (eq 31), oriented so that d ≥ 0.

    ``n_L = Rᵀ n_W``, ``d_L = d_W + n_Wᵀ t`` for ``p_world = R p_sensor + t``.
    """
    n = np.asarray(normals_world, dtype=float).reshape(-1, 3)
    d = np.asarray(d_world, dtype=float).reshape(-1)
    T = np.asarray(pose, dtype=float)
    n_l = n @ T[:3, :3]
    d_l = d + n @ T[:3, 3]
    s = np.where(d_l < 0, -1.0, 1.0)
    return n_l * s[:, None], d_l * s


def score_extraction(
    segments: Sequence[ArrayLike],
    normals: ArrayLike,
    offsets: ArrayLike,
    labels: ArrayLike,
    true_planes: Mapping[int, tuple[ArrayLike, float]],
    groups: Mapping[int, int] | None = None,
    min_visible: int = 100,
    max_angle: float = 3.0,
    max_distance: float = 0.10,
    min_purity: float = 0.5,
) -> ExtractionScore:
    """Score extracted planes (point index sets, normals, offsets) against a labelled scan.

    ``true_planes`` maps a plane label to its ``(n, d)`` in the sensor frame; labels ≥ 0 that are
    not keys are clutter; negative labels are no-hits. ``groups`` maps a plane label to its
    coplanar group (default: itself).
    """
    labels = np.asarray(labels, dtype=np.int64)
    normals = np.asarray(normals, dtype=float).reshape(-1, 3)
    offsets = np.asarray(offsets, dtype=float).reshape(-1)
    groups = dict(groups) if groups is not None else {}
    group_of = {k: groups.get(k, k) for k in true_planes}
    ids = np.array(sorted(true_planes), dtype=np.int64)
    pos = labels[labels >= 0]
    top = max(int(ids.max()) if len(ids) else 0, int(pos.max()) if len(pos) else 0)
    counts = np.bincount(pos, minlength=top + 1)
    visible_groups: dict[int, int] = {}
    for k in ids:
        visible_groups[group_of[int(k)]] = visible_groups.get(group_of[int(k)], 0) + int(counts[k])
    visible = {g for g, c in visible_groups.items() if c >= min_visible}
    score = ExtractionScore(visible=len(visible), extracted=len(segments))
    hit: dict[int, int] = {}
    for seg, n, d in zip(segments, normals, offsets):
        lab = labels[np.asarray(seg, dtype=np.int64)]
        lab = lab[lab >= 0]
        if lab.size == 0:
            continue
        values, cnt = np.unique(lab, return_counts=True)
        major = int(values[np.argmax(cnt)])
        if major not in true_planes:
            score.on_clutter += 1
            continue
        g = group_of[major]
        purity = (np.isin(lab, [k for k in true_planes if group_of[k] == g])).mean()
        tn, td = true_planes[major]
        tn = np.asarray(tn, dtype=float)
        if n @ tn < 0:
            n, d = -n, -d
        angle = float(np.degrees(np.arccos(np.clip(n @ tn, -1.0, 1.0))))
        dist = abs(float(d) - float(td))
        if purity < min_purity or angle > max_angle or dist > max_distance:
            continue
        score.matched += 1
        score.angle_errors.append(angle)
        score.distance_errors.append(dist)
        hit[g] = hit.get(g, 0) + 1
    score.found = sum(1 for g in hit if g in visible)
    score.fragments = sum(c - 1 for c in hit.values())
    return score
