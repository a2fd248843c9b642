"""Quantiles of the χ² and Student-t distributions, from :mod:`scipy.special` alone.

The filters gate innovations with χ² quantiles and the evaluation draws χ² bands and t intervals.
``scipy.stats`` would give the same numbers but costs about 0.6 s of CPU to import (measured on
the 2-core benchmark machine, docs/benchmarks.md, "Fixed cost of a run"), more than the whole
filter needs for a short run; the special functions it calls are a fraction of that.

* χ²(k): ``ppf(q) = 2 P⁻¹(k/2, q)`` with P the regularized lower incomplete gamma function, and
  ``cdf(x) = P(k/2, x/2)``, ``sf(x) = Q(k/2, x/2)``;
* Student t(ν): ``ppf(q)`` is the inverse of its CDF (``stdtrit``).

The objects :data:`chi2` and :data:`t` mimic the ``ppf``/``cdf``/``sf`` calls of
``scipy.stats.chi2`` and ``scipy.stats.t`` (array arguments broadcast). :mod:`scipy.special` itself
is imported on the first call, not with this module: the figure process imports the metrics (and
so this module) but never asks for a quantile, and scipy costs it ~0.15 s of CPU.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["chi2", "t"]


class _Chi2:
    """The χ² distribution with ``dof`` degrees of freedom (see the module docstring)."""

    @staticmethod
    def ppf(q: ArrayLike, dof: ArrayLike) -> np.ndarray | float:
        """The q-quantile: x with P(X ≤ x) = q."""
        from scipy import special

        return 2.0 * special.gammaincinv(np.multiply(0.5, dof), q)

    @staticmethod
    def cdf(x: ArrayLike, dof: ArrayLike) -> np.ndarray | float:
        """P(X ≤ x)."""
        from scipy import special

        return special.gammainc(np.multiply(0.5, dof), np.multiply(0.5, np.maximum(x, 0.0)))

    @staticmethod
    def sf(x: ArrayLike, dof: ArrayLike) -> np.ndarray | float:
        """P(X > x)."""
        from scipy import special

        return special.gammaincc(np.multiply(0.5, dof), np.multiply(0.5, np.maximum(x, 0.0)))


class _StudentT:
    """Student's t distribution with ``df`` degrees of freedom."""

    @staticmethod
    def ppf(q: ArrayLike, df: ArrayLike) -> np.ndarray | float:
        """The q-quantile: x with P(T ≤ x) = q."""
        from scipy import special

        return special.stdtrit(df, q)


#: the χ² distribution (``chi2.ppf(q, dof)``, ``chi2.cdf(x, dof)``, ``chi2.sf(x, dof)``)
chi2 = _Chi2()
#: Student's t distribution (``t.ppf(q, df)``)
t = _StudentT()
