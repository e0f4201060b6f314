"""The silo scenario end to end on a small bed: mass bookkeeping, settling, determinism, outputs, bad input,
blow-ups, and the steady recirculating column (issue 2, "The silo scenario", "Physics checks", "Bad input").

Every run here is a cut-down `experiments/tiny-silo.toml` (4 mm grains, 40 mm cylinder, 16 mm outlet,
stiffness lowered 10x): 200 grains and a few tenths of a second of simulated time, so the file runs in well
under a minute once Numba's cache is warm. The physical rate checks (Beverloo) are in test_silo_slow.py.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import meshio
import numba
import numpy as np
import pytest

import dem
from dem import engine, silo
from dem.beverloo import beverloo_constant
from dem.cli import main
from dem.config import ConfigError, config_from_dict, config_to_toml, load_config, with_overrides
from dem.materials import pair_law
from dem.simulation import Simulation

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "experiments" / "tiny-silo.toml"
G = 9.81

# 200 grains inserted at the largest packing fraction validation allows (short fall), settled for a fixed
# 0.1 s (the top grain falls 25 mm in 0.07 s), then 0.4 s of discharge recorded at 100 Hz. The tiny silo's
# rate is ~0.029 kg/s (0.0168 kg in the bed), so about half the grains leave in 0.4 s.
SMALL = {
    "particles.count": 200,
    "fill.packing_fraction": 0.3,
    "settle.mode": "fixed_time",
    "settle.time_s": 0.1,
    "discharge.mode": "empty",
    "discharge.max_time_s": 0.4,
    "discharge.record_hz": 100.0,
    "discharge.fit_time_s": [0.1, 0.4],
    "discharge.transient_s": 0.2,
}


def small_cfg(**overrides):
    """tiny-silo.toml cut down by SMALL, then `overrides` given as table__key=value."""
    changes = {**SMALL, **{k.replace("__", "."): v for k, v in overrides.items()}}
    return with_overrides(load_config(TINY), changes)


def settled(cfg, *, threads=1, seed=1):
    """build_simulation + silo.settle, as run_silo does them; returns (sim, build_info, settle_info)."""
    sim, info = silo.build_simulation(cfg, threads=threads, seed=seed)
    total = cfg.settle.time_s if cfg.settle.mode == "fixed_time" else cfg.settle.max_time_s
    settle_info = silo.settle(sim, cfg, silo._Phase(sim, "settle", False, None, None, total))
    return sim, info, settle_info


def discharged(cfg, *, threads=1, seed=1):
    """Settle, then silo.discharge (the code run_silo runs); returns (sim, build_info, records, info)."""
    sim, info, settle_info = settled(cfg, threads=threads, seed=seed)
    assert settle_info["ok"], settle_info
    rec, dinfo = silo.discharge(sim, cfg, silo._Phase(sim, "discharge", False, None, None, cfg.discharge.max_time_s))
    assert dinfo["ok"], dinfo
    return sim, info, rec, dinfo


# --------------------------------------------------------------------------- independent time-step values


def _e_eff(e1, nu1, e2, nu2):
    """1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2 (physics.md, Hertz-Mindlin)."""
    return 1.0 / ((1 - nu1**2) / e1 + (1 - nu2**2) / e2)


def expected_dt_limits(cfg, z_top_m):
    """(default dt, largest accepted dt) from physics.md's formulas, written out here independently:
    T_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766); t_H = 2.868 (m*^2 / (R* E*^2 v))^(1/5) at the free-fall
    speed from the fill top (at least 1 m/s); default min(0.2 T_R, t_H/20), limit min(0.4 T_R, t_H/10)
    (dem.materials.time_step_limits states these rules)."""
    p, w = cfg.particles, cfg.wall
    r = 0.5 * p.diameter_m
    shear = p.youngs_modulus_pa / (2 * (1 + p.poisson_ratio))
    t_r = math.pi * r * math.sqrt(p.density_kg_m3 / shear) / (0.1631 * p.poisson_ratio + 0.8766)
    m = p.density_kg_m3 * 4 / 3 * math.pi * r**3
    v = max(1.0, math.sqrt(2 * G * z_top_m))
    e_pp = _e_eff(p.youngs_modulus_pa, p.poisson_ratio, p.youngs_modulus_pa, p.poisson_ratio)
    e_pw = _e_eff(p.youngs_modulus_pa, p.poisson_ratio, w.youngs_modulus_pa, w.poisson_ratio)
    t_pp = 2.868 * ((m / 2) ** 2 / ((r / 2) * e_pp**2 * v)) ** 0.2
    t_pw = 2.868 * (m**2 / (r * e_pw**2 * v)) ** 0.2
    t_c = min(t_pp, t_pw)
    return min(0.2 * t_r, t_c / 20), min(0.4 * t_r, t_c / 10)


# --------------------------------------------------------------------------- 1. mass conservation


@pytest.fixture(scope="module")
def emptying():
    return discharged(small_cfg())


# 0.8 s: at ~0.029 kg/s the outflow passes the whole inserted mass (0.0168 kg) after ~0.6 s
RECIRCULATING = dict(discharge__mode="recirculating", discharge__max_time_s=0.8, discharge__fit_time_s=None)


@pytest.fixture(scope="module")
def recirculating():
    return discharged(small_cfg(**RECIRCULATING))


def test_emptying_mass_is_conserved_at_every_record(emptying):
    sim, info, rec, dinfo = emptying
    inserted = info["particle_mass_kg"]
    grain = sim.mass[0]  # monodisperse
    # the inserted mass is what the config asks for: N grains of rho pi d^3 / 6
    assert inserted == pytest.approx(200 * 2500.0 * math.pi / 6 * 0.004**3, rel=1e-12)
    # record 0 is the closed silo: every grain rests on the plug, none below it, none gone
    assert rec[0, 1] == pytest.approx(inserted, rel=1e-12)
    assert rec[0, 2:].tolist() == [0.0, 0.0, 0.0]
    # in silo + in transit below the outlet + left below exit_z == inserted, to round-off (sums of 200 terms)
    total = rec[:, 1] + rec[:, 2] + rec[:, 3]
    np.testing.assert_allclose(total, inserted, rtol=1e-12, atol=0)
    # the mass that left is a whole number of grains, the count column times the grain mass
    np.testing.assert_allclose(rec[:, 3], rec[:, 4] * grain, rtol=1e-12, atol=1e-15)
    # the load cell reading of an emptying silo never goes up (a grain cannot climb back over the outlet)
    assert np.all(np.diff(rec[:, 1]) <= 1e-12 * inserted)
    # records every round(1 / (record_hz dt)) steps (0.01 s within one step), on multiples of it of the
    # global step count: one per multiple passed in the 0.4 s after the settle's round(0.1 / dt) steps
    every = dinfo["record_every_steps"]
    assert abs(every * sim.dt_s - 0.01) <= sim.dt_s
    assert np.allclose(np.diff(rec[1:, 0]), every * sim.dt_s, rtol=1e-9)
    assert 0.0 < rec[1, 0] <= every * sim.dt_s * (1 + 1e-9)
    opened, steps = round(0.1 / sim.dt_s), round(0.4 / sim.dt_s)
    assert len(rec) == 1 + (opened + steps) // every - opened // every
    # not vacuous: the silo really drained. 0.029 kg/s x ~0.3 s of flow ~ half the bed; demand a quarter
    assert rec[-1, 3] > 0.25 * inserted


def test_emptying_final_state_matches_the_bookkeeping(emptying):
    # recomputed from the particle arrays, independently of the compiled loop's records and counters
    sim, info, rec, dinfo = emptying
    inserted = info["particle_mass_kg"]
    alive = sim.active == engine.ACTIVE
    removed = sim.active == engine.REMOVED
    assert np.all(alive | removed)  # emptying mode leaves nothing pending
    assert sim.mass[removed].sum() == pytest.approx(sim.counters[engine.C_EXIT_MASS], rel=1e-12)
    assert int(removed.sum()) == sim.counters[engine.C_EXITS] == sim.counters[engine.C_REMOVED]
    assert rec[-1, 4] <= removed.sum()
    assert sim.mass[alive].sum() + sim.mass[removed].sum() == pytest.approx(inserted, rel=1e-12)
    # a grain is removed when (and only when) it has fallen below exit_z: removed ones were frozen within
    # one step under it (< 2 m/s x dt: free fall from the outlet to exit_z = -5 cm gives ~1 m/s), live
    # ones are all above it
    exit_z = sim.exit_z_m
    assert np.all(sim.pos[removed, 2] < exit_z)
    assert np.all(sim.pos[removed, 2] > exit_z - 2.0 * sim.dt_s)
    assert np.all(sim.pos[alive, 2] >= exit_z)
    # and the grains still above the outlet plane weigh what the last record says, up to the grains that
    # crossed it since that record (at most the steps since then x the flow: a few grains)
    opened, steps = round(0.1 / sim.dt_s), round(0.4 / sim.dt_s)
    steps_since = (opened + steps) % dinfo["record_every_steps"]
    above_now = sim.mass[alive & (sim.pos[:, 2] > 0)].sum()
    if steps_since == 0:
        assert above_now == pytest.approx(rec[-1, 1], rel=1e-12)
    else:
        assert 0.0 <= rec[-1, 1] - above_now <= 10 * sim.mass[0]


def test_recirculating_mass_stays_in_the_system_and_outflow_grows(recirculating):
    sim, info, rec, dinfo = recirculating
    inserted = info["particle_mass_kg"]
    grain = sim.mass[0]
    # nothing is ever removed: above + below + pending re-insertion == inserted, and the pending part is a
    # whole, non-negative number of grains (re-insertion normally places an exited grain the same step)
    pending = (inserted - rec[:, 1] - rec[:, 2]) / grain
    np.testing.assert_allclose(pending, np.round(pending), rtol=0, atol=1e-9)
    assert pending.min() >= -1e-9 and pending.max() <= 3.0 + 1e-9
    assert not np.any(sim.active == engine.REMOVED)
    assert sim.n_active + sim.counters[engine.C_PENDING] == 200
    # the outflow is cumulative (never decreases), a whole number of grains, and it grows past the mass
    # that was ever inserted: the same grains went round (0.029 kg/s x ~0.7 s ~ 1.2 x the bed; demand 1.0x)
    assert np.all(np.diff(rec[:, 3]) >= 0.0)
    np.testing.assert_allclose(rec[:, 3], rec[:, 4] * grain, rtol=1e-12, atol=1e-15)
    assert rec[-1, 3] > inserted
    # the column is kept up: after the 0.2 s transient at least 70 % of the grains are above the outlet
    # (measured 82-90 %: the rest are falling below the outlet on their way to exit_z)
    after = rec[:, 0] >= 0.2
    assert rec[after, 1].min() > 0.7 * inserted
    # re-inserted grains land in the band set at the opening: r < fill radius, above the bed top
    r_max, z_lo, z_hi = dinfo["reinsert_box_m"]
    assert r_max == pytest.approx(silo.fill_region_radius_m(small_cfg()), rel=1e-12)
    assert 0.0 < z_lo < z_hi < small_cfg().geometry.cylinder_height_m


def test_recirculating_outflow_is_linear_after_the_transient(recirculating):
    # issue 2: "a short column gives a steady rate". Cumulative outflow after the 0.2 s transient is a
    # straight line: R^2 > 0.99 (measured 0.997 with 200 grains; a clogging or draining column bends it).
    sim, info, rec, dinfo = recirculating
    cfg = small_cfg(**RECIRCULATING)
    sel = rec[:, 0] >= cfg.discharge.transient_s
    t, q = rec[sel, 0], rec[sel, 3]
    slope, intercept = np.polyfit(t, q, 1)
    r2 = 1.0 - ((q - (slope * t + intercept)) ** 2).sum() / ((q - q.mean()) ** 2).sum()
    assert r2 > 0.99
    # the rate the scenario reports is that slope (steady_rate is an OLS fit over the same samples)
    fit = silo.fit_rate(rec, cfg)
    assert fit.rate_kg_s == pytest.approx(slope, rel=1e-9)
    assert fit.t_start_s >= cfg.discharge.transient_s
    # and it is the tiny silo's flow: Beverloo with C 0.5-0.7, k = 1.5, rho_b = 0.6 rho, D0 = 16 mm, d = 4 mm
    # gives 0.024-0.033 kg/s (physics.md). A 12 mm deep bed of 200 grains is no Beverloo silo, so only
    # within a factor 1.5 of that band: 0.016-0.050 kg/s (measured 0.0295)
    c = beverloo_constant(fit.rate_kg_s, 2500.0, 0.016, 0.004)
    assert 0.5 / 1.5 < c < 0.7 * 1.5
    # the batch-means standard error is an honest, non-zero fraction of the rate
    assert 0.0 < fit.stderr_kg_s < 0.25 * fit.rate_kg_s


# --------------------------------------------------------------------------- 2. quasi-static settling


def test_settled_bed_is_quasi_static():
    cfg = small_cfg(settle__mode="quasi_static", settle__time_s=0.05, settle__max_time_s=1.0,
                    settle__check_every_s=0.01)
    sim, info, s = settled(cfg, seed=1)
    grain = float(sim.mass[0])
    d = cfg.particles.diameter_m
    # the stated criterion (settle docstring): unbalanced-force ratio below settle.unbalanced_force_ratio and
    # kinetic energy per grain below the guard 1e-4 m g d, after at least settle.time_s
    assert s["ok"] and s["settled"] and s["reason"] == ""
    assert s["ke_guard_j"] == pytest.approx(1e-4 * grain * G * d, rel=1e-12)
    assert s["unbalanced_force_ratio"] < cfg.settle.unbalanced_force_ratio == 0.01
    assert s["kinetic_energy_per_particle_j"] < s["ke_guard_j"]
    assert cfg.settle.time_s <= s["settle_time_s"] < cfg.settle.max_time_s
    # it stops at the first passing check: settle_time is a whole number of 0.01 s checks (within one step)
    checks = s["settle_time_s"] / 0.01
    assert abs(checks - round(checks)) * 0.01 <= 2 * sim.dt_s
    # recomputed from the state: translational + rotational energy (I = 2/5 m R^2) per grain is the figure
    ke = 0.5 * (sim.mass * (sim.vel**2).sum(axis=1)).sum() + 0.5 * (
        0.4 * sim.mass * sim.radius**2 * (sim.omega**2).sum(axis=1)).sum()
    assert ke / sim.n_active == pytest.approx(s["kinetic_energy_per_particle_j"], rel=1e-9)
    # grains nearly at rest on the scale sqrt(g d) (0.2 m/s): the guard allows an rms speed of
    # sqrt(2e-4 g d) = 0.014 sqrt(g d); the fastest grain (a rattler) is allowed 0.25 sqrt(g d)
    # (measured 0.05-0.09 over seeds 1-4)
    speed = np.linalg.norm(sim.vel, axis=1)
    scale = math.sqrt(G * d)
    assert math.sqrt((speed**2).mean()) < 0.0142 * scale
    assert speed.max() < 0.25 * scale
    # every grain lies on the plug side of the closed outlet, nothing escaped, the bed is at the bottom:
    # 200 grains at a solid fraction ~0.6 fill the cone (6.9 mm) and ~5 mm of cylinder; top grain < 25 mm
    assert sim.n_active == 200
    assert sim.pos[:, 2].min() > 0.0 and sim.pos[:, 2].max() < 0.025
    # net force per grain: one more step, a = dv/dt; the mean |a| is a few % of g at most (the criterion
    # is 1 % of the mean contact force, which in a bed a few grains deep is ~1-2 weights; measured 0.2-1.4 %)
    v_before = sim.vel.copy()
    report, _ = sim.run(1)
    assert report.ok
    accel = np.linalg.norm(sim.vel - v_before, axis=1) / sim.dt_s
    assert accel.mean() < 0.05 * G
    # Hertz overlaps in the bed stay under 1 % of d at the lowered stiffness (physics.md), recomputed from
    # the positions pair by pair
    gap = np.linalg.norm(sim.pos[:, None, :] - sim.pos[None, :, :], axis=2) - (
        sim.radius[:, None] + sim.radius[None, :])
    np.fill_diagonal(gap, np.inf)
    assert -gap.min() < 0.01 * d
    assert -gap.min() > 0.0  # a bed resting under gravity has contacts


# --------------------------------------------------------------------------- 3. determinism


DETERMINISM = dict(discharge__mode="recirculating", settle__time_s=0.05, discharge__max_time_s=0.2,
                   discharge__transient_s=0.1, discharge__fit_time_s=None)


def _series(seed, threads):
    r = silo.run_silo(small_cfg(**DETERMINISM), threads=threads, seed=seed)
    assert r.status == "ok", r.reason
    assert r.summary["threads"] == threads and r.summary["seed"] == seed
    return r


@pytest.mark.parametrize("threads", [1, 2])
def test_same_seed_and_threads_give_identical_bits(threads):
    if threads > numba.config.NUMBA_NUM_THREADS:
        pytest.skip(f"Numba allows {numba.config.NUMBA_NUM_THREADS} thread(s) here")
    # recirculating mode, so the compiled re-insertion's random numbers are covered as well as the insertion
    a = _series(1, threads)
    b = _series(1, threads)
    assert a.mass_in_silo_kg.tobytes() == b.mass_in_silo_kg.tobytes()
    assert a.times_s.tobytes() == b.times_s.tobytes()
    assert a.rate_kg_s == b.rate_kg_s and a.rate_stderr_kg_s == b.rate_stderr_kg_s
    # grains really were re-inserted (the mass above the outlet went up at some record)
    assert np.diff(a.mass_in_silo_kg).max() > 0.0
    assert a.rate_kg_s > 0.0
    if threads == 1:
        # another seed: another fill, so another series (any difference: the run is chaotic)
        c = _series(2, threads)
        assert len(c.mass_in_silo_kg) == len(a.mass_in_silo_kg)
        assert not np.array_equal(c.mass_in_silo_kg, a.mass_in_silo_kg)
        assert c.rate_kg_s != a.rate_kg_s


# --------------------------------------------------------------------------- 4. `dem run` outputs


def _python(*args, timeout=300):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, *args], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_dem_run_writes_the_outputs(tmp_path):
    cfg = small_cfg()
    config = tmp_path / "small.toml"
    config.write_text(config_to_toml(cfg))
    out = tmp_path / "out"
    vtk_every = 10_000
    proc = _python("-m", "dem", "run", str(config), "--out", str(out), "--threads", "1",
                   "--vtk-every", str(vtk_every), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr

    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["reason"] == ""
    assert summary["n_particles"] == 200 and summary["threads"] == 1 and summary["seed"] == cfg.run.seed
    assert config_from_dict(summary["parameters"]) == cfg
    assert summary["dem_version"].startswith(dem.__version__)
    # the machine, so that speeds are compared on the same processor (Linux: /proc/cpuinfo's model name)
    assert summary["cpu"]["logical_cores"] == os.cpu_count()
    cpuinfo = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    if "model name" in cpuinfo:
        assert summary["cpu"]["model"] and f": {summary['cpu']['model']}\n" in cpuinfo
    # the default step is physics.md's rule for these grains, recomputed here (impact speed 1 m/s: the fill
    # top is at 36 mm, a free fall of 0.84 m/s)
    z_top = summary["fill_z_range_m"][1]
    dt_default, _ = expected_dt_limits(cfg, z_top)
    assert summary["dt_s"] == pytest.approx(dt_default, rel=1e-9)
    dt = summary["dt_s"]
    # (the exact step counts with VTK frames on are test_vtk_frames_do_not_change_the_phase_lengths')
    assert summary["settle_time_s"] == pytest.approx(0.1, abs=dt)
    assert summary["steps"]["settle"] >= round(0.1 / dt)
    assert summary["steps"]["discharge"] >= round(0.4 / dt)  # ran to max_time: 0.4 s drains about half
    assert summary["wall_s"] > 0.0 and summary["particle_steps_per_s"] > 0.0
    # particle-steps are counted as spheres in the system at each step: at most 200 x steps over wall_s
    steps = summary["steps"]["settle"] + summary["steps"]["discharge"]
    assert summary["particle_steps_per_s"] * summary["wall_s"] <= 200 * steps * (1 + 1e-9)
    assert summary["particle_steps_per_s"] * summary["wall_s"] >= 200 * summary["steps"]["settle"]

    # mass_time.csv: the header, 100 Hz records since opening, the load cell only going down
    with open(out / "mass_time.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["time_s", "mass_in_silo_kg", "discharged_kg"]
    t, m, q = np.array(rows[1:], dtype=float).T
    # records every record_every steps counted from the opening (record_every = round(0.01 s / dt))
    every = summary["discharge"]["record_every_steps"]
    assert t[0] == 0.0 and np.allclose(np.diff(t), every * dt, rtol=1e-9) and abs(every * dt - 0.01) <= dt
    assert len(t) >= 1 + round(0.4 / dt) // summary["discharge"]["record_every_steps"]
    assert m[0] == pytest.approx(summary["inserted_mass_kg"], rel=1e-12)
    assert np.all(np.diff(m) <= 0.0)
    np.testing.assert_allclose(q, m[0] - m, rtol=0, atol=1e-15)
    assert m[-1] < 0.75 * m[0]
    # the rate is the OLS slope over the 0.1-0.4 s window of the file's own numbers, with its standard error
    sel = (t >= 0.1) & (t <= 0.4)
    slope, intercept = np.polyfit(t[sel], m[sel], 1)
    assert summary["rate_kg_s"] > 0.0
    assert summary["rate_kg_s"] == pytest.approx(-slope, rel=1e-6)  # CSV keeps repr(): full precision
    resid = m[sel] - (slope * t[sel] + intercept)
    se = math.sqrt((resid**2).sum() / (sel.sum() - 2) / ((t[sel] - t[sel].mean()) ** 2).sum())
    assert summary["rate_stderr_kg_s"] == pytest.approx(se, rel=1e-4)
    assert 0.0 < summary["rate_stderr_kg_s"] < 0.1 * summary["rate_kg_s"]
    assert f"rate = {summary['rate_kg_s']:.4g}" in proc.stdout

    # VTK: one frame at the start, then one every vtk_every steps; readable by meshio with the fields
    frames = sorted(out.glob("particles_*.vtu"))
    assert len(frames) == 1 + steps // vtk_every
    pvd = ET.parse(out / "particles.pvd").getroot()
    datasets = pvd.find("Collection").findall("DataSet")
    assert [ds.get("file") for ds in datasets] == [f.name for f in frames]
    times = [float(ds.get("timestep")) for ds in datasets]
    assert times[0] == 0.0 and np.all(np.diff(times) > 0)
    assert times[-1] == pytest.approx((steps // vtk_every) * vtk_every * dt, rel=1e-9)
    first = meshio.read(frames[0])
    last = meshio.read(frames[-1])
    for mesh in (first, last):
        n = len(mesh.points)
        assert mesh.point_data["velocity"].shape == (n, 3)
        np.testing.assert_allclose(mesh.point_data["radius"], 0.002, rtol=1e-12)
        ids = mesh.point_data["id"]
        assert len(np.unique(ids)) == n and ids.min() >= 0 and ids.max() < 200
    # the first frame is the fill: all 200 at rest inside the insertion region
    z_min, z_max = summary["fill_z_range_m"]
    assert len(first.points) == 200 and np.all(first.point_data["velocity"] == 0.0)
    assert np.all((first.points[:, 2] > z_min) & (first.points[:, 2] < z_max))
    assert np.all(np.hypot(first.points[:, 0], first.points[:, 1]) < 0.02 - 0.003)
    # the last frame is in the discharge: fewer grains (removed below exit_z), some moving
    assert len(last.points) < 200
    assert np.abs(last.point_data["velocity"]).max() > 0.1


def test_vtk_frames_do_not_change_the_phase_lengths(tmp_path):
    # settle.time_s and discharge.max_time_s are simulated times: writing frames every 500 steps must not
    # change how many steps each phase takes (round(T / dt), as without frames)
    cfg = small_cfg(settle__time_s=0.02, discharge__max_time_s=0.04, discharge__fit_time_s=None)
    sim, _ = silo.build_simulation(cfg, threads=1, seed=1)
    dt = sim.dt_s
    with dem.output.VtkSeriesWriter(tmp_path) as vtk:
        phase = silo._Phase(sim, "settle", False, vtk, 500, 0.02)
        s = silo.settle(sim, cfg, phase)
        assert phase.steps == round(0.02 / dt)
        assert s["settle_time_s"] == pytest.approx(phase.steps * dt, rel=1e-12)
        phase = silo._Phase(sim, "discharge", False, vtk, 500, 0.04)
        _, d = silo.discharge(sim, cfg, phase)
        assert phase.steps == round(0.04 / dt)
        assert d["discharge_time_s"] == pytest.approx(phase.steps * dt, rel=1e-12)


# --------------------------------------------------------------------------- 5. bad input


def _assert_one_line_error(proc, *words):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dem: error: "), proc.stderr
    for word in words:
        assert word in lines[0]
    return lines[0]


def test_dt_above_the_stability_limit_stops_before_compute(tmp_path):
    cfg = small_cfg()
    _, z_top = silo.fill_z_range_m(cfg)
    _, limit = expected_dt_limits(cfg, z_top)  # 1.52e-5 s here: 1/10 of the Hertz time binds, not 0.4 T_R
    config = tmp_path / "bad.toml"
    config.write_text(config_to_toml(cfg).replace("[run]\n", f"[run]\ndt_s = {1.3 * limit!r}\n"))
    with pytest.raises(ConfigError, match="run.dt_s"):  # refused when the config is read, before any compute
        load_config(config)
    out = tmp_path / "out"
    proc = _python("-m", "dem", "run", str(config), "--out", str(out), "--threads", "1", "--no-progress")
    line = _assert_one_line_error(proc, "run.dt_s", "stability limit")
    # the limit quoted is physics.md's, to the 4 digits printed
    quoted = float(re.search(r"stability limit ([0-9.eE+-]+) s", line).group(1))
    assert quoted == pytest.approx(limit, rel=1e-3)
    assert not out.exists()  # stopped before any compute: not even the output folder


def test_dt_limit_is_the_boundary():
    # just under the limit is accepted and used as given; just over it is refused (API: ConfigError)
    cfg = small_cfg()
    _, z_top = silo.fill_z_range_m(cfg)
    _, limit = expected_dt_limits(cfg, z_top)
    sim, info = silo.build_simulation(with_overrides(cfg, {"run.dt_s": 0.99 * limit}), threads=1, seed=1)
    assert sim.dt_s == info["dt_s"] == 0.99 * limit
    assert info["time_step_limits"]["max_dt_s"] == pytest.approx(limit, rel=1e-9)
    with pytest.raises(ConfigError, match=r"run\.dt_s .* above the stability limit"):
        silo.run_silo(with_overrides(cfg, {"run.dt_s": 1.01 * limit}), threads=1)


def test_unfittable_fill_stops_before_compute(tmp_path):
    # 2000 grains of 4 mm (6.7e-5 m^3 of solid) cannot be poured into r < 17 mm, 10.9 < z < 30 mm
    # (1.7e-5 m^3): validation names fill.z_max_m and the height that would do
    config = tmp_path / "full.toml"
    config.write_text(TINY.read_text().replace("count = 400", "count = 2000").replace(
        "[fill]\n", "[fill]\nz_max_m = 0.03\n"))
    out = tmp_path / "out"
    proc = _python("-m", "dem", "run", str(config), "--out", str(out), "--no-progress", timeout=120)
    _assert_one_line_error(proc, "fill.z_max_m = 0.03", "cannot fit")
    assert not out.exists()


@pytest.mark.parametrize("count", [200, 400])
def test_the_largest_allowed_fill_fraction_can_be_filled(count):
    # validation accepts fill.packing_fraction up to 0.3, so a fill at 0.3 must insert without an error
    # (otherwise "cannot fit" would only surface at insertion); all grains inside, none overlapping
    cfg = small_cfg(particles__count=count, fill__packing_fraction=0.3)
    sim, info = silo.build_simulation(cfg, threads=1, seed=5)
    z_min, z_max = info["fill_z_range_m"]
    r = sim.radius[0]
    assert np.all((sim.pos[:, 2] >= z_min + r - 1e-12) & (sim.pos[:, 2] <= z_max - r + 1e-12))
    assert np.all(np.hypot(sim.pos[:, 0], sim.pos[:, 1]) <= silo.fill_region_radius_m(cfg) - r + 1e-12)
    gap = np.linalg.norm(sim.pos[:, None, :] - sim.pos[None, :, :], axis=2) - 2 * r
    np.fill_diagonal(gap, np.inf)
    assert gap.min() >= -1e-12
    # and the solid fraction of the region is the 0.3 asked for
    solids = count * math.pi / 6 * cfg.particles.diameter_m**3
    region = math.pi * silo.fill_region_radius_m(cfg) ** 2 * (z_max - z_min)
    assert solids / region == pytest.approx(0.3, rel=1e-9)


# --------------------------------------------------------------------------- 6. blow-ups


def _pair_sim(positions, velocities=None, dt=1e-6):
    law = pair_law(8.95e7, 0.25, 8.95e7, 0.25, 0.5, 0.3, 0.01)
    wall_law = pair_law(8.95e7, 0.25, 2.08e9, 0.3, 0.6, 0.25, 0.01)
    return Simulation(positions, 0.002, 2500.0, law, wall_law, [], dt, velocities_m_s=velocities, threads=1,
                      domain_lo_m=(-0.1, -0.1, -0.1), domain_hi_m=(0.1, 0.1, 0.1))


def test_overlapping_spheres_fail_at_the_first_step():
    # two 4 mm spheres set 30 % of a diameter into each other: over the 5 % guard (engine.MAX_OVERLAP_RATIO)
    sim = _pair_sim([[0.0, 0.0, 0.0], [0.0, 0.0, 0.7 * 0.004]])
    report, _ = sim.run(100)
    assert not report.ok and report.status == engine.FAIL_OVERLAP
    assert report.steps == 1
    assert "overlap above 5 %" in report.reason
    # one step of sane-overlap contact is fine: 1 % of d runs 100 steps
    ok, _ = _pair_sim([[0.0, 0.0, 0.0], [0.0, 0.0, 0.99 * 0.004]]).run(100)
    assert ok.ok and ok.steps == 100 and ok.reason == ""


def test_nan_and_escape_are_reported():
    report, _ = _pair_sim([[0.0, 0.0, 0.0]], velocities=[[math.nan, 0.0, 0.0]]).run(10)
    assert report.status == engine.FAIL_NAN and report.steps == 1 and "NaN" in report.reason
    # a sphere beyond the domain radius (0.1 m) is outside: walls leaked
    report, _ = _pair_sim([[0.15, 0.0, 0.0]]).run(10)
    assert report.status == engine.FAIL_OUTSIDE and report.steps == 1 and "left the domain" in report.reason


def test_a_huge_time_step_blows_up_a_settled_bed():
    # the limit check refuses a big dt up front, so raise it behind its back: 50x the limit on a resting bed
    cfg = small_cfg(settle__time_s=0.05)
    sim, info, _ = settled(cfg)
    sim.dt_s = 50 * info["time_step_limits"]["max_dt_s"]
    sim.set_wall_active(silo.PLUG_WALL, False)
    report, _ = sim.run(2000)
    assert not report.ok
    assert report.status in (engine.FAIL_NAN, engine.FAIL_OVERLAP, engine.FAIL_OUTSIDE)
    assert report.reason == engine.STATUS_TEXT[report.status]
    assert report.steps < 2000


def test_run_that_blows_up_in_discharge_is_failed_with_no_rate(tmp_path, monkeypatch, capsys):
    # run_silo's discharge with the step raised 50x past the stability limit once the outlet opens
    original = silo.discharge
    cfg = small_cfg(settle__time_s=0.05)
    _, limit = expected_dt_limits(cfg, silo.fill_z_range_m(cfg)[1])

    def discharge_with_huge_dt(sim, cfg, phase, **kwargs):
        sim.dt_s = 50 * limit
        return original(sim, cfg, phase, **kwargs)

    monkeypatch.setattr(silo, "discharge", discharge_with_huge_dt)
    config = tmp_path / "small.toml"
    config.write_text(config_to_toml(cfg))
    out = tmp_path / "out"
    code = main(["run", str(config), "--out", str(out), "--threads", "1", "--no-progress"])
    assert code == 1  # cli: 1 = a run that ended with status failed
    err = capsys.readouterr().err
    assert err.startswith("dem: run failed: discharge: ")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert summary["reason"].startswith("discharge: ")
    assert summary["reason"].removeprefix("discharge: ") in engine.STATUS_TEXT.values()
    assert summary["rate_kg_s"] is None and summary["rate_stderr_kg_s"] is None and summary["rate_fit"] is None
    assert summary["discharge"]["ok"] is False
    # stopped at the blow-up, within a few hundred of the 1000 (huge) steps that 0.4 s would take
    assert summary["steps"]["discharge"] < 500


def test_bed_that_cannot_settle_in_time_is_failed_with_no_rate(tmp_path):
    # quasi_static with only 0.02 s allowed: the grains are still in free fall (no contacts), so the
    # criterion cannot pass; the run must say so and not open the outlet
    cfg = small_cfg(settle__mode="quasi_static", settle__time_s=0.01, settle__max_time_s=0.02,
                    settle__check_every_s=0.005)
    result = silo.run_silo(cfg, out_dir=tmp_path, threads=1)
    assert result.status == "failed"
    assert result.reason.startswith("settle: bed not quasi-static after settle.max_time_s = 0.02 s")
    assert result.rate_kg_s is None and result.rate_stderr_kg_s is None
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["rate_kg_s"] is None
    assert summary["settle"]["settled"] is False
    assert summary["settle"]["settle_time_s"] == pytest.approx(0.02, abs=summary["dt_s"])
    assert summary["steps"]["discharge"] == 0
    rows = (tmp_path / "mass_time.csv").read_text().splitlines()
    assert rows == ["time_s,mass_in_silo_kg,discharged_kg"]  # no made-up record
