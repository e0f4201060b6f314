"""The calibration pipeline through the Python API, on the cheap analytic simulator (seconds, no DEM).

    python examples/cheap_calibration.py OUT_DIR

Design (Latin hypercube, stored runs) -> simulator runs -> Gaussian-process surrogate and emcee posterior ->
what the measurement determines -> figures and the HTML report. It uses the earlier, simpler experiment
``experiments/proppant_silo.toml`` (one constant correction factor); swap ``SIMULATOR`` for "dem" and the
experiment for ``experiments/proppant_column.toml`` (the shipped calibration) to run the real thing.
"""

from __future__ import annotations

import sys
from pathlib import Path

import bayescal

REPO = Path(__file__).resolve().parents[1]
SIMULATOR = "bayescal.testing:beverloo_ridge"


def main(out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    exp = bayescal.load_experiment(REPO / "experiments" / "proppant_silo.toml", resolve_dem=False)
    settings = bayescal.fit_settings(exp, walkers=16, max_steps=4000, block_steps=1000, ensembles=2)
    with bayescal.CampaignStore.create(out / "campaign.sqlite", exp, simulator=SIMULATOR) as store:
        with store.lock():
            store.ensure_design(exp, 24, 2, 4)
        counts = bayescal.run_campaign(store, bayescal.resolve_simulator(SIMULATOR, exp), workers=1,
                                       progress=False)
        idata, result = bayescal.fit_campaign(store, exp, out / "posterior.nc", settings=settings)
    analysis = bayescal.analyse_posterior(out / "posterior.nc", out / "analysis", n_base=512,
                                          figures=bayescal.analysis_figures)
    figures = bayescal.plot_all(out / "posterior.nc", out / "figures")
    return {"runs": counts, "converged": result.converged, "verdict": analysis["verdict"]["sentences"],
            "figures": [str(f) for f in figures]}


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python examples/cheap_calibration.py OUT_DIR")
    summary = main(Path(sys.argv[1]))
    print("\n".join(summary["verdict"]))
