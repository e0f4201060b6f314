"""Validation of the whole chain: runs of the fine model (the procedure the measurement was taken with) at
posterior members that trained nothing, against the chain's corrected prediction f(theta) mu(theta) with its
full sd.

``bayescal validate`` (:mod:`bayescal.diagnostics.validate`) reruns the *design* model and compares it with
the design model's Gaussian process: an emulator check, in which the correction f cancels. This module checks
the chain the likelihood actually uses, design-model GP times correction, against an independent run of what
that product claims to predict. The runs themselves belong to whoever owns the fine model (for the shipped
calibration, ``python -m studies.fidelity chain-series`` / ``chain-check``, docs/calibration.md); this module
picks the members and judges the runs.

Members (:func:`pick_chain_members`). ``k`` >= MIN_MEMBERS posterior members along the ridge: the quantiles
``linspace(MEMBER_QUANTILES[0], MEMBER_QUANTILES[1], k)`` of one parameter ``along`` (its marginal posterior),
each with the other parameters of the draw inside the HPD_MASS highest-density region (as
``bayescal validate`` picks from) whose ``along`` value is nearest that quantile. A draw within
PAIR_DISTANCE_MIN of a paired run's point is rejected and the next-nearest taken (recorded as ``rejected``):
there the ratio model is its own training pair, and a run would check little. The distance is Euclidean in
the unit box of the parameters the ratio model depends on (``[correction] over``; all parameters without
``over``): a pair informs the ratio at any value of the others, which move it not at all in the model.

Comparison (:func:`chain_check`). Each run (rate W +- se on the measurement's scale, se its seed scatter)
is treated as a measurement of the chain's prediction: z = (W - f mu) / sqrt(var), var from the likelihood's
one home (:func:`bayescal.inference.likelihood.total_variance`) with the run's se in the measurement's place:
se^2 + (f sigma_GP)^2 + (s_f f mu)^2 [+ (sigma_delta f mu)^2 with a ``[discrepancy]``], s_f the correction's
relative sd at theta (for a ratio model the ratio's latent band and the constant factor's sd in quadrature,
:meth:`bayescal.emulator.correction.RatioCorrection.predict`). The members are independent runs, but the GP's
and the ratio model's errors at nearby members are correlated; the verdict treats the z's as independent
(conservative for the |z| bound, approximate for the chi-square).

Verdict (:func:`chain_verdict`), which can fail either way: **consistent** when every |z| <= HELD_OUT_Z_MAX
(the ratio model's held-out threshold, :data:`bayescal.emulator.correction.HELD_OUT_Z_MAX`: 2.5) and the
chi-square sum z^2 on n dof is inside its two-sided CHI2_ALPHA acceptance region (too large: the chain is off
or its sd too small; too small: its sd too large). For an exactly right chain with n independent members it
fails about 1 - 0.988^n (1 - CHI2_ALPHA), 8 % at n = 3; a chain 5 % off with 1-2 % sd fails nearly always
(tests/calibration/test_bayescal_chain.py). Judged only with MIN_MEMBERS runs or more.

What it is conditional on: whatever the runs share with the chain. Runs of the pairs' own fine model at a
smaller scale than the measurement (3 mm grains for the paper's 1 mm) reach the measurement's scale only
through the correction's constant factor; its mean then cancels and it is not checked (its own check is
elsewhere), while its sd stays in var as the likelihood carries it (conservative by that much).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from bayescal.errors import BayescalError

MIN_MEMBERS = 3  # fewest members a chain validation picks and judges
MEMBER_QUANTILES = (0.1, 0.9)  # the members' quantiles of `along` span this range, evenly
PAIR_DISTANCE_MIN = 0.1  # a member nearer a pair point than this (unit box of the ratio's parameters) is rejected
CHI2_ALPHA = 0.05  # two-sided level of the chi-square of the members' z


def pair_points(experiment: Any) -> tuple[np.ndarray, list[str], list[int]]:
    """(pair points (n, d) in physical units, their labels, the parameter indices the distance is taken
    over) of the experiment's paired runs; (empty, [], all) for a constant correction."""
    c = experiment.correction
    over = list(getattr(c, "over", None) or experiment.names)
    idx = [experiment.names.index(n) for n in over]
    pairs = getattr(c, "paired", None)
    if pairs is None:
        return np.zeros((0, experiment.ndim)), [], idx
    labels = list(pairs.groups) if pairs.groups is not None else [f"pair {i + 1}" for i in range(pairs.n)]
    return np.array(pairs.theta, dtype=float), labels, idx


