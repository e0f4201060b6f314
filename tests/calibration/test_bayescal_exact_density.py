"""A parameter the rate follows exactly (issue 10 item 3): `exact_exponent` on [parameters.rho].

The design holds rho and spreads its runs over the other parameters, the surrogate carries rho exactly, and
the posterior stays over all four parameters. On the shipped campaign (which varied rho), the rho-exact
surrogate agrees with the plain 4-parameter GP within the plain GP's own leave-one-out error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bayescal_helpers import PARAMS_4

from bayescal.errors import ExperimentConfigError

REPO = Path(__file__).resolve().parents[2]
SHIPPED_STORE = REPO / "results" / "proppant_silo" / "campaign.sqlite"

# rho known to +- 1.5 % (a pycnometer), rate ~ rho^1 exactly: the design holds rho at the prior's mean
EXACT_RHO = PARAMS_4.replace('''low = 1500.0
high = 5500.0
unit = "kg/m³"''', '''low = 3200.0
high = 3600.0
prior = "normal"
mean = 3400.0
sd = 51.0
exact_exponent = 1.0
unit = "kg/m³"''')


def test_exact_parameter_is_held_by_the_design_and_carried_by_the_fit(tmp_path, write_experiment):
    from bayescal.campaign.runner import run_campaign
    from bayescal.campaign.store import CampaignStore
    from bayescal.experiment.config import load_experiment
    from bayescal.inference.netcdf import load_posterior
    from bayescal.inference.posterior import fit_campaign
    from bayescal.testing import beverloo_ridge

    exp = load_experiment(write_experiment(params=EXACT_RHO, n=14), resolve_dem=False)
    assert exp.exact_powers == {"rho": 1.0} and exp.design_dims == [0, 1, 3]
    store = CampaignStore.create(tmp_path / "c.sqlite", exp, simulator="bayescal.testing:beverloo_ridge")
    store.ensure_design(exp, 14, 1, None)
    rows = [r.params for r in store.runs("pending")]
    assert len(rows) == 14 and all(r["rho"] == pytest.approx(3400.0) for r in rows)  # no run spent on rho
    # the others are a Latin hypercube: one point per 1/14 stratum of each free parameter
    U = exp.to_unit(np.array([[r[n] for n in exp.names] for r in rows]))
    for j in exp.design_dims:
        assert sorted(np.floor(U[:, j] * 14).astype(int)) == list(range(14))
    run_campaign(store, beverloo_ridge, workers=1, progress=False, log=lambda s: None)
    post = tmp_path / "post" / "posterior.nc"
    post.parent.mkdir()
    fit_campaign(store, exp, post, log=lambda s: None)
    bundle = load_posterior(post)
    assert bundle.surrogate.exact_powers == {"rho": 1.0} and bundle.surrogate.gp_names == ["mu0", "mur", "cr"]
    # the posterior is over all four; rho's marginal is (near) its prior, N(3400, 51) truncated: the rate
    # alone cannot pull rho away from a 1.5 % prior against a 2 sigma_meas ~ 10 % band
    rho = bundle.draws[:, exp.names.index("rho")]
    assert rho.mean() == pytest.approx(3400.0, abs=25.0) and 35.0 < rho.std() < 60.0
    # the exact part: at fixed friction and restitution, the surrogate's rate scales as rho
    x = np.array([[0.4, 0.05, 3300.0, 0.5], [0.4, 0.05, 3500.0, 0.5]])
    m = bundle.surrogate.predict(x)
    assert m[1] / m[0] == pytest.approx(3500.0 / 3300.0, rel=1e-12)


def test_exact_parameter_changes_the_campaign_hash_and_nothing_else_does():
    from bayescal.experiment.config import experiment_from_dict, load_experiment

    exp = load_experiment(REPO / "experiments" / "proppant_silo.toml")  # the DEM model inlined, as a store keeps it
    doc = exp.to_dict()
    assert experiment_from_dict(doc).config_hash() == exp.config_hash() == "36482f47861db73e"
    doc["parameters"]["rho"]["exact_exponent"] = 1.0
    exact = experiment_from_dict(doc)
    assert exact.config_hash() != exp.config_hash()  # the design puts its runs elsewhere
    assert exact.parameters[2].held_value == pytest.approx(0.5 * (1500.0 + 5500.0))  # uniform: the box centre
    assert experiment_from_dict(exact.to_dict()) == exact


@pytest.mark.parametrize("edit, message", [
    ("exact_exponent = 1.0\ndesign_value = 9000.0", "parameters.rho.design_value = 9000.0 is out of range: must be inside the box"),
    ("design_value = 3000.0", "parameters.rho.design_value = 3000.0 is not allowed without exact_exponent"),
])
def test_bad_exact_settings_are_one_line_errors(write_experiment, edit, message):
    from bayescal.experiment.config import load_experiment

    p = write_experiment(params=PARAMS_4.replace('unit = "kg/m³"', edit + '\nunit = "kg/m³"'))
    with pytest.raises(ExperimentConfigError) as e:
        load_experiment(p, resolve_dem=False)
    assert message in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_exact_parameter_needs_a_positive_box(write_experiment):
    from bayescal.experiment.config import load_experiment

    p = write_experiment(params=PARAMS_4.replace('tie_wall = true', 'tie_wall = true\nexact_exponent = 1.0'))
    with pytest.raises(ExperimentConfigError, match=r"parameters.mur.low = 0.0 is out of range: must be > 0 with exact"):
        load_experiment(p, resolve_dem=False)


def test_rho_exact_surrogate_agrees_with_the_plain_gp_on_the_shipped_campaign():
    # the shipped campaign's runs (rho varied over 1500-5500) fitted both ways; at 300 points of the box the
    # two mean rates differ by less than the plain GP's leave-one-point-out RMSE (measured 2026-12-16: RMS
    # difference 0.0042 kg/s against a LOO RMSE of 0.0093), and the rho-exact GP predicts held-out points
    # better (LOO RMSE 0.0056): carrying rho exactly loses nothing the DEM runs had taught the GP
    from bayescal.campaign.store import CampaignStore
    from bayescal.emulator.surrogate import RateSurrogate
    from bayescal.experiment.config import load_experiment
    exp = load_experiment(REPO / "experiments" / "proppant_silo.toml", resolve_dem=False)
    with CampaignStore.open(SHIPPED_STORE) as st:
        X, y, run_ids = st.training_data(exp.names)
        by_id = {r.run_id: r for r in st.runs("done")}
    points = np.array([by_id[i].point_index for i in run_ids], dtype=int)
    plain = RateSurrogate(exp.lows, exp.highs, exp.names, n_restarts_optimizer=2).fit(X, y, groups=points)
    exact = RateSurrogate(exp.lows, exp.highs, exp.names, n_restarts_optimizer=2,
                          exact_powers={"rho": 1.0}).fit(X, y, groups=points)
    loo = plain.cross_validate().rmse_kg_s
    Xt = exp.to_physical(np.random.default_rng(2).random((300, 4)))
    diff = np.abs(exact.predict(Xt) - plain.predict(Xt))
    assert np.sqrt(np.mean(diff ** 2)) < loo, (np.sqrt(np.mean(diff ** 2)), loo)
    assert exact.cross_validate().rmse_kg_s < loo
