"""Parameter-dependent correction (issue 10 item 4) on a synthetic two-fidelity simulator.

Design fidelity: the analytic ridge rate (bayescal.testing.beverloo_ridge_rate) with 1 % run scatter. Fine
fidelity: the same rate times a known ratio r(theta) = 1.3 exp(-0.15 (mu0 - 0.4) + 0.8 mur), with 1 % scatter
of its own. The correction model, trained on 14 paired runs, must cover r at held-out points at its nominal
95 % rate (two-sided: neither too narrow nor too wide) and enter the likelihood through corrected_rate.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from bayescal.campaign.design import initial_design
from bayescal.emulator.correction import RatioCorrection
from bayescal.emulator.surrogate import RateSurrogate
from bayescal.errors import SurrogateError
from bayescal.testing import beverloo_ridge_rate

LOW = np.array([0.05, 0.0, 1500.0, 0.2])
HIGH = np.array([0.8, 0.1, 5500.0, 0.9])
NAMES = ["mu0", "mur", "rho", "cr"]
OVER = ["mu0", "mur"]  # the ratio depends on friction only, and the model is told so


def true_ratio(X):
    return 1.3 * np.exp(-0.15 * (X[:, 0] - 0.4) + 0.8 * X[:, 1])


def paired_runs(n, seed, noise=0.01):
    rng = np.random.default_rng(seed)
    X = LOW + initial_design(n, 4, seed) * (HIGH - LOW)
    w = beverloo_ridge_rate(*X.T)
    design = w * (1 + noise * rng.standard_normal(n))
    fine = w * true_ratio(X) * (1 + noise * rng.standard_normal(n))
    return X, design, fine


@pytest.fixture(scope="module")
def fitted():
    X, wd, wf = paired_runs(14, 11)
    return RatioCorrection(LOW, HIGH, NAMES, over=OVER, n_restarts_optimizer=2).fit(X, wd, wf)


def test_ratio_band_covers_the_truth_at_its_nominal_rate(fitted):
    # 400 held-out points: the truth inside the latent 95 % band at 85-100 % of them (too narrow fails the
    # lower bound), and the band no wider than needed: its mean half-width under 2.5 % of the factor, while
    # the paired runs' own scatter is 1.4 % per pair (too wide fails here)
    Xt = LOW + np.random.default_rng(5).random((400, 4)) * (HIGH - LOW)
    f, rel = fitted.predict(Xt)
    r = true_ratio(Xt)
    inside = np.abs(f - r) <= 1.96 * rel * f
    assert 0.85 <= inside.mean() <= 1.0, inside.mean()
    assert np.mean(1.96 * rel) < 0.025, np.mean(1.96 * rel)
    # it does see the dependence: f differs across mu0 by the true ~11 % (0.05 -> 0.8) within 3 %
    lo, hi = fitted.predict(np.array([[0.05, 0.05, 3000.0, 0.5], [0.8, 0.05, 3000.0, 0.5]]))[0]
    assert lo / hi == pytest.approx(np.exp(0.15 * 0.75), rel=0.03)
    # the paired runs' own held-out check: each pair against the model refitted without it, 95 % band, with
    # the runs' 1 % errors as the noise floor (a pairs file's stderr columns). Without that floor two of the
    # 14 refits here collapse their white noise to its bound and miss by z +6.9 and -4.2 (coverage 11 of 14)
    X, wd, wf = paired_runs(14, 11)
    floored = RatioCorrection(LOW, HIGH, NAMES, over=OVER, n_restarts_optimizer=2).fit(
        X, wd, wf, design_stderr_kg_s=0.01 * wd, fine_stderr_kg_s=0.01 * wf)
    cv = floored.cross_validate()
    assert cv.method == "held-out refit" and cv.n == 14 and cv.coverage95 >= 0.8
    assert 0.6 < np.std(cv.std_residuals) < 1.5  # neither too narrow nor too wide


def test_constant_and_ratio_corrections_enter_the_likelihood_the_same_way(fitted):
    # corrected_rate with the factor and relative sd at each theta: exact algebra (1e-12)
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bayescal_helpers import FixedRateModel

    from bayescal.experiment.config import load_experiment
    from bayescal.inference.likelihood import PosteriorModel, correction_at

    exp = load_experiment(Path(__file__).resolve().parents[2] / "experiments" / "proppant_silo.toml",
                          resolve_dem=False)
    theta = np.array([[0.1, 0.02, 2500.0, 0.5], [0.7, 0.08, 4000.0, 0.4]])
    mu, sd = 0.38, 0.004
    model = PosteriorModel(exp, FixedRateModel(mu, sd), correction=fitted)
    rate, rate_sd = model.rate(theta)
    f, s_f = fitted.predict(theta)
    assert rate == pytest.approx(f * mu, rel=1e-12)
    assert rate_sd == pytest.approx(np.sqrt((f * sd) ** 2 + (s_f * f * mu) ** 2), rel=1e-12)
    assert f[0] != pytest.approx(f[1], rel=1e-3)  # the factor moves with theta
    c_f, c_s = correction_at(exp.correction, theta)  # the constant correction, as arrays
    assert np.all(c_f == exp.correction.factor) and np.all(c_s == exp.correction.sigma)


def test_correction_errors_name_the_problem():
    with pytest.raises(SurrogateError, match="'E', which is not a parameter"):
        RatioCorrection(LOW, HIGH, NAMES, over=["E"])
    X, wd, wf = paired_runs(8, 1)
    with pytest.raises(SurrogateError, match="every pair needs all three"):
        RatioCorrection(LOW, HIGH, NAMES, over=OVER).fit(X, wd[:-1], wf)
    with pytest.raises(SurrogateError, match="must be > 0"):
        RatioCorrection(LOW, HIGH, NAMES, over=OVER).fit(X, -wd, wf)


def test_refits_on_few_pairs_keep_their_band_honest_with_the_runs_errors():
    # leave one pair out and refit on the other 7 (as the end-to-end check of studies/fidelity does), 6
    # replicate data sets of 8 pairs with 0.3 % scatter per rate and that error given as each run's stderr:
    # z = (observed ratio - prediction) / sqrt(band^2 + the pair's own error^2) must have an sd of 1 within
    # the sampling error of 48 values (0.7-1.35: too narrow a band fails the upper bound, too wide the lower).
    # Without the errors the white noise of a 7-pair fit can collapse (sd 1.23, 9 of 96 beyond |z| > 2 in the
    # 12-replicate run recorded in the closing note of issue 10; with them 0.96, 2 of 96).
    low, high = [0.05, 0.0], [0.8, 0.1]
    points = np.array([(0.05 + 0.75 * (k + 0.5) / 8, 0.1 * ((3 * k) % 8 + 0.5) / 8) for k in range(8)])
    design_true = 0.30 + 0.12 * (0.8 - points[:, 0]) + 0.3 * points[:, 1]
    ratio_true = 1.22 - 0.29 * points[:, 0]
    z = []
    for rep in range(6):
        rng = np.random.default_rng(100 + rep)
        wd = design_true * (1 + 0.003 * rng.standard_normal(8))
        wf = design_true * ratio_true * (1 + 0.003 * rng.standard_normal(8))
        for k in range(8):
            train = np.arange(8) != k
            rc = RatioCorrection(low, high, ["mu0", "mur"], n_restarts_optimizer=2)
            rc.fit(points[train], wd[train], wf[train], design_stderr_kg_s=0.003 * wd[train],
                   fine_stderr_kg_s=0.003 * wf[train])
            f, rel = rc.predict(points[k:k + 1])
            observed = wf[k] / wd[k]
            z.append((observed - f[0]) / np.hypot(rel[0] * f[0], observed * np.hypot(0.003, 0.003)))
    assert 0.7 <= np.std(z) <= 1.35, np.std(z)
    # the floor is each pair's own log-ratio variance, (0.3 %)^2 from each of its two runs
    assert np.all(rc.gp.known_variance_ == pytest.approx(2 * 0.003**2, rel=1e-9))
    # and a saved model keeps it: the reloaded GP (its factorisation rebuilt) predicts the same
    again = RateSurrogate.from_dict(json.loads(json.dumps(rc.gp.to_dict())))
    probe = np.array([[0.1, 0.02], [0.6, 0.08]])
    for a, b in zip(again.predict(probe, return_std=True), rc.gp.predict(probe, return_std=True)):
        assert np.allclose(a, b, rtol=1e-9)


@pytest.mark.parametrize("mur_slope", [0.5, -0.5])
def test_few_pairs_keep_a_band_where_they_cannot_see(monkeypatch, mur_slope):
    # the recompute's layout: 4 pairs over (mu0, mur), three of them at mur 0.05-0.06, one at 0.01 (studies/
    # fidelity p08, p09, p05, p01), errors 0.9 % (design) and 0.3 % (fine); true ratio 1.12 - 0.14 mu0 + b mur,
    # the mur part (+-5 % across its box) barely visible to the pairs. Over a 7 x 6 grid of the box and 8
    # replicate data sets, the 95 % band must hold the truth at 90-100 % of the points and stay under 2 %
    # (median relative sd; the pairs' own error is 0.95 %): not too narrow, not too wide. Uncapped, maximum
    # likelihood calls the ratio flat in mur and the band misses at about a fifth of the points.
    from bayescal.emulator import correction

    X = np.array([[0.05, 0.05], [0.8, 0.05], [0.4414, 0.0583], [0.6286, 0.0106]])
    grid = np.array([[m, r] for m in np.linspace(0.05, 0.8, 7) for r in np.linspace(0.0, 0.1, 6)])

    def truth(x):
        return 1.12 - 0.14 * x[:, 0] + mur_slope * x[:, 1]

    def coverage_and_sd():
        inside, sds = [], []
        for seed in range(8):
            rng = np.random.default_rng(seed)
            wd = 0.3 + 0.12 * (0.8 - X[:, 0]) + 0.3 * X[:, 1]
            wf = wd * truth(X) * (1 + 0.003 * rng.standard_normal(4))
            wd = wd * (1 + 0.009 * rng.standard_normal(4))
            rc = RatioCorrection([0.05, 0.0], [0.8, 0.1], ["mu0", "mur"]).fit(
                X, wd, wf, design_stderr_kg_s=0.009 * wd, fine_stderr_kg_s=0.003 * wf)
            f, rel = rc.predict(grid)
            inside.append(np.mean(np.abs(np.log(truth(grid) / f)) <= 1.96 * rel))
            sds.append(np.median(rel))
        return np.mean(inside), np.median(sds)

    inside, sd = coverage_and_sd()
    assert 0.9 <= inside <= 1.0 and sd < 0.02, (inside, sd)
    monkeypatch.setattr(correction, "RATIO_LENGTH_SCALE_MAX", 100.0)
    assert coverage_and_sd()[0] < 0.9


def test_pair_errors_are_both_or_neither():
    X, wd, wf = paired_runs(8, 1)
    with pytest.raises(SurrogateError, match="both rates, or of neither"):
        RatioCorrection(LOW, HIGH, NAMES, over=OVER).fit(X, wd, wf, design_stderr_kg_s=0.01 * wd)
    with pytest.raises(SurrogateError, match="one of each per pair"):
        RatioCorrection(LOW, HIGH, NAMES, over=OVER).fit(X, wd, wf, design_stderr_kg_s=0.01 * wd[:-1],
                                                         fine_stderr_kg_s=0.01 * wf)


def test_a_length_scale_floor_keeps_a_held_out_refit_from_a_density_step():
    # the fidelity study's layout (issue 27): its 7 pair points (p10 at rho 3000 beside p08 at 2000) and p13 at
    # p08's frictions at rho 1750, on the SBC stand-in's truth (ratio concentrated at low mu0, its excess ~
    # rho^-1.83, studies.sbc.simulator), 0.3 % / 0.9 % errors, 6 noise draws. Held out, a pair at p08's frictions
    # is predicted from its density twins; without a floor the refit can put the density's length scale at
    # 0.02 of the box (a step no bed height makes) and miss. The check (|z| <= 2.5 at every pair) holds in at
    # least 3 of the 6 draws with the floor 0.2 and in at most 1 without it, and in none without p13 (two
    # densities: the one held out is an extrapolation). Measured 2026-12-25: 3, 1 and 0 of 6.
    from bayescal.emulator.correction import HELD_OUT_Z_MAX
    from studies.sbc.simulator import design_rate_kg_s, fine_over_design

    points = np.array([[0.6286, 0.0106, 2000], [0.1976, 0.038, 2000], [0.4414, 0.0583, 2000], [0.3475, 0.0133, 2000],
                       [0.05, 0.05, 2000], [0.8, 0.05, 2000], [0.05, 0.05, 3000], [0.05, 0.05, 1750]], dtype=float)
    passes = {"floor": 0, "no floor": 0, "floor, no p13": 0}
    for seed in range(6):
        rng = np.random.default_rng(seed)
        g = design_rate_kg_s(points[:, 0], points[:, 1], points[:, 2], 0.5)
        wf = g * fine_over_design(*points.T, density_exponent=-1.83) * (1 + 0.003 * rng.standard_normal(8))
        wd = g * (1 + 0.009 * rng.standard_normal(8))
        for case, floor, n in (("floor", 0.2, 8), ("no floor", 0.02, 8), ("floor, no p13", 0.2, 7)):
            rc = RatioCorrection([0.05, 0.0, 1500.0], [0.8, 0.1, 5500.0], ["mu0", "mur", "rho"], length_scale_min=floor)
            rc.fit(points[:n], wd[:n], wf[:n], design_stderr_kg_s=0.009 * wd[:n], fine_stderr_kg_s=0.003 * wf[:n])
            assert np.all(rc.gp.length_scales_ >= floor * (1 - 1e-9))
            passes[case] += bool(np.all(np.abs(rc.cross_validate().std_residuals) <= HELD_OUT_Z_MAX))
    assert passes["floor"] >= 3 and passes["no floor"] <= 1 and passes["floor, no p13"] == 0, passes


def test_a_length_scale_floor_is_checked_and_saved():
    with pytest.raises(SurrogateError, match="length_scale_min must be in \\[0.02, length_scale_max 2\\)"):
        RatioCorrection(LOW, HIGH, NAMES, over=OVER, length_scale_min=2.0)
    X, wd, wf = paired_runs(8, 4)
    rc = RatioCorrection(LOW, HIGH, NAMES, over=OVER, n_restarts_optimizer=1, length_scale_min=0.3).fit(X, wd, wf)
    back = RateSurrogate.from_dict(json.loads(json.dumps(rc.gp.to_dict())))
    assert back.length_scale_min == 0.3 and np.all(back.length_scales_ >= 0.3 * (1 - 1e-9))
