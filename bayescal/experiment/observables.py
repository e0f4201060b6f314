"""Observables besides the discharge rate: what a stored DEM run says about them, and their training data.

An experiment may list ``[observables.NAME]`` tables (see :mod:`bayescal.experiment.config`); each names a
``source``, i.e. how its value is read from a run's summary (the DEM's full run summary JSON the campaign
store keeps in ``runs.summary``). Sources are

* a registered extractor (:data:`EXTRACTORS`, see :func:`register_extractor`): ``"bulk_density"`` (the settled
  bulk density of the design bed, kg/m3) and ``"settled_bed_top"`` (the height of the settled bed, m) of a silo
  run, ``"late_over_early_rate"`` (an emptying silo run's rate over the second half of its fit window over the
  first, -: how straight the paper's mass-time line is), ``"heap_angle"`` (the angle of repose of a heap run,
  deg: ``dem.heap``);
* ``"summary:DOTTED.PATH"``: any finite number stored in the summary under that dotted key
  (e.g. ``"summary:settle.unbalanced_force_ratio"``); its unit is whatever the DEM wrote.

The same names are the *quantities* an experiment's ``[measurement]`` can measure (``quantity``, default
:data:`RATE`, the discharge rate) and a plan's candidates (``bayescal.planning.candidates``): one name, one
unit (:func:`quantity_unit`), one label for sentences about it (:func:`quantity_label`: "rate", "heap
angle"; with its plural, name and unit: :func:`quantity_words`) and, for an extractor, the DEM scenario whose
runs give it (``Extractor.scenario``, :func:`quantity_scenario`: ``"silo"`` or ``"heap"``, the DEM config
without or with a ``[heap]`` table), which the experiment's loading checks against its DEM model before
anything runs.

:func:`observable_training_data` turns a campaign's done runs into ``(X, y)`` for a surrogate of one
observable (the posterior reuses :class:`bayescal.emulator.surrogate.RateSurrogate`, which models any positive
quantity on its log).

Geometry of the design silo (``dem/silo.py``, ``dem/config.py``): z is up with z = 0 at the outlet plane; a
conical hopper runs from the outlet radius r0 = D0/2 at z = 0 to the cylinder radius R = D/2 at the hopper
height h = (R - r0) / tan(alpha) (alpha the hopper half angle); the cylinder sits above. The grains settle on a
plug plane at z = 0. The formulas (:func:`hopper_height_m`, :func:`frustum_volume_m3`,
:func:`silo_volume_below_m3`) are the DEM's own, imported from :mod:`dem.geometry`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bayescal.errors import BayescalError
# the silo's shape formulas have one home, the DEM's; hopper_height_m and frustum_volume_m3 stay public names here
from dem.geometry import frustum_volume_m3, hopper_height_m, silo_volume_below_m3  # noqa: F401

SUMMARY_PREFIX = "summary:"
RATE = "rate"  # the discharge rate: a run's own least-squares slope (the store's rate column), not a summary source
RATE_UNIT = "kg/s"
SCENARIOS = ("silo", "heap")  # the built-in DEM's scenarios: dem.silo, and dem.heap for a config with [heap]


class ObservableError(BayescalError):
    """A run summary lacks what an observable's extractor needs, or a campaign has too few such runs."""


@dataclass(frozen=True)
class Extractor:
    """How one observable is read from a run summary: ``func(summary) -> float`` in ``unit``; ``label`` is how
    a sentence names it ("the measured heap angle")."""

    name: str
    unit: str
    description: str
    func: Callable[[dict], float]
    scenario: str | None = None  # the DEM scenario whose runs give it (SCENARIOS); None: any
    label: str = ""  # words for the quantity in a sentence; "": the name with spaces (quantity_label)

    def __call__(self, summary: dict) -> float:
        return self.func(summary)


EXTRACTORS: dict[str, Extractor] = {}


def register_extractor(name: str, unit: str, description: str = "", scenario: str | None = None,
                       label: str = "") -> Callable:
    """Decorator: register ``func(summary: dict) -> float`` as the extractor ``name`` (unit ``unit``, named
    ``label`` in sentences, default the name with spaces), read from the runs of the DEM ``scenario`` (one of
    :data:`SCENARIOS`, or None for any)."""
    if scenario is not None and scenario not in SCENARIOS:
        raise ValueError(f"observable extractor {name!r}: scenario {scenario!r} is none of {SCENARIOS}")

    def deco(func: Callable[[dict], float]) -> Callable[[dict], float]:
        if name in EXTRACTORS or name == RATE:
            raise ValueError(f"observable extractor {name!r} is already registered")
        EXTRACTORS[name] = Extractor(name=name, unit=unit, description=description or (func.__doc__ or "").strip(),
                                     func=func, scenario=scenario, label=label)
        return func

    return deco


