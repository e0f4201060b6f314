"""The fidelity study's paired runs (studies.fidelity.pairs, next_pair): the pairs' tables on made-up run
folders, the held-out refit, the end-to-end and wall-friction verdicts (each shown to say either way), and
where the next pair goes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _pairs_study(tmp_path, monkeypatch, e2e_offset: float, pw_offset: float, column_slope: float | None = None,
                 design_pw_offset: float | None = None, ratio_slope: float = 0.29, n_points: int = 8):
    """Made-up run folders for the paired-runs analysis: 8 pair points over (mu0, mu_r), design rate
    g = 0.30 + 0.12 (0.8 - mu0) + 0.3 mu_r, true fine/design ratio r = 1.22 - 0.29 mu0 (1.21 at the
    low-friction end, 0.99 at the high one, as the committed column runs), 0.3 % noise on every rate; an
    end-to-end set at (0.3, 0.01) whose two emptying runs are design x r x (1 + e2e_offset), and the same set
    with the proppant-steel friction 0.3 whose runs are another (1 + pw_offset) higher. With column_slope,
    60 000-grain column runs at every pair point too, with emptying / column = 0.92 + column_slope (mu0 -
    0.05) / 0.75. With design_pw_offset, design-model runs at the 0.3 reading too, (1 + design_pw_offset) g.
    ratio_slope replaces the ratio's 0.29 (0: one constant ratio); n_points, the number of pair points."""
    from studies.fidelity import study

    monkeypatch.setattr(study, "HERE", tmp_path)
    rng = np.random.default_rng(5)
    mu, mur = "particle_particle.static_friction", "particle_particle.rolling_friction"
    pw = "particle_wall.static_friction"
    fine_ov = {"particles.count": 60000, "discharge.mode": "empty"}
    doc = {"point_sets": {"pairs": {"box": {mu: [0.05, 0.8], mur: [0.0, 0.1]}}},
           "series": {"pairs_design": {"overrides": {"particles.count": 12000}},
                      "pairs_fine_emptying": {"overrides": fine_ov},
                      "pairs_fine_column": {"overrides": {"particles.count": 60000}},
                      "end_to_end_a": {"end_to_end": True, "overrides": fine_ov},
                      "end_to_end_a_pw03": {"end_to_end": True, "overrides": fine_ov},
                      "end_to_end_ridge": {"end_to_end": True, "overrides": fine_ov},
                      "design_pw03": {"overrides": {"particles.count": 12000}}}}

    def g(m, r):
        return 0.30 + 0.12 * (0.8 - m) + 0.3 * r

    def ratio(m):
        return 1.22 - ratio_slope * m

    runs = []

    def add(series, point, seed, values, rate):
        ov = {**values, **doc["series"][series].get("overrides", {}), "run.seed": seed}
        tag = f"-{point}" if point else ""
        run = study.Run(f"{series}{tag}-d3-s{seed}", series, "a", 0.003, seed, ov, point)
        run.folder.mkdir(parents=True)
        noisy = rate * (1 + 0.003 * rng.standard_normal())
        run.folder.joinpath("summary.json").write_text(json.dumps(
            {"status": "ok", "rate_kg_s": noisy, "rate_stderr_kg_s": 0.003 * rate}))
        runs.append(run)

    points = [(0.05 + 0.75 * (k + 0.5) / n_points, 0.1 * ((3 * k) % n_points + 0.5) / n_points)
              for k in range(n_points)]
    for k, (m, r) in enumerate(points):
        values = {mu: round(m, 4), mur: round(r, 4), pw: 0.25}
        add("pairs_design", f"p{k:02d}", 1, values, g(m, r))
        add("pairs_fine_emptying", f"p{k:02d}", 1, values, g(m, r) * ratio(m))
        if column_slope is not None:
            add("pairs_fine_column", f"p{k:02d}", 1, values,
                g(m, r) * ratio(m) / (0.92 + column_slope * (m - 0.05) / 0.75))
    # a second seed of the last pair point's emptying, as end_to_end_ridge_ends does for the ridge ends
    add("end_to_end_ridge", "p00", 2, values, g(m, r) * ratio(m))
    edem = {mu: 0.3, mur: 0.01, pw: 0.25}
    for seed in (1, 2):
        add("pairs_design", "", seed, edem, g(0.3, 0.01))  # the design model's runs at the end-to-end set
        add("end_to_end_a", "", seed, edem, g(0.3, 0.01) * ratio(0.3) * (1 + e2e_offset))
        add("end_to_end_a_pw03", "", seed, {**edem, pw: 0.3},
            g(0.3, 0.01) * ratio(0.3) * (1 + e2e_offset) * (1 + pw_offset))
        if design_pw_offset is not None:  # the design model at the 0.3 reading (study.toml's design_pw03)
            add("design_pw03", "", seed, {**edem, pw: 0.3}, g(0.3, 0.01) * (1 + design_pw_offset))
    return doc, runs


