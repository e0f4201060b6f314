"""The report's design check compares the measurement with what the likelihood compares it with (issue 27 item 5):
the runs' rates carried along the exactly known density to the ends of its box and corrected
(bayescal.inference.likelihood.design_reach), not the raw design-model rates at the design's density. On the
shipped proppant_column campaign the raw rates (0.298-0.398 kg/s at rho 2000) miss the measured 0.470, the
corrected and carried ones hold it; runs that really fall short still raise the warning."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from bayescal.campaign.store import CampaignStore
from bayescal.emulator.correction import correction_for
from bayescal.experiment.config import load_experiment
from bayescal.inference.likelihood import design_reach
from bayescal.reporting.report.document import Note, Para
from bayescal.reporting.report.sections import _design_reach_block

from bayescal_helpers import REPO

SHIPPED = REPO / "experiments" / "proppant_column.toml"


@pytest.fixture(scope="module")
def shipped():
    exp = load_experiment(SHIPPED)
    store = CampaignStore.open(exp.store_path())
    try:
        done = [r for r in store.runs() if r.status == "done" and r.rate_kg_s is not None]
    finally:
        store.close()
    return exp, done


def test_the_shipped_design_reaches_the_measurement_once_carried_and_corrected(shipped):
    exp, done = shipped
    y = exp.measurement.rate_kg_s
    X = np.array([[r.params[n] for n in exp.names] for r in done])
    rates = np.array([r.rate_kg_s for r in done])
    assert not rates.min() <= y <= rates.max()  # the raw rates at rho 2000: the old check's false alarm
    corr = correction_for(exp)
    reach = design_reach(exp, corr, X, rates)
    # each end is the likelihood's f(theta) mu(theta) with rho at the box end: rate (rho_end / 2000)^1 f(theta)
    j = exp.names.index("rho")
    for end, rho in (("run_low", exp.lows[j]), ("run_high", exp.highs[j])):
        theta = X.copy()
        theta[:, j] = rho
        f, _ = corr.predict(theta)
        assert np.allclose(reach[end], rates * (rho / X[:, j]) * f, rtol=1e-12)
    assert reach["low"] < y < reach["high"] and reach["exact"] == {"rho": 1.0}
    block = _design_reach_block(exp, done)
    assert isinstance(block, Para) and "lies inside that span" in block.text and "rate ∝ rho^1" in block.text


def test_runs_that_fall_short_even_carried_and_corrected_still_warn(shipped):
    exp, done = shipped
    short = [SimpleNamespace(params=r.params, rate_kg_s=0.25 * r.rate_kg_s) for r in done]
    reach = design_reach(exp, correction_for(exp), np.array([[r.params[n] for n in exp.names] for r in short]),
                         np.array([r.rate_kg_s for r in short]))
    assert reach["high"] < exp.measurement.rate_kg_s  # 0.25 x the shipped span's top, 1.49 kg/s
    block = _design_reach_block(exp, short)
    assert isinstance(block, Note) and "lies outside" in block.text and "Widen the parameter box" in block.text


@pytest.mark.parametrize("factor, inside", [(1.3, True), (1.1, False)])
def test_without_exact_parameters_the_span_is_the_corrected_runs(factor, inside):
    # no exact power, a constant correction: the span is f x the runs' own span, and 0.47 is inside it or not
    exp = SimpleNamespace(names=["mu0"], exact_powers={}, lows=np.array([0.0]), highs=np.array([1.0]))
    reach = design_reach(exp, SimpleNamespace(factor=factor, sigma=0.01), np.array([[0.2], [0.7]]),
                         np.array([0.30, 0.40]))
    assert reach["low"] == pytest.approx(factor * 0.30) and reach["high"] == pytest.approx(factor * 0.40)
    assert (reach["low"] <= 0.47 <= reach["high"]) is inside
