"""The joint calibration file: several experiment files over shared parameters, and the errors they share.

    [joint]
    name = "silo_two_outlets"
    experiments = ["outlet_35mm.toml", "outlet_20mm.toml"]   # relative to this file; the first is the primary

    [[shared]]                      # an error common to several experiments' predictions, entered once
    name = "grain_size_stiffness"
    kind = "correction"             # "correction": a common factor +- sigma; "discrepancy": sigma only
    factor = 1.242
    sigma = 0.01                    # relative sd, common to every listed experiment
    experiments = ["outlet_35mm", "outlet_20mm"]   # by [experiment] name; unset: all
    note = "where its size comes from"

    [fit]                           # optional: replaces keys of the primary experiment's [fit]

Each experiment keeps its own design model, campaign, surrogate, correction and discrepancy. They must
calibrate the same parameter names (any order) with the same unit and prior (type, mean, sd); the joint box is
the intersection of their boxes. The merged [fit] (the primary's, with the joint file's keys replacing its
own) is checked as an experiment file's [fit] is, by the same schema and rules (so a fit cannot fail on a
setting after its surrogates are fitted). Every problem is refused in one line naming the file and field.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bayescal.errors import ExperimentConfigError
from bayescal.experiment.config import check_fit, load_experiment, read_toml
from bayescal.experiment.spec import Experiment
from bayescal.experiment.tables import FitSettings
from dem import schema

SHARED_KINDS = ("correction", "discrepancy")


@dataclass(frozen=True)
class SharedError:
    """A relative error common to several experiments: their predictions are multiplied by ``factor`` and
    share one epsilon ~ N(0, sigma^2), y_i = factor m_i (1 + epsilon) + own errors, for i in ``members``."""

    name: str
    kind: str
    factor: float
    sigma: float
    members: tuple[str, ...]
    note: str = ""

    def as_dict(self) -> dict:
        """The record a joint posterior stores (every field, ``factor`` 1 for a discrepancy)."""
        return dataclasses.asdict(self) | {"members": list(self.members)}


def shared_table(record: dict) -> dict:
    """The ``[[shared]]`` table a stored :meth:`SharedError.as_dict` record was read from, which
    :func:`make_joint` reads back into the same SharedError: its members as ``experiments`` and, for a
    discrepancy, no ``factor`` (the table refuses one: a discrepancy only widens, its factor is 1)."""
    table = {"experiments": list(record["members"]), **{k: v for k, v in record.items() if k != "members"}}
    if table["kind"] == "discrepancy":
        del table["factor"]
    return table


@dataclass(frozen=True)
class JointConfig:
    name: str
    description: str
    experiments: tuple[Experiment, ...]  # the primary first
    shared: tuple[SharedError, ...]
    experiment: Experiment  # the primary with the joint box (and [fit]): what the sampler and outputs use
    source: str | None = None

    @property
    def keys(self) -> list[str]:
        return [e.name for e in self.experiments]

    def as_dict(self) -> dict:
        """JSON-able: what a joint posterior records (each experiment's resolved document, as a store keeps)."""
        return {"name": self.name, "description": self.description, "source": self.source,
                "experiments": [e.to_dict() for e in self.experiments],
                "experiment_sources": [e.source for e in self.experiments],
                "shared": [s.as_dict() for s in self.shared]}


def is_joint_file(path: str | Path) -> bool:
    """Whether ``path`` is a TOML file with a [joint] table (and so not a single experiment)."""
    p = Path(path)
    if p.suffix.lower() != ".toml" or not p.is_file():
        return False
    try:
        with open(p, "rb") as fh:
            return "joint" in tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError):
        return False


def _same_prior(a: Any, b: Any) -> bool:
    return a.prior == b.prior and (a.prior == "uniform" or (math.isclose(a.mean, b.mean) and math.isclose(a.sd, b.sd)))


