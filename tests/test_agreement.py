"""The agreement study's plumbing (issue 15 item 2), without LIGGGHTS or a DEM run: each code's mass-time
parser and the shared window fit give a known slope, in.silo's defaults are silo-8k's, and `analyse` on
made-up run folders gives the table and both verdicts."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from bench.liggghts import run_reference
from dem.output import write_mass_time_csv, write_summary_json
from studies import rate_agreement
from studies.agreement import analyse, study

REPO = Path(__file__).resolve().parents[1]
DT = run_reference.DT_S
SAMPLE_STEPS = 2000  # 0.005 s
WINDOW_S = (0.03, 0.10)  # both ends fall on samples


def _above(t_s: np.ndarray, n0: int, grains_per_s: float) -> np.ndarray:
    """Grains above the outlet: n0 until 0.02 s (the start-up the window leaves out), then linear."""
    return n0 - grains_per_s * np.clip(t_s - 0.02, 0.0, None)


def _liggghts_log(case: run_reference.Case, grains_per_s: float) -> str:
    header = "    Step           Time    Atoms         nabove         KinEng            rke "
    lines = ["LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0, compiled 2022-01-26-19:42:32 by buildd, git commit unknown)",
             header]
    for step in range(0, case.settle_steps + 1, case.thermo_steps):
        n = 0 if step == 0 else case.n_particles  # inserted on the first step, after the step-0 row
        lines.append(f"{step:8d} {step * DT:14.8g} {n:8d} {n:14d} 1e-6 1e-7")
    lines += [f"Loop time of 10.5 on 1 procs for {case.settle_steps} steps with {case.n_particles} atoms, x",
              "", "Memory usage per processor = 11.7825 Mbytes", header]
    for step in range(case.settle_steps, case.settle_steps + case.discharge_steps + 1, case.thermo_steps):
        n = round(_above(np.array((step - case.settle_steps) * DT), case.n_particles, grains_per_s).item())
        lines.append(f"{step:8d} {step * DT:14.8g} {case.n_particles:8d} {n:14d} 1e-3 1e-5")
    lines.append(f"Loop time of 20.5 on 1 procs for {case.discharge_steps} steps with {case.n_particles} atoms, x")
    return "\n".join(lines) + "\n"


def test_liggghts_log_and_window_fit_give_the_known_slope():
    # 10 000 grains/s: 50 a sample, so the printed integer counts are exact
    case = run_reference.Case(seed=49979687, n_particles=2000, settle_steps=40000, discharge_steps=40000,
                              thermo_steps=SAMPLE_STEPS, density_kg_m3=3500.0)
    (settle_rows, _), (dis_rows, dis_loop) = run_reference.parse_log(_liggghts_log(case, 10000.0))
    assert dis_loop["steps"] == case.discharge_steps and len(settle_rows) == 21
    t, mass = run_reference.mass_above_outlet(case, dis_rows)
    assert t[0] == 0.0 and mass[0] == pytest.approx(2000 * case.particle_mass_kg)
    fit = run_reference.rate_over_window(t, mass, WINDOW_S)
    assert fit.n_points == 15  # 0.030, 0.035, ..., 0.100: both ends in
    assert fit.rate_kg_s == pytest.approx(10000.0 * 3500.0 * np.pi * 0.003**3 / 6, rel=1e-9)
    assert fit.stderr_kg_s == pytest.approx(0.0, abs=1e-9)


def test_our_mass_time_and_window_fit_give_the_known_slope(tmp_path):
    # our records' times: steps x dt minus the opening's, off by rounding errors either side of the samples
    t = np.array([(80000 + k * SAMPLE_STEPS) * DT - 80000 * DT for k in range(21)])
    assert t[20] > WINDOW_S[1]  # 0.10000000000000003: a plain comparison would drop the window's last sample
    mass = 0.07 - 0.35 * np.clip(t - 0.02, 0.0, None)
    write_mass_time_csv(tmp_path / "mass_time.csv", t, mass, mass[0] - mass)
    t_read, m_read = rate_agreement.read_mass_time(tmp_path / "mass_time.csv")
    fit = run_reference.rate_over_window(t_read, m_read, WINDOW_S)
    assert fit.n_points == 15
    assert fit.rate_kg_s == pytest.approx(0.35, rel=1e-9)


def test_in_silo_defaults_are_silo_8k_and_the_sets_reach_liggghts():
    # the benchmark passes no e_pp / mu_pp / mur_pp: in.silo's index defaults must be silo-8k's values
    from dem.config import load_config

    text = (REPO / "bench" / "liggghts" / "in.silo").read_text()
    defaults = {m[0]: float(m[1]) for m in re.findall(r"^variable (\w+) index ([0-9.eE+-]+)$", text, re.M)}
    pp = load_config(REPO / "experiments" / "silo-8k.toml").particle_particle
    assert defaults == {"e_pp": pp.restitution, "mu_pp": pp.static_friction, "mur_pp": pp.rolling_friction}
    for var in defaults:
        assert "${" + var + "}" in text
    doc, runs = study.load_study()
    run = next(r for r in runs if r.series == "matrix" and r.set_name == "high" and r.code == "liggghts")
    cmd = " ".join(study.liggghts_case(doc, run).command())
    assert "-var mu_pp 0.6 " in cmd and "-var mur_pp 0.05 " in cmd and "-var e_pp 0.8 " in cmd
    assert "-var rho 2500.0 " in cmd and "-var np 8000 " in cmd and "-var ndis 120000 " in cmd
    ours = study.ours_config(doc, next(r for r in runs if r.series == "matrix" and r.set_name == "high"
                                       and r.code == "ours"))
    assert (ours.particle_particle.static_friction, ours.particle_particle.rolling_friction,
            ours.particle_particle.restitution) == (0.6, 0.05, 0.8)
    assert round(ours.discharge.max_time_s / DT) == 120000 and round(1 / (ours.discharge.record_hz * DT)) == 2000


def test_a_set_with_a_field_in_silo_does_not_take_is_refused(tmp_path):
    toml = tmp_path / "study.toml"
    toml.write_text('[study]\nbase_config = "x"\ndefault_series = []\n[sets.a]\nlabel = "a"\n'
                    '"particle_wall.static_friction" = 0.4\n[series]\n')
    with pytest.raises(SystemExit, match="in.silo takes only"):
        study.load_study(toml)


STUDY_TOML = """
[study]
base_config = "../../experiments/silo-8k.toml"
default_series = ["t"]
[sets.close]
label = "close"
"particle_particle.static_friction" = 0.3
[sets.far]
label = "far"
"particle_particle.static_friction" = 0.6
[sets.far_cap]
label = "far_cap"
liggghts_set = "far"
"particle_particle.static_friction" = 0.6
"contact.tangential_cap" = "spring"
[series.t]
sets = ["close", "far", "far_cap"]
particles = 2000
settle_steps = 40000
discharge_steps = 40000
sample_steps = 2000
window_s = [0.03, 0.10]
liggghts_seeds = [49979687, 67867967, 86028121]
ours_seeds = [1, 2]
"""
# per-seed rates (kg/s): "close" is 0.25 % high, inside the target and the scatter; "far" is 2.5 % low, outside
# both. LIGGGHTS' third seed is left undone (pending).
RATES = {("close", "liggghts"): [0.400, 0.404], ("close", "ours"): [0.401, 0.405],
         ("far", "liggghts"): [0.400, 0.402], ("far", "ours"): [0.390, 0.392],
         ("far_cap", "liggghts"): [0.400, 0.402], ("far_cap", "ours"): [0.398, 0.400]}  # far_cap: far's LIGGGHTS


def test_analyse_gives_the_table_and_both_verdicts(tmp_path, monkeypatch):
    monkeypatch.setattr(study, "RUNS", tmp_path / "runs")
    (tmp_path / "study.toml").write_text(STUDY_TOML)
    doc, runs = study.load_study(tmp_path / "study.toml")
    t = np.arange(21) * SAMPLE_STEPS * DT
    for r in runs:
        if r.replicate >= 2:
            continue
        rate = RATES[(r.set_name, r.code)][r.replicate]
        mass = 0.07 - rate * np.clip(t - 0.02, 0.0, None)
        write_mass_time_csv(r.folder / "mass_time.csv", t, mass, mass[0] - mass)
        write_summary_json(r.folder / "summary.json", {"status": "ok", "wall_s": 1.0})
    out = tmp_path / "out"
    out.mkdir()
    assert analyse.analyse(doc, runs, out) == 0
    res = json.loads((out / "results.json").read_text())
    rows = {row["set"]: row for row in res["series"]["t"]["rows"]}
    close, far = rows["close"], rows["far"]
    assert close["liggghts"]["mean_kg_s"] == pytest.approx(0.402)
    assert close["liggghts"]["se_kg_s"] == pytest.approx(0.002)
    assert close["rel_diff"] == pytest.approx(0.403 / 0.402 - 1)
    assert close["rel_diff_se"] == pytest.approx(0.403 / 0.402 * np.hypot(0.002 / 0.403, 0.002 / 0.402))
    assert close["within_target"] is True and close["beyond_scatter"] is False
    assert far["rel_diff"] == pytest.approx(0.391 / 0.401 - 1)
    assert far["within_target"] is False and far["beyond_scatter"] is True
    # the variant is compared with far's LIGGGHTS runs, and with our runs of far: +2.05 %, beyond the scatter
    cap = rows["far_cap"]
    assert cap["liggghts"]["rates_kg_s"] == far["liggghts"]["rates_kg_s"]
    assert cap["vs_twin_ours"]["rel_diff"] == pytest.approx(0.399 / 0.391 - 1)
    assert cap["vs_twin_ours"]["beyond_scatter"] is True and "vs_twin_ours" not in far
    assert [x["run"] for x in res["not_done"]] == ["t-close-liggghts-s86028121", "t-far-liggghts-s86028121"]
    md = (out / "results.md").read_text()
    assert "| close | 0.4020 ± 0.0020 | 2 | 0.4030 ± 0.0020 | 2 | +0.25 % ± 0.70 % | yes | no |" in md
    assert "| far | 0.4010 ± 0.0010 | 2 | 0.3910 ± 0.0010 | 2 | -2.49 % ± 0.35 % | **no** | **yes** |" in md
    assert "| far_cap | far | +2.05 % ± 0.37 % | **yes** |" in md
    assert "- t: 2 pending" in md
    assert (out / "agreement.png").exists() and (out / "agreement.pdf").exists()


def test_a_failed_liggghts_run_is_recorded_and_not_redone(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(study, "RUNS", tmp_path / "runs")

    def fails(case, work):
        raise run_reference.LiggghtsError("LIGGGHTS exited with 1: ERROR: Lost atoms")

    monkeypatch.setattr(run_reference, "run_case", fails)
    doc, runs = study.load_study()
    run = next(r for r in runs if r.series == "smoke" and r.code == "liggghts")
    assert study._execute(doc, run) == (run.name, "failed: LIGGGHTS exited with 1: ERROR: Lost atoms")
    assert study.read_summary(run)["status"] == "failed"
    assert not run.folder.with_name(run.folder.name + ".lock").exists()
    assert not run.folder.with_name(run.folder.name + ".partial").exists()
    study.cmd_status(doc, runs, None)
    assert f"smoke: 0/2 done, failed: {run.name}" in capsys.readouterr().out


def test_an_ours_only_variant_is_compared_with_its_twins_liggghts_runs():
    # the variant changes a contact convention in.silo has no switch for: its LIGGGHTS runs are the twin's
    # folders (listed once to run), and the twin's extra seeds count for both
    doc, runs = study.load_study()
    lig = sorted(r.name for r in runs if r.set_name == "high_liggghts_conventions" and r.code == "liggghts")
    assert lig == sorted(r.name for r in runs if r.set_name == "high" and r.code == "liggghts")
    assert len(lig) == 4
    todo = study.runs_to_do(runs)
    assert len({r.name for r in todo}) == len(todo) and len(todo) < len(runs)
    variant = next(r for r in runs if r.set_name == "high_liggghts_conventions" and r.code == "ours")
    cfg = study.ours_config(doc, variant)
    assert (cfg.contact.rolling_model, cfg.contact.tangential_cap) == ("cdt_liggghts", "spring")
    assert "tangential" not in " ".join(study.liggghts_case(doc, next(r for r in runs if r.name == lig[0])).command())


@pytest.mark.parametrize("body, message", [
    ('[sets.a]\nlabel = "a"\n"contact.tangential_cap" = "spring"\n', "name the set whose LIGGGHTS runs"),
    ('[sets.a]\nlabel = "a"\n"particle_particle.static_friction" = 0.3\n[sets.b]\nlabel = "b"\nliggghts_set = "a"\n'
     '"particle_particle.static_friction" = 0.6\n"contact.tangential_cap" = "spring"\n', "must name a set with the same"),
])
def test_a_variant_without_a_matching_twin_is_refused(tmp_path, body, message):
    toml = tmp_path / "study.toml"
    toml.write_text('[study]\nbase_config = "x"\ndefault_series = []\n' + body + '[series]\n')
    with pytest.raises(SystemExit, match=message):
        study.load_study(toml)
