"""The report's sections, one function each: experiment and measurement, design, surrogate checks, posterior,
prior-data conflict, validation, provenance; and the context they share (:class:`_Ctx`). The sensitivity and
ridge analysis section is in :mod:`bayescal.reporting.report.analysis_section`."""

from __future__ import annotations

import html
import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bayescal.experiment.observables import RATE_WORDS, QuantityWords
from bayescal.reporting.report.determination import Determination, _badge
from bayescal.reporting.report.document import (_IMAGE_MIME, Block, Figure, Heading, Inline, Lit, Note, Para, Table,
                                                fmt, given, pct, unit_text)
from bayescal.reporting.report.figures import design_figure, replicate_figure, residual_figure
from bayescal.reporting.report.inputs import _resolve_file


@dataclass
class _Ctx:
    store: Any
    exp: Any  # the experiment of the posterior (its measurement and priors)
    idata: Any
    posterior_path: Path
    work: Path
    fig_dir: Path
    log: Callable[[str], None]
    labels: dict[str, Inline] = field(default_factory=dict)

    def lab(self, name: str) -> Inline:
        return self.labels.get(name, Inline(html.escape(name), html.escape(name), name))


def _experiment_section(c: _Ctx) -> list[Block]:
    exp, a = c.exp, c.idata.posterior.attrs
    m = exp.measurement
    w = m.words
    b: list[Block] = [Heading(2, "Experiment and measurement", "experiment")]
    if exp.description:
        b.append(Para(Lit(" ".join(exp.description.split()))))
    sig_eff = m.sigma_eff_kg_s
    how = ("the standard uncertainty of the measured mean, used as it is" if m.sigma_is == "mean" else
           f"the sd of one repeat, so the mean's uncertainty is σ/√{m.repeats} = {fmt(sig_eff)} {w.unit}")
    b.append(Para(f"**Measurement.** {w.name.capitalize()} {given(m.rate_kg_s)} ± {given(m.sigma_kg_s)} {w.unit} over "
                  f"{m.repeats} repeat(s); the ± is read as {how}."))
    cf = exp.correction
    if getattr(cf, "paired", None) is not None:  # paired runs: the ratio model the likelihood used
        from bayescal.emulator.correction import correction_for, correction_record, correction_text

        b.append(Para([f"**Model correction.** Parameter-dependent: the measured {w.label} is compared with f(θ) × "
                       f"the model {w.label}, f(θ) the ratio of the fine to the design model's {w.label} learnt from "
                       "paired runs; ",
                       Lit(correction_text(correction_record(correction_for(exp)))), "."]))
    elif cf.factor != 1.0 or cf.sigma != 0.0:
        b.append(Para(f"**Model correction.** The measured {w.label} is compared with {given(cf.factor)} × the model "
                      f"{w.label}, "
                      f"the factor known to ± {pct(cf.sigma, 1)} (relative)."))
    else:
        b.append(Para(f"**Model correction.** None (factor 1 ± 0): the design model's {w.label} is compared with the "
                      "measurement directly."))
    lik = a.get("likelihood")
    if lik:
        b.append(Para(["**Likelihood.** ", Inline(f"<code>{html.escape(str(lik))}</code>", f"`{lik}`", str(lik)),
                       ", with σ_GP the surrogate's own uncertainty: where the design is thin the posterior widens "
                       "instead of trusting an extrapolation."]))
    rows = []
    for p in exp.parameters:
        if p.prior == "uniform":
            prior = "uniform over the range"
        else:
            prior = f"normal {given(p.mean)} ± {given(p.sd)}, truncated to the range"
        if p.wall_field is None:
            wall = "–"
        elif p.tie_wall:
            wall = f"follows it ({p.wall_field})"
        elif p.wall_value is not None:
            wall = f"fixed at {given(p.wall_value)}"
        else:
            wall = "fixed at the DEM config's value"
        # a plug-in simulator's parameters have no DEM field: its own name is what sets it
        field = Lit(p.dem_field) if p.dem_field is not None else f"(simulator {exp.simulator.name})"
        rows.append([c.lab(p.name), Lit(p.name), field, unit_text(p.unit), given(p.low), given(p.high),
                     prior, wall])
    b.append(Table(["parameter", "name", "DEM field", "unit", "low", "high", "prior", "particle–wall value"], rows,
                   caption="Calibrated parameters. The design box [low, high] is also the prior's support."))
    if exp.references:
        hdr = ["reference set"] + [c.lab(n) for n in exp.names]
        rr = [[Lit(r.label)] + [given(r.values.get(n)) for n in exp.names] for r in exp.references]
        b.append(Table(hdr, rr, caption="Reference parameter sets marked on the figures."))
    return b


