"""Agreement study runner (issue 15 item 2): LIGGGHTS 3.8 and our DEM on silo-8k, set by set, resumable.

    python -m studies.agreement status
    python -m studies.agreement run [--series NAME ...] [--workers N] [--retry-failed]
    python -m studies.agreement analyse            # the table, results.json / results.md, the figure

A run is (series, set, code, seed), code `liggghts` (bench/liggghts/in.silo through run_reference.run_case,
one process) or `ours` (dem.silo.run_silo on experiments/silo-8k.toml, one thread). It is made in
`runs/<run>.partial` and renamed to `runs/<run>` when it has finished, so a run folder is whole, with its
summary.json and mass_time.csv (both codes write dem's format), or absent. Done runs are never redone; a
killed run leaves a .partial that the next `run` starts afresh. Failed runs (status "failed" in their
summary) are kept and reported, not retried, unless `--retry-failed`. Lock files per run let several
runners (or --workers) share the study. Rates are fitted from mass_time.csv over the series' window by one
function for both codes (run_reference.rate_over_window, dem.analysis underneath).
"""

from __future__ import annotations

import functools
import dataclasses
import platform
import time
from pathlib import Path

from bench.liggghts import run_reference
from studies import rate_agreement
from studies.code_runs import CodeRun, read_study
from studies.rate_agreement import read_summary, run_rate

HERE = Path(__file__).resolve().parent
STUDY = HERE / "study.toml"
RUNS = HERE / "runs"
CODES = ("liggghts", "ours")
# in.silo's inputs for the DEM config fields a set may change (the Case fields that become its -var)
LIGGGHTS_FIELDS = {"particle_particle.static_friction": "static_friction_pp",
                   "particle_particle.rolling_friction": "rolling_friction_pp",
                   "particle_particle.restitution": "restitution_pp",
                   "particles.density_kg_m3": "density_kg_m3"}
# ours-only switches a set may change: the contact-law conventions that differ between the two codes
# (docs/physics.md, "Two conventions LIGGGHTS 3.8 computes otherwise"); such a set names, as `liggghts_set`,
# the set whose LIGGGHTS runs it is compared with, since in.silo's contact law has no such switch
OURS_ONLY_FIELDS = ("contact.rolling_model", "contact.tangential_cap")


Run = CodeRun


def load_study(path: Path = STUDY) -> tuple[dict, list[Run]]:
    doc = read_study(path)
    for name, values in doc["sets"].items():
        unknown = set(values) - set(LIGGGHTS_FIELDS) - set(OURS_ONLY_FIELDS) - {"label", "liggghts_set"}
        if unknown:
            raise SystemExit(f"study.toml: sets.{name} sets {sorted(unknown)}; in.silo takes only "
                             f"{sorted(LIGGGHTS_FIELDS)} (and ours only {list(OURS_ONLY_FIELDS)})")
        ours_only = set(values) & set(OURS_ONLY_FIELDS)
        twin = values.get("liggghts_set")
        if ours_only and twin is None:
            raise SystemExit(f"study.toml: sets.{name} changes {sorted(ours_only)}, which LIGGGHTS cannot: "
                             "name the set whose LIGGGHTS runs it is compared with as liggghts_set")
        if twin is not None:
            other = doc["sets"].get(twin)
            if other is None or any(other.get(k) != v for k, v in values.items() if k in LIGGGHTS_FIELDS) \
                    or any(k in LIGGGHTS_FIELDS and k not in values for k in other):
                raise SystemExit(f"study.toml: sets.{name}.liggghts_set = {twin!r} must name a set with the same "
                                 f"{sorted(LIGGGHTS_FIELDS)} values")
    runs = []
    for series, spec in doc["series"].items():
        for set_name in spec["sets"]:
            for code in CODES:
                # each code has its own seed list; LIGGGHTS runs of an ours-only variant are its twin's (one
                # folder, listed once)
                folder_set = doc["sets"][set_name].get("liggghts_set", set_name) if code == "liggghts" else set_name
                extra = spec.get("extra_seeds", {}).get(folder_set, {}).get(f"{code}_seeds", [])
                for k, seed in enumerate(spec[f"{code}_seeds"] + extra):
                    runs.append(Run(f"{series}-{folder_set}-{code}-s{seed}", series, set_name, code, int(seed), k, RUNS))
    return doc, runs


def runs_to_do(runs: list[Run]) -> list[Run]:
    """Each run folder once: a variant's LIGGGHTS runs are its twin's."""
    return list({r.name: r for r in runs}.values())