def distance_to_pairs(experiment: Any, theta: np.ndarray) -> tuple[np.ndarray, list[str | None]]:
    """Each row's distance to its nearest pair point (unit box of the ratio's parameters, module doc) and
    that pair's label (inf and None without pairs)."""
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    points, labels, idx = pair_points(experiment)
    if not labels:
        return np.full(theta.shape[0], np.inf), [None] * theta.shape[0]
    d = np.linalg.norm(experiment.to_unit(theta)[:, None, idx] - experiment.to_unit(points)[None, :, idx], axis=2)
    near = np.argmin(d, axis=1)
    return d[np.arange(theta.shape[0]), near], [labels[j] for j in near]


def check_member_request(experiment: Any, k: int, along: str) -> None:
    """The one-line errors of a member request, before any compute."""
    if k < MIN_MEMBERS:
        raise BayescalError(f"--k must be >= {MIN_MEMBERS} (got {k}): the verdict needs that many members")
    if along not in experiment.names:
        raise BayescalError(f"--along {along!r} is not a parameter of the experiment; use one of "
                            f"{', '.join(experiment.names)}")


def pick_chain_members(bundle: Any, k: int, along: str) -> list[dict]:
    """k posterior members along ``along``, none within PAIR_DISTANCE_MIN of a pair point (module doc); per
    member its quantile, the target value, its parameters, its distance to the nearest pair and the draws
    rejected for being near one (count, nearest pair, the first such draw's parameters)."""
    from bayescal.campaign.selection import hpd_mask
    from bayescal.diagnostics.validate import HPD_MASS

    exp = bundle.experiment
    check_member_request(exp, k, along)
    j = exp.names.index(along)
    draws = bundle.draws[hpd_mask(bundle.lp, HPD_MASS)]
    dist, near = distance_to_pairs(exp, draws)
    members, taken = [], set()
    for q in np.linspace(*MEMBER_QUANTILES, k):
        target = float(np.quantile(bundle.draws[:, j], q))
        order = np.argsort(np.abs(draws[:, j] - target), kind="stable")
        ok = [i for i in order if dist[i] >= PAIR_DISTANCE_MIN and i not in taken]
        if not ok:
            raise BayescalError(f"no draw of the posterior's {HPD_MASS:.0%} region lies {PAIR_DISTANCE_MIN:g} or "
                                f"more from every pair point near {along} = {target:.4g}; ask for fewer members")
        i = int(ok[0])
        taken.add(i)
        rejected = [r for r in order[:list(order).index(i)] if dist[r] < PAIR_DISTANCE_MIN]
        members.append({"quantile": float(q), "along": along, "target": target,
                        "params": dict(zip(exp.names, map(float, draws[i]))),
                        "distance_to_pair": float(dist[i]), "nearest_pair": near[i],
                        "rejected": {"n": len(rejected), "pairs": sorted({near[r] for r in rejected}),
                                     "first": None if not rejected else
                                     dict(zip(exp.names, map(float, draws[rejected[0]])))}})
    return members


def chain_check(model: Any, theta: Any, rate_kg_s: Any, stderr_kg_s: Any, labels: list[str]) -> dict:
    """Each run against the chain's prediction and the verdict (module doc). ``model``: the posterior's
    :class:`bayescal.inference.likelihood.PosteriorModel`; ``theta`` (n, d) the runs' parameters;
    ``rate_kg_s`` / ``stderr_kg_s`` their rates and seed scatter on the measurement's scale (nan: not run
    yet, listed and not judged)."""
    from bayescal.inference.likelihood import correction_at, corrected_rate, total_variance

    exp = model.experiment
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    rate, se = np.asarray(rate_kg_s, dtype=float), np.asarray(stderr_kg_s, dtype=float)
    if not (theta.shape[0] == rate.size == se.size == len(labels)):
        raise ValueError(f"chain_check: {theta.shape[0]} parameter rows, {rate.size} rates, {se.size} standard "
                         f"errors and {len(labels)} labels; give one of each per member")
    mu, sd_gp = model.rate_model.predict(theta, return_std=True)
    f, s_f = correction_at(model.correction, theta)
    pred, pred_sd = corrected_rate(mu, sd_gp, f, s_f)
    dist, near = distance_to_pairs(exp, theta)
    rows = []
    for i, label in enumerate(labels):
        run = bool(np.isfinite(rate[i]) and np.isfinite(se[i]))
        # the run in the measurement's place: its seed scatter is the sigma total_variance starts from
        spread = replace(model.measurement, sigma_kg_s=float(se[i]) if run else 0.0, sigma_is="mean")
        sd_tot = float(np.sqrt(total_variance(spread, model.discrepancy, pred[i], pred_sd[i])))
        rows.append({"label": label, "params": dict(zip(exp.names, map(float, theta[i]))),
                     "predicted_kg_s": float(pred[i]), "predicted_sd_kg_s": float(pred_sd[i]),
                     "gp_sd_kg_s": float(f[i] * sd_gp[i]), "correction_relative_sd": float(s_f[i]),
                     "correction_factor": float(f[i]), "run_rate_kg_s": float(rate[i]) if run else None,
                     "run_stderr_kg_s": float(se[i]) if run else None, "total_sd_kg_s": sd_tot if run else None,
                     "z": (float(rate[i]) - float(pred[i])) / sd_tot if run else None,
                     "distance_to_pair": float(dist[i]), "nearest_pair": near[i],
                     "judged": run and bool(dist[i] >= PAIR_DISTANCE_MIN)})
    return {"rows": rows, "verdict": chain_verdict([r["z"] for r in rows if r["judged"]],
                                                   n_pending=sum(r["run_rate_kg_s"] is None for r in rows),
                                                   n_at_pairs=sum(r["run_rate_kg_s"] is not None and not r["judged"]
                                                                  for r in rows))}


