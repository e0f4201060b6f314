"""``bayescal plot``, ``bayescal export-sets`` and ``bayescal report`` on a joint posterior
(:mod:`bayescal.joint.posterior`): every experiment's own outputs, then what the experiments say together.

* plot: each experiment's figures (:func:`bayescal.reporting.plots.plot_all` on its own posterior file) into
  ``OUT/KEY/``.
* export-sets: each experiment's sets (:func:`bayescal.reporting.export_sets.export_sets`) into ``OUT/KEY/``
  (its predicted value, its DEM files and its contact conventions), and ``OUT/sets.csv`` / ``sets.json``: one
  row per set (the same draws in every experiment, matched by their parameter values) with every experiment's
  predicted value, predictive sd and z against its measurement, and each experiment's conventions.
* report: one page with a joint section first (each experiment's measurement, prediction at the posterior
  and prior-data check; the best joint parameter set and the cross-experiment checks of the fit, the shared
  errors; the joint validation when there is one), then each experiment's full single report
  (:func:`bayescal.reporting.report.build.report_blocks`: its campaign, design reach, surrogate, posterior,
  conflict check, validation and analysis), its headings one level down.
"""

from __future__ import annotations

import dataclasses
import json
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

from dem import atomic

from bayescal import __version__
from bayescal.errors import BayescalError
from bayescal.joint.posterior import JointPosterior, experiment_summary, summary_lines

MATCH_DIGITS = 9  # parameter values rounded so identify one set across the experiments' exports


def plot_joint(jp: JointPosterior, out_dir: str | Path, which: list[str] | None = None) -> list[Path]:
    from bayescal.reporting.plots import plot_all

    return [f for k in jp.keys for f in plot_all(jp.members[k], jp.member_dir(out_dir, k), which=which)]


def _match(params: dict, names: list[str]) -> tuple:
    return tuple(round(float(params[n]), MATCH_DIGITS) for n in names)


def export_sets_joint(jp: JointPosterior, out_dir: str | Path, *, n_members: int | None = None,
                      validation: str | Path | None = None, log: Callable[[str], None] | None = None) -> dict:
    """Every experiment's export into ``out_dir/KEY`` and the joint ``sets.csv`` / ``sets.json`` (module doc);
    ``validation``: the folder of `bayescal validate` on this joint posterior (its ``KEY/`` subfolders)."""
    from bayescal.reporting.export_sets import _csv_text, export_sets

    log = log or (lambda s: None)
    out_dir = Path(out_dir)
    per = {}
    for k in jp.keys:
        val = None if validation is None else Path(validation) / k
        if val is not None and not (val / "validation.json").is_file():
            raise BayescalError(f"--validation {validation}: no {k}/validation.json there; give the folder `bayescal "
                                f"validate` wrote for this joint posterior")
        per[k] = export_sets(jp.members[k], jp.member_dir(out_dir, k), n_members=n_members, validation=val,
                             log=lambda s, k=k: log(f"{k}: {s}" if not s.startswith("warning:") else
                                                    f"warning: {k}: {s[len('warning:'):].lstrip()}"))
    names = jp.names
    summary = experiment_summary(jp)
    rows = []
    for s in per[jp.keys[0]]["sets"]:
        row = {"set": s.label, "kind": s.kind, **{n: s.params[n] for n in names}}
        for k in jp.keys:
            other = {_match(t.params, names): t for t in per[k]["sets"]}.get(_match(s.params, names))
            if other is None:
                raise BayescalError(f"export-sets: set {s.label} is not among {k}'s sets (its posterior file is not "
                                    f"this joint posterior's); refit the joint file")
            row.update({f"{k}_value": other.rate_kg_s, f"{k}_predictive_sd": other.predictive_sd_kg_s,
                        f"{k}_z": other.z_measurement, f"{k}_dem_value": other.validation.get("dem_rate_kg_s")})
        rows.append(row)
    doc = {"joint": jp.name, "posterior": str(jp.path), "parameters": names,
           "experiments": {k: {"quantity": summary[k]["quantity"], "unit": summary[k]["unit"],
                               "measured": summary[k]["measured"], "sigma": summary[k]["sigma"],
                               "files": [str(f) for f in per[k]["files"]],
                               "contact_conventions": per[k]["contact_conventions"]} for k in jp.keys},
           "shared": jp.shared, "best_joint_set": jp.checks.get("best_joint_set"),
           "note": ("KEY_value: experiment KEY's surrogate mean corrected as in its likelihood (its shared factors "
                    "included), in its unit; KEY_predictive_sd: the sd of its measured value about it (its marginal, "
                    "the shared errors folded in); KEY_z = (value - measured) / predictive sd; each experiment's own "
                    "files (its DEM inputs, its contact conventions) are in its folder"),
           "sets": rows}
    files = [out_dir / "sets.csv", out_dir / "sets.json"]
    atomic.write_files({files[0]: _csv_text(rows), files[1]: json.dumps(doc, indent=2, default=str) + "\n"})
    head = ["set"] + names + [f"{k} ({summary[k]['unit']})" for k in jp.keys]
    body = [[r["set"]] + [f"{r[n]:.6g}" for n in names] + [f"{r[f'{k}_value']:.4g} ± {r[f'{k}_predictive_sd']:.2g} "
                                                             f"(z {r[f'{k}_z']:+.2f})" for k in jp.keys] for r in rows]
    widths = [max(len(x[j]) for x in [head] + body) for j in range(len(head))]
    table = "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in [head] + body)
    return {"files": [f for k in jp.keys for f in per[k]["files"]] + files, "table": table, "sets": rows}


