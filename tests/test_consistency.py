"""NIS consistency and divergence detection."""

import numpy as np
from scipy.stats import chi2

from sigmaslam.eval.consistency import nis_consistency


def test_consistent_nis_is_not_flagged():
    rng = np.random.default_rng(0)
    dof = np.full(2000, 4)
    rep = nis_consistency(rng.chisquare(4, 2000), dof)
    assert not rep.diverged.any()
    assert abs(rep.as_dict()["fraction_outside"] - 0.05) < 0.02


def test_persistent_excess_is_flagged_where_it_happens():
    rng = np.random.default_rng(1)
    nis = rng.chisquare(4, 300)
    nis[200:260] *= 10.0  # innovations ten times larger than the filter's S says
    dof = np.full(300, 4)
    dof[::7] = 0  # steps without an update are skipped, not counted
    nis[dof == 0] = np.nan
    rep = nis_consistency(nis, dof)
    flagged = np.flatnonzero(rep.diverged)
    assert flagged.size > 0 and flagged.min() >= 185 and flagged.max() <= 275
    assert rep.upper[1] == chi2.ppf(0.95, 4)
    d = rep.as_dict(steps=np.arange(300) + 1000)
    assert d["diverged"] and d["diverged_steps"][0] >= 1185 and d["nis"][0] is None