def _design_section(c: _Ctx) -> tuple[list[Block], dict]:
    store, exp = c.store, c.exp
    meta = store.meta()
    runs = store.runs()
    counts = store.counts()
    n_points = len(store.unit_points())
    done = [r for r in runs if r.status == "done" and r.rate_kg_s is not None]
    w = exp.measurement.words  # the store's rate columns hold each run's value of the measured quantity
    b: list[Block] = [Heading(2, "Design: the simulator runs", "design")]
    sim = meta.get("simulator", "dem")
    b.append(Para(["Campaign store ", Inline(f"<code>{html.escape(str(store.path))}</code>", f"`{store.path}`",
                                             str(store.path)),
                   ", experiment ", Lit(json.loads(meta["experiment"])["experiment"]["name"]),
                   ", config hash ", Lit(meta.get("config_hash", "?")), ", simulator ", Lit(sim),
                   ", created ", Lit(meta.get("created_at", "?")[:19].replace("T", " ")), " UTC."]))
    reps: dict[int, list] = {}
    for r in done:
        reps.setdefault(r.point_index, []).append(r)
    n_rep_points = sum(1 for v in reps.values() if len(v) > 1)
    walls = np.array([r.wall_s for r in done if r.wall_s is not None], dtype=float)
    versions: dict[str, int] = {}
    for r in done:
        versions[r.dem_version or "?"] = versions.get(r.dem_version or "?", 0) + 1
    stats = [["design points", str(n_points)], ["runs", str(sum(counts.values()))]]
    stats += [[f"runs {s}", str(counts.get(s, 0))] for s in ("done", "failed", "pending", "running")]
    stats.append(["replicated points (≥ 2 done runs)",
                  f"{n_rep_points}" + (f" (up to {max(len(v) for v in reps.values())} runs each)" if reps else "")])
    if walls.size:
        stats.append(["wall time, all done runs", f"{fmt(walls.sum() / 3600, 3)} h ({fmt(walls.sum())} s)"])
        stats.append(["wall time per run", f"{fmt(walls.mean())} s (min {fmt(walls.min())}, max {fmt(walls.max())})"])
    starts = sorted(r.started_at for r in done if r.started_at)
    ends = sorted(r.finished_at for r in done if r.finished_at)
    if starts and ends:
        stats.append(["runs made", f"{starts[0][:16].replace('T', ' ')} to {ends[-1][:16].replace('T', ' ')} UTC"])
    hosts = sorted({r.host for r in done if r.host})
    if hosts:
        stats.append(["hosts", ", ".join(hosts)])
    stats.append(["DEM / simulator versions", "; ".join(f"{v} ({n} runs)" for v, n in sorted(versions.items())) or "–"])
    b.append(Table(["", "value"], [[Lit(k), Lit(v)] for k, v in stats], caption="Campaign summary.", align="ll"))
    if counts.get("pending", 0) or counts.get("running", 0):
        b.append(Note(f"{counts['pending'] + counts['running']} run(s) are not finished; the surrogate uses the "
                      f"done runs only. `bayescal design` resumes the campaign (the report never runs the simulator).",
                      "warn"))
    if done:
        y, sg = exp.measurement.rate_kg_s, exp.measurement.sigma_eff_kg_s
        b.append(_design_reach_block(exp, done))
        f = design_figure(runs, exp, y, sg, c.fig_dir / "design_runs.png")
        if f:
            b.append(Figure(f, f"Design runs: simulated {w.name} against each calibrated parameter (one panel "
                               "per parameter, all other parameters varying across the Latin hypercube). The red "
                               "band is the measurement ± σ; replicated points are marked separately. The "
                               f"{w.plural} are the runs' own, uncorrected and at the design's value of any exactly "
                               "carried parameter: the span above is what the likelihood compares.", "design_runs"))
    # replicate scatter
    b.append(Heading(3, "Replicate scatter"))
    groups = {k: [r.rate_kg_s for r in v] for k, v in reps.items() if len(v) > 1}
    if groups:
        rows, ss, dof = [], 0.0, 0
        for k in sorted(groups):
            v = np.asarray(groups[k])
            s = float(v.std(ddof=1))
            se = [r.rate_stderr_kg_s for r in reps[k] if r.rate_stderr_kg_s is not None]
            ss += float(((v - v.mean()) ** 2).sum())
            dof += v.size - 1
            rows.append([str(k), str(v.size), fmt(v.mean(), 4), fmt(s), pct(s / v.mean(), 1),
                         fmt(np.mean(se)) if se else "–"])
        pooled = math.sqrt(ss / dof) if dof else float("nan")
        b.append(Table(["point", "runs", w.with_unit(f"mean {w.label}"), w.with_unit("sd"), "sd / mean",
                        w.with_unit("mean in-run stderr")],
                       rows, caption="Runs with different seeds at the same parameters: the simulator's run-to-run "
                                     "scatter."))
        sg = exp.measurement.sigma_eff_kg_s
        b.append(Para(f"Pooled run-to-run sd: {fmt(pooled)} {w.unit} ({dof} degrees of freedom), "
                      f"{fmt(pooled / sg, 2)} × the measurement uncertainty σ = {fmt(sg)} {w.unit}. The surrogate's "
                      "white-noise term absorbs this scatter, so replicates are fitted rather than interpolated."))
        f = replicate_figure(groups, sg, c.fig_dir / "replicates.png", w)
        if f:
            b.append(Figure(f, f"Replicate scatter: each replicate's {w.label} minus its point's mean (dots), ± one "
                               "sd (bars), against the measurement ± σ band.", "replicates"))
    else:
        b.append(Note("No design point has more than one done run, so the run-to-run scatter is not measured "
                      "directly (set `[design] replicates` and `replicated_points` and rerun `bayescal design`).",
                      "missing"))
    # the runs
    names = exp.names
    rows = []
    for r in runs:
        note = (r.reason or "").splitlines()[0][:70] if r.status == "failed" else ""
        rows.append([str(r.run_id), str(r.point_index), str(r.replicate)]
                    + [fmt(r.params.get(n), 4) for n in names]
                    + [Lit(r.status), fmt(r.rate_kg_s, 4), fmt(r.rate_stderr_kg_s, 2), fmt(r.wall_s),
                       Lit(r.dem_version or "–"), Lit(note)])
    hdr = ["run", "point", "rep."] + [Inline(c.lab(n).html + (f" ({html.escape(unit_text(p.unit))})"
                                                             if unit_text(p.unit) != "–" else ""),
                                             c.lab(n).md + (f" ({unit_text(p.unit)})" if unit_text(p.unit) != "–"
                                                            else ""))
                                      for n, p in zip(names, exp.parameters, strict=True)]
    hdr += ["status", w.with_unit(w.label), w.with_unit("stderr"), "wall (s)", "version", "note"]
    b.append(Table(hdr, rows, caption=f"All {len(runs)} runs of the campaign ({w.label}: mean {w.name} of the run; "
                                      "stderr: its in-run standard error).",
                   collapsed=len(rows) > 15, summary=f"Show all {len(runs)} runs"))
    hist = store.history()
    if hist:
        hr = [[Lit(h.get("command", "?")), Lit(str(h.get("finished_at", "?"))[:19].replace("T", " ")),
               Lit(h.get("host", "?")), str(h.get("cores", "–")), fmt(h.get("wall_s")),
               f"{h.get('done', '–')} / {h.get('failed', '–')}"] for h in hist[-8:]]
        b.append(Table(["design command", "finished (UTC)", "host", "cores", "wall (s)", "done / failed"], hr,
                       caption="Design commands recorded in the store (latest last)."))
    info = {"points": n_points, "counts": counts, "replicated_points": n_rep_points,
            "wall_s_total": float(walls.sum()) if walls.size else None, "dem_versions": sorted(versions)}
    return b, info


