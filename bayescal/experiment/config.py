"""The experiment config: what is calibrated, against what, with which DEM model.

An experiment TOML (``experiments/proppant_column.toml`` is the seed paper's) has the tables of
:class:`ExperimentFile`; every field's type, range, default and meaning is in the schema
(`bayescal.experiment.tables`), and docs/experiment-config.md's reference tables are generated from it
(``python -m bayescal.experiment.reference``).
:func:`load_experiment` validates a file with :func:`dem.schema.validate`, then the rules that tie fields
together (``high > low``, a normal prior's mean and sd, the measurement from numbers or from files, ...), and
builds an :class:`Experiment`. Every error is an :class:`ExperimentConfigError` whose one-line message starts
with the file and names the dotted field.

This module is the loading and those rules; the tables live in `bayescal.experiment.tables` and the experiment
it builds in `bayescal.experiment.spec`, and their names stay importable from here.
"""

from __future__ import annotations

import copy
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

from bayescal.errors import ExperimentConfigError
from bayescal.experiment.measurement_files import measurement_from_files
from bayescal.experiment.paired_runs import pairs_from_columns, read_paired_runs
from bayescal.experiment.spec import (CorrectionSpec, Experiment, Measurement, ObservableSpec, ParameterSpec,
                                      ReferenceSet)
from bayescal.experiment.tables import (BUILTIN_DEM, MIN_FIT_STEPS, Correction, DemField, DemTable, DesignSpec,
                                        Discrepancy, ExperimentFile, ExperimentTable, FactorCurve, FitSettings,
                                        MeasurementTable, ObservableTable, ParameterTable, SimulatorName, SimulatorTable)
from dem import schema
from dem.schema import Number, Text

__all__ = ["BUILTIN_DEM", "MIN_FIT_STEPS", "Correction", "CorrectionSpec", "DemField", "DemTable", "DesignSpec",
           "Discrepancy", "Experiment", "ExperimentConfigError", "ExperimentFile", "ExperimentTable", "FitSettings",
           "Measurement", "MeasurementTable", "ObservableSpec", "ObservableTable", "ParameterSpec", "ParameterTable",
           "ReferenceSet", "SimulatorName", "SimulatorTable", "deep_merge", "experiment_from_dict", "get_dotted",
           "load_experiment"]


def _err(path: str, msg: str) -> ExperimentConfigError:
    return ExperimentConfigError(f"{path}: {msg}")


