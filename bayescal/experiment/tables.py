"""The experiment TOML's tables: the schema every experiment file is validated against (`dem.schema`), each
field's type, range, default and meaning. docs/experiment-config.md's reference tables are generated from it
(``python -m bayescal.experiment.reference``). The rules that tie fields together and the loading are in
`bayescal.experiment.config`; what a loaded file becomes is in `bayescal.experiment.spec`."""

from __future__ import annotations

import re
from dataclasses import field
from typing import Annotated, Any, Literal

from bayescal.experiment.measurement_files import MASS_UNITS, TIME_UNITS
from dem import schema
from dem.schema import Field, Flag, FractionWindow, Identifier, Integer, Number, Text, TimeWindow, table


DemField = Annotated[Text, schema.rule(re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)+").fullmatch,
                                       "a dotted DEM field such as particle_particle.static_friction",
                                       "is not a DEM field")]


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
    checkpoint_every_s: Annotated[Number | None, Field(gt=0, description=(
        "simulated seconds between the checkpoints of each DEM run, which a rerun of the same command resumes "
        "bit for bit after a crash (`dem.checkpoint`); for runs of hours. Not part of the campaign's identity; "
        "unset: no checkpoints"))] = None
    checkpoint_dir: Annotated[Text | None, Field(description=(
        "folder of those checkpoints, relative to the experiment file (every worker must reach it: on a "
        "cluster a shared file system); unset: beside the store `design` writes (its --out, else [design] "
        "store), STORE.checkpoints"))] = None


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


@table
class FactorCurve:
    """With paired runs, the constant factor as a function of one parameter, in place of `factor` ± `sigma`:
    the factor and its relative sd measured at a few values of the parameter (a grain-size factor at several
    friction sets), linear between them and the end values beyond them."""

    parameter: Annotated[Identifier, Field(description="the parameter NAME the factor depends on")]
    at: Annotated[list[Number], Field(description="the values of it the factor was measured at: 2 or more, increasing")]
    factor: Annotated[list[Number], Field(description="the factor at each of them (> 0)")]
    sigma: Annotated[list[Number], Field(description="its relative standard uncertainty at each (>= 0)")]
    note: Annotated[Text, Field(description="where the values come from")] = ""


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
    ratio_length_scale_min: Annotated[Number | None, Field(gt=0, lt=2, description=(
        "with paired runs: the shortest length scale the ratio model may take, in the unit box of its parameters "
        "(a floor under the marginal likelihood's choice: with a handful of pairs it can put a length scale at a few "
        "% of the box to fit one pair, which then says nothing about the next); unset: the optimiser's 0.02"))] = None
    factor_by: Annotated[FactorCurve | None, Field(description=(
        "with paired runs: the constant factor as a function of one parameter instead of `factor` and `sigma` "
        "(which are then not given); `[correction.factor_by]` below"))] = None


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