def _design_reach_block(exp: Any, done: list) -> Block:
    """Does the design reach the measurement as the likelihood compares them? The runs' rates carried along the
    exactly known parameters to the ends of their boxes and corrected
    (:func:`bayescal.inference.likelihood.design_reach`), against the measured rate: inside that span the
    posterior interpolates the design, outside it rests on the surrogate's extrapolation."""
    from bayescal.emulator.correction import correction_for
    from bayescal.inference.likelihood import design_reach

    y, w = exp.measurement.rate_kg_s, exp.measurement.words
    X = np.array([[r.params[n] for n in exp.names] for r in done], dtype=float)
    reach = design_reach(exp, correction_for(exp), X, np.array([r.rate_kg_s for r in done], dtype=float))
    lo, hi = reach["low"], reach["high"]
    carried = "; ".join(f"{n} over its box, {w.label} ∝ {n}^{a:g}" for n, a in reach["exact"].items())
    how = (f"each run's {w.label} carried along {carried}, and corrected as the likelihood compares it" if carried
           else f"each run's {w.label} corrected as the likelihood compares it")
    span = (f"The design runs reach corrected {w.plural} of {fmt(lo)} to {fmt(hi)} {w.unit} ({how}; the runs' own "
            f"{w.plural} span {fmt(reach['raw_low'])} to {fmt(reach['raw_high'])} {w.unit})")
    if lo <= y <= hi:
        return Para(f"{span}. The measured {fmt(y)} {w.unit} lies inside that span, so the posterior is an "
                    f"interpolation of the design.")
    return Note(f"{span}, and the measured {fmt(y)} {w.unit} lies outside: the posterior rests on the surrogate's "
                f"extrapolation. Widen the parameter box and extend the design.", "warn")


