"""Does one parameter set reproduce every experiment? The joint fit's conflict checks.

1. Per experiment, the single fit's prior-data check (:func:`bayescal.inference.conflict.prior_data_check`,
   its thresholds) of its own measurement, on its marginal model (shared errors folded in).
2. The best joint parameter set: the joint log-likelihood maximised over the box (L-BFGS-B in the unit box from
   the best posterior draws) and, there (:meth:`bayescal.joint.model.JointModel.residuals`), each
   experiment's standardized residual z_i = (y_i - m'_i) / sqrt(C_ii), its leave-one-out conditional one
   z_i|others (y_i given every other measured value: a shared correction or discrepancy correlates the
   measured values, so two experiments can each be within a shared error's sd of the prediction while their
   ratio is many sd off, which only the conditional z shows), and the joint chi-square r^T C^-1 r with its
   upper-tail probability on k dof. One set reproduces them all when every |z_i| and every |z_i|others| <=
   REACH_Z (the single fit's threshold for the closest set; without a shared error the two z are the same,
   so this is the marginal check alone). The chi-square is reported, not judged: its upper tail is where a
   conflict would show (the lower tail, a chi-square too small, says the errors are overstated, and at a set
   fitted to the data it is small by construction: the best set takes up to d dof of the k), and its
   k-dof p at the fitted set is conservative; the per-experiment z name which experiment is off.
3. Cross-experiment posterior predictive: with experiment i's own posterior draws, the two-sided tail
   probability of experiment j's measurement, p_j|i = 2 min(P, 1 - P), P = mean over the draws of
   P(y_rep,j <= y_j | theta, y_i) (exact given the draws, as the prior-data check does with prior draws; Box
   1980, J. R. Statist. Soc. A 143, 383): the joint model's Gaussian of y_j given y_i where the two share an
   error (:meth:`bayescal.joint.model.JointModel.given`), else j's marginal (``PosteriorModel.rate_cdf``). A
   conflict below CONFLICT_P; a tail probability that is not a number is an error, not p = 1.
"""

from __future__ import annotations

import warnings

import numpy as np

from bayescal.errors import BayescalError
from bayescal.inference.conflict import CONFLICT_P, REACH_Z, prior_data_check
from bayescal.joint.model import JointModel

BEST_STARTS = 6  # L-BFGS-B starts (the best posterior draws) for the best joint parameter set


def best_joint_set(model: JointModel, draws: np.ndarray, n_starts: int = BEST_STARTS) -> np.ndarray:
    """The parameter set in the joint box with the largest joint log-likelihood (from the best draws with a
    finite one; -inf outside a member's box)."""
    from scipy.optimize import minimize

    exp = model.experiment
    lo, span = exp.lows, exp.highs - exp.lows
    ll = model.loglik(draws)
    finite = np.isfinite(ll)
    if not finite.any():
        raise BayescalError(f"joint check: none of the {len(ll)} posterior draws has a finite joint "
                            f"log-likelihood, so there is no best joint parameter set to start from")
    order = np.flatnonzero(finite)[np.argsort(-ll[finite])]
    starts = draws[order[:n_starts]]
    best, best_ll = starts[0], float(ll[order[0]])

    def neg(u: np.ndarray) -> float:
        return -float(model.loglik((lo + np.clip(u, 0.0, 1.0) * span)[None, :])[0])

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for t0 in starts:
            r = minimize(neg, (t0 - lo) / span, method="L-BFGS-B", bounds=[(0.0, 1.0)] * exp.ndim)
            if -float(r.fun) > best_ll:
                best_ll, best = -float(r.fun), lo + np.clip(r.x, 0.0, 1.0) * span
    return np.asarray(best, dtype=float)


def cross_tail_p(model: JointModel, posterior_of: str, measurement_of: str, draws: np.ndarray) -> float:
    """Two-sided posterior-predictive tail probability of experiment ``measurement_of``'s measured value at
    ``draws`` (experiment ``posterior_of``'s own posterior, in the joint parameter order), given
    ``posterior_of``'s measured value through the errors they share (item 3 of the module doc; there the joint
    model's Gaussian, an own half-normal discrepancy at its mixture variance as in the joint likelihood).
    BayescalError naming both when it is not a number."""
    if model.shares(posterior_of, measurement_of):
        from scipy.special import ndtr

        mean, var = model.given(draws, measurement_of, posterior_of)
        below = float(np.mean(ndtr((model.y[model.keys.index(measurement_of)] - mean) / np.sqrt(var))))
    else:
        view = model.single_view(measurement_of)
        th = model.member_theta(measurement_of, draws)
        below = float(np.mean(view.rate_cdf(view.measurement.rate_kg_s, *view.rate(th))))
    if not np.isfinite(below):
        raise BayescalError(f"cross check: the tail probability of {measurement_of}'s measurement under "
                            f"{posterior_of}'s own posterior is not a number (P(y_rep <= y) = {below}): a draw or "
                            f"a prediction of {measurement_of} at {posterior_of}'s draws is NaN")
    return 2.0 * min(below, 1.0 - below)


