"""Simulator plug-ins (issue 12 items 1-2): the [simulator] table and its one-line errors, the entry-point
registry, the command simulator driven by a fake command (a small Python script standing in for LIGGGHTS or
YADE), the LIGGGHTS preset's filled deck, the hopper mesh, and the plug-in example of docs/simulators.md."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from bayescal.campaign.command import CommandSimulator, fill, placeholders
from bayescal.campaign.liggghts import CALIBRATABLE, LiggghtsSimulator, deck_text, insert_seed
from bayescal.campaign.runner import DemSimulator, execute_run, registered_simulators, resolve_simulator
from bayescal.campaign.store import CampaignStore
from bayescal.cli import main
from bayescal.errors import ExperimentConfigError, SimulatorError
from bayescal.experiment.config import experiment_from_dict, load_experiment
from dem.stl import hopper_triangles, stl_text

REPO = Path(__file__).resolve().parents[2]

# A stand-in for a DEM code: reads the filled input (key = value lines), writes the mass above the outlet
# at 50 Hz falling at rate = 1e-4 * density * (1 - 0.5 friction) kg/s (exactly linear: the fit must return it),
# and a summary JSON with a further observable. Exit status and sleep on request, for the failure paths.
FAKE = '''
import json, sys, time
v = dict(line.split(" = ") for line in open(sys.argv[1]).read().splitlines() if " = " in line)
if float(v.get("sleep_s", 0)):
    time.sleep(float(v["sleep_s"]))
if int(v.get("exit", 0)):
    print("ERROR: the fake code gave up")
    sys.exit(int(v["exit"]))
rate = 1e-4 * float(v["density"]) * (1 - 0.5 * float(v["friction"]))
with open("mass.csv", "w") as f:
    f.write("time_ms,mass_g\\n")
    for k in range(51):
        t = k / 50
        f.write(f"{1e3 * t},{1e3 * max(0.0, 0.5 - rate * t)}\\n")
json.dump({"bed_height_m": 0.01 * float(v["seed"]) / (1 + float(v["seed"]))}, open("summary.json", "w"))
print("fake code 1.0")
'''

TEMPLATE = """# fake input, {{braces}} kept
friction = {friction}
density = {density}
seed = {seed}
threads = {threads}
sleep_s = {sleep_s}
exit = {exit}
"""


@pytest.fixture(autouse=True)
def scratch(tmp_path, monkeypatch) -> Path:
    """The runs' scratch folders (tempfile's) under the test's folder: a failed run keeps its folder."""
    folder = tmp_path / "scratch"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def fake_rate(p: dict) -> float:
    return 1e-4 * p["density"] * (1 - 0.5 * p["friction"])


def command_experiment(tmp_path: Path, values: str = "sleep_s = 0\nexit = 0", extra: str = "",
                       template: str = TEMPLATE, params: str = "") -> Path:
    (tmp_path / "fake.py").write_text(FAKE)
    (tmp_path / "in.fake").write_text(template)
    p = tmp_path / "cmd.toml"
    p.write_text(f'''
[experiment]
name = "cmd"

[simulator]
name = "command"
{extra}

[simulator.options]
command = [{json.dumps(sys.executable)}, "{tmp_path / 'fake.py'}", "in.txt"]
templates = {{"in.txt" = "in.fake"}}
summary_file = "summary.json"
version = "fake code 1.0"
values = {{{", ".join(values.splitlines())}}}

[parameters.friction]
low = 0.1
high = 0.6
{params}
[parameters.density]
low = 1500.0
high = 3000.0

[measurement]
rate_kg_s = 0.2
sigma_kg_s = 0.01

[design]
n = 4
seed = 3

[fit]
walkers = 16
''')
    return p


# ---- the [simulator] table ---------------------------------------------------------------------------
def test_the_shipped_campaign_hash_is_unchanged():
    assert load_experiment(REPO / "experiments/proppant_silo.toml").config_hash() == "36482f47861db73e"


def test_another_simulator_takes_parameters_without_dem_field_and_round_trips(tmp_path):
    exp = load_experiment(command_experiment(tmp_path))
    assert not exp.uses_dem and [p.dem_field for p in exp.parameters] == [None, None]
    assert exp.simulator.base_dir == str(tmp_path)
    again = experiment_from_dict(exp.to_dict())  # what a campaign store keeps and reads back
    assert again.config_hash() == exp.config_hash() and again.simulator == exp.simulator
    # the options are part of the identity, the timeout is not
    other = command_experiment(tmp_path, values="sleep_s = 0\nexit = 0\nunused = 1")
    assert load_experiment(other).config_hash() != exp.config_hash()
    slower = command_experiment(tmp_path, extra="timeout_s = 5")
    assert load_experiment(slower).config_hash() == exp.config_hash()