def _surrogate_section(c: _Ctx, plot_files: dict[str, Path]) -> tuple[list[Block], dict]:
    a = c.idata.posterior.attrs
    b: list[Block] = [Heading(2, "Surrogate checks", "surrogate")]
    if a.get("surrogate"):
        b.append(Para(["The Gaussian-process surrogate as fitted: ", Lit(str(a["surrogate"])), "."]))
    groups = c.idata.groups()
    cd = c.idata.constant_data if "constant_data" in groups else None
    cv = json.loads(cd.attrs.get("cv", "{}")) if cd is not None else {}
    if not cv:
        b.append(Note("No cross-validation in this posterior file (it was written without design data); refit with "
                      "`bayescal fit`.", "missing"))
        return b, {}
    sg = float(a.get("measurement_sigma_kg_s", c.exp.measurement.sigma_eff_kg_s))
    w = c.exp.measurement.words
    rmse = float(cv.get("rmse_kg_s", float("nan")))
    cov = float(cv.get("coverage95", float("nan")))
    zm, zs = float(cv.get("std_residual_mean", float("nan"))), float(cv.get("std_residual_sd", float("nan")))
    rows = [["method", Lit(str(cv.get("method", "LOO")))], ["held-out runs", str(cv.get("n", "–"))],
            ["RMSE", f"{fmt(rmse)} {w.unit} ({fmt(rmse / sg, 2)} σ of the measurement)"],
            ["runs inside their 95 % band", pct(cov)],
            ["standardised residuals: mean, sd", f"{zm:+.2f}, {fmt(zs, 2)} (ideal 0, 1)"],
            ["largest |z|", fmt(cv.get("std_residual_max_abs"), 2)]]
    b.append(Table(["check", "value"], rows, caption="Held-out predictive checks of the surrogate (each run, or each "
                                                     "point with its replicates, predicted from all the others).",
                   align="ll"))
    verdicts = []
    if math.isfinite(rmse):
        size = ("small compared with" if rmse < 0.5 * sg else "comparable to" if rmse < sg else "large compared with")
        verdicts.append(f"The held-out error is {size} the measurement uncertainty (RMSE / σ = {fmt(rmse / sg, 2)}).")
    if math.isfinite(cov):
        if cov < 0.85:
            verdicts.append(f"Only {pct(cov)} of the runs fall inside their 95 % band: the surrogate's uncertainty is "
                            "too narrow, so the posterior may be overconfident.")
        elif math.isfinite(zs) and zs < 0.6:
            verdicts.append(f"{pct(cov)} of the runs fall inside their 95 % band and the residual sd is {fmt(zs, 2)}: "
                            "the bands are conservative.")
        else:
            verdicts.append(f"{pct(cov)} of the runs fall inside their 95 % band: the surrogate's uncertainty is "
                            "about right.")
    if verdicts:
        kind = "warn" if (math.isfinite(cov) and cov < 0.85) or (math.isfinite(rmse) and rmse >= sg) else "ok"
        b.append(Note(" ".join(verdicts), kind))
    if "parity" in plot_files:
        b.append(Figure(plot_files["parity"], "Parity of the held-out surrogate predictions with the simulated "
                                              f"{w.plural}, "
                                              "with their 95 % predictive bands (red: outside). The shaded band is "
                                              "the measurement ± σ.", "parity"))
    if "loo_z" in cd:
        z = np.asarray(cd["loo_z"].values, dtype=float)
        yv = np.asarray(cd["design_rate"].values, dtype=float)
        f = residual_figure(z, yv, c.fig_dir / "residuals.png", w)
        if f:
            b.append(Figure(f, "Standardised held-out residuals z = (simulated − predicted) / predictive sd: their "
                               f"histogram against a standard normal (left) and against the simulated {w.label} "
                               "(right; "
                               "grey: |z| < 2).", "residuals"))
        order = np.argsort(-np.abs(z))[:5]
        runs = np.asarray(cd["run"].values)
        pts = np.asarray(cd["design_point"].values) if "design_point" in cd else np.full(z.size, -1)
        m = np.asarray(cd["loo_mean"].values, dtype=float)
        rows = [[str(int(runs[k])), str(int(pts[k])), fmt(yv[k], 4), fmt(m[k], 4), f"{z[k]:+.2f}"] for k in order]
        b.append(Table(["run", "point", w.with_unit("simulated"), w.with_unit("held-out prediction"), "z"], rows,
                       caption="The runs the surrogate predicts worst."))
    return b, cv


