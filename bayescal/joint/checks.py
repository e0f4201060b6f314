"""Does one parameter set reproduce every experiment? The joint fit's conflict checks.

1. Per experiment, the single fit's prior-data check (:func:`bayescal.inference.conflict.prior_data_check`,
   its thresholds) of its own measurement, on its marginal model (shared errors folded in).
2. The best joint parameter set: the joint log-likelihood maximised over the box (L-BFGS-B in the unit box from
   the best posterior draws) and each experiment's standardized residual there, z_i = (y_i - m'_i) / sqrt(C_ii)
   (:meth:`bayescal.joint.model.JointModel.residuals`), with the joint chi-square r^T C^-1 r. One set
   reproduces them all when every |z_i| <= REACH_Z (the single fit's threshold for the closest set).
3. Cross-experiment posterior predictive: with experiment i's own posterior draws, the two-sided tail
   probability of experiment j's measurement, p_j|i = 2 min(P, 1 - P), P = mean over the draws of
   P(y_rep,j <= y_j | theta) (``PosteriorModel.rate_cdf``, exact given the draws, as the prior-data check
   does with prior draws; Box 1980, J. R. Statist. Soc. A 143, 383). A conflict below CONFLICT_P.
"""

from __future__ import annotations

import warnings

import numpy as np

from bayescal.inference.conflict import CONFLICT_P, REACH_Z, prior_data_check
from bayescal.joint.model import JointModel

BEST_STARTS = 6  # L-BFGS-B starts (the best posterior draws) for the best joint parameter set


def best_joint_set(model: JointModel, draws: np.ndarray, n_starts: int = BEST_STARTS) -> np.ndarray:
    """The parameter set in the joint box with the largest joint log-likelihood (from the best draws)."""
    from scipy.optimize import minimize

    exp = model.experiment
    lo, span = exp.lows, exp.highs - exp.lows
    ll = model.loglik(draws)
    starts = draws[np.argsort(-ll)[:n_starts]]
    best, best_ll = starts[0], float(ll.max())

    def neg(u: np.ndarray) -> float:
        return -float(model.loglik((lo + np.clip(u, 0.0, 1.0) * span)[None, :])[0])

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for t0 in starts:
            r = minimize(neg, (t0 - lo) / span, method="L-BFGS-B", bounds=[(0.0, 1.0)] * exp.ndim)
            if -float(r.fun) > best_ll:
                best_ll, best = -float(r.fun), lo + np.clip(r.x, 0.0, 1.0) * span
    return np.asarray(best, dtype=float)


def cross_tail_p(model: JointModel, key: str, draws: np.ndarray) -> float:
    """Two-sided posterior-predictive tail probability of experiment ``key``'s measurement at ``draws`` (in
    the joint parameter order), with its marginal model (its shared errors folded in)."""
    view = model.single_view(key)
    th = model.member_theta(key, draws)
    below = float(np.mean(view.rate_cdf(view.measurement.rate_kg_s, *view.rate(th))))
    return float(min(1.0, 2.0 * min(below, 1.0 - below)))


def joint_checks(model: JointModel, draws: np.ndarray, own_draws: dict[str, np.ndarray] | None = None,
                 seed: int = 0) -> dict:
    """The three checks of the module doc as one JSON-able document, with the lines `bayescal fit` logs."""
    per = {}
    for k in model.keys:
        c = prior_data_check(model.single_view(k), model.member_theta(k, draws), seed=seed)
        per[k] = {"prior_predictive_tail_p": c.tail_p, "conflict": c.conflict, "closest_z": c.closest_z,
                  "reproduces": c.reproduces}
    best = best_joint_set(model, draws)
    z, chi2, _ = model.residuals(best[None, :])
    reproduces = bool(np.all(np.abs(z[0]) <= REACH_Z))
    lines = [f"joint check: the best joint parameter set {', '.join(f'{n}={v:.4g}' for n, v in zip(model.experiment.names, best))} "
             f"gives standardized residuals {', '.join(f'{k} {v:+.2f}' for k, v in zip(model.keys, z[0]))} "
             f"(chi-square {chi2[0]:.2f} over {len(model.keys)} measurements; reproduced within {REACH_Z:g})"]
    if not reproduces:
        lines.append(f"warning: no one parameter set reproduces every experiment: at the best joint set "
                     f"{', '.join(f'{k} is {v:+.1f} sd off' for k, v in zip(model.keys, z[0]) if abs(v) > REACH_Z)}")
    cross = []
    for i, ki in enumerate(model.keys):
        if own_draws is None or ki not in own_draws:
            continue
        for kj in model.keys:
            if kj == ki:
                continue
            p = cross_tail_p(model, kj, own_draws[ki])
            cross.append({"posterior_of": ki, "measurement_of": kj, "tail_p": p, "conflict": p < CONFLICT_P})
            lines.append(f"cross check: {kj}'s measurement under {ki}'s own posterior: tail probability p = {p:.3g} "
                         f"(conflict below {CONFLICT_P:g})")
            if p < CONFLICT_P:
                lines.append(f"warning: experiment conflict: {ki}'s own posterior hardly ever gives {kj}'s measured "
                             f"value (p = {p:.2g})")
    for k, c in per.items():
        if c["conflict"]:
            lines.append(f"warning: prior-data conflict in {k}: p = {c['prior_predictive_tail_p']:.2g}")
    return {"per_experiment": per, "best_joint_set": {"theta": best.tolist(), "names": model.experiment.names,
                                                       "z": {k: float(v) for k, v in zip(model.keys, z[0])},
                                                       "chi2": float(chi2[0]), "n_measurements": len(model.keys),
                                                       "reproduces_all": reproduces},
            "cross": cross, "conflict": (not reproduces) or any(c["conflict"] for c in cross),
            "thresholds": {"reach_z": REACH_Z, "conflict_p": CONFLICT_P}, "lines": lines}
