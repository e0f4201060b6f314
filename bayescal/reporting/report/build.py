"""``build_report``: reads the inputs, writes every section and renders the HTML page and its Markdown twin."""

from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

from dem import atomic

from bayescal import __version__
from bayescal.campaign.store import open_target
from bayescal.errors import BayescalError
from bayescal.reporting.report.analysis_section import _analysis_section
from bayescal.reporting.report.determination import determination, statement_blocks
from bayescal.reporting.report.document import (Block, Bullets, Heading, Note, Para, fmt, given, label_inline, pct,
                                                render_html, render_markdown)
from bayescal.reporting.report.figures import _plot_posterior
from bayescal.reporting.report.inputs import effects_from, load_analysis, load_validation, thresholds_from
from bayescal.reporting.report.sections import (_conflict_section, _Ctx, _design_section, _experiment_section,
                                                _posterior_section, _provenance_section, _surrogate_section,
                                                _validation_section)


def build_report(target: str | Path, out_html: str | Path, *, posterior: str | Path | None = None,
                 validation_dir: str | Path | None = None, analysis_dir: str | Path | None = None,
                 log: Callable[[str], None] | None = None, settings: Any = None, analyse: bool = True) -> dict:
    """Build the HTML report and its Markdown twin; return the paths written and the numbers behind them.

    ``target``: a campaign store or an experiment TOML. ``posterior``: a posterior netCDF of that campaign;
    without it the campaign is fitted into ``<stem>_work/posterior.nc`` next to the output, with ``settings``
    (a :class:`bayescal.experiment.config.FitSettings`; default the experiment's [fit]). ``validation_dir``: the
    folder of ``bayescal validate`` (default: a ``validation/`` folder next to the posterior, the report or in
    the work folder). ``analysis_dir``: an existing analysis folder; without it the analysis is run into the
    work folder when :mod:`bayescal.diagnostics.analysis` imports (``analyse=False`` skips it).
    """
    from bayescal.inference.posterior import fit_campaign

    log = log or (lambda s: None)
    out_html = Path(out_html)
    if out_html.suffix.lower() not in (".html", ".htm"):
        raise BayescalError(f"--out {out_html}: the report is an .html file")
    try:
        out_html.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BayescalError(f"--out {out_html}: cannot create folder ({e.strerror})") from None
    stem = out_html.stem
    work = out_html.parent / f"{stem}_work"
    work.mkdir(parents=True, exist_ok=True)
    md_path = out_html.with_suffix(".md")
    files_dir = out_html.parent / f"{stem}_files"

    store, exp_target = open_target(target)
    fitted_here = posterior is None
    if fitted_here:
        posterior_path = work / "posterior.nc"
        log(f"report: no --posterior given, fitting {store.path} into {posterior_path}")
        fit_campaign(store, exp_target, posterior_path, log=log, settings=settings or exp_target.fit)
    else:
        posterior_path = Path(posterior)
    search = [posterior_path.parent / "validation", out_html.parent / "validation", work / "validation"]
    exp, blocks, c, info = report_blocks(store, exp_target, posterior_path, work, validation_dir=validation_dir,
                                         search=search, analysis_dir=analysis_dir, analyse=analyse, log=log)
    vdir, adir, det, sentences, post_info = (info[k] for k in ("vdir", "adir", "det", "sentences", "post_info"))
    inputs = {"report target": str(target), "posterior file": str(posterior_path) + (" (fitted for this report)"
                                                                                      if fitted_here else ""),
              "validation folder": str(vdir) if vdir is not None else "none",
              "analysis folder": str(adir) if adir is not None else "none",
              "report written": datetime.now(timezone.utc).isoformat(timespec="seconds"),
              "report by": f"bayescal {__version__}"}
    blocks += _provenance_section(c, inputs)

    title = f"Calibration report: {exp.name}"
    m = exp.measurement
    subtitle = [f"Bayesian calibration of {len(exp.names)} DEM contact parameters against the measured "
                f"{'silo ' if m.is_rate else ''}{m.words.name}. Written "
                f"{datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M')} UTC by bayescal {__version__}."]
    page = render_html(title, subtitle, blocks)
    atomic.write_text(out_html, page)
    md_text, copied = render_markdown(title, subtitle, blocks, md_path, files_dir)
    atomic.write_text(md_path, md_text)
    log(f"report: wrote {out_html} ({out_html.stat().st_size / 1e6:.1f} MB), {md_path} and {len(copied)} figure(s) "
        f"in {files_dir}")
    store.close()
    return {"html": out_html, "markdown": md_path, "files_dir": files_dir, "figures": copied, "work_dir": work,
            "posterior": posterior_path, "validation": vdir,
            "analysis": adir, "verdicts": det.verdicts(),
            "determination": [p.as_dict() for p in det.params], "statement": sentences,
            "converged": post_info["converged"]}


