"""The third-degree spherical-radial cubature rule (CKF), paper eqs 5-6."""

from __future__ import annotations

import numpy as np

from .base import Array, SigmaPointRule


class Cubature(SigmaPointRule):
    """Cubature rule: ``2n`` points ``ξ_i = √n · (±e_i)`` with equal weights ``1 / (2n)`` (eqs 5-6).

    Exact for polynomials of degree ≤ 3; all weights positive, so the covariance stays positive
    semi-definite.
    """

    name = "ckf"

    def indefinite_possible(self, n: int) -> bool:
        """Never: all weights are positive."""
        return False

    def _make_points(self, n: int) -> tuple[Array, Array, Array]:
        c = np.sqrt(n)
        eye = np.eye(n)
        xi = np.vstack([c * eye, -c * eye])
        w = np.full(2 * n, 1.0 / (2 * n))
        return xi, w, w

    def __repr__(self) -> str:
        return "Cubature()"
