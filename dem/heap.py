"""The lifted-cylinder (angle-of-repose) test: settle in a standing cylinder, lift it, fit the heap's angle.

Geometry (z up, base plate at z = 0): a disc of diameter `heap.base_diameter_m` covered by glued grains
(`glued_base`), and a cylinder (`dem.walls.LIFTED_CYLINDER`) standing on the plate. The grains are inserted
in the cylinder and settle for `heap.settle_time_s` (a bed not yet at rest settles on, up to
`heap.settle_max_time_s`); the cylinder then rises at `heap.lift_speed_m_s` until its rim is one grain
diameter above the highest grain, and is removed; the heap rests until its kinetic energy
per grain falls below the guard; its angle is fitted to its free surface (`fit_heap_angle`). Grains that roll
off the base's rim fall below it and leave.

Glued grains are spheres of the fill's size distribution that never move: infinite mass and inertia
(inverse mass and inertia 0), so the compiled loop's kick leaves them at rest and a contact with one acts as
with a wall of that sphere's shape, with the pair law's R* = Ri Rj / (Ri + Rj) and m* = the moving grain's
mass (docs/physics.md, "The heap's base").

`run_heap(cfg)` is the Python entry point (a validated `dem.config.HeapConfig`, e.g. `config_from_dict(d)` of
a document with a [heap] table); it returns a `HeapResult` whose `summary` is what summary.json holds.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import theilslopes

import dem
from dem import engine, output, schema, walls
from dem.checkpoint import RunCheckpoint
from dem.config import (ConfigError, HeapConfig, check_threads, config_to_dict, heap_base_top_m, heap_fill_z_range_m,
                        heap_glued_count, max_diameter_m, particle_count, run_time_step_limits,
                        validated_contact_laws)
from dem.constants import rest_ke_guard_j
from dem.insertion import insert_spheres
from dem.phases import Phase as _Phase, particle_radii_m, start_run, write_frame
from dem.simulation import Simulation
from dem.summary import code_version, provenance

BASE_WALL, CYLINDER_WALL = 0, 1  # indices in the wall list
# grains below this many largest diameters under the plate have fallen off the base: they leave
EXIT_DEPTH_DIAMETERS = 2.0
# the radial room of the domain beyond the base's rim, in largest diameters (a grain rolling off the rim
# moves outward while it falls to the exit height)
DOMAIN_MARGIN_DIAMETERS = 20.0
# glued grains are placed at least this fraction of their radius clear of each other and of the cylinder's
# wall, so no two touch (two infinite masses in contact would give m* = 1 / 0)
GLUE_CLEARANCE = 1e-3
# the angle needs a flank line in at least this share of the azimuth sectors (and 2): from fewer, their mean reads
# a few sides of the heap and their spread is no standard error, so the run fails, saying so
MIN_SECTOR_FRACTION = 0.5


@dataclass
class HeapResult:
    status: str  # "ok" | "failed"
    reason: str
    angle_deg: float | None
    angle_stderr_deg: float | None
    wall_s: float
    summary: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- geometry


def glued_base(radii_m: np.ndarray, base_radius_m: float, cylinder_radius_m: float, seed: int) -> np.ndarray:
    """Centres (N, 3) of glued grains lying on the plate (z = radius), placed by random sequential addition
    in the disc r < base_radius_m - radius, none within GLUE_CLEARANCE of another or of the cylinder wall's
    footprint (a groove one grain wide under the wall, so the standing cylinder touches none).

    Raises ValueError when the cover asked for cannot be placed (2-D random addition jams near 0.547).
    """
    rng = np.random.default_rng(seed)
    n = radii_m.shape[0]
    r_max = float(radii_m.max()) if n else 0.0
    cell = 2.0 * r_max * (1.0 + GLUE_CLEARANCE)
    grid: dict[tuple[int, int], list[int]] = {}
    pos = np.zeros((n, 3))
    placed = 0
    for _ in range(200 * n):
        if placed == n:
            break
        rad = radii_m[placed]
        rr = (base_radius_m - rad) * math.sqrt(rng.random())
        phi = 2.0 * math.pi * rng.random()
        if abs(rr - cylinder_radius_m) < rad * (1.0 + GLUE_CLEARANCE):
            continue
        x, y = rr * math.cos(phi), rr * math.sin(phi)
        cx, cy = int(math.floor(x / cell)), int(math.floor(y / cell))
        free = True
        for gx in (cx - 1, cx, cx + 1):
            for gy in (cy - 1, cy, cy + 1):
                for j in grid.get((gx, gy), ()):
                    gap = (rad + radii_m[j]) * (1.0 + GLUE_CLEARANCE)
                    if (x - pos[j, 0]) ** 2 + (y - pos[j, 1]) ** 2 < gap * gap:
                        free = False
                        break
        if not free:
            continue
        pos[placed] = (x, y, rad)
        grid.setdefault((cx, cy), []).append(placed)
        placed += 1
    if placed < n:
        raise ValueError(f"only {placed} of {n} glued grains fit the base: lower heap.base_cover_fraction")
    return pos


def build_simulation(cfg: HeapConfig, *, threads: int | None, seed: int) -> tuple[Simulation, dict]:
    """The glued base, then the fill in the standing cylinder. Raises ConfigError before any compute."""
    law_pp, law_pw = validated_contact_laws(dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, seed=seed)))
    check_threads(threads)
    h = cfg.heap
    n = particle_count(cfg)
    n_glued = heap_glued_count(cfg)
    radii_all = particle_radii_m(cfg, n + n_glued, seed)
    radii_glued, radii = radii_all[:n_glued], radii_all[n_glued:]
    r_cyl = 0.5 * h.cylinder_diameter_m
    r_base = 0.5 * h.base_diameter_m
    d_max = max_diameter_m(cfg.particles)
    z_min, z_max = heap_fill_z_range_m(cfg)
    limits = run_time_step_limits(cfg, float(radii_all.min()), z_max, (law_pp, law_pw))
    dt = limits.default_dt_s if cfg.run.dt_s is None else cfg.run.dt_s
    try:
        glued = glued_base(radii_glued, r_base, r_cyl, seed + 2)
        fill = insert_spheres(radii, r_cyl - d_max, z_min, z_max, seed,
                              fix="lower heap.fill_packing_fraction or widen heap.cylinder_diameter_m")
    except ValueError as exc:
        raise ConfigError(f"heap: {exc}") from None
    wall_rows = [walls.frustum(0.0, 0.0, r_base, 0.0),  # the base disc (BASE_WALL)
                 walls.lifted_cylinder(r_cyl, 0.0, h.cylinder_height_m)]  # CYLINDER_WALL, standing
    reach = r_base + DOMAIN_MARGIN_DIAMETERS * d_max
    exit_z = -EXIT_DEPTH_DIAMETERS * d_max
    sim = Simulation(
        np.vstack([glued, fill]), radii_all, cfg.particles.density_kg_m3, law_pp, law_pw, wall_rows, dt,
        domain_lo_m=(-reach, -reach, exit_z - 2 * d_max), domain_hi_m=(reach, reach, z_max + 2 * d_max),
        skin_m=cfg.run.skin_fraction * 2.0 * float(radii.mean()), exit_z_m=exit_z, threads=threads, seed=seed + 1,
        local_damping=cfg.contact.nonviscous_damping, damping_velocity=cfg.contact.damping_velocity)
    sim.inv_mass[:n_glued] = 0.0  # glued: the kick leaves them where they lie (ids 0 .. n_glued-1)
    sim.inv_inertia[:n_glued] = 0.0
    info = {"dt_s": dt, "time_step_limits": dataclasses.asdict(limits), "fill_z_range_m": [z_min, z_max],
            "n_particles": n, "n_glued": n_glued, "base_top_m": heap_base_top_m(cfg),
            "particle_mass_kg": float(sim.mass[n_glued:].sum())}
    return sim, info


def moving(sim: Simulation) -> np.ndarray:
    """Mask of the grains in the system that are not glued."""
    return (sim.active == engine.ACTIVE) & (sim.inv_mass > 0.0)


def kinetic_energy_per_grain_j(sim: Simulation) -> float:
    """Mean translational + rotational kinetic energy of the moving grains (half-step velocities)."""
    m = moving(sim)
    if not m.any():
        return 0.0
    e = 0.5 * sim.mass[m] * (sim.vel[m] ** 2).sum(axis=1) + 0.5 / sim.inv_inertia[m] * (sim.omega[m] ** 2).sum(axis=1)
    return float(e.sum() / m.sum())


def rest_guard_j(cfg: HeapConfig, sim: Simulation) -> float:
    """`heap.kinetic_energy_per_particle_j`, else `dem.constants.rest_ke_guard_j` (1e-4 m g d, as the silo's
    settle) of the mean moving grain."""
    if cfg.heap.kinetic_energy_per_particle_j is not None:
        return cfg.heap.kinetic_energy_per_particle_j
    m = moving(sim)
    return rest_ke_guard_j(float(sim.mass[m].mean()), float(sim.radius[m].mean()))


# --------------------------------------------------------------------------- the angle


def min_sectors(sectors: int) -> int:
    """The fewest sectors with a flank line the angle is read from: MIN_SECTOR_FRACTION of them, at least 2
    (a standard error needs two)."""
    return max(2, math.ceil(MIN_SECTOR_FRACTION * sectors))


def fit_heap_angle(pos_m: np.ndarray, radius_m: np.ndarray, base_top_m: float, *, bin_m: float,
                   sectors: int, height_fraction: tuple[float, float]) -> dict:
    """The heap's angle of repose from its free surface.

    Surface: in each bin of radius (width `bin_m`, about the cylinder's axis) and azimuth (`sectors` equal
    sectors) the highest grain top (z + R) above `base_top_m`; bins whose inner arc is shorter than `bin_m`
    (near the axis) are dropped, since a bin smaller than a grain's footprint may hold no surface grain and its
    highest grain then lies inside the heap (low points at small radius flatten the fitted slope). Flank: the surface points whose height lies in
    `height_fraction` of the heap's height H (the highest surface point), which drops the flat or rounded top
    cap and the toe. In each sector (with >= 3 flank points) the angle atan(-slope) of the Theil-Sen line
    h = a + slope r (the median of the pairwise slopes; Sen 1968, J. Am. Stat. Assoc. 63, 1379), robust to the
    odd bin whose highest grain lies inside the heap, which would tilt a least-squares line. The heap's angle:
    the mean over the sectors, as a lab reads it around the heap; its standard error: their standard
    deviation over sqrt(their number), so the heap's asymmetry counts, not only the grains' roughness about
    one line. That is the azimuthal spread of this one heap, not the scatter from seed to seed: a heap varies
    as a whole between seeds (its height, its cap), which its own sectors do not see, so two runs differ by more
    (the measured seed sd, 0.5-1.3 deg at 1500 grains: studies/agreement_heap/results.md, studies/heap_scale).
    Returns a dict with angle_deg, angle_stderr_deg, n_sectors_used (the sectors with a line) and the fit's
    inputs; NaN angle and standard error when the flank has fewer than 3 points or fewer than
    MIN_SECTOR_FRACTION of the sectors (at least 2) have a line (`min_sectors`).
    """
    x, y = pos_m[:, 0], pos_m[:, 1]
    r = np.hypot(x, y)
    top = pos_m[:, 2] + radius_m - base_top_m
    r_bin = np.floor(r / bin_m).astype(np.int64)
    a_bin = np.minimum(((np.arctan2(y, x) + math.pi) / (2.0 * math.pi) * sectors).astype(np.int64), sectors - 1)
    key = r_bin * sectors + a_bin
    order = np.lexsort((-top, key))
    first = np.ones(order.size, dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    surf = order[first]  # the highest grain of each occupied bin
    surf = surf[r_bin[surf] * bin_m * 2.0 * math.pi / sectors >= bin_m]  # bins at least a grain wide
    s_r, s_h, s_sector = r[surf], top[surf], a_bin[surf]
    height = float(s_h.max()) if s_h.size else 0.0
    lo, hi = height_fraction[0] * height, height_fraction[1] * height
    flank = (s_h >= lo) & (s_h <= hi)
    result = {"angle_deg": math.nan, "angle_stderr_deg": math.nan, "heap_height_m": height,
              "flank_height_m": [lo, hi], "n_surface": int(surf.size), "n_flank": int(flank.sum()),
              "bin_m": bin_m, "sectors": sectors, "sector_angles_deg": [], "n_sectors_used": 0,
              "surface": {"r_m": s_r.tolist(), "h_m": s_h.tolist(), "sector": s_sector.tolist()}}
    if flank.sum() < 3:
        return result
    per_sector = []
    for k in range(sectors):
        sel = flank & (s_sector == k)
        if sel.sum() >= 3 and np.ptp(s_r[sel]) > 0:
            per_sector.append(math.degrees(math.atan(-theilslopes(s_h[sel], s_r[sel])[0])))
    result["sector_angles_deg"] = per_sector
    result["n_sectors_used"] = len(per_sector)
    if len(per_sector) >= min_sectors(sectors):
        result["angle_deg"] = float(np.mean(per_sector))
        result["angle_stderr_deg"] = float(np.std(per_sector, ddof=1) / math.sqrt(len(per_sector)))
    fit_r = s_r[flank]
    result["flank_r_m"] = [float(fit_r.min()), float(fit_r.max())]
    return result


def heap_angle(sim: Simulation, cfg: HeapConfig, base_top_m: float) -> dict:
    """`fit_heap_angle` of the moving grains with the config's bins and flank window."""
    m = moving(sim)
    h = cfg.heap
    bin_m = h.surface_bin_m if h.surface_bin_m is not None else 2.0 * float(sim.radius[m].mean())
    return fit_heap_angle(sim.pos[m], sim.radius[m], base_top_m, bin_m=bin_m, sectors=h.azimuth_sectors,
                          height_fraction=h.fit_height_fraction)