def _posterior_section(c: _Ctx, det: Determination, plot_files: dict[str, Path]) -> tuple[list[Block], dict]:
    az_summary = None
    names = det.names
    try:
        from bayescal.inference.netcdf import _import_arviz

        az = _import_arviz()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            az_summary = az.summary(c.idata, var_names=list(names) + ["rate_model"], kind="diagnostics")
    except Exception as e:  # pragma: no cover - diagnostics are optional
        c.log(f"report: no R-hat / ESS ({type(e).__name__}: {e})")
    b: list[Block] = [Heading(2, "Posterior", "posterior")]
    w = c.exp.measurement.words
    ss = c.idata.sample_stats
    sa = ss.attrs
    conv = bool(int(sa.get("converged", c.idata.posterior.attrs.get("converged", 0))))
    tau = np.asarray(ss["tau"].values, dtype=float) if "tau" in ss else np.array([])
    acc = float(np.mean(ss["acceptance_fraction"].values)) if "acceptance_fraction" in ss else float("nan")
    n_steps = int(sa.get("n_steps", 0))
    walkers = int(sa.get("walkers", 0))
    chain_tau = n_steps / tau.max() if tau.size and tau.max() > 0 else float("nan")
    draws = int(np.asarray(c.idata.posterior[names[0]].values).size)

    from bayescal.inference.convergence import summary_diagnostics, verdict_text

    across = summary_diagnostics(c.idata, list(names) + ["rate_model"])  # {} for files without ensembles

    def diag(n: str, col: str) -> float:
        if col in across.get(n, {}):  # cross-ensemble R-hat / ESS, not walkers as chains
            return across[n][col]
        try:
            return float(az_summary.loc[n, col])
        except Exception:
            return float("nan")

    rhat = [diag(n, "r_hat") for n in names]
    ess = [diag(n, "ess_bulk") for n in names]
    n_ens = int(sa.get("ensembles", 1))
    line = (f"{n_ens} independent emcee ensemble(s), each {walkers} walkers × up to {n_steps} steps; longest "
            f"integrated autocorrelation time "
            f"{fmt(tau.max() if tau.size else float('nan'))} steps, so the chain is {fmt(chain_tau, 2)} τ long "
            f"(target {fmt(sa.get('autocorr_multiple'), 2)}); acceptance {fmt(acc, 2)}; burn-in "
            f"{sa.get('burn', '–')} steps, thinned by {sa.get('thin', '–')}; {draws} kept draws")
    if across and any(math.isfinite(v) for v in rhat):
        line += (f"; across the ensembles R-hat ≤ {fmt(np.nanmax(rhat), 4)}, bulk ESS ≥ {fmt(np.nanmin(ess), 3)}, tail "
                 f"ESS ≥ {fmt(np.nanmin([diag(n, 'ess_tail') for n in names]), 3)} (converged needs "
                 f"{verdict_text()})")
    elif any(math.isfinite(v) for v in rhat):
        line += (f"; R-hat ≤ {fmt(np.nanmax(rhat), 3)}, bulk ESS ≥ {fmt(np.nanmin(ess), 3)} (indicative: the walkers "
                 "of an ensemble are not independent chains)")
    why = ("the ensembles fail the R-hat / ESS check; raise `[fit] max_steps` or `autocorr_multiple`"
           if int(sa.get("reached_autocorr_target", 0)) and not int(sa.get("convergence_ok", 1)) else
           "the sampler hit its step limit; raise `[fit] max_steps`")
    b.append(Note(("**Converged.** " if conv else f"**Not converged** ({why}). ") + line + ".",
                  "ok" if conv else "warn"))
    rows = []
    for j, p in enumerate(det.params):
        u = unit_text(p.unit)
        lab = p.label if u == "–" else Inline(f"{p.label.html} ({html.escape(u)})", f"{p.label.md} ({u})",
                                               f"{p.label.plain} ({u})")
        rows.append([lab, fmt(p.prior_sd), fmt(p.post_mean), fmt(p.post_sd), fmt(p.lo90), fmt(p.median), fmt(p.hi90),
                     fmt(p.ratio, 2), fmt(rhat[j], 3), fmt(ess[j], 3), _badge(p.verdict)])
    rm = np.asarray(c.idata.posterior["rate_model"].values, dtype=float).ravel()
    q = np.quantile(rm, [0.05, 0.5, 0.95])
    u = f" ({w.unit})" if w.unit else ""
    rows.append([Inline(html.escape(f"model {w.label} ") + f"<i>f</i>·μ<sub>GP</sub>{html.escape(u)}",
                        f"model {w.label} *f*·μ<sub>GP</sub>{u}", f"model {w.label} f mu_GP{u}"),
                 "–", fmt(rm.mean()), fmt(rm.std(ddof=1)), fmt(q[0]), fmt(q[1]), fmt(q[2]), "–",
                 fmt(diag("rate_model", "r_hat"), 3), fmt(diag("rate_model", "ess_bulk"), 3), ""])
    b.append(Table(["parameter (unit)", "prior sd", "mean", "sd", "5 %", "median", "95 %", "sd / prior sd", "R-hat",
                    "ESS bulk", "verdict"], rows,
                   caption="Posterior summary: mean, sd, median and the 90 % equal-tailed interval (5 % to 95 %); "
                           "'sd / prior sd' is how much the measurement narrowed each parameter."))
    if "posterior_predictive" in c.idata.groups():
        yrep = np.asarray(c.idata.posterior_predictive["rate"].values, dtype=float).ravel()
        y = float(c.idata.posterior.attrs.get("measurement_rate_kg_s", c.exp.measurement.rate_kg_s))
        qq = np.quantile(yrep, [0.05, 0.5, 0.95])
        share = float(np.mean(yrep <= y))
        b.append(Para(f"Posterior predictive of the measured mean {w.label}: median {fmt(qq[1])} {w.unit}, 90 % "
                      f"interval {fmt(qq[0])} to {fmt(qq[2])} {w.unit}; the measured {fmt(y)} {w.unit} sits at its "
                      f"{pct(share)} quantile" + (" (no sign of a misfit)." if 0.05 <= share <= 0.95 else
                                                  " (in the tail: the model struggles to reach the measurement).")))
    if len(names) > 1:
        hdr = [""] + [det.params[j].label for j in range(len(names))]
        rr = [[det.params[i].label] + [f"{det.corr[i, j]:+.2f}" if i != j else "1" for j in range(len(names))]
              for i in range(len(names))]
        b.append(Table(hdr, rr, caption="Posterior correlations of the parameters."))
    captions = {
        "marginals": "Marginal posteriors (lines) over their priors (grey), with median and 90 % interval; dotted "
                     "lines mark the reference sets.",
        "corner": "Pairwise posterior: 68 % and 95 % credible regions off the diagonal, marginals over the prior on "
                  "it; the reference sets are marked.",
        "predictive": f"Posterior predictive of the measured {w.label} and the posterior model {w.label} against the "
                      f"measurement (red: ± σ), over the prior's model {w.label}.",
        "solution_bands": f"Solution bands: the surrogate's mean {w.label} over each parameter pair (the others at the "
                          f"posterior median), with the measured {w.label} (solid white) and ± σ band (dashed); "
                          "hatched "
                          "where the surrogate's own sd exceeds σ; dots are the design runs projected.",
        "trace": "Walker traces of the kept draws and of the log posterior (one line per walker; black: median).",
    }
    for key in ("marginals", "corner", "predictive", "solution_bands", "trace"):
        if key in plot_files:
            b.append(Figure(plot_files[key], captions[key], key))
    for key in sorted(k for k in plot_files if k not in captions and k != "parity"):  # figures added to plots.py
        b.append(Figure(plot_files[key], ["Posterior figure ", Lit(key.replace("_", " ")), " (bayescal plot)."], key))
    info = {"converged": conv, "n_steps": n_steps, "walkers": walkers, "chain_tau": chain_tau, "acceptance": acc,
            "r_hat_max": float(np.nanmax(rhat)) if any(math.isfinite(v) for v in rhat) else None,
            "ess_bulk_min": float(np.nanmin(ess)) if any(math.isfinite(v) for v in ess) else None}
    return b, info


