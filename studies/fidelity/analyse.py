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
   sigma from theirs in quadrature plus half the difference between the size factors of the two
   parameter sets (whether one factor serves the whole posterior).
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
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np

from bayescal.experiment.paired_runs import min_pairs, min_refit_pairs
from dem.beverloo import BULK_FRACTION, beverloo_constant_from_slope, bulk_density_kg_m3

HERE = Path(__file__).resolve().parent
D0_M = 0.035
DESIGN_D_M = 0.003
PAPER_D_M = 0.001
MEASURED = (0.47, 0.02)
# A design bed is head-independent when its rate is within this fraction of the plateau, for every set
# (issue 10). The plateau itself is established only when the two deepest columns agree within it too.
HEAD_PLATEAU_TOLERANCE = 0.01
HEAD_SETS = ("edem_modified", "high_friction")
# The density exponent is "exactly 1" when 1 lies inside its two-sided interval at this level (t, n - 2 dof).
DENSITY_EXPONENT_LEVEL = 0.95
DENSITY_COUNT = 12000  # the columns of the density series (and of head_<set>_n12000, their rho = 2000 point)
# Paired runs: the design model's series and the candidate fine models' over [point_sets.PAIRS_POINTS]
PAIRS_POINTS = "pairs"
PAIRS_DESIGN = "pairs_design"
PAIRS_FINE = ("pairs_fine_column", "pairs_fine_emptying")
PAIRS_FINE_MODEL = "pairs_fine_emptying"  # the fine half the experiment's correction is trained on
WALL_FRICTION = "particle_wall.static_friction"  # Table I reads 0.25 or 0.3 (proppant / steel column)
# An end-to-end run agrees with design model x ratio model when within this many combined standard errors
END_TO_END_Z = 2.0
# a ratio (emptying / column, or fine / design) is the same at every pair point unless its chi-square about
# the weighted mean has a p-value below this
SAME_RATIO_P = 0.05


def _done(runs, series: str) -> list[tuple]:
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


def _mean_se(values) -> tuple[float, float, int]:
    v = np.asarray(values, dtype=float)
    n = v.size
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan, n


def beverloo_fit(d_m: np.ndarray, w_kg_s: np.ndarray, density_kg_m3: float, n_mc: int = 20000, seed: int = 0) -> dict:
    """OLS of W^0.4 on d; k, C, and the rate at any size with a Monte Carlo band from the fit covariance."""
    y = w_kg_s ** 0.4
    A = np.column_stack([np.ones_like(d_m), d_m])
    coef, res, *_ = np.linalg.lstsq(A, y, rcond=None)
    dof = max(1, len(y) - 2)
    s2 = float(np.sum((y - A @ coef) ** 2) / dof)
    cov = s2 * np.linalg.inv(A.T @ A)
    alpha, beta = coef
    a = alpha / D0_M
    k = -beta / a
    rho_b = bulk_density_kg_m3(density_kg_m3)
    C = beverloo_constant_from_slope(a, density_kg_m3)
    rng = np.random.default_rng(seed)
    draws = rng.multivariate_normal(coef, cov, size=n_mc)

    def rate_at(d):
        m = (alpha + beta * d) ** 2.5
        mc = np.clip(draws[:, 0] + draws[:, 1] * d, 0, None) ** 2.5
        return m, np.quantile(mc, [0.025, 0.975]), mc

    w1, band1, mc1 = rate_at(PAPER_D_M)
    w3, _, mc3 = rate_at(DESIGN_D_M)
    ratio_mc = mc1 / mc3
    ka = -draws[:, 1] / (draws[:, 0] / D0_M)
    return {"n_runs": int(len(y)), "alpha": float(alpha), "beta_per_m": float(beta), "cov": cov.tolist(),
            "residual_sd_w04": math.sqrt(s2), "a": float(a), "k": float(k), "k_sd": float(np.std(ka)),
            "C": float(C), "rho_bulk_assumed_kg_m3": rho_b,
            "rate_1mm_kg_s": float(w1), "rate_1mm_band95_kg_s": [float(b) for b in band1],
            "rate_3mm_fit_kg_s": float(w3), "size_factor": float(w1 / w3),
            "size_factor_sd": float(np.std(ratio_mc)),
            "curve": lambda d: (alpha + beta * d) ** 2.5,
            "curve_band": lambda d: np.quantile(np.clip(draws[:, :1] + draws[:, 1:] * d[None, :], 0, None) ** 2.5,
                                                [0.025, 0.975], axis=0)}


def _ratio(num: list[float], den: list[float]) -> tuple[float, float]:
    """Ratio of means and its standard error (first-order, independent samples). A single run in the
    numerator has no scatter of its own: it gets the denominator's relative run-to-run sd."""
    mn, sn, _ = _mean_se(num)
    md, sd, _ = _mean_se(den)
    sd = 0.0 if math.isnan(sd) else sd
    if math.isnan(sn):
        sn = mn * float(np.std(den, ddof=1) / np.mean(den))
    r = mn / md
    return r, r * math.sqrt((sn / mn) ** 2 + (sd / md) ** 2)


def series_rows(done: list[tuple]) -> list[dict]:
    """The runs table's rows of one series' done (run, summary) pairs: mean rate, s.e. over seeds, walls and
    speeds."""
    # one row per diameter and, in a point-set series, per point (a mean over points would mix parameters)
    groups: dict[tuple[float, str], list] = {}
    for r, s in done:
        groups.setdefault((r.diameter_m, r.point), []).append((r, s))
    rows = []
    for (d, point), items in sorted(groups.items()):
        m, se, n = _mean_se([s["rate_kg_s"] for _, s in items])
        rows.append({"diameter_m": d, "point": point or None, "rate_mean_kg_s": m,
                     "rate_se_kg_s": None if math.isnan(se) else se,
                     "n_seeds": n, "rates_kg_s": [s["rate_kg_s"] for _, s in items],
                     "n_particles": items[0][1]["n_particles"],
                     "wall_s": [round(s["wall_s"], 1) for _, s in items],
                     "particle_steps_per_s": [s["particle_steps_per_s"] for _, s in items],
                     "dem_versions": sorted({s["dem_version"] for _, s in items})})
    return rows


def analyse(doc: dict, runs: list) -> int:
    results: dict = {"note": "computed by studies/fidelity/analyse.py from runs/*/summary.json"}
    rates = {}
    for series in doc["series"]:
        rates[series] = series_rows(_done(runs, series))
    results["series"] = rates

    fits = {}
    for series, set_name in (("scaling_edem_modified", "edem_modified"), ("scaling_high_friction", "high_friction")):
        done = _done(runs, series) + (_done(runs, "scaling_edem_modified_fine") if set_name == "edem_modified" else [])
        sizes = {r.diameter_m for r, _ in done}
        if len(sizes) < 3:
            continue
        d = np.array([r.diameter_m for r, _ in done])
        w = np.array([s["rate_kg_s"] for _, s in done])
        rho = float(doc["sets"][set_name]["particles.density_kg_m3"])
        fits[set_name] = beverloo_fit(d, w, rho)
    results["beverloo"] = {k: {kk: vv for kk, vv in v.items() if not callable(vv)} for k, v in fits.items()}

    def series_rates(name):
        return [s["rate_kg_s"] for _, s in _done(runs, name)]

    base3 = [s["rate_kg_s"] for r, s in _done(runs, "scaling_edem_modified") if r.diameter_m == DESIGN_D_M]
    factors = {}
    direct = _done(runs, "direct_1mm")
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
        results["correction"] = _combined_factor(factors, ("size", "stiffness", "emptying"), fits)
        # beside paired runs whose fine half is the paper's procedure at 3 mm and E/10 (issue 10): the pairs'
        # ratio carries the head and the emptying, this constant the size and the stiffness
        results["correction_beside_pairs"] = _combined_factor(factors, ("size", "stiffness"), fits)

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
        done = [s for r, s in _done(runs, series) if r.diameter_m == DESIGN_D_M]
        if not done:
            continue
        m, se, n = _mean_se([s["rate_kg_s"] for s in done])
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
    results["compute"] = compute_time(doc, runs)

    out = HERE / "results.json"
    out.write_text(json.dumps(results, indent=2) + "\n")
    (HERE / "results.md").write_text(markdown(results) + "\n")
    files = [out, HERE / "results.md"] + figures(results, fits, runs)
    for f in files:
        print(f)
    if "correction" in results:
        c = results["correction"]
        print(f"correction: factor {c['factor']:.4f}, sigma {c['sigma']:.4f} (relative); from {', '.join(c['factors_used'])}"
              + (f"; missing {', '.join(c['factors_missing'])}" if c["factors_missing"] else ""))
    return 0