def deep_merge(base: dict, over: dict) -> dict:
    """Return ``base`` with the nested tables of ``over`` merged in (``over`` wins)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def get_dotted(d: dict, dotted: str) -> Any:
    cur: Any = d
    for part in dotted.split("."):
        if not isinstance(cur, dict) or part not in cur:
            return None
        cur = cur[part]
    return cur


def experiment_from_dict(doc: dict, base_dir: str | Path | None = None, source: str | None = None,
                         resolve_dem: bool = True) -> Experiment:
    """Validate an experiment document (a parsed TOML) and build an :class:`Experiment`.

    ``base_dir`` resolves relative paths (``dem.config``, ``design.store``). With ``resolve_dem=False`` a
    ``dem.config`` file is not read (its absence is not an error; the experiment then has no DEM model).
    """
    f = schema.validate(ExperimentFile, doc, ExperimentConfigError)
    base = Path(base_dir) if base_dir is not None else None
    name = f.experiment.name or (Path(source).stem if source else "experiment")
    simulator = _simulator(f.simulator, f.dem, doc, base)
    dem_model = _dem_model(f.dem, base) if resolve_dem else _dem_model(replace(f.dem, config=None), base)
    params = _parameters(f.parameters, simulator.name, doc.get("parameters", {}))
    names = [p.name for p in params]
    measurement = _measurement(f.measurement, doc.get("measurement", {}), base)
    for key in ("paired_runs", "pairs"):  # paired runs are rate pairs: their ratio corrects a rate only
        if getattr(f.correction, key) is not None and not measurement.is_rate:
            raise ExperimentConfigError(schema.not_allowed(
                f"correction.{key}", getattr(f.correction, key) if key == "paired_runs" else "{...}",
                f"with measurement.quantity = {schema.fmt(measurement.quantity)} (paired runs are pairs of "
                f"discharge rates; give a constant factor and sigma)"))
    correction = _correction(f.correction, params, base, doc.get("correction", {}))
    discrepancy = Discrepancy() if f.discrepancy is None else _discrepancy(f.discrepancy, doc["discrepancy"])
    design = f.design
    if base is not None and design.store is None:
        design = replace(design, store=f"{name}_campaign.sqlite")
    fit = f.fit if "walkers" in doc.get("fit", {}) else replace(f.fit, walkers=max(32, 4 * len(params)))
    check_fit(fit, len(params))
    # NAME_model becomes a posterior variable beside the parameters and rate_model
    reserved = {*names, "rate"} | {n[: -len("_model")] for n in names if n.endswith("_model")}
    exp = Experiment(name=name, description=f.experiment.description, parameters=tuple(params),
                     measurement=measurement, correction=correction, design=design, fit=fit,
                     references=tuple(_references(f.references, names)), dem_model=dem_model,
                     dem_config=f.dem.config, source=source, base_dir=str(base) if base is not None else None,
                     observables=tuple(_observable(n, t, reserved) for n, t in f.observables.items()),
                     discrepancy=discrepancy, simulator=simulator, dem_checkpoint_every_s=f.dem.checkpoint_every_s,
                     dem_checkpoint_dir=_checkpoint_dir(f.dem, base))
    if exp.uses_dem:
        _check_scenario(exp)
    return exp


def _simulator(t: SimulatorTable, dem: DemTable, doc: dict, base: Path | None) -> SimulatorTable:
    """The [simulator] table with `base_dir` resolved; the DEM takes no options, another simulator no [dem]."""
    if t.name == BUILTIN_DEM:
        for key in ("options", "timeout_s", "base_dir"):
            if key in doc.get("simulator", {}):
                raise ExperimentConfigError(schema.not_allowed(
                    f"simulator.{key}", doc["simulator"][key],
                    f'with name = "{BUILTIN_DEM}" (the built-in DEM reads its model from [dem])'))
        return t
    for key in ("config", "overrides", "checkpoint_every_s", "checkpoint_dir"):
        if getattr(dem, key) is not None:
            raise ExperimentConfigError(schema.not_allowed(
                f"dem.{key}", getattr(dem, key), f"with simulator.name = {schema.fmt(t.name)} (only the built-in "
                                                 f'DEM, name = "{BUILTIN_DEM}", reads [dem])'))
    if t.base_dir is not None and not Path(t.base_dir).is_absolute():
        if base is None:
            raise _err("simulator.base_dir", f"relative path {t.base_dir!r} but no base directory to resolve it")
        return replace(t, base_dir=str((base / t.base_dir).resolve()))
    return t if t.base_dir is not None or base is None else replace(t, base_dir=str(base))


def _checkpoint_dir(dem: DemTable, base: Path | None) -> str | None:
    """``[dem] checkpoint_dir`` resolved against the experiment's folder; it needs ``checkpoint_every_s``."""
    if dem.checkpoint_dir is None:
        return None
    if dem.checkpoint_every_s is None:
        raise _err("dem.checkpoint_dir", "needs dem.checkpoint_every_s (how often a run saves its state)")
    p = Path(dem.checkpoint_dir)
    if not p.is_absolute():
        if base is None:
            raise _err("dem.checkpoint_dir", f"relative path {dem.checkpoint_dir!r} but no base directory to resolve it")
        p = base / p
    return str(p)


