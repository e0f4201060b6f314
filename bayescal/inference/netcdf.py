"""The posterior file: an ArviZ InferenceData written to netCDF (h5netcdf) with the fit's provenance in its
attributes (:func:`to_inference_data`, :func:`write_idata`), and read back with the surrogate written beside it
(:func:`read_idata`, :func:`load_posterior`)."""

from __future__ import annotations

import json
import platform
import socket
import warnings
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

from bayescal import __version__
from bayescal.campaign.store import utc_now
from bayescal.experiment.config import Experiment
from bayescal.experiment.observables import quantity_label
from bayescal.inference.likelihood import PosteriorModel
from bayescal.inference.sampling import PosteriorResult


def _import_arviz():
    from bayescal.inference.convergence import _az

    return _az()


def measured_units(measurement: Any) -> str:
    """The netCDF (UDUNITS) spelling of the measured quantity's unit: "kg s-1" for the rate, "degree" for an
    angle in deg, the unit as written otherwise ("1" when it has none)."""
    return {"kg/s": "kg s-1", "deg": "degree"}.get(measurement.unit, measurement.unit or "1")


def surrogate_maps(model: PosteriorModel, fixed: np.ndarray, n_grid: int = 41):
    """Corrected surrogate mean rate (and total model sd) over each parameter pair on an n_grid^2 grid of the
    box, the other parameters at ``fixed``. Returned as an xarray Dataset (dims pair, u, v)."""
    import xarray as xr

    exp = model.experiment
    pairs = list(combinations(range(exp.ndim), 2))
    u = np.linspace(0.0, 1.0, n_grid)
    mean = np.empty((len(pairs), n_grid, n_grid))
    sd = np.empty_like(mean)
    for k, (i, j) in enumerate(pairs):
        U, V = np.meshgrid(u, u, indexing="ij")
        theta = np.tile(np.asarray(fixed, dtype=float), (U.size, 1))
        theta[:, i] = exp.lows[i] + U.ravel() * (exp.highs[i] - exp.lows[i])
        theta[:, j] = exp.lows[j] + V.ravel() * (exp.highs[j] - exp.lows[j])
        m, s = model.rate(theta)
        mean[k] = m.reshape(U.shape)
        sd[k] = s.reshape(U.shape)
    return xr.Dataset(
        {"rate_mean": (("pair", "u", "v"), mean, {"units": "kg s-1", "long_name": "corrected surrogate mean rate"}),
         "rate_sd": (("pair", "u", "v"), sd, {"units": "kg s-1", "long_name": "surrogate and correction sd"}),
         "pair_x": ("pair", np.array([exp.names[i] for i, _ in pairs])),
         "pair_y": ("pair", np.array([exp.names[j] for _, j in pairs])),
         "fixed": ("parameter", np.asarray(fixed, dtype=float))},
        coords={"u": u, "v": u, "parameter": exp.names},
        attrs={"note": "u (pair_x) and v (pair_y) run over the unit box [low, high] of each parameter; the other "
                       "parameters are held at `fixed` (the posterior median)"})


