"""The heap agreement study's inputs (studies/agreement_heap, issue 28 item 2) without LIGGGHTS: the cylinder
mesh (dem.stl), the data file of our grains, in.heap's -var values and command line, the dump and log
readers, the stored positions and the one angle fit both codes are read by. The end-to-end run of both codes
on the study's smoke heap is marked slow and skipped without liggghts."""

from __future__ import annotations

import math
import re
import shutil

import numpy as np
import pytest

from dem import heap, stl
from studies.agreement_heap import study

SMOKE = next(r for r in study.load_study()[1] if r.series == "smoke" and r.code == "liggghts")


def _numbers(line: str) -> list[float]:
    return [float(x) for x in line.split()[-3:]]


def test_cylinder_triangles_lie_on_the_cylinder_with_outward_normals():
    tris = stl.cylinder_triangles(0.03, 0.0, 0.1, 48, rings=4)
    assert len(tris) == 2 * 48 * 4
    pts = np.array([p for t in tris for p in t])
    assert np.allclose(np.hypot(pts[:, 0], pts[:, 1]), 0.03)
    assert pts[:, 2].min() == pytest.approx(0.0) and pts[:, 2].max() == pytest.approx(0.1)
    assert sorted(set(np.round(pts[:, 2], 12))) == pytest.approx([0.0, 0.025, 0.05, 0.075, 0.1])
    for t in tris:  # horizontal, away from the axis (the STL normal of the silo's cone, convention kept)
        n = np.array(stl.unit_normal(*t))
        centre = np.mean(t, axis=0)
        assert abs(n[2]) < 1e-12 and n[:2] @ centre[:2] > 0
    text = stl.stl_text(tris, "cylinder")
    assert text.startswith("solid cylinder\n") and text.count("facet normal") == len(tris)
    with pytest.raises(ValueError):
        stl.cylinder_triangles(0.03, 0.1, 0.0, 48)


def test_the_data_file_holds_our_grains_glued_first(tmp_path):
    """heap.data: every grain of build_simulation at the seed (ids from 1, the glued base first: in.heap's
    group base is id <= nglued), type 1, diameter and density, positions to the last digit."""
    doc, _ = study.load_study()
    cfg = study.run_config(doc, SMOKE)
    values = study.write_liggghts_inputs(cfg, SMOKE.seed, tmp_path)
    sim, info = heap.build_simulation(cfg, threads=1, seed=SMOKE.seed)
    lines = (tmp_path / "heap.data").read_text().splitlines()
    n = sim.pos.shape[0]
    assert f"{n} atoms" in lines and "2 atom types" in lines
    atoms = np.array([line.split() for line in lines[lines.index("Atoms") + 2:]], dtype=float)
    assert atoms.shape == (n, 7)
    assert np.array_equal(atoms[:, 0], np.arange(1, n + 1)) and np.all(atoms[:, 1] == 1)
    assert np.array_equal(atoms[:, 2], 2 * sim.radius) and np.all(atoms[:, 3] == cfg.particles.density_kg_m3)
    assert np.array_equal(atoms[:, 4:], sim.pos)
    assert values["nglued"] == info["n_glued"] and np.all(sim.inv_mass[:values["nglued"]] == 0)
    assert np.all(atoms[:values["nglued"], 6] == atoms[:values["nglued"], 2] / 2)  # glued: lying on the plate
    # the box holds every grain, and the exit height is dem.heap's
    box = {line.split()[-1]: [float(x) for x in line.split()[:2]] for line in lines
           if line.endswith(("xhi", "yhi", "zhi"))}
    assert box["zhi"][0] == pytest.approx(-heap.EXIT_DEPTH_DIAMETERS * 0.003)
    assert atoms[:, 6].max() < box["zhi"][1] and np.abs(atoms[:, 4:6]).max() < box["xhi"][1]
    # the cylinder mesh: the config's diameter and height
    verts = np.array([_numbers(line) for line in (tmp_path / "cylinder.stl").read_text().splitlines()
                      if line.strip().startswith("vertex")])
    assert np.allclose(np.hypot(verts[:, 0], verts[:, 1]), 0.5 * cfg.heap.cylinder_diameter_m)
    assert verts[:, 2].max() == pytest.approx(cfg.heap.cylinder_height_m)