def _off(keys: list[str], z: np.ndarray, what: str = "") -> list[str]:
    return [f"{k} is {v:+.1f} sd off{what}" for k, v in zip(keys, z) if abs(v) > REACH_Z]


def _by_key(keys: list[str], values: np.ndarray) -> dict[str, float]:
    return {k: float(v) for k, v in zip(keys, values)}


def joint_checks(model: JointModel, draws: np.ndarray, own_draws: dict[str, np.ndarray] | None = None,
                 seed: int = 0) -> dict:
    """The three checks of the module doc as one JSON-able document, with the lines `bayescal fit` logs.
    ``draws``: the joint posterior's, in the joint parameter order; ``own_draws``: each experiment's own
    posterior's, in that experiment's own order (as its own fit samples them; put into the joint order here)."""
    from scipy.stats import chi2 as chi2_dist

    per = {}
    for k in model.keys:
        c = prior_data_check(model.single_view(k), model.member_theta(k, draws), seed=seed)
        per[k] = {"prior_predictive_tail_p": c.tail_p, "conflict": c.conflict, "closest_z": c.closest_z,
                  "reproduces": c.reproduces}
    best = best_joint_set(model, draws)
    z, z_given, chi2, _ = (a[0] for a in model.residuals(best[None, :]))
    chi2_p = float(chi2_dist.sf(chi2, len(model.keys)))
    reproduces = bool(np.all(np.abs(z) <= REACH_Z) and np.all(np.abs(z_given) <= REACH_Z))
    lines = [f"joint check: the best joint parameter set {', '.join(f'{n}={v:.4g}' for n, v in zip(model.experiment.names, best))} "
             f"gives standardized residuals {', '.join(f'{k} {v:+.2f}' for k, v in zip(model.keys, z))} "
             f"(chi-square {chi2:.2f} over {len(model.keys)} measurements; reproduced within {REACH_Z:g})"]
    if model.config.shared:
        lines.append(f"joint check: with the shared errors, each measurement given the others: standardized "
                     f"residuals {', '.join(f'{k} {v:+.2f}' for k, v in zip(model.keys, z_given))} (chi-square "
                     f"{chi2:.3g} on {len(model.keys)} dof, upper-tail p = {chi2_p:.2g}; reproduced within "
                     f"{REACH_Z:g})")
    if not reproduces:
        lines.append(f"warning: no one parameter set reproduces every experiment: at the best joint set "
                     f"{', '.join(_off(model.keys, z) + _off(model.keys, z_given, ' given the others'))}")
    cross = []
    for ki in model.keys:
        if own_draws is None or ki not in own_draws:
            continue
        th = model.joint_theta(ki, own_draws[ki])
        for kj in model.keys:
            if kj == ki:
                continue
            p = cross_tail_p(model, ki, kj, th)
            shared = model.shares(ki, kj)
            given = f" given {ki}'s measured value (a shared error)" if shared else ""
            cross.append({"posterior_of": ki, "measurement_of": kj, "tail_p": p, "conflict": p < CONFLICT_P,
                          "conditioned_on_measurement_of": ki if shared else None})
            lines.append(f"cross check: {kj}'s measurement under {ki}'s own posterior{given}: tail probability "
                         f"p = {p:.3g} (conflict below {CONFLICT_P:g})")
            if p < CONFLICT_P:
                lines.append(f"warning: experiment conflict: {ki}'s own posterior hardly ever gives {kj}'s measured "
                             f"value (p = {p:.2g})")
    for k, c in per.items():
        if c["conflict"]:
            lines.append(f"warning: prior-data conflict in {k}: p = {c['prior_predictive_tail_p']:.2g}")
    return {"per_experiment": per, "best_joint_set": {"theta": best.tolist(), "names": model.experiment.names,
                                                       "z": _by_key(model.keys, z),
                                                       "z_given_others": _by_key(model.keys, z_given),
                                                       "chi2": float(chi2), "chi2_upper_tail_p": chi2_p,
                                                       "n_measurements": len(model.keys),
                                                       "reproduces_all": reproduces},
            "cross": cross, "conflict": (not reproduces) or any(c["conflict"] for c in cross),
            "thresholds": {"reach_z": REACH_Z, "conflict_p": CONFLICT_P}, "lines": lines}