def report_blocks(store: Any, exp_target: Any, posterior_path: Path, work: Path, *, validation_dir: Any,
                  search: list[Path], analysis_dir: Any, analyse: bool, log: Callable[[str], None]) -> tuple:
    """The report's sections of one experiment's posterior (figures in ``work/figures``): (the posterior's
    experiment, the blocks, the section context, {vdir, adir, det, sentences, post_info}); the page around
    them is :func:`build_report`'s (or a joint report's, :mod:`bayescal.reporting.joint`)."""
    from bayescal.experiment.config import experiment_from_dict
    from bayescal.inference.netcdf import read_idata

    fig_dir = work / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    idata = read_idata(posterior_path)
    a = idata.posterior.attrs
    try:  # the experiment the posterior was sampled with (its measurement and priors)
        exp = experiment_from_dict(json.loads(a["experiment"]), base_dir=None, resolve_dem=False)
    except Exception:
        exp = exp_target
    warn: list[Block] = []
    ph = a.get("campaign_config_hash")
    if ph and ph != store.config_hash:
        warn.append(Note(f"The posterior was fitted on a different campaign (config hash {ph}) than {store.path} "
                         f"({store.config_hash}); the design section describes the latter.", "warn"))
    n_done = store.counts().get("done", 0)
    if "n_runs" in a and int(a["n_runs"]) != n_done:
        warn.append(Note(f"The posterior was fitted on {int(a['n_runs'])} runs; the campaign now has {n_done} done "
                         f"runs. Refit (`bayescal fit`, or `bayescal report` without --posterior) to use them all.",
                         "warn"))
    if exp.names != exp_target.names:
        warn.append(Note("The posterior's parameters differ from the target experiment's; the report follows the "
                         "posterior.", "warn"))

    labels = {p.name: label_inline(p.label, p.name) for p in exp.parameters}
    c = _Ctx(store=store, exp=exp, idata=idata, posterior_path=posterior_path, work=work, fig_dir=fig_dir, log=log,
             labels=labels)
    log("report: drawing the figures")
    plot_files = _plot_posterior(posterior_path, fig_dir, log)

    vdata, vdir, vnote = load_validation(validation_dir, search)
    adata, adir, anote = load_analysis(analysis_dir, posterior_path, work, analyse=analyse, log=log)

    exp_blocks = _experiment_section(c)
    design_blocks, design_info = _design_section(c)
    sur_blocks, cv = _surrogate_section(c, plot_files)
    th = thresholds_from(adata)
    analysis_blocks, sobol = _analysis_section(c, adata, adir, anote, th)
    det = determination(idata, sobol, th, effects=effects_from(adata))
    post_blocks, post_info = _posterior_section(c, det, plot_files)
    val_blocks = _validation_section(c, vdata, vdir, vnote)
    st_blocks, sentences = statement_blocks(det)
    statement = [Heading(2, "What the measurement determines", "statement")] + st_blocks

    # at a glance
    m = exp.measurement
    w = m.words
    glance: list = []
    glance.append(f"Measured {w.label} {given(m.rate_kg_s)} ± {given(m.sigma_eff_kg_s)} {w.unit}; "
                  f"{design_info['counts'].get('done', 0)} done simulator runs at {design_info['points']} design "
                  "points.")
    if cv:
        glance.append(f"Surrogate held-out RMSE {fmt(cv.get('rmse_kg_s'))} {w.unit}, {pct(cv.get('coverage95'))} of "
                      "runs "
                      f"inside their 95 % band.")
    glance.append(("Sampler converged" if post_info["converged"] else "Sampler NOT converged")
                  + f" (chain {fmt(post_info['chain_tau'], 2)} autocorrelation times long).")
    glance.append(st_blocks[0].text if isinstance(st_blocks[0], Para) else "")
    if vdata is not None and (vdata.get("share_inside") is not None):
        glance.append(f"Validation: {pct(vdata['share_inside'])} of simulated posterior draws inside the band.")
    head = [Heading(2, "At a glance", "glance"), Bullets(glance)]

    blocks: list[Block] = warn + head + exp_blocks + design_blocks + sur_blocks + post_blocks \
        + _conflict_section(c) + val_blocks \
        + analysis_blocks + statement
    return exp, blocks, c, {"vdir": vdir if vdata is not None else None, "adir": adir if adata is not None else None,
                            "det": det, "sentences": sentences, "post_info": post_info}
