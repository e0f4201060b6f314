"""Sensitivity and ridge analysis: Sobol' indices against analytic values (Ishigami & Homma 1990, a linear model,
the product-form cheap simulator), principal axes of a known Gaussian, profile curves against the analytic
solution of the cheap rate model, and ``bayescal analyse`` end to end on a small posterior."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bayescal.errors import BayescalError
from bayescal.diagnostics.ridge import UNIFORM_SD_UNIT, correlations, principal_axes, profile_curve
from bayescal.diagnostics.sensitivity import (
    ishigami,
    ishigami_indices,
    sobol_indices,
    surrogate_sobol,
)
from bayescal.testing import ExactRateModel, beverloo_ridge_rate, rate_of


def _exact_rate(X):
    X = np.atleast_2d(X)
    return beverloo_ridge_rate(mu0=X[:, 0], mur=X[:, 1], rho=X[:, 2], cr=X[:, 3])

NAMES = ["mu0", "mur", "rho", "cr"]
LOWS = np.array([0.05, 0.0, 1500.0, 0.2])
HIGHS = np.array([0.8, 0.1, 5500.0, 0.9])


# ---- Sobol' ----------------------------------------------------------------------------------------
def test_ishigami_matches_the_analytic_indices():
    S1_true, ST_true = ishigami_indices(7.0, 0.1)
    # the published values (Ishigami & Homma 1990; e.g. Saltelli et al. 2010), so the closed form is right too
    assert np.allclose(S1_true, [0.3139, 0.4424, 0.0], atol=5e-5)
    assert np.allclose(ST_true, [0.5576, 0.4424, 0.2437], atol=5e-5)
    res = sobol_indices(ishigami, [-math.pi] * 3, [math.pi] * 3, ["x1", "x2", "x3"], n_base=8192, seed=0)
    assert res.n_base == 8192 and res.n_evaluations == 8192 * 5
    # Tolerance: over 10 seeds at N = 8192 the largest error was 0.012 (S1) and 0.001 (ST); the S1 estimator
    # (Saltelli 2010) is the noisier one. 0.03 / 0.015 leave room for other SALib versions' sequences while
    # still failing for a wrong estimator (e.g. S1 = ST, or an unnormalised variance, is off by > 0.2).
    assert np.max(np.abs(res.S1 - S1_true)) < 0.03, res.table()
    assert np.max(np.abs(res.ST - ST_true)) < 0.015, res.table()
    # the reported 95 % intervals contain the truth (they are conservative for a quasi-random sample)
    assert np.all(np.abs(res.S1 - S1_true) <= res.S1_conf)
    assert np.all(np.abs(res.ST - ST_true) <= res.ST_conf)
    assert np.all(res.S1_conf > 0) and np.all(res.ST_conf > 0)
    assert res.ST[2] > 0.2 and abs(res.S1[2]) < 0.03  # x3 acts only through its interaction with x1


def test_sobol_is_reproducible_and_seeded():
    a = sobol_indices(ishigami, [-math.pi] * 3, [math.pi] * 3, n_base=1024, seed=3)
    b = sobol_indices(ishigami, [-math.pi] * 3, [math.pi] * 3, n_base=1024, seed=3)
    c = sobol_indices(ishigami, [-math.pi] * 3, [math.pi] * 3, n_base=1024, seed=4)
    for f in ("S1", "S1_conf", "ST", "ST_conf"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert not np.array_equal(a.S1, c.S1)
    z = sobol_indices(ishigami, [-math.pi] * 3, [math.pi] * 3, n_base=1024, seed=0)  # seed 0 is a seed too
    assert np.array_equal(z.S1_conf, sobol_indices(ishigami, [-math.pi] * 3, [math.pi] * 3, n_base=1024,
                                                   seed=0).S1_conf)
    assert sobol_indices(ishigami, [-math.pi] * 3, [math.pi] * 3, n_base=1000, seed=0).n_base == 1024


def test_linear_model_shares_variance_by_coefficient_and_width():
    a = np.array([2.0, 1.0, 0.0, 0.5])
    lo = np.array([0.0, -2.0, 0.0, 100.0])
    hi = np.array([1.0, 2.0, 10.0, 103.0])
    v = a ** 2 * (hi - lo) ** 2 / 12.0  # Var(a_i x_i), x_i ~ U(lo_i, hi_i)
    share = v / v.sum()  # additive: S1 = ST = share
    res = sobol_indices(lambda X: X @ a + 3.0, lo, hi, ["a", "b", "c", "d"], n_base=4096, seed=1)
    # Tolerance 0.01: for an additive model both estimators are nearly exact (errors ~1e-3 at N = 4096)
    assert np.allclose(res.S1, share, atol=0.01), res.table()
    assert np.allclose(res.ST, share, atol=0.01), res.table()
    assert res.ST[2] < 1e-6 and abs(res.S1[2]) < 0.01  # an input the model ignores
    assert res.order()[0] == 1 and res.as_dict()["ranking_by_ST"][0] == "b"
    assert res.output_var == pytest.approx(v.sum(), rel=0.02)


def _product_indices():
    """Analytic S1 / ST of the cheap simulator's rate over the box: it is a product of one factor per input,
    g_rho = rho, exp(-0.8 mu0), exp(-5 mur), 1 + 0.05 (cr - 0.5), so with E1 = E[g], E2 = E[g^2]:
    V = prod E2 - prod E1^2, V_i = Var(g_i) prod_{j!=i} E1_j^2, V_Ti = V - E1_i^2 (prod_{j!=i} E2_j - prod E1_j^2)."""
    lo, hi = LOWS, HIGHS

    def exp_moments(c, l, h):
        m = lambda k: (math.exp(-k * c * l) - math.exp(-k * c * h)) / (k * c * (h - l))
        return m(1), m(2)

    E = [exp_moments(0.8, lo[0], hi[0]), exp_moments(5.0, lo[1], hi[1]),
         ((lo[2] + hi[2]) / 2, (hi[2] ** 3 - lo[2] ** 3) / (3 * (hi[2] - lo[2]))),
         (1 + 0.05 * ((lo[3] + hi[3]) / 2 - 0.5), (1 + 0.05 * ((lo[3] + hi[3]) / 2 - 0.5)) ** 2
          + 0.05 ** 2 * (hi[3] - lo[3]) ** 2 / 12)]
    E1, E2 = np.array([e[0] for e in E]), np.array([e[1] for e in E])
    V = E2.prod() - (E1 ** 2).prod()
    S1, ST = np.empty(4), np.empty(4)
    for i in range(4):
        o = [j for j in range(4) if j != i]
        S1[i] = (E2[i] - E1[i] ** 2) * (E1[o] ** 2).prod() / V
        ST[i] = 1.0 - E1[i] ** 2 * (E2[o].prod() - (E1[o] ** 2).prod()) / V
    return S1, ST


def test_surrogate_wrapper_on_the_exact_rate_model(toy_experiment):
    S1, ST = _product_indices()
    res = surrogate_sobol(ExactRateModel(toy_experiment.names), toy_experiment, n_base=4096, seed=0)
    assert res.names == NAMES and np.allclose(res.lows, LOWS) and np.allclose(res.highs, HIGHS)
    # Tolerance 0.02: the product is nearly additive in log, estimator errors are ~5e-3 at N = 4096
    assert np.allclose(res.S1, S1, atol=0.02), (res.table(), S1)
    assert np.allclose(res.ST, ST, atol=0.02), (res.table(), ST)
    assert res.order()[0] == NAMES.index("rho") and ST[3] < 0.01 and res.ST[3] < 0.01
    assert "uniform" in res.note and "surrogate mean rate (kg/s)" == res.output


def test_sobol_rejects_bad_input():
    with pytest.raises(BayescalError, match="exceed"):
        sobol_indices(ishigami, [0, 0, 0], [1, 0, 1])
    with pytest.raises(BayescalError, match="constant"):
        sobol_indices(lambda X: np.ones(len(X)), [0, 0], [1, 1], n_base=128)
    with pytest.raises(BayescalError, match="non-finite"), np.errstate(invalid="ignore"):  # the NaNs are the input
        sobol_indices(lambda X: np.log(X[:, 0] - 0.5), [0, 0], [1, 1], n_base=128)


# ---- ridge -----------------------------------------------------------------------------------------
def test_principal_axes_find_the_long_axis_of_a_known_gaussian():
    rng = np.random.default_rng(11)
    v_long = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    v_short = np.array([1.0, -1.0, 0.0]) / math.sqrt(2)
    v_mid = np.array([0.0, 0.0, 1.0])
    sds = np.array([0.15, 0.06, 0.01])
    R = np.column_stack([v_long, v_mid, v_short])
    cov_u = R @ np.diag(sds ** 2) @ R.T
    U = 0.5 + rng.multivariate_normal(np.zeros(3), cov_u, size=20000)
    lo, hi = np.array([0.0, 0.0, 1000.0]), np.array([1.0, 0.1, 5000.0])
    X = lo + U * (hi - lo)  # physical draws: very different scales, same unit-box shape
    pa = principal_axes(X, lo, hi, ["a", "b", "c"])
    # n = 20000: relative sampling error of an sd ~ 1/sqrt(2n) = 0.5 %, so 3 % is six of them
    assert np.allclose(pa.sd_unit, sds, rtol=0.03), pa.sd_unit
    assert abs(pa.vectors[:, 0] @ v_long) > 0.999 and abs(pa.vectors[:, 2] @ v_short) > 0.999
    assert pa.vectors[np.argmax(np.abs(pa.vectors[:, 0])), 0] > 0  # sign convention
    assert np.allclose(pa.prior_sd_unit, UNIFORM_SD_UNIT) and pa.ratio[2] < 0.05
    assert pa.composition(2).endswith(" b") and "0.71 a" in pa.composition(2)
    cons = pa.parameter_constraints()
    cond_true = 1.0 / np.sqrt(np.diag(np.linalg.inv(cov_u)))
    for i, n in enumerate("abc"):
        assert cons[n]["conditional_sd_unit"] == pytest.approx(cond_true[i], rel=0.03)
        assert cons[n]["marginal_sd_unit"] == pytest.approx(math.sqrt(cov_u[i, i]), rel=0.03)
    c = correlations(X, ["a", "b", "c"])
    assert np.allclose(c["pearson"], np.corrcoef(X, rowvar=False), atol=1e-10)
    assert c["pairs_by_abs_pearson"][0]["x"] == "a" and c["pairs_by_abs_pearson"][0]["y"] == "b"
    expect_r = (0.15 ** 2 - 0.01 ** 2) / (0.15 ** 2 + 0.01 ** 2)
    assert c["pearson"][0][1] == pytest.approx(expect_r, abs=0.002)
    assert pa.groups() == [[0], [1], [2]]
    # a round posterior: the axes are one degenerate group; a prior sample gives ratios ~1
    iso = rng.uniform(lo, hi, size=(20000, 3))
    pa_iso = principal_axes(iso, lo, hi, ["a", "b", "c"], prior_draws=iso)
    assert pa_iso.groups() == [[0, 1, 2]] and np.allclose(pa_iso.ratio, 1.0, atol=1e-9)
    assert pa_iso.as_dict()["near_degenerate_axis_groups"] == [[0, 1, 2]]


def _sd_model(sd_kg_s):
    exact = ExactRateModel(NAMES)

    def fn(T):
        mu = exact.predict(T)
        return mu, np.full(mu.shape, sd_kg_s)

    return fn


def test_profile_curve_matches_the_analytic_solution():
    y, sig, s_mod, k = 0.47, 0.02, 0.01, 2.0
    fixed = np.array([0.4, 0.03, 3000.0, 0.6])
    pc = profile_curve(_sd_model(s_mod), LOWS, HIGHS, NAMES, "rho", "mu0", fixed, y, sig, n_x=81, n_y=201, k=k)
    rho = pc.x
    # rate = K exp(-0.8 (mu0 - 0.3)) with K the rate at mu0 = 0.3: mu0* = 0.3 + ln(K / y) / 0.8
    K = beverloo_ridge_rate(0.3, fixed[1], rho, fixed[3])
    tot = math.sqrt(sig ** 2 + s_mod ** 2)
    exact = 0.3 + np.log(K / y) / 0.8
    lo_ex = 0.3 + np.log(K / (y + k * tot)) / 0.8  # higher rate -> lower mu0
    hi_ex = 0.3 + np.log(K / (y - k * tot)) / 0.8
    inbox = (exact >= LOWS[0]) & (exact <= HIGHS[0])
    overlap = (hi_ex >= LOWS[0]) & (lo_ex <= HIGHS[0])
    status = np.array(pc.status)
    assert np.array_equal(status == "solution", inbox)
    assert np.array_equal(status == "none", ~overlap)
    assert np.array_equal(status == "band only", overlap & ~inbox)
    assert inbox.sum() > 5 and (~overlap).sum() > 5 and (overlap & ~inbox).sum() > 0  # all three regimes seen
    # Brent-refined roots and band edges: exact to ~1e-9, not to the 0.004 scan step
    assert np.allclose(pc.y[inbox], exact[inbox], atol=1e-8)
    assert np.all(np.isnan(pc.y[~inbox]))
    assert np.allclose(pc.y_lo[overlap], np.clip(lo_ex, LOWS[0], HIGHS[0])[overlap], atol=1e-8)
    assert np.allclose(pc.y_hi[overlap], np.clip(hi_ex, LOWS[0], HIGHS[0])[overlap], atol=1e-8)
    assert np.array_equal(pc.lo_at_edge[overlap], (lo_ex < LOWS[0])[overlap])
    assert np.array_equal(pc.hi_at_edge[overlap], (hi_ex > HIGHS[0])[overlap])
    assert pc.fixed == {"mur": 0.03, "cr": 0.6}
    d = pc.as_dict()
    json.dumps(d, allow_nan=False)  # NaN written as null
    assert d["y"][int(np.flatnonzero(~overlap)[0])] is None
    assert "no solution in the box" in pc.summary()


def test_profile_curve_is_honest_about_no_solution_and_finds_every_root():
    fixed = np.array([0.4, 0.03, 3000.0, 0.6])
    pc = profile_curve(_sd_model(0.0), LOWS, HIGHS, NAMES, "rho", "mu0", fixed, 5.0, 0.02, n_x=11)
    assert pc.status == ["none"] * 11 and np.all(np.isnan(pc.y)) and pc.x_range_in_band() is None
    assert pc.summary().startswith("mu0(rho): no solution in the box")

    def bowl(T):  # rate 1 + (y - 0.5)^2: two roots at y = 0.5 +- 0.2 for a measured 1.04
        return 1.0 + (T[:, 1] - 0.5) ** 2, np.zeros(len(T))

    pc = profile_curve(bowl, [0, 0], [1, 1], ["x", "y"], "x", "y", [0.5, 0.65], 1.04, 0.001, n_x=3, k=2.0)
    assert list(pc.n_roots) == [2, 2, 2] and np.allclose(pc.y, 0.7, atol=1e-9)  # nearest to y_ref = 0.65
    assert np.all(pc.band_gaps)  # the band is two intervals around the roots; [y_lo, y_hi] is their hull
    lo_ex = 0.5 - math.sqrt(0.04 + 0.002)
    assert np.allclose(pc.y_lo, lo_ex, atol=1e-9)
    with pytest.raises(BayescalError, match="unknown parameter"):
        profile_curve(bowl, [0, 0], [1, 1], ["x", "y"], "x", "z", [0.5, 0.5], 1.0, 0.01)


# ---- analyse_posterior end to end ------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_posterior(tmp_path_factory):
    """A posterior file + surrogate from 30 noisy runs of the cheap simulator (seconds, no DEM, no store)."""
    from bayescal_helpers import experiment_text

    from bayescal.experiment.config import load_experiment
    from bayescal.inference.likelihood import PosteriorModel
    from bayescal.inference.netcdf import to_inference_data, write_idata
    from bayescal.inference.sampling import sample_posterior
    from bayescal.emulator.surrogate import RateSurrogate

    d = tmp_path_factory.mktemp("analyse")
    cfg = d / "toy.toml"
    cfg.write_text(experiment_text())
    exp = load_experiment(cfg)
    rng = np.random.default_rng(5)
    X = exp.sample_prior(30, rng)
    y = np.array([rate_of(dict(zip(exp.names, x))) for x in X]) * (1.0 + 0.01 * rng.standard_normal(30))
    sur = RateSurrogate(exp.lows, exp.highs, exp.names, n_restarts_optimizer=1, random_state=0).fit(X, y)
    model = PosteriorModel(exp, sur)
    res = sample_posterior(model, walkers=16, block_steps=500, max_steps=1000, autocorr_multiple=20, seed=2)
    idata = to_inference_data(res, model, surrogate=sur, design={"X": X, "y": y}, prior_draws=500)
    post = d / "posterior.nc"
    write_idata(idata, post)
    sur.save(post.with_suffix(".surrogate.json"))
    return post


def test_analyse_end_to_end_through_the_cli(small_posterior, tmp_path, capsys):
    from bayescal.cli import main
    from bayescal.inference.netcdf import load_posterior
    from bayescal.diagnostics.sensitivity import parameter_effects
    from bayescal.diagnostics.verdict import Thresholds, classify

    out = tmp_path / "analysis"
    assert main(["analyse", str(small_posterior), "--out", str(out), "--n-base", "1024", "--seed", "2"]) == 0
    printed = capsys.readouterr().out
    text = (out / "analysis.json").read_text()
    A = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    for name in ("effect", "sobol", "ridge"):
        for ext in ("png", "pdf"):
            f = out / f"{name}.{ext}"
            assert f.exists() and f.stat().st_size > 5000, f
    assert str(out / "analysis.json") in printed and A["verdict"]["sentences"][0] in printed
    md = (out / "analysis.md").read_text()
    assert all(s in md for s in A["verdict"]["sentences"]) and "![effect](effect.png)" in md
    # Sobol' of the GP surrogate agree with the analytic indices of the simulator it was fitted to
    # (30 runs, 1 % noise: the GP is good to ~1 %; N = 1024 estimator error ~0.02; tolerance 0.06)
    S1, ST = _product_indices()
    idx = A["sobol"]["indices"]
    assert A["sobol"]["n_base"] == 1024 and A["sobol"]["seed"] == 2
    for i, n in enumerate(NAMES):
        assert idx[n]["S1"] == pytest.approx(S1[i], abs=0.06), (n, idx[n], S1[i])
        assert idx[n]["ST"] == pytest.approx(ST[i], abs=0.06), (n, idx[n], ST[i])
        assert idx[n]["S1_ci"][0] <= idx[n]["S1"] <= idx[n]["S1_ci"][1]
    assert A["sobol"]["ranking_by_ST"][0] == "rho"
    # the second Sobol' analysis is over the posterior's 95 % bounding box, inside the prior box
    post = A["sobol_posterior"]
    assert post["box"].startswith("posterior") and all(
        LOWS[i] <= post["box_low"][i] < post["box_high"][i] <= HIGHS[i] for i in range(4))
    rho_i = NAMES.index("rho")
    assert post["box_high"][rho_i] - post["box_low"][rho_i] < 0.75 * (HIGHS[rho_i] - LOWS[rho_i])
    assert post["indices"]["rho"]["ST"] < idx["rho"]["ST"]  # density's share shrinks with its range
    # measurement and correction from the posterior file's one source: the likelihood's
    assert A["measurement"]["sigma_kg_s"] == 0.02 and A["measurement"]["correction_factor"] == 1.0
    # the effects of the GP agree with those of the exact simulator at the same posterior draws
    draws = load_posterior(small_posterior).draws
    eff = A["effects"]
    exact = parameter_effects(_exact_rate, draws, LOWS, HIGHS, NAMES, 0.02, n_draws=eff["n_draws"],
                              n_grid=eff["n_grid"], seed=2).per_parameter()
    for n in NAMES:
        got = eff["parameters"][n]["effect_sigma"]
        assert got == pytest.approx(exact[n]["effect_sigma"], rel=0.15, abs=0.3), (n, got, exact[n])
    # the verdict follows from the numbers by the recorded thresholds
    V = A["verdict"]
    th = Thresholds.from_dict(V["thresholds"])
    assert th == Thresholds()
    for n, p in V["parameters"].items():
        assert p["class"] == classify(p["marginal_sd_ratio"], p["effect_sigma"], p["correlation"],
                                      p["conditional_sd_ratio"], th), (n, p)
        assert n in V["statement"]
    # on this toy both frictions make up for density (rate ~ rho exp(-0.8 mu0 - 5 mur)): no parameter is
    # determined on its own, the three trade off; cr moves the rate by ~0.8 sigma (0.47 * 0.05 * 0.7 / 0.02),
    # above the inert threshold, but on no ridge: weak
    assert V["determined"] == [] and sorted(V["confounded"]) == ["mu0", "mur", "rho"] and V["weak"] == ["cr"]
    assert exact["cr"]["effect_sigma"] == pytest.approx(0.47 * 0.05 * 0.7 / 0.02, rel=0.1)
    assert any(s.startswith(("rho is determined given mu0", "rho is not determined even at fixed mu0"))
               for s in V["sentences"])
    # one measured number fixes one direction: exactly one principal axis is determined, and it is mostly rho
    axes = A["principal_axes"]["axes_longest_first"]
    det = [a for a in axes if a["sd_ratio"] < th.determined_sd_ratio]
    assert len(det) == 1 and axes[-1] is det[0]
    assert abs(det[0]["vector"]["rho"]) == max(abs(v) for v in det[0]["vector"].values())
    assert np.allclose(np.array(A["correlations"]["pearson"]), np.array(A["correlations"]["pearson"]).T)
    # default profiles: x = the most influential parameter, y = each other one
    assert [(p["x_name"], p["y_name"]) for p in A["profiles"]] == [("rho", n) for n in A["sobol"]["ranking_by_ST"][1:]]
    mu0 = next(p for p in A["profiles"] if p["y_name"] == "mu0")
    assert "solution" in mu0["status"] and "none" in mu0["status"]
    # where the profile has a solution, the surrogate really gives the measured rate there
    from bayescal.emulator.surrogate import RateSurrogate

    sur = RateSurrogate.load(small_posterior.with_suffix(".surrogate.json"))
    med = A["posterior_median"]
    rows = [[yv if n == "mu0" else (xv if n == "rho" else med[n]) for n in NAMES]
            for xv, yv, s in zip(mu0["x"], mu0["y"], mu0["status"]) if s == "solution"]
    assert np.allclose(sur.predict(np.array(rows)), 0.47, atol=1e-6)


def test_analyse_errors_are_one_line(small_posterior, tmp_path, capsys):
    import shutil

    from bayescal.cli import main

    lone = tmp_path / "lone.nc"
    shutil.copy(small_posterior, lone)  # no surrogate beside it
    assert main(["analyse", str(lone), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("bayescal: error: surrogate file not found") and "beside the posterior" in err
    assert main(["analyse", str(tmp_path / "missing.nc"), "--out", str(tmp_path / "o")]) == 2
    assert "posterior file not found" in capsys.readouterr().err
