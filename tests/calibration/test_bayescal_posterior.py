"""Posterior: the likelihood as documented, agreement with a grid, coverage over repeated seeds, recovery of a
known truth through the GP, and the InferenceData written."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from bayescal.experiment.config import Correction, Measurement, load_experiment
from bayescal.inference.likelihood import PosteriorModel
from bayescal.inference.sampling import credible_interval, sample_posterior
from bayescal.testing import ExactRateModel, beverloo_ridge_rate

from bayescal_helpers import PARAMS_2, FixedRateModel





def test_likelihood_variance_has_all_three_terms(toy_experiment):
    exp = toy_experiment
    theta = np.array([[0.3, 0.01, 2000.0, 0.5], [0.9, 0.01, 2000.0, 0.5]])  # second is outside the box
    m = PosteriorModel(exp, FixedRateModel(0.40, 0.03), correction=Correction(factor=1.1, sigma=0.05))
    lp = m.log_prob(theta)
    model = 1.1 * 0.40
    var = 0.02**2 + (1.1 * 0.03) ** 2 + (0.05 * model) ** 2
    expect = exp.log_prior(theta[:1])[0] - 0.5 * (0.47 - model) ** 2 / var - 0.5 * np.log(2 * np.pi * var)
    assert lp[0] == pytest.approx(expect, rel=1e-12)
    assert np.isneginf(lp[1])


@pytest.fixture
def exp2(write_experiment):
    return load_experiment(write_experiment("two.toml", params=PARAMS_2))


def test_sampler_agrees_with_a_grid_posterior(exp2):
    model = PosteriorModel(exp2, ExactRateModel(exp2.names))
    res = sample_posterior(model, walkers=32, block_steps=1000, max_steps=4000, autocorr_multiple=50, seed=3)
    assert res.converged and 0.1 < np.mean(res.acceptance_fraction) < 0.9
    S = res.samples.reshape(-1, 2)
    g0 = np.linspace(exp2.lows[0], exp2.highs[0], 301)
    g1 = np.linspace(exp2.lows[1], exp2.highs[1], 301)
    G0, G1 = np.meshgrid(g0, g1, indexing="ij")
    lp = model.log_prob(np.column_stack([G0.ravel(), G1.ravel()])).reshape(G0.shape)
    w = np.exp(lp - lp.max())
    w /= w.sum()
    for j, G in enumerate((G0, G1)):
        mean = (w * G).sum()
        sd = np.sqrt((w * (G - mean) ** 2).sum())
        assert S[:, j].mean() == pytest.approx(mean, abs=0.1 * sd)
        assert S[:, j].std() == pytest.approx(sd, rel=0.1)


def _coverage(exp, reps, sigma_used_factor=1.0):
    rng = np.random.default_rng(2024)
    hits = {"mu0": 0, "rho": 0, "rate": 0}
    rate_model = ExactRateModel(exp.names)
    for k in range(reps):
        truth = exp.sample_prior(1, rng)[0]
        true_rate = float(beverloo_ridge_rate(mu0=truth[0], rho=truth[1]))
        y = true_rate + 0.02 * rng.standard_normal()
        meas = Measurement(rate_kg_s=y, sigma_kg_s=0.02 * sigma_used_factor)
        model = PosteriorModel(exp, rate_model, measurement=meas)
        res = sample_posterior(model, walkers=16, block_steps=300, max_steps=600, autocorr_multiple=10, seed=k)
        S = res.samples.reshape(-1, 2)
        for j, n in enumerate(("mu0", "rho")):
            lo, hi = credible_interval(S[:, j], 0.9)
            hits[n] += lo <= truth[j] <= hi
        rates = rate_model.predict(S)
        lo, hi = credible_interval(rates, 0.9)
        hits["rate"] += lo <= true_rate <= hi
    return {k: v / reps for k, v in hits.items()}


def test_credible_intervals_cover_at_the_nominal_rate(exp2):
    """Truth drawn from the prior, a noisy measurement simulated, 90 % intervals checked, 30 repetitions.
    Binomial(30, 0.9): coverage below 0.73 has probability < 1 %; so does it for a sigma 4x too small."""
    cov = _coverage(exp2, 30)
    for k, v in cov.items():
        assert 0.73 <= v <= 1.0, (k, cov)
    # the check has power: an overconfident likelihood (sigma / 4) misses the true rate far too often
    bad = _coverage(exp2, 12, sigma_used_factor=0.25)
    assert bad["rate"] < 0.6, bad


def test_fit_recovers_a_known_truth_through_the_gp(tmp_path, toy_experiment):
    from bayescal.inference.netcdf import read_idata
    from bayescal.inference.posterior import fit_campaign
    from bayescal.campaign.runner import run_campaign
    from bayescal.campaign.store import CampaignStore
    from bayescal.testing import beverloo_ridge

    truth = {"mu0": 0.3, "mur": 0.01, "rho": 2600.0, "cr": 0.5}
    y = float(beverloo_ridge_rate(**truth))
    exp = replace(toy_experiment, measurement=Measurement(rate_kg_s=y, sigma_kg_s=0.02, repeats=5))
    st = CampaignStore.create(tmp_path / "c.sqlite", exp, simulator="bayescal.testing:beverloo_ridge")
    st.ensure_design(exp, 30, 2, 3)
    run_campaign(st, beverloo_ridge, workers=1, progress=False, log=lambda s: None)
    idata, res = fit_campaign(st, exp, tmp_path / "post.nc", log=lambda s: None)
    S = res.samples.reshape(-1, 4)
    for j, n in enumerate(exp.names):
        lo, hi = credible_interval(S[:, j], 0.95)
        assert lo <= truth[n] <= hi, n
    rm = idata.posterior["rate_model"].values.ravel()
    assert abs(np.median(rm) - y) < 0.01 and np.std(rm) < 0.03
    # the ridge: density and friction trade off (positive correlation of rho with mu0 on the solution set)
    assert np.corrcoef(S[:, 0], S[:, 2])[0, 1] > 0.3
    # what was written
    back = read_idata(tmp_path / "post.nc")
    for g in ("posterior", "prior", "posterior_predictive", "observed_data", "sample_stats", "constant_data",
              "surrogate_maps"):
        assert g in back.groups(), g
    assert float(back.observed_data["rate"].values[0]) == pytest.approx(y)
    ss = back.sample_stats
    E = exp.fit.ensembles  # one chain per ensemble, an acceptance per walker of it
    assert ss["acceptance_fraction"].shape == (E, 16) and list(ss["tau"].coords["parameter"].values) == exp.names
    assert int(ss.attrs["converged"]) in (0, 1) and int(ss.attrs["n_steps"]) == res.n_steps
    assert int(ss.attrs["ensembles"]) == E and ss["rhat_across_ensembles"].shape == (4,)
    a = back.posterior.attrs
    assert json.loads(a["parameter_names"]) == exp.names and a["campaign_config_hash"] == exp.config_hash()
    assert json.loads(a["dem_versions"]) == ["analytic-beverloo-ridge"] and a["n_runs"] == 33
    assert back.prior["mu0"].shape[1] == exp.fit.prior_draws
    assert back.surrogate_maps["rate_mean"].shape == (6, 41, 41)
    assert (tmp_path / "post.surrogate.json").exists()
