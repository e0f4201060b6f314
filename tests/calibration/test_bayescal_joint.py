"""Several experiments in one calibration (bayescal.joint) on the cheap two-outlet simulator of
bayescal.testing: the silo at 35 mm and 20 mm, each a ridge of rho against mu0, their ratio mu0's alone.

The statistical checks use the exact posterior on a grid over (mu0, rho) (the likelihood is what is tested;
the sampler is the single fit's, tested elsewhere), with theta and the data drawn from the prior and the model
(simulation-based calibration: a calibrated pipeline covers the truth at the nominal rate; Talts et al. 2018,
arXiv:1804.06788), judged two-sided against the central 99 % binomial band.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import binom, multivariate_normal

from bayescal.errors import BayescalError, ExperimentConfigError
from bayescal.experiment.config import experiment_from_dict
from bayescal.inference.likelihood import PosteriorModel
from bayescal.inference.conflict import CONFLICT_P, REACH_Z
from bayescal.joint.checks import best_joint_set, joint_checks
from bayescal.joint.config import make_joint
from bayescal.joint.model import JointModel, condition_last
from bayescal.testing import TwoOutletModel, two_outlet_rate

OUTLETS = {"outlet_35mm": 0.035, "outlet_20mm": 0.020}
SIGMA_REL = 0.01  # each measurement's relative sd
SHARED_REL = 0.10  # the common factor's relative sd: ten times the measurements', so counting it wrong shows


def doc(name: str, rate: float, sigma: float, corr_sigma: float = 0.0, rho_high: float = 5500.0,
        rho_first: bool = False) -> dict:
    """An outlet's experiment document; ``rho_first``: its parameters written as (rho, mu0), the other order."""
    params = {"mu0": {"low": 0.05, "high": 0.8}, "rho": {"low": 1500.0, "high": rho_high, "unit": "kg/m³"}}
    if rho_first:
        params = {"rho": params["rho"], "mu0": params["mu0"]}
    return {"experiment": {"name": name}, "simulator": {"name": f"bayescal.testing:{name}"}, "parameters": params,
            "measurement": {"rate_kg_s": rate, "sigma_kg_s": sigma},
            "correction": {"factor": 1.0, "sigma": corr_sigma}, "design": {"n": 16, "replicates": 1, "seed": 3}}


def joint_model(rates: dict[str, float], shared: float | None = SHARED_REL, per_term: bool = False,
                sigma_scale: float = 1.0, rho_first: tuple[str, ...] = ()) -> JointModel:
    """The two-outlet joint model with the given measured rates: with the common factor's sd entered once
    (``shared``), or the wrong way, in each experiment's own [correction] sigma (``per_term``); the
    experiments named in ``rho_first`` list their parameters as (rho, mu0), not the joint order."""
    exps = [experiment_from_dict(doc(k, r, sigma_scale * SIGMA_REL * r, SHARED_REL if per_term else 0.0,
                                     rho_first=k in rho_first)) for k, r in rates.items()]
    tables = [{"name": "common", "kind": "correction", "sigma": shared}] if shared and not per_term else []
    cfg = make_joint(exps, tables)
    return JointModel(cfg, {e.name: PosteriorModel(e, TwoOutletModel(e.names, OUTLETS[e.name])) for e in exps})


GRID_MU0 = np.linspace(0.05, 0.8, 121)
GRID_RHO = np.linspace(1500.0, 5500.0, 241)
GRID = np.column_stack([g.ravel() for g in np.meshgrid(GRID_MU0, GRID_RHO, indexing="ij")])


def grid_posterior(model: JointModel) -> np.ndarray:
    lp = model.log_prob(GRID)
    w = np.exp(lp - lp.max())
    return (w / w.sum()).reshape(GRID_MU0.size, GRID_RHO.size)


def central_interval(grid: np.ndarray, marginal: np.ndarray, prob: float = 0.9) -> tuple[float, float]:
    c = np.cumsum(marginal)
    a = (1 - prob) / 2
    return float(np.interp(a, c, grid)), float(np.interp(1 - a, c, grid))


def weighted_interval(values: np.ndarray, weights: np.ndarray, prob: float = 0.9) -> tuple[float, float]:
    """Central interval of a quantity given on the grid, under the grid posterior's weights."""
    order = np.argsort(values)
    return central_interval(values[order], weights[order], prob)


