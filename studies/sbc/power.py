"""Power of the SBC: the same check run on deliberately wrong pipelines (issue 27, item 3).

The shipped column layout (:func:`studies.sbc.sbc.simulate`: the cheap simulator of
:mod:`studies.sbc.simulator` and its fine twin) gives each replication its truth, its measurement, its design
runs and its paired runs; every pipeline of :data:`PIPELINES` then computes its posterior from those same
data, and the SBC rule (:func:`studies.sbc.sbc.verdict`, on the data-informed quantities) judges each
pipeline's study of ``reps`` replications. A pipeline is rejected when the rule fails. Repeating the study
gives each pipeline's rejection rate: the defects must be rejected in >= REJECT_TARGET of the studies, the
correct pipeline in at most the rule's FAMILY_ALPHA.

The defects, each a change to one public piece of the pipeline, made here (the package is not touched):

- ``ratio_ignored``: the constant factor alone, r(theta) = 1 (``Correction(factor, sigma)`` for the ratio model);
- ``factor_biased``: the constant factor FACTOR_BIAS x too large (the ratio model's ``factor``);
- ``sigma_halved``: sigma_meas x SIGMA_SCALE in the likelihood (the measurement was simulated with the full one);
- ``ratio_too_smooth``: the fitted ratio model with its length scales x SMOOTH_SCALE, fixed (from its
  ``to_dict``, refactorised by ``RateSurrogate.from_dict``).

What is cheaper than the whole-pipeline SBC, and why (one core, <= 40 minutes for the whole study; the
whole-pipeline replication costs ~12 s of CPU, mostly emcee's 4 ensembles):

- the posterior is sampled by self-normalised importance sampling from the prior (``is_draws`` draws, shared
  by the pipelines of a replication) instead of emcee: it targets the very ``PosteriorModel.log_prob``, and the
  whole-pipeline SBC records both samplers' posterior CDF at the truth on its own replications
  (``sbc_column.json`` "importance_sampler_vs_emcee");
- one design campaign per study: its Latin hypercube points, and the surrogate's hyperparameters fitted (with
  the experiment's restarts) on one campaign at those points; each replication then runs the design afresh
  (new run-to-run scatter) and the surrogate is conditioned on those runs at the study's hyperparameters. The
  truth, the measurement and the paired runs are new in every replication, and the ratio model is refitted on
  its pairs every time, hyperparameters and all, as ``bayescal fit`` does.

The twin's pairs are at the first K points of :data:`POINTS` (``pairs_sweep_points.json``, fixed; never the
experiment's pairs file, which grows as the real pairs come in): K = 4 (:data:`K_PAIRS`, the default) are the
four pairs experiments/proppant_column_pairs.csv had when the committed K = 4 table was made, and K up to the
file's count adds the next-pair ranking's points in order (K = 8: the eight friction pair points the real
calibration is heading to). Each K has its replications file (:func:`results_path`) and its seeds
(:func:`seed_key`); the design campaign of a study is the same at every K (:func:`study_campaign`).

    python -m studies.sbc power run [--pairs K] [--studies S] [--reps N]   # resumable, one line per replication
    python -m studies.sbc power summarise        # power.json, power.md, power.png / .pdf: a table per K present
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from dem import atomic
from studies.sbc.sbc import (FAMILY_ALPHA, HERE, LEVELS, QUANTITIES, SBCSettings, covered_from_u, design_points,
                             experiment, fit_surrogate, importance_weights, measurement, quantities, simulate,
                             verdict, weighted_ranks)

RESULTS = HERE / "power_replications.jsonl"  # the K = K_PAIRS study's (power_k{K}_replications.jsonl for others)
# the pair points, fixed (studies/sbc/pairs_sweep.py writes it at the sweep's first replication): the committed
# four when the K = 4 studies were made, then studies/fidelity/next_pair.json's ranking on those four
POINTS = HERE / "pairs_sweep_points.json"
K_PAIRS = 4  # the committed power table's pair count (its replications: RESULTS)
MIN_PAIRS = 4  # the ratio model over (mu0, mur) needs d + 2 = 4 pairs (RateSurrogate.fit)
# a study's design campaign draws the twin's pairs at the first CAMPAIGN_PAIRS points (they are not used: the
# draws keep its random stream as the committed K = 4 studies and pairs sweep drew it, so every K shares it)
CAMPAIGN_PAIRS = 4
# seeds of a study at K != K_PAIRS pairs: [POWER_SEED, K_SEED_OFFSET + K, study, rep]. Not (K,): the pairs
# sweep's. numpy's SeedSequence pads a key shorter than 4 words with zeros ([a, b, c] = [a, b, c, 0]), so the
# K = 4 keys [POWER_SEED, study, rep] already share streams: rep 0 with the study's campaign [POWER_SEED,
# study], and the sweep's rep 0 [POWER_SEED, K, study, 0] with this study K's rep `study`; no key of this
# offset meets another
K_SEED_OFFSET = 1000
STUDIES = 20  # repeated studies per pipeline
REPS = 100  # replications per study
MIN_REPS = 10
POWER_SEED = 20261224
FACTOR_BIAS = 1.05
SIGMA_SCALE = 0.5
SMOOTH_SCALE = 2.0
REJECT_TARGET = 0.8  # a defect must fail the rule in at least this share of the studies
PIPELINES = {
    "correct": "the shipped pipeline",
    "ratio_ignored": "ratio model ignored (constant factor only)",
    "factor_biased": f"constant factor x {FACTOR_BIAS:g}",
    "sigma_halved": f"sigma_meas x {SIGMA_SCALE:g} in the likelihood",
    "ratio_too_smooth": f"ratio model's length scales x {SMOOTH_SCALE:g}, fixed",
}


def settings() -> SBCSettings:
    return SBCSettings.column()


def conditioned(sur0, X: np.ndarray, rates: np.ndarray):
    """The surrogate ``sur0`` (its kernel and hyperparameters) conditioned on other runs (X, rates): what a
    refit gives when its hyperparameters come out the same. Through the surrogate's saved form."""
    from bayescal.emulator.surrogate import RateSurrogate

    d = sur0.to_dict()
    exact = sum(a * np.log(X[:, sur0.names.index(n)]) for n, a in sur0.exact_powers.items())
    t = np.log(rates) - exact  # the GP's target: log rate less its exact part (the log output)
    d.update(X=np.asarray(X).tolist(), y=np.asarray(rates).tolist(), groups=None, known_variance=None,
             y_mean=float(np.mean(t)), y_std=float(np.std(t)))  # sklearn's normalize_y
    return RateSurrogate.from_dict(d)