@pytest.mark.parametrize("offset, consistent", [(0.0, True), (0.08, False), (-0.08, False)])
def test_end_to_end_verdict_says_either_way(tmp_path, monkeypatch, offset, consistent):
    # the paper's procedure against design x ratio model (issue 10 item 2): runs that follow the simulator's
    # true ratio are consistent (|z| <= 2); 8 % above or below it are not (the ratio model's error at 8
    # pairs and the runs' 0.3 % scatter are ~1 %); the 0.3-friction twin has no design runs: not checked
    from studies.fidelity import analyse

    doc, runs = _pairs_study(tmp_path, monkeypatch, offset, 0.0)
    pairs = analyse.paired_runs(doc, runs)
    rows = pairs["fine"]["pairs_fine_emptying"]
    assert len(rows) == 8 and all(r["ratio"] == pytest.approx(1.22 - 0.29 * r["fields"][pairs["fields"][0]], rel=0.02)
                                  for r in rows)
    res = analyse.end_to_end(doc, runs, pairs)
    (edem,) = [g for g in res["groups"] if 0.3 in g["fields"].values() and g["particle_wall_friction"] == 0.25]
    assert edem["checked"] and edem["n_training_pairs"] == 8 and len(edem["design_runs"]) == 2
    assert edem["n_seeds"] == 2 and edem["consistent"] is consistent
    if not consistent:
        assert res["all_consistent"] is False
    assert edem["ratio_model"] == pytest.approx(1.22 - 0.29 * 0.3, rel=0.02)
    assert edem["ratio_measured"] == pytest.approx((1.22 - 0.29 * 0.3) * (1 + offset), rel=0.01)
    # the other pair points are not end-to-end sets (their held-out check is the ratio model's own
    # cross-validation); the last one, run again as an end-to-end series, is checked with its new seed only
    # (its pair's fine run trained the ratio model: left out of the mean, issue 27 item 1) against the model
    # refitted on the 7 other pairs; the 0.3-friction twin has no design runs and is not checked
    assert len(res["groups"]) == 3
    (ridge,) = [g for g in res["groups"] if any(n.startswith("end_to_end_ridge") for n in g["runs"])]
    assert ridge["n_seeds"] == 1 and ridge["n_training_pairs"] == 7 and ridge["ratio_held_out"]
    assert ridge["runs"] == ["end_to_end_ridge-p00-d3-s2"]
    assert ridge["training_runs_left_out"] == ["pairs_fine_emptying-p07-d3-s1"]
    assert [g["checked"] for g in res["groups"] if g["particle_wall_friction"] == 0.3] == [False]


