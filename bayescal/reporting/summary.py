"""The calibration's result in one paragraph, written from committed result files (never typed by hand).

    python -m bayescal.reporting.summary README.md

rewrites the text between ``<!-- result:start -->`` and ``<!-- result:end -->`` of the given Markdown file
from ``analysis.json`` (``bayescal analyse``) and ``validation.json`` (``bayescal validate``); a test checks
that the README holds exactly what this module writes, so the numbers there cannot drift from the files.
Every verdict word comes from :mod:`bayescal.diagnostics.verdict` and :mod:`bayescal.diagnostics.validate`
through those files, with the threshold it was judged against.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from bayescal.diagnostics.verdict import DETERMINED_SD_RATIO, INERT_EFFECT_SIGMA, MOSTLY_SHARE

ANALYSIS = Path("results/proppant_silo/analysis/analysis.json")
VALIDATION = Path("results/proppant_silo/validation/validation.json")
START, END = "<!-- result:start -->", "<!-- result:end -->"
SYMBOL = {"mu0": "μ0", "mur": "μr", "rho": "ρ", "cr": "Cr"}
NAME = {"mu0": "static friction", "mur": "rolling friction", "rho": "density", "cr": "restitution"}


def _num(v: float, unit: str = "") -> str:
    text = f"{v:.0f}" if abs(v) >= 100 else f"{v:.3g}"
    return f"{text} {unit}".rstrip()


def paragraph(analysis: dict, validation: dict, analysis_path: Path = ANALYSIS,
              validation_path: Path = VALIDATION) -> str:
    m = analysis["measurement"]
    units = dict(zip(analysis["parameters"], analysis["units"]))
    verdict = analysis["verdict"]["parameters"]
    if "correction" in m:  # paired runs: a parameter-dependent factor (bayescal.emulator.correction)
        from bayescal.emulator.correction import correction_text

        by = f"corrected by the {correction_text(m['correction'])}"
    else:
        by = f"corrected by f = {m['correction_factor']:g} ± {100 * m['correction_sigma']:.1f} %"
    out = [f"Against the measured {m['rate_kg_s']:g} ± {m['sigma_kg_s']:g} kg/s, with the design model's rate "
           f"{by} (`{analysis_path}`, `{validation_path}`):"]
    for name, v in verdict.items():
        sym, unit = SYMBOL.get(name, name), units[name] if units[name] not in ("-", "") else ""
        lo, hi = v["posterior_90"]
        head = (f"{NAME.get(name, name)} {sym} is **{v['class']}**: 90 % interval {_num(lo)}–{_num(hi, unit)}, "
                f"posterior sd {v['marginal_sd_ratio']:.2f} of the prior's (determined below {DETERMINED_SD_RATIO:g})")
        effect = (f"; over its box, with the others at posterior draws, it moves the corrected rate by "
                  f"{v['effect_sigma']:.2g} σ_meas (inert below {INERT_EFFECT_SIGMA:g})")
        ridge = (f", traded off against {SYMBOL.get(v['most_correlated_with'], v['most_correlated_with'])} along a "
                 f"ridge (correlation {v['correlation']:+.2f})" if v["class"] == "confounded" else "")
        out.append(f"- {head}{effect}{ridge}.")
    fixed = analysis.get("at_fixed_partner", {}).get("rho")
    if fixed:
        share = fixed["share_of_variance_from_given"]
        out.append(f"- At fixed {SYMBOL.get(fixed['given'], fixed['given'])}, ρ's sd is "
                   f"{_num(fixed['conditional_sd'], units['rho'])} against {_num(fixed['marginal_sd'], units['rho'])} "
                   f"marginally: {100 * share:.0f} % of its posterior variance is the "
                   f"{SYMBOL.get(fixed['given'], fixed['given'])} prior box projected through the ridge"
                   f" ({'mostly' if share >= MOSTLY_SHARE else 'less than half'}; another box for it gives another ρ).")
    s, mc = validation["surrogate_check"], validation["measurement_check"]
    out.append(f"- New DEM runs at {s['n_points']} points ({', '.join(f'{n} {k}' for k, n in s['points_by_kind'].items())}): "
               f"the DEM **{s['verdict']}** the surrogate ({s['n_within']} of {s['n_points']} within |z| ≤ "
               f"{s['z_limit']:g}, mean z {s['mean_z']:+.2f} ± {s['mean_z_se']:.2f}, DEM above the surrogate at "
               f"{s['n_dem_above']}; sign-test p {s['sign_p_value']:.2f}), and {mc['n_inside']} of {mc['n_points']} "
               f"posterior members reproduce the measurement within {mc['band_sigmas']:g} σ.")
    ref = next((r for r in validation["rows"] if r["label"].startswith("EDEM modified")), None)
    if ref and ref["dem_rate_kg_s"] is not None:  # validation rows hold corrected rates (f x model rate)
        out.append(f"- The paper's EDEM modified set (tuned by hand to the measurement) gives "
                   f"{ref['dem_rate_kg_s']:.3f} kg/s through this model and correction: "
                   f"{'inside' if ref['inside_band'] else 'outside'} the measured band.")
    return "\n".join(out)


def rewrite(markdown_path: Path, analysis_path: Path = ANALYSIS, validation_path: Path = VALIDATION) -> bool:
    """Put the paragraph between the markers of ``markdown_path``; True when the file changed."""
    text = markdown_path.read_text()
    if START not in text or END not in text:
        raise SystemExit(f"{markdown_path}: no {START} ... {END} block to fill")
    body = paragraph(json.loads(analysis_path.read_text()), json.loads(validation_path.read_text()),
                     analysis_path, validation_path)
    head, rest = text.split(START, 1)
    new = f"{head}{START}\n{body}\n{END}{rest.split(END, 1)[1]}"
    if new != text:
        markdown_path.write_text(new)
    return new != text


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m bayescal.reporting.summary README.md", file=sys.stderr)
        return 2
    changed = rewrite(Path(args[0]))
    print(f"{args[0]}: {'rewritten' if changed else 'already up to date'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
