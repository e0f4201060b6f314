"""A campaign's fit (``bayescal fit``, :func:`fit_campaign`): the rate surrogate and one per observable, the
likelihood (:mod:`bayescal.inference.likelihood`), independent emcee ensembles
(:mod:`bayescal.inference.sampling`), the prior-data conflict check (:mod:`bayescal.inference.conflict`) and
the posterior file (:mod:`bayescal.inference.netcdf`).

The names this module held before it was split by job are imported here from their homes, so
``from bayescal.inference.posterior import ...`` keeps working.
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dem import atomic

from bayescal.experiment.config import MIN_FIT_STEPS, Experiment
from bayescal.experiment.observables import quantity_label
from bayescal.inference.conflict import (CHECK_PRIOR_DRAWS, CONFLICT_P, EDGE_FRACTION, EDGE_MASS,  # noqa: F401
                                         PRIOR_SD_RANGE, REACH_Z, ConflictCheck, closest_parameter_set, edge_mass,
                                         prior_data_check, search_box)
from bayescal.inference.likelihood import (DISCREPANCY_NODES, PosteriorModel, corrected_rate,  # noqa: F401
                                           correction_at, total_variance)
from bayescal.inference.netcdf import (PosteriorBundle, _import_arviz, correction_attrs,  # noqa: F401
                                       describe_observable_surrogate, load_posterior, read_idata, summary_table,
                                       idata_bytes, surrogate_maps, to_inference_data, write_idata)
from bayescal.inference.sampling import (PosteriorResult, credible_interval, initial_walkers,  # noqa: F401
                                         sample_ensembles, sample_posterior)


def observable_surrogate_path(out: str | Path, name: str) -> Path:
    """Where fit_campaign saves the surrogate of observable ``name``: ``<out stem>.surrogate.NAME.json``."""
    return Path(out).with_suffix(f".surrogate.{name}.json")


def fit_observable_surrogates(store: Any, experiment: Experiment, settings: Any = None,
                              log: Callable[[str], None] | None = None) -> dict[str, dict]:
    """A GP surrogate (RateSurrogate, on the log of the positive values) for each of the experiment's
    ``[observables.NAME]``, fitted on the campaign's done runs that give it. Returns
    ``{NAME: {"data": ObservableData, "surrogate": RateSurrogate, "cv": CVReport}}``."""
    from bayescal.errors import SurrogateError
    from bayescal.experiment.observables import observable_training_data
    from bayescal.emulator.surrogate import RateSurrogate

    log = log or (lambda s: None)
    fs = settings or experiment.fit
    out: dict[str, dict] = {}
    for spec in experiment.observables:
        od = observable_training_data(store, experiment.names, spec.source)
        if od.skipped:
            rid, why = od.skipped[0]
            log(f"  note: {len(od.skipped)} done run(s) give no {spec.name} (run {rid}: {why}); left out")
        try:
            sur = RateSurrogate(experiment.lows, experiment.highs, experiment.names,
                                n_restarts_optimizer=fs.gp_restarts, random_state=fs.seed).fit(od.X, od.y,
                                                                                               groups=od.points)
        except SurrogateError as e:
            raise SurrogateError(f"observable {spec.name} (source {spec.source!r}): {e}") from None
        log(describe_observable_surrogate(sur, spec))
        for w in sur.fit_warnings_:
            log(f"  note: {w}")
        cv = sur.cross_validate()
        d = cv.as_dict()
        log(f"{spec.name} surrogate {cv.method} check on {cv.n} runs: RMSE {d['rmse_kg_s']:.4g} {spec.unit}, "
            f"{100 * d['coverage95']:.0f} % inside the 95 % band, standardised residuals mean "
            f"{d['std_residual_mean']:+.2f} sd {d['std_residual_sd']:.2f} (ideal 0, 1)")
        out[spec.name] = {"data": od, "surrogate": sur, "cv": cv}
    return out


def fit_settings(experiment: Any, *, walkers: int | None = None, max_steps: int | None = None,
                 block_steps: int | None = None, seed: int | None = None, gp_restarts: int | None = None,
                 prior_draws: int | None = None, ensembles: int | None = None) -> Any:
    """The experiment's [fit] settings with the given values replaced (checked as ``bayescal fit`` does)."""
    import dataclasses

    from bayescal.errors import BayescalError

    fs = experiment.fit
    over = {k: v for k, v in (("walkers", walkers), ("max_steps", max_steps), ("block_steps", block_steps),
                              ("seed", seed), ("gp_restarts", gp_restarts), ("prior_draws", prior_draws),
                              ("ensembles", ensembles))
            if v is not None}
    if not over:
        return fs
    fs = dataclasses.replace(fs, **over)
    if fs.walkers < 2 * experiment.ndim + 2 or fs.walkers % 2:
        raise BayescalError(f"--walkers must be even and >= {2 * experiment.ndim + 2} (got {fs.walkers})")
    if fs.max_steps < MIN_FIT_STEPS or fs.block_steps < MIN_FIT_STEPS:
        raise BayescalError(f"--max-steps and --block-steps must be >= {MIN_FIT_STEPS}, as [fit] max_steps and "
                            f"block_steps")
    if fs.ensembles < 1:
        raise BayescalError(f"--ensembles must be >= 1 (got {fs.ensembles})")
    if fs.block_steps > fs.max_steps:  # as the experiment file refuses it: fit.max_steps >= fit.block_steps
        raise BayescalError(f"--max-steps {fs.max_steps} is below the {fs.block_steps} steps between convergence "
                            f"checks: give --max-steps >= {fs.block_steps} or a smaller --block-steps")
    return fs


