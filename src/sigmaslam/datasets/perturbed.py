"""A scan dataset whose odometry is made by perturbing its reference poses (for evaluation).

Real sequences often come with good poses but no odometry of their own (an RGB-D sequence with
motion-capture truth, the Kinect frames with their reference poses). To evaluate SLAM on them, the
reference poses ``T_k`` are taken as the truth and an odometry is synthesized from them: the true
relative motions ``U_k = T_{k-1}⁻¹ T_k`` are corrupted by the odometry error model of the synthetic
campus (:class:`~sigmaslam.datasets.odometry_errors.OdometryErrorModel`: biased, drifting and
heavy-tailed, like a real odometer) and dead-reckoned from ``T_0``. The scans are unchanged; the
same ``seed`` gives the same odometry.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..errors import ParameterError
from ..geometry import integrate_increments, odometry_increments
from .odometry_errors import OdometryErrorModel
from .odometry_sources import WithOdometry

Array = NDArray[np.float64]

__all__ = ["PerturbedOdometry", "perturbed_odometry"]


def perturbed_odometry(truth: Array, model: OdometryErrorModel, rng: np.random.Generator) -> Array:
    """Dead-reckoned odometry poses ``T̃_k = T̃_{k-1} Ũ_k`` from ``T̃_0 = T_0``, with ``Ũ`` the
    model's corruption of the true increments ``U_k = T_{k-1}⁻¹ T_k`` of ``truth`` ``(K, 4, 4)``."""
    truth = np.asarray(truth, dtype=float)
    if truth.ndim != 3 or truth.shape[1:] != (4, 4) or len(truth) == 0:
        raise ParameterError(f"reference poses must be (K, 4, 4) with K ≥ 1, got {truth.shape}")
    if len(truth) == 1:
        return truth.copy()
    return integrate_increments(truth[0], model.corrupt(odometry_increments(truth), rng))


class PerturbedOdometry(WithOdometry):
    """``dataset`` with its reference poses as ground truth and a synthesized odometry.

    The reference poses are the dataset's ground truth if it has one, else its odometry poses (a
    folder whose only poses are reference poses). Indexing, iteration and ``len`` are the dataset's;
    each scan's ``odometry_pose`` is replaced.
    """

    def __init__(self, dataset, seed: int, model: OdometryErrorModel | None = None):
        self.seed = int(seed)
        self.model = model or OdometryErrorModel()
        truth = getattr(dataset, "ground_truth", None)
        reference = truth if truth is not None else dataset.odometry_poses
        self._truth = np.asarray(reference, dtype=float)
        odometry = perturbed_odometry(self._truth, self.model, np.random.default_rng(self.seed))
        super().__init__(dataset, odometry, f"perturbed, seed {self.seed}")
        self.name = f"{getattr(dataset, 'name', 'dataset')} (odometry perturbed, seed {self.seed})"

    @property
    def ground_truth(self) -> Array:
        return self._truth.copy()
