"""The silo-discharge scenario of the seed paper: fill, settle, open, discharge, fit the rate.

Geometry (z up, outlet plane at z = 0): a conical hopper from the outlet radius at z = 0 to the cylinder
radius at the hopper height, a cylinder above it, and a plug plane at z = 0 that holds the grains until
the outlet opens. Grains that fall below `discharge.exit_z_m` leave the simulation (emptying silo) or
are put back at the top of the column (recirculating silo). The mass "in the silo" is the mass of grains
above the outlet plane, as the paper's load cells weighed it, recorded at `discharge.record_hz`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import dem
from dem import analysis, engine, geometry, output, walls
from dem.checkpoint import RunCheckpoint
from dem.config import (ConfigError, SiloConfig, check_threads, config_to_dict, fill_region_radius_m,
                        fill_z_range_m, longest_settle_s, particle_count, run_time_step_limits, validated_contact_laws)
from dem.constants import rest_ke_guard_j
from dem.engine import R_ABOVE, R_BELOW, R_EXIT_MASS, R_TIME
from dem.insertion import insert_spheres
from dem.materials import PairLaw
from dem.phases import Phase, particle_radii_m, start_run, write_frame
from dem.simulation import Simulation
from dem.summary import code_version, provenance

_Phase = Phase  # its name here before dem.phases (tests/test_silo.py runs phases with it)

PLUG_WALL = 2  # index of the plug plane in the wall list


@dataclass
class SiloResult:
    status: str  # "ok" | "failed"
    reason: str
    rate_kg_s: float | None
    rate_stderr_kg_s: float | None
    times_s: np.ndarray  # since opening
    mass_in_silo_kg: np.ndarray
    discharged_kg: np.ndarray
    wall_s: float
    summary: dict = field(default_factory=dict)


def silo_walls(cfg: SiloConfig) -> list[np.ndarray]:
    g = cfg.geometry
    cone, cylinder = geometry.silo_meridian_m(g.cylinder_diameter_m, g.cylinder_height_m, g.outlet_diameter_m,
                                              g.hopper_half_angle_deg)
    return [
        walls.frustum(*cone),  # hopper cone
        walls.frustum(*cylinder),
        walls.plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),  # plug over the outlet (PLUG_WALL)
    ]


def choose_time_step(cfg: SiloConfig, radius_min_m: float, z_top_m: float,
                     laws: tuple[PairLaw, PairLaw] | None = None) -> tuple[float, dict]:
    """(dt, the limits as a dict): the user's run.dt_s, else the default from the run's own parameters
    (its contact `laws` when the caller has built them).

    A dt_s above the stability limit never gets here: validation (dem.config) refuses it at the smallest
    radius the size distribution can draw, where the limit is lowest.
    """
    limits = run_time_step_limits(cfg, radius_min_m, z_top_m, laws)
    dt = limits.default_dt_s if cfg.run.dt_s is None else cfg.run.dt_s
    return dt, dataclasses.asdict(limits)


def inserted_grains(cfg: SiloConfig, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(radii m, centres m (n, 3)) of the grains a run at `seed` starts from, before any step: the sizes drawn
    and the random insertion in the fill region. One home for them, so that another code can start from the
    same fill (studies/agreement_yade loads them into YADE). Raises ConfigError when the region is too small."""
    radii = particle_radii_m(cfg, particle_count(cfg), seed)
    z_min, z_max = fill_z_range_m(cfg)
    try:
        positions = insert_spheres(radii, fill_region_radius_m(cfg), z_min, z_max, seed)
    except ValueError as exc:
        raise ConfigError(f"fill: {exc}") from None
    return radii, positions


