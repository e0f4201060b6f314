"""The fidelity study's done runs and what every table takes of them: a series' done (run, summary) pairs, the
mean rate and its standard error over seeds, the runs table's rows, a checkpointed run's pieces and the compute
spent, an emptying run's mass-time record. Used by `studies.fidelity.analyse` and the modules it gathers."""

from __future__ import annotations

import json
import math

import numpy as np

def done_runs(runs, series: str) -> list[tuple]:
    """The (run, summary) pairs of `series` whose summary.json says status "ok", in the order of `runs`."""
    out = []
    for r in runs:
        if r.series != series:
            continue
        f = r.folder / "summary.json"
        if f.exists():
            s = json.loads(f.read_text())
            if s["status"] == "ok":
                out.append((r, s))
    return out


def mean_se(values) -> tuple[float, float, int]:
    """Mean, standard error of the mean (nan for one value) and count."""
    v = np.asarray(values, dtype=float)
    n = v.size
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan, n


def series_rows(done: list[tuple]) -> list[dict]:
    """The runs table's rows of one series' done (run, summary) pairs: mean rate, s.e. over seeds, walls and
    speeds."""
    # one row per diameter and, in a point-set series, per point (a mean over points would mix parameters)
    groups: dict[tuple[float, str], list] = {}
    for r, s in done:
        groups.setdefault((r.diameter_m, r.point), []).append((r, s))
    rows = []
    for (d, point), items in sorted(groups.items()):
        m, se, n = mean_se([s["rate_kg_s"] for _, s in items])
        rows.append({"diameter_m": d, "point": point or None, "rate_mean_kg_s": m,
                     "rate_se_kg_s": None if math.isnan(se) else se,
                     "n_seeds": n, "rates_kg_s": [s["rate_kg_s"] for _, s in items],
                     "n_particles": items[0][1]["n_particles"],
                     "wall_s": [round(s["wall_s"], 1) for _, s in items],
                     "particle_steps_per_s": [s["particle_steps_per_s"] for _, s in items],
                     "dem_versions": sorted({s["dem_version"] for _, s in items})})
    return rows


def run_segments(summary: dict) -> list[dict]:
    """The pieces of a checkpointed run made with different DEM versions or thread counts (the summary's
    checkpoint.lineage, then the last piece), each with its steps, wall time and particle-steps per second
    (the grain count is constant in the recirculating column, so particle-steps = steps x grains)."""
    lineage = (summary.get("checkpoint") or {}).get("lineage") or []
    total_steps = summary["steps"]["settle"] + summary["steps"]["discharge"]
    pieces = [dict(x) for x in lineage] + [{"dem_version": summary["dem_version"], "threads": summary["threads"],
                                            "until_step": total_steps,
                                            "wall_s": summary["wall_s"] - sum(x["wall_s"] for x in lineage)}]
    start = 0
    for x in pieces:
        x["steps"] = x["until_step"] - start
        x["particle_steps_per_s"] = x["steps"] * summary["n_particles"] / x["wall_s"] if x["wall_s"] > 0 else None
        start = x["until_step"]
    return pieces


def compute_time(doc: dict, runs: list) -> dict:
    """Compute spent on the study's done runs, per series: wall hours and core hours (each checkpointed
    piece's wall time times its thread count, from :func:`run_segments`). The provenance the recompute quotes
    (issue 10 item 5: "record the compute hours")."""
    out: dict = {"series": {}}
    for series in doc["series"]:
        done = done_runs(runs, series)
        if not done:
            continue
        pieces = [x for _, s in done for x in run_segments(s)]
        out["series"][series] = {"n_runs": len(done),
                                 "wall_h": sum(x["wall_s"] for x in pieces) / 3600.0,
                                 "core_h": sum(x["wall_s"] * x["threads"] for x in pieces) / 3600.0}
    out["total_core_h"] = sum(v["core_h"] for v in out["series"].values())
    return out


def mass_time(run) -> tuple[np.ndarray, np.ndarray]:
    """A run's mass_time.csv: (times s, mass in the silo kg)."""
    data = np.loadtxt(run.folder / "mass_time.csv", delimiter=",", skiprows=1, ndmin=2)
    return data[:, 0], data[:, 1]
