"""Test configuration: single-threaded BLAS (as the CLI sets it) before numpy is imported."""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


import pytest  # noqa: E402


@pytest.fixture(params=["compiled", "numpy"])
def backend(request, monkeypatch):
    """Run a test with the compiled kernels and with the numpy reference implementation."""
    from sigmaslam import compiled

    if request.param == "compiled" and not compiled.AVAILABLE:
        pytest.skip("numba not installed (the fast extra)")
    if request.param == "numpy":
        monkeypatch.setattr(compiled, "AVAILABLE", False)
    return request.param
