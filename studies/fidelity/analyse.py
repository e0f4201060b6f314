"""Analysis of the fidelity study (issue 5): `python -m studies.fidelity analyse`.

From the done runs in runs/ it computes, and writes to results.json / results.md / figures:

1. Beverloo's size law across the steady-column series: W^0.4 = a (D0 - k d) is linear in d, so an
   ordinary least-squares line through every run's W^0.4 (seeds as replicates) gives a, k, the constant
   C = a^2.5 / (rho_b sqrt g) with rho_b = 0.6 rho (docs/physics.md; dem.beverloo), and the extrapolated rate at the
   paper's 1 mm grains with its 95 % band (the line's covariance propagated by Monte Carlo).
2. Factors of the design model (3 mm, E/10, steady column) to the paper's silo (1 mm, the paper's E, an
   emptying silo, rate from the linear fit): size W(1 mm)/W(3 mm) from the fit; stiffness W(E)/W(E/10) and
   emptying W(empty)/W(steady) from their 3 mm series; each as a ratio of means with its standard error.
3. The correction the likelihood takes, measured ~ f x model: f = product of the factors, its relative
   sigma from theirs in quadrature plus, for the size and stiffness factors, half the largest difference
   between the parameter sets they are measured at (scaling.SIZE_SERIES, STIFFNESS_SERIES: whether one
   factor serves the whole posterior).
4. The direct 1 mm run against the extrapolation, once it is done.
5. Both contact models on the paper's tables in the first design model (the shallow bed of 3 mm grains the
   earlier calibration, results/proppant_silo, was built on), against the measurement.
6. The head study (issue 10): steady-column rate against the settled bed height at 3 mm for two parameter
   sets, the plateau (the deepest column) and the shallowest bed within HEAD_PLATEAU_TOLERANCE of it.
7. Density scaling (issue 10): W against rho at fixed friction, restitution, stiffness and bed (12000
   grains), per set; the exponent a of W ~ rho^a by least squares in log-log with its t-based 95 % interval,
   and whether a = 1 lies inside it (then the surrogate may carry rho exactly).
8. Paired runs (issue 10 item 4): at each point of [point_sets.pairs] the design model's rate
   (PAIRS_DESIGN) and each candidate fine model's (PAIRS_FINE), their ratio with its standard error, and how
   linear each emptying run's mass-time is. Where both candidates are done at two or more points: is the
   paper's procedure over the 60 000-grain column the same at all of them (chi-square of the ratios about
   their weighted mean, n - 1 dof; the same unless its p-value is below SAME_RATIO_P; with two points
   that is |difference| < 1.96 combined s.e.)? Only then could the cheaper column carry the parameter
   dependence of the correction, with the emptying's own share a constant. The same test on the
   procedure's own fine/design ratios says whether one constant factor would do for the correction.
9. The paper's procedure end to end (issue 10 item 2): the emptying runs of the series marked
   ``end_to_end = true`` (only runs that trained nothing: a pair's own fine run is left out of the mean),
   averaged per parameter set (their seed scatter pooled over the sets), against the design model's rate
   there times the fine/design ratio model refitted on the *other* pairs; consistent when within END_TO_END_Z
   combined standard errors. The
   proppant-steel friction's two readings (0.25, 0.3) are compared the same way.

Everything is computed from the run folders; nothing is typed in.

Where: `records` reads the done runs, `scaling` makes tables 1, 6, 7 and the emptying's linearity, `pairs`
tables 8 and 9, `report` writes results.md and `figures` the figures; this module takes the factors and the
correction (2-5) from them and writes the results (`python -m studies.fidelity analyse`, `cli`). The public
names of those modules stay importable from here.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from dem import atomic
from studies.fidelity.figures import MEASURED, figures
from studies.fidelity.pairs import (END_TO_END_Z, PAIRS_DESIGN, PAIRS_FINE, PAIRS_FINE_MODEL, PAIRS_POINTS,
                                    SAME_RATIO_P, WALL_FRICTION, end_to_end, held_out_pairs, paired_runs,
                                    pooled_relative_sd, same_ratio, wall_friction_at_design)
from studies.fidelity.paper_set import paper_set
from studies.fidelity.records import compute_time, done_runs, mean_se, run_segments, series_rows
from studies.fidelity.report import FIELD_LABELS, head_markdown, markdown
from studies.fidelity.scaling import (D0_M, DENSITY_COUNT, DENSITY_EXPONENT_LEVEL, DESIGN_D_M, HEAD_PLATEAU_TOLERANCE,
                                      HEAD_SETS, OTHER_OUTLETS_M, PAPER_D_M, SIZE_SERIES, STIFFNESS_SERIES,
                                      beverloo_fit, density_scaling, emptying_linearity, head_curve,
                                      size_factor_at_outlet)

__all__ = ["D0_M", "DENSITY_COUNT", "DENSITY_EXPONENT_LEVEL", "DESIGN_D_M", "END_TO_END_Z", "FIELD_LABELS", "HERE",
           "HEAD_PLATEAU_TOLERANCE", "HEAD_SETS", "MEASURED", "PAIRS_DESIGN", "PAIRS_FINE", "PAIRS_FINE_MODEL",
           "PAIRS_POINTS", "PAPER_D_M", "SAME_RATIO_P", "WALL_FRICTION", "analyse", "beverloo_fit", "compute_time",
           "density_scaling", "emptying_linearity", "end_to_end", "figures", "head_curve", "head_markdown",
           "held_out_pairs", "markdown", "paired_runs", "pooled_relative_sd", "run_segments", "same_ratio",
           "series_rows", "wall_friction_at_design"]

HERE = Path(__file__).resolve().parent  # where analyse() writes the results and figures


def _ratio(num: list[float], den: list[float]) -> tuple[float, float]:
    """Ratio of means and its standard error (first-order, independent samples). A single run in the
    numerator has no scatter of its own: it gets the denominator's relative run-to-run sd."""
    mn, sn, _ = mean_se(num)
    md, sd, _ = mean_se(den)
    sd = 0.0 if math.isnan(sd) else sd
    if math.isnan(sn):
        sn = mn * float(np.std(den, ddof=1) / np.mean(den))
    r = mn / md
    return r, r * math.sqrt((sn / mn) ** 2 + (sd / md) ** 2)


