"""Heap agreement study runner (issue 28 item 2): LIGGGHTS 3.8 and our DEM on the lifted-cylinder test.

    python -m studies.agreement_heap status
    python -m studies.agreement_heap run [--series NAME ...] [--workers N] [--retry-failed]
    python -m studies.agreement_heap analyse       # the table, results.json / results.md

A run is (series, set, code, seed). Both codes start from the same grains: `dem.heap.build_simulation` of
the run's config at the run's seed gives the glued base and the fill, which ours runs (`dem.heap.run_heap`,
one thread) and LIGGGHTS reads in (`heap.data`, `in.heap` in this folder, one process). LIGGGHTS' walls are
meshes written by dem/stl.py: the base disc and the cylinder, lifted with `fix move/mesh ... linear`. Both
follow dem.heap's phases: a fixed settle, the lift checked every heap.check_every_s until the rim is one
largest diameter above the highest grain, the rest until the kinetic energy per moving grain is below our
guard (dem.heap.rest_guard_j). Each run folder gets heap_final.csv.gz, the moving grains at rest (id, radius
m, x, y, z m), from which `analyse` fits both codes' angles with one function, `dem.heap.heap_angle` (our
bins, sectors and flank window).

Storage and resuming as studies/agreement: a run is made in `runs/<run>.partial` and renamed to
`runs/<run>` when finished (summary.json, heap_final.csv.gz, LIGGGHTS' log.heap.gz); done runs are never
redone, a killed run starts afresh, failed runs are kept and reported (`--retry-failed` reruns them), lock
files let several runners share the study. `run` prints one line per run result.
"""

from __future__ import annotations

import csv
import functools
import gzip
import json
import math
import os
import platform
import resource
import subprocess
import time
import types
from pathlib import Path

import numpy as np

from bench.liggghts.run_reference import LiggghtsError, parse_log
from studies.code_runs import CodeRun, code_runs, read_study
from studies.run_lock import print_status, run_in_pool, run_whole, runs_to_run

HERE = Path(__file__).resolve().parent
STUDY = HERE / "study.toml"
RUNS = HERE / "runs"
INPUT = HERE / "in.heap"
CODES = ("liggghts", "ours")
FINAL = "heap_final.csv.gz"
LOG = "log.heap"
# the cylinder mesh: sectors round the axis (facets inside the true cylinder by at most r (1 - cos(pi / 96)),
# 16 micrometres at r = 30 mm), one ring (LIGGGHTS' cost grows with the facets: 20 rings and a mesh base disc
# made the smoke's settle 3.7x slower)
MESH_SEGMENTS = 96
CYLINDER_RINGS = 1


Run = CodeRun


def load_study(path: Path = STUDY) -> tuple[dict, list[Run]]:
    doc = read_study(path)
    return doc, code_runs(doc, CODES, RUNS)


def run_config(doc: dict, run: Run):
    """The base config with the series' overrides, the set's values and the study's ours_overrides (the
    LIGGGHTS 3.8 contact conventions), for both codes: ours runs it, LIGGGHTS takes its grains and values and
    refuses what in.heap cannot mirror (`liggghts_values`)."""
    from dem.config import load_config, with_overrides

    base = load_config((STUDY.parent / doc["study"]["base_config"]).resolve())
    values = {k: v for k, v in doc["sets"][run.set_name].items() if k != "label"}
    overrides = {**doc["series"][run.series].get("overrides", {}), **values}
    overrides.update(doc["study"].get("ours_overrides", {}))
    return with_overrides(base, overrides)


