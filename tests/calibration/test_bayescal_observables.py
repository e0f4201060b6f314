"""Further observables: [observables.NAME] parsing and its errors, the bulk-density extractor against a hand
computation, the joint likelihood (narrower along the rate ridge on a cheap known model; the rate-only path
unchanged on the shipped campaign), fit_campaign's outputs, and the two shipped example configs."""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace

import numpy as np
import pytest

from bayescal.errors import ExperimentConfigError
from bayescal.experiment.config import experiment_from_dict, load_experiment
from bayescal.experiment.observables import (
    EXTRACTORS,
    ObservableError,
    extract,
    observable_training_data,
    settled_bed_top_m,
    settled_bulk_density_kg_m3,
)
from bayescal.inference.likelihood import PosteriorModel
from bayescal.inference.sampling import sample_posterior
from bayescal.testing import ExactRateModel, beverloo_ridge_rate

from bayescal_helpers import PARAMS_2, REPO, FixedRateModel, experiment_text

EXPERIMENTS = REPO / "experiments"
SHIPPED_STORE = REPO / "results" / "proppant_silo" / "campaign.sqlite"

OBS = '''
[observables.bd]
label = "bulk density"
unit = "kg/m3"
value = 1500.0
sigma = 22.5
source = "bulk_density"
synthetic = true
note = "made up for a test"
'''