def _dem_model(dem: DemTable, base: Path | None) -> dict | None:
    """The DEM config file's tables with the overrides merged in; None without either."""
    model = None
    if dem.config is not None:
        p = Path(dem.config)
        if not p.is_absolute():
            if base is None:
                raise _err("dem.config", f"relative path {dem.config!r} but no base directory to resolve it")
            p = base / p
        if not p.is_file():
            raise _err("dem.config", f"DEM config file not found: {p}")
        try:
            with open(p, "rb") as fh:
                model = tomllib.load(fh)
        except (tomllib.TOMLDecodeError, OSError) as e:
            raise _err("dem.config", f"cannot read DEM config {p}: {e}") from None
    return model if dem.overrides is None else deep_merge(model or {}, dem.overrides)


_DEM_ONLY_KEYS = ("dem_field", "tie_wall", "wall_field", "wall_value")  # what only the built-in DEM reads


def _parameters(tables: dict[str, ParameterTable], simulator: str, given: dict) -> list[ParameterSpec]:
    """The parameter specs; `given` is the [parameters] table as written (which keys each names)."""
    if not tables:
        raise ExperimentConfigError(schema.missing("parameters", "at least one [parameters.NAME] table is required"))
    params, driven_by = [], {}
    for name, t in tables.items():
        where = f"parameters.{name}"
        if not t.high > t.low:
            raise ExperimentConfigError(schema.out_of_range(f"{where}.high", t.high,
                                                            f"must be > {where}.low = {schema.fmt(t.low)}"))
        for key in ("mean", "sd"):
            if t.prior == "normal" and getattr(t, key) is None:
                raise ExperimentConfigError(schema.missing(f"{where}.{key}", 'required with prior = "normal"'))
            if t.prior != "normal" and getattr(t, key) is not None:
                raise ExperimentConfigError(schema.not_allowed(f"{where}.{key}", getattr(t, key),
                                                               'with prior = "uniform" (only a normal prior has it)'))
        if t.design_value is not None and t.exact_exponent is None:
            raise ExperimentConfigError(schema.not_allowed(f"{where}.design_value", t.design_value,
                                                           "without exact_exponent (only an exact parameter is held)"))
        if t.exact_exponent is not None:
            if t.low <= 0:
                raise ExperimentConfigError(schema.out_of_range(f"{where}.low", t.low,
                                                                "must be > 0 with exact_exponent (rate ~ x^a)"))
            if t.design_value is not None and not t.low <= t.design_value <= t.high:
                raise ExperimentConfigError(schema.out_of_range(
                    f"{where}.design_value", t.design_value, f"must be inside the box [{schema.fmt(t.low)}, "
                                                             f"{schema.fmt(t.high)}]"))
        if simulator != BUILTIN_DEM:
            for key in _DEM_ONLY_KEYS:
                if key in given.get(name, {}):
                    raise ExperimentConfigError(schema.not_allowed(
                        f"{where}.{key}", given[name][key],
                        f"with simulator.name = {schema.fmt(simulator)} (only the built-in DEM reads it; the "
                        f"simulator gets the parameter by its name {name!r})"))
            params.append(ParameterSpec(**vars(t), name=name))
            continue
        if t.dem_field is None:
            raise ExperimentConfigError(schema.missing(
                f"{where}.dem_field", f'required with the built-in DEM (simulator.name = "{BUILTIN_DEM}"), e.g. '
                                      '"particle_particle.static_friction"'))
        if t.tie_wall and t.wall_value is not None:
            raise ExperimentConfigError(schema.not_allowed(f"{where}.wall_value", t.wall_value,
                                                           "with tie_wall = true (the wall value follows the parameter)"))
        wall_field = t.wall_field
        if wall_field is None and t.dem_field.startswith("particle_particle."):
            wall_field = "particle_wall." + t.dem_field.split(".", 1)[1]
        drives_wall = t.tie_wall or t.wall_value is not None
        if drives_wall and wall_field is None:
            raise _err(f"{where}.tie_wall", f"{t.dem_field!r} has no particle-wall counterpart; set wall_field or "
                                            "drop tie_wall / wall_value")
        for dem_field in (t.dem_field, wall_field) if drives_wall else (t.dem_field,):
            if dem_field in driven_by:
                raise _err(f"{where}.dem_field", f"{dem_field!r} is already driven by parameters.{driven_by[dem_field]}")
            driven_by[dem_field] = name
        params.append(ParameterSpec(**{**vars(t), "wall_field": wall_field}, name=name))
    return params


