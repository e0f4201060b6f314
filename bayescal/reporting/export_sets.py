"""``bayescal export-sets``: calibrated parameter sets in the forms DEM codes read.

Sets. The posterior median (per parameter, the median of its marginal) and K members spread over the
posterior: :func:`bayescal.diagnostics.validate.pick_posterior_members`, the greedy farthest-point (max-min)
picks in the unit box (each parameter scaled by its prior range) among the draws inside the 95 %
highest-density region, starting at both ends of the ridge. They are the very picks ``bayescal validate --k
K`` runs, and the first K of a larger pick are the picks of K (the greedy rule only adds), so with the
``validation.json`` of that command (``--validation``) each member is matched to the point it ran (unit-box
distance below :data:`MATCH_TOL_UNIT`) and marked ``validated`` with the DEM's rate; K then defaults to the
validation's K. The marginal median of a ridge-shaped posterior can lie off the ridge: its predicted rate and
``z_measurement`` say how well it reproduces the measurement; the members lie on the ridge.

"Rate" here is the experiment's measured quantity: the texts (``liggghts.in`` comments, the printed table,
sets.json's note) name it in its unit (:func:`bayescal.experiment.observables.quantity_words`: a heap angle in
deg); sets.json's ``measurement`` records ``quantity`` / ``label`` / ``unit``; the keys keep their
``rate`` / ``_kg_s`` names.

Predicted rates. The surrogate's mean and latent sd at each set, corrected to the experiment's scale by the
likelihood's own model (:func:`bayescal.diagnostics.validate.posterior_model`, whose ``rate`` is
:func:`bayescal.inference.likelihood.corrected_rate`: f mu and sqrt((f sigma_GP)^2 + (s_f f mu)^2), with f and
s_f at the set's parameters where ``[correction]`` has paired runs), the
predictive sd of the measured mean rate about it (its ``total_variance``, i.e.
:func:`bayescal.inference.likelihood.total_variance`: measurement, GP, correction and discrepancy terms) and
z = (f mu - y) / that sd.

Files written into the output folder:

* ``sets.csv`` and ``sets.json``: one row per set (parameters, predicted rates, validation); the JSON adds
  the parameters' ``dem_field`` and units, the measurement and correction, and each set's full DEM contact
  and material values.
* ``liggghts.in``: one block per set of LIGGGHTS 3.8 ``fix property/global`` lines, spelled as
  ``bench/liggghts/in.silo`` spells them (atom type 1 the particles, type 2 the walls; ``peratomtype`` lists
  per type, ``peratomtypepair 2`` matrices row by row, 11 12 21 22, the never-used wall-wall entry repeating
  particle-wall as that deck does), and the particle density as a comment and ``set type 1 density``. Every
  block defines the same fix IDs, so paste the block of the set you want into your deck (a later block in
  one deck replaces an earlier one). Values come from the experiment's DEM model with the set applied
  (:meth:`bayescal.experiment.spec.Experiment.dem_overrides`: tied or fixed wall values included).
* ``edem_materials.csv``: an EDEM-style material table (set, material, interaction partner, property,
  value, unit): per material Poisson's ratio, Young's modulus and the shear modulus EDEM asks for,
  G = E / (2 (1 + nu)) (isotropic linear elasticity; EDEM's Hertz-Mindlin model takes G), the particle
  density, and per interaction pair (particle-particle, particle-wall) the coefficients of restitution,
  static and rolling friction. The DEM model has no wall density (its walls do not move): set EDEM's
  geometry density yourself; it does not enter a fixed geometry's contacts.

A calibrated parameter whose ``dem_field`` is none of these properties is in ``sets.csv`` / ``sets.json``
but in neither DEM file; a warning line says so.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dem import atomic

from bayescal.campaign import conventions as cc
from bayescal.errors import BayescalError
from bayescal.experiment.observables import RATE_WORDS, QuantityWords

DEFAULT_MEMBERS = 4  # members besides the median when neither --n-members nor a validation gives K
MATCH_TOL_UNIT = 1e-9  # unit-box distance under which a set is the point a validation ran

# (DEM material table, material name), in LIGGGHTS atom-type order (bench/liggghts/in.silo: 1 particles, 2 walls)
MATERIALS = (("particles", "particle"), ("wall", "wall"))
INTERACTIONS = (("particle_particle", "particle", "particle"), ("particle_wall", "particle", "wall"))


@dataclass(frozen=True)
class Property:
    """One DEM config field as LIGGGHTS (``fix property/global`` name, None: not a property/global) and
    EDEM (the name in its material / interaction dialogs) call it."""

    dem: str
    liggghts: str | None
    edem: str
    unit: str


YOUNGS = Property("youngs_modulus_pa", "youngsModulus", "Young's modulus", "Pa")
POISSON = Property("poisson_ratio", "poissonsRatio", "Poisson's ratio", "-")
MATERIAL_PROPERTIES = (YOUNGS, POISSON)
SHEAR = Property("", None, "Shear modulus", "Pa")  # EDEM's elastic input, from YOUNGS and POISSON
DENSITY = Property("density_kg_m3", None, "Density", "kg/m3")  # particles only; LIGGGHTS: set type 1 density
PAIR_PROPERTIES = (Property("restitution", "coefficientRestitution", "Coefficient of restitution", "-"),
                   Property("static_friction", "coefficientFriction", "Coefficient of static friction", "-"),
                   Property("rolling_friction", "coefficientRollingFriction", "Coefficient of rolling friction",
                            "-"))


def covered_fields() -> set[str]:
    """The dotted DEM fields that liggghts.in and edem_materials.csv carry."""
    out = {f"particles.{DENSITY.dem}"}
    out |= {f"{table}.{p.dem}" for table, _ in MATERIALS for p in MATERIAL_PROPERTIES}
    out |= {f"{table}.{p.dem}" for table, _, _ in INTERACTIONS for p in PAIR_PROPERTIES}
    return out


def shear_modulus_pa(youngs_modulus_pa: float, poisson_ratio: float) -> float:
    """G = E / (2 (1 + nu)), isotropic linear elasticity (e.g. Timoshenko & Goodier, Theory of Elasticity)."""
    return youngs_modulus_pa / (2.0 * (1.0 + poisson_ratio))


@dataclass
class ParameterSet:
    """One exported set: its parameters, the DEM model with them applied, the surrogate's corrected rate."""

    label: str  # "median", "member 1", ...
    kind: str  # "median" | "member"
    params: dict[str, float]
    dem: Any  # dem.config.SiloConfig with the set applied; None when another simulator ran the campaign
    rate_kg_s: float  # corrected surrogate mean f mu
    rate_sd_kg_s: float  # its model sd (GP and correction terms)
    predictive_sd_kg_s: float  # sd of the measured mean rate about it (the likelihood's total variance)
    z_measurement: float  # (f mu - y) / predictive sd
    validation: dict = field(default_factory=dict)  # the matched validation row's label and DEM rate, or {}
    words: QuantityWords = RATE_WORDS  # how the texts name the measured quantity (the *_kg_s values are in its unit)

    def dem_value(self, dotted: str) -> float:
        table, key = dotted.split(".", 1)
        return float(getattr(getattr(self.dem, table), key))

    def value(self, table: str, prop: Property) -> float:
        return self.dem_value(f"{table}.{prop.dem}")

    def row(self, names: list[str]) -> dict[str, Any]:
        v = self.validation
        return {"set": self.label, "kind": self.kind, **{n: self.params[n] for n in names},
                "rate_kg_s": self.rate_kg_s, "rate_sd_kg_s": self.rate_sd_kg_s,
                "predictive_sd_kg_s": self.predictive_sd_kg_s, "z_measurement": self.z_measurement,
                "validated": bool(v), "validation_point": v.get("label"), "dem_rate_kg_s": v.get("dem_rate_kg_s"),
                "dem_stderr_kg_s": v.get("dem_stderr_kg_s"), "inside_band": v.get("inside_band")}


