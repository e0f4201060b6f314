"""The realised information gain (bayescal.planning.gain): the kNN divergence estimator against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.planning.gain import realised_gain


def _gaussian_kl(mu_p, cov_p, mu_q, cov_q) -> float:
    """KL(N_p || N_q) in nats (the closed form for two multivariate normals)."""
    d = len(mu_p)
    iq = np.linalg.inv(cov_q)
    dm = np.asarray(mu_q) - np.asarray(mu_p)
    return 0.5 * (np.trace(iq @ cov_p) + dm @ iq @ dm - d + np.log(np.linalg.det(cov_q) / np.linalg.det(cov_p)))


def test_gain_of_a_measurement_that_pins_two_of_four_parameters():
    """Four parameters; 'after' shrinks two of them to 0.3 sd and moves one by 0.5 sd, as a second experiment
    cutting across a ridge would: the estimate is within 0.1 nat + 3 MC s.e. of the closed form (1.62 nats);
    the reversed divergence KL(before || after), a different number (9.09 nats), is not within that of it,
    so the check can tell them apart; two samples of one distribution give ~0."""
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
    assert abs(res.kl_nats - reverse) > tol
    same = realised_gain(rng.multivariate_normal(np.zeros(d), cov_q, 4000), before)
    assert abs(same.kl_nats) < 0.1 + 3 * same.mc_se_nats


def test_gain_refuses_mismatched_parameters():
    with pytest.raises(ValueError, match="parameters"):
        realised_gain(np.zeros((100, 3)), np.zeros((100, 4)))


def test_gain_command_between_two_posterior_files(tmp_path, capsys):
    """`bayescal gain BEFORE AFTER` on two posterior files (ArviZ layout, chain x draw) reads the parameters
    they share, prints the divergence and each sd before and after, and writes the JSON; a file that is no
    posterior is one line, exit 2."""
    import json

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
    assert "cannot read a posterior" in capsys.readouterr().err