def liggghts_values(cfg, sim, info: dict) -> dict:
    """in.heap's -var values for a heap config and its built simulation. Raises SystemExit for a config
    in.heap cannot mirror (its contact law is LIGGGHTS' hertz / tangential history / rolling cdt)."""
    from dem import heap
    from dem.config import heap_fill_z_range_m, max_diameter_m

    c = cfg.contact
    if c.model != "hertz_mindlin" or c.rolling_model not in ("cdt", "cdt_liggghts") or c.nonviscous_damping:
        raise SystemExit("in.heap mirrors contact.model = 'hertz_mindlin' with a cdt rolling model and no "
                         f"non-viscous damping, not {c.model} / {c.rolling_model} / {c.nonviscous_damping}")
    h = cfg.heap
    dt = info["dt_s"]
    d_max = max_diameter_m(cfg.particles)
    nchk = max(1, round(h.check_every_s / dt))
    lift_steps = math.ceil((heap_fill_z_range_m(cfg)[1] + 2 * d_max) / (h.lift_speed_m_s * dt))  # dem.heap's
    moving = np.arange(sim.pos.shape[0]) >= info["n_glued"]
    r_moving = sim.radius[moving]
    if np.ptp(r_moving) > 0:
        raise SystemExit("in.heap's rim test takes the highest centre plus one radius: monodisperse fills only")
    pp, pw = cfg.particle_particle, cfg.particle_wall
    return {
        "nglued": info["n_glued"], "dt": dt, "skin": cfg.run.skin_fraction * 2.0 * float(r_moving.mean()),
        "nsettle": round(h.settle_time_s / dt), "nchk": nchk, "vlift": h.lift_speed_m_s, "dmax": d_max,
        "rtop": float(r_moving.max()), "nliftchk": math.ceil(lift_steps / nchk),
        "nrestchk": math.ceil(round(h.rest_max_time_s / dt) / nchk),
        "keguard": heap.rest_guard_j(cfg, sim),
        "E_p": cfg.particles.youngs_modulus_pa, "nu_p": cfg.particles.poisson_ratio,
        "E_w": cfg.wall.youngs_modulus_pa, "nu_w": cfg.wall.poisson_ratio,
        "e_pp": pp.restitution, "e_pw": pw.restitution, "mu_pp": pp.static_friction, "mu_pw": pw.static_friction,
        "mur_pp": pp.rolling_friction, "mur_pw": pw.rolling_friction,
    }


def box_m(cfg) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """LIGGGHTS' box: dem.heap's domain across, from dem.heap's exit height (grains that leave it are lost,
    as ours removes them there) to above the cylinder's top at the end of the longest lift."""
    from dem import heap
    from dem.config import heap_fill_z_range_m, max_diameter_m

    d_max = max_diameter_m(cfg.particles)
    reach = 0.5 * cfg.heap.base_diameter_m + heap.DOMAIN_MARGIN_DIAMETERS * d_max
    z_top = cfg.heap.cylinder_height_m + heap_fill_z_range_m(cfg)[1] + 4 * d_max
    return (-reach, -reach, -heap.EXIT_DEPTH_DIAMETERS * d_max), (reach, reach, z_top)


def data_text(pos_m: np.ndarray, radius_m: np.ndarray, density_kg_m3: float, box) -> str:
    """A LIGGGHTS data file (atom_style granular: id type diameter density x y z) of the grains, ids from 1
    in the order given (the glued base first), all of type 1; 2 atom types (2: the walls' material)."""
    (xlo, ylo, zlo), (xhi, yhi, zhi) = box
    lines = ["LIGGGHTS data file: dem.heap build_simulation grains (studies/agreement_heap)", "",
             f"{pos_m.shape[0]} atoms", "2 atom types", "",
             f"{xlo!r} {xhi!r} xlo xhi", f"{ylo!r} {yhi!r} ylo yhi", f"{zlo!r} {zhi!r} zlo zhi", "", "Atoms", ""]
    lines += [f"{i + 1} 1 {2.0 * r!r} {density_kg_m3!r} {x!r} {y!r} {z!r}"
              for i, ((x, y, z), r) in enumerate(zip(pos_m.tolist(), radius_m.tolist()))]
    return "\n".join(lines) + "\n"


def write_liggghts_inputs(cfg, seed: int, work: Path) -> dict:
    """heap.data and cylinder.stl in `work`, from our build_simulation at `seed`; returns in.heap's
    -var values (with the build's info under "_info")."""
    from dem import heap
    from dem.stl import cylinder_triangles, stl_text

    sim, info = heap.build_simulation(cfg, threads=1, seed=seed)
    values = liggghts_values(cfg, sim, info)
    box = box_m(cfg)
    (work / "heap.data").write_text(data_text(sim.pos, sim.radius, cfg.particles.density_kg_m3, box))
    h = cfg.heap
    (work / "cylinder.stl").write_text(stl_text(cylinder_triangles(
        0.5 * h.cylinder_diameter_m, 0.0, h.cylinder_height_m, MESH_SEGMENTS, CYLINDER_RINGS), "cylinder"))
    values["_info"] = info
    return values