def _combined_factor(factors: dict, keys: tuple, fits: dict) -> dict:
    """The product of the measured factors among ``keys`` and its relative sigma: theirs in quadrature, plus
    half the difference between the two sets' size factors when the size factor is among them."""
    used = [k for k in keys if k in factors]
    value = float(np.prod([factors[k]["value"] for k in used]))
    rel2 = sum((factors[k]["sd"] / factors[k]["value"]) ** 2 for k in used)
    spread = None
    if "size" in used and "edem_modified" in fits and "high_friction" in fits:
        spread = abs(fits["edem_modified"]["size_factor"] - fits["high_friction"]["size_factor"])
        rel2 += (0.5 * spread / fits["edem_modified"]["size_factor"]) ** 2
    return {"factor": value, "sigma": math.sqrt(rel2), "factors_used": used,
            "factors_missing": [k for k in keys if k not in factors], "size_factor_spread_between_sets": spread}


def head_curve(doc: dict, runs: list) -> dict:
    """Rate against bed height per set: the design bed (scaling_<set>-d3) and the head_<set>_n<count> series.

    Returns per set the rows (grains, settled bed top, rates, mean and s.e.), whether the plateau is
    established (two deepest means within HEAD_PLATEAU_TOLERANCE) and the shallowest count whose mean is
    within the tolerance of the deepest. ``design_count`` is the largest of those over the sets that have a
    plateau (None when none has). A set whose deepest column is the paper's fill and still has no plateau is
    head-dependent over the paper's own discharge: no design bed is head-independent there, so the
    correction learnt from the paper's procedure has to carry it; ``without_plateau`` lists those sets with
    the design bed's rate relative to the deepest column (the share the correction carries)."""
    out: dict = {"tolerance": HEAD_PLATEAU_TOLERANCE, "sets": {}}
    choice = []
    for set_name in HEAD_SETS:
        groups: dict[int, list[dict]] = {}
        design = [s for r, s in _done(runs, f"scaling_{set_name}") if r.diameter_m == DESIGN_D_M]
        head = [s for series in doc["series"] if series.startswith(f"head_{set_name}_n") for _, s in _done(runs, series)]
        for s in design + head:
            groups.setdefault(int(s["n_particles"]), []).append(s)
        rows = []
        for n, items in sorted(groups.items()):
            m, se, k = _mean_se([s["rate_kg_s"] for s in items])
            tops = [s["settled_bed_top_m"] for s in items if s.get("settled_bed_top_m") is not None]
            rows.append({"n_particles": n, "bed_top_m": float(np.mean(tops)) if tops else None,
                         "rates_kg_s": [s["rate_kg_s"] for s in items], "rate_mean_kg_s": m,
                         "rate_se_kg_s": None if math.isnan(se) else se, "n_seeds": k})
        entry: dict = {"rows": rows, "plateau_established": False, "shallowest_within_tolerance": None}
        if len(rows) >= 2:
            plateau = rows[-1]["rate_mean_kg_s"]
            for r in rows:
                r["relative_to_deepest"] = r["rate_mean_kg_s"] / plateau - 1.0
            entry["plateau_kg_s"] = plateau
            entry["plateau_established"] = bool(abs(rows[-2]["relative_to_deepest"]) <= HEAD_PLATEAU_TOLERANCE)
            entry["shallowest_within_tolerance"] = next(
                r["n_particles"] for r in rows if abs(r["relative_to_deepest"]) <= HEAD_PLATEAU_TOLERANCE)
        out["sets"][set_name] = entry
        if entry["plateau_established"]:
            choice.append(entry["shallowest_within_tolerance"])
    out["design_count"] = max(choice) if choice else None
    out["without_plateau"] = [
        {"set": name, "design_relative_to_deepest": next(
            (r["relative_to_deepest"] for r in e["rows"] if r["n_particles"] == out["design_count"]), None)}
        for name, e in out["sets"].items() if len(e["rows"]) >= 2 and not e["plateau_established"]]
    return out


def density_scaling(doc: dict, runs: list) -> dict:
    """Per set: every DENSITY_COUNT-grain column's (rho, W) from head_<set>_n12000 and density_<set>_rho*,
    the least-squares line log W = log c + a log rho (each run one point: the seeds' scatter is the error),
    a's standard error and t-based interval, and ``exact`` = whether a = 1 lies inside that interval
    (None with fewer than three densities)."""
    from scipy import stats

    out: dict = {"level": DENSITY_EXPONENT_LEVEL, "n_particles": DENSITY_COUNT, "sets": {}}
    for set_name in HEAD_SETS:
        series = [f"head_{set_name}_n{DENSITY_COUNT}"] + [s for s in doc["series"] if s.startswith(f"density_{set_name}_rho")]
        pts = []
        for name in series:
            for r, s in _done(runs, name):
                rho = float(r.overrides["particles.density_kg_m3"])
                pts.append({"run": r.name, "density_kg_m3": rho, "rate_kg_s": s["rate_kg_s"]})
        entry: dict = {"runs": sorted(pts, key=lambda p: (p["density_kg_m3"], p["run"])), "exact": None}
        rho = np.array([p["density_kg_m3"] for p in pts])
        if np.unique(rho).size >= 3:
            x, y = np.log(rho), np.log([p["rate_kg_s"] for p in pts])
            fit = stats.linregress(x, y)
            half = stats.t.ppf(0.5 + DENSITY_EXPONENT_LEVEL / 2, x.size - 2) * fit.stderr
            entry.update(exponent=float(fit.slope), exponent_se=float(fit.stderr),
                         exponent_interval=[float(fit.slope - half), float(fit.slope + half)],
                         log_prefactor=float(fit.intercept), n_runs=int(x.size), n_densities=int(np.unique(rho).size),
                         residual_sd_relative=float(np.std(y - fit.intercept - fit.slope * x, ddof=2)),
                         exact=bool(fit.slope - half <= 1.0 <= fit.slope + half))
            # what a != 1 would do to the rate across the calibration's density box (1500-5500 kg/m3)
            entry["rate_change_over_box_if_not_exact"] = float((5500.0 / 1500.0) ** (fit.slope - 1.0) - 1.0)
        out["sets"][set_name] = entry
    done = [e["exact"] for e in out["sets"].values()]
    out["exact_for_all_sets"] = None if None in done else all(done)
    return out