def _conflict_section(c: _Ctx) -> list[Block]:
    """The prior-data conflict check of the fit (posterior attribute ``prior_data_check``, written by
    :func:`bayescal.inference.conflict.prior_data_check`) in plain words: can the model reach the measurement at all?"""
    b: list[Block] = [Heading(3, "Prior-data conflict check", "conflict")]
    w = c.exp.measurement.words
    raw = c.idata.posterior.attrs.get("prior_data_check")
    try:
        chk = json.loads(raw) if raw is not None else None
    except (TypeError, ValueError):
        chk = None
    if chk is None:
        b.append(Note("Not in this posterior file (written before the check existed): refit with `bayescal fit` to "
                      f"check whether the prior and the model can give the measured {w.label} at all.", "missing"))
        return b
    th = chk.get("thresholds", {})
    names = list(chk.get("names", c.exp.names))
    specs = {p.name: p for p in c.exp.parameters}
    y = chk.get("measurement_rate_kg_s")

    def value(j: int, n: str, v: float) -> list:
        p = specs.get(n)
        u = unit_text(p.unit) if p is not None else "–"
        at_edge = ""
        box = [chk.get(k, [None] * len(names))[j] for k in ("low", "high", "search_low", "search_high")]
        if None not in box:
            tol = 1e-6 * (box[1] - box[0])
            if min(abs(v - box[0]), abs(v - box[1])) <= tol:
                at_edge = " (box bound)"
            elif min(abs(v - box[2]), abs(v - box[3])) <= tol:
                at_edge = " (edge of the prior's range searched)"
        return [c.lab(n), f" = {fmt(v)}" + ("" if u == "–" else f" {u}") + at_edge]

    theta = chk.get("closest_theta", [])
    closest: list = []
    for j, (n, v) in enumerate(zip(names, theta)):
        closest += ([", "] if j else []) + value(j, n, float(v))
    informative = [p for p in c.exp.parameters if p.prior == "normal" and p.name in names]
    if informative:
        where: list = ["with "]
        for k, p in enumerate(informative):
            u = "" if unit_text(p.unit) == "–" else f" {p.unit}"
            where += ([" and "] if k else []) + [c.lab(p.name), f" within {given(th.get('prior_sd_range', 3))} sd of "
                                                 f"its prior ({given(p.mean)} ± {given(p.sd)}{u})"]
        where += [" and the other parameters anywhere in the box"]
    else:
        where = ["anywhere in the box"]
    z, rate, sd = chk.get("closest_z"), chk.get("closest_rate_kg_s"), chk.get("closest_sd_kg_s")
    dc = getattr(c.exp, "discrepancy", None)
    terms = "measurement, surrogate, correction" + (" and model discrepancy" if dc is not None and dc.active else "")
    dist = [f", {fmt(abs(z), 2)} σ {'above' if z > 0 else 'below'} the measurement (σ = {fmt(sd, 2)} {w.unit}: "
            f"{terms} together)"]
    if chk.get("reproduces"):
        lead = ["**The model reaches the measurement.** Parameter sets "] + where + \
            [f" reproduce the measured {given(y)} {w.unit}; the closest, "] + closest + \
            [f", gives {fmt(rate)} {w.unit}"] + dist + ["."]
    else:
        lead = ["**No parameter set reproduces the measurement** "] + where + \
            [f": the closest the corrected model gets to the measured {given(y)} {w.unit} is {fmt(rate)} {w.unit} "
             "at "] + \
            closest + dist + ["."]
    p_txt = fmt(chk.get("tail_p"), 2)
    if chk.get("conflict"):
        tail = [f" The prior predictive gives the measurement a two-sided tail probability p = {p_txt} (a conflict "
                f"below {given(th.get('conflict_p'))}): the prior and the model disagree with the data, so the "
                "posterior is a compromise pressed against what they allow rather than a calibration; revisit the "
                "prior, the box, the correction or the model."]
    else:
        tail = [f" The prior predictive gives the measurement a two-sided tail probability p = {p_txt} (no "
                f"conflict; the check fires below {given(th.get('conflict_p'))})."]
    b.append(Note(lead + tail, "warn" if chk.get("conflict") or not chk.get("reproduces") else "ok"))
    piles = chk.get("piles", [])
    rows = []
    lows, highs = chk.get("low", []), chk.get("high", [])
    for j, n in enumerate(names):
        flags = [s for (pn, s, *_rest) in piles if pn == n]
        rows.append([c.lab(n), given(lows[j]) if j < len(lows) else "–", pct(chk["edge_low"][j], 1),
                     given(highs[j]) if j < len(highs) else "–", pct(chk["edge_high"][j], 1),
                     ("piles at the " + " and ".join(flags) + " bound") if flags else "–"])
    b.append(Table(["parameter", "low bound", "posterior mass at it", "high bound", "posterior mass at it", "flag"],
                   rows, caption=f"Posterior mass within {pct(th.get('edge_fraction'))} of the box width of each "
                                 f"bound ({chk.get('n_posterior', '–')} draws); above {pct(th.get('edge_mass'))} the "
                                 "posterior piles against the box: the box, not the measurement, stops it."))
    if dc is not None and dc.active:
        b.append(Para(f"The likelihood includes a model discrepancy ({dc.describe()}): it widens σ above, so the "
                      f"check tolerates a larger miss; one {w.label} cannot tell the discrepancy from the parameters."))
    return b


