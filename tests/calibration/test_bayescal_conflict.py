"""Model discrepancy in the likelihood (as documented in bayescal.inference.posterior), its one-line config errors, and
the prior-data conflict check of every fit: it fires where the simulator cannot reach the measurement (the
cheap Beverloo ridge with rho held high by a tight prior) and stays quiet where it can; the shipped
measured-density example reuses the shipped campaign, and on that campaign the check fires at rho = 3400
and stays quiet on the shipped experiment."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import integrate, stats

from bayescal.errors import ExperimentConfigError
from bayescal.experiment.config import Correction, experiment_from_dict, load_experiment
from bayescal.inference.conflict import CONFLICT_P, EDGE_MASS, edge_mass, prior_data_check, search_box
from bayescal.inference.likelihood import PosteriorModel
from bayescal.inference.sampling import sample_posterior
from bayescal.testing import ExactRateModel

from bayescal_helpers import REPO, FixedRateModel, experiment_text

EXPERIMENTS = REPO / "experiments"
SHIPPED_STORE = REPO / "results" / "proppant_silo" / "campaign.sqlite"

# friction boxes narrow enough that the Beverloo ridge cannot come down to 0.47 kg/s at rho = 5000
PARAMS_RIDGE = '''
[parameters.mu0]
dem_field = "particle_particle.static_friction"
low = 0.05
high = 0.5

[parameters.mur]
dem_field = "particle_particle.rolling_friction"
low = 0.0
high = 0.05

[parameters.rho]
dem_field = "particles.density_kg_m3"
low = 1500.0
high = 5500.0
unit = "kg/m³"
{rho_prior}
[parameters.cr]
dem_field = "particle_particle.restitution"
low = 0.2
high = 0.9
'''
RHO_HIGH = 'prior = "normal"\nmean = 5000.0\nsd = 50.0\n'


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _ridge_experiment(tmp_path, rho_prior: str = "", extra: str = ""):
    return load_experiment(_write(tmp_path, f"ridge{abs(hash(rho_prior + extra))}.toml",
                                  experiment_text(params=PARAMS_RIDGE.format(rho_prior=rho_prior), extra=extra)))


def _posterior_draws(model: PosteriorModel, steps: int = 2000, seed: int = 3) -> np.ndarray:
    """Posterior draws (n, d) from one short emcee ensemble."""
    res = sample_posterior(model, walkers=16, block_steps=steps, max_steps=steps, autocorr_multiple=1, seed=seed)
    return res.samples.reshape(-1, model.experiment.ndim)


# ---- the discrepancy term of the likelihood --------------------------------------------------------
def test_fixed_discrepancy_enters_the_likelihood_variance_as_documented(write_experiment):
    exp = load_experiment(write_experiment(extra="\n[discrepancy]\nrelative_sigma = 0.05\n"))
    assert exp.discrepancy.active and exp.discrepancy.relative_sigma == 0.05
    theta = np.array([[0.3, 0.01, 2000.0, 0.5], [0.9, 0.01, 2000.0, 0.5]])  # second is outside the box
    m = PosteriorModel(exp, FixedRateModel(0.40, 0.03), correction=Correction(factor=1.1, sigma=0.05))
    lp = m.log_prob(theta)
    model = 1.1 * 0.40
    var = 0.02**2 + (1.1 * 0.03) ** 2 + (0.05 * model) ** 2 + (0.05 * model) ** 2  # meas, GP, s_f, sigma_delta
    expect = exp.log_prior(theta[:1])[0] - 0.5 * (0.47 - model) ** 2 / var - 0.5 * np.log(2 * np.pi * var)
    assert lp[0] == pytest.approx(expect, rel=1e-12)
    assert np.isneginf(lp[1])
    mr, msd = m.rate(theta[:1])
    assert m.total_variance(mr, msd)[0] == pytest.approx(var, rel=1e-12)  # the one home of the variance
    assert "sigma_delta" in m.likelihood_text()
    # replicated measurements scatter with the same total variance
    rep = m.replicate_rate(np.full(200_000, model), np.full(200_000, msd[0]), np.random.default_rng(1))
    assert np.var(rep) == pytest.approx(var, rel=0.02)


def test_no_discrepancy_is_the_old_likelihood_exactly(toy_experiment):
    m = PosteriorModel(toy_experiment, FixedRateModel(0.40, 0.03), correction=Correction(factor=1.1, sigma=0.05))
    assert not toy_experiment.discrepancy.active
    mr, msd = m.rate(np.array([[0.3, 0.01, 2000.0, 0.5]]))
    assert m.total_variance(mr, msd)[0] == 0.02**2 + msd[0] ** 2
    assert "sigma_delta" not in m.likelihood_text()


def test_half_normal_discrepancy_is_marginalised_over_its_prior(write_experiment):
    exp = load_experiment(write_experiment(extra='\n[discrepancy]\nprior = "half_normal"\nscale = 0.08\n'))
    m = PosteriorModel(exp, FixedRateModel(0.40, 0.03), correction=Correction(factor=1.1, sigma=0.05))
    theta = np.array([[0.3, 0.01, 2000.0, 0.5]])
    mr, msd = m.rate(theta)
    mr, msd = float(mr[0]), float(msd[0])
    v0 = 0.02**2 + msd**2

    def dens(s, y=0.47):
        return stats.norm.pdf(y, mr, math.sqrt(v0 + (s * mr) ** 2)) * stats.halfnorm.pdf(s, scale=0.08)

    want = math.log(integrate.quad(dens, 0, np.inf, epsabs=0, epsrel=1e-12)[0])
    assert m.log_prob(theta)[0] - exp.log_prior(theta)[0] == pytest.approx(want, rel=1e-8)
    for y in (0.30, 0.44, 0.60):
        cdf = integrate.quad(lambda s: stats.norm.cdf(y, mr, math.sqrt(v0 + (s * mr) ** 2))
                             * stats.halfnorm.pdf(s, scale=0.08), 0, np.inf, epsrel=1e-12)[0]
        assert m.rate_cdf(y, np.array([mr]), np.array([msd]))[0] == pytest.approx(cdf, abs=1e-9)
    # the mixture's variance: sigma_delta^2 replaced by its prior mean, scale^2
    assert m.total_variance(np.array([mr]), np.array([msd]))[0] == pytest.approx(v0 + (0.08 * mr) ** 2, rel=1e-12)
    rep = m.replicate_rate(np.full(200_000, mr), np.full(200_000, msd), np.random.default_rng(2))
    assert np.var(rep) == pytest.approx(v0 + (0.08 * mr) ** 2, rel=0.02)
    again = experiment_from_dict(exp.to_dict())
    assert again.discrepancy == exp.discrepancy and again.config_hash() == exp.config_hash()


def test_discrepancy_does_not_change_the_campaign_hash(write_experiment, toy_experiment):
    exp = load_experiment(write_experiment("d.toml", extra="\n[discrepancy]\nrelative_sigma = 0.1\nnote = \"x\"\n"))
    assert exp.config_hash() == toy_experiment.config_hash()
    assert experiment_from_dict(exp.to_dict()).discrepancy == exp.discrepancy


BAD_DISCREPANCY = [
    ("relative_sigma = -0.05", "discrepancy.relative_sigma"),
    ("relative_sigma = 1.5", "discrepancy.relative_sigma"),
    ('relative_sigma = "5 %"', "discrepancy.relative_sigma"),
    ("", "discrepancy.relative_sigma"),  # an empty table: missing value
    ('prior = "cauchy"\nscale = 0.05', "discrepancy.prior"),
    ('prior = "half_normal"', "discrepancy.scale"),
    ('prior = "half_normal"\nscale = 0', "discrepancy.scale"),
    ('prior = "half_normal"\nscale = 0.05\nrelative_sigma = 0.05', "discrepancy.relative_sigma"),
    ("relative_sigma = 0.05\nscale = 0.05", "discrepancy.scale"),
    ("relative_sigma = 0.05\nsize = 2", "discrepancy.size"),
]


@pytest.mark.parametrize("body,field", BAD_DISCREPANCY, ids=[f"{b[1]}:{i}" for i, b in enumerate(BAD_DISCREPANCY)])
def test_bad_discrepancy_values_are_one_line_errors(tmp_path, body, field):
    p = _write(tmp_path, "bad.toml", experiment_text(extra=f"\n[discrepancy]\n{body}\n"))
    with pytest.raises(ExperimentConfigError) as e:
        load_experiment(p)
    msg = str(e.value)
    assert field in msg and "\n" not in msg and msg.startswith(str(p)), msg


# ---- the prior-data conflict check -------------------------------------------------------------------
def test_edge_mass_counts_draws_within_two_percent_of_a_bound():
    lo, hi = np.array([0.0, 10.0]), np.array([1.0, 20.0])
    d = np.column_stack([np.linspace(0, 1, 10001), np.full(10001, 19.9)])
    low, high = edge_mass(d, lo, hi)
    assert low[0] == pytest.approx(0.02, abs=2e-4) and high[0] == pytest.approx(0.02, abs=2e-4)
    assert low[1] == 0.0 and high[1] == 1.0


def test_conflict_check_fires_where_the_simulator_cannot_reach_the_measurement(tmp_path):
    exp = _ridge_experiment(tmp_path, RHO_HIGH)
    model = PosteriorModel(exp, ExactRateModel(exp.names))
    chk = prior_data_check(model, _posterior_draws(model), n_prior=5000)
    assert chk.conflict and chk.tail_p < CONFLICT_P and chk.tail_p < 1e-6
    # the closest the ridge gets at rho ~ 5000 is the most frictional corner of the box, rho 3 sd low
    from bayescal.testing import beverloo_ridge_rate

    lo, hi = search_box(exp)
    assert lo[2] == pytest.approx(4850.0) and hi[2] == pytest.approx(5150.0)
    corner = float(beverloo_ridge_rate(mu0=0.5, mur=0.05, rho=4850.0, cr=0.2))
    assert chk.closest_rate == pytest.approx(corner, rel=1e-3)
    assert np.allclose(chk.closest_theta, [0.5, 0.05, 4850.0, 0.2], rtol=1e-3, atol=1e-4)
    assert chk.closest_z == pytest.approx((corner - 0.47) / 0.02, rel=1e-3) and not chk.reproduces
    # the posterior presses against the high friction bounds
    piled = {(n, side) for n, side, _, _ in chk.piles}
    assert {("mu0", "high"), ("mur", "high")} <= piled
    lines = chk.log_lines()
    assert all("\n" not in s for s in lines)
    assert lines[0].startswith("prior-data check:")
    assert any(s.startswith("warning: prior-data conflict") for s in lines)
    assert sum(s.startswith("warning: the posterior piles against the box") for s in lines) == len(chk.piles)
    a = chk.as_attrs()
    assert a["prior_data_conflict"] == 1 and json.loads(a["prior_data_check"])["conflict"] is True


def test_conflict_check_is_quiet_where_the_simulator_reaches_the_measurement(tmp_path):
    exp = _ridge_experiment(tmp_path)  # rho uniform over the box: the ridge passes through 0.47 kg/s
    model = PosteriorModel(exp, ExactRateModel(exp.names))
    chk = prior_data_check(model, _posterior_draws(model), n_prior=5000)
    assert not chk.conflict and chk.tail_p > 0.05
    assert chk.reproduces and abs(chk.closest_z) < 0.05 and chk.closest_rate == pytest.approx(0.47, abs=2e-3)
    assert chk.piles == []
    assert [s for s in chk.log_lines() if s.startswith("warning")] == []
    assert chk.as_attrs()["prior_data_conflict"] == 0


def test_a_discrepancy_loosens_the_check(tmp_path):
    exp = _ridge_experiment(tmp_path, RHO_HIGH)
    wide = _ridge_experiment(tmp_path, RHO_HIGH, extra="\n[discrepancy]\nrelative_sigma = 0.3\n")
    a = prior_data_check(PosteriorModel(exp, ExactRateModel(exp.names)), exp.sample_prior(100, 0), n_prior=5000)
    b = prior_data_check(PosteriorModel(wide, ExactRateModel(wide.names)), wide.sample_prior(100, 0), n_prior=5000)
    assert b.tail_p > a.tail_p and abs(b.closest_z) < abs(a.closest_z)


def test_report_section_says_whether_the_model_reaches_the_measurement(tmp_path):
    from bayescal.reporting.report.document import _plain, label_inline, Note, Table
    from bayescal.reporting.report.sections import _conflict_section, _Ctx

    for rho_prior, reach in ((RHO_HIGH, False), ("", True)):
        exp = _ridge_experiment(tmp_path, rho_prior)
        model = PosteriorModel(exp, ExactRateModel(exp.names))
        chk = prior_data_check(model, _posterior_draws(model, steps=1000), n_prior=2000)
        idata = SimpleNamespace(posterior=SimpleNamespace(attrs=chk.as_attrs()))
        labels = {p.name: label_inline(p.label, p.name) for p in exp.parameters}
        c = _Ctx(store=None, exp=exp, idata=idata, posterior_path=tmp_path / "p.nc", work=tmp_path, fig_dir=tmp_path,
                 log=lambda s: None, labels=labels)
        blocks = _conflict_section(c)
        note = next(b for b in blocks if isinstance(b, Note))
        text = _plain(note.text)
        assert any(isinstance(b, Table) for b in blocks)
        if reach:
            assert "The model reaches the measurement" in text and note.kind == "ok" and "no conflict" in text
        else:
            assert "No parameter set reproduces the measurement" in text and note.kind == "warn"
            assert f"{chk.closest_rate:.3f} kg/s" in text and "σ above the measurement" in text
            assert "within 3 sd of its prior (5000 ± 50 kg/m³)" in text and "(box bound)" in text
    # an old posterior without the check
    c.idata = SimpleNamespace(posterior=SimpleNamespace(attrs={}))
    assert any(isinstance(b, Note) and b.kind == "missing" for b in _conflict_section(c))


def test_fit_warns_and_stores_the_check(tmp_path, capsys):
    from bayescal.cli import main
    from bayescal.inference.netcdf import read_idata

    quiet = _write(tmp_path, "quiet.toml", experiment_text(params=PARAMS_RIDGE.format(rho_prior=""), n=14))
    high = _write(tmp_path, "high.toml", experiment_text(params=PARAMS_RIDGE.format(rho_prior=RHO_HIGH), n=14))
    assert main(["design", str(quiet), "--no-progress", "--simulator", "bayescal.testing:beverloo_ridge",
                 "--workers", "1"]) == 0
    capsys.readouterr()
    fit = ["--walkers", "16", "--max-steps", "500", "--block-steps", "500"]
    for cfg, fires in ((quiet, False), (high, True)):
        out = tmp_path / f"{cfg.stem}.nc"
        assert main(["fit", str(cfg), "--out", str(out), *fit]) in (0, 1)
        err = capsys.readouterr().err.splitlines()
        assert sum(s.startswith("prior-data check:") for s in err) == 1
        assert any(s.startswith("warning: prior-data conflict") for s in err) is fires
        a = read_idata(out).posterior.attrs
        assert int(a["prior_data_conflict"]) == int(fires)
        assert (float(a["prior_predictive_tail_p"]) < CONFLICT_P) is fires
        chk = json.loads(a["prior_data_check"])
        assert len(chk["edge_high"]) == 4 and chk["thresholds"]["edge_mass"] == EDGE_MASS


# ---- the shipped measured-density example ---------------------------------------------------------
def _at_density(base, mean: float, sd: float):
    """proppant_silo with rho's prior N(mean, sd) on the same box and campaign: the measured density asked of
    the shipped campaign."""
    import dataclasses

    params = tuple(dataclasses.replace(p, prior="normal", mean=mean, sd=sd) if p.name == "rho" else p
                   for p in base.parameters)
    return dataclasses.replace(base, parameters=params)


@pytest.mark.skipif(not (EXPERIMENTS / "design-silo.toml").exists(), reason="design-silo.toml not shipped")
def test_measured_density_example_differs_from_proppant_silo_only_where_it_says():
    # its own campaign (mur to 0.3, rho exact and held at 3400): every other part is proppant_silo's
    base = load_experiment(EXPERIMENTS / "proppant_silo.toml")
    exp = load_experiment(EXPERIMENTS / "proppant_silo_measured_density.toml")
    assert exp.config_hash() != base.config_hash() and exp.store_path() != base.store_path()
    assert _measured_density_changes(exp, base) == {"mur", "rho"}
    mur = exp.parameters[exp.names.index("mur")]
    assert (mur.low, mur.high) == (0.0, 0.3)
    assert exp.parameters[exp.names.index("rho")].held_value == 3400.0


@pytest.mark.skipif(not (EXPERIMENTS / "design-column.toml").exists(), reason="design-column.toml not shipped")
def test_measured_density_on_the_recompute_fits_its_campaign_and_differs_only_in_rhos_prior():
    # no campaign of its own: rho's prior is not part of a campaign's identity, so the hash and store agree
    base = load_experiment(EXPERIMENTS / "proppant_column.toml")
    exp = load_experiment(EXPERIMENTS / "proppant_column_measured_density.toml")
    assert exp.config_hash() == base.config_hash() and exp.store_path() == base.store_path()
    assert _measured_density_changes(exp, base) == {"rho"}
    assert exp.parameters[exp.names.index("rho")].held_value == 2000.0


def _measured_density_changes(exp, base) -> set[str]:
    """The parameters a measured-density file changes from its base experiment, after checking that every
    other part is the base's and that rho's prior is the paper's initial 3400 kg/m3 +- 1.5 %, carried exactly."""
    assert exp.dem_model == base.dem_model
    assert exp.measurement == base.measurement and exp.correction == base.correction
    assert exp.references == base.references and exp.observables == () and not exp.discrepancy.active
    assert exp.fit == base.fit
    rho = exp.parameters[exp.names.index("rho")]
    assert rho.prior == "normal" and (rho.mean, rho.sd) == (3400.0, pytest.approx(0.015 * 3400.0, rel=0.01))
    assert rho.mean == next(r for r in base.references if r.key == "edem_initial").values["rho"]
    assert exp.exact_powers == {"rho": 1.0}
    return {a.name for a, b in zip(exp.parameters, base.parameters) if a != b}