@pytest.mark.parametrize("edit,field", [
    (lambda t: t.replace("[parameters.density]", '[parameters.density]\ndem_field = "particles.density_kg_m3"'),
     "parameters.density.dem_field"),
    (lambda t: t.replace("[parameters.density]", "[parameters.density]\nwall_value = 0.3"), "parameters.density.wall_value"),
    (lambda t: t.replace("[parameters.density]", "[parameters.density]\ntie_wall = true"), "parameters.density.tie_wall"),
    (lambda t: t.replace("[simulator]", '[dem]\nconfig = "tiny-silo.toml"\n\n[simulator]'), "dem.config"),
    (lambda t: t.replace('name = "command"', 'name = "not a name!"'), "simulator.name"),
    (lambda t: t.replace('name = "command"', 'name = "dem"'), "simulator.options"),
    (lambda t: t.replace('name = "command"', 'name = "command"\ntimeout_s = -1'), "simulator.timeout_s"),
])
def test_dem_only_fields_with_another_simulator_are_one_line_errors(tmp_path, edit, field):
    p = command_experiment(tmp_path)
    p.write_text(edit(p.read_text()))
    with pytest.raises(ExperimentConfigError) as e:
        load_experiment(p)
    msg = str(e.value)
    assert field in msg and "\n" not in msg and msg.startswith(str(p)), msg


def test_the_builtin_dem_still_needs_dem_field(tmp_path):
    from bayescal_helpers import experiment_text

    p = tmp_path / "e.toml"
    p.write_text(experiment_text().replace('dem_field = "particle_particle.restitution"\n', ""))
    with pytest.raises(ExperimentConfigError, match=r"parameters\.cr\.dem_field is missing: required with the built-in DEM"):
        load_experiment(p)


# ---- the registry ------------------------------------------------------------------------------------
def test_entry_points_register_the_builtin_simulators(toy_experiment, tmp_path):
    known = registered_simulators()
    assert {"dem", "command", "liggghts", "yade"} <= set(known)
    assert isinstance(resolve_simulator("dem", toy_experiment), DemSimulator)
    assert isinstance(resolve_simulator("command", load_experiment(command_experiment(tmp_path))), CommandSimulator)
    with pytest.raises(SimulatorError, match=r"'nosuch' is not registered in the entry-point group bayescal\.simulators "
                                             r"\(registered: .*dem.*\)"):
        resolve_simulator("nosuch", toy_experiment)


# ---- templates ---------------------------------------------------------------------------------------
def test_fill_names_an_unknown_placeholder_and_its_line():
    assert fill("a = {x}\nb = {{literal}}", {"x": 1.5}, "t") == "a = 1.5\nb = {literal}"
    assert placeholders("a = {x}\nb = {{y}} {z}") == {"x", "z"}
    with pytest.raises(SimulatorError) as e:
        fill("a = {x}\nb = {frictoin}\n", {"x": 1, "friction": 2}, "simulator.options.templates.in.txt")
    msg = str(e.value)
    assert msg.startswith("simulator.options.templates.in.txt: unknown placeholder {frictoin} (line 2); known: friction, x")
    assert "\n" not in msg
    with pytest.raises(SimulatorError, match="not a valid template"):
        fill("a = {x", {"x": 1}, "t")


def test_check_catches_a_bad_template_an_unused_parameter_and_a_missing_program(tmp_path):
    exp = load_experiment(command_experiment(tmp_path, template=TEMPLATE.replace("{friction}", "{frictoin}")))
    with pytest.raises(SimulatorError, match=r"cmd\.toml: simulator\.options\.templates\.in\.txt: unknown placeholder "
                                             r"\{frictoin\} \(line 2\)"):
        CommandSimulator(exp).check()
    exp = load_experiment(command_experiment(tmp_path, template=TEMPLATE.replace("{friction}", "0.3")))
    with pytest.raises(SimulatorError, match="parameters.friction is no placeholder of the templates or the command"):
        CommandSimulator(exp).check()
    p = command_experiment(tmp_path)
    p.write_text(p.read_text().replace(json.dumps(sys.executable), '"no-such-program-xyz"'))
    with pytest.raises(SimulatorError, match="program 'no-such-program-xyz' not found on PATH"):
        CommandSimulator(load_experiment(p)).check()
    p.write_text(p.read_text().replace('"in.fake"', '"missing.fake"'))
    with pytest.raises(SimulatorError, match=r"simulator\.options\.templates\.in\.txt: cannot read the template"):
        CommandSimulator(load_experiment(p))
    p = command_experiment(tmp_path, values="sleep_s = 0\nexit = 0\nfriction = 0.3")
    with pytest.raises(SimulatorError, match="simulator.options.values.friction is not allowed: parameters.friction"):
        CommandSimulator(load_experiment(p))


