"""[correction] paired_runs: the parameter-dependent correction from the experiment file.

The experiment reads and checks the pairs when it is loaded (every bad input one line naming the file or
field and the fix), keeps their rows in to_dict, and the emulator layer turns them into the ratio model
(bayescal.emulator.correction.correction_for). The fit, validate, export-sets, refinement and analyse must
then use f(theta) at each parameter set, and record which correction they used. The synthetic pairs have a
known ratio that depends on mu0 only, 1.3 exp(-0.3 (mu0 - 0.4)): 25 % from one end of mu0's box to the
other, so a consumer that used one constant factor would be off by far more than the tolerances below.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from bayescal_helpers import PARAMS_2, experiment_text, one_line_error

from bayescal.experiment.config import Correction, CorrectionSpec, experiment_from_dict, load_experiment

SIM = "bayescal.testing:beverloo_ridge"
HEADER = "mu0,rho,design_rate_kg_s,fine_rate_kg_s"


def true_ratio(mu0):
    return 1.3 * np.exp(-0.3 * (np.asarray(mu0) - 0.4))


def pairs_rows(n=8, seed=3, groups=False):
    from bayescal.testing import beverloo_ridge_rate

    rng = np.random.default_rng(seed)
    mu = np.linspace(0.08, 0.78, n)
    rho = rng.uniform(1600.0, 5400.0, n)
    wd = beverloo_ridge_rate(mu0=mu, rho=rho)
    wf = wd * true_ratio(mu) * (1.0 + 0.005 * rng.standard_normal(n))
    return [",".join(repr(float(v)) for v in row) + (f",g{i // 2}" if groups else "")
            for i, row in enumerate(zip(mu, rho, wd, wf))]


def write_case(tmp_path, csv_text=None, correction='paired_runs = "pairs.csv"\nover = ["mu0"]', name="toy.toml"):
    if csv_text is not None:
        (tmp_path / "pairs.csv").write_text(csv_text)
    p = tmp_path / name
    p.write_text(experiment_text(PARAMS_2, extra=f"\n[correction]\n{correction}\n"))
    return p


GOOD = HEADER + "\n" + "\n".join(pairs_rows()) + "\n"


def _replace_cell(text, line, col, value):
    lines = text.splitlines()
    cells = lines[line].split(",")
    cells[col] = value
    lines[line] = ",".join(cells)
    return "\n".join(lines) + "\n"


BAD = [
    ("missing file", None, 'paired_runs = "nowhere.csv"',
     ["correction.paired_runs: nowhere.csv: file not found", "relative to the experiment file"]),
    ("missing column", "mu0,design_rate_kg_s,fine_rate_kg_s\n" + "\n".join(
        ",".join(r.split(",")[i] for i in (0, 2, 3)) for r in pairs_rows()) + "\n", None,
     ["correction.paired_runs: pairs.csv: no column rho", "one column per parameter (mu0, rho)"]),
    ("unknown column", GOOD.replace("fine_rate_kg_s", "fine_rate_kgs"), None,
     ["pairs.csv: unknown column fine_rate_kgs: did you mean fine_rate_kg_s?"]),
    ("non-numeric rate", _replace_cell(GOOD, 3, 3, "n/a"), None,
     ["pairs.csv: line 4: fine_rate_kg_s = \"n/a\" is not a number"]),
    ("zero rate", _replace_cell(GOOD, 2, 2, "0"), None,
     ["pairs.csv: line 3: design_rate_kg_s = 0 is out of range: must be > 0"]),
    ("negative rate", _replace_cell(GOOD, 5, 3, "-0.4"), None,
     ["pairs.csv: line 6: fine_rate_kg_s = -0.4 is out of range: must be > 0"]),
    ("outside the box", _replace_cell(GOOD, 4, 0, "0.95"), None,
     ["pairs.csv: line 5: mu0 = 0.95 is outside the box [0.05, 0.8] of parameters.mu0", "widen the box"]),
    ("one stderr column", HEADER + ",fine_rate_stderr_kg_s\n" + "\n".join(r + ",0.002" for r in pairs_rows()) + "\n",
     None, ["pairs.csv: column fine_rate_stderr_kg_s without design_rate_stderr_kg_s", "both rates, or of neither"]),
    ("negative stderr", HEADER + ",design_rate_stderr_kg_s,fine_rate_stderr_kg_s\n" + "\n".join(
        r + (",-0.001" if i == 2 else ",0.002") + ",0.002" for i, r in enumerate(pairs_rows())) + "\n", None,
     ["pairs.csv: line 4: design_rate_stderr_kg_s = -0.001 is out of range: a standard error must be >= 0"]),
    ("over not a parameter", GOOD, 'paired_runs = "pairs.csv"\nover = ["mu1"]',
     ["correction.over: unknown parameter mu1: did you mean mu0?"]),
    ("fewer than 3 pairs", HEADER + "\n" + "\n".join(pairs_rows()[:2]) + "\n", None,
     ["pairs.csv: 2 pair(s)", "needs at least 3", "add paired runs"]),
    ("fewer than over + 2", HEADER + "\n" + "\n".join(pairs_rows()[:3]) + "\n", 'paired_runs = "pairs.csv"',
     ["pairs.csv: 3 pair(s): the ratio model over 2 parameter(s) needs at least 4", "correction.over"]),
    ("over without paired runs", None, 'factor = 1.2\nover = ["mu0"]',
     ['correction.over = ["mu0"] is not allowed without paired_runs']),
    ("file and inline", GOOD, 'paired_runs = "pairs.csv"\npairs = {mu0 = [0.1]}',
     ["correction.pairs: not allowed with paired_runs"]),
    ("factor_by without paired runs", None,
     "[correction.factor_by]\nparameter = \"mu0\"\nat = [0.1, 0.5]\nfactor = [1.2, 1.25]\nsigma = [0.01, 0.01]",
     ['correction.factor_by = "{...}" is not allowed without paired_runs']),
    ("factor beside factor_by", GOOD, 'paired_runs = "pairs.csv"\nover = ["mu0"]\nfactor = 1.2\n'
     "[correction.factor_by]\nparameter = \"mu0\"\nat = [0.1, 0.5]\nfactor = [1.2, 1.25]\nsigma = [0.01, 0.01]",
     ["correction.factor = 1.2 is not allowed with correction.factor_by", "drop it"]),
    ("factor_by over no parameter", GOOD, 'paired_runs = "pairs.csv"\nover = ["mu0"]\n'
     "[correction.factor_by]\nparameter = \"mu1\"\nat = [0.1, 0.5]\nfactor = [1.2, 1.25]\nsigma = [0.01, 0.01]",
     ["correction.factor_by.parameter: unknown parameter mu1: did you mean mu0?"]),
    ("factor_by knots not increasing", GOOD, 'paired_runs = "pairs.csv"\nover = ["mu0"]\n'
     "[correction.factor_by]\nparameter = \"mu0\"\nat = [0.5, 0.1]\nfactor = [1.2, 1.25]\nsigma = [0.01, 0.01]",
     ["correction.factor_by.at = [0.5, 0.1] is out of range: must be 2 or more values, increasing"]),
    ("factor_by knot outside the box", GOOD, 'paired_runs = "pairs.csv"\nover = ["mu0"]\n'
     "[correction.factor_by]\nparameter = \"mu0\"\nat = [0.1, 0.9]\nfactor = [1.2, 1.25]\nsigma = [0.01, 0.01]",
     ["correction.factor_by.at = [0.1, 0.9]", "must lie inside mu0's box [0.05, 0.8]"]),
    ("factor_by values short", GOOD, 'paired_runs = "pairs.csv"\nover = ["mu0"]\n'
     "[correction.factor_by]\nparameter = \"mu0\"\nat = [0.1, 0.5]\nfactor = [1.2]\nsigma = [0.01, 0.01]",
     ["correction.factor_by.factor = [1.2]", "one value per value of `at` (2)"]),
    ("factor_by negative sigma", GOOD, 'paired_runs = "pairs.csv"\nover = ["mu0"]\n'
     "[correction.factor_by]\nparameter = \"mu0\"\nat = [0.1, 0.5]\nfactor = [1.2, 1.25]\nsigma = [0.01, -0.01]",
     ["correction.factor_by.sigma = [0.01, -0.01]", "must be >= 0 at each value of `at`"]),
    ("floor without paired runs", None, "factor = 1.2\nratio_length_scale_min = 0.2",
     ["correction.ratio_length_scale_min = 0.2 is not allowed without paired_runs"]),
    ("floor out of range", GOOD, 'paired_runs = "pairs.csv"\nover = ["mu0"]\nratio_length_scale_min = 3.0',
     ["correction.ratio_length_scale_min = 3"]),
    ("uneven inline columns", None,
     "pairs = {mu0 = [0.1, 0.4, 0.7], rho = [2000.0, 3000.0], design_rate_kg_s = [0.4, 0.5, 0.6], "
     "fine_rate_kg_s = [0.5, 0.6, 0.7]}",
     ["correction.pairs: column mu0 has 3 values but rho has 2"]),
]


@pytest.mark.parametrize("csv_text, correction, needles", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_each_bad_input_is_one_line_when_the_experiment_is_loaded(tmp_path, csv_text, correction, needles):
    kw = {} if correction is None else {"correction": correction}
    one_line_error(write_case(tmp_path, csv_text, **kw), *needles)


def test_a_good_file_is_read_with_its_name_hash_and_groups(tmp_path):
    text = HEADER + ",group\n# a comment line\n\n" + "\n".join(pairs_rows(groups=True)) + "\n"
    exp = load_experiment(write_case(tmp_path, text))
    c = exp.correction
    assert isinstance(c, CorrectionSpec) and c.over == ["mu0"] and c.factor == 1.0 and c.sigma == 0.0
    pr = c.paired
    assert pr.n == 8 and pr.file == "pairs.csv"
    assert pr.sha256 == hashlib.sha256((tmp_path / "pairs.csv").read_bytes()).hexdigest()
    assert pr.groups == ("g0", "g0", "g1", "g1", "g2", "g2", "g3", "g3")
    X, wd, wf, g = pr.arrays()
    assert X.shape == (8, 2) and np.all(wf / wd == pytest.approx(true_ratio(X[:, 0]), rel=0.02))


def test_the_runs_errors_are_read_and_floor_the_ratio_models_noise(tmp_path):
    # each pair's two stderrs give its log ratio a known variance (se_f/W_f)^2 + (se_d/W_d)^2, which the
    # ratio model keeps as a fixed part of that pair's noise; they survive to_dict (a campaign store)
    from bayescal.emulator.correction import correction_for

    rows = [r + ",0.004,0.003" for r in pairs_rows()]
    text = HEADER + ",design_rate_stderr_kg_s,fine_rate_stderr_kg_s\n" + "\n".join(rows) + "\n"
    exp = load_experiment(write_case(tmp_path, text))
    pr = exp.correction.paired
    se_d, se_f = pr.stderr_arrays()
    assert np.all(se_d == 0.004) and np.all(se_f == 0.003)
    X, wd, wf, _ = pr.arrays()
    rc = correction_for(exp)
    assert np.allclose(rc.gp.known_variance_, (0.003 / wf) ** 2 + (0.004 / wd) ** 2, rtol=1e-12)
    again = experiment_from_dict(json.loads(json.dumps(exp.to_dict())))
    assert again.correction.paired == pr
    assert load_experiment(write_case(tmp_path, GOOD)).correction.paired.stderr_arrays() == (None, None)


def test_round_trip_keeps_the_rows_without_the_file_and_not_the_identity(tmp_path):
    from bayescal.emulator.correction import correction_for

    exp = load_experiment(write_case(tmp_path, GOOD))
    doc = json.loads(json.dumps(exp.to_dict()))  # what a campaign store keeps (JSON)
    (tmp_path / "pairs.csv").unlink()  # read back without the file
    again = experiment_from_dict(doc)
    assert again.correction == exp.correction
    assert again.correction.paired.file == "pairs.csv" and again.correction.paired.sha256 == exp.correction.paired.sha256
    assert again.to_dict() == doc
    theta = np.array([[0.1, 3000.0], [0.7, 2500.0]])
    assert np.array_equal(correction_for(again).predict(theta)[0], correction_for(exp).predict(theta)[0])
    # the correction is no part of the runs' identity: the same experiment without it has the same hash
    plain = load_experiment(write_case(tmp_path, None, correction="", name="plain.toml"))
    assert exp.run_identity() == plain.run_identity() and exp.config_hash() == plain.config_hash()


def test_constant_correction_is_as_before(tmp_path):
    from bayescal.emulator.correction import correction_for, correction_record
    from bayescal.inference.likelihood import correction_at
    from bayescal.inference.netcdf import correction_attrs

    exp = load_experiment(write_case(tmp_path, None, correction="factor = 1.2\nsigma = 0.03"))
    assert type(exp.correction) is Correction and exp.correction == Correction(factor=1.2, sigma=0.03)
    assert exp.to_dict()["correction"] == {"factor": 1.2, "sigma": 0.03}
    assert correction_for(exp) is exp.correction
    assert correction_record(exp.correction) == {"factor": 1.2, "sigma": 0.03}
    assert correction_attrs(exp.correction) == {"correction_factor": 1.2, "correction_sigma": 0.03}
    f, s = correction_at(exp.correction, np.array([[0.1, 2000.0], [0.7, 5000.0]]))
    assert f.tolist() == [1.2, 1.2] and s.tolist() == [0.03, 0.03]
    # a [correction] with paired runs has no meaningful constant factor: correction_at refuses it unbuilt
    ratio = load_experiment(write_case(tmp_path, GOOD, name="ratio.toml"))
    with pytest.raises(ValueError, match="correction_for"):
        correction_at(ratio.correction, np.array([[0.1, 2000.0]]))


def test_a_constant_factor_multiplies_the_ratio_model(tmp_path):
    # paired runs that cover only part of the chain (e.g. coarse grains at both fidelities): the rest is a
    # constant factor, f = factor r(theta) with relative sds in quadrature, and it survives the round trip
    from bayescal.emulator.correction import correction_for, correction_record

    theta = np.array([[0.1, 3000.0], [0.75, 2000.0]])
    r, s_r = correction_for(load_experiment(write_case(tmp_path, GOOD))).predict(theta)
    exp = load_experiment(write_case(tmp_path, None, correction='paired_runs = "pairs.csv"\nover = ["mu0"]\n'
                                                               'factor = 1.5\nsigma = 0.02', name="scaled.toml"))
    f, s_f = correction_for(exp).predict(theta)
    assert f == pytest.approx(1.5 * r, rel=1e-12)
    assert s_f == pytest.approx(np.hypot(s_r, 0.02), rel=1e-12) and np.all(s_f > 0.02)
    rec = correction_record(correction_for(exp))
    assert (rec["factor"], rec["sigma"]) == (1.5, 0.02)
    back = experiment_from_dict(json.loads(json.dumps(exp.to_dict())))
    assert correction_for(back).predict(theta)[0] == pytest.approx(f, rel=1e-12)


def test_inline_pairs_are_the_same_as_the_file(tmp_path):
    from bayescal.emulator.correction import correction_for

    exp = load_experiment(write_case(tmp_path, GOOD))
    cols = exp.correction.paired.columns(exp.names)
    inline = ", ".join(f"{k} = [{', '.join(repr(v) for v in vs)}]" for k, vs in cols.items())
    other = load_experiment(write_case(tmp_path, None, correction=f'over = ["mu0"]\npairs = {{{inline}}}',
                                       name="inline.toml"))
    assert other.correction.paired.theta == exp.correction.paired.theta and other.correction.paired.file is None
    theta = np.array([[0.2, 3000.0]])
    assert correction_for(other).predict(theta)[0] == pytest.approx(correction_for(exp).predict(theta)[0], rel=1e-12)


# ---- the consumers, on one small fitted campaign ---------------------------------------------------------
@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A 10-run cheap campaign of the two-parameter toy with the paired runs, fitted with short chains;
    the PosteriorModel the fit sampled is captured."""
    import bayescal.inference.posterior as posterior
    from bayescal.campaign.runner import run_campaign
    from bayescal.campaign.store import CampaignStore
    from bayescal.testing import beverloo_ridge

    tmp = tmp_path_factory.mktemp("ratio")
    exp = load_experiment(write_case(tmp, GOOD))
    store = CampaignStore.create(tmp / "toy_campaign.sqlite", exp, simulator=SIM)
    store.ensure_design(exp, 10, 1, None)
    run_campaign(store, beverloo_ridge, workers=1, progress=False, log=lambda s: None)
    seen, original = {}, posterior.sample_ensembles

    def capture(model, **kw):
        seen["model"] = model
        return original(model, **kw)

    post = tmp / "posterior.nc"
    lines: list[str] = []
    settings = posterior.fit_settings(exp, walkers=8, max_steps=300, block_steps=150, ensembles=1, prior_draws=200)
    posterior.sample_ensembles = capture
    try:
        posterior.fit_campaign(store, exp, post, log=lines.append, settings=settings)
    finally:
        posterior.sample_ensembles = original
    return {"tmp": tmp, "exp": exp, "store": store, "post": post, "model": seen["model"], "log": lines}


