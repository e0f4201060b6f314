"""How many paired runs the ratio model needs (issue 27 items 1-3): the SBC of the correct pipeline with the
fine twin's pairs at K points, K in K_VALUES.

The power study (:mod:`studies.sbc.power`) finds the shipped pipeline itself rejected by the SBC rule in
about half of its studies: with the committed four pairs, the ratio model does not learn a ratio concentrated
at low mu0 (the cheap simulator's twin, like the real pairs), and the truth's corrected predicted rate falls
outside the posterior's there. This sweep asks whether more pairs, placed where the real ones are to go,
cure it, before each costs 2-3 hours of a core: the same replications (power.replicate, importance sampler,
the ratio model refitted on its pairs every replication) with the twin's pairs at

    the committed four (experiments/proppant_column_pairs.csv's points), then the other pair points of the
    fidelity study in the order studies/fidelity/next_pair.json ranks them (computed on the four; a
    sequential choice, re-ranked after each new pair, may order the later ones otherwise),

and for each K the share of studies the rule rejects (a calibrated pipeline: at most FAMILY_ALPHA), the
pooled rank chi-square of the rate at truth, and where along mu0 the truth leaves the posterior. A result of
the cheap simulator, whose ratio is shaped like the real pairs' but is not the DEM's: it says how many pairs
a ratio of that shape needs, not that the real one has it.

    python -m studies.sbc pairs-sweep run [--studies S] [--reps N]   # resumable, one line per replication
    python -m studies.sbc pairs-sweep summarise                      # pairs_sweep.json, pairs_sweep.md
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from studies.sbc.power import (POINTS, as_sbc, by_truth, clopper_pearson, load as load_jsonl, replicate, settings,
                               study_campaign)
from studies.sbc.sbc import FAMILY_ALPHA, HERE, QUANTITIES, experiment, verdict

RESULTS = HERE / "pairs_sweep.jsonl"
# POINTS (power.POINTS, pairs_sweep_points.json): the pair points the replications in RESULTS were made at,
# fixed at the sweep's first replication: the experiment's committed pairs and the next-pair ranking move as
# pairs are added, the replications do not (the power study's K pairs are its first K)
NEXT_PAIR = Path(__file__).resolve().parents[1] / "fidelity" / "next_pair.json"
K_VALUES = (4, 6, 8, 10)
STUDIES = 10
REPS = 100
PIPELINE = "correct"


def pair_points(exp) -> np.ndarray:
    """The committed pairs' points, then the ranked candidates (their mu0, mur; the other parameters as the
    committed pairs have them: the pairs all sit at one rho and restitution)."""
    committed = np.array(exp.correction.paired.theta, dtype=float)
    ranked = json.loads(NEXT_PAIR.read_text())["candidates"]
    names = list(exp.names)
    rows = []
    for c in ranked:
        row = committed[0].copy()
        for field, value in c["fields"].items():
            row[names.index(_name_of(exp, field))] = value
        rows.append(row)
    return np.vstack([committed] + rows)


def sweep_points(exp) -> np.ndarray:
    """The points of this sweep's replications: those fixed in POINTS, else `pair_points` now (and fixed). When
    the experiment's pairs or the ranking have moved since, says so: a new sweep starts with RESULTS and POINTS
    moved aside."""
    from dem import atomic

    now = pair_points(exp)
    if not POINTS.exists():
        atomic.write_text(POINTS, json.dumps({"pair_points": now.tolist(), "names": list(exp.names)}, indent=1) + "\n")
        return now
    fixed = np.array(json.loads(POINTS.read_text())["pair_points"], dtype=float)
    if fixed.shape != now.shape or not np.allclose(fixed, now):
        print(f"studies.sbc pairs-sweep: the replications in {RESULTS.name} are at the points of {POINTS.name}; the "
              f"experiment's pairs and the next-pair ranking give others now (move both files aside to sweep those)",
              flush=True)
    return fixed


def _name_of(exp, key: str) -> str:
    """A parameter's name from next_pair.json's key (the ratio model's parameter names)."""
    if key in exp.names:
        return key
    raise SystemExit(f"studies.sbc pairs-sweep: {NEXT_PAIR} names {key!r}, not a parameter of the experiment")


def run(studies: int = STUDIES, reps: int = REPS) -> int:
    st = settings()
    points = sweep_points(experiment(st))
    if points.shape[0] < max(K_VALUES):
        raise SystemExit(f"studies.sbc pairs-sweep: {points.shape[0]} pair points, K up to {max(K_VALUES)}")
    done = {(r["k_pairs"], r["study"], r["rep"]) for r in load_jsonl(RESULTS)}
    t0 = time.perf_counter()
    with open(RESULTS, "a") as fh:
        for s in range(studies):
            X, sur0 = None, None
            for k in K_VALUES:
                todo = [i for i in range(reps) if (k, s, i) not in done]
                if not todo:
                    continue
                if sur0 is None:
                    X, sur0 = study_campaign(s, st)
                for i in todo:
                    rec = replicate(s, i, st, X, sur0, only=(PIPELINE,), pairs_theta=points[:k], seed_key=(k,))
                    fh.write(json.dumps({"k_pairs": k, **rec}) + "\n")
                    fh.flush()
            print(f"study {s + 1}/{studies} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


def summarise() -> dict:
    st = settings()
    exp = experiment(st)
    names = list(exp.names) + list(QUANTITIES)
    recs = load_jsonl(RESULTS)
    out: dict = {"pipeline": PIPELINE, "family_alpha": FAMILY_ALPHA, "pair_points": sweep_points(exp).tolist(),
                 "names": list(exp.names), "rows": []}
    for k in K_VALUES:
        mine = [r for r in recs if r["k_pairs"] == k]
        by_study: dict[int, list] = {}
        for r in mine:
            by_study.setdefault(r["study"], []).append(r)
        if not by_study:
            continue
        n_reps = max(len(v) for v in by_study.values())
        studies = sorted(s for s, v in by_study.items() if len(v) == n_reps)
        rejected = sum(not verdict(as_sbc(by_study[s], PIPELINE, names), list(QUANTITIES))["ok"] for s in studies)
        pooled = [r for s in studies for r in by_study[s]]
        lo, hi = clopper_pearson(rejected, len(studies))
        out["rows"].append({"k_pairs": k, "n_studies": len(studies), "reps_per_study": n_reps, "rejected": rejected,
                            "fraction": rejected / len(studies), "ci95": [lo, hi],
                            "pooled": verdict(as_sbc(pooled, PIPELINE, names), list(QUANTITIES))["quantities"],
                            "by_mu0": by_truth(pooled, PIPELINE, names)})
    return out


def markdown(t: dict) -> str:
    lines = ["# How many pairs: the SBC of the correct pipeline against the number of paired runs", "",
             "Generated by `python -m studies.sbc pairs-sweep summarise` from `pairs_sweep.jsonl` (module doc of "
             "`studies/sbc/pairs_sweep.py`: the cheap simulator's fine twin, its ratio concentrated at low μ0; "
             "the pairs at the committed four points, then the next-pair ranking's). A study is rejected when "
             f"`studies.sbc.sbc.verdict` fails on {', '.join(QUANTITIES)} (a calibrated pipeline: at most "
             f"{100 * t['family_alpha']:g} % of studies).", "",
             "| pairs | studies x replications | rejected (95 % CI) | pooled rate-at-truth rank χ² p | mean u of the rate "
             "at truth by μ0 quarter (0.5 if calibrated) |", "|---|---|---|---|---|"]
    for r in t["rows"]:
        lo, hi = r["ci95"]
        p = r["pooled"]["rate_at_truth"]["rank_chi2_p"]
        u = ", ".join(f"{b['u_mean']:.2f}" for b in r["by_mu0"])
        lines.append(f"| {r['k_pairs']} | {r['n_studies']} x {r['reps_per_study']} | {r['rejected']} / {r['n_studies']} "
                     f"({100 * lo:.0f}–{100 * hi:.0f} %) | {p:.2g} | {u} |")
    return "\n".join(lines) + "\n"


def main(action: str, studies: int | None, reps: int | None) -> int:
    if action == "run":
        return run(studies or STUDIES, reps or REPS)
    from dem import atomic

    t = summarise()
    atomic.write_text(HERE / "pairs_sweep.json", json.dumps(t, indent=2) + "\n")
    atomic.write_text(HERE / "pairs_sweep.md", markdown(t))
    print(markdown(t))
    return 0
