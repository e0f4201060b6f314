"""The fidelity study's paired-runs tables (`studies.fidelity.analyse`, items 8 and 9): the design and fine
models at the same points and their ratio, whether one ratio holds at every point, each pair against the ratio
model refitted on the others (held out), and the paper's procedure end to end against design model x ratio
model, with the two readings of the proppant-steel friction compared."""

from __future__ import annotations

import itertools
import math

import numpy as np

from bayescal.experiment.paired_runs import min_pairs, min_refit_pairs
from studies.fidelity.records import done_runs, mean_se

# Paired runs: the design model's series and the candidate fine models' over [point_sets.PAIRS_POINTS]
PAIRS_POINTS = "pairs"
PAIRS_DESIGN = "pairs_design"
PAIRS_FINE = ("pairs_fine_column", "pairs_fine_emptying")
PAIRS_FINE_MODEL = "pairs_fine_emptying"  # the fine half the experiment's correction is trained on
WALL_FRICTION = "particle_wall.static_friction"  # Table I reads 0.25 or 0.3 (proppant / steel column)
# An end-to-end run agrees with design model x ratio model when within this many combined standard errors
END_TO_END_Z = 2.0
# a ratio (emptying / column, or fine / design) is the same at every pair point unless its chi-square about
# the weighted mean has a p-value below this
SAME_RATIO_P = 0.05


def _model_key(overrides: dict) -> tuple:
    """A run's model (every override but its seed), hashable: the runs of one parameter set and model."""
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in overrides.items() if k != "run.seed"))


def fit_se(items: list[tuple], relative_sd: float | None = None) -> tuple[float, float, int]:
    """Mean rate of a group of runs and its standard error: the seeds' scatter, but never below what the
    runs' own fit errors give the mean (sqrt(sum se_i^2) / n): two seeds that agree by chance (one degree of
    freedom) must not claim more than each run measured. With one seed that fit error alone (which
    understates the run-to-run scatter: flagged by n = 1 in the outputs). With ``relative_sd`` (a seed
    scatter pooled over several groups, :func:`pooled_relative_sd`) the scatter term is relative_sd m / sqrt(n)
    instead of the group's own, at any n."""
    m, se, n = mean_se([s["rate_kg_s"] for _, s in items])
    own = math.sqrt(sum(float(s["rate_stderr_kg_s"]) ** 2 for _, s in items)) / n
    if relative_sd is not None:
        return m, max(relative_sd * m / math.sqrt(n), own), n
    return m, own if n == 1 else max(se, own), n


def pooled_relative_sd(groups) -> tuple[float, int]:
    """Seed-to-seed relative sd of one procedure, pooled over groups of runs at different parameters, and its
    degrees of freedom: s^2 = sum_g sum_i (x_gi / mean_g - 1)^2 / sum_g (n_g - 1), the within-group variance
    of a one-way layout on the relative scale (the scatter taken as the same fraction of the rate at every
    set). (nan, 0) when no group has two runs."""
    ss, dof = 0.0, 0
    for rates in groups:
        x = np.asarray(rates, dtype=float)
        ss += float(np.sum((x / x.mean() - 1.0) ** 2))
        dof += x.size - 1
    return (math.sqrt(ss / dof), dof) if dof else (math.nan, 0)


def _quotient(num: float, num_se: float, den: float, den_se: float) -> tuple[float, float]:
    """num / den and its standard error, the two relative errors in quadrature (independent runs)."""
    q = num / den
    return q, q * math.hypot(num_se / num, den_se / den)