def set_values(doc: dict, run: Run) -> dict:
    """The set's dotted DEM config fields (without its label and twin)."""
    return {k: v for k, v in doc["sets"][run.set_name].items() if k not in ("label", "liggghts_set")}


def ours_config(doc: dict, run: Run):
    """silo-8k with the set's values, the series' size and steps, sampled like LIGGGHTS' thermo."""
    from dem.config import load_config, with_overrides

    base = load_config((STUDY.parent / doc["study"]["base_config"]).resolve())
    # both codes must take the same steps: a fixed settle time (not a quasi-static stop) at LIGGGHTS' dt
    if base.settle.mode != "fixed_time" or base.run.dt_s != run_reference.DT_S:
        raise SystemExit(f"{doc['study']['base_config']}: the study needs settle.mode = 'fixed_time' and "
                         f"run.dt_s = {run_reference.DT_S} (in.silo's)")
    spec = doc["series"][run.series]
    dt = run_reference.DT_S
    return with_overrides(base, {
        **set_values(doc, run),
        "particles.count": int(spec["particles"]),
        "settle.time_s": spec["settle_steps"] * dt,
        "discharge.max_time_s": spec["discharge_steps"] * dt,
        "discharge.record_hz": 1.0 / (spec["sample_steps"] * dt),
        # the summary's own fit over the same window (the study refits from mass_time.csv, as for LIGGGHTS)
        "discharge.fit_time_s": list(spec["window_s"]),
    })


def liggghts_case(doc: dict, run: Run) -> run_reference.Case:
    spec = doc["series"][run.series]
    return run_reference.Case(seed=run.seed, n_particles=int(spec["particles"]),
                              settle_steps=int(spec["settle_steps"]), discharge_steps=int(spec["discharge_steps"]),
                              thermo_steps=int(spec["sample_steps"]),
                              **{LIGGGHTS_FIELDS[k]: float(v) for k, v in set_values(doc, run).items()
                                 if k in LIGGGHTS_FIELDS})


def run_order(doc: dict, run: Run) -> tuple:
    """Series priority, then replicate (every set gets a first seed of both codes before any gets a second),
    then the set's place in the series, LIGGGHTS before ours: a study cut short still pairs the codes."""
    spec = doc["series"][run.series]
    return spec.get("priority", 9), run.replicate, spec["sets"].index(run.set_name), CODES.index(run.code)


def _execute(doc: dict, run: Run) -> tuple[str, str]:
    return rate_agreement.execute(
        doc, run, lambda tmp: (_run_liggghts if run.code == "liggghts" else _run_ours)(doc, run, tmp))


def _run_ours(doc: dict, run: Run, out: Path) -> dict:
    from dem.silo import run_silo

    # one thread, like LIGGGHTS' one process (the rate does not depend on it; the wall times compare)
    return run_silo(ours_config(doc, run), out_dir=out, threads=1, seed=run.seed).summary


def _run_liggghts(doc: dict, run: Run, out: Path) -> dict:
    """LIGGGHTS in `out`; its mass above the outlet in mass_time.csv and a summary.json like ours."""
    from dem.output import write_mass_time_csv, write_summary_json

    case = liggghts_case(doc, run)
    summary = {"code": "LIGGGHTS", "case": dataclasses.asdict(case), "command": " ".join(case.command()),
               "seed": run.seed, "n_particles": case.n_particles, "host": platform.node()}
    t0 = time.time()
    try:
        lig = run_reference.run_case(case, out)
    except run_reference.LiggghtsError as exc:
        summary.update(status="failed", reason=str(exc), wall_s=time.time() - t0)
    else:
        t, mass = lig.mass_above_outlet()
        write_mass_time_csv(out / "mass_time.csv", t, mass, mass[0] - mass)
        log = (out / "log.silo").read_text()
        summary.update(status="ok", reason="", version=log.splitlines()[0], wall_s=lig.wall_s,
                       phases=lig.performance())
    summary["date_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    write_summary_json(out / "summary.json", summary)
    return summary


def cmd_status(doc: dict, runs: list[Run], _args) -> int:
    return rate_agreement.cmd_status(doc, runs_to_do(runs))


def cmd_run(doc: dict, runs: list[Run], args) -> int:
    return rate_agreement.cmd_run(doc, runs_to_do(runs), args, functools.partial(_execute, doc),
                                  functools.partial(run_order, doc))