def default_out_dir(posterior_path: str | Path) -> Path:
    """Where the sets go without --out: ``<posterior stem>-sets/`` beside the posterior."""
    posterior_path = Path(posterior_path)
    return posterior_path.with_name(posterior_path.stem + "-sets")


def read_validation(path: str | Path, bundle: Any) -> dict:
    """The ``validation.json`` of `bayescal validate` (the file or its folder), checked to be of this
    posterior (same surrogate training hash); a one-line BayescalError otherwise."""
    from bayescal.reporting.report.inputs import load_validation

    p = Path(path)
    data, _, note = load_validation(p.parent if p.is_file() else p, ())
    if data is None:
        raise BayescalError(f"--validation {path}: {note}; give the validation.json (or its folder) that "
                            f"`bayescal validate` wrote")
    request = data.get("request")
    if not isinstance(request, dict) or not isinstance(data.get("rows"), list):
        raise BayescalError(f"--validation {path}: not a `bayescal validate` result (no request / rows)")
    theirs = request.get("surrogate_training_hash")
    if theirs != bundle.training_hash:
        raise BayescalError(f"--validation {path} validated another posterior (surrogate training hash {theirs}, "
                            f"{bundle.path} has {bundle.training_hash}); give the validation of this posterior")
    return data


def _validation_match(theta_unit: np.ndarray, rows: list[dict], exp: Any) -> dict:
    for r in rows:
        try:
            u = exp.to_unit(np.array([float(r["params"][n]) for n in exp.names]))
        except (KeyError, TypeError, ValueError):
            continue
        if r.get("dem_rate_kg_s") is not None and float(np.linalg.norm(u - theta_unit)) < MATCH_TOL_UNIT:
            return {key: r.get(key) for key in ("label", "kind", "dem_rate_kg_s", "dem_stderr_kg_s", "z",
                                                "inside_band", "n_runs")}
    return {}


