"""Sequential refinement (``bayescal design CAMPAIGN --refine posterior.nc --n M``): add runs where they
sharpen the posterior, refit, repeat until the surrogate is sure enough where the posterior lives.

Each round draws candidates from the current posterior's 95 % highest-density region, picks the M at which
the Gaussian process is least sure (:func:`bayescal.campaign.selection.variance_picks`: greedy, each pick
conditioning the GP on the previous ones, so a batch does not pile up in one spot), runs them in the
campaign store with the same runner as the design, refits surrogate and posterior, and measures:

* ``sigma_gp_p95_kg_s``: the 95th percentile over the region's draws of the corrected GP sd f sigma_GP (f at
  each draw: the constant factor, or the paired runs' ratio model);
* ``gp_to_irreducible_p95``: the 95th percentile over the draws of f sigma_GP / sigma_irr, sigma_irr the sd the
  likelihood keeps with a perfect surrogate: sqrt(sigma_meas^2 + (s_f f mu)^2 + (sigma_delta f mu)^2), the
  measurement, the correction's and the discrepancy's terms of
  :func:`bayescal.inference.likelihood.total_variance`. Compared with ``target_ratio`` (default 0.25): the
  stopping rule. More runs cannot shrink sigma_irr, so once the GP's part is small beside it they buy nothing;
  against sigma_meas alone a large correction or discrepancy sd would keep the rounds going for no gain;
* ``sigma_gp_max_kg_s``: its maximum; ``loo_rmse_kg_s``: the surrogate's leave-one-point-out error;
* ``posterior_volume``: sqrt(det cov) of the posterior in the unit box over that of the prior (1 = the
  measurement taught nothing; 0.1 = the posterior fills a tenth of the prior's volume).

The rounds' posteriors go to ``OUT/round-K/posterior.nc``; ``OUT/refinement.json`` and ``.md`` hold the table.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dem import atomic

from bayescal.errors import BayescalError

HPD_MASS = 0.95
MAX_DRAWS = 3000


def _region(bundle: Any) -> np.ndarray:
    """The draws inside the HPD region, thinned to at most MAX_DRAWS by a fixed stride (deterministic)."""
    from bayescal.campaign.selection import hpd_mask

    D = bundle.draws[hpd_mask(bundle.lp, HPD_MASS)]
    stride = max(1, int(np.ceil(D.shape[0] / MAX_DRAWS)))
    return D[::stride]


def _unit_volume(unit_draws: np.ndarray) -> float:
    return float(np.sqrt(max(np.linalg.det(np.atleast_2d(np.cov(unit_draws, rowvar=False))), 0.0)))


def refinement_metrics(bundle: Any, n_runs: int) -> dict:
    """The round's numbers (see module doc) for a loaded posterior (:func:`bayescal.inference.netcdf.load_posterior`)."""
    from bayescal.emulator.correction import correction_for
    from bayescal.inference.likelihood import correction_at, corrected_rate, total_variance

    exp = bundle.experiment
    D = _region(bundle)
    f, s_f = correction_at(correction_for(exp), D)  # the factor at each draw (constant, or the ratio model's)
    mu, sd = bundle.surrogate.predict(D, return_std=True)
    model_rate, correction_sd = corrected_rate(mu, 0.0, f, s_f)
    irreducible = np.sqrt(total_variance(exp.measurement, exp.discrepancy, model_rate, correction_sd))
    sd = f * sd
    sigma = exp.measurement.sigma_eff_kg_s
    idata = bundle.idata
    prior = np.column_stack([np.asarray(idata.prior[n].values, dtype=float).ravel() for n in exp.names])
    volume = _unit_volume(exp.to_unit(bundle.draws)) / _unit_volume(exp.to_unit(prior))
    cv = json.loads(idata.constant_data.attrs.get("cv", "{}")) if "constant_data" in idata.groups() else {}
    p95 = float(np.quantile(sd, 0.95))
    return {"runs": int(n_runs), "sigma_gp_p95_kg_s": p95, "sigma_gp_max_kg_s": float(sd.max()),
            "ratio_to_measurement_sigma": p95 / sigma,
            "gp_to_irreducible_p95": float(np.quantile(sd / irreducible, 0.95)),
            "irreducible_sd_median_kg_s": float(np.median(irreducible)), "loo_rmse_kg_s": cv.get("rmse_kg_s"),
            "posterior_volume": volume, "posterior": str(bundle.path)}


def default_out_dir(posterior_path: str | Path) -> Path:
    """Where the rounds go without --refine-out: ``<posterior stem>-refine/`` beside the posterior."""
    posterior_path = Path(posterior_path)
    return posterior_path.with_name(posterior_path.stem + "-refine")