def chain_verdict(z: Any, n_pending: int = 0, n_at_pairs: int = 0) -> dict:
    """The whole chain's verdict from the judged members' z (module doc)."""
    from scipy import stats

    from bayescal.emulator.correction import HELD_OUT_Z_MAX

    z = np.asarray(z, dtype=float)
    n = int(z.size)
    out: dict[str, Any] = {"question": "does the whole chain (design-model GP x correction) predict the fine "
                                       "model's runs?", "n_members": n, "n_pending": n_pending,
                           "n_at_pair_points": n_at_pairs, "z_max": HELD_OUT_Z_MAX, "chi2_alpha": CHI2_ALPHA,
                           "min_members": MIN_MEMBERS, "pair_distance_min": PAIR_DISTANCE_MIN}
    if n < MIN_MEMBERS or n_pending:
        out.update(consistent=None, verdict=f"not judged: {n} member(s) run and judged, {n_pending} pending "
                                            f"(all of at least {MIN_MEMBERS} needed)")
        return out
    chi2 = float(np.sum(z * z))
    p_two = float(min(1.0, 2.0 * min(stats.chi2.sf(chi2, n), stats.chi2.cdf(chi2, n))))
    why = []
    beyond = [f"{v:+.2f}" for v in z if abs(v) > HELD_OUT_Z_MAX]
    if beyond:
        why.append(f"|z| > {HELD_OUT_Z_MAX:g} at {len(beyond)} of {n} members ({', '.join(beyond)})")
    if p_two < CHI2_ALPHA:
        side = "too large: the chain is off or its sd too small" if chi2 > n else "too small: its sd too large"
        why.append(f"chi-square {chi2:.2f} on {n} dof {side} (two-sided p {p_two:.2g} < {CHI2_ALPHA:g})")
    out.update(chi2=chi2, dof=n, chi2_p_two_sided=p_two, max_abs_z=float(np.max(np.abs(z))), mean_z=float(z.mean()),
               consistent=not why, verdict="consistent" if not why else "NOT consistent: " + "; ".join(why))
    return out


def chain_text(result: dict, names: list[str]) -> str:
    """The members' table and the verdict in Markdown."""
    def num(v, fmt):
        return "-" if v is None else format(v, fmt)

    head = ["member", *names, "chain f mu (kg/s)", "run (kg/s)", "total sd (kg/s)", "z", "nearest pair"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in result["rows"]:
        lines.append("| " + " | ".join([
            r["label"], *[f"{r['params'][n]:.4g}" for n in names],
            f"{r['predicted_kg_s']:.4f} ± {r['predicted_sd_kg_s']:.4f}",
            "-" if r["run_rate_kg_s"] is None else f"{r['run_rate_kg_s']:.4f} ± {r['run_stderr_kg_s']:.4f}",
            num(r["total_sd_kg_s"], ".4f"), num(r["z"], "+.2f"),
            f"{r['nearest_pair'] or '-'} at {r['distance_to_pair']:.2f}" + ("" if r["judged"] or r["z"] is None
                                                                           else " (too near: not judged)")]) + " |")
    v = result["verdict"]
    lines += ["", f"Whole-chain check: **{v['verdict']}** (every |z| ≤ {v['z_max']:g} and the chi-square of the z "
              f"inside its two-sided {v['chi2_alpha']:g} region; at least {v['min_members']} members, none within "
              f"{v['pair_distance_min']:g} of a pair point)."
              + ("" if v.get("chi2") is None else f" Chi-square {v['chi2']:.2f} on {v['dof']} dof, two-sided p "
                 f"{v['chi2_p_two_sided']:.2g}; largest |z| {v['max_abs_z']:.2f}."),
              "", "z = (run − f mu) / sqrt(se_run² + (f σ_GP)² + (s_f f mu)²) [+ discrepancy], the likelihood's "
              "total variance with the run's seed scatter in the measurement's place."]
    return "\n".join(lines)