def too_smooth(ratio):
    """A copy of the fitted ratio model with its length scales x SMOOTH_SCALE, not refitted."""
    from bayescal.emulator.surrogate import RateSurrogate

    out = copy.copy(ratio)
    d = ratio.gp.to_dict()
    d["length_scales"] = (SMOOTH_SCALE * np.asarray(d["length_scales"])).tolist()
    out.gp = RateSurrogate.from_dict(d)
    return out


class ConstantPart:
    """A ratio correction's constant part alone (its factor curve; the ratio r(theta) ignored)."""

    def __init__(self, ratio):
        self.ratio = ratio

    def predict(self, theta):
        return self.ratio.constant_at(theta)


def pipeline_corrections(ratio) -> dict:
    """The correction of each pipeline of :data:`PIPELINES` from the shipped ratio model ``ratio``."""
    from bayescal.experiment.config import Correction

    biased = copy.copy(ratio)
    if ratio.factor_by is None:
        biased.factor = FACTOR_BIAS * ratio.factor
        ignored = Correction(factor=ratio.factor, sigma=ratio.factor_sigma)
    else:  # a factor along one parameter: biased at each of its values; ignoring the ratio keeps the curve
        biased.factor_by = replace(ratio.factor_by, factor=tuple(FACTOR_BIAS * f for f in ratio.factor_by.factor))
        ignored = ConstantPart(ratio)
    return {"correct": ratio, "ratio_ignored": ignored, "factor_biased": biased, "sigma_halved": ratio,
            "ratio_too_smooth": too_smooth(ratio)}


def pipelines(exp, sur, y: float, sigma_kg_s: float) -> dict:
    """The posterior of each pipeline of :data:`PIPELINES` on one replication's data."""
    from bayescal.emulator.correction import correction_for
    from bayescal.inference.posterior import PosteriorModel

    meas = measurement(y, sigma_kg_s)
    # correction_for: what `bayescal fit` builds from the experiment's (here: the twin's) pairs
    corrections = pipeline_corrections(correction_for(exp))
    return {name: PosteriorModel(exp, sur, correction=c,
                                 measurement=measurement(y, SIGMA_SCALE * sigma_kg_s) if name == "sigma_halved" else meas)
            for name, c in corrections.items()}


