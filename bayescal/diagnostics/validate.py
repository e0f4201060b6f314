"""``bayescal validate``: rerun the simulator at K posterior members that differ as much as the posterior
allows, at M prior-box points far outside the posterior's region, and at the paper's own parameter sets, and
give two separate verdicts.

Points. The posterior picks are :func:`bayescal.campaign.selection.spread_picks` of the draws inside the 95 %
highest-density region (max-min spread in the unit box, starting at both ends of the ridge). The outside
picks (``--k-outside M``, default 3) are drawn from a seeded uniform sample of the prior box, kept where the
posterior density (recomputed with the same likelihood, :class:`bayescal.inference.likelihood.PosteriorModel`) is
below the 95 % region's threshold and the surrogate's corrected rate lies OUTSIDE_SIGMAS = 3 sd or more
from the measurement (sd as in the likelihood), and spread with the same max-min picker (both ends of the
kept set's longest axis first: for a ridge, rates above and below the measured one): where the surrogate
says the rate is NOT the measured one. The reference sets
(``[references.*]`` of the experiment; a parameter a set does not give takes the DEM model's own value)
come last. All go into a campaign store of their own, ``DIR/validation.sqlite``, made from the same
experiment, and are run by the same runner as ``bayescal design`` (process pool or Dask, resumable:
rerunning the command finishes the pending runs and never redoes a done one; another request in the same
folder is refused).

Per point: the corrected surrogate prediction f mu_GP +- f sigma_GP, the corrected simulator rate f W (mean
of the replicates, with its standard error from their scatter, or the run's own batch-means error for a
single run), and (f, s_f: the likelihood's correction at the point's parameters, the constant ``[correction]``
factor or the paired runs' ratio model, :func:`bayescal.inference.likelihood.correction_at`)

* the surrogate's z-score z = (f W - f mu_GP) / sqrt((f sigma_GP)^2 + (f sigma_DEM)^2), where sigma_DEM is
  the larger of the standard error above and the run-to-run scatter the surrogate's white-noise term
  estimates, over sqrt(n runs) (both estimate how far the runs' mean lies from the mean rate the GP
  predicts; adding them would count the within-run part twice). The factor f cancels.
* whether f W lies in the measured band y +- 2 sigma_tot, sigma_tot^2 = sigma_meas^2 + (s_f f W)^2 +
  (f se)^2 [+ (sigma_delta f W)^2 with a ``[discrepancy]``], the likelihood's own variance
  (:func:`bayescal.inference.likelihood.total_variance`) with the simulator's standard error in place of the
  GP term (the simulator replaced the surrogate).

Verdict (a), the emulator check, "does the DEM confirm the surrogate", uses the z-scores at ALL rerun
points (posterior,
outside and reference): if the surrogate is right they are roughly standard normal, so a share of |z| <=
Z_LIMIT far below the expected 95.4 % (one-sided binomial p < SHARE_ALPHA) fails it, and so does a
systematic offset: |mean z| > OFFSET_SE standard errors (sd / sqrt(n)), or a two-sided sign test on how
many points have the DEM above the surrogate with p < SIGN_ALPHA (robust to one outlier hiding an offset).
For an exactly right surrogate with 6-24 independent points this fails 8-13 % of the time (simulated);
in the tests a simulator 5 % above the one the surrogate was trained on fails it (mean z +3.5, 8 of 8
points above) while all its posterior members still pass the band check (b).

Verdict (b), "does each posterior point reproduce the measurement", is the band check above for the
posterior members only; the outside points are expected NOT to reproduce it and are reported beside it.

Both rerun the simulator the surrogate was trained on, so (a) checks the emulator only: the correction f
multiplies the DEM and the surrogate alike and cancels, and (b) takes f on trust. The check of the whole
chain, f(theta) mu(theta) against runs of the fine model the correction stands for, is
:mod:`bayescal.diagnostics.chain` (for the shipped calibration ``python -m studies.fidelity chain-check``).

Written to DIR: ``validation.json``, ``validation.csv``, ``validation.md`` and the figure
``validation.png`` / ``.pdf``.

"Rate" above is the experiment's measured quantity (the campaign store's rate columns hold each run's value of
it): the texts name it and its unit by :func:`bayescal.experiment.observables.quantity_words` (a heap angle in
deg), validation.json's ``measurement`` records ``quantity`` / ``label`` / ``unit``; the keys keep their
``rate`` / ``_kg_s`` names.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dem import atomic

from bayescal.errors import BayescalError
from bayescal.experiment.observables import RATE_WORDS, QuantityWords

BAND_SIGMAS = 2.0  # verdict (b): a point reproduces the measurement when |f W - y| <= BAND_SIGMAS sigma_tot
Z_LIMIT = 2.0  # verdict (a): a point agrees with the surrogate when |z| <= Z_LIMIT
Z_SHARE_EXPECTED = math.erf(Z_LIMIT / math.sqrt(2.0))  # P(|z| <= Z_LIMIT) for a right surrogate: 0.954
SHARE_ALPHA = 0.05  # the share is too low when P(this few or fewer | n, Z_SHARE_EXPECTED) < SHARE_ALPHA
OFFSET_SE = 2.0  # systematic offset when |mean z| > OFFSET_SE * sd(z) / sqrt(n)
SIGN_ALPHA = 0.05  # ... or when the sign test (DEM above / below the surrogate) gives p < SIGN_ALPHA
K_OUTSIDE = 3  # default number of prior-box points outside the posterior's region
OUTSIDE_CANDIDATES = 20_000  # uniform prior-box sample the outside points are picked from
OUTSIDE_SEED = 20_261_213
OUTSIDE_SIGMAS = 3.0  # ... where the surrogate's corrected rate is this many sd (likelihood's) from the measurement
HPD_MASS = 0.95
EMULATOR_ONLY = ("(a) is an emulator check: the simulator rerun is the one the surrogate was trained on, so the "
                 "correction f cancels. The whole chain (f x surrogate against runs of the fine model) is checked "
                 "by bayescal.diagnostics.chain (shipped calibration: `python -m studies.fidelity chain-check`, "
                 "docs/calibration.md).")


def pick_posterior_members(bundle: Any, k: int, hpd: float = HPD_MASS) -> np.ndarray:
    """k spread-out posterior draws (physical units, (k, d)) from inside the `hpd` highest-density region."""
    from bayescal.campaign.selection import hpd_mask, spread_picks

    inside = hpd_mask(bundle.lp, hpd)
    draws = bundle.draws[inside]
    idx = spread_picks(bundle.experiment.to_unit(draws), k)
    return draws[idx]


def posterior_model(bundle: Any) -> Any:
    """The posterior's log density as `bayescal fit` sampled it: the stored experiment, the rate surrogate
    and the observables' surrogates saved beside the posterior (a one-line BayescalError if one is missing)."""
    from bayescal.inference.likelihood import PosteriorModel
    from bayescal.inference.posterior import observable_surrogate_path
    from bayescal.emulator.surrogate import RateSurrogate, SurrogateError

    models = {}
    for spec in bundle.experiment.observables:
        path = observable_surrogate_path(bundle.path, spec.name)
        try:
            models[spec.name] = RateSurrogate.load(path)
        except (SurrogateError, OSError) as e:
            raise BayescalError(f"observable {spec.name}: {e} (written beside the posterior by `bayescal fit`)") \
                from None
    return PosteriorModel(bundle.experiment, bundle.surrogate, observable_models=models)


