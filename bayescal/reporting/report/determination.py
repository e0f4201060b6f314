"""What the measurement determines, from the numbers only: per parameter the verdict of
:mod:`bayescal.diagnostics.verdict` (:func:`determination`) and the plain-language statement with the numbers and
thresholds it rests on (:func:`statement_blocks`), naming the measured quantity as the posterior file records
it (``measurement_quantity``: the rate, or e.g. the heap angle;
:func:`bayescal.experiment.observables.quantity_label`)."""

from __future__ import annotations

import html
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bayescal.diagnostics.verdict import (CONFOUNDED, DETERMINED, INERT, NOT_DETERMINED, WEAK, Thresholds,
                                         determined_elsewhere, determined_only_given, reported_as)
from bayescal.diagnostics.verdict import classify as _classify
from bayescal.errors import BayescalError
from bayescal.experiment.observables import RATE, quantity_label
from bayescal.reporting.report.document import (Block, Bullets, Inline, Para, _plain, fmt, label_inline, pct,
                                                unit_text)


@dataclass
class ParamVerdict:
    name: str
    label: Inline
    unit: str
    low: float
    high: float
    prior_sd: float
    post_mean: float
    post_sd: float
    median: float
    lo90: float
    hi90: float
    ratio: float  # posterior sd / prior sd
    width_share: float  # 90 % interval / prior range
    verdict: str  # one of bayescal.diagnostics.verdict.CLASSES
    conditional_ratio: float = float("nan")  # sd given the others (Gaussian approximation) / prior sd
    partner: str | None = None
    partner_corr: float | None = None
    total_index: float | None = None
    effect_sigma: float | None = None  # effect over its box at the posterior, sigma_meas (from the analysis)
    effect_sigma_90: list | None = None
    at_partner: dict | None = None  # bayescal.diagnostics.ridge.ConditionalSpread.as_dict() given the partner
    only_given: str | None = None  # the partner it is determined only given (verdict.determined_only_given)

    @property
    def reported_as(self) -> str:
        return reported_as(self.verdict, self.only_given)

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("name", "unit", "prior_sd", "post_mean", "post_sd", "median", "lo90",
                                              "hi90", "ratio", "width_share", "verdict", "conditional_ratio",
                                              "partner", "partner_corr", "total_index", "effect_sigma",
                                              "effect_sigma_90", "at_partner", "only_given")} \
            | {"label": self.label.plain}


def classify(ratio: float, effect_sigma: float | None = None, corr: float | None = None,
             conditional_ratio: float | None = None, th: Thresholds = Thresholds()) -> str:
    """The verdict of :func:`bayescal.diagnostics.verdict.classify` (one set of rules for analysis and report)."""
    return _classify(ratio, effect_sigma, corr, conditional_ratio, th)


@dataclass
class Determination:
    params: list[ParamVerdict]
    corr: np.ndarray
    direction_sd: np.ndarray  # sd ratios of the posterior's principal directions (prior-standardised), ascending
    directions: np.ndarray  # columns: the directions
    names: list[str] = field(default_factory=list)
    thresholds: Thresholds = field(default_factory=Thresholds)
    uses_sobol: bool = False
    uses_effects: bool = False
    quantity_label: str = RATE  # how the statement names the measured quantity

    @property
    def n_constrained(self) -> int:
        return int(np.sum(self.direction_sd < self.thresholds.determined_sd_ratio))

    def verdicts(self) -> dict[str, str]:
        return {p.name: p.verdict for p in self.params}


def _posterior_arrays(idata: Any) -> tuple[list[str], np.ndarray, np.ndarray]:
    a = idata.posterior.attrs
    names = json.loads(a["parameter_names"])
    flat = np.column_stack([np.asarray(idata.posterior[n].values, dtype=float).ravel() for n in names])
    prior = np.column_stack([np.asarray(idata.prior[n].values, dtype=float).ravel() for n in names])
    return names, flat, prior


