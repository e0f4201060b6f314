"""What the measured rate determines and what it leaves open: ``bayescal analyse posterior.nc --out DIR``.

:func:`analyse_posterior` reads a posterior file written by ``bayescal fit`` and the rate surrogate saved
beside it (``<stem>.surrogate.json``) and puts together

* each parameter's **effect at the measurement's scale** (:func:`bayescal.diagnostics.sensitivity.parameter_effects`): the
  range of the corrected model rate ``f mu`` as the parameter sweeps its box with the others held at posterior
  draws, in units of the likelihood's sigma_meas (median and 90 % range over draws). The measurement, its
  sigma and the correction factor are those of the experiment stored in the posterior file, i.e. the ones its
  likelihood was built from (the file's own attributes are checked against them). With paired runs in
  ``[correction]`` the factor is the ratio model's f(theta) at each swept point, and the Sobol' indices below
  are of the corrected mean f(theta) mu(theta);
* Sobol' S1 / ST of the surrogate mean rate (:mod:`bayescal.diagnostics.sensitivity`) over the **prior box** (which
  parameters the rate depends on at all) and over the **bounding box of the posterior's central 95 %**
  (how its variance splits where the posterior lives; inputs uniform there, see the module for why not the
  posterior itself), each with the rate's sd and each parameter's share of it in sigma_meas;
* the shape of the posterior (:mod:`bayescal.diagnostics.ridge`): correlations, principal axes in the unit box against the
  prior, per-parameter marginal and conditional widths, and each parameter's sd at fixed value of its most
  correlated partner (:func:`bayescal.diagnostics.ridge.conditional_spread`): how much of its width is the partner's
  spread projected through the ridge;
* profile curves: for the parameter with the largest prior-box total index as x and each other parameter as
  y, the y that reproduces the measured rate as a function of x (the others at the posterior median), with
  the ``k``-sd band;
* a verdict per parameter in the vocabulary of :mod:`bayescal.diagnostics.verdict` (determined / inert / confounded /
  weak), each sentence quoting its numbers and the threshold it was judged by; the thresholds are written
  into the output (``verdict.thresholds``) so that ``bayescal report`` judges by the same ones.

Everything goes to ``DIR/analysis.json`` and, for reading, ``DIR/analysis.md``; the figures (``effect``,
``sobol``, ``ridge``; PNG and PDF) beside them.

"Rate" above is the experiment's measured quantity: the texts name it by
:func:`bayescal.experiment.observables.quantity_label` in its unit (a heap experiment's "heap angle" in deg;
the JSON keys keep their ``rate`` / ``_kg_s`` names, as the campaign store's columns do). On one experiment's
file of a joint posterior (:func:`bayescal.joint.posterior.member_partners`) the posterior's shape is the
joint one: a parameter determined although this measurement hardly moves with it
(:func:`bayescal.diagnostics.verdict.determined_elsewhere`) is said to be determined by the other
experiments, named.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dem import atomic

from bayescal import __version__
from bayescal.errors import BayescalError
from bayescal.diagnostics.verdict import (CONFOUNDED, DETERMINED, INERT, WEAK, Thresholds, classify,
                                         determined_elsewhere, determined_only_given, on_ridge, reported_as)


def _rate_fn(surrogate: Any, correction: Any) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Corrected model rate f mu and its model sd sqrt((f sigma_GP)^2 + (s_f f mu)^2), the rate term of
    :meth:`bayescal.inference.likelihood.PosteriorModel.rate` (built here directly so that a posterior with further
    observables does not need their surrogates); f, s_f the constant factor, or the ratio model's at each row."""

    from bayescal.inference.likelihood import correction_at, corrected_rate

    def fn(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        theta = np.atleast_2d(theta)
        mu, sd = surrogate.predict(theta, return_std=True)
        if hasattr(correction, "predict"):
            return corrected_rate(mu, sd, *correction_at(correction, theta))
        return corrected_rate(mu, sd, correction.factor, correction.sigma)

    return fn


class _CorrectedMean:
    """The corrected mean rate f(theta) mu(theta) of a surrogate and a ratio correction, as a surrogate-like
    ``predict(X)``: with a parameter-dependent factor the effects and Sobol' indices are of this (factor 1)."""

    def __init__(self, surrogate: Any, correction: Any):
        self.surrogate, self.correction = surrogate, correction

    def predict(self, X: Any) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return self.correction.predict(X)[0] * np.asarray(self.surrogate.predict(X), dtype=float)


def _fmt(v: float, unit: str = "") -> str:
    s = f"{v:.0f}" if abs(v) >= 1000 else f"{v:.3g}"
    return f"{s} {unit}" if unit and unit not in ("-", "1") else s


def _sig(v: float) -> str:
    """An effect in sigma_meas: no decimals from 10 on, one from 1 on, else two significant digits."""
    return f"{v:.0f}" if abs(v) >= 10 else f"{v:.1f}" if abs(v) >= 1 else f"{v:.2g}"


def _share(v: float, threshold: float) -> str:
    """A share in per cent, with a decimal where rounding would hide which side of the threshold it is on."""
    return f"{100 * v:.1f} %" if round(100 * v) == round(100 * threshold) else f"{100 * v:.0f} %"


def _at_given_text(sp: dict[str, Any], given: str, unit: str) -> str:
    """``name`` at the two values of ``given`` (:func:`bayescal.diagnostics.ridge.interval_at_given`)."""
    return ", ".join(f"{_fmt(a['median'], unit)} (90 % {_fmt(a['posterior_90'][0])} to "
                     f"{_fmt(a['posterior_90'][1], unit)}) at {given} {a['given_value']:g}"
                     for a in sp.get("at_given_values") or [])


def _only_given_sentence(n: str, v: dict[str, Any], per: dict[str, dict[str, Any]], unit: str,
                         th: Thresholds) -> str:
    """The qualified verdict, with the numbers and thresholds of
    :func:`bayescal.diagnostics.verdict.determined_only_given`."""
    pn, sp = v["only_given"], v["at_fixed_partner"]
    share = sp["share_of_variance_from_given"]
    return (f"{n} is determined only given {pn}: at fixed {pn} its sd is ±{_fmt(sp['conditional_sd'], unit)}, "
            f"{sp['conditional_sd_ratio']:.2f} of the prior sd (below {th.determined_sd_ratio:g}); "
            f"{_share(share, th.mostly_share)} of its posterior variance (at least {100 * th.mostly_share:.0f} %) "
            f"comes from where {pn} lies, and {pn} is not determined itself (posterior sd "
            f"{per[pn]['marginal_sd_ratio']:.2f} of the prior's, not below {th.determined_sd_ratio:g}), so that "
            f"spread is {pn}'s prior box: {_at_given_text(sp, pn, unit)}. Its marginal sd ratio "
            f"({v['marginal_sd_ratio']:.2f}, class {v['class']}) depends on {pn}'s box and its own.")


def _not_only_given(n: str, v: dict[str, Any], per: dict[str, dict[str, Any]], th: Thresholds) -> str:
    """For a determined parameter not qualified: which condition of determined_only_given fails."""
    pn, sp = v.get("most_correlated_with"), v.get("at_fixed_partner") or {}
    if v.get("only_given") or pn not in per or not sp:
        return ""
    cr, share = sp.get("conditional_sd_ratio"), sp.get("share_of_variance_from_given")
    if isinstance(share, (int, float)) and math.isfinite(share) and share < th.mostly_share:
        why = (f"only {_share(share, th.mostly_share)} of its posterior variance comes from where {pn} lies, "
               f"below {100 * th.mostly_share:.0f} %")
    elif per[pn]["marginal_sd_ratio"] < th.determined_sd_ratio:
        why = f"{pn} is determined too (posterior sd {per[pn]['marginal_sd_ratio']:.2f} of the prior's)"
    elif isinstance(cr, (int, float)) and math.isfinite(cr) and cr >= th.determined_sd_ratio:
        why = f"at fixed {pn} its sd is {cr:.2f} of the prior sd, not below {th.determined_sd_ratio:g}"
    else:
        return ""
    return f"; determined on its own, not only given {pn}: {why}"


def _sobol_scaled(res: Any, factor: float, sigma: float, box: str, box_lows: Any, box_highs: Any,
                  per_theta: bool, label: str, unit: str) -> dict[str, Any]:
    """Sobol' result as a dict, plus the scale in sigma_meas: the corrected rate's sd over the box and, per
    parameter, sqrt(ST V) (the part of that sd x_i is involved in). ``per_theta``: ``res`` is already of the
    corrected rate f(theta) mu(theta) (a ratio correction; ``factor`` 1). ``label`` / ``unit``: the measured
    quantity's words and unit."""
    d = res.as_dict()
    sd = factor * math.sqrt(max(res.output_var, 0.0)) / sigma
    d["box"] = box
    d["box_low"] = [float(v) for v in box_lows]
    d["box_high"] = [float(v) for v in box_highs]
    d["corrected_rate_sd_sigma_meas"] = sd
    for i, n in enumerate(res.names):
        d["indices"][n]["ST_sd_sigma_meas"] = sd * math.sqrt(max(float(res.ST[i]), 0.0))
    d["scale_note"] = ("corrected_rate_sd_sigma_meas = f sqrt(Var of the surrogate mean over the box) / sigma_meas; "
                       "ST_sd_sigma_meas = that times sqrt(ST)")
    if per_theta:
        d["output"] = f"corrected mean {label} f(theta) mu(theta) ({unit})"
        d["scale_note"] = (f"the indices are of the corrected mean {label} f(theta) mu(theta), f the paired runs' "
                           "ratio model; corrected_rate_sd_sigma_meas = sqrt(its Var over the box) / sigma_meas; "
                           "ST_sd_sigma_meas = that times sqrt(ST)")
    return d


def _measurement(bundle: Any) -> tuple[float, float, Any]:
    """(measured rate, sigma_meas, correction) of the likelihood: from the experiment stored in the posterior
    file (the correction: its constant ``[correction]``, or the ratio model of its paired runs,
    :func:`bayescal.emulator.correction.correction_for`); the file's own attributes, where present, must
    agree."""
    from bayescal.emulator.correction import correction_for

    exp, a = bundle.experiment, bundle.idata.posterior.attrs
    correction = correction_for(exp)
    ratio = hasattr(correction, "predict")
    vals = {"measurement_rate_kg_s": exp.measurement.rate_kg_s,
            "measurement_sigma_kg_s": exp.measurement.sigma_eff_kg_s,
            **({} if ratio else {"correction_factor": exp.correction.factor,
                                 "correction_sigma": exp.correction.sigma})}
    for k, v in vals.items():
        if k in a and not math.isclose(float(a[k]), float(v), rel_tol=1e-9, abs_tol=1e-15):
            raise BayescalError(f"{bundle.path}: attribute {k} = {a[k]} disagrees with the stored experiment "
                                f"({v}); the file is inconsistent, refit it")
    if ratio and "correction_factor" in a:
        raise BayescalError(f"{bundle.path}: attribute correction_factor = {a['correction_factor']} but the stored "
                            f"experiment's correction has paired runs; the file is inconsistent, refit it")
    if ratio and "correction" in a:
        rec = json.loads(a["correction"])
        if rec.get("pairs_sha256") != correction.pairs.sha256 or rec.get("n_pairs") != correction.pairs.n:
            raise BayescalError(f"{bundle.path}: attribute correction (pairs {rec.get('pairs_file')}, sha256 "
                                f"{rec.get('pairs_sha256')}) disagrees with the stored experiment's paired runs; "
                                f"the file is inconsistent, refit it")
    return float(vals["measurement_rate_kg_s"]), float(vals["measurement_sigma_kg_s"]), correction


@dataclass
class Assessment:
    """Per parameter the numbers of the verdict and the verdict itself (:func:`assess`)."""

    names: list[str]
    parameters: dict[str, dict[str, Any]]
    effects: Any  # bayescal.diagnostics.sensitivity.EffectResult
    axes: Any  # bayescal.diagnostics.ridge.PrincipalAxes
    correlations: dict[str, Any]
    at_fixed_partner: dict[str, dict[str, Any]]
    thresholds: Thresholds

    def classes(self) -> dict[str, str]:
        return {n: v["class"] for n, v in self.parameters.items()}

    def reclassify(self, th: Thresholds) -> "Assessment":
        """The same numbers judged by other thresholds (to see where a verdict flips)."""
        per = {n: {**v, "class": classify(v["marginal_sd_ratio"], v["effect_sigma"], v["correlation"],
                                          v["conditional_sd_ratio"], th),
                   "on_a_ridge": bool(on_ridge(v["correlation"], v["conditional_sd_ratio"], th))}
               for n, v in self.parameters.items()}
        return Assessment(self.names, _qualify(per, th), self.effects, self.axes, self.correlations,
                          self.at_fixed_partner, th)


def _qualify(per: dict[str, dict[str, Any]], th: Thresholds) -> dict[str, dict[str, Any]]:
    """Each parameter's ``only_given`` (the partner it is determined only given, or None;
    :func:`bayescal.diagnostics.verdict.determined_only_given`) and ``reported_as`` (the class, or "determined
    only given NAME"), from its sd at fixed partner and the partner's own sd ratio."""
    for v in per.values():
        sp, pn = v.get("at_fixed_partner") or {}, v.get("most_correlated_with")
        ok = pn in per and determined_only_given(sp.get("conditional_sd_ratio"), sp.get("share_of_variance_from_given"),
                                                 per[pn]["marginal_sd_ratio"], th)
        v["only_given"] = pn if ok else None
        v["reported_as"] = reported_as(v["class"], v["only_given"])
    return per


def assess(rate_fn: Callable[[np.ndarray], np.ndarray], draws: Any, lows: Any, highs: Any, names: list[str],
           sigma_meas_kg_s: float, *, factor: float = 1.0, prior_draws: Any = None,
           thresholds: Thresholds | None = None, n_effect_draws: int = 400, n_effect_grid: int = 33,
           seed: int = 0, effects: Any = None) -> Assessment:
    """The verdict of each parameter from posterior ``draws`` (n, d) and a model of the *uncorrected* rate
    ``rate_fn(X) -> mu`` (times ``factor``): its effect over its box in sigma_meas
    (:func:`bayescal.diagnostics.sensitivity.parameter_effects`, unless ``effects`` is given), marginal and conditional sd
    against the prior's (``prior_draws``, else uniform over the box), its most correlated partner and its sd at
    fixed partner, and the class by :func:`bayescal.diagnostics.verdict.classify`."""
    from bayescal.diagnostics.ridge import conditional_spread, correlations, interval_at_given, principal_axes
    from bayescal.diagnostics.sensitivity import parameter_effects

    th = thresholds or Thresholds()
    names = list(names)
    lows, highs = np.asarray(lows, dtype=float), np.asarray(highs, dtype=float)
    flat = np.asarray(draws, dtype=float)
    if effects is None:
        effects = parameter_effects(rate_fn, flat, lows, highs, names, sigma_meas_kg_s, factor=factor,
                                    n_draws=n_effect_draws, n_grid=n_effect_grid, seed=seed)
    corr = correlations(flat, names)
    axes = principal_axes(flat, lows, highs, names, prior_draws=prior_draws)
    cons = axes.parameter_constraints()
    P = np.asarray(corr["pearson"], dtype=float)
    eff = effects.per_parameter()
    per: dict[str, dict[str, Any]] = {}
    spreads: dict[str, dict[str, Any]] = {}
    for i, n in enumerate(names):
        c = cons[n]
        ratio, cond = c["marginal_sd_ratio"], c["conditional_sd_ratio"]
        prior_sd = float(c["prior_sd_unit"] * (highs[i] - lows[i]))
        others = [j for j in range(len(names)) if j != i and np.isfinite(P[i, j])]
        partner = max(others, key=lambda j: abs(P[i, j])) if others else None
        r = None if partner is None else float(P[i, partner])
        if partner is not None:
            spreads[n] = conditional_spread(flat, names, n, names[partner], prior_sd=prior_sd).as_dict()
            spreads[n]["at_given_values"] = interval_at_given(flat, names, n, names[partner])
        e = eff[n]
        q05, q50, q95 = (float(v) for v in np.quantile(flat[:, i], [0.05, 0.5, 0.95]))
        per[n] = {"class": classify(ratio, e["effect_sigma"], r, cond, th), "effect_sigma": e["effect_sigma"],
                  "effect_sigma_90": e["effect_sigma_90"], "effect_kg_s": e["effect_kg_s"],
                  "marginal_sd_ratio": ratio, "conditional_sd_ratio": cond, "on_a_ridge": bool(on_ridge(r, cond, th)),
                  "posterior_sd": float(np.std(flat[:, i], ddof=1)), "prior_sd": prior_sd,
                  "posterior_median": q50, "posterior_90": [q05, q95],
                  "most_correlated_with": None if partner is None else names[partner], "correlation": r,
                  "at_fixed_partner": spreads.get(n)}
    return Assessment(names=names, parameters=_qualify(per, th), effects=effects, axes=axes, correlations=corr,
                      at_fixed_partner=spreads, thresholds=th)


def _elsewhere_source(partners: list[str] | None, extra_observables: list[str]) -> str:
    """Where a parameter's narrowing comes from when this measurement cannot tell its values apart
    (:func:`bayescal.diagnostics.verdict.determined_elsewhere`): the other experiments of a joint posterior,
    the further observables, else the prior."""
    src = []
    if partners is not None:
        others = ", ".join(partners) or "not recorded in the file"
        src.append(f"the posterior is a joint one, so the narrowing comes from its other experiments ({others})")
    if extra_observables:
        src.append(f"{'and' if src else 'it comes from'} the further observable(s) {', '.join(extra_observables)} "
                   f"the posterior also used")
    return (" ".join(src) if src else "this posterior has no other experiment and no further observable, so the "
                                      "narrowing is the prior's, not the data's")


def _verdict(names: list[str], units: list[str], lows: np.ndarray, highs: np.ndarray, sob_prior: dict,
             sob_post: dict, ass: Assessment, profiles: list[Any], extra_observables: list[str], label: str,
             partners: list[str] | None) -> dict[str, Any]:
    """Phrase the assessment; every sentence quotes the numbers it rests on and the threshold it was judged
    by. ``label``: the measured quantity's words (``quantity_label``); ``partners``: the other experiments
    when the file is one experiment's of a joint posterior (``member_partners``), else None."""
    th, effects, axes = ass.thresholds, ass.effects, ass.axes
    sobol_prior, sobol_post = sob_prior["indices"], sob_post["indices"]
    per = {n: {**v, "ST": sobol_prior[n]["ST"], "ST_conf": sobol_prior[n]["ST_conf"], "S1": sobol_prior[n]["S1"],
               "ST_posterior_box": sobol_post[n]["ST"], "S1_posterior_box": sobol_post[n]["S1"]}
           for n, v in ass.parameters.items()}
    sentences: list[str] = []
    by_effect = sorted(names, key=lambda n: -per[n]["effect_sigma"])
    m = effects.n_draws
    for n in by_effect:
        v, i = per[n], names.index(n)
        u = units[i]
        e5, e95 = v["effect_sigma_90"]
        eff_txt = (f"sweeping it over its box ({_fmt(lows[i])} to {_fmt(highs[i], u)}) with the others at {m} "
                   f"posterior draws moves the corrected {label} by {_sig(v['effect_sigma'])} σ_meas (median; 90 % of "
                   f"the draws {_sig(e5)} to {_sig(e95)})")
        ratio_txt = f"posterior sd {v['marginal_sd_ratio']:.2f} of the prior's"
        ratio_is = f"posterior sd is {v['marginal_sd_ratio']:.2f} of the prior's"
        ci = f"90 % interval {_fmt(v['posterior_90'][0])} to {_fmt(v['posterior_90'][1], u)}"
        r, pn, cond = v["correlation"], v["most_correlated_with"], v["conditional_sd_ratio"]
        if v.get("only_given"):
            sentences.append(_only_given_sentence(n, v, per, u, th))
        v["determined_elsewhere"] = determined_elsewhere(v["class"], v["effect_sigma"], th)
        if v["determined_elsewhere"]:
            sentences.append(f"{n} is determined, but not by this measurement: {ratio_is}, below "
                             f"{th.determined_sd_ratio:g} ({ci}), yet {eff_txt}, below {th.inert_effect_sigma:g} "
                             f"σ_meas, so the measured {label} cannot tell its values apart; "
                             f"{_elsewhere_source(partners, extra_observables)}.")
        elif v["class"] == DETERMINED:
            sentences.append(f"{n} is determined: {ratio_is}, below {th.determined_sd_ratio:g} ({ci}); "
                             f"{eff_txt}{_not_only_given(n, v, per, th)}.")
        elif v["class"] == INERT:
            sentences.append(f"{n} is inert: {eff_txt}, below {th.inert_effect_sigma:g} σ_meas, so the measurement "
                             f"cannot tell its values apart ({ratio_txt}, not below {th.determined_sd_ratio:g}).")
        elif v["class"] == CONFOUNDED:
            why = []
            if r is not None and abs(r) >= th.trade_off_corr:
                why.append(f"posterior correlation {r:+.2f} with {pn}, |r| at least {th.trade_off_corr:g}")
            if cond is not None and math.isfinite(cond) and cond < th.ridge_conditional_ratio:
                why.append(f"conditional sd given the others {cond:.2f} of the prior's, below "
                           f"{th.ridge_conditional_ratio:g}")
            sentences.append(f"{n} is confounded, not inert: {eff_txt}, at least {th.inert_effect_sigma:g} σ_meas, "
                             f"yet its {ratio_is} (not below {th.determined_sd_ratio:g}), because another "
                             f"parameter makes up for it along a ridge ({'; '.join(why)}).")
        elif v["class"] == WEAK:
            rtxt = (f"largest |correlation| {abs(r):.2f}, with {pn}, below {th.trade_off_corr:g}" if r is not None
                    else "no other parameter")
            ctxt = (f"; conditional sd given the others {cond:.2f} of the prior's, not below "
                    f"{th.ridge_conditional_ratio:g}" if cond is not None and math.isfinite(cond) else "")
            sentences.append(f"{n} is weak: {eff_txt}, at least {th.inert_effect_sigma:g} σ_meas, but too little for "
                             f"the measurement to narrow it ({ratio_txt}, not below {th.determined_sd_ratio:g}) and "
                             f"it lies on no ridge ({rtxt}{ctxt}).")
    # how much of a width is the partner's spread projected through the ridge
    for n in by_effect:
        v, i = per[n], names.index(n)
        sp, pn, r = v["at_fixed_partner"], v["most_correlated_with"], v["correlation"]
        if sp is None or r is None or abs(r) < th.trade_off_corr:
            continue
        u = units[i]
        share = sp["share_of_variance_from_given"]
        cr = sp.get("conditional_sd_ratio")
        pbox = (f"{pn}'s prior box" if per[pn]["marginal_sd_ratio"] >= th.determined_sd_ratio
                else f"{pn}'s posterior spread")
        a, b = sp["conditional_mean_range"]
        csd = _fmt(sp["conditional_sd"], u)
        if cr is not None and cr < th.determined_sd_ratio:
            txt = (f"{n} is determined given {pn} to ±{csd} (its sd at fixed {pn}, {cr:.2f} of the prior sd, below "
                   f"{th.determined_sd_ratio:g})")
        else:
            txt = (f"{n} is not determined even at fixed {pn} (sd ±{csd} there, {cr:.2f} of the prior sd, not below "
                   f"{th.determined_sd_ratio:g})")
        txt += f"; its marginal ±{_fmt(sp['marginal_sd'], u)} "
        if math.isfinite(share) and share >= th.mostly_share:
            txt += (f"is mostly {pbox} projected through the ridge: {_share(share, th.mostly_share)} of its "
                    f"posterior variance (at least {100 * th.mostly_share:.0f} %) comes from where {pn} lies")
        else:
            s_txt = _share(share, th.mostly_share) if math.isfinite(share) else "an unknown share"
            txt += (f"owes only {s_txt} of its posterior variance (below {100 * th.mostly_share:.0f} %) to where "
                    f"{pn} lies; the rest is width left at fixed {pn}")
        txt += f" (along the ridge {n}'s mean at fixed {pn} runs from {_fmt(a)} to {_fmt(b, u)})."
        sentences.append(txt)
    # Sobol' at the two scales
    order = list(sob_prior["ranking_by_ST"])
    prior_list = ", ".join(f"{n} {sobol_prior[n]['ST']:.3f} ({_sig(sobol_prior[n]['ST_sd_sigma_meas'])} σ_meas)"
                           for n in order)
    post_list = ", ".join(f"{n} {sobol_post[n]['ST']:.3f} ({_sig(sobol_post[n]['ST_sd_sigma_meas'])} σ_meas)"
                          for n in order)
    sd_prior, sd_post = (_sig(d["corrected_rate_sd_sigma_meas"]) for d in (sob_prior, sob_post))
    sentences.append(f"Sobol' total indices of the {label} over the prior box, where the corrected {label}'s sd "
                     f"is {sd_prior} σ_meas (each index with sqrt(ST) times that sd): {prior_list}; over the bounding "
                     f"box of the posterior's central 95 %, where that sd is {sd_post} σ_meas: {post_list}. A small "
                     f"share of the prior-box variance can still be several σ_meas; the verdicts rest on the effects, "
                     f"not on these shares.")
    # principal axes
    ratio = axes.ratio
    det = [k for k in range(len(names)) if ratio[k] < th.determined_sd_ratio]
    d = len(names)
    if det:
        axes_txt = "; ".join(f"{axes.composition(k)} (sd {ratio[k]:.2f} of the prior's)" for k in det)
        who = "measurement" if partners is None else "joint posterior"
        txt = (f"Of the {d} directions of the unit box the {who} determines {len(det)} (sd below "
               f"{th.determined_sd_ratio:g} of the prior's): {axes_txt}")
    else:
        txt = (f"No direction of the unit box is determined (every principal sd is at least "
               f"{th.determined_sd_ratio:g} of the prior's)")
    rest = [k for k in range(d) if k not in det]
    if rest:
        lo, hi = min(ratio[k] for k in rest), max(ratio[k] for k in rest)
        rng = f"{lo:.2f}" if round(lo, 2) == round(hi, 2) else f"{lo:.2f} to {hi:.2f}"
        txt += f"; the other {len(rest)} keep {rng} of the prior sd"
        deg = [g for g in axes.groups() if len(g) > 1 and all(k in rest for k in g)]
        if deg:
            txt += (" and some are nearly equal in length, so only the subspace they span is meaningful, not the "
                    "individual directions")
    sentences.append(txt + " (coordinates u = (theta - low) / (high - low)).")
    for pc in profiles:
        sentences.append("Profile " + pc.summary() + ".")
    if extra_observables:
        sentences.append(f"The posterior also used the observable(s) {', '.join(extra_observables)}; the effects, "
                         f"Sobol' indices and profiles are of the {label} alone.")
    return {"parameters": per,
            **{k: [n for n in by_effect if per[n]["class"] == c]
               for k, c in (("determined", DETERMINED), ("confounded", CONFOUNDED), ("weak", WEAK),
                            ("inert", INERT))},
            "determined_axes": [axes.composition(k) for k in det],
            "statement": " ".join(sentences), "sentences": sentences,
            "thresholds": th.as_dict(label), "rules": th.rules_text(label)}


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
                      figures: Callable[[dict, Path, np.ndarray], list[Path]] | None = None, log: Callable[[str], None] | None = None, n_effect_draws: int = 400,
                      n_effect_grid: int = 33, posterior_level: float = 0.95,
                      thresholds: Thresholds | None = None) -> dict[str, Any]:
    """Sensitivity and ridge analysis of a posterior file; writes ``out_dir/analysis.json`` and
    ``analysis.md`` (+ figures) and returns the same dict (with ``files``: what was written).

    ``n_base``: Sobol' base sample (``n_base (d + 2)`` surrogate evaluations per box); ``seed`` seeds it and
    the choice of draws for the effects. ``n_effect_draws`` / ``n_effect_grid``: posterior draws and sweep
    points per parameter of the effects. ``posterior_level``: the central region whose bounding box the second
    Sobol' analysis uses. ``n_x`` / ``n_y``: profile grid in x / scan in y; ``k``: band half-width in combined
    sd. ``pairs``: (x, y) profile pairs; default: x = the largest prior-box total index, y = each other
    parameter in order of its total index. ``thresholds``: the verdict's rules (default
    :class:`bayescal.diagnostics.verdict.Thresholds`).
    """
    from bayescal.emulator.correction import correction_record, correction_text
    from bayescal.experiment.observables import quantity_label
    from bayescal.inference.netcdf import load_posterior
    from bayescal.joint.posterior import member_partners
    from bayescal.diagnostics.ridge import profile_curve
    from bayescal.diagnostics.sensitivity import posterior_box, surrogate_effects, surrogate_sobol

    th = thresholds or Thresholds()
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
    measured, sigma, correction = _measurement(bundle)
    quantity, unit = exp.measurement.quantity, exp.measurement.unit
    label = quantity_label(quantity)
    partners = member_partners(a)
    per_theta = hasattr(correction, "predict")  # paired runs: f(theta), folded into the rate the effects see
    if per_theta:
        factor, rel_sigma, mean_model = 1.0, None, _CorrectedMean(sur, correction)
        record = correction_record(correction)
        corr_txt = "correction " + correction_text(record)
    else:
        factor, rel_sigma, mean_model = float(correction.factor), float(correction.sigma), sur
        corr_txt = f"correction factor {factor:g}"
    extra_obs = [o["name"] for o in json.loads(a.get("observables", "[]"))]
    flat = bundle.draws
    prior = (np.column_stack([np.asarray(idata.prior[n].values, dtype=float).ravel() for n in names])
             if "prior" in idata.groups() else None)
    log(f"analysing {posterior_path}: {flat.shape[0]} posterior draws of {', '.join(names)}; sigma_meas "
        f"{sigma:g} {unit}, {corr_txt}")

    t = time.perf_counter()
    effects = surrogate_effects(mean_model, exp, flat, sigma, factor, n_draws=n_effect_draws, n_grid=n_effect_grid,
                                seed=seed)
    log(effects.table())
    effect_s = time.perf_counter() - t
    t = time.perf_counter()
    sobol = surrogate_sobol(mean_model, exp, n_base=n_base, seed=seed)
    log("prior box: " + sobol.table())
    plo, phi = posterior_box(flat, lows, highs, posterior_level)
    sobol_p = surrogate_sobol(mean_model, exp, lows=plo, highs=phi, n_base=n_base, seed=seed)
    sobol_p.note = (f"inputs uniform and independent over the bounding box of the posterior's central "
                    f"{100 * posterior_level:g} % (per parameter the {50 * (1 - posterior_level):g} and "
                    f"{50 * (1 + posterior_level):g} % quantiles of the draws); not the posterior itself, whose "
                    f"draws are correlated along a ridge (a Saltelli scheme needs independent inputs over a box): "
                    f"the indices split the {label}'s variance over the region the posterior occupies")
    log("posterior box: " + sobol_p.table())
    sobol_s = time.perf_counter() - t
    sob_prior = _sobol_scaled(sobol, factor, sigma, "prior", lows, highs, per_theta, label, unit)
    sob_post = _sobol_scaled(sobol_p, factor, sigma, f"posterior central {100 * posterior_level:g} % bounding box",
                             plo, phi, per_theta, label, unit)
    ass = assess(mean_model.predict, flat, lows, highs, names, sigma, factor=factor, prior_draws=prior,
                 thresholds=th, effects=effects)
    median = np.median(flat, axis=0)
    rate = _rate_fn(sur, correction)
    if pairs is None:
        order = sobol.order()
        pairs = [(names[order[0]], names[j]) for j in order[1:]]
    for x_name, y_name in pairs:
        for nm in (x_name, y_name):
            if nm not in names:
                raise BayescalError(f"profile pair: unknown parameter {nm!r} (known: {', '.join(names)})")
    t = time.perf_counter()
    profiles = [profile_curve(rate, lows, highs, names, x_name, y_name, median, measured, sigma, n_x=n_x, n_y=n_y,
                              k=k, quantity_label=label) for x_name, y_name in pairs]
    profile_s = time.perf_counter() - t
    verdict = _verdict(names, units, lows, highs, sob_prior, sob_post, ass, profiles, extra_obs, label, partners)

    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BayescalError(f"--out {out_dir}: cannot create folder ({e.strerror})") from None
    result: dict[str, Any] = {
        "posterior": str(posterior_path), "surrogate": str(posterior_path.with_suffix(".surrogate.json")),
        "surrogate_description": sur.describe(quantity=label, unit=f" {unit}"),
        "experiment": exp.name, "parameters": names, "labels": labels, "units": units,
        "bounds_low": lows.tolist(), "bounds_high": highs.tolist(),
        # rate_kg_s / sigma_kg_s hold the measured quantity's value and sigma in `unit` (deg for a heap angle)
        "measurement": {"rate_kg_s": measured, "sigma_kg_s": sigma, "quantity": quantity, "label": label,
                        "unit": unit,
                        # the constant factor as always; a ratio model's record where it depends on the parameters
                        **({"correction": record} if per_theta else
                           {"correction_factor": factor, "correction_sigma": rel_sigma}),
                        "source": "the experiment stored in the posterior file (the likelihood's), checked against "
                                  "the file's attributes"},
        "joint_partners": partners,  # the other experiments of the joint posterior; None: a single experiment's
        "converged": bool(int(a.get("converged", 0))), "n_draws": int(flat.shape[0]),
        "posterior_median": {n: float(v) for n, v in zip(names, median)},
        "references": json.loads(a.get("references", "[]")),
        "effects": _effects_dict(effects, per_theta),
        "sobol": sob_prior,
        "sobol_posterior": sob_post,
        "correlations": ass.correlations,
        "principal_axes": ass.axes.as_dict(),
        "at_fixed_partner": ass.at_fixed_partner,
        "profiles": [pc.as_dict() for pc in profiles],
        "verdict": verdict,
        "settings": {"n_base": sobol.n_base, "seed": seed, "n_x": n_x, "n_y": n_y, "k_sd": k,
                     "profile_others_at": "posterior median", "n_effect_draws": effects.n_draws,
                     "n_effect_grid": effects.n_grid, "posterior_level": posterior_level},
        "timing_s": {"effects": effect_s, "sobol": sobol_s, "profiles": profile_s},
        "bayescal_version": __version__,
    }
    # the figures are drawn by the caller's function (bayescal.reporting.plots.analysis_figures for the CLI
    # and the report): diagnostics compute, reporting draws
    files: list[Path] = list(figures(result, out_dir, flat)) if figures else []
    result["timing_s"]["total"] = time.perf_counter() - t0
    jpath, mpath = out_dir / "analysis.json", out_dir / "analysis.md"
    result["files"] = [str(p) for p in [jpath, mpath, *files]]
    atomic.write_text(jpath, json.dumps(_clean(result), indent=2, default=_json_default) + "\n")
    atomic.write_text(mpath, analysis_markdown(result, out_dir))
    return result


