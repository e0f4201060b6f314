"""The YADE preset without YADE (issue 31 item 3): the shipped script filled from a run's values (numbers only,
each calibrated parameter where docs/simulators.md says), the derived step, the command line, the one-line
errors (restitution, rolling friction and a Poisson ratio refused: the ball model has none), the recorded
contact conventions, and one run through a stand-in `yade` that writes the script's two files."""

from __future__ import annotations

import ast
import json
import math
import re
import sys
import tomllib
from pathlib import Path

import pytest

from bayescal.campaign import conventions as cc
from bayescal.campaign.command import fill, placeholders
from bayescal.campaign.yade import CALIBRATABLE, REFUSED, YadeSimulator, pwave_time_step_s, script_text
from bayescal.errors import SimulatorError
from bayescal.experiment.config import load_experiment

REPO = Path(__file__).resolve().parents[2]
BOXES = {"friction": (0.1, 0.6), "density_kg_m3": (1500.0, 3000.0), "mu0": (0.1, 0.6), "restitution": (0.3, 0.9),
         "poisson_ratio": (0.2, 0.3), "rolling_friction": (0.0, 0.1), "damping": (0.1, 0.4)}


def yade_experiment(tmp_path: Path, params: tuple[str, ...] = ("friction", "density_kg_m3"), options: str = "") -> Path:
    tables = "\n".join(f"[parameters.{n}]\nlow = {BOXES[n][0]}\nhigh = {BOXES[n][1]}\n" for n in params)
    p = tmp_path / "yd.toml"
    p.write_text(f'[experiment]\nname = "yd"\n\n[simulator]\nname = "yade"\n\n[simulator.options]\n'
                 f'grains = 400\ndiameter_m = 0.004\ncylinder_diameter_m = 0.05\noutlet_diameter_m = 0.024\n'
                 f'youngs_modulus_pa = 1e6\n{options}\n\n{tables}\n'
                 f'[measurement]\nrate_kg_s = 0.05\nsigma_kg_s = 0.005\n\n[fit]\nwalkers = 16\n')
    return p