def liggghts_command(values: dict, processes: int = 1) -> list[str]:
    cmd = ["liggghts", "-in", str(INPUT)]
    if processes > 1:
        cmd = ["mpirun", "-np", str(processes)] + cmd + ["-var", "px", str(processes)]
    for name, value in values.items():
        if not name.startswith("_"):
            cmd += ["-var", name, repr(value) if isinstance(value, float) else str(value)]
    return cmd + ["-echo", "none", "-log", LOG]


def read_dump(path: Path) -> dict[str, np.ndarray]:
    """The columns of a LAMMPS/LIGGGHTS custom dump's last frame (ITEM: ATOMS id type radius x y z ...)."""
    lines = Path(path).read_text().splitlines()
    start = max(i for i, line in enumerate(lines) if line.startswith("ITEM: ATOMS"))
    names = lines[start].split()[2:]
    n = int(lines[max(i for i, line in enumerate(lines[:start]) if line.startswith("ITEM: NUMBER OF ATOMS")) + 1])
    rows = np.array([line.split() for line in lines[start + 1:start + 1 + n]], dtype=float).reshape(n, len(names))
    return {name: rows[:, k] for k, name in enumerate(names)}


def parse_heap_log(text: str) -> dict:
    """What in.heap printed: the loops (dicts of run_reference.parse_log) and its HEAP lines: settle kepg,
    lift checks / rim / top / clear, rest checks / kepg / still."""
    runs = parse_log(text)
    marks = {}
    for line in text.splitlines():
        s = line.split()
        if s[:1] == ["HEAP"] and len(s) >= 4:
            marks[s[1]] = {s[k]: float(s[k + 1]) for k in range(2, len(s) - 1, 2)}
    return {"loops": [loop for _, loop in runs], "rows": [rows for rows, _ in runs], "marks": marks}


def write_final(path: Path, ids, radius_m, pos_m) -> None:
    with gzip.open(path, "wt", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["id", "radius_m", "x_m", "y_m", "z_m"])
        for i, r, (x, y, z) in zip(np.asarray(ids, dtype=int).tolist(), np.asarray(radius_m).tolist(),
                                   np.asarray(pos_m).tolist()):
            w.writerow([i, repr(r), repr(x), repr(y), repr(z)])


def read_final(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ids, radius m, positions (N, 3) m) of a heap_final.csv.gz."""
    with gzip.open(path, "rt") as fh:
        data = np.loadtxt(fh, delimiter=",", skiprows=1, ndmin=2)
    return data[:, 0].astype(np.int64), data[:, 1], data[:, 2:5]


def fit_angle(cfg, radius_m: np.ndarray, pos_m: np.ndarray) -> dict:
    """`dem.heap.heap_angle` of these moving grains: ours' own fit (bins, sectors, flank window of cfg)."""
    from dem import engine, heap
    from dem.config import heap_base_top_m

    n = radius_m.shape[0]
    grains = types.SimpleNamespace(pos=np.asarray(pos_m, dtype=float), radius=np.asarray(radius_m, dtype=float),
                                   active=np.full(n, engine.ACTIVE), inv_mass=np.ones(n))
    fit = heap.heap_angle(grains, cfg, heap_base_top_m(cfg))
    surface = fit.pop("surface", None)
    fit["profile"] = surface_profile(surface, fit["bin_m"])
    return fit


def surface_profile(surface: dict, bin_m: float) -> dict:
    """The fit's surface points (the highest grain top per kept radius-azimuth bin) as a mean height per
    radial bin over the sectors: the heap's shape, to compare two codes' heaps beside their fitted angles."""
    r, h = np.asarray(surface["r_m"]), np.asarray(surface["h_m"])
    k = np.floor(r / bin_m).astype(np.int64)
    bins = sorted(set(k.tolist()))
    return {"r_m": [(b + 0.5) * bin_m for b in bins], "h_m": [float(h[k == b].mean()) for b in bins],
            "n": [int((k == b).sum()) for b in bins]}