def ratio_box(doc: dict) -> dict:
    """The fields the ratio model is over and their boxes: ``[point_sets.PAIRS_POINTS] ratio_box``, default
    the point set's own ``box``. The pairs' points are drawn over ``box`` (the frictions); a field the ratio
    was found to depend on besides (the density, issue 27: p10) joins the model here, with the experiment
    parameter's box, without moving the drawn points. Every pair run must set each of its fields."""
    ps = doc["point_sets"][PAIRS_POINTS]
    box = ps.get("ratio_box", ps["box"])
    missing = [f for f in ps["box"] if f not in box]
    if missing:
        raise SystemExit(f"study.toml: point_sets.{PAIRS_POINTS}.ratio_box lacks {missing[0]}, a field of its box "
                         "(the ratio model is over the box's fields and any it adds)")
    return {f: [float(v) for v in box[f]] for f in box}


def ratio_length_scale_min(doc: dict) -> float:
    """The ratio model's length-scale floor (unit box): ``[point_sets.PAIRS_POINTS] ratio_length_scale_min``, the
    experiment's ``[correction] ratio_length_scale_min`` (checked equal by ``pairs``); unset: the optimiser's."""
    from bayescal.emulator.surrogate import LENGTH_SCALE_BOUNDS

    return float(doc["point_sets"][PAIRS_POINTS].get("ratio_length_scale_min", LENGTH_SCALE_BOUNDS[0]))


def paired_runs(doc: dict, runs: list) -> dict:
    """Per fine series of PAIRS_FINE, the pairs at the points of [point_sets.PAIRS_POINTS]: the point's
    values of the ratio model's fields (:func:`ratio_box`) and of the drawn ones (``frictions``), both runs'
    rates and errors, and the ratio fine/design with its standard error (the two runs' relative errors in
    quadrature)."""
    if PAIRS_POINTS not in doc.get("point_sets", {}) or PAIRS_DESIGN not in doc["series"]:
        return {}
    fields = list(ratio_box(doc))
    drawn = list(doc["point_sets"][PAIRS_POINTS]["box"])
    design = {r.point: (r, s) for r, s in done_runs(runs, PAIRS_DESIGN)}
    out: dict = {"fields": fields, "design_series": PAIRS_DESIGN, "fine": {}}
    for fine in PAIRS_FINE:
        rows = []
        for r, s in done_runs(runs, fine) if fine in doc["series"] else []:
            if r.point not in design:
                continue
            rd, sd = design[r.point]
            wd, wf = sd["rate_kg_s"], s["rate_kg_s"]
            ed, ef = sd["rate_stderr_kg_s"], s["rate_stderr_kg_s"]
            ratio, ratio_se = _quotient(wf, ef, wd, ed)
            unset = [f for f in fields if f not in r.overrides]
            if unset:
                raise SystemExit(f"study.toml: run {r.name} does not set {unset[0]}, a field of the ratio model "
                                 f"(point_sets.{PAIRS_POINTS}.ratio_box): give it in the series' set or the point")
            rows.append({"point": r.point, "fields": {f: r.overrides[f] for f in fields},
                         "frictions": {f: r.overrides[f] for f in drawn}, "design_run": rd.name,
                         "fine_run": r.name, "design_rate_kg_s": wd, "design_se_kg_s": ed, "fine_rate_kg_s": wf,
                         "fine_se_kg_s": ef, "ratio": ratio, "ratio_se": ratio_se, "design_overrides": rd.overrides})
        out["fine"][fine] = _grouped(sorted(rows, key=lambda x: x["point"]))
    # where both fine candidates are done: the paper's procedure over the column at the paper's fill height
    # (the emptying's own effect, head aside); constant across the points would let the cheaper column
    # carry the parameter dependence
    column = {p["point"]: p for p in out["fine"].get("pairs_fine_column", [])}
    out["emptying_over_column"] = []
    for p in out["fine"].get(PAIRS_FINE_MODEL, []):
        if p["point"] in column:
            c = column[p["point"]]
            ratio, ratio_se = _quotient(p["fine_rate_kg_s"], p["fine_se_kg_s"], c["fine_rate_kg_s"], c["fine_se_kg_s"])
            out["emptying_over_column"].append({"point": p["point"], "fields": p["fields"], "ratio": ratio,
                                                "ratio_se": ratio_se})
    if len(out["emptying_over_column"]) >= 2:
        out["column_stands_in"] = same_ratio(out["emptying_over_column"])
    if len(out["fine"].get(PAIRS_FINE_MODEL, [])) >= 2:
        out["constant_factor_would_do"] = same_ratio(out["fine"][PAIRS_FINE_MODEL])
    out["frictions_only"] = frictions_only(out["fine"].get(PAIRS_FINE_MODEL, []))
    return out