def parameter_sets(bundle: Any, n_members: int, validation: dict | None = None) -> list[ParameterSet]:
    """The median and ``n_members`` spread members of the posterior ``bundle`` with their predicted rates and
    DEM models (see module doc)."""
    from dem.config import config_from_dict, with_overrides

    from bayescal.diagnostics.validate import pick_posterior_members, posterior_model

    exp = bundle.experiment
    thetas = [np.median(bundle.draws, axis=0)]
    labels = [("median", "median")]
    if n_members:
        try:
            picks = pick_posterior_members(bundle, n_members)
        except ValueError as e:
            raise BayescalError(f"--n-members {n_members}: {e}; ask for fewer") from None
        thetas += list(picks)
        labels += [(f"member {j + 1}", "member") for j in range(n_members)]
    theta = np.vstack(thetas)
    model = posterior_model(bundle)  # the likelihood's model: corrected_rate and total_variance are its
    rate, rate_sd = model.rate(theta)
    pred_sd = np.sqrt(model.total_variance(rate, rate_sd))
    base = None if exp.dem_model is None else config_from_dict(exp.dem_model)
    rows = (validation or {}).get("rows", [])
    out = []
    for i, ((label, kind), th) in enumerate(zip(labels, theta)):
        params = dict(zip(exp.names, map(float, th)))
        out.append(ParameterSet(label=label, kind=kind, params=params,
                                dem=None if base is None else with_overrides(base, exp.dem_overrides(params)),
                                rate_kg_s=float(rate[i]),
                                rate_sd_kg_s=float(rate_sd[i]), predictive_sd_kg_s=float(pred_sd[i]),
                                z_measurement=float((rate[i] - exp.measurement.rate_kg_s) / pred_sd[i]),
                                validation=_validation_match(exp.to_unit(th), rows, exp),
                                words=exp.measurement.words))
    return out


def _g(v: float) -> str:
    return f"{v:.6g}"


def _rate_line(s: ParameterSet) -> str:
    w = s.words
    line = (f"predicted {w.label} {s.rate_kg_s:.4g} +- {s.rate_sd_kg_s:.2g} {w.unit} (surrogate, corrected as in the "
            f"likelihood; {s.z_measurement:+.2f} sd from the measurement)")
    v = s.validation
    if v:
        return line + f"; run with the DEM by `bayescal validate` ({v['label']}): {v['dem_rate_kg_s']:.4g} {w.unit}"
    return line + "; not run with the DEM"


