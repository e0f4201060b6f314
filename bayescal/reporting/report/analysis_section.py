"""The report's sensitivity and ridge analysis section (:func:`_analysis_section`): the ``analysis.json`` of
:func:`bayescal.diagnostics.analysis.analyse_posterior` as tables and figures, a key of unknown layout as it is.
Its texts name the experiment's measured quantity in its unit (``measurement.words``: "rate" in kg/s, "heap
angle" in deg), as the analysis itself does."""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any, Callable

from bayescal.diagnostics.verdict import Thresholds
from bayescal.reporting.report.document import (_IMAGE_MIME, Block, Bullets, Figure, Heading, Inline, Lit, Note, Para,
                                                Parts, Pre, Table, fmt, pct, unit_text)
from bayescal.reporting.report.inputs import _resolve_file, parse_sobol
from bayescal.reporting.report.sections import _Ctx


def _generic_blocks(key: str, value: Any, names: list[str], c: _Ctx) -> list[Block]:
    """Whatever an analysis key holds, shown as a table where it is tabular, else as JSON."""
    title = key.replace("_", " ")
    cap = f"Analysis: {title}."

    def cell(v: Any) -> Any:
        if isinstance(v, bool) or v is None:
            return Lit(str(v))
        if isinstance(v, (int, float)):
            return fmt(v)
        if isinstance(v, list) and all(isinstance(x, (int, float)) for x in v) and len(v) <= 8:
            return ", ".join(fmt(x) for x in v)
        s = v if isinstance(v, str) else json.dumps(v, default=str)
        return Lit(s if len(s) <= 160 else s[:157] + "...")

    if isinstance(value, (str, int, float, bool)) or value is None:
        return [Para([f"**{title}**: ", cell(value)])]
    if isinstance(value, dict) and value:
        vals = list(value.values())
        if all(isinstance(v, dict) for v in vals):
            cols: list[str] = []
            for v in vals:
                cols += [k for k in v if k not in cols]
            if len(cols) <= 10:
                rows = [[c.lab(k) if k in names else Lit(str(k))] + [cell(v.get(col)) for col in cols]
                        for k, v in value.items()]
                return [Table([""] + [Lit(x) for x in cols], rows, caption=cap)]
        if isinstance(value.get("names"), list) and isinstance(value.get("matrix"), list):
            nm = [str(x) for x in value["names"]]
            rows = [[c.lab(nm[i]) if nm[i] in names else Lit(nm[i])] + [cell(x) for x in row]
                    for i, row in enumerate(value["matrix"]) if i < len(nm)]
            return [Table([""] + [c.lab(n) if n in names else Lit(n) for n in nm], rows, caption=cap)]
        if all(not isinstance(v, (dict, list)) or (isinstance(v, list) and len(v) <= 8) for v in vals):
            return [Table(["", "value"], [[c.lab(k) if k in names else Lit(str(k)), cell(v)] for k, v in value.items()],
                          caption=cap, align="ll")]
    if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        cols = []
        for v in value:
            cols += [k for k in v if k not in cols]
        if len(cols) <= 10:
            rows = [[cell(v.get(col)) for col in cols] for v in value[:50]]
            return [Table([Lit(x) for x in cols], rows, caption=cap)]
    s = json.dumps(value, indent=1, default=str)
    return [Heading(3, title.capitalize()), Pre(s if len(s) <= 3000 else s[:3000] + "\n...")]


_ANALYSIS_META = {"posterior", "surrogate", "surrogate_description", "experiment", "parameters", "labels", "units",
                  "bounds_low", "bounds_high", "measurement", "converged", "n_draws", "posterior_median",
                  "references", "settings", "timing_s", "bayescal_version", "version", "created_at", "files",
                  "figures", "method", "n_samples", "seed"}


def _label_or_lit(c: _Ctx, n: Any) -> Any:
    return c.lab(str(n)) if str(n) in c.exp.names else Lit(str(n))