def _validation_verdicts(data: dict, rows_in: list[dict], y: Any, sg: Any,
                         w: QuantityWords = RATE_WORDS) -> list[Block]:
    """The two verdicts of `bayescal validate` as notes: (a) does the simulator confirm the surrogate (z-scores
    at every rerun point), (b) does each posterior member reproduce the measurement (band check), in the words
    ``w`` of the measured quantity (:class:`bayescal.experiment.observables.QuantityWords`). A validation.json
    written before the verdicts existed gets (a) from its stored z-scores."""
    from bayescal.diagnostics.validate import (EMULATOR_ONLY, measurement_verdict_text, surrogate_verdict,
                                               surrogate_verdict_text)

    b: list[Block] = []
    sc = data.get("surrogate_check") if isinstance(data.get("surrogate_check"), dict) else None
    older = ""
    if sc is None and isinstance(data.get("surrogate_z"), list) and data["surrogate_z"]:
        sc = surrogate_verdict(data["surrogate_z"])
        older = (" (judged here from the z-scores stored by an older `bayescal validate`, whose σ left out the "
                 "surrogate's run scatter; rerun it for the full record)")
    if sc is not None:
        kind = "ok" if sc.get("confirmed") else "warn" if sc.get("confirmed") is False else "info"
        b.append(Note("(a) Emulator check: does the simulator confirm the surrogate? " + surrogate_verdict_text(sc, w)
                      + older
                      + " A right surrogate gives z roughly standard normal at points it was not trained on, "
                        f"including the points outside the posterior's region, where it says the {w.label} is not "
                        "the measured one. " + EMULATOR_ONLY, kind))
    post = [r for r in rows_in if r.get("kind") == "posterior" and r.get("inside_band") is not None]
    share = data.get("share_inside")
    if share is None and post:
        share = sum(bool(r["inside_band"]) for r in post) / len(post)
    mc = data.get("measurement_check") if isinstance(data.get("measurement_check"), dict) else None
    text = ""
    if mc is not None and mc.get("n_points"):
        text = measurement_verdict_text(mc, float(y), float(sg), w)
    elif share is not None:
        n_in = sum(bool(r["inside_band"]) for r in post)
        text = (f"{pct(share)} of the posterior draws run with the simulator land inside the measurement band"
                + (f" ({n_in} of {len(post)})" if post else "") + ".")
    if text:
        kind = "info" if mc is None else "ok" if mc.get("reproduced") else "warn"
        b.append(Note("(b) Does each posterior point reproduce the measurement? " + text
                      + " The posterior members lie inside the posterior's 95 % region, so they should: a pass says "
                        "those parameter sets reproduce the measurement with the simulator itself, but it can hardly "
                        "fail and says little about the surrogate elsewhere.", kind))
    return b