def build_simulation(cfg: SiloConfig, *, threads: int | None, seed: int) -> tuple[Simulation, dict]:
    """Insert the grains above the hopper, behind the closed plug. Raises ConfigError before any compute.

    The config is validated here, once per run, and its contact laws built once (`validated_contact_laws`).
    """
    # `seed` stands for run.seed
    law_pp, law_pw = validated_contact_laws(dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, seed=seed)))
    check_threads(threads)
    radii, positions = inserted_grains(cfg, seed)
    n = radii.size
    z_min, z_max = fill_z_range_m(cfg)
    dt, dt_info = choose_time_step(cfg, float(radii.min()), z_max, (law_pp, law_pw))
    p = cfg.particles
    g = cfg.geometry
    r_cyl = 0.5 * g.cylinder_diameter_m
    d_max = 2.0 * float(radii.max())
    exit_z = cfg.discharge.exit_z_m
    sim = Simulation(
        positions, radii, p.density_kg_m3, law_pp, law_pw, silo_walls(cfg), dt,
        domain_lo_m=(-r_cyl - d_max, -r_cyl - d_max, exit_z - 2 * d_max),
        domain_hi_m=(r_cyl + d_max, r_cyl + d_max, g.cylinder_height_m + d_max),
        skin_m=cfg.run.skin_fraction * 2.0 * float(radii.mean()), exit_z_m=exit_z,
        exit_mode="recirculate" if cfg.discharge.mode == "recirculating" else "remove",
        threads=threads, seed=seed + 1, local_damping=cfg.contact.nonviscous_damping,
        damping_velocity=cfg.contact.damping_velocity)
    info = {"dt_s": dt, "time_step_limits": dt_info, "fill_z_range_m": [z_min, z_max], "n_particles": n,
            "particle_mass_kg": float(sim.mass.sum())}
    return sim, info


def settle(sim: Simulation, cfg: SiloConfig, phase: Phase, resume: dict | None = None,
           on_chunk=None) -> dict:
    """Let the grains fall onto the plug and come to rest.

    fixed_time: run settle.time_s. quasi_static: after at least settle.time_s, stop at the first check
    (every settle.check_every_s) where YADE's unbalanced-force ratio is below the threshold and the mean
    kinetic energy per grain is below the guard (default `dem.constants.rest_ke_guard_j`, 1e-4 m g d).
    resume: the loop state a checkpoint saved; on_chunk(state): called after every check (checkpoints).
    """
    s = cfg.settle
    dt = sim.dt_s
    mean_mass = float(sim.mass.mean())
    ke_guard = s.kinetic_energy_per_particle_j
    if ke_guard is None:
        ke_guard = rest_ke_guard_j(mean_mass, float(sim.radius.mean()))
    check_steps = max(1, round(s.check_every_s / dt))
    info = {"mode": s.mode, "ke_guard_j": ke_guard, "criterion_ratio": s.unbalanced_force_ratio}
    t_min = s.time_s
    t_max = longest_settle_s(s)
    n_max = round(t_max / dt)
    steps = 0
    settled = s.mode == "fixed_time"
    report = None
    if resume is not None:
        steps, info = resume["steps"], resume["info"]
    while steps < n_max:
        n = min(check_steps, n_max - steps)
        report = phase.run(n, diag_last=True)
        steps += report.steps if report else 0
        if report is None or not report.ok:
            break
        ratio = sim.unbalanced_force_ratio()
        ke = sim.kinetic_energy_j() / max(1, sim.n_active)
        info.update(unbalanced_force_ratio=ratio, kinetic_energy_per_particle_j=ke)
        if s.mode == "quasi_static" and steps * dt >= t_min and ratio < s.unbalanced_force_ratio and ke < ke_guard:
            settled = True
            break
        if on_chunk is not None and steps < n_max:
            on_chunk({"steps": steps, "info": dict(info)})
    alive = sim.active == engine.ACTIVE
    # the settled bed's height: the 99th percentile of the grain centres (a robust top of a heaped surface;
    # add a radius for the surface); with the hopper volume it gives the settled bulk density
    bed_top = float(np.quantile(sim.pos[alive, 2], 0.99)) if alive.any() else 0.0
    info.update(settled=settled, settle_time_s=steps * dt, ok=bool(report is None or report.ok),
                reason=report.reason if report is not None and not report.ok else "", bed_top_m=bed_top)
    if report is not None and report.ok and not settled:
        info["reason"] = (f"bed not quasi-static after settle.max_time_s = {t_max} s (unbalanced-force ratio "
                          f"{info.get('unbalanced_force_ratio', math.nan):.3g} > {s.unbalanced_force_ratio}): raise "
                          "settle.max_time_s or the threshold")
        info["ok"] = False
    return info


