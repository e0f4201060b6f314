"""What the measured rate determines and what it leaves open: ``bayescal analyse posterior.nc --out DIR``.

:func:`analyse_posterior` reads a posterior file written by ``bayescal fit`` and the rate surrogate saved
beside it (``<stem>.surrogate.joblib``) and puts together

* the global sensitivity of the surrogate mean rate over the experiment's box (Sobol' S1 / ST with
  confidence intervals, :mod:`bayescal.sensitivity`): which parameters the rate depends on at all;
* the shape of the posterior (:mod:`bayescal.ridge`): correlations of the draws, principal axes in the unit
  box against the prior, per-parameter marginal and conditional widths;
* profile curves: for the parameter with the largest total index as x and each other parameter as y, the y
  that reproduces the measured rate as a function of x (the others at the posterior median), with the
  ``k``-sd band;
* a plain-language verdict per parameter, derived from those numbers with the thresholds written into the
  output (``verdict.thresholds``), never hard-coded per parameter.

Everything goes to ``DIR/analysis.json``; the figures (``sobol``, ``ridge``; PNG and PDF) beside it.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bayescal import __version__
from bayescal.errors import BayescalError

# Thresholds of the verdict (kept in the output so a reader can re-derive every sentence).
INERT_ST = 0.01  # total Sobol' index below this: the rate (nearly) does not depend on the parameter
DETERMINED_RATIO = 0.5  # posterior sd below this fraction of the prior's: determined by the measurement
OPEN_RATIO = 0.85  # at or above this fraction: left open (in between: partly constrained)
RIDGE_CONDITIONAL_RATIO = 0.5  # conditional sd below this although the marginal is wide: tied along a ridge
RIDGE_CORRELATION = 0.3  # |Pearson r| from which a trade-off with the most correlated parameter is reported


def _rate_fn(surrogate: Any, factor: float, rel_sigma: float) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Corrected model rate f mu and its model sd sqrt((f sigma_GP)^2 + (s_f f mu)^2), the rate term of
    :meth:`bayescal.posterior.PosteriorModel.rate` (built here directly so that a posterior with further
    observables does not need their surrogates)."""

    def fn(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mu, sd = surrogate.predict(np.atleast_2d(theta), return_std=True)
        model = factor * np.asarray(mu, dtype=float)
        return model, np.sqrt((factor * np.asarray(sd, dtype=float)) ** 2 + (rel_sigma * model) ** 2)

    return fn


def _fmt(v: float, unit: str = "") -> str:
    s = f"{v:.0f}" if abs(v) >= 1000 else f"{v:.3g}"
    return f"{s} {unit}" if unit and unit != "-" else s


def _verdict(names: list[str], units: list[str], sobol: Any, axes: Any, corr: dict, profiles: list[Any],
             flat: np.ndarray, extra_observables: list[str]) -> dict[str, Any]:
    """Classify each parameter and phrase the result; every sentence quotes the numbers it rests on."""
    cons = axes.parameter_constraints()
    P = np.asarray(corr["pearson"], dtype=float)
    per: dict[str, dict[str, Any]] = {}
    for i, n in enumerate(names):
        c = cons[n]
        st, st_c = float(sobol.ST[i]), float(sobol.ST_conf[i])
        ratio, cond = c["marginal_sd_ratio"], c["conditional_sd_ratio"]
        others = [j for j in range(len(names)) if j != i and np.isfinite(P[i, j])]
        partner = max(others, key=lambda j: abs(P[i, j])) if others else None
        if st < INERT_ST:
            cls = "inert"
        elif ratio < DETERMINED_RATIO:
            cls = "determined"
        elif ratio < OPEN_RATIO:
            cls = "partly constrained"
        elif np.isfinite(cond) and cond < RIDGE_CONDITIONAL_RATIO:
            cls = "open, on a ridge"
        else:
            cls = "open"
        q05, q50, q95 = (float(v) for v in np.quantile(flat[:, i], [0.05, 0.5, 0.95]))
        per[n] = {"class": cls, "ST": st, "ST_conf": st_c, "S1": float(sobol.S1[i]), "marginal_sd_ratio": ratio,
                  "conditional_sd_ratio": cond, "posterior_median": q50, "posterior_90": [q05, q95],
                  "most_correlated_with": None if partner is None else names[partner],
                  "correlation": None if partner is None else float(P[i, partner])}
    sentences: list[str] = []
    by_st = [names[i] for i in sobol.order()]
    for n in by_st:
        v, i = per[n], names.index(n)
        u = units[i]
        ci = f"90 % interval {_fmt(v['posterior_90'][0])} to {_fmt(v['posterior_90'][1], u)}"
        st = f"ST = {v['ST']:.3f} ± {v['ST_conf']:.3f}"
        if v["class"] == "inert":
            continue
        if v["class"] == "determined":
            sentences.append(f"The measurement determines {n}: its posterior sd is "
                             f"{100 * v['marginal_sd_ratio']:.0f} % of the prior's ({ci}); {n} carries "
                             f"{100 * v['ST']:.0f} % of the rate's variance over the box ({st}).")
        else:
            if v["class"] == "partly constrained":
                txt = (f"The measurement narrows {n} only partly: posterior sd {100 * v['marginal_sd_ratio']:.0f} % "
                       f"of the prior's ({ci}; {st})")
            else:
                txt = (f"The measurement on its own leaves {n} open (posterior sd "
                       f"{100 * v['marginal_sd_ratio']:.0f} % of the prior's) although the rate depends on it ({st})")
            r = v["correlation"]
            if r is not None and abs(r) >= RIDGE_CORRELATION:
                txt += (f"; it trades off against {v['most_correlated_with']} (correlation {r:+.2f}"
                        f"{', a ridge' if v['class'] == 'open, on a ridge' else ''}): were the other parameters "
                        f"known, its sd would be {100 * v['conditional_sd_ratio']:.0f} % of the prior's")
            sentences.append(txt + ".")
    inert = [n for n in by_st if per[n]["class"] == "inert"]
    if inert:
        vals = ", ".join(f"{n} {per[n]['ST']:.4f}" for n in inert)
        ratios = ", ".join(f"{n} {100 * per[n]['marginal_sd_ratio']:.0f} %" for n in inert)
        sentences.append(f"{' and '.join(inert) if len(inert) <= 2 else ', '.join(inert)} "
                         f"{'is' if len(inert) == 1 else 'are'} inert over the box (ST below {INERT_ST}: {vals}): the "
                         f"rate hardly depends on {'it' if len(inert) == 1 else 'them'}, so the measurement cannot "
                         f"inform {'it' if len(inert) == 1 else 'them'}; posterior sd as a share of the prior's: "
                         f"{ratios}.")
    # principal axes
    ratio = axes.ratio
    det = [k for k in range(len(names)) if ratio[k] < DETERMINED_RATIO]
    opn = [k for k in range(len(names)) if ratio[k] >= OPEN_RATIO]
    d = len(names)
    if det:
        axes_txt = "; ".join(f"{axes.composition(k)} (sd {100 * ratio[k]:.0f} % of the prior's)" for k in det)
        txt = (f"Of the {d} directions of the unit box the measurement determines {len(det)}: {axes_txt}")
    else:
        txt = (f"No direction of the unit box is determined (every principal sd is at least {DETERMINED_RATIO:g} of "
               f"the prior's)")
    if opn:
        lo, hi = 100 * min(ratio[k] for k in opn), 100 * max(ratio[k] for k in opn)
        rng = f"{lo:.0f} %" if round(lo) == round(hi) else f"{lo:.0f}-{hi:.0f} %"
        txt += f"; {len(opn)} keep {rng} of the prior sd (left open)"
        deg = [g for g in axes.groups() if len(g) > 1 and all(k in opn for k in g)]
        if deg:
            txt += (" and are nearly equal in length, so only the subspace they span is meaningful, not the "
                    "individual directions")
    sentences.append(txt + " (coordinates u = (theta - low) / (high - low)).")
    for pc in profiles:
        sentences.append("Profile " + pc.summary() + ".")
    if extra_observables:
        sentences.append(f"The posterior also used the observable(s) {', '.join(extra_observables)}; the Sobol' "
                         f"indices and profiles are of the rate alone.")
    return {"parameters": per,
            "determined": [n for n in by_st if per[n]["class"] == "determined"],
            "partly_constrained": [n for n in by_st if per[n]["class"] == "partly constrained"],
            "left_open": [n for n in by_st if per[n]["class"].startswith("open") or per[n]["class"] == "inert"],
            "on_a_ridge": [n for n in by_st if per[n]["class"] == "open, on a ridge"],
            "inert": inert,
            "determined_axes": [axes.composition(k) for k in det],
            "statement": " ".join(sentences), "sentences": sentences,
            "thresholds": {"inert_ST_below": INERT_ST, "determined_sd_ratio_below": DETERMINED_RATIO,
                           "open_sd_ratio_at_least": OPEN_RATIO,
                           "ridge_conditional_sd_ratio_below": RIDGE_CONDITIONAL_RATIO,
                           "trade_off_abs_correlation_from": RIDGE_CORRELATION,
                           "sd_ratio": "posterior sd / prior sd in the unit box (marginal, or along a principal axis)"}}


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _clean(o: Any) -> Any:
    """NaN / inf -> None so the JSON is standard."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def analyse_posterior(posterior_path: str | Path, out_dir: str | Path, *, n_base: int = 8192, seed: int = 0,
                      n_x: int = 81, n_y: int = 401, k: float = 2.0, pairs: list[tuple[str, str]] | None = None,
                      figures: bool = True, log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Sensitivity and ridge analysis of a posterior file; writes ``out_dir/analysis.json`` (+ figures) and
    returns the same dict (with ``files``: what was written).

    ``n_base``: Sobol' base sample (``n_base (d + 2)`` surrogate evaluations); ``seed`` seeds it. ``n_x`` /
    ``n_y``: profile grid in x / scan in y; ``k``: band half-width in combined sd. ``pairs``: (x, y) profile
    pairs; default: x = the largest total index, y = each other parameter in order of its total index.
    """
    from bayescal.posterior import load_posterior
    from bayescal.ridge import correlations, principal_axes, profile_curve
    from bayescal.sensitivity import surrogate_sobol

    log = log or (lambda s: None)
    t0 = time.perf_counter()
    posterior_path = Path(posterior_path)
    bundle = load_posterior(posterior_path)
    idata, exp, sur = bundle.idata, bundle.experiment, bundle.surrogate
    a = idata.posterior.attrs
    names = exp.names
    lows, highs = exp.lows, exp.highs
    units = [p.unit for p in exp.parameters]
    labels = json.loads(a.get("labels", json.dumps([p.axis_label for p in exp.parameters])))
    measured = float(a.get("measurement_rate_kg_s", exp.measurement.rate_kg_s))
    sigma = float(a.get("measurement_sigma_kg_s", exp.measurement.sigma_eff_kg_s))
    factor = float(a.get("correction_factor", exp.correction.factor))
    rel_sigma = float(a.get("correction_sigma", exp.correction.sigma))
    extra_obs = [o["name"] for o in json.loads(a.get("observables", "[]"))]
    flat = bundle.draws
    prior = (np.column_stack([np.asarray(idata.prior[n].values, dtype=float).ravel() for n in names])
             if "prior" in idata.groups() else None)
    log(f"analysing {posterior_path}: {flat.shape[0]} posterior draws of {', '.join(names)}")

    t = time.perf_counter()
    sobol = surrogate_sobol(sur, exp, n_base=n_base, seed=seed)
    log(sobol.table())
    sobol_s = time.perf_counter() - t
    corr = correlations(flat, names)
    axes = principal_axes(flat, lows, highs, names, prior_draws=prior)
    median = np.median(flat, axis=0)
    rate = _rate_fn(sur, factor, rel_sigma)
    if pairs is None:
        order = sobol.order()
        pairs = [(names[order[0]], names[j]) for j in order[1:]]
    for x_name, y_name in pairs:
        for nm in (x_name, y_name):
            if nm not in names:
                raise BayescalError(f"profile pair: unknown parameter {nm!r} (known: {', '.join(names)})")
    t = time.perf_counter()
    profiles = [profile_curve(rate, lows, highs, names, x_name, y_name, median, measured, sigma, n_x=n_x, n_y=n_y,
                              k=k) for x_name, y_name in pairs]
    profile_s = time.perf_counter() - t
    verdict = _verdict(names, units, sobol, axes, corr, profiles, flat, extra_obs)

    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BayescalError(f"--out {out_dir}: cannot create folder ({e.strerror})") from None
    result: dict[str, Any] = {
        "posterior": str(posterior_path), "surrogate": str(posterior_path.with_suffix(".surrogate.joblib")), "surrogate_description": sur.describe(),
        "experiment": exp.name, "parameters": names, "labels": labels, "units": units,
        "bounds_low": lows.tolist(), "bounds_high": highs.tolist(),
        "measurement": {"rate_kg_s": measured, "sigma_kg_s": sigma, "correction_factor": factor,
                        "correction_sigma": rel_sigma},
        "converged": bool(int(a.get("converged", 0))), "n_draws": int(flat.shape[0]),
        "posterior_median": {n: float(v) for n, v in zip(names, median)},
        "references": json.loads(a.get("references", "[]")),
        "sobol": sobol.as_dict(),
        "correlations": corr,
        "principal_axes": axes.as_dict(),
        "profiles": [pc.as_dict() for pc in profiles],
        "verdict": verdict,
        "settings": {"n_base": sobol.n_base, "seed": seed, "n_x": n_x, "n_y": n_y, "k_sd": k,
                     "profile_others_at": "posterior median"},
        "timing_s": {"sobol": sobol_s, "profiles": profile_s},
        "bayescal_version": __version__,
    }
    files: list[Path] = []
    if figures:
        from bayescal.plots import ridge_plot, sobol_plot

        files += sobol_plot(result, out_dir)
        files += ridge_plot(result, out_dir, draws=flat)
    result["timing_s"]["total"] = time.perf_counter() - t0
    jpath = out_dir / "analysis.json"
    result["files"] = [str(p) for p in [jpath, *files]]
    tmp = jpath.with_name(jpath.name + ".tmp")
    tmp.write_text(json.dumps(_clean(result), indent=2, default=_json_default) + "\n")
    tmp.replace(jpath)
    return result
