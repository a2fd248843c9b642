"""Data association: which measurement belongs to which landmark, and which ones are new.

Every strategy returns one :class:`Association`: one :class:`Decision` per measurement (matched
with a landmark and its gate statistic, new, or discarded with a reason), with at most one
measurement per landmark per step. The plane gating of :mod:`sigmaslam.slam.plane_association`
returns the same type. Three strategies for point landmarks:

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

A :class:`~sigmaslam.slam.step.SlamStep` calls an *associator* object: :class:`KnownIds`,
:class:`GatedAssociator` (nn / jcbb) or :class:`~sigmaslam.slam.plane_association.PlaneGating`,
all with ``candidates(state, measurements)`` and ``__call__(predicted, measurements) -> Association``.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import cho_factor, cho_solve

from ..choices import ASSOCIATIONS
from ..errors import ParameterError
from ..quantiles import chi2
from .observations import LandmarkKeys, Measurements, PredictedObservations
from .state import SlamState

Array = NDArray[np.float64]
Residual = Callable[[Array, Array], Array]

__all__ = [
    "ASSOCIATIONS",
    "Association",
    "Decision",
    "GatedAssociator",
    "JointCheck",
    "KnownIds",
    "chi2_gate",
    "individual_nis",
    "jcbb",
    "joint_nis",
    "known",
    "make_associator",
    "nearest_neighbour",
]

P_MATCH = 0.99
P_NEW = 0.99999
DATA_DRIVEN = ("nn", "jcbb")


@dataclass
class Decision:
    """What happened to one measurement of a step (one row of every command's association log).

    Attributes:
        measurement: index of the measurement in the step's list.
        kind: ``"match"`` (fused with ``landmark``), ``"new"`` (becomes a landmark), ``"discard"``
            (dropped: ambiguous or repeated) or ``"extent"`` (plane segments: merged into the extent of
            ``landmark`` without a second filter update).
        landmark: the landmark id (matches, extents; for a discard the nearest landmark, if any).
        mahalanobis2: the gate statistic ``d²`` of the pair (for a new landmark the smallest ``d²``
            to any candidate); None where no statistic was computed (known ids).
        reason: why, in words.
        candidates_gated: candidates inside the χ² gate (None when not gated).
        candidates_extent: candidates that also passed the extent test (planes only, else None).
    """

    measurement: int
    kind: str
    landmark: int | None = None
    mahalanobis2: float | None = None
    reason: str = ""
    candidates_gated: int | None = None
    candidates_extent: int | None = None

    def to_dict(self) -> dict:
        row = {
            "measurement": self.measurement,
            "kind": self.kind,
            "landmark": self.landmark,
            "mahalanobis2": None if self.mahalanobis2 is None else round(float(self.mahalanobis2), 4),
            "candidates_gated": self.candidates_gated,
        }
        if self.candidates_extent is not None:
            row["candidates_extent"] = self.candidates_extent
        row["reason"] = self.reason
        return row


@dataclass
class Association:
    """The outcome of data association for one step: one :class:`Decision` per measurement.

    The lists below are views of ``decisions`` (in measurement order):

    * ``matches``: ``(measurement, landmark)`` pairs to update with; a landmark is an id of the state
      (or, for the array-level functions called without ids, a row of ``zhat``);
    * ``new``: measurements to initialize as new landmarks;
    * ``discarded``: measurements neither fused nor mapped (ambiguous, repeated);
    * ``extent_only``: ``(measurement, landmark)`` pairs that only extend a landmark's extent.

    ``joint_nis`` is the joint NIS of the matches (NaN when not computed or no match).
    """

    decisions: list[Decision] = field(default_factory=list)
    joint_nis: float = float("nan")

    def _of(self, kind: str) -> list[Decision]:
        return [d for d in self.decisions if d.kind == kind]

    @property
    def matches(self) -> list[tuple[int, int]]:
        return [(d.measurement, d.landmark) for d in self._of("match")]

    @property
    def new(self) -> list[int]:
        return [d.measurement for d in self._of("new")]

    @property
    def discarded(self) -> list[int]:
        return [d.measurement for d in self._of("discard")]

    @property
    def extent_only(self) -> list[tuple[int, int]]:
        return [(d.measurement, d.landmark) for d in self._of("extent")]

    @property
    def observations(self) -> list[int]:
        """Measurement indices of the matches."""
        return [i for i, _ in self.matches]

    @property
    def landmarks(self) -> list[int]:
        """Landmarks of the matches."""
        return [j for _, j in self.matches]

    def sorted(self) -> Association:
        """The decisions in measurement order (in place); returns self."""
        self.decisions.sort(key=lambda d: d.measurement)
        return self


def chi2_gate_of(probability: float) -> Callable[[int], float]:
    """``dof ↦ χ²_dof(probability)`` (the probability checked once)."""
    chi2_gate(1, probability)
    return lambda dof: chi2_gate(dof, probability)


def chi2_gate(dof: int, probability: float) -> float:
    """The χ² quantile ``χ²_dof(probability)``: a Mahalanobis gate on a squared distance."""
    if not 0.0 < probability < 1.0:
        raise ParameterError(f"gate probability must be in (0, 1), got {probability}")
    return float(chi2.ppf(probability, dof))


def known(
    observation_ids: Sequence[Hashable],
    landmark_keys: Sequence[Hashable],
    landmark_ids: Sequence[int] | None = None,
) -> Association:
    """Association from given ids: an observation whose id is a known landmark's key pairs with it.

    Unknown ids are new landmarks (the first occurrence); a repeated id in one step keeps the first
    observation and discards the others (one observation per landmark per step). The landmark of a
    match is ``landmark_ids[j]`` (default: the position ``j`` in ``landmark_keys``).
    """
    index = {key: j if landmark_ids is None else landmark_ids[j] for j, key in enumerate(landmark_keys)}
    return _by_key(observation_ids, index.get)


def _by_key(observation_ids: Sequence[Hashable], landmark_of: Callable[[Hashable], int | None]
            ) -> Association:
    out = Association()
    seen: set[Hashable] = set()
    for i, oid in enumerate(observation_ids):
        if oid in seen:
            out.decisions.append(Decision(i, "discard", reason="id repeated in this step"))
            continue
        seen.add(oid)
        lid = landmark_of(oid)
        if lid is not None:
            out.decisions.append(Decision(i, "match", lid, reason="known id"))
        else:
            out.decisions.append(Decision(i, "new", reason="id not yet mapped"))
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


def _decide(
    d2: Array, pairs: Sequence[tuple[int, int]], gate: float, new_gate: float,
    landmark_ids: Sequence[int] | None,
) -> Association:
    """One decision per observation: the given pairs are matches; of the unpaired observations, one
    incompatible with *every* landmark at the new-landmark gate is new, any other is ambiguous."""
    m, L = d2.shape
    lid = (lambda j: int(j)) if landmark_ids is None else (lambda j: landmark_ids[j])
    paired = dict(pairs)
    gated = (d2 < gate).sum(axis=1)
    out = Association()
    for i in range(m):
        n_gated = int(gated[i])
        if i in paired:
            j = paired[i]
            out.decisions.append(Decision(i, "match", lid(j), float(d2[i, j]), "passed the gate", n_gated))
            continue
        best = int(np.argmin(d2[i])) if L else None
        best_d2 = float(d2[i, best]) if best is not None and np.isfinite(d2[i, best]) else None
        if L == 0 or d2[i, best] > new_gate:
            reason = "no landmark in view" if L == 0 else "outside the new-landmark gate of every landmark"
            out.decisions.append(Decision(i, "new", None, best_d2, reason, n_gated))
        else:
            out.decisions.append(Decision(i, "discard", lid(best), best_d2,
                                          "unpaired inside the new-landmark gate", n_gated))
    return out


def nearest_neighbour(
    z: ArrayLike,
    zhat: ArrayLike,
    C: ArrayLike,
    R: ArrayLike,
    residual: Residual | None = None,
    p_match: float = P_MATCH,
    p_new: float = P_NEW,
    landmark_ids: Sequence[int] | None = None,
) -> Association:
    """Mahalanobis-gated nearest neighbour with a separate new-landmark gate.

    All pairs with ``d²_ij < χ²_k(p_match)`` are taken greedily in order of increasing ``d²``,
    each observation and each landmark at most once. The landmark of a match is
    ``landmark_ids[j]`` for row ``j`` of ``zhat`` (default: ``j``).
    """
    z, zhat, C, R = _check(z, zhat, C, R)
    k = z.shape[1]
    gate, new_gate = chi2_gate(k, p_match), chi2_gate(k, p_new)
    d2 = individual_nis(z, zhat, C, R, residual)
    pairs: list[tuple[int, int]] = []
    used_obs: set[int] = set()
    used_lm: set[int] = set()
    cand = np.argwhere(d2 < gate)
    order = np.argsort(d2[cand[:, 0], cand[:, 1]], kind="stable") if cand.size else []
    for i, j in cand[order]:
        if i in used_obs or j in used_lm:
            continue
        used_obs.add(int(i))
        used_lm.add(int(j))
        pairs.append((int(i), int(j)))
    out = _decide(d2, pairs, gate, new_gate, landmark_ids)
    if pairs:
        out.joint_nis = _joint_nis(z, zhat, C, R, sorted(pairs), residual or np.subtract)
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
    landmark_ids: Sequence[int] | None = None,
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
    out = _decide(d2, best, gate, new_gate, landmark_ids)
    if best:
        out.joint_nis = best_nis
    return out


# --------------------------------------------------------------------------- associators
#
# The protocol every associator of a SlamStep follows (points and planes alike):
#
#     uses_moments: bool                                   does __call__ need ẑ and C?
#     candidates(state, measurements) -> list[int]         landmarks worth predicting
#     __call__(predicted, measurements) -> Association     one decision per measurement


class KnownIds:
    """Known association: each measurement's key is its landmark's identity (:func:`known`), looked
    up in the step's :class:`~sigmaslam.slam.observations.LandmarkKeys`.

    With ``gate_probability`` the identity is not trusted blindly: a keyed match whose individual
    NIS ``d² = νᵀ (C_jj + R_i)⁻¹ ν`` exceeds ``χ²_k(gate_probability)`` is an outlier (a wrong id, a
    reflection) and is discarded, with the reason logged, instead of fused. The gate needs the
    predicted observations, so it works on unbatched states (each problem decides on its own).
    """

    def __init__(self, keys: LandmarkKeys, gate_probability: float | None = None,
                 residual: Residual | None = None):
        self.keys = keys
        self.gate = None if gate_probability is None else chi2_gate_of(gate_probability)
        self.residual = residual

    @property
    def uses_moments(self) -> bool:
        return self.gate is not None

    def candidates(self, state: SlamState, measurements: Measurements) -> list[int]:
        """The landmarks named by the measurements' keys (in the state already)."""
        if measurements.keys is None:
            return []
        found = (self.keys.id_of(key) for key in dict.fromkeys(measurements.keys))
        return [lid for lid in found if lid is not None]

    def __call__(self, predicted: PredictedObservations, measurements: Measurements) -> Association:
        if measurements.keys is None:
            raise ParameterError("known association needs an id on every measurement")
        out = _by_key(measurements.keys, self.keys.id_of)
        if self.gate is None or not out.matches:
            return out
        z = np.asarray(measurements.z, dtype=float)
        row = {lid: j for j, lid in enumerate(predicted.ids)}
        d2 = individual_nis(z, predicted.zhat, predicted.C, measurements.R, self.residual)
        gate = self.gate(z.shape[-1])
        for d in out.decisions:
            if d.kind != "match":
                continue
            d.mahalanobis2 = float(d2[d.measurement, row[d.landmark]])
            if d.mahalanobis2 > gate:
                d.kind, d.reason = "discard", "known id outside the chi2 gate (outlier)"
            else:
                d.reason = "known id inside the chi2 gate"
        return out


class JointCheck:
    """A per-step joint consistency check around another associator.

    When the joint NIS ``D² = ν_Hᵀ (C_H + R_H)⁻¹ ν_H`` of the step's matches exceeds
    ``χ²_{k·|H|}(probability)``, the match whose removal lowers ``D²`` most (leave-one-out) is
    discarded, with the reason logged, and the check is repeated on the rest until it passes or one
    match is left. This catches a wrong measurement that each individual gate let through but that
    is inconsistent with the others through the common vehicle error.
    """

    uses_moments = True

    def __init__(self, inner, probability: float = 0.999, residual: Residual | None = None):
        self.inner = inner
        self.gate = chi2_gate_of(probability)
        self.residual = residual

    def candidates(self, state: SlamState, measurements: Measurements) -> list[int]:
        return self.inner.candidates(state, measurements)

    def __call__(self, predicted: PredictedObservations, measurements: Measurements) -> Association:
        out = self.inner(predicted, measurements)
        if len(out.matches) < 2:
            return out
        z, zhat, C, R = _check(measurements.z, predicted.zhat, predicted.C, measurements.R)
        k = z.shape[1]
        res = self.residual or np.subtract
        row = {lid: j for j, lid in enumerate(predicted.ids)}
        kept = {d.measurement: d for d in out.decisions if d.kind == "match"}

        def nis_of(ms) -> float:
            return _joint_nis(z, zhat, C, R, [(i, row[kept[i].landmark]) for i in ms], res)

        current = sorted(kept)
        nis = nis_of(current)
        while len(current) > 1 and nis > self.gate(k * len(current)):
            trials = [(nis_of([i for i in current if i != drop]), drop) for drop in current]
            nis, drop = min(trials)
            d = kept[drop]
            d.kind, d.reason = "discard", "removed by the joint check (leave-one-out)"
            current.remove(drop)
        out.joint_nis = nis
        return out


class GatedAssociator:
    """Gated nearest neighbour (``"nn"``) or JCBB (``"jcbb"``) on the predicted observations.

    Args:
        method: ``"nn"`` or ``"jcbb"``.
        residual: ``a ⊖ b`` of the measurements (e.g. wrapped bearings).
        p_match, p_new: the match and new-landmark gate probabilities.
        reach: when given, only landmarks whose position (their first two components) lies within
            ``reach`` of the vehicle's position are candidates.
    """

    uses_moments = True

    def __init__(self, method: str = "nn", residual: Residual | None = None, p_match: float = P_MATCH,
                 p_new: float = P_NEW, reach: float | None = None):
        if method not in DATA_DRIVEN:
            raise ParameterError(f"unknown association {method!r}: choose {' or '.join(DATA_DRIVEN)}")
        self.method = method
        self.residual = residual
        self.p_match = p_match
        self.p_new = p_new
        self.reach = reach

    def candidates(self, state: SlamState, measurements: Measurements) -> list[int]:
        ids = state.landmark_ids
        if self.reach is None or not ids:
            return ids
        xy = np.array([state.x[state.landmark_slice(lid)][:2] for lid in ids])
        near = np.hypot(*(xy - state.x[:2]).T) < self.reach
        return [lid for lid, ok in zip(ids, near) if ok]

    def __call__(self, predicted: PredictedObservations, measurements: Measurements) -> Association:
        z = np.asarray(measurements.z, dtype=float)
        choose = jcbb if self.method == "jcbb" else nearest_neighbour
        if not predicted.ids:
            k = z.shape[-1]
            return choose(z, np.zeros((0, k)), np.zeros((0, 0)), measurements.R, residual=self.residual,
                          p_match=self.p_match, p_new=self.p_new)
        return choose(z, predicted.zhat, predicted.C, measurements.R, residual=self.residual,
                      p_match=self.p_match, p_new=self.p_new, landmark_ids=predicted.ids)


def make_associator(kind: str, keys: LandmarkKeys, residual: Residual | None = None,
                    p_match: float = P_MATCH, p_new: float = P_NEW, reach: float | None = None,
                    known_gate: float | None = None, joint_check: float | None = None):
    """The point-landmark associator named ``kind`` (one of :data:`ASSOCIATIONS`).

    ``known_gate``: the χ² gate probability of keyed matches (None: ids trusted);
    ``joint_check``: the probability of the per-step joint check (:class:`JointCheck`; None: off).
    """
    if kind == "known":
        associator = KnownIds(keys, known_gate, residual)
    elif kind in ASSOCIATIONS:
        associator = GatedAssociator(kind, residual, p_match, p_new, reach)
    else:
        raise ParameterError(f"unknown association {kind!r}: choose one of {', '.join(ASSOCIATIONS)}")
    return associator if joint_check is None else JointCheck(associator, joint_check, residual)