def hpd_threshold(bundle: Any, model: Any, hpd: float = HPD_MASS) -> float:
    """Log density at the edge of the `hpd` region, from the posterior draws re-evaluated with ``model``
    (so points judged with the same model are compared on the same scale)."""
    lp = model.log_prob(bundle.draws)
    return float(np.quantile(lp[np.isfinite(lp)], 1.0 - hpd))


def pick_outside_points(bundle: Any, m: int, hpd: float = HPD_MASS, n_candidates: int = OUTSIDE_CANDIDATES,
                        seed: int = OUTSIDE_SEED, model: Any = None) -> np.ndarray:
    """m prior-box points (physical units, (m, d)) outside the `hpd` region where the surrogate puts the
    corrected rate at least OUTSIDE_SIGMAS sd from the measurement, spread by max-min distance (see
    module doc)."""
    from bayescal.campaign.selection import spread_picks

    exp = bundle.experiment
    model = model or posterior_model(bundle)
    thr = hpd_threshold(bundle, model, hpd)
    rng = np.random.default_rng(seed)
    cand = exp.to_physical(rng.random((n_candidates, exp.ndim)))
    lp = model.log_prob(cand)
    rate, rate_sd = model.rate(cand)
    miss = np.abs(rate - model.measurement.rate_kg_s) / np.sqrt(model.total_variance(rate, rate_sd))
    far = np.isfinite(lp) & (lp < thr) & (miss >= OUTSIDE_SIGMAS)
    if far.sum() < m:
        raise BayescalError(f"only {int(far.sum())} of {n_candidates} prior-box points lie outside the posterior's "
                            f"{hpd:.0%} region with the surrogate's {exp.measurement.words.label} {OUTSIDE_SIGMAS:g} "
                            "sd or more from the "
                            f"measurement; ask for --k-outside {int(far.sum())} or fewer")
    return cand[far][spread_picks(exp.to_unit(cand[far]), m)]


