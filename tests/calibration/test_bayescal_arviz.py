"""The posterior file follows ArviZ's conventions (bayescal.inference.convergence, "Layout of the posterior file"):
one chain per emcee ensemble, draws in step order, so ``arviz.rhat`` / ``arviz.summary`` on the written file give the
fit's own R-hat and verdict; a stuck ensemble shows in both; the walker and step of each draw are recoverable; files
of the earlier layout (chains = walkers) still load with the same cross-ensemble numbers."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from bayescal.experiment.config import load_experiment
from bayescal.inference.convergence import CHAIN_LAYOUT, RHAT_MAX, combine_ensembles, summary_diagnostics
from bayescal.inference.likelihood import PosteriorModel
from bayescal.inference.netcdf import _import_arviz, read_idata, to_inference_data, write_idata
from bayescal.inference.sampling import sample_ensembles
from bayescal.testing import ExactRateModel

from bayescal_helpers import PARAMS_2

NAMES = ["mu0", "rho"]
W = 16


def _az_rhat(idata) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = _import_arviz().rhat(idata, var_names=NAMES)
    return np.array([float(r[n]) for n in NAMES])


def _written(tmp_path, model, res, name="post.nc"):
    path = tmp_path / name
    write_idata(to_inference_data(res, model, prior_draws=100), path)
    return read_idata(path)


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    from bayescal_helpers import experiment_text

    d = tmp_path_factory.mktemp("arviz")
    (d / "two.toml").write_text(experiment_text(params=PARAMS_2))
    exp = load_experiment(d / "two.toml")
    model = PosteriorModel(exp, ExactRateModel(exp.names))
    res = sample_ensembles(model, ensembles=3, walkers=W, block_steps=500, max_steps=1500, autocorr_multiple=20,
                           seed=11)
    return {"dir": d, "model": model, "res": res, "idata": _written(d, model, res)}


def test_arviz_rhat_on_the_file_is_the_fits(fitted):
    res, back = fitted["res"], fitted["idata"]
    assert back.posterior.sizes["chain"] == 3 and back.posterior.attrs["chain_layout"] == CHAIN_LAYOUT
    assert back.posterior.sizes["draw"] == res.n_draws * W
    fit_rhat = res.diagnostics.rhat
    stored = json.loads(back.posterior.attrs["rhat_across_ensembles"])
    # the very same computation on the very same array: equal to rounding
    assert _az_rhat(back) == pytest.approx(fit_rhat, rel=1e-12)
    assert [stored[n] for n in NAMES] == pytest.approx(fit_rhat, rel=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        table = _import_arviz().summary(back, var_names=NAMES, round_to="none", kind="diagnostics")
    assert table.loc[NAMES, "r_hat"].to_numpy(dtype=float) == pytest.approx(fit_rhat, rel=1e-12)
    # ... so the R-hat half of the fit's verdict reads the same from arviz
    assert list(_az_rhat(back) < RHAT_MAX) == list(fit_rhat < RHAT_MAX)


def test_one_ensemble_is_one_chain_which_arviz_will_not_judge(fitted, tmp_path):
    """arviz needs two chains for R-hat (NaN with one); the fit's one-ensemble R-hat compares its time halves."""
    res = combine_ensembles(fitted["res"].ensembles[:1])
    back = _written(tmp_path, fitted["model"], res)
    assert back.posterior.sizes["chain"] == 1 and back.posterior.sizes["draw"] == res.n_draws * W
    assert np.all(np.isnan(_az_rhat(back))) and np.all(np.isfinite(res.diagnostics.rhat))
    stored = json.loads(back.posterior.attrs["rhat_across_ensembles"])
    assert [stored[n] for n in NAMES] == pytest.approx(res.diagnostics.rhat, rel=1e-12)


def test_a_stuck_ensemble_shows_in_arviz_as_in_the_fit(fitted, tmp_path):
    """Power: one ensemble displaced by half a posterior sd in rho (as if stuck on another part of the ridge)."""
    base = fitted["res"]
    stuck = [type(r)(**{**r.__dict__, "chain": r.chain.copy()}) for r in base.ensembles]
    sd_rho = float(np.std(base.samples[..., 1]))
    stuck[1].chain[..., 1] += 0.5 * sd_rho
    res = combine_ensembles(stuck)
    back = _written(tmp_path, fitted["model"], res)
    assert not res.diagnostics.ok_per_parameter[1] and res.diagnostics.rhat[1] > RHAT_MAX
    assert _az_rhat(back) == pytest.approx(res.diagnostics.rhat, rel=1e-12)
    assert _az_rhat(back)[1] > RHAT_MAX
    # the layout it replaces would have said otherwise: walkers as chains dilute the displaced ensemble
    # (16 of 48 chains), so arviz's R-hat of it is not the fit's
    S = res.samples.reshape(3, res.n_draws, W, 2)
    old = np.transpose(S, (0, 2, 1, 3)).reshape(3 * W, res.n_draws, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        old_rhat = float(_import_arviz().rhat(old[..., 1], method="rank"))
    assert abs(old_rhat - res.diagnostics.rhat[1]) > 1e-3


def test_walker_and_step_of_each_draw_are_recoverable(fitted):
    res, back = fitted["res"], fitted["idata"]
    ss = back.sample_stats
    assert ss["walker"].dims == ("chain", "draw") and ss["acceptance_fraction"].shape == (3, W)
    x = back.posterior["rho"].values
    for e, r in enumerate(res.ensembles):
        steps, walkers = ss["step"].values[e], ss["walker"].values[e]
        assert np.array_equal(x[e], r.chain[steps, walkers, 1])  # each draw is the emcee draw it says it is
        assert np.array_equal(ss["acceptance_fraction"].values[e], r.acceptance_fraction)
    assert np.array_equal(ss["lp"].values[0], res.ensembles[0].lp[ss["step"].values[0], ss["walker"].values[0]])


def test_a_file_of_the_earlier_layout_still_loads_with_the_same_numbers(fitted, tmp_path):
    """Chains = ensemble x walkers with sample_stats.chain_ensemble (files written before one chain per ensemble)."""
    import xarray as xr

    res, new = fitted["res"], fitted["idata"]
    old = new.copy()
    T = res.n_draws
    post = {}
    for v in new.posterior.data_vars:
        a = new.posterior[v].values  # (E, T*W)
        post[v] = (("chain", "draw"), np.transpose(a.reshape(3, T, W), (0, 2, 1)).reshape(3 * W, T))
    old.posterior = xr.Dataset(post, coords={"chain": np.arange(3 * W), "draw": np.arange(T)},
                               attrs={k: v for k, v in new.posterior.attrs.items() if k != "chain_layout"})
    ss = new.sample_stats.drop_vars(["walker", "step", "lp", "acceptance_fraction"]).drop_dims(["chain", "draw"])
    ss["chain_ensemble"] = ("chain", np.repeat(np.arange(3), W))
    old.sample_stats = ss.assign_coords(chain=np.arange(3 * W))
    path = tmp_path / "old.nc"
    write_idata(old, path)
    back = read_idata(path)
    assert back.posterior.sizes["chain"] == 3 * W and "chain_layout" not in back.posterior.attrs
    a, b = summary_diagnostics(back, NAMES), summary_diagnostics(new, NAMES)
    for n in NAMES:
        assert a[n]["r_hat"] == pytest.approx(b[n]["r_hat"], rel=1e-12)
        assert a[n]["ess_bulk"] == pytest.approx(b[n]["ess_bulk"], rel=1e-9)