_OTHER_QUANTITY_KEYS = ("value", "sigma", "unit")  # a measured quantity other than the rate takes these


def _measurement(t: MeasurementTable, given: dict, base: Path | None) -> Measurement:
    """The measurement from the table's numbers, or fitted from its files; `given` is the table as written
    (which keys it names)."""
    if t.synthetic and not t.note.strip():
        raise ExperimentConfigError(schema.missing(
            "measurement.note", "required with synthetic = true: say where the (non-measured) value comes from"))
    if t.quantity != "rate":
        return _other_quantity(t, given)
    for key in _OTHER_QUANTITY_KEYS:
        if key in given:
            raise ExperimentConfigError(schema.not_allowed(
                f"measurement.{key}", given[key], 'with quantity = "rate" (give rate_kg_s and sigma_kg_s in kg/s)'))
    m = _rate_measurement(t, given, base)
    return replace(m, synthetic=t.synthetic, note=t.note) if t.synthetic or t.note else m


def _other_quantity(t: MeasurementTable, given: dict) -> Measurement:
    """A measured quantity other than the rate (e.g. the heap angle): `value` and `sigma` in its unit."""
    from bayescal.experiment.observables import quantity_unit

    try:
        src_unit = quantity_unit(t.quantity)
    except ValueError as e:
        raise _err("measurement.quantity", f"{e} (or \"rate\")") from None
    for key in ("rate_kg_s", "sigma_kg_s", "files", "time_unit", "mass_unit", "fit_fraction", "fit_time_s"):
        if key in given:
            raise ExperimentConfigError(schema.not_allowed(
                f"measurement.{key}", given[key], f"with quantity = {schema.fmt(t.quantity)} (a discharge rate's key: "
                                                  f"give value and sigma in {src_unit or 'its unit'})"))
    for key in ("value", "sigma"):
        if getattr(t, key) is None:
            raise ExperimentConfigError(schema.missing(
                f"measurement.{key}", f"must be a number > 0 with quantity = {schema.fmt(t.quantity)}"))
    unit = src_unit if t.unit is None else t.unit
    if src_unit and unit != src_unit:
        raise ExperimentConfigError(schema.not_allowed(
            "measurement.unit", unit, f"with quantity = {schema.fmt(t.quantity)}: give value and sigma in "
                                      f"{src_unit!r}"))
    return Measurement(rate_kg_s=t.value, sigma_kg_s=t.sigma, repeats=t.repeats, sigma_is=t.sigma_is,
                       quantity=t.quantity, unit=unit, synthetic=t.synthetic, note=t.note)


def _check_scenario(exp: Experiment) -> None:
    """The measured quantity and the observables against the built-in DEM's scenario of the DEM model
    (:attr:`Experiment.dem_scenario`: a [heap] table, the heap test; else the silo): a quantity only the other
    scenario's runs give is refused here, before any run."""
    from bayescal.experiment.observables import quantity_scenario

    scenario, measurement, observables = exp.dem_scenario, exp.measurement, exp.observables
    if scenario is None:
        return
    what = "a heap test ([heap] table)" if scenario == "heap" else "a silo (no [heap] table)"
    model = f"the DEM model ({exp.dem_config or '[dem] overrides'}) is {what}"
    wants = quantity_scenario(measurement.quantity)
    if wants is not None and wants != scenario:
        hint = ('give quantity = "heap_angle" with value and sigma in deg' if scenario == "heap" else
                'give a silo quantity (quantity = "rate" with rate_kg_s), or a DEM config with a [heap] table')
        raise ExperimentConfigError(schema.not_allowed(
            "measurement.quantity", measurement.quantity, f"with the built-in DEM: {model}, whose runs give no "
                                                          f"{'discharge rate' if measurement.is_rate else measurement.quantity}; {hint}"))
    for o in observables:
        wants = quantity_scenario(o.source)
        if wants is not None and wants != scenario:
            raise ExperimentConfigError(schema.not_allowed(
                f"observables.{o.name}.source", o.source, f"with the built-in DEM: {model}, whose runs give no "
                                                          f"{o.source} (a {wants} run's)"))