def _sobol_blocks(c: _Ctx, raw: Any, sobol: dict, th: Thresholds, raw_post: Any = None) -> list[Block]:
    """Sobol' indices over the prior box and, when the analysis has them, over the posterior's 95 % bounding
    box, each with the part of the corrected rate's sd it stands for in sigma_meas."""
    label = c.exp.measurement.words.label
    post = parse_sobol(raw_post, c.exp.names) if isinstance(raw_post, dict) else {}
    meta = raw if isinstance(raw, dict) else {}
    pmeta = raw_post if isinstance(raw_post, dict) else {}

    def pm(s: dict, k: str) -> str:
        v, e = s.get(k), s.get(k + "_conf")
        return "–" if v is None else fmt(v, 2) + (f" ± {fmt(e, 2)}" if e is not None else "")

    def sd_of(m: dict, n: str) -> str:
        x = (m.get("indices") or {}).get(n) if isinstance(m.get("indices"), dict) else None
        return fmt(x.get("ST_sd_sigma_meas"), 2) if isinstance(x, dict) and "ST_sd_sigma_meas" in x else "–"

    rows = []
    for n, s in sobol.items():
        inter = (fmt(s["ST"] - s["S1"], 2) if s.get("ST") is not None and s.get("S1") is not None else "–")
        row = [_label_or_lit(c, n), pm(s, "S1"), pm(s, "ST"), inter, sd_of(meta, n)]
        if post:
            row += [pm(post.get(n, {}), "S1"), pm(post.get(n, {}), "ST"), sd_of(pmeta, n)]
        rows.append(row)
    head = ["parameter", "first order S1", "total ST", "interactions ST − S1", f"√ST × {label} sd (σ_meas)"]
    if post:
        head += ["S1, posterior box", "ST, posterior box", f"√ST × {label} sd, posterior box (σ_meas)"]
    cap = (f"Sobol sensitivity indices of the surrogate {label} over the prior box (± the bootstrap confidence "
           f"half-width): the share of the {label}'s variance due to each parameter alone (S1) and with all its "
           f"interactions (ST); √ST times the corrected {label}'s sd over the box puts a share on the measurement's "
           "scale." + (" The same over the bounding box of the posterior's central 95 % (inputs uniform there)."
                       if post else ""))
    b: list[Block] = [Heading(3, "Sensitivity (Sobol indices)"), Table(head, rows, caption=cap)]
    top = max(sobol.items(), key=lambda kv: kv[1].get("ST") if kv[1].get("ST") is not None else -1)
    txt: list = [f"Over the prior box the {label} is most sensitive to ", _label_or_lit(c, top[0]),
                 f" (ST {fmt(top[1].get('ST'), 2)})"]
    sd = meta.get("corrected_rate_sd_sigma_meas")
    if isinstance(sd, (int, float)):
        txt.append(f"; the corrected {label}'s sd there is {fmt(sd, 2)} σ_meas, so even a small share can be several "
                   f"σ_meas")
    psd = pmeta.get("corrected_rate_sd_sigma_meas")
    if post and isinstance(psd, (int, float)):
        ptop = max(post.items(), key=lambda kv: kv[1].get("ST") if kv[1].get("ST") is not None else -1)
        txt += [f". Over the posterior's 95 % box the sd is {fmt(psd, 2)} σ_meas and the largest total index is ",
                _label_or_lit(c, ptop[0]), f"'s ({fmt(ptop[1].get('ST'), 2)})"]
    txt.append(". The verdicts rest on the effects in σ_meas, not on these shares.")
    b.append(Para(txt))
    extra = [f"{k.replace('_', ' ')} {meta[k] if not isinstance(meta[k], float) else fmt(meta[k])}"
             for k in ("n_base", "n_evaluations", "conf_level", "seed") if k in meta]
    notes = [str(m[k]) for m in (meta, pmeta) for k in ("estimators", "note") if isinstance(m.get(k), str)]
    notes = list(dict.fromkeys(notes))
    if extra or notes:
        b.append(Para([Lit("; ".join(extra + notes) + ".")], cls="meta"))
    return b


