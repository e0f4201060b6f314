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


def test_correction_enters_the_likelihood_mean_and_variance():
    # measured ~ f x model: the model rate is scaled by f and the likelihood variance gains (s_f f mu)^2
    # next to sigma_meas^2 and (f sigma_GP)^2 (exact algebra, checked to 1e-12)
    sys.path.insert(0, str(REPO / "tests" / "calibration"))
    from bayescal_helpers import FixedRateModel

    from bayescal.experiment.config import load_experiment
    from bayescal.inference.posterior import PosteriorModel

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
    toml.write_text(toml.read_text().replace('points = "p"', 'points = "q"'))
    with pytest.raises(SystemExit, match="not a \\[point_sets"):
        load_study(toml)
