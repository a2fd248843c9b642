"""The named choices of the library and the CLI, defined once (a bottom-layer module: no imports).

Each tuple lists the names a setting accepts; the module that implements the choice imports its
tuple from here, and the CLI's option choices and the configuration's ``Literal`` types are built
from the same tuples.
"""

#: the moment-matching rules (``make_rule``, ``--filter``): EKF, UKF, CKF, RSPKF (alias ``sif``)
RULE_NAMES = ("ekf", "ukf", "ckf", "rspkf")
#: the engine's formulations: the rule on the touched sub-state (O(n²)) or on the whole state (paper)
MODES = ("partial", "full")
#: point-landmark data association: the dataset's ids, gated nearest neighbour, JCBB
ASSOCIATIONS = ("known", "nn", "jcbb")
#: the planar formulations: on manifolds (SO(3) × R³ and S² × R; with the odometer's scale as a state),
#: the vector state with exact SE(3) composition, the paper's additive Euler (eq 30)
MOTIONS = ("manifold", "manifold-scale", "se3", "euler")
#: the formulations whose covariances live on tangent spaces (docs/manifolds.md)
TANGENT_MOTIONS = ("manifold", "manifold-scale")
#: the M-estimation losses of a robust measurement update (``filter.RobustLoss``)
ROBUST_KINDS = ("huber", "student_t")
#: the alignment of an estimated trajectory to the truth before its APE: none, rigid, with scale
ALIGNMENTS = ("none", "se3", "sim3")