def _rate_measurement(t: MeasurementTable, given: dict, base: Path | None) -> Measurement:
    """The discharge rate from the table's numbers, or fitted from its files."""
    if t.files is None:
        for key in ("time_unit", "mass_unit", "fit_fraction", "fit_time_s"):
            if key in given:
                raise ExperimentConfigError(schema.not_allowed(f"measurement.{key}", given[key], "without files = [...]"))
        for key in ("rate_kg_s", "sigma_kg_s"):
            if getattr(t, key) is None:
                raise ExperimentConfigError(schema.missing(f"measurement.{key}", "must be a number > 0 (or give files)"))
        return Measurement(rate_kg_s=t.rate_kg_s, sigma_kg_s=t.sigma_kg_s, repeats=t.repeats, sigma_is=t.sigma_is)
    for key in ("rate_kg_s", "sigma_kg_s", "repeats"):
        if key in given:
            raise ExperimentConfigError(schema.not_allowed(
                f"measurement.{key}", given[key],
                "with files = [...] (the files give the rate, its standard error and the number of repeats)"))
    if t.sigma_is != "mean":
        raise ExperimentConfigError(schema.not_allowed("measurement.sigma_is", t.sigma_is,
                                                       "with files = [...] (they give the sd of the mean)"))
    if "fit_fraction" in given and t.fit_time_s is not None:
        raise ExperimentConfigError(schema.not_allowed("measurement.fit_time_s", t.fit_time_s,
                                                       "with fit_fraction: give one window"))
    fm = measurement_from_files(t.files, base, t.time_unit, t.mass_unit, t.fit_fraction, t.fit_time_s)
    return Measurement(rate_kg_s=fm.rate_kg_s, sigma_kg_s=fm.sem_kg_s, repeats=len(fm.fits), sigma_is="mean",
                       files=tuple(t.files), repeat_rates_kg_s=fm.repeat_rates_kg_s,
                       ci95_halfwidth_kg_s=fm.ci95_halfwidth_kg_s, fit_window=fm.fits[0].window,
                       repeat_fits=fm.fits)