def _grouped(rows: list[dict]) -> list[dict]:
    """Each row with its ``group``, the first point at the same values of the ratio model's fields (the
    pairs a held-out refit leaves out together: a repeat there must not predict its twin), its ``twin_of``,
    the first point at the same frictions, and its ``changes`` against that point's design run (the fields it
    sets otherwise, seed aside): a pair repeating another's frictions at another density or restitution is
    compared with it (:func:`frictions_only`)."""
    groups: dict = {}
    twins: dict = {}
    for row in rows:
        overrides = row.pop("design_overrides")
        row["group"] = groups.setdefault(tuple(sorted(row["fields"].items())), row["point"])
        twin, twin_overrides = twins.setdefault(tuple(sorted(row["frictions"].items())), (row["point"], overrides))
        row["twin_of"] = twin
        row["changes"] = {k: v for k, v in overrides.items() if k != "run.seed" and twin_overrides.get(k) != v}
    return rows


def frictions_only(rows: list[dict]) -> list[dict]:
    """Does the ratio depend on the frictions only? Per set of pairs at the same frictions (``twin_of``: one
    at the pairs' own density and restitution, the others each changing one, ``changes``): whether their ratios
    are one value (:func:`same_ratio`), and each changed pair's ratio minus the set's own with its z (the two
    standard errors in quadrature). A field found to matter joins the ratio model (:func:`ratio_box`)."""
    out = []
    for group in sorted({r["twin_of"] for r in rows}):
        members = [r for r in rows if r["twin_of"] == group]
        base = next((r for r in members if not r["changes"]), None)
        if len(members) < 2 or base is None:
            continue
        diffs = [{"point": r["point"], "changes": r["changes"], "ratio": r["ratio"], "ratio_se": r["ratio_se"],
                  "minus_base": r["ratio"] - base["ratio"],
                  "z": (r["ratio"] - base["ratio"]) / math.hypot(r["ratio_se"], base["ratio_se"])}
                 for r in members if r is not base]
        out.append({"group": group, "fields": base["frictions"], "base_ratio": base["ratio"],
                    "base_ratio_se": base["ratio_se"], "changed": diffs, "same": same_ratio(members)})
    return out


def same_ratio(rows: list[dict]) -> dict:
    """Are the rows' ``ratio`` (± ``ratio_se``) one value? Chi-square about their inverse-variance weighted
    mean on n - 1 dof; the same (``verdict`` true) unless p < SAME_RATIO_P."""
    from scipy import stats

    r = np.array([p["ratio"] for p in rows])
    w = 1.0 / np.array([p["ratio_se"] for p in rows]) ** 2
    mean = float(np.sum(w * r) / np.sum(w))
    chi2 = float(np.sum(w * (r - mean) ** 2))
    p_value = float(stats.chi2.sf(chi2, r.size - 1))
    return {"points": [p["point"] for p in rows], "weighted_mean": mean, "spread": float(np.ptp(r)), "chi2": chi2,
            "dof": r.size - 1, "p_value": p_value, "p_threshold": SAME_RATIO_P, "verdict": bool(p_value >= SAME_RATIO_P)}


def _design_runs_like(doc: dict, done: list[tuple], run) -> list[tuple]:
    """The design model's done runs at ``run``'s parameters: ``run``'s overrides without its series' own
    (the fine model's) overrides, with PAIRS_DESIGN's instead, compared field by field (seed aside)."""
    own = doc["series"][run.series].get("overrides", {})
    want = {k: v for k, v in run.overrides.items() if k not in own}
    want.update(doc["series"][PAIRS_DESIGN].get("overrides", {}))
    key = _model_key(want)
    return [(r, s) for r, s in done if _model_key(r.overrides) == key]