def _nested(blocks: list, key: str) -> list:
    """An experiment's report blocks inside the joint page: headings one level down, anchors and figure keys
    prefixed by the experiment's name (unique on the page)."""
    from bayescal.reporting.report.document import Figure, Heading

    out = []
    for b in blocks:
        if isinstance(b, Heading):
            b = dataclasses.replace(b, level=min(b.level + 1, 6), anchor=f"{key}-{b.anchor}" if b.anchor else "")
        elif isinstance(b, Figure):
            b = dataclasses.replace(b, key=f"{key}-{b.key}")
        out.append(b)
    return out


def _joint_section(jp: JointPosterior, validation: dict | None) -> list:
    from bayescal.reporting.report.document import Bullets, Heading, Lit, Note, Para, Table

    summary = experiment_summary(jp)
    rows = []
    for k, s in summary.items():
        c = s["prior_data_check"]
        z = s["z_at_best_joint_set"]
        rows.append([Lit(k), Lit(s["quantity"]), f"{s['measured']:.4g} ± {s['sigma']:.2g} {s['unit']}",
                     f"{s['predicted_median']:.4g} ({s['predicted_90'][0]:.4g} to {s['predicted_90'][1]:.4g})",
                     "–" if z is None else f"{z:+.2f}",
                     "–" if not c else f"{c.get('prior_predictive_tail_p', float('nan')):.3g}"
                     + (" conflict" if c.get("conflict") else "")])
    b: list = [Heading(2, f"Joint calibration: {jp.name}", "joint"),
               Para(f"One posterior over the shared parameters ({', '.join(jp.names)}) from {len(jp.keys)} experiments; "
                    f"each experiment's own sections follow, on its own posterior file (its marginal model at the "
                    f"joint draws)."),
               Table(["experiment", "quantity", "measured", "predicted at the posterior: median (90 %)",
                      "z at the best joint set", "prior-data check p"], rows,
                     "Each experiment's measurement, its corrected prediction over the joint posterior (shared "
                     "factors included), its standardized residual at the best joint parameter set and its prior-data "
                     "check (bayescal.joint.checks).")]
    if jp.shared:
        b.append(Bullets([Lit(f"shared {s['kind']} {s['name']}: factor {s['factor']:g} ± {100 * s['sigma']:g} % over "
                              f"{', '.join(s['members'])}" + (f" ({s['note']})" if s.get("note") else ""))
                          for s in jp.shared]))
    b.append(Heading(3, "Does one parameter set reproduce every experiment?", "joint-conflict"))
    b.append(Bullets([Lit(x) for x in jp.checks.get("lines", [])] or ["not in this posterior file"]))
    if jp.checks.get("conflict"):
        b.append(Note("The experiments conflict: no one parameter set reproduces them all (see above).", "warn"))
    if validation is not None:
        b += [Heading(3, "Joint validation", "joint-validation"), Bullets([Lit(x) for x in validation["lines"]])]
    return b


