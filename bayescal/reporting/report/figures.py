"""The report's own figures (design runs, replicate scatter, surrogate residuals) and the posterior figures of
:func:`bayescal.reporting.plots.plot_all` it embeds (:func:`_plot_posterior`). Their axes name the experiment's
measured quantity in its unit (:class:`bayescal.experiment.observables.QuantityWords`; the rate in kg/s by
default), whose values the campaign store's rate columns hold."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dem import atomic

from bayescal.experiment.observables import RATE_WORDS, QuantityWords


def _mpl():
    from bayescal.reporting.plots import _mpl as plots_mpl

    return plots_mpl()


def _save_png(fig: Any, path: Path) -> Path:
    """``path`` (a PNG) whole or not at all (:mod:`dem.atomic`); the figure is closed."""
    import matplotlib.pyplot as plt

    try:
        with atomic.atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=150, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def design_figure(runs: list, exp: Any, y: float, sigma: float, out: Path) -> Path | None:
    done = [r for r in runs if r.status == "done" and r.rate_kg_s is not None]
    if not done:
        return None
    plt = _mpl()
    w = exp.measurement.words
    d = exp.ndim
    ncol = min(d, 4)
    nrow = int(math.ceil(d / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.5 * ncol, 2.3 * nrow), squeeze=False, sharey=True)
    reps: dict[int, int] = {}
    for r in done:
        reps[r.point_index] = reps.get(r.point_index, 0) + 1
    rate = np.array([r.rate_kg_s for r in done])
    multi = np.array([reps[r.point_index] > 1 for r in done])
    for k in range(nrow * ncol):
        ax = axes.flat[k]
        if k >= d:
            ax.set_visible(False)
            continue
        p = exp.parameters[k]
        x = np.array([r.params[p.name] for r in done])
        ax.axhspan(y - sigma, y + sigma, color="#d62728", alpha=0.12, lw=0)
        ax.axhline(y, color="#d62728", lw=0.9)
        ax.plot(x[~multi], rate[~multi], "o", ms=3.6, color="#1f4e9c", mec="white", mew=0.4, ls="none",
                label="single run")
        if multi.any():
            ax.plot(x[multi], rate[multi], "D", ms=3.6, color="#ff7f0e", mec="k", mew=0.3, ls="none",
                    label="replicated point")
        ax.set_xlim(p.low, p.high)
        ax.set_xlabel(p.axis_label)
        if k % ncol == 0:
            ax.set_ylabel(w.with_unit(f"simulated {w.label}"))
    h, lab = axes.flat[0].get_legend_handles_labels()
    from matplotlib.patches import Patch

    h.append(Patch(color="#d62728", alpha=0.25))
    lab.append(f"measured {y:.3g} ± {sigma:.2g} {w.unit}")
    fig.legend(h, lab, loc="lower center", ncol=3, frameon=False, bbox_to_anchor=(0.5, -0.08))
    fig.tight_layout()
    return _save_png(fig, out)


def replicate_figure(groups: dict[int, list[float]], sigma: float, out: Path,
                     words: QuantityWords = RATE_WORDS) -> Path | None:
    if not groups:
        return None
    plt = _mpl()
    keys = sorted(groups)
    fig, ax = plt.subplots(figsize=(max(3.2, 0.7 * len(keys) + 1.6), 3.0))
    for i, k in enumerate(keys):
        v = np.asarray(groups[k])
        m = v.mean()
        s = v.std(ddof=1) if v.size > 1 else 0.0
        ax.plot(np.full(v.size, i) + np.linspace(-0.12, 0.12, v.size), v - m, "o", ms=4, color="#1f4e9c", mec="white",
                mew=0.4, ls="none")
        ax.errorbar(i + 0.28, 0.0, yerr=s, fmt="_", color="k", ms=8, capsize=3, elinewidth=1.0)
    ax.axhspan(-sigma, sigma, color="#d62728", alpha=0.1, lw=0, label=f"± measurement σ ({sigma:.2g} {words.unit})")
    ax.axhline(0, color="0.4", lw=0.6)
    ax.set_xticks(range(len(keys)))
    ax.set_xticklabels([str(k) for k in keys])
    ax.set_xlabel("design point")
    ax.set_ylabel(words.with_unit(f"{words.label} − point mean"))
    ax.legend(frameon=False, loc="upper right", fontsize=7)
    fig.tight_layout()
    return _save_png(fig, out)


def residual_figure(z: np.ndarray, y: np.ndarray, out: Path, words: QuantityWords = RATE_WORDS) -> Path | None:
    z = np.asarray(z, dtype=float)
    if z.size == 0:
        return None
    plt = _mpl()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(6.8, 2.8))
    lim = max(3.5, float(np.nanmax(np.abs(z))) + 0.3)
    a1.hist(z, bins=np.linspace(-lim, lim, 15), density=True, color="#1f4e9c", alpha=0.35, edgecolor="#1f4e9c")
    g = np.linspace(-lim, lim, 200)
    a1.plot(g, np.exp(-0.5 * g * g) / math.sqrt(2 * math.pi), color="k", lw=1.0, label="standard normal")
    a1.set_xlabel("standardised LOO residual z")
    a1.set_ylabel("density")
    a1.legend(frameon=False, fontsize=7)
    a2.axhspan(-2, 2, color="0.9", lw=0)
    a2.axhline(0, color="0.4", lw=0.6)
    a2.plot(y, z, "o", ms=3.6, color="#1f4e9c", mec="white", mew=0.4, ls="none")
    a2.set_ylim(-lim, lim)
    a2.set_xlabel(words.with_unit(f"design run {words.label}"))
    a2.set_ylabel("z")
    fig.tight_layout()
    return _save_png(fig, out)


def _plot_posterior(posterior_path: Path, fig_dir: Path, log: Callable[[str], None]) -> dict[str, Path]:
    """The figures of :func:`bayescal.reporting.plots.plot_all` (PNG only where it can be asked to skip the PDFs)."""
    import inspect

    from bayescal.reporting.plots import plot_all

    kw = {"formats": ("png",)} if "formats" in inspect.signature(plot_all).parameters else {}
    files = plot_all(posterior_path, fig_dir, **kw)
    return {p.stem: p for p in files if p.suffix == ".png"}
