"""The SLAM state: a vehicle block followed by landmark blocks of any size (paper eq 20).

``x = [x_v, x_m1, x_m2, ...]`` with covariance ``P``; each landmark has a stable id and a slice of
the state. Storage grows geometrically (capacity doubles), so appending a landmark costs O(n·n_m)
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

    def __init__(self, x: ArrayLike, P: ArrayLike, vehicle_size: int | None = None):
        x = np.array(x, dtype=float)
        P = np.array(P, dtype=float)
        if x.ndim not in (1, 2) or P.shape != (*x.shape, x.shape[-1]):
            raise ParameterError(f"state of shape {x.shape} and covariance of shape {P.shape} do not match")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
            raise ParameterError("initial state or covariance contains NaN or Inf")
        self.vehicle_size = int(x.shape[-1] if vehicle_size is None else vehicle_size)
        self._lead = x.shape[:-1]
        self._n = x.shape[-1]
        cap = max(16, 2 * self._n)
        self._x = np.zeros((*self._lead, cap))
        self._P = np.zeros((*self._lead, cap, cap))
        self._x[..., : self._n] = x
        self._P[..., : self._n, : self._n] = P
        self._slices: dict[int, slice] = {}

    @classmethod
    def initial(cls, x_vehicle: ArrayLike, P_vehicle: ArrayLike) -> SlamState:
        """A state holding only the vehicle (no landmarks yet)."""
        return cls(x_vehicle, P_vehicle)

    # --- views -----------------------------------------------------------------------------
    @property
    def x(self) -> Array:
        """State mean, ``(n,)`` or ``(B, n)`` (a view: in-place updates change the state)."""
        return self._x[..., : self._n]

    @property
    def P(self) -> Array:
        """State covariance, ``(n, n)`` or ``(B, n, n)`` (a view)."""
        return self._P[..., : self._n, : self._n]

    @property
    def dim(self) -> int:
        return self._n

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
        return self.P[..., : self.vehicle_size, : self.vehicle_size]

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

    def landmark_size(self, lid: int) -> int:
        sl = self.landmark_slice(lid)
        return sl.stop - sl.start

    def landmark(self, lid: int) -> Array:
        """Mean of landmark ``lid``."""
        return self.x[..., self.landmark_slice(lid)]

    def landmark_cov(self, lid: int) -> Array:
        sl = self.landmark_slice(lid)
        return self.P[..., sl, sl]

    def vehicle_indices(self) -> NDArray[np.intp]:
        return np.arange(self.vehicle_size)

    def indices(self, ids: Iterable[int], with_vehicle: bool = True) -> NDArray[np.intp]:
        """State indices of the vehicle (optionally) followed by the blocks of landmarks ``ids``."""
        parts = [np.arange(self.vehicle_size)] if with_vehicle else []
        for lid in ids:
            sl = self.landmark_slice(lid)
            parts.append(np.arange(sl.start, sl.stop))
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.intp)

    def append(self, lid: int, y: ArrayLike, Pyy: ArrayLike, Pxy: ArrayLike) -> None:
        """Add landmark ``lid`` with mean ``y``, covariance ``P_yy`` and cross-covariance ``P_xy``
        to the existing state (eq 26's result)."""
        if lid in self._slices:
            raise ParameterError(f"landmark id {lid} is already in the state")
        y = np.asarray(y, dtype=float)
        k = y.shape[-1]
        n = self._n
        if n + k > self._x.shape[-1]:
            cap = max(2 * self._x.shape[-1], n + k)
            x_new = np.zeros((*self._lead, cap))
            P_new = np.zeros((*self._lead, cap, cap))
            x_new[..., :n] = self.x
            P_new[..., :n, :n] = self.P
            self._x, self._P = x_new, P_new
        self._x[..., n : n + k] = y
        self._P[..., n : n + k, n : n + k] = Pyy
        self._P[..., :n, n : n + k] = Pxy
        self._P[..., n : n + k, :n] = np.swapaxes(np.asarray(Pxy), -1, -2)
        self._slices[lid] = slice(n, n + k)
        self._n = n + k

    def remove(self, lid: int) -> None:
        """Drop landmark ``lid`` (marginalization: delete its rows and columns)."""
        sl = self.landmark_slice(lid)
        keep = np.r_[0 : sl.start, sl.stop : self._n]
        x = self.x[..., keep]
        P = self.P[..., keep[:, None], keep[None, :]]
        k = sl.stop - sl.start
        del self._slices[lid]
        for other, osl in list(self._slices.items()):
            if osl.start >= sl.stop:
                self._slices[other] = slice(osl.start - k, osl.stop - k)
        self._n -= k
        self._x[..., : self._n] = x
        self._P[..., : self._n, : self._n] = P

    def copy(self) -> SlamState:
        new = SlamState(self.x, self.P, self.vehicle_size)
        new._slices = dict(self._slices)
        return new

    def __repr__(self) -> str:
        b = "" if self.batch_size is None else f", batch={self.batch_size}"
        return f"SlamState(dim={self.dim}, vehicle={self.vehicle_size}, landmarks={self.n_landmarks}{b})"
