"""The paper's own set in our DEM (issue 27 item 7): how far the paper's procedure at its hand-tuned EDEM
modified set lands from the measurement it was tuned to, the causes tried on the design model, and what the
gap means for the calibrated density.

The paper tuned its EDEM modified set (mu0 0.3, mu_r 0.01, rho 2000, e 0.5) by hand until EDEM's rate matched
the measured 0.47 +- 0.02 kg/s. Our DEM runs the paper's procedure there (`end_to_end_edem_modified`, 3 mm,
E/10) and the constant factor for grain size and stiffness (`correction_beside_pairs`) carries it to 1 mm and
the true stiffness. Their product against 0.47 kg/s is a code-to-code difference (EDEM against ours), not a
calibration error, with two parts in its uncertainty: ours (the runs' standard error and the factor's sd), and
how close EDEM's own rate was to 0.47 kg/s, which the paper does not state. That second part is taken as the
measurement's sd (a hand tuning stops once the rate is inside the measured band): an assumption, stated.

Causes tried (series with `paper_set_cause` in study.toml): a design-model series at the EDEM set that
changes one convention, against its `compare_to` baseline at the same DEM version; its relative change
matters when beyond END_TO_END_Z standard errors, and is set beside the gap: the share of the gap it would
close, had the paper's procedure moved by the same fraction (the design model is a stand-in).

EDEM's step: the paper's 1.214e-5 s set beside the Rayleigh time and the Hertz contact time (1 m/s, two
equal spheres) of its 1 mm grains at the paper's G 3.58e8 Pa (E 8.95e8, nu 0.25) and rho 2000 (dem.materials).

Density: the rate is proportional to rho at fixed friction (the density-scaling table), so the density at
which our DEM gives the paper's rate at the paper's frictions is rho_paper * 0.47 / W_ours.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

from dem.materials import effective_youngs_modulus, hertz_contact_time_s, rayleigh_time_s

from studies.fidelity.pairs import END_TO_END_Z, _quotient, fit_se
from studies.fidelity.records import done_runs

REPO = Path(__file__).resolve().parents[2]
EXPERIMENT = REPO / "experiments" / "proppant_column.toml"  # the measurement the paper's set was tuned to
PAPER_SERIES = "end_to_end_edem_modified"
RATE_FIELD = "particles.density_kg_m3"
# the paper's EDEM run: its stated time step and its 1 mm grains' material (Table I, proppant)
EDEM_STEP_S = 1.214e-5
EDEM_GRAIN = {"radius_m": 0.5e-3, "youngs_modulus_pa": 8.95e8, "poisson_ratio": 0.25}
IMPACT_SPEED_M_S = 1.0


def edem_step(density_kg_m3: float) -> dict:
    """The paper's EDEM step over its grains' Rayleigh time and Hertz contact time (two equal spheres)."""
    g = EDEM_GRAIN
    t_r = rayleigh_time_s(g["radius_m"], density_kg_m3, g["youngs_modulus_pa"], g["poisson_ratio"])
    mass_kg = density_kg_m3 * 4.0 / 3.0 * math.pi * g["radius_m"] ** 3
    e_eff = effective_youngs_modulus(g["youngs_modulus_pa"], g["poisson_ratio"], g["youngs_modulus_pa"], g["poisson_ratio"])
    t_c = hertz_contact_time_s(0.5 * mass_kg, 0.5 * g["radius_m"], e_eff, IMPACT_SPEED_M_S)
    return {"step_s": EDEM_STEP_S, "rayleigh_time_s": t_r, "step_over_rayleigh": EDEM_STEP_S / t_r,
            "contact_time_s": t_c, "steps_per_contact": t_c / EDEM_STEP_S, "impact_speed_m_s": IMPACT_SPEED_M_S}


def measured_rate() -> tuple[float, float]:
    """(value, sd) kg/s of the shipped experiment's measurement (the paper's 0.47 +- 0.02)."""
    m = tomllib.loads(EXPERIMENT.read_text())["measurement"]
    return float(m["rate_kg_s"]), float(m["sigma_kg_s"])


def paper_set(doc: dict, runs: list, results: dict) -> dict | None:
    """The section's numbers (module doc), or None until the paper's procedure at the set is done."""
    names = {r.name for r, _ in done_runs(runs, PAPER_SERIES)}
    group = next((g for g in (results.get("end_to_end") or {}).get("groups", []) if names and set(g["runs"]) == names),
                 None)
    factor = results.get("correction_beside_pairs")
    if group is None or factor is None:
        return None
    # the end-to-end table's mean and standard error of these runs (its pooled seed scatter), not a second one
    w3, w3_se, n = group["rate_kg_s"], group["rate_se_kg_s"], group["n_seeds"]
    f, f_rel = float(factor["factor"]), float(factor["sigma"])
    ours = w3 * f
    ours_se = ours * math.hypot(w3_se / w3, f_rel)
    value, sigma = measured_rate()
    diff = ours / value - 1.0
    diff_se_ours = ours_se / value
    diff_se = (ours / value) * math.hypot(ours_se / ours, sigma / value)
    rho_paper = float(doc["sets"][doc["series"][PAPER_SERIES]["set"]][RATE_FIELD])
    rho_q, rho_q_se = _quotient(value, sigma, ours, ours_se)
    out = {"series": PAPER_SERIES, "runs": sorted(names), "n_seeds": n,
           "rate_3mm_kg_s": w3, "rate_3mm_se_kg_s": w3_se, "factor": f, "factor_relative_sd": f_rel,
           "rate_ours_kg_s": ours, "rate_ours_se_kg_s": ours_se, "measured_kg_s": value, "measured_sd_kg_s": sigma,
           "relative_difference": diff, "relative_difference_se_ours": diff_se_ours,
           "relative_difference_se": diff_se, "z": diff / diff_se, "z_threshold": END_TO_END_Z,
           "beyond_threshold": bool(abs(diff) > END_TO_END_Z * diff_se),
           "density_paper_kg_m3": rho_paper, "density_ours_kg_m3": rho_paper * rho_q,
           "density_ours_se_kg_m3": rho_paper * rho_q_se, "edem_step": edem_step(rho_paper), "causes": []}
    for name, spec in doc["series"].items():
        if "paper_set_cause" not in spec:
            continue
        cause, base = done_runs(runs, name), done_runs(runs, spec["compare_to"])
        row = {"series": name, "cause": spec["paper_set_cause"], "baseline": spec["compare_to"],
               "runs": [r.name for r, _ in cause], "baseline_runs": [r.name for r, _ in base]}
        if cause and base:
            (cm, cse, _), (bm, bse, _) = fit_se(cause), fit_se(base)
            q, q_se = _quotient(cm, cse, bm, bse)
            row.update(rate_kg_s=cm, rate_se_kg_s=cse, baseline_kg_s=bm, baseline_se_kg_s=bse,
                       relative_change=q - 1.0, relative_change_se=q_se,
                       matters=bool(abs(q - 1.0) > END_TO_END_Z * q_se),
                       share_of_gap=(q - 1.0) / -diff if diff != 0 else None)
        out["causes"].append(row)
    return out


def paper_set_markdown(res: dict | None) -> list[str]:
    """results.md's section of `paper_set`."""
    if res is None:
        return []
    pct = lambda x: f"{100 * x:+.1f} %"  # noqa: E731
    lines = ["", "## The paper's own set (EDEM modified) in our DEM", "",
             f"The paper's procedure at its EDEM modified set ({res['n_seeds']} seed(s), `{res['series']}`): "
             f"{res['rate_3mm_kg_s']:.4f} ± {res['rate_3mm_se_kg_s']:.4f} kg/s at 3 mm and E/10, times the size and "
             f"stiffness factor {res['factor']:.4f} (± {100 * res['factor_relative_sd']:.1f} %): "
             f"{res['rate_ours_kg_s']:.4f} ± {res['rate_ours_se_kg_s']:.4f} kg/s, against the "
             f"{res['measured_kg_s']:.2f} ± {res['measured_sd_kg_s']:.2f} kg/s the set was tuned to in EDEM: "
             f"{pct(res['relative_difference'])} (± {100 * res['relative_difference_se_ours']:.1f} % from our side; "
             f"± {100 * res['relative_difference_se']:.1f} % with EDEM's own rate taken as anywhere in the measured "
             f"band, which the paper does not state; z {res['z']:+.2f}, "
             + ("beyond" if res["beyond_threshold"] else "within") + f" ±{res['z_threshold']:g}).",
             "", f"EDEM's step, {res['edem_step']['step_s']:.4g} s, is {res['edem_step']['step_over_rayleigh']:.1f} "
             f"Rayleigh times ({res['edem_step']['rayleigh_time_s'] * 1e6:.2f} µs) of the paper's 1 mm grains at "
             f"ρ {res['density_paper_kg_m3']:.0f} and {res['edem_step']['steps_per_contact']:.1f} steps per Hertz contact "
             f"({res['edem_step']['contact_time_s'] * 1e6:.1f} µs at {res['edem_step']['impact_speed_m_s']:g} m/s): "
             "far outside the 0.1–0.4 T_R usually taken, and outside every step our rule accepts, so it cannot be "
             "rerun here; the time-step row below shows the direction a coarser step moves our rate.",
             "", "Causes tried on the design model (12000-grain column at the same set), each against its baseline "
             "at today's DEM version:", "",
             "| cause | series | rate (kg/s) | baseline (kg/s) | change | matters (beyond ±2 s.e.) | share of the gap |",
             "|---|---|---|---|---|---|---|"]
    for c in res["causes"]:
        if "relative_change" not in c:
            lines.append(f"| {c['cause']} | {c['series']} | not run | | | | |")
            continue
        share = "-" if c["share_of_gap"] is None else f"{100 * c['share_of_gap']:.0f} %"
        lines.append(f"| {c['cause']} | {c['series']} | {c['rate_kg_s']:.4f} ± {c['rate_se_kg_s']:.4f} | "
                     f"{c['baseline_kg_s']:.4f} ± {c['baseline_se_kg_s']:.4f} | {pct(c['relative_change'])} ± "
                     f"{100 * c['relative_change_se']:.1f} % | {'yes' if c['matters'] else 'no'} | {share} |")
    lines += ["", f"What it means for the density: the rate goes as ρ at fixed friction, so our DEM gives the paper's "
              f"{res['measured_kg_s']:.2f} kg/s at the paper's frictions with ρ = {res['density_ours_kg_m3']:.0f} ± "
              f"{res['density_ours_se_kg_m3']:.0f} kg/m³ where EDEM needed {res['density_paper_kg_m3']:.0f}: a density "
              "calibrated in one code carries the codes' difference into the other."]
    return lines