def determination(idata: Any, sobol: dict[str, dict] | None = None, thresholds: Thresholds | None = None,
                  effects: dict[str, dict] | None = None) -> Determination:
    """Per-parameter verdicts from the posterior and prior draws, with each parameter's effect in sigma_meas
    (``effects``: {name: {"effect_sigma": ...}}, :func:`effects_from` an analysis.json) and its Sobol total
    index when given. Without an effect a parameter that is not determined is "not determined"."""
    from bayescal.diagnostics.ridge import conditional_spread, interval_at_given

    th = thresholds or Thresholds()
    a = idata.posterior.attrs
    names, flat, prior = _posterior_arrays(idata)
    labels = json.loads(a.get("labels", "[]"))
    exp_doc = json.loads(a.get("experiment", "{}"))
    ptab = exp_doc.get("parameters", {})
    low = np.array(json.loads(a["bounds_low"]), dtype=float)
    high = np.array(json.loads(a["bounds_high"]), dtype=float)
    prior_sd = prior.std(axis=0, ddof=1)
    prior_mean = prior.mean(axis=0)
    d = len(names)
    Z = (flat - prior_mean) / np.where(prior_sd > 0, prior_sd, 1.0)  # prior-standardised: prior sd 1 each
    C = np.atleast_2d(np.cov(Z.T))
    with np.errstate(invalid="ignore", divide="ignore"):
        sd_z = np.sqrt(np.diag(C))
        corr = C / np.outer(sd_z, sd_z)
        try:
            cond = 1.0 / np.sqrt(np.diag(np.linalg.inv(C)))
        except np.linalg.LinAlgError:
            cond = np.full(d, np.nan)
    corr = np.atleast_2d(np.nan_to_num(corr))
    sobol = sobol or {}
    effects = effects or {}
    out = []
    for j, n in enumerate(names):
        x = flat[:, j]
        sd = float(x.std(ddof=1))
        lo, hi = (float(v) for v in np.quantile(x, [0.05, 0.95]))
        ratio = sd / prior_sd[j] if prior_sd[j] > 0 else float("nan")
        t = ptab.get(n, {})
        lab = t.get("label") or ""
        if not lab and j < len(labels):
            lab = re.sub(r"\s*\([^)]*\)\s*$", "", labels[j])
        pv = ParamVerdict(name=n, label=label_inline(lab, n), unit=t.get("unit", ""), low=float(low[j]),
                          high=float(high[j]), prior_sd=float(prior_sd[j]), post_mean=float(x.mean()), post_sd=sd,
                          median=float(np.median(x)), lo90=lo, hi90=hi, ratio=float(ratio),
                          width_share=(hi - lo) / (high[j] - low[j]), verdict=NOT_DETERMINED,
                          conditional_ratio=float(cond[j]) if d > 1 else float(ratio))
        if d > 1:
            others = [k for k in range(d) if k != j]
            k = max(others, key=lambda q: abs(corr[j, q]))
            pv.partner, pv.partner_corr = names[k], float(corr[j, k])
            try:
                pv.at_partner = conditional_spread(flat, names, n, names[k], prior_sd=float(prior_sd[j])).as_dict()
                pv.at_partner["at_given_values"] = interval_at_given(flat, names, n, names[k])
            except BayescalError:
                pv.at_partner = None
        e = effects.get(n) or {}
        pv.effect_sigma = e.get("effect_sigma")
        pv.effect_sigma_90 = e.get("effect_sigma_90")
        pv.verdict = classify(pv.ratio, pv.effect_sigma, pv.partner_corr, pv.conditional_ratio, th)
        st = sobol.get(n, {}).get("ST")
        pv.total_index = None if st is None else float(st)
        out.append(pv)
    by = {p.name: p for p in out}
    for pv in out:  # determined only given its partner: the partner's own sd ratio is needed, hence a second pass
        sp = pv.at_partner or {}
        if pv.partner in by and determined_only_given(sp.get("conditional_sd_ratio"),
                                                      sp.get("share_of_variance_from_given"), by[pv.partner].ratio, th):
            pv.only_given = pv.partner
    w, V = np.linalg.eigh(C)
    w = np.clip(w, 0.0, None)
    return Determination(params=out, corr=corr, direction_sd=np.sqrt(w), directions=V, names=names, thresholds=th,
                         uses_sobol=any(p.total_index is not None for p in out),
                         uses_effects=any(p.effect_sigma is not None for p in out),
                         quantity_label=quantity_label(a.get("measurement_quantity", RATE)))