def analyse(doc: dict, runs: list) -> int:
    results: dict = {"note": "computed by studies/fidelity/analyse.py from runs/*/summary.json"}
    rates = {}
    for series in doc["series"]:
        rates[series] = series_rows(done_runs(runs, series))
    results["series"] = rates

    fits = {}
    for set_name, series in SIZE_SERIES.items():
        done = done_runs(runs, series) + (done_runs(runs, "scaling_edem_modified_fine") if set_name == "edem_modified" else [])
        sizes = {r.diameter_m for r, _ in done}
        if len(sizes) < 3:
            continue
        d = np.array([r.diameter_m for r, _ in done])
        w = np.array([s["rate_kg_s"] for _, s in done])
        rho = float(doc["sets"][set_name]["particles.density_kg_m3"])
        fits[set_name] = beverloo_fit(d, w, rho)
    results["beverloo"] = {k: {kk: vv for kk, vv in v.items() if not callable(vv)} for k, v in fits.items()}

    def series_rates(name):
        return [s["rate_kg_s"] for _, s in done_runs(runs, name)]

    base3 = [s["rate_kg_s"] for r, s in done_runs(runs, "scaling_edem_modified") if r.diameter_m == DESIGN_D_M]
    factors = {}
    direct = done_runs(runs, "direct_1mm")
    if "edem_modified" in fits:
        f = fits["edem_modified"]
        factors["size"] = {"value": f["size_factor"], "sd": f["size_factor_sd"],
                           "from": "Beverloo fit W^0.4 = a (D0 - k d), EDEM modified set, W(1 mm) / W(3 mm)"}
        if direct and base3:
            # the direct 1 mm run measures the same ratio without the Beverloo form: half the difference
            # joins the factor's sd as the uncertainty of the extrapolation's form
            e = factors["size"]
            e["direct_value"] = direct[0][1]["rate_kg_s"] / float(np.mean(base3))
            e["sd_fit"] = e["sd"]
            e["sd_form"] = 0.5 * abs(e["direct_value"] - e["value"])
            e["sd"] = math.hypot(e["sd_fit"], e["sd_form"])
            e["from"] += (f"; sd includes half its difference from the direct 1 mm run's "
                          f"W(1 mm) / W(3 mm) = {e['direct_value']:.4f}")
    for key, series, what in (("stiffness", "full_stiffness", "W(E = 8.95e8 Pa) / W(E/10), 3 mm"),
                              ("emptying", "emptying", "W(emptying silo, linear fit 20-80 %) / W(steady column), 3 mm")):
        num = series_rates(series)
        if num and len(base3) >= 2:
            r, se = _ratio(num, base3)
            factors[key] = {"value": r, "sd": se, "n": len(num), "from": what}
    # the same factors at the other sets: the correction is one constant, so their spread joins its sigma
    if "size" in factors:
        factors["size"]["by_set"] = {name: f["size_factor"] for name, f in fits.items()}
    if "stiffness" in factors:
        by_set = {"edem_modified": factors["stiffness"]["value"]}
        for set_name, series in STIFFNESS_SERIES.items():
            num = series_rates(series)
            base = [s["rate_kg_s"] for r, s in done_runs(runs, SIZE_SERIES[set_name]) if r.diameter_m == DESIGN_D_M]
            if num and len(base) >= 2:
                by_set[set_name] = _ratio(num, base)[0]
        factors["stiffness"]["by_set"] = by_set
    lin = emptying_linearity(runs)
    if "emptying" in factors and lin:
        # the 0.85 kg fill drains through lower heads than the paper's 1.7 kg: its rate over 20-50 % and
        # 50-80 % differ; half that spread is added as the uncertainty of carrying the factor to 1.7 kg
        spread = float(np.mean([abs(e["rate_20_50_kg_s"] - e["rate_50_80_kg_s"]) / e["rate_kg_s"] for e in lin]))
        e = factors["emptying"]
        e["sd_statistical"] = e["sd"]
        e["sd_head"] = 0.5 * spread * e["value"]
        e["sd"] = math.hypot(e["sd_statistical"], e["sd_head"])
        e["from"] += "; sd includes half the 20-50 % vs 50-80 % rate spread (head dependence)"
    results["factors"] = factors
    if factors:
        results["correction"] = _combined_factor(factors, ("size", "stiffness", "emptying"))
        # beside paired runs whose fine half is the paper's procedure at 3 mm and E/10 (issue 10): the pairs'
        # ratio carries the head and the emptying, this constant the size and the stiffness
        results["correction_beside_pairs"] = _combined_factor(factors, ("size", "stiffness"))
        if {"size", "stiffness"} <= set(factors) and "edem_modified" in fits:
            results["correction_beside_pairs_other_outlets"] = _other_outlets(factors, fits)
        if {"size", "stiffness"} <= set(factors) and len(fits) >= 2:
            results["correction_beside_pairs_by_mu0"] = _factor_by_mu0(doc, factors, fits)

    results["emptying_linearity"] = lin

    if direct and "edem_modified" in fits:
        s = direct[0][1]
        f = fits["edem_modified"]
        lo, hi = f["rate_1mm_band95_kg_s"]
        results["direct_1mm"] = {"rate_kg_s": s["rate_kg_s"], "stderr_kg_s": s["rate_stderr_kg_s"],
                                 "extrapolated_kg_s": f["rate_1mm_kg_s"], "extrapolated_band95_kg_s": [lo, hi],
                                 "inside_band": bool(lo - 2 * s["rate_stderr_kg_s"] <= s["rate_kg_s"] <= hi + 2 * s["rate_stderr_kg_s"]),
                                 "n_particles": s["n_particles"], "wall_s": s["wall_s"],
                                 "particle_steps_per_s": s["particle_steps_per_s"],
                                 "resumed": (s.get("checkpoint") or {}).get("resumed"),
                                 "segments": run_segments(s)}

    models = []
    for series, spec in doc["series"].items():
        if not (series.startswith("hm_") or series.startswith("yade_")) and series != "scaling_edem_modified":
            continue
        done = [s for r, s in done_runs(runs, series) if r.diameter_m == DESIGN_D_M]
        if not done:
            continue
        m, se, n = mean_se([s["rate_kg_s"] for s in done])
        model = "YADE linear (Cundall-Strack, lambda 0.2)" if series.startswith("yade_") else "Hertz-Mindlin"
        models.append({"series": series, "model": model, "set": spec["set"],
                       "set_label": doc["sets"][spec["set"]]["label"], "rate_mean_kg_s": m,
                       "rate_se_kg_s": None if math.isnan(se) else se, "n_seeds": n,
                       "n_particles": sorted({s["n_particles"] for s in done})})
    results["models"] = models

    results["head"] = head_curve(doc, runs)
    results["density"] = density_scaling(doc, runs)
    results["pairs"] = paired_runs(doc, runs)
    if results["pairs"]:
        results["pairs"]["held_out"] = held_out_pairs(doc, results["pairs"])
    results["end_to_end"] = end_to_end(doc, runs, results["pairs"])
    results["paper_procedure_linearity"] = emptying_linearity(runs, [PAIRS_FINE_MODEL] + [
        n for n, sp in doc["series"].items() if sp.get("end_to_end")])
    results["paper_set"] = paper_set(doc, runs, results)
    results["compute"] = compute_time(doc, runs)

    out = HERE / "results.json"
    atomic.write_text(out, json.dumps(results, indent=2) + "\n")
    atomic.write_text((HERE / "results.md"), markdown(results) + "\n")
    files = [out, HERE / "results.md"] + figures(results, fits, runs, HERE)
    for f in files:
        print(f)
    if "correction" in results:
        c = results["correction"]
        print(f"correction: factor {c['factor']:.4f}, sigma {c['sigma']:.4f} (relative); from {', '.join(c['factors_used'])}"
              + (f"; missing {', '.join(c['factors_missing'])}" if c["factors_missing"] else ""))
    return 0


