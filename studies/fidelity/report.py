"""The fidelity study's results.md: every table of `studies.fidelity.analyse`'s results as Markdown."""

from __future__ import annotations

from dem.beverloo import BULK_FRACTION
from studies.fidelity.pairs import PAIRS_FINE_MODEL
from studies.fidelity.paper_set import paper_set_markdown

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
        for k, v in res["factors"].items():
            if len(v.get("by_set", {})) >= 2:
                lines.append(f"\nThe {k} factor at each parameter set: "
                             + ", ".join(f"{name} {x:.4f}" for name, x in v["by_set"].items())
                             + "; half the largest difference joins the correction's σ.")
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
    for outlet, c in res.get("correction_beside_pairs_other_outlets", {}).items():
        lines += ["", f"**The same at a {outlet} outlet** (a planned experiment): f = {c['factor']:.4f}, relative σ = "
                      f"{c['sigma']:.4f}; size factor {c['size']['value']:.4f} ± {c['size']['sd']:.4f} ({c['size']['from']}); "
                      f"assumes {c['assumes']}."]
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
    lines += paper_set_markdown(res.get("paper_set"))
    comp = res.get("compute") or {}
    if comp.get("series"):
        lines += ["", "## Compute spent", "", "Done runs only; core hours = wall time x threads of each "
                  "checkpointed piece.", "", "| series | runs | wall (h) | core (h) |", "|---|---|---|---|"]
        lines += [f"| {name} | {c['n_runs']} | {c['wall_h']:.2f} | {c['core_h']:.2f} |"
                  for name, c in comp["series"].items()]
        lines.append(f"| all | {sum(c['n_runs'] for c in comp['series'].values())} | "
                     f"{sum(c['wall_h'] for c in comp['series'].values()):.2f} | {comp['total_core_h']:.2f} |")
    if res["models"]:
        lines += ["", f"## Both contact models on the paper's tables ({bed_text(res['models'])}, model rates)", "",
                  "The first design model, the shallow bed the earlier calibration (`results/proppant_silo`) was "
                  "built on; `models.png` also shows these rates times that calibration's constant f (factors "
                  "above). The shipped calibration's corrected rate of the EDEM modified set is a result line of "
                  "the README.", "",
                  "| model | parameter set | rate (kg/s) | s.e. | seeds |", "|---|---|---|---|---|"]
        for m in res["models"]:
            se = "-" if m["rate_se_kg_s"] is None else f"{m['rate_se_kg_s']:.4f}"
            lines.append(f"| {m['model']} | {m['set_label']} | {m['rate_mean_kg_s']:.4f} | {se} | {m['n_seeds']} |")
    return "\n".join(lines)


FIELD_LABELS = {"particle_particle.static_friction": "μ0", "particle_particle.rolling_friction": "μr",
                "particles.density_kg_m3": "ρ", "particle_particle.restitution": "Cr"}


def bed_text(models: list[dict]) -> str:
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
    for g in pairs.get("frictions_only", []):
        c = g["same"]
        changed = "; ".join(f"{d['point']} ({_fields_text(d['changes'])}) {d['ratio']:.3f} ± {d['ratio_se']:.3f}, "
                            f"{d['minus_base']:+.3f} (z {d['z']:+.2f})" for d in g["changed"])
        lines += ["", f"Does the ratio depend on the frictions only? At {g['group']}'s ({_fields_text(g['fields'])}) "
                      f"{g['base_ratio']:.3f} ± {g['base_ratio_se']:.3f}; {changed}. " + same(c, "Fine / design")
                  + ("**one ratio** at these frictions." if c["verdict"] else
                     "**the ratio moves** with the changed field: the correction must depend on it.")]
    held = pairs.get("held_out") or {}
    if held.get("rows"):
        verdict = ("**holds**" if held["holds"] else "**FAILS**")
        lines += ["", f"Held out ({held['method']}: each {PAIRS_FINE_MODEL} pair against the ratio model refitted on "
                      "the others, every hyperparameter again, same kernel, bounds and noise floor; a refit needs "
                      f"{held['min_refit_pairs']} pairs, one below the {held['model_min_pairs']} of the model the "
                      "likelihood uses, the fewest that fix a trend along every field of the ratio model): "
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
