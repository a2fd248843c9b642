"""The unscented transform (UKF): Julier's sigma-point set, paper eq 2, and its scaled form."""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError
from .base import Array, SigmaPointRule


class Unscented(SigmaPointRule):
    """Unscented rule with the scaled parameterization (α, β, κ).

    With ``λ = α²(n + κ) − n`` the ``2n + 1`` points are ``ξ_0 = 0`` and
    ``ξ_{±i} = ±√(n + λ) e_i``; mean weights ``w_0 = λ / (n + λ)``, ``w_i = 1 / (2(n + λ))`` and
    covariance weight ``w_0^c = w_0 + 1 − α² + β``. With α = 1, β = 0 this is exactly Julier's set
    of eq 2 (λ = κ). The default κ = 0 follows the paper's §2.1: κ = 3 − n would make w_0 negative
    for n > 3 and the covariance possibly indefinite. (With κ = 0 the centre weight is zero and the
    rule coincides with the cubature rule; use e.g. ``kappa=1`` or ``alpha=1e-3, beta=2`` otherwise.)
    """

    name = "ukf"

    def __init__(self, alpha: float = 1.0, beta: float = 0.0, kappa: float = 0.0):
        if alpha <= 0:
            raise ParameterError(f"unscented alpha must be positive, got {alpha}")
        self.alpha, self.beta, self.kappa = float(alpha), float(beta), float(kappa)

    def indefinite_possible(self, n: int) -> bool:
        """Whether a weight is negative for dimension n (then the output may be indefinite)."""
        flags = self.__dict__.setdefault("_indefinite", {})
        if n not in flags:
            _, wm, wc = self.unit_points(n)
            flags[n] = bool(wm[0] < 0 or wc[0] < 0)
        return flags[n]

    def _make_points(self, n: int) -> tuple[Array, Array, Array]:
        lam = self.alpha**2 * (n + self.kappa) - n
        if n + lam <= 0:
            raise ParameterError(f"unscented scaling gives n + λ = {n + lam} ≤ 0 for n = {n}")
        c = np.sqrt(n + lam)
        eye = np.eye(n)
        xi = np.vstack([np.zeros((1, n)), c * eye, -c * eye])
        wm = np.full(2 * n + 1, 1.0 / (2.0 * (n + lam)))
        wm[0] = lam / (n + lam)
        wc = wm.copy()
        wc[0] += 1.0 - self.alpha**2 + self.beta
        return xi, wm, wc

    def __repr__(self) -> str:
        return f"Unscented(alpha={self.alpha}, beta={self.beta}, kappa={self.kappa})"
