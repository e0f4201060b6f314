"""`bayescal analyse` of an experiment that measures something other than the discharge rate: the heap stand-in
of bayescal.testing (angle of repose, deg; rho enters as rho^0, so the angle does not move with it). Its texts
name the heap angle in deg, not a rate in kg/s; and a parameter the posterior narrows although this
measurement cannot tell its values apart (rho) is said to be determined elsewhere: by the other experiments
of a joint posterior, or, on a posterior of this one measurement alone, by the prior. Seconds: a GP on 24
stand-in values, a short sampler run, no DEM, no campaign store."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from bayescal.testing import heap_angle_of
from bayescal_helpers import heap_standin_text

RHO_NARROW_SD = 150.0  # kg/m3: about 0.13 of the uniform 1500-5500 prior's sd (1155), "determined"

HEAP_TOML = heap_standin_text()


@pytest.fixture(scope="module")
def heap_fit(tmp_path_factory):
    """(folder, experiment, InferenceData, surrogate) of the heap stand-in fitted on its measured angle."""
    from bayescal.emulator.surrogate import RateSurrogate
    from bayescal.experiment.config import load_experiment
    from bayescal.inference.likelihood import PosteriorModel
    from bayescal.inference.netcdf import to_inference_data
    from bayescal.inference.sampling import sample_posterior

    d = tmp_path_factory.mktemp("analyse_heap")
    (d / "heap.toml").write_text(HEAP_TOML)
    exp = load_experiment(d / "heap.toml")
    rng = np.random.default_rng(7)
    X = exp.sample_prior(24, rng)
    y = heap_angle_of(X[:, 0]) + 0.05 * rng.standard_normal(24)
    sur = RateSurrogate(exp.lows, exp.highs, exp.names, n_restarts_optimizer=1, random_state=0,
                        exact_powers=exp.exact_powers).fit(X, y)
    model = PosteriorModel(exp, sur)
    res = sample_posterior(model, walkers=12, block_steps=200, max_steps=400, autocorr_multiple=10, seed=2)
    idata = to_inference_data(res, model, surrogate=sur, design={"X": X, "y": y}, prior_draws=400)
    return d, exp, idata, sur


def _write(d, name, idata, sur):
    from bayescal.inference.netcdf import write_idata

    post = d / f"{name}.nc"
    write_idata(idata, post)
    sur.save(post.with_suffix(".surrogate.json"))
    return post


def _analyse(post, out):
    from bayescal.diagnostics.analysis import analyse_posterior

    return analyse_posterior(post, out, n_base=256, n_effect_draws=100, n_x=21, n_y=101)


def _narrowed(idata, joint_member: bool):
    """The heap's posterior with rho narrowed to sd ~150 kg/m3 around 3000, as a joint fit with a silo (whose
    rate depends on rho) narrows it; with ``joint_member`` the attributes of one experiment's file of a joint
    posterior of "silo" and "heap" (bayescal.joint.fit.member_inference_data and its provenance)."""
    idata = idata.copy()
    rho = idata.posterior["rho"]
    rng = np.random.default_rng(3)
    rho.values[...] = np.clip(3000.0 + RHO_NARROW_SD * rng.standard_normal(rho.shape), 1500.0, 5500.0)
    if joint_member:
        idata.posterior.attrs.update({"joint_member": "heap", "joint_posterior": "posterior.nc",
                                      "joint_campaigns": json.dumps({"silo": {}, "heap": {}})})
    return idata


def test_a_heap_angle_analysis_names_the_angle_in_deg_not_a_rate(heap_fit):
    d, exp, idata, sur = heap_fit
    out = d / "analysis"
    A = _analyse(_write(d, "posterior", idata, sur), out)
    md = (out / "analysis.md").read_text()
    assert md.startswith("# What the measured heap angle determines: heap")
    assert f"measured {float(heap_angle_of(0.4)):.3g} ± 0.5 deg" in md
    assert "kg/s" not in md and not re.search(r"\brates?\b", md), [ln for ln in md.splitlines() if "rate" in ln]
    assert "moves the corrected heap angle by" in md and "Corrected heap angle sd over the prior box" in md
    m = A["measurement"]
    assert (m["quantity"], m["label"], m["unit"]) == ("heap_angle", "heap angle", "deg")
    assert A["joint_partners"] is None
    # the JSON's descriptions too (the keys keep their rate / _kg_s names)
    text = json.dumps({k: A[k] for k in ("effects", "sobol", "sobol_posterior", "profiles", "verdict")})
    assert "kg/s" not in text and not re.search(r"\brates?\b", text)
    assert A["sobol"]["output"] == "surrogate mean heap angle (deg)"


def test_a_joint_members_parameter_determined_by_the_other_experiment_says_so(heap_fit):
    """rho narrowed by the silo of a joint posterior, the heap angle independent of it: not "rho is determined
    ... moves the corrected heap angle by 0 σ_meas" but determined, not by this measurement, naming the silo."""
    d, _, idata, sur = heap_fit
    A = _analyse(_write(d, "posterior.joint.heap", _narrowed(idata, True), sur), d / "joint_analysis")
    V = A["verdict"]
    rho, mu0 = V["parameters"]["rho"], V["parameters"]["mu0"]
    assert rho["class"] == "determined" and rho["effect_sigma"] < V["thresholds"]["inert_effect_sigma_below"]
    assert rho["determined_elsewhere"] and not mu0["determined_elsewhere"]
    assert A["joint_partners"] == ["silo"]
    said = [s for s in V["sentences"] if s.startswith("rho is determined")]
    assert len(said) == 1 and said[0].startswith("rho is determined, but not by this measurement: posterior sd is ")
    assert "below 0.5 σ_meas, so the measured heap angle cannot tell its values apart" in said[0]
    assert "the posterior is a joint one, so the narrowing comes from its other experiments (silo)" in said[0]
    md = (d / "joint_analysis" / "analysis.md").read_text()
    assert said[0] in md and "one experiment's file of a joint posterior with silo" in md
    assert any(s.startswith("Of the 2 directions of the unit box the joint posterior determines")
               for s in V["sentences"])