def _model_key(overrides: dict) -> tuple:
    """A run's model (every override but its seed), hashable: the runs of one parameter set and model."""
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in overrides.items() if k != "run.seed"))


def _fit_se(items: list[tuple], relative_sd: float | None = None) -> tuple[float, float, int]:
    """Mean rate of a group of runs and its standard error: the seeds' scatter, but never below what the
    runs' own fit errors give the mean (sqrt(sum se_i^2) / n): two seeds that agree by chance (one degree of
    freedom) must not claim more than each run measured. With one seed that fit error alone (which
    understates the run-to-run scatter: flagged by n = 1 in the outputs). With ``relative_sd`` (a seed
    scatter pooled over several groups, :func:`pooled_relative_sd`) the scatter term is relative_sd m / sqrt(n)
    instead of the group's own, at any n."""
    m, se, n = _mean_se([s["rate_kg_s"] for _, s in items])
    own = math.sqrt(sum(float(s["rate_stderr_kg_s"]) ** 2 for _, s in items)) / n
    if relative_sd is not None:
        return m, max(relative_sd * m / math.sqrt(n), own), n
    return m, own if n == 1 else max(se, own), n


def pooled_relative_sd(groups) -> tuple[float, int]:
    """Seed-to-seed relative sd of one procedure, pooled over groups of runs at different parameters, and its
    degrees of freedom: s^2 = sum_g sum_i (x_gi / mean_g - 1)^2 / sum_g (n_g - 1), the within-group variance
    of a one-way layout on the relative scale (the scatter taken as the same fraction of the rate at every
    set). (nan, 0) when no group has two runs."""
    ss, dof = 0.0, 0
    for rates in groups:
        x = np.asarray(rates, dtype=float)
        ss += float(np.sum((x / x.mean() - 1.0) ** 2))
        dof += x.size - 1
    return (math.sqrt(ss / dof), dof) if dof else (math.nan, 0)


def _quotient(num: float, num_se: float, den: float, den_se: float) -> tuple[float, float]:
    """num / den and its standard error, the two relative errors in quadrature (independent runs)."""
    q = num / den
    return q, q * math.hypot(num_se / num, den_se / den)


def paired_runs(doc: dict, runs: list) -> dict:
    """Per fine series of PAIRS_FINE, the pairs at the points of [point_sets.PAIRS_POINTS]: the point's
    fields, both runs' rates and errors, and the ratio fine/design with its standard error (the two runs'
    relative errors in quadrature)."""
    if PAIRS_POINTS not in doc.get("point_sets", {}) or PAIRS_DESIGN not in doc["series"]:
        return {}
    fields = list(doc["point_sets"][PAIRS_POINTS]["box"])
    design = {r.point: (r, s) for r, s in _done(runs, PAIRS_DESIGN)}
    out: dict = {"fields": fields, "design_series": PAIRS_DESIGN, "fine": {}}
    for fine in PAIRS_FINE:
        rows = []
        for r, s in _done(runs, fine) if fine in doc["series"] else []:
            if r.point not in design:
                continue
            rd, sd = design[r.point]
            wd, wf = sd["rate_kg_s"], s["rate_kg_s"]
            ed, ef = sd["rate_stderr_kg_s"], s["rate_stderr_kg_s"]
            ratio, ratio_se = _quotient(wf, ef, wd, ed)
            rows.append({"point": r.point, "fields": {f: r.overrides[f] for f in fields}, "design_run": rd.name,
                         "fine_run": r.name, "design_rate_kg_s": wd, "design_se_kg_s": ed, "fine_rate_kg_s": wf,
                         "fine_se_kg_s": ef, "ratio": ratio, "ratio_se": ratio_se})
        out["fine"][fine] = sorted(rows, key=lambda x: x["point"])
    # where both fine candidates are done: the paper's procedure over the column at the paper's fill height
    # (the emptying's own effect, head aside); constant across the points would let the cheaper column
    # carry the parameter dependence
    column = {p["point"]: p for p in out["fine"].get("pairs_fine_column", [])}
    out["emptying_over_column"] = []
    for p in out["fine"].get(PAIRS_FINE_MODEL, []):
        if p["point"] in column:
            c = column[p["point"]]
            ratio, ratio_se = _quotient(p["fine_rate_kg_s"], p["fine_se_kg_s"], c["fine_rate_kg_s"], c["fine_se_kg_s"])
            out["emptying_over_column"].append({"point": p["point"], "fields": p["fields"], "ratio": ratio,
                                                "ratio_se": ratio_se})
    if len(out["emptying_over_column"]) >= 2:
        out["column_stands_in"] = same_ratio(out["emptying_over_column"])
    if len(out["fine"].get(PAIRS_FINE_MODEL, [])) >= 2:
        out["constant_factor_would_do"] = same_ratio(out["fine"][PAIRS_FINE_MODEL])
    return out


def same_ratio(rows: list[dict]) -> dict:
    """Are the rows' ``ratio`` (± ``ratio_se``) one value? Chi-square about their inverse-variance weighted
    mean on n - 1 dof; the same (``verdict`` true) unless p < SAME_RATIO_P."""
    from scipy import stats

    r = np.array([p["ratio"] for p in rows])
    w = 1.0 / np.array([p["ratio_se"] for p in rows]) ** 2
    mean = float(np.sum(w * r) / np.sum(w))
    chi2 = float(np.sum(w * (r - mean) ** 2))
    p_value = float(stats.chi2.sf(chi2, r.size - 1))
    return {"points": [p["point"] for p in rows], "weighted_mean": mean, "spread": float(np.ptp(r)), "chi2": chi2,
            "dof": r.size - 1, "p_value": p_value, "p_threshold": SAME_RATIO_P, "verdict": bool(p_value >= SAME_RATIO_P)}


def _design_runs_like(doc: dict, done: list[tuple], run) -> list[tuple]:
    """The design model's done runs at ``run``'s parameters: ``run``'s overrides without its series' own
    (the fine model's) overrides, with PAIRS_DESIGN's instead, compared field by field (seed aside)."""
    own = doc["series"][run.series].get("overrides", {})
    want = {k: v for k, v in run.overrides.items() if k not in own}
    want.update(doc["series"][PAIRS_DESIGN].get("overrides", {}))
    key = _model_key(want)
    return [(r, s) for r, s in done if _model_key(r.overrides) == key]


def _ratio_model(doc: dict, fields: list[str], rows: list[dict], min_pairs: int | None = None):
    """The experiment's fine/design ratio model (RatioCorrection over the pair fields, the correction's
    restarts and seed, each pair's standard errors as its noise floor) fitted on the pair ``rows`` (as few as
    ``min_pairs``: a refit without a held-out pair)."""
    from bayescal.emulator.correction import RATIO_RESTARTS, RATIO_SEED, RatioCorrection

    box = doc["point_sets"][PAIRS_POINTS]["box"]
    rc = RatioCorrection([box[f][0] for f in fields], [box[f][1] for f in fields], fields,
                         n_restarts_optimizer=RATIO_RESTARTS, random_state=RATIO_SEED)
    return rc.fit([[p["fields"][f] for f in fields] for p in rows], [p["design_rate_kg_s"] for p in rows],
                  [p["fine_rate_kg_s"] for p in rows], design_stderr_kg_s=[p["design_se_kg_s"] for p in rows],
                  fine_stderr_kg_s=[p["fine_se_kg_s"] for p in rows], min_pairs=min_pairs)