def _badge(verdict: str) -> Inline:
    cls = {DETERMINED: "determined", CONFOUNDED: "partly", WEAK: "partly"}.get(
        verdict, "partly" if verdict.startswith(reported_as(DETERMINED, "")) else "open")
    return Inline(f'<span class="verdict {cls}">{html.escape(verdict)}</span>', f"**{verdict}**", verdict)


def _interval(p: ParamVerdict) -> str:
    u = unit_text(p.unit)
    return f"{fmt(p.lo90)} to {fmt(p.hi90)}" + ("" if u == "–" else f" {u}")


def _join_labels(ps: list[ParamVerdict]) -> list:
    out: list = []
    for k, p in enumerate(ps):
        if k:
            out.append(", " if k < len(ps) - 1 else " and ")
        out.append(p.label)
    return out


def _sig(v: float) -> str:
    return f"{v:.0f}" if abs(v) >= 10 else f"{v:.1f}" if abs(v) >= 1 else f"{v:.2g}"


def _share(v: float, threshold: float) -> str:
    """A share in per cent, with a decimal where rounding would hide which side of the threshold it is on."""
    return pct(v, 1) if round(100 * v) == round(100 * threshold) else pct(v)


def _effect_text(p: ParamVerdict, label: str) -> str:
    rng = p.effect_sigma_90
    tail = f"; 90 % of the draws {_sig(rng[0])} to {_sig(rng[1])}" if rng else ""
    return (f"sweeping it over its box (the others at posterior draws) moves the corrected {label} by "
            f"{_sig(p.effect_sigma)} σ_meas (median{tail})")


def _partner_text(p: ParamVerdict, by: dict[str, ParamVerdict], th: Thresholds) -> list:
    """Its sd at fixed partner against its marginal sd: how much of its width is the partner's spread."""
    sp = p.at_partner
    if not sp or p.partner is None or p.partner_corr is None or abs(p.partner_corr) < th.trade_off_corr:
        return []
    cr, share = sp.get("conditional_sd_ratio"), sp.get("share_of_variance_from_given")
    if not isinstance(cr, (int, float)) or not isinstance(share, (int, float)):
        return []
    u = unit_text(p.unit)
    u = "" if u == "–" else f" {u}"
    q = by[p.partner]
    out: list = [" At fixed ", q.label, f" its sd is ±{fmt(sp['conditional_sd'])}{u} ({fmt(cr, 2)} of the prior sd: "]
    out.append(f"determined given it, below {th.determined_sd_ratio:g}" if cr < th.determined_sd_ratio else
               f"not determined even then, not below {th.determined_sd_ratio:g}")
    out.append(f"); its marginal ±{fmt(sp['marginal_sd'])}{u} owes {_share(share, th.mostly_share)} of its posterior "
               f"variance to where ")
    out += [q.label, " lies"]
    if share >= th.mostly_share:
        out += [f" (at least {pct(th.mostly_share)}): it is mostly ", q.label,
                "'s prior box" if q.ratio >= th.determined_sd_ratio else "'s posterior spread",
                " projected through the ridge."]
    else:
        out += [f" (below {pct(th.mostly_share)}); the rest is width left at fixed ", q.label, "."]
    return out


