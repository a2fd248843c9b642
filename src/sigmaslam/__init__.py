"""sigmaslam: feature-based SLAM with Gaussian sigma-point filters.

Layers, lowest last; a module imports only from its own layer or lower ones (the table of
``tests/test_architecture.py``, explained in ``docs/architecture.md``)::

    cli, data, __main__        app: the command line (and python -m sigmaslam); the example log script
    benchmarks                 the ``sigmaslam bench`` tables
    report, reference          HTML report of result folders; GTSAM batch reference of a run
    pipeline                   planar and 2D SLAM runs, result folders, figures
    features, sim              front ends: plane extraction; the 2D simulator, Monte Carlo, its PCRB
    datasets, eval             readers/writers and the synthetic campus; metrics, NEES, PCRB, plots
    slam                       state layout, engine, association, plane map, 2D and 3D models
    filter                     predict / update / augment on (x, P) and index blocks
    gaussian                   moment-matching rules: EKF, UKF, CKF, stochastic integration
    compiled, outputs, jobs    optional numba kernels; atomic result folders, JSON, versions; job pools
    errors, choices, config    exceptions; named choices defined once; typed configuration trees
    linalg, geometry           safe Cholesky, PD repair; rotations, frames, planes
    quantiles                  χ² and Student-t quantiles from scipy.special (not scipy.stats: slow)
"""

#: the package version, the one source of it (``pyproject.toml`` reads it from here): a literal, so
#: that importing the package costs no ``importlib.metadata`` lookup (~45 ms on every command)
__version__ = "0.1.0"

__all__ = ["__version__"]