# the discharge runs in calls of this much simulated time (shorter when checkpoints are due more often)
DISCHARGE_CHUNK_S = 0.05


def discharge(sim: Simulation, cfg: SiloConfig, phase: Phase, resume: dict | None = None,
              on_chunk=None, chunk_s: float = DISCHARGE_CHUNK_S) -> tuple[np.ndarray, dict]:
    """Remove the plug and record the mass above the outlet until the silo is empty or max_time_s.

    resume: the loop state a checkpoint saved (the opening is not redone); on_chunk(state): called after
    every chunk of `chunk_s` simulated seconds (checkpoints; the empty-silo stop is checked there too)."""
    d = cfg.discharge
    dt = sim.dt_s
    record_every = max(1, round(1.0 / (d.record_hz * dt)))
    n_max = round(d.max_time_s / dt)
    chunk = max(1, round(chunk_s / dt))  # records follow the step counter, not the chunk boundaries
    report = None
    if resume is not None:
        records, above, steps = resume["records"], resume["above"], resume["steps"]
    else:
        records = np.zeros((n_max // record_every + 2, engine.N_RECORD_COLUMNS))
        above = float(sim.mass[(sim.active == engine.ACTIVE) & (sim.pos[:, 2] > 0)].sum())
        # the first record is the closed silo at the moment of opening (time 0, nothing below or out)
        records[0, R_ABOVE] = above
        sim.n_records = 1
        sim.counters[engine.C_RECORD_ORIGIN] = sim.counters[engine.C_STEPS]  # records every 1/record_hz from here
        if d.mode == "recirculating":
            alive = sim.active == engine.ACTIVE
            bed_top = float(np.quantile(sim.pos[alive, 2], 0.99)) if alive.any() else 0.0
            d_mean = 2.0 * float(sim.radius.mean())
            sim.reinsert_box[:] = (fill_region_radius_m(cfg), bed_top + d_mean, bed_top + 4.0 * d_mean)
        sim.set_wall_active(PLUG_WALL, False)
        steps = 0
    while steps < n_max:
        report = phase.run(min(chunk, n_max - steps), record_every=record_every, records=records)
        steps += report.steps
        if not report.ok:
            break
        last = sim.n_records - 1
        if d.mode == "empty" and records[last, R_ABOVE] <= 1e-3 * above and records[last, R_BELOW] == 0.0:
            break
        if on_chunk is not None and steps < n_max:
            on_chunk({"records": records, "above": above, "steps": steps})
    n_rec = sim.n_records
    rec = records[:n_rec].copy()
    # times since opening from the step index (record k is k * record_every steps after it), not a difference
    # of two summed times: at 200 Hz the record of 0.15 s reads 0.15, not 0.15000000000000002
    rec[:, R_TIME] = np.arange(n_rec) * record_every * dt
    info = {"mode": d.mode, "record_every_steps": record_every, "discharge_time_s": steps * dt,
            "initial_mass_in_silo_kg": above, "ok": bool(report is None or report.ok),
            "reason": report.reason if report is not None and not report.ok else ""}
    if d.mode == "recirculating":
        info["reinsert_box_m"] = sim.reinsert_box.tolist()
    return rec, info


def fit_rate(rec: np.ndarray, cfg: SiloConfig) -> analysis.RateFit:
    d = cfg.discharge
    if d.mode == "recirculating":
        return analysis.steady_rate(rec[:, R_TIME], rec[:, R_EXIT_MASS], d.transient_s)
    return analysis.emptying_rate(rec[:, R_TIME], rec[:, R_ABOVE], d.fit_fraction, d.fit_time_s)


@dataclass
class PhaseResults:
    """What the phases of a run gave: the settle's and the discharge's info and performance, the records
    (columns `dem.engine.R_*`, times since opening), the rate fit, and the run's status and reason."""

    settle_info: dict
    settle_perf: dict
    records: np.ndarray = field(default_factory=lambda: np.zeros((0, engine.N_RECORD_COLUMNS)))
    discharge_info: dict = field(default_factory=dict)
    discharge_perf: dict = field(default_factory=dict)
    fit: analysis.RateFit | None = None
    status: str = "ok"
    reason: str = ""

    def mass_time(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times since opening s, mass in the silo kg, discharged kg): the columns of mass_time.csv."""
        rec = self.records
        if not len(rec):
            return np.zeros(0), np.zeros(0), np.zeros(0)
        return rec[:, R_TIME], rec[:, R_ABOVE], rec[0, R_ABOVE] - rec[:, R_ABOVE]


def run_summary(cfg: SiloConfig, sim: Simulation, phases: PhaseResults, *, seed: int, version: str,
                build_info: dict, wall_s: float, checkpoint: dict | None) -> dict[str, Any]:
    """Everything summary.json says about a run: its status and rate fit, the fill (`build_info` of
    `dem.silo.build_simulation`), both phases, performance, the parameters, versions and host, and the
    `checkpoint` entry (None for a run without checkpoints)."""
    fit, settle_info, discharge_info = phases.fit, phases.settle_info, phases.discharge_info
    return {
        "status": phases.status,
        "reason": phases.reason,
        "rate_kg_s": fit.rate_kg_s if fit else None,
        "rate_stderr_kg_s": fit.stderr_kg_s if fit else None,
        "rate_fit": dataclasses.asdict(fit) if fit else None,
        "n_particles": build_info["n_particles"],
        "inserted_mass_kg": build_info["particle_mass_kg"],
        "dt_s": build_info["dt_s"],
        "time_step_limits": build_info["time_step_limits"],
        "fill_z_range_m": build_info["fill_z_range_m"],
        "steps": {"settle": round(settle_info["settle_time_s"] / sim.dt_s),
                  "discharge": round(discharge_info.get("discharge_time_s", 0.0) / sim.dt_s)},
        "settle_time_s": settle_info["settle_time_s"],
        "settled_bed_top_m": settle_info["bed_top_m"],
        "settle": settle_info,
        "discharge": discharge_info,
        "wall_s": wall_s,
        "phases": {"settle": phases.settle_perf, "discharge": phases.discharge_perf},
        "particle_steps_per_s": sim.particle_steps / wall_s if wall_s > 0 else None,
        "threads": sim.threads,
        "seed": seed,
        "parameters": config_to_dict(cfg),
        "dem_version": version,
        "package_version": dem.__version__,
        **provenance(),
        "state_bytes_per_particle": sim.state_bytes_per_particle(),
        "checkpoint": checkpoint,
    }


def run_phases(sim: Simulation, cfg: SiloConfig, run_state: dict, ckpt: RunCheckpoint | None, *,
               progress: bool, vtk: output.VtkSeriesWriter | None, vtk_every: int | None,
               wall_s: Callable[[], float]) -> PhaseResults:
    """Settle (unless the checkpoint resumes in the discharge, with the settle's results in `run_state`), then,
    if the bed settled, discharge and fit the rate. `wall_s()`: the run's wall time so far, for checkpoints."""

    def on_chunk(phase: str):
        return None if ckpt is None else ckpt.on_chunk(sim, phase, wall_s, vtk)

    def resume(phase: str) -> dict | None:
        return None if ckpt is None else ckpt.phase_state(phase)

    if ckpt is not None and ckpt.resumed_phase == "discharge":
        res = PhaseResults(run_state["settle_info"], run_state["settle_perf"])
    else:
        phase = Phase(sim, "settle", progress, vtk, vtk_every, longest_settle_s(cfg.settle))
        settle_info = settle(sim, cfg, phase, resume=resume("settle"), on_chunk=on_chunk("settle"))
        res = PhaseResults(settle_info, phase.close())
        run_state["settle_info"], run_state["settle_perf"] = res.settle_info, res.settle_perf
    if not res.settle_info["ok"]:
        res.status, res.reason = "failed", f"settle: {res.settle_info['reason']}"
        return res
    phase = Phase(sim, "discharge", progress, vtk, vtk_every, cfg.discharge.max_time_s)
    # checkpoints are taken between chunks: no longer than the checkpoint interval
    chunk_s = DISCHARGE_CHUNK_S if ckpt is None else min(DISCHARGE_CHUNK_S, ckpt.every_s)
    res.records, res.discharge_info = discharge(sim, cfg, phase, resume=resume("discharge"),
                                                on_chunk=on_chunk("discharge"), chunk_s=chunk_s)
    res.discharge_perf = phase.close()
    if not res.discharge_info["ok"]:
        res.status, res.reason = "failed", f"discharge: {res.discharge_info['reason']}"
        return res
    try:
        res.fit = fit_rate(res.records, cfg)
    except analysis.RateFitError as exc:
        res.status, res.reason = "failed", str(exc)
    return res


def run_silo(cfg: SiloConfig, *, out_dir: str | Path | None = None, threads: int | None = None,
             seed: int | None = None, vtk_every: int | None = None, progress: bool = False,
             checkpoint: str | Path | None = None, checkpoint_every_s: float = 0.01,
             resume_across_versions: bool = False) -> SiloResult:
    """Fill, settle, open and discharge the silo of `cfg`; fit the discharge rate.

    Raises ConfigError for an invalid config, seed, thread count or checkpoint interval, and OSError naming
    out_dir when a file cannot be written there (both before any compute). A run that blows up or cannot settle
    returns status "failed" with the reason and no rate. With out_dir, writes mass_time.csv,
    summary.json and (vtk_every > 0) particles_*.vtu + particles.pvd there.

    checkpoint: a file to save the run's state in every `checkpoint_every_s` of simulated time and to
    resume from when it exists (see dem.checkpoint); it is removed once the run has finished.
    resume_across_versions: accept a checkpoint written at another thread count or DEM version (same config
    and seed); the summary's checkpoint.lineage lists the earlier (dem_version, threads, steps) segments.
    """
    if checkpoint is not None and not (math.isfinite(checkpoint_every_s) and checkpoint_every_s > 0):
        raise ConfigError(f"checkpoint_every_s = {checkpoint_every_s}: must be a finite number > 0 (simulated seconds)")
    seed = cfg.run.seed if seed is None else int(seed)
    version = code_version()  # of the code this process imported, not of the checkout when the run ends
    t_start = time.perf_counter()
    sim, build_info = build_simulation(cfg, threads=threads, seed=seed)
    run = start_run(sim, cfg, out_dir=out_dir, checkpoint=checkpoint, checkpoint_every_s=checkpoint_every_s,
                    seed=seed, version=version, resume_across_versions=resume_across_versions,
                    vtk_every=vtk_every, t_start=t_start)
    out, ckpt, run_state, vtk, wall_s = run.out, run.ckpt, run.run_state, run.vtk, run.wall_s
    phases = run_phases(sim, cfg, run_state, ckpt, progress=progress, vtk=vtk, vtk_every=vtk_every, wall_s=wall_s)
    if vtk is not None:
        vtk.close()
    wall = wall_s()
    summary = run_summary(cfg, sim, phases, seed=seed, version=version, build_info=build_info, wall_s=wall,
                          checkpoint=None if ckpt is None else ckpt.summary())
    times, mass_in_silo, discharged = phases.mass_time()
    if out is not None:
        output.write_mass_time_csv(out / "mass_time.csv", times, mass_in_silo, discharged)
        output.write_summary_json(out / "summary.json", summary)
    if ckpt is not None:
        ckpt.remove()  # the run is complete: its outputs are final
    return SiloResult(phases.status, phases.reason, summary["rate_kg_s"], summary["rate_stderr_kg_s"], times,
                      mass_in_silo, discharged, wall, summary)