def to_inference_data(result: PosteriorResult, model: PosteriorModel, *, surrogate: Any = None, cv: Any = None,
                      design: dict | None = None, provenance: dict | None = None, prior_draws: int = 4000,
                      seed: int = 0, observables: dict[str, dict] | None = None):
    """ArviZ InferenceData: posterior (+ rate_model), prior (+ rate_model), posterior_predictive (rate),
    observed_data, sample_stats (lp, acceptance_fraction, tau), constant_data (design runs, LOO), and the
    non-standard group ``surrogate_maps`` (for the solution-band plots).

    With further observables (``model.observables``) each NAME adds ``NAME_model`` (its surrogate mean) to
    posterior and prior, ``NAME`` to posterior_predictive and observed_data, the list to the posterior's
    ``observables`` attribute, and, per NAME in ``observables`` (``{"data": ObservableData, "cv": CVReport,
    "surrogate": RateSurrogate}``, any of them optional), ``design_NAME`` (NaN for runs without it) and its
    leave-one-out check to constant_data and the surrogate's description to the attributes."""
    az = _import_arviz()
    import xarray as xr

    exp = model.experiment
    names = exp.names
    rng = np.random.default_rng([seed, 7])
    from bayescal.inference.convergence import add_to_inference_data, combine_ensembles

    if not hasattr(result, "diagnostics"):  # one PosteriorResult: an EnsembleResult of one (same draws)
        result = combine_ensembles([result])
    S = result.samples  # (chain = ensemble, draw = kept step x walkers + walker, d): convergence.CHAIN_LAYOUT
    nc, nd, d = S.shape
    flat = S.reshape(-1, d)
    model_rate, model_sd = model.rate(flat)
    sig_m = model.measurement.sigma_eff_kg_s
    y_rep = model.replicate_rate(model_rate, model_sd, rng)  # total_variance: GP, correction, meas., discrepancy
    posterior = {n: S[:, :, j] for j, n in enumerate(names)}
    posterior["rate_model"] = model_rate.reshape(nc, nd)
    P = exp.sample_prior(prior_draws, rng)
    prior = {n: P[None, :, j] for j, n in enumerate(names)}
    prior_rate, _ = model.rate(P)
    prior["rate_model"] = prior_rate[None, :]
    predictive = {"rate": y_rep.reshape(nc, nd)}
    observed = {"rate": np.array([model.measurement.rate_kg_s])}
    for spec in model.observables:  # drawn after the prior, so the rate-only draws are as they were
        mu_k, sd_k = model.observable(spec.name, flat)
        posterior[f"{spec.name}_model"] = mu_k.reshape(nc, nd)
        prior[f"{spec.name}_model"] = model.observable(spec.name, P)[0][None, :]
        z_rep = mu_k + np.sqrt(spec.sigma ** 2 + sd_k ** 2) * rng.standard_normal(mu_k.size)
        predictive[spec.name] = z_rep.reshape(nc, nd)
        observed[spec.name] = np.array([spec.value])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        idata = az.from_dict(
            posterior=posterior,
            prior=prior,
            posterior_predictive=predictive,
            observed_data=observed,
            sample_stats={"lp": result.lp_samples},
        )
    ss = idata.sample_stats
    ss["acceptance_fraction"] = xr.DataArray(result.acceptance_fraction.reshape(nc, -1), dims=["chain", "walker"],
                                             coords={"chain": ss.coords["chain"]})
    ss["tau"] = xr.DataArray(result.tau, dims=["parameter"], coords={"parameter": names},
                             attrs={"long_name": "integrated autocorrelation time (steps)"})
    ss.attrs.update({"converged": int(result.converged), "n_steps": result.n_steps, "burn": result.burn,
                     "thin": result.thin, "walkers": result.walkers, "sampler_seed": result.seed,
                     "autocorr_multiple": result.autocorr_multiple, "sampling_wall_s": result.wall_s,
                     "moves": "emcee DEMove 0.8 + DESnookerMove 0.2",
                     "tau_history": json.dumps(result.history)})
    add_to_inference_data(idata, result)  # per-ensemble diagnostics, cross-ensemble R-hat / ESS, the verdict
    # units / labels; "rate" is the measured quantity's variable whatever it is (a heap angle: its unit, deg)
    meas_q = model.measurement.quantity
    meas_name = quantity_label(meas_q)
    for grp in (idata.posterior, idata.prior):
        for p in exp.parameters:
            # netCDF attributes cannot be None: a parameter of another simulator than the DEM has no dem_field
            grp[p.name].attrs.update({"units": p.unit or "1", "label": p.label or p.name,
                                      **({"dem_field": p.dem_field} if p.dem_field else {})})
        grp["rate_model"].attrs.update({"units": measured_units(model.measurement), "quantity": meas_q,
                                        "long_name": f"corrected model {meas_name} f * mu_GP"})
    idata.posterior_predictive["rate"].attrs.update({"units": measured_units(model.measurement), "quantity": meas_q,
                                                     "long_name": f"replicated measured mean {meas_name}"})
    idata.observed_data["rate"].attrs.update({"units": measured_units(model.measurement), "quantity": meas_q,
                                              "sigma_kg_s": sig_m, "repeats": model.measurement.repeats})
    for spec in model.observables:
        units = spec.unit or "1"
        for grp in (idata.posterior, idata.prior):
            grp[f"{spec.name}_model"].attrs.update({"units": units, "long_name": f"surrogate mean of {spec.name}"})
        idata.posterior_predictive[spec.name].attrs.update({"units": units,
                                                            "long_name": f"replicated {spec.name}"})
        idata.observed_data[spec.name].attrs.update({"units": units, "sigma": spec.sigma, "source": spec.source,
                                                     "label": spec.label or spec.name,
                                                     "synthetic": int(spec.synthetic), "note": spec.note})
    groups: dict[str, Any] = {}
    if design is not None:
        cd = xr.Dataset(
            {"design_theta": (("run", "parameter"), np.asarray(design["X"], dtype=float)),
             "design_rate": ("run", np.asarray(design["y"], dtype=float), {"units": "kg s-1"}),
             "design_point": ("run", np.asarray(design.get("point", np.arange(len(design["y"]))), dtype=int))},
            coords={"run": np.asarray(design.get("run_id", np.arange(len(design["y"]))), dtype=int), "parameter": names})
        if cv is not None:
            cd["loo_mean"] = ("run", cv.mean, {"units": "kg s-1"})
            cd["loo_lo95"] = ("run", cv.lo95, {"units": "kg s-1"})
            cd["loo_hi95"] = ("run", cv.hi95, {"units": "kg s-1"})
            cd["loo_z"] = ("run", cv.std_residuals)
            cd.attrs["cv"] = json.dumps(cv.as_dict())
        run_index = {int(r): i for i, r in enumerate(cd.coords["run"].values)}
        for spec in model.observables:
            extra = (observables or {}).get(spec.name, {})
            od = extra.get("data")
            if od is None:
                continue
            col = np.full(cd.sizes["run"], np.nan)
            for rid, v in zip(od.run_ids, od.y):
                if int(rid) in run_index:
                    col[run_index[int(rid)]] = v
            cd[f"design_{spec.name}"] = ("run", col, {"units": spec.unit or "1", "source": spec.source})
            if extra.get("cv") is not None:
                cd.attrs[f"cv_{spec.name}"] = json.dumps(extra["cv"].as_dict())
        groups["constant_data"] = cd
    med = np.median(flat, axis=0)
    groups["surrogate_maps"] = surrogate_maps(model, med)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        idata.add_groups(groups)
    attrs = {
        "created_at": utc_now(), "bayescal_version": __version__, "host": socket.gethostname(),
        "python": platform.python_version(), "experiment": json.dumps(exp.to_dict()),
        "parameter_names": json.dumps(names), "bounds_low": json.dumps(exp.lows.tolist()),
        "bounds_high": json.dumps(exp.highs.tolist()),
        "labels": json.dumps([p.axis_label for p in exp.parameters]),
        "references": json.dumps([{"key": r.key, "label": r.label, "values": r.values} for r in exp.references]),
        "measurement_rate_kg_s": model.measurement.rate_kg_s, "measurement_sigma_kg_s": sig_m,
        # what measurement_rate_kg_s / _sigma_kg_s and the "rate" variables hold, in which unit
        "measurement_quantity": model.measurement.quantity, "measurement_unit": model.measurement.unit,
        **correction_attrs(model.correction),
        "converged": int(result.converged),
        "likelihood": model.likelihood_text(),
    }
    try:
        import emcee
        import sklearn

        attrs.update({"emcee_version": emcee.__version__, "sklearn_version": sklearn.__version__,
                      "arviz_version": az.__version__})
    except Exception:  # pragma: no cover
        pass
    if surrogate is not None:
        # the report shows this line: it names the measured quantity as the fit's log does (a heap angle, deg)
        attrs.update({"surrogate": surrogate.describe(quantity=meas_name, unit=f" {model.measurement.unit}"),
                      "surrogate_training_hash": surrogate.training_hash_})
    if model.observables:
        attrs["observables"] = json.dumps([{"name": o.name, "value": o.value, "sigma": o.sigma, "unit": o.unit,
                                            "source": o.source, "label": o.label, "synthetic": o.synthetic,
                                            "note": o.note} for o in model.observables])
        attrs["likelihood"] += " + sum over observables k of N(z_k | mu_k, sigma_k^2 + sigma_GP,k^2)"
        for spec in model.observables:
            sur_k = (observables or {}).get(spec.name, {}).get("surrogate")
            if sur_k is not None:
                attrs[f"surrogate_{spec.name}"] = describe_observable_surrogate(sur_k, spec)
                attrs[f"surrogate_{spec.name}_training_hash"] = sur_k.training_hash_
    if provenance:
        attrs.update({k: v if isinstance(v, (int, float, str)) else json.dumps(v, default=str)
                      for k, v in provenance.items()})
    idata.posterior.attrs.update(attrs)
    return idata


