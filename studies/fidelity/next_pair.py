"""Where the next paired run goes (issue 27 item 2): `python -m studies.fidelity next-pair --experiment E --posterior P`.

The ratio model r(mu0, mu_r) (the experiment's correction, a GP on log r fitted to its paired runs) adds its
latent variance s_r^2(theta) to the likelihood at every parameter set. What the calibration carries of it is
its mean over the posterior, V = E_post[s_r^2(theta)]. A new pair at point c, measured with noise variance
s_c^2, would reduce the latent variance at theta by cov(theta, c)^2 / (s_r^2(c) + s_c^2) (the GP's posterior
update by one observation; Rasmussen & Williams 2006, eq. 2.24 applied twice), so its value is the share of V
it removes,

    reduction(c) = E_post[cov(theta, c)^2] / ((s_r^2(c) + s_c^2) V),

the integrated-variance criterion of sequential design (Sacks, Welch, Mitchell & Wynn 1989, Statist. Sci. 4,
409, "IMSE"), weighted by the posterior rather than uniformly over the box, so it puts pairs where the
calibration needs the ratio, which is along the ridge. s_c^2: the fitted white noise plus the median known
variance of the existing pairs (a new pair measured as well as they were). The candidates: the study's pair
points whose fine half is not done, at the design model's points (their design halves exist); each gets its
reduction, and the largest is the next pair. When the ratio model is over a field the pair points do not
draw (the density, issue 27: p10), each pair point's frictions are also ranked at the posterior's own value of
that field there (:func:`ridge_value`: its median over the RIDGE_NEIGHBOURS draws nearest in the first
parameter), the point a new pair would be placed at on the ridge (``"new": true``: neither half run yet; add it
to the point set's ``extra_points``). Costs: none (no DEM run; a GP and the posterior's draws).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from studies.fidelity.pairs import PAIRS_DESIGN, PAIRS_FINE_MODEL, PAIRS_POINTS
from studies.fidelity.records import done_runs

MAX_DRAWS = 2000  # posterior draws the expectation is taken over (a fixed-seed subset of the file's)
DRAWS_SEED = 0
# a ridge candidate's undrawn field is the median of this many draws nearest to it in the first parameter
# (mu0, the ridge's direction): 10 % of MAX_DRAWS, narrow enough to follow the ridge, wide enough to be stable
RIDGE_NEIGHBOURS = 200


def posterior_draws(path: Path, names: list[str]) -> np.ndarray:
    """(n, len(names)) draws of the posterior file, a fixed-seed subset of at most MAX_DRAWS."""
    import arviz as az

    post = az.from_netcdf(path).posterior
    flat = np.column_stack([post[n].values.reshape(-1) for n in names])
    rng = np.random.default_rng(DRAWS_SEED)
    return flat[rng.choice(flat.shape[0], size=min(MAX_DRAWS, flat.shape[0]), replace=False)]


def rank_candidates(ratio, draws: np.ndarray, candidates: dict[str, np.ndarray]) -> dict:
    """Each candidate's reduction of the posterior-mean latent variance of the ratio (module doc), largest
    first. ``ratio``: a fitted RatioCorrection; ``draws``: (n, d) in the experiment's parameter order;
    ``candidates``: name -> (d,) parameter vector."""
    gp = ratio.gp
    X = draws[:, ratio._idx]
    _, sd = gp.predict_transformed(X)
    mean_var = float(np.mean(sd ** 2))
    noise_c = gp.noise_ * gp.ystd_ ** 2 + float(np.median(gp.known_variance_))
    rows = []
    for name, theta in candidates.items():
        c = np.asarray(theta, dtype=float)[ratio._idx][None, :]
        cov = gp.latent_covariance(X, c)[:, 0]
        var_c = float(gp.latent_covariance(c, c)[0, 0])
        rows.append({"point": name, "fields": {n: float(c[0, k]) for k, n in enumerate(ratio.over)},
                     "latent_sd_there": math.sqrt(max(var_c, 0.0)),
                     "reduction": float(np.mean(cov ** 2)) / ((var_c + noise_c) * mean_var)})
    return {"posterior_mean_latent_var": mean_var, "new_pair_noise_var": noise_c, "n_draws": int(X.shape[0]),
            "n_pairs": int(gp.X_.shape[0]), "candidates": sorted(rows, key=lambda r: -r["reduction"])}


def ridge_value(draws: np.ndarray, theta: np.ndarray, column: int) -> float:
    """The posterior's median of parameter ``column`` over the RIDGE_NEIGHBOURS draws nearest to ``theta`` in
    the first parameter (module doc)."""
    near = np.argsort(np.abs(draws[:, 0] - theta[0]))[:RIDGE_NEIGHBOURS]
    return float(np.median(draws[near, column]))


def ridge_candidates(doc: dict, runs: list, exp, ratio, draws: np.ndarray) -> dict[str, np.ndarray]:
    """Each drawn pair point (one changing no other field) at the posterior's values of the ratio model's
    fields the points do not draw (module doc), named "pNN at the ridge's rho 2500"; none when the model is
    over drawn fields only. The other parameters are the point's design run's."""
    drawn = set(doc["point_sets"][PAIRS_POINTS]["box"])
    undrawn = [k for k, p in enumerate(exp.parameters) if p.name in ratio.over and p.dem_field not in drawn]
    if not undrawn:
        return {}
    out: dict[str, np.ndarray] = {}
    design = [(r, np.array([float(r.overrides.get(p.dem_field, np.nan)) for p in exp.parameters]))
              for r, _ in done_runs(runs, PAIRS_DESIGN) if r.point]
    have = {tuple(theta) for _, theta in design}
    seen = set()
    for r, theta in design:
        frictions = tuple(theta[k] for k, p in enumerate(exp.parameters) if p.dem_field in drawn)
        if frictions in seen:
            continue
        seen.add(frictions)
        theta = theta.copy()
        for k in undrawn:
            theta[k] = round(ridge_value(draws, theta, k), -1)  # to 10 kg/m3: a point as a study.toml would give it
        if tuple(theta) in have:
            continue  # a pair point already (the ridge passes through it, or it was added): no new point
        out[f"{r.point} at the ridge's " + ", ".join(f"{exp.parameters[k].name} {theta[k]:g}" for k in undrawn)] = theta
    return out


def cmd_next_pair(doc: dict, runs: list, args) -> int:
    """Rank the pair points whose design half is done and whose fine half is not, and the ridge candidates
    (module doc)."""
    from bayescal.emulator.correction import RatioCorrection, correction_for
    from bayescal.experiment.config import load_experiment

    exp = load_experiment(args.experiment)
    ratio = correction_for(exp)
    if not isinstance(ratio, RatioCorrection):
        raise SystemExit(f"studies.fidelity next-pair: {args.experiment} has no paired-runs correction to place a pair for")
    names = [p.name for p in exp.parameters]
    fine_done = {r.point for r, _ in done_runs(runs, PAIRS_FINE_MODEL)}
    candidates = {}
    for r, _ in done_runs(runs, PAIRS_DESIGN):
        if r.point and r.point not in fine_done:
            candidates[r.point] = np.array([float(r.overrides.get(p.dem_field, np.nan)) for p in exp.parameters])
    draws = posterior_draws(Path(args.posterior), names)
    new = ridge_candidates(doc, runs, exp, ratio, draws)
    candidates.update(new)
    if not candidates:
        raise SystemExit("studies.fidelity next-pair: every pair point's fine half is done or none has its design half")
    res = rank_candidates(ratio, draws, candidates)
    for row in res["candidates"]:
        row["new"] = row["point"] in new  # neither half run: a point to add to the point set's extra_points
        if row["new"]:
            row["dem_fields"] = {p.dem_field: float(v) for p, v in zip(exp.parameters, candidates[row["point"]])}
    res.update(experiment=str(args.experiment), posterior=str(args.posterior), fine_done=sorted(fine_done))
    print(f"{res['n_pairs']} pairs in the ratio model; posterior-mean latent sd of log r "
          f"{math.sqrt(res['posterior_mean_latent_var']):.4f} over {res['n_draws']} draws")
    for row in res["candidates"]:
        fields = ", ".join(f"{k} {v:g}" for k, v in row["fields"].items())
        print(f"  {row['point']} ({fields}): removes {100 * row['reduction']:.1f} % (latent sd there {row['latent_sd_there']:.4f})")
    if args.json:
        from dem import atomic

        atomic.write_text(args.json, json.dumps(res, indent=2) + "\n")
    return 0