def _only_given_text(p: ParamVerdict, by: dict[str, ParamVerdict], th: Thresholds) -> list:
    """Why a parameter is determined only given its partner (verdict.determined_only_given), and where it lies
    at two values of the partner."""
    sp, q = p.at_partner, by[p.only_given]
    u = unit_text(p.unit)
    u = "" if u == "–" else f" {u}"
    out: list = ["at fixed ", q.label, f" its sd is ±{fmt(sp['conditional_sd'])}{u} "
                 f"({fmt(sp['conditional_sd_ratio'], 2)} of the prior sd, below {th.determined_sd_ratio:g}), and "
                 f"{_share(sp['share_of_variance_from_given'], th.mostly_share)} of its posterior variance (at least "
                 f"{pct(th.mostly_share)}) comes from where ", q.label, " lies, itself not determined (posterior sd "
                 f"{fmt(q.ratio, 2)} of the prior sd, not below {th.determined_sd_ratio:g}): that spread is ", q.label,
                 "'s prior box. Where it lies once ", q.label, " is known: "]
    for k, a in enumerate(sp.get("at_given_values") or []):
        out += (["; "] if k else []) + [f"{fmt(a['median'])}{u} (90 % {fmt(a['posterior_90'][0])} to "
                                        f"{fmt(a['posterior_90'][1])}{u}) at ", q.label, f" {a['given_value']:g}"]
    out.append(". Marginally, ")
    return out