@pytest.fixture(scope="module")
def shipped_surrogate():
    from bayescal.campaign.store import CampaignStore
    from bayescal.emulator.surrogate import RateSurrogate

    base = load_experiment(EXPERIMENTS / "proppant_silo.toml")
    with CampaignStore.open(SHIPPED_STORE, read_only=True) as store:
        X, y, run_ids = store.training_data(base.names)
        by_id = {r.run_id: r for r in store.runs("done")}
        points = np.array([by_id[i].point_index for i in run_ids], dtype=int)
    return RateSurrogate(base.lows, base.highs, base.names, n_restarts_optimizer=1, random_state=1).fit(
        X, y, groups=points)


@pytest.mark.skipif(not SHIPPED_STORE.exists() or not (EXPERIMENTS / "design-silo.toml").exists(),
                    reason="shipped campaign store not present")
@pytest.mark.parametrize("fires", [False, True])
def test_on_the_shipped_campaign_the_check_fires_at_rho_3400_only(shipped_surrogate, fires):
    # the shipped campaign (mur in [0, 0.1]) as it is, and with the density known at the paper's 3400 +- 1.5 %
    base = load_experiment(EXPERIMENTS / "proppant_silo.toml")
    exp = _at_density(base, 3400.0, 51.0) if fires else base
    model = PosteriorModel(exp, shipped_surrogate)
    chk = prior_data_check(model, _posterior_draws(model), n_prior=5000)
    assert chk.conflict is fires and chk.reproduces is not fires
    if fires:
        assert chk.closest_rate > 0.55 and chk.closest_z > 3  # the model stays well above 0.47 kg/s
        assert chk.closest_theta[exp.names.index("mu0")] == pytest.approx(0.8)  # at the most frictional bound
    else:
        assert chk.tail_p > 0.1 and chk.piles == []
