"""The fidelity study's scaling tables (`studies.fidelity.analyse`, items 1, 6, 7 and the emptying's
linearity): Beverloo's size law fitted across the steady-column series and extrapolated to the paper's 1 mm
grains, the rate against the bed height (the head study), the rate against the grain density, and how linear an
emptying run's mass-time is."""

from __future__ import annotations

import math

import numpy as np

from dem.beverloo import (beverloo_constant_from_slope, beverloo_size_factor, beverloo_size_factor_dlog_dk,
                          bulk_density_kg_m3)
from studies.fidelity.records import done_runs, mass_time, mean_se

# Beverloo's outlet diameter, the design model's grain and the paper's
D0_M = 0.035
DESIGN_D_M = 0.003
PAPER_D_M = 0.001
# A design bed is head-independent when its rate is within this fraction of the plateau, for every set
# (issue 10). The plateau itself is established only when the two deepest columns agree within it too.
HEAD_PLATEAU_TOLERANCE = 0.01
HEAD_SETS = ("edem_modified", "high_friction")
# The steady-column size series of each parameter set (Beverloo's k, hence the 3 mm -> 1 mm factor, depends on
# friction) and the full-stiffness series beside them; the first set's factors are the correction's, the others'
# spread joins its sigma (analyse._combined_factor). edem_modified's full-stiffness series is `full_stiffness`.
SIZE_SERIES = {"edem_modified": "scaling_edem_modified", "high_friction": "scaling_high_friction",
               "low_friction": "scaling_low_friction"}
STIFFNESS_SERIES = {"low_friction": "full_stiffness_low_friction"}
# Outlets other than the paper's 35 mm that a planned experiment uses (experiments/proppant_column_outlet20.toml):
# analyse carries the size factor there from each set's Beverloo k
OTHER_OUTLETS_M = (0.020,)
# The density exponent is "exactly 1" when 1 lies inside its two-sided interval at this level (t, n - 2 dof).
DENSITY_EXPONENT_LEVEL = 0.95
DENSITY_COUNT = 12000  # the columns of the density series (and of head_<set>_n12000, their rho = 2000 point)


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


def size_factor_at_outlet(fits: dict, size: dict, outlet_m: float, primary: str = "edem_modified") -> dict:
    """The 3 mm -> 1 mm factor W(1 mm) / W(3 mm) at another outlet, from Beverloo's law with each set's fitted k
    (dem.beverloo.beverloo_size_factor; k is taken as independent of the outlet, as in Beverloo's form). Its sd:
    k's (first order, d ln f / dk from dem.beverloo) and the form's, the 35 mm factor's relative ``sd_form`` (the
    direct 1 mm run against the fit) scaled by how far the extrapolation reaches, ln f(D) / ln f(35 mm). The
    other sets' values go in ``by_set`` (their spread joins the correction's sigma)."""
    f = fits[primary]
    value = float(beverloo_size_factor(outlet_m, PAPER_D_M, DESIGN_D_M, f["k"]))
    sd_k = value * abs(beverloo_size_factor_dlog_dk(outlet_m, PAPER_D_M, DESIGN_D_M, f["k"])) * f["k_sd"]
    sd_form = value * size.get("sd_form", 0.0) / size["value"] * math.log(value) / math.log(size["value"])
    return {"value": value, "sd": math.hypot(sd_k, sd_form), "sd_k": sd_k, "sd_form": sd_form,
            "outlet_diameter_m": outlet_m,
            "by_set": {name: float(beverloo_size_factor(outlet_m, PAPER_D_M, DESIGN_D_M, g["k"]))
                       for name, g in fits.items()},
            "from": (f"Beverloo's law at a {outlet_m * 1e3:g} mm outlet with the size series' k ({primary}: "
                     f"{f['k']:.3f} ± {f['k_sd']:.3f}), W(1 mm) / W(3 mm); sd from k and the 35 mm form error scaled "
                     "by the extrapolation")}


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
        design = [s for r, s in done_runs(runs, f"scaling_{set_name}") if r.diameter_m == DESIGN_D_M]
        head = [s for series in doc["series"] if series.startswith(f"head_{set_name}_n") for _, s in done_runs(runs, series)]
        for s in design + head:
            groups.setdefault(int(s["n_particles"]), []).append(s)
        rows = []
        for n, items in sorted(groups.items()):
            m, se, k = mean_se([s["rate_kg_s"] for s in items])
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
            for r, s in done_runs(runs, name):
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


def emptying_linearity(runs, series=("emptying",)) -> list[dict]:
    """How linear the emptying silo's mass-time is (the paper found it linear): the rate fitted over the
    first and the second half of the 20-80 % window, and the largest deviation from the one-line fit."""
    from dem.analysis import late_over_early

    out = []
    for r, s in (item for name in series for item in done_runs(runs, name)):
        t, m = mass_time(r)
        first, second, _ = late_over_early(t, m, (0.2, 0.8))
        fit = s["rate_fit"]
        inside = (t >= fit["t_start_s"]) & (t <= fit["t_end_s"])
        line = np.polyfit(t[inside], m[inside], 1)
        dev = float(np.max(np.abs(m[inside] - np.polyval(line, t[inside]))))
        out.append({"run": r.name, "rate_kg_s": s["rate_kg_s"], "rate_20_50_kg_s": first, "rate_50_80_kg_s": second,
                    "late_vs_early_relative": second / first - 1.0,
                    "max_deviation_from_line_kg": dev, "initial_mass_kg": float(m[0])})
    return out