def _ratio_model(doc: dict, fields: list[str], rows: list[dict], min_pairs: int | None = None):
    """The experiment's fine/design ratio model (RatioCorrection over the pair fields, the correction's
    restarts and seed, each pair's standard errors as its noise floor) fitted on the pair ``rows`` (as few as
    ``min_pairs``: a refit without a held-out pair)."""
    from bayescal.emulator.correction import RATIO_RESTARTS, RATIO_SEED, RatioCorrection

    box = ratio_box(doc)
    rc = RatioCorrection([box[f][0] for f in fields], [box[f][1] for f in fields], fields,
                         n_restarts_optimizer=RATIO_RESTARTS, random_state=RATIO_SEED,
                         length_scale_min=ratio_length_scale_min(doc))
    return rc.fit([[p["fields"][f] for f in fields] for p in rows], [p["design_rate_kg_s"] for p in rows],
                  [p["fine_rate_kg_s"] for p in rows], groups=[p.get("group", p["point"]) for p in rows],
                  design_stderr_kg_s=[p["design_se_kg_s"] for p in rows],
                  fine_stderr_kg_s=[p["fine_se_kg_s"] for p in rows], min_pairs=min_pairs)


def held_out_pairs(doc: dict, pairs: dict) -> dict:
    """Each PAIRS_FINE_MODEL pair against the ratio model *refitted* on the others, every hyperparameter
    again (RatioCorrection.cross_validate, issue 27 item 1; the pairs of one group, at the same values of the
    ratio model's fields, left out together): per pair the measured ratio, the prediction with its 95 % band
    and z; ``holds`` when every |z| <= HELD_OUT_Z_MAX. A refit needs min_refit_pairs pairs (one
    fewer than the likelihood's model: a plane through the pair fields), so a model at its minimum can be
    checked at all."""
    from bayescal.emulator.correction import HELD_OUT_Z_MAX, held_out_holds

    rows = (pairs or {}).get("fine", {}).get(PAIRS_FINE_MODEL, [])
    fields = (pairs or {}).get("fields", [])
    if not pairs or len(rows) < min_pairs(len(fields)):
        return {}
    cv = _ratio_model(doc, fields, rows).cross_validate()
    out = [{"point": p["point"], "fields": p["fields"], "ratio": p["ratio"], "predicted": float(m),
            "lo95": float(lo), "hi95": float(hi), "z": float(z), "inside": bool(lo <= p["ratio"] <= hi)}
           for p, m, lo, hi, z in zip(rows, cv.mean, cv.lo95, cv.hi95, cv.std_residuals)]
    return {"method": cv.method, "rows": out, "n_inside": sum(r["inside"] for r in out), "n": len(out),
            "z_max": HELD_OUT_Z_MAX, "min_refit_pairs": min_refit_pairs(len(fields)),
            "model_min_pairs": min_pairs(len(fields)), "holds": held_out_holds(cv.std_residuals)}


def end_to_end_series(doc: dict) -> list[str]:
    """The series marked ``end_to_end = true``: the paper's procedure at sets checked against the chain."""
    return [n for n, sp in doc["series"].items() if sp.get("end_to_end")]


def end_to_end_groups(doc: dict, runs: list) -> tuple[dict, dict]:
    """The done runs of the end-to-end series pooled per model and parameter set (``_model_key``), and per
    set the PAIRS_FINE_MODEL runs at it (a pair's fine half: trained the ratio model, so scatter only)."""
    groups: dict[tuple, list] = {}
    for name in end_to_end_series(doc):
        for r, s in done_runs(runs, name):
            groups.setdefault(_model_key(r.overrides), []).append((r, s))
    training: dict[tuple, list] = {}
    for r, s in done_runs(runs, PAIRS_FINE_MODEL):
        if _model_key(r.overrides) in groups:
            training.setdefault(_model_key(r.overrides), []).append((r, s))
    return groups, training