def test_in_heap_gets_every_variable_it_reads():
    """Every ${name} in.heap substitutes is defined in it or passed with -var, and the values are the
    config's: its dt, dem.heap's check interval, lift, rest guard and the contact parameters."""
    doc, _ = study.load_study()
    cfg = study.run_config(doc, SMOKE)
    sim, info = heap.build_simulation(cfg, threads=1, seed=SMOKE.seed)
    values = study.liggghts_values(cfg, sim, info)
    cmd = study.liggghts_command(values)
    passed = {cmd[k + 1] for k, word in enumerate(cmd) if word == "-var"}
    text = study.INPUT.read_text()
    body = "\n".join(line.split("#")[0] for line in text.splitlines())
    defined = set(re.findall(r"^variable\s+(\w+)", body, flags=re.M))
    used = set(re.findall(r"\$\{(\w+)\}", body))
    assert used <= defined | passed, used - defined - passed
    required = next(line for line in text.splitlines() if "Required -var" in line)
    required += " " + text.splitlines()[text.splitlines().index(required) + 1]
    assert set(required.replace("#", " ").split()[2:]) <= passed
    dt = info["dt_s"]
    assert values["dt"] == dt and values["nchk"] == round(cfg.heap.check_every_s / dt)
    assert values["nsettle"] == round(cfg.heap.settle_time_s / dt)
    assert values["keguard"] == heap.rest_guard_j(cfg, sim)
    assert values["mu_pp"] == cfg.particle_particle.static_friction
    assert values["mur_pp"] == cfg.particle_particle.rolling_friction
    assert values["e_pw"] == cfg.particle_wall.restitution
    assert cfg.contact.rolling_model == "cdt_liggghts" and cfg.contact.tangential_cap == "spring"
    assert cmd[:3] == ["liggghts", "-in", str(study.INPUT)] and cmd[-4:] == ["-echo", "none", "-log", "log.heap"]
    two = study.liggghts_command(values, processes=2)
    assert two[:3] == ["mpirun", "-np", "2"] and "px" in two


def test_in_heap_refuses_what_it_cannot_mirror():
    doc, _ = study.load_study()
    from dem.config import with_overrides

    cfg = with_overrides(study.run_config(doc, SMOKE), {"contact.rolling_model": "epsd"})
    sim, info = heap.build_simulation(cfg, threads=1, seed=1)
    with pytest.raises(SystemExit, match="cdt"):
        study.liggghts_values(cfg, sim, info)


DUMP = """ITEM: TIMESTEP
100
ITEM: NUMBER OF ATOMS
1
ITEM: BOX BOUNDS ff ff ff
-1 1
-1 1
-1 1
ITEM: ATOMS id type radius x y z
9 1 0.5 0 0 0
ITEM: TIMESTEP
200
ITEM: NUMBER OF ATOMS
2
ITEM: BOX BOUNDS ff ff ff
-1 1
-1 1
-1 1
ITEM: ATOMS id type radius x y z 
7 1 0.0015 0.01 -0.02 0.0045
3 1 0.0015 1e-3 2.5e-3 0.0015
"""


def test_dump_reader_takes_the_last_frame(tmp_path):
    (tmp_path / "final.dump").write_text(DUMP)
    d = study.read_dump(tmp_path / "final.dump")
    assert list(d) == ["id", "type", "radius", "x", "y", "z"]
    assert d["id"].tolist() == [7, 3] and d["x"].tolist() == [0.01, 1e-3] and d["z"].tolist() == [0.0045, 0.0015]


LOG = """LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0, compiled)
    Step    Atoms        nmoving            ket            ker           kepg            top
       0      518            300              0              0              0           0.05
     100      518            300            1.0            0.5           0.01           0.02
Loop time of 2.5 on 1 procs for 100 steps with 518 atoms, finish time X
HEAP settle kepg 1e-12
    Step    Atoms        nmoving            ket            ker           kepg            top
     100      518            300            1.0            0.5           0.01           0.02
     150      518            300            1.0            0.5           0.01           0.02
Loop time of 1.0 on 1 procs for 50 steps with 518 atoms, finish time X
    Step    Atoms        nmoving            ket            ker           kepg            top
     150      518            300            1.0            0.5           0.01           0.02
     200      518            300            1.0            0.5           0.01           0.02
Loop time of 1.5 on 1 procs for 50 steps with 518 atoms, finish time X
HEAP lift checks 2 rim 0.021 top 0.017 clear 1
    Step    Atoms        nmoving            ket            ker           kepg            top
     200      518            300            1.0            0.5           0.01           0.02
     250      517            299            1.0            0.5           0.01           0.02
Loop time of 0.5 on 1 procs for 50 steps with 517 atoms, finish time X
HEAP rest checks 1 kepg 2e-11 still 1
"""


