"""The SLAM state: a vehicle block followed by landmark blocks of any size (paper eq 20).

``x = [x_v, x_m1, x_m2, ...]`` with covariance ``P``; each landmark has a stable id and a slice of
the state. A block on a manifold (:mod:`sigmaslam.slam.manifolds`) stores its mean in more numbers
than its covariance has dimensions (a pose as ``[p, q]``, 7 numbers, with a 6-D tangent covariance;
a plane as ``[n, d]``, 4 numbers, 3-D): the state then keeps two layouts, the *mean* slices of ``x``
(:meth:`SlamState.landmark_slice`) and the *tangent* slices of ``P``
(:meth:`SlamState.landmark_tangent_slice`, :meth:`SlamState.indices`). For vector-space blocks the two
coincide. Storage grows geometrically (capacity doubles), so appending a landmark costs O(n·n_m)
amortized instead of an O(n²) copy. ``x`` and ``P`` are views of the used part of the buffers and
may be updated in place. A leading batch axis ``B`` holds independent problems (Monte Carlo runs)
that share the landmark layout.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError

Array = NDArray[np.float64]


class SlamState:
    """Mean and covariance over vehicle + landmarks, with the landmark id → slice layout."""

    def __init__(self, x: ArrayLike, P: ArrayLike, vehicle_size: int | None = None,
                 vehicle_tangent_size: int | None = None):
        x = np.array(x, dtype=float)
        P = np.array(P, dtype=float)
        nt = P.shape[-1] if P.ndim else 0
        if (x.ndim not in (1, 2) or P.shape != (*x.shape[:-1], nt, nt)
                or (nt != x.shape[-1] and vehicle_size is None)):
            raise ParameterError(f"state of shape {x.shape} and covariance of shape {P.shape} do not match")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
            raise ParameterError("initial state or covariance contains NaN or Inf")
        self.vehicle_size = int(x.shape[-1] if vehicle_size is None else vehicle_size)
        self.vehicle_tangent_size = int(
            self.vehicle_size - (x.shape[-1] - nt) if vehicle_tangent_size is None else vehicle_tangent_size)
        self._lead = x.shape[:-1]
        self._n = x.shape[-1]
        self._nt = nt
        cap = max(16, 2 * self._n)
        self._x = np.zeros((*self._lead, cap))
        self._P = np.zeros((*self._lead, cap, cap))
        self._x[..., : self._n] = x
        self._P[..., : self._nt, : self._nt] = P
        self._slices: dict[int, slice] = {}
        self._tslices: dict[int, slice] = {}

    @classmethod
    def initial(cls, x_vehicle: ArrayLike, P_vehicle: ArrayLike) -> SlamState:
        """A state holding only the vehicle (no landmarks yet); ``P_vehicle`` may have fewer
        dimensions than ``x_vehicle`` has numbers (a mean on a manifold, a tangent covariance)."""
        x_vehicle = np.asarray(x_vehicle, dtype=float)
        return cls(x_vehicle, P_vehicle, vehicle_size=x_vehicle.shape[-1])

    # --- views -----------------------------------------------------------------------------
    @property
    def x(self) -> Array:
        """State mean, ``(n,)`` or ``(B, n)`` (a view: in-place updates change the state)."""
        return self._x[..., : self._n]

    @property
    def P(self) -> Array:
        """State covariance, ``(n_t, n_t)`` or ``(B, n_t, n_t)`` (a view; ``n_t`` the tangent dimension)."""
        return self._P[..., : self._nt, : self._nt]

    @property
    def dim(self) -> int:
        """Numbers in the mean ``x``."""
        return self._n

    @property
    def tangent_dim(self) -> int:
        """Dimension of the covariance ``P`` (equal to :attr:`dim` when every block is a vector space)."""
        return self._nt

    @property
    def batch_size(self) -> int | None:
        return self._lead[0] if self._lead else None

    @property
    def vehicle(self) -> Array:
        """Vehicle mean ``x_v``."""
        return self.x[..., : self.vehicle_size]

    @property
    def vehicle_cov(self) -> Array:
        """Vehicle covariance ``P_vv``."""
        nv = self.vehicle_tangent_size
        return self.P[..., :nv, :nv]

    # --- landmarks ---------------------------------------------------------------------------
    @property
    def landmark_ids(self) -> list[int]:
        return list(self._slices)

    @property
    def n_landmarks(self) -> int:
        return len(self._slices)

    def has(self, lid: int) -> bool:
        return lid in self._slices

    def landmark_slice(self, lid: int) -> slice:
        try:
            return self._slices[lid]
        except KeyError:
            raise ParameterError(f"no landmark with id {lid} in the state") from None

    def landmark_tangent_slice(self, lid: int) -> slice:
        """The rows and columns of landmark ``lid`` in ``P`` (its mean slice for a vector-space block
        laid out without a tangent slice of its own)."""
        sl = self.landmark_slice(lid)
        return self._tslices.get(lid, sl)

    def landmark_size(self, lid: int) -> int:
        """Numbers in landmark ``lid``'s mean."""
        sl = self.landmark_slice(lid)
        return sl.stop - sl.start

    def landmark_tangent_size(self, lid: int) -> int:
        """Dimension of landmark ``lid``'s covariance block."""
        sl = self.landmark_tangent_slice(lid)
        return sl.stop - sl.start

    def landmark(self, lid: int) -> Array:
        """Mean of landmark ``lid``."""
        return self.x[..., self.landmark_slice(lid)]

    def landmark_cov(self, lid: int) -> Array:
        sl = self.landmark_tangent_slice(lid)
        return self.P[..., sl, sl]

    def vehicle_indices(self) -> NDArray[np.intp]:
        """Covariance indices of the vehicle."""
        return np.arange(self.vehicle_tangent_size)

    def indices(self, ids: Iterable[int], with_vehicle: bool = True) -> NDArray[np.intp]:
        """Covariance indices (rows of ``P``) of the vehicle (optionally) followed by the blocks of
        landmarks ``ids`` (the indices of ``x`` too when every block is a vector space)."""
        parts = [np.arange(self.vehicle_tangent_size)] if with_vehicle else []
        for lid in ids:
            sl = self.landmark_tangent_slice(lid)
            parts.append(np.arange(sl.start, sl.stop))
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.intp)

    def append(self, lid: int, y: ArrayLike, Pyy: ArrayLike, Pxy: ArrayLike) -> None:
        """Add landmark ``lid`` with mean ``y``, covariance ``P_yy`` and cross-covariance ``P_xy``
        to the existing state (eq 26's result)."""
        if lid in self._slices:
            raise ParameterError(f"landmark id {lid} is already in the state")
        y = np.asarray(y, dtype=float)
        Pyy = np.asarray(Pyy, dtype=float)
        k, kt = y.shape[-1], Pyy.shape[-1]
        n, nt = self._n, self._nt
        if n + k > self._x.shape[-1]:
            x_new = np.zeros((*self._lead, max(2 * self._x.shape[-1], n + k)))
            x_new[..., :n] = self.x
            self._x = x_new
        if nt + kt > self._P.shape[-1]:
            cap = max(2 * self._P.shape[-1], nt + kt)
            P_new = np.zeros((*self._lead, cap, cap))
            P_new[..., :nt, :nt] = self.P
            self._P = P_new
        self._x[..., n : n + k] = y
        self._P[..., nt : nt + kt, nt : nt + kt] = Pyy
        self._P[..., :nt, nt : nt + kt] = Pxy
        self._P[..., nt : nt + kt, :nt] = np.swapaxes(np.asarray(Pxy), -1, -2)
        self._slices[lid] = slice(n, n + k)
        self._tslices[lid] = slice(nt, nt + kt)
        self._n = n + k
        self._nt = nt + kt

    def remove(self, lid: int) -> None:
        """Drop landmark ``lid`` (marginalization: delete its rows and columns)."""
        sl, tsl = self.landmark_slice(lid), self.landmark_tangent_slice(lid)
        keep = np.r_[0 : sl.start, sl.stop : self._n]
        tkeep = np.r_[0 : tsl.start, tsl.stop : self._nt]
        x = self.x[..., keep]
        P = self.P[..., tkeep[:, None], tkeep[None, :]]
        k, kt = sl.stop - sl.start, tsl.stop - tsl.start
        del self._slices[lid]
        self._tslices.pop(lid, None)
        for slices, gone, size in ((self._slices, sl, k), (self._tslices, tsl, kt)):
            for other, osl in list(slices.items()):
                if osl.start >= gone.stop:
                    slices[other] = slice(osl.start - size, osl.stop - size)
        self._n -= k
        self._nt -= kt
        self._x[..., : self._n] = x
        self._P[..., : self._nt, : self._nt] = P

    def copy(self) -> SlamState:
        new = SlamState(self.x, self.P, self.vehicle_size, self.vehicle_tangent_size)
        new._slices = dict(self._slices)
        new._tslices = dict(self._tslices)
        return new

    def __repr__(self) -> str:
        b = "" if self.batch_size is None else f", batch={self.batch_size}"
        return (f"SlamState(dim={self.dim}, tangent_dim={self.tangent_dim}, vehicle={self.vehicle_size}, "
                f"landmarks={self.n_landmarks}{b})")
