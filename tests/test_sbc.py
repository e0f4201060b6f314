"""Simulation-based calibration of design -> GP -> emcee -> posterior (studies/sbc), small and two-sided.

24 replications of the whole pipeline on the cheap simulator at the campaign's design size, in each layout
(`sbc.LAYOUTS`): the check must pass on the pipeline's own posteriors and must fail on the same posteriors
made 3x too narrow or 3x too wide about their medians (so it can fail either way); in the column layout the
data-informed quantities (`sbc.QUANTITIES`) are ranked and must fail too. A small power study (one study,
one defect) keeps the rule able to reject a realistic defect while it accepts the correct pipeline on the same
data. The committed results (`python -m studies.sbc run --layout column` / `summarise --layout column`,
`python -m studies.sbc power run` / `power summarise`) must be what their committed replications give.
The replications run one after the other in this process (one core).
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace

import numpy as np
import pytest

from studies.sbc import power, sbc, simulator

N_REPS = 24
# the fast power test: one study of this many replications, the defect of the power table it must reject
POWER_TEST_REPS = 40
POWER_TEST_DEFECT = "factor_biased"


# the shipped layout with a fine twin whose ratio does not move with rho (as every committed column study's)
FLAT_TWIN = "column, flat twin"


@pytest.fixture(scope="module", params=[*sbc.LAYOUTS, FLAT_TWIN])
def reps(request):
    # both layouts: the earlier one (GP over four parameters, one factor) and the shipped one (rho exact, the
    # ratio model of the paired runs, whose fine twin also makes the measurement), the latter also with the
    # twin's ratio flat in rho
    if request.param == FLAT_TWIN:
        settings = replace(sbc.SBCSettings.fast("column"), twin_density_exponent=0.0)
    else:
        settings = sbc.SBCSettings.fast(request.param)
    reps = [sbc.replicate(k, settings, keep_draws=True) for k in range(N_REPS)]
    return [{**r, "case": request.param} for r in reps]


def _scaled(reps, factor):
    return sbc.rescaled(reps, lambda r: {n: np.median(x) + factor * (x - np.median(x)) for n, x in r["draws"].items()})


def _failing(table):
    rows = {**table["parameters"], **table.get("quantities", {})}
    return {n: {**{p: c["side"] for p, c in row["coverage"].items() if not c["ok"]},
                **({} if row["rank_ok"] else {"rank_chi2_p": row["rank_chi2_p"]})}
            for n, row in rows.items() if not (row["rank_ok"] and all(c["ok"] for c in row["coverage"].values()))}


def _sides(table, group):
    return {c["side"] for row in table.get(group, {}).values() for c in row["coverage"].values()}


def test_the_pipeline_is_calibrated(reps):
    # except the shipped layout against a twin whose ratio moves with rho as the real pairs' does (p10): its
    # 7 pairs hold one density twin, so for a truth below rho 2000 the ratio model cannot know the rise the
    # twin has there and the predicted rate at the truth sits low (measured 2026-12-25 at these 24 replications:
    # its rank histogram 2, 3, 15, 4, chi-square p 0.0007 below the 0.002 the family level allows; the twin
    # flat in rho passes). Pairs at another density (studies/fidelity p12, p13) are for that; when the
    # pipeline passes here this expectation must be turned round (issue 27)
    table = sbc.verdict(reps)
    if reps[0]["case"] == "column":
        assert not table["ok"] and set(_failing(table)) == {"rate_at_truth"}, _failing(table)
        return
    assert table["ok"], _failing(table)
    if reps[0].get("at_truth"):  # the column layout ranks the data-informed quantities too
        assert set(table["quantities"]) == set(sbc.QUANTITIES)
        assert table["n_checks"] == (4 + len(sbc.QUANTITIES)) * (len(sbc.LEVELS) + 1)


def test_the_check_fails_on_a_posterior_too_narrow(reps):
    table = sbc.verdict(_scaled(reps, 1 / 3))
    assert not table["ok"]
    assert "too narrow" in _sides(table, "parameters") and "too wide" not in _sides(table, "parameters")
    if "quantities" in table:  # the predicted rate at the truth sees it on its own
        assert "too narrow" in {c["side"] for c in table["quantities"]["rate_at_truth"]["coverage"].values()}


def test_the_check_fails_on_a_posterior_too_wide(reps):
    table = sbc.verdict(_scaled(reps, 3.0))
    assert not table["ok"]
    assert "too wide" in _sides(table, "parameters") and "too narrow" not in _sides(table, "parameters")
    if "quantities" in table:
        assert "too wide" in {c["side"] for c in table["quantities"]["rate_at_truth"]["coverage"].values()}


def test_binomial_band_is_two_sided():
    lo, hi = sbc.binomial_bounds(200, 0.5, 0.99)
    assert 75 < lo < 100 < hi < 125  # 99 % of Binomial(200, 0.5): about 100 +- 18
    lo2, hi2 = sbc.binomial_bounds(200, 0.5, 1 - sbc.FAMILY_ALPHA / 24)  # Bonferroni: a wider band
    assert lo2 < lo and hi2 > hi and lo2 + hi2 == 200


def test_the_rule_on_synthetic_ranks_rejects_either_miscalibration_and_accepts_uniform():
    # the verdict alone, on ranks and coverage from a known posterior CDF at the truth: uniform u (calibrated)
    # passes, u from a posterior 1.6x too narrow or 1.6x too wide fails, on the right side
    from scipy.stats import norm

    rng = np.random.default_rng(27)
    n, L = 200, 99

    def reps_from(z_scale):
        u = norm.cdf(z_scale * rng.standard_normal(n))  # truth's z in the posterior, z_scale x its sd
        return [{"rank_draws": L, "ranks": {"q": int(rng.binomial(L, v))}, "covered": {"q": sbc.covered_from_u(v)}}
                for v in u]

    assert sbc.verdict(reps_from(1.0))["ok"]
    narrow, wide = sbc.verdict(reps_from(1.6)), sbc.verdict(reps_from(1 / 1.6))
    assert not narrow["ok"] and "too narrow" in _sides(narrow, "parameters")
    assert not wide["ok"] and "too wide" in _sides(wide, "parameters")


def test_the_column_layout_uses_the_fine_twin_and_the_shipped_design():
    # the column layout's design holds rho at the experiment's design value and spreads over the others;
    # its pairs are the twin's at the committed pair points, their ratio the made-up fine_over_design
    exp = sbc.experiment(sbc.SBCSettings.column())
    assert exp.exact_powers == {"rho": 1.0} and exp.design_dims == [0, 1, 3]
    pairs = simulator.twin_pairs(exp, np.random.default_rng(0))
    theta = np.array(pairs.theta)
    ratio = np.array(pairs.fine_rate_kg_s) / np.array(pairs.design_rate_kg_s)
    expected = simulator.fine_over_design(theta[:, 0], theta[:, 1])
    np.testing.assert_allclose(ratio, expected, rtol=5 * 0.01)  # within the design runs' 1 % scatter
    assert theta.tolist() == [list(x) for x in exp.correction.paired.theta] and pairs.file is None
    assert simulator.fine_over_design(0.05, 0.05) == pytest.approx(1.11)
    assert simulator.fine_over_design(0.8, 0.05) < 1.006 < simulator.fine_over_design(0.44, 0.05) < 1.02
    # a replication's experiment carries the twin's pairs, not the committed file's
    data = sbc.simulate(sbc.SBCSettings.column(), np.random.default_rng(1))
    assert data["exp"].correction.paired.file is None and data["exp"].correction.paired.theta == pairs.theta
    assert np.all(data["X"][:, exp.names.index("rho")] == data["X"][0, exp.names.index("rho")])


def test_the_column_simulator_is_not_the_surrogates_form():
    # W exactly proportional to rho (what the layout carries), but log W curved in mu0, the mur slope depending
    # on mu0 (an interaction) and a ratio that moves with mur: none of these is what the GP or the ratio cap assume
    w = simulator.design_rate_kg_s
    assert w(0.3, 0.1, 4000, 0.5) / w(0.3, 0.1, 2000, 0.5) == pytest.approx(2.0, rel=1e-12)
    logw = np.log(w(np.array([0.05, 0.3, 0.55]), 0.1, 2000, 0.5))
    assert (logw[0] - logw[1]) > 3 * (logw[1] - logw[2]) > 0  # saturating: most of the change at low mu0
    slope = lambda mu0: np.log(w(mu0, 0.2, 2000, 0.5) / w(mu0, 0.0, 2000, 0.5)) / 0.2
    assert slope(0.05) < 1.5 * slope(0.8) < 0
    assert simulator.fine_over_design(0.05, 0.25) - simulator.fine_over_design(0.05, 0.05) > 0.03
    # and (with the density exponent the shipped layout's settings carry) a ratio that moves with rho as the
    # real pair p10 did: 1.107 at rho 2000, 1.051 at 3000 for p08's frictions, within 0.005
    e = sbc.SBCSettings.column().twin_density_exponent
    assert e == simulator.R_RHO_EXPONENT < 0
    r2000, r3000 = simulator.fine_over_design(0.05, 0.05, [2000.0, 3000.0], density_exponent=e)
    assert r2000 == pytest.approx(1.11) and r3000 / r2000 == pytest.approx(1.051 / 1.107, rel=0.005)
    assert simulator.fine_over_design(0.05, 0.05, 3000.0) == pytest.approx(1.11)  # exponent 0: the studies before it


def test_the_power_study_rejects_a_defect_and_accepts_the_correct_pipeline():
    # one small study of the power table (studies/sbc/power.py): the correct pipeline and one defect (the
    # constant factor 5 % too large) on the same data; the rule on the data-informed quantities must accept the
    # first and reject the second. In the committed power study's replications, disjoint blocks of 40 reject
    # this defect in 40 of 40; the correct pipeline, itself off at low mu0 on this simulator (power.md), in 7 of
    # 40: this seeded study is one it accepts, so a change of seeds or draws may need another look at that half
    # at the committed power table's settings (the blocks quoted above are its; the experiment has moved on to a
    # ratio over the density too, which 4 pairs at one density cannot fit)
    recorded = json.loads((sbc.HERE / "power.json").read_text())["tables"][str(power.K_PAIRS)]["settings"]
    st = replace(sbc.recorded_settings(recorded), is_draws=5000, gp_restarts=1)
    X, sur0 = power.study_campaign(0, st)
    recs = [power.replicate(0, k, st, X, sur0, only=("correct", POWER_TEST_DEFECT)) for k in range(POWER_TEST_REPS)]
    assert set(recs[0]["u"]) == {"correct", POWER_TEST_DEFECT}
    names = list(sbc.experiment(st).names) + list(sbc.QUANTITIES)
    good = sbc.verdict(power.as_sbc(recs, "correct", names), list(sbc.QUANTITIES))
    bad = sbc.verdict(power.as_sbc(recs, POWER_TEST_DEFECT, names), list(sbc.QUANTITIES))
    assert good["ok"], _failing(good)
    assert not bad["ok"]
    # a factor 5 % too large predicts the truth's rate 5 % above the measured one the posterior's rates sit
    # near: the truth ranks high
    hist = np.array(bad["quantities"]["rate_at_truth"]["rank_histogram"])
    assert hist[len(hist) // 2:].sum() > 2 * hist[: len(hist) // 2].sum()


# ---- the committed results: they must be what their committed replications give --------------------------

def test_the_committed_column_sbc_is_its_replications():
    reps = sbc.load(sbc.results_path("column"))
    committed = json.loads((sbc.HERE / "sbc_column.json").read_text())
    assert reps and all("at_truth" in r and set(sbc.QUANTITIES) <= set(r["ranks"]) for r in reps), \
        "replications_column.jsonl predates the data-informed quantities: regenerate it"
    # of this layout: only the re-measured constant correction may have moved on since (the README says so)
    assert set(sbc.moved_settings(committed["settings"])) <= set(sbc.REMEASURED_SETTINGS)
    table = sbc.verdict(reps)
    assert committed["n_replications"] == len(reps) and committed["ok"] == table["ok"]
    for group in ("parameters", "quantities"):
        for name, row in table[group].items():
            assert committed[group][name]["rank_histogram"] == row["rank_histogram"]
            assert {p: c["covered"] for p, c in committed[group][name]["coverage"].items()} == \
                   {p: c["covered"] for p, c in row["coverage"].items()}
    assert committed["importance_sampler_vs_emcee"] == sbc.sampler_agreement(reps)


def test_the_committed_power_table_is_its_replications():
    # a table per pair count with replications (power.k_present), each what its own file gives, at the first K
    # fixed points; power.md is generated from them, not typed
    ks = power.k_present()
    committed = json.loads((sbc.HERE / "power.json").read_text())
    assert power.K_PAIRS in ks and committed["k_pairs"] == ks
    tables = [power.table(power.load(power.results_path(k)), k) for k in ks]
    for t in tables:
        c = committed["tables"][str(t["k_pairs"])]
        assert c["n_studies"] == t["n_studies"] and c["reps_per_study"] == t["reps_per_study"]
        assert c["pair_points"] == power.pair_points(t["k_pairs"]).tolist() and c["results"] == t["results"]
        for p, row in t["pipelines"].items():
            for rule in ("data_informed", "parameters_only"):
                assert c["pipelines"][p][rule]["rejected"] == row[rule]["rejected"], (t["k_pairs"], p, rule)
        assert c["defects_rejected"] == t["defects_rejected"] and c["correct_nominal"] == t["correct_nominal"]
    assert (sbc.HERE / "power.md").read_text() == power.write_md(tables)


def test_the_committed_replications_are_what_the_code_gives_now():
    # bit for bit: a replication of the power study (4 pairs; and of the 8-pair one once run) and of the pairs
    # sweep (4 and 8 pairs) recomputed from the code. The study's campaign and the pairs come from the fixed
    # points, not experiments/proppant_column_pairs.csv: with the fifth pair in that file the campaign's random
    # stream moved and neither committed study could be rerun or resumed as it was made
    from studies.sbc import pairs_sweep

    # with the settings the studies record (the experiment file's correction may have been re-measured since)
    tables = json.loads((sbc.HERE / "power.json").read_text())["tables"]
    st = sbc.recorded_settings(tables[str(power.K_PAIRS)]["settings"])
    assert all(sbc.recorded_settings(t["settings"]) == st for t in tables.values())
    X, sur0 = power.study_campaign(0, st)
    committed = {4: power.load(power.RESULTS)[1]}
    k8 = power.load(power.results_path(8))
    if k8:
        committed[8] = k8[1]
    for k, rec in committed.items():
        assert (rec["study"], rec["rep"]) == (0, 1)
        assert power.replicate(0, 1, st, X, sur0, pairs_theta=power.pair_points(k), seed_key=power.seed_key(k)) == rec
    sweep = {r["k_pairs"]: r for r in pairs_sweep.load_jsonl(pairs_sweep.RESULTS) if (r["study"], r["rep"]) == (0, 1)}
    for k in (4, 8):
        rec = power.replicate(0, 1, st, X, sur0, only=(pairs_sweep.PIPELINE,), pairs_theta=power.pair_points(k),
                              seed_key=(k,))
        assert {"k_pairs": k, **rec} == sweep[k]


def test_a_power_study_at_k_pairs_has_its_own_file_points_and_seeds(tmp_path, monkeypatch):
    # `power run --pairs K`: its replications in power_k{K}_replications.jsonl, the twin's pairs at the first K
    # fixed points, seeds of its own; resumed, it adds only the missing replications
    monkeypatch.setattr(power, "HERE", tmp_path)
    calls = []
    real = power.replicate

    def spy(study, rep, st, X, sur0, **kw):
        calls.append((study, rep, kw["pairs_theta"].copy(), kw["seed_key"]))
        return real(study, rep, st, X, sur0, **kw)

    monkeypatch.setattr(power, "replicate", spy)
    st = replace(power.settings(), is_draws=500, gp_restarts=0)
    power.run(1, 2, 6, st)
    first = (tmp_path / "power_k6_replications.jsonl").read_text().splitlines()
    power.run(1, 3, 6, st)
    lines = (tmp_path / "power_k6_replications.jsonl").read_text().splitlines()
    assert len(first) == 2 and lines[:2] == first and len(lines) == 3
    assert [(s, r) for s, r, _, _ in calls] == [(0, 0), (0, 1), (0, 2)]
    assert all(np.array_equal(p, power.fixed_points()[:6]) and key == (power.K_SEED_OFFSET + 6,)
               for _, _, p, key in calls)
    assert power.results_path(power.K_PAIRS) == power.RESULTS and power.seed_key(power.K_PAIRS) == ()


def test_a_pair_count_the_points_cannot_give_is_refused_before_any_compute(monkeypatch):
    from studies.sbc import cli

    n = len(power.fixed_points())
    monkeypatch.setattr(power, "run", lambda *a, **k: pytest.fail("computed"))
    monkeypatch.setattr(power, "study_campaign", lambda *a, **k: pytest.fail("computed"))
    for k in (power.MIN_PAIRS - 1, n + 1):
        with pytest.raises(SystemExit) as e:
            cli.main(["power", "run", "--pairs", str(k)])
        msg = str(e.value)
        assert f"--pairs {k}" in msg and str(n) in msg and "\n" not in msg
    with pytest.raises(SystemExit, match="is for `power run`"):
        cli.main(["power", "summarise", "--pairs", "8"])
    assert power.pair_points(n).shape == (n, 4)


def test_the_k_pair_seeds_meet_no_committed_stream():
    # numpy pads a seed key shorter than 4 words with zeros, so keys of different lengths can meet: the
    # K = 4 study's rep 0 is its campaign's stream, and the sweep's rep 0 at K is this study K's rep `study`.
    # A study at other K (power.seed_key) meets neither these nor the sweep's nor the campaigns'
    first = lambda key: np.random.default_rng(key).integers(2**63)
    S = power.POWER_SEED
    used = {first([S, s]) for s in range(power.STUDIES)}
    used |= {first([S, s, r]) for s in range(power.STUDIES) for r in range(power.REPS)}
    used |= {first([S, k, s, r]) for k in (4, 6, 8, 10) for s in range(10) for r in range(power.REPS)}
    assert first([S, 4, 3, 0]) == first([S, 4, 3])  # the padding this guards against
    for k in (5, 8, 10):
        new = {first([S, *power.seed_key(k), s, r]) for s in range(power.STUDIES) for r in range(power.REPS)}
        assert len(new) == power.STUDIES * power.REPS and not new & used


def test_the_pair_points_are_named_as_the_fidelity_study_names_them():
    # each pair of experiments/proppant_column_pairs.csv (its group is the fidelity study's point) is named
    # so by power.pair_labels; the fixed points hold no point twice
    exp = sbc.experiment(power.settings())
    pairs = exp.correction.paired
    assert power.pair_labels(np.array(pairs.theta)) == list(pairs.groups)
    labels = power.pair_labels(power.fixed_points())
    assert "?" not in labels and len(set(labels)) == len(labels)


def test_the_pairs_sweep_puts_the_twins_pairs_where_it_is_told():
    """The pairs sweep (studies/sbc/pairs_sweep.py): its pair points start with the committed four and go on
    in the next-pair ranking's order; a replication with K of them has K twin pairs there (ratio model fitted
    on exactly those), with data of its own (another seed than the power study's)."""
    from studies.sbc import pairs_sweep, power
    from studies.sbc.sbc import experiment, simulate

    st = power.settings()
    exp = experiment(st)
    pts = pairs_sweep.pair_points(exp)
    committed = np.array(exp.correction.paired.theta)
    ranked = json.loads(pairs_sweep.NEXT_PAIR.read_text())["candidates"]
    assert np.array_equal(pts[: len(committed)], committed) and len(pts) == len(committed) + len(ranked)
    assert pts[len(committed), 0] == pytest.approx(ranked[0]["fields"]["mu0"])
    data = simulate(st, np.random.default_rng(0), pairs_theta=pts[:6])
    assert np.array_equal(np.array(data["exp"].correction.paired.theta), pts[:6])
    assert data["exp"].correction.paired.n == 6


def test_the_pairs_sweep_keeps_the_points_its_replications_were_made_at(tmp_path, monkeypatch, capsys):
    """sweep_points fixes the points at the first replication; once the experiment's pairs or the ranking move,
    the sweep (run and summarise) keeps the fixed ones and says so, so committed replications are never read
    as made at other points."""
    from studies.sbc import pairs_sweep, power
    from studies.sbc.sbc import experiment

    monkeypatch.setattr(pairs_sweep, "POINTS", tmp_path / "points.json")
    exp = experiment(power.settings())
    first = pairs_sweep.sweep_points(exp)
    assert np.array_equal(first, pairs_sweep.pair_points(exp)) and (tmp_path / "points.json").exists()
    moved = first[::-1].copy()
    monkeypatch.setattr(pairs_sweep, "pair_points", lambda _exp: moved)
    assert np.array_equal(pairs_sweep.sweep_points(exp), first)
    assert "move both files aside" in capsys.readouterr().out


def test_a_factor_by_mu0_enters_the_sbcs_truth_and_its_defects_at_each_mu0():
    # the shipped column's constant part is a curve in mu0 ([correction.factor_by]): the SBC's settings carry
    # it, the truth's measurement takes the factor at its own mu0, the biased pipeline is 5 % above the correct
    # one everywhere and "ratio ignored" keeps the curve alone
    from bayescal.emulator.correction import correction_for

    st = sbc.SBCSettings.column()
    name, at, factor, sigma = st.factor_by
    assert name == "mu0" and st.factor is None and st.factor_sigma is None
    exp = sbc.experiment(st)
    truth = np.array([0.5 * (at[0] + at[1]), 0.05, 2000.0, 0.5])
    assert sbc.constant_factor(st, exp, truth) == pytest.approx(
        (0.5 * (factor[0] + factor[1]), 0.5 * (sigma[0] + sigma[1])), rel=1e-12)
    assert sbc.recorded_settings(json.loads(json.dumps(asdict(st)))) == st  # back from a study's JSON
    ratio = correction_for(exp)
    pipes = power.pipeline_corrections(ratio)
    theta = np.array([[0.05, 0.02, 1800.0, 0.5], [0.45, 0.05, 2400.0, 0.3], [0.8, 0.09, 2500.0, 0.7]])
    f, s = pipes["correct"].predict(theta)
    fb, sb = pipes["factor_biased"].predict(theta)
    np.testing.assert_allclose(fb, power.FACTOR_BIAS * f, rtol=1e-12)
    np.testing.assert_allclose(sb, s, rtol=1e-12)
    fi, si = pipes["ratio_ignored"].predict(theta)
    np.testing.assert_allclose(fi, np.interp(theta[:, 0], at, factor), rtol=1e-12)
    np.testing.assert_allclose(si, np.interp(theta[:, 0], at, sigma), rtol=1e-12)