def correction_attrs(correction: Any) -> dict[str, Any]:
    """The posterior attributes that say which correction the likelihood used: ``correction_factor`` and
    ``correction_sigma`` for the constant one (as always), ``correction`` (its
    :func:`bayescal.emulator.correction.correction_record`, JSON) for a ratio model."""
    from bayescal.emulator.correction import correction_record

    rec = correction_record(correction)
    if rec.get("kind") != "ratio":
        return {"correction_factor": correction.factor, "correction_sigma": correction.sigma}
    return {"correction": json.dumps(rec)}


def summary_table(idata: Any, names: list[str]) -> Any:
    """arviz.summary of the parameters and rate_model; with ensembles recorded, its r_hat, ess_bulk,
    ess_tail and mcse_mean are the cross-ensemble ones (bayescal.inference.convergence; arviz's r_hat on the file
    is already that R-hat, its ESS of the walker-interleaved draws is not that ESS), and mcse_sd (arviz's, from
    that ESS) is dropped."""
    from bayescal.inference.convergence import summary_diagnostics

    az = _import_arviz()
    var_names = list(names) + ["rate_model"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        table = az.summary(idata, var_names=var_names, hdi_prob=0.94)
    across = summary_diagnostics(idata, var_names)
    if across:
        table = table.drop(columns=["mcse_sd"], errors="ignore")
        for v, cols in across.items():
            for col, value in cols.items():
                if col in table.columns and v in table.index:
                    table.loc[v, col] = round(value, 4 if col == "r_hat" else 0 if col.startswith("ess") else 6)
    return table


def idata_bytes(idata: Any) -> bytes:
    """The netCDF file ArviZ's ``InferenceData.to_netcdf`` writes (h5netcdf, each group zlib-compressed, the
    top-level attributes in the root group), made in memory: HDF5 never writes to the disk, so a full disk
    fails in :mod:`dem.atomic` (one line, nothing left) and not inside libhdf5 (a traceback, a half-closed file
    that crashed the interpreter on its second close)."""
    import io

    import xarray as xr

    buf = io.BytesIO()
    mode = "w"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if idata.attrs:
            xr.Dataset(attrs=idata.attrs).to_netcdf(buf, mode=mode, engine="h5netcdf", group="/")
            mode = "a"
        for group in idata.groups():
            data = getattr(idata, group)
            encoding = {name: {"zlib": True} for name, v in data.variables.items()
                        if v.dtype.kind in "biufcS"}  # ArviZ's compressible dtypes
            data.to_netcdf(buf, mode=mode, engine="h5netcdf", group=f"//{group}", encoding=encoding)
            mode = "a"
    return buf.getvalue()


def write_idata(idata: Any, path: str | Path) -> None:
    """Write ``idata`` to ``path`` whole or not at all (:mod:`dem.atomic`; a failure is a one-line
    :class:`dem.atomic.WriteError`)."""
    from dem import atomic

    atomic.write_bytes(path, idata_bytes(idata))


def read_idata(path: str | Path):
    from bayescal.errors import BayescalError

    az = _import_arviz()
    path = Path(path)
    if path.is_dir():
        raise BayescalError(f"{path} is a folder, not a posterior file (the posterior.nc `bayescal fit` writes)")
    if not path.is_file():
        raise BayescalError(f"posterior file not found: {path}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            idata = az.from_netcdf(str(path), engine="h5netcdf")
    except Exception as e:
        raise BayescalError(f"{path}: not a readable posterior netCDF ({type(e).__name__}: {e})") from None
    if "posterior" not in idata.groups() or "parameter_names" not in idata.posterior.attrs:
        raise BayescalError(f"{path}: not a bayescal posterior (no posterior group with bayescal attributes)")
    return idata


def describe_observable_surrogate(sur: Any, spec: Any) -> str:
    """One line on an observable's GP, in the observable's name and unit."""
    return f"{spec.name}: " + sur.describe(quantity=f"{spec.name} values", unit=f" {spec.unit or '(-)'}")


@dataclass
class PosteriorBundle:
    """A posterior file with what its analyses need: the experiment it was fitted for, its rate surrogate,
    the flat draws (n, d) and their log posterior (n,)."""

    path: Path
    idata: Any
    experiment: Experiment
    surrogate: Any
    draws: np.ndarray
    lp: np.ndarray
    simulator: str
    training_hash: str | None


def load_posterior(path: str | Path) -> PosteriorBundle:
    """Read a `bayescal fit` output and its surrogate (``<stem>.surrogate.json``), checked against each
    other; a one-line BayescalError otherwise."""
    from bayescal.errors import BayescalError
    from bayescal.experiment.config import experiment_from_dict
    from bayescal.emulator.surrogate import RateSurrogate, SurrogateError

    path = Path(path)
    idata = read_idata(path)
    a = idata.posterior.attrs
    try:
        exp = experiment_from_dict(json.loads(a["experiment"]), base_dir=None, source=f"{path} (stored experiment)")
    except KeyError:
        raise BayescalError(f"{path}: no stored experiment in the posterior attributes") from None
    sur_path = path.with_suffix(".surrogate.json")
    try:
        sur = RateSurrogate.load(sur_path, expected_hash=a.get("surrogate_training_hash"))
    except SurrogateError as e:
        raise BayescalError(f"{e} (written beside the posterior by `bayescal fit`)") from None
    names = exp.names
    if json.loads(a.get("parameter_names", "null")) != names:
        raise BayescalError(f"{path}: parameter_names do not match the stored experiment")
    if list(sur.names) != names:
        raise BayescalError(f"{sur_path}: surrogate parameters {sur.names} are not the posterior's {names}")
    draws = np.column_stack([np.asarray(idata.posterior[n].values, dtype=float).ravel() for n in names])
    lp = np.asarray(idata.sample_stats["lp"].values, dtype=float).ravel()
    return PosteriorBundle(path=path, idata=idata, experiment=exp, surrogate=sur, draws=draws, lp=lp,
                           simulator=str(a.get("campaign_simulator", "dem")),
                           training_hash=a.get("surrogate_training_hash"))