@pytest.mark.parametrize("density_effect, same", [(0.0, True), (0.05, False)])
def test_a_pair_repeating_frictions_at_another_density_is_compared_and_held_out_with_its_twin(
        tmp_path, monkeypatch, density_effect, same):
    # issue 27 item 2: p08 repeats p00's frictions at rho 3000. Its ratio is compared with p00's (a ratio that
    # depends on the frictions only: the same within the runs' 0.3 % noise, so chi-square p >= 0.05; 5 %
    # higher at rho 3000 is ~12 combined standard errors: refused), and the held-out refit leaves the two out
    # together (group p00), so the twin cannot predict it: with the effect its z is as large as p00's
    from studies.fidelity import analyse, study

    doc, runs = _pairs_study(tmp_path, monkeypatch, 0.0, 0.0)
    twin = {r.name: r for r in runs}
    mu, mur = "particle_particle.static_friction", "particle_particle.rolling_friction"
    base_design, base_fine = twin["pairs_design-p00-d3-s1"], twin["pairs_fine_emptying-p00-d3-s1"]
    for base, factor in ((base_design, 1.5), (base_fine, 1.5 * (1 + density_effect))):
        summary = json.loads((base.folder / "summary.json").read_text())
        ov = {**base.overrides, "particles.density_kg_m3": 3000.0}
        run = study.Run(base.name.replace("p00", "p08"), base.series, "a", 0.003, 1, ov, "p08")
        run.folder.mkdir(parents=True)
        run.folder.joinpath("summary.json").write_text(json.dumps(
            {"status": "ok", "rate_kg_s": summary["rate_kg_s"] * factor,
             "rate_stderr_kg_s": summary["rate_stderr_kg_s"] * factor}))
        runs.append(run)
    pairs = analyse.paired_runs(doc, runs)
    rows = {r["point"]: r for r in pairs["fine"]["pairs_fine_emptying"]}
    assert rows["p08"]["group"] == "p00" and rows["p08"]["changes"] == {"particles.density_kg_m3": 3000.0}
    assert rows["p00"]["changes"] == {} and rows["p01"]["group"] == "p01"
    (group,) = pairs["frictions_only"]
    assert group["group"] == "p00" and group["same"]["verdict"] is same
    (changed,) = group["changed"]
    assert changed["minus_base"] == pytest.approx(rows["p00"]["ratio"] * density_effect, abs=0.01)
    assert (abs(changed["z"]) < 3.0) is same
    held = {r["point"]: r for r in analyse.held_out_pairs(doc, pairs)["rows"]}
    assert held["p08"]["predicted"] == pytest.approx(held["p00"]["predicted"], rel=1e-9)
    assert {(r["fields"][mu], r["fields"][mur]) for r in (held["p00"], held["p08"])} == {
        (rows["p00"]["fields"][mu], rows["p00"]["fields"][mur])}


def test_a_ratio_model_over_the_density_holds_a_density_twin_out_on_its_own(tmp_path, monkeypatch):
    # issue 27 (p10): once the ratio was found to move with the density, the model is over it too
    # (ratio_box). The twin at rho 3000 is then a point of its own: its own group (held out alone, so the
    # pair at rho 2000 trains the refit that predicts it), still compared with its twin by frictions_only
    from studies.fidelity import analyse, study

    doc, runs = _pairs_study(tmp_path, monkeypatch, 0.0, 0.0)
    mu, mur, rho = "particle_particle.static_friction", "particle_particle.rolling_friction", "particles.density_kg_m3"
    doc["point_sets"]["pairs"]["ratio_box"] = {mu: [0.05, 0.8], mur: [0.0, 0.1], rho: [1500.0, 5500.0]}
    with pytest.raises(SystemExit, match=r"run pairs_fine_emptying-p00-d3-s1 does not set particles.density_kg_m3, "
                                         r"a field of the ratio model"):
        analyse.paired_runs(doc, runs)
    for r in runs:
        r.overrides.setdefault(rho, 2000.0)
    twin = {r.name: r for r in runs}
    for name in ("pairs_design-p00-d3-s1", "pairs_fine_emptying-p00-d3-s1"):
        base = twin[name]
        summary = json.loads((base.folder / "summary.json").read_text())
        run = study.Run(name.replace("p00", "p08"), base.series, "a", 0.003, 1, {**base.overrides, rho: 3000.0}, "p08")
        run.folder.mkdir(parents=True)
        run.folder.joinpath("summary.json").write_text(json.dumps({**summary, "rate_kg_s": summary["rate_kg_s"] * 1.5}))
        runs.append(run)
    pairs = analyse.paired_runs(doc, runs)
    assert pairs["fields"] == [mu, mur, rho]
    rows = {r["point"]: r for r in pairs["fine"]["pairs_fine_emptying"]}
    assert (rows["p08"]["group"], rows["p08"]["twin_of"]) == ("p08", "p00") and rows["p08"]["fields"][rho] == 3000.0
    (group,) = pairs["frictions_only"]
    assert group["group"] == "p00" and [c["point"] for c in group["changed"]] == ["p08"] and group["same"]["verdict"]
    held = {r["point"]: r for r in analyse.held_out_pairs(doc, pairs)["rows"]}
    assert held["p08"]["predicted"] != pytest.approx(held["p00"]["predicted"], rel=1e-6)
    del doc["point_sets"]["pairs"]["ratio_box"][mur]
    with pytest.raises(SystemExit, match="ratio_box lacks particle_particle.rolling_friction, a field of its box"):
        analyse.paired_runs(doc, runs)