def _factor(exp, theta):
    from bayescal.emulator.correction import correction_for

    return correction_for(exp).predict(np.atleast_2d(theta))[0]


def test_the_fit_samples_with_the_ratio_and_records_it(fitted):
    from bayescal.emulator.correction import RatioCorrection
    from bayescal.inference.likelihood import correction_at
    from bayescal.inference.netcdf import load_posterior

    model = fitted["model"]
    assert isinstance(model.correction, RatioCorrection) and model.correction.over == ["mu0"]
    assert fitted["store"].experiment().correction == fitted["exp"].correction  # the store keeps the pairs
    f, s_f = correction_at(model.correction, np.array([[0.1, 3000.0], [0.75, 3000.0]]))
    assert f[0] / f[1] == pytest.approx(true_ratio(0.1) / true_ratio(0.75), rel=0.03)  # 1.21
    assert np.all(s_f > 0) and np.all(s_f < 0.05)
    # the likelihood's corrected rate is f(theta) mu(theta) at every draw
    bundle = load_posterior(fitted["post"])
    D = bundle.draws[::50]
    mu = bundle.surrogate.predict(D)
    rate = np.asarray(bundle.idata.posterior["rate_model"].values).ravel()[::50]
    assert rate == pytest.approx(_factor(bundle.experiment, D) * mu, rel=1e-9)
    # the netCDF says which correction: the ratio model, its pairs (name + sha256), over and its check
    a = bundle.idata.posterior.attrs
    assert "correction_factor" not in a and "correction_sigma" not in a
    rec = json.loads(a["correction"])
    assert rec["kind"] == "ratio" and rec["over"] == ["mu0"] and rec["n_pairs"] == 8
    assert rec["pairs_file"] == "pairs.csv"
    assert rec["pairs_sha256"] == hashlib.sha256((fitted["tmp"] / "pairs.csv").read_bytes()).hexdigest()
    assert rec["model"].startswith("fine/design ratio GP on 8 pairs (log ratio)") and "kg/s" not in rec["model"]
    cv = rec["cross_validation"]
    assert cv["n"] == 8 and 0.5 <= cv["coverage95"] <= 1.0 and 0 < cv["rmse_ratio"] < 0.05
    assert any(line.startswith("correction: parameter-dependent factor f(theta) over mu0 from 8 paired runs")
               for line in fitted["log"])