def fixed_points() -> np.ndarray:
    """All the pair points of :data:`POINTS` (rows in the experiment's parameter order)."""
    if not POINTS.exists():
        raise SystemExit(f"studies.sbc power: {POINTS} missing: it fixes the pair points (studies/sbc/pairs_sweep.py "
                         "writes it at its first run)")
    return np.array(json.loads(POINTS.read_text())["pair_points"], dtype=float)


def pair_points(k: int) -> np.ndarray:
    """The first ``k`` points of :data:`POINTS`; a ``k`` below MIN_PAIRS or beyond the file refused in one line."""
    points = fixed_points()
    if not MIN_PAIRS <= k <= len(points):
        raise SystemExit(f"studies.sbc power: --pairs {k}: between {MIN_PAIRS} (the ratio model's fewest pairs) and "
                         f"{len(points)} ({POINTS.name}'s points)")
    return points[:k]


def results_path(k: int) -> Path:
    """The replications file of the study with ``k`` pairs."""
    return RESULTS if k == K_PAIRS else HERE / f"power_k{k}_replications.jsonl"


def seed_key(k: int) -> tuple:
    """What :func:`replicate` puts in the seed of the study with ``k`` pairs (see K_SEED_OFFSET)."""
    return () if k == K_PAIRS else (K_SEED_OFFSET + k,)


def study_campaign(study: int, st: SBCSettings):
    """A study's design points and the surrogate fitted on one campaign there (its hyperparameters); the same
    at every pair count (CAMPAIGN_PAIRS)."""
    rng = np.random.default_rng([POWER_SEED, study])
    X = design_points(experiment(st), st, rng)
    data = simulate(st, rng, X=X, pairs_theta=fixed_points()[:CAMPAIGN_PAIRS])
    return X, fit_surrogate(data["exp"], data, st, study)


def replicate(study: int, rep: int, st: SBCSettings, X: np.ndarray, sur0, only: tuple | None = None,
              pairs_theta: np.ndarray | None = None, seed_key: tuple = ()) -> dict:
    """One replication of one study: every pipeline's (or those named in ``only``) ranks and posterior CDF
    at the truth, per parameter and data-informed quantity, from the importance sampler. The twin's pairs at
    the rows of ``pairs_theta`` (default: the first K_PAIRS fixed points), with ``seed_key`` in the seed (so a
    study at other points has data of its own)."""
    rng = np.random.default_rng([POWER_SEED, *seed_key, study, rep])
    pairs_theta = pair_points(K_PAIRS) if pairs_theta is None else pairs_theta
    data = simulate(st, rng, X=X, pairs_theta=pairs_theta)
    exp, truth = data["exp"], data["truth"]
    sur = conditioned(sur0, data["X"], data["rates"])
    theta = exp.sample_prior(st.is_draws, rng)
    out = {"study": study, "rep": rep, "y_kg_s": round(data["y"], 6), "truth": [round(float(v), 6) for v in truth],
           "rank": {}, "u": {}, "ess": {}}
    for name, model in pipelines(exp, sur, data["y"], st.sigma_meas_kg_s).items():
        if only is not None and name not in only:
            continue
        w = importance_weights(model, theta)
        values = np.column_stack([theta, quantities(model, theta)])
        at_truth = np.concatenate([truth, quantities(model, truth)[0]])
        ranks, u = weighted_ranks(values, w, at_truth, st.rank_draws, rng)
        out["rank"][name], out["u"][name] = ranks, [round(v, 5) for v in u]
        out["ess"][name] = round(float(1.0 / np.sum(w * w)), 1)
    return out