def held_out_pairs(doc: dict, pairs: dict) -> dict:
    """Each PAIRS_FINE_MODEL pair against the ratio model *refitted* on the others, every hyperparameter
    again (RatioCorrection.cross_validate, issue 27 item 1): per pair the measured ratio, the prediction with
    its 95 % band and z; ``holds`` when every |z| <= HELD_OUT_Z_MAX. A refit needs min_refit_pairs pairs (one
    fewer than the likelihood's model: a plane through the pair fields), so a model at its minimum can be
    checked at all."""
    from bayescal.emulator.correction import HELD_OUT_Z_MAX, held_out_holds

    rows = (pairs or {}).get("fine", {}).get(PAIRS_FINE_MODEL, [])
    fields = (pairs or {}).get("fields", [])
    if not pairs or len(rows) < min_pairs(len(fields)):
        return {}
    cv = _ratio_model(doc, fields, rows).cross_validate()
    out = [{"point": p["point"], "fields": p["fields"], "ratio": p["ratio"], "predicted": float(m),
            "lo95": float(lo), "hi95": float(hi), "z": float(z), "inside": bool(lo <= p["ratio"] <= hi)}
           for p, m, lo, hi, z in zip(rows, cv.mean, cv.lo95, cv.hi95, cv.std_residuals)]
    return {"method": cv.method, "rows": out, "n_inside": sum(r["inside"] for r in out), "n": len(out),
            "z_max": HELD_OUT_Z_MAX, "min_refit_pairs": min_refit_pairs(len(fields)),
            "model_min_pairs": min_pairs(len(fields)), "holds": held_out_holds(cv.std_residuals)}


def end_to_end(doc: dict, runs: list, pairs: dict) -> dict:
    """The paper's procedure against the design model times the fine/design ratio model (module doc, 9).

    The emptying runs of every series with ``end_to_end = true`` are pooled per model and parameter set. Only
    runs that trained nothing enter a set's mean: a PAIRS_FINE_MODEL run (a pair's fine half, the ridge ends'
    first seeds) trained the ratio model and is left out of it (listed as ``training_runs_left_out``); its
    scatter about its set's seeds still counts in the pooled seed scatter, which says how the procedure
    repeats, not what the model learnt. Where the design model has runs at the same parameters, the ratio
    model (the experiment's :class:`RatioCorrection` over the pair fields) fitted on the pairs *not at this
    set* predicts the fine rate there: all pairs at a set that is no pair point, the others, every
    hyperparameter refitted (``min_refit_pairs`` of them suffice), at a pair point. Its latent sd is the
    ratio's uncertainty (the new seeds' own scatter is in the measured s.e.). z = (fine - predicted) /
    combined s.e.; the group is consistent when |z| <= END_TO_END_Z. Groups that differ only in the
    proppant-steel friction are compared with each other the same way (does the reading of Table I
    matter?)."""
    if not pairs:
        return {}
    fields = pairs["fields"]
    pair_rows = pairs["fine"].get(PAIRS_FINE_MODEL, [])
    marked = [n for n, sp in doc["series"].items() if sp.get("end_to_end")]
    groups: dict[tuple, list] = {}
    for name in marked:
        for r, s in _done(runs, name):
            groups.setdefault(_model_key(r.overrides), []).append((r, s))
    training: dict[tuple, list] = {}  # a pair's fine run at an end-to-end set: scatter only, never the mean
    for r, s in _done(runs, PAIRS_FINE_MODEL):
        if _model_key(r.overrides) in groups:
            training.setdefault(_model_key(r.overrides), []).append((r, s))
    done = [item for name in doc["series"] for item in _done(runs, name)]
    enough = len(pair_rows) >= min_pairs(len(fields))
    # one degree of freedom per set says little about the seed scatter: it is pooled over the sets
    rel_sd, rel_dof = pooled_relative_sd([[s["rate_kg_s"] for _, s in items + training.get(key, [])]
                                          for key, items in groups.items()])
    entries, models = [], []
    for key, items in groups.items():
        r0 = items[0][0]
        theta = [float(r0.overrides[f]) for f in fields]
        m, se, n = _fit_se(items, rel_sd if rel_dof else None)
        e: dict = {"runs": [r.name for r, _ in items], "fields": dict(zip(fields, theta)),
                   "training_runs_left_out": [r.name for r, _ in training.get(key, [])],
                   "particle_wall_friction": _wall_friction(doc, r0),
                   "rate_kg_s": m, "rate_se_kg_s": se, "n_seeds": n, "checked": False}
        design = _design_runs_like(doc, done, r0)
        others = [p for p in pair_rows if [p["fields"][f] for f in fields] != theta]
        if design and enough and len(others) >= min_refit_pairs(len(fields)):
            dm, dse, _ = _fit_se(design)
            ratio, ratio_rel_sd = (float(v[0]) for v in _ratio_model(
                doc, fields, others, min_pairs=min_refit_pairs(len(fields))).predict([theta]))
            pred = dm * ratio
            pred_se = pred * math.hypot(dse / dm, ratio_rel_sd)
            z = (m - pred) / math.hypot(se, pred_se)
            e.update(checked=True, design_runs=[r.name for r, _ in design], design_rate_kg_s=dm,
                     design_se_kg_s=dse, ratio_measured=m / dm, ratio_model=ratio,
                     ratio_model_relative_sd=ratio_rel_sd, n_training_pairs=len(others),
                     ratio_held_out=len(others) < len(pair_rows), predicted_kg_s=pred,
                     predicted_se_kg_s=pred_se, z=z, consistent=bool(abs(z) <= END_TO_END_Z))
        entries.append(e)
        models.append(_without_wall_friction(r0))
    wall = []
    for (a, ka), (b, kb) in itertools.permutations(zip(entries, models), 2):
        if ka == kb and a["particle_wall_friction"] < b["particle_wall_friction"]:
            wall.append({"fields": a["fields"], "low_friction": a["particle_wall_friction"],
                         "high_friction": b["particle_wall_friction"],
                         **_friction_change(a["rate_kg_s"], a["rate_se_kg_s"], b["rate_kg_s"], b["rate_se_kg_s"])})
    checked = [e for e in entries if e["checked"]]
    return {"z_threshold": END_TO_END_Z, "fine_series": PAIRS_FINE_MODEL, "groups": entries,
            "seed_scatter": {"relative_sd": rel_sd if rel_dof else None, "dof": rel_dof},
            "wall_friction": wall, "wall_friction_design": wall_friction_at_design(doc, runs, marked, done),
            "all_consistent": None if not checked else all(e["consistent"] for e in checked)}