def refine_campaign(store: Any, experiment: Any, posterior_path: str | Path, m: int, *, rounds: int = 3,
                    target_ratio: float = 0.25, out_dir: str | Path | None = None, simulator: Any = None,
                    workers: int | None = None, threads_per_run: int | None = None, scheduler: Any = None,
                    progress: bool = True, settings: Any = None,
                    log: Callable[[str], None] | None = None) -> list[dict]:
    """Run up to `rounds` refinement rounds of `m` points on `store`; returns the per-round table (round 0 is
    the posterior given). Stops early once gp_to_irreducible_p95 < target_ratio (module doc)."""
    from bayescal.inference.netcdf import load_posterior
    from bayescal.inference.posterior import fit_campaign
    from bayescal.campaign.runner import resolve_simulator, run_campaign
    from bayescal.campaign.selection import variance_picks

    log = log or logging.getLogger(__name__).info
    if m < 1 or rounds < 1 or not target_ratio > 0:
        raise BayescalError(f"refinement needs --n >= 1, --rounds >= 1 and --target-ratio > 0 (got {m}, {rounds}, "
                            f"{target_ratio})")
    bundle = load_posterior(posterior_path)
    if bundle.experiment.config_hash() != store.config_hash:
        raise BayescalError(f"{posterior_path} was not fitted on a campaign of this experiment (config hash "
                            f"{bundle.experiment.config_hash()} != {store.config_hash})")
    out = Path(out_dir) if out_dir is not None else default_out_dir(posterior_path)
    out.mkdir(parents=True, exist_ok=True)
    sim = simulator if simulator is not None else resolve_simulator(store.meta().get("simulator", "dem"), experiment)
    goal = target_ratio
    table = [{"round": 0, **refinement_metrics(bundle, store.counts()["done"])}]
    log(_line(table[-1], goal))
    with store.lock():  # before a round adds its points: a refused second process changes nothing
        for k in range(1, rounds + 1):
            if table[-1]["gp_to_irreducible_p95"] < goal:
                log(f"surrogate sd in the posterior region is below {target_ratio:g} x the irreducible sd: done")
                break
            region = _region(bundle)
            picks = region[variance_picks(bundle.surrogate, region, m)]
            store.add_points(experiment, [dict(zip(experiment.names, map(float, p))) for p in picks], 1,
                             f"refine round {k}")
            run_campaign(store, sim, workers=workers, threads_per_run=threads_per_run, scheduler=scheduler,
                         progress=progress, log=log)
            path = out / f"round-{k}" / "posterior.nc"
            path.parent.mkdir(parents=True, exist_ok=True)
            fit_campaign(store, experiment, path, log=lambda s: None, settings=settings)
            bundle = load_posterior(path)
            table.append({"round": k, **refinement_metrics(bundle, store.counts()["done"])})
            log(_line(table[-1], goal))
    atomic.write_text(out / "refinement.json", json.dumps({"target_ratio": target_ratio, "points_per_round": m,
                                                           "rounds": table}, indent=2) + "\n")
    atomic.write_text(out / "refinement.md", markdown_table(table, goal) + "\n")
    return table


def _line(row: dict, goal: float) -> str:
    loo = row["loo_rmse_kg_s"]
    return (f"round {row['round']}: {row['runs']} runs, LOO RMSE {'-' if loo is None else format(loo, '.4f')} kg/s, "
            f"sigma_GP in the posterior region p95 {row['sigma_gp_p95_kg_s']:.4f} (max {row['sigma_gp_max_kg_s']:.4f}) "
            f"kg/s, {row['gp_to_irreducible_p95']:.3f} of the irreducible sd (p95; target {goal:g}), posterior "
            f"volume {row['posterior_volume']:.3f} of the prior's")


def markdown_table(table: list[dict], goal: float) -> str:
    lines = ["| round | runs | LOO RMSE (kg/s) | σ_GP p95 in region (kg/s) | σ_GP max (kg/s) | σ_GP / σ_irr p95 | "
             "posterior volume |", "|---|---|---|---|---|---|---|"]
    for r in table:
        loo = "-" if r["loo_rmse_kg_s"] is None else f"{r['loo_rmse_kg_s']:.4f}"
        lines.append(f"| {r['round']} | {r['runs']} | {loo} | {r['sigma_gp_p95_kg_s']:.4f} | "
                     f"{r['sigma_gp_max_kg_s']:.4f} | {r['gp_to_irreducible_p95']:.3f} | {r['posterior_volume']:.3f} |")
    lines += ["", f"Target: σ_GP / σ_irr below {goal:g} (95th percentile inside the 95 % posterior region), σ_irr the "
                  "sd the likelihood keeps with a perfect surrogate: measurement, correction and discrepancy."]
    return "\n".join(lines)