def _correction(t: Correction, params: list[ParameterSpec], base: Path | None, given: dict) -> Correction:
    """`t` itself for a constant factor; with paired runs (a file or inline), a :class:`CorrectionSpec` with
    the pairs read and checked against the parameters (and its factor curve, :func:`_factor_curve`). ``given``:
    the table as written."""
    if t.paired_runs is None and t.pairs is None:
        for key in ("over", "pairs_file", "pairs_sha256", "factor_by", "ratio_length_scale_min"):
            if getattr(t, key) is not None:
                raise ExperimentConfigError(schema.not_allowed(
                    f"correction.{key}", "{...}" if key == "factor_by" else getattr(t, key),
                    "without paired_runs (it belongs to a parameter-dependent correction; drop it, or give the "
                    "paired runs)"))
        return t
    if t.paired_runs is not None and t.pairs is not None:
        raise _err("correction.pairs", "not allowed with paired_runs: give the paired runs once, as a CSV file "
                                       "(paired_runs) or inline (pairs)")
    if t.paired_runs is not None:
        for key in ("pairs_file", "pairs_sha256"):
            if getattr(t, key) is not None:
                raise ExperimentConfigError(schema.not_allowed(
                    f"correction.{key}", getattr(t, key), "with paired_runs (it records where inline pairs came "
                                                          "from): drop it"))
    names = [p.name for p in params]
    if t.over is not None:
        if not t.over:
            raise ExperimentConfigError(schema.out_of_range(
                "correction.over", t.over, f"must name at least one parameter ({', '.join(names)}), or be unset "
                                           "for all"))
        for n in t.over:
            if n not in names:
                raise _err("correction.over", schema.unknown("parameter", n, names) + " (over names the "
                                              "parameters the ratio depends on)")
        twice = sorted({n for n in t.over if t.over.count(n) > 1})
        if twice:
            raise _err("correction.over", f"names {twice[0]} twice; name each parameter once")
    if t.paired_runs is not None:
        pairs = read_paired_runs(t.paired_runs, base, params, t.over)
    else:
        pairs = pairs_from_columns(t.pairs, params, t.over, file=t.pairs_file, sha256=t.pairs_sha256)
    common = dict(over=None if t.over is None else list(t.over), paired=pairs,
                  ratio_length_scale_min=t.ratio_length_scale_min)
    if t.factor_by is None:
        return CorrectionSpec(factor=t.factor, sigma=t.sigma, **common)
    return CorrectionSpec(factor=None, sigma=None, factor_by=_factor_curve(t.factor_by, params, given), **common)


def _factor_curve(c: FactorCurve, params: list[ParameterSpec], given: dict) -> FactorCurve:
    """``[correction.factor_by]`` checked: in place of ``factor`` and ``sigma`` (not given beside it), over a
    parameter, its knots increasing and inside that parameter's box, a factor > 0 and a sigma >= 0 at each."""
    for key in ("factor", "sigma"):
        if key in given:
            raise ExperimentConfigError(schema.not_allowed(
                f"correction.{key}", given[key], "with correction.factor_by (which gives the factor and its sigma "
                                                 "at each of its values): drop it"))
    by = {p.name: p for p in params}
    if c.parameter not in by:
        raise _err("correction.factor_by.parameter", schema.unknown("parameter", c.parameter, list(by)))
    spec = by[c.parameter]
    if len(c.at) < 2 or any(b <= a for a, b in zip(c.at, c.at[1:])):
        raise ExperimentConfigError(schema.out_of_range(
            "correction.factor_by.at", c.at, "must be 2 or more values, increasing"))
    if c.at[0] < spec.low or c.at[-1] > spec.high:
        raise ExperimentConfigError(schema.out_of_range(
            "correction.factor_by.at", c.at, f"must lie inside {c.parameter}'s box [{spec.low:g}, {spec.high:g}]"))
    for key, ok, what in (("factor", lambda v: v > 0, "> 0"), ("sigma", lambda v: v >= 0, ">= 0")):
        values = getattr(c, key)
        if len(values) != len(c.at):
            raise ExperimentConfigError(schema.out_of_range(
                f"correction.factor_by.{key}", values, f"must give one value per value of `at` ({len(c.at)})"))
        if not all(ok(v) for v in values):
            raise ExperimentConfigError(schema.out_of_range(f"correction.factor_by.{key}", values,
                                                            f"must be {what} at each value of `at`"))
    return c


def _discrepancy(t: Discrepancy, given: dict) -> Discrepancy:
    """`t` if its prior has the one value it takes; `given` is the table as written."""
    if t.prior == "half_normal":
        if "relative_sigma" in given:
            raise ExperimentConfigError(schema.not_allowed("discrepancy.relative_sigma", given["relative_sigma"],
                                                           'with prior = "half_normal" (give scale instead)'))
        if t.scale is None:
            raise ExperimentConfigError(schema.missing("discrepancy.scale", 'required with prior = "half_normal"'))
    elif t.scale is not None:
        raise ExperimentConfigError(schema.not_allowed("discrepancy.scale", t.scale,
                                                       'with prior = "fixed" (it takes relative_sigma)'))
    elif "relative_sigma" not in given:
        raise ExperimentConfigError(schema.missing("discrepancy.relative_sigma", 'required with prior = "fixed"'))
    return t


