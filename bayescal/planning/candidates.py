"""The candidate experiments of `bayescal plan`: a small TOML file, its checks, and each candidate's predictive
model (its surrogate, fitted from its campaign store as `bayescal fit` fits one, with its total variance).

    [plan]
    description = "what is being planned"      # optional
    min_pilot_runs = 16                          # optional: runs a candidate's campaign needs (default 16)

    [candidates.bulk_density]
    label = "settled bulk density"               # optional: the table's name for it
    kind = "bulk_density"                        # optional: gives the default uncertainty (DEFAULT_UNCERTAINTY)
    experiment = "../proppant_column.toml"       # relative to this file: design model, campaign, correction
    quantity = "bulk_density"                    # "rate" (default) or an observable source of that campaign
    sigma_rel = 0.01                             # measurement sd relative to the value ... or
    # sigma = 15.0                               # ... in the quantity's unit (one of the two, or a kind)
    unit = "kg/m3"                               # optional; must be the source's unit when it has one
    exact_powers = { rho = 1.0 }                 # observable: parameters it follows exactly as x^a
    planned = false                              # true: the experiment file is not written yet
    needs = "what is missing"                    # required with planned = true
    note = "where the sigma comes from"

The quantity "rate" is the experiment's corrected rate f mu(theta) with its correction and discrepancy, the
total variance of the likelihood (:meth:`bayescal.inference.likelihood.PosteriorModel.total_variance`), the
candidate's sigma in place of the experiment's [measurement] one (whose value is not used). The quantity the
experiment itself measures (its ``[measurement] quantity``, e.g. ``"heap_angle"`` for the heap test) is
predicted the same way, with the experiment's correction and its ``exact_exponent`` powers (so it takes no
``exact_powers``). Any other observable
quantity is a GP fitted on the values its source (:mod:`bayescal.experiment.observables`) reads from the
campaign's runs, with variance sigma^2 + sigma_GP^2, the likelihood's observable term. A relative sigma is
turned into the quantity's unit at the median predicted value over today's posterior.

A candidate is *ready* when its experiment file loads, calibrates the posterior's parameters (same names, units
and priors: :func:`bayescal.joint.config.joint_parameters`) and its campaign holds at least ``min_pilot_runs``
done runs giving the quantity; otherwise the plan reports what it needs (an experiment file, a pilot campaign
of >= 16 runs: ``bayescal design FILE``) and computes nothing for it. A held parameter of the campaign (one
with ``exact_exponent``, kept at its design value) cannot be learnt from the runs, so an observable needs its
exponent in ``exact_powers``.

Every problem in the file is refused in one line naming the file and the field, before any compute.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bayescal.errors import ExperimentConfigError
from bayescal.experiment.config import read_toml
from bayescal.experiment.observables import RATE, RATE_UNIT, quantity_label

MIN_PILOT_RUNS = 16  # the pilot campaign: >= 16 DEM runs (4 x 4 parameters, a space-filling start)
PLAN_KEYS = ("description", "min_pilot_runs")
CANDIDATE_KEYS = ("label", "kind", "experiment", "quantity", "sigma", "sigma_rel", "unit", "exact_powers", "planned",
                  "needs", "note")

# Default measurement uncertainties by kind, used when a candidate gives neither sigma nor sigma_rel. Each is an
# assumption to be replaced by the lab's own repeats; where it comes from:
DEFAULT_UNCERTAINTY: dict[str, dict[str, Any]] = {
    # ±1 deg: the stated value for a lifted-cylinder (fixed-base) angle of repose; reviews of the test
    # report repeatabilities of about a degree for free-flowing grains (Al-Hashemi & Al-Amoudi 2018, Powder
    # Technol. 330, 397, "A review on the angle of repose of granular materials").
    "heap_angle": {"sigma": 1.0, "unit": "deg", "source": "±1° lifted-cylinder angle (assumed; Al-Hashemi & "
                                                         "Al-Amoudi 2018 review)"},
    # ±1 %: the stated value for a poured bulk density of proppant in a calibrated cylinder (the
    # procedure of ISO 13503-2 / API RP 19C); the DEM's own estimate repeats to 0.2-0.7 % over the shipped
    # campaign's replicates (bayescal.experiment.observables.settled_bulk_density_kg_m3).
    "bulk_density": {"sigma_rel": 0.01, "source": "±1 % bulk density (assumed; ISO 13503-2 procedure)"},
    # the seed paper's ±0.02 kg/s at 0.47 kg/s, 4.3 %, taken as the same relative uncertainty at another outlet
    "silo_rate": {"sigma_rel": 0.02 / 0.47, "unit": "kg/s", "source": "±4.3 %, the seed paper's ±0.02 kg/s at "
                                                                      "0.47 kg/s, at another outlet"},
    # no published number: the ratio of the rates over the two halves of the 20-80 % window of one 50 Hz
    # load-cell record (observables "late_over_early_rate"; 1 + the relative change between them); ±0.02 is an
    # assumption (the paper's repeats scatter by ±4.3 % in the whole slope, and a within-record ratio cancels
    # part of it). Replace with the lab's repeats.
    "curvature": {"sigma": 0.02, "unit": "-", "source": "±0.02 relative rate change (assumed; no source)"},
}


@dataclass(frozen=True)
class CandidateSpec:
    """One [candidates.NAME] table, checked (the module doc)."""

    name: str
    label: str
    kind: str | None
    experiment_file: Path
    quantity: str
    unit: str
    sigma: float | None  # in unit
    sigma_rel: float | None
    sigma_source: str
    exact_powers: dict[str, float]
    planned: bool
    needs: str
    note: str
    where: str  # "FILE: candidates.NAME" for messages

    def design_command(self) -> str:
        return f"bayescal design {self.experiment_file}"


@dataclass(frozen=True)
class PlanFile:
    source: str
    description: str
    min_pilot_runs: int
    candidates: tuple[CandidateSpec, ...]


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _text(t: dict, key: str, at: str, default: str = "") -> str:
    v = t.get(key, default)
    if not isinstance(v, str):
        raise ExperimentConfigError(f"{at}.{key}: give a string (got {v!r})")
    return v


def _candidate(name: str, t: Any, base: Path, source: str) -> CandidateSpec:
    from bayescal.experiment.observables import resolve_source

    at = f"{source}: candidates.{name}"
    if not isinstance(t, dict):
        raise ExperimentConfigError(f"{at}: must be a table")
    unknown = sorted(set(t) - set(CANDIDATE_KEYS))
    if unknown:
        raise ExperimentConfigError(f"{at}.{unknown[0]}: unknown key ({', '.join(CANDIDATE_KEYS)})")
    kind = t.get("kind")
    if kind is not None and kind not in DEFAULT_UNCERTAINTY:
        raise ExperimentConfigError(f"{at}.kind: give one of {', '.join(DEFAULT_UNCERTAINTY)} (got {kind!r})")
    exp = t.get("experiment")
    if not isinstance(exp, str) or not exp.strip():
        raise ExperimentConfigError(f"{at}.experiment: give the experiment file (relative to {source})")
    planned = t.get("planned", False)
    if not isinstance(planned, bool):
        raise ExperimentConfigError(f"{at}.planned: give true or false")
    needs = _text(t, "needs", at)
    if planned and not needs.strip():
        raise ExperimentConfigError(f"{at}.needs: a planned candidate says what it still needs")
    path = base / exp
    if not planned and not path.is_file():
        raise ExperimentConfigError(f"{at}.experiment: {exp} not found (relative to {base}); write it, or mark the "
                                    f"candidate planned = true with what it needs")
    quantity = _text(t, "quantity", at, RATE)
    if quantity == RATE:
        src_unit = RATE_UNIT
    else:
        try:
            src_unit = resolve_source(quantity).unit
        except ValueError as e:
            raise ExperimentConfigError(f"{at}.quantity: {e} (or \"rate\")") from None
    unit = _text(t, "unit", at, src_unit or "")
    if src_unit and unit != src_unit:
        raise ExperimentConfigError(f"{at}.unit: {quantity!r} is in {src_unit}, not {unit!r}")
    given = [k for k in ("sigma", "sigma_rel") if k in t]
    if len(given) == 2:
        raise ExperimentConfigError(f"{at}.sigma_rel: give sigma or sigma_rel, not both")
    default = DEFAULT_UNCERTAINTY.get(kind or "", {})
    if not given and not default:
        raise ExperimentConfigError(f"{at}.sigma: give the measurement's standard uncertainty (sigma, in "
                                    f"{unit or 'its unit'}, or sigma_rel), or a kind with a default "
                                    f"({', '.join(DEFAULT_UNCERTAINTY)})")
    key = given[0] if given else ("sigma" if "sigma" in default else "sigma_rel")
    value = t[key] if given else default[key]
    if not _number(value) or not value > 0:
        raise ExperimentConfigError(f"{at}.{key}: give a number > 0 (got {value!r})")
    if key == "sigma" and not given and default.get("unit") not in (None, unit):
        raise ExperimentConfigError(f"{at}.sigma: kind {kind!r}'s default is in {default['unit']}, the quantity "
                                    f"in {unit or '(-)'}; give sigma")
    powers = t.get("exact_powers", {})
    if not isinstance(powers, dict) or not all(_number(v) for v in powers.values()):
        raise ExperimentConfigError(f"{at}.exact_powers: give a table of numbers, e.g. {{ rho = 1.0 }}")
    if powers and quantity == RATE:
        raise ExperimentConfigError(f"{at}.exact_powers: a rate follows its experiment's exact_exponent; give "
                                    f"exact_powers for an observable quantity only")
    src = "stated in the candidate file" if given else default["source"]
    return CandidateSpec(name=name, label=_text(t, "label", at, name), kind=kind, experiment_file=path,
                         quantity=quantity, unit=unit, sigma=float(value) if key == "sigma" else None,
                         sigma_rel=float(value) if key == "sigma_rel" else None, sigma_source=src,
                         exact_powers={str(k): float(v) for k, v in powers.items()}, planned=planned, needs=needs,
                         note=_text(t, "note", at), where=at)


def load_candidates(path: str | Path) -> PlanFile:
    """Read and check a candidates file (the module doc); one-line ExperimentConfigError naming the field."""
    path = Path(path)
    doc = read_toml(path, "candidates file not found")
    source = str(path)
    unknown = sorted(set(doc) - {"plan", "candidates"})
    if unknown:
        raise ExperimentConfigError(f"{source}: {unknown[0]}: unknown table (plan, candidates)")
    plan = doc.get("plan", {})
    if not isinstance(plan, dict):
        raise ExperimentConfigError(f"{source}: plan: must be a table")
    bad = sorted(set(plan) - set(PLAN_KEYS))
    if bad:
        raise ExperimentConfigError(f"{source}: plan.{bad[0]}: unknown key ({', '.join(PLAN_KEYS)})")
    n_min = plan.get("min_pilot_runs", MIN_PILOT_RUNS)
    if not isinstance(n_min, int) or isinstance(n_min, bool) or n_min < 2:
        raise ExperimentConfigError(f"{source}: plan.min_pilot_runs: give an integer >= 2 (got {n_min!r})")
    cands = doc.get("candidates")
    if not isinstance(cands, dict) or not cands:
        raise ExperimentConfigError(f"{source}: candidates: give at least one [candidates.NAME] table")
    base = path.parent  # as given, so that the commands printed for the user read as they would type them
    specs = tuple(_candidate(str(k), v, base, source) for k, v in cands.items())
    return PlanFile(source=source, description=_text(plan, "description", f"{source}: plan"), min_pilot_runs=n_min,
                    candidates=specs)


# ---- a candidate against a posterior: its status and its predictive model --------------------------------
@dataclass
class Prepared:
    """A candidate checked against the posterior's experiment: ``status`` "ready" (then ``experiment`` and
    ``n_runs`` are set) or "needs" with ``message``; nothing fitted yet."""

    spec: CandidateSpec
    status: str
    message: str = ""
    experiment: Any = None
    n_runs: int = 0
    campaign: str | None = None


def prepare(spec: CandidateSpec, posterior_experiment: Any, min_runs: int = MIN_PILOT_RUNS) -> Prepared:
    """The cheap checks of a candidate (files, parameters, its campaign's runs): errors in one line, or its
    status. Nothing is fitted."""
    from bayescal.campaign.store import CampaignStore
    from bayescal.experiment.config import load_experiment
    from bayescal.joint.config import joint_parameters

    pilot = f"needs a pilot campaign of >= {min_runs} runs: `{spec.design_command()}`"
    if spec.planned:
        return Prepared(spec, "needs", f"needs {spec.needs}; then a pilot campaign of >= {min_runs} runs: "
                                       f"`{spec.design_command()}`")
    exp = load_experiment(spec.experiment_file)
    joint_parameters([posterior_experiment, exp], f"{spec.where}.experiment")  # same names, units, priors
    measured = exp.measurement.quantity
    if spec.quantity == RATE and measured != RATE:
        raise ExperimentConfigError(f"{spec.where}.quantity: {exp.name}'s runs give {measured!r} (its [measurement] "
                                    f"quantity), not a discharge rate; give quantity = {measured!r}")
    if spec.quantity == measured and spec.exact_powers:
        raise ExperimentConfigError(f"{spec.where}.exact_powers: {spec.quantity!r} is what {exp.name} measures: it "
                                    f"follows that experiment's exact_exponent; drop exact_powers")
    held = sorted(set(exp.exact_powers) - set(spec.exact_powers)) if spec.quantity != measured else []
    if held:
        raise ExperimentConfigError(
            f"{spec.where}.exact_powers: {exp.name}'s campaign holds {held[0]!r} at its design value, so its effect "
            f"on {spec.quantity} cannot be learnt from the runs; give its exponent (e.g. {{ {held[0]} = 1.0 }})")
    bad = sorted(set(spec.exact_powers) - set(exp.names))
    if bad:
        raise ExperimentConfigError(f"{spec.where}.exact_powers: {bad[0]!r} is not a parameter of {exp.name} "
                                    f"({', '.join(exp.names)})")
    path = exp.store_path()
    if path is None or not path.exists():
        return Prepared(spec, "needs", f"{pilot} (no campaign store yet)", experiment=exp)
    with CampaignStore.open(path, read_only=True) as store:
        store.check_experiment(exp)
        n = _quantity_runs(store, exp, spec.quantity)
    if n < min_runs:
        return Prepared(spec, "needs", f"{pilot} (its campaign has {n} done run(s) giving {spec.quantity})",
                        experiment=exp, n_runs=n, campaign=_shown(path))
    return Prepared(spec, "ready", experiment=exp, n_runs=n, campaign=_shown(path))


def _shown(path: Path) -> str:
    """A path as the user would type it: relative to the working folder when it lies below it."""
    import os

    p = os.path.normpath(os.path.abspath(path))
    rel = os.path.relpath(p)
    return p if rel.startswith("..") else rel


def _quantity_runs(store: Any, exp: Any, quantity: str) -> int:
    from bayescal.experiment.observables import observable_training_data

    if quantity == exp.measurement.quantity:  # the runs' own value (the store's rate columns)
        return int(store.training_data(exp.names)[1].size)
    return int(observable_training_data(store, exp.names, quantity).y.size)


@dataclass
class CandidateModel:
    """A ready candidate's Gaussian predictive in the posterior's parameter order: ``predictive(theta)`` gives
    the mean and total variance of the measured value (n,), in ``spec.unit``; for what the experiment measures,
    ``measured`` is its PosteriorModel with the candidate's sigma (what a joint posterior's shared error
    conditions: :mod:`bayescal.planning.plan`)."""

    spec: CandidateSpec
    predictive: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    sigma: float  # the measurement's standard uncertainty used, in spec.unit
    provenance: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    measured: Any = None  # what the experiment measures: its PosteriorModel with this sigma (None: an observable)


def build_model(prep: Prepared, posterior_names: list[str], draws: np.ndarray, settings: Any = None,
                log: Callable[[str], None] | None = None, factor: float = 1.0) -> CandidateModel:
    """Fit a ready candidate's surrogate on its campaign and wrap its predictive (the module doc). ``draws``
    (posterior order) fix a relative sigma at the median predicted value (times ``factor``: the shared factors
    a joint model multiplies it by) and say how much of the posterior lies outside the candidate's box."""
    log = log or (lambda s: None)
    spec, exp = prep.spec, prep.experiment
    fs = settings or exp.fit
    cols = [posterior_names.index(n) for n in exp.names]
    model_at = None
    if spec.quantity == exp.measurement.quantity:  # the rate, or what the experiment measures
        model_at, prov = _rate_model(exp, fs, log)

        def mean_var(theta: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
            model = model_at(sigma)
            m, sd = model.rate(theta)
            return m, model.total_variance(m, sd)
    else:
        mean_var, prov = _observable_model(exp, spec, fs, log)
    th = np.atleast_2d(draws)[:, cols]
    probe = th[np.linspace(0, th.shape[0] - 1, min(th.shape[0], 2000)).astype(int)]
    median_value = factor * float(np.median(mean_var(probe, 0.0)[0]))
    sigma = spec.sigma if spec.sigma is not None else spec.sigma_rel * abs(median_value)
    notes = []
    outside = float(np.mean(np.any((th < exp.lows) | (th > exp.highs), axis=1)))
    if outside > 0:
        notes.append(f"{100 * outside:.1f} % of the posterior lies outside {exp.name}'s box (its surrogate "
                     f"extrapolates there)")

    def predictive(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return mean_var(np.atleast_2d(theta)[:, cols], sigma)

    prov.update({"n_runs": prep.n_runs, "campaign": prep.campaign, "experiment": str(spec.experiment_file),
                 "median_predicted": median_value})
    return CandidateModel(spec=spec, predictive=predictive, sigma=float(sigma), provenance=prov, notes=notes,
                          measured=None if model_at is None else model_at(sigma))


def _rate_model(exp: Any, fs: Any, log: Callable[[str], None]):
    """The experiment's corrected rate (or the quantity it measures) from its campaign (bayescal.joint's
    per-experiment fit): ``model_at(sigma)``, its PosteriorModel with the candidate's sigma as the
    measurement's (the likelihood's total variance), and the provenance."""
    from bayescal.inference.likelihood import PosteriorModel
    from bayescal.joint.fit import fit_member

    bare = dataclasses.replace(exp, observables=())  # its further observables are not this candidate
    member = fit_member(bare, fs, log)
    base = member.model

    def model_at(sigma: float) -> Any:
        meas = dataclasses.replace(base.measurement, sigma_kg_s=max(sigma, 1e-300), sigma_is="mean", repeats=1)
        return PosteriorModel(bare, base.rate_model, measurement=meas, correction=base.correction,
                              discrepancy=base.discrepancy)

    m = exp.measurement  # the rate, or what the experiment measures (a heap angle, deg)
    return model_at, {"surrogate": member.surrogate.describe(quantity=quantity_label(m.quantity), unit=f" {m.unit}"),
                      "cv": member.cv.text(unit=m.unit), **member.provenance}


def _observable_model(exp: Any, spec: CandidateSpec, fs: Any, log: Callable[[str], None]):
    """A GP on the observable's values over the campaign's runs (as the fit's observable surrogates, with the
    candidate's exact powers), variance sigma^2 + sigma_GP^2 (the likelihood's observable term)."""
    from bayescal.campaign.store import CampaignStore
    from bayescal.emulator.surrogate import RateSurrogate
    from bayescal.experiment.observables import observable_training_data

    with CampaignStore.open(exp.store_path(), read_only=True) as store:
        od = observable_training_data(store, exp.names, spec.quantity)
        dem_versions = sorted({r.dem_version or "?" for r in store.runs("done")})
    sur = RateSurrogate(exp.lows, exp.highs, exp.names, n_restarts_optimizer=fs.gp_restarts, random_state=fs.seed,
                        exact_powers=spec.exact_powers).fit(od.X, od.y, groups=od.points)
    text = sur.describe(quantity=f"{spec.quantity} values", unit=f" {spec.unit or '(-)'}")
    log(f"{spec.name}: {text}")

    def mean_var(theta: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
        mu, sd = sur.predict(theta, return_std=True)
        return np.asarray(mu, dtype=float), sigma ** 2 + np.asarray(sd, dtype=float) ** 2

    return mean_var, {"surrogate": text, "cv": sur.cross_validate().text(unit=spec.unit or "(-)"), "n_skipped": len(od.skipped),
                      "dem_versions": dem_versions}