def seed_groups(groups: dict, training: dict) -> list[list[float]]:
    """The rates of each set of :func:`end_to_end_groups` with its training runs: what the seed scatter of
    the paper's procedure is pooled over (:func:`pooled_relative_sd`)."""
    return [[s["rate_kg_s"] for _, s in items + training.get(key, [])] for key, items in groups.items()]


def end_to_end(doc: dict, runs: list, pairs: dict) -> dict:
    """The paper's procedure against the design model times the fine/design ratio model (module doc, 9).

    The emptying runs of every series with ``end_to_end = true`` are pooled per model and parameter set. Only
    runs that trained nothing enter a set's mean: a PAIRS_FINE_MODEL run (a pair's fine half, the ridge ends'
    first seeds) trained the ratio model and is left out of it (listed as ``training_runs_left_out``); its
    scatter about its set's seeds still counts in the pooled seed scatter, which says how the procedure
    repeats, not what the model learnt. Where the design model has runs at the same parameters, the ratio
    model (the experiment's :class:`RatioCorrection` over the pair fields) fitted on the pairs *not at this
    set* predicts the fine rate there: all pairs at a set that is no pair point, the others, every
    hyperparameter refitted (``min_refit_pairs`` of them suffice), at a pair point. Its latent sd is the
    ratio's uncertainty (the new seeds' own scatter is in the measured s.e.). z = (fine - predicted) /
    combined s.e.; the group is consistent when |z| <= END_TO_END_Z. Groups that differ only in the
    proppant-steel friction are compared with each other the same way (does the reading of Table I
    matter?)."""
    if not pairs:
        return {}
    fields = pairs["fields"]
    pair_rows = pairs["fine"].get(PAIRS_FINE_MODEL, [])
    marked = end_to_end_series(doc)
    groups, training = end_to_end_groups(doc, runs)
    done = [item for name in doc["series"] for item in done_runs(runs, name)]
    enough = len(pair_rows) >= min_pairs(len(fields))
    # one degree of freedom per set says little about the seed scatter: it is pooled over the sets
    rel_sd, rel_dof = pooled_relative_sd(seed_groups(groups, training))
    entries, models = [], []
    for key, items in groups.items():
        r0 = items[0][0]
        theta = [float(r0.overrides[f]) for f in fields]
        m, se, n = fit_se(items, rel_sd if rel_dof else None)
        e: dict = {"runs": [r.name for r, _ in items], "fields": dict(zip(fields, theta)),
                   "training_runs_left_out": [r.name for r, _ in training.get(key, [])],
                   "particle_wall_friction": _wall_friction(doc, r0),
                   "rate_kg_s": m, "rate_se_kg_s": se, "n_seeds": n, "checked": False}
        design = _design_runs_like(doc, done, r0)
        others = [p for p in pair_rows if [p["fields"][f] for f in fields] != theta]
        if design and enough and len(others) >= min_refit_pairs(len(fields)):
            dm, dse, _ = fit_se(design)
            ratio, ratio_rel_sd = (float(v[0]) for v in _ratio_model(
                doc, fields, others, min_pairs=min_refit_pairs(len(fields))).predict([theta]))
            pred = dm * ratio
            pred_se = pred * math.hypot(dse / dm, ratio_rel_sd)
            z = (m - pred) / math.hypot(se, pred_se)
            e.update(checked=True, design_runs=[r.name for r, _ in design], design_rate_kg_s=dm,
                     design_se_kg_s=dse, ratio_measured=m / dm, ratio_model=ratio,
                     ratio_model_relative_sd=ratio_rel_sd, n_training_pairs=len(others),
                     ratio_held_out=len(others) < len(pair_rows), predicted_kg_s=pred,
                     predicted_se_kg_s=pred_se, z=z, consistent=bool(abs(z) <= END_TO_END_Z))
        entries.append(e)
        models.append(_without_wall_friction(r0))
    wall = []
    for (a, ka), (b, kb) in itertools.permutations(zip(entries, models), 2):
        if ka == kb and a["particle_wall_friction"] < b["particle_wall_friction"]:
            wall.append({"fields": a["fields"], "low_friction": a["particle_wall_friction"],
                         "high_friction": b["particle_wall_friction"],
                         **_friction_change(a["rate_kg_s"], a["rate_se_kg_s"], b["rate_kg_s"], b["rate_se_kg_s"])})
    checked = [e for e in entries if e["checked"]]
    return {"z_threshold": END_TO_END_Z, "fine_series": PAIRS_FINE_MODEL, "groups": entries,
            "seed_scatter": {"relative_sd": rel_sd if rel_dof else None, "dof": rel_dof},
            "wall_friction": wall, "wall_friction_design": wall_friction_at_design(doc, runs, marked, done),
            "all_consistent": None if not checked else all(e["consistent"] for e in checked)}


