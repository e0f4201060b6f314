"""The heap test as a calibratable experiment (issues 28 and 30): a heap run through the built-in DEM simulator
records its angle as the run's value; [measurement] quantity = "heap_angle" and its checks before any compute;
experiments/proppant_heap.toml and its plan candidate; a joint file (silo + heap stand-ins of bayescal.testing)
through `bayescal fit`, then `bayescal analyse` and `bayescal report` on the joint posterior."""

from __future__ import annotations

import json
import math
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from bayescal.cli import main
from bayescal.errors import ExperimentConfigError
from bayescal.experiment.config import experiment_from_dict, load_experiment

ROOT = Path(__file__).resolve().parents[2]
EXPERIMENTS = ROOT / "experiments"
sys.path.insert(0, str(ROOT / "tests"))

from test_heap import tiny_heap_doc  # noqa: E402  (design-heap.toml cut down to 150 grains)


def heap_doc(model: dict | None = None, **measurement) -> dict:
    """An experiment on the built-in DEM with an inline heap model (tiny_heap_doc), the four parameters of
    proppant_column.toml (rho exact, power 0) and a heap-angle measurement."""
    return {
        "experiment": {"name": "tiny_heap"},
        "dem": {"overrides": tiny_heap_doc() if model is None else model},
        "parameters": {
            "mu0": {"dem_field": "particle_particle.static_friction", "low": 0.05, "high": 0.8, "wall_value": 0.25},
            "mur": {"dem_field": "particle_particle.rolling_friction", "low": 0.0, "high": 0.1, "wall_value": 0.01},
            "rho": {"dem_field": "particles.density_kg_m3", "low": 1500.0, "high": 5500.0, "unit": "kg/m³",
                    "exact_exponent": 0.0, "design_value": 2000.0},
            "cr": {"dem_field": "particle_particle.restitution", "low": 0.2, "high": 0.9, "wall_value": 0.6}},
        "measurement": measurement or {"quantity": "heap_angle", "value": 30.0, "sigma": 1.0, "synthetic": True,
                                       "note": "a placeholder of this test"},
        "design": {"n": 1, "replicates": 1, "seed": 5},
    }


# ---- a heap through the simulator ----------------------------------------------------------------------
def test_a_tiny_heap_through_the_dem_simulator_records_its_angle(tmp_path):
    """One 150-grain heap (~20 s on one core) through `bayescal.campaign.runner.DemSimulator` and a campaign
    store: the run is done, its value is the summary's angle in deg (the "heap_angle" quantity reads the same
    number), its standard error the angle's, and it is the surrogate's training value."""
    from bayescal.campaign.runner import DemSimulator, run_campaign
    from bayescal.campaign.store import CampaignStore
    from bayescal.experiment.observables import extract

    exp = experiment_from_dict(heap_doc(), base_dir=tmp_path)
    assert exp.dem_scenario == "heap" and exp.measurement.quantity == "heap_angle" and exp.measurement.unit == "deg"
    sim = DemSimulator(exp)
    sim.check()  # every corner of the box is a valid heap config
    with CampaignStore.create(tmp_path / "heap.sqlite", exp) as store:
        with store.lock():
            store.ensure_design(exp, 1, 1, None)
        counts = run_campaign(store, sim, workers=1, threads_per_run=1, progress=False)
        assert counts["done"] == 1, store.runs()[0].reason
        (run,) = store.runs("done")
        summary = json.loads(store._q("SELECT summary FROM runs WHERE run_id = ?", (run.run_id,))[0][0])
        X, y, _ = store.training_data(exp.names)
    assert summary["scenario"] == "heap" and summary["status"] == "ok"
    assert run.rate_kg_s == summary["angle_deg"] == extract("heap_angle", summary)
    assert run.rate_stderr_kg_s == summary["angle_stderr_deg"] > 0
    assert 0 < run.rate_kg_s < 90 and y.tolist() == [run.rate_kg_s]
    assert X[0, exp.names.index("rho")] == 2000.0  # held at its design value (angle ~ rho^0)
    assert summary["parameters"]["particle_particle"]["static_friction"] == pytest.approx(run.params["mu0"])


# ---- the schema's checks, before any compute --------------------------------------------------------------
SILO = tomllib.loads((EXPERIMENTS / "design-silo.toml").read_text())