def reference_points(experiment: Any) -> tuple[list[dict[str, float]], list[str], list[str]]:
    """The experiment's reference sets as full parameter sets: (params, labels, notes on filled values)."""
    from dem.config import config_from_dict

    base = config_from_dict(experiment.dem_model) if experiment.dem_model is not None else None
    params, labels, notes = [], [], []
    for ref in experiment.references:
        values = {}
        for p in experiment.parameters:
            if p.name in ref.values:
                values[p.name] = float(ref.values[p.name])
            elif base is not None:
                table, _, key = p.dem_field.partition(".")
                values[p.name] = float(getattr(getattr(base, table), key))
                notes.append(f"{ref.label}: {p.name} not given, the DEM model's {p.dem_field} = {values[p.name]:g}")
            else:
                raise BayescalError(f"reference {ref.key} gives no {p.name} and there is no DEM model to take it from")
        unit = experiment.to_unit(np.array([values[n] for n in experiment.names]))
        if np.any(unit < 0) or np.any(unit > 1):
            notes.append(f"{ref.label}: outside the parameter box, not run")
            continue
        params.append(values)
        labels.append(ref.label)
    return params, labels, notes


def _point_rows(store: Any) -> dict[int, list]:
    by_point: dict[int, list] = {}
    for r in store.runs():
        by_point.setdefault(r.point_index, []).append(r)
    return by_point


def _run_scatter(surrogate: Any, theta: np.ndarray) -> float:
    """Run-to-run sd (model units) the surrogate's white-noise term gives at theta (0 if it has none)."""
    try:
        _, sd = surrogate.predict(theta, return_std=True)
        _, sd_n = surrogate.predict(theta, return_std=True, include_noise=True)
    except TypeError:
        return 0.0
    return float(math.sqrt(max(float(sd_n[0]) ** 2 - float(sd[0]) ** 2, 0.0)))


def _binom_cdf(k: int, n: int, p: float) -> float:
    from scipy.stats import binom

    return float(binom.cdf(k, n, p))


def _sign_p(n_above: int, n: int) -> float:
    """Two-sided sign-test p of n_above of n (exact binomial, p = 1/2)."""
    from scipy.stats import binomtest

    return float(binomtest(n_above, n, 0.5).pvalue) if n else 1.0