def _w(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


# ---- parsing -------------------------------------------------------------------------------------
def test_observable_table_is_parsed_and_not_hashed(tmp_path):
    plain = load_experiment(_w(tmp_path, "a.toml", experiment_text()))
    exp = load_experiment(_w(tmp_path, "b.toml", experiment_text(extra=OBS)))
    assert plain.observables == ()
    (o,) = exp.observables
    assert (o.name, o.value, o.sigma, o.source, o.unit, o.synthetic) == ("bd", 1500.0, 22.5, "bulk_density", "kg/m3", True)
    assert o.note == "made up for a test" and o.axis_label == "bulk density (kg/m3)"
    assert exp.config_hash() == plain.config_hash()  # observables do not make a new campaign
    back = experiment_from_dict(exp.to_dict())
    assert back.observables == exp.observables
    assert "observables" not in plain.to_dict()  # the rate-only document is as it was
    # unit defaults to the extractor's; a summary: source takes the config's unit as it is
    t = OBS.replace('unit = "kg/m3"\n', "").replace('source = "bulk_density"', 'source = "summary:settle.ratio"')
    (o2,) = load_experiment(_w(tmp_path, "c.toml", experiment_text(extra=t))).observables
    assert o2.unit == "" and o2.source == "summary:settle.ratio"
    (o3,) = load_experiment(_w(tmp_path, "d.toml", experiment_text(extra=OBS.replace('unit = "kg/m3"\n', "")))).observables
    assert o3.unit == "kg/m3"


BAD_OBS = [
    (lambda t: t.replace('note = "made up for a test"', 'note = "x"\ncolour = "red"'), "observables.bd.colour"),
    (lambda t: t.replace("value = 1500.0\n", ""), "observables.bd.value"),
    (lambda t: t.replace("value = 1500.0", 'value = "heavy"'), "observables.bd.value"),
    (lambda t: t.replace("sigma = 22.5", "sigma = 0.0"), "observables.bd.sigma"),
    (lambda t: t.replace("sigma = 22.5\n", ""), "observables.bd.sigma"),
    (lambda t: t.replace('source = "bulk_density"', 'source = "porosity"'), "observables.bd.source"),
    (lambda t: t.replace('source = "bulk_density"', 'source = "summary:"'), "observables.bd.source"),
    (lambda t: t.replace('source = "bulk_density"\n', ""), "observables.bd.source"),
    (lambda t: t.replace('unit = "kg/m3"', 'unit = "g/cm3"'), "observables.bd.unit"),
    (lambda t: t.replace('note = "made up for a test"', 'note = "  "'), "observables.bd.note"),
    (lambda t: t.replace("synthetic = true", 'synthetic = "yes"'), "observables.bd.synthetic"),
    (lambda t: t.replace("[observables.bd]", "[observables.rate]"), "observables.rate"),
    (lambda t: t.replace("[observables.bd]", "[observables.rho]"), "observables.rho"),
    (lambda t: t.replace("[observables.bd]", '[observables."bulk density"]'), "observables.bulk density"),
    (lambda t: "observables = 3\n" + t.split("[observables.bd]")[0], "observables"),
]


@pytest.mark.parametrize("edit,field", BAD_OBS, ids=[f"{i}-{b[1]}" for i, b in enumerate(BAD_OBS)])
def test_bad_observable_tables_name_the_field_in_one_line(tmp_path, edit, field):
    p = _w(tmp_path, "bad.toml", edit(experiment_text(extra=OBS)))
    with pytest.raises(ExperimentConfigError) as e:
        load_experiment(p)
    msg = str(e.value)
    assert re.search(rf"{re.escape(field)}\b", msg), msg  # the whole field name, not a longer one
    assert "\n" not in msg and msg.startswith(str(p)), msg


# ---- extractors ----------------------------------------------------------------------------------
def _summary(**over):
    """A hand-made run summary: silo D = 100 mm, outlet 40 mm, 45 deg half angle (hopper height
    (50 - 20) mm / tan 45 = 30 mm), 4 mm grains, 0.5 kg inserted, reinsertion box from z_lo = 50 mm."""
    s = {"inserted_mass_kg": 0.5,
         "parameters": {"particles": {"diameter_m": 0.004},
                        "geometry": {"cylinder_diameter_m": 0.1, "outlet_diameter_m": 0.04,
                                     "hopper_half_angle_deg": 45.0}},
         "discharge": {"mode": "recirculating", "reinsert_box_m": [0.047, 0.05, 0.062]}}
    s.update(over)
    return s


def test_bulk_density_of_a_hand_made_summary():
    s = _summary()
    # bed top = z_lo - d = 46 mm; surface = 46 + 2 = 48 mm, above the 30 mm hopper:
    # V = pi 0.03 (0.02^2 + 0.02 0.05 + 0.05^2) / 3 + pi 0.05^2 (0.048 - 0.03) = pi (3.9e-5 + 4.5e-5) = pi 8.4e-5 m3
    assert settled_bed_top_m(s) == pytest.approx(0.046, rel=1e-12)
    expect = 0.5 / (math.pi * 8.4e-5)  # 1894.70 kg/m3
    assert settled_bulk_density_kg_m3(s) == pytest.approx(expect, rel=1e-12)
    assert extract("bulk_density", s) == pytest.approx(expect, rel=1e-12)
    assert EXTRACTORS["bulk_density"].unit == "kg/m3" and EXTRACTORS["settled_bed_top"].unit == "m"
    # a recorded settled_bed_top_m wins over the reinsertion box; here the surface (28 mm) is inside the cone:
    # r(0.028) = 0.02 + 0.028 tan 45 = 0.048; V = pi 0.028 (0.02^2 + 0.02 0.048 + 0.048^2) / 3 = pi 3.4197333e-5
    s2 = _summary(settled_bed_top_m=0.026)
    assert settled_bed_top_m(s2) == 0.026
    assert settled_bulk_density_kg_m3(s2) == pytest.approx(0.5 / (math.pi * 0.028 * 0.003664 / 3.0), rel=1e-12)


def test_late_over_early_rate_is_the_halves_ratio_of_a_decelerating_emptying():
    # a parabola m(t) = 1 - a t + b t^2 sampled at 100 Hz: each half's OLS slope is the derivative at the middle
    # of its samples (uniform sampling, exact for a quadratic), so the ratio is known; a straight line gives 1,
    # a time-window fit and a steady column record none
    from dem.analysis import emptying_rate, late_over_early, steady_rate

    t = np.arange(0.0, 6.0, 0.01)
    a, b = 0.3, 0.01
    mass = 1.0 - a * t + b * t ** 2
    first, second, ratio = late_over_early(t, mass)
    mid = []
    for lo, hi in ((0.2, 0.5), (0.5, 0.8)):
        sel = ((1.0 - mass) >= lo) & ((1.0 - mass) <= hi)
        mid.append(t[sel].mean())
    assert first == pytest.approx(a - 2 * b * mid[0], rel=1e-9) and second == pytest.approx(a - 2 * b * mid[1], rel=1e-9)
    fit = emptying_rate(t, mass)
    assert fit.late_over_early == pytest.approx(ratio) and ratio < 0.99
    assert emptying_rate(t, 1.0 - a * t).late_over_early == pytest.approx(1.0, abs=1e-12)
    assert emptying_rate(t, mass, time_window_s=(0.5, 2.0)).late_over_early is None
    assert steady_rate(t, a * t, transient_s=0.5).late_over_early is None
    # the extractor reads it; a run that does not record it is refused, naming what records it
    assert extract("late_over_early_rate", {"rate_fit": {"late_over_early": ratio}}) == ratio
    with pytest.raises(ObservableError, match="only an emptying run"):
        extract("late_over_early_rate", {"rate_fit": {"late_over_early": None}})
    assert EXTRACTORS["late_over_early_rate"].unit == "-" and EXTRACTORS["late_over_early_rate"].scenario == "silo"


def test_extractor_errors_name_the_missing_field():
    s = _summary()
    del s["discharge"]
    with pytest.raises(ObservableError, match="settled_bed_top_m.*reinsert_box_m"):
        settled_bulk_density_kg_m3(s)
    with pytest.raises(ObservableError, match="inserted_mass_kg"):
        settled_bulk_density_kg_m3({k: v for k, v in _summary().items() if k != "inserted_mass_kg"})
    s = _summary()
    s["parameters"]["geometry"]["outlet_diameter_m"] = -1.0
    with pytest.raises(ObservableError, match="outlet_diameter_m"):
        settled_bulk_density_kg_m3(s)
    assert extract("summary:parameters.particles.diameter_m", _summary()) == 0.004
    with pytest.raises(ObservableError, match="discharge.mode"):
        extract("summary:discharge.mode", _summary())  # a string, not a number


@pytest.mark.skipif(not SHIPPED_STORE.exists(), reason="shipped campaign store not present")
def test_bulk_density_of_the_shipped_campaign_runs():
    """The fallback reproduces the DEM's reinsertion-box rule (z_lo = bed_top + d) on every stored run; the
    settled bed top lies in 24.5-26.5 mm, rises with mu0 (corr > 0.5) and is unrelated to the rate (|corr| <
    0.3), and the bulk density is rho times a packing of 0.44-0.52."""
    from bayescal.experiment.observables import done_run_summaries
    from bayescal.campaign.store import CampaignStore

    exp = load_experiment(EXPERIMENTS / "proppant_silo.toml", resolve_dem=False)
    with CampaignStore.open(SHIPPED_STORE) as st:
        top = observable_training_data(st, exp.names, "settled_bed_top")
        bd = observable_training_data(st, exp.names, "bulk_density")
        sums = done_run_summaries(st)
        _, rate, _ = st.training_data(exp.names)
    assert top.y.size == bd.y.size == rate.size >= 40 and not bd.skipped  # every done run records it
    for rid, t in zip(top.run_ids, top.y):
        s = sums[int(rid)]
        assert t + s["parameters"]["particles"]["diameter_m"] == pytest.approx(s["discharge"]["reinsert_box_m"][1], abs=1e-15)
    assert 0.0245 < top.y.min() and top.y.max() < 0.0265
    assert np.corrcoef(top.X[:, 0], top.y)[0, 1] > 0.5
    assert abs(np.corrcoef(rate, top.y)[0, 1]) < 0.3
    packing = bd.y / bd.X[:, 2]
    assert 0.44 < packing.min() and packing.max() < 0.52


# ---- joint likelihood on a cheap known model -----------------------------------------------------
def _packing(mu0):
    return 0.6 * np.exp(-0.3 * (np.asarray(mu0, dtype=float) - 0.3))


class ExactBulkModel:
    """Noise-free bulk density rho x packing(mu0) of the 2-parameter (mu0, rho) toy, sd 0."""

    def predict(self, X, return_std=False):
        X = np.atleast_2d(np.asarray(X, dtype=float))
        mu = X[:, 1] * _packing(X[:, 0])
        return (mu, np.zeros_like(mu)) if return_std else mu


TRUTH = {"mu0": 0.3, "rho": 2600.0}


@pytest.fixture
def toy2(tmp_path):
    """(mu0, rho) toy measured at TRUTH: rate (sigma 0.02 kg/s) and bulk density (sigma 1.5 %)."""
    y = float(beverloo_ridge_rate(mu0=TRUTH["mu0"], rho=TRUTH["rho"]))
    b = float(TRUTH["rho"] * _packing(TRUTH["mu0"]))
    obs = f'''
[observables.bulk_density]
value = {b!r}
sigma = {0.015 * b!r}
source = "bulk_density"
'''
    text = experiment_text(params=PARAMS_2, extra=obs).replace("rate_kg_s = 0.47", f"rate_kg_s = {y!r}")
    joint = load_experiment(_w(tmp_path, "joint.toml", text))
    return joint, replace(joint, observables=())


def _grid_moments(model, exp, n=401):
    g0 = np.linspace(exp.lows[0], exp.highs[0], n)
    g1 = np.linspace(exp.lows[1], exp.highs[1], n)
    G0, G1 = np.meshgrid(g0, g1, indexing="ij")
    U = np.column_stack([((G0 - exp.lows[0]) / (exp.highs[0] - exp.lows[0])).ravel(),
                         ((G1 - exp.lows[1]) / (exp.highs[1] - exp.lows[1])).ravel()])
    lp = model.log_prob(np.column_stack([G0.ravel(), G1.ravel()]))
    w = np.exp(lp - lp.max())
    w /= w.sum()
    mean_u = w @ U
    cov_u = (U - mean_u).T @ ((U - mean_u) * w[:, None])
    phys = np.column_stack([G0.ravel(), G1.ravel()])
    mean = w @ phys
    sd = np.sqrt(w @ (phys - mean) ** 2)
    return mean, sd, cov_u


def test_joint_posterior_is_narrower_along_the_ridge(toy2):
    """Grid posteriors (401^2, exact models): along the rate-only posterior's long axis (unit box) the joint
    sd is below half the rate-only one; mu0 and rho sds both shrink below 0.6x; the truth stays within 2 sd."""
    joint, single = toy2
    m1 = PosteriorModel(single, ExactRateModel(single.names))
    m2 = PosteriorModel(joint, ExactRateModel(joint.names), observable_models={"bulk_density": ExactBulkModel()})
    _, sd1, cov1 = _grid_moments(m1, single)
    mean2, sd2, cov2 = _grid_moments(m2, joint)
    evals, evecs = np.linalg.eigh(cov1)
    ridge = evecs[:, -1]  # the degenerate direction of the rate-only posterior
    assert evals[-1] > 10 * evals[0]  # it is a ridge to begin with
    along1 = math.sqrt(ridge @ cov1 @ ridge)
    along2 = math.sqrt(ridge @ cov2 @ ridge)
    assert along2 < 0.5 * along1, (along1, along2)
    assert np.all(sd2 < 0.6 * sd1), (sd1, sd2)
    for j, n in enumerate(joint.names):
        assert abs(mean2[j] - TRUTH[n]) < 2 * sd2[j], (n, mean2[j], sd2[j])


def test_sampler_agrees_with_the_grid_on_the_joint_posterior(toy2):
    """emcee on the joint posterior: mean within 0.1 sd, sd within 10 % of the 401^2 grid."""
    joint, _ = toy2
    model = PosteriorModel(joint, ExactRateModel(joint.names), observable_models={"bulk_density": ExactBulkModel()})
    res = sample_posterior(model, walkers=32, block_steps=1000, max_steps=4000, autocorr_multiple=50, seed=3)
    assert res.converged
    S = res.samples.reshape(-1, 2)
    mean, sd, _ = _grid_moments(model, joint)
    for j in range(2):
        assert S[:, j].mean() == pytest.approx(mean[j], abs=0.1 * sd[j])
        assert S[:, j].std() == pytest.approx(sd[j], rel=0.1)





def test_joint_log_prob_is_the_sum_of_the_gaussian_terms(toy2):
    joint, single = toy2
    o = joint.observables[0]
    theta = np.array([[0.3, 2000.0], [0.9, 2000.0]])  # the second is outside the box
    m1 = PosteriorModel(single, FixedRateModel(0.40, 0.03))
    m2 = PosteriorModel(joint, FixedRateModel(0.40, 0.03), observable_models={"bulk_density": FixedRateModel(1500.0, 10.0)})
    var = o.sigma ** 2 + 10.0 ** 2
    term = -0.5 * (o.value - 1500.0) ** 2 / var - 0.5 * math.log(2 * math.pi * var)
    lp1, lp2 = m1.log_prob(theta), m2.log_prob(theta)
    assert lp2[0] == pytest.approx(lp1[0] + term, rel=1e-12)
    assert np.isneginf(lp2[1])
    with pytest.raises(ValueError, match="bulk_density.*no surrogate"):
        PosteriorModel(joint, FixedRateModel(0.4, 0.0))
    with pytest.raises(ValueError, match="'porosity'"):
        PosteriorModel(single, FixedRateModel(0.4, 0.0), observable_models={"porosity": FixedRateModel(1.0, 0.0)})


# ---- the shipped campaign: rate-only path unchanged -----------------------------------------------
# log_prob of proppant_silo.toml at these points, recorded with the code before observables existed (GP on
# the 40 shipped runs, n_restarts_optimizer=0, random_state=1). A change of the likelihood (a term added,
# the log-variance term dropped, the correction applied differently) moves them by far more than 1e-6.
THETA_SHIPPED = [[0.3, 0.01, 3000.0, 0.5], [0.6, 0.05, 3200.0, 0.3], [0.1, 0.09, 2800.0, 0.8],
                 [0.44, 0.05, 3165.0, 0.55]]
LP_SHIPPED = [-2.495615804648729, -2.57480047072191, -2.4612057878819242, -2.4488213672574686]


@pytest.mark.skipif(not SHIPPED_STORE.exists() or not (EXPERIMENTS / "design-silo.toml").exists(),
                    reason="shipped campaign not present")
def test_shipped_single_observable_log_prob_unchanged():
    from bayescal.campaign.store import CampaignStore
    from bayescal.emulator.surrogate import RateSurrogate

    from dataclasses import replace

    from bayescal.experiment.config import Correction

    # the regression numbers were taken without a model correction; the shipped config now has the fidelity
    # study's, so it is set back to 1 +- 0 here (the correction's own algebra: tests/test_fidelity.py)
    exp = load_experiment(EXPERIMENTS / "proppant_silo.toml")
    exp = replace(exp, correction=Correction(factor=1.0, sigma=0.0))
    assert exp.observables == ()
    with CampaignStore.open(exp.store_path()) as st:
        st.check_experiment(exp)
        X, y, run_ids = st.training_data(exp.names)
        od = observable_training_data(st, exp.names, "bulk_density")
        point_of = {r.run_id: r.point_index for r in st.runs("done")}
    # the regression numbers are those of the 40 runs of the Latin-hypercube design (points 0-31); later
    # refinement points are left out so the store can grow
    lhs = np.array([point_of[int(r)] < 32 for r in run_ids])
    X, y = X[lhs], y[lhs]
    keep = np.array([point_of[int(r)] < 32 for r in od.run_ids])
    od = replace(od, X=od.X[keep], y=od.y[keep], run_ids=od.run_ids[keep], points=od.points[keep])
    assert y.size == od.y.size == 40
    sur = RateSurrogate(exp.lows, exp.highs, exp.names, n_restarts_optimizer=0, random_state=1).fit(X, y)
    theta = np.array(THETA_SHIPPED)
    lp = PosteriorModel(exp, sur).log_prob(theta)
    np.testing.assert_allclose(lp, LP_SHIPPED, rtol=1e-6, atol=0)
    # and it is the documented rate term exactly
    mu, sd = sur.predict(theta, return_std=True)
    var = 0.02 ** 2 + sd ** 2
    expect = exp.log_prior(theta) - 0.5 * (0.47 - mu) ** 2 / var - 0.5 * np.log(2 * np.pi * var)
    np.testing.assert_allclose(lp, expect, rtol=1e-12)
    # the bulk-density config adds exactly its own term to the same rate term
    bexp = replace(load_experiment(EXPERIMENTS / "proppant_silo_bulk_density.toml"), correction=exp.correction)
    bsur = RateSurrogate(exp.lows, exp.highs, exp.names, n_restarts_optimizer=0, random_state=1).fit(od.X, od.y)
    o = bexp.observables[0]
    bm, bsd = bsur.predict(theta, return_std=True)
    bvar = o.sigma ** 2 + bsd ** 2
    joint = PosteriorModel(bexp, sur, observable_models={"bulk_density": bsur}).log_prob(theta)
    np.testing.assert_allclose(joint, lp - 0.5 * (o.value - bm) ** 2 / bvar - 0.5 * np.log(2 * np.pi * bvar),
                               rtol=1e-12)


# ---- the shipped example configs -----------------------------------------------------------------
@pytest.mark.skipif(not (EXPERIMENTS / "design-silo.toml").exists(), reason="design-silo.toml not shipped")
@pytest.mark.parametrize("name", ["proppant_silo_density_prior", "proppant_silo_bulk_density"])
def test_example_configs_reuse_the_shipped_campaign(name):
    base = load_experiment(EXPERIMENTS / "proppant_silo.toml")
    exp = load_experiment(EXPERIMENTS / f"{name}.toml")
    assert exp.config_hash() == base.config_hash()
    assert exp.store_path() == base.store_path() and exp.dem_model == base.dem_model
    assert exp.measurement == base.measurement and exp.correction == base.correction
    assert exp.references == base.references
    if name == "proppant_silo_density_prior":
        assert exp.observables == ()
        changed = [(a.name, a.prior) for a, b in zip(exp.parameters, base.parameters) if a != b]
        assert changed == [("rho", "normal")]
        rho = exp.parameters[exp.names.index("rho")]
        assert rho.low < rho.mean < rho.high and 0 < rho.sd < 0.05 * rho.mean
    else:
        assert exp.parameters == base.parameters
        (o,) = exp.observables
        assert (o.name, o.source, o.unit, o.synthetic) == ("bulk_density", "bulk_density", "kg/m3", True)
        assert "NOT A MEASUREMENT" in o.note
        assert o.sigma == pytest.approx(0.015 * o.value, rel=1e-3)


@pytest.mark.skipif(not SHIPPED_STORE.exists(), reason="shipped campaign store not present")
def test_synthetic_bulk_density_is_the_recorded_runs_value():
    """The file says its value is stored run 32's bulk density: check it (to the 0.01 kg/m3 written)."""
    from bayescal.campaign.store import CampaignStore

    exp = load_experiment(EXPERIMENTS / "proppant_silo_bulk_density.toml", resolve_dem=False)
    o = exp.observables[0]
    with CampaignStore.open(SHIPPED_STORE) as st:
        od = observable_training_data(st, exp.names, o.source)
    i = list(od.run_ids).index(32)
    assert od.y[i] == pytest.approx(o.value, abs=0.01)
    assert od.X[i, exp.names.index("mu0")] == pytest.approx(0.1724, abs=1e-4)


# ---- fit_campaign with an observable -------------------------------------------------------------
def _bulk_sim(params, seed, threads=1):
    """beverloo_ridge plus a bulk density rho x packing(mu0) (0.5 % seeded noise) in the summary."""
    from bayescal.testing import beverloo_ridge

    out = beverloo_ridge(params, seed)
    rng = np.random.default_rng([seed, 11])
    out.summary["bulk_density_kg_m3"] = float(params["rho"] * _packing(params["mu0"]) * (1 + 0.005 * rng.standard_normal()))
    return out


def test_fit_campaign_records_and_saves_the_observable(tmp_path, toy2):
    from bayescal.inference.netcdf import read_idata
    from bayescal.inference.posterior import fit_campaign
    from bayescal.campaign.runner import run_campaign
    from bayescal.campaign.store import CampaignStore
    from bayescal.emulator.surrogate import RateSurrogate

    joint, _ = toy2
    o = replace(joint.observables[0], source="summary:bulk_density_kg_m3", unit="kg/m3", synthetic=True,
                note="toy truth")
    exp = replace(joint, observables=(o,), measurement=replace(joint.measurement, sigma_kg_s=0.02))
    st = CampaignStore.create(tmp_path / "c.sqlite", exp, simulator="test:bulk")
    st.ensure_design(exp, 20, 2, 2)
    run_campaign(st, _bulk_sim, workers=1, progress=False, log=lambda s: None)
    logs: list[str] = []
    _, res = fit_campaign(st, exp, tmp_path / "post.nc", log=logs.append)
    assert any("bulk_density surrogate" in s for s in logs)
    back = read_idata(tmp_path / "post.nc")
    assert float(back.observed_data["bulk_density"].values[0]) == pytest.approx(o.value)
    at = back.observed_data["bulk_density"].attrs
    assert at["units"] == "kg/m3" and float(at["sigma"]) == pytest.approx(o.sigma) and int(at["synthetic"]) == 1
    assert at["note"] == "toy truth" and at["source"] == "summary:bulk_density_kg_m3"
    assert back.posterior_predictive["bulk_density"].shape == back.posterior["mu0"].shape
    assert back.posterior["bulk_density_model"].shape == back.posterior["mu0"].shape
    assert back.prior["bulk_density_model"].shape[1] == exp.fit.prior_draws
    a = back.posterior.attrs
    assert [d["name"] for d in json.loads(a["observables"])] == ["bulk_density"]
    assert "sigma_k^2 + sigma_GP,k^2" in a["likelihood"] and "bulk_density" in a["surrogate_bulk_density"]
    cd = back.constant_data
    assert np.isfinite(cd["design_bulk_density"].values).all() and cd["design_bulk_density"].size == 22
    assert json.loads(cd.attrs["cv_bulk_density"])["n"] == 22
    path = tmp_path / "post.surrogate.bulk_density.json"
    sur = RateSurrogate.load(path, expected_hash=a["surrogate_bulk_density_training_hash"])
    assert sur.y_.size == 22
    # the posterior model reproduces the predictive mean of the draws it recorded
    S = res.samples.reshape(-1, 2)
    np.testing.assert_allclose(back.posterior["bulk_density_model"].values.ravel(), sur.predict(S), rtol=1e-9)
    # posterior: truth inside 95 %, bulk model near the measured value
    for j, n in enumerate(exp.names):
        lo, hi = np.quantile(S[:, j], [0.025, 0.975])
        assert lo <= TRUTH[n] <= hi, n
