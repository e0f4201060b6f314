"""Fidelity study runner (issue 5): the runs of `study.toml`, resumable, one folder per run.

    python -m studies.fidelity status
    python -m studies.fidelity run [--series NAME ...] [--workers N] [--threads T]
    python -m studies.fidelity analyse            # Beverloo fit, checks, plots, results.json
    python -m studies.fidelity pairs --experiment E.toml --out pairs.csv   # paired runs for [correction]
    python -m studies.fidelity chain-series --posterior P.nc      # whole-chain validation members (studies/fidelity/chain.py)
    python -m studies.fidelity chain-check --posterior P.nc --out DIR

A run is (series, diameter, seed); it is done when `runs/<run>/summary.json` exists (written atomically by
`dem.silo.run_silo` at the end of the run). Done runs are never redone; a killed run leaves no summary and
is simply run again, or, in a series with `checkpoint_every_s`, continues from its last checkpoint
(`runs/<run>.partial/checkpoint.npz`, see dem.checkpoint). Failed runs (status "failed" in their summary) are kept and reported, not retried,
unless `--retry-failed`. Runs start in `run_order`: series priority, then seed, then cost.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dem import checkpoint
from studies.run_lock import claim_run, run_in_pool, runs_to_run

HERE = Path(__file__).resolve().parent
STUDY = HERE / "study.toml"
POINT_DECIMALS = 4  # a point set's values are rounded to this many decimals, so a run's parameters read as meant


@dataclass(frozen=True)
class Run:
    name: str
    series: str
    set_name: str
    diameter_m: float
    seed: int
    overrides: dict
    point: str = ""  # "p03": the run's point of a point-set series (its pair across series); "" otherwise

    @property
    def folder(self) -> Path:
        return HERE / "runs" / self.name


def load_study(path: Path = STUDY) -> tuple[dict, list[Run]]:
    with open(path, "rb") as fh:
        doc = tomllib.load(fh)
    st = doc["study"]
    d_ref, n_ref = float(st["reference_diameter_m"]), int(st["reference_count"])
    runs = []
    for series, spec in doc["series"].items():
        if spec["set"] not in doc["sets"]:
            raise SystemExit(f"study.toml: series.{series}.set = {spec['set']!r} is not a [sets.*] table")
        params = {k: v for k, v in doc["sets"][spec["set"]].items() if k != "label"}
        # a series over a point set: one run per point, its fields on top of the set's values
        points = point_set(doc, spec["points"], f"series.{series}.points") if "points" in spec else [None]
        for k, point in enumerate(points):
            tag = "" if point is None else f"-p{k:02d}"
            for d in spec["diameters_m"]:
                for seed in spec["seeds"]:
                    ov = {**params, **(point or {}), "particles.diameter_m": float(d), "run.seed": int(seed)}
                    if spec.get("scale_count", True):
                        ov["particles.count"] = round(n_ref * (d_ref / float(d)) ** 3)
                    ov.update(spec.get("overrides", {}))
                    if "hold_mass_density_kg_m3" in spec:
                        ov["particles.count"] = mass_held_count(ov, float(spec["hold_mass_density_kg_m3"]), series)
                    runs.append(Run(f"{series}{tag}-d{float(d) * 1e3:g}-s{seed}", series, spec["set"], float(d),
                                    int(seed), ov, tag.lstrip("-")))
    return doc, runs


def mass_held_count(overrides: dict, density_kg_m3: float, series: str) -> int:
    """The grain count of a series with ``hold_mass_density_kg_m3 = RHO``: its bed keeps the mass it has at RHO
    whatever the run's density (the paper's 1.7 kg: 60000 grains of 3 mm at 2000 kg/m3), count x RHO / rho."""
    if "particles.count" not in overrides or "particles.density_kg_m3" not in overrides:
        raise SystemExit(f"study.toml: series.{series}.hold_mass_density_kg_m3 needs particles.count and "
                         "particles.density_kg_m3 among its set's, point's or overrides' fields")
    return round(int(overrides["particles.count"]) * density_kg_m3 / float(overrides["particles.density_kg_m3"]))


CYLINDER_STEP_M = 0.05  # a cylinder raised for a held mass is raised to the next multiple of this


def cylinder_for_fill(doc: dict, overrides: dict) -> dict:
    """``{}``, or a taller ``geometry.cylinder_height_m`` when a held mass does not fit the series' cylinder
    (the paper's 1.7 kg of lighter grains is a taller bed: 68 571 grains at rho 1750 fill to 0.48 m at the
    insertion packing, above the pairs' 0.45 m): the next CYLINDER_STEP_M above the fill's top. The cylinder
    above the fill is empty wall, so a run that fits keeps its height and its numbers. Applied by
    :func:`run_config` to the runs of a series with ``hold_mass_density_kg_m3``."""
    from dem.config import fill_z_range_m, with_overrides

    height = overrides.get("geometry.cylinder_height_m", base_config(doc).geometry.cylinder_height_m)
    roomy = with_overrides(base_config(doc), {**overrides, "geometry.cylinder_height_m": 10.0})
    top = fill_z_range_m(roomy)[1]
    if top <= height:
        return {}
    return {"geometry.cylinder_height_m": round(CYLINDER_STEP_M * np.ceil(top / CYLINDER_STEP_M), 4)}


def point_set(doc: dict, name: str, where: str) -> list[dict]:
    """The points of ``[point_sets.NAME]``: a seeded Latin hypercube of ``n`` points over ``box`` (dotted DEM
    fields and their [low, high]), then the ``extra`` points (values in the box's field order), then the
    ``extra_points`` tables (every box field inside its box, plus other dotted DEM fields the point changes: a
    pair at another density or restitution), each value rounded to POINT_DECIMALS decimals so the run's
    parameters read as they were meant."""
    from scipy.stats import qmc

    ps = doc.get("point_sets", {}).get(name)
    if ps is None:
        raise SystemExit(f"study.toml: {where} = {name!r} is not a [point_sets.*] table")
    fields = list(ps["box"])
    lo = np.array([ps["box"][f][0] for f in fields], dtype=float)
    hi = np.array([ps["box"][f][1] for f in fields], dtype=float)
    unit = qmc.LatinHypercube(d=len(fields), seed=int(ps["seed"])).random(int(ps["n"]))
    rows = [list(lo + u * (hi - lo)) for u in unit]
    for extra in ps.get("extra", []):
        if len(extra) != len(fields) or np.any(np.asarray(extra) < lo) or np.any(np.asarray(extra) > hi):
            raise SystemExit(f"study.toml: point_sets.{name}.extra {extra} must give {len(fields)} values "
                             f"({', '.join(fields)}) inside the box")
        rows.append([float(v) for v in extra])
    points = [{f: round(float(v), POINT_DECIMALS) for f, v in zip(fields, row)} for row in rows]
    for k, table in enumerate(ps.get("extra_points", [])):
        where_k = f"study.toml: point_sets.{name}.extra_points[{k}]"
        if not isinstance(table, dict):
            raise SystemExit(f"{where_k} must be a table of dotted DEM fields and values")
        for f, a, b in zip(fields, lo, hi):
            if not isinstance(table.get(f), (int, float)) or not a <= table[f] <= b:
                raise SystemExit(f"{where_k} must give {f} inside the box [{a:g}, {b:g}]")
        for f, v in table.items():
            if not isinstance(v, (int, float)) or isinstance(v, bool):
                raise SystemExit(f"{where_k}.{f} = {v!r} must be a number")
        points.append({**{f: round(float(table[f]), POINT_DECIMALS) for f in fields},
                       **{f: round(float(v), POINT_DECIMALS) for f, v in table.items() if f not in fields}})
    return points


def base_config(doc: dict):
    from dem.config import load_config

    return load_config((STUDY.parent / doc["study"]["base_config"]).resolve())


def run_config(doc: dict, run: Run):
    from dem.config import with_overrides

    overrides = run.overrides
    if "hold_mass_density_kg_m3" in doc["series"].get(run.series, {}):
        overrides = {**overrides, **cylinder_for_fill(doc, overrides)}
    return with_overrides(base_config(doc), overrides)


def cost_estimate(doc: dict, run: Run) -> float:
    """Upper bound on the run's particle-steps (all grains for the whole settle and discharge time)."""
    from dem.config import fill_z_range_m, particle_count
    from dem.silo import choose_time_step

    cfg = run_config(doc, run)
    dt, _ = choose_time_step(cfg, 0.5 * cfg.particles.diameter_m, fill_z_range_m(cfg)[1])
    return particle_count(cfg) * (cfg.settle.time_s + cfg.discharge.max_time_s) / dt


def run_order(doc: dict, run: Run) -> tuple:
    """Series priority (study.toml), then seed (every size gets a first seed before any gets a third),
    then cost: the runs that matter most for the result come first when a session may end mid-study."""
    return (doc["series"][run.series].get("priority", 9), run.seed, cost_estimate(doc, run))


def read_summary(run: Run) -> dict | None:
    f = run.folder / "summary.json"
    return json.loads(f.read_text()) if f.exists() else None


def _execute(doc: dict, run: Run, threads: int, across_versions: bool = False) -> tuple[str, str]:
    lock = claim_run(run.folder)
    if lock is None:
        return run.name, "skipped: another process is running it"
    try:
        if read_summary(run) is not None:
            return run.name, "skipped: done meanwhile"
        return _execute_locked(doc, run, threads, across_versions)
    finally:
        lock.unlink(missing_ok=True)


def _execute_locked(doc: dict, run: Run, threads: int, across_versions: bool) -> tuple[str, str]:
    from dem.silo import run_silo

    cfg = run_config(doc, run)
    tmp = run.folder.with_name(run.folder.name + ".partial")
    every = doc["series"][run.series].get("checkpoint_every_s")
    ckpt = tmp / checkpoint.FILE_NAME if every else None
    if ckpt is None or not (ckpt.exists() or (tmp / checkpoint.OLD_FILE_NAME).exists()):
        shutil.rmtree(tmp, ignore_errors=True)  # a killed run without a checkpoint starts afresh
    # an old-format (pickle) checkpoint is kept and refused by run_silo, never read
    result = run_silo(cfg, out_dir=tmp, threads=threads, seed=run.seed, checkpoint=ckpt,
                      checkpoint_every_s=every or 0.01, resume_across_versions=across_versions)
    os.replace(tmp, run.folder)  # the folder appears whole, with its summary, or not at all
    return run.name, f"{result.status} rate {result.rate_kg_s} +- {result.rate_stderr_kg_s} kg/s, {result.wall_s:.0f} s"


def cmd_status(doc: dict, runs: list[Run], _args) -> int:
    by_series: dict[str, list] = {}
    for r in runs:
        s = read_summary(r)
        by_series.setdefault(r.series, []).append((r, s))
    for series, items in by_series.items():
        done = [s for _, s in items if s and s["status"] == "ok"]
        failed = [r.name for r, s in items if s and s["status"] != "ok"]
        print(f"{series}: {len(done)}/{len(items)} done" + (f", failed: {', '.join(failed)}" if failed else ""))
        for r, s in items:
            partial = r.folder.with_name(r.folder.name + ".partial")
            if s is None and (partial / checkpoint.FILE_NAME).exists():
                print(f"  {r.name}: in progress, {checkpoint_progress(doc, r, partial / checkpoint.FILE_NAME)}")
            elif s is None and (old := checkpoint.old_format_refusal(partial)):
                print(f"  {r.name}: in progress or stopped; {old}")
            if s and s["status"] == "ok":
                print(f"  {r.name}: {s['rate_kg_s']:.4f} +- {s['rate_stderr_kg_s']:.4f} kg/s  "
                      f"({s['n_particles']} grains, {s['wall_s']:.0f} s, {s['particle_steps_per_s']:.3g} ps/s)")
    return 0


def checkpoint_progress(doc: dict, run: Run, path: Path) -> str:
    """How far a checkpointed run has got: phase, simulated time, particle-steps per second so far, and for
    an emptying silo's discharge the share of its mass out (its end is the silo empty, not max_time_s)."""
    from dem import engine
    from dem.config import longest_settle_s

    blob = checkpoint.read(path)
    sim = blob["sim"]
    cfg = run_config(doc, run)
    t_sim = float(sim["counters"][engine.C_STEPS]) * float(sim["dt_s"])
    wall = blob["run_state"]["wall_before_s"]
    ps = float(sim["counters"][engine.C_PARTICLE_STEPS])
    settle_s = longest_settle_s(cfg.settle)
    if cfg.discharge.mode == "empty" and blob["phase"] == "discharge":
        state = blob["phase_state"]
        above = float(state["records"][int(sim["n_records"]) - 1, engine.R_ABOVE])
        where = (f"{t_sim:.4f} s simulated, {100 * (1 - above / state['above']):.0f} % of the mass out "
                 f"(it stops when the silo is empty)")
    elif cfg.discharge.mode == "empty":
        where = f"{t_sim:.4f} of {settle_s:.3f} s of settling (then emptied until the silo is empty)"
    else:
        total = settle_s + cfg.discharge.max_time_s
        where = f"{t_sim:.4f} of {total:.3f} s simulated ({100 * t_sim / total:.0f} %)"
    return (f"{blob['phase']}, {where}, {wall / 60:.0f} min of wall time, {ps / wall:.3g} particle-steps/s, "
            f"resumed {blob['run_state']['resumed']} time(s)")


def cmd_run(doc: dict, runs: list[Run], args) -> int:
    return _run_all(doc, runs, args)


def _run_all(doc: dict, runs: list[Run], args) -> int:
    names = {r.name for r in runs}
    unknown = [n for n in (args.runs or []) if n not in names]
    if unknown:
        raise SystemExit(f"studies.fidelity: no run {unknown[0]!r} in study.toml (`status` lists them)")
    todo = runs_to_run(runs, read_summary, args.retry_failed,
                       lambda r: (not args.series or r.series in args.series) and (not args.runs or r.name in args.runs))
    todo.sort(key=lambda r: run_order(doc, r))
    print(f"{len(todo)} run(s) to do with {args.workers} worker(s) x {args.threads} thread(s)", flush=True)
    if not todo:
        return 0
    failed = run_in_pool(todo, args.workers, functools.partial(_execute, doc, threads=args.threads,
                                                               across_versions=args.resume_across_versions))
    return 1 if failed else 0
