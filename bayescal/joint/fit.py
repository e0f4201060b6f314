"""A joint calibration's fit: each experiment's surrogate from its own campaign, the joint posterior by the
same emcee ensembles as a single fit, its checks, and the posterior file.

The file has the single fit's layout (:func:`bayescal.inference.netcdf.to_inference_data`) for the primary
experiment (the joint file's first; its shared errors folded into its correction, which is its marginal), so
the commands that read a posterior read it; besides, for every experiment KEY: ``rate_model__KEY``
(posterior, its corrected prediction with the shared factors), ``rate__KEY`` (posterior_predictive, the
shared errors drawn once per draw for all experiments) and ``rate__KEY`` (observed_data, with its sigma), and
the attributes ``joint`` (the joint file resolved: every experiment's document, the shared errors),
``joint_checks`` (:mod:`bayescal.joint.checks`, JSON) and the joint ``likelihood``. Each experiment's
surrogate is saved as ``<stem>.joint.KEY.surrogate.json`` (the primary's also as ``<stem>.surrogate.json``).

Beside it, one posterior file per experiment, ``<stem>.joint.KEY.nc`` (:func:`member_path`): the joint draws in
that experiment's parameter order, in the single fit's layout for that experiment's marginal model
(:func:`bayescal.joint.model.member_experiment`: its own design model, campaign, surrogate and
correction with the shared errors folded in, over the joint box), with its own prior-data check and the
attributes ``joint_member`` (KEY) and ``joint_posterior`` (the joint file's name). Its surrogate is the
``<stem>.joint.KEY.surrogate.json`` above (the name ``load_posterior`` looks for beside it), so every command that
reads a single posterior reads it; the commands given the joint posterior run on each of these
(:mod:`bayescal.joint.posterior`).
"""

from __future__ import annotations

import json
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dem import atomic

from bayescal.errors import BayescalError
from bayescal.experiment.observables import quantity_label
from bayescal.joint.config import JointConfig
from bayescal.joint.model import JointModel, member_experiment


@dataclass
class MemberFit:
    """One experiment of a joint fit: its posterior model and what its surrogate was fitted on."""

    model: Any
    surrogate: Any
    cv: Any
    observables: dict
    design: dict
    provenance: dict


def joint_surrogate_path(out: str | Path, key: str) -> Path:
    return Path(out).with_suffix(f".joint.{key}.surrogate.json")


def member_path(out: str | Path, key: str) -> Path:
    """Experiment ``key``'s own posterior file of the joint posterior ``out`` (its surrogate beside it is
    :func:`joint_surrogate_path`: ``member_path(out, k).with_suffix(".surrogate.json")``)."""
    return Path(out).with_suffix(f".joint.{key}.nc")


def reorder_result(result: Any, cols: list[int]) -> Any:
    """An EnsembleResult with its parameters in the order ``cols`` (indices into its own): the draws, the
    autocorrelation times and the convergence numbers, permuted alike."""
    if cols == list(range(len(result.names))):
        return result
    from dataclasses import replace

    names = [result.names[j] for j in cols]
    dg = result.diagnostics
    dg = replace(dg, names=names, rhat=dg.rhat[cols], ess_bulk=dg.ess_bulk[cols], ess_tail=dg.ess_tail[cols],
                 ensemble_mean=dg.ensemble_mean[:, cols], ensemble_ess_bulk=dg.ensemble_ess_bulk[:, cols])
    ens = [replace(r, names=names, chain=r.chain[..., cols], tau=np.asarray(r.tau)[cols]) for r in result.ensembles]
    return replace(result, names=names, ensembles=ens, diagnostics=dg)


def campaign_path(experiment: Any) -> Path:
    """An experiment's campaign store ([design] store); a one-line error naming the command that makes it when
    it does not exist yet."""
    path = experiment.store_path()
    if path is None or not path.exists():
        raise BayescalError(f"experiment {experiment.name!r}: campaign store not found: {path}; run "
                            f"`bayescal design {experiment.source}` first")
    return path


