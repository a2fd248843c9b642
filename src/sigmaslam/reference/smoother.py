"""The batch and incremental smoothing reference with GTSAM: the same problem, all of it at once.

Planar 3D (:func:`solve_planar`): variables ``x_k`` (``Pose3``, one per scan) and ``l_j``
(``OrientedPlane3``, one per landmark); factors

    PriorFactorPose3(x₀; T₀, J P₀ Jᵀ)                          the filter's initial pose and P₀
    BetweenFactorPose3(x_{k−1}, x_k; ΔT_k, J Q_k Jᵀ)            odometry, eq 22 noise in tangent space
    OrientedPlane3Factor(x_k, l_j; z, B₄ᵀ R B₄)                 eq 31, the same n_L = Rᵀn_W, d_L = d_W + n_Wᵀp

(:mod:`sigmaslam.reference.tangent` for the covariance maps).

The graph's pose variables are the vehicle poses with a fixed rotation ``S`` of the body frame,
``x'_k = T_k S`` (so ``z' = [Sᵀn_L, d_L]``, ``ΔT' = S⁻¹ΔT S``, tangent covariances rotated by
``blockdiag(Sᵀ, Sᵀ)``; results are turned back with ``T = x' Sᵀ``). This is an exact change of
coordinates, needed because ``OrientedPlane3Factor`` takes its 2 normal-error coordinates in the
tangent basis of ``Unit3``, which is built from the normal's smallest component: for the ground,
seen almost exactly along the sensor's z axis, the x and y components are both near 0 and the
basis jumps by 90° between iterations, so an anisotropic noise model makes the cost discontinuous
(Levenberg-Marquardt then stalls). In the rotated frame the usual normals (up, horizontal) are far
from such ties.

``batch`` minimizes the sum of all squared whitened errors with Levenberg-Marquardt from the
initial values (the filter's estimates); ``isam2`` adds scan k's factors to an iSAM2 smoother one
scan at a time (new pose initialized by composing the odometry with the current estimate, new
planes from their first measurement, eq 32) and times each step; its estimate of pose k right
after step k is the *online* (causal) estimate.

2D (:func:`solve_2d`): ``Pose2`` poses, ``Point2`` landmarks, ``BetweenFactorPose2`` increments and
``BearingRangeFactor2D`` range-bearing observations; the same two solvers.

Robust option (:class:`RobustKernel`): the measurement factors (range-bearing, planes) get GTSAM's
``noiseModel.Robust`` around their Gaussian model, an M-estimator (Huber, Cauchy or Tukey) of the
Mahalanobis norm ``r = ‖R^{-1/2} e‖`` of each factor's whitened error, with its threshold ``k`` in
those σ units: the cost ``½r²`` becomes ``ρ(r)`` (Huber: ``½r²`` for ``r ≤ k``, ``k r − ½k²``
beyond), so a measurement far off its prediction pulls with a bounded force. The prior and the
odometry stay Gaussian. Levenberg-Marquardt then solves the iteratively reweighted problem.

GTSAM is imported lazily (:func:`gtsam_module`): without it a :class:`~sigmaslam.errors.MissingExtraError`
names the extra to install.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..errors import ParameterError, require
from ..geometry import make_pose, pose_to_state, rpy_to_matrix
from .problem import Planar2DProblem, PlanarProblem, plane_in_world
from .tangent import (
    manifold_tangent_covariance,
    plane_tangent_covariance,
    pose2_tangent_covariance,
    pose3_tangent_covariance,
)

Array = NDArray[np.float64]

SOLVERS = ("batch", "isam2")
#: variance added to every tangent covariance (keeps singular increments, e.g. a unicycle that
#: cannot slide sideways, usable as a Gaussian noise model)
COVARIANCE_FLOOR = 1e-12


#: the M-estimators of :class:`RobustKernel` and their default thresholds ``k`` (in σ): the usual
#: 95 %-efficiency constants at the normal for a scalar residual
ROBUST_KINDS = {"huber": 1.345, "cauchy": 2.3849, "tukey": 4.6851}


@dataclass(frozen=True)
class RobustKernel:
    """An M-estimator for the measurement factors: ``kind`` (``huber``, ``cauchy``, ``tukey``) and
    its threshold ``k`` in units of the factor's σ (``None``: the kind's default of
    :data:`ROBUST_KINDS`, 1.345 for Huber). Applied by GTSAM to the norm of the whole whitened
    error of a factor (both components of a range-bearing factor together)."""

    kind: str = "huber"
    k: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in ROBUST_KINDS:
            raise ParameterError(f"robust kernel must be one of {', '.join(ROBUST_KINDS)}, got {self.kind!r}")
        if self.k is not None and not (np.isfinite(self.k) and self.k > 0):
            raise ParameterError(f"robust threshold k must be a positive number (in σ), got {self.k}")

    @property
    def threshold(self) -> float:
        """``k`` in σ units."""
        return float(ROBUST_KINDS[self.kind] if self.k is None else self.k)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "k": self.threshold}

    def wrap(self, gtsam, base):
        """``noiseModel.Robust`` of this M-estimator around the Gaussian model ``base``."""
        make = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
                "tukey": gtsam.noiseModel.mEstimator.Tukey}[self.kind]
        return gtsam.noiseModel.Robust.Create(make.Create(self.threshold), base)


def _measurement_noise(gtsam, covariance: Array, robust: RobustKernel | None):
    base = _gaussian(gtsam, covariance)
    return base if robust is None else robust.wrap(gtsam, base)


def gtsam_module():
    """The ``gtsam`` module, or a one-line :class:`MissingExtraError` naming the ``gtsam`` extra."""
    return require("gtsam", "gtsam", "the batch reference")


@dataclass
class SmoothingResult:
    """What a solver produced.

    Attributes:
        solver: ``batch`` or ``isam2``.
        poses: ``(T, 4, 4)`` (3D) or ``(T, 3)`` ``[x, y, θ]`` (2D) smoothed poses.
        landmarks: id → ``[n_W, d_W]`` (3D) or ``[x, y]`` (2D).
        online_poses: isam2 only: pose k as estimated right after step k (causal, like a filter).
        step_seconds: isam2 only: ``(T,)`` time of each update (incl. the online estimate).
        seconds: total solve time (graph building included).
        initial_error, final_error: ``½ Σ ‖whitened error‖²`` before and after (batch: LM's).
        iterations: LM iterations (batch), or the number of iSAM2 updates.
        n_factors: factors in the graph.
    """

    solver: str
    poses: Array
    landmarks: dict
    seconds: float
    initial_error: float
    final_error: float
    iterations: int
    n_factors: int
    online_poses: Array | None = None
    step_seconds: Array | None = field(default=None, repr=False)


#: the fixed body-frame rotation S of the graph's pose variables (see the module docstring)
BODY_ROTATION = rpy_to_matrix(np.array([0.6, 0.4, 0.3]))
_S4 = make_pose(BODY_ROTATION, np.zeros(3))
_S6 = np.kron(np.eye(2), BODY_ROTATION)


def to_graph_frame(T: Array) -> Array:
    """``T S``: a vehicle pose as the graph's pose variable."""
    return np.asarray(T, dtype=float) @ _S4


def from_graph_frame(T: Array) -> Array:
    """``x' Sᵀ``: a graph pose variable back to the vehicle pose."""
    return np.asarray(T, dtype=float) @ _S4.T


def _rotate_tangent(C: Array) -> Array:
    return _S6.T @ C @ _S6


def _gaussian(gtsam, covariance: Array):
    C = np.asarray(covariance, dtype=float) + COVARIANCE_FLOOR * np.eye(len(covariance))
    return gtsam.noiseModel.Gaussian.Covariance(C)


def _pose3(gtsam, T: Array):
    return gtsam.Pose3(np.asarray(T, dtype=float))


def _plane3(gtsam, m: Array):
    n = np.asarray(m[:3], dtype=float)
    return gtsam.OrientedPlane3(gtsam.Unit3(n / np.linalg.norm(n)), float(m[3]))


def _plane_vector(plane) -> Array:
    return np.asarray(plane.planeCoefficients(), dtype=float)


def _planar_factors(gtsam, problem: PlanarProblem, robust: RobustKernel | None = None):
    """Per scan k, the list of factors whose newest pose is x_k (prior/odometry and plane factors)."""
    X, L = gtsam.symbol_shorthand.X, gtsam.symbol_shorthand.L
    by_scan: list[list] = [[] for _ in range(problem.n_poses)]
    if problem.prior_on_tangent:
        P0 = manifold_tangent_covariance(problem.prior_pose, problem.prior_covariance)
    else:
        P0 = pose3_tangent_covariance(_state(problem.prior_pose), problem.prior_covariance)
    by_scan[0].append(gtsam.PriorFactorPose3(X(0), _pose3(gtsam, to_graph_frame(problem.prior_pose)),
                                             _gaussian(gtsam, _rotate_tangent(P0))))
    Qt = pose3_tangent_covariance(problem.odometry_u, problem.odometry_covariance)
    for k in range(1, problem.n_poses):
        dT = _S4.T @ problem.odometry[k - 1] @ _S4
        by_scan[k].append(gtsam.BetweenFactorPose3(X(k - 1), X(k), _pose3(gtsam, dT),
                                                   _gaussian(gtsam, _rotate_tangent(Qt[k - 1]))))
    S = BODY_ROTATION
    S4 = np.eye(4)
    S4[:3, :3] = S
    for k, lid, z, R in zip(problem.plane_scan, problem.plane_landmark, problem.plane_z, problem.plane_noise):
        n = S.T @ z[:3]
        n = n / np.linalg.norm(n)
        R3 = plane_tangent_covariance(gtsam.Unit3(n).basis(), S4.T @ R @ S4)
        by_scan[int(k)].append(gtsam.OrientedPlane3Factor(np.concatenate([n, [z[3]]]),
                                                          _measurement_noise(gtsam, R3, robust),
                                                          X(int(k)), L(int(lid))))
    return by_scan


def _state(T: Array) -> Array:
    return pose_to_state(np.asarray(T, dtype=float))


def solve_planar(problem: PlanarProblem, solver: str = "batch", max_iterations: int = 100,
                 robust: RobustKernel | None = None) -> SmoothingResult:
    """Solve a :class:`PlanarProblem` with ``batch`` Levenberg-Marquardt or incremental ``isam2``
    (``robust``: an M-estimator on the plane factors)."""
    gtsam = gtsam_module()
    if solver not in SOLVERS:
        raise ParameterError(f"unknown solver {solver!r}: choose {', '.join(SOLVERS)}")
    if problem.n_poses == 0:
        raise ParameterError("the problem has no poses")
    X, L = gtsam.symbol_shorthand.X, gtsam.symbol_shorthand.L
    t0 = time.perf_counter()
    by_scan = _planar_factors(gtsam, problem, robust)
    n_factors = sum(len(f) for f in by_scan)
    landmark_ids = sorted({int(j) for j in problem.plane_landmark})
    full_graph = _graph(gtsam, by_scan)
    init = gtsam.Values()
    for k, T in enumerate(problem.initial_poses):
        init.insert(X(k), _pose3(gtsam, to_graph_frame(T)))
    for j in landmark_ids:
        init.insert(L(j), _plane3(gtsam, problem.initial_landmarks[j]))

    def read(estimate) -> tuple[Array, dict]:
        poses = from_graph_frame(np.array([estimate.atPose3(X(k)).matrix() for k in range(problem.n_poses)]))
        return poses, {j: _plane_vector(estimate.atOrientedPlane3(L(j))) for j in landmark_ids}

    if solver == "batch":
        estimate, iterations = _levenberg_marquardt(gtsam, full_graph, init, max_iterations)
        seconds = time.perf_counter() - t0
        poses, lms = read(estimate)
        return SmoothingResult("batch", poses, lms, seconds, float(full_graph.error(init)),
                               float(full_graph.error(estimate)), iterations, n_factors)
    # incremental: one iSAM2 update per scan
    isam = _isam2(gtsam)
    first_z = {}
    for k, lid, z in zip(problem.plane_scan, problem.plane_landmark, problem.plane_z):
        first_z.setdefault(int(lid), (int(k), z))
    known: set[int] = set()
    online = np.empty((problem.n_poses, 4, 4))
    steps = np.empty(problem.n_poses)
    current = np.asarray(problem.prior_pose, dtype=float)  # vehicle pose T (not the graph's T S)
    for k in range(problem.n_poses):
        s0 = time.perf_counter()
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        if k > 0:
            current = current @ problem.odometry[k - 1]
        values.insert(X(k), _pose3(gtsam, to_graph_frame(current)))
        for f in by_scan[k]:
            graph.add(f)
        new = [j for j, (kk, _) in first_z.items() if kk == k and j not in known]
        for j in new:
            values.insert(L(j), _plane3(gtsam, plane_in_world(current, first_z[j][1])))
            known.add(j)
        isam.update(graph, values)
        current = from_graph_frame(isam.calculateEstimatePose3(X(k)).matrix())
        steps[k] = time.perf_counter() - s0
        online[k] = current
    estimate = isam.calculateEstimate()
    seconds = time.perf_counter() - t0
    poses, lms = read(estimate)
    return SmoothingResult("isam2", poses, lms, seconds, float(full_graph.error(init)),
                           float(full_graph.error(estimate)), problem.n_poses, n_factors, online, steps)


def _graph(gtsam, factors_by_step: list[list]):
    """All factors in one graph, in step order."""
    graph = gtsam.NonlinearFactorGraph()
    for factors in factors_by_step:
        for f in factors:
            graph.add(f)
    return graph


def _levenberg_marquardt(gtsam, graph, init, max_iterations: int) -> tuple[object, int]:
    """The batch solution from ``init`` and the iterations it took (tolerances 1e-10 relative,
    1e-12 absolute)."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(1e-12)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, init, params)
    estimate = optimizer.optimize()
    return estimate, int(optimizer.iterations())


def _isam2(gtsam):
    """iSAM2 relinearizing every update above a 0.01 threshold."""
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(0.01)
    params.relinearizeSkip = 1
    return gtsam.ISAM2(params)


def _pose2(gtsam, x: Array):
    return gtsam.Pose2(float(x[0]), float(x[1]), float(x[2]))


def _compose2(a: Array, b: Array) -> Array:
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def _factors_2d(gtsam, problem: Planar2DProblem, robust: RobustKernel | None = None):
    X, L = gtsam.symbol_shorthand.X, gtsam.symbol_shorthand.L
    names = sorted(set(problem.obs_landmark))
    index = {name: j for j, name in enumerate(names)}
    by_pose: list[list] = [[] for _ in range(problem.n_poses)]
    P0 = pose2_tangent_covariance(problem.prior_pose, problem.prior_covariance)  # world → pose frame
    by_pose[0].append(gtsam.PriorFactorPose2(X(0), _pose2(gtsam, problem.prior_pose), _gaussian(gtsam, P0)))
    Ct = pose2_tangent_covariance(problem.increments, problem.increment_covariance)
    for k in range(1, problem.n_poses):
        by_pose[k].append(gtsam.BetweenFactorPose2(X(k - 1), X(k), _pose2(gtsam, problem.increments[k - 1]),
                                                   _gaussian(gtsam, Ct[k - 1])))
    Rn = np.asarray(problem.obs_noise, dtype=float)
    noise = _measurement_noise(gtsam, Rn[::-1, ::-1], robust)  # BearingRange's error is [bearing, range]
    for k, name, z in zip(problem.obs_pose, problem.obs_landmark, problem.obs_z):
        by_pose[int(k)].append(gtsam.BearingRangeFactor2D(X(int(k)), L(index[name]), gtsam.Rot2(float(z[1])),
                                                          float(z[0]), noise))
    return by_pose, names, index


def _point_from(x: Array, z: Array) -> Array:
    a = x[2] + z[1]
    return np.array([x[0] + z[0] * np.cos(a), x[1] + z[0] * np.sin(a)])


def solve_2d(problem: Planar2DProblem, solver: str = "batch", max_iterations: int = 100,
             robust: RobustKernel | None = None) -> SmoothingResult:
    """Solve a :class:`Planar2DProblem` with ``batch`` Levenberg-Marquardt or incremental ``isam2``
    (``robust``: an M-estimator on the range-bearing factors)."""
    gtsam = gtsam_module()
    if solver not in SOLVERS:
        raise ParameterError(f"unknown solver {solver!r}: choose {', '.join(SOLVERS)}")
    X, L = gtsam.symbol_shorthand.X, gtsam.symbol_shorthand.L
    t0 = time.perf_counter()
    by_pose, names, index = _factors_2d(gtsam, problem, robust)
    n_factors = sum(len(f) for f in by_pose)

    def read(estimate) -> tuple[Array, dict]:
        poses = np.array([[p.x(), p.y(), p.theta()] for p in
                          (estimate.atPose2(X(k)) for k in range(problem.n_poses))])
        return poses, {n: np.asarray(estimate.atPoint2(L(index[n])), dtype=float) for n in names}

    init = gtsam.Values()
    for k, x in enumerate(problem.initial_poses):
        init.insert(X(k), _pose2(gtsam, x))
    for n in names:
        init.insert(L(index[n]), np.asarray(problem.initial_landmarks[n], dtype=float))
    full = _graph(gtsam, by_pose)
    if solver == "batch":
        estimate, iterations = _levenberg_marquardt(gtsam, full, init, max_iterations)
        seconds = time.perf_counter() - t0
        poses, lms = read(estimate)
        return SmoothingResult("batch", poses, lms, seconds, float(full.error(init)),
                               float(full.error(estimate)), iterations, n_factors)
    isam = _isam2(gtsam)
    seen: set[str] = set()
    online = np.empty((problem.n_poses, 3))
    steps = np.empty(problem.n_poses)
    current = np.asarray(problem.prior_pose, dtype=float)
    obs_by_pose: dict[int, list[int]] = {}
    for i, k in enumerate(problem.obs_pose):
        obs_by_pose.setdefault(int(k), []).append(i)
    for k in range(problem.n_poses):
        s0 = time.perf_counter()
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if k > 0:
            current = _compose2(current, problem.increments[k - 1])
        values.insert(X(k), _pose2(gtsam, current))
        for f in by_pose[k]:
            graph.add(f)
        for i in obs_by_pose.get(k, []):
            name = problem.obs_landmark[i]
            if name not in seen:
                seen.add(name)
                values.insert(L(index[name]), _point_from(current, problem.obs_z[i]))
        isam.update(graph, values)
        p = isam.calculateEstimatePose2(X(k))
        current = np.array([p.x(), p.y(), p.theta()])
        steps[k] = time.perf_counter() - s0
        online[k] = current
    estimate = isam.calculateEstimate()
    seconds = time.perf_counter() - t0
    poses, lms = read(estimate)
    return SmoothingResult("isam2", poses, lms, seconds, float(full.error(init)), float(full.error(estimate)),
                           problem.n_poses, n_factors, online, steps)


__all__ = ["ROBUST_KINDS", "SOLVERS", "RobustKernel", "SmoothingResult", "gtsam_module", "solve_2d",
           "solve_planar"]