def _effect_blocks(c: _Ctx, eff: Any, v: Any, th: Thresholds) -> list[Block]:
    """Each parameter's effect over its box at the posterior, in sigma_meas, against the inert threshold."""
    per = eff.get("parameters") if isinstance(eff, dict) else None
    if not isinstance(per, dict) or not all(isinstance(x, dict) for x in per.values()):
        return _generic_blocks("effects", eff, c.exp.names, c)
    cls = (v or {}).get("parameters", {}) if isinstance(v, dict) else {}
    w = c.exp.measurement.words
    rows = []
    for n, x in sorted(per.items(), key=lambda kv: -(kv[1].get("effect_sigma") or 0.0)):
        rng = x.get("effect_sigma_90") or [None, None]
        rows.append([_label_or_lit(c, n), fmt(x.get("effect_sigma"), 2), f"{fmt(rng[0], 2)} – {fmt(rng[1], 2)}",
                     fmt(x.get("effect_kg_s"), 2), Lit(str((cls.get(n) or {}).get("class", "–")))])
    cap = (f"Effect of each parameter at the measurement's scale: the range of the corrected model {w.label} as the "
           f"parameter sweeps its box with the others at {eff.get('n_draws', '?')} posterior draws, in σ_meas = "
           f"{fmt(eff.get('sigma_meas_kg_s'))} {w.unit} (median and 90 % of the draws); below "
           f"{th.inert_effect_sigma:g} σ_meas a parameter is inert.")
    return [Heading(3, "Effect at the measurement's scale"),
            Table(["parameter", "effect (σ_meas)", "90 % of the draws", w.with_unit("effect"), "verdict"], rows,
                  caption=cap)]


def _axes_blocks(c: _Ctx, pa: Any) -> list[Block]:
    axes = pa.get("axes_longest_first") if isinstance(pa, dict) else None
    if not isinstance(axes, list) or not axes or not all(isinstance(x, dict) for x in axes):
        return _generic_blocks("principal_axes", pa, c.exp.names, c)
    rows = [[str(x.get("axis", k)), Lit(str(x.get("composition", json.dumps(x.get("vector"), default=str)))),
             fmt(x.get("posterior_sd_unit"), 3), fmt(x.get("prior_sd_unit"), 3), fmt(x.get("sd_ratio"), 2)]
            for k, x in enumerate(axes)]
    coords = pa.get("coordinates", "")
    b: list[Block] = [Heading(3, "Ridge: principal axes of the posterior"),
                      Table(["axis", "direction", "posterior sd", "prior sd", "ratio"], rows,
                            caption=["Principal axes of the posterior, longest first, in unit-box coordinates",
                                     Lit(f" ({coords})" if coords else ""),
                                     ". A ratio well below 1 is a direction the measurement determines."])]
    per = pa.get("parameters")
    if isinstance(per, dict) and all(isinstance(v, dict) for v in per.values()):
        pr = [[_label_or_lit(c, n), fmt(v.get("marginal_sd_ratio"), 2), fmt(v.get("conditional_sd_ratio"), 2)]
              for n, v in per.items()]
        b.append(Table(["parameter", "marginal sd / prior sd", "conditional sd / prior sd"], pr,
                       caption="Each parameter alone (marginal) and with the others held fixed (conditional): a "
                               "small conditional but large marginal ratio marks a parameter on a ridge."))
    return b


def _profiles_blocks(c: _Ctx, prof: Any) -> list[Block]:
    if not isinstance(prof, list) or not prof or not all(isinstance(x, dict) for x in prof):
        return _generic_blocks("profiles", prof, c.exp.names, c)

    def rng(v: Any) -> str:
        v = list(v) if isinstance(v, (list, tuple)) else None
        return f"{fmt(v[0])} – {fmt(v[1])}" if v and len(v) == 2 and None not in v else "none"

    label = c.exp.measurement.words.label
    rows = [[_label_or_lit(c, x.get("x_name", "?")), _label_or_lit(c, x.get("y_name", "?")),
             rng(x.get("x_range_with_solution")), rng(x.get("x_range_in_band"))] for x in prof]
    b: list[Block] = [Heading(3, "Ridge profiles"),
                      Table(["x", "y", f"x where the measured {label} is reached", "x within the band"], rows,
                            caption="Profiles of the solution curve: for each x, the values of y at which the "
                                    f"surrogate reaches the measured {label} (other parameters at the posterior "
                                    "median).")]
    return b


