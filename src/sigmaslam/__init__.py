"""sigmaslam: feature-based SLAM with Gaussian sigma-point filters.

Layers (imports point downward only)::

    cli / pipeline / report        app: commands, progress, result folders, HTML report
    eval datasets features sim     front ends
    slam                           state layout, engine, association, models
    filter                         predict / update / augment on (x, P) and index blocks
    gaussian                       moment-matching rules
    geometry / linalg              rotations, frames, planes; safe Cholesky, PD repair
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("sigmaslam")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.1.0"

__all__ = ["__version__"]