# the data-informed quantity: log(W35 / W20), a function of mu0 alone, what the two outlets together measure
LOG_RATIO = np.log(two_outlet_rate(GRID[:, 0], GRID[:, 1], OUTLETS["outlet_35mm"])
                   / two_outlet_rate(GRID[:, 0], GRID[:, 1], OUTLETS["outlet_20mm"]))


def coverage(pipeline, n_rep: int = 200, seed: int = 0) -> dict[str, int]:
    """How often the 90 % central intervals of mu0, rho and the outlets' log rate ratio hold the truth, theta
    and data drawn from the prior and the model with one common factor (SHARED_REL) and each measurement's
    own 1 %; and mu0's mean interval width ("mu0_width")."""
    rng = np.random.default_rng(seed)
    hits = {"mu0": 0, "rho": 0, "log_ratio": 0, "mu0_width": 0.0}
    for _ in range(n_rep):
        mu0, rho = rng.uniform(0.05, 0.8), rng.uniform(1500.0, 5500.0)
        eps = SHARED_REL * rng.standard_normal()
        rates = {k: float(two_outlet_rate(mu0, rho, d)) * (1 + eps) for k, d in OUTLETS.items()}
        rates = {k: r * (1 + SIGMA_REL * rng.standard_normal()) for k, r in rates.items()}
        post = grid_posterior(pipeline(rates))
        for name, grid, marg, truth in (("mu0", GRID_MU0, post.sum(1), mu0), ("rho", GRID_RHO, post.sum(0), rho)):
            lo, hi = central_interval(grid, marg)
            hits[name] += lo <= truth <= hi
            if name == "mu0":
                hits["mu0_width"] += (hi - lo) / n_rep
        lo, hi = weighted_interval(LOG_RATIO, post.ravel())
        truth = math.log(two_outlet_rate(mu0, rho, OUTLETS["outlet_35mm"]) / two_outlet_rate(mu0, rho, OUTLETS["outlet_20mm"]))
        hits["log_ratio"] += lo <= truth <= hi
    return hits


def band(n_rep: int = 200, prob: float = 0.9) -> tuple[int, int]:
    """Central 99 % binomial band of the hit count of a calibrated 90 % interval."""
    return int(binom.ppf(0.005, n_rep, prob)), int(binom.ppf(0.995, n_rep, prob))


def test_shared_correction_is_one_correlated_term():
    """The joint log-likelihood is the bivariate normal with the common factor's rank-one covariance, and
    not the sum of two terms each carrying it (which it would be if counted per term)."""
    rates = {"outlet_35mm": 0.40, "outlet_20mm": 0.075}
    model = joint_model(rates)
    wrong = joint_model(rates, per_term=True)
    theta = np.array([[0.3, 2000.0], [0.6, 3500.0], [0.3, 1700.0]])
    m = np.column_stack([two_outlet_rate(theta[:, 0], theta[:, 1], d) for d in OUTLETS.values()])
    y = np.array(list(rates.values()))
    diff = []
    for i in range(theta.shape[0]):
        C = np.diag((SIGMA_REL * y) ** 2) + SHARED_REL ** 2 * np.outer(m[i], m[i])
        want = multivariate_normal(m[i], C).logpdf(y)
        assert model.loglik(theta[i:i + 1])[0] == pytest.approx(want, rel=1e-10, abs=1e-10)
        per_term = sum(multivariate_normal(m[i, j], C[j, j]).logpdf(y[j]) for j in range(2))
        assert wrong.loglik(theta[i:i + 1])[0] == pytest.approx(per_term, rel=1e-10)
        diff.append(abs(want - per_term))
    # both rates 25 % below the measured ones at (0.3, 1700): one common 2.5 sd deviation, not two
    assert diff[2] > 2.0, diff  # so the test tells the two readings apart