def _validation_section(c: _Ctx, data: dict | None, vdir: Path | None, note: str) -> list[Block]:
    b: list[Block] = [Heading(2, "Validation with the simulator", "validation")]
    if data is None:
        cmd = "`bayescal validate POSTERIOR --k K --out DIR` (it runs the simulator K times, plus points outside the posterior and the reference sets)"
        b.append(Note(f"Not run{': ' + note if note else ''}. To check the posterior against fresh simulator runs, "
                      f"run {cmd} with POSTERIOR = `{c.posterior_path}`, then `bayescal report ... --validation DIR` "
                      "(a `validation/` folder next to the posterior or the report is found by itself).", "missing"))
        return b
    b.append(Para(["Read from ", Inline(f"<code>{html.escape(str(vdir / 'validation.json'))}</code>",
                                        f"`{vdir / 'validation.json'}`", str(vdir / "validation.json")),
                   ": parameter sets drawn from the posterior, points of the prior box outside the posterior's "
                   "region (kind 'outside') and the reference sets, run with the simulator and compared with the "
                   "surrogate's prediction and with the measurement."]))
    meas = data.get("measurement") if isinstance(data.get("measurement"), dict) else {}
    y = meas.get("rate_kg_s", c.exp.measurement.rate_kg_s)
    sg = meas.get("sigma_kg_s", c.exp.measurement.sigma_eff_kg_s)
    w = c.exp.measurement.words
    rows_in = [r for r in data.get("rows", []) if isinstance(r, dict)]
    names = c.exp.names
    extra = sorted({k for r in rows_in for k in (r.get("params") or {}) if k not in names})
    pnames = names + extra
    has_z = any("z" in r for r in rows_in)
    has_hpd = any("in_hpd" in r for r in rows_in)

    def yes_no(v: Any) -> str:
        return "yes" if v is True else "no" if v is False else "–"

    rows = []
    for r in rows_in:
        params = r.get("params") or {}
        dem = r.get("dem_rate_kg_s")
        dem_txt = "not run" if dem is None else (fmt(dem, 4) + (f" ± {fmt(r.get('dem_stderr_kg_s'), 2)}"
                                                                if r.get("dem_stderr_kg_s") is not None else ""))
        sur = fmt(r.get("surrogate_mean_kg_s"), 4) + (f" ± {fmt(r.get('surrogate_sd_kg_s'), 2)}"
                                                      if r.get("surrogate_sd_kg_s") is not None else "")
        runs = str(r.get("n_runs", "–")) + (f" ({r['n_failed']} failed)" if r.get("n_failed") else "")
        z = r.get("z")
        rows.append([Lit(str(r.get("label", "?"))), Lit(str(r.get("kind", "–")))]
                    + [fmt(params.get(n), 4) for n in pnames]
                    + [sur, dem_txt, runs]
                    + ([f"{float(z):+.2f}" if isinstance(z, (int, float)) else "–"] if has_z else [])
                    + ([yes_no(r.get("in_hpd"))] if has_hpd else [])
                    + [yes_no(r.get("inside_band"))])
    hdr = (["set", "kind"] + [c.lab(n) for n in pnames] + [w.with_unit("surrogate"), w.with_unit("simulator"), "runs"]
           + (["z"] if has_z else []) + (["in 95 % region"] if has_hpd else []) + ["inside band"])
    k_sd = meas.get("band_sigmas")
    band = (f"; inside band: within {given(k_sd)} combined sd of the measurement" if k_sd is not None else "")
    zcap = ("; z: (simulator − surrogate) over their combined sd" if has_z else "")
    b.append(Table(hdr, rows, caption=f"Validation runs against the measurement {given(y)} ± {given(sg)} {w.unit} "
                                      "(simulator: mean over replicates ± its standard error; surrogate: mean ± sd"
                                      f"{zcap}{band})."))
    b += _validation_verdicts(data, rows_in, y, sg, w)
    parts = []
    rmse = data.get("surrogate_rmse_kg_s")
    if rmse is not None:
        worst = data.get("surrogate_max_abs_error_kg_s")
        parts.append(f"The surrogate predicts these runs, which it was not trained on, with an RMSE of {fmt(rmse)} "
                     f"{w.unit} ({fmt(float(rmse) / float(sg), 2)} σ of the measurement"
                     + (f"; largest error {fmt(worst)} {w.unit})." if worst is not None else ")."))
    if any(r.get("dem_rate_kg_s") is None for r in rows_in):
        parts.append("Sets marked 'not run' have no simulator result yet.")
    if parts:
        b.append(Para(" ".join(parts)))
    if isinstance(data.get("note"), str):
        b.append(Para([Lit(data["note"].rstrip(".") + ".")], cls="meta"))
    for k, f in enumerate(data.get("figures", []) or []):
        p = _resolve_file(f, vdir)
        if p is not None and p.suffix.lower() in _IMAGE_MIME:
            b.append(Figure(p, ["Validation: simulator runs at posterior draws, outside points and the reference "
                                "sets against the surrogate's prediction and the measurement, and their z-scores (",
                                Lit(p.name), ")."], f"validation{k}"))
    return b


def _provenance_section(c: _Ctx, inputs: dict) -> list[Block]:
    a = c.idata.posterior.attrs
    b: list[Block] = [Heading(2, "Provenance", "provenance")]
    keys = [("posterior written", "created_at"), ("by bayescal", "bayescal_version"), ("host", "host"),
            ("python", "python"), ("emcee", "emcee_version"), ("scikit-learn", "sklearn_version"),
            ("arviz", "arviz_version"), ("campaign", "campaign"), ("campaign config hash", "campaign_config_hash"),
            ("simulator", "campaign_simulator"), ("simulator versions", "dem_versions"), ("runs fitted", "n_runs"),
            ("surrogate training hash", "surrogate_training_hash"), ("fit wall time (s)", "fit_wall_s"),
            ("fit command", "command")]
    rows = []
    for lab, k in keys:
        if k in a:
            v = a[k]
            if k == "dem_versions":
                try:
                    v = ", ".join(json.loads(v))
                except (TypeError, ValueError):
                    pass
            rows.append([lab, Lit(fmt(v) if isinstance(v, (float, np.floating)) else str(v))])
    rows += [[k, Lit(str(v))] for k, v in inputs.items()]
    b.append(Table(["", "value"], rows, caption="Where the numbers come from.", align="ll"))
    return b