def wall_friction_at_design(doc: dict, runs: list, marked: list[str], done: list[tuple]) -> list[dict]:
    """Does Table I's reading of the proppant-steel friction matter? Asked first of the design model, where a
    run costs minutes, not hours: for two end-to-end sets that differ in the particle-wall friction only, the
    design model's done runs at each (study.toml's head_edem_modified_n12000 and design_pw03 for the EDEM
    modified set), relative change of the rate and its s.e., mattering when |change| > END_TO_END_Z s.e.
    Their own emptying runs answer it for the paper's procedure (``wall_friction`` of :func:`end_to_end`);
    this needs none of them done, so it can say whether they are worth their hours."""
    sets: dict[tuple, object] = {}
    for r in runs:
        if r.series in marked:
            sets.setdefault(_model_key(r.overrides), r)
    fields = list(doc["point_sets"][PAIRS_POINTS]["box"])
    out = []
    for a, b in itertools.permutations(sets.values(), 2):
        if (_without_wall_friction(a) != _without_wall_friction(b)
                or _wall_friction(doc, a) >= _wall_friction(doc, b)):
            continue
        low, high = _design_runs_like(doc, done, a), _design_runs_like(doc, done, b)
        if not (low and high):
            continue
        (lm, lse, _), (hm, hse, _) = _fit_se(low), _fit_se(high)
        out.append({"fields": {f: float(a.overrides[f]) for f in fields}, "low_friction": _wall_friction(doc, a),
                    "high_friction": _wall_friction(doc, b), "low_runs": [x.name for x, _ in low],
                    "high_runs": [x.name for x, _ in high], "low_rate_kg_s": lm, "high_rate_kg_s": hm,
                    **_friction_change(lm, lse, hm, hse)})
    return out


def _wall_friction(doc: dict, run) -> float:
    """The run's particle-wall friction: its override, else the study's base value."""
    return float(run.overrides[WALL_FRICTION] if WALL_FRICTION in run.overrides else _base_value(doc, WALL_FRICTION))


def _without_wall_friction(run) -> tuple:
    """The run's model and parameters but its particle-wall friction (the two readings of one set match)."""
    return _model_key({k: v for k, v in run.overrides.items() if k != WALL_FRICTION})


def _friction_change(low_kg_s: float, low_se: float, high_kg_s: float, high_se: float) -> dict:
    """The rate at the higher friction reading relative to the lower, its s.e., and whether it matters
    (beyond END_TO_END_Z s.e.)."""
    q, q_se = _quotient(high_kg_s, high_se, low_kg_s, low_se)
    return {"relative_change": q - 1.0, "relative_change_se": q_se, "matters": bool(abs(q - 1.0) > END_TO_END_Z * q_se)}


def _base_value(doc: dict, dotted: str):
    """A field of the study's base DEM config (the value a run has unless its set or series overrides it)."""
    from studies.fidelity.study import base_config

    value = base_config(doc)
    for part in dotted.split("."):
        value = getattr(value, part)
    return value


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
        done = _done(runs, series)
        if not done:
            continue
        pieces = [x for _, s in done for x in run_segments(s)]
        out["series"][series] = {"n_runs": len(done),
                                 "wall_h": sum(x["wall_s"] for x in pieces) / 3600.0,
                                 "core_h": sum(x["wall_s"] * x["threads"] for x in pieces) / 3600.0}
    out["total_core_h"] = sum(v["core_h"] for v in out["series"].values())
    return out


def _mass_time(run) -> tuple[np.ndarray, np.ndarray]:
    data = np.loadtxt(run.folder / "mass_time.csv", delimiter=",", skiprows=1, ndmin=2)
    return data[:, 0], data[:, 1]


def emptying_linearity(runs, series=("emptying",)) -> list[dict]:
    """How linear the emptying silo's mass-time is (the paper found it linear): the rate fitted over the
    first and the second half of the 20-80 % window, and the largest deviation from the one-line fit."""
    from dem.analysis import emptying_rate

    out = []
    for r, s in (item for name in series for item in _done(runs, name)):
        t, m = _mass_time(r)
        first = emptying_rate(t, m, (0.2, 0.5)).rate_kg_s
        second = emptying_rate(t, m, (0.5, 0.8)).rate_kg_s
        fit = s["rate_fit"]
        inside = (t >= fit["t_start_s"]) & (t <= fit["t_end_s"])
        line = np.polyfit(t[inside], m[inside], 1)
        dev = float(np.max(np.abs(m[inside] - np.polyval(line, t[inside]))))
        out.append({"run": r.name, "rate_kg_s": s["rate_kg_s"], "rate_20_50_kg_s": first, "rate_50_80_kg_s": second,
                    "late_vs_early_relative": second / first - 1.0,
                    "max_deviation_from_line_kg": dev, "initial_mass_kg": float(m[0])})
    return out


def head_markdown(head: dict) -> list[str]:
    """The head study's section of results.md: the table, each set's plateau and the design bed."""
    tol = head["tolerance"]
    lines = ["", "## Head study: steady-column rate against bed height (3 mm)", "",
             "| set | grains | bed top (mm) | seeds | rate (kg/s) | s.e. | vs deepest |", "|---|---|---|---|---|---|---|"]
    for name, e in head["sets"].items():
        for r in e["rows"]:
            top = "-" if r["bed_top_m"] is None else f"{r['bed_top_m'] * 1e3:.0f}"
            se = "-" if r["rate_se_kg_s"] is None else f"{r['rate_se_kg_s']:.4f}"
            rel = f"{100 * r['relative_to_deepest']:+.1f} %" if "relative_to_deepest" in r else "-"
            lines.append(f"| {name} | {r['n_particles']} | {top} | {r['n_seeds']} | {r['rate_mean_kg_s']:.4f} | "
                         f"{se} | {rel} |")
    for name, e in head["sets"].items():
        state = ("plateau established (the two deepest columns agree within "
                 f"{100 * tol:g} %); shallowest bed within it: {e['shallowest_within_tolerance']} grains"
                 if e["plateau_established"] else
                 f"no plateau: the two deepest columns differ by more than {100 * tol:g} % (or fewer than two heights)")
        lines.append(f"\n{name}: {state}.")
    if head["design_count"] is None:
        lines.append("\nDesign bed: not chosen: no set has an established plateau.")
    else:
        with_plateau = [n for n, e in head["sets"].items() if e["plateau_established"]]
        lines.append(f"\nDesign bed: {head['design_count']} grains, the shallowest within {100 * tol:g} % of "
                     f"the deepest column for every set with a plateau ({', '.join(with_plateau)}).")
        for w in head["without_plateau"]:
            rel = w["design_relative_to_deepest"]
            at = "" if rel is None else f"; the design bed {100 * rel:+.1f} % from it"
            deep = head["sets"][w["set"]]["rows"][-1]
            top = "" if deep["bed_top_m"] is None else f", bed top {deep['bed_top_m'] * 1e3:.0f} mm"
            lines.append(f"{w['set']} has no plateau up to its deepest column ({deep['n_particles']} grains{top}"
                         f"{at}): no bed in that range is head-independent, so that head dependence is the "
                         f"correction's to carry (the paired runs, whose fine half is the paper's procedure).")
    return lines


