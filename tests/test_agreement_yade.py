"""The YADE agreement study's pieces without its long runs (studies/agreement_yade, issue 31 item 1): the YADE
input built from our insertion holds the same grains (and YADE itself loads them: skipped, saying why, without
`yade` on PATH), the DEM config's values land in YADE's (E, ks/kn, friction angle, damping, dt), a config
YADE's ball model cannot run is refused, and the analysis pairs the two codes by seed."""

from __future__ import annotations

import ast
import json
import math
import shutil
import subprocess

import numpy as np
import pytest

from dem.output import write_mass_time_csv, write_summary_json
from dem.silo import inserted_grains
from studies.agreement_yade import analyse, study

yade_missing = pytest.mark.skipif(shutil.which("yade") is None,
                                  reason="yade is not on PATH (Debian / Ubuntu: apt-get install yade)")


def run_of(runs, name):
    return next(r for r in runs if r.name == name)


def constants(script: str) -> dict:
    """The filled script's top-level NAME = literal assignments."""
    out = {}
    for node in ast.parse(script).body:
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            try:
                out[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    return out


def script_function(script: str, name: str, namespace: dict):
    """The script's function `name`, defined in `namespace` (the script's constants), without YADE."""
    fn = next(n for n in ast.parse(script).body if isinstance(n, ast.FunctionDef) and n.name == name)
    exec(compile(ast.Module([fn], []), "silo.py", "exec"), namespace)
    return namespace[name]


def test_the_yade_input_holds_our_insertion_at_the_seed(tmp_path, monkeypatch):
    doc, runs = study.load_study()
    run = run_of(runs, "smoke-f10_d0p2-yade-s1")
    cfg = study.ours_config(doc, run)
    values = study.write_yade_input(doc, run, cfg, tmp_path)
    radii, centres = inserted_grains(cfg, 1)
    script = (tmp_path / "silo.py").read_text()
    c = constants(script)
    assert (c["READ_GRAINS"], c["GRAINS"], c["SEED"]) == (1, 1000, 1) == (values["read_grains"], radii.size, run.seed)
    # what the script itself reads: the same count, radii and centres (to the digit), in the same order
    monkeypatch.chdir(tmp_path)
    read = script_function(script, "read_grains", dict(c))()
    assert len(read) == 1000
    np.testing.assert_array_equal(np.array([r for _, r in read]), radii)
    np.testing.assert_array_equal(np.array([p for p, _ in read]), centres)
    # another seed is another fill
    other = inserted_grains(cfg, 2)[1]
    assert not np.allclose(other, centres)


def test_the_dem_config_values_are_yades(tmp_path):
    doc, runs = study.load_study()
    for name, angle_deg, damping in (("main-f10_d0p2-yade-s1", 10.0, 0.2), ("main-f20_d0p2-yade-s3", 20.0, 0.2),
                                     ("main-f10_d0p4-yade-s2", 10.0, 0.4)):
        run = run_of(runs, name)
        cfg = study.ours_config(doc, run)
        v = study.yade_values(doc, run, cfg)
        # FrictMat(young, poisson = ks/kn) of both materials, frictionAngle = atan(FRICTION) of both pairs
        assert (v["youngs_modulus_pa"], v["wall_youngs_modulus_pa"]) == (2.5e7, 2.5e7)
        assert (v["stiffness_ratio"], v["wall_stiffness_ratio"]) == (0.25, 0.25)
        assert math.degrees(math.atan(v["friction"])) == pytest.approx(angle_deg, abs=1e-12)
        assert math.degrees(math.atan(v["wall_friction"])) == pytest.approx(angle_deg, abs=1e-12)
        assert v["damping"] == damping == cfg.contact.nonviscous_damping
        assert v["dt_s"] == 6.25e-6 == cfg.run.dt_s
        # ours runs the same model, steps and record
        assert (cfg.contact.model, cfg.contact.wall_stiffness) == ("linear_cundall_strack", "yade_facet")
        assert cfg.particle_particle.static_friction == v["friction"] and cfg.particles.count == v["grains"] == 8000
        assert round(cfg.settle.time_s / cfg.run.dt_s) == v["settle_steps"] == 32000
        assert round(cfg.discharge.max_time_s / cfg.run.dt_s) == v["discharge_steps"] == 72000
        assert 1.0 / (cfg.discharge.record_hz * cfg.run.dt_s) == pytest.approx(v["record_steps"]) == 800
        assert (v["facet_segments"], v["box_top_m"], v["floor_z_m"]) == (128, 0.09, -0.03)
        assert v["hopper_height_m"] == pytest.approx(0.0375 / math.tan(math.radians(60.0)))
    # a config outside YADE's ball model is refused, saying what
    doc["sets"]["f10_d0p2"]["particle_particle.rolling_friction"] = 0.01
    doc["ours"]["contact.rolling_model"] = "cdt"
    run = run_of(runs, "main-f10_d0p2-yade-s1")
    with pytest.raises(SystemExit, match=r"ball model cannot run this config: contact\.rolling_model = 'cdt' "
                                         r"\(YADE: 'none'\); particle_particle\.rolling_friction = 0\.01"):
        study.yade_values(doc, run, study.ours_config(doc, run))


@yade_missing
def test_yade_loads_our_grains(tmp_path):
    """YADE itself, two steps: at the first sample every grain is above the outlet, so the mass it weighs is
    that of our grains (their count and radii, at the config's density)."""
    doc, runs = study.load_study()
    run = run_of(runs, "smoke-f10_d0p2-yade-s1")
    doc["series"]["smoke"].update(settle_steps=1, discharge_steps=1, sample_steps=1, window_s=[0.0, 6e-6])
    cfg = study.ours_config(doc, run)
    study.write_yade_input(doc, run, cfg, tmp_path)
    subprocess.run(["yade", "-j", "1", "-n", "-x", "silo.py"], cwd=tmp_path, check=True, capture_output=True,
                   timeout=120)
    radii = inserted_grains(cfg, 1)[0]
    mass_kg = np.loadtxt(tmp_path / "mass.csv", delimiter=",", skiprows=1)[1]
    assert mass_kg == pytest.approx(float(np.sum(4.0 / 3.0 * np.pi * radii ** 3)) * 2500.0, rel=1e-6)
    assert json.loads((tmp_path / "yade.json").read_text())["yade"]["grains"] == 1000
    assert study.yade_version().startswith("Yade version: 2023")


STUDY_TOML = '''
[study]
base_config = "BASE"
default_series = ["s"]
facet_segments = 128
[ours]
[sets.a]
label = "set a"
[series.s]
sets = ["a"]
particles = 100
settle_steps = 10
discharge_steps = 100
sample_steps = 10
window_s = [0.1, 0.5]
seeds = [1, 2, 3]
'''


def test_analyse_pairs_the_codes_by_seed(tmp_path, monkeypatch):
    monkeypatch.setattr(study, "RUNS", tmp_path / "runs")
    toml = tmp_path / "study.toml"
    toml.write_text(STUDY_TOML.replace("BASE", str(study.STUDY.parent / "../../experiments/silo-8k.toml")))
    doc, runs = study.load_study(toml)
    t = np.linspace(0.0, 0.6, 61)
    yade = {1: 0.20, 2: 0.22}  # seed 3 of YADE not done: ours' seed 3 has no pair
    ours = {1: 0.204, 2: 0.2178, 3: 0.3}
    for code, rates in (("yade", yade), ("ours", ours)):
        for seed, rate in rates.items():
            folder = run_of(runs, f"s-a-{code}-s{seed}").folder
            folder.mkdir(parents=True)
            mass = 0.3 - rate * t
            write_mass_time_csv(folder / "mass_time.csv", t, mass, mass[0] - mass)
            write_summary_json(folder / "summary.json", {"status": "ok", "reason": "", "wall_s": 1.0})
    assert analyse.analyse(doc, runs, tmp_path) == 0
    row = json.loads((tmp_path / "results.json").read_text())["series"]["s"]["rows"][0]
    p = row["paired"]
    assert p["seeds"] == [1, 2] and p["rel_diffs"] == pytest.approx([0.02, -0.01])
    assert p["rel_diff"] == pytest.approx(0.005) and p["rel_diff_se"] == pytest.approx(0.015)
    assert p["within_target"] is True and p["beyond_scatter"] is False
    assert row["ours"]["n"] == 3 and row["ours"]["mean_kg_s"] == pytest.approx((0.204 + 0.2178 + 0.3) / 3)
    assert row["yade"]["se_kg_s"] == pytest.approx(0.01) and row["yade"]["se_target_met"] is False
    md = (tmp_path / "results.md").read_text()
    assert "| set a | 0.2100 ± 0.0100 | 2 | 0.2406 ± 0.0300 | 3 | +0.50 % ± 1.50 % | 2 | yes | no | **no**, **no** |" in md
    assert "- s: 1 pending" in md  # YADE's seed 3
