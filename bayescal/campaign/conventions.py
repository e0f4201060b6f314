"""Contact conventions: which form of the contact laws a campaign's simulator computed, recorded with the
campaign and its posterior, and compared with the code a parameter set is exported to.

Two DEM codes that both say "Hertz-Mindlin with CDT rolling friction" can still compute different forces:
LIGGGHTS 3.8 takes the CDT torque along the whole relative spin with its twist part dropped
(``rolling_model = "cdt_liggghts"``) and caps only the tangential spring force by Coulomb, adding the dashpot
while the contact sticks (``tangential_cap = "spring"``); the built-in DEM's defaults follow the published
forms, as EDEM does (``"cdt"``, ``"total"``; docs/physics.md, "Two conventions LIGGGHTS 3.8 computes
otherwise"). A parameter set calibrated under one convention and run under the other reproduces the
calibrated rate only to about 2 % (issue 29: at a set kept aside, with higher friction, rolling friction and
restitution than the public case, the default laws gave a rate 1.8 % below LIGGGHTS 3.8's and both LIGGGHTS
switches +0.2 %). So the conventions travel with the numbers:

* ``bayescal design`` records the simulator's conventions (:func:`simulator_conventions`) in the campaign
  store (meta ``contact_conventions``), ``bayescal fit`` copies them into the posterior's attributes, and
  ``bayescal export-sets`` writes them into ``sets.json`` and ``liggghts.in`` and warns, one line per file,
  when the code a file is for (:data:`TARGETS`) computes otherwise (:func:`differences`).
* To calibrate in LIGGGHTS' conventions with the built-in DEM, put :data:`LIGGGHTS_CONTACT` into the
  experiment's DEM model: one line, ``contact = { rolling_model = "cdt_liggghts", tangential_cap = "spring" }``
  under ``[dem.overrides]`` (docs/export-sets.md, "Contact conventions").
"""

from __future__ import annotations

import json
from typing import Any

# the switches that decide a contact's forces beyond the named model (dem.config.ContactConfig)
FIELDS = ("model", "rolling_model", "tangential_cap", "wall_stiffness", "shear_geometry", "damping_velocity")
# YADE's switches (docs/physics.md, "Three conventions YADE computes otherwise"), named in `describe` for the
# linear model only: with the Hertz law they are refused or, the damping's, rarely set
YADE_SWITCHES = ("wall_stiffness", "shear_geometry", "damping_velocity")

# LIGGGHTS 3.8's forms of `pair_style gran model hertz tangential history rolling_friction cdt` as the built-in
# DEM's switches (bench/liggghts/in.silo, bayescal/campaign/decks/liggghts_silo.in)
LIGGGHTS_CONTACT = {"rolling_model": "cdt_liggghts", "tangential_cap": "spring"}
LIGGGHTS_38 = {"code": "LIGGGHTS 3.8 (pair_style gran model hertz tangential history rolling_friction cdt)",
               "model": "hertz_mindlin", **LIGGGHTS_CONTACT}
# YADE's linear "ball" model as the shipped YADE script builds it (bayescal/campaign/decks/yade_silo.py.in):
# FrictMat series springs, Cundall-Strack Coulomb cap on the whole shear force (no dashpot), no rolling resistance,
# the silo's walls facets (Ig2_Facet_Sphere_ScGeom's 4/3 E R), ScGeom's shear geometry, NewtonIntegrator's damping
# sign; docs/physics.md, "YADE's linear ball model" and "Three conventions YADE computes otherwise"
YADE_BALL = {"code": "YADE (FrictMat, Law2_ScGeom_FrictPhys_CundallStrack, facet walls)",
             "model": "linear_cundall_strack", "rolling_model": "none", "tangential_cap": "total",
             "wall_stiffness": "yade_facet", "shear_geometry": "yade_scgeom", "damping_velocity": "yade"}
EDEM = {"code": "EDEM (Hertz-Mindlin no slip, rolling friction type A)", "model": "hertz_mindlin",
        "rolling_model": "cdt", "tangential_cap": "total"}

# export-sets' DEM files and the code each is for
TARGETS = {"liggghts.in": LIGGGHTS_38, "edem_materials.csv": EDEM}

