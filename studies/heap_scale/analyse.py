"""The heap at the lab's size (issue 28 item 3): `python -m studies.heap_scale.analyse`.

The design model of the heap (`experiments/design-heap.toml`: 3 mm grains, E/10, a 60 mm cylinder) is mapped
onto a 1 mm lab test by geometric similarity of the whole test (docs/physics.md, "The heap at the lab's
size"), with a model-to-experiment factor 1 and an ASSUMED relative sd in `experiments/proppant_heap.toml`'s
[correction]. `lab_1mm.toml` is that lab test (lengths / 3, times / sqrt(3), the true grain size and stiffness),
so one run of it against the design model's runs at the same parameters measures the factor:

    factor = angle(lab) / mean angle(design),  relative s.e. = sqrt(se_design^2 + sd_design^2 / n_lab) / mean

the lab runs' own seed scatter taken as the design model's (the same count and shape of heap; one lab run
cannot measure its own). Verdicts: the factor is 1 within FACTOR_Z of its s.e. (or not), and it lies within
FACTOR_Z of the assumed sd the experiment file carries (or the assumption is too narrow). Also each run's cost
(wall and CPU time, steps, particle-steps per second), which the issue asks for beside the design model's.
Writes results.json and results.md here from runs/*/summary.json.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np

from dem import atomic

HERE = Path(__file__).resolve().parent
RUNS = HERE / "runs"
EXPERIMENT = HERE.parents[1] / "experiments" / "proppant_heap.toml"
FACTOR_Z = 2.0
GROUPS = {"design": "design-s", "lab": "lab_1mm-s"}


def _runs(prefix: str) -> list[dict]:
    out = []
    for f in sorted(RUNS.glob(f"{prefix}*/summary.json")):
        if f.parent.name.endswith(".partial"):
            continue
        s = json.loads(f.read_text())
        if s["status"] == "ok":
            out.append({"run": f.parent.name, "angle_deg": s["angle_deg"], "angle_stderr_deg": s["angle_stderr_deg"],
                        "heap_height_m": s["angle_fit"]["heap_height_m"], "n_lost": s["n_lost"],
                        "wall_s": s["wall_s"], "particle_steps_per_s": s["particle_steps_per_s"],
                        "dt_s": s.get("dt_s"), "dem_version": s["dem_version"], "cpu": s["cpu"]["model"],
                        "steps": {k: p["steps"] for k, p in s["phases"].items()},
                        "phase_wall_s": {k: p["wall_s"] for k, p in s["phases"].items()}})
    return out


def analyse() -> dict:
    design, lab = _runs(GROUPS["design"]), _runs(GROUPS["lab"])
    assumed = float(tomllib.loads(EXPERIMENT.read_text())["correction"]["sigma"])
    res: dict = {"note": "computed by studies/heap_scale/analyse.py from runs/*/summary.json", "design": design,
                 "lab": lab, "assumed_relative_sd": assumed, "factor_z": FACTOR_Z}
    if len(design) >= 2 and lab:
        d = np.array([r["angle_deg"] for r in design])
        a = np.array([r["angle_deg"] for r in lab])
        mean, sd = float(d.mean()), float(d.std(ddof=1))
        rel_se = math.sqrt(sd ** 2 / d.size + sd ** 2 / a.size) / mean
        factor = float(a.mean()) / mean
        res.update(design_mean_deg=mean, design_sd_deg=sd, lab_mean_deg=float(a.mean()), factor=factor,
                   factor_relative_se=rel_se, difference_deg=float(a.mean()) - mean,
                   factor_is_one=bool(abs(factor - 1.0) <= FACTOR_Z * rel_se),
                   within_assumed_sd=bool(abs(factor - 1.0) <= FACTOR_Z * math.hypot(assumed, rel_se)))
    return res


def markdown(res: dict) -> str:
    lines = ["# The heap at the lab's size", "", "Computed by `python -m studies.heap_scale.analyse` from `runs/*/summary.json` "
             "(module doc: the mapping, the factor and its s.e.).", "",
             "| run | angle (deg) | fit s.e. (deg) | heap height (mm) | lost | steps (settle / lift / rest) | wall (s) | "
             "particle-steps/s | dt (s) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in res["design"] + res["lab"]:
        steps = " / ".join(str(r["steps"].get(k, 0) + (r["steps"].get("settle_more", 0) if k == "settle" else 0))
                           for k in ("settle", "lift", "rest"))
        dt = "-" if r["dt_s"] is None else f"{r['dt_s']:.3g}"
        lines.append(f"| {r['run']} | {r['angle_deg']:.2f} | {r['angle_stderr_deg']:.2f} | {1e3 * r['heap_height_m']:.1f} | "
                     f"{r['n_lost']} | {steps} | {r['wall_s']:.0f} | {r['particle_steps_per_s']:.3g} | {dt} |")
    if "factor" in res:
        z = res["factor_z"]
        lines += ["", f"Design model: {res['design_mean_deg']:.2f}° (sd {res['design_sd_deg']:.2f}° over {len(res['design'])} "
                  f"seeds); lab size: {res['lab_mean_deg']:.2f}° ({len(res['lab'])} run(s)); difference "
                  f"{res['difference_deg']:+.2f}°, factor lab / design = {res['factor']:.3f} ± {res['factor_relative_se']:.3f}.",
                  "", f"- Factor 1 (geometric similarity): **{'holds' if res['factor_is_one'] else 'does not hold'}** "
                  f"(|factor − 1| {'≤' if res['factor_is_one'] else '>'} {z:g} s.e.).",
                  f"- The experiment's assumed relative sd {100 * res['assumed_relative_sd']:.0f} % "
                  f"**{'covers' if res['within_assumed_sd'] else 'does not cover'}** it (|factor − 1| "
                  f"{'≤' if res['within_assumed_sd'] else '>'} {z:g} × the assumed sd and the s.e. combined)."]
    else:
        lines += ["", "Not judged yet: needs ≥ 2 design runs and one lab run."]
    return "\n".join(lines) + "\n"


def main() -> int:
    res = analyse()
    atomic.write_text(HERE / "results.json", json.dumps(res, indent=2) + "\n")
    atomic.write_text(HERE / "results.md", markdown(res))
    print(HERE / "results.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
