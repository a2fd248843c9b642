"""The SLAM engine: motion update, measurement update and state augmentation (paper §3.3).

The engine composes a moment-matching rule (any of :mod:`sigmaslam.gaussian`) with three models:

* a **motion** model ``x_v⁺ = f(x_v, u)`` (eq 19), its control noise entering through ``u`` (eq 22);
* an **observation** model ``z = h(x_v, x_m)`` of one landmark (eq 21);
* an **augmentation** model ``x_m = g(x_v, z)`` initializing a landmark from a measurement (eq 26).

Two modes:

* ``"partial"`` (default): the rule runs only on the sub-state a step touches — the vehicle and the
  control for a prediction (O(n)), the vehicle and the observed landmarks for an update (O(n²)) —
  and the result reaches the rest of the state by statistical linear regression
  (:mod:`sigmaslam.filter`).
* ``"full"``: the paper's literal formulation, the rule on the whole state (O(n³) per step), for
  comparison.

Models are called on stacked points (leading axes); see docs/architecture.md, "Models".

**Blocks on manifolds.** A motion model with a ``manifold`` attribute (the vehicle's, e.g.
:class:`~sigmaslam.slam.manifolds.RotationTranslation`) and an observation model with
``landmark_manifold`` and ``measurement_manifold`` (e.g. :class:`~sigmaslam.slam.manifolds.OrientedPlane`)
put the state on a product of manifolds: every mean is a point (``x̂``, stored in its own numbers),
every covariance lives in the tangent space at it. Each operation then runs the rule on the tangent
coordinates of the chart at the current means — the state's tangent vector ``δ`` has mean 0 and
covariance ``P`` — with the model composed with the charts (the UKF on manifolds of Brossard, Barrau &
Bonnabel 2020; for the linearization rule the same composition gives the Jacobians of the group):

* prediction: ``f̃(δ_v, u) = f(x̂_v ⊞ δ_v, u) ⊟ f(x̂_v, ū)``; the new mean is ``f(x̂_v, ū) ⊞ E[f̃]``;
* update: ``h̃(δ_s) = h(x̂_s ⊞ δ_s) ⊟ ẑ₀`` with ``ẑ₀ = h(x̂_s)``, the measurement ``z ⊟ ẑ₀`` and its
  noise in the same chart; every block's mean is then retracted by its part of ``K ν``;
* augmentation: ``g̃(δ_v, e) = g(x̂_v ⊞ δ_v, z ⊞ e) ⊟ g(x̂_v, z)``, ``e ~ N(0, R)`` in the tangent
  space at ``z``.

After a mean moves by ``δ̂`` its covariance is carried to the tangent space at the new mean
(``P ← J P Jᵀ`` with ``J = ∂(x̂ ⊞ (δ̂ + ε) ⊟ x̂ ⊞ δ̂)/∂ε``; the vehicle's ``blockdiag(I, J_r(δθ̂))``), for
the vehicle and the blocks an update observed, and for every landmark whose tangent basis changed;
for the others ``J = I + O(‖δ̂‖)`` with ``δ̂`` a regression correction, a second-order effect that is
left out (as the UKF on manifolds leaves it out everywhere). No constraint needs restoring: a
retraction stays on the manifold.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..choices import MODES
from ..errors import ParameterError
from ..filter import CovarianceHealth, RobustLoss, UpdateRecord, augment_moments, predict, update
from ..gaussian.base import MomentRule
from ..geometry import wrap_angle
from ..linalg import block_diag
from .state import SlamState

Array = NDArray[np.float64]



def angle_residual(angle_indices: Sequence[int]):
    """``a ⊖ b``: the difference with the given components wrapped to [-π, π) (None if none)."""
    idx = tuple(angle_indices)
    if not idx:
        return None

    def residual(a: Array, b: Array) -> Array:
        d = np.asarray(a, dtype=float) - b
        d[..., idx] = wrap_angle(d[..., idx])
        return d

    return residual


def _stack_residual(residual, k: int, m: int):
    """Residual for ``m`` stacked measurements of size ``k`` from a per-measurement residual."""
    if residual is None:
        return None

    def stacked(a: Array, b: Array) -> Array:
        a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
        lead = a.shape[:-1]
        return residual(a.reshape(*lead, m, k), b.reshape(*lead, m, k)).reshape(*lead, m * k)

    return stacked


class SlamEngine:
    """Predict, update and augment a :class:`SlamState` with one rule and three models.

    Args:
        rule: the moment-matching rule (EKF linearization, UKF, CKF, stochastic integration).
        motion: vehicle model with ``state_size``, ``control_size``, ``angle_indices`` and
            ``__call__(x_v, u)``; optional ``normalize(x_v)``.
        observation: landmark observation model with ``landmark_size``, ``measurement_size``,
            ``__call__(x_v, x_m)``, optional ``residual(a, b)`` (angle wrap) and optional
            ``constrain(x, P, start)`` restoring a landmark's constraint in place after a change
            (e.g. unit plane normals).
        augmentation: inverse observation model ``__call__(x_v, z) -> x_m``; optional
            ``normalize(x_m)``.
        mode: ``"partial"`` (O(n²) per update) or ``"full"`` (the paper's literal full-state form).
        sequential: update the observations of one step one after another (default) or in one
            stacked update.
        joseph: use the Joseph form of the covariance update (``"auto"``: when the innovation
            covariance is ill-conditioned; see :func:`sigmaslam.filter.update`).
        health: counter of covariance repairs (one is created when omitted).
        robust: an M-estimation loss for the measurement updates (each observation one block; see
            :class:`sigmaslam.filter.RobustLoss`), or None for the Gaussian update.
    """

    def __init__(
        self,
        rule: MomentRule,
        motion,
        observation,
        augmentation,
        mode: str = "partial",
        sequential: bool = True,
        joseph: bool | str = "auto",
        health: CovarianceHealth | None = None,
        robust: RobustLoss | None = None,
    ):
        if mode not in MODES:
            raise ParameterError(f"unknown mode {mode!r}: choose partial or full")
        self.rule = rule
        self.motion = motion
        self.observation = observation
        self.augmentation = augmentation
        self.mode = mode
        self.sequential = sequential
        self.joseph = joseph
        self.health = health if health is not None else CovarianceHealth()
        self.robust = robust
        self.vehicle_residual = angle_residual(getattr(motion, "angle_indices", ()))
        self.measurement_residual = getattr(observation, "residual", None)
        self.vehicle_manifold = getattr(motion, "manifold", None)
        self.landmark_manifold = getattr(observation, "landmark_manifold", None)
        self.measurement_manifold = getattr(observation, "measurement_manifold", None)
        manifolds = (self.vehicle_manifold, self.landmark_manifold, self.measurement_manifold)
        #: whether the state has blocks on manifolds (the chart path of the module docstring)
        self.on_manifold = any(m is not None and not m.euclidean for m in manifolds)
        if self.on_manifold and any(m is None for m in manifolds):
            raise ParameterError("a state on manifolds needs the vehicle's, the landmarks' and the "
                                 "measurements' manifold (motion.manifold, observation.landmark_manifold "
                                 "and observation.measurement_manifold)")

    # ---------------------------------------------------------------------------------------
    def predict(
        self, state: SlamState, u: ArrayLike, Q: ArrayLike, additive_noise: ArrayLike | None = None,
        motion=None,
    ) -> SlamState:
        """Motion update (eqs 22-23): ``x_v⁻ = E[f(x_v, u)]`` over ``[x_v, u] ~ N(·, blockdiag(P_vv, Q))``.

        Landmarks are static; in partial mode only the vehicle rows and columns change (O(n)).
        ``motion`` overrides the engine's motion model for this prediction (a model of the same state
        layout and angle components, e.g. one integration step of another length).
        """
        nv = state.vehicle_size
        motion = self.motion if motion is None else motion
        if self.on_manifold:
            return self._predict_on_manifold(state, u, Q, additive_noise, motion)
        normalize_v = getattr(motion, "normalize", None)
        if self.mode == "partial" or state.dim == nv:
            predict(self.rule, state.x, state.P, motion, u=u, Q=Q, additive_noise=additive_noise,
                    indices=state.vehicle_indices(), residual=self.vehicle_residual,
                    normalize=normalize_v, health=self.health)
        else:
            vres = self.vehicle_residual

            def full_motion(X: Array, U: Array) -> Array:
                return np.concatenate([motion(X[..., :nv], U), X[..., nv:]], axis=-1)

            def full_residual(a: Array, b: Array) -> Array:
                d = np.asarray(a, dtype=float) - b
                if vres is not None:
                    d[..., :nv] = vres(a[..., :nv], np.broadcast_to(b, d.shape)[..., :nv])
                return d

            def full_normalize(X: Array) -> Array:
                if normalize_v is None:
                    return X
                out = np.array(X)
                out[..., :nv] = normalize_v(X[..., :nv])
                return out

            add = None
            if additive_noise is not None:
                add = np.zeros((state.dim, state.dim))
                add[:nv, :nv] = additive_noise
            predict(self.rule, state.x, state.P, full_motion, u=u, Q=Q, additive_noise=add,
                    indices=None, residual=full_residual, normalize=full_normalize, health=self.health)
        return state

    # ------------------------------------------------------------------ the chart path (manifolds)
    def _predict_on_manifold(self, state: SlamState, u: ArrayLike, Q: ArrayLike,
                             additive_noise: ArrayLike | None, motion) -> SlamState:
        """The prediction on the chart (module docstring): ``f̃(δ_v, u) = f(x̂_v ⊞ δ_v, u) ⊟ f(x̂_v, ū)``."""
        Mv = self.vehicle_manifold
        nv, nvt = state.vehicle_size, state.vehicle_tangent_size
        xv = np.array(state.vehicle)
        u = np.asarray(u, dtype=float)
        y0 = np.asarray(motion(xv, u), dtype=float)
        batch = state.batch_size
        full = self.mode == "full" and state.tangent_dim > nvt

        def f(D: Array, U: Array) -> Array:
            Y = Mv.local(motion(Mv.retract(_per_point(xv, D, batch), D[..., :nvt]), U),
                         _per_point(y0, D, batch))
            return np.concatenate([Y, D[..., nvt:]], axis=-1) if full else Y

        delta = np.zeros((*state.x.shape[:-1], state.tangent_dim))
        add = additive_noise
        own = getattr(motion, "process_noise", None)  # e.g. the random walk of an odometry-error state
        if own is not None:
            extra = own(u)
            add = extra if add is None else np.asarray(add, dtype=float) + extra
        if full and add is not None:
            vehicle_noise = add
            add = np.zeros((state.tangent_dim, state.tangent_dim))
            add[:nvt, :nvt] = vehicle_noise
        predict(self.rule, delta, state.P, f, u=u, Q=Q, additive_noise=add,
                indices=None if full else state.vehicle_indices(), health=self.health)
        state.x[..., :nv] = Mv.retract(y0, delta[..., :nvt])
        self._transport_vehicle(state, delta)
        if full:  # the rule ran on the whole state: the landmarks' means moved by round-off only
            self._retract_landmarks(state, delta)
        return state

    def _chart_measurements(self, state: SlamState, ids: Sequence[int], z: Array, R: Array,
                            per_obs: bool) -> tuple[Array, Array, Array]:
        """``ẑ₀ = h(x̂_v, x̂_m)`` of landmarks ``ids`` (``(..., m, k)``), and the measurements ``z ⊟ ẑ₀``
        and their noises in the tangent coordinates at ``ẑ₀`` (``(..., m, k_t)``, ``(..., m, k_t, k_t)``)."""
        Mz = self.measurement_manifold
        xv = state.vehicle
        xm = np.stack([state.landmark(lid) for lid in ids], axis=-2)
        z0 = np.asarray(self.observation(xv[..., None, :], xm), dtype=float)
        Rm = R if per_obs else np.broadcast_to(R, (*z.shape[:-1], R.shape[-2], R.shape[-1]))
        B = _basis(Mz, z0)
        return z0, Mz.local(z, z0, **B), Mz.chart_noise(Rm, z0, **B)

    def _update_on_manifold(self, state: SlamState, ids: Sequence[int], z: Array, R: Array,
                            per_obs: bool, sequential: bool) -> list[UpdateRecord]:
        """The update on the chart (module docstring), one group of observations at a time."""
        full = self.mode == "full"
        kt = self.measurement_manifold.tangent_size
        records = []
        groups = [[i] for i in range(len(ids))] if sequential else [list(range(len(ids)))]
        for group in groups:
            gids = [ids[i] for i in group]
            z0, zc, Rc = self._chart_measurements(state, gids, z[..., group, :],
                                                  R[..., group, :, :] if per_obs else R, per_obs)
            Rg = Rc[..., 0, :, :]
            for j in range(1, len(group)):
                Rg = block_diag(Rg, Rc[..., j, :, :])
            h = self._chart_observation_function(state, gids, z0, full)
            robust = {} if self.robust is None else {"robust": self.robust, "blocks": (kt,) * len(group)}
            delta = np.zeros((*state.x.shape[:-1], state.tangent_dim))
            rec = update(self.rule, delta, state.P, h, zc.reshape(*zc.shape[:-2], -1), Rg,
                         indices=None if full else state.indices(gids), joseph=self.joseph,
                         health=self.health, **robust)
            records.append(rec)
            self.apply_correction(state, delta, gids)
        return records

    def apply_correction(self, state: SlamState, delta: Array, ids: Sequence[int]) -> None:
        """Move every mean by its part of the tangent vector ``δ`` (an update's ``K ν``, of the
        state's tangent dimension), ``x̂ ← x̂ ⊞ δ``, and carry the covariance to the new tangent
        spaces: the vehicle's and those of landmarks ``ids`` (and of any whose basis changes)."""
        nv, nvt = state.vehicle_size, state.vehicle_tangent_size
        state.x[..., :nv] = self.vehicle_manifold.retract(state.vehicle, delta[..., :nvt])
        self._transport_vehicle(state, delta)
        self._retract_landmarks(state, delta, ids)

    def _chart_observation_function(self, state: SlamState, ids: Sequence[int], z0: Array, full: bool):
        """``h̃(δ_s) = h(x̂_s ⊞ δ_s) ⊟ ẑ₀`` on tangent points of the sub-state (or of the whole state),
        all landmarks ``ids`` in one call of each map (they share one size)."""
        Mv, Mm, Mz = self.vehicle_manifold, self.landmark_manifold, self.measurement_manifold
        obs = self.observation
        nvt = state.vehicle_tangent_size
        kt = Mm.tangent_size
        batch = state.batch_size
        xv = np.array(state.vehicle)
        xm = np.stack([state.landmark(lid) for lid in ids], axis=-2)      # (..., m, 4)
        m = len(ids)
        if full:
            cols = np.concatenate([np.arange(state.landmark_tangent_slice(lid).start,
                                             state.landmark_tangent_slice(lid).stop) for lid in ids])
        else:
            cols = None

        Bm = _basis(Mm, xm) if batch is None else {}  # the charts' bases, once (one problem)
        Bz = _basis(Mz, z0) if batch is None else {}

        def h(D: Array) -> Array:
            XV = Mv.retract(_per_point(xv, D, batch), D[..., :nvt])
            Dm = D[..., nvt:] if cols is None else D[..., cols]
            Dm = Dm.reshape(*Dm.shape[:-1], m, kt)
            Z = obs(XV[..., None, :], Mm.retract(_per_point(xm, D, batch), Dm, **Bm))
            out = Mz.local(Z, _per_point(z0, D, batch), **Bz)
            return out.reshape(*out.shape[:-2], m * Mz.tangent_size)

        return h

    def _augment_on_manifold(self, state: SlamState, lid: int, z: Array, R: Array) -> None:
        """The augmentation on the chart: ``g̃(δ_v, e) = g(x̂_v ⊞ δ_v, z ⊞ e) ⊟ g(x̂_v, z)``."""
        Mv, Mm, Mz = self.vehicle_manifold, self.landmark_manifold, self.measurement_manifold
        nvt = state.vehicle_tangent_size
        batch = state.batch_size
        aug = self.augmentation
        xv = np.array(state.vehicle)
        y0 = np.asarray(aug(xv, z), dtype=float)
        normalize_m = getattr(aug, "normalize", None)
        if normalize_m is not None:
            y0 = normalize_m(y0)
        Rt = Mz.chart_noise(R, z)

        def g(Ds: Array, E: Array) -> Array:
            X = Mv.retract(_per_point(xv, Ds, batch), Ds[..., :nvt])
            return Mm.local(aug(X, Mz.retract(_per_point(z, E, batch), E)), _per_point(y0, Ds, batch))

        delta = np.zeros((*state.x.shape[:-1], state.tangent_dim))
        indices = None if self.mode == "full" else state.vehicle_indices()
        y, Pyy, Pxy = augment_moments(self.rule, delta, state.P, g, np.zeros(Rt.shape[:-1]), Rt,
                                      indices=indices, health=self.health)
        state.append(lid, Mm.retract(y0, y), Pyy, Pxy)
        J = Mm.transport(y, y0)
        sl = state.landmark_tangent_slice(lid)
        _congruence(state, sl, J)

    def _retract_landmarks(self, state: SlamState, delta: Array, ids: Sequence[int] = ()) -> None:
        """``x̂_m ← x̂_m ⊞ δ_m`` for every landmark, in one vectorized call (landmarks of one size), with
        the covariance carried to the new tangent spaces for the landmarks ``ids`` and for every
        landmark whose tangent basis changes (module docstring)."""
        if not state.n_landmarks:
            return
        Mm = self.landmark_manifold
        nv, nvt = state.vehicle_size, state.vehicle_tangent_size
        lead = state.x.shape[:-1]
        X = state.x[..., nv:].reshape(*lead, -1, Mm.mean_size)
        D = delta[..., nvt:].reshape(*lead, -1, Mm.tangent_size)
        BX = _basis(Mm, X)
        Y = Mm.retract(X, D, **BX)
        chosen = Mm.basis_changes(X, Y)
        if chosen.ndim > 1:
            chosen = np.any(chosen, axis=0)
        all_ids = state.landmark_ids
        if ids:
            order = {lid: j for j, lid in enumerate(all_ids)}
            chosen[[order[lid] for lid in ids]] = True
        js = np.nonzero(chosen)[0]
        if len(js):
            sub = {"basis": BX["basis"][..., js, :, :]} if BX else {}
            J = Mm.transport(D[..., js, :], X[..., js, :], **sub)
            for i, j in enumerate(js):
                _congruence(state, state.landmark_tangent_slice(all_ids[j]), J[..., i, :, :])
        state.x[..., nv:] = Y.reshape(*lead, -1)

    def _transport_vehicle(self, state: SlamState, delta: Array) -> None:
        """The vehicle's covariance carried to the tangent space at its moved mean (``J_r(δθ̂)``)."""
        nvt = state.vehicle_tangent_size
        if not np.any(delta[..., :nvt]):  # J = I exactly (the linearization rule's prediction)
            return
        _congruence(state, slice(0, nvt), self.vehicle_manifold.transport(delta[..., :nvt]))

    # ---------------------------------------------------------------------------------------
    def _observation_function(self, state: SlamState, ids: Sequence[int], full: bool):
        """``h`` on sub-state points for the landmarks ``ids`` (stacked measurements)."""
        nv = state.vehicle_size
        obs = self.observation
        if full:
            slices = [state.landmark_slice(lid) for lid in ids]
        else:
            offs = nv + np.cumsum([0] + [state.landmark_size(lid) for lid in ids])
            slices = [slice(int(a), int(b)) for a, b in itertools.pairwise(offs)]

        def h(X: Array) -> Array:
            xv = X[..., :nv]
            return np.concatenate([obs(xv, X[..., sl]) for sl in slices], axis=-1)

        return h

    def update(
        self,
        state: SlamState,
        ids: Sequence[int],
        z: ArrayLike,
        R: ArrayLike,
        sequential: bool | None = None,
    ) -> tuple[SlamState, list[UpdateRecord]]:
        """Measurement update (eqs 24-25) with observations ``z`` of landmarks ``ids``.

        Args:
            ids: landmark ids, one per observation (each at most once).
            z: ``(m, k)`` or batched ``(B, m, k)`` measurements.
            R: ``(k, k)`` shared noise, or ``(m, k, k)`` per observation (batched: ``(B, m, k, k)``).
            sequential: override the engine's default (one update per observation vs stacked).
        Returns:
            The state (updated in place) and one :class:`UpdateRecord` per update performed.
        """
        ids = list(ids)
        if not ids:
            return state, []
        if len(set(ids)) != len(ids):
            raise ParameterError("a landmark may be observed at most once per update")
        k = self.observation.measurement_size
        z = np.asarray(z, dtype=float)
        batched = state.batch_size is not None
        z = z.reshape(*z.shape[: (1 if batched else 0)], len(ids), k)
        R = np.asarray(R, dtype=float)
        per_obs = R.ndim >= 3
        sequential = self.sequential if sequential is None else sequential
        if self.on_manifold:
            return state, self._update_on_manifold(state, ids, z, R, per_obs, sequential)
        full = self.mode == "full"
        records: list[UpdateRecord] = []
        groups = [[i] for i in range(len(ids))] if sequential else [list(range(len(ids)))]
        for group in groups:
            gids = [ids[i] for i in group]
            zg = z[..., group, :].reshape(*z.shape[:-2], len(group) * k)
            if per_obs:
                Rs = [R[..., i, :, :] for i in group]
                Rg = Rs[0]
                for extra in Rs[1:]:
                    Rg = block_diag(Rg, extra)
            else:
                Rg = R if len(group) == 1 else np.kron(np.eye(len(group)), R)
            h = self._observation_function(state, gids, full)
            residual = _stack_residual(self.measurement_residual, k, len(group))
            robust = {} if self.robust is None else {"robust": self.robust, "blocks": (k,) * len(group)}
            rec = update(self.rule, state.x, state.P, h, zg, Rg,
                         indices=None if full else state.indices(gids), residual=residual,
                         joseph=self.joseph, health=self.health, **robust)
            records.append(rec)
            self._restore_constraints(state, gids)
        return state, records

    def _restore_constraints(self, state: SlamState, ids: Sequence[int]) -> None:
        normalize_v = getattr(self.motion, "normalize", None)
        if normalize_v is not None:
            state.x[..., : state.vehicle_size] = normalize_v(state.vehicle)
        constrain = getattr(self.observation, "constrain", None)
        if constrain is not None:
            for lid in ids:
                constrain(state.x, state.P, state.landmark_slice(lid).start)

    # ---------------------------------------------------------------------------------------
    def augment(
        self, state: SlamState, new_ids: Sequence[int], z: ArrayLike, R: ArrayLike
    ) -> SlamState:
        """State augmentation (eq 26): append landmarks ``new_ids`` initialized from ``z``.

        ``x_m = g(x_v, z)`` through the rule on ``[x_v, z] ~ N(·, blockdiag(P_vv, R))`` (partial) or on
        ``[x, z]`` (full), with the cross-covariances to the whole state. Landmarks are added one
        after another, so two new landmarks of one step are correlated through the vehicle.
        """
        new_ids = list(new_ids)
        if not new_ids:
            return state
        k = self.augmentation.measurement_size
        batched = state.batch_size is not None
        z = np.asarray(z, dtype=float)
        z = z.reshape(*z.shape[: (1 if batched else 0)], len(new_ids), k)
        R = np.asarray(R, dtype=float)
        per_obs = R.ndim >= 3
        nv = state.vehicle_size
        aug = self.augmentation
        normalize_m = getattr(aug, "normalize", None)

        def g(Xs: Array, Z: Array) -> Array:
            return aug(Xs[..., :nv], Z)

        for i, lid in enumerate(new_ids):
            if self.on_manifold:
                self._augment_on_manifold(state, lid, z[..., i, :], R[..., i, :, :] if per_obs else R)
                continue
            indices = None if self.mode == "full" else state.vehicle_indices()
            y, Pyy, Pxy = augment_moments(self.rule, state.x, state.P, g, z[..., i, :],
                                          R[..., i, :, :] if per_obs else R,
                                          indices=indices, health=self.health)
            if normalize_m is not None:
                y = normalize_m(y)
            state.append(lid, y, Pyy, Pxy)
            constrain = getattr(self.observation, "constrain", None)
            if constrain is not None:
                constrain(state.x, state.P, state.landmark_slice(lid).start)
        return state

    # ---------------------------------------------------------------------------------------
    def predict_observations(self, state: SlamState, ids: Sequence[int]) -> tuple[Array, Array]:
        """Predicted measurements of landmarks ``ids`` and their joint covariance (no R), linearized.

        Returns ``ẑ (L, k)`` and ``C (L·k, L·k) = H P_sub Hᵀ`` with ``H`` the Jacobian of the stacked
        observations w.r.t. the vehicle and the landmarks ``ids``: what gating, nearest-neighbour and
        JCBB association need (cheap: no sigma points, vectorized over landmarks).
        """
        if state.batch_size is not None:
            raise ParameterError("predict_observations works on unbatched states")
        ids = list(ids)
        k = self.observation.measurement_size
        if not ids:
            return np.zeros((0, k)), np.zeros((0, 0))
        nv = state.vehicle_tangent_size
        sizes = {state.landmark_tangent_size(lid) for lid in ids}
        if len(sizes) != 1:
            raise ParameterError("predict_observations needs landmarks of one size")
        nl = sizes.pop()
        xv = state.vehicle
        xm = np.stack([state.landmark(lid) for lid in ids])  # (L, mean size)
        L = len(ids)
        zhat, Hv, Hm = self.observation_jacobians(xv, xm)
        H = np.zeros((L * k, nv + L * nl))
        H[:, :nv] = Hv.reshape(L * k, nv)
        for j in range(L):
            H[j * k : (j + 1) * k, nv + j * nl : nv + (j + 1) * nl] = Hm[j]
        idx = state.indices(ids)
        Psub = state.P[np.ix_(idx, idx)]
        C = H @ Psub @ H.T
        return zhat, 0.5 * (C + C.T)

    def observation_jacobians(self, xv: Array, xm: Array) -> tuple[Array, Array, Array]:
        """``ẑ_j``, ``∂h/∂x_v`` and ``∂h/∂x_m`` for each landmark row of ``xm`` (analytic or central
        differences, vectorized over landmarks). On manifolds the derivatives are taken with respect
        to the tangent coordinates, ``∂h(x̂ ⊞ δ)/∂δ`` at δ = 0 (the ambient measurement's rows)."""
        obs = self.observation
        L = xm.shape[0]
        XV = np.broadcast_to(xv, (L, xv.shape[-1]))
        zhat = np.asarray(obs(XV, xm), dtype=float)
        if self.on_manifold:
            return (zhat, *self._tangent_jacobians(XV, xm, zhat))
        nl = xm.shape[1]
        nv = xv.shape[-1]
        jac = getattr(obs, "jacobian", None)
        if jac is not None:
            Hv, Hm = jac(XV, xm)
            return zhat, np.asarray(Hv, dtype=float), np.asarray(Hm, dtype=float)
        x = np.concatenate([XV, xm], axis=1)  # (L, nv + nl)
        n = nv + nl
        h = np.finfo(float).eps ** (1 / 3) * np.maximum(1.0, np.abs(x))  # (L, n)
        steps = np.eye(n)[None] * h[:, None, :]
        Xp = (x[:, None, :] + steps).reshape(L * n, n)
        Xm = (x[:, None, :] - steps).reshape(L * n, n)
        Yp = obs(Xp[:, :nv], Xp[:, nv:]).reshape(L, n, -1)
        Ym = obs(Xm[:, :nv], Xm[:, nv:]).reshape(L, n, -1)
        res = self.measurement_residual
        diff = res(Yp, Ym) if res is not None else Yp - Ym
        J = np.swapaxes(diff / (2 * h[:, :, None]), 1, 2)  # (L, k, n)
        return zhat, J[:, :, :nv], J[:, :, nv:]

    def _tangent_jacobians(self, XV: Array, xm: Array, zhat: Array) -> tuple[Array, Array]:
        """``∂h(x̂_v ⊞ δ_v, x̂_m ⊞ δ_m)/∂δ`` at δ = 0: the model's ``tangent_jacobian`` if it has one,
        else central differences through the charts (vectorized over landmarks)."""
        obs = self.observation
        jac = getattr(obs, "tangent_jacobian", None)
        if jac is not None:
            Hv, Hm = jac(XV, xm)
            Hv = np.asarray(Hv, dtype=float)
            nvt = self.vehicle_manifold.tangent_size
            if Hv.shape[-1] < nvt:  # vehicle states the observation does not depend on (odometry errors)
                Hv = np.concatenate([Hv, np.zeros((*Hv.shape[:-1], nvt - Hv.shape[-1]))], axis=-1)
            return Hv, np.asarray(Hm, dtype=float)
        Mv, Mm = self.vehicle_manifold, self.landmark_manifold
        L = xm.shape[0]
        nv, nl = Mv.tangent_size, Mm.tangent_size
        n = nv + nl
        step = np.finfo(float).eps ** (1 / 3)
        E = np.eye(n) * step
        D = np.concatenate([E, -E])                                       # (2n, n)
        XVr = np.repeat(XV, 2 * n, axis=0)
        XMr = np.repeat(xm, 2 * n, axis=0)
        Dt = np.tile(D, (L, 1))
        Y = obs(Mv.retract(XVr, Dt[:, :nv]), Mm.retract(XMr, Dt[:, nv:])).reshape(L, 2 * n, -1)
        J = np.swapaxes((Y[:, :n] - Y[:, n:]) / (2 * step), 1, 2)          # (L, k, n)
        return J[:, :, :nv], J[:, :, nv:]


def _basis(manifold, x: Array) -> dict:
    """``{"basis": B(x)}`` for a manifold whose maps take a precomputed tangent basis (the planes'),
    else ``{}``: the keyword arguments that let several maps at the same points share it."""
    basis = getattr(manifold, "basis", None)
    return {"basis": basis(x)} if basis is not None else {}


def _per_point(a: Array, points: Array, batch: int | None) -> Array:
    """``a`` (one entry per problem: ``(...)`` or ``(B, ...)``) repeated for the rows of stacked
    points ``(B·N, ·)`` of a batch (the rules evaluate a batch's points stacked so,
    ``gaussian.base.evaluate``), or broadcast over the points of one problem."""
    if batch is None:
        return a
    return np.repeat(a, points.shape[0] // batch, axis=0)


def _congruence(state: SlamState, sl: slice, J: Array) -> None:
    """``P ← T P Tᵀ`` with ``T`` the identity but for the block ``J`` on rows ``sl``: rows, columns."""
    P = state.P
    P[..., sl, :] = J @ P[..., sl, :]
    P[..., :, sl] = P[..., :, sl] @ np.swapaxes(J, -1, -2)
