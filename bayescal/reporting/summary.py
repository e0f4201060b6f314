"""The calibration's result in one paragraph, written from committed result files (never typed by hand).

    python -m bayescal.reporting.summary README.md

rewrites the text between ``<!-- result:start -->`` and ``<!-- result:end -->`` of the given Markdown file
from ``analysis.json`` (``bayescal analyse``), ``validation.json`` (``bayescal validate``) and the
measured-density fit's ``fit.json`` (``bayescal fit --json``, its prior-data check) and the fidelity
study's ``results.json`` (``python -m studies.fidelity analyse``: the paper's procedure end to end) and the
shipped layout's simulation-based calibration (``studies/sbc/sbc_column.json``) with its power table
(``studies/sbc/power.json``) and the next experiment's
ranking (``bayescal plan ... --json results/proppant_column/plan/plan.json``, docs/planning.md); a test checks
that the README holds exactly what this module writes, so the numbers there cannot drift from the files.
Every verdict word comes from :mod:`bayescal.diagnostics.verdict` and :mod:`bayescal.diagnostics.validate`
through those files, with the threshold it was judged against.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dem import atomic

from bayescal.diagnostics.verdict import DETERMINED_SD_RATIO, INERT_EFFECT_SIGMA, MOSTLY_SHARE

ANALYSIS = Path("results/proppant_column/analysis/analysis.json")
EXPERIMENT = Path("experiments/proppant_column.toml")  # the file the shipped posterior was fitted on
VALIDATION = Path("results/proppant_column/validation/validation.json")
MEASURED_DENSITY = Path("results/proppant_column/measured_density/fit.json")
MEASURED_DENSITY_EXPERIMENT = Path("experiments/proppant_column_measured_density.toml")
FIDELITY = Path("studies/fidelity/results.json")
SBC = Path("studies/sbc/sbc_column.json")
SBC_POWER = Path("studies/sbc/power.json")
PLAN = Path("results/proppant_column/plan/plan.json")
JOINT_GAIN = Path("results/proppant_column_heap/gain.json")
JOINT_ANALYSIS = Path("results/proppant_column_heap/analysis/proppant_column/analysis.json")
JOINT_VALIDATION = Path("results/proppant_column_heap/validation/joint_validation.json")
HEAP_EXPERIMENT = Path("experiments/proppant_heap.toml")
FIELD_SYMBOL = {"particle_particle.static_friction": "μ0", "particle_particle.rolling_friction": "μr",
                "particles.density_kg_m3": "ρ", "particle_particle.restitution": "Cr"}
START, END = "<!-- result:start -->", "<!-- result:end -->"
SYMBOL = {"mu0": "μ0", "mur": "μr", "rho": "ρ", "cr": "Cr"}
NAME = {"mu0": "static friction", "mur": "rolling friction", "rho": "density", "cr": "restitution"}


def _num(v: float, unit: str = "") -> str:
    text = f"{v:.0f}" if abs(v) >= 100 else f"{v:.3g}"
    return f"{text} {unit}".rstrip()


def paragraph(analysis: dict, validation: dict, analysis_path: Path = ANALYSIS,
              validation_path: Path = VALIDATION) -> str:
    m = analysis["measurement"]
    units = dict(zip(analysis["parameters"], analysis["units"]))
    verdict = analysis["verdict"]["parameters"]
    if "correction" in m:  # paired runs: a parameter-dependent factor (bayescal.emulator.correction)
        by = _ratio_correction_text(m["correction"])
    else:
        by = f"corrected by f = {m['correction_factor']:g} ± {100 * m['correction_sigma']:.1f} %"
    out = [f"Against the measured {m['rate_kg_s']:g} ± {m['sigma_kg_s']:g} kg/s, with the design model's rate "
           f"{by} (`{analysis_path}`, `{validation_path}`):"]
    for name, v in verdict.items():
        sym, unit = SYMBOL.get(name, name), units[name] if units[name] not in ("-", "") else ""
        lo, hi = v["posterior_90"]
        head = (f"{NAME.get(name, name)} {sym} is **{v['class']}**: 90 % interval {_num(lo)}–{_num(hi, unit)}, "
                f"posterior sd {v['marginal_sd_ratio']:.2f} of the prior's (determined below {DETERMINED_SD_RATIO:g})")
        if v.get("only_given"):
            head = _only_given_head(name, v, verdict, unit)
        effect = (f"; over its box, with the others at posterior draws, it moves the corrected rate by "
                  f"{v['effect_sigma']:.2g} σ_meas (inert below {INERT_EFFECT_SIGMA:g})")
        ridge = (f", traded off against {SYMBOL.get(v['most_correlated_with'], v['most_correlated_with'])} along a "
                 f"ridge (correlation {v['correlation']:+.2f})" if v["class"] == "confounded" else "")
        out.append(f"- {head}{effect}{ridge}.")
    fixed = analysis.get("at_fixed_partner", {}).get("rho")
    if fixed and not verdict.get("rho", {}).get("only_given"):  # else said in ρ's own line
        share = fixed["share_of_variance_from_given"]
        out.append(f"- At fixed {SYMBOL.get(fixed['given'], fixed['given'])}, ρ's sd is "
                   f"{_num(fixed['conditional_sd'], units['rho'])} against {_num(fixed['marginal_sd'], units['rho'])} "
                   f"marginally: {100 * share:.0f} % of its posterior variance is the "
                   f"{SYMBOL.get(fixed['given'], fixed['given'])} prior box projected through the ridge"
                   f" ({'mostly' if share >= MOSTLY_SHARE else 'less than half'}; another box for it gives another ρ).")
    s, mc = validation["surrogate_check"], validation["measurement_check"]
    out.append(f"- New DEM runs at {s['n_points']} points ({', '.join(f'{n} {k}' for k, n in s['points_by_kind'].items())}): "
               f"the DEM **{s['verdict']}** the surrogate ({s['n_within']} of {s['n_points']} within |z| ≤ "
               f"{s['z_limit']:g}, mean z {s['mean_z']:+.2f} ± {s['mean_z_se']:.2f}, DEM above the surrogate at "
               f"{s['n_dem_above']}; sign-test p {s['sign_p_value']:.2f}), and {mc['n_inside']} of {mc['n_points']} "
               f"posterior members reproduce the measurement within {mc['band_sigmas']:g} σ.")
    ref = next((r for r in validation["rows"] if r["label"].startswith("EDEM modified")), None)
    if ref and ref["dem_rate_kg_s"] is not None:  # validation rows hold corrected rates (f x model rate)
        out.append(f"- The paper's EDEM modified set (tuned by hand to the measurement) gives "
                   f"{ref['dem_rate_kg_s']:.3f} kg/s through this model and correction: "
                   f"{'inside' if ref['inside_band'] else 'outside'} the measured band.")
    return "\n".join(out)


def _only_given_head(name: str, v: dict, verdict: dict, unit: str) -> str:
    """A parameter determined only given another (bayescal.diagnostics.verdict.determined_only_given): its sd at
    fixed partner, the share of its variance from the partner's box, where it lies at two values of the partner,
    then its marginal numbers."""
    sym, sp = SYMBOL.get(name, name), v["at_fixed_partner"]
    pn = v["only_given"]
    psym = SYMBOL.get(pn, pn)
    lo, hi = v["posterior_90"]
    at = ", ".join(f"{_num(a['median'], unit)} (90 % {_num(a['posterior_90'][0])}–{_num(a['posterior_90'][1])}) "
                   f"at {psym} {a['given_value']:g}" for a in sp["at_given_values"])
    return (f"{NAME.get(name, name)} {sym} is **determined only given {psym}**: at fixed {psym} its sd is "
            f"{_num(sp['conditional_sd'], unit)}, {sp['conditional_sd_ratio']:.2f} of the prior's (determined below "
            f"{DETERMINED_SD_RATIO:g}), and {100 * sp['share_of_variance_from_given']:.0f} % of its posterior variance "
            f"(mostly from {100 * MOSTLY_SHARE:.0f} % on) is the {psym} prior box projected through the ridge ({psym} "
            f"itself not determined, sd {verdict[pn]['marginal_sd_ratio']:.2f} of its prior's): {at}; marginally "
            f"90 % interval {_num(lo)}–{_num(hi, unit)}, posterior sd {v['marginal_sd_ratio']:.2f} of the prior's, "
            f"a ratio that another box for {psym} or {sym} would change")


def _experiment_now_line(analysis: dict, root: Path) -> str:
    """Whether the shipped posterior's correction (its analysis.json record) is the experiment file's as it stands:
    the constant factor, its sigma, the paired runs (by their file's sha256) and the parameters the ratio model is
    over. A file that has moved on (new pairs, a re-measured factor, another ratio model) is said, with what it
    now holds, until the posterior is recomputed."""
    from bayescal.emulator.correction import FactorBy
    from bayescal.experiment.config import load_experiment

    rec = analysis["measurement"].get("correction") or {}
    c = load_experiment(root / EXPERIMENT).correction
    paired = c.paired
    by = getattr(c, "factor_by", None)
    now = {"factor": c.factor, "sigma": c.sigma, "pairs": None if paired is None else paired.sha256,
           "over": None if paired is None else list(c.over or []),
           "factor_by": None if by is None else FactorBy.of(by).as_dict(),
           "floor": getattr(c, "ratio_length_scale_min", None)}
    then = {"factor": rec.get("factor", analysis["measurement"].get("correction_factor")),
            "sigma": rec.get("sigma", analysis["measurement"].get("correction_sigma")), "pairs": rec.get("pairs_sha256"),
            "over": rec.get("over"), "factor_by": rec.get("factor_by"), "floor": rec.get("length_scale_min")}
    if now == then:
        return f"- The shipped posterior is fitted on `{EXPERIMENT}` as it stands (its correction and paired runs)."

    def factor_text(d: dict) -> str:
        if d["factor_by"]:
            b = d["factor_by"]
            return (f"the factor by {SYMBOL.get(b['parameter'], b['parameter'])} ("
                    + ", ".join(f"{f:g} ± {100 * sd:.1f} % at {a:g}" for a, f, sd in zip(b["at"], b["factor"], b["sigma"]))
                    + ")")
        return f"the constant factor {d['factor']:g} ± {100 * d['sigma']:.1f} %"

    moved = []
    if (now["factor"], now["sigma"], now["factor_by"]) != (then["factor"], then["sigma"], then["factor_by"]):
        moved.append(f"{factor_text(now)} (was {factor_text(then)[4:]})")
    if now["pairs"] != then["pairs"]:
        moved.append(f"{0 if paired is None else len(paired.theta)} paired runs (was {rec.get('n_pairs', 0)})")
    if now["floor"] != then["floor"]:
        moved.append("no length-scale floor" if now["floor"] is None else
                     f"the ratio's length-scale floor {now['floor']:g} (was "
                     + ("none" if then["floor"] is None else f"{then['floor']:g}") + ")")
    if now["over"] != then["over"]:
        moved.append("the ratio model over " + ", ".join(SYMBOL.get(n, n) for n in now["over"] or [])
                     + " (was " + (", ".join(SYMBOL.get(n, n) for n in then["over"] or []) or "none") + ")")
    listed = moved[0] if len(moved) == 1 else ", ".join(moved[:-1]) + " and " + moved[-1]
    return (f"- `{EXPERIMENT}` has moved on since the shipped posterior was fitted: it now holds " + listed
            + "; the posterior, its analysis and validation above are the earlier file's until they are recomputed "
              "(`results/proppant_column/README.md` lists the commands).")


def _ratio_correction_text(c: dict) -> str:
    """The paired runs' correction (bayescal.emulator.correction.correction_record) in one README clause."""
    cv = c["cross_validation"]
    over = ", ".join(SYMBOL.get(n, n) for n in c["over"])
    return (f"corrected by f(θ) = r({over}) × {c['factor']:g} ± {100 * c['sigma']:.1f} %: r the ratio of the "
            f"paper's procedure to the design model, a Gaussian process over {over} fitted to {c['n_pairs']} "
            f"paired runs (`{c['pairs_file']}` beside the experiment; {cv['method']}, "
            f"{round(cv['coverage95'] * cv['n'])} of {cv['n']} held-out pairs inside its 95 % band), "
            f"{c['factor']:g} the grain size and stiffness")


def _fields(fields: dict) -> str:
    return ", ".join(f"{FIELD_SYMBOL.get(k, k)} {v:g}" for k, v in fields.items())


def _constant_factor_line(c: dict, path: Path) -> str:
    """Would one constant factor do for the correction (studies.fidelity.analyse.same_ratio on the pairs)?"""
    return (f"- One constant factor for the correction **{'would' if c['verdict'] else 'would not'} do**: the "
            f"paper's procedure over the design model at the {len(c['points'])} pairs spreads by "
            f"{c['spread']:.3f}, chi-square {c['chi2']:.3g} on {c['dof']} dof, p {c['p_value']:.2g} (one value "
            f"unless p < {c['p_threshold']:g}; `{path}`, `pairs.constant_factor_would_do`).")


def _end_to_end_lines(e2e: dict, path: Path) -> list[str]:
    """The check of the whole chain against the paper's procedure itself (studies.fidelity.analyse.end_to_end)
    and the design model's answer on Table I's two proppant-steel frictions."""
    where = f"`{path}`, `end_to_end`"
    checked = [g for g in e2e.get("groups", []) if g["checked"]]
    z = e2e.get("z_threshold")
    out = []
    if not checked:
        out.append(f"- The check of the whole chain against the paper's procedure itself (1.7 kg of 3 mm grains "
                   f"emptied at a set the correction was not trained on) has no finished runs yet ({where}).")
    for g in checked:
        out.append(f"- The paper's procedure itself (1.7 kg of 3 mm grains emptied) at {_fields(g['fields'])}, "
                   f"proppant-steel friction {g['particle_wall_friction']:g}, {g['n_seeds']} seed(s): "
                   f"{g['rate_kg_s']:.4f} ± {g['rate_se_kg_s']:.4f} kg/s against {g['predicted_kg_s']:.4f} ± "
                   f"{g['predicted_se_kg_s']:.4f} from the design model times the ratio of the other "
                   f"{g['n_training_pairs']} pairs"
                   + (" (a pair point: its own pair held out, leave-one-out)" if g["ratio_held_out"] else "")
                   + f": **{'consistent' if g['consistent'] else 'not consistent'}** "
                   f"(z {g['z']:+.2f}; consistent within ±{z:g}; {where}).")
    for w in e2e.get("wall_friction_design", []):
        out.append(f"- Table I's two proppant-steel frictions, {w['low_friction']:g} (used) and {w['high_friction']:g}, "
                   f"differ in the design model's rate at {_fields(w['fields'])} by "
                   f"{100 * w['relative_change']:+.1f} ± {100 * w['relative_change_se']:.1f} %: the reading "
                   f"**{'matters' if w['matters'] else 'does not matter'}** at this scatter (beyond ±{z:g} s.e. it "
                   f"would; {where}).")
    return out


def _paper_set_line(ps: dict, path: Path) -> str:
    """The paper's own set in our DEM (studies.fidelity.paper_set): the code-to-code gap, the causes tried,
    and the density it implies."""
    causes = "; ".join(
        f"{c['cause']}: {100 * c['relative_change']:+.1f} ± {100 * c['relative_change_se']:.1f} % "
        f"({'matters' if c['matters'] else 'does not matter'})" if "relative_change" in c else f"{c['cause']}: not run"
        for c in ps["causes"])
    step = ps["edem_step"]
    return (f"- The paper's own EDEM modified set, tuned by hand in EDEM to {ps['measured_kg_s']:.2f} kg/s, gives "
            f"{ps['rate_ours_kg_s']:.4f} ± {ps['rate_ours_se_kg_s']:.4f} kg/s in our DEM (its procedure at 3 mm times "
            f"{ps['factor']:.3f}): a code-to-code difference of {100 * ps['relative_difference']:+.1f} % "
            f"(± {100 * ps['relative_difference_se_ours']:.1f} % ours, ± {100 * ps['relative_difference_se']:.1f} % "
            f"with EDEM's own rate anywhere in the measured band, which the paper does not state). Causes tried on the "
            f"design model (beyond ±{ps['z_threshold']:g} s.e. it matters): {causes}. EDEM's step was "
            f"{step['step_over_rayleigh']:.1f} Rayleigh times of its 1 mm grains ({step['steps_per_contact']:.1f} steps "
            f"per contact), which no stable step here reproduces. For the density: our DEM needs "
            f"ρ {ps['density_ours_kg_m3']:.0f} ± {ps['density_ours_se_kg_m3']:.0f} kg/m³ where EDEM needed "
            f"{ps['density_paper_kg_m3']:.0f} for the same rate at the paper's frictions, so a density calibrated here "
            f"is ours, not EDEM's, by that factor (`{path}`, `paper_set`).")


def _measured_density_line(chk: dict, path: Path) -> str:
    """The prior-data check of the fit with the density known (bayescal.inference.conflict.prior_data_check)."""
    th = chk["thresholds"]
    at = ", ".join(f"{SYMBOL.get(n, n)} {_num(v)}" for n, v in zip(chk["names"], chk["closest_theta"]))
    return (f"- With the density measured (the paper's initial EDEM density as a pycnometer-like prior, "
            f"`{MEASURED_DENSITY_EXPERIMENT}`, on the same runs; `{path}`), the prior–data check "
            f"**{'fires' if chk['conflict'] else 'does not fire'}**: the measured rate's prior-predictive tail "
            f"probability is {chk['tail_p']:.2g} (conflict below {th['conflict_p']:g}), and the closest corrected "
            f"rate in the box, {chk['closest_rate_kg_s']:.3f} kg/s at {at}, is {chk['closest_z']:.1f} sd from it "
            f"({'reproduced' if chk['reproduces'] else 'not reproduced'}; reproduced within {th['reach_z']:g} sd).")


def _sbc_line(table: dict, path: Path, root: Path = Path(".")) -> str:
    """The simulation-based calibration of the shipped layout (studies.sbc, two-sided binomial and rank checks):
    the parameters' coverage, and each data-informed quantity's checks that failed (or that all passed)."""
    n = table["n_replications"]
    rows = table["parameters"]
    lo, hi = next(iter(rows.values()))["coverage"]["0.9"]["accept"]
    held = ", ".join(f"{SYMBOL.get(k, k)} {r['coverage']['0.9']['covered']}" for k, r in rows.items())
    failed = []
    for name, q in {**rows, **table.get("quantities", {})}.items():
        label = SYMBOL.get(name, name.replace("_", " "))
        if not q["rank_ok"]:
            failed.append(f"the rank histogram of {label} (χ² p {q['rank_chi2_p']:.2g} < {table['rank_p_min']:.2g})")
        failed += [f"the {100 * float(level):g} % coverage of {label} ({c['covered']} of {n}, accepted "
                   f"{c['accept'][0]}–{c['accept'][1]})" for level, c in q["coverage"].items() if not c["ok"]]
    checks = (f"failing: {'; '.join(failed)}" if failed else "every check passing")
    moved = _moved_clause(table["settings"], root)
    return (f"- The pipeline in this layout (ρ exact, the pairs' ratio model), by simulation-based calibration on a "
            f"cheap simulator whose fine twin makes the pairs and the measurement ({n} replications, `{path}`): "
            f"**{'calibrated' if table['ok'] else 'not calibrated'}**, {checks}; the parameters' 90 % intervals held "
            f"the truth in {held} of {n} (accepted {lo}–{hi}; {table['n_checks']} two-sided checks at family level "
            f"{table['family_alpha']:g}, coverage at 50, 90, 95 % and rank histograms of the parameters and of the "
            f"data-informed quantities, too narrow and too wide both failing){moved}.")


def _power_line(power: dict, path: Path, root: Path = Path(".")) -> str:
    """The SBC's power table (studies.sbc.power): per pair count, how many repeated studies rejected the correct
    pipeline and each deliberately wrong one, against the target share, beside ranking the parameters alone."""
    parts = []
    for k, table in power["tables"].items():
        n, target = table["n_studies"], table["reject_target"]
        rows = []
        for name, pipe in table["pipelines"].items():
            got, alone = pipe["data_informed"]["rejected"], pipe["parameters_only"]["rejected"]
            if name == "correct":
                rows.append(f"the correct pipeline {got} of {n} (about {n * table['family_alpha']:g} expected)")
                continue
            verdict = "" if got >= target * n else ", below the target"
            rows.append(f"{pipe['what']} {got} of {n}{verdict} (parameters alone {alone})")
        parts.append(f"With {k} pairs, rejected: " + "; ".join(rows))
    first = next(iter(power["tables"].values()))
    return (f"- The SBC's power (`{path}`, {first['n_studies']} studies of {first['reps_per_study']} replications a "
            f"pipeline; a wrong pipeline should be rejected in ≥ {100 * first['reject_target']:g} % of studies, the "
            f"correct one at the family level {first['family_alpha']:g}). " + ". ".join(parts)
            + _moved_clause(first["settings"], root) + ".")


def _moved_clause(recorded: dict, root: Path = Path(".")) -> str:
    """'' when a committed SBC study was run with the correction the experiment file holds now (the study's
    settings ``factor`` and ``factor_sigma`` or ``factor_by``, ``ratio_over`` and ``ratio_length_scale_min``,
    which studies.sbc takes from it; a study without ``ratio_over`` was over the two frictions, without a
    floor), else what has moved on since, so a rerun is due (studies.sbc.sbc.REMEASURED_SETTINGS; any other
    change fails its test)."""
    from bayescal.experiment.config import load_experiment

    def factor_text(factor, sigma, by) -> str:
        if by:
            name, at, values, _ = by
            return (f"the factor by {SYMBOL.get(name, name)} (" + ", ".join(f"{v:g}" for v in values) + " at "
                    + ", ".join(f"{a:g}" for a in at) + ")")
        return f"the constant factor {factor:g} ± {100 * sigma:.1f} %"

    def over_text(over) -> str:
        return "the ratio model over " + ", ".join(SYMBOL.get(n, n) for n in over)

    c = load_experiment(root / EXPERIMENT).correction
    by = c.factor_by
    now_by = None if by is None else [by.parameter, list(by.at), list(by.factor), list(by.sigma)]
    then_by = recorded.get("factor_by")
    then_by = None if then_by is None else [then_by[0], *(list(v) for v in then_by[1:])]
    moved = []
    if (recorded["factor"], recorded["factor_sigma"], then_by) != (c.factor, c.sigma, now_by):
        moved.append((factor_text(recorded["factor"], recorded["factor_sigma"], then_by),
                      factor_text(c.factor, c.sigma, now_by)))
    over_then, over_now = list(recorded.get("ratio_over") or ("mu0", "mur")), list(c.over or [])
    if over_then != over_now:
        moved.append((over_text(over_then), over_text(over_now)))
    floor_then, floor_now = recorded.get("ratio_length_scale_min"), c.ratio_length_scale_min
    if floor_then != floor_now:
        moved.append(tuple("no length-scale floor" if v is None else f"the ratio's length-scale floor {v:g}"
                           for v in (floor_then, floor_now)))
    if not moved:
        return ""
    return (" (run with " + ", ".join(then for then, _ in moved) + "; the experiment file now holds "
            + ", ".join(now for _, now in moved) + ": a rerun is due)")


def _plan_line(plan: dict, path: Path) -> str:
    """The candidates ranked by expected information gain, and what the unranked ones need."""
    def sd(name: str, value: float) -> str:
        return _num(value, "" if plan["units"].get(name, "-") == "-" else plan["units"][name])

    ranked, waiting = [], []
    for c in plan["ranking"]:
        if c["status"] != "ready":
            waiting.append(c["label"])
            continue
        moved = ", ".join(f"{SYMBOL.get(n, n)} {sd(n, c['sd_now'][n])} → {sd(n, c['sd_after'][n])}"
                          for n in plan["parameters"] if c["sd_after"][n] < 0.8 * c["sd_now"][n])
        ranked.append(f"{c['label']} (±{_num(c['sigma'], c['unit'])}: {c['eig_nats']:.2f} ± {c['mc_se_nats']:.2f} nats"
                      f"{'; expected sd ' + moved if moved else ''}; its surrogate on {c['n_runs']} DEM runs"
                      f"{'; read its note in the file' if c.get('note') else ''})")
    return (f"- Which experiment next (`bayescal plan`, expected information gain over the posterior, `{path}`): "
            + "; ".join(ranked) + (f". Not ranked until their pilot campaigns exist: {', '.join(waiting)}" if waiting else "")
            + ".")


def _joint_gain_line(gain: dict, plan: dict, root: Path) -> str:
    """The joint fit with the heap angle against the silo alone (bayescal gain), beside what plan predicted."""
    import tomllib

    heap = next((r for r in plan["ranking"] if r["name"] == "heap_angle" and r["status"] == "ready"), None)
    m = tomllib.loads((root / HEAP_EXPERIMENT).read_text())["measurement"]
    label = "a SYNTHETIC heap angle (a DEM run at a set on the ridge)" if m.get("synthetic") else "the heap angle"
    unit = {"rho": " kg/m³"}
    sds = ", ".join(f"{SYMBOL.get(n, n)} {_num(gain['sd_before'][n])} → {_num(gain['sd_after'][n])}{unit.get(n, '')}"
                    for n in gain["parameters"] if n in ("mu0", "rho"))
    predicted = (f" against the {heap['eig_nats']:.2f} ± {heap['mc_se_nats']:.2f} nats `bayescal plan` predicted "
                 f"(the mean over the angles it could have been)" if heap else "")
    return (f"- With {label}, {m['value']:g} ± {m['sigma']:g} deg, fitted jointly with the silo "
            f"(`experiments/proppant_column_heap.toml`, `{JOINT_GAIN.parent}/`): posterior sd {sds}; the information "
            f"it gave, {gain['kl_nats']:.2f} ± {gain['mc_se_nats']:.2f} nats (`bayescal gain`, `{JOINT_GAIN}`){predicted}.")


def _joint_members_line(before: dict, after: dict, validation: dict | None) -> str:
    """mu0's and rho's 90 % intervals from the silo alone to the joint fit (each analysis.json's verdict), and the
    DEM reruns at joint-posterior members (bayescal.diagnostics.joint.validate_joint), when they are made."""
    unit = dict(zip(after["parameters"], after["units"]))
    moved = "; ".join(
        f"{SYMBOL.get(n, n)} {_num(before['verdict']['parameters'][n]['posterior_90'][0])}–"
        f"{_num(before['verdict']['parameters'][n]['posterior_90'][1])} → "
        f"{_num(after['verdict']['parameters'][n]['posterior_90'][0])}–"
        f"{_num(after['verdict']['parameters'][n]['posterior_90'][1], '' if unit[n] in ('-', '') else unit[n])}"
        for n in ("mu0", "rho"))
    line = f"- 90 % intervals, silo alone → joint: {moved} (`{ANALYSIS}`, `{JOINT_ANALYSIS}`)"
    if validation is None:
        return line + "; no DEM reruns at joint-posterior members yet."
    checks = ", ".join(f"{key} {v['measurement_check']['n_inside']} of {v['measurement_check']['n_points']} inside "
                       f"its band (emulator check {v['surrogate_check']['verdict']})"
                       for key, v in validation["experiments"].items())
    return (line + f". DEM reruns at joint-posterior members, each experiment's own design model: {checks}; "
            f"{validation['n_reproducing_all']} of {len(validation['members'])} members reproduce every experiment "
            f"(`{JOINT_VALIDATION}`).")


def committed_paragraph(root: Path = Path(".")) -> str:
    """The paragraph from the committed files under ``root`` (the repository): the calibration's lines, then
    the fidelity study's, the measured-density check and the shipped layout's SBC."""
    def read(path: Path) -> dict:
        return json.loads((root / path).read_text())

    fidelity = read(FIDELITY)
    lines = [paragraph(read(ANALYSIS), read(VALIDATION)), _experiment_now_line(read(ANALYSIS), root)]
    constant = (fidelity.get("pairs") or {}).get("constant_factor_would_do")
    if constant:
        lines.append(_constant_factor_line(constant, FIDELITY))
    lines += _end_to_end_lines(fidelity.get("end_to_end") or {}, FIDELITY)
    if fidelity.get("paper_set"):
        lines.append(_paper_set_line(fidelity["paper_set"], FIDELITY))
    lines.append(_measured_density_line(read(MEASURED_DENSITY)["prior_data_check"], MEASURED_DENSITY))
    lines.append(_sbc_line(read(SBC), SBC, root))
    lines.append(_power_line(read(SBC_POWER), SBC_POWER, root))
    lines.append(_plan_line(read(PLAN), PLAN))
    if (root / JOINT_GAIN).exists():
        lines.append(_joint_gain_line(read(JOINT_GAIN), read(PLAN), root))
        lines.append(_joint_members_line(read(ANALYSIS), read(JOINT_ANALYSIS),
                                         read(JOINT_VALIDATION) if (root / JOINT_VALIDATION).exists() else None))
    return "\n".join(lines)


def rewrite(markdown_path: Path) -> bool:
    """Put the paragraph between the markers of ``markdown_path``; True when the file changed."""
    text = markdown_path.read_text()
    if START not in text or END not in text:
        raise SystemExit(f"{markdown_path}: no {START} ... {END} block to fill")
    body = committed_paragraph()
    head, rest = text.split(START, 1)
    new = f"{head}{START}\n{body}\n{END}{rest.split(END, 1)[1]}"
    if new != text:
        atomic.write_text(markdown_path, new)
    return new != text


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m bayescal.reporting.summary README.md", file=sys.stderr)
        return 2
    changed = rewrite(Path(args[0]))
    print(f"{args[0]}: {'rewritten' if changed else 'already up to date'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
