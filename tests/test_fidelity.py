"""The fidelity study's result as the calibration uses it (issue 5): the committed analysis follows from the
committed runs, the experiment config carries its correction, and the correction enters the likelihood."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
FIDELITY = REPO / "studies" / "fidelity"


def test_committed_results_follow_from_the_committed_runs(tmp_path, monkeypatch):
    from studies.fidelity import analyse, study

    committed = json.loads((FIDELITY / "results.json").read_text())
    monkeypatch.setattr(analyse, "HERE", tmp_path)
    doc, runs = study.load_study()
    assert analyse.analyse(doc, runs) == 0
    fresh = json.loads((tmp_path / "results.json").read_text())
    # pytest.approx takes flat mappings of numbers only (pytest >= 9 refuses lists inside): numbers are
    # compared approximately, the lists of factor names exactly.
    numbers = {k for k, v in committed["correction"].items() if isinstance(v, (int, float))}
    assert {k: fresh["correction"][k] for k in numbers} == pytest.approx({k: committed["correction"][k] for k in numbers})
    assert {k: v for k, v in fresh["correction"].items() if k not in numbers} == {
        k: v for k, v in committed["correction"].items() if k not in numbers}
    for name, fit in committed["beverloo"].items():
        assert fresh["beverloo"][name]["k"] == pytest.approx(fit["k"])
        assert fresh["beverloo"][name]["size_factor"] == pytest.approx(fit["size_factor"])


def test_experiment_config_carries_the_study_correction():
    # proppant_silo.toml states the correction rounded to 3 decimals (factor) and 3 (relative sigma)
    from bayescal.experiment.config import load_experiment

    c = json.loads((FIDELITY / "results.json").read_text())["correction"]
    exp = load_experiment(REPO / "experiments" / "proppant_silo.toml")
    assert exp.correction.factor == pytest.approx(c["factor"], abs=5e-4)
    assert exp.correction.sigma == pytest.approx(max(c["sigma"], 0.001), abs=5e-4)


def test_combined_factor_widens_by_the_largest_spread_between_sets():
    # a factor measured at three sets: half the largest difference (1.25 vs 1.20) joins sigma in quadrature;
    # a factor measured at one set adds nothing; sets that agree add nothing
    from studies.fidelity import analyse

    factors = {"size": {"value": 1.25, "sd": 0.005, "by_set": {"a": 1.25, "b": 1.24, "c": 1.20}},
               "stiffness": {"value": 1.0, "sd": 0.002, "by_set": {"a": 1.0}}}
    c = analyse._combined_factor(factors, ("size", "stiffness"))
    assert c["factor"] == pytest.approx(1.25)
    assert c["size_factor_spread_between_sets"] == pytest.approx(0.05)
    assert c["stiffness_factor_spread_between_sets"] is None
    assert c["sigma"] == pytest.approx(math.sqrt((0.005 / 1.25) ** 2 + (0.025 / 1.25) ** 2 + 0.002 ** 2))
    factors["size"]["by_set"] = {"a": 1.25, "b": 1.25, "c": 1.25}
    assert analyse._combined_factor(factors, ("size", "stiffness"))["sigma"] == pytest.approx(
        math.hypot(0.005 / 1.25, 0.002))


@pytest.mark.parametrize("name", ["proppant_column.toml", "proppant_column_measured_density.toml"])
def test_recompute_experiment_carries_the_constant_part_beside_the_pairs(name):
    # proppant_column.toml: size x stiffness only (the pairs carry head and emptying), per friction set along mu0
    # (correction_beside_pairs_by_mu0), rounded to 3 decimals; the one constant's value at the EDEM set is the
    # curve's there
    from bayescal.experiment.config import load_experiment

    results = json.loads((FIDELITY / "results.json").read_text())
    c, by = results["correction_beside_pairs"], results["correction_beside_pairs_by_mu0"]
    assert c["factors_used"] == ["size", "stiffness"]
    exp = load_experiment(REPO / "experiments" / name)
    curve = exp.correction.factor_by
    assert curve.parameter == by["parameter"] == "mu0" and curve.at == pytest.approx(by["at"], abs=1e-12)
    assert curve.factor == pytest.approx(by["factor"], abs=5e-4) and curve.sigma == pytest.approx(by["sigma"], abs=5e-4)
    assert by["factor"][by["sets"].index("edem_modified")] == pytest.approx(c["factor"], rel=1e-12)
    assert exp.exact_powers == {"rho": 1.0}


def test_the_factor_by_mu0_is_each_sets_size_factor_times_the_stiffness_factor():
    # analyse._factor_by_mu0 on made-up fits: per set the fit's size factor x the stiffness factor, its relative
    # sd the fit's, the EDEM set's form error and the stiffness factor's in quadrature, sorted by mu0
    from studies.fidelity import analyse

    doc = {"sets": {"a": {"particle_particle.static_friction": 0.3}, "b": {"particle_particle.static_friction": 0.05}}}
    factors = {"size": {"value": 1.25, "sd": 0.006, "sd_form": 0.0025}, "stiffness": {"value": 0.99, "sd": 0.0099}}
    fits = {"a": {"size_factor": 1.25, "size_factor_sd": 0.005}, "b": {"size_factor": 1.20, "size_factor_sd": 0.012}}
    res = analyse._factor_by_mu0(doc, factors, fits)
    assert res["at"] == [0.05, 0.3] and res["sets"] == ["b", "a"]
    assert res["factor"] == pytest.approx([1.20 * 0.99, 1.25 * 0.99], rel=1e-12)
    assert res["sigma"] == pytest.approx([math.sqrt(0.01 ** 2 + 0.002 ** 2 + 0.01 ** 2),
                                          math.sqrt(0.004 ** 2 + 0.002 ** 2 + 0.01 ** 2)], rel=1e-12)


def test_outlet20_experiment_is_the_column_at_20_mm_with_the_studys_20_mm_correction():
    # proppant_column_outlet20.toml: the column with only the outlet changed, its constant factor the study's
    # Beverloo-carried one at 20 mm (rounded to 3 decimals), the 35 mm pairs (assumed), a placeholder measurement
    from bayescal.experiment.config import load_experiment

    c = json.loads((FIDELITY / "results.json").read_text())["correction_beside_pairs_other_outlets"]["20 mm"]
    exp = load_experiment(REPO / "experiments" / "proppant_column_outlet20.toml")
    column = load_experiment(REPO / "experiments" / "proppant_column.toml")
    assert exp.correction.factor == pytest.approx(c["factor"], abs=5e-4)
    assert exp.correction.sigma == pytest.approx(c["sigma"], abs=5e-4)
    assert exp.correction.paired.sha256 == column.correction.paired.sha256
    assert exp.dem_model["geometry"]["outlet_diameter_m"] == 0.020
    assert {**exp.dem_model, "geometry": column.dem_model["geometry"]} == column.dem_model
    assert exp.parameters == column.parameters and exp.measurement.synthetic


def test_beverloo_size_factor_is_the_fits_at_35_mm_and_its_k_derivative_holds():
    # the fit's W(1 mm) / W(3 mm) is ((D0 - k 1 mm) / (D0 - k 3 mm))^2.5 exactly (alpha = a D0, beta = -a k)
    from dem.beverloo import beverloo_size_factor, beverloo_size_factor_dlog_dk

    fit = json.loads((FIDELITY / "results.json").read_text())["beverloo"]["edem_modified"]
    assert beverloo_size_factor(0.035, 0.001, 0.003, fit["k"]) == pytest.approx(fit["size_factor"], rel=1e-9)
    k, h = 1.4, 1e-6
    numeric = (math.log(beverloo_size_factor(0.020, 0.001, 0.003, k + h))
               - math.log(beverloo_size_factor(0.020, 0.001, 0.003, k - h))) / (2 * h)
    assert beverloo_size_factor_dlog_dk(0.020, 0.001, 0.003, k) == pytest.approx(numeric, rel=1e-6)


def test_recompute_experiment_carries_the_studys_pairs():
    # experiments/proppant_column_pairs.csv is what `python -m studies.fidelity pairs` writes from the committed
    # runs (a pair done later and not exported, or a rate edited by hand, fails here), and the experiment
    # trains its ratio on it over the two frictions and the density, the study's ratio model's fields
    from bayescal.experiment.config import load_experiment
    from studies.fidelity import export, study

    column = REPO / "experiments" / "proppant_column.toml"
    doc, runs = study.load_study()
    committed = [r for r in runs if (r.folder / "summary.json").exists()]  # checkpoints of runs under way aside
    exp = export.load_for_pairs(column)
    expected = export.pairs_csv(export.pairs_rows(doc, committed, exp), exp.names)
    assert (REPO / "experiments" / "proppant_column_pairs.csv").read_text() == expected
    loaded = load_experiment(column)
    assert loaded.correction.over == ["mu0", "mur", "rho"] and loaded.correction.paired.file == "proppant_column_pairs.csv"
    assert loaded.correction.paired.n == expected.count("\n") - 2  # a comment line, the header, one row a pair
    export.check_over(doc, column, exp)


def test_pairs_refuses_an_experiment_whose_ratio_is_over_other_fields(tmp_path):
    # the CSV's groups are the points of the study's ratio model (frictions and density): an experiment whose
    # ratio model is over the frictions alone would group the density twin with its base: refused, naming both
    from studies.fidelity import export, study

    doc, _ = study.load_study()
    column = REPO / "experiments" / "proppant_column.toml"
    text = column.read_text().replace('over = ["mu0", "mur", "rho"]', 'over = ["mu0", "mur"]')
    other = tmp_path / "proppant_column.toml"
    other.write_text(text)  # check_over reads only its [correction] over
    floorless = tmp_path / "floorless.toml"
    floorless.write_text(column.read_text().replace("ratio_length_scale_min = 0.2", "ratio_length_scale_min = 0.1"))
    with pytest.raises(SystemExit, match=r"ratio_length_scale_min is 0.1, the study's .* 0.2; make them the same"):
        export.check_over(doc, floorless, export.load_for_pairs(column))
    with pytest.raises(SystemExit, match=r"\[correction\] over is \['particle_particle.static_friction', "
                                         r"'particle_particle.rolling_friction'\] as DEM fields, .*ratio_box\) is over .*density"):
        export.check_over(doc, other, export.load_for_pairs(column))


def test_correction_enters_the_likelihood_mean_and_variance():
    # measured ~ f x model: the model rate is scaled by f and the likelihood variance gains (s_f f mu)^2
    # next to sigma_meas^2 and (f sigma_GP)^2 (exact algebra, checked to 1e-12)
    sys.path.insert(0, str(REPO / "tests" / "calibration"))
    from bayescal_helpers import FixedRateModel

    from bayescal.experiment.config import load_experiment
    from bayescal.inference.likelihood import PosteriorModel

    exp = load_experiment(REPO / "experiments" / "proppant_silo.toml")
    f, s_f = exp.correction.factor, exp.correction.sigma
    assert f > 1.0 and s_f > 0.0  # the study's correction is in force (1 +- 0 means none)
    mu, sd_gp = 0.38, 0.004
    model = PosteriorModel(exp, FixedRateModel(mu, sd_gp))
    theta = np.array([[0.3, 0.01, 2000.0, 0.5]])
    m, sd = model.rate(theta)
    assert m[0] == pytest.approx(f * mu, rel=1e-12)
    assert sd[0] == pytest.approx(math.sqrt((f * sd_gp) ** 2 + (s_f * f * mu) ** 2), rel=1e-12)
    y, sig = exp.measurement.rate_kg_s, exp.measurement.sigma_eff_kg_s
    var = sig ** 2 + sd[0] ** 2
    expected = -0.5 * (y - f * mu) ** 2 / var - 0.5 * math.log(2 * math.pi * var) + exp.log_prior(theta)[0]
    assert model.log_prob(theta)[0] == pytest.approx(expected, rel=1e-12)


def test_density_exponent_verdict_can_say_either(tmp_path, monkeypatch):
    # density_scaling on made-up run folders: W = c rho^a (1 + 0.3 % noise), 4 densities x 2 seeds per set.
    # a = 1 must be judged exact; a = 0.95 (a 6 % rate change across the 1500-5500 box) must not be.
    from studies.fidelity import analyse, study

    monkeypatch.setattr(study, "HERE", tmp_path)
    rng = np.random.default_rng(3)
    doc = {"series": {}}
    runs = []
    for set_name, a in (("edem_modified", 1.0), ("high_friction", 0.95)):
        for rho in (1500.0, 2000.0, 3000.0, 5500.0):
            series = f"head_{set_name}_n12000" if rho == 2000.0 else f"density_{set_name}_rho{rho:g}"
            doc["series"][series] = {}
            for seed in (1, 2):
                run = study.Run(f"{series}-d3-s{seed}", series, set_name, 0.003, seed,
                                {"particles.density_kg_m3": rho})
                run.folder.mkdir(parents=True)
                rate = 1.7e-4 * rho ** a * (1 + 0.003 * rng.standard_normal())
                (run.folder / "summary.json").write_text(json.dumps({"status": "ok", "rate_kg_s": rate}))
                runs.append(run)
    res = analyse.density_scaling(doc, runs)
    em, hf = res["sets"]["edem_modified"], res["sets"]["high_friction"]
    assert em["n_runs"] == 8 and em["n_densities"] == 4
    assert em["exact"] is True and em["exponent"] == pytest.approx(1.0, abs=3 * em["exponent_se"])
    assert hf["exact"] is False and hf["exponent"] == pytest.approx(0.95, abs=3 * hf["exponent_se"])
    assert hf["rate_change_over_box_if_not_exact"] == pytest.approx((5500 / 1500) ** (hf["exponent"] - 1) - 1)
    assert res["exact_for_all_sets"] is False


def test_progress_of_an_emptying_run_is_its_mass_out_not_its_time_limit(tmp_path):
    # an emptying discharge ends when the silo is empty, long before discharge.max_time_s: its progress is
    # the share of the mass out (here 0.425 of 1.7 kg: 25 %); a column's stays the share of its fixed time
    from dem import checkpoint, engine
    from studies.fidelity import study

    doc, runs = study.load_study()
    by_name = {r.name: r for r in runs}
    counters = np.zeros(engine.N_COUNTERS)
    counters[engine.C_STEPS], counters[engine.C_PARTICLE_STEPS] = 1000, 6.0e7
    records = np.zeros((4, engine.N_RECORD_COLUMNS))
    records[:3, engine.R_ABOVE] = [1.7, 1.5, 1.275]
    blob = {"sim": {"counters": counters, "dt_s": 1e-3, "n_records": 3}, "phase": "discharge",
            "phase_state": {"records": records, "above": 1.7}, "run_state": {"wall_before_s": 60.0, "resumed": 0}}
    path = tmp_path / checkpoint.FILE_NAME
    checkpoint.write(path, {"format": checkpoint.FORMAT, **blob})
    text = study.checkpoint_progress(doc, by_name["pairs_fine_emptying-p09-d3-s1"], path)
    assert "1.0000 s simulated, 25 % of the mass out" in text and "1e+06 particle-steps/s" in text
    column = study.checkpoint_progress(doc, by_name["pairs_fine_column-p09-d3-s1"], path)
    assert "% of the mass out" not in column and " s simulated (" in column
    # while it settles, an emptying run's yardstick is its settle time (0.55 s), not settle + max_time_s
    checkpoint.write(path, {"format": checkpoint.FORMAT, **blob, "phase": "settle"})
    text = study.checkpoint_progress(doc, by_name["pairs_fine_emptying-p09-d3-s1"], path)
    assert "1.0000 of 0.550 s of settling" in text


def test_compute_time_counts_each_checkpointed_piece_at_its_thread_count():
    # p09's emptying ran 2887.6 s on 1 thread, was resumed on 2 threads and ended at 8255.1 s of wall time:
    # 8255.1 wall seconds but 2887.6 + 2 x 5367.5 core seconds
    from studies.fidelity import analyse, study

    doc, runs = study.load_study()
    run = next(r for r in runs if r.name == "pairs_fine_emptying-p09-d3-s1")
    s = json.loads((run.folder / "summary.json").read_text())
    first = s["checkpoint"]["lineage"][0]["wall_s"]
    out = analyse.compute_time(doc, [run])
    assert list(out["series"]) == ["pairs_fine_emptying"] and out["series"]["pairs_fine_emptying"]["n_runs"] == 1
    assert out["series"]["pairs_fine_emptying"]["wall_h"] == pytest.approx(s["wall_s"] / 3600)
    assert out["total_core_h"] == pytest.approx((first + 2 * (s["wall_s"] - first)) / 3600)


def test_run_lock_refuses_a_live_holder_and_takes_over_a_dead_ones(tmp_path):
    import os
    import subprocess

    from studies.run_lock import claim_run

    folder = tmp_path / "runs" / "a-run"
    lock = claim_run(folder)
    assert lock == folder.with_name("a-run.lock") and lock.read_text() == str(os.getpid())
    assert claim_run(folder) is None  # held by this live process
    dead = subprocess.Popen(["true"])
    dead.wait()
    lock.write_text(str(dead.pid))  # a holder that has exited
    assert claim_run(folder) == lock and lock.read_text() == str(os.getpid())


def _task_that_refuses_b(name):
    if name == "b":
        raise ValueError("checkpoint of another run")
    return name, "ok"


def test_a_run_that_raises_is_reported_at_once_and_the_others_go_on(capsys):
    # one run's refused checkpoint used to end the pool's loop, unreported until the other runs had finished
    from studies.run_lock import run_in_pool

    assert run_in_pool(["a", "b", "c"], 2, _task_that_refuses_b) == 1
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and sum(line.endswith(": ok") for line in lines) == 2
    assert any("b: error: ValueError: checkpoint of another run" in line for line in lines)


def test_runs_to_run_never_redoes_a_done_run_and_retries_a_failed_one_only_when_asked(tmp_path):
    # what both study runners start: no summary -> to do; ok -> never; failed -> only with --retry-failed,
    # and then from a clean folder (its old files must not mix into the new run)
    from types import SimpleNamespace

    from studies.run_lock import runs_to_run

    runs = {n: SimpleNamespace(name=n, folder=tmp_path / n, series="x" if n != "other" else "y")
            for n in ("new", "ok", "failed", "other")}
    for name, status in (("ok", "ok"), ("failed", "failed")):
        runs[name].folder.mkdir()
        (runs[name].folder / "summary.json").write_text(json.dumps({"status": status}))

    def read(run):
        f = run.folder / "summary.json"
        return json.loads(f.read_text()) if f.exists() else None

    def names(todo):
        return [r.name for r in todo]

    assert names(runs_to_run(list(runs.values()), read, False)) == ["new", "other"]
    assert names(runs_to_run(list(runs.values()), read, False, lambda r: r.series == "x")) == ["new"]
    assert runs["failed"].folder.exists()
    assert names(runs_to_run(list(runs.values()), read, True, lambda r: r.series == "x")) == ["new", "failed"]
    assert not runs["failed"].folder.exists() and (runs["ok"].folder / "summary.json").exists()


def test_a_point_set_series_runs_each_point_inside_its_box(tmp_path):
    # [point_sets.NAME]: a seeded Latin hypercube (one point per row and column stratum) plus extra points,
    # each run the set's values with the point's fields on top; the same toml gives the same points
    from studies.fidelity.study import load_study

    toml = tmp_path / "study.toml"
    toml.write_text('''
[study]
base_config = "x.toml"
reference_diameter_m = 0.003
reference_count = 5000
[sets.a]
label = "a"
"particle_particle.static_friction" = 0.3
"particles.density_kg_m3" = 2000.0
[point_sets.p]
n = 5
seed = 3
box = { "particle_particle.static_friction" = [0.05, 0.8], "particle_particle.rolling_friction" = [0.0, 0.1] }
extra = [[0.05, 0.05]]
[series.s]
set = "a"
points = "p"
diameters_m = [0.003]
seeds = [1]
''')
    _, runs = load_study(toml)
    assert [r.name for r in runs] == [f"s-p{k:02d}-d3-s1" for k in range(6)]
    mu = np.array([r.overrides["particle_particle.static_friction"] for r in runs])
    mur = np.array([r.overrides["particle_particle.rolling_friction"] for r in runs])
    assert sorted(np.floor((mu[:5] - 0.05) / 0.75 * 5).astype(int)) == list(range(5))
    assert sorted(np.floor(mur[:5] / 0.1 * 5).astype(int)) == list(range(5))
    assert (mu[5], mur[5]) == (0.05, 0.05) and all(r.overrides["particles.density_kg_m3"] == 2000.0 for r in runs)
    assert [r.overrides for r in load_study(toml)[1]] == [r.overrides for r in runs]
    toml.write_text(toml.read_text().replace("extra = [[0.05, 0.05]]", "extra = [[0.9, 0.05]]"))
    with pytest.raises(SystemExit, match="inside the box"):
        load_study(toml)
    # extra_points: a point that also changes a field outside the box (a pair at another density), after the
    # hypercube and the extra rows; a box field missing or outside its box is refused in one line
    extra_point = ('extra = [[0.05, 0.05]]\nextra_points = [{ "particle_particle.static_friction" = 0.05, '
                   '"particle_particle.rolling_friction" = 0.05, "particles.density_kg_m3" = 3000.0 }]')
    toml.write_text(toml.read_text().replace("extra = [[0.9, 0.05]]", extra_point))
    more = load_study(toml)[1]
    assert [r.name for r in more] == [f"s-p{k:02d}-d3-s1" for k in range(7)]
    assert more[6].overrides["particles.density_kg_m3"] == 3000.0 and more[5].overrides["particles.density_kg_m3"] == 2000.0
    assert [r.overrides for r in more[:6]] == [r.overrides for r in runs]
    toml.write_text(toml.read_text().replace('"particle_particle.rolling_friction" = 0.05, "particles', '"particles'))
    with pytest.raises(SystemExit, match=r"extra_points\[0\] must give particle_particle.rolling_friction inside"):
        load_study(toml)
    toml.write_text(toml.read_text().replace('points = "p"', 'points = "q"'))
    with pytest.raises(SystemExit, match="not a \\[point_sets"):
        load_study(toml)


def test_pairs_export_checks_the_design_model_and_writes_the_experiments_columns(tmp_path, monkeypatch):
    # `python -m studies.fidelity pairs`: the committed pairs_design runs are the 12000-grain column of
    # experiments/design-column.toml; an experiment on the 5000-grain design-silo.toml is refused in one line
    # naming the field, proppant_column.toml (on design-column.toml) gets the rows (here with the column runs
    # as the fine half: the two ridge ends that are done)
    import csv

    from studies.fidelity import analyse, export, study

    monkeypatch.setattr(export, "PAIRS_FINE_MODEL", "pairs_fine_column")
    monkeypatch.setattr(analyse, "PAIRS_FINE_MODEL", "pairs_fine_column")
    doc, runs = study.load_study()
    exp_text = (REPO / "experiments" / "proppant_silo.toml").read_text()
    with pytest.raises(SystemExit, match=r"pairs_design-p\d\d-d3-s1 is not .*particles.count = 12000 in the run, "
                                         r"5000 in the experiment"):
        export.pairs_rows(doc, runs, export.load_for_pairs(REPO / "experiments" / "proppant_silo.toml"))
    column = REPO / "experiments" / "proppant_column.toml"  # the recompute's experiment, on design-column.toml
    exp = export.load_for_pairs(column)
    rows = export.pairs_rows(doc, runs, exp)
    out = tmp_path / "pairs.csv"
    out.write_text(export.pairs_csv(rows, exp.names))
    read = list(csv.DictReader(line for line in out.read_text().splitlines() if not line.startswith("#")))
    done = {r.point: json.loads((r.folder / "summary.json").read_text())["rate_kg_s"]
            for r in runs if r.series == "pairs_fine_column" and (r.folder / "summary.json").exists()}
    assert [r["group"] for r in read] == sorted(done) and list(read[0])[:4] == exp.names
    for r in read:
        assert float(r["fine_rate_kg_s"]) == done[r["group"]] and float(r["rho"]) == 2000.0
    with pytest.raises(SystemExit, match="folder .* does not exist"):
        export.cmd_pairs(doc, runs, type("A", (), {"experiment": column, "out": tmp_path / "no" / "p.csv"}))


def _head_runs(tmp_path, monkeypatch, rates_by_set):
    """Made-up head-study run folders: {set: {grains: (rate, rate)}} as the design bed's 5000-grain
    scaling_<set> runs and the head_<set>_n<grains> columns, two seeds each."""
    from studies.fidelity import study

    monkeypatch.setattr(study, "HERE", tmp_path)
    doc, runs = {"series": {}}, []
    for set_name, by_count in rates_by_set.items():
        for count, rates in by_count.items():
            series = f"scaling_{set_name}" if count == 5000 else f"head_{set_name}_n{count}"
            doc["series"][series] = {}
            for seed, rate in enumerate(rates, start=1):
                run = study.Run(f"{series}-d3-s{seed}", series, set_name, 0.003, seed, {})
                run.folder.mkdir(parents=True)
                (run.folder / "summary.json").write_text(json.dumps(
                    {"status": "ok", "rate_kg_s": rate, "n_particles": count, "settled_bed_top_m": count * 2.7e-6}))
                runs.append(run)
    return doc, runs


@pytest.mark.parametrize("low_friction_deep, design, carried", [
    ((0.344, 0.345), 25000, []),                       # both sets level off: the deeper of their beds
    ((0.352, 0.356), 12000, ["edem_modified"]),       # one still rising 2 % at the fill: the other's bed
])
def test_head_study_picks_the_design_bed_and_says_what_the_correction_must_carry(
        tmp_path, monkeypatch, low_friction_deep, design, carried):
    from studies.fidelity import analyse

    doc, runs = _head_runs(tmp_path, monkeypatch, {
        "edem_modified": {5000: (0.309, 0.309), 12000: (0.338, 0.338), 25000: (0.3445, 0.3445),
                          60000: low_friction_deep},
        "high_friction": {5000: (0.288, 0.288), 12000: (0.3065, 0.3069), 25000: (0.3066, 0.3066),
                          60000: (0.3077, 0.3077)}})
    head = analyse.head_curve(doc, runs)
    assert head["sets"]["high_friction"]["shallowest_within_tolerance"] == 12000
    assert head["design_count"] == design
    assert [w["set"] for w in head["without_plateau"]] == carried
    if carried:  # the design bed's shortfall from the deepest column, the share the correction carries
        assert head["without_plateau"][0]["design_relative_to_deepest"] == pytest.approx(0.338 / 0.354 - 1)
    text = "\n".join(analyse.head_markdown(head))
    assert f"Design bed: {design} grains" in text and ("no bed in that range is head-independent" in text) == bool(carried)


def test_head_study_without_any_plateau_chooses_no_bed(tmp_path, monkeypatch):
    from studies.fidelity import analyse

    doc, runs = _head_runs(tmp_path, monkeypatch, {
        "edem_modified": {5000: (0.309, 0.309), 60000: (0.355, 0.355)},
        "high_friction": {5000: (0.288, 0.288), 60000: (0.3077, 0.3077)}})
    head = analyse.head_curve(doc, runs)
    assert head["design_count"] is None
    assert "Design bed: not chosen" in "\n".join(analyse.head_markdown(head))


def test_the_design_model_is_the_bed_the_committed_head_study_chose():
    # experiments/design-column.toml (the shipped experiment's DEM model) holds the count the committed
    # head study picked (studies/fidelity/results.json, head.design_count)
    import tomllib

    res = json.loads((REPO / "studies" / "fidelity" / "results.json").read_text())
    cfg = tomllib.loads((REPO / "experiments" / "design-column.toml").read_text())
    assert cfg["particles"]["count"] == res["head"]["design_count"] == 12000


def test_a_groups_standard_error_is_not_below_its_runs_own_fit_errors():
    # two seeds that agree by chance give a tiny scatter on one degree of freedom; the group's s.e. is then
    # what the runs' own fit errors give the mean, sqrt(sum se_i^2) / n; seeds that disagree keep their scatter
    from studies.fidelity import pairs

    def group(*rates, se=0.003):
        return [(None, {"rate_kg_s": r, "rate_stderr_kg_s": se}) for r in rates]

    m, se, n = pairs.fit_se(group(0.3411, 0.3413))
    assert (m, n) == (pytest.approx(0.3412), 2) and se == pytest.approx(math.sqrt(2) * 0.003 / 2)
    _, se, _ = pairs.fit_se(group(0.330, 0.350))
    assert se == pytest.approx(0.010)  # sd 0.01414 / sqrt(2)
    _, se, n = pairs.fit_se(group(0.3412))
    assert n == 1 and se == 0.003


@pytest.mark.parametrize("cause_offset, matters", [(0.0, False), (0.05, True), (-0.05, True)])
def test_paper_set_gap_and_its_causes_say_either_way(tmp_path, monkeypatch, cause_offset, matters):
    """The paper's own set (issue 27 item 7): its procedure's rate times the size/stiffness factor against
    the 0.47 +- 0.02 kg/s it was tuned to, the density our DEM needs there (rate ~ rho), and a cause series
    against its baseline on the design model (2 seeds each, 0.3 % noise): the same rate does not matter, 5 %
    either way does, and its share of the gap has the change's sign over the gap's."""
    from studies.fidelity import paper_set, study

    monkeypatch.setattr(study, "HERE", tmp_path)
    rng = np.random.default_rng(3)
    doc = {"sets": {"edem": {"particles.density_kg_m3": 2000.0}},
           "series": {"end_to_end_edem_modified": {"set": "edem"}, "base": {"set": "edem"},
                      "cause": {"set": "edem", "paper_set_cause": "a convention", "compare_to": "base"}}}
    runs = []
    for series, rate in (("end_to_end_edem_modified", 0.35), ("base", 0.34), ("cause", 0.34 * (1 + cause_offset))):
        for seed in (1, 2):
            run = study.Run(f"{series}-d3-s{seed}", series, "edem", 0.003, seed, {"run.seed": seed}, None)
            run.folder.mkdir(parents=True)
            run.folder.joinpath("summary.json").write_text(json.dumps(
                {"status": "ok", "rate_kg_s": rate * (1 + 0.003 * rng.standard_normal()), "rate_stderr_kg_s": 0.001}))
            runs.append(run)
    results = {"correction_beside_pairs": {"factor": 1.25, "sigma": 0.01},
               "end_to_end": {"groups": [{"runs": ["end_to_end_edem_modified-d3-s1", "end_to_end_edem_modified-d3-s2"],
                                          "rate_kg_s": 0.35, "rate_se_kg_s": 0.0005, "n_seeds": 2}]}}
    res = paper_set.paper_set(doc, runs, results)
    ours = 0.35 * 1.25
    assert res["rate_ours_kg_s"] == pytest.approx(ours)
    assert res["relative_difference"] == pytest.approx(ours / 0.47 - 1.0)
    # sd: ours (0.14 % and 1 %) and EDEM's rate anywhere in the measured band (0.02 / 0.47)
    assert res["relative_difference_se"] == pytest.approx(ours / 0.47 * math.hypot(0.0005 / 0.35, 0.01, 0.02 / 0.47),
                                                          rel=1e-6)
    assert res["density_ours_kg_m3"] == pytest.approx(2000.0 * 0.47 / ours)
    (cause,) = res["causes"]
    assert cause["matters"] is matters and cause["relative_change"] == pytest.approx(cause_offset, abs=0.01)
    if matters:
        assert np.sign(cause["share_of_gap"]) == np.sign(cause_offset) * np.sign(-res["relative_difference"])
    # the paper's EDEM step against its 1 mm grains: T_R = 4.05 us at rho 2000 (docs/physics.md's table, two
    # digits), so 1.214e-5 s is 3.0 T_R; the Hertz time at 1 m/s, 15.6 us there, is 1.3 such steps
    step = res["edem_step"]
    assert step["rayleigh_time_s"] == pytest.approx(4.05e-6, abs=0.005e-6)
    assert step["step_over_rayleigh"] == pytest.approx(3.0, abs=0.01)
    assert step["contact_time_s"] == pytest.approx(15.6e-6, abs=0.05e-6)
    assert "not run" not in "\n".join(paper_set.paper_set_markdown(res))


def test_a_held_mass_that_does_not_fit_gets_a_taller_cylinder_and_no_other_run_changes():
    # the paper's 1.7 kg at rho 1750 (pair p13) is 68 571 grains, which the pairs' 0.45 m cylinder cannot hold at
    # the insertion packing (0.48 m needed): that run alone is raised to the next 0.05 m; every run that fits
    # keeps 0.45 m (an empty wall above the fill changes nothing), so the done runs are the runs they were
    from dem.config import ConfigError, with_overrides
    from studies.fidelity import study

    doc, runs = study.load_study()
    held = [r for r in runs if "hold_mass_density_kg_m3" in doc["series"][r.series]]
    heights = {r.name: study.run_config(doc, r).geometry.cylinder_height_m for r in held}
    assert {n: h for n, h in heights.items() if h != 0.45} == {"pairs_fine_emptying-p13-d3-s1": 0.5}
    p13 = next(r for r in held if r.name == "pairs_fine_emptying-p13-d3-s1")
    assert p13.overrides["geometry.cylinder_height_m"] == 0.45 and p13.overrides["particles.count"] == 68571
    with pytest.raises(ConfigError, match="cylinder_height_m = 0.45 is out of range: too short to hold the fill"):
        with_overrides(study.base_config(doc), p13.overrides)
