"""The realised information gain (bayescal.planning.gain): the kNN divergence estimator against closed forms."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bayescal.planning.gain import posterior_gain, realised_gain


def _gaussian_kl(mu_p, cov_p, mu_q, cov_q) -> float:
    """KL(N_p || N_q) in nats (the closed form for two multivariate normals)."""
    d = len(mu_p)
    iq = np.linalg.inv(cov_q)
    dm = np.asarray(mu_q) - np.asarray(mu_p)
    return 0.5 * (np.trace(iq @ cov_p) + dm @ iq @ dm - d + np.log(np.linalg.det(cov_q) / np.linalg.det(cov_p)))


def test_gain_of_a_measurement_that_pins_two_of_four_parameters():
    """Four parameters; 'after' shrinks two of them to 0.3 sd and moves one by 0.5 sd, as a second experiment
    cutting across a ridge would: the estimate is within 0.1 nat + 3 MC s.e. of the closed form (1.62 nats);
    two samples of one distribution give ~0. The direction: the same draws swapped estimate KL(before ||
    after), whose closed form is 9.09 nats; the estimator is biased low there (it gives ~2.5: 'before' reaches
    into the tails of the narrow 'after', where 'after' has no draws, which the realised gain of a narrowing
    measurement does not meet), so only that it is well above the forward estimate is asserted: that is what
    makes the forward match a check that the arguments are read the right way round."""
    rng = np.random.default_rng(1)
    d = 4
    cov_q = np.eye(d)
    cov_p = np.diag([0.09, 0.09, 1.0, 1.0])
    mu_p = np.array([0.5, 0.0, 0.0, 0.0])
    before = rng.multivariate_normal(np.zeros(d), cov_q, 4000)
    after = rng.multivariate_normal(mu_p, cov_p, 4000)
    exact = _gaussian_kl(mu_p, cov_p, np.zeros(d), cov_q)
    reverse = _gaussian_kl(np.zeros(d), cov_q, mu_p, cov_p)
    assert exact == pytest.approx(1.623, abs=0.001) and reverse == pytest.approx(9.09, abs=0.01)
    res = realised_gain(after, before)
    tol = 0.1 + 3 * res.mc_se_nats
    assert abs(res.kl_nats - exact) < tol, (res, exact)
    swapped = realised_gain(before, after)
    assert swapped.kl_nats - res.kl_nats > 0.5 + 3 * (res.mc_se_nats + swapped.mc_se_nats), (swapped, res)
    same = realised_gain(rng.multivariate_normal(np.zeros(d), cov_q, 4000), before)
    assert abs(same.kl_nats) < 0.1 + 3 * same.mc_se_nats


def test_gain_refuses_mismatched_parameters():
    with pytest.raises(ValueError, match="parameters"):
        realised_gain(np.zeros((100, 3)), np.zeros((100, 4)))


def test_gain_command_between_two_posterior_files(tmp_path, capsys):
    """`bayescal gain BEFORE AFTER` on two posterior files (ArviZ layout, chain x draw) reads the parameters
    they share, prints the divergence and each sd before and after, and writes the JSON; a file that is no
    posterior is one line, exit 2."""
    import arviz as az

    from bayescal.cli import main

    rng = np.random.default_rng(2)
    names = '["mu0", "rho"]'  # a derived quantity beside them (here 'rate_model') is left out
    before = az.from_dict(posterior={"mu0": rng.normal(0, 1, (4, 1000)), "rho": rng.normal(0, 1, (4, 1000)),
                                     "rate_model": rng.normal(0, 1, (4, 1000))})
    after = az.from_dict(posterior={"mu0": rng.normal(0, 0.3, (4, 1000)), "rho": rng.normal(0, 1, (4, 1000)),
                                    "rate_model": rng.normal(0, 0.1, (4, 1000))})
    for idata in (before, after):
        idata.posterior.attrs["parameter_names"] = names
    before.to_netcdf(tmp_path / "before.nc")
    after.to_netcdf(tmp_path / "after.nc")
    out = tmp_path / "gain.json"
    assert main(["gain", str(tmp_path / "before.nc"), str(tmp_path / "after.nc"), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    exact = 0.5 * (0.09 - 1 - np.log(0.09))  # one parameter shrunk to 0.3 sd, the other unchanged: 0.75 nats
    assert doc["parameters"] == ["mu0", "rho"] and abs(doc["kl_nats"] - exact) < 0.1 + 3 * doc["mc_se_nats"]
    assert "mu0: sd" in capsys.readouterr().out
    (tmp_path / "bad.nc").write_text("not a posterior")
    assert main(["gain", str(tmp_path / "before.nc"), str(tmp_path / "bad.nc")]) == 2
    assert "not a readable posterior" in capsys.readouterr().err


def ar1_chains(rng, chains: int, draws: int, d: int, tau: float) -> np.ndarray:
    """(chains, draws, d) stationary AR(1) chains of N(0, I), integrated autocorrelation time ``tau``
    ((1 + phi) / (1 - phi)), as a slowly mixing MCMC sampler gives."""
    phi = (tau - 1) / (tau + 1)
    x = np.empty((chains, draws, d))
    x[:, 0] = rng.standard_normal((chains, d))
    noise = rng.standard_normal((chains, draws, d)) * np.sqrt(1 - phi ** 2)
    for t in range(1, draws):
        x[:, t] = phi * x[:, t - 1] + noise[:, t]
    return x


def write_posterior(path, draws: np.ndarray, names: list[str]) -> None:
    """A posterior file (ArviZ chain x draw) of ``draws`` (chains, draws, d) with bayescal's parameter_names."""
    import arviz as az

    idata = az.from_dict(posterior={n: draws[..., j] for j, n in enumerate(names)})
    idata.posterior.attrs["parameter_names"] = json.dumps(names)
    idata.to_netcdf(path)