def build_joint_report(target: str | Path, out_html: str | Path, *, posterior: str | Path | None = None,
                       validation_dir: str | Path | None = None, analysis_dir: str | Path | None = None,
                       log: Callable[[str], None] | None = None, settings: Any = None, analyse: bool = True) -> dict:
    """The report of a joint file ``target`` (module doc). ``posterior``: its joint posterior (default: fit it
    into ``<stem>_work/posterior.nc``); ``validation_dir`` / ``analysis_dir``: the folders `bayescal validate` /
    `bayescal analyse` wrote for it (their ``KEY/`` subfolders)."""
    from bayescal.campaign.store import open_target
    from bayescal.joint.config import load_joint
    from bayescal.joint.fit import fit_joint
    from bayescal.joint.posterior import joint_posterior
    from bayescal.reporting.report.build import report_blocks
    from bayescal.reporting.report.document import Heading, render_html, render_markdown

    log = log or (lambda s: None)
    out_html = Path(out_html)
    if out_html.suffix.lower() not in (".html", ".htm"):
        raise BayescalError(f"--out {out_html}: the report is an .html file")
    cfg = load_joint(target)
    work = out_html.parent / f"{out_html.stem}_work"
    work.mkdir(parents=True, exist_ok=True)
    if posterior is None:
        posterior = work / "posterior.nc"
        log(f"report: no --posterior given, fitting {target} into {posterior}")
        fit_joint(cfg, posterior, settings=settings or cfg.experiment.fit, log=log)
    jp = joint_posterior(posterior)
    if jp is None or jp.keys != cfg.keys:
        raise BayescalError(f"--posterior {posterior}: not the joint posterior of {target} (experiments "
                            f"{cfg.keys}); give the posterior `bayescal fit {target}` wrote")
    vroot = Path(validation_dir) if validation_dir is not None else jp.path.parent / "validation"
    vfile = vroot / "joint_validation.json"
    validation = json.loads(vfile.read_text()) if vfile.is_file() else None
    blocks: list = []
    verdicts = {}
    for e in cfg.experiments:
        k = e.name
        store, exp_target = open_target(e.source)
        sub = None if analysis_dir is None else Path(analysis_dir) / k
        _, bl, _, info = report_blocks(store, exp_target, jp.members[k], work / k,
                                       validation_dir=vroot / k if (vroot / k).is_dir() else None,
                                       search=[], analysis_dir=sub, analyse=analyse, log=log)
        store.close()
        verdicts[k] = info["det"].verdicts()
        blocks += [Heading(2, f"Experiment {k}", k)] + _nested(bl, k)
    blocks = _joint_section(jp, validation) + blocks
    title = f"Joint calibration report: {jp.name}"
    subtitle = [f"Bayesian calibration of {len(jp.names)} parameters against {len(jp.keys)} experiments "
                f"({', '.join(jp.keys)}). Written {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M')} UTC by "
                f"bayescal {__version__}."]
    md_path, files_dir = out_html.with_suffix(".md"), out_html.parent / f"{out_html.stem}_files"
    atomic.write_text(out_html, render_html(title, subtitle, blocks))
    md_text, copied = render_markdown(title, subtitle, blocks, md_path, files_dir)
    atomic.write_text(md_path, md_text)
    log(f"report: wrote {out_html}, {md_path} and {len(copied)} figure(s) in {files_dir}")
    return {"html": out_html, "markdown": md_path, "files_dir": files_dir, "posterior": jp.path, "verdicts": verdicts,
            "summary_lines": summary_lines(jp)}