@pytest.mark.parametrize("model, measurement, observables, field", [
    # a heap design config with a rate measurement (its runs give no discharge rate)
    ("heap", {"rate_kg_s": 0.47, "sigma_kg_s": 0.02}, None, "measurement.quantity"),
    # a silo design config with a heap angle
    ("silo", {"quantity": "heap_angle", "value": 30.0, "sigma": 1.0}, None, "measurement.quantity"),
    # a silo observable on a heap model
    ("heap", None, {"bd": {"value": 1500.0, "sigma": 15.0, "source": "bulk_density"}}, "observables.bd.source"),
    # the rate's keys with another quantity, another quantity's keys with the rate
    ("heap", {"quantity": "heap_angle", "rate_kg_s": 30.0, "sigma": 1.0}, None, "measurement.rate_kg_s"),
    ("silo", {"rate_kg_s": 0.47, "sigma_kg_s": 0.02, "value": 0.47}, None, "measurement.value"),
    ("heap", {"quantity": "heap_angle", "value": 30.0}, None, "measurement.sigma"),
    ("heap", {"quantity": "heap_angle", "value": 30.0, "sigma": 1.0, "unit": "rad"}, None, "measurement.unit"),
    ("heap", {"quantity": "heap_angel", "value": 30.0, "sigma": 1.0}, None, "measurement.quantity"),
    ("heap", {"quantity": "heap_angle", "value": 30.0, "sigma": 1.0, "synthetic": True}, None, "measurement.note"),
    ("heap", {"quantity": "heap_angle", "value": -3.0, "sigma": 1.0}, None, "measurement.value"),
    # a correction from paired runs (of rates) for a heap angle
    ("heap", {"quantity": "heap_angle", "value": 30.0, "sigma": 1.0}, "pairs", "correction.pairs"),
])
def test_a_measurement_its_dem_model_cannot_give_is_refused_in_one_line(model, measurement, observables, field):
    doc = heap_doc(tiny_heap_doc() if model == "heap" else SILO, **(measurement or {}))
    if observables == "pairs":
        doc["correction"] = {"factor": 1.0, "pairs": {"mu0": [0.2, 0.4, 0.6], "design_rate_kg_s": [0.5, 0.4, 0.3],
                                                      "fine_rate_kg_s": [0.6, 0.5, 0.4]}}
    elif observables:
        doc["observables"] = observables
    with pytest.raises(ExperimentConfigError) as e:
        experiment_from_dict(doc)
    msg = str(e.value)
    assert field in msg and "\n" not in msg, msg