def test_validate_uses_the_factor_at_each_rerun_point(fitted):
    from bayescal.campaign.runner import run_campaign
    from bayescal.campaign.store import CampaignStore
    from bayescal.diagnostics.validate import summarise
    from bayescal.inference.likelihood import total_variance
    from bayescal.inference.netcdf import load_posterior
    from bayescal.testing import beverloo_ridge

    exp, bundle = fitted["exp"], load_posterior(fitted["post"])
    vs = CampaignStore.create(fitted["tmp"] / "validation.sqlite", exp, simulator=SIM)
    pts = [{"mu0": 0.1, "rho": 2400.0}, {"mu0": 0.45, "rho": 3000.0}, {"mu0": 0.75, "rho": 3600.0}]
    vs.add_points(exp, pts, 1, "posterior", labels=["a", "b", "c"])
    run_campaign(vs, beverloo_ridge, workers=1, progress=False, log=lambda s: None)
    res = summarise(vs, bundle)
    rows = res["rows"]
    theta = np.array([[r["params"][n] for n in exp.names] for r in rows])
    f = _factor(exp, theta)
    assert f.max() / f.min() > 1.15  # one constant factor could not match all three rows below
    mu = bundle.surrogate.predict(theta)
    for r, fi, mi in zip(rows, f, mu):
        W = r["dem_rate_kg_s"] / r["correction_factor"]
        assert r["correction_factor"] == pytest.approx(fi, rel=1e-12)
        assert r["surrogate_mean_kg_s"] == pytest.approx(fi * mi, rel=1e-9)
        # the band uses the likelihood's variance with s_f at this point
        se = r["dem_stderr_kg_s"]
        corrected_sd = np.hypot(se, r["correction_sigma"] * r["dem_rate_kg_s"])
        tot = np.sqrt(float(total_variance(exp.measurement, exp.discrepancy, r["dem_rate_kg_s"], corrected_sd)))
        assert r["inside_band"] is bool(abs(r["dem_rate_kg_s"] - 0.47) <= 2 * tot)
        assert W == pytest.approx(r["dem_rate_kg_s"] / fi, rel=1e-12)
    assert res["correction"]["kind"] == "ratio" and res["correction"]["pairs_file"] == "pairs.csv"