def test_log_reader_splits_the_phases():
    parsed = study.parse_heap_log(LOG)
    assert parsed["marks"] == {"settle": {"kepg": 1e-12}, "lift": {"checks": 2, "rim": 0.021, "top": 0.017, "clear": 1},
                               "rest": {"checks": 1, "kepg": 2e-11, "still": 1}}
    perf = study.liggghts_performance(parsed)
    assert perf["settle"] == {"loops": 1, "steps": 100, "loop_s": 2.5, "particle_steps": 51800,
                              "particle_steps_per_s": 51800 / 2.5}
    assert perf["lift"]["loops"] == 2 and perf["lift"]["steps"] == 100 and perf["lift"]["loop_s"] == 2.5
    assert perf["rest"]["particle_steps"] == 517 * 50


def test_stored_positions_and_the_one_fit(tmp_path):
    """heap_final.csv.gz round-trips to the last digit, and fit_angle is dem.heap's fit with the config's bins
    (the mean diameter), sectors and flank window."""
    doc, _ = study.load_study()
    cfg = study.run_config(doc, SMOKE)
    rng = np.random.default_rng(2)
    n = 4000
    r = 0.05 * np.sqrt(rng.random(n))
    phi = 2 * math.pi * rng.random(n)
    z = (0.05 - r) * math.tan(math.radians(25.0)) - 0.0015 * rng.random(n) + 0.003
    pos = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    rad = np.full(n, 0.0015)
    study.write_final(tmp_path / study.FINAL, np.arange(n) + 10, rad, pos)
    ids, rad2, pos2 = study.read_final(tmp_path / study.FINAL)
    assert ids.tolist() == list(range(10, n + 10)) and np.array_equal(rad2, rad) and np.array_equal(pos2, pos)
    fit = study.fit_angle(cfg, rad2, pos2)
    h = cfg.heap
    ref = heap.fit_heap_angle(pos, rad, 0.003, bin_m=0.003, sectors=h.azimuth_sectors,
                              height_fraction=h.fit_height_fraction)
    assert fit["angle_deg"] == ref["angle_deg"] and fit["bin_m"] == pytest.approx(0.003)
    assert fit["angle_deg"] == pytest.approx(25.0, abs=1.0) and "surface" not in fit


def test_study_lists_both_codes_per_seed():
    doc, runs = study.load_study()
    matrix = [r for r in runs if r.series == "matrix"]
    assert len(doc["series"]["matrix"]["sets"]) >= 3 and len(doc["series"]["matrix"]["seeds"]) >= 2
    spec = doc["series"]["matrix"]
    extra = sum(len(v) for v in spec.get("extra_seeds", {}).values())
    assert len(matrix) == 2 * (len(spec["sets"]) * len(spec["seeds"]) + extra)
    assert len({r.name for r in matrix}) == len(matrix)
    order = sorted(matrix, key=lambda r: study.run_order(doc, r))
    assert {r.seed for r in order[:2 * len(doc["series"]["matrix"]["sets"])]} == {doc["series"]["matrix"]["seeds"][0]}


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("liggghts") is None, reason="LIGGGHTS (liggghts) is not installed")
def test_both_codes_run_the_smoke_heap(tmp_path):
    """The smoke heap (300 grains) through both runners: a run at rest, its positions stored and fitted by
    the one fit, the phases' particle-steps recorded (a pipeline check, not a comparison)."""
    doc, runs = study.load_study()
    for run in (r for r in runs if r.series == "smoke"):
        out = tmp_path / run.name
        out.mkdir()
        summary = (study._run_liggghts if run.code == "liggghts" else study._run_ours)(doc, run, out)
        assert summary["status"] == "ok", summary["reason"]
        assert summary["particle_steps_per_s"] > 0
        _, rad, pos = study.read_final(out / study.FINAL)
        assert rad.size == summary["n_particles"] - summary["n_lost"]
        assert math.isfinite(study.fit_angle(study.run_config(doc, run), rad, pos)["angle_deg"])