def _verdict_blocks(c: _Ctx, v: Any) -> list[Block]:
    if not isinstance(v, dict):
        return []
    b: list[Block] = []
    per = v.get("parameters")
    if isinstance(per, dict) and all(isinstance(x, dict) for x in per.values()):
        rows = [[_label_or_lit(c, n), Lit(str(x.get("reported_as", x.get("class", "–")))),
                 fmt(x.get("effect_sigma"), 2),
                 fmt(x.get("marginal_sd_ratio"), 2), fmt(x.get("conditional_sd_ratio"), 2),
                 _label_or_lit(c, x["most_correlated_with"]) if x.get("most_correlated_with") else "–",
                 f"{x['correlation']:+.2f}" if isinstance(x.get("correlation"), (int, float)) else "–",
                 fmt(x.get("ST"), 2)]
                for n, x in per.items()]
        b += [Heading(3, "The analysis's classification"),
              Table(["parameter", "class", "effect (σ_meas)", "marginal sd ratio", "conditional sd ratio",
                     "most correlated with", "correlation", "ST (prior box)"], rows,
                    caption="Classes assigned by the analysis from the same kind of numbers and the same rules.")]
    return b


def _partner_blocks(c: _Ctx, sp: Any) -> list[Block]:
    """Each parameter's sd at fixed value of its most correlated partner against its marginal sd."""
    if not isinstance(sp, dict) or not sp or not all(isinstance(x, dict) for x in sp.values()):
        return _generic_blocks("at_fixed_partner", sp, c.exp.names, c)
    unit = {p.name: unit_text(p.unit) for p in c.exp.parameters}
    rows = []
    for n, x in sp.items():
        u = unit.get(n, "–")
        u = "" if u == "–" else f" {u}"
        rng = x.get("conditional_mean_range") or [None, None]
        rows.append([_label_or_lit(c, n), _label_or_lit(c, x.get("given", "?")), fmt(x.get("conditional_sd")) + u,
                     fmt(x.get("marginal_sd")) + u, pct(x.get("share_of_variance_from_given")),
                     fmt(x.get("conditional_sd_ratio"), 2), f"{fmt(rng[0])} – {fmt(rng[1])}{u}"])
    return [Heading(3, "Width at fixed partner"),
            Table(["parameter", "at fixed", "sd there", "marginal sd", "share of variance from the partner",
                   "sd there / prior sd", "its mean along the ridge"], rows,
                  caption="How much of each parameter's posterior width is its most correlated partner's spread "
                          "projected through the ridge: its sd at fixed value of the partner (binned draws, a "
                          "straight line per bin) against its marginal sd.")]