def check_fit(fit: FitSettings, ndim: int) -> None:
    least = 2 * ndim + 2  # emcee's stretch move needs more walkers than twice the dimension
    if fit.walkers < least:
        raise ExperimentConfigError(schema.out_of_range("fit.walkers", fit.walkers,
                                                        f"must be >= {least} (2 x {ndim} parameters + 2)"))
    if fit.walkers % 2:
        raise ExperimentConfigError(schema.out_of_range("fit.walkers", fit.walkers, "must be even"))
    if fit.max_steps < fit.block_steps:
        raise ExperimentConfigError(schema.out_of_range("fit.max_steps", fit.max_steps,
                                                        f"must be >= fit.block_steps = {fit.block_steps}"))


def _references(tables: dict[str, dict[str, Any]], names: list[str]) -> list[ReferenceSet]:
    refs = []
    for key, t in tables.items():
        for k in t:
            if k != "label" and k not in names:
                raise ExperimentConfigError(schema.unknown("key", k, ["label", *names], prefix=f"references.{key}."))
        values = schema.validate(dict[str, Number], {k: v for k, v in t.items() if k != "label"},
                                 ExperimentConfigError, at=("references", key))
        label = schema.validate(Text, t.get("label", key), ExperimentConfigError, at=("references", key, "label"))
        refs.append(ReferenceSet(key=key, label=label, values=values))
    return refs


def _observable(name: str, t: ObservableTable, reserved: set[str]) -> ObservableSpec:
    from bayescal.experiment.observables import resolve_source

    where = f"observables.{name}"
    if name in reserved:
        raise _err(where, f"the name {name!r} is taken (by the rate or a parameter); choose another")
    try:
        extractor = resolve_source(t.source)
    except ValueError as e:
        raise _err(f"{where}.source", str(e)) from None
    unit = extractor.unit if t.unit is None else t.unit
    if extractor.unit and unit != extractor.unit:
        raise ExperimentConfigError(schema.not_allowed(
            f"{where}.unit", unit, f"with source {t.source!r}: give value and sigma in {extractor.unit!r}"))
    if t.synthetic and not t.note.strip():
        raise ExperimentConfigError(schema.missing(
            f"{where}.note", "required with synthetic = true: say where the (non-measured) value comes from"))
    return ObservableSpec(**{**vars(t), "unit": unit}, name=name)


def read_toml(path: Path, missing: str, folder: str | None = None) -> dict:
    """The TOML document at ``path``, or a one-line ExperimentConfigError: ``missing`` when it is not a file
    (``folder`` instead when it is a folder, if given), invalid TOML, or unreadable. Every bayescal file
    (experiment, joint calibration, plan candidates) is read through it."""
    if not path.is_file():
        raise ExperimentConfigError(f"{path}: {folder if folder is not None and path.is_dir() else missing}")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise ExperimentConfigError(f"{path}: not valid TOML: {e}") from None
    except OSError as e:
        raise ExperimentConfigError(f"{path}: cannot read: {e.strerror}") from None


def load_experiment(path: str | Path, resolve_dem: bool = True) -> Experiment:
    """Read and validate an experiment TOML; relative paths in it are relative to its folder."""
    path = Path(path)
    doc = read_toml(path, "experiment config not found", folder="a folder, not an experiment config (.toml) file")
    try:
        return experiment_from_dict(doc, base_dir=path.resolve().parent, source=str(path), resolve_dem=resolve_dem)
    except ExperimentConfigError as e:
        raise ExperimentConfigError(f"{path}: {e}") from None