def wall_friction_at_design(doc: dict, runs: list, marked: list[str], done: list[tuple]) -> list[dict]:
    """Does Table I's reading of the proppant-steel friction matter? Asked first of the design model, where a
    run costs minutes, not hours: for two end-to-end sets that differ in the particle-wall friction only, the
    design model's done runs at each (study.toml's head_edem_modified_n12000 and design_pw03 for the EDEM
    modified set), relative change of the rate and its s.e., mattering when |change| > END_TO_END_Z s.e.
    Their own emptying runs answer it for the paper's procedure (``wall_friction`` of :func:`end_to_end`);
    this needs none of them done, so it can say whether they are worth their hours."""
    sets: dict[tuple, object] = {}
    for r in runs:
        if r.series in marked:
            sets.setdefault(_model_key(r.overrides), r)
    fields = list(doc["point_sets"][PAIRS_POINTS]["box"])
    out = []
    for a, b in itertools.permutations(sets.values(), 2):
        if (_without_wall_friction(a) != _without_wall_friction(b)
                or _wall_friction(doc, a) >= _wall_friction(doc, b)):
            continue
        low, high = _design_runs_like(doc, done, a), _design_runs_like(doc, done, b)
        if not (low and high):
            continue
        (lm, lse, _), (hm, hse, _) = fit_se(low), fit_se(high)
        out.append({"fields": {f: float(a.overrides[f]) for f in fields}, "low_friction": _wall_friction(doc, a),
                    "high_friction": _wall_friction(doc, b), "low_runs": [x.name for x, _ in low],
                    "high_runs": [x.name for x, _ in high], "low_rate_kg_s": lm, "high_rate_kg_s": hm,
                    **_friction_change(lm, lse, hm, hse)})
    return out


def _wall_friction(doc: dict, run) -> float:
    """The run's particle-wall friction: its override, else the study's base value."""
    return float(run.overrides[WALL_FRICTION] if WALL_FRICTION in run.overrides else _base_value(doc, WALL_FRICTION))


def _without_wall_friction(run) -> tuple:
    """The run's model and parameters but its particle-wall friction (the two readings of one set match)."""
    return _model_key({k: v for k, v in run.overrides.items() if k != WALL_FRICTION})


def _friction_change(low_kg_s: float, low_se: float, high_kg_s: float, high_se: float) -> dict:
    """The rate at the higher friction reading relative to the lower, its s.e., and whether it matters
    (beyond END_TO_END_Z s.e.)."""
    q, q_se = _quotient(high_kg_s, high_se, low_kg_s, low_se)
    return {"relative_change": q - 1.0, "relative_change_se": q_se, "matters": bool(abs(q - 1.0) > END_TO_END_Z * q_se)}


def _base_value(doc: dict, dotted: str):
    """A field of the study's base DEM config (the value a run has unless its set or series overrides it)."""
    from studies.fidelity.study import base_config

    value = base_config(doc)
    for part in dotted.split("."):
        value = getattr(value, part)
    return value
