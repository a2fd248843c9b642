"""Which directions of the 6-DoF pose one scan's matched planes constrain (degenerate geometry).

A matched plane landmark ``m = [n_W, d_W]`` is measured as ``z = [Rᵀ n_W, d_W + n_Wᵀ p]`` (eq 31).
Its distance moves with the vehicle position only along the normal, ``∂d_L/∂p = n_Wᵀ``, so the
translation is constrained only on ``span{n_i}``: with the stacked world normals ``N = [n_1 … n_m]ᵀ``
(``m × 3``) the translation directions left free are the right singular vectors of ``N`` whose
singular value ``σ_j`` is below a tolerance. Turning the vehicle by a small world-frame angle
``δθ`` changes the sensor-frame normal by ``Rᵀ (δθ × n_W)``: a rotation about an axis ``a`` is
unobserved when every normal is parallel to ``a``. The stacked skew matrices ``[n_i]_×`` have
``Σ [n_i]_×ᵀ[n_i]_× = m I − NᵀN``, so the same SVD gives the rotation singular values
``√(m − σ_j²)`` along the same axes.

The information the update actually added is recorded beside the geometry: the relative reduction
``1 − P⁺_ii / P⁻_ii`` of each vehicle variance (eqs 24-25) from the prediction ``P⁻`` to the
update ``P⁺``. A scan with no matched plane keeps ``P⁺ = P⁻``: the pose runs on odometry alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: singular values of ``N`` (translation) or of the stacked ``[n_i]_×`` (rotation) below this count as
#: unconstrained: 0.1 is one unit normal tilted about 6° out of the constrained span
DEFAULT_TOLERANCE = 0.1


@dataclass
class ScanConstraints:
    """The pose directions one scan's matched planes constrain.

    Attributes:
        scan: scan index; n_used: number of matched plane measurements used in the update.
        translation_rank: number of translation directions constrained (rank of ``N``, 0-3).
        translation_singular_values: the three singular values of ``N`` (descending, zeros padded).
        unobserved_translation: world-frame unit vectors of the free translation directions.
        rotation_rank: number of rotation axes constrained (0-3).
        rotation_singular_values: ``√(m − σ_j²)`` along the same axes.
        unobserved_rotation: world-frame unit axes of the free rotations.
        variance_reduction: ``1 − P⁺_ii / P⁻_ii`` of ``[x, y, z, α, β, γ]`` in this scan's update.
        anchor: the first scan (its pose is the map's anchor, not estimated from planes).
    """

    scan: int
    n_used: int
    translation_rank: int
    translation_singular_values: Array
    unobserved_translation: Array
    rotation_rank: int
    rotation_singular_values: Array
    unobserved_rotation: Array
    variance_reduction: Array
    anchor: bool = False

    @property
    def constrained(self) -> bool:
        """All six pose directions constrained by this scan's planes."""
        return self.translation_rank == 3 and self.rotation_rank == 3

    def to_dict(self) -> dict:
        return {
            "scan": int(self.scan),
            "n_used": int(self.n_used),
            "translation_rank": int(self.translation_rank),
            "translation_singular_values": _rounded(self.translation_singular_values),
            "unobserved_translation": [_rounded(v) for v in self.unobserved_translation],
            "rotation_rank": int(self.rotation_rank),
            "rotation_singular_values": _rounded(self.rotation_singular_values),
            "unobserved_rotation": [_rounded(v) for v in self.unobserved_rotation],
            "variance_reduction": _rounded(self.variance_reduction),
            "anchor": bool(self.anchor),
        }

    def describe(self) -> str:
        """A short text: the unobserved translation directions and rotation axes."""
        parts = []
        if self.translation_rank < 3:
            free = self.unobserved_translation
            parts.append("translation " + ("in any direction" if len(free) == 3 else "along " + _names(free)))
        if self.rotation_rank < 3:
            free = self.unobserved_rotation
            parts.append("rotation about " + ("any axis" if len(free) == 3 else _names(free)))
        return "; ".join(parts) if parts else "fully constrained"


def _rounded(v) -> list[float]:
    return [round(float(a), 6) for a in np.asarray(v, float).ravel()]


_AXES = np.eye(3)


def _names(directions: Array) -> str:
    """``x``, ``y``, ``z`` for directions within 10° of a world axis, else the vector; a plane of two
    directions by the two axes it holds (``x and y``) when its normal is within 10° of the third."""
    near = np.cos(np.deg2rad(10.0))
    if len(directions) == 2:
        c = np.abs(np.cross(directions[0], directions[1]))
        k = int(np.argmax(c))
        if c[k] > near:
            return " and ".join(a for i, a in enumerate("xyz") if i != k)
    names = []
    for v in directions:
        c = np.abs(_AXES @ v)
        k = int(np.argmax(c))
        vec = "(" + ", ".join(f"{a:.2f}" for a in v) + ")"
        names.append("xyz"[k] if c[k] > near else vec)
    return " and ".join(names)


def _canonical(v: Array) -> Array:
    """Unit vectors ``(k, 3)`` with their largest-magnitude component positive."""
    if len(v) == 0:
        return np.zeros((0, 3))
    k = np.argmax(np.abs(v), axis=1)
    return v * np.sign(v[np.arange(len(v)), k])[:, None]


def plane_constraints(
    scan: int,
    normals: Array,
    P_prior: Array | None = None,
    P_post: Array | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
    anchor: bool = False,
) -> ScanConstraints:
    """Constraint diagnostics of one scan from the world normals ``(m, 3)`` of its matched landmarks.

    ``P_prior`` and ``P_post`` are the 6×6 vehicle covariances before and after the update (eqs
    24-25); without them the variance reduction is zero.
    """
    N = np.asarray(normals, float).reshape(-1, 3)
    m = len(N)
    if m:
        _, s, Vt = np.linalg.svd(N, full_matrices=True)
        s = np.concatenate([s, np.zeros(3 - len(s))])
    else:
        s, Vt = np.zeros(3), np.eye(3)
    rot = np.sqrt(np.clip(m - s**2, 0.0, None))
    t_free = s < tolerance
    r_free = rot < tolerance
    if m == 0:
        r_free[:] = True
    if P_prior is not None and P_post is not None:
        prior = np.diag(np.asarray(P_prior, float))
        post = np.diag(np.asarray(P_post, float))
        with np.errstate(divide="ignore", invalid="ignore"):
            reduction = np.where(prior > 0, 1.0 - post / prior, 0.0)
    else:
        reduction = np.zeros(6)
    return ScanConstraints(
        scan=int(scan), n_used=m,
        translation_rank=int(np.sum(~t_free)), translation_singular_values=s,
        unobserved_translation=_canonical(Vt[t_free]),
        rotation_rank=int(np.sum(~r_free)), rotation_singular_values=rot,
        unobserved_rotation=_canonical(Vt[r_free]),
        variance_reduction=reduction, anchor=anchor,
    )


def underconstrained(constraints: list[ScanConstraints]) -> list[int]:
    """Scan indices (the anchor excluded) whose planes leave a translation or rotation direction free."""
    return [c.scan for c in constraints if not c.anchor and not c.constrained]


def scan_ranges(scans: list[int]) -> str:
    """``[1, 2, 3, 7]`` → ``"1-3, 7"``."""
    if not scans:
        return ""
    out, start, prev = [], scans[0], scans[0]
    for s in scans[1:]:
        if s == prev + 1:
            prev = s
            continue
        out.append(f"{start}-{prev}" if prev > start else f"{start}")
        start = prev = s
    out.append(f"{start}-{prev}" if prev > start else f"{start}")
    return ", ".join(out)


def constraint_summary(constraints: list[ScanConstraints]) -> dict:
    """The run-level digest: which scans had too few constraints, and the counts per rank."""
    bad = [c for c in constraints if not c.anchor and not c.constrained]
    scored = [c for c in constraints if not c.anchor]
    return {
        "tolerance": DEFAULT_TOLERANCE,
        "n_underconstrained": len(bad),
        "underconstrained_scans": [c.scan for c in bad],
        "translation_rank_counts": {str(r): sum(c.translation_rank == r for c in scored) for r in range(4)},
        "rotation_rank_counts": {str(r): sum(c.rotation_rank == r for c in scored) for r in range(4)},
    }