def test_export_sets_and_refinement_use_the_factor_at_each_set(fitted, tmp_path):
    from bayescal.inference.netcdf import load_posterior
    from bayescal.inference.refine import _region, refinement_metrics
    from bayescal.reporting.export_sets import export_sets

    bundle = load_posterior(fitted["post"])
    exp = bundle.experiment
    out = export_sets(fitted["post"], tmp_path / "sets", n_members=3, log=lambda s: None)
    sets = out["sets"]
    theta = np.array([[s.params[n] for n in exp.names] for s in sets])
    f = _factor(exp, theta)
    assert f.max() / f.min() > 1.02  # the sets spread along mu0, so their factors differ
    assert np.array([s.rate_kg_s for s in sets]) == pytest.approx(f * bundle.surrogate.predict(theta), rel=1e-9)
    doc = json.loads((tmp_path / "sets" / "sets.json").read_text())
    assert doc["correction"]["kind"] == "ratio" and doc["correction"]["over"] == ["mu0"]
    assert doc["correction"]["pairs_sha256"] == exp.correction.paired.sha256
    # refinement's stopping rule scales the GP sd by the factor at each draw of the region
    D = _region(bundle)
    _, sd = bundle.surrogate.predict(D, return_std=True)
    m = refinement_metrics(bundle, 10)
    assert m["sigma_gp_p95_kg_s"] == pytest.approx(float(np.quantile(_factor(exp, D) * sd, 0.95)), rel=1e-12)