def fit_member(experiment: Any, settings: Any, log: Callable[[str], None]) -> MemberFit:
    """The rate surrogate (and one per observable) of one experiment from its own campaign (its [design]
    store, opened read-only and checked against the experiment), and its PosteriorModel."""
    from bayescal.campaign.store import CampaignStore
    from bayescal.emulator.surrogate import RateSurrogate
    from bayescal.inference.likelihood import PosteriorModel
    from bayescal.inference.posterior import fit_observable_surrogates

    path = campaign_path(experiment)
    with CampaignStore.open(path, read_only=True) as store:
        store.check_experiment(experiment)
        X, y, run_ids = store.training_data(experiment.names)
        by_id = {r.run_id: r for r in store.runs("done")}
        points = np.array([by_id[i].point_index for i in run_ids], dtype=int)
        log(f"{experiment.name}: fitting on {y.size} done run(s) of {path}")
        sur = RateSurrogate(experiment.lows, experiment.highs, experiment.names,
                            n_restarts_optimizer=settings.gp_restarts, random_state=settings.seed,
                            exact_powers=experiment.exact_powers).fit(X, y, groups=points)
        m = experiment.measurement  # the rate, or e.g. the heap angle (deg)
        log(f"{experiment.name}: {sur.describe(quantity=quantity_label(m.quantity), unit=f' {m.unit}')}")
        cv = sur.cross_validate()
        log(f"{experiment.name}: {cv.text(unit=m.unit)}")
        extra = fit_observable_surrogates(store, experiment, settings, log)
        meta = store.meta()
        prov = {"campaign": str(path), "campaign_config_hash": meta["config_hash"],
                "campaign_simulator": meta.get("simulator", "dem"), "n_runs": int(y.size),
                "dem_versions": sorted({r.dem_version or "?" for r in by_id.values()})}
    model = PosteriorModel(experiment, sur, observable_models={k: v["surrogate"] for k, v in extra.items()})
    return MemberFit(model=model, surrogate=sur, cv=cv, observables=extra,
                     design={"X": X, "y": y, "point": points, "run_id": run_ids}, provenance=prov)


def sample(model: Any, settings: Any, log: Callable[[str], None] | None = None, progress: bool = False) -> Any:
    from bayescal.inference.sampling import sample_ensembles

    fs = settings
    return sample_ensembles(model, ensembles=fs.ensembles, walkers=fs.walkers, block_steps=fs.block_steps,
                            max_steps=fs.max_steps, autocorr_multiple=fs.autocorr_multiple, seed=fs.seed,
                            progress=progress, log=log)


def flat_draws(result: Any) -> np.ndarray:
    S = result.samples
    return S.reshape(-1, S.shape[-1])


def joint_inference_data(result: Any, model: JointModel, fits: dict[str, MemberFit], *, seed: int,
                         prior_draws: int, provenance: dict, checks: dict) -> Any:
    """The joint posterior as InferenceData (the layout of the module doc)."""
    from bayescal.inference.netcdf import measured_units, to_inference_data

    key0 = model.keys[0]
    view = model.single_view(key0, member_experiment(model.config, key0))
    f0 = fits[key0]
    idata = to_inference_data(result, view, surrogate=f0.surrogate, cv=f0.cv, design=f0.design,
                              provenance={**f0.provenance, **provenance}, prior_draws=prior_draws, seed=seed,
                              observables=f0.observables)
    S = result.samples
    nc, nd, _ = S.shape
    flat = S.reshape(-1, S.shape[-1])
    m, _ = model.predictions(flat)
    y_rep = model.replicate(flat, np.random.default_rng([seed, 17]))
    for i, k in enumerate(model.keys):
        mod = model.members[k]
        units = {"units": measured_units(mod.measurement), "quantity": mod.measurement.quantity}  # a heap: deg
        idata.posterior[f"rate_model__{k}"] = (("chain", "draw"), m[:, i].reshape(nc, nd),
                                               {**units, "experiment": k,
                                                "long_name": f"{k}: corrected model value with the shared factors"})
        idata.posterior_predictive[f"rate__{k}"] = (("chain", "draw"), y_rep[:, i].reshape(nc, nd),
                                                    {**units, "experiment": k,
                                                     "long_name": f"{k}: replicated measured value (shared errors "
                                                                  f"drawn once for all experiments)"})
        idata.observed_data[f"rate__{k}"] = (("rate__dim_0",), np.array([mod.measurement.rate_kg_s]),
                                             {**units, "experiment": k,
                                              "sigma_kg_s": mod.measurement.sigma_eff_kg_s,
                                              "source": str(mod.experiment.source)})
    idata.posterior.attrs.update({"joint": json.dumps(model.config.as_dict()), "joint_experiments": json.dumps(
        model.keys), "joint_checks": json.dumps(checks), "likelihood": model.likelihood_text()})
    return idata