def load(path: Path = RESULTS) -> list[dict]:
    """The replications of a JSON-lines results file (none when it does not exist yet)."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def run(studies: int = STUDIES, reps: int = REPS, k_pairs: int = K_PAIRS, st: SBCSettings | None = None) -> int:
    """The replications with ``k_pairs`` pairs not yet in their file (:func:`results_path`), one study after the
    other, one process. ``st``: the settings (default :func:`settings`; a test's smaller ones)."""
    points = pair_points(k_pairs)
    st = settings() if st is None else st
    path = results_path(k_pairs)
    done = {(r["study"], r["rep"]) for r in load(path)}
    t0 = time.perf_counter()
    with open(path, "a") as fh:
        for s in range(studies):
            todo = [k for k in range(reps) if (s, k) not in done]
            if not todo:
                continue
            X, sur0 = study_campaign(s, st)
            for k in todo:
                fh.write(json.dumps(replicate(s, k, st, X, sur0, pairs_theta=points, seed_key=seed_key(k_pairs)))
                         + "\n")
                fh.flush()
            print(f"{path.name}: study {s + 1}/{studies} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


def as_sbc(records: list[dict], pipeline: str, names: list[str]) -> list[dict]:
    """One pipeline's replications in :func:`studies.sbc.sbc.verdict`'s form (covered from u)."""
    rank_draws = settings().rank_draws
    return [{"rank_draws": rank_draws, "ranks": dict(zip(names, r["rank"][pipeline])),
             "covered": {n: covered_from_u(u) for n, u in zip(names, r["u"][pipeline])}} for r in records]


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact binomial interval of a rate k / n (Clopper & Pearson 1934, Biometrika 26, 404)."""
    from scipy.stats import beta

    a = (1 - level) / 2
    return (float(beta.ppf(a, k, n - k + 1)) if k else 0.0, float(beta.isf(a, k + 1, n - k)) if k < n else 1.0)


MU0_BINS = 4  # where along mu0 the truth's predicted rate leaves the posterior (equal-count bins of the truth)


def by_truth(records: list[dict], pipeline: str, names: list[str], param: str = "mu0",
             quantity: str = "rate_at_truth") -> list[dict]:
    """The truth's posterior CDF of ``quantity`` in MU0_BINS equal-count bins of the truth's ``param``: the
    mean u (0.5 if calibrated) and the shares in the upper and lower 5 % tails (0.05 each): where a pipeline
    is off, and to which side (u near 1: the pipeline predicts the truth's rate above what the data say)."""
    t = np.array([r["truth"][names.index(param)] for r in records])
    u = np.array([r["u"][pipeline][names.index(quantity)] for r in records])
    edges = np.quantile(t, np.linspace(0, 1, MU0_BINS + 1))
    k = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, MU0_BINS - 1)
    return [{"range": [float(edges[i]), float(edges[i + 1])], "n": int(np.sum(k == i)),
             "u_mean": float(np.mean(u[k == i])), "upper_5": float(np.mean(u[k == i] > 0.95)),
             "lower_5": float(np.mean(u[k == i] < 0.05))} for i in range(MU0_BINS)]


def pair_labels(points: np.ndarray) -> list[str]:
    """The fidelity study's name (p00, p01, ...) of each pair point: the point of studies/fidelity/study.toml's
    ``pairs`` set whose every field is the row's value of the parameter with that dem_field, the one naming the
    most fields where several do (p10 repeats p08's frictions at another density: a row at rho 3000 is p10's)
    ("?" for none)."""
    import tomllib

    from studies.fidelity.study import STUDY, point_set

    exp = experiment(settings())
    column = {p.dem_field: j for j, p in enumerate(exp.parameters) if getattr(p, "dem_field", None)}
    with open(STUDY, "rb") as fh:
        candidates = point_set(tomllib.load(fh), "pairs", "studies.sbc power")
    out = []
    for row in np.atleast_2d(points):
        hit = [(-len(c), i) for i, c in enumerate(candidates)
               if all(f in column and abs(row[column[f]] - v) < 1e-9 for f, v in c.items())]
        out.append(f"p{min(hit)[1]:02d}" if hit else "?")
    return out


def correct_tail_p(rejected: int, n: int) -> float:
    """P(a calibrated pipeline, rejected in each study with probability FAMILY_ALPHA, is rejected in >= this
    many of n studies): the binomial slack of the correct pipeline's nominal rate."""
    from scipy.stats import binom

    return float(binom.sf(rejected - 1, n, FAMILY_ALPHA))


def table(records: list[dict], k_pairs: int = K_PAIRS) -> dict:
    """Per pipeline, how many studies the rule rejects, on the data-informed quantities (the power rule) and,
    for comparison, on the parameters alone (the earlier SBC's); ``records``: the study with ``k_pairs`` pairs."""
    st = settings()
    names = list(experiment(st).names) + list(QUANTITIES)
    by_study: dict[int, list[dict]] = {}
    for r in records:
        by_study.setdefault(r["study"], []).append(r)
    n_reps = max(len(v) for v in by_study.values())
    studies = sorted(s for s, v in by_study.items() if len(v) == n_reps)  # complete ones only (not one cut short)
    params = names[: len(names) - len(QUANTITIES)]
    points = pair_points(k_pairs)
    out: dict = {"k_pairs": k_pairs, "results": results_path(k_pairs).name, "pair_points": points.tolist(),
                 "pair_labels": pair_labels(points), "seed_key": list(seed_key(k_pairs)),
                 "n_studies": len(studies), "reps_per_study": n_reps, "family_alpha": FAMILY_ALPHA,
                 "reject_target": REJECT_TARGET, "levels": list(LEVELS), "pipelines": {},
                 "settings": {**asdict(st), "sampler": f"importance sampling, {st.is_draws} prior draws",
                              "design": "one Latin hypercube and one hyperparameter fit per study, fresh runs, "
                                        "truth, measurement and pairs (ratio refitted) per replication"}}
    for p, what in PIPELINES.items():
        row: dict = {"what": what}
        for rule, used in (("data_informed", list(QUANTITIES)), ("parameters_only", params)):
            rejected = 0
            for s in studies:
                rejected += not verdict(as_sbc(by_study[s], p, names), used)["ok"]
            lo, hi = clopper_pearson(rejected, len(studies))
            row[rule] = {"rejected": rejected, "fraction": rejected / len(studies), "ci95": [lo, hi]}
        pooled = [r for s in studies for r in by_study[s]]
        row["pooled"] = verdict(as_sbc(pooled, p, names), list(QUANTITIES))["quantities"]
        row["ess_median"] = float(np.median([r["ess"][p] for r in pooled]))
        row["by_mu0"] = by_truth(pooled, p, names)
        j = names.index("rate_at_truth")  # how far the pipeline moves the truth's posterior CDF from the correct one's
        row["u_shift_median"] = float(np.median([abs(r["u"][p][j] - r["u"]["correct"][j]) for r in pooled]))
        out["pipelines"][p] = row
    rej = {p: r["data_informed"]["fraction"] for p, r in out["pipelines"].items()}
    out["defects_rejected"] = all(v >= REJECT_TARGET for p, v in rej.items() if p != "correct")
    out["correct_accepted"] = 1.0 - rej["correct"]
    out["correct_tail_p"] = correct_tail_p(out["pipelines"]["correct"]["data_informed"]["rejected"], len(studies))
    out["correct_nominal"] = out["correct_tail_p"] >= FAMILY_ALPHA
    out["sweep_comparison"] = sweep_comparison(records) if k_pairs == K_PAIRS else None
    return out


def _study_checks(records: list[dict], names: list[str]) -> list[dict]:
    """Per complete study of ``records``: the correct pipeline's verdict, its failing checks and the rate at
    truth's rank chi-square p and mean posterior CDF at the truth."""
    by_study: dict[int, list[dict]] = {}
    for r in records:
        by_study.setdefault(r["study"], []).append(r)
    n_reps = max(len(v) for v in by_study.values())
    out = []
    for s in sorted(s for s, v in by_study.items() if len(v) == n_reps):
        v = verdict(as_sbc(by_study[s], "correct", names), list(QUANTITIES))
        q = v["quantities"]
        fails = [f"{n} {p} % coverage" for n, row in q.items() for p, c in row["coverage"].items() if not c["ok"]]
        fails += [f"{n} rank histogram" for n, row in q.items() if not row["rank_ok"]]
        out.append({"study": s, "ok": v["ok"], "fails": fails, "rate_rank_p": q["rate_at_truth"]["rank_chi2_p"],
                    "rank_p_min": v["rank_p_min"],
                    "rate_u_mean": float(np.mean([r["u"]["correct"][names.index("rate_at_truth")]
                                                  for r in by_study[s]]))})
    return out


def sweep_comparison(records: list[dict]) -> dict | None:
    """The correct pipeline at K_PAIRS pairs in this study (``records``) and in the pairs sweep's K_PAIRS row:
    the same code, pair points and, for the studies both have, campaigns, with other seeds. Their per-study
    rejections (Fisher's exact test, all studies and the shared ones) and checks."""
    from scipy.stats import fisher_exact

    sweep = [r for r in load(HERE / "pairs_sweep.jsonl") if r.get("k_pairs") == K_PAIRS]
    if not sweep:
        return None
    names = list(experiment(settings()).names) + list(QUANTITIES)
    mine, theirs = _study_checks(records, names), _study_checks(sweep, names)
    shared = {c["study"] for c in theirs} & {c["study"] for c in mine}

    def side(checks, recs):
        rej = [c for c in checks if not c["ok"]]
        thr = checks[0]["rank_p_min"]
        pooled = [r for r in recs if r["study"] in {c["study"] for c in checks}]
        return {"n": len(checks), "rejected": len(rej),
                "pooled_rate_rank_p": verdict(as_sbc(pooled, "correct", names),
                                              list(QUANTITIES))["quantities"]["rate_at_truth"]["rank_chi2_p"],
                "rejected_shared": sum(not c["ok"] for c in checks if c["study"] in shared),
                "rate_rank_failed": sum("rate_at_truth rank histogram" in c["fails"] for c in rej),
                "rate_rank_near": sum(thr / 3 <= c["rate_rank_p"] <= 3 * thr for c in checks),
                "rate_u_mean": float(np.mean([c["rate_u_mean"] for c in checks])), "studies": checks}

    a, b = side(mine, records), side(theirs, sweep)
    table2 = lambda x, y: [[x[0], x[1] - x[0]], [y[0], y[1] - y[0]]]
    return {"power": a, "sweep": b, "n_shared": len(shared), "rank_p_min": mine[0]["rank_p_min"],
            "fisher_p": float(fisher_exact(table2((a["rejected"], a["n"]), (b["rejected"], b["n"])))[1]),
            "fisher_p_shared": float(fisher_exact(table2((a["rejected_shared"], len(shared)),
                                                         (b["rejected_shared"], len(shared))))[1])}


def _comparison_md(c: dict) -> list[str]:
    a, b, n = c["power"], c["sweep"], c["n_shared"]
    return [f"## The correct pipeline at {K_PAIRS} pairs here and in the pairs sweep", "",
            f"Here it is rejected in {a['rejected']} / {a['n']} studies, in the pairs sweep's {K_PAIRS}-pair row "
            f"(pairs_sweep.md) in {b['rejected']} / {b['n']} (Fisher's exact p {c['fisher_p']:.2g}). The two are "
            f"one computation: the same code, the same {K_PAIRS} pair points and, for the {n} studies both have, the "
            f"same design campaigns; only the replications' seeds differ ([POWER_SEED, study, rep] here, "
            f"[POWER_SEED, {K_PAIRS}, study, rep] there), and tests/test_sbc.py recomputes a committed replication "
            f"of each bit for bit. On those {n} studies: {a['rejected_shared']} / {n} here, {b['rejected_shared']} / "
            f"{n} there (Fisher's exact p {c['fisher_p_shared']:.2g}). The rate at truth's rank histogram is a failing "
            f"check in {a['rate_rank_failed']} of the {a['rejected']} rejections here and {b['rate_rank_failed']} of "
            f"{b['rejected']} there, and its p sits within a factor 3 of its threshold "
            f"{c['rank_p_min']:.2g} in {a['rate_rank_near']} / {a['n']} studies here and {b['rate_rank_near']} / "
            f"{b['n']} there: a miscalibration of this size (mean posterior CDF of the rate at the truth "
            f"{a['rate_u_mean']:.3f} here, {b['rate_u_mean']:.3f} there; 0.5 if calibrated) is at the edge of what "
            "one study of 100 replications rejects, so the share of studies rejected moves much between seed "
            f"sets: pooled, {a['rejected'] + b['rejected']} / {a['n'] + b['n']}. All replications pooled, the rate at "
            f"truth's rank χ² p is {a['pooled_rate_rank_p']:.2g} here and {b['pooled_rate_rank_p']:.2g} there.", ""]


def _k_section(t: dict) -> list[str]:
    n, alpha = t["n_studies"], t["family_alpha"]
    c = t["pipelines"]["correct"]["data_informed"]
    lines = [f"## {t['k_pairs']} pairs: {n} studies of {t['reps_per_study']} replications per pipeline", "",
             f"The twin's pairs at the first {t['k_pairs']} points of `{POINTS.name}`: "
             f"{', '.join(t['pair_labels'])} of the fidelity study; replications `{t['results']}`, seeds "
             f"[POWER_SEED, {', '.join(map(str, t['seed_key'])) + ', ' if t['seed_key'] else ''}study, rep].", "",
             "| pipeline | rejected, data-informed rule (95 % CI) | rejected, parameters only (95 % CI) | "
             "pooled rate-at-truth rank χ² p | median \\|u − u_correct\\| | median IS ESS |",
             "|---|---|---|---|---|---|"]
    for p, r in t["pipelines"].items():
        cells = [f"{r[k]['rejected']} / {n} = {100 * r[k]['fraction']:.0f} % "
                 f"({100 * r[k]['ci95'][0]:.0f}–{100 * r[k]['ci95'][1]:.0f} %)" for k in ("data_informed", "parameters_only")]
        lines.append(f"| {p}: {r['what']} | " + " | ".join(cells)
                     + f" | {r['pooled']['rate_at_truth']['rank_chi2_p']:.2g} | {r['u_shift_median']:.3f} | "
                       f"{r['ess_median']:.0f} |")
    low = [p for p, r in t["pipelines"].items()
           if p != "correct" and r["data_informed"]["fraction"] < t["reject_target"]]
    lines += ["", f"Verdict: every defect rejected in >= {100 * t['reject_target']:g} % of studies: "
                  f"**{'yes' if t['defects_rejected'] else 'no'}**"
                  + ("" if not low else " (below: " + ", ".join(
                      f"{p} {t['pipelines'][p]['data_informed']['rejected']} / {n}, median |u − u_correct| "
                      f"{t['pipelines'][p]['u_shift_median']:.3f}" for p in low) + ")")
                  + f"; the correct pipeline rejected in {c['rejected']} / {n} studies (accepted in "
                  f"{100 * t['correct_accepted']:.0f} %, nominal >= {100 * (1 - alpha):g} %)"
                  + (": " if not c["rejected"] else
                     f": a calibrated pipeline is rejected in {c['rejected']} or more of {n} with probability "
                     f"{t['correct_tail_p']:.2g} (binomial, {100 * alpha:g} % per study), ")
                  + ("**consistent with its nominal rate**." if t["correct_nominal"] else
                     f"**below {100 * alpha:g} %: the correct pipeline is itself rejected more often than a calibrated "
                     "one may be**, so on this simulator the shipped pipeline is not calibrated with these pairs; the "
                     "table below says where (and the power of a defect whose rejections it shares is not the "
                     "defect's alone)."), "",
              "Where along mu0 the truth's predicted rate leaves the posterior (all studies pooled, the truth's "
              f"mu0 in {MU0_BINS} equal-count bins): the share of replications whose truth lies in the posterior's "
              "upper / lower 5 % tail of rate_at_truth (5 % / 5 % if calibrated; upper: the pipeline predicts the "
              "truth's rate above what the measurement says).", "",
              "| pipeline | " + " | ".join(f"mu0 {b['range'][0]:.2f}–{b['range'][1]:.2f}"
                                          for b in next(iter(t["pipelines"].values()))["by_mu0"]) + " |",
              "|---|" + "---|" * MU0_BINS]
    for p, r in t["pipelines"].items():
        lines.append(f"| {p} | " + " | ".join(f"{100 * b['upper_5']:.0f} % / {100 * b['lower_5']:.0f} %"
                                             for b in r["by_mu0"]) + " |")
    return lines + [""]


def write_md(tables: list[dict]) -> str:
    t0 = tables[0]
    ks = [t["k_pairs"] for t in tables]
    lines = ["# Power of the SBC: the rule on deliberately wrong pipelines, by the number of paired runs", "",
             "Generated by `python -m studies.sbc power summarise` from "
             + ", ".join(f"`{t['results']}`" for t in tables) + " (`python -m studies.sbc power run --pairs K`). "
             "Each study is the SBC of the shipped column layout (studies/sbc/sbc.py, its cheap simulator and fine "
             "twin) on one pipeline; every pipeline sees the same data. A study is rejected when the rule of "
             "`studies.sbc.sbc.verdict` fails: on the data-informed quantities "
             f"({', '.join(QUANTITIES)}), coverage at {', '.join(f'{100 * p:g}' for p in LEVELS)} % and the rank "
             f"histogram, each check at FAMILY_ALPHA {t0['family_alpha']:g} / 8, so a calibrated pipeline is rejected "
             f"in at most {100 * t0['family_alpha']:g} % of studies. Target: every defect rejected in >= "
             f"{100 * t0['reject_target']:g} % of studies. The parameters-only column is the same rule on the four "
             "parameters' ranks alone (the earlier SBC). u − u_correct: a pipeline's posterior CDF of the rate "
             "at the truth less the correct pipeline's, on the same replication (how far the defect moves what the "
             "rule sees).", "",
             f"The pair points (`{POINTS.name}`, fixed, never the experiment's growing pairs file): the first "
             f"{K_PAIRS} are the pairs experiments/proppant_column_pairs.csv held when the {K_PAIRS}-pair studies were "
             "made; the others follow the next-pair ranking computed on those (studies/fidelity/next_pair.json then), "
             "the order the real pairs are being run in, so K pairs are the calibration with its first K pairs. "
             "A study's design campaign is the same at every K; each K has seeds of its own.", "",
             "| pipeline | " + " | ".join(f"rejected, {k} pairs" for k in ks) + " |", "|---|" + "---|" * len(ks)]
    for p in PIPELINES:
        lines.append(f"| {p} | " + " | ".join(f"{t['pipelines'][p]['data_informed']['rejected']} / {t['n_studies']}"
                                             for t in tables) + " |")
    lines.append("")
    for t in tables:
        lines += _k_section(t)
    if tables[0].get("sweep_comparison"):
        lines += _comparison_md(tables[0]["sweep_comparison"])
    lines += ["What was reduced against the whole-pipeline SBC (sbc_column.md), and why: one core and <= 40 minutes "
              "for a table. " + t0["settings"]["sampler"] + " instead of emcee's 4 ensembles (the same "
              "posterior; sbc_column.md compares the two samplers on its replications), and "
              + t0["settings"]["design"] + "."]
    return "\n".join(lines) + "\n"


def figure(tables: list[dict]):
    from bayescal.reporting.plots import _mpl, _save

    plt = _mpl()
    fig, axes = plt.subplots(len(tables), 2, figsize=(9.0, 3.2 * len(tables)), squeeze=False,
                             gridspec_kw={"width_ratios": [1.1, 1.0]})
    for (ax, bx), t in zip(axes, tables):
        names = list(t["pipelines"])
        x = np.arange(len(names))
        for dx, rule, color in ((-0.18, "data_informed", "#b5531c"), (0.18, "parameters_only", "#1f4e9c")):
            f = np.array([t["pipelines"][p][rule]["fraction"] for p in names])
            ci = np.array([t["pipelines"][p][rule]["ci95"] for p in names])
            ax.bar(x + dx, f, width=0.34, color=color, label=rule.replace("_", " "))
            ax.errorbar(x + dx, f, yerr=[f - ci[:, 0], ci[:, 1] - f], fmt="none", ecolor="k", lw=0.8, capsize=2)
        ax.axhline(t["reject_target"], color="k", ls="--", lw=0.8)
        ax.axhline(t["family_alpha"], color="grey", ls=":", lw=0.8)
        ax.set_xticks(x, [p.replace("_", "\n") for p in names], fontsize=7)
        ax.set_ylabel("share of studies rejected")
        ax.set_ylim(0, 1.05)
        ax.legend(fontsize=7, loc="center right")
        ax.set_title(f"{t['k_pairs']} pairs: {t['n_studies']} studies x {t['reps_per_study']} replications", fontsize=8)
        for p, color in zip(names, plt.rcParams["axes.prop_cycle"].by_key()["color"]):
            row = t["pipelines"][p]["pooled"]["rate_at_truth"]
            c, e = np.asarray(row["rank_histogram"]), np.asarray(row["rank_expected"])
            bx.step(np.arange(len(c) + 1), np.r_[c / e, c[-1] / e[-1]], where="post", color=color, label=p)
        bx.axhline(1.0, color="k", lw=0.6)
        bx.set_xlabel("rank bin of the predicted rate at the truth (all studies pooled)")
        bx.set_ylabel("count / uniform")
        bx.legend(fontsize=6)
    fig.tight_layout()
    return _save(fig, HERE, "power")


def k_present() -> list[int]:
    """The pair counts whose replications file holds replications."""
    ks = {K_PAIRS} if load(RESULTS) else set()
    for f in HERE.glob("power_k*_replications.jsonl"):
        k = f.name[len("power_k"): -len("_replications.jsonl")]
        if k.isdigit() and int(k) != K_PAIRS and load(f):
            ks.add(int(k))
    return sorted(ks)


def summarise() -> list[dict]:
    ks = k_present()
    if not ks:
        raise SystemExit(f"{RESULTS}: no replications; run `python -m studies.sbc power run` first")
    tables = [table(load(results_path(k)), k) for k in ks]
    atomic.write_text((HERE / "power.json"), json.dumps({"k_pairs": ks, "points_file": POINTS.name,
                                                         "tables": {str(t["k_pairs"]): t for t in tables}},
                                                        indent=2) + "\n")
    atomic.write_text((HERE / "power.md"), write_md(tables))
    figure(tables)
    return tables


def main(action: str, studies: int | None = None, reps: int | None = None, k_pairs: int | None = None) -> int:
    if action == "run":
        return run(studies or STUDIES, reps or REPS, K_PAIRS if k_pairs is None else k_pairs)
    tables = summarise()
    print((HERE / "power.md").read_text())
    return 0 if all(t["defects_rejected"] for t in tables) else 1