def liggghts_snippet(sets: list[ParameterSet], source: str, calibrated: dict | None = None) -> str:
    """``fix property/global`` blocks, one per set (see module doc); ``calibrated``: the contact conventions of
    the calibration (:mod:`bayescal.campaign.conventions`), said in the header beside LIGGGHTS 3.8's."""
    contact = sets[0].dem.contact if sets else None
    diff = cc.differences(calibrated, cc.LIGGGHTS_38)
    lines = [f"# Calibrated parameter sets of {source} (bayescal export-sets), as LIGGGHTS 3.8 input lines, SI units.",
             "# One block per set; every block defines the same fix IDs m1..m5: paste the block you want into your",
             "# deck after create_box (a later block in one deck replaces an earlier one).",
             "# Atom type 1: particles, type 2: walls (as in bench/liggghts/in.silo); peratomtypepair 2 matrices are",
             "# 11 12 21 22, the wall-wall entry (never used) repeats particle-wall.",
             f"# DEM model: contact {getattr(contact, 'model', '?')}, rolling friction "
             f"{getattr(contact, 'rolling_model', '?')} (bench/liggghts/in.silo: pair_style gran model hertz "
             "tangential history rolling_friction cdt)",
             f"# Contact conventions of the calibration: {cc.describe(calibrated)}.",
             f"# LIGGGHTS 3.8's: {cc.describe({**cc.LIGGGHTS_38, 'code': 'this deck'})}: "
             + ("the same." if calibrated and not diff else
                "unknown whether the same." if not calibrated else
                "DIFFERENT (" + ", ".join(f"{k}" for k, _, _ in diff) + f"): the rate here may differ by ~2 % "
                f"from the calibrated one ({cc.MEASURED}); docs/export-sets.md, 'Contact conventions'.")]
    for s in sets:
        fixes = [[p.liggghts] + [_g(s.value(table, p)) for table, _ in MATERIALS] for p in MATERIAL_PROPERTIES]
        pp, pw = (t for t, _, _ in INTERACTIONS)
        pairs = [[p.liggghts] + [_g(s.value(t, p)) for t in (pp, pw, pw, pw)] for p in PAIR_PROPERTIES]
        density = _g(s.value("particles", DENSITY))
        lines += ["", f"# ---- set {s.label}: " + ", ".join(f"{n} = {_g(v)}" for n, v in s.params.items()),
                  "# " + _rate_line(s)]
        lines += [f"fix m{i + 1} all property/global {f[0]} peratomtype {' '.join(f[1:])}" for i, f in enumerate(fixes)]
        lines += [f"fix m{len(fixes) + i + 1} all property/global {f[0]} peratomtypepair 2 {' '.join(f[1:])}"
                  for i, f in enumerate(pairs)]
        lines += [f"# particle density {density} kg/m3: give it to fix particletemplate/sphere (density constant "
                  f"{density}); for atoms already inserted:", f"set type 1 density {density}"]
    return "\n".join(lines) + "\n"


def edem_rows(sets: list[ParameterSet]) -> list[dict[str, Any]]:
    """The EDEM-style material table (see module doc), one dict per row."""
    rows = []
    for s in sets:
        for table, material in MATERIALS:
            props = [(p, s.value(table, p)) for p in MATERIAL_PROPERTIES]
            props.append((SHEAR, shear_modulus_pa(s.value(table, YOUNGS), s.value(table, POISSON))))
            if table == "particles":
                props.append((DENSITY, s.value(table, DENSITY)))
            rows += [{"set": s.label, "material": material, "interaction_with": "", "property": p.edem, "value": v,
                      "unit": p.unit} for p, v in props]
        for table, a, b in INTERACTIONS:
            rows += [{"set": s.label, "material": a, "interaction_with": b, "property": p.edem,
                      "value": s.value(table, p), "unit": p.unit} for p in PAIR_PROPERTIES]
    return rows