# what the measurements say about the size of the difference (quoted in the warning and docs/export-sets.md)
MEASURED = ("issue 29: at a set kept aside (higher friction, rolling friction and restitution than the public "
            "case) the default laws gave a rate 1.8 % below LIGGGHTS 3.8, both LIGGGHTS switches +0.2 %")


def dem_conventions(dem_model: dict | None) -> dict | None:
    """The contact switches of a DEM model (a DEM config dict: its ``[contact]`` table over the defaults of
    :class:`dem.config.ContactConfig`), or None without a model."""
    if dem_model is None:
        return None
    from dem.config import ContactConfig

    given = dem_model.get("contact") or {}
    defaults = ContactConfig()
    out = {"code": "bayescal built-in DEM"}
    for key in FIELDS:
        out[key] = str(given.get(key, getattr(defaults, key)))
    return out


def simulator_conventions(simulator: Any, experiment: Any) -> dict | None:
    """The conventions of a resolved simulator: its own ``contact_conventions`` attribute (a dict, or None when
    it cannot say) where it has one; the built-in DEM's from the experiment's DEM model; LIGGGHTS 3.8's for the
    LIGGGHTS preset (the YADE preset carries its own); None (unknown) for any other program or function."""
    own = getattr(simulator, "contact_conventions", None)
    if callable(own):
        own = own()
    if own is not None:
        return dict(own)
    name = getattr(simulator, "name", None)
    if name == "dem":
        return dem_conventions(experiment.dem_model)
    if name == "liggghts":
        return dict(LIGGGHTS_38)
    return None


def conventions_for(simulator_name: str, experiment: Any) -> dict | None:
    """The conventions a campaign made with ``simulator_name`` (its store's ``simulator``) used, for a store or
    posterior written before they were recorded: the built-in DEM's from the stored DEM model, LIGGGHTS 3.8's
    and YADE's for the presets, None for anything else."""
    if simulator_name == "dem":
        return dem_conventions(experiment.dem_model)
    if simulator_name == "liggghts":
        return dict(LIGGGHTS_38)
    if simulator_name == "yade":
        return dict(YADE_BALL)
    return None


def from_record(text: str | None) -> dict | None:
    """Conventions from their stored JSON (a store's meta, a posterior's attribute); None when absent."""
    if not text:
        return None
    try:
        value = json.loads(text)
    except ValueError:
        return None
    return value if isinstance(value, dict) else None


def differences(calibrated: dict | None, target: dict) -> list[tuple[str, str, str]]:
    """(switch, calibrated value, target's value) for every switch both name and set otherwise."""
    if not calibrated:
        return []
    return [(k, str(calibrated[k]), str(target[k])) for k in FIELDS
            if k in calibrated and k in target and str(calibrated[k]) != str(target[k])]


def describe(conv: dict | None) -> str:
    """One phrase: ``rolling_model 'cdt', tangential_cap 'total' (bayescal built-in DEM)``."""
    if not conv:
        return "unknown (the campaign's simulator records none)"
    linear = conv.get("model") == "linear_cundall_strack"
    keys = [k for k in FIELDS if k in conv and (linear or k not in YADE_SWITCHES)]
    return ", ".join(f"{k} {conv[k]!r}" for k in keys) + f" ({conv.get('code', '?')})"


def mismatch_warning(file_name: str, calibrated: dict | None, target: dict) -> str | None:
    """The one warning line for a DEM file whose code computes the contacts otherwise than the calibration
    did, or None when they agree (or the calibration's conventions are unknown)."""
    diff = differences(calibrated, target)
    if not diff:
        return None
    what = ", ".join(f"{k} {ours!r} (calibrated) vs {theirs!r}" for k, ours, theirs in diff)
    how = ("[dem.overrides] contact = { rolling_model = \"cdt_liggghts\", tangential_cap = \"spring\" }"
           if target is LIGGGHTS_38 else "its switches in [dem.overrides.contact]")
    return (f"warning: {file_name} is for {target['code'].split(' (')[0]}, whose contact laws differ from the "
            f"calibration's: {what}; its rate at these sets may be ~2 % off the calibrated one (issue 29 measured "
            f"the default laws 1.8 % below LIGGGHTS 3.8, its two switches +0.2 %); to match, calibrate with {how} "
            f"(docs/export-sets.md, 'Contact conventions')")
