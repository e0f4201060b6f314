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

    python -m studies.sbc power run [--studies S] [--reps N]   # resumable, one line per replication
    python -m studies.sbc power summarise                      # power.json, power.md, power.png / .pdf
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from dem import atomic
from studies.sbc.sbc import (FAMILY_ALPHA, HERE, LEVELS, QUANTITIES, SBCSettings, covered_from_u, design_points,
                             experiment, fit_surrogate, importance_weights, measurement, quantities, simulate,
                             verdict, weighted_ranks)

RESULTS = HERE / "power_replications.jsonl"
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


def pipelines(exp, sur, y: float, sigma_kg_s: float) -> dict:
    """The posterior of each pipeline of :data:`PIPELINES` on one replication's data."""
    from bayescal.emulator.correction import correction_for
    from bayescal.experiment.config import Correction
    from bayescal.inference.posterior import PosteriorModel

    ratio = correction_for(exp)  # what `bayescal fit` builds from the experiment's (here: the twin's) pairs
    biased = copy.copy(ratio)
    biased.factor = FACTOR_BIAS * ratio.factor
    meas = measurement(y, sigma_kg_s)
    corrections = {"correct": ratio, "ratio_ignored": Correction(factor=ratio.factor, sigma=ratio.factor_sigma),
                   "factor_biased": biased, "sigma_halved": ratio, "ratio_too_smooth": too_smooth(ratio)}
    return {name: PosteriorModel(exp, sur, correction=c,
                                 measurement=measurement(y, SIGMA_SCALE * sigma_kg_s) if name == "sigma_halved" else meas)
            for name, c in corrections.items()}


def study_campaign(study: int, st: SBCSettings):
    """A study's design points and the surrogate fitted on one campaign there (its hyperparameters)."""
    rng = np.random.default_rng([POWER_SEED, study])
    X = design_points(experiment(st), st, rng)
    data = simulate(st, rng, X=X)
    return X, fit_surrogate(data["exp"], data, st, study)


def replicate(study: int, rep: int, st: SBCSettings, X: np.ndarray, sur0, only: tuple | None = None,
              pairs_theta: np.ndarray | None = None, seed_key: tuple = ()) -> dict:
    """One replication of one study: every pipeline's (or those named in ``only``) ranks and posterior CDF
    at the truth, per parameter and data-informed quantity, from the importance sampler. ``pairs_theta``:
    the twin's pairs at these points instead of the committed pairs' (with ``seed_key`` in the seed, so such
    a study has data of its own)."""
    rng = np.random.default_rng([POWER_SEED, *seed_key, study, rep])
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


def run(studies: int = STUDIES, reps: int = REPS) -> int:
    """The replications not yet in power_replications.jsonl, one study after the other, one process."""
    st = settings()
    done = {(r["study"], r["rep"]) for r in load()}
    t0 = time.perf_counter()
    with open(RESULTS, "a") as fh:
        for s in range(studies):
            todo = [k for k in range(reps) if (s, k) not in done]
            if not todo:
                continue
            X, sur0 = study_campaign(s, st)
            for k in todo:
                fh.write(json.dumps(replicate(s, k, st, X, sur0)) + "\n")
                fh.flush()
            print(f"study {s + 1}/{studies} done ({time.perf_counter() - t0:.0f} s)", flush=True)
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