def test_refinement_stops_against_the_sd_more_runs_cannot_shrink(fitted):
    # the stopping rule's yardstick is sqrt(sigma_meas^2 + (s_f f mu)^2 + (sigma_delta f mu)^2) at each draw: a
    # 10 % discrepancy makes the GP's share smaller (the rounds end sooner); without one it is the measurement
    # and correction terms alone, checked against a direct computation
    import dataclasses

    from bayescal.emulator.correction import correction_for
    from bayescal.inference.likelihood import correction_at
    from bayescal.inference.netcdf import load_posterior
    from bayescal.inference.refine import _region, refinement_metrics

    bundle = load_posterior(fitted["post"])
    exp = bundle.experiment
    D = _region(bundle)
    f, s_f = correction_at(correction_for(exp), D)
    mu, sd = bundle.surrogate.predict(D, return_std=True)
    irr = np.sqrt(exp.measurement.sigma_eff_kg_s ** 2 + (s_f * f * mu) ** 2 + (exp.discrepancy.relative_sigma * f * mu) ** 2)
    plain = refinement_metrics(bundle, 10)
    assert plain["gp_to_irreducible_p95"] == pytest.approx(float(np.quantile(f * sd / irr, 0.95)), rel=1e-9)
    assert plain["gp_to_irreducible_p95"] < plain["ratio_to_measurement_sigma"]  # s_f > 0 at every draw
    wide = dataclasses.replace(exp, discrepancy=dataclasses.replace(exp.discrepancy, relative_sigma=0.10))
    with_delta = refinement_metrics(dataclasses.replace(bundle, experiment=wide), 10)
    irr_delta = np.sqrt(irr ** 2 + (0.10 * f * mu) ** 2)
    assert with_delta["gp_to_irreducible_p95"] == pytest.approx(float(np.quantile(f * sd / irr_delta, 0.95)), rel=1e-9)
    assert with_delta["gp_to_irreducible_p95"] < 0.8 * plain["gp_to_irreducible_p95"]