def _field(summary: dict, dotted: str) -> Any:
    """The value at a dotted key of a nested dict; ObservableError naming the key when it is absent."""
    cur: Any = summary
    for part in dotted.split("."):
        if not isinstance(cur, dict) or part not in cur:
            raise ObservableError(f"run summary has no {dotted!r}")
        cur = cur[part]
    return cur


def _positive(summary: dict, dotted: str) -> float:
    v = _field(summary, dotted)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ObservableError(f"run summary {dotted!r} must be a positive finite number, got {v!r}")
    return float(v)


# ---- extractors ----------------------------------------------------------------------------------
@register_extractor("settled_bed_top", "m", "height of the settled bed: 99th percentile of the grain centres' "
                                             "heights after settling (z = 0 at the outlet plane)", scenario="silo",
                    label="settled bed height")
def settled_bed_top_m(summary: dict) -> float:
    """Height of the settled bed (m): the 99th percentile of the grain centres' heights after settling.

    Taken from the summary field ``settled_bed_top_m`` when the DEM recorded it (top level, or under
    ``settle`` / ``discharge``). Runs without it (the shipped campaign) are recirculating runs whose
    reinsertion box ``discharge.reinsert_box_m = [r_max, z_lo, z_hi]`` was placed at z_lo = bed_top + d_mean
    (``dem/silo.py``, ``discharge``); bed_top is recovered as z_lo - d with d the nominal mean diameter
    ``parameters.particles.diameter_m`` (the DEM used the mean of the drawn diameters, which with a uniform
    size spread differs from the nominal one by ~spread / sqrt(3 N) relative: negligible).
    """
    for where in ("settled_bed_top_m", "settle.settled_bed_top_m", "discharge.settled_bed_top_m"):
        try:
            v = _field(summary, where)
        except ObservableError:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ObservableError(f"run summary {where!r} must be a finite number, got {v!r}")
        return float(v)
    try:
        box = _field(summary, "discharge.reinsert_box_m")
    except ObservableError:
        raise ObservableError("run summary has neither 'settled_bed_top_m' nor 'discharge.reinsert_box_m' "
                              "(the settled bed height is known only for recirculating runs or DEM versions "
                              "that record it)") from None
    if not isinstance(box, (list, tuple)) or len(box) != 3:
        raise ObservableError(f"run summary 'discharge.reinsert_box_m' must be [r_max, z_lo, z_hi], got {box!r}")
    d_m = _positive(summary, "parameters.particles.diameter_m")
    return float(box[1]) - d_m


@register_extractor("bulk_density", "kg/m3", "settled bulk density of the design bed: inserted mass over the "
                                             "silo volume below the bed surface (bed top + d/2)", scenario="silo")
def settled_bulk_density_kg_m3(summary: dict) -> float:
    """Settled bulk density of the design bed (kg/m3): rho_bulk = inserted_mass_kg / V_bed.

    V_bed is the silo volume from the outlet plane to the bed surface z_s = bed_top + d/2
    (:func:`silo_volume_below_m3`: hopper frustum from r0 = D0/2 at z = 0 to R = D/2 at the hopper height
    h = (R - r0) / tan(alpha), plus the cylinder pi R^2 (z_s - h)); bed_top from :func:`settled_bed_top_m`,
    d = ``parameters.particles.diameter_m``, geometry from ``parameters.geometry``.

    This is a bed-*height* estimate, not a measured volume: the 99th-percentile centre height plus a grain
    radius sits above the mean level of a rough (or heaped) surface, so the value is below the true bulk
    density by an amount that depends on the surface. Its run-to-run repeatability is what makes it usable:
    about 1 % (0.2 - 0.7 % relative sd over the replicated points of the shipped campaign). In that shallow
    bed 1 mm of surface height is ~6.5 % of V_bed, so compare it only with a value obtained the same way (a
    model-internal, e.g. synthetic, observable), not with a graduated-cylinder bulk density.
    """
    mass_kg = _positive(summary, "inserted_mass_kg")
    d_m = _positive(summary, "parameters.particles.diameter_m")
    D = _positive(summary, "parameters.geometry.cylinder_diameter_m")
    D0 = _positive(summary, "parameters.geometry.outlet_diameter_m")
    alpha = _positive(summary, "parameters.geometry.hopper_half_angle_deg")
    if not D0 < D:
        raise ObservableError(f"run summary geometry: outlet diameter {D0!r} m must be below the cylinder's {D!r} m")
    surface_m = settled_bed_top_m(summary) + 0.5 * d_m
    volume_m3 = silo_volume_below_m3(surface_m, D, D0, alpha)
    if not volume_m3 > 0.0:
        raise ObservableError(f"settled bed surface at {surface_m!r} m is not above the outlet plane")
    return mass_kg / volume_m3


