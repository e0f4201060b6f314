"""Analysis of the heap agreement study (issue 28 item 2): `python -m studies.agreement_heap analyse`.

Per series and set, from the done runs in runs/: each run's angle refitted from its heap_final.csv.gz by the
one fit both codes share (`dem.heap.heap_angle` with the run's config: bins, sectors, flank window), then
LIGGGHTS' mean angle and ours, each with its seed scatter (sd over seeds and the standard error sd / sqrt(n)),
the difference ours - LIGGGHTS with its standard error (the two means' s.e. combined; none with fewer than
2 seeds of either code), the paired difference (both codes start from the same grains at a seed) and the
verdict: within the study's threshold (|difference| <= study.threshold_deg, 1 degree) or not. Also each
run's wall time and particle-steps/s (the machine was shared: not benchmarks). Writes results.json and
results.md; everything comes from the run folders.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from dem import atomic
from studies.agreement_heap.study import CODES, read_summary, run_angle

HERE = Path(__file__).resolve().parent
# diagnostic refits with other flank windows (fractions of the heap's height), same bins and sectors: how
# much one run's reading moves with the window, beside the difference between the codes
WINDOWS = ((0.2, 0.8), (0.1, 0.9), (0.3, 0.7), (0.2, 0.6), (0.4, 0.8))


def _stats(values: list[float]) -> dict:
    v = np.asarray(values, dtype=float)
    sd = float(v.std(ddof=1)) if v.size > 1 else None
    return {"values": [float(x) for x in v], "n": int(v.size), "mean": float(v.mean()), "sd": sd,
            "se": sd / math.sqrt(v.size) if sd is not None else None}


def compare(liggghts_deg: list[float], ours_deg: list[float], threshold_deg: float) -> dict:
    """One row of the table from the two codes' per-seed angles."""
    lig, our = _stats(liggghts_deg), _stats(ours_deg)
    diff = our["mean"] - lig["mean"]
    se = math.hypot(our["se"], lig["se"]) if our["se"] is not None and lig["se"] is not None else None
    return {"liggghts": lig, "ours": our, "diff_deg": diff, "diff_se_deg": se,
            "within_threshold": abs(diff) <= threshold_deg}


def mean_profile(profiles: list[dict]) -> dict:
    """Mean surface height per radial bin over runs ({r_m: h_m}, the bins every run has)."""
    common = set.intersection(*(set(p["r_m"]) for p in profiles))
    return {f"{r:.4f}": float(np.mean([p["h_m"][p["r_m"].index(r)] for p in profiles])) for r in sorted(common)}


def window_angles(doc: dict, run) -> list[float]:
    """The run's angle refitted over each of WINDOWS (dem.heap.fit_heap_angle, the config's bins and sectors)."""
    from dem.config import heap_base_top_m
    from dem.heap import fit_heap_angle
    from studies.agreement_heap.study import FINAL, read_final, run_config

    cfg = run_config(doc, run)
    _, radius, pos = read_final(run.folder / FINAL)
    bin_m = cfg.heap.surface_bin_m or 2.0 * float(radius.mean())
    return [fit_heap_angle(pos, radius, heap_base_top_m(cfg), bin_m=bin_m, sectors=cfg.heap.azimuth_sectors,
                           height_fraction=w)["angle_deg"] for w in WINDOWS]


def common_window_angles(doc: dict, set_runs: list, heights_m: dict) -> dict:
    """A diagnostic beside the fit (not the observable): each run's angle refitted with ONE flank window in
    height for every run of the set, both codes: the study's fractions (the config's fit_height_fraction) of
    the set's mean heap height over all its runs, instead of each heap's own highest grain. The study's
    window follows each heap's single highest surface grain, so two codes whose heaps top out a fraction of a
    grain apart read their flanks over different heights. {code: {seed: angle}}."""
    from dem.config import heap_base_top_m
    from dem.heap import fit_heap_angle
    from studies.agreement_heap.study import FINAL, read_final, run_config

    mean_h = float(np.mean(list(heights_m.values())))
    out: dict = {code: {} for code in CODES}
    for run in set_runs:
        cfg = run_config(doc, run)
        _, radius, pos = read_final(run.folder / FINAL)
        lo, hi = cfg.heap.fit_height_fraction
        scale = mean_h / heights_m[run.name]
        bin_m = cfg.heap.surface_bin_m or 2.0 * float(radius.mean())
        out[run.code][run.seed] = fit_heap_angle(pos, radius, heap_base_top_m(cfg), bin_m=bin_m,
                                                 sectors=cfg.heap.azimuth_sectors,
                                                 height_fraction=(lo * scale, min(1.0, hi * scale)))["angle_deg"]
    return out


