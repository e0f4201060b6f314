"""`bayescal plan` (bayescal.planning): the nested Monte Carlo EIG against the linear-Gaussian closed form, two-
sided, without and with an error the candidate shares with the data; the ranking of candidates built from
real (cheap-simulator) campaigns; one-line errors of the candidates file; the command end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bayescal.cli import main
from bayescal.errors import BayescalError, ExperimentConfigError
from bayescal.planning.candidates import build_model, load_candidates, prepare
from bayescal.joint.model import condition_last
from bayescal.planning.eig import linear_gaussian_eig, linear_gaussian_posterior_cov, nested_mc_eig
from bayescal.planning.plan import derived_quantity

K_SE = 3.0  # agreement within K_SE Monte Carlo standard errors

# ---- the estimator against its closed form -----------------------------------------------------------
PRIOR_COV = np.array([[1.0, 0.5, 0.0], [0.5, 2.0, 0.3], [0.0, 0.3, 0.5]])
A = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, -1.0]])
NOISE_VAR = 0.3


def linear_predictive(noise_var: float):
    return lambda th: (th @ A.T, np.full((th.shape[0], A.shape[0]), noise_var))


@pytest.fixture(scope="module")
def gaussian_draws():
    return np.random.default_rng(1).multivariate_normal(np.zeros(3), PRIOR_COV, size=12000)


@pytest.mark.parametrize("seed", [0, 1])
def test_eig_agrees_with_the_closed_form_and_a_wrong_noise_is_rejected(gaussian_draws, seed):
    exact = linear_gaussian_eig(PRIOR_COV, A, NOISE_VAR)
    c = np.array([1.0, 0.0, 1.0])
    res = nested_mc_eig(gaussian_draws, linear_predictive(NOISE_VAR), n_outer=1500, n_inner=4000, seed=seed,
                        quantity=lambda th: th @ c, quantity_name="t0 + t2")
    assert abs(res.eig_nats - exact) <= K_SE * res.mc_se_nats, (res.eig_nats, res.mc_se_nats, exact)
    assert res.mc_se_nats < 0.05  # the check has power: a 2x noise moves the EIG by ~0.4 nats here
    # the same check rejects an estimator whose noise variance is wrong by 2x
    wrong = nested_mc_eig(gaussian_draws, linear_predictive(2 * NOISE_VAR), n_outer=1500, n_inner=4000, seed=seed)
    assert abs(wrong.eig_nats - exact) > K_SE * wrong.mc_se_nats, (wrong.eig_nats, exact)
    # expected posterior sds: exact here (the linear-Gaussian posterior does not depend on y)
    post = linear_gaussian_posterior_cov(PRIOR_COV, A, NOISE_VAR)
    np.testing.assert_allclose(res.sd_after, np.sqrt(np.diag(post)), rtol=0.03)
    np.testing.assert_allclose(res.sd_now, np.sqrt(np.diag(PRIOR_COV)), rtol=0.05)
    # EIG about the derived quantity c^T theta: 0.5 log(c^T S c / c^T S_post c), exact for a Gaussian
    assert res.eig_quantity_nats == pytest.approx(0.5 * math.log(c @ PRIOR_COV @ c / (c @ post @ c)), abs=0.03)
    # the jackknife removed a positive first-order bias (the plain estimator is biased high)
    assert res.eig_plain_nats >= res.eig_nats - 1e-12


def test_an_uninformative_candidate_gains_nothing(gaussian_draws):
    res = nested_mc_eig(gaussian_draws, linear_predictive(1e6), n_outer=500, n_inner=2000, seed=2)
    assert abs(res.eig_nats) <= K_SE * res.mc_se_nats + 1e-6
    np.testing.assert_allclose(res.sd_after, res.sd_now, rtol=0.01)


def test_too_few_draws_and_a_bad_quantity_are_refused(gaussian_draws):
    with pytest.raises(ValueError, match="fewer than"):
        nested_mc_eig(gaussian_draws[:100], linear_predictive(NOISE_VAR), n_outer=50, n_inner=80)
    names = ["mu0", "rho"]
    q = derived_quantity("rho * (1 - mu0)", names)
    np.testing.assert_allclose(q(np.array([[0.5, 2000.0]])), [1000.0])
    for bad, what in (("rho + x", "'x' is not a parameter"), ("__import__('os')", "only"), ("rho +", "not an")):
        with pytest.raises(BayescalError, match=what):
            derived_quantity(bad, names)


# ---- a candidate sharing an error with the data: the conditional predictive ----------------------------
# y_D = A_D theta + g + e_D (two earlier experiments), y_c = a_c theta + g + e_c (the candidate), one g ~ N(0,
# TAU2) common to all three, e ~ N(0, SIG2) each: linear-Gaussian, so I(theta; y_c | y_D) has a closed form.
SH_PRIOR = np.array([[1.0, 0.3], [0.3, 0.5]])
SH_A_D = np.array([[1.0, 0.5], [0.2, 1.0]])
SH_A_C = np.array([0.5, -1.0])
SH_Y_D = np.array([0.4, -0.3])
SIG2, TAU2 = 0.05, 0.6  # the common error dominates, so treating it as new noise is far off


def shared_closed_form() -> tuple[float, np.ndarray, np.ndarray]:
    """(I(theta; y_c | y_D), posterior mean, posterior covariance of theta given y_D), from the joint Gaussian of
    (theta, y_D, y_c): I = 0.5 log(Var(y_c | y_D) / Var(y_c | theta, y_D)) (Cover & Thomas 2006, eq. 8.56 and
    2.61), each a Schur complement of its covariance."""
    A = np.vstack([SH_A_D, SH_A_C])  # (3, 2): the earlier two, then the candidate
    noise = SIG2 * np.eye(3) + TAU2 * np.ones((3, 3))
    Z = np.block([[SH_PRIOR, SH_PRIOR @ A.T], [A @ SH_PRIOR, A @ SH_PRIOR @ A.T + noise]])  # (theta, y_D, y_c)

    def cond_var(target: int, given: list[int]) -> float:
        g = np.array(given)
        return float(Z[target, target] - Z[target, g] @ np.linalg.solve(Z[np.ix_(g, g)], Z[g, target]))

    eig = 0.5 * math.log(cond_var(4, [2, 3]) / cond_var(4, [0, 1, 2, 3]))
    g, t = [2, 3], [0, 1]
    K = Z[np.ix_(t, g)] @ np.linalg.inv(Z[np.ix_(g, g)])
    return eig, K @ SH_Y_D, Z[np.ix_(t, t)] - K @ Z[np.ix_(g, t)]


def test_eig_of_a_candidate_sharing_an_error_agrees_with_the_closed_form():
    """The plan's conditional predictive (bayescal.joint.model.condition_last, the joint model's Gaussian given
    the earlier values) gives the closed-form I(theta; y_c | y_D) within 3 Monte Carlo se; the candidate's
    marginal, as if the common error were new noise, is rejected by the same check."""
    exact, mean, cov = shared_closed_form()
    draws = np.random.default_rng(3).multivariate_normal(mean, cov, size=12000)  # p(theta | y_D), exact
    C = SIG2 * np.eye(3) + TAU2 * np.ones((3, 3))

    def conditional(th):
        m = np.column_stack([th @ SH_A_D.T, th @ SH_A_C])
        return condition_last(m, np.broadcast_to(C, (th.shape[0], 3, 3)), SH_Y_D)

    res = nested_mc_eig(draws, conditional, n_outer=1500, n_inner=4000, seed=0)
    assert abs(res.eig_nats - exact) <= K_SE * res.mc_se_nats, (res.eig_nats, res.mc_se_nats, exact)
    assert res.mc_se_nats < 0.05
    independent = nested_mc_eig(draws, lambda th: (th @ SH_A_C, np.full(th.shape[0], SIG2 + TAU2)), n_outer=1500,
                                n_inner=4000, seed=0)
    assert abs(independent.eig_nats - exact) > K_SE * independent.mc_se_nats, (independent.eig_nats, exact)


# ---- candidates on campaigns of the cheap two-outlet simulator (bayescal.testing) --------------------
def outlet_experiment(name: str, sigma: float = 0.01) -> str:
    return f'''
[experiment]
name = "{name}"

[simulator]
name = "bayescal.testing:{name}"

[parameters.mu0]
low = 0.05
high = 0.8

[parameters.rho]
low = 1500.0
high = 5500.0
unit = "kg/m³"

[measurement]
rate_kg_s = 0.47
sigma_kg_s = {sigma}

[correction]
factor = 1.0
sigma = 0.0

[design]
n = 16
replicates = 1
seed = 3
store = "{name}.sqlite"

[fit]
walkers = 16
block_steps = 500
max_steps = 500
autocorr_multiple = 20
gp_restarts = 1
prior_draws = 500
'''


CANDIDATES = '''
[plan]
description = "test"

[candidates.outlet_20mm]
label = "20 mm outlet"
experiment = "outlet_20mm.toml"
sigma_rel = 0.01

[candidates.vague]
label = "35 mm, vague"
experiment = "outlet_35mm.toml"
sigma = 5.0

[candidates.heap]
label = "heap"
kind = "heap_angle"
experiment = "heap.toml"
quantity = "summary:heap.angle_deg"
unit = "deg"
planned = true
needs = "a heap scenario"

[candidates.no_runs]
label = "no campaign"
kind = "silo_rate"
experiment = "outlet_none.toml"
'''


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("plan")
    for name in ("outlet_35mm", "outlet_20mm"):
        (tmp / f"{name}.toml").write_text(outlet_experiment(name))
        assert main(["-q", "design", str(tmp / f"{name}.toml"), "--workers", "1", "--no-progress"]) == 0
    (tmp / "outlet_none.toml").write_text(outlet_experiment("outlet_35mm").replace('store = "outlet_35mm.sqlite"',
                                                                                   'store = "none.sqlite"'))
    (tmp / "candidates.toml").write_text(CANDIDATES)
    return tmp


def test_ranking_puts_the_informative_candidate_first(campaigns):
    from bayescal.experiment.config import load_experiment

    exp = load_experiment(campaigns / "outlet_35mm.toml")
    # today: the 35 mm measurement's ridge, as prior draws weighted by its likelihood (exact, no sampler)
    rng = np.random.default_rng(0)
    prior = exp.sample_prior(150000, rng)
    from bayescal.testing import two_outlet_rate

    lw = -0.5 * ((two_outlet_rate(prior[:, 0], prior[:, 1], 0.035) - 0.47) / 0.01) ** 2
    keep = rng.random(prior.shape[0]) < np.exp(lw - lw.max())
    draws = prior[keep]
    assert draws.shape[0] > 3000
    plan = load_candidates(campaigns / "candidates.toml")
    prepared = {c.name: prepare(c, exp) for c in plan.candidates}
    assert prepared["heap"].status == "needs" and "a heap scenario" in prepared["heap"].message
    assert prepared["no_runs"].status == "needs" and "needs a pilot campaign of >= 16 runs: `bayescal design" \
        in prepared["no_runs"].message
    eig = {}
    for k in ("outlet_20mm", "vague"):
        model = build_model(prepared[k], exp.names, draws)
        assert prepared[k].n_runs == 16
        eig[k] = nested_mc_eig(draws, model.predictive, n_outer=600, n_inner=2400, seed=1, names=exp.names)
    good, vague = eig["outlet_20mm"], eig["vague"]
    assert good.eig_nats - K_SE * good.mc_se_nats > vague.eig_nats + K_SE * vague.mc_se_nats
    assert abs(vague.eig_nats) <= K_SE * vague.mc_se_nats + 0.01
    assert good.sd_after[0] < 0.8 * good.sd_now[0]  # the second outlet cuts the ridge in mu0


# ---- the candidates file: one-line errors naming the field --------------------------------------------
@pytest.mark.parametrize("table, field", [
    ('experiment = "outlet_35mm.toml"\nsigma = 0.01\ncolour = "red"', "candidates.c.colour"),
    ('experiment = "outlet_35mm.toml"', "candidates.c.sigma"),
    ('experiment = "outlet_35mm.toml"\nsigma = -1.0', "candidates.c.sigma"),
    ('experiment = "outlet_35mm.toml"\nsigma = 0.01\nsigma_rel = 0.01', "candidates.c.sigma_rel"),
    ('experiment = "missing.toml"\nsigma = 0.01', "candidates.c.experiment"),
    ('sigma = 0.01', "candidates.c.experiment"),
    ('experiment = "outlet_35mm.toml"\nsigma = 0.01\nquantity = "nonsense"', "candidates.c.quantity"),
    ('experiment = "outlet_35mm.toml"\nkind = "drum"', "candidates.c.kind"),
    ('experiment = "x.toml"\nsigma = 0.01\nplanned = true', "candidates.c.needs"),
    ('experiment = "outlet_35mm.toml"\nsigma = 0.01\nexact_powers = { rho = 1.0 }', "candidates.c.exact_powers"),
    ('experiment = "outlet_35mm.toml"\nquantity = "bulk_density"\nsigma = 1.0\nunit = "g/l"', "candidates.c.unit"),
])
def test_bad_candidate_files_give_one_line_errors_naming_the_field(campaigns, table, field):
    p = campaigns / "bad.toml"
    p.write_text(f"[candidates.c]\n{table}\n")
    with pytest.raises(ExperimentConfigError) as e:
        load_candidates(p)
    msg = str(e.value)
    assert field in msg and "\n" not in msg and str(p) in msg


def test_a_candidate_over_other_parameters_is_refused(campaigns):
    from bayescal.experiment.config import load_experiment

    other = outlet_experiment("outlet_20mm").replace('unit = "kg/m³"', 'unit = "g/cm³"')
    (campaigns / "other.toml").write_text(other)
    (campaigns / "other_cands.toml").write_text('[candidates.c]\nexperiment = "other.toml"\nsigma = 0.01\n')
    spec = load_candidates(campaigns / "other_cands.toml").candidates[0]
    with pytest.raises(ExperimentConfigError, match="candidates.c.experiment.*unit"):
        prepare(spec, load_experiment(campaigns / "outlet_35mm.toml"))


# ---- the command ---------------------------------------------------------------------------------------
def test_plan_command_end_to_end_and_its_refusals(campaigns, capsys):
    post = campaigns / "posterior.nc"
    assert main(["-q", "fit", str(campaigns / "outlet_35mm.toml"), "--out", str(post), "--ensembles", "1",
                 "--max-steps", "500", "--block-steps", "500"]) in (0, 1)
    capsys.readouterr()
    out_json = campaigns / "plan" / "plan.json"
    rc = main(["-q", "plan", str(post), str(campaigns / "candidates.toml"), "--draws", "200", "--inner", "600",
               "--quantity", "rho", "--json", str(out_json)])
    assert rc == 0
    text = capsys.readouterr().out
    first = [ln for ln in text.splitlines() if ln.startswith("1 ")][0]
    assert "20 mm outlet" in first and "±" in first and "EIG about rho" in text
    assert "needs a pilot campaign of >= 16 runs: `bayescal design" in text and "heap: needs a heap scenario" in text
    doc = json.loads(out_json.read_text())
    ranks = [r["name"] for r in doc["ranking"]]
    assert ranks[:2] == ["outlet_20mm", "vague"] and set(ranks[2:]) == {"heap", "no_runs"}
    assert doc["ranking"][0]["n_runs"] == 16 and doc["ranking"][0]["eig_nats"] > doc["ranking"][1]["eig_nats"]
    # refusals: one line, exit 2, before any compute
    (campaigns / "bad.toml").write_text('[candidates.c]\nexperiment = "outlet_35mm.toml"\n')
    for args, what in ((["plan", str(post), str(campaigns / "bad.toml")], "candidates.c.sigma"),
                       (["plan", str(campaigns / "none.nc"), str(campaigns / "candidates.toml")], "not found"),
                       (["plan", str(post), str(campaigns / "candidates.toml"), "--draws", "100000"], "fewer"),
                       (["plan", str(post), str(campaigns / "candidates.toml"), "--quantity", "zeta"], "zeta"),
                       (["plan", str(post), str(campaigns / "candidates.toml"), "--draws", "1"], "--draws")):
        try:
            rc = main(args)
        except SystemExit as e:  # an argument error exits from the parser, as every subcommand's does
            rc = e.code
        assert rc == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("bayescal: error:") and what in err[0], err