def test_on_a_single_posterior_such_a_narrowing_is_the_priors(heap_fit):
    """The same draws in a file of the heap alone (no other experiment, no further observable): the sentence
    says the narrowing is the prior's, not the data's."""
    d, _, idata, sur = heap_fit
    A = _analyse(_write(d, "posterior_alone", _narrowed(idata, False), sur), d / "alone_analysis")
    said = [s for s in A["verdict"]["sentences"] if s.startswith("rho is determined")]
    assert len(said) == 1 and said[0].startswith("rho is determined, but not by this measurement")
    assert said[0].endswith("this posterior has no other experiment and no further observable, so the narrowing is "
                            "the prior's, not the data's.")


def test_the_reports_statement_says_determined_elsewhere_too(heap_fit):
    """bayescal report's plain-language statement (reporting.report.determination) on the joint member: rho is
    narrowed by the posterior but not by this measurement; a parameter this measurement does narrow keeps
    "the measurement narrows it"."""
    from bayescal.reporting.report.determination import determination, statement_blocks
    from bayescal.reporting.report.inputs import effects_from

    d, _, idata, sur = heap_fit
    narrowed = _narrowed(idata, True)
    A = _analyse(_write(d, "posterior.joint.heap_report", narrowed, sur), d / "report_analysis")
    _, sentences = statement_blocks(determination(narrowed, effects=effects_from(A)))
    rho = [s for s in sentences if s.startswith("ρ") or s.lower().startswith("rho") or "density" in s.split(":")[0]]
    assert len(rho) == 1, sentences
    assert "but not this measurement" in rho[0] and "the measurement narrows it" not in rho[0]
    assert "moves the corrected heap angle by" in rho[0]
