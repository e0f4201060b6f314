"""Validation picks, `bayescal validate` and sequential refinement (issue 4) on the cheap analytic simulator.

The analytic ridge (bayescal.testing.beverloo_ridge: rate ~ rho exp(-0.8 mu0) ...) has a known
non-uniqueness, so posterior members far apart must all reproduce the measurement when rerun. The surrogate
verdict (issue 11) must confirm a surrogate trained on that simulator and reject it when the simulator
rerun is 5 % off (bayescal_helpers.biased_beverloo).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bayescal.cli import main
from bayescal.campaign.selection import conditioned_sd, hpd_mask, spread_picks, variance_picks
from bayescal.diagnostics.validate import Z_LIMIT, surrogate_verdict

SIM = "bayescal.testing:beverloo_ridge"


def _campaign(tmp_path, exp, n):
    """An n-point cheap campaign and its posterior (a few seconds)."""
    from bayescal.inference.posterior import fit_campaign
    from bayescal.campaign.runner import run_campaign
    from bayescal.campaign.store import CampaignStore
    from bayescal.testing import beverloo_ridge

    store = CampaignStore.create(tmp_path / "toy_campaign.sqlite", exp, simulator=SIM)
    store.ensure_design(exp, n, 1, None)
    run_campaign(store, beverloo_ridge, workers=1, progress=False, log=lambda s: None)
    post = tmp_path / "post" / "posterior.nc"
    post.parent.mkdir()
    fit_campaign(store, exp, post, log=lambda s: None)
    return store, exp, post


@pytest.fixture
def fitted(tmp_path, toy_experiment):
    return _campaign(tmp_path, toy_experiment, 20)


@pytest.fixture
def well_fitted(tmp_path, toy_experiment):
    """40 runs: a surrogate the analytic simulator confirms (this design's 20-run GP is overconfident: its
    sd at new points is ~2.5 times too small, and the surrogate verdict rightly fails it)."""
    return _campaign(tmp_path, toy_experiment, 40)


def test_spread_picks_are_distinct_and_cover_the_ridge_ends():
    # draws along a noisy line in 4-D: the picks must include both ends and be far more spread out than
    # random subsets (greedy max-min is within 2x of the best spread, random picks cluster at the mode)
    rng = np.random.default_rng(0)
    t = rng.normal(0.0, 1.0, 4000)
    U = np.clip(0.5 + 0.15 * np.outer(t, [1.0, 0.6, 0.0, 0.0]) + rng.normal(0, 0.02, (4000, 4)), 0, 1)
    idx = spread_picks(U, 6)
    assert len(set(idx.tolist())) == 6
    P = U[idx]
    assert len(np.unique(P, axis=0)) == 6

    def min_dist(Q):
        d = np.linalg.norm(Q[:, None] - Q[None], axis=-1)
        return d[np.triu_indices(len(Q), 1)].min()

    random_spread = np.median([min_dist(U[rng.choice(4000, 6, replace=False)]) for _ in range(200)])
    assert min_dist(P) > 3.0 * random_spread
    score = (U - U.mean(0)) @ np.array([1.0, 0.6, 0, 0]) / np.hypot(1.0, 0.6)
    picked = score[idx]
    assert picked.min() <= np.quantile(score, 0.001) and picked.max() >= np.quantile(score, 0.999)
    with pytest.raises(ValueError, match="distinct"):
        spread_picks(np.zeros((5, 2)), 2)


def test_hpd_mask_keeps_the_mass():
    lp = np.random.default_rng(1).normal(size=10_000)
    assert hpd_mask(lp, 0.95).mean() == pytest.approx(0.95, abs=0.001)


def test_variance_picks_beat_random_picks(fitted):
    # conditioning on the chosen points must lower the GP sd where the posterior lives more than as many
    # random posterior draws do (the greedy rule targets the largest remaining uncertainty)
    from bayescal.inference.netcdf import load_posterior

    b = load_posterior(fitted[2])
    region = b.draws[hpd_mask(b.lp, 0.95)][::5]
    none = conditioned_sd(b.surrogate, region, region[:0])
    # with nothing added it is the surrogate's own sd (in its log space)
    _, s_log = b.surrogate.predict_transformed(region)
    assert np.allclose(none, s_log, rtol=1e-6, atol=1e-12)
    picks = variance_picks(b.surrogate, region, 6)
    assert len(set(picks.tolist())) == 6
    after = conditioned_sd(b.surrogate, region, region[picks])
    rng = np.random.default_rng(3)
    rand = [conditioned_sd(b.surrogate, region, region[rng.choice(len(region), 6, replace=False)]).max()
            for _ in range(10)]
    assert after.max() < none.max()
    assert after.max() < np.median(rand)


def test_validate_runs_spread_members_and_references_and_resumes(well_fitted, tmp_path, capsys):
    store, exp, post = well_fitted
    out = tmp_path / "val"
    assert main(["validate", str(post), "--k", "4", "--replicates", "2", "--out", str(out), "--no-progress",
                 "--workers", "1"]) == 0
    printed = capsys.readouterr().out
    res = json.loads((out / "validation.json").read_text())
    rows = res["rows"]
    assert [r["kind"] for r in rows] == ["posterior"] * 4 + ["outside"] * 3 + ["reference"]
    assert rows[-1]["label"] == "EDEM initial" and rows[-1]["params"]["rho"] == 3400.0
    # the reference gives no mur / cr: the DEM model's own values are used (dem.config defaults here)
    assert rows[-1]["params"]["mur"] == pytest.approx(0.01) and rows[-1]["params"]["cr"] == pytest.approx(0.5)
    P = np.array([[r["params"][n] for n in exp.names] for r in rows[:4]])
    assert len(np.unique(P, axis=0)) == 4
    assert np.ptp(P[:, exp.names.index("rho")]) > 300.0  # spread along the ridge, not copies of the mode
    assert all(r["n_runs"] == 2 for r in rows)
    # the analytic simulator is the truth behind the surrogate: members reproduce the measurement ...
    assert res["share_inside"] >= 0.75
    assert res["measurement_check"]["n_points"] == 4 and res["measurement_check"]["n_inside"] >= 3
    # ... and the simulator confirms the surrogate, at every rerun point (outside and reference included)
    sc = res["surrogate_check"]
    assert sc["n_points"] == 8 and sc["points_by_kind"] == {"posterior": 4, "outside": 3, "reference": 1}
    assert sc["confirmed"] is True and sc["verdict"] == "confirmed", sc
    assert sc["n_within"] >= 7 and abs(sc["mean_z"]) < 2 * sc["mean_z_se"]
    assert all(abs(r["z"]) < 4 for r in rows)
    assert res["surrogate_rmse_kg_s"] < 0.03
    # the outside points lie outside the posterior's 95 % region, where the rate is not the measured one,
    # on both sides of it; the posterior members inside
    thr = res["hpd_log_posterior_threshold"]
    outside = [r for r in rows if r["kind"] == "outside"]
    assert all(r["in_hpd"] is False and r["log_posterior"] < thr for r in outside)
    assert all(r["in_hpd"] is True and r["log_posterior"] >= thr for r in rows[:4])
    assert all(r["inside_band"] is False for r in outside)
    assert min(r["dem_rate_kg_s"] for r in outside) < 0.47 < max(r["dem_rate_kg_s"] for r in outside)
    assert res["measurement_check"]["outside_points_inside_band"] == []
    # EDEM initial (rho 3400) is ~0.76 kg/s in this model, far outside 0.47 +- 0.04
    assert rows[-1]["inside_band"] is False
    for name in ("validation.csv", "validation.md", "validation.png", "validation.pdf"):
        assert (out / name).stat().st_size > 200, name
    assert "posterior 1" in printed and "in band" in printed and "outside 3" in printed
    assert "(a) Emulator check: does the DEM confirm the surrogate? **confirmed**" in printed
    assert "correction f cancels" in printed and "chain-check" in printed
    assert "(b) Does each posterior point reproduce the measurement?" in printed
    # resume: nothing is rerun and the picks stay
    from bayescal.campaign.store import CampaignStore

    vs = CampaignStore.open(out / "validation.sqlite")
    done_before = [(r.run_id, r.finished_at) for r in vs.runs("done")]
    assert main(["validate", str(post), "--k", "4", "--replicates", "2", "--out", str(out), "--no-progress"]) == 0
    assert [(r.run_id, r.finished_at) for r in vs.runs("done")] == done_before
    # another request into the same folder is refused, in one line naming the fix
    assert main(["validate", str(post), "--k", "5", "--out", str(out), "--no-progress"]) == 2
    assert "another --out" in capsys.readouterr().err
    assert main(["validate", str(post), "--k", "4", "--replicates", "2", "--k-outside", "2", "--out", str(out),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "k_outside 3 there, 2 asked" in err and "another --out" in err and "\n" not in err


def test_surrogate_verdict_fails_on_a_biased_simulator(well_fitted, tmp_path):
    # the posterior the test above confirms, rerun with a simulator 5 % above the one its surrogate was
    # trained on: the DEM no longer confirms the surrogate (every z positive, most beyond 2)
    store, exp, post = well_fitted
    out = tmp_path / "biased"
    assert main(["validate", str(post), "--k", "4", "--replicates", "2", "--out", str(out), "--no-progress",
                 "--workers", "1", "--simulator", "bayescal_helpers:biased_beverloo"]) == 0
    res = json.loads((out / "validation.json").read_text())
    sc = res["surrogate_check"]
    assert sc["confirmed"] is False and sc["verdict"].startswith("not confirmed: "), sc
    assert sc["offset"] and sc["offset_by_mean"] and sc["offset_by_sign"] and sc["mean_z"] > 2
    assert sc["share_too_low"] and sc["n_dem_above"] == sc["n_points"] == 8
    assert 0.04 < sc["mean_difference_kg_s"] / np.mean([r["surrogate_mean_kg_s"] for r in res["rows"]]) < 0.06
    md = (out / "validation.md").read_text()
    assert "**not confirmed: only" in md and "systematic offset" in md
    # the band check alone would have passed it: verdict (b) is reported separately
    assert res["measurement_check"]["reproduced"] is True
    # the report shows both verdicts, (a) as a warning
    from bayescal.reporting.report.sections import _validation_verdicts

    a, b = _validation_verdicts(res, res["rows"], 0.47, 0.02)
    assert a.kind == "warn" and a.text.startswith("(a) Emulator check: does the simulator confirm the surrogate? "
                                            "**not confirmed")
    assert b.kind == "ok" and "**reproduced**: 4 of 4 posterior members" in b.text
    # a validation.json of the older format (z-scores only) is judged from its z-scores, said so
    old = {"rows": [{"kind": "posterior", "inside_band": True}] * 6,
           "surrogate_z": [0.67, -2.62, 0.78, 0.78, 0.64, 0.41, 0.78, 0.77, 0.47], "share_inside": 1.0}
    a, b = _validation_verdicts(old, old["rows"], 0.47, 0.02)
    assert "not confirmed" in a.text and "older `bayescal validate`" in a.text
    assert "100 % of the posterior draws run with the simulator land inside the measurement band (6 of 6)" in b.text


def test_measurement_band_uses_the_likelihoods_variance_with_its_discrepancy(well_fitted, tmp_path):
    # verdict (b)'s band is the likelihood's own total variance (simulator s.e. in place of the GP term):
    # a configured relative discrepancy of 30 % widens it enough that the outside points, which miss the
    # band without one, fall inside it; the surrogate check (a) does not depend on it
    import dataclasses

    from bayescal.campaign.store import CampaignStore
    from bayescal.diagnostics.validate import summarise
    from bayescal.experiment.config import Discrepancy
    from bayescal.inference.netcdf import load_posterior

    store, exp, post = well_fitted
    out = tmp_path / "val"
    assert main(["validate", str(post), "--k", "2", "--replicates", "1", "--out", str(out), "--no-progress",
                 "--workers", "1"]) == 0
    bundle = load_posterior(post)
    vs = CampaignStore.open(out / "validation.sqlite")
    plain = summarise(vs, bundle)
    bundle.experiment = dataclasses.replace(bundle.experiment, discrepancy=Discrepancy(relative_sigma=0.3))
    wide = summarise(vs, bundle)
    outside = [i for i, r in enumerate(plain["rows"]) if r["kind"] == "outside"]
    assert outside and not any(plain["rows"][i]["inside_band"] for i in outside)
    y = plain["measurement"]["rate_kg_s"]
    for i in outside:  # |f W - y| is a few sigma_meas, less than 2 x 30 % of f W ~ 0.1-0.3 kg/s
        r = wide["rows"][i]
        assert r["inside_band"] is (abs(r["dem_rate_kg_s"] - y) <= 2 * 0.3 * r["dem_rate_kg_s"]), r
    assert any(wide["rows"][i]["inside_band"] for i in outside)
    assert wide["surrogate_check"] == plain["surrogate_check"]


def test_surrogate_verdict_numbers():
    rng = np.random.default_rng(5)
    # a right surrogate (z ~ N(0, 1)) passes most of the time: stated false-alarm rate 8-13 %
    fails = np.mean([not surrogate_verdict(rng.standard_normal(12))["confirmed"] for _ in range(2000)])
    assert 0.04 < fails < 0.15
    # an offset of one sd at 12 points is caught nearly always, by the mean and by the sign test
    v = [surrogate_verdict(rng.standard_normal(12) + 1.0) for _ in range(500)]
    assert np.mean([not x["confirmed"] for x in v]) > 0.9
    # one outlier hides the offset from the mean but not from the sign test (the shipped 2026-12 case)
    z = [0.67, -2.62, 0.78, 0.78, 0.64, 0.41, 0.78, 0.77, 0.47]
    v = surrogate_verdict(z)
    assert not v["offset_by_mean"] and v["offset_by_sign"] and v["n_dem_above"] == 8
    assert v["sign_p_value"] == pytest.approx(20 / 512) and v["confirmed"] is False
    assert v["n_within"] == 8 and not v["share_too_low"]
    # too many beyond the limit: 3 of 9 beyond 2 with no offset
    v = surrogate_verdict([2.5, -2.5, 3.0, 0.1, -0.1, 0.2, -0.2, 0.3, -0.3])
    assert v["share_too_low"] and not v["offset"] and "only 6 of 9 points within |z| <= 2" in v["verdict"]
    assert v["share_p_value"] == pytest.approx(
        sum(math.comb(9, j) * v["expected_share_within"] ** j * (1 - v["expected_share_within"]) ** (9 - j)
            for j in range(7)))
    assert Z_LIMIT == 2.0 and surrogate_verdict([])["confirmed"] is None


def test_refinement_lowers_the_surrogate_sd_in_the_posterior_region(tmp_path, toy_experiment):
    # a coarse 10-point design leaves the GP unsure where the posterior lives; two rounds of 5 refinement
    # points must cut that uncertainty (measured p95: 0.0114, 0.0020, 0.0023 kg/s; asserted: by a third, since each refit
    # re-estimates the kernel and the cheap simulator's 1 % noise sets a floor)
    from bayescal.inference.refine import refine_campaign
    from bayescal.testing import beverloo_ridge

    store, exp, post = _campaign(tmp_path, toy_experiment, 10)
    n_points = store.unit_points().shape[0]
    table = refine_campaign(store, exp, post, 5, rounds=2, target_ratio=1e-6, out_dir=tmp_path / "ref",
                            simulator=beverloo_ridge, workers=1, progress=False, log=lambda s: None)
    assert [r["round"] for r in table] == [0, 1, 2]
    assert [r["runs"] for r in table] == [10, 15, 20]
    sig = [r["sigma_gp_p95_kg_s"] for r in table]
    print("sigma_GP p95 per round:", sig, "volume:", [r["posterior_volume"] for r in table])
    assert sig[2] < 0.67 * sig[0]
    assert store.unit_points().shape[0] == n_points + 10
    assert {v["origin"] for v in store.point_origins().values()} == {"refine round 1", "refine round 2"}
    assert (tmp_path / "ref" / "round-2" / "posterior.nc").exists()
    assert json.loads((tmp_path / "ref" / "refinement.json").read_text())["rounds"][2]["runs"] == 20
    # a goal already met stops before running anything
    table2 = refine_campaign(store, exp, tmp_path / "ref" / "round-2" / "posterior.nc", 5, rounds=2,
                             target_ratio=1e3, out_dir=tmp_path / "ref2", simulator=beverloo_ridge, workers=1,
                             progress=False, log=lambda s: None)
    assert len(table2) == 1 and store.counts()["done"] == 20


def test_refine_cli_needs_n_and_a_matching_campaign(fitted, tmp_path, write_experiment, capsys):
    store, exp, post = fitted
    cfg = tmp_path / "toy.toml"  # the fixture's experiment file: its [design] store is the fixture's campaign
    assert main(["design", str(cfg), "--refine", str(post), "--no-progress", "--simulator", SIM]) == 2
    assert "--n M" in capsys.readouterr().err
    other = write_experiment("other.toml", seed=99)  # another design seed: another campaign
    assert main(["design", str(other), "--out", str(store.path), "--refine", str(post), "--n", "2",
                 "--no-progress", "--simulator", SIM]) == 2
    assert "different experiment" in capsys.readouterr().err
