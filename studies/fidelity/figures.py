"""The fidelity study's figures from `studies.fidelity.analyse`'s results: rate against grain size (with the
Beverloo fits), the emptying runs' mass-time, rate against bed height and against density, and both contact
models on the paper's parameter sets against the measurement."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from studies.fidelity.records import mass_time
from studies.fidelity.report import bed_text
from studies.fidelity.scaling import PAPER_D_M

HERE = Path(__file__).resolve().parent
# the paper's measured rate and its sigma (kg/s), for the models figure
MEASURED = (0.47, 0.02)


def figures(res: dict, fits: dict, runs: list, folder: Path = HERE) -> list[Path]:
    """The figures, each as PNG and PDF in ``folder``; returns their paths."""
    from bayescal.reporting.plots import _mpl, _save  # the package's figure style and PNG + PDF writer

    plt = _mpl()
    files = []

    def finish(fig, ax, xlabel: str, ylabel: str, title: str, stem: str) -> list[Path]:
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(frameon=False, fontsize=7)
        fig.tight_layout()
        return _save(fig, folder, stem)

    if fits:
        fig, ax = plt.subplots(figsize=(5.2, 3.6))
        dd = np.linspace(0.0008, 0.0032, 100)
        colors = {"edem_modified": "#1f4e9c", "high_friction": "#c0392b", "low_friction": "#27864a"}
        for name, f in fits.items():
            c = colors.get(name, "k")
            lo, hi = f["curve_band"](dd)
            ax.fill_between(dd * 1e3, lo, hi, color=c, alpha=0.15, lw=0)
            ax.plot(dd * 1e3, f["curve"](dd), color=c, lw=1, label=f"{name}: Beverloo fit, k = {f['k']:.2f}")
            ax.errorbar([PAPER_D_M * 1e3], [f["rate_1mm_kg_s"]],
                        yerr=[[f["rate_1mm_kg_s"] - f["rate_1mm_band95_kg_s"][0]],
                              [f["rate_1mm_band95_kg_s"][1] - f["rate_1mm_kg_s"]]], fmt="s", mfc="white", color=c,
                        capsize=3, label=f"{name}: extrapolated to 1 mm (95 %)")
        for series, c in (("scaling_edem_modified", "#1f4e9c"), ("scaling_edem_modified_fine", "#1f4e9c"),
                          ("scaling_high_friction", "#c0392b"), ("scaling_low_friction", "#27864a")):
            for r in res["series"].get(series, []):
                ax.plot([r["diameter_m"] * 1e3] * len(r["rates_kg_s"]), r["rates_kg_s"], "o", color=c, ms=3.5)
        if "direct_1mm" in res:
            d = res["direct_1mm"]
            ax.errorbar([1.0], [d["rate_kg_s"]], yerr=[2 * d["stderr_kg_s"]], fmt="*", color="k", ms=9,
                        label="direct 1 mm run")
        files += finish(fig, ax, "grain diameter d (mm)", "steady discharge rate W (kg/s)",
                        "design silo (E/10, steady column): rate against grain size", "rate_vs_size")
    if res.get("emptying_linearity"):
        fig, ax = plt.subplots(figsize=(4.6, 3.2))
        for e in res["emptying_linearity"]:
            t, m = mass_time(next(r for r in runs if r.name == e["run"]))
            ax.plot(t, m, lw=1, label=f"{e['run']}: {e['rate_kg_s']:.3f} kg/s")
        files += finish(fig, ax, "time since opening (s)", "mass in the silo (kg)",
                        "emptying silo, 3 mm design grains", "emptying_mass_time")
    head = res.get("head", {})
    if any(e["rows"] for e in head.get("sets", {}).values()):
        fig, ax = plt.subplots(figsize=(4.8, 3.4))
        for (name, e), c in zip(head["sets"].items(), ("#1f4e9c", "#c0392b")):
            pts = [r for r in e["rows"] if r["bed_top_m"] is not None]
            for r in pts:
                ax.plot([r["bed_top_m"] * 1e3] * len(r["rates_kg_s"]), r["rates_kg_s"], "o", color=c, ms=3.5, mfc="white")
            ax.plot([r["bed_top_m"] * 1e3 for r in pts], [r["rate_mean_kg_s"] for r in pts], "-", color=c, lw=1,
                    label=f"{name} (mean of seeds)")
            if "plateau_kg_s" in e:
                p = e["plateau_kg_s"]
                ax.axhspan(p * (1 - head["tolerance"]), p * (1 + head["tolerance"]), color=c, alpha=0.1, lw=0)
        files += finish(fig, ax, "settled bed top above the outlet (mm)", "steady discharge rate W (kg/s)",
                        f"head study, 3 mm (bands: deepest ± {100 * head['tolerance']:g} %)", "rate_vs_head")
    dens = res.get("density", {})
    if any(e.get("exponent") is not None for e in dens.get("sets", {}).values()):
        fig, ax = plt.subplots(figsize=(4.8, 3.4))
        for (name, e), c in zip(dens["sets"].items(), ("#1f4e9c", "#c0392b")):
            if e.get("exponent") is None:
                continue
            rho = np.array([p["density_kg_m3"] for p in e["runs"]])
            w = np.array([p["rate_kg_s"] for p in e["runs"]])
            ax.plot(rho, w / rho * 1e3, "o", color=c, ms=3.5, mfc="white")
            rr = np.linspace(rho.min(), rho.max(), 50)
            ax.plot(rr, np.exp(e["log_prefactor"]) * rr ** (e["exponent"] - 1.0) * 1e3, "-", color=c, lw=1,
                    label=f"{name}: a = {e['exponent']:.3f} ± {e['exponent_se']:.3f}")
        files += finish(fig, ax, "grain density ρ (kg/m³)", "W / ρ (g/s per kg/m³)",
                        f"density scaling, {dens['n_particles']} grains of 3 mm (flat = W ∝ ρ)", "rate_vs_density")
    if res["models"]:
        fig, ax = plt.subplots(figsize=(5.6, 3.4))
        y, s = MEASURED
        ax.axhspan(y - 2 * s, y + 2 * s, color="#1f4e9c", alpha=0.12, lw=0, label="measured ± 2σ")
        ax.axhline(y, color="#1f4e9c", lw=0.8)
        f = res.get("correction", {}).get("factor")
        labels = []
        for i, m in enumerate(res["models"]):
            c = "#c0392b" if m["model"].startswith("YADE") else "#333333"
            se = m["rate_se_kg_s"] or 0.0
            ax.errorbar(i, m["rate_mean_kg_s"], yerr=2 * se, fmt="o", color=c, mfc="white", capsize=2)
            if f:
                ax.errorbar(i + 0.15, f * m["rate_mean_kg_s"], yerr=2 * f * se, fmt="o", color=c, capsize=2)
            labels.append(f"{'YADE' if m['model'].startswith('YADE') else 'HM'}: {m['set_label'].split(' (')[0]}")
        ax.set_xticks(range(len(labels)))
        ax.set_xticklabels(labels, rotation=30, ha="right")
        ax.set_ylabel("rate (kg/s)")
        bed = bed_text(res["models"])
        ax.set_title(f"paper's parameter sets, {bed} (open: model; filled: x the earlier constant f)"
                     if f else f"paper's parameter sets, both contact models, {bed}")
        ax.legend(frameon=False, fontsize=7)
        fig.tight_layout()
        files += _save(fig, folder, "models")
    return files
