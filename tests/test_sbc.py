"""Simulation-based calibration of design -> GP -> emcee -> posterior (studies/sbc), small and two-sided.

24 replications of the whole pipeline on the cheap simulator at the campaign's design size, in each layout
(`sbc.LAYOUTS`): the check must pass on the pipeline's own posteriors and must fail on the same posteriors
made 3x too narrow or 3x too wide about their medians (so it can fail either way). The 200-replication runs
and their committed tables are `python -m studies.sbc run --layout L` / `summarise --layout L`.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from studies.sbc import sbc

N_REPS = 24


@pytest.fixture(scope="module", params=sbc.LAYOUTS)
def reps(request):
    # both layouts: the earlier one (GP over four parameters, one factor) and the shipped one (rho exact, the
    # ratio model of the paired runs, whose fine twin also makes the measurement)
    settings = sbc.SBCSettings.fast(request.param)
    with ProcessPoolExecutor(2) as pool:
        return list(pool.map(sbc.replicate, range(N_REPS), [settings] * N_REPS, [True] * N_REPS))


def _scaled(reps, factor):
    return sbc.rescaled(reps, lambda r: {n: np.median(x) + factor * (x - np.median(x)) for n, x in r["draws"].items()})


def test_the_pipeline_is_calibrated(reps):
    table = sbc.verdict(reps)
    bad = {n: {p: c for p, c in row["coverage"].items() if not c["ok"]}
           for n, row in table["parameters"].items() if not (row["rank_ok"] and all(c["ok"] for c in row["coverage"].values()))}
    assert table["ok"], bad


def test_the_check_fails_on_a_posterior_too_narrow(reps):
    table = sbc.verdict(_scaled(reps, 1 / 3))
    assert not table["ok"]
    assert any(c["side"] == "too narrow" for row in table["parameters"].values() for c in row["coverage"].values())


def test_the_check_fails_on_a_posterior_too_wide(reps):
    table = sbc.verdict(_scaled(reps, 3.0))
    assert not table["ok"]
    assert any(c["side"] == "too wide" for row in table["parameters"].values() for c in row["coverage"].values())


def test_binomial_band_is_two_sided():
    lo, hi = sbc.binomial_bounds(200, 0.5)
    assert 75 < lo < 100 < hi < 125  # 99 % of Binomial(200, 0.5): about 100 +- 18


def test_the_column_layout_uses_the_fine_twin_and_the_shipped_design():
    # the column layout's design holds rho at the experiment's design value and spreads over the others;
    # its pairs are the twin's at the committed pair points, their ratio the made-up fine_over_design
    exp = sbc.experiment(sbc.SBCSettings.column())
    assert exp.exact_powers == {"rho": 1.0} and exp.design_dims == [0, 1, 3]
    pairs = sbc.twin_pairs(exp, np.random.default_rng(0))
    theta = np.array(pairs.theta)
    ratio = np.array(pairs.fine_rate_kg_s) / np.array(pairs.design_rate_kg_s)
    expected = sbc.fine_over_design(theta[:, 0], theta[:, 1])
    np.testing.assert_allclose(ratio, expected, rtol=5 * 0.01)  # within the design runs' 1 % scatter
    assert theta.tolist() == [list(x) for x in exp.correction.paired.theta] and pairs.file is None
    assert sbc.fine_over_design(0.05, 0.05) == pytest.approx(1.10) and sbc.fine_over_design(0.8, 0.05) < 1.001