def test_analysis_and_report_say_which_correction(fitted, tmp_path):
    from types import SimpleNamespace

    from bayescal.diagnostics.analysis import analyse_posterior
    from bayescal.inference.netcdf import load_posterior
    from bayescal.reporting.report.sections import _experiment_section

    res = analyse_posterior(fitted["post"], tmp_path / "an", n_base=64, n_effect_draws=20, n_effect_grid=9, n_x=11,
                            n_y=41)
    m = json.loads((tmp_path / "an" / "analysis.json").read_text())["measurement"]
    assert "correction_factor" not in m and m["correction"]["kind"] == "ratio"
    assert m["correction"]["pairs_file"] == "pairs.csv" and m["correction"]["cross_validation"]["n"] == 8
    assert "correction parameter-dependent factor f(theta) over mu0" in (tmp_path / "an" / "analysis.md").read_text()
    # the effects are of the corrected rate f(theta) mu(theta), not of a constant times mu
    from bayescal.diagnostics.sensitivity import parameter_effects
    from bayescal.reporting.report.document import Para

    bundle = load_posterior(fitted["post"])
    exp = bundle.experiment
    assert res["effects"]["correction_factor"] is None
    want = parameter_effects(lambda X: _factor(exp, X) * bundle.surrogate.predict(X), bundle.draws, exp.lows,
                             exp.highs, exp.names, 0.02, n_draws=20, n_grid=9, seed=0).per_parameter()
    for n in exp.names:
        assert res["effects"]["parameters"][n]["effect_kg_s"] == pytest.approx(want[n]["effect_kg_s"], rel=1e-9)
    # the report's experiment section names the ratio model and its pairs file
    ctx = SimpleNamespace(exp=exp, idata=bundle.idata, lab=lambda n: n)
    paras = [b.text for b in _experiment_section(ctx) if isinstance(b, Para)]
    text = " ".join(" ".join(map(str, t)) if isinstance(t, list) else str(t) for t in paras)
    assert "**Model correction.** Parameter-dependent" in text and "from 8 paired runs (pairs.csv, sha256" in text