@register_extractor("heap_angle", "deg", "angle of repose of a heap run (dem.heap): the free surface's slope "
                                         "over the flank, mean over azimuth sectors", scenario="heap",
                    label="heap angle")
def heap_angle_deg(summary: dict) -> float:
    """The angle of repose of a heap run (deg): the summary's ``angle_deg`` (``dem.heap.run_heap``: Theil-Sen
    slope of the surface grains' height against radius over the flank window, per azimuth sector, the mean
    over the sectors; its standard error, the sectors' spread, is ``angle_stderr_deg``). Only a summary whose
    ``scenario`` is ``"heap"`` gives it."""
    scenario = summary.get("scenario")
    if scenario != "heap":
        raise ObservableError(f"run summary is not a heap run's (scenario {scenario!r}): it has no heap angle")
    return _positive(summary, "angle_deg")


@register_extractor("late_over_early_rate", "-", "how straight an emptying run's mass-time line is: the rate over "
                                                "the second half of its fit window over the rate over the first",
                    scenario="silo", label="late-over-early rate ratio")
def late_over_early_rate(summary: dict) -> float:
    """The rate over the second half of an emptying run's discharged-fraction window over the rate over its first
    half (``rate_fit.late_over_early``, :func:`dem.analysis.late_over_early`: 50-80 % over 20-50 % for the
    paper's window); 1 for a straight mass-time line. Only an emptying run fitted over a fraction window records
    it (``discharge.mode = "empty"`` without ``fit_time_s``)."""
    fit = summary.get("rate_fit")
    if not isinstance(fit, dict) or fit.get("late_over_early") is None:
        raise ObservableError("run summary has no 'rate_fit.late_over_early': only an emptying run fitted over a "
                              "discharged-fraction window records it (discharge.mode = \"empty\", no fit_time_s), "
                              "with a DEM version that writes it")
    return _positive(summary, "rate_fit.late_over_early")


# ---- sources -------------------------------------------------------------------------------------
def quantity_unit(quantity: str) -> str:
    """The unit of a measured quantity: :data:`RATE_UNIT` for the rate, else the source's ("" for a
    ``summary:`` path); ValueError if the source is unknown."""
    return RATE_UNIT if quantity == RATE else resolve_source(quantity).unit


def quantity_label(quantity: str) -> str:
    """How a sentence names a measured quantity ("the measured {label}", "the corrected {label}"): "rate" for
    the rate (the wording the silo's texts always had), an extractor's label ("heap angle"; without one its name
    with spaces), or "summary value KEY" for a ``summary:`` path; ValueError if the source is unknown. Analyses
    and figures take it from here so that a heap-angle experiment is not described as a discharge rate."""
    if quantity == RATE:
        return RATE
    e = resolve_source(quantity)
    return e.label or e.name.replace("_", " ")


@dataclass(frozen=True)
class QuantityWords:
    """Every word a report, a figure or a verdict uses for a measured quantity, from one place
    (:func:`quantity_words`), so that a heap-angle experiment is not described as a discharge rate anywhere and
    a silo rate reads as it always did: ``label`` in "the measured {label}" (:func:`quantity_label`),
    ``plural`` in "the runs' {plural}", ``name`` where it stands alone (a heading, an axis), ``unit``."""

    label: str
    plural: str
    name: str
    unit: str

    def with_unit(self, text: str) -> str:
        """``text (unit)``, or ``text`` alone for a quantity without a unit (a ``summary:`` path's)."""
        return f"{text} ({self.unit})" if self.unit else text

    @property
    def per_unit(self) -> str:
        """The unit of a probability density over the quantity: "s/kg" for kg/s, "1/deg" for deg ("" without
        a unit)."""
        if not self.unit:
            return ""
        num, slash, den = self.unit.partition("/")
        return f"{den}/{num}" if slash and "/" not in den else f"1/{self.unit}"