# ---- the command simulator end to end ----------------------------------------------------------------
def test_a_fake_command_campaign_runs_through_bayescal_design(tmp_path, scratch):
    cfg = command_experiment(tmp_path)
    assert main(["-q", "design", str(cfg), "--workers", "1", "--no-progress"]) == 0
    with CampaignStore.open(tmp_path / "cmd_campaign.sqlite", read_only=True) as st:
        assert st.meta()["simulator"] == "command"
        runs = st.runs("done")
        summaries = {i: json.loads(s) for i, s in st._q("SELECT run_id, summary FROM runs")}
    assert len(runs) == 4
    for r in runs:
        assert r.rate_kg_s == pytest.approx(fake_rate(r.params), rel=1e-9)  # a linear record: the exact slope
        assert r.dem_version == "fake code 1.0"
        summary = summaries[r.run_id]
        assert summary["bed_height_m"] > 0  # the command's own observable, for [observables] summary:KEY
        assert summary["simulator"]["values"]["seed"] == r.seed
        assert summary["simulator"]["fit"]["window"] == "20%-80% of the mass change"
    assert not list(scratch.iterdir())  # done runs leave no scratch folder
    # a campaign without dem_field exports (netCDF attributes cannot be None)
    assert main(["export", str(tmp_path / "cmd_campaign.sqlite"), "--netcdf", str(tmp_path / "runs.nc")]) == 0


def test_failed_and_timed_out_commands_are_failed_runs_that_keep_their_folder(tmp_path):
    params = {"friction": 0.3, "density": 2000.0}
    failing = CommandSimulator(load_experiment(command_experiment(tmp_path, values="sleep_s = 0\nexit = 3")))
    out = execute_run(failing, params, 1)
    assert out.status == "failed" and out.reason.startswith(Path(sys.executable).name + " exited with status 3: "
                                                            "ERROR: the fake code gave up; run folder kept: ")
    folder = Path(out.reason.rsplit("run folder kept: ", 1)[1])
    assert (folder / "in.txt").read_text().startswith("# fake input, {braces} kept\nfriction = 0.3\n")
    slow = CommandSimulator(load_experiment(command_experiment(tmp_path, values="sleep_s = 30\nexit = 0",
                                                               extra="timeout_s = 1")))
    out = execute_run(slow, params, 1)
    assert out.status == "failed" and "ran past the timeout of 1 s" in out.reason