def statement_blocks(det: Determination) -> tuple[list[Block], list[str]]:
    """The plain-language statement (blocks) and its sentences as plain text; every verdict with the numbers
    and thresholds it rests on (:mod:`bayescal.diagnostics.verdict`)."""
    th, label = det.thresholds, det.quantity_label
    by = {p.name: p for p in det.params}
    items: list[list] = []
    for p in det.params:
        s: list = [p.label, " ", _badge(reported_as(p.verdict, by[p.only_given].label.plain if p.only_given else None)),
                   ": "]
        if p.only_given:
            s += _only_given_text(p, by, th)
        ratio = f"posterior sd {fmt(p.ratio, 2)} of the prior sd"
        iv = f"90 % interval {_interval(p)}, {pct(p.width_share)} of its prior range"
        if determined_elsewhere(p.verdict, p.effect_sigma, th):
            s.append(f"the posterior narrows it to {_interval(p)} (90 % interval, {pct(p.width_share)} of its prior "
                     f"range; posterior sd {fmt(p.ratio, 2)} of the prior sd, below {th.determined_sd_ratio:g}), but "
                     f"not this measurement: {_effect_text(p, label)}, below {th.inert_effect_sigma:g} σ_meas, so the "
                     "narrowing comes from elsewhere (the other experiments of a joint posterior, further "
                     "observables, or the prior; the analysis names which).")
        elif p.verdict == DETERMINED:
            s.append(f"the measurement narrows it to {_interval(p)} (90 % interval, {pct(p.width_share)} of its "
                     f"prior range); its posterior sd is {fmt(p.ratio, 2)} of the prior sd, below "
                     f"{th.determined_sd_ratio:g}.")
            if p.effect_sigma is not None:
                s.append(f" For scale: {_effect_text(p, label)}.")
        elif p.verdict == INERT:
            s.append(f"{_effect_text(p, label)}, below {th.inert_effect_sigma:g} σ_meas, so the measurement cannot "
                     f"tell its values apart ({ratio}, not below {th.determined_sd_ratio:g}; {iv}).")
        elif p.verdict == CONFOUNDED:
            s.append(f"{_effect_text(p, label)}, at least {th.inert_effect_sigma:g} σ_meas, so the {label} does "
                     "depend on it; "
                     f"yet its posterior sd is {fmt(p.ratio, 2)} of the prior sd (not below "
                     f"{th.determined_sd_ratio:g}; {iv}), because another parameter makes "
                     f"up for it along a ridge (")
            why: list = []
            if p.partner is not None and p.partner_corr is not None and abs(p.partner_corr) >= th.trade_off_corr:
                why += ["posterior correlation with ", by[p.partner].label,
                        f" {p.partner_corr:+.2f}, |r| at least {th.trade_off_corr:g}"]
            if math.isfinite(p.conditional_ratio) and p.conditional_ratio < th.ridge_conditional_ratio:
                why += (["; "] if why else []) + [f"conditional sd given the others {fmt(p.conditional_ratio, 2)} of "
                                                  f"the prior sd, below {th.ridge_conditional_ratio:g}"]
            s += why + [")."]
        elif p.verdict == WEAK:
            s.append(f"{_effect_text(p, label)}, at least {th.inert_effect_sigma:g} σ_meas, but too little for the "
                     f"measurement to narrow it ({ratio}, not below {th.determined_sd_ratio:g}; {iv}), and it lies on "
                     f"no ridge (largest |correlation| {fmt(abs(p.partner_corr or 0.0), 2)}, below "
                     f"{th.trade_off_corr:g}; conditional sd given the others {fmt(p.conditional_ratio, 2)} of the "
                     f"prior sd, not below {th.ridge_conditional_ratio:g}).")
        else:
            s.append(f"its {ratio} (not below {th.determined_sd_ratio:g}; {iv}). Without the sensitivity analysis's "
                     f"effect in σ_meas it cannot be said whether the {label} ignores it (inert) or another parameter "
                     f"makes up for it (confounded).")
        if p.total_index is not None:
            s.append(f" Its Sobol total index over the prior box is {fmt(p.total_index, 2)} (a share of the {label}'s "
                     f"variance there, not a verdict).")
        if p.verdict not in (CONFOUNDED,) and p.partner is not None and p.partner_corr is not None \
                and abs(p.partner_corr) >= th.trade_off_corr:
            s += [" It trades off against ", by[p.partner].label,
                  f" (posterior correlation {p.partner_corr:+.2f}, |r| at least {th.trade_off_corr:g})."]
        if not p.only_given:
            s += _partner_text(p, by, th)
        items.append(s)
    det_ps = [p for p in det.params if p.verdict == DETERMINED and not p.only_given]
    given_ps = [p for p in det.params if p.only_given]
    summary: list = [f"In short: the measured {label} determines "]
    summary += _join_labels(det_ps) if det_ps or given_ps else ["none of the parameters on its own"]
    for k, p in enumerate(given_ps):
        summary += (["; "] if det_ps or k else []) + [p.label, " only given ", by[p.only_given].label]
    for cls, what in ((CONFOUNDED, "confounded (traded off along a ridge, not inert)"),
                      (WEAK, "weak (an effect at the measurement's scale, too small to be narrowed)"),
                      (INERT, "inert"), (NOT_DETERMINED, "not determined")):
        ps = [p for p in det.params if p.verdict == cls and not p.only_given]
        if ps:
            summary += ["; "] + _join_labels(ps) + [f" {'is' if len(ps) == 1 else 'are'} {what}"]
    summary.append(".")
    blocks: list[Block] = [Para(summary), Bullets(items)]
    d = len(det.names)
    if det.directions.size and d > 1:  # the best-determined direction
        v = det.directions[:, 0]
        v = v if v[np.argmax(np.abs(v))] > 0 else -v
        order = [k for k in np.argsort(-np.abs(v)) if abs(v[k]) >= 0.2]
        comb: list = []
        for i, k in enumerate(order):
            comb += ([", " if i < len(order) - 1 else " and "] if i else []) + [by[det.names[k]].label,
                                                                                 f" ({v[k]:+.2f})"]
        n_c = det.n_constrained
        lim = th.determined_sd_ratio
        tail = (f" (weights on prior-standardised parameters); along it the sd is {fmt(det.direction_sd[0], 2)} of "
                f"the prior's, along the next-narrowest {fmt(det.direction_sd[1], 2)}. ")
        if n_c == 0:
            tail += (f"No direction is narrowed below {lim:g} of the prior sd: the measurement constrains the "
                     "parameters only weakly.")
        elif n_c == 1:
            tail += (f"One of {d} directions is narrowed below {lim:g} of the prior sd, as expected when one "
                     "measured number constrains one combination of the parameters.")
        else:
            tail += f"{n_c} of {d} directions are narrowed below {lim:g} of the prior sd."
        blocks.append(Para(["Taken together, the posterior is narrowest along one combination of the parameters, "
                            "mostly "] + comb + [tail]))
    rt = th.rules_text(label)
    rules = "How this is judged: " + rt[0].lower() + rt[1:]
    rules += ("" if det.uses_effects else " No effects in σ_meas were at hand (no sensitivity analysis), so a "
              "parameter that is not determined is called not determined.")
    blocks.append(Para(rules + " Every verdict is computed from this report's numbers.", cls="meta"))
    sentences = [_plain(i) for i in items] + [_plain(summary)]
    return blocks, sentences