def _analysis_section(c: _Ctx, data: dict | None, adir: Path | None, note: str,
                      th: Thresholds) -> tuple[list[Block], dict]:
    b: list[Block] = [Heading(2, "Sensitivity and ridge analysis", "analysis")]
    names = c.exp.names
    if data is None:
        how = "`bayescal analyse POSTERIOR --out DIR`"
        b.append(Note(f"Not run{': ' + note if note else ''}. Produce it with {how}, then pass "
                      "`--analysis DIR` (without it the report runs the analysis itself when the module is "
                      "installed). The statement below then also uses the effects in σ_meas and the Sobol "
                      "indices.", "missing"))
        return b, {}
    if adir is not None:
        b.append(Para(["Read from ", Inline(f"<code>{html.escape(str(adir))}</code>", f"`{adir}`", str(adir)), "."]))
    sobol = parse_sobol(data.get("sobol"), names) if data.get("sobol") is not None else {}
    handled = {"sobol", "sobol_posterior", "effects", "at_fixed_partner", "statement", "principal_axes",
               "profiles", "correlation", "correlations", "verdict"}

    def guarded(fn: Callable[[], list[Block]], key: str) -> list[Block]:
        try:
            return fn()
        except Exception:  # an unexpected layout: show it as it is
            return _generic_blocks(key, data.get(key), names, c)

    if data.get("effects") not in (None, [], {}):
        b += guarded(lambda: _effect_blocks(c, data["effects"], data.get("verdict"), th), "effects")
    if sobol:
        b += guarded(lambda: _sobol_blocks(c, data.get("sobol"), sobol, th, data.get("sobol_posterior")), "sobol")
    elif data.get("sobol") is not None:
        b += _generic_blocks("sobol", data["sobol"], names, c)
    if data.get("principal_axes") not in (None, [], {}):
        b += guarded(lambda: _axes_blocks(c, data["principal_axes"]), "principal_axes")
    if data.get("at_fixed_partner") not in (None, [], {}):
        b += guarded(lambda: _partner_blocks(c, data["at_fixed_partner"]), "at_fixed_partner")
    if data.get("profiles") not in (None, [], {}):
        b += guarded(lambda: _profiles_blocks(c, data["profiles"]), "profiles")
    b += guarded(lambda: _verdict_blocks(c, data.get("verdict")), "verdict")
    st = data.get("statement")
    if st is None and isinstance(data.get("verdict"), dict):
        st = data["verdict"].get("sentences") or data["verdict"].get("statement")
    if isinstance(st, str) and st.strip():
        b.append(Para(["**The analysis's own summary:** ", Lit(st.strip())]))
    elif isinstance(st, list) and st:
        b += [Para("**The analysis's own summary:**"), Bullets([Lit(str(x)) for x in st])]
    for key in ("correlation", "correlations"):
        if data.get(key) not in (None, [], {}):
            b.append(Para(f"The analysis also holds the posterior correlations (`{key}`); they are tabulated in the "
                          f"posterior section.", cls="meta"))
    for key in sorted(k for k in data if k not in handled | _ANALYSIS_META):
        b += _generic_blocks(key, data[key], names, c)
    prov = [(k, data[k]) for k in ("n_draws", "bayescal_version") if isinstance(data.get(k), (str, int, float))]
    if isinstance(data.get("timing_s"), dict) and "total" in data["timing_s"]:
        prov.append(("wall time (s)", fmt(data["timing_s"]["total"])))
    if prov:
        b.append(Para([Lit("Analysis: " + "; ".join(f"{k.replace('_', ' ')} {v}" for k, v in prov) + ".")],
                      cls="meta"))
    figs = [f for f in (data.get("figures") or data.get("files") or []) if isinstance(f, str)]
    for k, f in enumerate(figs):
        p = _resolve_file(f, adir) if adir is not None else None
        if p is not None and p.suffix.lower() in _IMAGE_MIME:
            b.append(Figure(p, _analysis_caption(p.stem, c.exp.measurement.words.label), f"analysis{k}_{p.stem}"))
    return b, sobol


def _analysis_caption(stem: str, label: str) -> Parts:
    """A figure's caption; ``label`` names the measured quantity (``quantity_label``), as the figure does."""
    known = {"sobol": f"Sobol sensitivity indices of the surrogate {label} (first order and total, with their "
                      "confidence intervals), over the prior box and over the posterior's 95 % bounding box.",
             "effect": "Effect of each parameter over its box at the posterior (median over draws, whisker: 90 % "
                       "of the draws) in units of σ_meas, coloured by verdict; dashed: the inert threshold.",
             "ridge": "The ridge of solutions: for the parameter pairs of the profiles, where the surrogate "
                      f"reproduces the measured {label} (the other parameters at the posterior median), with the "
                      "posterior draws, and the principal axes of the posterior in the unit box."}
    return known.get(stem, ["Sensitivity / ridge analysis: ", Lit(stem.replace("_", " ")), "."])
