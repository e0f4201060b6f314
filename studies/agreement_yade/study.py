"""Agreement study runner with YADE (issue 31 item 1): YADE 2023.02a and our DEM's linear model on silo-8k,
from the same fill, set by set, resumable.

    python -m studies.agreement_yade status
    python -m studies.agreement_yade run [--series NAME ...] [--workers N] [--retry-failed]
    python -m studies.agreement_yade analyse        # the table, results.json / results.md

A run is (series, set, code, seed), code `yade` (the shipped script of bayescal's YADE preset,
bayescal/campaign/decks/yade_silo.py.in, run as `yade -j 1 -n -x silo.py`) or `ours` (dem.silo.run_silo,
one thread), both from OUR insertion at the seed (dem.silo.inserted_grains): YADE reads it from grains.csv
(the script's READ_GRAINS = 1), so the seed labels one fill that both codes start from. YADE gets the
values of the run's own DEM config (`yade_values`, what each one sets in YADE: bayescal/campaign/yade.py's
docstring, after the Yade documentation's class reference https://yade-dem.org/doc/yade.wrapper.html).
Runs are made in `runs/<run>.partial`, moved into place whole, never redone, locked per run, and their
rates fitted from mass_time.csv over the series' window by the one fit both agreement studies share
(studies/rate_agreement.py).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

from studies.code_runs import CodeRun, code_runs, read_study
from studies import rate_agreement
from studies.rate_agreement import read_summary

HERE = Path(__file__).resolve().parent
STUDY = HERE / "study.toml"
RUNS = HERE / "runs"
CODES = ("yade", "ours")
YADE = "yade"  # the program (Debian's yade 2023.02a)
YADE_LOG = "yade.log"  # its screen output, kept in the run folder


Run = CodeRun


def load_study(path: Path = STUDY) -> tuple[dict, list[Run]]:
    doc = read_study(path)
    return doc, code_runs(doc, CODES, RUNS)


def ours_config(doc: dict, run: Run):
    """silo-8k with [ours] (YADE's model), the set's values, the series' overrides, size and steps."""
    from dem.config import load_config, with_overrides

    base = load_config((STUDY.parent / doc["study"]["base_config"]).resolve())
    spec = doc["series"][run.series]
    cfg = with_overrides(base, {**doc["ours"], **{k: v for k, v in doc["sets"][run.set_name].items() if k != "label"},
                                "particles.count": int(spec["particles"]), **spec.get("overrides", {})})
    if cfg.settle.mode != "fixed_time" or cfg.run.dt_s is None:
        raise SystemExit(f"{doc['study']['base_config']}: the study needs settle.mode = 'fixed_time' and a run.dt_s: "
                         "both codes take the same steps")
    dt = cfg.run.dt_s
    return with_overrides(cfg, {
        "settle.time_s": spec["settle_steps"] * dt,
        "discharge.max_time_s": spec["discharge_steps"] * dt,
        "discharge.record_hz": 1.0 / (spec["sample_steps"] * dt),
        "discharge.fit_time_s": list(spec["window_s"]),  # the summary's own fit; the study refits from the csv
    })


def ball_model_mismatch(cfg) -> list[str]:
    """What in `cfg` YADE's ball model (bayescal.campaign.conventions.YADE_BALL) does not have: another contact
    switch, rolling resistance, a recirculating discharge. Empty when the YADE script can run the config."""
    from bayescal.campaign import conventions
    from dem.config import config_to_dict

    out = [f"contact.{k} = {ours!r} (YADE: {theirs!r})"
           for k, ours, theirs in conventions.differences(conventions.dem_conventions(config_to_dict(cfg)),
                                                          conventions.YADE_BALL)]
    out += [f"{pair}.rolling_friction = {getattr(cfg, pair).rolling_friction:g} (YADE: none)"
            for pair in ("particle_particle", "particle_wall") if getattr(cfg, pair).rolling_friction != 0.0]
    if cfg.discharge.mode != "empty":
        out.append(f"discharge.mode = {cfg.discharge.mode!r} (the YADE script only empties)")
    return out


def check_ball_model(cfg, run: Run) -> None:
    bad = ball_model_mismatch(cfg)
    if bad:
        raise SystemExit(f"{run.name}: YADE's ball model cannot run this config: {'; '.join(bad)}")


def yade_values(doc: dict, run: Run, cfg) -> dict:
    """The YADE script's values (its {name} placeholders) from the run's DEM config: FrictMat.young and
    .poisson (ks / kn) of the grains and the walls from particles.* and wall.*, the pair friction angles
    atan(static_friction) (the script's FRICTION and WALL_FRICTION are the tangents), NewtonIntegrator.damping =
    contact.nonviscous_damping, O.dt = run.dt_s, the series' step counts, our silo's lengths, and
    read_grains = 1 (the grains from grains.csv)."""
    from dem.config import fill_region_radius_m, fill_z_range_m
    from dem.geometry import hopper_height_m

    check_ball_model(cfg, run)
    spec, p, w, g = doc["series"][run.series], cfg.particles, cfg.wall, cfg.geometry
    return {
        "grains": int(spec["particles"]), "radius_m": 0.5 * p.diameter_m, "density_kg_m3": p.density_kg_m3,
        "youngs_modulus_pa": p.youngs_modulus_pa, "stiffness_ratio": p.poisson_ratio,
        "friction": cfg.particle_particle.static_friction, "wall_friction": cfg.particle_wall.static_friction,
        "wall_youngs_modulus_pa": w.youngs_modulus_pa, "wall_stiffness_ratio": w.poisson_ratio,
        "damping": cfg.contact.nonviscous_damping,
        "cylinder_radius_m": 0.5 * g.cylinder_diameter_m, "outlet_radius_m": 0.5 * g.outlet_diameter_m,
        "hopper_height_m": hopper_height_m(g.cylinder_diameter_m, g.outlet_diameter_m, g.hopper_half_angle_deg),
        "fill_radius_m": fill_region_radius_m(cfg), "fill_bottom_m": fill_z_range_m(cfg)[0],
        "box_top_m": g.cylinder_height_m, "floor_z_m": cfg.discharge.exit_z_m,
        "facet_segments": int(doc["study"]["facet_segments"]), "dt_s": cfg.run.dt_s,
        "settle_steps": int(spec["settle_steps"]), "discharge_steps": int(spec["discharge_steps"]),
        "record_steps": int(spec["sample_steps"]), "seed": run.seed, "read_grains": 1,
    }


def write_yade_input(doc: dict, run: Run, cfg, out: Path) -> dict:
    """silo.py (the filled script) and grains.csv (our insertion at the run's seed) in `out`; returns the
    script's values."""
    from bayescal.campaign.command import fill
    from bayescal.campaign.yade import INPUT, script_text
    from dem.silo import inserted_grains

    values = yade_values(doc, run, cfg)
    radii, centres = inserted_grains(cfg, run.seed)
    rows = np.column_stack([centres, radii])
    np.savetxt(out / "grains.csv", rows, fmt="%.17g", delimiter=",", header="x_m,y_m,z_m,radius_m", comments="")
    (out / INPUT).write_text(fill(script_text(), values, "the YADE script"))
    return values


def yade_version() -> str:
    """`yade --version`'s first line (Debian's: "Yade version: 2023.02a")."""
    res = subprocess.run([YADE, "--version"], capture_output=True, text=True)
    return (res.stdout.strip().splitlines() or ["?"])[0]


def run_order(doc: dict, run: Run) -> tuple:
    """Series priority, then replicate (every set gets a first seed of both codes before any gets a second),
    then the set's place in the series, YADE before ours."""
    spec = doc["series"][run.series]
    return spec.get("priority", 9), run.replicate, spec["sets"].index(run.set_name), CODES.index(run.code)


def _study_fields(doc: dict, run: Run, cfg) -> dict:
    """What every summary of the study records beside its code's own: the run, the set's values, the
    contact conventions of the model both codes run, the DEM config both were built from."""
    from bayescal.campaign import conventions
    from dem.config import config_to_dict

    return {"study": {"series": run.series, "set": run.set_name, "code": run.code, "seed": run.seed,
                      "set_values": {k: v for k, v in doc["sets"][run.set_name].items() if k != "label"},
                      "window_s": list(doc["series"][run.series]["window_s"])},
            "conventions": conventions.dem_conventions(config_to_dict(cfg)) if run.code == "ours"
            else conventions.YADE_BALL,
            "config": config_to_dict(cfg), "host": platform.node(),
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def _run_ours(doc: dict, run: Run, out: Path) -> dict:
    from dem.output import write_summary_json
    from dem.silo import run_silo

    cfg = ours_config(doc, run)
    check_ball_model(cfg, run)  # the same refusal as YADE's, before any compute
    summary = {**run_silo(cfg, out_dir=out, threads=1, seed=run.seed).summary, **_study_fields(doc, run, cfg)}
    write_summary_json(out / "summary.json", summary)
    return summary


def _run_yade(doc: dict, run: Run, out: Path) -> dict:
    """YADE in `out` from our insertion; its mass record as mass_time.csv and a summary.json like ours. The
    grains.csv it read is removed after the run (8000 lines; `dem.silo.inserted_grains(config, seed)` makes
    it again), its sha256 kept."""
    from bayescal.campaign.yade import INPUT, RECORD, SUMMARY
    from dem.output import write_mass_time_csv, write_summary_json

    cfg = ours_config(doc, run)
    values = write_yade_input(doc, run, cfg, out)
    grains = out / "grains.csv"
    command = [YADE, "-j", "1", "-n", "-x", INPUT]
    summary = {"code": "YADE", "version": yade_version(), "command": " ".join(command), "seed": run.seed,
               "n_particles": values["grains"], "yade_values": values,
               "grains_csv_sha256": hashlib.sha256(grains.read_bytes()).hexdigest(), **_study_fields(doc, run, cfg)}
    t0 = time.time()
    with open(out / YADE_LOG, "w") as log:
        res = subprocess.run(command, cwd=out, stdout=log, stderr=subprocess.STDOUT,
                             env=dict(os.environ, OMP_NUM_THREADS="1"))
    summary["wall_s"] = time.time() - t0
    grains.unlink()
    if res.returncode != 0 or not (out / RECORD).exists():
        tail = (out / YADE_LOG).read_text(errors="replace").strip().splitlines()[-3:]
        summary.update(status="failed", reason=f"yade exited with {res.returncode}: {' / '.join(tail)}")
    else:
        data = np.genfromtxt(out / RECORD, delimiter=",", names=True)
        t, mass = np.atleast_1d(data["time_s"]), np.atleast_1d(data["mass_kg"])
        write_mass_time_csv(out / "mass_time.csv", t, mass, mass[0] - mass)
        (out / RECORD).unlink()  # the same numbers as mass_time.csv
        summary.update(status="ok", reason="", **json.loads((out / SUMMARY).read_text()))
    write_summary_json(out / "summary.json", summary)
    return summary


def _execute(doc: dict, run: Run) -> tuple[str, str]:
    return rate_agreement.execute(doc, run, lambda tmp: (_run_yade if run.code == "yade" else _run_ours)(doc, run, tmp))


def cmd_status(doc: dict, runs: list[Run], _args) -> int:
    return rate_agreement.cmd_status(doc, runs)


def cmd_run(doc: dict, runs: list[Run], args) -> int:
    return rate_agreement.cmd_run(doc, runs, args, functools.partial(_execute, doc), functools.partial(run_order, doc))
