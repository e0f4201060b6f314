"""The verdict vocabulary of ``bayescal analyse`` and ``bayescal report``, with its thresholds defined once.

Every parameter gets one of four words, from three numbers of the posterior file and its surrogate:

* **effect** (``effect_sigma``): how far the corrected model rate ``f mu`` moves when the parameter alone is
  swept over its box, the others held at a posterior draw (max - min over the sweep), in units of the
  measurement's sigma as used in the likelihood; the median over posterior draws
  (:func:`bayescal.diagnostics.sensitivity.parameter_effects`). It says whether the parameter matters *at the
  measurement's scale*, which a variance share over the prior box does not: a 4 % share of a rate that the
  prior box lets vary by +-10 sigma is still a shift of several sigma.
* **sd ratio**: posterior sd / prior sd of the parameter (marginal; coordinate-free for one parameter).
* **ridge**: the largest ``|Pearson r|`` of its posterior draws with another parameter, and its conditional
  sd given all the others (Gaussian approximation, ``1 / sqrt((C^-1)_ii)``) over the prior sd.

The words, tested in this order:

* ``determined``: sd ratio below :attr:`Thresholds.determined_sd_ratio`;
* ``inert``: effect below :attr:`Thresholds.inert_effect_sigma` sigma_meas: the rate hardly moves whatever the
  parameter does, so the measurement cannot tell its values apart;
* ``confounded``: effect at or above that, yet not determined, and it trades off along a ridge: ``|r|`` at or
  above :attr:`Thresholds.trade_off_corr` with some parameter, or conditional sd ratio below
  :attr:`Thresholds.ridge_conditional_ratio`. The rate does depend on it; another parameter makes up for it;
* ``weak``: effect at or above the inert threshold, not determined, on no ridge: it matters at the
  measurement's scale, but too little for one measurement to narrow it;
* ``not determined``: not determined, and no effect number at hand (the report without an analysis), so
  inert and confounded cannot be told apart.

On top of the word, one qualification (:func:`determined_only_given`): a parameter whose width is mostly
another parameter's prior box projected through the ridge is **determined only given** that other. Its
marginal sd ratio then measures the two boxes, not the data: ρ on the shipped posterior passes "determined"
(0.22) against its 1500–5500 box and would fail it (0.59) against 1500–3000 with every draw still inside.
The qualification is judged on numbers that do not depend on its own box: its sd at fixed value of its most
correlated partner (:func:`bayescal.diagnostics.ridge.conditional_spread`) below
:attr:`Thresholds.determined_sd_ratio` of its prior sd, at least :attr:`Thresholds.mostly_share` of its
posterior variance from where the partner lies, and the partner itself not determined (its posterior sd
ratio at or above :attr:`Thresholds.determined_sd_ratio`, so its spread is its prior box, not the data).

And one note on the word (:func:`determined_elsewhere`): a parameter that is ``determined`` although its
effect is below :attr:`Thresholds.inert_effect_sigma` was not narrowed by this measurement, which cannot
tell its values apart. On a joint posterior that is the other experiments' doing (the heap angle does not
depend on ρ; the silo's rate narrows it), on a posterior with further observables theirs; with neither,
the prior's (a prior narrower than the one the sd ratio is taken against). The analysis says which; the
class stays ``determined``, judged by the same two thresholds.

The effect is of the experiment's own measured quantity: the discharge rate, or e.g. the heap angle
(:func:`bayescal.experiment.observables.quantity_label`); the texts below name it.

:class:`Thresholds` holds the numbers; :meth:`Thresholds.as_dict` is what an analysis writes into
``verdict.thresholds`` and :meth:`Thresholds.from_dict` what a report reads back, so both judge by the same
rules; :func:`classify` applies them; :meth:`Thresholds.rules_text` says them in words.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from bayescal.experiment.observables import RATE

DETERMINED_SD_RATIO = 0.5  # posterior sd / prior sd below this: the measurement determines the parameter
INERT_EFFECT_SIGMA = 0.5  # effect over the box below this many sigma_meas (others at posterior draws): inert
TRADE_OFF_CORR = 0.3  # |posterior correlation| from this on: a trade-off (ridge) with that parameter
RIDGE_CONDITIONAL_RATIO = 0.5  # conditional sd (others fixed) / prior sd below this: on a ridge
MOSTLY_SHARE = 0.5  # share of a variance from this on is called "mostly"

DETERMINED, INERT, CONFOUNDED, WEAK, NOT_DETERMINED = "determined", "inert", "confounded", "weak", "not determined"
ONLY_GIVEN = "determined only given"  # the qualification of determined_only_given: "determined only given mu0"
CLASSES = (DETERMINED, CONFOUNDED, WEAK, INERT, NOT_DETERMINED)

_KEYS = {"determined_sd_ratio": "determined_sd_ratio_below", "inert_effect_sigma": "inert_effect_sigma_below",
         "trade_off_corr": "trade_off_abs_correlation_from",
         "ridge_conditional_ratio": "ridge_conditional_sd_ratio_below", "mostly_share": "mostly_share_from"}


@dataclass(frozen=True)
class Thresholds:
    """The rules of every verdict (see the module docstring)."""

    determined_sd_ratio: float = DETERMINED_SD_RATIO
    inert_effect_sigma: float = INERT_EFFECT_SIGMA
    trade_off_corr: float = TRADE_OFF_CORR
    ridge_conditional_ratio: float = RIDGE_CONDITIONAL_RATIO
    mostly_share: float = MOSTLY_SHARE

    def as_dict(self, quantity: str = RATE) -> dict[str, Any]:
        """The numbers under their written keys and the words' definitions; ``quantity``: how the texts name
        the measured quantity (:func:`bayescal.experiment.observables.quantity_label`)."""
        return {key: getattr(self, attr) for attr, key in _KEYS.items()} | {
            "sd_ratio": "posterior sd / prior sd of the parameter (marginal), or along a principal axis",
            "effect": f"median over posterior draws of (max - min) of the corrected model {quantity} f mu as the "
                      "parameter sweeps its box, the others at the draw, divided by the likelihood's sigma_meas",
            "order": "determined, else inert, else confounded (ridge) or weak (no ridge)"}

    @classmethod
    def from_dict(cls, d: Any) -> "Thresholds":
        """The thresholds an analysis wrote (``verdict.thresholds``); a missing or unusable entry keeps its
        default."""
        d = d if isinstance(d, dict) else {}
        kw = {}
        for attr, key in _KEYS.items():
            try:
                v = float(d[key])
            except (KeyError, TypeError, ValueError):
                continue
            if math.isfinite(v) and v >= 0:
                kw[attr] = v
        return cls(**kw)

    def rules_text(self, quantity: str = RATE) -> str:
        """The rules in words; ``quantity`` as in :meth:`as_dict`."""
        return (f"A parameter is determined when its posterior sd is below {self.determined_sd_ratio:g} of its "
                f"prior sd; otherwise inert when sweeping it over its box (the others at posterior draws) moves "
                f"the corrected model {quantity} by less than {self.inert_effect_sigma:g} σ_meas (median over the "
                f"draws); otherwise confounded when it trades off along a ridge (|posterior correlation| with another "
                f"parameter at least {self.trade_off_corr:g}, or its conditional sd given the others below "
                f"{self.ridge_conditional_ratio:g} of the prior sd), else weak. A share of a variance from "
                f"{self.mostly_share:g} on is called most of it. A parameter is determined only given another "
                f"when its sd at fixed value of that other is below {self.determined_sd_ratio:g} of its prior sd, "
                f"at least {self.mostly_share:g} of its posterior variance comes from where the other lies, and "
                f"the other is not determined itself (its width is its prior box): its own verdict then depends "
                f"on the other's box.")


def _finite(v: Any) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def on_ridge(corr: Any, conditional_ratio: Any, th: Thresholds = Thresholds()) -> bool:
    r, c = _finite(corr), _finite(conditional_ratio)
    return (r is not None and abs(r) >= th.trade_off_corr) or (c is not None and c < th.ridge_conditional_ratio)


def classify(sd_ratio: Any, effect_sigma: Any = None, corr: Any = None, conditional_ratio: Any = None,
             th: Thresholds = Thresholds()) -> str:
    """One of :data:`CLASSES` by the rules of ``th`` (see the module docstring). ``sd_ratio``: posterior /
    prior sd; ``effect_sigma``: the effect in sigma_meas (None: unknown); ``corr``: the largest |r| with
    another parameter (signed is fine); ``conditional_ratio``: conditional sd given the others / prior sd."""
    ratio = _finite(sd_ratio)
    if ratio is not None and ratio < th.determined_sd_ratio:
        return DETERMINED
    eff = _finite(effect_sigma)
    if eff is None:
        return NOT_DETERMINED
    if eff < th.inert_effect_sigma:
        return INERT
    return CONFOUNDED if on_ridge(corr, conditional_ratio, th) else WEAK


def determined_only_given(conditional_sd_ratio: Any, share_from_given: Any, given_sd_ratio: Any,
                          th: Thresholds = Thresholds()) -> bool:
    """True when a parameter is determined only given its partner (see the module docstring):
    ``conditional_sd_ratio`` its sd at fixed partner over its prior sd (``ConditionalSpread``), below
    ``th.determined_sd_ratio``; ``share_from_given`` the share of its posterior variance from where the partner
    lies, at least ``th.mostly_share``; ``given_sd_ratio`` the partner's own posterior / prior sd, at least
    ``th.determined_sd_ratio`` (the partner's spread is its box). Any number missing: False."""
    c, s, g = _finite(conditional_sd_ratio), _finite(share_from_given), _finite(given_sd_ratio)
    if c is None or s is None or g is None:
        return False
    return c < th.determined_sd_ratio and s >= th.mostly_share and g >= th.determined_sd_ratio


def determined_elsewhere(cls: str, effect_sigma: Any, th: Thresholds = Thresholds()) -> bool:
    """True when a ``determined`` parameter's effect is below ``th.inert_effect_sigma`` (see the module
    docstring): this measurement cannot tell its values apart, so its narrowing comes from elsewhere (other
    experiments of a joint posterior, further observables, or the prior). No effect number: False."""
    eff = _finite(effect_sigma)
    return cls == DETERMINED and eff is not None and eff < th.inert_effect_sigma


def reported_as(cls: str, only_given: str | None) -> str:
    """The verdict as reported: the class, or "determined only given NAME" where the qualification holds."""
    return f"{ONLY_GIVEN} {only_given}" if only_given else cls
