"""A batch smoothing reference (GTSAM) for the filters: how far is a filter from the optimum?

The same problem the filter solved recursively (its odometry, its measurements with their noise,
its association decisions) is solved as one nonlinear least-squares problem over all poses and
landmarks (Levenberg-Marquardt from the filter's own estimate), and incrementally with iSAM2 scan by
scan. With ground-truth association (the synthetic campus) the reference is solved a second time
with the true association, which tells association mistakes from filtering error.

* :mod:`~sigmaslam.reference.problem`: the factor graphs as arrays (:class:`PlanarProblem`,
  :class:`Planar2DProblem`);
* :mod:`~sigmaslam.reference.runs`, :mod:`~sigmaslam.reference.log2d`: the problem of a planar
  run and of a 2D log run; :mod:`~sigmaslam.reference.truth`: true plane ids from ``world.json``;
* :mod:`~sigmaslam.reference.tangent`: the filter's covariances in GTSAM's tangent spaces;
* :mod:`~sigmaslam.reference.smoother`: batch LM and iSAM2 with GTSAM (an optional extra);
* :mod:`~sigmaslam.reference.evaluate`: errors and the ratio filter / reference;
* :mod:`~sigmaslam.reference.folder`: run folders in, ``RUN_DIR/reference/`` and ``metrics.json`` out.
"""

from .evaluate import error_ratios, pose2_errors, pose_errors
from .folder import log2d_reference, planar_reference, reference_run, run_kind
from .log2d import log_problem
from .problem import Planar2DProblem, PlanarProblem, planar_problem
from .runs import filter_association_problem, true_association_problem
from .smoother import SOLVERS, SmoothingResult, gtsam_module, solve_2d, solve_planar
from .truth import label_planes

__all__ = [
    "SOLVERS",
    "Planar2DProblem",
    "PlanarProblem",
    "SmoothingResult",
    "error_ratios",
    "filter_association_problem",
    "gtsam_module",
    "label_planes",
    "log2d_reference",
    "log_problem",
    "planar_problem",
    "planar_reference",
    "pose2_errors",
    "pose_errors",
    "reference_run",
    "run_kind",
    "solve_2d",
    "solve_planar",
    "true_association_problem",
]