def _csv_text(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows([{k: "" if v is None else v for k, v in r.items()} for r in rows])
    return buf.getvalue()


def sets_table(sets: list[ParameterSet], names: list[str]) -> str:
    """The sets as a plain-text table (what `bayescal export-sets` prints)."""
    w = sets[0].words if sets else RATE_WORDS
    head = ["set", *names, w.with_unit(w.label), "z", w.with_unit("DEM")]
    body = [[s.label, *[_g(s.params[n]) for n in names], f"{s.rate_kg_s:.4f} ± {s.rate_sd_kg_s:.4f}",
             f"{s.z_measurement:+.2f}",
             f"{s.validation['dem_rate_kg_s']:.4f}" if s.validation else "-"] for s in sets]
    widths = [max(len(r[j]) for r in [head, *body]) for j in range(len(head))]
    return "\n".join("  ".join(c.rjust(w) if j else c.ljust(w) for j, (c, w) in enumerate(zip(r, widths)))
                     for r in [head, *body])


def export_sets(posterior_path: str | Path, out_dir: str | Path, *, n_members: int | None = None,
                validation: str | Path | None = None, log: Callable[[str], None] | None = None) -> dict:
    """Write sets.csv, sets.json, liggghts.in and edem_materials.csv of the posterior into ``out_dir`` (the
    last two only when the built-in DEM ran the campaign);
    return ``{"sets": [ParameterSet], "files": [Path], "table": str}``. Everything is checked (the posterior
    and its surrogate, the DEM model, the validation) before anything is computed or written."""
    import logging

    from bayescal.emulator.correction import correction_for, correction_record
    from bayescal.inference.netcdf import load_posterior

    log = log or logging.getLogger(__name__).info
    if n_members is not None and n_members < 0:
        raise BayescalError(f"--n-members must be >= 0 (got {n_members})")
    bundle = load_posterior(posterior_path)
    exp = bundle.experiment
    # Another simulator (a [simulator] plug-in) ran the campaign: its parameters carry that simulator's own
    # names and there is no DEM model to take the fixed contact and material values from, so only the sets
    # (sets.csv / sets.json) are written, not the LIGGGHTS and EDEM files built from the DEM model.
    dem_files = exp.dem_model is not None
    val = read_validation(validation, bundle) if validation is not None else None
    k_val = int(val["request"].get("k", 0)) if val else None
    k = n_members if n_members is not None else (k_val if k_val is not None else DEFAULT_MEMBERS)
    if not dem_files:
        log(f"note: {posterior_path} was calibrated with the simulator {exp.simulator.name!r}, not the built-in DEM: "
            f"writing sets.csv and sets.json only (the parameters under that simulator's names); liggghts.in and "
            f"edem_materials.csv need the built-in DEM's model")
    for p in exp.parameters if dem_files else ():
        if p.dem_field not in covered_fields():
            log(f"warning: parameter {p.name} (dem_field {p.dem_field}) is in sets.csv / sets.json but in neither "
                f"liggghts.in nor edem_materials.csv: set it in your DEM input yourself")
    sets = parameter_sets(bundle, k, val)
    if val is not None and k_val is not None and k > k_val:
        log(f"note: members {k_val + 1}..{k} were not run by `bayescal validate` (it ran --k {k_val})")
    calibrated = calibrated_conventions(bundle)
    targets = cc.TARGETS if dem_files else {}
    for name, target in targets.items():
        line = cc.mismatch_warning(name, calibrated, target)
        if line:
            log(line)
    if dem_files and calibrated is None:
        log(f"note: the campaign's simulator {bundle.simulator!r} records no contact conventions: compare its contact "
            f"laws with LIGGGHTS' and EDEM's yourself (docs/export-sets.md, 'Contact conventions')")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names, w = exp.names, exp.measurement.words
    files = [out_dir / "sets.csv", out_dir / "sets.json"]
    files += [out_dir / "liggghts.in", out_dir / "edem_materials.csv"] if dem_files else []
    doc = {"posterior": str(posterior_path), "surrogate_training_hash": bundle.training_hash,
           "validation": None if validation is None else str(validation),
           "parameters": [{"name": p.name, "dem_field": p.dem_field, "unit": p.unit, "low": p.low, "high": p.high}
                          for p in exp.parameters],
           "measurement": {"rate_kg_s": exp.measurement.rate_kg_s, "sigma_kg_s": exp.measurement.sigma_eff_kg_s,
                           "quantity": exp.measurement.quantity, "label": w.label, "unit": w.unit},
           "correction": correction_record(correction_for(exp)),  # the model's (the sets' rates used it)
           "note": ("rate_kg_s: the surrogate's mean corrected to the experiment (factor x mu), rate_sd_kg_s its "
                    "model sd (GP and correction), predictive_sd_kg_s the sd of the measured mean "
                    f"{w.label} about it (the likelihood's variance), z_measurement = ({w.label} - measured) / "
                    "predictive sd; members: farthest-point picks in the unit box among the 95 % highest-density "
                    "draws, as `bayescal validate` picks them; "
                    f"dem_rate_kg_s: the corrected DEM {w.label} `bayescal validate` measured at that set"),
           "simulator": exp.simulator.name,
           "contact_conventions": {
               "calibrated": calibrated,
               "targets": {name: {**t, "differs": [k for k, _, _ in cc.differences(calibrated, t)]}
                           for name, t in targets.items()},
               "note": ("the forms of the contact laws the calibration's runs computed, and those of the code each "
                        f"DEM file is for; a set moved between them may change its rate by ~2 % ({cc.MEASURED}); "
                        "docs/export-sets.md, 'Contact conventions'")},
           "sets": [{**s.row(names), **({"dem_values": {f: s.dem_value(f) for f in sorted(covered_fields())}}
                                        if dem_files else {})} for s in sets]}
    texts = [_csv_text([s.row(names) for s in sets]), json.dumps(doc, indent=2, allow_nan=False) + "\n"]
    if dem_files:
        texts += [liggghts_snippet(sets, str(posterior_path), calibrated), _csv_text(edem_rows(sets))]
    atomic.write_files(dict(zip(files, texts)))  # the files of one export together: all written, or none
    return {"sets": sets, "files": files, "table": sets_table(sets, names), "contact_conventions": calibrated}


def calibrated_conventions(bundle: Any) -> dict | None:
    """The contact conventions the posterior's campaign ran with: recorded in its attributes by `bayescal fit`,
    else (a posterior written before they were) what its simulator and stored DEM model imply; None: unknown."""
    recorded = cc.from_record(bundle.idata.posterior.attrs.get("contact_conventions"))
    return recorded if recorded is not None else cc.conventions_for(bundle.simulator, bundle.experiment)