def _other_outlets(factors: dict, fits: dict) -> dict:
    """The constant part beside the pairs at each planned outlet (scaling.OTHER_OUTLETS_M): the size factor there
    from Beverloo's k, the stiffness factor as measured at 35 mm (its outlet dependence is not measured)."""
    out = {}
    for d in OTHER_OUTLETS_M:
        size = size_factor_at_outlet(fits, factors["size"], d)
        out[f"{d * 1e3:g} mm"] = _combined_factor({"size": size, "stiffness": factors["stiffness"]}, ("size", "stiffness")) | {
            "size": size, "assumes": "the stiffness factor and the pairs' ratio model as measured at the 35 mm outlet"}
    return out


def _factor_by_mu0(doc: dict, factors: dict, fits: dict) -> dict:
    """The constant part beside the pairs (size x stiffness) at each friction set's mu0, for an experiment's
    ``[correction.factor_by]`` (in place of one constant whose sigma holds the spread between the sets): per set
    its own Beverloo size factor with its fit sd and the size factor's form error (measured at the EDEM set
    against the direct 1 mm run, taken as the same relative error at every set), times the stiffness factor
    with its sd (the same at the two sets it was measured at). Sorted by mu0; the sets differ in mu_r too
    (0.01 at mu0 0.3, 0.05 at the ends), which the curve over mu0 alone does not separate."""
    size, stiff = factors["size"], factors["stiffness"]
    form_rel = size.get("sd_form", 0.0) / size["value"]
    rows = []
    for name, fit in fits.items():
        mu0 = float(doc["sets"][name]["particle_particle.static_friction"])
        rel = math.sqrt((fit["size_factor_sd"] / fit["size_factor"]) ** 2 + form_rel ** 2
                        + (stiff["sd"] / stiff["value"]) ** 2)
        rows.append({"set": name, "mu0": mu0, "factor": fit["size_factor"] * stiff["value"], "sigma": rel})
    rows.sort(key=lambda r: r["mu0"])
    return {"parameter": "mu0", "at": [r["mu0"] for r in rows], "factor": [r["factor"] for r in rows],
            "sigma": [r["sigma"] for r in rows], "sets": [r["set"] for r in rows],
            "from": "per set: Beverloo size factor (fit sd and the EDEM set's form error) x the stiffness factor"}


def _combined_factor(factors: dict, keys: tuple) -> dict:
    """The product of the measured factors among ``keys`` and its relative sigma: theirs in quadrature, plus,
    for a factor measured at several parameter sets (``by_set``), half the largest difference between its
    sets' values (how far one constant is from serving the whole posterior)."""
    used = [k for k in keys if k in factors]
    value = float(np.prod([factors[k]["value"] for k in used]))
    rel2 = sum((factors[k]["sd"] / factors[k]["value"]) ** 2 for k in used)
    spreads = {}
    for k in used:
        by_set = factors[k].get("by_set", {})
        spreads[k] = max(by_set.values()) - min(by_set.values()) if len(by_set) >= 2 else None
        if spreads[k] is not None:
            rel2 += (0.5 * spreads[k] / factors[k]["value"]) ** 2
    out = {"factor": value, "sigma": math.sqrt(rel2), "factors_used": used,
           "factors_missing": [k for k in keys if k not in factors]}
    return out | {f"{k}_factor_spread_between_sets": spreads.get(k) for k in ("size", "stiffness") if k in keys}