def read_summary(run: Run) -> dict | None:
    f = run.folder / "summary.json"
    return json.loads(f.read_text()) if f.exists() else None


def run_angle(doc: dict, run: Run) -> dict:
    """The run's angle fit from its heap_final.csv.gz (one fit for both codes)."""
    _, radius, pos = read_final(run.folder / FINAL)
    return fit_angle(run_config(doc, run), radius, pos)


def run_order(doc: dict, run: Run) -> tuple:
    spec = doc["series"][run.series]
    return spec.get("priority", 9), run.replicate, spec["sets"].index(run.set_name), CODES.index(run.code)


def _execute(doc: dict, run: Run) -> tuple[str, str]:
    summary = run_whole(run.folder, lambda: read_summary(run) is not None,
                        lambda tmp: (_run_liggghts if run.code == "liggghts" else _run_ours)(doc, run, tmp))
    if isinstance(summary, str):
        return run.name, summary
    if summary["status"] != "ok":
        return run.name, f"failed: {summary['reason']}"
    fit = run_angle(doc, run)
    return run.name, (f"angle {fit['angle_deg']:.2f} +- {fit['angle_stderr_deg']:.2f} deg, {summary['wall_s']:.0f} s, "
                      f"{summary['particle_steps_per_s']:.3g} particle-steps/s")


def _run_ours(doc: dict, run: Run, out: Path) -> dict:
    import meshio

    from dem.heap import run_heap
    from dem.output import write_summary_json

    cpu0 = time.process_time()
    res = run_heap(run_config(doc, run), out_dir=out, threads=1, seed=run.seed)
    summary = res.summary
    summary["code"] = "ours"
    # CPU time of this process (one Numba thread; the JIT compile included): on a shared machine the wall
    # time is the share of a core the run got, the CPU time what it cost
    summary["cpu_s"] = time.process_time() - cpu0
    summary["particle_steps_per_cpu_s"] = summary["particle_steps_per_s"] * summary["wall_s"] / summary["cpu_s"]
    if summary["angle_fit"] is not None:
        summary["angle_fit"].pop("surface", None)  # refitted from heap_final.csv.gz
    frames = sorted(out.glob("particles_*.vtu"))
    if frames:
        mesh = meshio.read(frames[-1])
        ids = np.asarray(mesh.point_data["id"]).astype(np.int64)
        keep = ids >= summary["n_glued"]  # ids 0 .. n_glued - 1 are the glued base
        write_final(out / FINAL, ids[keep], np.asarray(mesh.point_data["radius"])[keep], mesh.points[keep])
    for f in frames + [out / "particles.pvd"]:
        f.unlink(missing_ok=True)
    write_summary_json(out / "summary.json", summary)
    return summary


def liggghts_performance(parsed: dict) -> dict:
    """Loop time and particle-steps (atoms x steps, the glued grains included as ours counts them) per
    phase: the first loop is the settle, then one per lift check, then one per rest check."""
    loops = parsed["loops"]
    n_lift = int(parsed["marks"]["lift"]["checks"])
    phases = {"settle": loops[:1], "lift": loops[1:1 + n_lift], "rest": loops[1 + n_lift:]}
    out = {}
    for name, group in phases.items():
        loop_s = sum(x["loop_s"] for x in group)
        psteps = sum(x["atoms_end"] * x["steps"] for x in group)
        out[name] = {"loops": len(group), "steps": sum(x["steps"] for x in group), "loop_s": loop_s,
                     "particle_steps": psteps, "particle_steps_per_s": psteps / loop_s if loop_s > 0 else None}
    return out