def profile_angle(profile: dict, window_m: tuple[float, float]) -> float:
    """A diagnostic beside the fit (not the study's observable): the angle of the least-squares line through
    the run's surface profile (the sectors' mean height per radial bin) over the fixed radii window_m. The
    sectors are averaged before the line is drawn and the window does not move with the heap's highest
    grain, so a sector's odd inner point and the height cut move it less than the fit."""
    r = np.asarray(profile["r_m"])
    keep = (r >= window_m[0]) & (r <= window_m[1])
    if keep.sum() < 3:
        return math.nan
    return math.degrees(math.atan(-np.polyfit(r[keep], np.asarray(profile["h_m"])[keep], 1)[0]))


def table(doc: dict, runs: list) -> dict:
    threshold = float(doc["study"]["threshold_deg"])
    out: dict = {"threshold_deg": threshold, "series": {}, "runs": [], "not_done": []}
    for series, spec in doc["series"].items():
        rows = []
        for set_name in spec["sets"]:
            angles: dict = {code: {} for code in CODES}
            profiles: dict = {code: [] for code in CODES}
            prof_by_seed: dict = {code: {} for code in CODES}
            windows: dict = {code: [] for code in CODES}
            for run in runs:
                if run.series != series or run.set_name != set_name:
                    continue
                summary = read_summary(run)
                if summary is None or summary["status"] != "ok":
                    out["not_done"].append({"run": run.name, "status": "pending" if summary is None else
                                            f"failed: {summary['reason']}"})
                    continue
                fit = run_angle(doc, run)
                angles[run.code][run.seed] = fit["angle_deg"]
                windows[run.code].append(window_angles(doc, run))
                profiles[run.code].append(fit["profile"])
                prof_by_seed[run.code][run.seed] = fit["profile"]
                out["runs"].append({
                    "run": run.name, "series": series, "set": set_name, "code": run.code, "seed": run.seed,
                    "angle_deg": fit["angle_deg"], "angle_stderr_deg": fit["angle_stderr_deg"],
                    "heap_height_m": fit["heap_height_m"], "n_flank": fit["n_flank"],
                    "wall_s": summary["wall_s"], "particle_steps_per_s": summary["particle_steps_per_s"],
                    "cpu_s": summary.get("cpu_s"), "particle_steps_per_cpu_s": summary.get("particle_steps_per_cpu_s"),
                    "n_lost": summary.get("n_lost"), "date_utc": summary.get("date_utc")})
            if not (angles["liggghts"] and angles["ours"]):
                continue
            row = {"set": set_name, "label": doc["sets"][set_name].get("label", set_name),
                   **compare(list(angles["liggghts"].values()), list(angles["ours"].values()), threshold)}
            row["profile"] = {code: mean_profile(profiles[code]) for code in CODES}
            window = spec.get("profile_window_m")
            if window is not None:
                pa = {c: {seed: profile_angle(p, window) for seed, p in prof_by_seed[c].items()} for c in CODES}
                row["profile_angle"] = {"window_m": list(window), **compare(list(pa["liggghts"].values()),
                                                                            list(pa["ours"].values()), threshold),
                                        "paired_diff_deg": {str(k): pa["ours"][k] - pa["liggghts"][k]
                                                            for k in sorted(set(pa["liggghts"]) & set(pa["ours"]))}}
            done_here = [r for r in runs if r.series == series and r.set_name == set_name
                         and any(e["run"] == r.name for e in out["runs"])]
            heights = {e["run"]: e["heap_height_m"] for e in out["runs"] if e["series"] == series and e["set"] == set_name}
            cw = common_window_angles(doc, done_here, heights)
            row["common_window"] = {**compare(list(cw["liggghts"].values()), list(cw["ours"].values()), threshold),
                                    "mean_height_m": float(np.mean(list(heights.values())))}
            row["window_diff_deg"] = {f"{w[0]:g}-{w[1]:g}": float(np.mean([a[k] for a in windows["ours"]])
                                                                  - np.mean([a[k] for a in windows["liggghts"]]))
                                      for k, w in enumerate(WINDOWS)}
            paired = sorted(set(angles["liggghts"]) & set(angles["ours"]))
            row["paired_diff_deg"] = {str(s): angles["ours"][s] - angles["liggghts"][s] for s in paired}
            rows.append(row)
        out["series"][series] = rows
    return out


