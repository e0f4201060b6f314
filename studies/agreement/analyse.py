"""Analysis of the agreement study (issue 15 item 2): `python -m studies.agreement analyse`.

Per series and set, from the done runs in runs/ (their mass_time.csv, refitted over the series' window by the
one fit both codes share): LIGGGHTS' mean rate and ours, each ± its standard error over seeds
(sd / sqrt(n)), the relative difference ours / LIGGGHTS - 1 with its first-order standard error, and two
verdicts: within the target (|difference| <= 1 %) and beyond the scatter (|difference| > 2 combined s.e.;
undecided, null, with fewer than 2 seeds of either code). Writes results.json, results.md and
agreement.png/pdf. Everything is computed from the run folders; nothing is typed in.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from dem import atomic
from studies.agreement.study import CODES, read_summary, run_rate
from studies.rate_agreement import fmt_se, mean_se, not_done_lines, verdict

HERE = Path(__file__).resolve().parent
TARGET_REL = 0.01  # the issue's target: every set within 1 % of LIGGGHTS' mean
SCATTER_SIGMAS = 2.0  # a difference beyond this many combined standard errors is not seed scatter


def relative_difference(reference_kg_s: list[float], rates_kg_s: list[float]) -> dict:
    """mean(rates) / mean(reference) - 1, its first-order standard error (None with fewer than 2 of either)
    and whether it is beyond the scatter."""
    (m_ref, se_ref), (m, se) = mean_se(reference_kg_s), mean_se(rates_kg_s)
    ratio = m / m_ref
    out = {"rel_diff": ratio - 1.0, "rel_diff_se": None, "beyond_scatter": None}
    if se_ref is not None and se is not None:
        out["rel_diff_se"] = ratio * math.hypot(se / m, se_ref / m_ref)
        out["beyond_scatter"] = abs(out["rel_diff"]) > SCATTER_SIGMAS * out["rel_diff_se"]
    return out


def compare(liggghts_kg_s: list[float], ours_kg_s: list[float]) -> dict:
    """One row of the table from the two codes' per-seed rates."""
    row: dict = {}
    for code, rates in zip(CODES, (liggghts_kg_s, ours_kg_s)):
        mean, se = mean_se(rates)
        row[code] = {"rates_kg_s": list(rates), "n": len(rates), "mean_kg_s": mean, "se_kg_s": se}
    row.update(relative_difference(liggghts_kg_s, ours_kg_s))
    row["within_target"] = abs(row["rel_diff"]) <= TARGET_REL
    return row


def table(doc: dict, runs: list) -> dict:
    """{series: [row per set with done runs of both codes]} and the runs not done (pending or failed)."""
    out: dict = {"series": {}, "not_done": []}
    for series, spec in doc["series"].items():
        rows = []
        for set_name in spec["sets"]:
            rates: dict = {code: [] for code in CODES}
            seeds: dict = {code: [] for code in CODES}
            for r in runs:
                if r.series != series or r.set_name != set_name:
                    continue
                s = read_summary(r)
                if s is None or s["status"] != "ok":
                    if r.name not in {x["run"] for x in out["not_done"]}:  # a twin's runs are listed once
                        out["not_done"].append({"run": r.name, "series": series,
                                                "status": "pending" if s is None else s["status"]})
                    continue
                rates[r.code].append(run_rate(doc, r).rate_kg_s)
                seeds[r.code].append(r.seed)
            if all(rates.values()):
                row = {"set": set_name, "label": doc["sets"][set_name]["label"], **compare(*rates.values())}
                for code in CODES:
                    row[code]["seeds"] = seeds[code]
                rows.append(row)
        # an ours-only variant against our runs of its twin: what the convention switch does to our rate
        by_set = {row["set"]: row for row in rows}
        for row in rows:
            twin = by_set.get(doc["sets"][row["set"]].get("liggghts_set"))
            if twin is not None:
                row["vs_twin_ours"] = {"twin": twin["set"], **relative_difference(twin["ours"]["rates_kg_s"],
                                                                                  row["ours"]["rates_kg_s"])}
        if rows:
            out["series"][series] = {"window_s": list(spec["window_s"]), "particles": spec["particles"], "rows": rows}
    return out