def surrogate_verdict(z: Any, diffs_kg_s: Any = None, kinds: Any = None) -> dict:
    """Verdict (a), "does the DEM confirm the surrogate", from the z-scores of every rerun point (module
    doc); ``diffs_kg_s`` (DEM - surrogate, corrected) and ``kinds`` only add numbers to the record."""
    z = np.asarray([v for v in (z if z is not None else []) if v is not None], dtype=float)
    n = int(z.size)
    out: dict[str, Any] = {"question": "does the DEM confirm the surrogate?", "check": "emulator", "n_points": n,
                           "z_limit": Z_LIMIT, "expected_share_within": Z_SHARE_EXPECTED,
                           "share_alpha": SHARE_ALPHA, "offset_se_limit": OFFSET_SE, "sign_alpha": SIGN_ALPHA}
    if kinds is not None:
        out["points_by_kind"] = {k: int(sum(1 for x in kinds if x == k)) for k in dict.fromkeys(kinds)}
    if n == 0:
        out.update(confirmed=None, verdict="not judged: no rerun point has a simulator result yet")
        return out
    n_within = int(np.sum(np.abs(z) <= Z_LIMIT))
    share_p = _binom_cdf(n_within, n, Z_SHARE_EXPECTED)
    mean = float(np.mean(z))
    se = float(np.std(z, ddof=1) / math.sqrt(n)) if n > 1 else None
    n_above, n_nonzero = int(np.sum(z > 0)), int(np.sum(z != 0))
    sign_p = _sign_p(n_above, n_nonzero)
    share_low = share_p < SHARE_ALPHA
    off_mean = se is not None and abs(mean) > OFFSET_SE * se
    off_sign = sign_p < SIGN_ALPHA
    out.update(n_within=n_within, share_within=n_within / n, share_p_value=share_p, share_too_low=bool(share_low),
               mean_z=mean, mean_z_se=se, sd_z=float(np.std(z, ddof=1)) if n > 1 else None,
               offset_by_mean=bool(off_mean), n_dem_above=n_above, sign_p_value=sign_p,
               offset_by_sign=bool(off_sign), offset=bool(off_mean or off_sign),
               max_abs_z=float(np.max(np.abs(z))))
    if diffs_kg_s is not None:
        d = np.asarray([v for v in diffs_kg_s if v is not None], dtype=float)
        if d.size:
            out["mean_difference_kg_s"] = float(d.mean())
            out["mean_difference_se_kg_s"] = float(d.std(ddof=1) / math.sqrt(d.size)) if d.size > 1 else None
    direction = "above" if (mean > 0 if off_mean or not off_sign else 2 * n_above > n_nonzero) else "below"
    why = []
    if share_low:
        why.append(f"only {n_within} of {n} points within |z| <= {Z_LIMIT:g} ({n_within / n:.0%}; "
                   f"{Z_SHARE_EXPECTED:.1%} expected, binomial p = {share_p:.2g} < {SHARE_ALPHA:g})")
    offset = []
    if off_mean:
        offset.append(f"mean z {mean:+.2f} ± {se:.2f} (s.e.) is beyond ± {OFFSET_SE:g} s.e.")
    if off_sign:
        count = n_above if direction == "above" else n_nonzero - n_above
        offset.append(f"the DEM is {direction} it at {count} of {n_nonzero} points (sign test p = {sign_p:.2g} "
                      f"< {SIGN_ALPHA:g})")
    if offset:
        why.append(f"systematic offset, the DEM {direction} the surrogate: " + " and ".join(offset))
    out["confirmed"] = not why
    out["verdict"] = "confirmed" if not why else "not confirmed: " + "; ".join(why)
    return out


def measurement_verdict(rows: list[dict]) -> dict:
    """Verdict (b), "does each posterior point reproduce the measurement": the band check for the
    posterior members; the outside points' band results are given beside it (expected: not in the band)."""
    post = [r for r in rows if r["kind"] == "posterior" and r["inside_band"] is not None]
    outs = [r for r in rows if r["kind"] == "outside" and r["inside_band"] is not None]
    n_in = sum(bool(r["inside_band"]) for r in post)
    missed = [r["label"] for r in post if not r["inside_band"]]
    out = {"question": "does each posterior point reproduce the measurement?", "band_sigmas": BAND_SIGMAS,
           "n_points": len(post), "n_inside": n_in, "share_inside": n_in / len(post) if post else None,
           "not_reproduced": missed, "n_outside_points": len(outs),
           "outside_points_inside_band": [r["label"] for r in outs if r["inside_band"]]}
    if not post:
        out.update(reproduced=None, verdict="not judged: no posterior member has a simulator result yet")
    elif not missed:
        out.update(reproduced=True, verdict="reproduced")
    else:
        out.update(reproduced=False, verdict=f"not reproduced at {', '.join(missed)}")
    return out