def test_a_third_experiment_outside_the_shared_error_stays_its_own_term():
    """With the common factor over two of three experiments, the third's rate is its own univariate term."""
    theta = np.array([[0.3, 2000.0], [0.6, 3500.0]])
    rates = {"outlet_35mm": 0.40, "outlet_20mm": 0.075, "outlet_35mm_b": 0.41}
    exps = [experiment_from_dict(doc(k, r, SIGMA_REL * r)) for k, r in rates.items()]
    exps[2] = dataclasses.replace(exps[2], simulator=exps[0].simulator)
    cfg = make_joint(exps, [{"name": "common", "kind": "correction", "sigma": SHARED_REL,
                             "experiments": ["outlet_35mm", "outlet_20mm"]}])
    outlet = {"outlet_35mm": 0.035, "outlet_20mm": 0.020, "outlet_35mm_b": 0.035}
    model = JointModel(cfg, {e.name: PosteriorModel(e, TwoOutletModel(e.names, outlet[e.name])) for e in exps})
    two = joint_model({k: rates[k] for k in OUTLETS})
    third = {e.name: e for e in exps}["outlet_35mm_b"]
    own = PosteriorModel(third, TwoOutletModel(third.names, 0.035))
    np.testing.assert_allclose(model.loglik(theta), two.loglik(theta) + own.rate_loglik(*own.rate(theta)), rtol=1e-12)


def test_a_new_measurement_under_the_shared_error_is_conditioned_on_the_measured_values():
    """JointModel.conditional (what `bayescal plan` gives a candidate under a shared error): a new 20 mm
    measurement (its own 0.5 % sd) under the common factor x1.1 +- 10 % given both measured values, against
    a regression of y_c on y_D over values simulated from the joint model at fixed theta (y is linear in the
    common epsilon, so the regression line and its residual variance are the exact conditional, up to Monte
    Carlo); its variance is far below the marginal one, which counts the common error as new."""
    theta = np.array([[0.3, 2000.0], [0.45, 2600.0]])
    rates = {k: 1.1 * 1.05 * float(two_outlet_rate(0.3, 2000.0, d)) for k, d in OUTLETS.items()}  # 5 % common
    exps = [experiment_from_dict(doc(k, r, SIGMA_REL * r)) for k, r in rates.items()]
    cfg = make_joint(exps, [{"name": "common", "kind": "correction", "factor": 1.1, "sigma": SHARED_REL}])
    model = JointModel(cfg, {e.name: PosteriorModel(e, TwoOutletModel(e.names, OUTLETS[e.name], 0.02)) for e in exps})
    e20 = exps[1]
    sigma_c = 0.005 * rates["outlet_20mm"]
    new = PosteriorModel(e20, TwoOutletModel(e20.names, OUTLETS["outlet_20mm"], 0.02),
                         measurement=dataclasses.replace(e20.measurement, sigma_kg_s=sigma_c, sigma_is="mean"))
    mean, var = model.conditional(theta, "outlet_20mm", new)
    m, v = model.predictions(theta)
    rng = np.random.default_rng(0)
    n = 400_000
    for i in range(theta.shape[0]):
        mc = 1.1 * float(two_outlet_rate(theta[i, 0], theta[i, 1], OUTLETS["outlet_20mm"]))
        vc = sigma_c ** 2 + (0.02 * mc) ** 2  # its own: measurement and latent sd, at the shared factor
        eps = SHARED_REL * rng.standard_normal(n)
        y_d = m[i] * (1.0 + eps[:, None]) + np.sqrt(v[i]) * rng.standard_normal((n, 2))
        y_c = mc * (1.0 + eps) + math.sqrt(vc) * rng.standard_normal(n)
        X = np.column_stack([np.ones(n), y_d])
        beta = np.linalg.lstsq(X, y_c, rcond=None)[0]
        assert mean[i] == pytest.approx(beta @ np.concatenate([[1.0], model.y]), abs=0.03 * math.sqrt(var[i]))
        assert var[i] == pytest.approx(np.var(y_c - X @ beta), rel=0.02)
        assert var[i] < 0.2 * (vc + (SHARED_REL * mc) ** 2)
        assert abs(mean[i] - mc) > 0.5 * math.sqrt(var[i])  # the conditioning moves the mean too


