"""The whole-chain validation (bayescal.diagnostics.chain, issue 27 item 4) on a cheap two-fidelity stand-in.

Design model: the analytic ridge rate (bayescal.testing.beverloo_ridge_rate), its "GP" that rate with a stated
1 % latent sd. Fine model at the measurement's scale: the design rate times a constant factor 1.1, with the
chain's stated errors realised (a relative error drawn from the GP's 1 % and the correction's 1 %) and the
run's own 0.2 % seed scatter. A chain that says exactly this must pass at about its nominal rate; the same
runs against a correction 5 % too high that claims 0.2 % must fail.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from bayescal.diagnostics.chain import (MIN_MEMBERS, PAIR_DISTANCE_MIN, chain_check, chain_verdict,
                                        check_member_request, distance_to_pairs, pick_chain_members)
from bayescal.errors import BayescalError
from bayescal.experiment.tables import Correction
from bayescal.inference.likelihood import PosteriorModel
from bayescal.testing import beverloo_ridge_rate

FACTOR, FACTOR_SIGMA, GP_REL_SD, RUN_REL_SE = 1.1, 0.01, 0.01, 0.002
MEMBERS = np.array([[0.1, 0.02, 2000.0, 0.3], [0.3, 0.05, 2300.0, 0.5], [0.5, 0.08, 2600.0, 0.6],
                    [0.7, 0.03, 2900.0, 0.8]])


class RidgeGP:
    """The analytic design rate as a surrogate with a constant relative latent sd."""

    def predict(self, X, return_std=False):
        mu = beverloo_ridge_rate(*np.atleast_2d(X).T)
        return (mu, GP_REL_SD * mu) if return_std else mu


@pytest.fixture
def chain_model(write_experiment):
    from bayescal.experiment.config import load_experiment

    exp = load_experiment(write_experiment(extra=f"\n[correction]\nfactor = {FACTOR}\nsigma = {FACTOR_SIGMA}\n"))
    return exp, PosteriorModel(exp, RidgeGP())


def fine_runs(rng, theta=MEMBERS):
    """The fine model's runs at theta (measurement scale): the chain's stated errors realised, and each run's
    seed scatter (module doc)."""
    truth = FACTOR * beverloo_ridge_rate(*theta.T)
    model_error = np.hypot(GP_REL_SD, FACTOR_SIGMA) * rng.standard_normal(len(theta))
    rate = truth * (1.0 + model_error) * (1.0 + RUN_REL_SE * rng.standard_normal(len(theta)))
    return rate, RUN_REL_SE * rate


def test_a_right_chain_passes_and_a_biased_correction_fails(chain_model):
    exp, model = chain_model
    labels = [f"m{i}" for i in range(len(MEMBERS))]
    rate, se = fine_runs(np.random.default_rng(1))  # z +0.47, +0.88, +0.25, -1.21
    right = chain_check(model, MEMBERS, rate, se, labels)
    assert right["verdict"]["consistent"] is True, right["verdict"]
    row = right["rows"][0]
    # the full sd: the run's scatter, the GP's and the correction's, as the likelihood adds them
    f_mu = FACTOR * beverloo_ridge_rate(*MEMBERS[0])
    assert row["predicted_kg_s"] == pytest.approx(f_mu, rel=1e-12)
    assert row["total_sd_kg_s"] == pytest.approx(np.sqrt(se[0] ** 2 + (GP_REL_SD * f_mu) ** 2
                                                         + (FACTOR_SIGMA * f_mu) ** 2), rel=1e-12)
    biased = PosteriorModel(exp, RidgeGP(), correction=Correction(factor=1.05 * FACTOR, sigma=0.002))
    wrong = chain_check(biased, MEMBERS, rate, se, labels)
    assert wrong["verdict"]["consistent"] is False, wrong["verdict"]
    assert "NOT consistent" in wrong["verdict"]["verdict"] and "too large" in wrong["verdict"]["verdict"]
    # over many seeded replications: the right chain passes at about its nominal rate (0.988^4 x 0.95 = 0.90),
    # the biased one fails nearly always
    rng = np.random.default_rng(11)
    passed = failed = 0
    for _ in range(300):
        rate, se = fine_runs(rng)
        passed += chain_check(model, MEMBERS, rate, se, labels)["verdict"]["consistent"]
        failed += not chain_check(biased, MEMBERS, rate, se, labels)["verdict"]["consistent"]
    assert 0.84 <= passed / 300 <= 0.96, passed
    assert failed / 300 >= 0.95, failed


def test_the_verdict_fails_either_way_and_waits_for_its_members():
    assert chain_verdict([0.5, -1.0, 1.2])["consistent"] is True
    assert chain_verdict([0.5, -1.0, 2.7])["consistent"] is False  # one member beyond 2.5
    too_good = chain_verdict([0.01, -0.02, 0.01])  # the chain's sd far too wide: chi-square too small
    assert too_good["consistent"] is False and "too small" in too_good["verdict"]
    assert chain_verdict([0.5, -1.0])["consistent"] is None  # fewer than MIN_MEMBERS
    assert chain_verdict([0.5, -1.0, 1.2], n_pending=1)["consistent"] is None


PAIRS = ("pairs = { mu0 = [0.05, 0.3, 0.45, 0.8], mur = [0.05, 0.02, 0.06, 0.05], rho = [2000.0, 2000.0, 2000.0, "
         "2000.0], cr = [0.5, 0.5, 0.5, 0.5], design_rate_kg_s = [0.40, 0.35, 0.31, 0.30], fine_rate_kg_s = [0.45, "
         "0.37, 0.31, 0.30], group = [\"p08\", \"pa\", \"p05\", \"p09\"] }\nover = [\"mu0\", \"mur\"]")


def test_members_at_a_pair_point_are_rejected_and_said_so(write_experiment):
    from bayescal.experiment.config import load_experiment

    exp = load_experiment(write_experiment(extra=f"\n[correction]\nfactor = 1.2\nsigma = 0.01\n{PAIRS}\n"))
    # a ridge of draws; its median draw in mu0 sits on pair p05 (mu0 0.45, mur 0.06), whatever its rho and cr
    rng = np.random.default_rng(0)
    n = 4000
    mu0 = rng.uniform(0.1, 0.8, n)
    draws = np.column_stack([mu0, rng.uniform(0.0, 0.1, n), 1800.0 + 1000.0 * mu0, rng.uniform(0.2, 0.9, n)])
    mid = int(np.argsort(mu0)[n // 2])
    draws[mid, :2] = (float(np.median(mu0)), 0.06)
    draws[mid, 0] = np.quantile(draws[:, 0], 0.5)  # exactly the target: the nearest draw is this pair point
    bundle = SimpleNamespace(experiment=exp, draws=draws, lp=np.zeros(n))
    members = pick_chain_members(bundle, 3, "mu0")
    assert len(members) == 3
    for m in members:
        theta = np.array([[m["params"][k] for k in exp.names]])
        assert distance_to_pairs(exp, theta)[0][0] >= PAIR_DISTANCE_MIN
    mid_member = members[1]
    assert mid_member["rejected"]["n"] >= 1 and "p05" in mid_member["rejected"]["pairs"]
    assert mid_member["rejected"]["first"]["mur"] == pytest.approx(0.06)
    # a run at a pair point is listed but not judged (its ratio is its own training pair)
    model = PosteriorModel(exp, RidgeGP(), correction=Correction(factor=1.2, sigma=0.01))
    theta = np.array([[0.45, 0.06, 2500.0, 0.5], *MEMBERS[:3]])
    res = chain_check(model, theta, [0.5, 0.5, 0.5, 0.5], [0.001] * 4, ["at p05", "a", "b", "c"])
    assert [r["judged"] for r in res["rows"]] == [False, True, True, True]
    assert res["rows"][0]["nearest_pair"] == "p05" and res["verdict"]["n_at_pair_points"] == 1


def test_a_bad_request_is_one_line_before_any_compute(toy_experiment):
    # a bundle with no draws at all: picking would fail on them, the request check comes first
    bundle = SimpleNamespace(experiment=toy_experiment, draws=None, lp=None)
    for k, along, needle in ((MIN_MEMBERS - 1, "mu0", "--k must be >= 3"), (3, "density", "--along 'density'")):
        with pytest.raises(BayescalError) as e:
            pick_chain_members(bundle, k, along)
        assert needle in str(e.value) and "\n" not in str(e.value)
    check_member_request(toy_experiment, 3, "mu0")  # a good one passes