def constants(script: str) -> dict[str, object]:
    """The script's top-level NAME = literal assignments (the filled values)."""
    out = {}
    for node in ast.parse(script).body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            try:
                out[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    return out


def test_the_yade_script_fills_with_numbers_only_and_each_parameter_where_documented(tmp_path):
    sim = YadeSimulator(load_experiment(yade_experiment(tmp_path, params=("friction", "density_kg_m3", "damping"),
                                                        options="record_hz = 100")))
    values = sim.run_values({"friction": 0.4, "density_kg_m3": 2000.0, "damping": 0.3}, 7, 1)
    assert set(placeholders(script_text())) <= set(values)
    script = fill(script_text(), values, "script")
    code = "\n".join(ln for ln in script.splitlines() if not ln.lstrip().startswith("#"))
    assert "{" not in code and "}" not in code  # the script's code has no braces of its own: every one was a value
    c = constants(script)
    slots = [ln.split(" = ")[0] for ln in script_text().splitlines() if re.match(r"[A-Z0-9_]+ = \{\w+\}", ln)]
    assert len(slots) == 24 and all(type(c[n]) in (int, float) for n in slots)  # numbers, nothing else
    assert (c["FRICTION"], c["DENSITY_KG_M3"], c["DAMPING"], c["SEED"], c["GRAINS"]) == (0.4, 2000.0, 0.3, 7, 400)
    assert c["READ_GRAINS"] == 0  # the preset's runs place their grains from the seed
    assert (c["YOUNGS_MODULUS_PA"], c["STIFFNESS_RATIO"], c["WALL_FRICTION"]) == (1e6, 0.25, 0.25)
    assert c["RADIUS_M"] == 0.002 and c["OUTLET_RADIUS_M"] == 0.012 and c["FLOOR_Z_M"] == -0.03
    assert c["HOPPER_HEIGHT_M"] == pytest.approx(0.013 / math.tan(math.radians(60.0)))
    # where each one goes: FrictMat(young, poisson = ks/kn, density, frictionAngle = atan(mu)), the pair's
    # friction by the MatchMaker, NewtonIntegrator(damping)
    assert "FrictMat(young=YOUNGS_MODULUS_PA, poisson=STIFFNESS_RATIO, density=DENSITY_KG_M3,\n" \
           "                                        frictionAngle=math.atan(FRICTION)" in script
    assert "(grain_mat, wall_mat, math.atan(WALL_FRICTION))" in script
    assert "NewtonIntegrator(damping=DAMPING, gravity=(0.0, 0.0, -9.81))" in script
    assert "Law2_ScGeom_FrictPhys_CundallStrack()" in script and "Ig2_Facet_Sphere_ScGeom()" in script
    dt, rec = values["dt_s"], values["record_steps"]
    assert dt == pytest.approx(0.5 * 0.002 * math.sqrt(2000.0 / 1e6)) == 0.5 * pwave_time_step_s(0.002, 2000.0, 1e6)
    assert rec * dt == pytest.approx(0.01, rel=0.05)  # 100 Hz
    assert values["settle_steps"] % rec == 0 and values["discharge_steps"] % rec == 0
    assert values["settle_steps"] * dt >= 0.2 and values["discharge_steps"] * dt >= 0.3
    assert sim.argv(values) == ["yade", "-j", "1", "-n", "-x", "silo.py"]
    assert sim.argv({**values, "threads": 2})[:3] == ["yade", "-j", "2"]
    assert sim.spec.summary_file == "yade.json" and sim.spec.output == "mass.csv"


def test_yade_preset_errors_name_the_field_and_refuse_what_the_ball_model_lacks(tmp_path):
    def make(**kw):
        return YadeSimulator(load_experiment(yade_experiment(tmp_path, **kw)))

    with pytest.raises(SimulatorError, match=r"yd\.toml: parameters\.restitution: the YADE ball model \(FrictMat, "
                                             r"Law2_ScGeom_FrictPhys_CundallStrack\) has no restitution: .*calibrate damping$"):
        make(params=("friction", "restitution"))
    with pytest.raises(SimulatorError, match=r"simulator\.options\.restitution: the YADE ball model .* no restitution"):
        make(options="restitution = 0.5")
    with pytest.raises(SimulatorError, match=r"parameters\.rolling_friction: the YADE ball model .* no rolling resistance"):
        make(params=("rolling_friction",))
    with pytest.raises(SimulatorError, match=r"parameters\.poisson_ratio: YADE's FrictMat\.poisson is the stiffness "
                                             r"ratio ks/kn, not a Poisson ratio; name it stiffness_ratio$"):
        make(params=("poisson_ratio",))
    with pytest.raises(SimulatorError, match=r"simulator\.options\.wall_poisson_ratio: .*name it wall_stiffness_ratio$"):
        make(options="wall_poisson_ratio = 0.3")
    with pytest.raises(SimulatorError, match=r"parameters\.mu0: the YADE script has no value 'mu0'; name the parameter "
                                             r"after one of friction, wall_friction, "):
        make(params=("mu0",))
    with pytest.raises(SimulatorError, match="simulator.options.friction is not allowed: parameters.friction calibrates it"):
        make(options="friction = 0.3")
    with pytest.raises(SimulatorError, match=r"simulator\.options\.stiffness_ratio = 1\.5 is out of range"):
        make(options="stiffness_ratio = 1.5")
    with pytest.raises(SimulatorError, match=r"simulator\.options\.outlet_diameter_m = 0\.06 is out of range: must be "
                                             r"< simulator\.options\.cylinder_diameter_m = 0\.05"):
        YadeSimulator(load_experiment(_replace(yade_experiment(tmp_path), "outlet_diameter_m = 0.024",
                                               "outlet_diameter_m = 0.06")))
    with pytest.raises(SimulatorError, match=r"simulator\.options\.binary: 'no-yade-here' not found on PATH; install "
                                             r"YADE \(Debian / Ubuntu: apt-get install yade\)"):
        make(options='binary = "no-yade-here"').check()
    assert set(REFUSED).isdisjoint(CALIBRATABLE) and "restitution" in REFUSED


def _replace(p: Path, old: str, new: str) -> Path:
    p.write_text(p.read_text().replace(old, new))
    return p


def test_the_yade_preset_is_registered_and_records_the_ball_models_conventions(tmp_path):
    eps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"]["bayescal.simulators"]
    assert eps["yade"] == "bayescal.campaign.yade:YadeSimulator"
    exp = load_experiment(yade_experiment(tmp_path))
    conv = cc.simulator_conventions(YadeSimulator(exp), exp)
    assert conv == cc.YADE_BALL == cc.conventions_for("yade", exp)
    assert (conv["model"], conv["wall_stiffness"], conv["rolling_model"]) == ("linear_cundall_strack", "yade_facet", "none")
    # YADE's own forms of the shear spring and the damping's sign (tests/test_yade_conventions.py), which the
    # built-in DEM's linear model computes only when asked, so a calibration with its defaults says it differs
    assert (conv["shear_geometry"], conv["damping_velocity"]) == ("yade_scgeom", "yade")
    ours = cc.dem_conventions({"contact": {"model": "linear_cundall_strack", "wall_stiffness": "yade_facet"}})
    assert [k for k, _, _ in cc.differences(ours, conv)] == ["rolling_model", "shear_geometry", "damping_velocity"]
    assert "shear_geometry 'yade_scgeom', damping_velocity 'yade'" in cc.describe(conv)
    assert "shear_geometry" not in cc.describe(cc.dem_conventions({}))


def test_the_example_yade_experiment_loads():
    exp = load_experiment(REPO / "experiments/yade_silo.toml")
    sim = YadeSimulator(exp)
    assert exp.names == ["friction", "density_kg_m3", "damping"] and sim.spec.values["grains"] == 4000


# A stand-in for yade: checks its command line, runs nothing, writes YADE's banner, the mass record and the summary
FAKE_YADE = '''
import json, sys
assert sys.argv[1:] == ["-j", "1", "-n", "-x", "silo.py"], sys.argv
src = open("silo.py").read()
density = float(src.split("DENSITY_KG_M3 = ")[1].split()[0])
print("Welcome to Yade 2023.02a")
with open("mass.csv", "w") as f:
    f.write("time_s,mass_kg\\n")
    for k in range(1, 21):
        f.write("%g,%g\\n" % (0.01 * k, 0.03 - 2e-5 * density * 0.01 * k))
json.dump(dict(yade=dict(version="2023.02a", unbalanced_force_at_opening=0.01)), open("yade.json", "w"))
'''


def test_a_run_reads_the_record_the_version_and_the_summary(tmp_path):
    fake = tmp_path / "fake_yade"
    fake.write_text(f"#!{sys.executable}\n{FAKE_YADE}")
    fake.chmod(0o755)
    sim = YadeSimulator(load_experiment(yade_experiment(tmp_path, options=f'binary = {json.dumps(str(fake))}')))
    sim.check()
    out = sim({"friction": 0.3, "density_kg_m3": 2000.0}, 5)
    assert out.status == "ok", out.reason
    assert out.rate_kg_s == pytest.approx(0.04) and out.dem_version == "YADE 2023.02a"
    assert out.summary["yade"]["unbalanced_force_at_opening"] == 0.01
    assert out.summary["simulator"]["values"]["friction"] == 0.3