def fit_campaign(store: Any, experiment: Experiment, out: str | Path, *, progress: bool = False,
                 log: Callable[[str], None] | None = None, settings: Any = None) -> tuple[Any, Any]:
    """Surrogate + posterior from a campaign's done runs; writes ``out`` (netCDF) and the surrogate
    (``<out stem>.surrogate.json``), and for each ``[observables.NAME]`` its own surrogate
    (``<out stem>.surrogate.NAME.json``). Samples ``[fit] ensembles`` independent emcee ensembles
    (:func:`sample_ensembles`). Returns (InferenceData, EnsembleResult)."""
    from bayescal.emulator.surrogate import RateSurrogate

    log = log or logging.getLogger(__name__).info
    t0 = time.perf_counter()
    fs = settings or experiment.fit
    X, y, run_ids = store.training_data(experiment.names)
    by_id = {r.run_id: r for r in store.runs("done")}
    points = np.array([by_id[i].point_index for i in run_ids], dtype=int)
    counts = store.counts()
    log(f"fitting on {y.size} done run(s) of {store.path} ({counts['failed']} failed, "
        f"{counts['pending'] + counts['running']} not run, excluded)")
    sur = RateSurrogate(experiment.lows, experiment.highs, experiment.names, n_restarts_optimizer=fs.gp_restarts,
                        random_state=fs.seed, exact_powers=experiment.exact_powers).fit(X, y, groups=points)
    m = experiment.measurement  # what the runs' values are: the rate, or e.g. the heap angle (deg)
    log(sur.describe(quantity=quantity_label(m.quantity), unit=f" {m.unit}"))
    for w in sur.fit_warnings_:
        log(f"  note: {w}")
    cv = sur.cross_validate()
    log(cv.text(unit=m.unit))
    extra = fit_observable_surrogates(store, experiment, fs, log)
    model = PosteriorModel(experiment, sur, observable_models={k: v["surrogate"] for k, v in extra.items()})
    if hasattr(model.correction, "predict"):  # [correction] with paired runs: say which model the factor is
        from bayescal.emulator.correction import correction_record, correction_text

        log("correction: " + correction_text(correction_record(model.correction)))
    res = sample_ensembles(model, ensembles=fs.ensembles, walkers=fs.walkers, block_steps=fs.block_steps,
                           max_steps=fs.max_steps, autocorr_multiple=fs.autocorr_multiple, seed=fs.seed,
                           progress=progress, log=log)
    meta = store.meta()
    done = list(by_id.values())
    prov = {"campaign": str(store.path), "campaign_config_hash": meta["config_hash"],
            "campaign_simulator": meta.get("simulator", "dem"),
            "dem_versions": sorted({r.dem_version or "?" for r in done}), "n_runs": int(y.size),
            "command": " ".join(sys.argv), "fit_wall_s": time.perf_counter() - t0}
    conventions = store.conventions() if hasattr(store, "conventions") else None
    if conventions is not None:  # the contact laws' forms the runs computed (export-sets compares them)
        prov["contact_conventions"] = conventions
    idata = to_inference_data(res, model, surrogate=sur, cv=cv,
                              design={"X": X, "y": y, "point": points, "run_id": run_ids},
                              provenance=prov, prior_draws=fs.prior_draws, seed=fs.seed, observables=extra)
    check = prior_data_check(model, np.column_stack([np.asarray(idata.posterior[n].values, dtype=float).ravel()
                                                     for n in experiment.names]), seed=fs.seed)
    for line in check.log_lines():  # an info line, then one warning line per check that fires
        log(line)
    idata.posterior.attrs.update(check.as_attrs())
    out = Path(out)
    # the posterior and its surrogates together: all renamed into place once all are written, or none
    files = {out: idata_bytes(idata), out.with_suffix(".surrogate.json"): sur.to_json()}
    files.update({observable_surrogate_path(out, name): v["surrogate"].to_json() for name, v in extra.items()})
    atomic.write_files(files)
    for name in extra:
        log(f"wrote the {name} surrogate to {observable_surrogate_path(out, name)}")
    return idata, res
