"""bayescal: Bayesian calibration of DEM contact parameters against silo discharge.

The pipeline in Python, stage by stage (``examples/cheap_calibration.py`` runs it end to end)::

    from bayescal import (load_experiment, CampaignStore, resolve_simulator, run_campaign, fit_campaign,
                          load_posterior, analyse_posterior, run_validation, plot_all, build_report)

    exp = load_experiment("experiments/proppant_column.toml")
    with CampaignStore.create("campaign.sqlite", exp, simulator="dem") as store:   # design
        with store.lock():
            store.ensure_design(exp, exp.design.n, exp.design.replicates, exp.design.replicated_points)
        run_campaign(store, resolve_simulator("dem", exp))                         # DEM runs
        idata, result = fit_campaign(store, exp, "posterior.nc")                   # GP + emcee

The names load on first use, so ``import bayescal`` stays light.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from dem import __version__  # one version source: [project] version in pyproject.toml, read from the installed metadata

_EXPORTS = {
    "load_experiment": "bayescal.experiment.config", "Experiment": "bayescal.experiment.spec",
    "CampaignStore": "bayescal.campaign.store", "open_target": "bayescal.campaign.store",
    "resolve_simulator": "bayescal.campaign.runner", "run_campaign": "bayescal.campaign.runner",
    "RateSurrogate": "bayescal.emulator.surrogate",
    "PosteriorModel": "bayescal.inference.likelihood", "fit_campaign": "bayescal.inference.posterior",
    "load_posterior": "bayescal.inference.netcdf", "sample_posterior": "bayescal.inference.sampling",
    "sample_ensembles": "bayescal.inference.sampling", "fit_settings": "bayescal.inference.posterior",
    "run_validation": "bayescal.diagnostics.validate", "analyse_posterior": "bayescal.diagnostics.analysis",
    "plot_all": "bayescal.reporting.plots", "analysis_figures": "bayescal.reporting.plots",
    "validation_plot": "bayescal.reporting.plots", "build_report": "bayescal.reporting.report",
    "export_sets": "bayescal.reporting.export_sets",
}
__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'bayescal' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
