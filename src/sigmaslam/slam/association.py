"""Data association: which measurement belongs to which landmark, and which ones are new.

Three strategies, all returning an :class:`Association` (observation index → landmark index pairs,
the observations to add as new landmarks, and the ambiguous ones to drop), with at most one
observation per landmark per step:

* :func:`known` — the measurement ids are given (simulation, logs with ids).
* :func:`nearest_neighbour` — each observation's individual normalized innovation squared
  ``d²_ij = ν_ijᵀ (C_jj + R_i)⁻¹ ν_ij`` with ``ν_ij = z_i − ẑ_j``; pairs with ``d² < χ²_k(p_match)``
  are taken greedily by increasing ``d²``.
* :func:`jcbb` — joint compatibility branch and bound (Neira & Tardós, IEEE T-RA 2001): among all
  hypotheses whose every pairing is individually compatible, find the one with the most pairings
  whose *joint* NIS ``D²_H = ν_Hᵀ (C_H + R_H)⁻¹ ν_H < χ²_{k·|H|}(p_match)``, ties broken by the lower
  joint NIS. ``C_H`` is the joint covariance of the predicted measurements of the paired landmarks,
  which carries the correlation through the common vehicle error that nearest neighbour ignores.

New landmarks use a separate, wider gate: an unpaired observation becomes a new landmark only if it
is incompatible with *every* landmark at the ``χ²_k(p_new)`` level; otherwise (close to something
but not matched) it is dropped as ambiguous. Defaults ``p_match = 0.99`` and ``p_new = 0.99999``
(for k = 2: 9.21 and 23.0, close to the classic simulator's 4 and 25 in d²).

Inputs are plain arrays, so the functions are testable without the engine: ``z (m, k)``
measurements, ``zhat (L, k)`` predicted measurements of the candidate landmarks, ``C (L·k, L·k)``
their joint covariance *without* measurement noise (``SlamEngine.predict_observations``), ``R``
``(k, k)`` or ``(m, k, k)`` and an optional ``residual(a, b) -> a − b`` (e.g. with wrapped
bearings; plain subtraction by default).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import cho_factor, cho_solve
from scipy.stats import chi2

from ..errors import ParameterError

Array = NDArray[np.float64]
Residual = Callable[[Array, Array], Array]

__all__ = [
    "Association",
    "chi2_gate",
    "individual_nis",
    "jcbb",
    "joint_nis",
    "known",
    "nearest_neighbour",
]

P_MATCH = 0.99
P_NEW = 0.99999


@dataclass
class Association:
    """The outcome of data association for one step.

    Attributes:
        pairs: ``(observation index, landmark index)`` pairs; a landmark index is a row of ``zhat``
            (or, for :func:`known`, a position in the given landmark id list).
        new: observation indices to initialize as new landmarks.
        discarded: observation indices neither paired nor new (ambiguous).
        joint_nis: joint NIS of the pairings (NaN when not computed or no pairing).
    """

    pairs: list[tuple[int, int]] = field(default_factory=list)
    new: list[int] = field(default_factory=list)
    discarded: list[int] = field(default_factory=list)
    joint_nis: float = float("nan")

    @property
    def observations(self) -> list[int]:
        """Observation indices of the pairs."""
        return [i for i, _ in self.pairs]

    @property
    def landmarks(self) -> list[int]:
        """Landmark indices of the pairs."""
        return [j for _, j in self.pairs]


def chi2_gate(dof: int, probability: float) -> float:
    """The χ² quantile ``χ²_dof(probability)``: a Mahalanobis gate on a squared distance."""
    if not 0.0 < probability < 1.0:
        raise ParameterError(f"gate probability must be in (0, 1), got {probability}")
    return float(chi2.ppf(probability, dof))


def known(observation_ids: Sequence[Hashable], landmark_ids: Sequence[Hashable]) -> Association:
    """Association from given ids: an observation whose id is a known landmark pairs with it.

    Unknown ids are new landmarks (the first occurrence); a repeated id in one step keeps the first
    observation and discards the others (one observation per landmark per step).
    """
    index = {lid: j for j, lid in enumerate(landmark_ids)}
    out = Association()
    seen: set[Hashable] = set()
    for i, oid in enumerate(observation_ids):
        if oid in seen:
            out.discarded.append(i)
            continue
        seen.add(oid)
        if oid in index:
            out.pairs.append((i, index[oid]))
        else:
            out.new.append(i)
    return out


def _check(z: ArrayLike, zhat: ArrayLike, C: ArrayLike, R: ArrayLike) -> tuple[Array, Array, Array, Array]:
    z = np.atleast_2d(np.asarray(z, dtype=float))
    m, k = z.shape
    zhat = np.asarray(zhat, dtype=float).reshape(-1, k)
    L = zhat.shape[0]
    C = np.asarray(C, dtype=float)
    if C.shape != (L * k, L * k):
        raise ParameterError(f"joint covariance must be ({L * k}, {L * k}) for {L} landmarks, got {C.shape}")
    R = np.asarray(R, dtype=float)
    if R.shape == (k, k):
        R = np.broadcast_to(R, (m, k, k))
    elif R.shape != (m, k, k):
        raise ParameterError(f"R must be ({k}, {k}) or ({m}, {k}, {k}), got {R.shape}")
    return z, zhat, C, R


def _diagonal_blocks(C: Array, L: int, k: int) -> Array:
    """The ``(L, k, k)`` diagonal blocks ``C_jj`` of a joint ``(L·k, L·k)`` covariance."""
    blocks = C.reshape(L, k, L, k)
    idx = np.arange(L)
    return blocks[idx, :, idx, :]


def individual_nis(
    z: ArrayLike, zhat: ArrayLike, C: ArrayLike, R: ArrayLike, residual: Residual | None = None
) -> Array:
    """Individual compatibility ``d²_ij = ν_ijᵀ (C_jj + R_i)⁻¹ ν_ij`` for all pairs, shape ``(m, L)``."""
    z, zhat, C, R = _check(z, zhat, C, R)
    m, k = z.shape
    L = zhat.shape[0]
    if L == 0 or m == 0:
        return np.full((m, L), np.inf)
    res = residual or np.subtract
    nu = res(z[:, None, :], zhat[None, :, :])  # (m, L, k)
    S = _diagonal_blocks(C, L, k)[None, :, :, :] + R[:, None, :, :]  # (m, L, k, k)
    sol = np.linalg.solve(S, nu[..., None])[..., 0]
    return np.einsum("...i,...i->...", nu, sol)


def joint_nis(
    z: ArrayLike,
    zhat: ArrayLike,
    C: ArrayLike,
    R: ArrayLike,
    pairs: Sequence[tuple[int, int]],
    residual: Residual | None = None,
) -> float:
    """Joint NIS ``D²_H = ν_Hᵀ (C_H + R_H)⁻¹ ν_H`` of a hypothesis ``H`` (list of pairs)."""
    z, zhat, C, R = _check(z, zhat, C, R)
    return _joint_nis(z, zhat, C, R, list(pairs), residual or np.subtract)


def _joint_nis(
    z: Array, zhat: Array, C: Array, R: Array, pairs: list[tuple[int, int]], res: Residual
) -> float:
    if not pairs:
        return 0.0
    k = z.shape[1]
    obs = np.array([i for i, _ in pairs])
    lms = np.array([j for _, j in pairs])
    nu = res(z[obs], zhat[lms]).reshape(-1)
    rows = (lms[:, None] * k + np.arange(k)[None, :]).reshape(-1)
    S = C[np.ix_(rows, rows)].copy()
    for a, i in enumerate(obs):
        S[a * k:(a + 1) * k, a * k:(a + 1) * k] += R[i]
    try:
        factor = cho_factor(S, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return float("inf")
    return float(nu @ cho_solve(factor, nu, check_finite=False))


def _finish(d2: Array, out: Association, new_gate: float) -> Association:
    """Split the unpaired observations into new landmarks and ambiguous ones."""
    paired = {i for i, _ in out.pairs}
    for i in range(d2.shape[0]):
        if i in paired:
            continue
        if d2.shape[1] == 0 or np.min(d2[i]) > new_gate:
            out.new.append(i)
        else:
            out.discarded.append(i)
    out.pairs.sort()
    return out


def nearest_neighbour(
    z: ArrayLike,
    zhat: ArrayLike,
    C: ArrayLike,
    R: ArrayLike,
    residual: Residual | None = None,
    p_match: float = P_MATCH,
    p_new: float = P_NEW,
) -> Association:
    """Mahalanobis-gated nearest neighbour with a separate new-landmark gate.

    All pairs with ``d²_ij < χ²_k(p_match)`` are taken greedily in order of increasing ``d²``,
    each observation and each landmark at most once.
    """
    z, zhat, C, R = _check(z, zhat, C, R)
    k = z.shape[1]
    gate, new_gate = chi2_gate(k, p_match), chi2_gate(k, p_new)
    d2 = individual_nis(z, zhat, C, R, residual)
    out = Association()
    used_obs: set[int] = set()
    used_lm: set[int] = set()
    cand = np.argwhere(d2 < gate)
    order = np.argsort(d2[cand[:, 0], cand[:, 1]], kind="stable") if cand.size else []
    for i, j in cand[order]:
        if i in used_obs or j in used_lm:
            continue
        used_obs.add(int(i))
        used_lm.add(int(j))
        out.pairs.append((int(i), int(j)))
    out = _finish(d2, out, new_gate)
    if out.pairs:
        out.joint_nis = _joint_nis(z, zhat, C, R, out.pairs, residual or np.subtract)
    return out


def jcbb(
    z: ArrayLike,
    zhat: ArrayLike,
    C: ArrayLike,
    R: ArrayLike,
    residual: Residual | None = None,
    p_match: float = P_MATCH,
    p_new: float = P_NEW,
    max_nodes: int = 100_000,
) -> Association:
    """Joint compatibility branch and bound (Neira & Tardós 2001).

    Depth-first over the observations; observation i is either paired with an individually
    compatible, still unused landmark (tried in order of increasing ``d²_ij``) such that the
    extended hypothesis stays jointly compatible, or left unpaired — the latter branch only while
    it can still reach at least as many pairings as the best hypothesis found so far. The best
    hypothesis has the most pairings, then the lowest joint NIS. ``max_nodes`` caps the search
    (the best hypothesis found so far is returned when it is reached).
    """
    z, zhat, C, R = _check(z, zhat, C, R)
    m, k = z.shape
    res = residual or np.subtract
    gate, new_gate = chi2_gate(k, p_match), chi2_gate(k, p_new)
    d2 = individual_nis(z, zhat, C, R, residual)
    compatible = [[int(j) for j in np.argsort(d2[i]) if d2[i, j] < gate] for i in range(m)]
    joint_gate = {n: chi2_gate(k * n, p_match) for n in range(1, m + 1)}

    best: list[tuple[int, int]] = []
    best_nis = 0.0
    nodes = 0

    def search(i: int, hyp: list[tuple[int, int]], used: set[int], nis: float) -> None:
        nonlocal best, best_nis, nodes
        nodes += 1
        if nodes > max_nodes:
            return
        if i == m:
            if len(hyp) > len(best) or (len(hyp) == len(best) and hyp and nis < best_nis):
                best, best_nis = list(hyp), nis
            return
        remaining = m - i - 1
        for j in compatible[i]:
            if j in used or len(hyp) + 1 + remaining < len(best):
                continue
            trial = [*hyp, (i, j)]
            d = _joint_nis(z, zhat, C, R, trial, res)
            if d < joint_gate[len(trial)]:
                used.add(j)
                search(i + 1, trial, used, d)
                used.discard(j)
        if len(hyp) + remaining >= len(best):
            search(i + 1, hyp, used, nis)

    search(0, [], set(), 0.0)
    out = Association(pairs=list(best))
    out = _finish(d2, out, new_gate)
    if out.pairs:
        out.joint_nis = best_nis
    return out