def markdown(res: dict) -> str:
    lines = ["# Agreement study results", "",
             "Computed by `python -m studies.agreement analyse` from the run folders in `runs/`. Rate: mass above "
             "the outlet plane z = 0, OLS slope over the window (seconds since the plug is removed); ± = standard "
             f"error over seeds. Target |ours / LIGGGHTS - 1| <= {TARGET_REL:.0%}; beyond scatter: |difference| > "
             f"{SCATTER_SIGMAS:g} combined s.e."]
    for series, block in res["series"].items():
        lines += ["", f"## {series} ({block['particles']} grains, window {block['window_s'][0]:g}-"
                      f"{block['window_s'][1]:g} s)", "",
                  "| set | LIGGGHTS (kg/s) | n | ours (kg/s) | n | ours / LIGGGHTS - 1 | within 1 % | beyond scatter |",
                  "|---|---|---|---|---|---|---|---|"]
        for row in block["rows"]:
            lig, ours = row["liggghts"], row["ours"]
            lines.append(f"| {row['label']} | {lig['mean_kg_s']:.4f} ± {fmt_se(lig['se_kg_s'])} | {lig['n']} | "
                         f"{ours['mean_kg_s']:.4f} ± {fmt_se(ours['se_kg_s'])} | {ours['n']} | "
                         f"{100 * row['rel_diff']:+.2f} % ± {fmt_se(row['rel_diff_se'], 100, 2)} % | "
                         f"{verdict(row['within_target'], bad=False)} | {verdict(row['beyond_scatter'], bad=True)} |")
        variants = [row for row in block["rows"] if "vs_twin_ours" in row]
        if variants:
            lines += ["", "Ours with a LIGGGHTS convention against ours with the default (same code, same seeds' "
                          "fills): what the switch does to our rate", "",
                      "| variant | against | ours, variant / default - 1 | beyond scatter |", "|---|---|---|---|"]
            for row in variants:
                v = row["vs_twin_ours"]
                lines.append(f"| {row['label']} | {v['twin']} | {100 * v['rel_diff']:+.2f} % ± "
                             f"{fmt_se(v['rel_diff_se'], 100, 2)} % | {verdict(v['beyond_scatter'], bad=True)} |")
    lines += not_done_lines(res["not_done"])
    return "\n".join(lines) + "\n"


def figure(res: dict, out_dir: Path) -> list[Path]:
    """Per series: the two codes' rates per set (runs as dots, means ± s.e.), and the relative difference
    with ± 2 s.e. against the 1 % band."""
    from bayescal.reporting.plots import _mpl, _save  # the package's figure style and PNG + PDF writer

    plt = _mpl()
    blocks = list(res["series"].items())
    fig, axes = plt.subplots(2, len(blocks), figsize=(3.2 + 1.1 * max(len(b["rows"]) for _, b in blocks), 5.0),
                             squeeze=False)
    for k, (series, block) in enumerate(blocks):
        rows = block["rows"]
        x = np.arange(len(rows))
        ax = axes[0, k]
        for code, dx, colour in zip(CODES, (-0.12, 0.12), ("C0", "C3")):
            means = [r[code]["mean_kg_s"] for r in rows]
            ses = [r[code]["se_kg_s"] or 0.0 for r in rows]
            ax.errorbar(x + dx, means, ses, fmt="s", color=colour, ms=4, capsize=2,
                        label="LIGGGHTS 3.8" if code == "liggghts" else "ours")
            for i, r in enumerate(rows):
                ax.plot(np.full(r[code]["n"], i + dx), r[code]["rates_kg_s"], ".", color=colour, ms=3, alpha=0.5)
        ax.set_title(f"{series}: rate over {block['window_s'][0]:g}-{block['window_s'][1]:g} s")
        ax.set_ylabel("discharge rate (kg/s)")
        ax.set_xticks(x, [r["set"] for r in rows], rotation=30, ha="right")
        ax.legend()
        ax = axes[1, k]
        ax.axhspan(-100 * TARGET_REL, 100 * TARGET_REL, color="0.9", label=f"±{TARGET_REL:.0%}")
        ax.axhline(0.0, color="0.5", lw=0.8)
        diffs = [100 * r["rel_diff"] for r in rows]
        errs = [SCATTER_SIGMAS * 100 * (r["rel_diff_se"] or 0.0) for r in rows]
        ax.errorbar(x, diffs, errs, fmt="o", color="k", ms=4, capsize=2, label=f"± {SCATTER_SIGMAS:g} s.e.")
        ax.set_ylabel("ours / LIGGGHTS - 1 (%)")
        ax.set_xticks(x, [r["set"] for r in rows], rotation=30, ha="right")
        ax.legend()
        for a in axes[:, k]:
            a.set_xlim(-0.6, len(rows) - 0.4)
    fig.tight_layout()
    return _save(fig, out_dir, "agreement")


def analyse(doc: dict, runs: list, out_dir: Path = HERE) -> int:
    res = {"note": "computed by studies/agreement/analyse.py from runs/*/mass_time.csv", **table(doc, runs)}
    atomic.write_text((out_dir / "results.json"), json.dumps(res, indent=1) + "\n")
    atomic.write_text((out_dir / "results.md"), markdown(res))
    files = ["results.json", "results.md"]
    if res["series"]:
        files += [p.name for p in figure(res, out_dir)]
    print(markdown(res))
    print("wrote", ", ".join(files), "in", out_dir)
    return 0
