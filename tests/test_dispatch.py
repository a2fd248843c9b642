"""One dispatch per filter operation: the chooser takes the compiled kernel where it applies, falls
back to the numpy reference otherwise (or when the kernel reports failure, having written nothing),
and both paths give the same numbers to round-off."""

import numpy as np
import pytest

from sigmaslam import compiled
from sigmaslam import filter as flt
from sigmaslam.filter import predict, update
from sigmaslam.gaussian import Cubature, StochasticIntegration, Unscented, base

pytestmark = pytest.mark.skipif(not compiled.AVAILABLE, reason="numba not installed (the fast extra)")
EPS = np.finfo(float).eps


class Spy:
    """Counts the calls of a function it wraps."""

    def __init__(self, fn):
        self.fn, self.calls = fn, 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        return self.fn(*args, **kwargs)


def spy(monkeypatch, module, name):
    s = Spy(getattr(module, name))
    monkeypatch.setattr(module, name, s)
    return s


def spd(rng, n, floor=0.5):
    L = rng.standard_normal((n, n))
    return L @ L.T + floor * np.eye(n)


def h2(X):
    return np.stack([np.hypot(X[:, 0], X[:, 1]), np.arctan2(X[:, 1], X[:, 0])], axis=-1)


def problem(n=5, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal(n) + np.r_[3.0, 2.0, np.zeros(n - 2)], 0.1 * spd(rng, n)


def test_the_update_uses_the_kernels_where_they_apply(monkeypatch):
    kernel = spy(monkeypatch, compiled, "kalman_update")
    noise = spy(monkeypatch, compiled, "innovation_sum")  # S = sym(P_zz + R), z and R checked
    reference = spy(monkeypatch, flt, "_kalman_reference")
    noise_reference = spy(monkeypatch, flt, "_noise_sum_reference")
    x, P = problem()
    update(Cubature(), x, P, h2, np.array([3.5, 0.6]), np.diag([0.1, 0.01]))
    assert (kernel.calls, noise.calls, reference.calls, noise_reference.calls) == (1, 1, 0, 0)


def test_the_regression_guard_and_moments_use_the_kernels(monkeypatch):
    guard = spy(monkeypatch, compiled, "regression_guard")
    guard_reference = spy(monkeypatch, flt, "_regression_reference")
    moments = spy(monkeypatch, base, "_moments_kernel")
    moments_reference = spy(monkeypatch, base, "_moments_reference")
    x, P = problem(6)
    rule = StochasticIntegration(rng=np.random.default_rng(1))  # guarded: negative weights
    predict(rule, x, P, lambda X: X + 0.1 * np.sin(X), additive_noise=0.01 * np.eye(3), indices=[0, 1, 2])
    assert guard.calls == 1 and guard_reference.calls == 0
    assert moments.calls == 1 and moments_reference.calls == 0


@pytest.mark.parametrize("case", ["joseph", "batched", "numpy"])
def test_the_update_falls_back_to_the_reference_where_the_kernel_does_not_apply(case, monkeypatch):
    kernel = spy(monkeypatch, compiled, "kalman_update")
    reference = spy(monkeypatch, flt, "_kalman_reference")
    x, P = problem()
    z, R = np.array([3.5, 0.6]), np.diag([0.1, 0.01])
    if case == "batched":
        x, P = np.tile(x, (3, 1)), np.tile(P, (3, 1, 1))
    if case == "numpy":
        monkeypatch.setattr(compiled, "AVAILABLE", False)
    update(Cubature(), x, P, h2, z, R, joseph=case == "joseph")
    assert kernel.calls == 0 and reference.calls == 1


def test_a_failing_kernel_writes_nothing_and_the_reference_decides(monkeypatch):
    """An ill-conditioned S: the kernel asks for the Joseph form (status), the reference uses it;
    the result is the numpy-only one to round-off."""
    kernel = spy(monkeypatch, compiled, "kalman_update")
    reference = spy(monkeypatch, flt, "_kalman_reference")
    x, P = problem()
    z, R = np.array([3.5, 0.6]), np.diag([1e-12, 1e9])  # cond(S) ≈ 1e10 > JOSEPH_CONDITION
    xk, Pk = x.copy(), P.copy()
    update(Cubature(), xk, Pk, h2, z, R)
    assert kernel.calls == 1 and reference.calls == 1
    monkeypatch.setattr(flt, "_kalman_kernel", lambda *args: None)  # the reference alone
    xn, Pn = x.copy(), P.copy()
    update(Cubature(), xn, Pn, h2, z, R)
    assert np.array_equal(xk, xn) and np.array_equal(Pk, Pn)  # the kernel wrote nothing


def _update_inputs(n, k, seed):
    rng = np.random.default_rng(seed)
    P = spd(rng, n)
    H = rng.standard_normal((k, n))
    R = spd(rng, k, 0.1)
    Pxz = P @ H.T
    S = flt.symmetrize(H @ Pxz + R)
    return rng.standard_normal(n), P, Pxz, S, rng.standard_normal(k), R


@pytest.mark.parametrize("n, k", [(3, 1), (8, 3), (20, 6)])
def test_kalman_kernel_and_reference_agree_to_round_off(n, k):
    """Both compute x + W L⁻¹ν and P − W Wᵀ with W = P_xz L⁻ᵀ. The triangular solves are backward
    stable: W carries a relative error ≤ c·k·ε·κ(L) per entry, so P⁺ differs by at most
    ~2·k·ε·κ(S)^{1/2}·max|W|² plus the k-term sums' (k + 1)·ε·(|P| + |W|²); taken with c = 4."""
    x, P, Pxz, S, nu, R = _update_inputs(n, k, seed=n)
    args = (Pxz, S, nu, R, None, P, Pxz, None, "auto", None)
    xk, Pk = x.copy(), P.copy()
    out_k = flt._kalman_kernel(xk, Pk, *args)
    assert out_k is not None
    xr, Pr = x.copy(), P.copy()
    out_r = flt._kalman_reference(xr, Pr, *args)
    L = np.linalg.cholesky(S)
    W = np.linalg.solve(L, Pxz.T).T
    kappa = np.sqrt(np.linalg.cond(S))
    tol_P = 4 * (k + 1) * EPS * kappa * (np.abs(P).max() + (W**2).sum(axis=1).max())
    white = np.linalg.solve(L, nu)
    tol_x = 4 * (k + 1) * EPS * kappa * (np.abs(x).max() + np.abs(W).sum(axis=1).max() * np.abs(white).max())
    np.testing.assert_allclose(Pk, Pr, rtol=0, atol=tol_P)
    np.testing.assert_allclose(xk, xr, rtol=0, atol=tol_x)
    nis = white @ white
    assert abs(out_k[1] - out_r[1]) <= 4 * (k + 1) * EPS * kappa * nis
    assert abs(out_k[2] - out_r[2]) <= 4 * k * EPS * kappa


@pytest.mark.parametrize("residual", [False, True])
@pytest.mark.parametrize("batched", [False, True])
def test_moments_kernel_and_reference_agree_to_round_off(residual, batched):
    """Sums of N weighted terms in another order: |Δ| ≤ 2·N·ε·Σ_i |w_i|·|term_i| per entry."""
    rng = np.random.default_rng(3)
    N, n, k = 13, 6, 4
    shape = (5, N) if batched else (N,)
    dX, Y = rng.standard_normal((*shape, n)), rng.standard_normal((*shape, k)) + 2.0
    w = rng.uniform(-0.2, 0.3, N)
    w /= w.sum()
    res = (lambda a, b: np.mod(a - b + np.pi, 2 * np.pi) - np.pi) if residual else None
    out_k = base._moments_kernel(dX, Y, w, w, res, None)
    out_r = base._moments_reference(dX, Y, w, w, res, None)
    if batched and residual:
        assert out_k is None  # not the kernel's case: the chooser takes the reference
        return
    dY = Y - out_r[0][..., None, :]
    aw = np.abs(w)[..., :, None]
    bounds = (2 * N * EPS * np.einsum("...nk->...k", aw * np.abs(Y)) + 2 * N * EPS * np.abs(out_r[0]),
              2 * N * EPS * np.einsum("...ni,...nj->...ij", aw * np.abs(dY), np.abs(dY)) * 3,
              2 * N * EPS * np.einsum("...ni,...nj->...ij", aw * np.abs(dX), np.abs(dY)) * 3)
    for a, b, bound in zip(out_k, out_r, bounds, strict=True):
        assert np.all(np.abs(a - b) <= bound + 1e-300)


@pytest.mark.parametrize("make", [Cubature, lambda: Unscented(kappa=-1.0),
                                  lambda: StochasticIntegration(rng=np.random.default_rng(4))])
def test_regression_kernel_and_reference_agree(make):
    rng = np.random.default_rng(8)
    Pss, Psy, Pyy = spd(rng, 4), rng.standard_normal((4, 3)), spd(rng, 3)
    rule = make()
    ker = flt._regression_kernel(rule, True, Pss, Psy, Pyy, "t", None)
    ref = flt._regression_reference(rule, True, Pss, Psy, Pyy, "t", None)
    kappa = np.linalg.cond(Pss)
    np.testing.assert_allclose(ker[0], ref[0], rtol=0, atol=8 * 4 * EPS * kappa * np.abs(ref[0]).max())
    np.testing.assert_allclose(ker[1], ref[1], rtol=0, atol=8 * 4 * EPS * np.abs(Pyy).max())


def test_input_checks_run_once_before_the_chooser_on_both_paths(monkeypatch):
    from sigmaslam.errors import ParameterError

    for available in (True, False):
        monkeypatch.setattr(compiled, "AVAILABLE", available)
        kernel = spy(monkeypatch, flt, "_kalman_kernel")
        reference = spy(monkeypatch, flt, "_kalman_reference")
        x, P = problem()
        with pytest.raises(ParameterError, match="measurement contains NaN"):
            update(Cubature(), x, P, h2, np.array([np.nan, 0.6]), np.diag([0.1, 0.01]))
        assert kernel.calls == 0 and reference.calls == 0


def test_roundoff_margin_kernel_equals_the_reference():
    """The compiled margin δ Gᵀ diag(P_ss) G agrees with numpy's to round-off of the margin itself,
    for one problem and a batch, and is exactly symmetric."""
    from sigmaslam.filter import _roundoff_margin_kernel, _roundoff_margin_reference

    if not compiled.AVAILABLE:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(2)
    for lead in ((), (4,)):
        A = rng.normal(size=(*lead, 5, 5))
        Pss = A @ np.swapaxes(A, -1, -2)
        gain = rng.normal(size=(*lead, 5, 3))
        B = rng.normal(size=(*lead, 3, 3))
        Pyy = B @ np.swapaxes(B, -1, -2)
        got = _roundoff_margin_kernel(Pss, gain, Pyy)
        ref = _roundoff_margin_reference(Pss, gain, Pyy)
        margin = np.abs(ref - Pyy).max()
        tol = 8 * np.finfo(float).eps * (np.abs(Pyy).max() + margin)
        np.testing.assert_allclose(got, ref, rtol=0, atol=tol)
        np.testing.assert_array_equal(got, np.swapaxes(got, -1, -2))


@pytest.mark.parametrize("bad", ["measurement noise R", "process noise"])
def test_a_non_finite_noise_is_reported_by_the_kernel_and_raised_by_the_reference(bad, monkeypatch):
    """The finiteness check of a noise covariance is fused into the compiled noise sum; where it
    reports a NaN, the reference raises the input error, on both paths, before the state changes."""
    from sigmaslam.errors import ParameterError

    noise = np.diag([0.1, 0.01]) if bad == "measurement noise R" else 0.01 * np.eye(5)
    noise[0, 1] = np.nan
    for available in (True, False):
        monkeypatch.setattr(compiled, "AVAILABLE", available)
        reference = spy(monkeypatch, flt, "_noise_sum_reference")
        x, P = problem()
        x0, P0 = x.copy(), P.copy()
        with pytest.raises(ParameterError, match=f"^{bad} contains NaN"):
            if bad == "process noise":
                predict(Cubature(), x, P, lambda X: X + 0.1 * np.sin(X), additive_noise=noise)
            else:
                update(Cubature(), x, P, h2, np.array([3.5, 0.6]), noise)
        assert reference.calls == 1
        assert np.array_equal(x, x0) and np.array_equal(P, P0)


@pytest.mark.parametrize("batch", [(), (4,)])
def test_a_leading_sub_state_is_predicted_as_a_gathered_one(batch):
    """The vehicle block ``0 … n_s − 1`` of a state is read and written through slices, any other
    sub-state through index arrays; both compute the same rule and the regression ``P_ry = P_rs G``,
    so predicting the problem with its sub-state moved to the end gives the same state up to the
    round-off of the rule's N-point sums and of the n_s-term products:
    ≤ 4·(N + n_s)·ε·(‖P‖ + ‖P⁺‖)·max(1, ‖G‖) per entry (max norms)."""
    rng = np.random.default_rng(11)
    n, ns = 7, 3
    A = rng.standard_normal((*batch, n, n))
    P = A @ np.swapaxes(A, -1, -2) + np.eye(n)
    x = rng.standard_normal((*batch, n))
    u, Q = np.array([1.0, 0.2]), np.diag([0.04, 0.01])

    def f(X, U):
        c, s = np.cos(X[..., 2]), np.sin(X[..., 2])
        return X + 0.1 * np.stack([U[..., 0] * c, U[..., 0] * s, U[..., 1] * c], axis=-1)

    order = np.r_[ns:n, 0:ns]  # the sub-state moved to the end of the state
    back = np.argsort(order)
    xa, Pa = x.copy(), P.copy()
    predict(Cubature(), xa, Pa, f, u=u, Q=Q, indices=np.arange(ns))
    xb, Pb = x[..., order].copy(), P[..., order[:, None], order[None, :]].copy()
    predict(Cubature(), xb, Pb, f, u=u, Q=Q, indices=np.arange(n - ns, n))
    xb, Pb = xb[..., back], Pb[..., back[:, None], back[None, :]]
    G = np.linalg.pinv(P[..., ns:, :ns]) @ Pa[..., ns:, :ns]  # P_ry = P_rs G
    N = 2 * (ns + u.size)  # cubature points of [x_s, u]
    scale = (np.abs(P).max() + np.abs(Pa).max()) * max(1.0, np.abs(G).max())
    bound = 4 * (N + ns) * EPS * scale
    np.testing.assert_allclose(xa, xb, rtol=0, atol=4 * N * EPS * np.abs(xa).max())
    np.testing.assert_allclose(Pa, Pb, rtol=0, atol=bound)
    assert np.array_equal(Pa[..., ns:, ns:], P[..., ns:, ns:])  # the rest is never written


def test_a_single_arithmetic_bound_reduction_or_point_set_goes_to_numpy(monkeypatch):
    """Above ``MAX_WORK`` multiply-adds a single problem's points and moments are numpy's (the
    kernel is no faster there); at or below it, and for a batch, the kernels are used."""
    rng = np.random.default_rng(3)
    kernel_points = spy(monkeypatch, compiled, "sigma_points")
    kernel_moments = spy(monkeypatch, compiled, "moments")
    n = k = 30
    m, P = rng.standard_normal(n), spd(rng, n)
    small = rng.standard_normal((2 * n + 1, n))                          # N n² = 54900
    large = rng.standard_normal((compiled.MAX_WORK // (n * n) + 1, n))   # N n² > MAX_WORK
    for xi in (small, large):
        _, _, X, dX = base.points_of(m, P, xi)
        Y = X**2
        w = np.full(len(xi), 1.0 / len(xi))
        y, Py, Pxy = base.reduce_moments(dX, Y, w, w, None, None)
        with compiled.disabled():
            ref = base.reduce_moments(dX, Y, w, w, None, None)
        scale = np.sum(np.abs(w)[:, None] * Y**2)
        np.testing.assert_allclose(Py, ref[1], rtol=0, atol=2 * len(xi) * EPS * scale)
    assert kernel_points.calls == 1 and kernel_moments.calls == 1  # the small set only
    assert len(large) * (n + k) * k > compiled.MAX_WORK >= len(small) * (n + k) * k
    assert len(large) * n * n > compiled.MAX_WORK >= len(small) * n * n


def test_numba_is_imported_on_the_first_kernel_call_only_and_a_planar_run_never_imports_it(tmp_path):
    """Importing the filter and running planar SLAM (which uses numpy: ``PlanarSlam.use_kernels``)
    does not import numba (nor scipy.stats or matplotlib), and its run.json
    says so; the first kernel call then imports it."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    tests = Path(__file__).resolve().parent
    code = f"""
import json, sys
sys.path.insert(0, {str(tests)!r})
import numpy as np
from pipeline_world import sequence
from sigmaslam import compiled
from sigmaslam.pipeline import run_planar_slam, write_run
seq, truth = sequence(8)
result = run_planar_slam(seq, "rspkf", ground_truth=truth)
write_run(result, {str(tmp_path / "run")!r}, figures=False)
before = "numba" in sys.modules
slow = [m for m in ("scipy.stats", "matplotlib") if m in sys.modules]
compiled.all_finite(np.ones(3))
print(json.dumps([before, "numba" in sys.modules, compiled.describe(), slow]))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    before, after, described, slow = json.loads(out.strip().splitlines()[-1])
    assert not before and after
    assert slow == []  # nor the other slow imports a run does not need
    assert described.startswith("compiled kernels (numba ")
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["software"]["numerics"] == "numpy only (compiled kernels available, not used)"