def test_runs_table_keeps_a_point_set_series_points_apart():
    # two points of one series, the first with two seeds: two rows, each the mean over its own seeds only
    # (one row over both points would average different parameters: 0.35 here, no rate of either)
    from studies.fidelity import analyse, study

    def done(point, seed, rate):
        run = study.Run(f"s-{point}-d3-s{seed}", "s", "a", 0.003, seed, {}, point)
        return run, {"rate_kg_s": rate, "n_particles": 60000, "wall_s": 1.0, "particle_steps_per_s": 1e6,
                     "dem_version": "0.1.0+gabc"}

    rows = analyse.series_rows([done("p00", 1, 0.40), done("p01", 1, 0.30), done("p00", 2, 0.42)])
    assert [(r["point"], r["n_seeds"]) for r in rows] == [("p00", 2), ("p01", 1)]
    assert rows[0]["rate_mean_kg_s"] == pytest.approx(0.41) and rows[0]["rate_se_kg_s"] == pytest.approx(0.01)
    assert rows[1]["rate_mean_kg_s"] == pytest.approx(0.30) and rows[1]["rate_se_kg_s"] is None
    (plain,) = analyse.series_rows([done("", 1, 0.40)])
    assert plain["point"] is None


def test_pooled_relative_sd_is_the_one_way_within_group_sd():
    # by hand: [1.00, 1.02] and [2.00, 1.96] deviate by 0.99 % and 1.01 % of their means, 2 dof
    from studies.fidelity.analyse import pooled_relative_sd

    sd, dof = pooled_relative_sd([[1.0, 1.02], [2.0, 1.96], [3.0]])
    assert dof == 2 and sd == pytest.approx(math.sqrt(((0.01 / 1.01) ** 2 + (0.02 / 1.98) ** 2)), rel=1e-12)
    assert pooled_relative_sd([[1.0], [2.0]]) == (pytest.approx(math.nan, nan_ok=True), 0)
    # 1 % relative noise on 400 pairs at rates spread by 10x: 0.9-1.1 % (both sides: the estimate's sd at 400
    # dof is 3.5 %, so this fails if the scale or the dof were wrong, e.g. n instead of n - 1)
    rng = np.random.default_rng(1)
    means = rng.uniform(0.1, 1.0, 400)
    sd, dof = pooled_relative_sd([m * (1 + 0.01 * rng.standard_normal(2)) for m in means])
    assert dof == 400 and 0.009 < sd < 0.011