def test_gain_of_autocorrelated_chains_of_one_distribution_is_zero_within_its_error(tmp_path):
    """Two independent fits of the same N(0, I) in 4 dimensions by slowly mixing chains (4 chains of 20000
    AR(1) draws each, autocorrelation time 99): the true divergence is 0. On all draws (or a random 4000 of
    them) near copies from one chain make the estimate ~0.1 nats with a 0.01 error bar; reduced to each
    chain's ESS (a few hundred draws in all) the estimate is within 3 of its stated errors of 0, and the
    stated error is that of the few hundred, not of the 80000. The same in the layout of an emcee fit's
    ensembles (ensemble, step, walker, d; here 8 independent walkers of 2500 steps in each of 4 ensembles),
    whose ESS is that of the walker mean (bayescal.inference.convergence)."""
    rng = np.random.default_rng(3)
    names = ["a", "b", "c", "d"]
    write_posterior(tmp_path / "before.nc", ar1_chains(rng, 4, 20000, 4, 99.0), names)
    write_posterior(tmp_path / "after.nc", ar1_chains(rng, 4, 20000, 4, 99.0), names)
    doc = posterior_gain(tmp_path / "before.nc", tmp_path / "after.nc")
    assert abs(doc["kl_nats"]) < 3 * doc["mc_se_nats"], doc
    assert doc["draws_after"] == 80000 and 200 < doc["n_after"] < 2000 and doc["mc_se_nats"] > 0.015, doc
    after, before = (ar1_chains(rng, 32, 2500, 4, 99.0).reshape(4, 8, 2500, 4).transpose(0, 2, 1, 3)
                     for _ in range(2))
    res = realised_gain(after, before)
    assert abs(res.kl_nats) < 3 * res.mc_se_nats and res.draws_after == 80000 and res.n_after < 2000, res


def test_gain_refuses_shared_draws_too_few_draws_and_a_file_without_a_posterior(tmp_path, capsys):
    """One line (exit 2) for: the same posterior twice (each draw would find itself at distance 0 among the
    draws before: the estimate was -0.26 nats), too few independent draws for k = 5, and a netCDF without a
    posterior group."""
    import arviz as az

    from bayescal.cli import main

    rng = np.random.default_rng(4)
    names = ["a", "b"]
    write_posterior(tmp_path / "post.nc", rng.normal(size=(2, 1000, 2)), names)
    write_posterior(tmp_path / "short.nc", rng.normal(size=(2, 5, 2)), names)
    az.from_dict(prior={"a": rng.normal(size=(1, 100))}).to_netcdf(tmp_path / "prior_only.nc")
    for other, needle in (("post.nc", "share 2000 of the 2000 draws after"),
                          ("short.nc", "too few independent draws"), ("prior_only.nc", "no posterior group")):
        capsys.readouterr()
        assert main(["gain", str(tmp_path / "post.nc"), str(tmp_path / other)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, err