def summarise(store: Any, bundle: Any, model: Any = None) -> dict:
    """The validation table and both verdicts from the store's runs and the posterior (see module doc)."""
    from bayescal.emulator.correction import correction_for, correction_record
    from bayescal.inference.likelihood import correction_at, corrected_rate, total_variance

    exp = bundle.experiment
    y, sig = exp.measurement.rate_kg_s, exp.measurement.sigma_eff_kg_s
    w = exp.measurement.words
    origins = store.point_origins()
    if model is None:
        try:
            model = posterior_model(bundle)
        except BayescalError:
            model = None
    # the likelihood's correction: the constant factor, or the paired runs' ratio model, taken at each point
    correction = model.correction if model is not None else correction_for(exp)
    per_theta = hasattr(correction, "predict")
    thr = hpd_threshold(bundle, model) if model is not None else None
    rows = []
    for i, runs in sorted(_point_rows(store).items()):
        params = runs[0].params
        theta = np.array([[params[n] for n in exp.names]])
        f, s_f = (float(v[0]) for v in correction_at(correction, theta))
        mu, sd = bundle.surrogate.predict(theta, return_std=True)
        mu, sd = float(mu[0]), float(sd[0])
        done = [r.rate_kg_s for r in runs if r.status == "done"]
        rate = se = z = z_sd = scatter = None
        inside = None
        if done:
            rate = float(np.mean(done))
            if len(done) > 1:
                se = float(np.std(done, ddof=1) / math.sqrt(len(done)))
            else:
                own = [r.rate_stderr_kg_s for r in runs if r.status == "done"]
                se = float(own[0]) if own and own[0] is not None else 0.0
            corrected, corrected_sd = corrected_rate(rate, se, f, s_f)
            tot = math.sqrt(float(total_variance(exp.measurement, exp.discrepancy, corrected, corrected_sd)))
            inside = bool(abs(float(corrected) - y) <= BAND_SIGMAS * tot)
            scatter = max(se, _run_scatter(bundle.surrogate, theta) / math.sqrt(len(done)))
            z_sd = math.sqrt(sd ** 2 + scatter ** 2)
            z = (rate - mu) / z_sd if z_sd > 0 else None
        lp = float(model.log_prob(theta)[0]) if model is not None else None
        o = origins.get(i, {})
        kind = o.get("origin") if o.get("origin") in ("reference", "outside") else "posterior"
        rows.append({"point": i, "label": o.get("label", f"point {i}"), "kind": kind,
                     "params": params, "surrogate_mean_kg_s": float(f * mu), "surrogate_sd_kg_s": float(f * sd),
                     "dem_rate_kg_s": None if rate is None else float(f * rate),
                     "dem_stderr_kg_s": None if se is None else float(f * se),
                     "dem_scatter_kg_s": None if scatter is None else float(f * scatter),
                     "z": z, "z_sd_kg_s": None if z_sd is None else float(f * z_sd),
                     "n_runs": len(done), "n_failed": sum(r.status == "failed" for r in runs),
                     "log_posterior": lp if lp is None or math.isfinite(lp) else None,
                     "in_hpd": None if lp is None else bool(lp >= thr),
                     "inside_band": inside,
                     # the factor at this point, where it depends on the parameters (the constant one is below)
                     **({"correction_factor": f, "correction_sigma": s_f} if per_theta else {})})
    ran = [r for r in rows if r["z"] is not None]
    err = np.array([r["surrogate_mean_kg_s"] - r["dem_rate_kg_s"] for r in ran])
    sur_v = surrogate_verdict([r["z"] for r in ran], [-e for e in err], [r["kind"] for r in ran])
    meas_v = measurement_verdict(rows)
    return {
        "rows": rows,
        # rate_kg_s / sigma_kg_s and every row's *_kg_s hold the measured quantity in `unit` (deg for a heap angle)
        "measurement": {"rate_kg_s": y, "sigma_kg_s": sig, "band_sigmas": BAND_SIGMAS,
                        "quantity": exp.measurement.quantity, "label": w.label, "unit": w.unit},
        "correction": correction_record(correction),
        "hpd_mass": HPD_MASS,
        "hpd_log_posterior_threshold": thr,
        "surrogate_check": sur_v,
        "surrogate_check_scope": EMULATOR_ONLY,
        "measurement_check": meas_v,
        "share_inside": meas_v["share_inside"],
        "n_posterior_points_run": meas_v["n_points"],
        "surrogate_rmse_kg_s": float(np.sqrt(np.mean(err ** 2))) if err.size else None,
        "surrogate_max_abs_error_kg_s": float(np.max(np.abs(err))) if err.size else None,
        "surrogate_z": [r["z"] for r in ran],
        "note": (f"{w.plural} are corrected (factor x model {w.label}"
                 + ("; f and s_f at each point's parameters, correction_factor / correction_sigma of its row, as in "
                    "the likelihood" if per_theta else "") + "). z = (f W - f mu) / sqrt((f sigma_GP)^2 + "
                 "(f sigma_DEM)^2), sigma_DEM = max(se, run scatter of the GP's white-noise term / sqrt(n runs)), at "
                 "every rerun point; "
                 "inside_band: |f W - y| <= 2 sqrt(sigma_meas^2 + (s_f f W)^2 + (f se)^2 [+ (sigma_delta f W)^2 with a "
                 "discrepancy]); in_hpd: the posterior "
                 "density there is inside its 95 % region (this file's own likelihood and prior, the density "
                 "above its 5 % quantile over the file's draws: on one experiment's file of a joint posterior, "
                 "that experiment's own density over the joint draws, so a joint member can lie outside it); "
                 "outside points: prior-box points outside that region "
                 f"where the surrogate's {w.label} is >= 3 sd from the measurement; the surrogate was trained on none "
                 "of these points"),
    }