def test_end_to_end_standard_errors_pool_the_seed_scatter(tmp_path, monkeypatch):
    # 3 end-to-end sets of 2 seeds (0.3 % noise): each set's s.e. is the pooled relative sd x rate / sqrt 2
    # (3 dof), not its own 1-dof scatter, unless the runs' fit errors (here cut to 0.03 %) are larger
    from studies.fidelity import analyse

    doc, runs = _pairs_study(tmp_path, monkeypatch, 0.0, 0.0)
    for r in runs:
        f = r.folder / "summary.json"
        f.write_text(json.dumps({**json.loads(f.read_text()),
                                 "rate_stderr_kg_s": json.loads(f.read_text())["rate_stderr_kg_s"] / 10}))
    res = analyse.end_to_end(doc, runs, analyse.paired_runs(doc, runs))
    sc = res["seed_scatter"]
    assert sc["dof"] == 3 and 0.0 < sc["relative_sd"] < 0.01
    by_name = {r.name: r for r in runs}
    for g in res["groups"]:
        fit = [json.loads((by_name[n].folder / "summary.json").read_text())["rate_stderr_kg_s"] for n in g["runs"]]
        floor = math.sqrt(sum(e ** 2 for e in fit)) / 2
        # the ridge end's pair run trained the ratio model: its scatter counts (3 dof) but not its rate
        n = 1 if g["training_runs_left_out"] else 2
        floor = math.sqrt(sum(e ** 2 for e in fit)) / n
        assert g["n_seeds"] == n and floor < g["rate_se_kg_s"] == pytest.approx(
            sc["relative_sd"] * g["rate_kg_s"] / math.sqrt(n), rel=1e-12)


def test_end_to_end_at_a_pair_point_uses_its_held_out_prediction(tmp_path, monkeypatch):
    # 4 pairs over 2 parameters, as committed: the ridge end is checked against the ratio model refitted on
    # the 3 others (min_refit_pairs, one below the likelihood model's 4), the held-out table's refit (its
    # mean there carries the pair's own noise in the log-normal mean: equal to 0.1 %, not exactly)
    from studies.fidelity import analyse

    doc, runs = _pairs_study(tmp_path, monkeypatch, 0.0, 0.0, n_points=4)
    pairs = analyse.paired_runs(doc, runs)
    res = analyse.end_to_end(doc, runs, pairs)
    (ridge,) = [g for g in res["groups"] if any(n.startswith("end_to_end_ridge") for n in g["runs"])]
    held = analyse.held_out_pairs(doc, pairs)["rows"]
    (row,) = [r for r in held if r["fields"] == ridge["fields"]]
    assert ridge["checked"] and ridge["ratio_held_out"] and ridge["n_training_pairs"] == 3
    assert ridge["ratio_model"] == pytest.approx(row["predicted"], rel=1e-3)
    (edem,) = [g for g in res["groups"] if 0.3 in g["fields"].values() and g["particle_wall_friction"] == 0.25]
    assert edem["checked"] and not edem["ratio_held_out"] and edem["n_training_pairs"] == 4


@pytest.mark.parametrize("pw_offset, matters", [(0.0, False), (0.05, True), (-0.05, True)])
def test_wall_friction_reading_verdict_says_either_way(tmp_path, monkeypatch, pw_offset, matters):
    from studies.fidelity import analyse

    doc, runs = _pairs_study(tmp_path, monkeypatch, 0.0, pw_offset)
    res = analyse.end_to_end(doc, runs, analyse.paired_runs(doc, runs))
    (w,) = res["wall_friction"]
    assert (w["low_friction"], w["high_friction"]) == (0.25, 0.3)
    assert w["matters"] is matters and w["relative_change"] == pytest.approx(pw_offset, abs=0.015)


