"""Analysis of the YADE agreement study (issue 31 item 1): `python -m studies.agreement_yade analyse`.

Per series and set, from the done runs in runs/ (their mass_time.csv refitted over the series' window by the
fit both agreement studies share, studies/rate_agreement.py): YADE's mean rate and ours, each ± its standard
error over seeds (sd / sqrt(n)), and the difference ours / YADE - 1 PAIRED BY SEED: both codes start a seed
from the same fill (our insertion), so the difference is the mean over seeds of ours_s / yade_s - 1, ± the
standard error of those per-seed differences. Verdicts: within the target (|difference| <= 2 %, the
issue's), beyond the scatter (|difference| > 2 s.e.; n/a with fewer than 2 pairs), and whether each code's
mean has reached the planned s.e. (<= 1 % of the mean). Writes results.json and results.md (dem.atomic);
everything is computed from the run folders, nothing is typed in.
"""

from __future__ import annotations

import json
from pathlib import Path

from dem import atomic
from studies.agreement_yade.study import CODES, read_summary
from studies.rate_agreement import fmt_se, mean_se, not_done_lines, run_rate, verdict

HERE = Path(__file__).resolve().parent
TARGET_REL = 0.02  # the issue's target: every set within 2 % of YADE's, or the cause found
SE_TARGET_REL = 0.01  # the planned standard error of each code's mean
SCATTER_SIGMAS = 2.0  # a difference beyond this many standard errors is not seed scatter


def compare(yade_kg_s: dict[int, float], ours_kg_s: dict[int, float]) -> dict:
    """One row of the table from the two codes' rates by seed: each code's mean ± s.e. over its seeds,
    the paired difference over the seeds both have."""
    row: dict = {}
    for code, rates in zip(CODES, (yade_kg_s, ours_kg_s)):
        mean, se = mean_se(list(rates.values()))
        row[code] = {"seeds": list(rates), "rates_kg_s": list(rates.values()), "n": len(rates), "mean_kg_s": mean,
                     "se_kg_s": se, "se_target_met": None if se is None else se <= SE_TARGET_REL * mean}
    pairs = sorted(set(yade_kg_s) & set(ours_kg_s))
    diffs = [ours_kg_s[s] / yade_kg_s[s] - 1.0 for s in pairs]
    row["paired"] = {"seeds": pairs, "rel_diffs": diffs}
    if diffs:
        d, se = mean_se(diffs)
        row["paired"].update(rel_diff=d, rel_diff_se=se, within_target=abs(d) <= TARGET_REL,
                             beyond_scatter=None if se is None else abs(d) > SCATTER_SIGMAS * se)
    return row


def table(doc: dict, runs: list) -> dict:
    """{series: rows per set with a done run of either code} and the runs not done (pending or failed)."""
    out: dict = {"series": {}, "not_done": []}
    for series, spec in doc["series"].items():
        rows = []
        for set_name in spec["sets"]:
            rates: dict = {code: {} for code in CODES}
            for r in runs:
                if r.series != series or r.set_name != set_name:
                    continue
                s = read_summary(r)
                if s is None or s["status"] != "ok":
                    out["not_done"].append({"run": r.name, "series": series,
                                            "status": "pending" if s is None else s["status"]})
                    continue
                rates[r.code][r.seed] = run_rate(doc, r).rate_kg_s
            if any(rates.values()):
                row = compare(*(rates[c] for c in CODES)) if all(rates.values()) else \
                    {c: {"seeds": list(rates[c]), "rates_kg_s": list(rates[c].values()), "n": len(rates[c])}
                     for c in CODES}
                rows.append({"set": set_name, "label": doc["sets"][set_name]["label"], **row})
        if rows:
            out["series"][series] = {"window_s": list(spec["window_s"]), "particles": spec["particles"], "rows": rows}
    return out


def _mean_cell(c: dict) -> str:
    """mean ± s.e., or a dash where the set has no done run of the code (or none of the other's to compare)."""
    return f"{c['mean_kg_s']:.4f} ± {fmt_se(c['se_kg_s'])}" if "mean_kg_s" in c else "–"


def markdown(res: dict) -> str:
    lines = ["# YADE agreement study results", "",
             "Computed by `python -m studies.agreement_yade analyse` from the run folders in `runs/`. Rate: mass "
             "above the outlet plane z = 0, OLS slope over the window (seconds since the plug is removed); ± = "
             "standard error over seeds. Difference: ours / YADE − 1 paired by seed (both codes start a seed from "
             f"the same fill), mean ± s.e. over the pairs. Target |difference| <= {TARGET_REL:.0%}; beyond "
             f"scatter: |difference| > {SCATTER_SIGMAS:g} s.e.; s.e. target: each mean's s.e. <= "
             f"{SE_TARGET_REL:.0%} of it."]
    for series, block in res["series"].items():
        lines += ["", f"## {series} ({block['particles']} grains, window {block['window_s'][0]:g}-"
                      f"{block['window_s'][1]:g} s)", "",
                  "| set | YADE (kg/s) | n | ours (kg/s) | n | ours / YADE − 1 (paired) | pairs | within 2 % | "
                  "beyond scatter | s.e. <= 1 % (YADE, ours) |", "|---|---|---|---|---|---|---|---|---|---|"]
        for row in block["rows"]:
            y, o, p = row["yade"], row["ours"], row.get("paired", {})
            diff = (f"{100 * p['rel_diff']:+.2f} % ± {fmt_se(p['rel_diff_se'], 100, 2)} %" if "rel_diff" in p
                    else "–")
            se_met = ", ".join(verdict(c.get("se_target_met"), bad=False) for c in (y, o))
            lines.append(f"| {row['label']} | {_mean_cell(y)} | {y['n']} | {_mean_cell(o)} | {o['n']} | {diff} | "
                         f"{len(p.get('seeds', []))} | {verdict(p.get('within_target'), bad=False)} | "
                         f"{verdict(p.get('beyond_scatter'), bad=True)} | {se_met} |")
    lines += not_done_lines(res["not_done"])
    return "\n".join(lines) + "\n"


def analyse(doc: dict, runs: list, out_dir: Path = HERE) -> int:
    res = {"note": "computed by studies/agreement_yade/analyse.py from runs/*/mass_time.csv", **table(doc, runs)}
    atomic.write_text(out_dir / "results.json", json.dumps(res, indent=1) + "\n")
    atomic.write_text(out_dir / "results.md", markdown(res))
    print(markdown(res))
    print("wrote results.json, results.md in", out_dir)
    return 0