def _pm(stats: dict) -> str:
    if stats["sd"] is None:
        return f"{stats['mean']:.2f}"
    return f"{stats['mean']:.2f} (sd {stats['sd']:.2f})"


def markdown(res: dict, doc: dict) -> str:
    thr = res["threshold_deg"]
    lines = ["# Heap agreement study results", "",
             "Computed by `python -m studies.agreement_heap analyse` from the run folders in `runs/`. Angle: "
             "`dem.heap.heap_angle` (our fit: highest grain per radius-azimuth bin, Theil-Sen per sector over "
             "the flank window, mean over sectors) of each run's resting grains, the same function for both "
             "codes. Per set: mean over seeds (sd = seed scatter); difference = ours - LIGGGHTS with its "
             f"standard error; verdict: |difference| <= {thr:g} deg. Ours ran with LIGGGHTS 3.8's contact "
             "conventions (`contact.rolling_model = \"cdt_liggghts\"`, `contact.tangential_cap = \"spring\"`); "
             "both codes start each seed from the same grains (our build_simulation).", ""]
    for series, rows in res["series"].items():
        spec = doc["series"][series]
        over = ", ".join(f"{k} = {v}" for k, v in spec.get("overrides", {}).items())
        lines += [f"## {series} ({over or 'the base config as it is: ' + doc['study']['base_config']})", ""]
        if not rows:
            lines += ["No set has done runs of both codes yet.", ""]
            continue
        lines += ["| set | LIGGGHTS (deg) | n | ours (deg) | n | ours - LIGGGHTS (deg) | paired by seed (deg) | "
                  f"within {thr:g} deg |", "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            se = f" ± {r['diff_se_deg']:.2f}" if r["diff_se_deg"] is not None else ""
            paired = ", ".join(f"s{s}: {d:+.2f}" for s, d in r["paired_diff_deg"].items()) or "-"
            lines.append(f"| {r['label']} | {_pm(r['liggghts'])} | {r['liggghts']['n']} | {_pm(r['ours'])} | "
                         f"{r['ours']['n']} | {r['diff_deg']:+.2f}{se} | {paired} | "
                         f"{'yes' if r['within_threshold'] else '**no**'} |")
        lines.append("")
        lines += ["Diagnostic, not the observable: ours - LIGGGHTS (seed means, deg) with the flank window "
                  "(fractions of the heap's height) moved, same bins and sectors; the first column is the study's "
                  "window:", "",
                  "| set | " + " | ".join(f"{w[0]:g}-{w[1]:g}" for w in WINDOWS) + " |",
                  "|---|" + "---|" * len(WINDOWS)]
        for r in rows:
            lines.append(f"| {r['label']} | " + " | ".join(f"{d:+.2f}" for d in r["window_diff_deg"].values()) + " |")
        lines.append("")
        lines += ["Diagnostic, not the observable: the same fit with one flank window in height for all the set's "
                  "runs of both codes (the study's fractions of the set's mean heap height, not of each heap's own "
                  "highest grain; `common_window_angles`):", "",
                  "| set | mean heap height (mm) | LIGGGHTS (deg) | ours (deg) | ours - LIGGGHTS (deg) |",
                  "|---|---|---|---|---|"]
        for r in rows:
            c = r["common_window"]
            se = f" ± {c['diff_se_deg']:.2f}" if c["diff_se_deg"] is not None else ""
            lines.append(f"| {r['label']} | {1e3 * c['mean_height_m']:.2f} | {_pm(c['liggghts'])} | {_pm(c['ours'])} | "
                         f"{c['diff_deg']:+.2f}{se} |")
        lines.append("")
        if "profile_angle" not in rows[0]:
            continue
        w = rows[0]["profile_angle"]["window_m"]
        lines += [f"Diagnostic, not the observable: the angle of a least-squares line through each run's surface "
                  f"profile (sector means, table below) over the fixed radii {1e3 * w[0]:g}-{1e3 * w[1]:g} mm "
                  "(the series' `profile_window_m`), the same seeds:", "",
                  "| set | LIGGGHTS (deg) | ours (deg) | ours - LIGGGHTS (deg) | paired by seed (deg) |",
                  "|---|---|---|---|---|"]
        for r in rows:
            pa = r["profile_angle"]
            se = f" ± {pa['diff_se_deg']:.2f}" if pa["diff_se_deg"] is not None else ""
            paired = ", ".join(f"s{k}: {d:+.2f}" for k, d in pa["paired_diff_deg"].items())
            lines.append(f"| {r['label']} | {_pm(pa['liggghts'])} | {_pm(pa['ours'])} | {pa['diff_deg']:+.2f}{se} | "
                         f"{paired} |")
        lines.append("")
    for series, rows in res["series"].items():
        if not rows:
            continue
        radii = sorted(set.union(*(set(r["profile"][c]) for r in rows for c in CODES)), key=float)
        lines += [f"### {series}: the heaps' surface", "",
                  "Mean height of the fitted surface points (the highest grain top per 3 mm x 30 deg bin) at each "
                  "radius, over the sectors and seeds, in mm: the heaps' shapes beside their fitted angles (on a "
                  "heap ~5 grains high the flank window's inner end, where the rounded top begins, moves a "
                  "sector's Theil-Sen slope by degrees).", "",
                  "| r (mm) | " + " | ".join(f"{r['set']} LIGGGHTS | {r['set']} ours" for r in rows) + " |",
                  "|---|" + "---|---|" * len(rows)]
        for rad in radii:
            cells = []
            for r in rows:
                for c in CODES:
                    h = r["profile"][c].get(rad)
                    cells.append("" if h is None else f"{1e3 * h:.1f}")
            lines.append(f"| {1e3 * float(rad):.1f} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Runs", "", "Wall time of the whole run (ours: its build and Numba compile included) and "
              "particle-steps/s (glued grains counted, as both codes step them), on a shared 2-core machine with "
              "other jobs running (load average 4-8): the wall time is the share of a core the run got, so these "
              "are upper bounds, not benchmarks. CPU time (the process's user + system seconds, where recorded) "
              "is what the run cost, less the contention's cache and frequency effects.", "",
              "| run | angle (deg) | fit s.e. (deg) | heap height (mm) | wall (s) | particle-steps/s | CPU (s) | "
              "particle-steps/CPU-s | lost |", "|---|---|---|---|---|---|---|---|---|"]

    def num(x, fmt):
        return "-" if x is None else format(x, fmt)
    for r in res["runs"]:
        lines.append(f"| {r['run']} | {r['angle_deg']:.2f} | {r['angle_stderr_deg']:.2f} | "
                     f"{1e3 * r['heap_height_m']:.1f} | {r['wall_s']:.0f} | {r['particle_steps_per_s']:.3g} | "
                     f"{num(r['cpu_s'], '.0f')} | {num(r['particle_steps_per_cpu_s'], '.3g')} | {r['n_lost']} |")
    lines.append("")
    if res["not_done"]:
        lines += ["Not done:", ""] + [f"- {x['run']}: {x['status']}" for x in res["not_done"]] + [""]
    return "\n".join(lines)


def analyse(doc: dict, runs: list) -> int:
    res = table(doc, runs)
    atomic.write_text((HERE / "results.json"), json.dumps(res, indent=1) + "\n")
    atomic.write_text((HERE / "results.md"), markdown(res, doc))
    print((HERE / "results.md").read_text())
    return 0