def markdown(res: dict) -> str:
    lines = ["# Fidelity study results", "", "Computed by `python -m studies.fidelity analyse` from the run "
             "folders in `runs/` (provenance of every run in its `summary.json`).", "", "## Runs", "",
             "| series | d (mm) | grains | seeds | rate (kg/s) | s.e. | wall per run (s) | particle-steps/s | DEM |",
             "|---|---|---|---|---|---|---|---|---|"]
    for series, rows in res["series"].items():
        for r in rows:
            se = "-" if r["rate_se_kg_s"] is None else f"{r['rate_se_kg_s']:.4f}"
            pss = ", ".join(f"{p:.2e}" for p in r["particle_steps_per_s"])
            label = series if r.get("point") is None else f"{series} {r['point']}"
            lines.append(f"| {label} | {r['diameter_m'] * 1e3:g} | {r['n_particles']} | {r['n_seeds']} | "
                         f"{r['rate_mean_kg_s']:.4f} | {se} | {', '.join(map(str, r['wall_s']))} | {pss} | "
                         f"{', '.join(v.split('+')[-1] for v in r['dem_versions'])} |")
    for name, f in res["beverloo"].items():
        lo, hi = f["rate_1mm_band95_kg_s"]
        lines += ["", f"## Beverloo fit, {name} ({f['n_runs']} runs)", "",
                  f"W^0.4 = a (D0 - k d) with D0 = 35 mm: k = {f['k']:.2f} ± {f['k_sd']:.2f}, "
                  f"C = {f['C']:.3f} (ρ_b = {BULK_FRACTION:g} ρ = {f['rho_bulk_assumed_kg_m3']:.0f} kg/m³); "
                  f"extrapolated W(1 mm) = {f['rate_1mm_kg_s']:.4f} kg/s (95 % {lo:.4f}–{hi:.4f}); "
                  f"size factor W(1 mm)/W(3 mm) = {f['size_factor']:.4f} ± {f['size_factor_sd']:.4f}."]
    if res.get("factors"):
        lines += ["", "## Factors from the design model to the paper's silo", "", "| factor | value | s.d. | from |",
                  "|---|---|---|---|"]
        for k, v in res["factors"].items():
            lines.append(f"| {k} | {v['value']:.4f} | {v['sd']:.4f} | {v['from']} |")
    if "correction" in res:
        c = res["correction"]
        lines += ["", f"**Correction** (measured ≈ f × design-model rate): f = {c['factor']:.4f}, relative σ = "
                      f"{c['sigma']:.4f} (factors: {', '.join(c['factors_used'])}"
                  + (f"; not yet measured: {', '.join(c['factors_missing'])}" if c["factors_missing"] else "") + ")."]
    if "correction_beside_pairs" in res:
        c = res["correction_beside_pairs"]
        lines += ["", f"**Constant part beside paired runs** (the pairs' fine half is the paper's procedure at 3 mm and "
                      f"E/10, so their ratio carries the head and the emptying): f = {c['factor']:.4f}, relative σ = "
                      f"{c['sigma']:.4f} (factors: {', '.join(c['factors_used'])})."]
    for e in res.get("emptying_linearity", []):
        lines += ["", f"Emptying run {e['run']} ({e['initial_mass_kg']:.3f} kg): rate {e['rate_kg_s']:.4f} kg/s over "
                      f"20–80 % discharged; {e['rate_20_50_kg_s']:.4f} over 20–50 % and {e['rate_50_80_kg_s']:.4f} over "
                      f"50–80 %; largest deviation of the mass from the fitted line "
                      f"{1e3 * e['max_deviation_from_line_kg']:.1f} g."]
    if "direct_1mm" in res:
        d = res["direct_1mm"]
        lo, hi = d["extrapolated_band95_kg_s"]
        lines += ["", "## Direct 1 mm run", "", f"{d['n_particles']} grains: W = {d['rate_kg_s']:.4f} ± "
                  f"{d['stderr_kg_s']:.4f} kg/s against the extrapolated {d['extrapolated_kg_s']:.4f} (95 % {lo:.4f}–"
                  f"{hi:.4f}): {'consistent' if d['inside_band'] else 'NOT consistent'}; wall {d['wall_s']:.0f} s, "
                  f"{d['particle_steps_per_s']:.3g} particle-steps/s over the whole run."]
        if len(d["segments"]) > 1:
            lines += ["", "It was made in pieces (checkpoint lineage):", "",
                      "| DEM version | threads | steps | wall (s) | particle-steps/s |", "|---|---|---|---|---|"]
            lines += [f"| {x['dem_version']} | {x['threads']} | {x['steps']} | {x['wall_s']:.0f} | "
                      f"{x['particle_steps_per_s']:.3g} |" for x in d["segments"]]
    head = res.get("head", {})
    if any(e["rows"] for e in head.get("sets", {}).values()):
        lines += head_markdown(head)
    dens = res.get("density", {})
    if any(e.get("exponent") is not None for e in dens.get("sets", {}).values()):
        lvl = 100 * dens["level"]
        lines += ["", f"## Density scaling: W ~ rho^a ({dens['n_particles']} grains, 3 mm)", "",
                  f"| set | densities | runs | a | s.e. | {lvl:g} % interval | residual sd | a = 1 inside? |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, e in dens["sets"].items():
            if e.get("exponent") is None:
                continue
            lo, hi = e["exponent_interval"]
            lines.append(f"| {name} | {e['n_densities']} | {e['n_runs']} | {e['exponent']:.4f} | {e['exponent_se']:.4f} | "
                         f"{lo:.4f} to {hi:.4f} | {100 * e['residual_sd_relative']:.2f} % | {'yes' if e['exact'] else 'no'} |")
        state = {True: "W is proportional to rho within its error for every set: the surrogate may carry rho exactly",
                 False: "W is not proportional to rho within its error for at least one set: rho stays a GP input",
                 None: "not judged until every set has three densities"}[dens["exact_for_all_sets"]]
        lines.append(f"\nVerdict (a = 1 inside the {lvl:g} % interval, t with n - 2 dof): {state}.")
    lines += _pairs_markdown(res.get("pairs") or {}, res.get("end_to_end") or {},
                             res.get("paper_procedure_linearity") or [])
    comp = res.get("compute") or {}
    if comp.get("series"):
        lines += ["", "## Compute spent", "", "Done runs only; core hours = wall time x threads of each "
                  "checkpointed piece.", "", "| series | runs | wall (h) | core (h) |", "|---|---|---|---|"]
        lines += [f"| {name} | {c['n_runs']} | {c['wall_h']:.2f} | {c['core_h']:.2f} |"
                  for name, c in comp["series"].items()]
        lines.append(f"| all | {sum(c['n_runs'] for c in comp['series'].values())} | "
                     f"{sum(c['wall_h'] for c in comp['series'].values()):.2f} | {comp['total_core_h']:.2f} |")
    if res["models"]:
        lines += ["", f"## Both contact models on the paper's tables ({_bed_text(res['models'])}, model rates)", "",
                  "The first design model, the shallow bed the earlier calibration (`results/proppant_silo`) was "
                  "built on; `models.png` also shows these rates times that calibration's constant f (factors "
                  "above). The shipped calibration's corrected rate of the EDEM modified set is a result line of "
                  "the README.", "",
                  "| model | parameter set | rate (kg/s) | s.e. | seeds |", "|---|---|---|---|---|"]
        for m in res["models"]:
            se = "-" if m["rate_se_kg_s"] is None else f"{m['rate_se_kg_s']:.4f}"
            lines.append(f"| {m['model']} | {m['set_label']} | {m['rate_mean_kg_s']:.4f} | {se} | {m['n_seeds']} |")
    return "\n".join(lines)


FIELD_LABELS = {"particle_particle.static_friction": "μ0", "particle_particle.rolling_friction": "μr"}


def _bed_text(models: list[dict]) -> str:
    """The grain count(s) of the contact-model comparison's runs, as a bed."""
    counts = sorted({n for m in models for n in m["n_particles"]})
    return f"{' / '.join(f'{n:,}'.replace(',', ' ') for n in counts)} grains of 3 mm"


def _se_text(se_kg_s: float) -> str:
    """A standard error in kg/s as the tables print it: 4 decimals, or 1 significant digit when that would
    read 0.0000 (a single emptying run's fit error can be ~1e-5 kg/s)."""
    return f"{se_kg_s:.4f}" if se_kg_s >= 5e-5 else f"{se_kg_s:.1g}"


def _pct_text(fraction: float) -> str:
    """A relative sd as a percentage: 1 decimal, or 1 significant digit when that would read 0.0 %."""
    return f"{100 * fraction:.1f} %" if fraction >= 5e-4 else f"{100 * fraction:.1g} %"


def _fields_text(fields: dict) -> str:
    return ", ".join(f"{FIELD_LABELS.get(k, k)} {v:g}" for k, v in fields.items())


def _scatter_text(e2e: dict) -> str:
    """Where the emptying runs' standard errors come from (end_to_end's seed_scatter)."""
    sc = e2e["seed_scatter"]
    if not sc["dof"]:
        return "One seed per set: the run's own fit error, which understates the run-to-run scatter."
    return (f"The emptying runs' s.e.: their seed-to-seed scatter pooled over the sets, relative sd "
            f"{100 * sc['relative_sd']:.2f} % ({sc['dof']} dof), over √seeds, never below the runs' own fit errors.")


def _pairs_markdown(pairs: dict, e2e: dict, lin: list[dict]) -> list[str]:
    lines: list[str] = []
    if any(pairs.get("fine", {}).values()):
        lines += ["", f"## Paired runs: design model ({pairs['design_series']}) and candidate fine models, 3 mm", "",
                  "| point | parameters | design (kg/s) | fine series | fine (kg/s) | fine / design |",
                  "|---|---|---|---|---|---|"]
        for fine, rows in pairs["fine"].items():
            for p in rows:
                lines.append(f"| {p['point']} | {_fields_text(p['fields'])} | {p['design_rate_kg_s']:.4f} ± "
                             f"{_se_text(p['design_se_kg_s'])} | {fine} | {p['fine_rate_kg_s']:.4f} ± "
                             f"{_se_text(p['fine_se_kg_s'])} | "
                             f"{p['ratio']:.3f} ± {p['ratio_se']:.3f} |")
    if pairs.get("emptying_over_column"):
        lines += ["", "The paper's procedure over the 60 000-grain column at the same point (one seed each):", "",
                  "| point | parameters | emptying / column |", "|---|---|---|"]
        lines += [f"| {p['point']} | {_fields_text(p['fields'])} | {p['ratio']:.3f} ± {p['ratio_se']:.3f} |"
                  for p in pairs["emptying_over_column"]]

    def same(c: dict, what: str) -> str:
        return (f"{what} over {', '.join(c['points'])}: spread {c['spread']:.3f}, chi-square {c['chi2']:.1f} on "
                f"{c['dof']} dof, p = {c['p_value']:.2g} (the same at every point unless p < {c['p_threshold']:g}): ")

    if pairs.get("constant_factor_would_do"):
        c = pairs["constant_factor_would_do"]
        lines += ["", same(c, f"Fine / design ({PAIRS_FINE_MODEL})")
                  + ("**one constant factor would do** for the correction." if c["verdict"] else
                     "**one constant factor would not do**: the correction must depend on the parameters.")]
    held = pairs.get("held_out") or {}
    if held.get("rows"):
        verdict = ("**holds**" if held["holds"] else "**FAILS**")
        lines += ["", f"Held out ({held['method']}: each {PAIRS_FINE_MODEL} pair against the ratio model refitted on "
                      "the others, every hyperparameter again, same kernel, bounds and noise floor; a refit needs "
                      f"{held['min_refit_pairs']} pairs, one below the {held['model_min_pairs']} of the model the "
                      "likelihood uses, the fewest that fix a trend along both pair fields): "
                      f"{held['n_inside']} of {held['n']} inside the 95 % band; the check {verdict} "
                      f"(|z| ≤ {held['z_max']:g} at every pair).", "",
                  "| point | parameters | fine / design | predicted from the others | 95 % band | z | inside |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {r['point']} | {_fields_text(r['fields'])} | {r['ratio']:.3f} | {r['predicted']:.3f} | "
                  f"{r['lo95']:.3f} – {r['hi95']:.3f} | {r['z']:+.2f} | {'yes' if r['inside'] else 'no'} |"
                  for r in held["rows"]]
    if pairs.get("column_stands_in"):
        c = pairs["column_stands_in"]
        lines += ["", same(c, "Emptying / column")
                  + ("**the column can stand in** for the emptying, times a constant." if c["verdict"] else
                     "**the column cannot stand in** for the emptying: every pair needs the paper's procedure.")]
    if lin:
        lines += ["", "Linearity of the paper's procedure (emptying from 1.7 kg): the rate over 20–50 % and "
                      "50–80 % discharged (the paper saw a straight mass-time line).", "",
                  "| run | rate 20–80 % (kg/s) | 20–50 % | 50–80 % | late vs early | largest deviation (g) |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {e['run']} | {e['rate_kg_s']:.4f} | {e['rate_20_50_kg_s']:.4f} | {e['rate_50_80_kg_s']:.4f} | "
                  f"{100 * e['late_vs_early_relative']:+.1f} % | {1e3 * e['max_deviation_from_line_kg']:.1f} |" for e in lin]
    if e2e.get("groups"):
        z = e2e["z_threshold"]
        lines += ["", "## The paper's procedure end to end against design model × ratio model", "",
                  f"Each parameter set's emptying runs against the design model's rate there times the fine/design "
                  f"ratio model of the {e2e['fine_series']} pairs at the other points (at a pair point: refitted "
                  "without its pair, as in the held-out table). Only runs that trained nothing are in a set's mean: "
                  "a pair's own fine run is left out of it (its scatter still counts below); consistent when "
                  f"|z| ≤ {z:g} (z: the difference over the combined standard error). " + _scatter_text(e2e), "",
                  "| parameters | p-w friction | seeds | emptying (kg/s) | design (kg/s) | emptying / design | ratio model | "
                  "predicted (kg/s) | z | verdict |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for g in e2e["groups"]:
            left = len(g.get("training_runs_left_out", []))
            head = (f"| {_fields_text(g['fields'])} | {g['particle_wall_friction']:g} | {g['n_seeds']}"
                    + (f" (+{left} pair run left out)" if left else "") + " | "
                    f"{g['rate_kg_s']:.4f} ± {_se_text(g['rate_se_kg_s'])} |")
            if g["checked"]:
                lines.append(head + f" {g['design_rate_kg_s']:.4f} | {g['ratio_measured']:.3f} | "
                             f"{g['ratio_model']:.3f} ± {_pct_text(g['ratio_model_relative_sd'])} "
                             f"({g['n_training_pairs']} {'other pairs, held out' if g['ratio_held_out'] else 'pairs'}) | "
                             f"{g['predicted_kg_s']:.4f} ± {g['predicted_se_kg_s']:.4f} | {g['z']:+.2f} | "
                             f"{'consistent' if g['consistent'] else 'NOT consistent'} |")
            else:
                lines.append(head + " - | - | - | - | - | not checked (no design runs there, or too few pairs) |")
        for w in e2e["wall_friction"]:
            lines.append(f"\nProppant-steel friction {w['low_friction']:g} → {w['high_friction']:g} at "
                         f"{_fields_text(w['fields'])}: emptying rate {100 * w['relative_change']:+.1f} % ± "
                         f"{100 * w['relative_change_se']:.1f} %: "
                         + ("the reading of Table I matters (beyond " if w["matters"] else
                            "the reading of Table I does not matter at this scatter (within ") + f"{z:g} s.e.).")
        state = {True: "every checked set is consistent", False: "at least one checked set is NOT consistent",
                 None: "no set checked yet"}[e2e["all_consistent"]]
        lines.append(f"\nVerdict: {state}.")
    for w in e2e.get("wall_friction_design") or []:
        lines.append(f"\nDesign model, proppant-steel friction {w['low_friction']:g} → {w['high_friction']:g} at "
                     f"{_fields_text(w['fields'])} ({len(w['low_runs'])} and {len(w['high_runs'])} seeds): rate "
                     f"{100 * w['relative_change']:+.1f} % ± {100 * w['relative_change_se']:.1f} %: "
                     + ("the reading of Table I matters there (beyond " if w["matters"] else
                        "the reading of Table I does not matter there at this scatter (within ")
                     + f"{e2e['z_threshold']:g} s.e.).")
    return lines


def figures(res: dict, fits: dict, runs: list) -> list[Path]:
    from bayescal.reporting.plots import _mpl, _save  # the package's figure style and PNG + PDF writer

    plt = _mpl()
    files = []

    def finish(fig, ax, xlabel: str, ylabel: str, title: str, stem: str) -> list[Path]:
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(frameon=False, fontsize=7)
        fig.tight_layout()
        return _save(fig, HERE, stem)

    if fits:
        fig, ax = plt.subplots(figsize=(5.2, 3.6))
        dd = np.linspace(0.0008, 0.0032, 100)
        colors = {"edem_modified": "#1f4e9c", "high_friction": "#c0392b"}
        for name, f in fits.items():
            c = colors.get(name, "k")
            lo, hi = f["curve_band"](dd)
            ax.fill_between(dd * 1e3, lo, hi, color=c, alpha=0.15, lw=0)
            ax.plot(dd * 1e3, f["curve"](dd), color=c, lw=1, label=f"{name}: Beverloo fit, k = {f['k']:.2f}")
            ax.errorbar([PAPER_D_M * 1e3], [f["rate_1mm_kg_s"]],
                        yerr=[[f["rate_1mm_kg_s"] - f["rate_1mm_band95_kg_s"][0]],
                              [f["rate_1mm_band95_kg_s"][1] - f["rate_1mm_kg_s"]]], fmt="s", mfc="white", color=c,
                        capsize=3, label=f"{name}: extrapolated to 1 mm (95 %)")
        for series, c in (("scaling_edem_modified", "#1f4e9c"), ("scaling_edem_modified_fine", "#1f4e9c"),
                          ("scaling_high_friction", "#c0392b")):
            for r in res["series"].get(series, []):
                ax.plot([r["diameter_m"] * 1e3] * len(r["rates_kg_s"]), r["rates_kg_s"], "o", color=c, ms=3.5)
        if "direct_1mm" in res:
            d = res["direct_1mm"]
            ax.errorbar([1.0], [d["rate_kg_s"]], yerr=[2 * d["stderr_kg_s"]], fmt="*", color="k", ms=9,
                        label="direct 1 mm run")
        files += finish(fig, ax, "grain diameter d (mm)", "steady discharge rate W (kg/s)",
                        "design silo (E/10, steady column): rate against grain size", "rate_vs_size")
    if res.get("emptying_linearity"):
        fig, ax = plt.subplots(figsize=(4.6, 3.2))
        for e in res["emptying_linearity"]:
            t, m = _mass_time(next(r for r in runs if r.name == e["run"]))
            ax.plot(t, m, lw=1, label=f"{e['run']}: {e['rate_kg_s']:.3f} kg/s")
        files += finish(fig, ax, "time since opening (s)", "mass in the silo (kg)",
                        "emptying silo, 3 mm design grains", "emptying_mass_time")
    head = res.get("head", {})
    if any(e["rows"] for e in head.get("sets", {}).values()):
        fig, ax = plt.subplots(figsize=(4.8, 3.4))
        for (name, e), c in zip(head["sets"].items(), ("#1f4e9c", "#c0392b")):
            pts = [r for r in e["rows"] if r["bed_top_m"] is not None]
            for r in pts:
                ax.plot([r["bed_top_m"] * 1e3] * len(r["rates_kg_s"]), r["rates_kg_s"], "o", color=c, ms=3.5, mfc="white")
            ax.plot([r["bed_top_m"] * 1e3 for r in pts], [r["rate_mean_kg_s"] for r in pts], "-", color=c, lw=1,
                    label=f"{name} (mean of seeds)")
            if "plateau_kg_s" in e:
                p = e["plateau_kg_s"]
                ax.axhspan(p * (1 - head["tolerance"]), p * (1 + head["tolerance"]), color=c, alpha=0.1, lw=0)
        files += finish(fig, ax, "settled bed top above the outlet (mm)", "steady discharge rate W (kg/s)",
                        f"head study, 3 mm (bands: deepest ± {100 * head['tolerance']:g} %)", "rate_vs_head")
    dens = res.get("density", {})
    if any(e.get("exponent") is not None for e in dens.get("sets", {}).values()):
        fig, ax = plt.subplots(figsize=(4.8, 3.4))
        for (name, e), c in zip(dens["sets"].items(), ("#1f4e9c", "#c0392b")):
            if e.get("exponent") is None:
                continue
            rho = np.array([p["density_kg_m3"] for p in e["runs"]])
            w = np.array([p["rate_kg_s"] for p in e["runs"]])
            ax.plot(rho, w / rho * 1e3, "o", color=c, ms=3.5, mfc="white")
            rr = np.linspace(rho.min(), rho.max(), 50)
            ax.plot(rr, np.exp(e["log_prefactor"]) * rr ** (e["exponent"] - 1.0) * 1e3, "-", color=c, lw=1,
                    label=f"{name}: a = {e['exponent']:.3f} ± {e['exponent_se']:.3f}")
        files += finish(fig, ax, "grain density ρ (kg/m³)", "W / ρ (g/s per kg/m³)",
                        f"density scaling, {dens['n_particles']} grains of 3 mm (flat = W ∝ ρ)", "rate_vs_density")
    if res["models"]:
        fig, ax = plt.subplots(figsize=(5.6, 3.4))
        y, s = MEASURED
        ax.axhspan(y - 2 * s, y + 2 * s, color="#1f4e9c", alpha=0.12, lw=0, label="measured ± 2σ")
        ax.axhline(y, color="#1f4e9c", lw=0.8)
        f = res.get("correction", {}).get("factor")
        labels = []
        for i, m in enumerate(res["models"]):
            c = "#c0392b" if m["model"].startswith("YADE") else "#333333"
            se = m["rate_se_kg_s"] or 0.0
            ax.errorbar(i, m["rate_mean_kg_s"], yerr=2 * se, fmt="o", color=c, mfc="white", capsize=2)
            if f:
                ax.errorbar(i + 0.15, f * m["rate_mean_kg_s"], yerr=2 * f * se, fmt="o", color=c, capsize=2)
            labels.append(f"{'YADE' if m['model'].startswith('YADE') else 'HM'}: {m['set_label'].split(' (')[0]}")
        ax.set_xticks(range(len(labels)))
        ax.set_xticklabels(labels, rotation=30, ha="right")
        ax.set_ylabel("rate (kg/s)")
        bed = _bed_text(res["models"])
        ax.set_title(f"paper's parameter sets, {bed} (open: model; filled: x the earlier constant f)"
                     if f else f"paper's parameter sets, both contact models, {bed}")
        ax.legend(frameon=False, fontsize=7)
        fig.tight_layout()
        files += _save(fig, HERE, "models")
    return files