def joint_parameters(experiments: list[Experiment], where: str) -> tuple:
    """The primary's parameter specs with the intersected boxes; one-line errors for names, units, priors."""
    first = experiments[0]
    out = []
    for p in first.parameters:
        low, high = p.low, p.high
        for e in experiments[1:]:
            q = {x.name: x for x in e.parameters}.get(p.name)
            if set(e.names) != set(first.names) or q is None:
                raise ExperimentConfigError(
                    f"{where}: experiment {e.name!r} calibrates {sorted(e.names)}, the primary {first.name!r} "
                    f"{sorted(first.names)}: every experiment must calibrate the same parameter names")
            if q.unit != p.unit:
                raise ExperimentConfigError(
                    f"{where}: parameter {p.name!r} has unit {q.unit!r} in {e.name!r} but {p.unit!r} in "
                    f"{first.name!r}: give it one unit in every experiment")
            if not _same_prior(p, q):
                raise ExperimentConfigError(
                    f"{where}: parameter {p.name!r} has another prior in {e.name!r} ({q.prior}) than in "
                    f"{first.name!r} ({p.prior}): one parameter has one prior; give them the same")
            low, high = max(low, q.low), min(high, q.high)
        if not low < high:
            raise ExperimentConfigError(f"{where}: the boxes of parameter {p.name!r} do not overlap; widen them")
        out.append(dataclasses.replace(p, low=low, high=high))
    return tuple(out)