def test_a_missing_program_stops_design_before_the_campaign_is_made(tmp_path, capsys):
    cfg = command_experiment(tmp_path)
    cfg.write_text(cfg.read_text().replace(json.dumps(sys.executable), '"no-such-program-xyz"'))
    assert main(["design", str(cfg), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no-such-program-xyz' not found on PATH" in err[0]
    assert not (tmp_path / "cmd_campaign.sqlite").exists()


# ---- the LIGGGHTS preset (no LIGGGHTS needed) -----------------------------------------------------------
def liggghts_experiment(tmp_path: Path, params: tuple[str, ...] = ("friction", "density_kg_m3"), options: str = "") -> Path:
    boxes = {"friction": (0.1, 0.6), "density_kg_m3": (1500.0, 3000.0), "mu0": (0.1, 0.6)}
    tables = "\n".join(f"[parameters.{n}]\nlow = {boxes[n][0]}\nhigh = {boxes[n][1]}\n" for n in params)
    p = tmp_path / "lig.toml"
    p.write_text(f'[experiment]\nname = "lig"\n\n[simulator]\nname = "liggghts"\n\n[simulator.options]\n'
                 f'grains = 1000\ndiameter_m = 0.004\n{options}\n\n{tables}\n'
                 f'[measurement]\nrate_kg_s = 0.3\nsigma_kg_s = 0.02\n\n[fit]\nwalkers = 16\n')
    return p


def test_the_liggghts_deck_fills_completely_with_derived_steps_and_a_prime_seed(tmp_path):
    sim = LiggghtsSimulator(load_experiment(liggghts_experiment(tmp_path, options="record_hz = 100")))
    values = sim.run_values({"friction": 0.4, "density_kg_m3": 2000.0}, 7, 1)
    deck = fill(deck_text(), values, "deck")
    assert not [ln for ln in deck.splitlines() if "{" in ln and not ln.startswith("#")]
    assert "coefficientFriction peratomtypepair 2 0.4 0.25 0.25 0.25" in deck
    assert "density constant 2000.0 radius constant 0.002" in deck and "particles_in_region 1000" in deck
    assert set(placeholders(deck_text())) <= set(values)
    dt, rec = values["dt_s"], values["record_steps"]
    assert rec * dt == pytest.approx(0.01, rel=0.05)  # 100 Hz
    assert values["settle_steps"] % rec == 0 and values["discharge_steps"] % rec == 0
    assert values["settle_steps"] * dt >= 0.2 and values["discharge_steps"] * dt >= 0.3
    seed = values["insert_seed"]
    assert seed > 10000 and all(seed % k for k in range(2, int(seed ** 0.5) + 1)) and insert_seed(7) == seed
    assert sim.argv(values) == ["liggghts", "-in", "in.silo", "-echo", "none", "-log", "log.liggghts"]
    assert sim.argv({**values, "threads": 2})[:3] == ["mpirun", "-np", "2"]
    assert sim.spec.files["cone.stl"] == stl_text(hopper_triangles(0.110, 0.035, 60.0))


def test_liggghts_preset_errors_name_the_field(tmp_path):
    with pytest.raises(SimulatorError, match=r"parameters\.mu0: the LIGGGHTS deck has no value 'mu0'; name the parameter "
                                             r"after one of friction, "):
        LiggghtsSimulator(load_experiment(liggghts_experiment(tmp_path, params=("mu0",))))
    with pytest.raises(SimulatorError, match="simulator.options.friction is not allowed: parameters.friction calibrates it"):
        LiggghtsSimulator(load_experiment(liggghts_experiment(tmp_path, options="friction = 0.3")))
    bad = liggghts_experiment(tmp_path)
    bad.write_text(bad.read_text().replace("grains = 1000", "grains = 0"))
    with pytest.raises(SimulatorError, match=r"lig\.toml: simulator\.options\.grains = 0 is out of range"):
        LiggghtsSimulator(load_experiment(bad))
    with pytest.raises(SimulatorError, match=r"simulator\.options\.binary: 'no-liggghts-here' not found on PATH; install "
                                             r"LIGGGHTS 3\.8 \(Debian / Ubuntu: apt-get install liggghts\)"):
        LiggghtsSimulator(load_experiment(liggghts_experiment(tmp_path, options='binary = "no-liggghts-here"'))).check()
    assert set(CALIBRATABLE) >= {"friction", "rolling_friction", "restitution", "density_kg_m3"}


def test_the_example_liggghts_experiment_loads_and_calibrates_deck_values():
    exp = load_experiment(REPO / "experiments/liggghts_silo.toml")
    sim = LiggghtsSimulator(exp)
    assert exp.names == ["friction", "rolling_friction", "density_kg_m3"] and sim.spec.values["grains"] == 4000


def test_the_bench_cone_script_writes_the_package_mesh(tmp_path):
    out = subprocess.run([sys.executable, str(REPO / "bench/liggghts/make_cone_stl.py"), "--out", str(tmp_path / "c.stl")],
                         capture_output=True, text=True, check=True)
    assert (tmp_path / "c.stl").read_text() == stl_text(hopper_triangles(0.110, 0.035, 60.0))
    assert "256 triangles, hopper height 0.0216506 m" in out.stdout


# ---- the plug-in example of docs/simulators.md -------------------------------------------------------
def test_the_docs_plugin_example_runs_a_campaign(tmp_path, monkeypatch):
    page = (REPO / "docs/simulators.md").read_text()
    blocks = dict(re.findall(r"<!-- example:(\S+) -->\n```\w*\n(.*?)```", page, re.S))
    (tmp_path / "my_silo.py").write_text(blocks["my_silo.py"])
    (tmp_path / "my_silo.toml").write_text(blocks["my_silo.toml"])
    monkeypatch.syspath_prepend(str(tmp_path))
    assert main(["-q", "design", str(tmp_path / "my_silo.toml"), "--workers", "1", "--no-progress"]) == 0
    with CampaignStore.open(tmp_path / "my_silo_campaign.sqlite", read_only=True) as st:
        rates = np.array([r.rate_kg_s for r in st.runs("done")])
    assert len(rates) == 8 and np.all((rates > 0.1) & (rates < 1.0))