def quantity_words(quantity: str, unit: str | None = None) -> QuantityWords:
    """The words for a measured quantity (:class:`QuantityWords`): the rate's "rate" / "rates" / "discharge
    rate" in kg/s, else :func:`quantity_label`'s label ("heap angle", "heap angle values") in ``unit`` (default
    :func:`quantity_unit`; an experiment's measurement states the unit of a ``summary:`` path)."""
    unit = quantity_unit(quantity) if unit is None else unit
    if quantity == RATE:
        return QuantityWords(label=RATE, plural="rates", name="discharge rate", unit=unit)
    label = quantity_label(quantity)
    return QuantityWords(label=label, plural=f"{label} values", name=label, unit=unit)


RATE_WORDS = quantity_words(RATE)  # the silo's: a text or figure given no experiment reads as it always did


def quantity_scenario(quantity: str) -> str | None:
    """The DEM scenario whose runs give ``quantity`` ("silo" for the rate; None: any); ValueError if unknown."""
    return "silo" if quantity == RATE else resolve_source(quantity).scenario


def source_unit(source: str) -> str | None:
    """Unit of a source (None for ``summary:`` paths, whose unit the config states); ValueError if unknown."""
    return resolve_source(source).unit or None


def resolve_source(source: str) -> Extractor:
    """The extractor a ``source`` string names; ValueError with the known sources when there is none."""
    if source.startswith(SUMMARY_PREFIX):
        dotted = source[len(SUMMARY_PREFIX):]
        parts = dotted.split(".")
        if not dotted or not all(parts):
            raise ValueError(f"{source!r}: 'summary:' must be followed by a dotted key, e.g. 'summary:rate_fit.stderr_kg_s'")

        def read(summary: dict, _dotted: str = dotted) -> float:
            v = _field(summary, _dotted)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ObservableError(f"run summary {_dotted!r} must be a finite number, got {v!r}")
            return float(v)

        return Extractor(name=source, unit="", description=f"the summary field {dotted}", func=read,
                         label=f"summary value {dotted}")
    if source not in EXTRACTORS:
        known = ", ".join(repr(k) for k in sorted(EXTRACTORS))
        raise ValueError(f"unknown source {source!r} (known: {known}, or 'summary:DOTTED.KEY')")
    return EXTRACTORS[source]


def extract(source: str, summary: dict) -> float:
    """The value of ``source`` in one run summary (ObservableError when the summary lacks what it needs)."""
    return resolve_source(source)(summary)


# ---- training data -------------------------------------------------------------------------------
def done_run_summaries(store: Any) -> dict[int, dict]:
    """``{run_id: summary dict}`` of a campaign's done runs (read only).

    :class:`bayescal.campaign.store.RunRow` does not carry the summary, so it is read with one ``SELECT`` through the
    store's own connection (``CampaignStore._q``); a ``summary`` attribute on the rows, where a store
    provides one, is used instead.
    """
    rows = store.runs("done")
    if rows and all(hasattr(r, "summary") for r in rows):
        raw = {r.run_id: r.summary for r in rows}
    else:
        raw = dict(store._q("SELECT run_id, summary FROM runs WHERE status = 'done'"))
    out: dict[int, dict] = {}
    for r in rows:
        s = raw.get(r.run_id)
        if isinstance(s, str):
            try:
                s = json.loads(s)
            except ValueError:
                s = None
        out[r.run_id] = s if isinstance(s, dict) else {}
    return out


@dataclass
class ObservableData:
    """Training data of one observable: ``X`` (n, d) parameters, ``y`` (n,) values, with run ids / points,
    and the done runs left out (``skipped``: (run_id, reason))."""

    source: str
    X: np.ndarray
    y: np.ndarray
    run_ids: np.ndarray
    points: np.ndarray
    skipped: list[tuple[int, str]] = field(default_factory=list)


def observable_training_data(store: Any, names: list[str], source: str) -> ObservableData:
    """``(X, y)`` of one observable from a campaign's done runs: parameters in ``names`` order and the value
    ``source`` gives for each run's summary. Runs whose summary lacks it are skipped (and listed)."""
    extractor = resolve_source(source)
    summaries = done_run_summaries(store)
    X, y, ids, pts, skipped = [], [], [], [], []
    for r in store.runs("done"):
        try:
            v = extractor(summaries.get(r.run_id, {}))
        except ObservableError as e:
            skipped.append((r.run_id, str(e)))
            continue
        X.append([float(r.params[n]) for n in names])
        y.append(v)
        ids.append(r.run_id)
        pts.append(r.point_index)
    return ObservableData(source=source, X=np.array(X, dtype=float).reshape(len(y), len(names)),
                          y=np.array(y, dtype=float), run_ids=np.array(ids, dtype=int),
                          points=np.array(pts, dtype=int), skipped=skipped)