def _positive_number(value: Any) -> bool:
    """A finite number > 0 (not a bool, which TOML keeps apart but Python counts as an int)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value) and value > 0


def _shared(tables: Any, keys: list[str], experiments: list[Experiment], where: str) -> tuple[SharedError, ...]:
    if not isinstance(tables, list):
        raise ExperimentConfigError(f"{where}: shared: write each shared error as a [[shared]] table")
    out, seen = [], set()
    for i, t in enumerate(tables):
        at = f"{where}: shared[{i}]"
        if not isinstance(t, dict):
            raise ExperimentConfigError(f"{at}: must be a table")
        unknown = sorted(set(t) - {"name", "kind", "factor", "sigma", "experiments", "note"})
        if unknown:
            raise ExperimentConfigError(f"{at}.{unknown[0]}: unknown key (name, kind, factor, sigma, experiments, note)")
        name = t.get("name", f"shared{i}")
        if not isinstance(name, str) or not name:
            raise ExperimentConfigError(f"{at}.name: give the error's name as a non-empty string (got {name!r})")
        kind = t.get("kind")
        if kind not in SHARED_KINDS:
            raise ExperimentConfigError(f"{at}.kind: give one of {', '.join(SHARED_KINDS)} (got {kind!r})")
        sigma, factor = t.get("sigma"), t.get("factor", 1.0)
        if not _positive_number(sigma):
            raise ExperimentConfigError(f"{at}.sigma: give the relative sd, a finite number > 0 (got {sigma!r})")
        if kind == "discrepancy" and "factor" in t:
            raise ExperimentConfigError(f"{at}.factor: a discrepancy has no factor (use kind = \"correction\")")
        if not _positive_number(factor):
            raise ExperimentConfigError(f"{at}.factor: give a finite number > 0 (got {factor!r})")
        members = t.get("experiments", keys)
        if not isinstance(members, list) or not all(isinstance(m, str) for m in members):
            raise ExperimentConfigError(f"{at}.experiments: give a list of [experiment] names, e.g. "
                                        f"{schema.fmt(keys[:2])} (got {schema.fmt(members)})")
        members = tuple(members)
        bad = [m for m in members if m not in keys]
        if bad or len(members) < 2 or len(set(members)) != len(members):
            raise ExperimentConfigError(
                f"{at}.experiments: name at least two different experiments of {keys}"
                + (f" ({bad[0]!r} is none)" if bad else ""))
        for m in members:
            e = experiments[keys.index(m)]
            if e.discrepancy.prior == "half_normal":
                raise ExperimentConfigError(
                    f"{at}: experiment {m!r} has a half-normal [discrepancy]; a shared error needs a fixed one "
                    f"there (or move it into a shared discrepancy)")
        if name in seen:
            raise ExperimentConfigError(f"{at}.name: {name!r} is given twice")
        seen.add(name)
        out.append(SharedError(name=name, kind=kind, factor=float(factor), sigma=float(sigma), members=members,
                               note=str(t.get("note", ""))))
    return tuple(out)


def joint_from_dict(doc: dict, base_dir: str | Path, source: str) -> JointConfig:
    """Validate a parsed joint file (see the module doc) and load its experiment files."""
    unknown = sorted(set(doc) - {"joint", "shared", "fit"})
    if unknown:
        raise ExperimentConfigError(f"{source}: {unknown[0]}: unknown table (joint, shared, fit)")
    j = doc.get("joint")
    if not isinstance(j, dict):
        raise ExperimentConfigError(f"{source}: joint: missing [joint] table")
    bad = sorted(set(j) - {"name", "description", "experiments"})
    if bad:
        raise ExperimentConfigError(f"{source}: joint.{bad[0]}: unknown key (name, description, experiments)")
    files = j.get("experiments")
    if not isinstance(files, list) or len(files) < 2 or not all(isinstance(f, str) for f in files):
        raise ExperimentConfigError(f"{source}: joint.experiments: list at least two experiment files")
    base = Path(base_dir)
    experiments = []
    for f in files:
        p = base / f
        if not p.is_file():
            raise ExperimentConfigError(f"{source}: joint.experiments: {f} not found (relative to {base})")
        experiments.append(load_experiment(p))
    return make_joint(experiments, doc.get("shared", []), doc.get("fit", {}), name=str(j.get("name") or Path(source).stem),
                      description=str(j.get("description", "")), source=source)


def _merged_fit(primary: Experiment, fit: Any, source: str) -> FitSettings:
    """The primary's [fit] with the joint file's keys replacing its own, validated by the experiment file's
    schema (:class:`FitSettings`: types, ranges, unknown keys) and rules (``check_fit``: walkers even and
    >= 2 x parameters + 2, max_steps >= block_steps) on the merged table, as a [fit] in one file would be."""
    if fit is None:
        fit = {}
    if not isinstance(fit, dict):
        raise ExperimentConfigError(f"{source}: fit: write the fit settings as a [fit] table")
    try:
        merged = schema.validate(FitSettings, dataclasses.asdict(primary.fit) | fit, ExperimentConfigError,
                                 at=("fit",))
        check_fit(merged, primary.ndim)
    except ExperimentConfigError as e:
        raise ExperimentConfigError(f"{source}: {e}") from None
    return merged


def make_joint(experiments: list[Experiment], shared: list[dict] | None = None, fit: dict | None = None, *,
               name: str = "joint", description: str = "", source: str = "joint") -> JointConfig:
    """A :class:`JointConfig` from loaded experiments (the primary first), ``[[shared]]`` tables and ``[fit]``
    overrides, checked as the joint file is."""
    keys = [e.name for e in experiments]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ExperimentConfigError(f"{source}: joint.experiments: two experiments are named {dup[0]!r}; give each "
                                    f"its own [experiment] name")
    params = joint_parameters(experiments, source)
    primary = dataclasses.replace(experiments[0], parameters=params, fit=_merged_fit(experiments[0], fit, source))
    return JointConfig(name=name, description=description, experiments=tuple(experiments),
                       shared=_shared([] if shared is None else shared, keys, experiments, source), experiment=primary,
                       source=source)


def load_joint(path: str | Path) -> JointConfig:
    """Read and validate a joint calibration file; its experiment files are relative to its folder."""
    path = Path(path)
    doc = read_toml(path, "joint calibration file not found")
    return joint_from_dict(doc, path.resolve().parent, str(path))