# --------------------------------------------------------------------------- the phases


def _run_phase(sim: Simulation, phase: _Phase, check_steps: int, max_steps: int, done_when, resume: dict | None,
               on_chunk) -> dict:
    """Run in chunks of `check_steps` until `done_when()` (checked after each chunk) or `max_steps`; returns
    {"steps", "done", "ok", "reason"}. resume / on_chunk: the checkpoint's loop state and saver."""
    steps = 0 if resume is None else resume["steps"]
    done = False
    report = None
    while steps < max_steps:
        report = phase.run(min(check_steps, max_steps - steps))
        steps += report.steps
        if not report.ok:
            break
        if done_when():
            done = True
            break
        if on_chunk is not None and steps < max_steps:
            on_chunk({"steps": steps})
    ok = report is None or report.ok
    return {"steps": steps, "done": done, "ok": bool(ok), "reason": "" if ok else report.reason}


def run_phases(sim: Simulation, cfg: HeapConfig, run_state: dict, ckpt: RunCheckpoint | None, *, progress: bool,
               vtk, vtk_every: int | None, wall_s) -> dict:
    """Settle, lift, rest, each skipped when the checkpoint resumes after it (its info in `run_state`);
    `wall_s()`: the run's wall time so far, for checkpoints; the rest guard: run_state["ke_guard_j"] (`run_heap`
    sets it at the build). Returns {"status", "reason", "phases": {name: info with perf; steps: the phase's,
    session_steps: this session's}}."""
    h = cfg.heap
    dt = sim.dt_s
    check = max(1, round(h.check_every_s / dt))
    guard = run_state["ke_guard_j"]
    d_max = max_diameter_m(cfg.particles)
    cyl = sim.walls[CYLINDER_WALL]
    order = ("settle", "settle_more", "lift", "rest")
    start = order.index(ckpt.resumed_phase) if ckpt is not None and ckpt.resumed_phase in order else 0
    done_phases = run_state.setdefault("heap_phases", {})

    def rim_clear() -> bool:
        m = moving(sim)
        return not m.any() or cyl[walls.W_ZBOT] > float((sim.pos[m, 2] + sim.radius[m]).max()) + d_max

    # the longest lift: the rim from the plate to one diameter over the insertion top
    lift_steps = math.ceil((heap_fill_z_range_m(cfg)[1] + 2 * d_max) / (h.lift_speed_m_s * dt))
    settle_steps = round(h.settle_time_s / dt)
    settle_max_s = h.settle_max_time_s if h.settle_max_time_s is not None else 2.0 * h.settle_time_s
    at_rest = lambda: kinetic_energy_per_grain_j(sim) < guard  # noqa: E731
    plan = {"settle": (settle_steps, lambda: False),
            # only a bed not at rest after settle_time_s; the settle's steps are unchanged, so a run whose bed
            # is at rest then gives the numbers it gave before this phase existed
            "settle_more": (max(0, round(settle_max_s / dt) - settle_steps), at_rest),
            "lift": (lift_steps, rim_clear),
            "rest": (round(h.rest_max_time_s / dt), at_rest)}
    for name in order[start:]:
        if name == "settle_more" and (ckpt is None or ckpt.resumed_phase != "settle_more") and at_rest():
            continue
        if name == "lift" and (ckpt is None or ckpt.resumed_phase != "lift"):
            cyl[walls.W_VZ] = h.lift_speed_m_s
        n_max, done_when = plan[name]
        phase = _Phase(sim, name, progress, vtk, vtk_every, n_max * dt)
        info = _run_phase(sim, phase, check, n_max, done_when,
                          None if ckpt is None else ckpt.phase_state(name),
                          None if ckpt is None else ckpt.on_chunk(sim, name, wall_s, vtk))
        perf = phase.close()  # this session's: on a resumed phase its steps are not the phase's
        perf["session_steps"] = perf.pop("steps")
        info.update(perf, time_s=info["steps"] * dt, kinetic_energy_per_grain_j=kinetic_energy_per_grain_j(sim),
                    ke_guard_j=guard)
        done_phases[name] = info
        if not info["ok"]:
            return {"status": "failed", "reason": f"{name}: {info['reason']}", "phases": done_phases}
        if name == "settle_more" and not info["done"]:
            return {"status": "failed", "reason": (
                f"settle: bed not at rest after heap.settle_max_time_s = {schema.fmt(settle_max_s)} s (kinetic energy "
                f"per grain {info['kinetic_energy_per_grain_j']:.3g} J >= {guard:.3g} J): raise heap.settle_max_time_s"),
                "phases": done_phases}
        if name == "lift":
            cyl[walls.W_VZ] = 0.0
            sim.set_wall_active(CYLINDER_WALL, False)  # cleared the heap: gone
            info["rim_height_m"] = float(cyl[walls.W_ZBOT])
            if not info["done"]:
                return {"status": "failed", "reason": "lift: the rim did not clear the grains", "phases": done_phases}
        if name == "rest" and not info["done"]:
            return {"status": "failed", "reason": (
                f"rest: heap not at rest after heap.rest_max_time_s = {h.rest_max_time_s} s (kinetic energy per "
                f"grain {info['kinetic_energy_per_grain_j']:.3g} J >= {guard:.3g} J): raise it"), "phases": done_phases}
    return {"status": "ok", "reason": "", "phases": done_phases}


