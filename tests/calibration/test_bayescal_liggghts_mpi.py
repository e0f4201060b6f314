"""LIGGGHTS on MPI (issue 29 item 7): the preset's processor grid (a pure function of the box), the check that every
rank took part, and one run on 2 MPI processes through `bayescal design` beside a serial run of the same inputs.
The end-to-end test is skipped, saying why, without `liggghts` or `mpirun` on PATH.

The end-to-end case: 600 grains of 4 mm (E/10), 0.1 s settle, 0.2 s discharge, mass at 100 Hz, friction 0.35.
Measured 2026-12-25 00:35-00:40 UTC on the shared 2-core project machine (load average 4-6 from other runs, so
the times say little about speed): a serial run took 10.2-16.4 s, one on 2 processes 14.4-16.5 s (`mpirun
--bind-to none`, `OMPI_MCA_mpi_yield_when_idle=1`; 55.1 s with OpenMPI's default binding to cores); this test at 00:41
UTC: 27.5 s for `design` with its 2-process run, 10.9 s for the serial run. LIGGGHTS is deterministic at a given
grid and insertion seed (reruns gave the same rate to the last digit, serial and on 2 processes), but the
2-process run sums its forces in another order, so its grains follow another trajectory and its rate differs from
the serial run's as another fill's would. Serial, 7 distinct insertion seeds (SERIAL_RATES): 0.2452 kg/s mean,
standard deviation RATE_SD_KG_S = 0.0095 kg/s (3.9 %; each fit's own standard error is 0.005-0.008). 2 processes
at 3 of those seeds against serial: 0.2414 / 0.2592, 0.2296 / 0.2466, 0.2393 / 0.2275 kg/s, differences -0.018,
-0.017, +0.012, as expected of two fills (their standard deviation sqrt(2) x 0.0095 = 0.013). The test allows 3
standard deviations of that difference, 3 x sqrt(2) x RATE_SD_KG_S = 0.040 kg/s.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import sqlite3
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from bayescal import load_experiment
from bayescal.campaign.command import OUTPUT_LOG, fill
from bayescal.campaign.liggghts import GRID_MIN_WIDTH_DIAMETERS, LiggghtsSimulator, deck_text, processor_grid
from bayescal.cli import main

SILO_BOX = (0.12, 0.12, 0.30)  # the deck's box for the paper's 110 mm cylinder: 120 x 120 mm, 300 mm tall

# serial rates (kg/s) of the end-to-end case at insertion seeds 10007, 10009, 10037, 10039, 10061, 10067, 10069
# (run seeds 0, 1, 3, 31, 33, 60, 62), measured as the module docstring says
SERIAL_RATES = (0.25917, 0.24664, 0.22746, 0.24218, 0.24456, 0.24984, 0.24669)
RATE_SD_KG_S = float(np.std(SERIAL_RATES, ddof=1))


def test_the_grid_cuts_across_the_silo_axis_before_along_it():
    assert processor_grid(1, SILO_BOX) == (1, 1, 1)
    # LIGGGHTS' own choice for 2 ranks here, the least surface, is 1 1 2: most grains would sit on rank 0
    assert processor_grid(2, SILO_BOX) == (2, 1, 1)
    assert processor_grid(3, SILO_BOX) == (3, 1, 1)
    assert processor_grid(4, SILO_BOX) == (2, 2, 1)
    assert processor_grid(6, SILO_BOX) == (3, 2, 1)
    assert processor_grid(8, SILO_BOX) == (4, 2, 1)
    assert processor_grid(64, SILO_BOX, min_width_m=0.004) == (8, 8, 1)  # 15 mm columns of 1 mm grains
    # 64 ranks with 5 mm grains (20 mm minimum width): 8 x 8 columns are too narrow, so z is cut too
    assert processor_grid(64, (0.12, 0.12, 0.5), min_width_m=0.02) == (4, 4, 4)
    # no grid is wide enough: the widest narrowest sub-domain
    assert processor_grid(4, SILO_BOX, min_width_m=0.1) == (1, 1, 4)
    for n in range(1, 40):
        g = processor_grid(n, SILO_BOX, min_width_m=0.012)
        assert math.prod(g) == n and g[0] >= g[1]
    with pytest.raises(ValueError):
        processor_grid(0, SILO_BOX)


def experiment_file(tmp_path, mpirun: tuple[str, ...] = ("mpirun", "--bind-to", "none")):
    p = tmp_path / "liggghts_mpi.toml"
    p.write_text(f'''
[experiment]
name = "liggghts_mpi"

[simulator]
name = "liggghts"
timeout_s = 120

[simulator.options]
grains = 600
diameter_m = 0.004
youngs_modulus_pa = 8.95e7
settle_s = 0.1
discharge_s = 0.2
record_hz = 100
mpirun = {json.dumps(list(mpirun))}

[parameters.friction]
low = 0.3
high = 0.4

[measurement]
rate_kg_s = 0.25
sigma_kg_s = 0.01

[design]
n = 1
seed = 3
''')
    return p


def test_the_deck_gets_the_grid_of_the_run_threads(tmp_path):
    sim = LiggghtsSimulator(load_experiment(experiment_file(tmp_path)))
    lx, ly, lz = sim.box_extents_m()
    assert lx == ly == pytest.approx(0.12) and 0.05 < lz < lx  # 600 grains: a box lower than wide, still cut in x
    for threads, grid in ((1, "1 1 1"), (2, "2 1 1"), (4, "2 2 1")):
        values = sim.run_values({"friction": 0.35}, 0, threads)
        assert f"\nprocessors {grid}\n" in fill(deck_text(), values, "deck")
        assert (values["px"], values["py"], values["pz"]) == processor_grid(threads, (lx, ly, lz),
                                                                           GRID_MIN_WIDTH_DIAMETERS * 0.004)
    values = sim.run_values({"friction": 0.35}, 0, 2)
    assert sim.argv(values) == ["mpirun", "--bind-to", "none", "-np", "2", "liggghts", "-in", "in.silo", "-echo",
                                "none", "-log", "log.liggghts"]


def test_a_run_whose_ranks_did_not_share_one_grid_is_refused(tmp_path):
    sim = LiggghtsSimulator(load_experiment(experiment_file(tmp_path)))
    values = sim.run_values({"friction": 0.35}, 0, 2)
    line = "  {} MPI processor grid\n"
    (tmp_path / OUTPUT_LOG).write_text(line.format("1 by 1 by 1") * 2)  # mpirun started two serial copies
    assert sim.record_problem(tmp_path, values) == (
        "LIGGGHTS did not run on the 2 by 1 by 1 MPI processor grid of 2 ranks (its output says 1 by 1 by 1): the "
        "ranks were not one LIGGGHTS run (mpirun starts separate serial copies of a LIGGGHTS built without MPI or "
        "against another one: simulator.options.binary must use simulator.options.mpirun's MPI)")
    (tmp_path / OUTPUT_LOG).write_text("no grid at all\n")
    assert "its output says no grid" in sim.record_problem(tmp_path, values)
    (tmp_path / OUTPUT_LOG).write_text(line.format("2 by 1 by 1"))
    assert sim.record_problem(tmp_path, values) is None
    (tmp_path / OUTPUT_LOG).write_text("")
    assert sim.record_problem(tmp_path, sim.run_values({"friction": 0.35}, 0, 1)) is None  # serial: not asked


@pytest.mark.skipif(shutil.which("liggghts") is None or shutil.which("mpirun") is None,
                    reason="liggghts or mpirun is not on PATH (Debian / Ubuntu: apt-get install liggghts openmpi-bin)")
def test_a_design_run_on_two_mpi_processes_uses_both_and_matches_a_serial_run(tmp_path, monkeypatch, capsys):
    if hasattr(os, "geteuid") and os.geteuid() == 0:  # OpenMPI refuses root unless told (docs/simulators.md)
        monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT", "1")
        monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    monkeypatch.setenv("OMPI_MCA_mpi_yield_when_idle", "1")  # ranks give way while they wait: cores are shared
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # a failed run keeps its scratch folder: here
    cfg = experiment_file(tmp_path)
    store = tmp_path / "campaign.sqlite"
    t0 = time.perf_counter()
    assert main(["-q", "design", str(cfg), "--out", str(store), "--workers", "1", "--threads-per-run", "2",
                 "--no-progress"]) == 0, capsys.readouterr()
    mpi_s = time.perf_counter() - t0
    with sqlite3.connect(store) as db:
        rows = db.execute("SELECT status, reason, rate_kg_s, params, seed, summary FROM runs").fetchall()
    assert len(rows) == 1 and rows[0][0] == "done", rows
    _, _, mpi_rate, params, seed, summary = rows[0]
    sim_summary = json.loads(summary)["simulator"]
    assert sim_summary["command"][:5] == ["mpirun", "--bind-to", "none", "-np", "2"]
    assert sim_summary["mpi_grid"] == "2 by 1 by 1"  # LIGGGHTS' own line: both processes took part
    assert (sim_summary["values"]["px"], sim_summary["values"]["py"], sim_summary["values"]["pz"]) == (2, 1, 1)

    t0 = time.perf_counter()
    serial = LiggghtsSimulator(load_experiment(cfg))(json.loads(params), seed, threads=1)
    serial_s = time.perf_counter() - t0
    assert serial.status == "ok", serial.reason
    assert serial.summary["simulator"]["mpi_grid"] == "1 by 1 by 1"
    tolerance = 3 * math.sqrt(2) * RATE_SD_KG_S
    print(f"LIGGGHTS 2 processes {mpi_rate:.4f} kg/s ({mpi_s:.1f} s with design), 1 process "
          f"{serial.rate_kg_s:.4f} kg/s ({serial_s:.1f} s); allowed difference {tolerance:.4f} kg/s")
    assert abs(mpi_rate - serial.rate_kg_s) < tolerance


def test_the_paper_scale_model_of_docs_cluster_loads_with_the_steps_and_grids_the_page_states(tmp_path):
    page = (Path(__file__).resolve().parents[2] / "docs" / "cluster.md").read_text()
    section = page.split("## LIGGGHTS on MPI: the paper-scale model", 1)[1]
    toml = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    (tmp_path / "fine.toml").write_text(toml)
    sim = LiggghtsSimulator(load_experiment(tmp_path / "fine.toml"))
    o = sim.opts
    assert o.grains == round(1.7 / (o.density_kg_m3 * math.pi / 6 * o.diameter_m ** 3)) == 1623380
    v = sim.run_values({"friction": 0.3, "rolling_friction": 0.01}, 1, 64)
    assert (v["settle_steps"], v["discharge_steps"], v["record_steps"]) == (1235450, 4324075, 24709)
    assert f"{v['dt_s']:.4g}" == "8.094e-07"
    for ranks, grid in ((32, "8 4 1"), (64, "8 8 1"), (128, "16 8 1")):
        assert " ".join(map(str, processor_grid(ranks, sim.box_extents_m(), 4 * o.diameter_m))) == grid
        assert re.search(rf"{ranks} (ranks )?get `{grid}`", " ".join(section.split()))
    for text in ("1 623 380 x 1 235 450 = 2.006e12", "0.516 x 1 623 380 x 4 324 075 = 3.623e12"):
        assert text in section
    assert 1623380 * 1235450 == pytest.approx(2.006e12, rel=1e-3)
    assert (1 - 0.47 * 3.5 / 1.7 / 2) * 1623380 * 4324075 == pytest.approx(3.623e12, rel=1e-3)
    assert 2.006e12 / (13.24e6 / 2) / 3600 + 3.623e12 / (9.16e6 / 2) / 3600 == pytest.approx(304, abs=0.5)