def _run_liggghts(doc: dict, run: Run, out: Path) -> dict:
    """LIGGGHTS in `out` (one process, one OpenMP thread) on our grains; heap_final.csv.gz from its dump."""
    from dem.output import write_summary_json

    cfg = run_config(doc, run)
    values = write_liggghts_inputs(cfg, run.seed, out)
    info = values["_info"]
    cmd = liggghts_command(values)
    summary = {"code": "LIGGGHTS", "scenario": "heap", "seed": run.seed, "command": " ".join(cmd),
               "n_particles": info["n_particles"], "n_glued": info["n_glued"], "dt_s": info["dt_s"],
               "inputs": {k: v for k, v in values.items() if not k.startswith("_")}, "host": platform.node()}
    env = dict(os.environ, OMP_NUM_THREADS="1")
    t0 = time.time()
    usage0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(cmd, cwd=out, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    wall = time.time() - t0
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    summary["cpu_s"] = (usage.ru_utime - usage0.ru_utime) + (usage.ru_stime - usage0.ru_stime)
    text = (out / LOG).read_text() if (out / LOG).exists() else ""
    try:
        if proc.returncode != 0:
            errors = [line for line in text.splitlines() if line.startswith("ERROR")] or proc.stderr.splitlines()[-3:]
            raise LiggghtsError(f"LIGGGHTS exited with {proc.returncode}: {' / '.join(errors)}")
        parsed = parse_heap_log(text)
        marks = parsed["marks"]
        if set(marks) != {"settle", "lift", "rest"}:
            raise LiggghtsError(f"log.heap lacks the HEAP lines of a whole run (has {sorted(marks)})")
        if marks["settle"]["kepg"] >= values["keguard"]:
            raise LiggghtsError(f"settle: bed not at rest (kinetic energy per grain {marks['settle']['kepg']:.3g} J)")
        if marks["lift"]["clear"] != 1:
            raise LiggghtsError("lift: the rim did not clear the grains")
        if marks["rest"]["still"] != 1:
            raise LiggghtsError(f"rest: heap not at rest (kinetic energy per grain {marks['rest']['kepg']:.3g} J)")
    except LiggghtsError as exc:
        summary.update(status="failed", reason=str(exc), wall_s=wall)
    else:
        dump = read_dump(out / "final.dump")
        write_final(out / FINAL, dump["id"] - 1, dump["radius"], np.column_stack([dump["x"], dump["y"], dump["z"]]))
        perf = liggghts_performance(parsed)
        psteps = sum(p["particle_steps"] for p in perf.values())
        summary.update(status="ok", reason="", version=text.splitlines()[0], wall_s=wall, phases=perf,
                       particle_steps=psteps, particle_steps_per_s=psteps / wall,
                       particle_steps_per_cpu_s=psteps / summary["cpu_s"] if summary["cpu_s"] > 0 else None,
                       n_lost=info["n_particles"] - int(dump["id"].size), settle_kepg_j=marks["settle"]["kepg"],
                       rim_height_m=marks["lift"]["rim"], rest_kepg_j=marks["rest"]["kepg"])
    if text:  # the log, gzipped (hundreds of loops' statistics)
        with gzip.open(out / (LOG + ".gz"), "wt") as fh:
            fh.write(text)
    for name in ("heap.data", "cylinder.stl", "final.dump", LOG):
        (out / name).unlink(missing_ok=True)
    summary["date_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    write_summary_json(out / "summary.json", summary)
    return summary


def cmd_status(doc: dict, runs: list[Run], _args) -> int:
    def describe(r, s) -> str:
        fit = run_angle(doc, r)
        return f"{fit['angle_deg']:.2f} +- {fit['angle_stderr_deg']:.2f} deg  ({s['wall_s']:.0f} s)"

    return print_status(doc, runs, read_summary, describe)


def cmd_run(doc: dict, runs: list[Run], args) -> int:
    wanted = args.series or doc["study"]["default_series"]
    todo = runs_to_run(runs, read_summary, args.retry_failed, lambda r: r.series in wanted)
    todo.sort(key=lambda r: run_order(doc, r))
    print(f"{len(todo)} run(s) to do with {args.workers} worker(s), each 1 process / 1 thread", flush=True)
    if not todo:
        return 0
    return 1 if run_in_pool(todo, args.workers, functools.partial(_execute, doc)) else 0
