"""The verdict vocabulary at the measurement's scale (bayescal.diagnostics.verdict, bayescal.diagnostics.analysis.assess): a parameter the
simulator ignores is inert, one that trades off with density on the cheap simulator (rate ~ rho exp(-0.8 mu0))
is confounded, density with a tight measurement and a narrow mu0 box is determined, and every threshold crossing
flips the verdict. Posteriors are exact: rejection sampling of the prior under the Gaussian likelihood of the
noise-free cheap rate (no GP, no sampler), so the numbers are the model's, not a fit's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bayescal.diagnostics.analysis import _not_only_given, _only_given_sentence, assess
from bayescal.errors import BayescalError
from bayescal.diagnostics.ridge import conditional_spread
from bayescal.diagnostics.sensitivity import parameter_effects, posterior_box
from bayescal.testing import beverloo_ridge_rate
from bayescal.diagnostics.verdict import (CONFOUNDED, DETERMINED, INERT, NOT_DETERMINED, WEAK, Thresholds, classify,
                                         determined_only_given)

MEASURED = 0.47


def _rate(names):
    """Noise-free cheap rate of the named columns; a name the simulator does not know is ignored (like
    bayescal.testing.rate_of, which drops unknown parameters)."""
    known = {"mu0", "mur", "rho", "cr"}

    def f(X):
        X = np.atleast_2d(X)
        return beverloo_ridge_rate(**{n: X[:, j] for j, n in enumerate(names) if n in known})

    return f


def _exact_posterior(names, lows, highs, sigma, n_prior=400_000, seed=0):
    """Rejection sampling: prior uniform over the box, accepted with probability exp(-z^2 / 2)."""
    rng = np.random.default_rng(seed)
    lows, highs = np.asarray(lows, float), np.asarray(highs, float)
    prior = lows + (highs - lows) * rng.random((n_prior, len(names)))
    z = (_rate(names)(prior) - MEASURED) / sigma
    keep = rng.random(n_prior) < np.exp(-0.5 * z * z)
    draws = prior[keep]
    assert draws.shape[0] > 3000, draws.shape  # enough for sds to ~2 %
    return draws, prior[:20_000]


def _assess(names, lows, highs, sigma, th=None, n_prior=400_000):
    draws, prior = _exact_posterior(names, lows, highs, sigma, n_prior=n_prior)
    return assess(_rate(names), draws, lows, highs, names, sigma, prior_draws=prior, thresholds=th,
                  n_effect_draws=300, n_effect_grid=33, seed=1), draws


@pytest.fixture(scope="module")
def ridge_case():
    """mu0 over the shipped box, rho over its box, and cy, a parameter the simulator does not read."""
    names = ["mu0", "rho", "cy"]
    return (names, *_assess(names, [0.05, 1500.0, 0.0], [0.8, 5500.0, 1.0], 0.02))


def test_the_rules_in_order_and_at_their_edges():
    th = Thresholds()
    assert classify(0.49, 100.0, 0.9, 0.1) == DETERMINED  # determined whatever the effect
    assert classify(0.5, 0.49, 0.9, 0.1) == INERT  # 0.5 is not below 0.5; 0.49 sigma is below 0.5
    assert classify(0.9, 0.5, 0.3, 0.9) == CONFOUNDED  # 0.5 sigma is not inert; |r| = 0.3 is a trade-off
    assert classify(0.9, 0.5, -0.3, 0.9) == CONFOUNDED  # either sign
    assert classify(0.9, 0.5, 0.29, 0.9) == WEAK
    assert classify(0.9, 0.5, 0.29, 0.49) == CONFOUNDED  # the conditional-sd criterion alone suffices
    assert classify(0.9, 0.5, 0.29, 0.5) == WEAK
    assert classify(0.9, None, 0.9, 0.1) == NOT_DETERMINED  # no effect at hand: inert or confounded unknown
    assert classify(float("nan"), 3.0, None, None) == WEAK
    # one set of thresholds, written and read back by the same keys
    custom = Thresholds(determined_sd_ratio=0.3, inert_effect_sigma=1.0, trade_off_corr=0.5,
                        ridge_conditional_ratio=0.2, mostly_share=0.6)
    assert Thresholds.from_dict(custom.as_dict()) == custom
    assert Thresholds.from_dict({"determined_sd_ratio_below": "junk", "inert_effect_sigma_below": -1}) == th
    assert Thresholds.from_dict(None) == th
    assert classify(0.4, 0.8, 0.1, 0.9, custom) == INERT and classify(0.4, 0.8, 0.1, 0.9, th) == DETERMINED
    for word in ("0.5", "determined", "inert", "confounded", "weak"):
        assert word in th.rules_text()


def test_the_thresholds_are_defined_once():
    import bayescal.diagnostics.analysis as analysis
    import bayescal.reporting.report as report
    import bayescal.diagnostics.verdict as verdict

    assert report.Thresholds is verdict.Thresholds and analysis.Thresholds is verdict.Thresholds
    for mod in (analysis, report):
        for old in ("INERT_ST", "INSENSITIVE_ST", "DETERMINED_RATIO", "DETERMINED_BELOW", "OPEN_RATIO", "OPEN_FROM",
                    "TRADE_OFF_CORR", "RIDGE_BELOW", "RIDGE_CORRELATION", "RIDGE_CONDITIONAL_RATIO"):
            assert not hasattr(mod, old), (mod.__name__, old)


def test_effects_are_exact_for_a_linear_model_and_zero_for_an_ignored_input():
    a = np.array([2.0, 0.0, -0.5])
    lo, hi = np.array([0.0, 0.0, 10.0]), np.array([1.0, 5.0, 14.0])
    draws = lo + (hi - lo) * np.random.default_rng(3).random((500, 3))
    res = parameter_effects(lambda X: X @ a + 1.0, draws, lo, hi, ["a", "b", "c"], 0.1, factor=1.5, n_draws=200,
                            n_grid=5, seed=2)
    assert res.n_draws == 200 and res.n_draws_available == 500
    exact = 1.5 * np.abs(a) * (hi - lo) / 0.1  # |a| (hi - lo) f / sigma, at every draw
    assert np.allclose(res.sigma_units(), exact[None, :], rtol=1e-12, atol=1e-12)
    per = res.per_parameter()
    assert per["b"]["effect_sigma"] == 0.0 and per["a"]["effect_sigma"] == pytest.approx(30.0)
    again = parameter_effects(lambda X: X @ a, draws, lo, hi, ["a", "b", "c"], 0.1, n_draws=200, seed=2)
    assert np.array_equal(again.ranges_kg_s, parameter_effects(lambda X: X @ a, draws, lo, hi, ["a", "b", "c"], 0.1,
                                                               n_draws=200, seed=2).ranges_kg_s)
    with pytest.raises(BayescalError, match="sigma_meas"):
        parameter_effects(lambda X: X @ a, draws, lo, hi, ["a", "b", "c"], 0.0)
    blo, bhi = posterior_box(draws, lo, hi, 0.9)
    assert np.allclose(blo, np.quantile(draws, 0.05, axis=0)) and np.allclose(bhi, np.quantile(draws, 0.95, axis=0))


def test_conditional_spread_of_a_straight_and_a_curved_ridge():
    rng = np.random.default_rng(4)
    n, r = 40_000, 0.8
    g = rng.standard_normal(n)
    x = 3.0 * (r * g + math.sqrt(1 - r * r) * rng.standard_normal(n))
    cs = conditional_spread(np.column_stack([x, g]), ["x", "g"], "x", "g", prior_sd=30.0)
    # bivariate normal: sd at fixed g = 3 sqrt(1 - r^2) = 1.8; share of variance from g = r^2 = 0.64
    assert cs.conditional_sd == pytest.approx(1.8, rel=0.03) and cs.gaussian_sd == pytest.approx(1.8, rel=0.03)
    assert cs.share_from_given == pytest.approx(0.64, abs=0.02) and cs.as_dict()["conditional_sd_ratio"] < 0.07
    # a curved ridge x = exp(2 u) + noise: the binned local fit recovers the noise, the Gaussian figure does not
    u = rng.random(n)
    x = np.exp(2.0 * u) + 0.1 * rng.standard_normal(n)
    cs = conditional_spread(np.column_stack([x, u]), ["x", "u"], "x", "u")
    assert cs.conditional_sd == pytest.approx(0.1, rel=0.05) and cs.gaussian_sd > 1.5 * cs.conditional_sd
    lo, hi = cs.mean_range
    assert lo == pytest.approx(math.exp(0.05), abs=0.05) and hi == pytest.approx(math.exp(1.95), abs=0.2)


def test_an_ignored_parameter_is_inert_and_friction_is_confounded_with_density(ridge_case):
    names, A, draws = ridge_case
    cls = A.classes()
    assert cls == {"mu0": CONFOUNDED, "rho": DETERMINED, "cy": INERT}, A.parameters
    mu0, rho, cy = (A.parameters[n] for n in names)
    assert cy["effect_sigma"] == 0.0 and cy["effect_sigma_90"] == [0.0, 0.0]
    # at a draw (mu0_d, rho_d) on the ridge (rate ~0.47) sweeping mu0 moves the rate by
    # 0.47 e^{0.8 mu0_d} (e^{-0.8 * 0.05} - e^{-0.8 * 0.8}) / sigma; monotone in mu0_d, so the median is at the
    # median mu0_d (~0.425, its posterior being nearly its prior): ~14 sigma, far above 0.5, yet the posterior
    # of mu0 is its prior (rho makes up for it along the ridge)
    expect = MEASURED * math.exp(0.8 * 0.425) * (math.exp(-0.04) - math.exp(-0.64)) / 0.02
    assert mu0["effect_sigma"] == pytest.approx(expect, rel=0.1), mu0
    assert mu0["marginal_sd_ratio"] > 0.9 and mu0["correlation"] > 0.9 and mu0["most_correlated_with"] == "rho"
    # rho: determined given mu0 to the likelihood's own width; most of its marginal width is the mu0 box
    sp = rho["at_fixed_partner"]
    assert sp["given"] == "mu0" and sp["share_of_variance_from_given"] > 0.8
    # at fixed mu0 the rate is linear in rho, so rho's sd there is rho*(mu0) sigma / 0.47, rho*(mu0) =
    # 1722 e^{0.8 (mu0 - 0.05)} the ridge; its rms over mu0 uniform on the box is 1722 sqrt((e^{1.2} - 1) / 1.2)
    rho_at_mu0 = 1722.0 * math.sqrt((math.exp(1.2) - 1.0) / 1.2) * 0.02 / MEASURED  # ~100 kg/m3
    assert sp["conditional_sd"] == pytest.approx(rho_at_mu0, rel=0.1), sp
    assert sp["conditional_mean_range"][0] == pytest.approx(1722.0, rel=0.05)
    assert sp["conditional_mean_range"][1] == pytest.approx(3137.0, rel=0.05)


def test_each_threshold_crossing_flips_the_verdict(ridge_case):
    names, A, _ = ridge_case
    rho, mu0 = A.parameters["rho"], A.parameters["mu0"]
    ratio = rho["marginal_sd_ratio"]
    assert A.reclassify(Thresholds(determined_sd_ratio=1.01 * ratio)).classes()["rho"] == DETERMINED
    assert A.reclassify(Thresholds(determined_sd_ratio=0.99 * ratio)).classes()["rho"] == CONFOUNDED
    e = mu0["effect_sigma"]
    assert A.reclassify(Thresholds(inert_effect_sigma=0.99 * e)).classes()["mu0"] == CONFOUNDED
    assert A.reclassify(Thresholds(inert_effect_sigma=1.01 * e)).classes()["mu0"] == INERT
    r, c = abs(mu0["correlation"]), mu0["conditional_sd_ratio"]
    no_corr = 1.01 * r
    assert A.reclassify(Thresholds(trade_off_corr=no_corr, ridge_conditional_ratio=0.99 * c)).classes()["mu0"] == WEAK
    assert A.reclassify(Thresholds(trade_off_corr=no_corr, ridge_conditional_ratio=1.01 * c)).classes()["mu0"] \
        == CONFOUNDED
    assert A.reclassify(Thresholds(trade_off_corr=0.99 * r, ridge_conditional_ratio=0.99 * c)).classes()["mu0"] \
        == CONFOUNDED
    # the ignored parameter stays inert under any positive inert threshold
    assert A.reclassify(Thresholds(inert_effect_sigma=1e-9)).classes()["cy"] == INERT


def test_density_is_determined_with_a_tight_measurement_and_a_narrow_friction_box():
    names = ["mu0", "rho"]
    A, _ = _assess(names, [0.29, 1500.0], [0.31, 5500.0], 0.002, n_prior=2_000_000)
    rho, mu0 = A.parameters["rho"], A.parameters["mu0"]
    assert A.classes()["rho"] == DETERMINED and rho["marginal_sd_ratio"] < 0.05, rho
    # mu0 still moves the rate by ~0.47 * 0.016 / 0.002 = 3.7 sigma over its narrow box: confounded, not inert
    assert mu0["effect_sigma"] == pytest.approx(MEASURED * 0.016 / 0.002, rel=0.1)
    assert A.classes()["mu0"] == CONFOUNDED
    # about half of rho's (small) width is still the mu0 box: at sigma 0.002 the measurement's own width at fixed
    # mu0, rho sigma / 0.47 ~ 9 kg/m3, and the box's, rho 0.8 (0.02 / sqrt 12) ~ 10 kg/m3, are alike
    assert rho["at_fixed_partner"]["share_of_variance_from_given"] == pytest.approx(0.5, abs=0.1)
    # with a looser measurement (sigma 0.005, ~22 kg/m3 at fixed mu0) rho's width is the measurement's, not
    # mu0's box: determined on its own, not only given mu0
    L, _ = _assess(names, [0.29, 1500.0], [0.31, 5500.0], 0.005, n_prior=1_000_000)
    lrho = L.parameters["rho"]
    assert lrho["at_fixed_partner"]["share_of_variance_from_given"] < 0.3 and lrho["only_given"] is None, lrho
    assert lrho["reported_as"] == DETERMINED
    assert "determined on its own, not only given mu0: only" in _not_only_given("rho", lrho, L.parameters, Thresholds())
    # the same density, its friction box widened to 0.05-2: the ridge carries rho across most of its box
    B, _ = _assess(names, [0.05, 1500.0], [2.0, 5500.0], 0.002, n_prior=2_000_000)
    assert B.parameters["rho"]["marginal_sd_ratio"] > 0.5 and B.classes()["rho"] == CONFOUNDED, B.parameters["rho"]
    # ... and is determined only given mu0 (its sd at fixed mu0 is the measurement's)
    assert B.parameters["rho"]["reported_as"] == "determined only given mu0", B.parameters["rho"]


def test_density_is_determined_only_given_friction_whatever_its_own_box(ridge_case):
    # issue 27 item 5: rho passes "determined" against its 1500-5500 box because most of its width is the mu0
    # box projected through the ridge; against a box that just holds the ridge (1500-3500) the marginal
    # verdict flips to confounded. The qualified verdict reads numbers that do not depend on rho's box.
    names, A, _ = ridge_case
    rho, mu0 = A.parameters["rho"], A.parameters["mu0"]
    assert rho["class"] == DETERMINED and rho["only_given"] == "mu0"
    assert rho["reported_as"] == "determined only given mu0"
    assert mu0["only_given"] is None and mu0["reported_as"] == CONFOUNDED  # its partner rho is determined
    N, _ = _assess(names, [0.05, 1500.0, 0.0], [0.8, 3500.0, 1.0], 0.02)
    nrho = N.parameters["rho"]
    assert nrho["class"] == CONFOUNDED and nrho["marginal_sd_ratio"] > 0.5, nrho
    assert nrho["reported_as"] == "determined only given mu0", nrho
    sd_wide, sd_narrow = (x["at_fixed_partner"]["conditional_sd"] for x in (rho, nrho))
    assert sd_narrow == pytest.approx(sd_wide, rel=0.1)  # the sd at fixed mu0 is the likelihood's, not the box's
    # where rho lies at two values of mu0: on the ridge rho*(mu0) = 1722 e^{0.8 (mu0 - 0.05)}, apart
    lo, hi = rho["at_fixed_partner"]["at_given_values"]
    for at in (lo, hi):
        assert at["median"] == pytest.approx(1722.0 * math.exp(0.8 * (at["given_value"] - 0.05)), rel=0.03), at
        assert at["given_range"][0] <= at["given_value"] <= at["given_range"][1]
    assert lo["given_value"] < hi["given_value"] and lo["posterior_90"][1] < hi["posterior_90"][0]
    text = _only_given_sentence("rho", rho, A.parameters, "kg/m3", A.thresholds)
    assert text.startswith("rho is determined only given mu0: at fixed mu0 its sd is ±") and "below 0.5" in text
    assert f"at mu0 {lo['given_value']:g}" in text and f"at mu0 {hi['given_value']:g}" in text
    # each condition, crossed, takes the qualification away (and the marginal word stays what it was)
    sp = rho["at_fixed_partner"]
    for th in (Thresholds(mostly_share=1.01 * sp["share_of_variance_from_given"]),
               Thresholds(determined_sd_ratio=0.99 * sp["conditional_sd_ratio"]),
               Thresholds(determined_sd_ratio=1.01 * mu0["marginal_sd_ratio"])):
        assert A.reclassify(th).parameters["rho"]["only_given"] is None, th
    assert A.reclassify(Thresholds(mostly_share=0.99 * sp["share_of_variance_from_given"])).parameters["rho"][
        "reported_as"] == "determined only given mu0"
    assert determined_only_given(0.1, 0.8, 0.9) and not determined_only_given(None, 0.8, 0.9)
    assert "determined only given another" in Thresholds().rules_text()


def _fake_idata(draws, prior, names, lows, highs):
    """The parts of a posterior file that bayescal.reporting.report.determination reads."""
    import json
    from types import SimpleNamespace

    class G(dict):  # a group: its variables by name, and attrs
        pass

    post, pri = G({n: SimpleNamespace(values=draws[:, j]) for j, n in enumerate(names)}), \
        G({n: SimpleNamespace(values=prior[:, j]) for j, n in enumerate(names)})
    post.attrs = {"parameter_names": json.dumps(names), "bounds_low": json.dumps(list(lows)),
                  "bounds_high": json.dumps(list(highs))}
    pri.attrs = {}
    return SimpleNamespace(posterior=post, prior=pri)


@pytest.mark.parametrize("on_the_ridge", [True, False])
def test_the_report_says_determined_only_given_either_way(on_the_ridge):
    # the report's own determination (from the posterior file) judges by the same rule: rho on the friction
    # ridge is determined only given mu0; rho known whatever mu0 is determined on its own
    from bayescal.reporting.report import determination, statement_blocks

    names, lows, highs = ["mu0", "rho"], [0.05, 1500.0], [0.8, 5500.0]
    rng = np.random.default_rng(7)
    mu0 = rng.uniform(0.05, 0.8, 20_000)
    rho = (1722.0 * np.exp(0.8 * (mu0 - 0.05)) if on_the_ridge else 2300.0) + 60.0 * rng.standard_normal(mu0.size)
    prior = np.column_stack([rng.uniform(0.05, 0.8, 20_000), rng.uniform(1500.0, 5500.0, 20_000)])
    det = determination(_fake_idata(np.column_stack([mu0, rho]), prior, names, lows, highs),
                        effects={"mu0": {"effect_sigma": 10.0}, "rho": {"effect_sigma": 40.0}})
    p = {q.name: q for q in det.params}["rho"]
    assert p.verdict == DETERMINED
    _, sentences = statement_blocks(det)
    if on_the_ridge:
        assert p.only_given == "mu0" and p.reported_as == "determined only given mu0"
        lo, hi = p.at_partner["at_given_values"]
        assert lo["median"] < hi["median"]
        assert "determined only given mu0" in sentences[1] and f"at mu0 {hi['given_value']:g}" in sentences[1]
        assert sentences[-1].startswith("In short: the measured rate determines rho only given mu0; mu0 is")
    else:
        assert p.only_given is None and p.reported_as == DETERMINED
        assert "only given" not in " ".join(sentences) and sentences[-1].startswith("In short: the measured rate "
                                                                                     "determines rho")