def run_heap(cfg: HeapConfig, *, out_dir: str | Path | None = None, threads: int | None = None,
             seed: int | None = None, vtk_every: int | None = None, progress: bool = False,
             checkpoint: str | Path | None = None, checkpoint_every_s: float = 0.05,
             resume_across_versions: bool = False) -> HeapResult:
    """Settle, lift and rest the heap of `cfg`; fit its angle. The silo's `run_silo` contract: ConfigError /
    OSError before any compute, status "failed" with the reason for a run that blows up or never comes to rest,
    out_dir gets summary.json and particles.pvd with the heap's last frame (every `vtk_every` steps too, if
    given), checkpoint resumes."""
    if not isinstance(cfg, HeapConfig):
        raise ConfigError("run_heap needs a heap config (a document with a [heap] table)")
    if checkpoint is not None and not (math.isfinite(checkpoint_every_s) and checkpoint_every_s > 0):
        raise ConfigError(f"checkpoint_every_s = {checkpoint_every_s}: must be a finite number > 0 (simulated seconds)")
    seed = cfg.run.seed if seed is None else int(seed)
    version = code_version()
    t_start = time.perf_counter()
    sim, build_info = build_simulation(cfg, threads=threads, seed=seed)
    run = start_run(sim, cfg, out_dir=out_dir, checkpoint=checkpoint, checkpoint_every_s=checkpoint_every_s,
                    seed=seed, version=version, resume_across_versions=resume_across_versions,
                    vtk_every=vtk_every, t_start=t_start)
    out, ckpt, run_state, vtk, wall_s = run.out, run.ckpt, run.run_state, run.vtk, run.wall_s
    if "ke_guard_j" not in run_state:  # once, of the grains as built: a resumed run keeps it (grains may be lost)
        run_state["ke_guard_j"] = rest_guard_j(cfg, sim)
    res = run_phases(sim, cfg, run_state, ckpt, progress=progress, vtk=vtk, vtk_every=vtk_every, wall_s=wall_s)
    if out is not None and vtk is None:  # the heap as it came to rest, so its surface can be fitted again
        vtk = output.VtkSeriesWriter(out)
    if vtk is not None:
        if not vtk_every or int(sim.counters[engine.C_STEPS]) % vtk_every:
            write_frame(vtk, sim)
        vtk.close()
    # fitted also when the heap never came to rest (kept, as a diagnosis of how flat it had spread)
    fit = heap_angle(sim, cfg, build_info["base_top_m"]) if "rest" in res["phases"] else None
    status, reason = res["status"], res["reason"]
    if status == "ok" and fit["n_flank"] < 3:
        status, reason = "failed", f"fit: only {fit['n_flank']} surface grains on the flank (a heap too flat or too small)"
    elif status == "ok" and not math.isfinite(fit["angle_deg"]):
        status, reason = "failed", (
            f"fit: a flank line in only {fit['n_sectors_used']} of {fit['sectors']} sectors (at least "
            f"{min_sectors(fit['sectors'])}, MIN_SECTOR_FRACTION): a heap too small or lopsided for "
            "heap.azimuth_sectors; lower it")
    wall = wall_s()
    angle = fit["angle_deg"] if status == "ok" else None
    stderr = fit["angle_stderr_deg"] if status == "ok" else None
    summary = {
        "scenario": "heap", "status": status, "reason": reason, "angle_deg": angle, "angle_stderr_deg": stderr,
        "angle_fit": fit, **build_info,
        "n_lost": int(np.count_nonzero(sim.active != engine.ACTIVE)),
        "phases": res["phases"], "wall_s": wall,
        "particle_steps_per_s": sim.particle_steps / wall if wall > 0 else None,
        "threads": sim.threads, "seed": seed, "parameters": config_to_dict(cfg), "dem_version": version,
        "package_version": dem.__version__,
        **provenance(),
        "checkpoint": None if ckpt is None else ckpt.summary(),
    }
    if out is not None:
        output.write_summary_json(out / "summary.json", summary)
    if ckpt is not None:
        ckpt.remove()
    return HeapResult(status, reason, angle, stderr, wall, summary)