def table(records: list[dict]) -> dict:
    """Per pipeline, how many studies the rule rejects, on the data-informed quantities (the power rule) and,
    for comparison, on the parameters alone (the earlier SBC's)."""
    st = settings()
    names = list(experiment(st).names) + list(QUANTITIES)
    by_study: dict[int, list[dict]] = {}
    for r in records:
        by_study.setdefault(r["study"], []).append(r)
    n_reps = max(len(v) for v in by_study.values())
    studies = sorted(s for s, v in by_study.items() if len(v) == n_reps)  # complete ones only (not one cut short)
    params = names[: len(names) - len(QUANTITIES)]
    out: dict = {"n_studies": len(studies), "reps_per_study": n_reps, "family_alpha": FAMILY_ALPHA,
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
        out["pipelines"][p] = row
    rej = {p: r["data_informed"]["fraction"] for p, r in out["pipelines"].items()}
    out["defects_rejected"] = all(v >= REJECT_TARGET for p, v in rej.items() if p != "correct")
    out["correct_accepted"] = 1.0 - rej["correct"]
    return out


def write_md(t: dict) -> str:
    n = t["n_studies"]
    lines = [f"# Power of the SBC: {n} studies of {t['reps_per_study']} replications per pipeline", "",
             "Generated by `python -m studies.sbc power summarise` from `power_replications.jsonl` "
             "(`python -m studies.sbc power run`). Each study is the SBC of the shipped column layout "
             "(studies/sbc/sbc.py, its cheap simulator and fine twin) on one pipeline; every pipeline sees the same "
             "data. A study is rejected when the rule of `studies.sbc.sbc.verdict` fails: on the data-informed "
             f"quantities ({', '.join(QUANTITIES)}), coverage at {', '.join(f'{100 * p:g}' for p in LEVELS)} % and "
             f"the rank histogram, each check at FAMILY_ALPHA {t['family_alpha']:g} / 8, so a calibrated pipeline is "
             f"rejected in at most {100 * t['family_alpha']:g} % of studies. Target: every defect rejected in >= "
             f"{100 * t['reject_target']:g} % of studies. The parameters-only column is the same rule on the four "
             "parameters' ranks alone (the earlier SBC).", "",
             "| pipeline | rejected, data-informed rule (95 % CI) | rejected, parameters only (95 % CI) | "
             "pooled rate-at-truth rank χ² p | median IS ESS |", "|---|---|---|---|---|"]
    for p, r in t["pipelines"].items():
        cells = [f"{r[k]['rejected']} / {n} = {100 * r[k]['fraction']:.0f} % "
                 f"({100 * r[k]['ci95'][0]:.0f}–{100 * r[k]['ci95'][1]:.0f} %)" for k in ("data_informed", "parameters_only")]
        lines.append(f"| {p}: {r['what']} | " + " | ".join(cells)
                     + f" | {r['pooled']['rate_at_truth']['rank_chi2_p']:.2g} | {r['ess_median']:.0f} |")
    lines += ["", f"Verdict: every defect rejected in >= {100 * t['reject_target']:g} % of studies: "
                  f"**{'yes' if t['defects_rejected'] else 'no'}**; the correct pipeline accepted in "
                  f"{100 * t['correct_accepted']:.0f} % of studies (nominal >= {100 * (1 - t['family_alpha']):g} %)"
                  + ("." if t["correct_accepted"] >= 1 - t["family_alpha"] - 1e-12 else
                     ": the correct pipeline is itself rejected more often than a calibrated one may be, so on this "
                     "simulator the shipped pipeline is not calibrated; the table below says where (and the power of "
                     "a defect whose rejections it shares is not the defect's alone)."), "",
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
    lines += ["",
              "What was reduced against the whole-pipeline SBC (sbc_column.md), and why: one core and <= 40 minutes "
              "for the whole table. " + t["settings"]["sampler"] + " instead of emcee's 4 ensembles (the same "
              "posterior; sbc_column.md compares the two samplers on its replications), and "
              + t["settings"]["design"] + "."]
    return "\n".join(lines) + "\n"


def figure(t: dict):
    from bayescal.reporting.plots import _mpl, _save

    plt = _mpl()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(9.0, 3.2), gridspec_kw={"width_ratios": [1.1, 1.0]})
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
    ax.set_title(f"{t['n_studies']} studies x {t['reps_per_study']} replications", fontsize=8)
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


def summarise() -> dict:
    records = load()
    if not records:
        raise SystemExit(f"{RESULTS}: no replications; run `python -m studies.sbc power run` first")
    t = table(records)
    atomic.write_text((HERE / "power.json"), json.dumps(t, indent=2) + "\n")
    atomic.write_text((HERE / "power.md"), write_md(t))
    figure(t)
    return t


def main(action: str, studies: int | None = None, reps: int | None = None) -> int:
    if action == "run":
        return run(studies or STUDIES, reps or REPS)
    t = summarise()
    print((HERE / "power.md").read_text())
    return 0 if t["defects_rejected"] else 1