def test_shared_correction_entered_once_is_calibrated_and_per_term_is_not():
    """Every 90 % interval inside the binomial band with the common error entered once, and mu0 pinned by
    the outlets' ratio. Counting the common error per term gives the ratio, which is free of it, its
    variance twice over (14 % instead of 1.4 %): mu0 is then barely narrower than its box. Coverage cannot
    show that waste (a prior-wide interval covers at the nominal rate), so the check is on what the data
    should give: the right pipeline's mean mu0 interval under half the per-term one's, on the same
    replications (0.17 against 0.52 of the 0.75 box at seed 0, a ratio of 0.32; 1 would be no gain)."""
    lo, hi = band()
    right = coverage(joint_model_from_rates)
    assert all(lo <= right[k] <= hi for k in ("mu0", "rho", "log_ratio")), (right, lo, hi)
    wrong = coverage(lambda r: joint_model(r, per_term=True))
    assert right["mu0_width"] < wrong["mu0_width"] / 2, (right, wrong)


def joint_model_from_rates(rates):
    return joint_model(rates)


def test_joint_recovers_theta_two_sided_and_rejects_a_too_narrow_pipeline():
    """The correct joint pipeline covers the truth at the nominal rate (two-sided); one that takes each
    measurement's sd as half what it is (a realistic slip: a repeat's sd read as the mean's) does not."""
    lo, hi = band()
    right = coverage(joint_model_from_rates, seed=1)
    assert lo <= right["mu0"] <= hi and lo <= right["rho"] <= hi, right
    wrong = coverage(lambda r: joint_model(r, sigma_scale=0.25), seed=1)
    assert min(wrong.values()) < lo, wrong


STEP = np.array([GRID_MU0[1] - GRID_MU0[0], GRID_RHO[1] - GRID_RHO[0]])


