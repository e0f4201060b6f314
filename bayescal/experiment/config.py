"""The experiment config: what is calibrated, against what, with which DEM model.

An experiment TOML (``experiments/proppant_column.toml`` is the seed paper's) has the tables of
:class:`ExperimentFile`; every field's type, range, default and meaning is in the schema below, and
docs/experiment-config.md's reference tables are generated from it (``python -m bayescal.experiment.reference``).
:func:`load_experiment` validates a file with :func:`dem.schema.validate`, then the rules that tie fields
together (``high > low``, a normal prior's mean and sd, the measurement from numbers or from files, ...), and
builds an :class:`Experiment`. Every error is an :class:`ExperimentConfigError` whose one-line message starts
with the file and names the dotted field.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np

from bayescal.errors import ExperimentConfigError
from bayescal.experiment.measurement_files import MASS_UNITS, TIME_UNITS, measurement_from_files
from bayescal.experiment.paired_runs import PairedRuns, pairs_from_columns, read_paired_runs
from dem import schema
from dem.schema import Field, Flag, FractionWindow, Identifier, Integer, Number, Text, TimeWindow, table

DemField = Annotated[Text, schema.rule(re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)+").fullmatch,
                                       "a dotted DEM field such as particle_particle.static_friction",
                                       "is not a DEM field")]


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


# ---- the file's tables ---------------------------------------------------------------------------
@table
class ExperimentTable:
    """Free text about the experiment."""

    name: Annotated[Text | None, Field(description="the experiment's name; unset: the file's name without "
                                                   "`.toml`")] = None
    description: Annotated[Text, Field(description="free text")] = ""


@table
class DemTable:
    """The DEM model of every design run ([dem-config.md](dem-config.md)): a DEM config file and/or overrides
    merged over it. The merged model is stored in the campaign, so a campaign is self-contained."""

    config: Annotated[Text | None, Field(description="path of a DEM config TOML, relative to the experiment "
                                                     "file")] = None
    overrides: Annotated[dict[str, Any] | None, Field(description=(
        "DEM config tables merged over it, e.g. `[dem.overrides.discharge] mode = \"recirculating\"`"))] = None


SimulatorName = Annotated[Text, schema.rule(re.compile(r"[A-Za-z_][\w.-]*(:[A-Za-z_][\w.]*)?").fullmatch,
                                            'a registered name such as "liggghts", or "package.module:callable"',
                                            "is not a simulator name")]
MIN_FIT_STEPS = 50  # the fewest [fit] block_steps / max_steps (bayescal fit --block-steps / --max-steps alike)
BUILTIN_DEM = "dem"  # the simulator that reads [dem] and dem_field (bayescal.campaign.runner.DemSimulator)


@table
class SimulatorTable:
    """The simulator of the design and validation runs ([simulators.md](simulators.md)). Unset: the built-in
    DEM (`name = "dem"`), which reads `[dem]` and each parameter's `dem_field`. Any other simulator takes the
    parameters by their NAMEs and reads its `options`; the DEM-only fields (`[dem]`, `dem_field`, `tie_wall`,
    `wall_field`, `wall_value`) are refused with it. `bayescal design --simulator SPEC` overrides `name`.
    With another simulator than the DEM, `name` and `options` are part of the campaign's identity (its config
    hash); `timeout_s` and `base_dir` are not."""

    name: Annotated[SimulatorName, Field(description=(
        "`\"dem\"`, a name registered in the `bayescal.simulators` entry-point group (`\"command\"`, "
        "`\"liggghts\"`) or `\"package.module:callable\"`"))] = BUILTIN_DEM
    options: Annotated[dict[str, Any], Field(description=(
        "free-form table the simulator reads; each simulator documents and checks its own keys (not with "
        "the DEM, whose model is `[dem]`)"))] = field(default_factory=dict)
    timeout_s: Annotated[Number | None, Field(gt=0, description=(
        "most seconds one run may take: a simulator that runs a command stops it then and records the run "
        "failed; unset: the simulator's default (not with the DEM)"))] = None
    base_dir: Annotated[Text | None, Field(description=(
        "folder that relative paths in `options` are resolved against; unset: the experiment file's folder "
        "(a campaign store records it)"))] = None


@table
class ParameterTable:
    """One table per calibrated parameter, in order: the DEM field it drives, its design box (which is also
    the prior's support) and its prior. NAME is an identifier; a simulator other than the built-in DEM
    ([simulators.md](simulators.md)) takes the parameter by its NAME."""

    # kw_only: a field with a default may come first (the docs list the fields in this order)
    dem_field: Annotated[DemField | None, Field(description=(
        "the DEM field it sets, e.g. `particle_particle.static_friction`; required with the built-in DEM, not "
        "allowed with another simulator"))] = field(default=None, kw_only=True)
    low: Annotated[Number, Field(description="lower end of the box, in the DEM field's unit")]
    high: Annotated[Number, Field(description="upper end of the box; more than `low`")]
    prior: Annotated[Literal["uniform", "normal"], Field(description=(
        "uniform on the box, or normal with `mean` and `sd`, truncated to the box"))] = "uniform"
    mean: Annotated[Number | None, Field(description="the normal prior's mean (required with it)")] = None
    sd: Annotated[Number | None, Field(gt=0, description="the normal prior's sd (required with it)")] = None
    tie_wall: Annotated[Flag, Field(description=(
        "true: the particle-wall value follows the parameter; false: it stays fixed, at `wall_value` when given, "
        "else at the DEM config's value"))] = False
    wall_field: Annotated[DemField | None, Field(description=(
        "the particle-wall counterpart; unset: `dem_field` with `particle_particle` replaced by "
        "`particle_wall`"))] = None
    wall_value: Annotated[Number | None, Field(description="fixed particle-wall value (not with `tie_wall`)")] = None
    exact_exponent: Annotated[Number | None, Field(description=(
        "the rate is proportional to this parameter to this power (measured, e.g. 1 for the grain density: "
        "`studies/fidelity`); the surrogate then carries it exactly and the design holds it at `design_value`"))] = None
    design_value: Annotated[Number | None, Field(description=(
        "where the design runs hold a parameter with `exact_exponent` (inside the box); unset: the prior's mean, "
        "or the box centre for a uniform prior"))] = None
    label: Annotated[Text, Field(description="axis label of the plots (matplotlib text); unset: NAME")] = ""
    unit: Annotated[Text, Field(description="unit shown on the plots")] = ""
    description: Annotated[Text, Field(description="free text")] = field(default="", compare=False)


@dataclass(frozen=True, kw_only=True)
class ParameterSpec(ParameterTable):
    """One calibrated parameter: its [parameters.NAME] table, with `wall_field` resolved."""

    name: str

    @property
    def held_value(self) -> float:
        """Where the design holds an exact parameter: `design_value`, else the prior's mean or box centre."""
        if self.design_value is not None:
            return float(self.design_value)
        return float(self.mean) if self.prior == "normal" else 0.5 * (self.low + self.high)

    @property
    def axis_label(self) -> str:
        lab = self.label or self.name
        return f"{lab} ({self.unit})" if self.unit else f"{lab} (-)"

    def log_prior(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        inside = (x >= self.low) & (x <= self.high)
        out = np.full(x.shape, -np.inf)
        if self.prior == "uniform":
            out[inside] = -math.log(self.high - self.low)
        else:
            from scipy.stats import norm

            mass = norm.cdf((self.high - self.mean) / self.sd) - norm.cdf((self.low - self.mean) / self.sd)
            z = (x[inside] - self.mean) / self.sd
            out[inside] = -0.5 * z * z - math.log(self.sd * math.sqrt(2 * math.pi)) - math.log(mass)
        return out

    def sample_prior(self, n: int, rng: np.random.Generator) -> np.ndarray:
        if self.prior == "uniform":
            return rng.uniform(self.low, self.high, size=n)
        from scipy.stats import truncnorm

        a, b = (self.low - self.mean) / self.sd, (self.high - self.mean) / self.sd
        return truncnorm.rvs(a, b, loc=self.mean, scale=self.sd, size=n, random_state=rng)



@table
class MeasurementTable:
    """The measured quantity: by default (`quantity = "rate"`) the discharge rate, as numbers or as load-cell
    records. With `sigma_is = "mean"` the quoted
    sigma is the standard uncertainty of the measured *mean* rate and enters the likelihood as it is (the seed
    paper's 0.47 ± 0.02 kg/s over 5 repeats is read this way: the paper does not say which it is, and this is
    the conservative reading); with `"repeat"` it is the sd of one repeat and the likelihood uses
    sigma / sqrt(repeats). Or, instead of the numbers, `files`: one CSV per repeat (see
    `bayescal.experiment.measurement_files`); the rate is the mean of the repeats' least-squares slopes and
    sigma its standard error s / sqrt(n), `sigma_is = "mean"`. Another quantity (e.g. `quantity =
    "heap_angle"`, the heap test's angle of repose in deg, on a DEM model with a `[heap]` table) is given as
    `value` and `sigma` in its unit; each run of the campaign records its value of that quantity
    (`bayescal.experiment.observables`), and the surrogate, correction and likelihood are the rate's."""

    quantity: Annotated[Text, Field(description=(
        "what was measured: `\"rate\"` (the discharge rate, `rate_kg_s`), or a quantity of "
        "`bayescal.experiment.observables` such as `\"heap_angle\"` (deg; needs a DEM model with `[heap]`), given "
        "as `value` and `sigma`"))] = "rate"
    value: Annotated[Number | None, Field(gt=0, description=(
        "the measured value of a quantity other than the rate, in `unit` (required with it)"))] = None
    sigma: Annotated[Number | None, Field(gt=0, description=(
        "its standard uncertainty, as `sigma_is` says (required with `value`)"))] = None
    unit: Annotated[Text | None, Field(description=(
        "with `value`: must be the quantity's unit when it has one; unset: that unit"))] = None
    synthetic: Annotated[Flag, Field(description=(
        "true: the value is not a measurement (a placeholder, or the model's own output at a chosen parameter "
        "set); then `note` must say where it comes from"))] = False
    note: Annotated[Text, Field(description="where the value comes from")] = ""
    rate_kg_s: Annotated[Number | None, Field(gt=0, description=(
        "measured mean rate (required for the rate without `files`)"))] = None
    sigma_kg_s: Annotated[Number | None, Field(gt=0, description=(
        "its standard uncertainty, as `sigma_is` says (required for the rate without `files`)"))] = None
    repeats: Annotated[Integer, Field(ge=1, description="number of repeats (not with `files`)")] = 1
    sigma_is: Annotated[Literal["mean", "repeat"], Field(description=(
        "sigma is the standard uncertainty of the mean, or the sd of one repeat"))] = "mean"
    files: Annotated[list[Text] | None, Field(description=(
        "load-cell CSVs, one per repeat (at least 2), relative to the experiment file"))] = None
    time_unit: Annotated[Literal[tuple(TIME_UNITS)] | None, Field(description=(
        "files: time unit of a bare `time` column"))] = None
    mass_unit: Annotated[Literal[tuple(MASS_UNITS)] | None, Field(description=(
        "files: mass unit of a bare `mass` column"))] = None
    fit_fraction: Annotated[FractionWindow, Field(description=(
        "files: fit each record where this share of its mass change has happened"))] = (0.2, 0.8)
    fit_time_s: Annotated[TimeWindow | None, Field(description="files: fit over this time window instead")] = None


@dataclass(frozen=True)
class Measurement:
    """The measurement the likelihood uses: from [measurement]'s numbers or fitted from its files.

    ``quantity`` names what was measured (``"rate"``, or a quantity of :mod:`bayescal.experiment.observables`
    such as ``"heap_angle"``); ``rate_kg_s`` / ``sigma_kg_s`` hold its value and sigma in ``unit`` (kg/s for
    the rate, deg for a heap angle), as the campaign store's rate columns hold each run's value of it: the
    surrogate, correction and likelihood read them whatever the quantity."""

    rate_kg_s: float = 0.47
    sigma_kg_s: float = 0.02
    repeats: int = 5
    sigma_is: str = "mean"  # "mean": sigma is the std uncertainty of the mean; "repeat": sd of one repeat
    quantity: str = "rate"
    unit: str = "kg/s"
    synthetic: bool = False  # not a measurement: `note` says where the value comes from
    note: str = field(default="", compare=False)
    # from `files` (bayescal.experiment.measurement_files): provenance only, not part of equality or to_dict
    files: tuple[str, ...] = field(default=(), compare=False)
    repeat_rates_kg_s: tuple[float, ...] = field(default=(), compare=False)
    ci95_halfwidth_kg_s: float | None = field(default=None, compare=False)  # t_{0.975,n-1} s/sqrt(n)
    fit_window: str | None = field(default=None, compare=False)
    repeat_fits: tuple = field(default=(), compare=False, repr=False)  # RepeatFit per file (for the figure)

    @property
    def is_rate(self) -> bool:
        return self.quantity == "rate"

    @property
    def sigma_eff_kg_s(self) -> float:
        """Standard uncertainty of the measured mean rate, as used in the likelihood."""
        if self.sigma_is == "repeat":
            return self.sigma_kg_s / math.sqrt(self.repeats)
        return self.sigma_kg_s


@table
class Correction:
    """Model-to-experiment correction of the rate: the measured rate is compared with `factor` times the
    model rate. Or, with paired runs (`paired_runs`: both fidelities at the same parameter sets; see
    [calibration.md](calibration.md#paired-runs-a-parameter-dependent-correction)), with `factor` × r(θ) times
    it: r(θ) is a Gaussian process of the pairs' ratio fine / design rate over the parameters in `over`, and
    `factor` the part of the correction the pairs do not cover (e.g. the grain size when the fine runs are
    coarse-grained), their relative uncertainties added in quadrature. The correction is not part of the
    campaign's identity."""

    factor: Annotated[Number, Field(gt=0, description=(
        "the factor; with paired runs, the constant factor their ratio model is multiplied by"))] = 1.0
    sigma: Annotated[Number, Field(ge=0, description=(
        "relative standard uncertainty of the factor; with paired runs added in quadrature to the ratio "
        "model's"))] = 0.0
    paired_runs: Annotated[Text | None, Field(description=(
        "CSV of paired runs, relative to the experiment file: a column per parameter NAME (in its unit, inside "
        "its box), `design_rate_kg_s`, `fine_rate_kg_s` (> 0), optionally `design_rate_stderr_kg_s` and "
        "`fine_rate_stderr_kg_s` (both or neither, >= 0: a floor under each pair's noise) and `group` (pairs "
        "held out together in the ratio's cross-validation); at least 3 pairs and 2 more than the parameters in `over`; unset: "
        "the constant `factor`"))] = None
    over: Annotated[list[Identifier] | None, Field(description=(
        "with paired runs: the parameters the ratio depends on (it is constant along the others); unset: "
        "all"))] = None
    pairs: Annotated[dict[Text, list[Number | Text]] | None, Field(description=(
        "the paired runs inline instead of `paired_runs`: one list per CSV column, one value per pair "
        "(`pairs = {mu0 = [...], ..., fine_rate_kg_s = [...]}`); a campaign store keeps them this way"))] = None
    pairs_file: Annotated[Text | None, Field(description=(
        "with `pairs`: the CSV they were read from (a record, not read)"))] = None
    pairs_sha256: Annotated[Text | None, Field(description=(
        "with `pairs`: the sha256 of that CSV's bytes (a record)"))] = None


@dataclass(frozen=True, kw_only=True)
class CorrectionSpec(Correction):
    """[correction] with paired runs, read and checked: the constant factor and sigma that multiply the ratio
    model, `over` as given and the pairs (from `paired_runs` or `pairs`, the file's name and hash with them).
    The ratio model is fitted from them in the emulator layer (:func:`bayescal.emulator.correction.correction_for`);
    a consumer that read `factor` alone from a spec would miss the ratio, so
    :func:`bayescal.inference.likelihood.correction_at` refuses one."""

    paired: PairedRuns


@table
class Discrepancy:
    """Optional model discrepancy (Kennedy & O'Hagan 2001 style), relative to the corrected rate: what the
    model cannot do at any parameter set, as a relative sd sigma_delta; the likelihood variance gains
    (sigma_delta f mu)² (see `bayescal.inference.likelihood`). Either fixed (`relative_sigma`) or uncertain
    (`prior = "half_normal"` with `scale`: sigma_delta ~ |N(0, scale²)|, marginalised in the likelihood, no
    extra posterior dimension). Without the table: none."""

    prior: Annotated[Literal["fixed", "half_normal"], Field(description="fixed or half-normal sigma_delta")] = "fixed"
    relative_sigma: Annotated[Number, Field(ge=0, le=1, description=(
        "the fixed sigma_delta (required with `prior = \"fixed\"`)"))] = 0.0
    scale: Annotated[Number | None, Field(gt=0, le=1, description=(
        "scale of the half-normal prior (required with it)"))] = None
    note: Annotated[Text, Field(description="where the size comes from")] = ""

    @property
    def active(self) -> bool:
        return self.prior == "half_normal" or self.relative_sigma > 0.0

    def describe(self) -> str:
        if self.prior == "half_normal":
            return f"relative model discrepancy sigma_delta ~ half-normal(scale {self.scale:g}), marginalised"
        if self.relative_sigma > 0.0:
            return f"relative model discrepancy sigma_delta = {self.relative_sigma:g} (fixed)"
        return "no model discrepancy term"


@table
class DesignSpec:
    """The design of DEM runs."""

    n: Annotated[Integer, Field(ge=1, description="design points")] = 40
    replicates: Annotated[Integer, Field(ge=1, description=(
        "runs with different seeds at each replicated point"))] = 1
    replicated_points: Annotated[Integer | None, Field(ge=0, description=(
        "how many of the points get replicates; unset: all"))] = None
    seed: Annotated[Integer, Field(ge=0, description="seed of the design (part of the campaign's identity)")] = 0
    store: Annotated[Text | None, Field(description=(
        "campaign store, relative to the experiment file; unset: `NAME_campaign.sqlite`"))] = None


@table
class FitSettings:
    """Sampler and surrogate settings."""

    walkers: Annotated[Integer, Field(ge=2, description=(
        "emcee walkers, even and at least 2 × parameters + 2; unset: max(32, 4 × parameters)"))] = 32
    block_steps: Annotated[Integer, Field(ge=MIN_FIT_STEPS, description="steps between convergence checks")] = 1000
    max_steps: Annotated[Integer, Field(ge=MIN_FIT_STEPS, description="most steps; at least `block_steps`")] = 20000
    autocorr_multiple: Annotated[Number, Field(ge=1, description=(
        "run until the chains are this many autocorrelation times long"))] = 50.0
    seed: Annotated[Integer, Field(ge=0, description="seed of the sampler")] = 1
    gp_restarts: Annotated[Integer, Field(ge=0, description="restarts of the GP hyperparameter fit")] = 4
    prior_draws: Annotated[Integer, Field(ge=10, description="draws of the prior for its plots and checks")] = 4000
    ensembles: Annotated[Integer, Field(ge=1, description=(
        "independent emcee ensembles: convergence is judged by R-hat / ESS across them "
        "(`bayescal.inference.convergence`)"))] = 4


@dataclass(frozen=True)
class ReferenceSet:
    key: str
    label: str
    values: dict[str, float] = field(default_factory=dict)


@table
class ObservableTable:
    """Optional: one table per measured quantity besides the rate, in the joint likelihood with its own GP
    surrogate fitted on the campaign's runs. NAME is an identifier other than `rate` and the parameter names.
    Observables are not part of the campaign's config hash."""

    value: Annotated[Number, Field(description="the measured value")]
    sigma: Annotated[Number, Field(gt=0, description="its standard uncertainty, in `unit`")]
    source: Annotated[Text, Field(description=(
        "how a stored run's value is read from its DEM summary: an extractor of "
        "`bayescal.experiment.observables` (e.g. `\"bulk_density\"`) or `\"summary:DOTTED.KEY\"`"))]
    unit: Annotated[Text | None, Field(description=(
        "must be the extractor's unit when it has one; unset: that unit"))] = None
    label: Annotated[Text, Field(description="axis label of the plots; unset: NAME")] = ""
    synthetic: Annotated[Flag, Field(description=(
        "true: the value is not a measurement (e.g. the model's own output at a chosen parameter set); "
        "then `note` must say where it comes from"))] = False
    note: Annotated[Text, Field(description="where the value comes from")] = ""


@dataclass(frozen=True, kw_only=True)
class ObservableSpec(ObservableTable):
    """A further measured quantity (besides the rate): its [observables.NAME] table, with `unit` resolved."""

    name: str

    @property
    def axis_label(self) -> str:
        lab = self.label or self.name
        return f"{lab} ({self.unit})" if self.unit else f"{lab} (-)"


@table
class ExperimentFile:
    """An experiment TOML: one section per table."""

    experiment: ExperimentTable = field(default_factory=ExperimentTable)
    dem: DemTable = field(default_factory=DemTable)
    simulator: SimulatorTable = field(default_factory=SimulatorTable)
    parameters: dict[Identifier, ParameterTable] = field(default_factory=dict)
    measurement: MeasurementTable = field(default_factory=MeasurementTable)
    correction: Correction = field(default_factory=Correction)
    discrepancy: Discrepancy | None = None
    design: DesignSpec = field(default_factory=DesignSpec)
    fit: FitSettings = field(default_factory=FitSettings)
    references: Annotated[dict[str, dict[str, Any]], Field(description=(
        "Parameter sets to mark on the plots and to rerun in `bayescal validate` (the paper's EDEM initial and "
        "modified sets): `label` (unset: NAME) and a value for any of the parameter NAMEs; a parameter a set "
        "does not give takes the DEM model's value."))] = field(default_factory=dict)
    observables: dict[Identifier, ObservableTable] = field(default_factory=dict)


@dataclass(frozen=True)
class Experiment:
    name: str
    parameters: tuple[ParameterSpec, ...]
    measurement: Measurement
    correction: Correction
    design: DesignSpec
    fit: FitSettings
    references: tuple[ReferenceSet, ...] = ()
    description: str = ""
    dem_model: dict | None = None  # merged DEM config dict (file + overrides); None: no DEM model
    dem_config: str | None = None  # the DEM config path as written (provenance only)
    source: str | None = None  # the experiment file it was loaded from, if any
    base_dir: str | None = None
    observables: tuple[ObservableSpec, ...] = ()  # [observables.NAME]: further terms of the likelihood
    discrepancy: Discrepancy = field(default_factory=Discrepancy)  # [discrepancy]: model discrepancy term
    simulator: SimulatorTable = field(default_factory=SimulatorTable)  # [simulator], base_dir resolved

    @property
    def uses_dem(self) -> bool:
        """Whether the file's simulator is the built-in DEM (which reads [dem] and dem_field)."""
        return self.simulator.name == BUILTIN_DEM

    @property
    def dem_scenario(self) -> str | None:
        """The built-in DEM's scenario of the DEM model: "heap" (a [heap] table: ``dem.heap``), else "silo";
        None without a DEM model. ``dem.config.config_from_dict`` dispatches on the same table."""
        if self.dem_model is None:
            return None
        return "heap" if "heap" in self.dem_model else "silo"

    # ---- parameter space -------------------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        return [p.name for p in self.parameters]

    @property
    def ndim(self) -> int:
        return len(self.parameters)

    @property
    def lows(self) -> np.ndarray:
        return np.array([p.low for p in self.parameters])

    @property
    def highs(self) -> np.ndarray:
        return np.array([p.high for p in self.parameters])

    @property
    def exact_powers(self) -> dict[str, float]:
        """{name: a} of the parameters the rate follows exactly as x^a (`exact_exponent`)."""
        return {p.name: float(p.exact_exponent) for p in self.parameters if p.exact_exponent is not None}

    def design_unit_points(self, free_unit: np.ndarray) -> np.ndarray:
        """Full unit-box design points from a design over the parameters without an exact power (columns in
        their order): the exact ones are held at their `held_value`."""
        free_unit = np.atleast_2d(np.asarray(free_unit, dtype=float))
        out = np.empty((free_unit.shape[0], self.ndim))
        out[:, self.design_dims] = free_unit
        for i, p in enumerate(self.parameters):
            if p.exact_exponent is not None:
                out[:, i] = (p.held_value - p.low) / (p.high - p.low)
        return out

    @property
    def design_dims(self) -> list[int]:
        """Indices of the parameters the design spreads its points over (those without an exact power)."""
        return [i for i, p in enumerate(self.parameters) if p.exact_exponent is None]

    def to_physical(self, unit: np.ndarray) -> np.ndarray:
        unit = np.asarray(unit, dtype=float)
        return self.lows + unit * (self.highs - self.lows)

    def to_unit(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return (x - self.lows) / (self.highs - self.lows)

    def log_prior(self, theta: np.ndarray) -> np.ndarray:
        """Joint log prior of rows of ``theta`` (n, d); -inf outside the box."""
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        lp = np.zeros(theta.shape[0])
        for j, p in enumerate(self.parameters):
            lp = lp + p.log_prior(theta[:, j])
        return lp

    def sample_prior(self, n: int, seed: int | np.random.Generator = 0) -> np.ndarray:
        rng = np.random.default_rng(seed)
        return np.column_stack([p.sample_prior(n, rng) for p in self.parameters])

    # ---- DEM mapping -----------------------------------------------------------------------------
    def dem_overrides(self, params: dict[str, float]) -> dict[str, float]:
        """Dotted DEM overrides for one parameter set (tied / fixed wall values included)."""
        out: dict[str, float] = {}
        for p in self.parameters:
            v = float(params[p.name])
            out[p.dem_field] = v
            if p.wall_field is not None:
                if p.tie_wall:
                    out[p.wall_field] = v
                elif p.wall_value is not None:
                    out[p.wall_field] = float(p.wall_value)
        return out

    # ---- identity --------------------------------------------------------------------------------
    def run_identity(self) -> dict:
        """What determines the runs of a campaign (and nothing else): DEM model, parameter mapping and
        box, design seed. Priors, the measurement, n and replicates can change without a new campaign."""
        return {
            "dem_model": self.dem_model,
            "dem_config": None if self.dem_model is not None else self.dem_config,
            "parameters": [
                {"name": p.name, "dem_field": p.dem_field, "low": p.low, "high": p.high, "tie_wall": p.tie_wall,
                 "wall_field": p.wall_field, "wall_value": p.wall_value,
                 # an exact parameter changes where the design puts its runs; absent keys keep older hashes
                 **({"exact_exponent": p.exact_exponent, "held_value": p.held_value}
                    if p.exact_exponent is not None else {})}
                for p in self.parameters
            ],
            "design_seed": self.design.seed,
            # what each run records as its value (the store's rate columns); absent for the rate, keeping older hashes
            **({} if self.measurement.is_rate else {"quantity": self.measurement.quantity}),
            # another simulator's name and options decide its runs; absent for the DEM, keeping older hashes
            **({} if self.uses_dem else {"simulator": {"name": self.simulator.name,
                                                       "options": self.simulator.options}}),
        }

    def config_hash(self) -> str:
        blob = json.dumps(self.run_identity(), sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def to_dict(self) -> dict:
        """A resolved, JSON-able experiment document (the DEM model inlined) that :func:`experiment_from_dict`
        reads back into an equal experiment; this is what a campaign store keeps."""
        d: dict[str, Any] = {"experiment": {"name": self.name, "description": self.description}}
        if self.dem_model is not None:
            d["dem"] = {"overrides": copy.deepcopy(self.dem_model)}
        if not self.uses_dem:
            d["simulator"] = {"name": self.simulator.name, "options": copy.deepcopy(self.simulator.options)}
            for key in ("timeout_s", "base_dir"):
                if getattr(self.simulator, key) is not None:
                    d["simulator"][key] = getattr(self.simulator, key)
        d["parameters"] = {}
        for p in self.parameters:
            dem = p.dem_field is not None  # dem_field and tie_wall are the built-in DEM's; another simulator refuses them
            t: dict[str, Any] = {**({"dem_field": p.dem_field} if dem else {}), "low": p.low, "high": p.high,
                                 "prior": p.prior, **({"tie_wall": p.tie_wall} if dem else {}), "label": p.label,
                                 "unit": p.unit}
            if p.prior == "normal":
                t["mean"], t["sd"] = p.mean, p.sd
            if p.wall_field is not None:
                t["wall_field"] = p.wall_field
            if p.wall_value is not None:
                t["wall_value"] = p.wall_value
            for key in ("exact_exponent", "design_value"):
                if getattr(p, key) is not None:
                    t[key] = getattr(p, key)
            d["parameters"][p.name] = t
        m = self.measurement
        if m.is_rate:
            d["measurement"] = {"rate_kg_s": m.rate_kg_s, "sigma_kg_s": m.sigma_kg_s, "repeats": m.repeats,
                                "sigma_is": m.sigma_is}
        else:
            d["measurement"] = {"quantity": m.quantity, "value": m.rate_kg_s, "sigma": m.sigma_kg_s, "unit": m.unit,
                                "repeats": m.repeats, "sigma_is": m.sigma_is}
        if m.synthetic or m.note:
            d["measurement"].update(synthetic=m.synthetic, note=m.note)
        pairs = getattr(self.correction, "paired", None)
        if pairs is None:
            d["correction"] = {"factor": self.correction.factor, "sigma": self.correction.sigma}
        else:  # the rows themselves, so that a campaign store reads them back without the file
            d["correction"] = {"factor": self.correction.factor, "sigma": self.correction.sigma,
                               "pairs": pairs.columns(self.names)}
            if self.correction.over is not None:
                d["correction"]["over"] = list(self.correction.over)
            if pairs.file is not None:
                d["correction"].update(pairs_file=pairs.file, pairs_sha256=pairs.sha256)
        ds = self.design
        d["design"] = {"n": ds.n, "replicates": ds.replicates, "seed": ds.seed}
        if ds.replicated_points is not None:
            d["design"]["replicated_points"] = ds.replicated_points
        f = self.fit
        d["fit"] = {"walkers": f.walkers, "block_steps": f.block_steps, "max_steps": f.max_steps,
                    "autocorr_multiple": f.autocorr_multiple, "seed": f.seed, "gp_restarts": f.gp_restarts,
                    "prior_draws": f.prior_draws, "ensembles": f.ensembles}
        d["references"] = {r.key: {"label": r.label, **r.values} for r in self.references}
        dc = self.discrepancy
        if dc.active or dc.note:
            d["discrepancy"] = ({"prior": "half_normal", "scale": dc.scale} if dc.prior == "half_normal" else
                                {"prior": "fixed", "relative_sigma": dc.relative_sigma})
            if dc.note:
                d["discrepancy"]["note"] = dc.note
        if self.observables:
            d["observables"] = {o.name: {"value": o.value, "sigma": o.sigma, "source": o.source, "unit": o.unit,
                                         "label": o.label, "synthetic": o.synthetic, "note": o.note}
                                for o in self.observables}
        return d

    def store_path(self) -> Path | None:
        """The default campaign store of this experiment (``[design] store``), if it has a file."""
        if self.design.store is None or self.base_dir is None:
            return None
        return Path(self.base_dir) / self.design.store


# ---- parsing -------------------------------------------------------------------------------------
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
    correction = _correction(f.correction, params, base)
    discrepancy = Discrepancy() if f.discrepancy is None else _discrepancy(f.discrepancy, doc["discrepancy"])
    design = f.design
    if base is not None and design.store is None:
        design = replace(design, store=f"{name}_campaign.sqlite")
    fit = f.fit if "walkers" in doc.get("fit", {}) else replace(f.fit, walkers=max(32, 4 * len(params)))
    _check_fit(fit, len(params))
    # NAME_model becomes a posterior variable beside the parameters and rate_model
    reserved = {*names, "rate"} | {n[: -len("_model")] for n in names if n.endswith("_model")}
    exp = Experiment(name=name, description=f.experiment.description, parameters=tuple(params),
                     measurement=measurement, correction=correction, design=design, fit=fit,
                     references=tuple(_references(f.references, names)), dem_model=dem_model,
                     dem_config=f.dem.config, source=source, base_dir=str(base) if base is not None else None,
                     observables=tuple(_observable(n, t, reserved) for n, t in f.observables.items()),
                     discrepancy=discrepancy, simulator=simulator)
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
    for key in ("config", "overrides"):
        if getattr(dem, key) is not None:
            raise ExperimentConfigError(schema.not_allowed(
                f"dem.{key}", getattr(dem, key), f"with simulator.name = {schema.fmt(t.name)} (only the built-in "
                                                 f'DEM, name = "{BUILTIN_DEM}", reads [dem])'))
    if t.base_dir is not None and not Path(t.base_dir).is_absolute():
        if base is None:
            raise _err("simulator.base_dir", f"relative path {t.base_dir!r} but no base directory to resolve it")
        return replace(t, base_dir=str((base / t.base_dir).resolve()))
    return t if t.base_dir is not None or base is None else replace(t, base_dir=str(base))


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


def _correction(t: Correction, params: list[ParameterSpec], base: Path | None) -> Correction:
    """`t` itself for a constant factor; with paired runs (a file or inline), a :class:`CorrectionSpec` with
    the pairs read and checked against the parameters."""
    if t.paired_runs is None and t.pairs is None:
        for key in ("over", "pairs_file", "pairs_sha256"):
            if getattr(t, key) is not None:
                raise ExperimentConfigError(schema.not_allowed(
                    f"correction.{key}", getattr(t, key),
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
    return CorrectionSpec(factor=t.factor, sigma=t.sigma, over=None if t.over is None else list(t.over),
                          paired=pairs)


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


def _check_fit(fit: FitSettings, ndim: int) -> None:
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


def load_experiment(path: str | Path, resolve_dem: bool = True) -> Experiment:
    """Read and validate an experiment TOML; relative paths in it are relative to its folder."""
    path = Path(path)
    if not path.is_file():
        raise ExperimentConfigError(f"{path}: " + ("a folder, not an experiment config (.toml) file" if path.is_dir()
                                                   else "experiment config not found"))
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise ExperimentConfigError(f"{path}: not valid TOML: {e}") from None
    except OSError as e:
        raise ExperimentConfigError(f"{path}: cannot read: {e.strerror}") from None
    try:
        return experiment_from_dict(doc, base_dir=path.resolve().parent, source=str(path), resolve_dem=resolve_dem)
    except ExperimentConfigError as e:
        raise ExperimentConfigError(f"{path}: {e}") from None
