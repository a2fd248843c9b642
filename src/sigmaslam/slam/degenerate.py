"""Do no harm in degenerate geometry: an update never moves the pose where its measurements barely see.

A scan whose matched landmarks constrain only some pose directions (parallel walls, a floor alone)
still yields a full 6-D pose correction ``δx_v = K_v ν``: in the directions its measurements do not
observe the correction is driven by model error (a surface that is not flat, a slightly wrong
association) rather than by information. :class:`DoNoHarm` is the update policy of
:class:`~sigmaslam.slam.step.SlamStep` that prevents this.

**Observed directions.** The scan's matches carry on the pose (relative to the map) the information
``I = Σ_j H_v,jᵀ R_j⁻¹ H_v,j`` (6×6, :func:`pose_information`; ``H_v`` the observation model's pose
Jacobian at the prior). With the prior vehicle covariance ``P⁻ = L Lᵀ`` (after the prediction), the
whitened information ``Lᵀ I L`` has eigenpairs ``(λ_i, u_i)``: along the direction ``L u_i`` the
measurements carry ``λ_i`` times the prior's information (the generalized eigenvalues of ``I`` and
``P⁻⁻¹``). A direction is **weakly observed** when ``λ_i < τ`` (``information_ratio``); a direction
the planes do not see at all (the axis of a corridor, x, y and yaw above a floor alone) has λ = 0.

The threshold τ. An update along a direction of ratio λ takes at most the fraction λ/(1 + λ) off
its variance (that much with the map known, less with an uncertain map): leaving it out costs at
most a factor ``1 + τ`` of variance per scan in the directions left out and nothing elsewhere: τ =
0.1 bounds it by 10 % of variance (5 % of standard deviation), τ = 0.3 (the value measured on the
Kinect frames and the worlds, docs/benchmarks.md) by 30 % (14 %), while a correction there is at
most ``√(λ/(1+λ))`` prior standard deviations when the models hold and unbounded when they do not.
The bound is per scan: information that is weak in every scan but consistent accumulates over
scans, and the rule gives it up each time.

**Screening** (before the update, linearized at the prior with the observation model's Jacobians,
whatever the rule). The correction measurement j alone would make along the weak directions
``U_w`` is ``a_j = U_wᵀ L⁻¹ P_vz_j S_j⁻¹ ν_j``, with covariance ``Σ_a = B_j S_j B_jᵀ``
(``B_j = U_wᵀ L⁻¹ P_vz_j S_j⁻¹``) when the models hold; ``a_jᵀ Σ_a⁺ a_j`` is χ² with rank(Σ_a)
degrees of freedom. A match above the ``gate_probability`` quantile disagrees with the prediction
beyond its gate in a direction the map barely observes: it is not fused (the decision becomes a
discard with the reason), the worst first, and the analysis is redone on the rest.

**Projection** (after the update; a Schmidt-type "consider" update). The gain's vehicle rows are
projected onto the observed directions, ``K'_v = Π K_v`` with ``Π = L (I − U_w U_wᵀ) L⁻¹``, every
other row kept. For any gain, ``P' = P − K'P_zxᵀ − P_xz K'ᵀ + K' S K'ᵀ``; with ``K' = M K``
(``M = blockdiag(Π, I)``) and the update's covariance reduction ``G = K S Kᵀ`` (``P⁺ = P − G``) this
is ``P' = P⁺ + (I − M) G (I − M)ᵀ``, which is nonzero only in the vehicle block:
``P'_vv = P⁺_vv + L U_w (U_wᵀ Ĝ U_w) U_wᵀ Lᵀ`` with ``Ĝ = L⁻¹ G_vv L⁻ᵀ``. So the policy takes the
rule's update as it is, then sets ``x_v = x_v⁻ + Π (x_v⁺ − x_v⁻)`` and adds back to ``P_vv`` the
variance the update took off along the weak directions: the covariance stays consistent (it is the
covariance of the estimate with the projected gain), and the cost is O(1) in the map size.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from ..errors import ParameterError
from ..geometry import wrap_angle
from ..quantiles import chi2  # scipy.stats costs ~0.45 s of CPU to import; the same quantiles
from .association import Association
from .observations import Measurements
from .state import SlamState

Array = NDArray[np.float64]

#: whitened variance reductions below this count as none at all (the measurement says nothing there)
NEGLIGIBLE = 1e-9


def weak_directions(P_prior: Array, information: Array, information_ratio: float
                    ) -> tuple[Array, Array, Array]:
    """The whitened analysis of a scan's pose information: ``(L, U_w, λ_w)``.

    ``L`` is the Cholesky factor of ``P_prior`` (6×6); ``U_w`` the eigenvectors (columns) of the
    whitened information ``Lᵀ I L`` whose eigenvalue λ (the information ratio along ``L u``) is below
    τ = ``information_ratio``, and ``λ_w`` those eigenvalues.
    """
    L = np.linalg.cholesky(0.5 * (P_prior + P_prior.T))
    W = L.T @ information @ L
    lam, U = np.linalg.eigh(0.5 * (W + W.T))
    weak = lam < information_ratio
    return L, U[:, weak], np.clip(lam[weak], 0.0, None)


def pose_information(Hv: Array, R: Array) -> Array:
    """``Σ_j H_v,jᵀ R_j⁻¹ H_v,j``: the information the measurements ``(m, k)`` with pose Jacobians
    ``Hv (m, k, 6)`` and noises ``R (m, k, k)`` carry on the pose relative to the map."""
    return np.einsum("mki,mkj->ij", Hv, np.linalg.solve(R, Hv))


class DoNoHarm:
    """The update policy of the module docstring: screen the matches, update, project the pose.

    Args:
        observation: the observation model (with ``jacobian(x_v, x_m) -> (H_v, H_m)`` and
            ``residual``), for the linearized screening.
        information_ratio: τ; directions whose information is below τ times the prior's are weak.
        gate_probability: the screening's χ² gate.
    """

    def __init__(self, observation, information_ratio: float = 0.1, gate_probability: float = 0.999):
        if not np.isfinite(information_ratio) or information_ratio <= 0.0:
            raise ParameterError(f"information_ratio must be a positive number, got {information_ratio}")
        if not 0.0 < gate_probability < 1.0:
            raise ParameterError(f"gate_probability must be in (0, 1), got {gate_probability}")
        self.observation = observation
        self.information_ratio = float(information_ratio)
        self.gate_probability = float(gate_probability)
        self.last_weak = 0  # weak directions left out by the last update (for records and tests)
        self.engine = None  # set by :meth:`wrap`: the step's engine (its Jacobians and manifolds)

    def wrap(self, step, update: Callable) -> Callable:
        """``update(state, association, measurements)`` of ``step`` with the screening and projection."""
        engine = step.engine
        self.engine = engine

        def guarded(state: SlamState, association: Association, measurements: Measurements | None):
            self.last_weak = 0
            if state.batch_size is not None:
                raise ParameterError("DoNoHarm works on one state, not a batch")
            if not association.matches:
                return update(state, association, measurements)
            self.screen(state, association, measurements)
            if not association.matches:
                return update(state, association, measurements)
            *_, P0, info = self._linearized(state, association, measurements)
            x0, P0 = state.vehicle.copy(), P0.copy()
            records = update(state, association, measurements)
            if records:
                self.project(state, x0, P0, info, engine)
            return records

        return guarded

    # ------------------------------------------------------------------------------------------
    def _linearized(self, state: SlamState, association: Association, measurements: Measurements):
        """``P_vz`` (6 × km), ``S`` (km × km), ``ν`` (m, k), ``P_vv`` and the pose information of the
        matches, linearized at the prior."""
        matches = association.matches
        ids = [lid for _, lid in matches]
        z, R = measurements.select([i for i, _ in matches])
        m, k = len(ids), z.shape[-1]
        nv = state.vehicle_tangent_size
        xv = state.vehicle
        xm = np.array([state.landmark(lid) for lid in ids])
        if self.engine is not None:  # the engine's Jacobians: tangent ones on manifolds
            _, Hv, Hm = self.engine.observation_jacobians(xv, xm)
        else:
            Hv, Hm = self.observation.jacobian(xv, xm)
        nm = Hm.shape[-1]
        H = np.zeros((m * k, nv + m * nm))
        H[:, :nv] = Hv.reshape(m * k, nv)
        for j in range(m):  # the block-diagonal landmark part (m small: one scan's matches)
            H[j * k:(j + 1) * k, nv + j * nm:nv + (j + 1) * nm] = Hm[j]
        idx = state.indices(ids)
        Pss = state.P[np.ix_(idx, idx)]
        C = Pss @ H.T
        S = H @ C
        Rj = np.broadcast_to(R, (m, k, k))
        for j in range(m):
            S[j * k:(j + 1) * k, j * k:(j + 1) * k] += Rj[j]
        nu = self.observation.residual(z, self.observation(xv, xm))
        return C[:nv], S, nu, state.P[:nv, :nv], pose_information(Hv, Rj)

    def screen(self, state: SlamState, association: Association, measurements: Measurements) -> list[int]:
        """Turn into discards the matches that disagree beyond the gate along weak directions (worst
        first, the analysis redone after each); returns the measurements discarded."""
        dropped: list[int] = []
        while association.matches:
            Cv, S, nu, Pvv, info = self._linearized(state, association, measurements)
            m, k = nu.shape
            L, Uw, _ = weak_directions(Pvv, info, self.information_ratio)
            if Uw.shape[1] == 0:
                break
            A = np.linalg.solve(L, Cv).reshape(Cv.shape[0], m, k)           # L⁻¹ P_vz_j
            Sj = S.reshape(m, k, m, k)[np.arange(m), :, np.arange(m), :]   # (m, k, k)
            B = np.einsum("vw,vmk,mkl->mwl", Uw, A, np.linalg.inv(Sj))     # U_wᵀ L⁻¹ P_vz_j S_j⁻¹
            a = np.einsum("mwk,mk->mw", B, nu)
            Sa = np.einsum("mwk,mkl,mvl->mwv", B, Sj, B)
            e, V = np.linalg.eigh(Sa)
            keep = e > NEGLIGIBLE
            proj = np.einsum("mwv,mw->mv", V, a)
            t = np.sum(np.where(keep, proj**2 / np.where(keep, e, 1.0), 0.0), axis=1)
            dof = keep.sum(axis=1)
            limit = np.where(dof > 0, chi2.ppf(self.gate_probability, np.maximum(dof, 1)), np.inf)
            ratio = t / limit
            worst = int(np.argmax(ratio))
            if not ratio[worst] > 1.0:
                break
            i, lid = association.matches[worst]
            d = next(d for d in association.decisions if d.measurement == i)
            d.kind = "discard"
            d.reason = (f"disagrees with landmark {lid} along a weakly observed pose direction "
                        f"(chi2 {t[worst]:.1f} on {int(dof[worst])} dof, gate {limit[worst]:.1f})")
            dropped.append(i)
        return dropped

    def project(self, state: SlamState, x0: Array, P0: Array, information: Array, engine) -> None:
        """Undo the update's pose correction along the weak directions of ``information`` and add back
        the variance the update took off there (``P'_vv = P⁺_vv + L U_w (U_wᵀ Ĝ U_w) U_wᵀ Lᵀ``, Ĝ the
        whitened reduction); see the module docstring. On a manifold the correction is the tangent
        vector ``x_v⁺ ⊟ x_v⁻`` and the projected one is retracted from ``x_v⁻``."""
        nv, nvt = state.vehicle_size, state.vehicle_tangent_size
        L, Uw, _ = weak_directions(P0, information, self.information_ratio)
        self.last_weak = int(Uw.shape[1])
        if not self.last_weak:
            return
        LU = L @ Uw
        manifold = engine.vehicle_manifold if engine.on_manifold else None
        if manifold is not None:
            dx = manifold.local(state.vehicle, x0)
            state.x[:nv] = manifold.retract(x0, dx - LU @ (Uw.T @ np.linalg.solve(L, dx)))
        else:
            motion = engine.motion
            dx = state.x[:nv] - x0
            angles = list(getattr(motion, "angle_indices", ()))
            dx[angles] = wrap_angle(dx[angles])
            x = x0 + dx - LU @ (Uw.T @ np.linalg.solve(L, dx))
            normalize = getattr(motion, "normalize", None)
            state.x[:nv] = normalize(x) if normalize is not None else x
        G = P0 - state.P[:nvt, :nvt]
        Gw = np.linalg.solve(L, np.linalg.solve(L, G).T).T       # L⁻¹ G L⁻ᵀ
        Pvv = state.P[:nvt, :nvt] + LU @ (Uw.T @ Gw @ Uw) @ LU.T
        state.P[:nvt, :nvt] = 0.5 * (Pvv + Pvv.T)