def grid_sample(lp: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n draws (joint order) of the density exp(lp) given on GRID: a grid point by its weight, jittered
    uniformly over its cell and clipped to the box (the jitter must not leave it: outside, the likelihood is
    -inf)."""
    w = np.exp(lp - lp.max())
    idx = rng.choice(GRID.shape[0], size=n, p=w / w.sum())
    return np.clip(GRID[idx] + (rng.uniform(size=(n, 2)) - 0.5) * STEP, GRID[0], GRID[-1])


def grid_draws(model: JointModel, n: int, rng: np.random.Generator) -> np.ndarray:
    """Draws of the joint posterior, in the joint order."""
    return grid_sample(model.log_prob(GRID), n, rng)


def own_draws(model: JointModel, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Each experiment's own posterior (its marginal model alone), in ITS parameter order, as its own fit
    samples it (bayescal.joint.fit): evaluated on the grid in that order and handed back in that order."""
    out = {}
    for k in model.keys:
        cols = model.columns[k]
        out[k] = grid_sample(model.single_view(k).log_prob(GRID[:, cols]), 4000, rng)[:, cols]
    return out


def truth_rates(mu0: float = 0.4, rho: float = 2600.0) -> dict[str, float]:
    return {k: float(two_outlet_rate(mu0, rho, d)) for k, d in OUTLETS.items()}


def conflict_rates() -> dict[str, float]:
    """35 mm at the truth (mu0 0.4, rho 2600), 20 mm 0.8 times what the box's smallest mu0 gives at that rho
    (20 % below any ratio of the two the box gives)."""
    return {**truth_rates(), "outlet_20mm": 0.80 * float(two_outlet_rate(0.05, 2600.0, 0.020))}


def checks_of(model: JointModel, seed: int = 5) -> dict:
    rng = np.random.default_rng(seed)
    return joint_checks(model, grid_draws(model, 4000, rng), own_draws(model, rng))


@pytest.mark.parametrize("conflict", [False, True])
def test_conflict_between_experiments_detected(conflict):
    """20 mm measured at the truth or 20 % below what any mu0 in the box gives for the ratio
    (:func:`conflict_rates`): the best joint set's residuals and the cross-experiment predictive say so, and
    only then. No shared error here, so each rate pins rho x its friction term at 1 %."""
    ch = checks_of(joint_model(conflict_rates() if conflict else truth_rates(), shared=None))
    assert ch["conflict"] is conflict
    assert ch["best_joint_set"]["reproduces_all"] is not conflict
    zmax = max(abs(v) for v in ch["best_joint_set"]["z"].values())
    assert (zmax > 2.0) is conflict, ch["best_joint_set"]
    # each experiment alone is fine: the conflict is between them, not with the prior
    assert not any(c["conflict"] for c in ch["per_experiment"].values())
    if conflict:
        assert all(c["tail_p"] < 0.01 for c in ch["cross"]), ch["cross"]
    else:
        assert all(c["tail_p"] > 0.05 for c in ch["cross"]), ch["cross"]


def test_conflict_through_a_shared_error_detected():
    """The conflict case with a 10 % shared correction over both outlets: each rate alone is within the
    common factor's sd of the best joint set (marginal |z| < 1), but their ratio, which the common factor
    cannot move, is 20 % off at 1.4 %: each given the other is many sd off, the chi-square far in its upper
    tail, and neither's own posterior gives the other's measured value once conditioned on its own."""
    ch = checks_of(joint_model(conflict_rates(), shared=SHARED_REL))
    assert ch["conflict"] is True, ch["lines"]
    best = ch["best_joint_set"]
    assert all(abs(v) < REACH_Z for v in best["z"].values()), best  # the marginal z alone would miss it
    assert all(abs(v) > 5.0 for v in best["z_given_others"].values()), best
    assert best["chi2_upper_tail_p"] < 1e-6 and best["reproduces_all"] is False, best
    assert all(c["tail_p"] < CONFLICT_P and c["conditioned_on_measurement_of"] == c["posterior_of"]
               for c in ch["cross"]), ch["cross"]
    assert any("given the others" in line and line.startswith("warning:") for line in ch["lines"]), ch["lines"]


def test_data_consistent_with_a_shared_error_are_not_a_conflict():
    """Both rates 15 % above the truth mu0 = 0.25, rho = 5300 (one common factor, 1.5 sd of the shared 10 %;
    each with its own error under 1 %): at the mu0 their ratio pins, no rho in the box reaches them; the shared
    error does. With it, no conflict (the check accepts a right case: both z within 1.5, the cross p 0.086 and
    0.057 at seed 5); the same data without it conflict (each experiment's own posterior gives the other's
    measured value at p 0.007 and 0.004)."""
    rates = {k: 1.15 * (1.0 + e) * r for (k, r), e in zip(truth_rates(0.25, 5300.0).items(), (0.005, -0.007))}
    ch = checks_of(joint_model(rates, shared=SHARED_REL))
    best = ch["best_joint_set"]
    assert ch["conflict"] is False and best["reproduces_all"] is True, (best, ch["cross"])
    assert max(abs(v) for z in ("z", "z_given_others") for v in best[z].values()) < 1.5, best
    assert best["chi2_upper_tail_p"] > 0.1, best
    assert all(c["tail_p"] > 2 * CONFLICT_P for c in ch["cross"]), ch["cross"]
    without = checks_of(joint_model(rates, shared=None))
    assert without["conflict"] is True and all(c["conflict"] for c in without["cross"]), without["cross"]


def test_z_given_others_is_each_measurement_conditioned_on_the_rest():
    """JointModel.residuals' leave-one-out z against the Gaussian conditional of each measured value given the
    others (condition_last with that value put last): three experiments, the common factor over two; the
    third's, outside it, is its marginal z, and the chi-square is the sum of a marginal z^2 and a conditional
    one (the chain rule of the Gaussian density)."""
    theta = np.array([[0.3, 2000.0], [0.6, 3500.0]])
    rates = {"outlet_35mm": 0.40, "outlet_20mm": 0.075, "outlet_35mm_b": 0.41}
    exps = [experiment_from_dict(doc(k, r, SIGMA_REL * r)) for k, r in rates.items()]
    cfg = make_joint(exps, [{"name": "common", "kind": "correction", "sigma": SHARED_REL,
                             "experiments": ["outlet_35mm", "outlet_20mm"]}])
    outlet = {**OUTLETS, "outlet_35mm_b": 0.035}
    model = JointModel(cfg, {e.name: PosteriorModel(e, TwoOutletModel(e.names, outlet[e.name])) for e in exps})
    z, z_given, chi2, C = model.residuals(theta)
    m, _ = model.predictions(theta)
    for i in range(3):
        order = [j for j in range(3) if j != i] + [i]
        mean, var = condition_last(m[:, order], C[:, order][:, :, order], model.y[order[:2]])
        np.testing.assert_allclose(z_given[:, i], (model.y[i] - mean) / np.sqrt(var), rtol=1e-10)
    np.testing.assert_allclose(z_given[:, 2], z[:, 2], rtol=1e-12)
    # the third is independent of the pair, so the first given the others is the first given the second
    np.testing.assert_allclose(chi2, z[:, 2] ** 2 + z[:, 1] ** 2 + z_given[:, 0] ** 2, rtol=1e-10)
    assert np.max(np.abs(z_given[:, :2] - z[:, :2])) > 1.0  # the shared error makes them differ


@pytest.mark.parametrize("shared", [None, SHARED_REL])
def test_parameter_order_of_an_experiment_changes_no_check(shared):
    """20 mm with its parameters written as (rho, mu0) against the joint order (mu0, rho): the same checks,
    number for number (its own posterior's draws come in its own order and are put into the joint order)."""
    rates = truth_rates()
    same = checks_of(joint_model(rates, shared=shared))
    mixed_model = joint_model(rates, shared=shared, rho_first=("outlet_20mm",))
    assert mixed_model.columns["outlet_20mm"] == [1, 0]
    mixed = checks_of(mixed_model)
    assert [c["tail_p"] for c in mixed["cross"]] == pytest.approx([c["tail_p"] for c in same["cross"]], rel=1e-9)
    assert min(c["tail_p"] for c in same["cross"]) > 0.05, same["cross"]
    for k in OUTLETS:
        assert mixed["best_joint_set"]["z"][k] == pytest.approx(same["best_joint_set"]["z"][k], abs=1e-6)
    assert mixed["conflict"] is same["conflict"] is False


@pytest.mark.parametrize("shared", [None, SHARED_REL])
def test_a_tail_probability_that_is_not_a_number_is_an_error(shared):
    """A NaN in one experiment's own draws (or in a prediction at them) makes the cross check's tail
    probability NaN: an error naming both experiments, never p = min(1, NaN) = 1."""
    model = joint_model(truth_rates(), shared=shared)
    rng = np.random.default_rng(5)
    draws, own = grid_draws(model, 4000, rng), own_draws(model, rng)
    own["outlet_35mm"][7, 1] = np.nan
    with pytest.raises(BayescalError, match="outlet_20mm's measurement under outlet_35mm's own posterior"):
        joint_checks(model, draws, own)


@pytest.mark.parametrize("shared", [None, SHARED_REL])
def test_joint_loglik_outside_a_members_box_is_minus_inf(shared):
    """Outside an experiment's box its log prior is -inf and so the joint log-likelihood (not -inf - -inf =
    NaN); the best joint set is still found from the draws inside (and the optimiser improves on them)."""
    model = joint_model(truth_rates(), shared=shared)
    theta = np.array([[0.9, 2600.0], [0.4, 1400.0], [0.4, 2600.0]])
    ll = model.loglik(theta)
    assert ll[0] == ll[1] == -np.inf and np.isfinite(ll[2]), ll
    draws = grid_draws(model, 500, np.random.default_rng(1))
    draws[::3] = [0.9, 6000.0]  # a third of them outside
    best = best_joint_set(model, draws)
    assert np.all(best >= model.experiment.lows) and np.all(best <= model.experiment.highs)
    assert model.loglik(best[None, :])[0] >= np.max(model.loglik(draws)) - 1e-9


def test_joint_file_refuses_other_units_and_priors():
    a = experiment_from_dict(doc("outlet_35mm", 0.4, 0.004))
    d = doc("outlet_20mm", 0.07, 0.0007)
    d["parameters"]["rho"]["unit"] = "g/cm³"
    with pytest.raises(ExperimentConfigError, match="unit"):
        make_joint([a, experiment_from_dict(d)])
    d = doc("outlet_20mm", 0.07, 0.0007)
    d["parameters"]["mu0"].update(prior="normal", mean=0.3, sd=0.1)
    with pytest.raises(ExperimentConfigError, match="prior"):
        make_joint([a, experiment_from_dict(d)])
    with pytest.raises(ExperimentConfigError, match=r"shared\[0\].sigma"):
        make_joint([a, experiment_from_dict(doc("outlet_20mm", 0.07, 0.0007))], [{"kind": "correction"}])
    cfg = make_joint([a, experiment_from_dict(doc("outlet_20mm", 0.07, 0.0007, rho_high=4000.0))])
    assert cfg.experiment.highs.tolist() == [0.8, 4000.0]  # the intersected box