@pytest.mark.parametrize("offset, matters", [(0.0, False), (0.05, True), (-0.05, True), (None, None)])
def test_wall_friction_reading_on_the_design_model_says_either_way(tmp_path, monkeypatch, offset, matters):
    # the design model's 2 seeds at 0.25 and at 0.3 (0.3 % noise): the same rate does not matter, 5 % either
    # way does; without design runs at 0.3 there is nothing to say (no entry)
    from studies.fidelity import analyse

    doc, runs = _pairs_study(tmp_path, monkeypatch, 0.0, 0.0, design_pw_offset=offset)
    res = analyse.end_to_end(doc, runs, analyse.paired_runs(doc, runs))["wall_friction_design"]
    if offset is None:
        assert res == []
        return
    (w,) = res
    assert (w["low_friction"], w["high_friction"]) == (0.25, 0.3) and len(w["low_runs"]) == len(w["high_runs"]) == 2
    assert all(n.startswith("design_pw03") for n in w["high_runs"]) and w["fields"] == {
        "particle_particle.static_friction": 0.3, "particle_particle.rolling_friction": 0.01}
    assert w["matters"] is matters and w["relative_change"] == pytest.approx(offset, abs=0.015)


@pytest.mark.parametrize("ratio_slope, constant", [(0.0, True), (0.29, False), (0.05, False)])
def test_constant_factor_verdict_says_either_way(tmp_path, monkeypatch, ratio_slope, constant):
    # fine / design the same at all 8 points (0.42 % noise per ratio) is one constant factor; the default
    # 22 % drift across mu0's box is not, nor a 3 % one (about 8 standard errors end to end)
    from studies.fidelity import analyse

    doc, runs = _pairs_study(tmp_path, monkeypatch, 0.0, 0.0, ratio_slope=ratio_slope)
    c = analyse.paired_runs(doc, runs)["constant_factor_would_do"]
    assert len(c["points"]) == 8 and c["dof"] == 7 and c["verdict"] is constant
    assert c["p_threshold"] == analyse.SAME_RATIO_P


@pytest.mark.parametrize("slope, stands_in", [(0.0, True), (0.05, False), (-0.05, False)])
def test_column_stand_in_verdict_says_either_way(tmp_path, monkeypatch, slope, stands_in):
    # emptying / column the same at all 8 points (0.3 % noise per rate: 0.42 % per ratio) is "the same";
    # a 5 % drift across mu0's box either way is not (about 12 standard errors end to end)
    from studies.fidelity import analyse

    doc, runs = _pairs_study(tmp_path, monkeypatch, 0.0, 0.0, column_slope=slope)
    c = analyse.paired_runs(doc, runs)["column_stands_in"]
    assert len(c["points"]) == 8 and c["dof"] == 7 and c["verdict"] is stands_in
    assert c["weighted_mean"] == pytest.approx(0.92 + slope / 2, abs=0.01)


@pytest.mark.parametrize("outlier", [0.0, 0.15])
def test_held_out_pairs_say_either_way(tmp_path, monkeypatch, outlier):
    # issue 10 item 4: each pair against the ratio model of the others. Pairs that follow the simulator's
    # smooth ratio (0.3 % noise) all fall inside the 95 % band; one pair made 15 % off that ratio falls out
    from studies.fidelity import analyse, report

    doc, runs = _pairs_study(tmp_path, monkeypatch, 0.0, 0.0)
    pairs = analyse.paired_runs(doc, runs)
    rows = pairs["fine"]["pairs_fine_emptying"]
    rows[3] = {**rows[3], "fine_rate_kg_s": rows[3]["fine_rate_kg_s"] * (1 + outlier),
               "ratio": rows[3]["ratio"] * (1 + outlier)}
    held = analyse.held_out_pairs(doc, pairs)
    assert held["n"] == 8 and [r["point"] for r in held["rows"]] == [r["point"] for r in rows]
    inside = [r["inside"] for r in held["rows"]]
    assert inside == [True] * 8 if not outlier else (inside[3] is False and held["rows"][3]["z"] > 2)
    assert held["method"] == "held-out refit" and held["holds"] is (not outlier)
    text = "\n".join(report._pairs_markdown({**pairs, "held_out": held}, {}, []))
    assert f"{sum(inside)} of 8 inside the 95 % band; the check **{'FAILS' if outlier else 'holds'}**" in text