def test_the_cli_refuses_a_heap_model_with_a_rate_measurement_before_anything_runs(tmp_path, capsys):
    """`bayescal design` on a heap design config whose [measurement] is a rate: exit 2, one line naming the file
    and the field, no campaign store made."""
    text = (EXPERIMENTS / "proppant_heap.toml").read_text()
    start = text.index("\n[measurement]\n")
    end = text.index("\n[correction]\n")
    text = text[:start] + "\n[measurement]\nrate_kg_s = 0.47\nsigma_kg_s = 0.02\n" + text[end:]
    text = text.replace('config = "design-heap.toml"', f'config = "{EXPERIMENTS / "design-heap.toml"}"')
    text = text.replace('store = "../results/proppant_heap/campaign.sqlite"', 'store = "heap.sqlite"')
    path = tmp_path / "bad_heap.toml"
    path.write_text(text)
    assert main(["design", str(path), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and "measurement.quantity" in err
    assert "heap" in err and not (tmp_path / "heap.sqlite").exists()


# ---- the shipped heap experiment and its candidate --------------------------------------------------------
def test_proppant_heap_is_the_columns_calibration_on_the_heap_with_a_labelled_synthetic_measurement():
    from bayescal.campaign.design import replicate_count
    from bayescal.joint.config import joint_parameters

    heap = load_experiment(EXPERIMENTS / "proppant_heap.toml")
    column = load_experiment(EXPERIMENTS / "proppant_column.toml")
    assert heap.dem_scenario == "heap" and heap.dem_config == "design-heap.toml"
    assert joint_parameters([column, heap], "test") == column.parameters  # same names, boxes, units, priors
    assert heap.exact_powers == {"rho": 0.0} and heap.parameters[heap.names.index("rho")].held_value == 2000.0
    m = heap.measurement
    assert (m.quantity, m.unit, m.sigma_kg_s) == ("heap_angle", "deg", 1.0)
    assert m.synthetic and "NOT A MEASUREMENT" in m.note and "SYNTHETIC" in heap.description
    # the value is the synthetic run's angle (studies.synthetic_heap), at the set its truth.json records
    synthetic = EXPERIMENTS.parent / "results" / "proppant_heap" / "synthetic"
    run = json.loads((synthetic / "run" / "summary.json").read_text())
    truth = json.loads((synthetic / "truth.json").read_text())["parameters"]
    assert run["status"] == "ok" and m.rate_kg_s == pytest.approx(run["angle_deg"], abs=0.005)
    assert all(run["parameters"][sec][key] == pytest.approx(truth[name]) for name, (sec, key) in {
        "mu0": ("particle_particle", "static_friction"), "mur": ("particle_particle", "rolling_friction"),
        "rho": ("particles", "density_kg_m3"), "cr": ("particle_particle", "restitution")}.items())
    assert f"mu0 {truth['mu0']:.4f}" in m.note.replace("\n", " ")
    d = heap.design
    runs = sum(replicate_count(i, d.replicates, d.replicated_points) for i in range(d.n))
    assert runs >= 16
    back = experiment_from_dict(heap.to_dict())  # what a campaign store keeps reads back to the same runs
    assert back.config_hash() == heap.config_hash() and back.measurement == m
    # the measured quantity is part of the runs' identity: a rate campaign of the same model is another campaign
    assert "quantity" in heap.run_identity() and "quantity" not in column.run_identity()


def test_the_heap_candidate_points_at_proppant_heap_and_waits_for_its_pilot_campaign():
    from bayescal.planning.candidates import load_candidates, prepare

    plan = load_candidates(EXPERIMENTS / "proppant_column_candidates.toml")
    (spec,) = [c for c in plan.candidates if c.name == "heap_angle"]
    assert not spec.planned and spec.experiment_file.name == "proppant_heap.toml"
    assert (spec.quantity, spec.unit, spec.sigma) == ("heap_angle", "deg", 1.0)
    prep = prepare(spec, load_experiment(EXPERIMENTS / "proppant_column.toml"), plan.min_pilot_runs)
    if prep.n_runs < plan.min_pilot_runs:  # no store yet, or a pilot campaign under way
        assert prep.status == "needs" and ("proppant_heap.toml` (no campaign store yet)" in prep.message
                                           or f"(its campaign has {prep.n_runs} done run(s)" in prep.message)
        assert prep.message.startswith("needs a pilot campaign of >= 16 runs: `bayescal design ")
    else:
        assert prep.status == "ready"


@pytest.mark.parametrize("name, experiment", [("silo_outlet_20mm", "proppant_column_outlet20.toml"),
                                              ("curvature", "proppant_silo_emptying.toml")])
def test_the_planned_candidates_have_experiment_files_and_wait_for_their_pilots(name, experiment):
    # the 20 mm outlet and the mass-time curvature: experiment files that load (placeholder measurements labelled
    # synthetic), over the column's parameters, reported as needing a pilot campaign until one exists
    from bayescal.planning.candidates import load_candidates, prepare

    plan = load_candidates(EXPERIMENTS / "proppant_column_candidates.toml")
    (spec,) = [c for c in plan.candidates if c.name == name]
    assert not spec.planned and spec.experiment_file.name == experiment
    exp = load_experiment(EXPERIMENTS / experiment)
    column = load_experiment(EXPERIMENTS / "proppant_column.toml")
    assert exp.measurement.synthetic and "PLACEHOLDER" in exp.measurement.note
    assert exp.names == column.names and [(p.low, p.high, p.prior) for p in exp.parameters] == [
        (p.low, p.high, p.prior) for p in column.parameters]
    if name == "curvature":
        # the paper's 1.7 kg emptied: the grain count follows rho, so rho is a design dimension, not exact
        assert exp.measurement.quantity == "late_over_early_rate" and exp.exact_powers == {}
        assert exp.dem_model["particles"]["total_mass_kg"] == 1.7 and exp.dem_model["discharge"]["mode"] == "empty"
        assert len(exp.design_dims) == 4
    prep = prepare(spec, column, plan.min_pilot_runs)
    if prep.n_runs < plan.min_pilot_runs:
        assert prep.status == "needs" and prep.message.startswith("needs a pilot campaign of >= 16 runs: `bayescal design ")
        assert f"{experiment}`" in prep.message
    else:
        assert prep.status == "ready"


# ---- stand-ins of bayescal.testing: a heap campaign, its candidate, and a joint fit on the CLI ------------------
FIT = """
[fit]
walkers = 12
block_steps = 200
max_steps = 400
autocorr_multiple = 10
gp_restarts = 1
prior_draws = 400
ensembles = 2
"""


def standin(name: str, simulator: str, measurement: str, rho_extra: str = "") -> str:
    return f"""
[experiment]
name = "{name}"

[simulator]
name = "bayescal.testing:{simulator}"

[parameters.mu0]
low = 0.05
high = 0.8

[parameters.rho]
low = 1500.0
high = 5500.0
unit = "kg/m³"
{rho_extra}

[measurement]
{measurement}

[correction]
factor = 1.0
sigma = 0.0

[design]
n = 16
replicates = 1
seed = 3
store = "{name}.sqlite"
""" + FIT


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    """The two-outlet silo stand-in at 35 mm and the heap stand-in (angle ~ rho^0), 16 runs each, designed
    through the CLI; the measured values are the stand-ins' own at mu0 = 0.4, rho = 3000 (synthetic)."""
    from bayescal.testing import heap_angle_of, two_outlet_rate

    tmp_path = tmp_path_factory.mktemp("standins")
    rate = float(two_outlet_rate(0.4, 3000.0, 0.035))
    angle = float(heap_angle_of(0.4))
    (tmp_path / "silo.toml").write_text(standin("outlet_35mm", "outlet_35mm",
                                                f"rate_kg_s = {rate}\nsigma_kg_s = {0.01 * rate}"))
    (tmp_path / "heap.toml").write_text(standin(
        "heap", "heap_standin", f'quantity = "heap_angle"\nvalue = {angle}\nsigma = 0.5\nsynthetic = true\n'
                                f'note = "the stand-in\'s own angle at mu0 0.4"',
        rho_extra="exact_exponent = 0.0\ndesign_value = 2000.0"))
    for f in ("silo.toml", "heap.toml"):
        assert main(["design", str(tmp_path / f), "--workers", "1", "-q"]) == 0
    return tmp_path


def test_a_heap_campaign_makes_its_candidate_ready(campaigns):
    """The heap stand-in's 16 runs: the candidate of its measured quantity is ready and predicts the angle
    (the experiment's own surrogate and correction); asking that experiment for a rate is refused naming the
    field."""
    from bayescal.planning.candidates import build_model, load_candidates, prepare
    from bayescal.testing import heap_angle_of

    (campaigns / "cands.toml").write_text('[candidates.heap]\nkind = "heap_angle"\nexperiment = "heap.toml"\n'
                                          'quantity = "heap_angle"\n\n[candidates.wrong]\nexperiment = "heap.toml"\n'
                                          'sigma = 1.0\n')
    plan = load_candidates(campaigns / "cands.toml")
    silo = load_experiment(campaigns / "silo.toml")
    heap_spec, wrong = plan.candidates
    prep = prepare(heap_spec, silo)
    assert prep.status == "ready" and prep.n_runs == 16
    draws = np.column_stack([np.linspace(0.1, 0.7, 7), np.full(7, 3000.0)])
    model = build_model(prep, silo.names, draws)
    mean, var = model.predictive(draws)
    assert np.allclose(mean, heap_angle_of(draws[:, 0]), atol=0.5) and np.all(var >= model.sigma ** 2)
    with pytest.raises(ExperimentConfigError, match=r"candidates\.wrong\.quantity: .*'heap_angle'"):
        prepare(wrong, silo)


@pytest.fixture(scope="module")
def joint_fit(campaigns):
    """`bayescal fit JOINT.toml` on the two stand-in campaigns: (the joint file, the posterior, exit code, what
    it printed)."""
    import contextlib
    import io

    joint = campaigns / "joint.toml"
    joint.write_text('[joint]\nname = "silo_and_heap"\nexperiments = ["silo.toml", "heap.toml"]\n')
    out = campaigns / "post" / "posterior.nc"
    buf = io.StringIO()
    import logging

    handler = logging.StreamHandler(buf)
    logging.getLogger("bayescal").addHandler(handler)
    try:
        with contextlib.redirect_stdout(buf):
            rc = main(["fit", str(joint), "--out", str(out)])
    finally:
        logging.getLogger("bayescal").removeHandler(handler)
    return joint, out, rc, buf.getvalue()


def test_a_joint_file_through_bayescal_fit(joint_fit):
    """`bayescal fit JOINT.toml`: the joint posterior written like a single fit (netCDF, the surrogates), the
    conflict checks printed; the heap pins mu0 that the silo's ridge leaves open."""
    from bayescal.inference.netcdf import read_idata

    joint, out, rc, text = joint_fit
    assert rc in (0, 1)  # 1: not converged in these few steps, still written
    assert "prior-data check" in text and "joint posterior of outlet_35mm, heap" in text
    assert "joint check:" in text and "cross check:" in text
    # each experiment's surrogate said in its own quantity and unit
    assert "heap: GP on 16 runs (log heap angle x rho^0)" in text and "outlet_35mm: GP on 16 runs (log rate)" in text
    assert [ln for ln in text.splitlines() if ln.startswith("heap: surrogate") and ln.split("RMSE ")[1].split(",")[0].endswith(" deg")]
    idata = read_idata(out)
    post = idata.posterior
    assert {"rate_model__outlet_35mm", "rate_model__heap"} <= set(post.data_vars)
    assert json.loads(post.attrs["joint_experiments"]) == ["outlet_35mm", "heap"]
    assert "prior_data_check" in post.attrs and json.loads(post.attrs["joint_checks"])
    for f in ("posterior.surrogate.json", "posterior.joint.outlet_35mm.surrogate.json",
              "posterior.joint.heap.surrogate.json"):
        assert (out.parent / f).is_file()
    mu0 = np.asarray(post["mu0"]).ravel()
    assert abs(float(np.median(mu0)) - 0.4) < 0.1 and float(np.std(mu0)) < 0.08  # the prior's sd is 0.22
    assert post["rate_model__heap"].attrs["units"] == "degree" and post["rate_model__outlet_35mm"].attrs["units"] == "kg s-1"
    heap_pred = np.asarray(post["rate_model__heap"]).ravel()
    assert math.isclose(float(np.median(heap_pred)), float(idata.observed_data["rate__heap"].values[0]), abs_tol=1.0)


def test_analyse_and_report_run_on_the_joint_posterior(joint_fit):
    """`bayescal analyse` and `bayescal report` on the joint posterior (~35 s: the figures): each experiment's
    own analysis (the heap's of its angle), and the report of the joint file with both experiments."""
    joint, out, _, _ = joint_fit
    analysis = joint.parent / "analysis"
    assert main(["analyse", str(out), "--out", str(analysis), "--n-base", "64", "-q"]) == 0
    assert json.loads((analysis / "heap" / "analysis.json").read_text())["experiment"] == "heap"
    assert set(json.loads((analysis / "joint_analysis.json").read_text())["experiments"]) == {"outlet_35mm", "heap"}
    report = joint.parent / "report" / "report.html"
    assert main(["report", str(joint), "--posterior", str(out), "--out", str(report), "--analysis", str(analysis),
                 "-q"]) == 0
    page = report.read_text()
    assert 'id="heap-analysis"' in page and 'id="outlet_35mm-analysis"' in page


def test_the_shipped_joint_file_waits_for_the_heap_campaign(tmp_path, capsys):
    """experiments/proppant_column_heap.toml: the column and the heap over the same parameters; `bayescal fit`
    on it without the heap's campaign is one line naming the command that makes it, before any surrogate."""
    from bayescal.joint.config import is_joint_file, load_joint

    path = EXPERIMENTS / "proppant_column_heap.toml"
    assert is_joint_file(path)
    cfg = load_joint(path)
    assert cfg.keys == ["proppant_column", "proppant_heap"] and not cfg.shared
    heap = cfg.experiments[1]
    if heap.store_path().exists():
        pytest.skip("the heap's campaign exists")
    capsys.readouterr()
    assert main(["fit", str(path), "--out", str(tmp_path / "posterior.nc")]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and "proppant_heap" in err and "bayescal design" in err
    assert "surrogate" not in captured.out + captured.err and not (tmp_path / "posterior.nc").exists()


def test_design_status_says_the_measured_quantity(campaigns, capsys):
    """`bayescal design --status` on the heap stand-in's campaign: its runs' values are angles in deg."""
    capsys.readouterr()
    assert main(["design", str(campaigns / "heap.toml"), "--status"]) == 0
    out = capsys.readouterr().out
    assert "heap_angle: " in out and " deg (mean " in out and "kg/s" not in out


def test_the_heap_alone_through_bayescal_fit(campaigns):
    """`bayescal fit` on the heap stand-in's experiment: a single fit whose measured quantity is the angle (the
    posterior says so, in degrees); mu0 is pinned, rho (angle ~ rho^0) stays its prior."""
    from bayescal.inference.netcdf import read_idata

    out = campaigns / "heap_alone" / "posterior.nc"
    assert main(["fit", str(campaigns / "heap.toml"), "--out", str(out), "-q"]) in (0, 1)
    idata = read_idata(out)
    post = idata.posterior
    assert post.attrs["measurement_quantity"] == "heap_angle" and post.attrs["measurement_unit"] == "deg"
    assert post["rate_model"].attrs["units"] == "degree" and idata.observed_data["rate"].attrs["units"] == "degree"
    assert abs(float(post["mu0"].median()) - 0.4) < 0.1
    rho = np.asarray(post["rho"]).ravel()
    assert float(np.std(rho)) > 0.8 * 4000 / math.sqrt(12)  # uniform on [1500, 5500]: the heap says nothing of rho


def test_a_silo_runs_value_is_the_measured_quantity_when_it_is_not_the_rate(monkeypatch):
    """The silo path of DemSimulator too records the experiment's measured quantity (read from the run's summary)
    as the run's value when it is not the rate; a summary without it fails the run with the reason (run_silo
    replaced by a stand-in: no DEM run)."""
    from types import SimpleNamespace

    import dem.silo
    from bayescal.campaign.runner import DemSimulator

    summary = {"scenario": "silo", "custom": {"height_m": 0.031}}
    fake = SimpleNamespace(status="ok", rate_kg_s=0.5, rate_stderr_kg_s=0.01, times_s=[0.0, 1.0],
                           mass_in_silo_kg=[1.0, 0.5], wall_s=1.0, reason="", summary=summary)
    monkeypatch.setattr(dem.silo, "run_silo", lambda *a, **k: fake)
    params = {"mu0": 0.3, "mur": 0.01, "rho": 2000.0, "cr": 0.5}
    exp = experiment_from_dict(heap_doc(SILO, quantity="summary:custom.height_m", value=0.03, sigma=0.001, unit="m"))
    assert exp.dem_scenario == "silo"
    out = DemSimulator(exp)(params, seed=1)
    assert (out.status, out.rate_kg_s, out.rate_stderr_kg_s) == ("ok", 0.031, None)
    exp = experiment_from_dict(heap_doc(SILO, quantity="summary:custom.missing", value=0.03, sigma=0.001))
    out = DemSimulator(exp)(params, seed=1)
    assert out.status == "failed" and "custom.missing" in out.reason and out.rate_kg_s is None
    rate = experiment_from_dict(heap_doc(SILO, rate_kg_s=0.47, sigma_kg_s=0.02))
    out = DemSimulator(rate)(params, seed=1)
    assert (out.status, out.rate_kg_s, out.rate_stderr_kg_s) == ("ok", 0.5, 0.01)


def test_a_command_simulator_refuses_a_quantity_it_cannot_give(tmp_path):
    """The command simulator fits a rate to its mass-time output: an experiment measuring a heap angle with it is
    refused by its check, before any run, in one line naming the field."""
    from bayescal.campaign.runner import resolve_simulator
    from bayescal.errors import SimulatorError

    doc = {"experiment": {"name": "cmd_heap"},
           "simulator": {"name": "command", "options": {"command": ["true"], "output": "mass.csv"}},
           "parameters": {"mu0": {"low": 0.05, "high": 0.8}},
           "measurement": {"quantity": "heap_angle", "value": 30.0, "sigma": 1.0}, "design": {"n": 2}}
    exp = experiment_from_dict(doc, base_dir=tmp_path)
    with pytest.raises(SimulatorError) as e:
        resolve_simulator("command", exp).check()
    assert "measurement.quantity" in str(e.value) and "\n" not in str(e.value)
