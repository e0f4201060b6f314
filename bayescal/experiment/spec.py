"""An experiment as the pipeline uses it, once its file is read and checked (`bayescal.experiment.config`): its
parameters with their priors and design box, the measurement, the correction, the reference sets, further
observables; the mapping to DEM overrides, the campaign's identity (config hash) and the resolved document a
campaign store keeps."""

from __future__ import annotations

import copy
import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from bayescal.experiment.observables import QuantityWords, quantity_words
from bayescal.experiment.paired_runs import PairedRuns
from bayescal.experiment.tables import (BUILTIN_DEM, Correction, DesignSpec, Discrepancy, FitSettings, ObservableTable,
                                        ParameterTable, SimulatorTable)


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
    def words(self) -> QuantityWords:
        """How texts and figures name what was measured, in its unit
        (:func:`bayescal.experiment.observables.quantity_words`)."""
        return quantity_words(self.quantity, self.unit)

    @property
    def sigma_eff_kg_s(self) -> float:
        """Standard uncertainty of the measured mean rate, as used in the likelihood."""
        if self.sigma_is == "repeat":
            return self.sigma_kg_s / math.sqrt(self.repeats)
        return self.sigma_kg_s


@dataclass(frozen=True, kw_only=True)
class CorrectionSpec(Correction):
    """[correction] with paired runs, read and checked: the constant factor and sigma that multiply the ratio
    model, `over` as given and the pairs (from `paired_runs` or `pairs`, the file's name and hash with them).
    The ratio model is fitted from them in the emulator layer (:func:`bayescal.emulator.correction.correction_for`);
    a consumer that read `factor` alone from a spec would miss the ratio, so
    :func:`bayescal.inference.likelihood.correction_at` refuses one."""

    paired: PairedRuns


@dataclass(frozen=True)
class ReferenceSet:
    key: str
    label: str
    values: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class ObservableSpec(ObservableTable):
    """A further measured quantity (besides the rate): its [observables.NAME] table, with `unit` resolved."""

    name: str

    @property
    def axis_label(self) -> str:
        lab = self.label or self.name
        return f"{lab} ({self.unit})" if self.unit else f"{lab} (-)"


def checkpoints_beside(store: Path) -> Path:
    """The checkpoint folder of a campaign store without ``[dem] checkpoint_dir``: STORE.checkpoints."""
    return store.with_name(store.name + ".checkpoints")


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
    # [dem] checkpoint_every_s / checkpoint_dir (resolved): how the built-in DEM's runs are checkpointed, an
    # execution setting like the worker count: not in the identity, not in to_dict (a stored experiment, e.g. a
    # posterior's record, never says where this machine writes), not compared
    dem_checkpoint_every_s: float | None = field(default=None, compare=False)
    dem_checkpoint_dir: str | None = field(default=None, compare=False)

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
            by = self.correction.factor_by
            d["correction"] = ({"factor": self.correction.factor, "sigma": self.correction.sigma} if by is None else
                               {"factor_by": asdict(by)})
            d["correction"]["pairs"] = pairs.columns(self.names)
            if self.correction.ratio_length_scale_min is not None:
                d["correction"]["ratio_length_scale_min"] = self.correction.ratio_length_scale_min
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

    def checkpoint_dir(self) -> Path | None:
        """Where the built-in DEM's runs keep their checkpoints (``[dem] checkpoint_dir``, else beside the design
        store, STORE.checkpoints); None without ``[dem] checkpoint_every_s`` or a place to put them."""
        if self.dem_checkpoint_every_s is None:
            return None
        if self.dem_checkpoint_dir is not None:
            return Path(self.dem_checkpoint_dir)
        store = self.store_path()
        return None if store is None else checkpoints_beside(store)

    def storing_in(self, store: Path) -> "Experiment":
        """This experiment with its campaign stored at ``store`` (``bayescal design --out``): checkpoints not
        given a folder of their own go beside that store, not beside ``[design] store``'s."""
        if self.dem_checkpoint_every_s is None or self.dem_checkpoint_dir is not None:
            return self
        return replace(self, dem_checkpoint_dir=str(checkpoints_beside(Path(store))))

    def store_path(self) -> Path | None:
        """The default campaign store of this experiment (``[design] store``), if it has a file."""
        if self.design.store is None or self.base_dir is None:
            return None
        return Path(self.base_dir) / self.design.store