def test_next_pair_goes_where_the_posterior_needs_the_ratio():
    """The next pair's criterion (studies.fidelity.next_pair): with pairs at the box's two ends in mu0 and a
    posterior in the middle, a pair in the middle removes most of the ratio's posterior-mean variance; one on
    top of an existing pair removes almost none (its variance there is already small), and one at the far end
    of the box from the posterior less than the middle one. The latent covariance it rests on has the GP's
    predictive variance on its diagonal."""
    from bayescal.emulator.correction import RatioCorrection
    from studies.fidelity.next_pair import rank_candidates

    names = ["mu0", "mur", "rho", "cr"]
    lows, highs = [0.05, 0.0, 1500.0, 0.2], [0.8, 0.1, 5500.0, 0.9]
    rng = np.random.default_rng(0)
    X = np.array([[0.05, 0.02, 2000, 0.5], [0.06, 0.08, 2000, 0.5], [0.78, 0.03, 2000, 0.5], [0.8, 0.07, 2000, 0.5],
                  [0.1, 0.05, 2000, 0.5]])
    ratio_true = 1.1 - 0.12 * X[:, 0]
    design = np.full(len(X), 0.3)
    ratio = RatioCorrection(lows, highs, names, over=["mu0", "mur"]).fit(
        X, design, design * ratio_true, design_stderr_kg_s=np.full(len(X), 3e-4), fine_stderr_kg_s=np.full(len(X), 3e-4))
    draws = np.column_stack([rng.normal(0.45, 0.04, 500), rng.uniform(0.0, 0.1, 500), np.full(500, 2400.0),
                             np.full(500, 0.5)])
    res = rank_candidates(ratio, draws, {"middle": np.array([0.45, 0.05, 2000, 0.5]),
                                         "on_a_pair": np.array([0.05, 0.02, 2000, 0.5]),
                                         "far_end": np.array([0.7, 0.05, 2000, 0.5])})
    order = [c["point"] for c in res["candidates"]]
    assert order[0] == "middle" and order[-1] == "on_a_pair", res
    by = {c["point"]: c["reduction"] for c in res["candidates"]}
    assert 0.0 <= by["on_a_pair"] < 0.05 and by["middle"] > 2 * by["far_end"] and by["middle"] <= 1.0
    gp = ratio.gp
    c = np.array([[0.45, 0.05]])
    var = gp.latent_covariance(c, c)[0, 0]
    assert var == pytest.approx(gp.predict_transformed(c)[1][0] ** 2, rel=1e-9)


def test_a_ridge_candidate_takes_the_posteriors_density_at_its_friction():
    # with rho in the ratio model a pair point's twin goes where the posterior is: draws on a ridge
    # rho = 1500 + 1000 mu0 (+- 20 kg/m3) put the twin of mu0 0.5 at ~2000 and of 0.05 at ~1550, each the median
    # of the RIDGE_NEIGHBOURS draws nearest in mu0 (200 of 2000 span +- 0.04 in mu0, i.e. +- 40 kg/m3 of ridge)
    from studies.fidelity.next_pair import RIDGE_NEIGHBOURS, ridge_value

    rng = np.random.default_rng(3)
    mu0 = rng.uniform(0.05, 0.8, 2000)
    draws = np.column_stack([mu0, rng.uniform(0, 0.1, 2000), 1500 + 1000 * mu0 + 20 * rng.standard_normal(2000)])
    assert RIDGE_NEIGHBOURS < draws.shape[0]
    assert ridge_value(draws, np.array([0.5, 0.05, 9999.0]), 2) == pytest.approx(2000.0, abs=10.0)
    assert ridge_value(draws, np.array([0.05, 0.05, 9999.0]), 2) == pytest.approx(1550.0 + 20.0, abs=15.0)