def _effects_dict(effects: Any, per_theta: bool) -> dict[str, Any]:
    """The effects' dict; with a ratio correction the factor is inside the swept rate, not one number."""
    d = effects.as_dict()
    if per_theta:
        d["correction_factor"] = None
        d["definition"] = d["definition"].replace(
            "(f: the correction factor, mu: the surrogate mean)",
            "(f = f(theta): the paired runs' ratio model at each swept point, mu: the surrogate mean)")
    return d


def _md_num(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, (int, float)):
        return f"{v:.0f}" if abs(v) >= 1000 else f"{v:.{digits}g}"
    return str(v)


def _md_fix(v: Any, digits: int = 2) -> str:
    return "–" if not isinstance(v, (int, float)) or not math.isfinite(v) else f"{v:.{digits}f}"


def _md_sig(v: Any) -> str:
    return "–" if not isinstance(v, (int, float)) or not math.isfinite(v) else _sig(v)


def _correction_md(record: dict[str, Any]) -> str:
    from bayescal.emulator.correction import correction_text

    return correction_text(record)


def analysis_markdown(result: dict[str, Any], out_dir: str | Path | None = None) -> str:
    """``analysis.md``: the verdict sentences and the tables behind them, from an :func:`analyse_posterior`
    result (or its analysis.json); figure links relative to ``out_dir``."""
    names, units = result["parameters"], result["units"]
    m, V = result["measurement"], result["verdict"]
    per, eff = V["parameters"], result["effects"]
    sp, so = result["sobol"], result["sobol_posterior"]
    label = m["label"]
    joint = ("" if result["joint_partners"] is None else
             f"one experiment's file of a joint posterior with {', '.join(result['joint_partners']) or 'others'}, ")
    L = [f"# What the measured {label} determines: {result['experiment']}", "",
         f"Posterior `{result['posterior']}` ({joint}{result['n_draws']} draws, "
         f"{'converged' if result.get('converged') else 'NOT converged'}); measured "
         f"{_md_num(m['rate_kg_s'])} ± {_md_num(m['sigma_kg_s'])} {m['unit']} (σ_meas of the likelihood), correction "
         + (f"factor f = {_md_num(m['correction_factor'], 4)} ± {_md_num(100 * m['correction_sigma'], 3)} %. "
            if "correction" not in m else _correction_md(m["correction"]) + ". ")
         + f"bayescal {result.get('bayescal_version', '?')}.", "", "## Verdict", ""]
    L += [f"- {s}" for s in V["sentences"]]
    L += ["", "## Per parameter", "",
          "| parameter | verdict | effect (σ_meas, median) | effect 90 % of draws | posterior sd / prior sd | "
          "conditional sd / prior sd (others fixed) | most correlated with | r | sd at fixed partner | "
          "marginal sd | share of variance from partner | ST prior box | ST posterior box |",
          "|---|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|"]
    for i, n in enumerate(names):
        p, u = per[n], units[i]
        f = p.get("at_fixed_partner") or {}
        uu = "" if u in ("", "-", "1") else f" {u}"
        L.append(f"| {n} | {p.get('reported_as', p['class'])} | {_md_sig(p['effect_sigma'])} | {_md_sig(p['effect_sigma_90'][0])} – "
                 f"{_md_sig(p['effect_sigma_90'][1])} | {_md_fix(p['marginal_sd_ratio'])} | "
                 f"{_md_fix(p['conditional_sd_ratio'])} | {p['most_correlated_with'] or '–'} | "
                 f"{'–' if p['correlation'] is None else format(p['correlation'], '+.2f')} | "
                 f"{_md_num(f.get('conditional_sd'))}{uu if f else ''} | {_md_num(f.get('marginal_sd'))}"
                 f"{uu if f else ''} | {_md_fix(f.get('share_of_variance_from_given'))} | "
                 f"{_md_num(p['ST'], 3)} | {_md_num(p['ST_posterior_box'], 3)} |")
    L += ["", f"Effect: {eff['definition']} ({eff['n_draws']} of {eff['n_draws_available']} draws, {eff['n_grid']} "
              f"sweep points, seed {eff['seed']}). Sd at fixed partner: "
              f"{next(iter(result['at_fixed_partner'].values()), {}).get('method', '–')}.", "",
          "## Sobol' indices at two scales", "",
          "| parameter | box (prior) | S1 | ST | ST sd (σ_meas) | box (posterior 95 %) | S1 | ST | ST sd (σ_meas) |",
          "|---|---|---:|---:|---:|---|---:|---:|---:|"]
    for i, n in enumerate(sp["ranking_by_ST"]):
        a, b = sp["indices"][n], so["indices"][n]
        L.append(f"| {n} | {_md_num(a['low'])} – {_md_num(a['high'])} | {_md_num(a['S1'], 3)} ± "
                 f"{_md_num(a['S1_conf'], 2)} | {_md_num(a['ST'], 3)} ± {_md_num(a['ST_conf'], 2)} | "
                 f"{_md_sig(a['ST_sd_sigma_meas'])} | {_md_num(b['low'])} – {_md_num(b['high'])} | "
                 f"{_md_num(b['S1'], 3)} ± {_md_num(b['S1_conf'], 2)} | {_md_num(b['ST'], 3)} ± "
                 f"{_md_num(b['ST_conf'], 2)} | {_md_sig(b['ST_sd_sigma_meas'])} |")
    L += ["", f"Corrected {label} sd over the prior box {_md_num(sp['corrected_rate_sd_sigma_meas'], 3)} σ_meas, over "
              f"the posterior box {_md_num(so['corrected_rate_sd_sigma_meas'], 3)} σ_meas ({sp['scale_note']}). "
              f"{sp['n_evaluations']} evaluations per box, seed {sp['seed']}; {sp['estimators']}. Posterior box: "
              f"{so['note']}.", "", "## Thresholds", "", V["rules"], ""]
    L += [f"- `{k}`: {v}" for k, v in V["thresholds"].items()]
    figs = [Path(f) for f in result.get("files", []) if str(f).endswith(".png")]
    if figs:
        L += ["", "## Figures", ""]
        for f in figs:
            rel = f.name if out_dir is None or f.parent == Path(out_dir) else str(f)
            L += [f"![{f.stem}]({rel})", ""]
    return "\n".join(L).rstrip() + "\n"
