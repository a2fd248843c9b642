"""What a SLAM step observes and predicts: the inputs of association (paper §3.3, eqs 21 and 24).

* :class:`Control` — one motion input ``u`` with its noise ``Q`` (eq 22);
* :class:`Measurements` — the measurements ``z`` of one step with their noise ``R``, and optionally
  their identities (known association) and the features they came from (plane segments);
* :class:`PredictedObservations` — the candidate landmarks of a step, their predicted measurements
  ``ẑ_j = h(x̂_v, x̂_m,j)`` and joint covariance ``C = H P Hᵀ`` (no ``R``), at the predicted vehicle;
* :class:`LandmarkKeys` — the landmark ids of the state and, for known association, the key (the
  dataset's id) each was created from.

All arrays follow the engine's layout (``docs/architecture.md``): a leading batch axis ``B`` is
allowed on ``z`` (``(B, m, k)``) when the state is batched and the identities are the same in
every problem.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

__all__ = ["Control", "LandmarkKeys", "Measurements", "PredictedObservations"]


@dataclass
class Control:
    """One prediction: control ``u`` with noise covariance ``Q`` (eq 22), and optionally the motion
    model to use for it (a model of the same state layout, e.g. one integration step of another
    length) and an additive process noise."""

    u: Array
    Q: Array
    motion: Any = None
    additive_noise: Array | None = None


@dataclass
class Measurements:
    """The measurements of one step.

    Attributes:
        z: ``(m, k)`` measurements (batched ``(B, m, k)``).
        R: ``(k, k)`` shared noise or ``(m, k, k)`` per measurement (batched ``(B, m, k, k)``).
        keys: the dataset's identity of each measurement (known association), or None.
        features: what each measurement was computed from (e.g. the plane segments, for their
            extents), or None.
        stamp: the step's scan index or time (for the map's bookkeeping).
    """

    z: Array
    R: Array
    keys: Sequence[Hashable] | None = None
    features: Sequence[Any] | None = None
    stamp: int | float = 0

    def __len__(self) -> int:
        return int(np.shape(self.z)[-2]) if np.ndim(self.z) >= 2 else 0

    def select(self, indices: Sequence[int]) -> tuple[Array, Array]:
        """``z`` and ``R`` of the measurements ``indices`` (``R`` per measurement if it was)."""
        idx = list(indices)
        z = np.asarray(self.z)[..., idx, :]
        R = np.asarray(self.R)
        return z, (R[..., idx, :, :] if R.ndim >= 3 else R)


@dataclass
class PredictedObservations:
    """The candidates of a step: ids, predicted measurements ``ẑ (L, k)`` and their joint covariance
    ``C (L·k, L·k)`` without ``R`` (None when the associator does not need them), the candidates'
    means ``(L, n_m)``, the predicted vehicle mean and its covariance."""

    ids: list[int]
    zhat: Array | None = None
    C: Array | None = None
    landmarks: Array | None = None
    vehicle: Array | None = None
    vehicle_cov: Array | None = None


@dataclass
class LandmarkKeys:
    """Landmark ids (0, 1, 2, … in order of creation) and the key each was created from.

    With known association the key is the dataset's landmark id; with data-driven association the
    landmarks have no key (None).
    """

    keys: list[Hashable | None] = field(default_factory=list)
    _index: dict[Hashable, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.keys)

    def allocate(self, keys: Sequence[Hashable | None]) -> list[int]:
        """New ids for landmarks created from ``keys`` (None: no key)."""
        first = len(self.keys)
        for offset, key in enumerate(keys):
            self.keys.append(key)
            if key is not None:
                self._index[key] = first + offset
        return list(range(first, first + len(keys)))

    def id_of(self, key: Hashable) -> int | None:
        """The landmark created from ``key`` (None if there is none)."""
        return self._index.get(key)

    def key_of(self, lid: int) -> Hashable | None:
        return self.keys[lid]