def write_outputs(result: dict, bundle: Any, out_dir: Path,
                  figures: Callable[[dict, Any, Path], list[Path]] | None = None) -> list[Path]:
    """validation.csv / .json / .md in ``out_dir``, and the figures ``figures(result, experiment, out_dir)``
    draws (bayescal.reporting.plots.validation_plot for the CLI)."""
    exp = bundle.experiment
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    cols = ["point", "label", "kind", *exp.names, "surrogate_mean_kg_s", "surrogate_sd_kg_s", "dem_rate_kg_s",
            "dem_stderr_kg_s", "dem_scatter_kg_s", "z", "n_runs", "n_failed", "in_hpd", "inside_band"]
    with atomic.atomic_open(out_dir / "validation.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in result["rows"]:
            w.writerow([r["point"], r["label"], r["kind"], *[r["params"][n] for n in exp.names],
                        *["" if r[c] is None else r[c] for c in cols[3 + exp.ndim:]]])
    files.append(out_dir / "validation.csv")
    files += list(figures(result, exp, out_dir)) if figures else []
    result["figures"] = [str(p) for p in files if p.suffix == ".png"]
    atomic.write_text(out_dir / "validation.json", json.dumps(result, indent=2) + "\n")
    files.append(out_dir / "validation.json")
    atomic.write_text(out_dir / "validation.md", markdown_table(result, exp) + "\n")
    files.append(out_dir / "validation.md")
    return files


def surrogate_verdict_text(v: dict, words: QuantityWords = RATE_WORDS) -> str:
    """Verdict (a) with its numbers, one paragraph (Markdown / plain text); ``words``: the measured quantity's
    (:func:`bayescal.experiment.observables.quantity_words`), whose unit the mean difference is in."""
    if not v.get("n_points"):
        return v.get("verdict", "not judged")
    kinds = v.get("points_by_kind") or {}
    parts = [f"**{v['verdict']}**.", f"{v['n_points']} rerun points"
             + (" (" + ", ".join(f"{n} {k}" for k, n in kinds.items()) + ")" if kinds else "") + ":",
             f"|z| ≤ {v['z_limit']:g} at {v['n_within']} ({v['share_within']:.0%}; expected "
             f"{v['expected_share_within']:.1%}, binomial P(this few or fewer) = {v['share_p_value']:.2g}, "
             f"fails below {v['share_alpha']:g});"]
    if v.get("mean_z_se") is not None:
        parts.append(f"mean z {v['mean_z']:+.2f} ± {v['mean_z_se']:.2f} (s.e. = sd/√n; offset beyond "
                     f"± {v['offset_se_limit']:g} s.e.: {'yes' if v['offset_by_mean'] else 'no'});")
    else:
        parts.append(f"mean z {v['mean_z']:+.2f} (one point: no standard error, no offset test);")
    parts.append(f"the DEM above the surrogate at {v['n_dem_above']} of {v['n_points']} (sign test p = "
                 f"{v['sign_p_value']:.2g}, offset below {v['sign_alpha']:g}: "
                 f"{'yes' if v['offset_by_sign'] else 'no'}); largest |z| {v['max_abs_z']:.2f}.")
    if v.get("mean_difference_kg_s") is not None:
        se = v.get("mean_difference_se_kg_s")
        parts.append(f"Mean DEM − surrogate {v['mean_difference_kg_s']:+.4f}"
                     + (f" ± {se:.4f}" if se is not None else "") + f" {words.unit} (corrected).")
    return " ".join(parts)


def measurement_verdict_text(v: dict, y: float, sigma: float, words: QuantityWords = RATE_WORDS) -> str:
    """Verdict (b) with its numbers, one paragraph; ``words`` as in :func:`surrogate_verdict_text`."""
    if not v.get("n_points"):
        return v.get("verdict", "not judged")
    parts = [f"**{v['verdict']}**: {v['n_inside']} of {v['n_points']} posterior members run with the simulator land "
             f"inside the measurement band {y:g} ± {v['band_sigmas']:g} σ_tot (corrected {words.plural}; σ_tot: "
             f"σ_meas = {sigma:g} {words.unit} with the correction's and the run's own error)."]
    n_out = v.get("n_outside_points", 0)
    if n_out:
        hit = v.get("outside_points_inside_band") or []
        parts.append(f"The {n_out} outside points are not expected to reproduce it: {len(hit)} of {n_out} do"
                     + (f" ({', '.join(hit)}, although the surrogate puts them outside the posterior's region)."
                        if hit else "."))
    return " ".join(parts)


def markdown_table(result: dict, exp: Any) -> str:
    def num(v, fmt):
        return "-" if v is None else format(v, fmt)

    m, w = result["measurement"], exp.measurement.words
    head = ["point", "kind",
            *[p.name + (f" ({p.unit})" if p.unit and p.unit != "-" else "") for p in exp.parameters],
            w.with_unit("surrogate"), w.with_unit("DEM"), "runs", "z", "in own 95 % region", "in band"]
    yn = {True: "yes", False: "no", None: "-"}
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in result["rows"]:
        sur = f"{r['surrogate_mean_kg_s']:.4f} ± {r['surrogate_sd_kg_s']:.4f}"
        dem = "-" if r["dem_rate_kg_s"] is None else f"{r['dem_rate_kg_s']:.4f} ± {r['dem_stderr_kg_s']:.4f}"
        lines.append("| " + " | ".join([r["label"], r["kind"], *[f"{r['params'][n]:.4g}" for n in exp.names], sur,
                                         dem, str(r["n_runs"]), num(r.get("z"), "+.2f"), yn[r.get("in_hpd")],
                                         yn[r["inside_band"]]]) + " |")
    lines += ["", "(a) Emulator check: does the DEM confirm the surrogate? "
              + surrogate_verdict_text(result["surrogate_check"], w),
              "", "(b) Does each posterior point reproduce the measurement? "
              + measurement_verdict_text(result["measurement_check"], m["rate_kg_s"], m["sigma_kg_s"], w), "",
              f"Measurement {m['rate_kg_s']} ± {m['sigma_kg_s']} {w.unit}; band ± {m['band_sigmas']:g} σ_tot. "
              f"Surrogate RMSE at these points {num(result['surrogate_rmse_kg_s'], '.4f')} {w.unit} (max |error| "
              f"{num(result['surrogate_max_abs_error_kg_s'], '.4f')}). z = (DEM − surrogate) / "
              "sqrt(σ_GP² + σ_DEM²), σ_DEM the larger of the run's standard error and the GP's run scatter "
              "/ √n. In own 95 % region: the density of this file's own likelihood and prior there is above its "
              "5 % quantile over the draws (for one experiment of a joint posterior, that experiment's density "
              "alone, so a joint member can lie outside it).", "", EMULATOR_ONLY]
    return "\n".join(lines)


def _simulator(bundle: Any, posterior_path: str | Path, simulator: str | None, experiment: str | Path | None,
               use_stored: bool, log: Callable[[str], None]) -> tuple[str, Callable]:
    """(spec, simulator) of the validation runs: its options from the user's experiment file when given (the
    one the posterior was fitted on), else from the posterior's stored record, vetted
    (:func:`bayescal.campaign.trust.stored_simulator`)."""
    from bayescal.campaign.trust import stored_simulator
    from bayescal.experiment.config import load_experiment

    exp = bundle.experiment
    if experiment is not None:  # a file, or an Experiment (a joint file's experiment: bayescal.diagnostics.joint)
        exp = load_experiment(experiment) if isinstance(experiment, (str, Path)) else experiment
        if exp.config_hash() != bundle.experiment.config_hash():
            raise BayescalError(f"--experiment {experiment}: not the experiment {posterior_path} was fitted on (config "
                                f"hash {exp.config_hash()} != {bundle.experiment.config_hash()}); give the "
                                f"experiment file of its campaign")
    spec = simulator or bundle.simulator
    from_record = simulator is None and (experiment is None or spec != exp.simulator.name)
    return spec, stored_simulator(spec, exp, source=str(posterior_path), spec_from_record=from_record,
                                  options_from_record=experiment is None, allowed=use_stored, log=log,
                                  hint="name the simulator yourself with --simulator SPEC" if experiment else
                                  "give the experiment file you trust with --experiment CONFIG.toml")


_REQUEST_KEYS = ("surrogate_training_hash", "k", "k_outside", "replicates", "references")


def run_validation(posterior_path: str | Path, k: int, out_dir: str | Path, *, k_outside: int = K_OUTSIDE,
                   replicates: int = 1, references: bool = True, workers: int | None = None,
                   threads_per_run: int | None = None, scheduler: Any = None, simulator: str | None = None,
                   experiment: str | Path | None = None, use_stored_simulator: bool = False,
                   progress: bool = True, log: Callable[[str], None] | None = None,
                   figures: Callable[[dict, Any, Path], list[Path]] | None = None) -> dict:
    """Pick, run (or resume) and summarise; returns the result dict (also written to out_dir, with the
    figures ``figures`` draws). The simulator is ``experiment``'s (the user's file, which must be the one the
    posterior was fitted on), or the posterior's stored one: refused when it would run a program or code the
    file names, unless ``use_stored_simulator`` (:func:`bayescal.campaign.trust.stored_simulator`)."""
    from bayescal.inference.netcdf import load_posterior
    from bayescal.campaign.runner import check_before_running, run_campaign
    from bayescal.campaign.store import CampaignStore

    log = log or logging.getLogger(__name__).info
    if k < 1:
        raise BayescalError(f"--k must be >= 1 (got {k})")
    if k_outside < 0:
        raise BayescalError(f"--k-outside must be >= 0 (got {k_outside})")
    if replicates < 1:
        raise BayescalError(f"--replicates must be >= 1 (got {replicates})")
    check_before_running(workers, threads_per_run, scheduler)
    bundle = load_posterior(posterior_path)
    exp = bundle.experiment
    model = posterior_model(bundle)
    spec, sim = _simulator(bundle, posterior_path, simulator, experiment, use_stored_simulator, log)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    store_path = out_dir / "validation.sqlite"
    request = {"posterior": str(Path(posterior_path).resolve()), "surrogate_training_hash": bundle.training_hash,
               "k": k, "k_outside": k_outside, "replicates": replicates, "references": references}
    if hasattr(sim, "check"):
        sim.check()
    store = CampaignStore.create(store_path, exp, simulator=spec)
    # The request is read and the points added under the campaign's lock: two validations started at once
    # in one folder add the points once, and the second is refused while the first runs.
    with store.lock():
        meta = store.meta()
        if "validation_request" in meta:
            old = {"k_outside": 0, **json.loads(meta["validation_request"])}  # older stores had no outside points
            diff = [key for key in _REQUEST_KEYS if old.get(key) != request[key]]
            if diff:
                raise BayescalError(f"{store_path} holds a validation of another request ("
                                    + ", ".join(f"{key} {old.get(key)} there, {request[key]} asked" for key in diff)
                                    + "); use another --out folder (its completed runs are kept)")
            log(f"resuming the validation in {store_path}")
        else:
            picks = pick_posterior_members(bundle, k)
            post = [dict(zip(exp.names, map(float, row))) for row in picks]
            store.add_points(exp, post, replicates, "posterior", labels=[f"posterior {j + 1}" for j in range(k)])
            if k_outside:
                far = pick_outside_points(bundle, k_outside, model=model)
                store.add_points(exp, [dict(zip(exp.names, map(float, row))) for row in far], replicates, "outside",
                                 labels=[f"outside {j + 1}" for j in range(k_outside)])
            if references:
                ref_params, ref_labels, notes = reference_points(exp)
                for n in notes:
                    log(f"note: {n}")
                if ref_params:
                    store.add_points(exp, ref_params, replicates, "reference", labels=ref_labels)
            store.set_meta("validation_request", json.dumps(request))
        run_campaign(store, sim, workers=workers, threads_per_run=threads_per_run, scheduler=scheduler,
                     progress=progress, log=log)
    result = summarise(store, bundle, model)
    result["request"] = {"posterior": str(posterior_path), **{key: request[key] for key in _REQUEST_KEYS}}
    result["store"] = str(store_path)
    result["simulator"] = spec
    result["dem_versions"] = sorted({r.dem_version or "?" for r in store.runs("done")})
    result["files"] = [str(p) for p in write_outputs(result, bundle, out_dir, figures)]
    store.close()
    return result
