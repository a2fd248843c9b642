"""Filter consistency over a run: normalized innovation squared (NIS) per step against its χ²
band, and detection of divergence — NIS persistently above the band, the sign that the filter's
covariance no longer describes its error (issue 7: report it instead of ending in garbage).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..quantiles import chi2

Array = NDArray[np.float64]


@dataclass
class ConsistencyReport:
    """NIS per step with its upper 95% bound, and the steps flagged as diverging.

    Attributes:
        nis: NIS per step (sum over the step's updates; NaN where nothing was updated).
        dof: degrees of freedom per step (measurement dimension summed; 0 where no update).
        upper: the χ²(dof) quantile per step (NaN where dof = 0).
        outside: steps whose NIS exceeds ``upper``.
        diverged: steps inside a window where the fraction of steps outside exceeds the threshold.
        window, fraction, confidence: the detector's settings.
    """

    nis: Array
    dof: Array
    upper: Array
    outside: NDArray[np.bool_]
    diverged: NDArray[np.bool_]
    window: int
    fraction: float
    confidence: float

    def as_dict(self, steps: ArrayLike | None = None) -> dict:
        steps = np.arange(len(self.nis)) if steps is None else np.asarray(steps)
        valid = self.dof > 0
        return {
            "window": self.window, "fraction": self.fraction, "confidence": self.confidence,
            "n_steps_with_update": int(valid.sum()),
            "fraction_outside": float(self.outside[valid].mean()) if valid.any() else None,
            "diverged": bool(self.diverged.any()),
            "diverged_steps": [s.item() for s in steps[self.diverged]],
            "nis": [None if not np.isfinite(v) else float(v) for v in self.nis],
            "dof": [int(d) for d in self.dof],
        }


def nis_consistency(
    nis: ArrayLike, dof: ArrayLike, window: int = 20, fraction: float = 0.5, confidence: float = 0.95
) -> ConsistencyReport:
    """Flag divergence: within any ``window`` consecutive steps that had updates, more than
    ``fraction`` of them have ``NIS > χ²_{confidence}(dof)``.

    A consistent filter exceeds the bound in about ``1 − confidence`` of the steps; half of a window
    is far beyond chance (for window 20 at 5%, P ≈ 2e-8), so a flag means the innovations are
    persistently larger than the filter believes.
    """
    nis = np.asarray(nis, dtype=float)
    dof = np.asarray(dof, dtype=int)
    if nis.shape != dof.shape:
        raise ValueError("nis and dof must have the same shape")
    valid = dof > 0
    upper = np.full(nis.shape, np.nan)
    upper[valid] = chi2.ppf(confidence, dof[valid])
    outside = valid & (nis > np.where(valid, upper, np.inf))
    diverged = np.zeros(nis.shape, dtype=bool)
    idx = np.flatnonzero(valid)
    if idx.size >= window:
        flags = outside[idx].astype(float)
        counts = np.convolve(flags, np.ones(window), mode="valid")  # per window of updated steps
        for start in np.flatnonzero(counts > fraction * window):
            diverged[idx[start : start + window]] = True
    return ConsistencyReport(nis, dof, upper, outside, diverged, window, fraction, confidence)
