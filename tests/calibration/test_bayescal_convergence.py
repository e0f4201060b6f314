"""Convergence across independent ensembles (bayescal.inference.convergence): the verdict fails on ensembles stuck in
different places and passes on well-mixed ones, the ESS sees the correlation between walkers, seeds are
reproducible, and a fit writes the cross-ensemble R-hat / ESS into its netCDF."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.inference.convergence import (ESS_MIN, RHAT_MAX, combine_ensembles, cross_ensemble_diagnostics,
                                           ensemble_seed)
from bayescal.experiment.config import load_experiment
from bayescal.inference.likelihood import PosteriorModel
from bayescal.inference.sampling import sample_ensembles, sample_posterior
from bayescal.testing import ExactRateModel

from bayescal_helpers import PARAMS_2

SIM = ["--simulator", "bayescal.testing:beverloo_ridge", "--workers", "1"]


def _ar1(rng, shape, rho):
    """Stationary unit-variance AR(1) series along axis 1."""
    x = np.empty(shape)
    x[:, 0] = rng.standard_normal(x[:, 0].shape)
    for t in range(1, shape[1]):
        x[:, t] = rho * x[:, t - 1] + np.sqrt(1 - rho ** 2) * rng.standard_normal(x[:, t].shape)
    return x


# ---- the diagnostic on synthetic draws ---------------------------------------------------------------
def test_verdict_passes_on_well_mixed_ensembles():
    rng = np.random.default_rng(0)
    x = np.stack([_ar1(rng, (4, 300, 32), 0.5), rng.standard_normal((4, 300, 32))], axis=-1)  # (E, T, W, d)
    dg = cross_ensemble_diagnostics(x, ["a", "b"])
    assert dg.ok and dg.ok_per_parameter.all()
    assert np.all(dg.rhat < RHAT_MAX) and np.all(dg.ess_bulk >= ESS_MIN) and np.all(dg.ess_tail >= ESS_MIN)
    assert dg.ensembles == 4 and dg.draws == 4 * 300 * 32
    text = dg.table()
    assert "converged" in text and "NOT" not in text and f"R-hat < {RHAT_MAX:g}" in text and f">= {ESS_MIN}" in text


def test_verdict_fails_when_ensembles_are_stuck_in_different_places():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((4, 300, 32, 2))
    x[:2, :, :, 0] += 0.5  # two ensembles sit half a posterior sd away from the other two in parameter a
    dg = cross_ensemble_diagnostics(x, ["a", "b"])
    assert not dg.ok
    assert dg.rhat[0] > RHAT_MAX and not dg.ok_per_parameter[0]
    assert dg.ok_per_parameter[1]  # b is fine
    assert dg.ensemble_mean[:2, 0].min() > dg.ensemble_mean[2:, 0].max()
    assert "NOT converged" in dg.table()
    # two ensembles, each mixing well on its own but in different places: also caught
    y = rng.standard_normal((2, 300, 16, 1))
    y[1] += 1.0
    dg2 = cross_ensemble_diagnostics(y)
    assert not dg2.ok and dg2.rhat[0] > 1.1
    assert np.all(dg2.ensemble_ess_bulk > ESS_MIN)  # within each ensemble nothing looks wrong


def test_ess_sees_the_correlation_between_walkers():
    """Walkers sharing a slow common component (as walkers of one ensemble do): the ESS of the mean over all
    draws is known; walkers taken as independent chains overstate it many times, the ensemble ESS does not."""
    rng = np.random.default_rng(2)
    E, T, W, rho, sa2, sb2 = 4, 600, 32, 0.9, 0.2, 0.8
    a = _ar1(rng, (E, T), rho)
    x = np.sqrt(sa2) * a[:, :, None] + np.sqrt(sb2) * rng.standard_normal((E, T, W))
    truth = (sa2 + sb2) / (sa2 * (1 + rho) / (1 - rho) / (E * T) + sb2 / (E * T * W))
    dg = cross_ensemble_diagnostics(x[..., None])
    assert dg.ess_bulk[0] == pytest.approx(truth, rel=0.3)
    from bayescal.inference.netcdf import _import_arviz

    naive = float(_import_arviz().ess(np.transpose(x, (0, 2, 1)).reshape(E * W, T), method="bulk"))
    assert naive > 5 * truth  # what walkers-as-chains would have said


def test_one_walker_per_ensemble_gives_arviz_own_numbers():
    from bayescal.inference.netcdf import _import_arviz

    az = _import_arviz()
    rng = np.random.default_rng(3)
    y = _ar1(rng, (4, 1500), 0.8)
    dg = cross_ensemble_diagnostics(y[:, :, None])  # (E, T, d): ordinary chains
    assert dg.rhat[0] == pytest.approx(float(az.rhat(y, method="rank")), rel=1e-12)
    assert dg.ess_bulk[0] == pytest.approx(float(az.ess(y, method="bulk")), rel=0.01)
    assert dg.ess_tail[0] == pytest.approx(float(az.ess(y, method="tail")), rel=0.01)


def test_one_ensemble_still_gets_a_verdict():
    rng = np.random.default_rng(4)
    dg = cross_ensemble_diagnostics(rng.standard_normal((1, 400, 32, 2)))
    assert np.all(np.isfinite(dg.rhat)) and dg.ok and "1 ensemble" in dg.table()
    drift = rng.standard_normal((1, 400, 32, 1)) + np.linspace(0, 2, 400)[None, :, None, None]
    assert not cross_ensemble_diagnostics(drift).ok  # a chain still moving fails its halves


# ---- sampling several ensembles ----------------------------------------------------------------------
@pytest.fixture
def exp2(write_experiment):
    return load_experiment(write_experiment("two.toml", params=PARAMS_2))


def test_ensembles_are_independent_reproducible_and_laid_out_as_chains(exp2):
    model = PosteriorModel(exp2, ExactRateModel(exp2.names))
    kw = dict(walkers=16, block_steps=500, max_steps=1500, autocorr_multiple=20, seed=5)
    res = sample_ensembles(model, ensembles=3, **kw)
    again = sample_ensembles(model, ensembles=3, **kw)
    assert np.array_equal(res.samples, again.samples) and np.array_equal(res.diagnostics.rhat, again.diagnostics.rhat)
    seeds = [r.seed for r in res.ensembles]
    assert seeds[0] == 5 and len(set(seeds)) == 3 and seeds == [ensemble_seed(5, k) for k in range(3)]
    starts = [r.chain[0] for r in res.ensembles]  # independent initial walkers
    assert not np.allclose(starts[0], starts[1]) and not np.allclose(starts[1], starts[2])
    # ensemble 0 is the single-ensemble sampler with the fit's seed, bit for bit
    one = sample_posterior(model, **kw)
    assert np.array_equal(res.ensembles[0].chain, one.chain)
    # one ensemble combined: the same kept draws, as one chain in step order (walkers of a step together)
    assert np.array_equal(combine_ensembles([one]).samples[0], one.samples.transpose(1, 0, 2).reshape(-1, 2))
    # layout: chain = ensemble, draw = kept step x walkers + walker; the same count in every chain
    S = res.samples
    E, W, T = 3, 16, res.n_draws
    assert S.shape == (E, T * W, 2) and res.lp_samples.shape == (E, T * W)
    for e, r in enumerate(res.ensembles):
        kept = r.chain[res.starts[e]::res.thin][:T]
        assert np.array_equal(S[e], kept.reshape(T * W, 2))
        assert np.array_equal(res.lp_samples[e], r.lp[res.starts[e]::res.thin][:T].ravel())
        steps, walkers = res.step_of_draw[e], res.walker_of_draw[e]  # each draw's own step and walker
        assert np.array_equal(S[e], r.chain[steps, walkers])
        assert res.starts[e] >= r.burn
    assert res.converged == (res.reached_target and res.diagnostics.ok)
    line = res.summary()
    assert line.startswith("emcee: 3 ensemble(s) x 16 walkers") and "R-hat" in line and "ESS bulk" in line


# ---- a fit on the cheap simulator --------------------------------------------------------------------
def test_fit_writes_the_cross_ensemble_diagnostics_to_the_netcdf(tmp_path, write_experiment, capsys):
    from bayescal.cli import main
    from bayescal.inference.netcdf import read_idata

    cfg = write_experiment(params=PARAMS_2, n=14)
    assert main(["design", str(cfg), "--no-progress", *SIM]) == 0
    post = tmp_path / "post.nc"
    rc = main(["fit", str(cfg), "--out", str(post), "--ensembles", "3"])
    out = capsys.readouterr().out
    back = read_idata(post)
    ss = back.sample_stats
    E, W = 3, 16
    assert int(ss.attrs["ensembles"]) == E and back.posterior.sizes["chain"] == E
    for v in ("rhat_across_ensembles", "ess_bulk", "ess_tail"):
        assert ss[v].dims == ("parameter",) and list(ss[v].coords["parameter"].values) == ["mu0", "rho"], v
    for v in ("ensemble_seed", "ensemble_n_steps", "ensemble_reached_target", "ensemble_acceptance"):
        assert ss[v].dims == ("ensemble",) and ss[v].size == E, v
    assert ss["ensemble_tau"].shape == (E, 2) and ss["ensemble_mean"].shape == (E, 2)
    assert np.array_equal(ss["walker"].values[0, :2 * W], np.tile(np.arange(W), 2))
    assert float(ss.attrs["rhat_max_threshold"]) == RHAT_MAX and float(ss.attrs["ess_min_threshold"]) == ESS_MIN
    ok = bool(int(ss.attrs["convergence_ok"]))
    assert int(back.posterior.attrs["convergence_ok"]) == int(ok)
    assert rc == (0 if int(ss.attrs["converged"]) else 1)
    # the stored numbers are the diagnostic of the stored draws (draw -> kept step x walkers + walker)
    D = np.stack([back.posterior[n].values for n in ("mu0", "rho")], axis=-1)  # (chain, draw, d)
    D = D.reshape(E, D.shape[1] // W, W, 2)
    dg = cross_ensemble_diagnostics(D, ["mu0", "rho"])
    assert np.allclose(dg.rhat, ss["rhat_across_ensembles"].values)
    assert np.allclose(dg.ess_bulk, ss["ess_bulk"].values) and np.allclose(dg.ess_tail, ss["ess_tail"].values)
    assert ok == dg.ok
    # printed: the status line and the table with its thresholds
    assert "emcee: 3 ensemble(s)" in out and "ESS bulk" in out and f"R-hat < {RHAT_MAX:g}" in out
    assert "convergence (across 3 ensembles" in out


def test_ensembles_setting_and_option_are_checked(tmp_path, write_experiment, capsys):
    from bayescal.cli import main
    from bayescal.errors import ExperimentConfigError

    assert load_experiment(write_experiment()).fit.ensembles == 4  # the default
    assert load_experiment(write_experiment("two.toml", fit="ensembles = 2")).fit.ensembles == 2
    with pytest.raises(ExperimentConfigError, match="fit.ensembles") as e:
        load_experiment(write_experiment("zero.toml", fit="ensembles = 0"))
    assert "\n" not in str(e.value)
    cfg = write_experiment(n=3)
    with pytest.raises(SystemExit) as ex:
        main(["fit", str(cfg), "--ensembles", "0"])
    assert ex.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--ensembles" in err[0] and "must be >= 1" in err[0]