def member_inference_data(result: Any, model: JointModel, key: str, fit: MemberFit, *, seed: int,
                          prior_draws: int, provenance: dict, joint_name: str) -> tuple[Any, Any]:
    """Experiment ``key``'s own posterior file of the joint fit (the module doc) and its prior-data check."""
    from bayescal.inference.conflict import prior_data_check
    from bayescal.inference.netcdf import to_inference_data

    view = model.single_view(key, member_experiment(model.config, key))
    res = reorder_result(result, model.columns[key])
    idata = to_inference_data(res, view, surrogate=fit.surrogate, cv=fit.cv, design=fit.design,
                              provenance={**fit.provenance, **provenance}, prior_draws=prior_draws, seed=seed,
                              observables=fit.observables)
    check = prior_data_check(view, flat_draws(res), seed=seed)
    idata.posterior.attrs.update({**check.as_attrs(), "joint_member": key, "joint_posterior": joint_name})
    return idata, check


def fit_joint(config: JointConfig, out: str | Path, *, settings: Any = None, progress: bool = False,
              log: Callable[[str], None] | None = None, cross_check: bool = True) -> tuple[Any, Any, dict]:
    """Fit every experiment's surrogate, sample the joint posterior, run the checks
    (:func:`bayescal.joint.checks.joint_checks`; with ``cross_check`` each experiment's own posterior is
    sampled too, with the same settings) and write ``out`` and the surrogates. Returns (idata, result, checks)."""
    from bayescal.inference.netcdf import idata_bytes
    from bayescal.inference.posterior import observable_surrogate_path
    from bayescal.joint.checks import joint_checks

    log = log or logging.getLogger(__name__).info
    t0 = time.perf_counter()
    fs = settings or config.experiment.fit
    for e in config.experiments:  # every campaign there before any surrogate is fitted
        campaign_path(e)
    fits = {e.name: fit_member(e, fs, log) for e in config.experiments}
    model = JointModel(config, {k: f.model for k, f in fits.items()})
    log(f"joint posterior of {', '.join(model.keys)}: {model.likelihood_text()}")
    res = sample(model, fs, log, progress)
    own = {}
    if cross_check:
        for k in model.keys:
            log(f"{k} alone (for the cross-experiment check):")
            own[k] = flat_draws(sample(model.single_view(k), fs, log))  # in k's own order, as joint_checks takes them
    draws = flat_draws(res)
    checks = joint_checks(model, draws, own or None, seed=fs.seed)
    for line in checks["lines"]:
        log(line)
    prov = {"command": " ".join(sys.argv), "fit_wall_s": time.perf_counter() - t0,
            "joint_campaigns": json.dumps({k: f.provenance for k, f in fits.items()}, default=str)}
    idata = joint_inference_data(res, model, fits, seed=fs.seed, prior_draws=fs.prior_draws, provenance=prov,
                                 checks=checks)
    out = Path(out)
    members = {}
    for k in model.keys:  # each experiment's own file; its check, as a single fit says it
        members[k], check = member_inference_data(res, model, k, fits[k], seed=fs.seed, prior_draws=fs.prior_draws,
                                                  provenance=prov, joint_name=out.name)
        for line in check.log_lines():  # an info line, a warning line per check that fires
            log(f"{k}: {line}" if not line.startswith("warning:") else f"warning: {k}: {line[len('warning:'):].lstrip()}")
        if k == model.keys[0]:  # the primary's check on the joint file too, as a single fit has it
            idata.posterior.attrs.update(check.as_attrs())
    # the posterior and its surrogates together, as the single fit writes them: all renamed into place or none
    files = {out: idata_bytes(idata), out.with_suffix(".surrogate.json"): fits[model.keys[0]].surrogate.to_json()}
    files.update({observable_surrogate_path(out, name): v["surrogate"].to_json()
                  for name, v in fits[model.keys[0]].observables.items()})
    files.update({joint_surrogate_path(out, k): f.surrogate.to_json() for k, f in fits.items()})
    files.update({member_path(out, k): idata_bytes(m) for k, m in members.items()})
    files.update({observable_surrogate_path(member_path(out, k), name): v["surrogate"].to_json()
                  for k, f in fits.items() for name, v in f.observables.items()})
    atomic.write_files(files)
    return idata, res, checks