def test_a_factor_by_a_parameter_is_linear_between_its_values_and_flat_beyond(tmp_path):
    # [correction.factor_by]: the grain-size factor measured at three friction sets (issue 27: 1.208 at mu0
    # 0.05, 1.245 at 0.3, 1.239 at 0.6) in place of one constant. f(theta) = factor(mu0) r(theta) exactly, its sd
    # the interpolated sd and the ratio's in quadrature; the record keeps the curve and the store reads it back
    from bayescal.emulator.correction import correction_for, correction_record, correction_text

    by = "[correction.factor_by]\nparameter = \"mu0\"\nat = [0.05, 0.3, 0.6]\nfactor = [1.208, 1.245, 1.239]\n" \
         "sigma = [0.006, 0.004, 0.010]\nnote = \"size factor x stiffness, three friction sets\""
    exp = load_experiment(write_case(tmp_path, GOOD, correction='paired_runs = "pairs.csv"\nover = ["mu0"]\n' + by))
    assert exp.correction.factor is None and exp.correction.sigma is None
    curved = correction_for(exp)
    flat = correction_for(load_experiment(write_case(tmp_path, GOOD, name="flat.toml")))  # factor 1, sigma 0
    theta = np.array([[0.05, 3000.0], [0.175, 3000.0], [0.45, 2000.0], [0.8, 2000.0]])
    f, s = curved.predict(theta)
    f1, s1 = flat.predict(theta)
    want = np.array([1.208, (1.208 + 1.245) / 2, (1.245 + 1.239) / 2, 1.239])  # knot, midpoints, beyond the end
    want_sd = np.array([0.006, 0.005, 0.007, 0.010])
    np.testing.assert_allclose(f, want * f1, rtol=1e-12)
    np.testing.assert_allclose(s, np.hypot(s1, want_sd), rtol=1e-12)
    rec = correction_record(curved)
    assert rec["factor_by"] == {"parameter": "mu0", "at": [0.05, 0.3, 0.6], "factor": [1.208, 1.245, 1.239],
                                "sigma": [0.006, 0.004, 0.01]} and "factor" not in rec
    assert "a factor by mu0 (1.208 ± 0.6 % at mu0 0.05, 1.245 ± 0.4 % at mu0 0.3" in correction_text(rec)
    back = experiment_from_dict(exp.to_dict())
    assert back.correction.factor_by.factor == [1.208, 1.245, 1.239]
    np.testing.assert_array_equal(correction_for(back).predict(theta)[0], f)
    # a shared error folded in (a joint fit's member): at every value of the curve, not on a constant
    from bayescal.joint.model import fold_shared

    folded = fold_shared(exp.correction, 1.1, 0.02).factor_by
    np.testing.assert_allclose(folded.factor, [1.1 * 1.208, 1.1 * 1.245, 1.1 * 1.239], rtol=1e-12)
    np.testing.assert_allclose(folded.sigma, np.hypot([0.006, 0.004, 0.010], 0.02), rtol=1e-12)


def test_the_ratio_models_length_scale_floor_comes_from_the_file_and_is_recorded(tmp_path):
    from bayescal.emulator.correction import correction_for, correction_record, correction_text

    exp = load_experiment(write_case(tmp_path, GOOD, correction='paired_runs = "pairs.csv"\nover = ["mu0"]\n'
                                                                 "ratio_length_scale_min = 0.3"))
    rc = correction_for(exp)
    assert rc.gp.length_scale_min == 0.3 and rc.gp.length_scales_[0] >= 0.3 * (1 - 1e-9)
    rec = correction_record(rc)
    assert rec["length_scale_min"] == 0.3 and "its length scales >= 0.3 (unit box)" in correction_text(rec)
    assert experiment_from_dict(exp.to_dict()).correction.ratio_length_scale_min == 0.3
    assert "length_scale_min" not in correction_record(correction_for(load_experiment(
        write_case(tmp_path, GOOD, name="plain.toml"))))
