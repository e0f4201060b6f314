"""Figures of a posterior file (``bayescal plot posterior.nc --out DIR``), each as PNG and PDF.

* ``corner``: pair plot of the parameters (posterior 2-D credible regions, 1-D marginals with the prior),
  the reference sets (the seed paper's EDEM initial / modified parameters) marked;
* ``marginals``: each marginal posterior over its prior, with median and 90 % interval;
* ``predictive``: posterior predictive of the measured rate and the model rate against the measurement;
* ``parity``: surrogate leave-one-(point-)out predictions of the design runs with 95 % bands;
* ``trace``: walker traces of the kept draws and of the log posterior;
* ``solution_bands``: for each parameter pair, the corrected surrogate mean rate over the pair (other
  parameters at the posterior median) with the measured band (rate +- sigma) drawn and the design points.

Everything is drawn from the netCDF alone (the surrogate maps were evaluated by ``bayescal fit``); "rate" above
is the experiment's measured quantity, which the labels name in its unit as the file records it
(``measurement_quantity`` / ``measurement_unit``: :func:`bayescal.experiment.observables.quantity_words`; the
heap angle in deg). So does the ``validation`` figure of ``bayescal validate`` (:func:`validation_plot`).

``bayescal analyse`` adds three figures, drawn from its analysis dict (``analysis.json``), each naming the
experiment's measured quantity as the analysis does (``measurement.label`` / ``unit``: the rate in kg/s, a
heap angle in deg):

* ``effect`` (:func:`effect_plot`): each parameter's effect over its box in sigma_meas, by verdict;
* ``sobol`` (:func:`sobol_plot`): first-order and total Sobol' indices of the surrogate rate with their
  confidence intervals;
* ``ridge`` (:func:`ridge_plot`): profile curves (the parameter value that reproduces the measured rate as a
  function of the most influential one, with its band and the stretches with no solution in the box) over
  the posterior draws, and the posterior's principal axes in the unit box.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from dem import atomic

from bayescal.experiment.observables import RATE, quantity_words

MARKERS = ["*", "D", "s", "^", "v", "P", "X", "o"]
REF_COLORS = ["#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"]
POST_COLOR = "#1f4e9c"
PRIOR_COLOR = "#8a8a8a"


def _mpl():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.labelsize": 9, "axes.titlesize": 9, "legend.fontsize": 7.5,
                         "xtick.labelsize": 7.5, "ytick.labelsize": 7.5, "figure.dpi": 100, "savefig.dpi": 200,
                         "pdf.fonttype": 42, "axes.spines.top": False, "axes.spines.right": False})
    return plt


class _Ctx:
    def __init__(self, idata: Any):
        post = idata.posterior
        a = post.attrs
        self.names: list[str] = json.loads(a["parameter_names"])
        self.labels: list[str] = json.loads(a["labels"])
        self.low = np.array(json.loads(a["bounds_low"]), dtype=float)
        self.high = np.array(json.loads(a["bounds_high"]), dtype=float)
        self.refs: list[dict] = json.loads(a.get("references", "[]"))
        self.y = float(a["measurement_rate_kg_s"])
        self.sigma = float(a["measurement_sigma_kg_s"])  # y and sigma in the measured quantity's unit (words)
        self.words = quantity_words(a.get("measurement_quantity", RATE), a.get("measurement_unit"))
        self.converged = bool(int(a.get("converged", 0)))
        self.post = {n: np.asarray(post[n].values) for n in self.names + ["rate_model"]}  # (chain, draw)
        self.flat = np.column_stack([self.post[n].ravel() for n in self.names])
        pr = idata.prior
        self.prior = np.column_stack([np.asarray(pr[n].values).ravel() for n in self.names])
        self.prior_rate = np.asarray(pr["rate_model"].values).ravel()
        self.y_rep = np.asarray(idata.posterior_predictive["rate"].values).ravel()
        self.rate_model = self.post["rate_model"].ravel()
        self.lp = np.asarray(idata.sample_stats["lp"].values)
        ss = idata.sample_stats.attrs
        self.burn, self.thin = int(ss.get("burn", 0)), int(ss.get("thin", 1))
        groups = idata.groups()
        self.design = idata.constant_data if "constant_data" in groups else None
        self.maps = idata.surrogate_maps if "surrogate_maps" in groups else None
        self.d = len(self.names)

    def ref_items(self):
        for k, r in enumerate(self.refs):
            yield r, MARKERS[k % len(MARKERS)], REF_COLORS[k % len(REF_COLORS)]


def _save(fig: Any, out_dir: Path, stem: str) -> list[Path]:
    """``stem``.png and .pdf in ``out_dir``, each whole or not at all (:mod:`dem.atomic`); the figure is closed."""
    import matplotlib.pyplot as plt

    paths = []
    try:
        for ext in ("png", "pdf"):
            p = out_dir / f"{stem}.{ext}"
            with atomic.atomic_path(p) as tmp:
                # no creation date in the PDF: the same figure gives the same file
                fig.savefig(tmp, format=ext, bbox_inches="tight",
                            metadata={"CreationDate": None} if ext == "pdf" else None)
            paths.append(p)
    finally:
        plt.close(fig)
    return paths


def _hpd_levels(H: np.ndarray, probs: tuple[float, ...]) -> list[float]:
    """Density thresholds enclosing the given probability masses of a 2-D histogram."""
    flat = np.sort(H.ravel())[::-1]
    cum = np.cumsum(flat)
    cum /= cum[-1]
    levels = []
    for p in probs:
        i = min(np.searchsorted(cum, p), flat.size - 1)
        levels.append(flat[i])
    return sorted(set(levels))


def _smooth(H: np.ndarray) -> np.ndarray:
    k = np.array([1.0, 2.0, 1.0])
    k /= k.sum()
    Hp = np.pad(H, 1, mode="edge")
    Hs = sum(k[i] * Hp[i : i + H.shape[0], 1:-1] for i in range(3))
    Hp = np.pad(Hs, ((0, 0), (1, 1)), mode="edge")
    return sum(k[j] * Hp[:, j : j + H.shape[1]] for j in range(3))


def _density2d(ax: Any, x: np.ndarray, y: np.ndarray, xr: tuple, yr: tuple, color: str, bins: int = 28) -> None:
    H, xe, ye = np.histogram2d(x, y, bins=bins, range=[xr, yr])
    H = _smooth(_smooth(H))
    if H.max() <= 0:
        return
    levels = _hpd_levels(H, (0.95, 0.68, 0.393))
    xc, yc = 0.5 * (xe[1:] + xe[:-1]), 0.5 * (ye[1:] + ye[:-1])
    lv = sorted(levels) + [H.max() * 1.0001]
    if len(lv) >= 2 and np.all(np.diff(lv) > 0):
        ax.contourf(xc, yc, H.T, levels=lv, colors=[color], alpha=0.15 + 0.0, antialiased=True)
        ax.contourf(xc, yc, H.T, levels=lv[1:], colors=[color], alpha=0.25)
        ax.contour(xc, yc, H.T, levels=lv[:-1], colors=[color], linewidths=0.7)


def corner_plot(ctx: _Ctx, out_dir: Path) -> list[Path]:
    plt = _mpl()
    d = ctx.d
    fig, axes = plt.subplots(d, d, figsize=(1.9 * d + 0.6, 1.9 * d + 0.6), squeeze=False)
    for i in range(d):
        for j in range(d):
            ax = axes[i, j]
            if j > i:
                ax.set_visible(False)
                continue
            xr = (ctx.low[j], ctx.high[j])
            if i == j:
                bins = np.linspace(*xr, 31)
                ax.hist(ctx.prior[:, j], bins=bins, density=True, histtype="step", color=PRIOR_COLOR, ls="--",
                        lw=0.9, label="prior")
                ax.hist(ctx.flat[:, j], bins=bins, density=True, histtype="stepfilled", color=POST_COLOR, alpha=0.35,
                        label="posterior")
                ax.hist(ctx.flat[:, j], bins=bins, density=True, histtype="step", color=POST_COLOR, lw=1.0)
                for r, m, c in ctx.ref_items():
                    v = r["values"].get(ctx.names[j])
                    if v is not None:
                        ax.axvline(v, color=c, lw=1.0, ls=":")
                ax.set_yticks([])
                ax.spines["left"].set_visible(False)
            else:
                yr = (ctx.low[i], ctx.high[i])
                _density2d(ax, ctx.flat[:, j], ctx.flat[:, i], xr, yr, POST_COLOR)
                for r, m, c in ctx.ref_items():
                    vx, vy = r["values"].get(ctx.names[j]), r["values"].get(ctx.names[i])
                    if vx is not None and vy is not None:
                        ax.plot(vx, vy, marker=m, color=c, ms=8 if m == "*" else 5.5, mec="k", mew=0.5, ls="none")
                ax.set_ylim(*yr)
            ax.set_xlim(*xr)
            from matplotlib.ticker import MaxNLocator

            ax.xaxis.set_major_locator(MaxNLocator(4))
            if i != j:
                ax.yaxis.set_major_locator(MaxNLocator(4))
            if i == d - 1:
                ax.set_xlabel(ctx.labels[j])
                ax.tick_params(axis="x", labelrotation=40)
            else:
                ax.set_xticklabels([])
            if j == 0 and i > 0:
                ax.set_ylabel(ctx.labels[i])
            elif j > 0 or i == 0:
                if i != j:
                    ax.set_yticklabels([])
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=POST_COLOR, lw=6, alpha=0.4, label="posterior (68 / 95 % regions)"),
               Line2D([], [], color=PRIOR_COLOR, ls="--", label="prior")]
    handles += [Line2D([], [], marker=m, color=c, mec="k", mew=0.5, ls="none", ms=7, label=r["label"])
                for r, m, c in ctx.ref_items()]
    fig.legend(handles=handles, loc="upper right", bbox_to_anchor=(0.98, 0.98), frameon=False)
    w = ctx.words
    title = f"Posterior given the measured {w.label} {ctx.y:.3g} ± {ctx.sigma:.2g} {w.unit}"
    if not ctx.converged:
        title += "  (sampler NOT converged)"
    fig.suptitle(title, x=0.02, ha="left", y=1.0)
    fig.subplots_adjust(hspace=0.08, wspace=0.08)
    return _save(fig, out_dir, "corner")


def marginals_plot(ctx: _Ctx, out_dir: Path) -> list[Path]:
    plt = _mpl()
    d = ctx.d
    ncol = min(d, 4)
    nrow = int(np.ceil(d / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.6 * ncol, 2.2 * nrow), squeeze=False)
    for k in range(nrow * ncol):
        ax = axes.flat[k]
        if k >= d:
            ax.set_visible(False)
            continue
        bins = np.linspace(ctx.low[k], ctx.high[k], 41)
        ax.hist(ctx.prior[:, k], bins=bins, density=True, color=PRIOR_COLOR, alpha=0.3, label="prior")
        ax.hist(ctx.flat[:, k], bins=bins, density=True, histtype="step", color=POST_COLOR, lw=1.4, label="posterior")
        med = np.median(ctx.flat[:, k])
        lo, hi = np.quantile(ctx.flat[:, k], [0.05, 0.95])
        ax.axvspan(lo, hi, color=POST_COLOR, alpha=0.08, label="90 % interval")
        ax.axvline(med, color=POST_COLOR, lw=1.0, label="median")
        for r, m, c in ctx.ref_items():
            v = r["values"].get(ctx.names[k])
            if v is not None:
                ax.axvline(v, color=c, ls=":", lw=1.2, label=r["label"])
        ax.set_xlim(ctx.low[k], ctx.high[k])
        ax.set_xlabel(ctx.labels[k])
        ax.set_ylabel("density")
        ax.set_title(f"median {med:.3g}, 90 %: [{lo:.3g}, {hi:.3g}]", fontsize=7.5)
    h, l = axes.flat[0].get_legend_handles_labels()
    seen = dict(zip(l, h))
    for ax in axes.flat[1:d]:
        for hh, ll in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(ll, hh)
    fig.legend(list(seen.values()), list(seen.keys()), loc="lower center", ncol=min(len(seen), 6), frameon=False,
               bbox_to_anchor=(0.5, -0.06))
    fig.tight_layout()
    return _save(fig, out_dir, "marginals")


def predictive_plot(ctx: _Ctx, out_dir: Path) -> list[Path]:
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(5.0, 3.6))
    allv = np.concatenate([ctx.y_rep, ctx.rate_model])
    lo, hi = np.quantile(allv, [0.001, 0.999])
    lo, hi = min(lo, ctx.y - 4 * ctx.sigma), max(hi, ctx.y + 4 * ctx.sigma)
    bins = np.linspace(lo, hi, 50)
    width = bins[1] - bins[0]

    def hist(v: np.ndarray, **kw: Any) -> None:  # densities normalised over all draws, not the visible ones
        ax.hist(v, bins=bins, weights=np.full(v.size, 1.0 / (v.size * width)), **kw)

    w = ctx.words
    hist(ctx.prior_rate, color=PRIOR_COLOR, alpha=0.25, label=f"prior model {w.label}")
    hist(ctx.rate_model, histtype="step", color="#2ca02c", lw=1.2, label=f"posterior model {w.label} $f\\,\\mu_{{GP}}$")
    hist(ctx.y_rep, histtype="step", color=POST_COLOR, lw=1.4, label="posterior predictive (measured mean)")
    ax.axvspan(ctx.y - ctx.sigma, ctx.y + ctx.sigma, color="#d62728", alpha=0.12, label="measurement ± σ")
    ax.axvline(ctx.y, color="#d62728", lw=1.2)
    ax.set_xlim(lo, hi)
    ax.set_xlabel(w.with_unit(w.name))
    ax.set_ylabel(f"probability density ({w.per_unit})" if w.unit else "probability density")
    q = np.quantile(ctx.y_rep, [0.05, 0.5, 0.95])
    ax.set_title(f"predictive median {q[1]:.3f} {w.unit}, 90 %: [{q[0]:.3f}, {q[2]:.3f}]", fontsize=8)
    ax.legend(frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)
    fig.tight_layout()
    return _save(fig, out_dir, "predictive")


def parity_plot(ctx: _Ctx, out_dir: Path) -> list[Path]:
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(3.8, 3.6))
    if ctx.design is None or "loo_mean" not in ctx.design:
        ax.text(0.5, 0.5, "no design runs / LOO data in this posterior file", ha="center", transform=ax.transAxes)
        return _save(fig, out_dir, "parity")
    cd = ctx.design
    y = np.asarray(cd["design_rate"].values)
    m = np.asarray(cd["loo_mean"].values)
    lo = np.asarray(cd["loo_lo95"].values)
    hi = np.asarray(cd["loo_hi95"].values)
    inside = (y >= lo) & (y <= hi)
    for sel, col, lab in ((inside, POST_COLOR, "inside 95 % band"), (~inside, "#d62728", "outside")):
        if sel.any():
            ax.errorbar(y[sel], m[sel], yerr=[m[sel] - lo[sel], hi[sel] - m[sel]], fmt="o", ms=3.5, color=col,
                        elinewidth=0.8, capsize=1.5, label=f"{lab} ({sel.sum()})")
    a, b = min(y.min(), lo.min()), max(y.max(), hi.max())
    pad = 0.04 * (b - a)
    ax.plot([a - pad, b + pad], [a - pad, b + pad], color="k", lw=0.8, ls="--", label="1:1")
    ax.axhspan(ctx.y - ctx.sigma, ctx.y + ctx.sigma, color="#d62728", alpha=0.08)
    ax.set_xlim(a - pad, b + pad)
    ax.set_ylim(a - pad, b + pad)
    ax.set_aspect("equal")
    w = ctx.words
    ax.set_xlabel(w.with_unit(f"design run {w.label}, simulated"))
    ax.set_ylabel(w.with_unit("surrogate held-out prediction"))
    cv = json.loads(cd.attrs.get("cv", "{}"))
    if cv:
        ax.set_title(f"{cv.get('method', 'LOO')}: RMSE {cv['rmse_kg_s']:.3g} {w.unit}, "
                     f"{100 * cv['coverage95']:.0f} % in 95 % band", fontsize=8)
    ax.legend(frameon=False, loc="upper left")
    fig.tight_layout()
    return _save(fig, out_dir, "parity")


def trace_plot(ctx: _Ctx, out_dir: Path) -> list[Path]:
    plt = _mpl()
    d = ctx.d
    fig, axes = plt.subplots(d + 1, 1, figsize=(6.4, 1.25 * (d + 1) + 0.4), sharex=True, squeeze=False)
    for k, n in enumerate(ctx.names):
        ax = axes[k, 0]
        v = ctx.post[n]  # (chain, draw)
        ax.plot(v.T, color=POST_COLOR, lw=0.4, alpha=0.25)
        ax.plot(np.median(v, axis=0), color="k", lw=0.8)
        ax.set_ylabel(ctx.labels[k])
        ax.set_ylim(ctx.low[k], ctx.high[k])
    ax = axes[d, 0]
    ax.plot(ctx.lp.T, color="#2ca02c", lw=0.4, alpha=0.25)
    ax.set_ylabel("log posterior")
    ax.set_xlabel(f"kept draw (every {ctx.thin} step(s) after {ctx.burn} burn-in steps); one line per walker")
    fig.align_ylabels(axes[:, 0])
    fig.tight_layout()
    return _save(fig, out_dir, "trace")


def band_maps_plot(ctx: _Ctx, out_dir: Path) -> list[Path]:
    plt = _mpl()
    if ctx.maps is None:
        fig, ax = plt.subplots()
        ax.text(0.5, 0.5, "no surrogate maps in this posterior file", ha="center")
        return _save(fig, out_dir, "solution_bands")
    mp = ctx.maps
    px = [str(s) for s in np.asarray(mp["pair_x"].values)]
    py = [str(s) for s in np.asarray(mp["pair_y"].values)]
    mean = np.asarray(mp["rate_mean"].values)
    sd = np.asarray(mp["rate_sd"].values)
    u = np.asarray(mp["u"].values)
    fixed = np.asarray(mp["fixed"].values)
    npair = len(px)
    ncol = min(3, npair)
    nrow = int(np.ceil(npair / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol, 2.9 * nrow + 0.5), squeeze=False)
    vmin, vmax = float(np.nanmin(mean)), float(np.nanmax(mean))
    levels = np.linspace(vmin, vmax, 21) if vmax > vmin else None
    if ctx.design is not None:
        Xd = np.asarray(ctx.design["design_theta"].values)
    cf = None
    for k in range(nrow * ncol):
        ax = axes.flat[k]
        if k >= npair:
            ax.set_visible(False)
            continue
        i, j = ctx.names.index(px[k]), ctx.names.index(py[k])
        xs = ctx.low[i] + u * (ctx.high[i] - ctx.low[i])
        ys = ctx.low[j] + u * (ctx.high[j] - ctx.low[j])
        Z = mean[k].T  # rows: y (v), columns: x (u)
        cf = ax.contourf(xs, ys, Z, levels=levels, cmap="viridis")
        ax.contourf(xs, ys, Z, levels=[ctx.y - ctx.sigma, ctx.y + ctx.sigma], colors="white", alpha=0.35)
        ax.contour(xs, ys, Z, levels=[ctx.y - ctx.sigma, ctx.y + ctx.sigma], colors="white", linewidths=0.9,
                   linestyles="--")
        ax.contour(xs, ys, Z, levels=[ctx.y], colors="white", linewidths=1.4)
        # where the surrogate itself is unsure by more than the measurement, hatch
        S = sd[k].T
        if np.nanmax(S) > ctx.sigma:
            ax.contourf(xs, ys, S, levels=[ctx.sigma, np.nanmax(S) * 1.001], colors="none", hatches=["////"])
        if ctx.design is not None:
            ax.plot(Xd[:, i], Xd[:, j], "o", ms=2.6, mfc="k", mec="white", mew=0.4, ls="none")
        ax.plot(fixed[i], fixed[j], marker="+", color="#d62728", ms=9, mew=1.6, ls="none")
        for r, m, c in ctx.ref_items():
            vx, vy = r["values"].get(px[k]), r["values"].get(py[k])
            if vx is not None and vy is not None:
                ax.plot(vx, vy, marker=m, color=c, ms=9 if m == "*" else 6, mec="k", mew=0.5, ls="none")
        ax.set_xlim(ctx.low[i], ctx.high[i])
        ax.set_ylim(ctx.low[j], ctx.high[j])
        ax.set_xlabel(ctx.labels[i])
        ax.set_ylabel(ctx.labels[j])
        others = [f"{ctx.names[q]}={fixed[q]:.3g}" for q in range(ctx.d) if q not in (i, j)]
        if others:
            ax.set_title("others at posterior median: " + ", ".join(others), fontsize=6.5)
    fig.tight_layout(rect=(0, 0.07, 0.92, 1))
    if cf is not None:
        cax = fig.add_axes((0.93, 0.15, 0.015, 0.7))
        cb = fig.colorbar(cf, cax=cax, format="%.2f")
        cb.set_label(ctx.words.with_unit(f"corrected surrogate {ctx.words.label}"))
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    u = ctx.words.unit
    handles = [Line2D([], [], color="white", lw=1.4, label=f"measured {ctx.y:.3g} {u}"),
               Patch(facecolor="white", edgecolor="0.4", ls="--", alpha=0.6, label=f"± σ = {ctx.sigma:.2g} {u} band"),
               Patch(facecolor="none", edgecolor="0.3", hatch="////", label="surrogate sd > σ"),
               Line2D([], [], marker="o", color="k", mec="white", ls="none", ms=4, label="design runs (projected)"),
               Line2D([], [], marker="+", color="#d62728", ls="none", ms=8, mew=1.6, label="posterior median")]
    handles += [Line2D([], [], marker=m, color=c, mec="k", mew=0.5, ls="none", ms=7, label=r["label"])
                for r, m, c in ctx.ref_items()]
    leg = fig.legend(handles=handles, loc="lower center", ncol=4, frameon=True, bbox_to_anchor=(0.46, 0.0))
    leg.get_frame().set_facecolor("0.85")
    return _save(fig, out_dir, "solution_bands")


PLOTS = {"corner": corner_plot, "marginals": marginals_plot, "predictive": predictive_plot,
         "parity": parity_plot, "trace": trace_plot, "solution_bands": band_maps_plot}


def plot_all(posterior_path: str | Path, out_dir: str | Path, which: list[str] | None = None) -> list[Path]:
    """Draw every figure of a posterior netCDF into ``out_dir`` (created); return the files written."""
    from bayescal.errors import BayescalError
    from bayescal.inference.netcdf import read_idata

    idata = read_idata(posterior_path)
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BayescalError(f"--out {out_dir}: cannot create folder ({e.strerror})") from None
    ctx = _Ctx(idata)
    files: list[Path] = []
    for name in which or list(PLOTS):
        if name not in PLOTS:
            raise BayescalError(f"unknown plot {name!r} (known: {', '.join(PLOTS)})")
        files += PLOTS[name](ctx, out_dir)
    return files


# ---- sensitivity / ridge figures (``bayescal analyse``; drawn from the analysis dict) ------------------
S1_COLOR = "#6a9fd8"
ST_COLOR = POST_COLOR


def sobol_plot(analysis: dict, out_dir: str | Path, stem: str = "sobol") -> list[Path]:
    """Bar charts of first-order (S1) and total (ST) Sobol' indices with their confidence intervals, one pair
    of bars per parameter in order of the prior-box ST, each bar labelled with its value: over the prior box
    and, when the analysis has it (``sobol_posterior``), over the bounding box of the posterior's central
    region; each panel's title gives the corrected rate's sd over its box in sigma_meas."""
    plt = _mpl()
    label = analysis["measurement"]["label"]
    panels = [("prior box", analysis["sobol"])]
    if analysis.get("sobol_posterior"):
        panels.append(("posterior 95 % box", analysis["sobol_posterior"]))
    names = list(analysis["sobol"]["ranking_by_ST"])
    lab = dict(zip(analysis["parameters"], analysis.get("labels", analysis["parameters"])))
    fig, axes = plt.subplots(1, len(panels), figsize=(len(panels) * max(3.6, 1.05 * len(names) + 1.6), 3.3),
                             squeeze=False)
    x = np.arange(len(names))
    w = 0.38
    for ax, (title, sob) in zip(axes.flat, panels):
        idx = sob["indices"]
        S1 = np.array([idx[n]["S1"] for n in names])
        S1c = np.array([idx[n]["S1_conf"] for n in names])
        ST = np.array([idx[n]["ST"] for n in names])
        STc = np.array([idx[n]["ST_conf"] for n in names])
        kw = {"capsize": 2.5, "error_kw": {"elinewidth": 0.9, "capthick": 0.9}}
        ax.bar(x - w / 2, S1, w, yerr=S1c, color=S1_COLOR, label="first order $S_1$", **kw)
        ax.bar(x + w / 2, ST, w, yerr=STc, color=ST_COLOR, label="total $S_T$", **kw)
        top = float(np.max(np.r_[S1 + S1c, ST + STc, 0.1]))
        for xi, v, c in [*zip(x - w / 2, S1, S1c), *zip(x + w / 2, ST, STc)]:
            ax.text(xi, max(v + c, 0.0) + 0.015 * top, f"{v:.3f}" if abs(v) >= 1e-2 else f"{v:.1e}", ha="center",
                    va="bottom", fontsize=6.5, rotation=90 if len(names) > 6 else 0)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xticks(x)
        ax.set_xticklabels([lab.get(n, n) for n in names])
        ax.set_ylabel(f"Sobol' index (share of {label} variance)")
        ax.set_ylim(min(-0.05, float(np.min(np.r_[S1 - S1c, ST - STc])) - 0.02), 1.12 * top + 0.02)
        pct = f"{100 * sob['conf_level']:.0f} %"
        sd = sob.get("corrected_rate_sd_sigma_meas")
        ax.set_title(f"over the {title}" + (f": {label} sd {sd:.3g} $\\sigma_{{meas}}$" if sd is not None else "")
                     + f"\n{sob['n_evaluations']} evaluations, bars: {pct} CI", fontsize=7.5)
        ax.legend(frameon=False, loc="upper right")
    fig.tight_layout()
    return _save(fig, Path(out_dir), stem)


def _sig_text(v: float) -> str:
    return f"{v:.0f}" if abs(v) >= 10 else f"{v:.1f}" if abs(v) >= 1 else f"{v:.2g}"


EFFECT_COLORS = {"determined": "#2e8b57", "confounded": "#e08a1e", "weak": "#9c7bd0", "inert": PRIOR_COLOR}


def effect_plot(analysis: dict, out_dir: str | Path, stem: str = "effect") -> list[Path]:
    """Each parameter's effect over its box at the posterior (median over draws, 90 % range as a whisker) in
    units of sigma_meas, log scale, coloured by its verdict, with the inert threshold dashed."""
    plt = _mpl()
    from matplotlib.patches import Patch

    per = analysis["verdict"]["parameters"]
    names = sorted(analysis["parameters"], key=lambda n: per[n]["effect_sigma"])
    lab = dict(zip(analysis["parameters"], analysis.get("labels", analysis["parameters"])))
    med = np.array([per[n]["effect_sigma"] for n in names])
    lo = np.array([per[n]["effect_sigma_90"][0] for n in names])
    hi = np.array([per[n]["effect_sigma_90"][1] for n in names])
    floor = max(1e-3, 0.3 * float(np.min(np.r_[lo[lo > 0], med[med > 0], 1.0])))
    y = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(5.2, 0.5 * len(names) + 1.5))
    cols = [EFFECT_COLORS.get(per[n]["class"], "0.5") for n in names]
    ax.barh(y, np.maximum(med, floor) - floor, left=floor, color=cols, height=0.55)
    ax.errorbar(np.maximum(med, floor), y, xerr=[np.maximum(med, floor) - np.maximum(lo, floor),
                                                   np.maximum(hi, floor) - np.maximum(med, floor)],
                fmt="none", ecolor="k", elinewidth=0.9, capsize=3)
    for yi, v, n in zip(y, med, names):
        ax.text(max(hi[list(names).index(n)], floor) * 1.12, yi, f"{_sig_text(v)} σ  {per[n]['class']}",
                va="center", fontsize=7)
    thr = analysis["verdict"].get("thresholds", {}).get("inert_effect_sigma_below")
    if thr:
        ax.axvline(thr, color="0.3", lw=0.9, ls="--")
        ax.text(thr, len(names) - 0.45, f" inert below {thr:g} $\\sigma_{{meas}}$", fontsize=6.5, va="bottom")
    ax.set_xscale("log")
    ax.set_xlim(floor, 4.0 * float(np.max(np.r_[hi, med, 1.0])))
    ax.set_ylim(-0.6, len(names) - 0.1)
    ax.set_yticks(y)
    ax.set_yticklabels([lab.get(n, n) for n in names])
    eff, meas = analysis["effects"], analysis["measurement"]
    ax.set_xlabel(f"range of the corrected {meas['label']} over the parameter's box ($\\sigma_{{meas}}$)")
    ax.set_title(f"effect at the posterior: {eff['n_draws']} draws, others held at each draw; "
                 f"$\\sigma_{{meas}}$ = {eff['sigma_meas_kg_s']:g} {meas['unit']}\nbar: median, whisker: 90 % of the "
                 f"draws",
                 fontsize=7.5)
    present = [c for c in EFFECT_COLORS if any(per[n]["class"] == c for n in names)]
    ax.legend(handles=[Patch(color=EFFECT_COLORS[c], label=c) for c in present], frameon=False, fontsize=7,
              loc="lower right")
    fig.tight_layout()
    return _save(fig, Path(out_dir), stem)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the True runs of a boolean array."""
    out, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        if not m and start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(mask)))
    return out


def ridge_plot(analysis: dict, out_dir: str | Path, draws: np.ndarray | None = None, stem: str = "ridge",
               max_points: int = 4000) -> list[Path]:
    """Profile curves (the y that reproduces the measured rate as a function of x, with its k-sd band and the
    stretches of x where the box holds no solution) over the posterior draws, one panel per profile, and a
    panel of the posterior's principal axes in the unit box (components, and each axis's sd as a share of
    the prior's)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    plt = _mpl()
    names = analysis["parameters"]
    lab = dict(zip(names, analysis.get("labels", names)))
    meas = analysis["measurement"]
    low = dict(zip(names, analysis["bounds_low"]))
    high = dict(zip(names, analysis["bounds_high"]))
    profiles = analysis.get("profiles", [])
    npan = len(profiles) + 1
    ncol = 2 if npan == 4 else min(3, npan)
    nrow = int(np.ceil(npan / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.5 * ncol, 3.0 * nrow + 0.6), squeeze=False)
    refs = analysis.get("references", [])
    sub = None
    if draws is not None and len(draws):
        rng = np.random.default_rng(0)
        sub = draws if len(draws) <= max_points else draws[rng.choice(len(draws), max_points, replace=False)]

    def arr(v: list) -> np.ndarray:
        return np.array([np.nan if e is None else e for e in v], dtype=float)

    for k, pc in enumerate(profiles):
        ax = axes.flat[k]
        xn, yn = pc["x_name"], pc["y_name"]
        x, y, ylo, yhi = arr(pc["x"]), arr(pc["y"]), arr(pc["y_lo"]), arr(pc["y_hi"])
        status = np.array(pc["status"])
        if sub is not None:
            ax.plot(sub[:, names.index(xn)], sub[:, names.index(yn)], ".", ms=1.2, color=PRIOR_COLOR, alpha=0.35,
                    rasterized=True, zorder=1)
        band = status != "none"
        for a, b in _runs(band):
            ax.fill_between(x[a:b], ylo[a:b], yhi[a:b], color=POST_COLOR, alpha=0.22, lw=0, zorder=2)
        for a, b in _runs(status == "none"):  # no solution in the box: grey the x stretch
            x0 = x[a] - (0.5 * (x[a] - x[a - 1]) if a > 0 else 0.0)
            x1 = x[b - 1] + (0.5 * (x[b] - x[b - 1]) if b < len(x) else 0.0)
            ax.axvspan(x0, x1, facecolor="0.9", edgecolor="0.7", hatch="\\\\\\", lw=0, zorder=0)
        for a, b in _runs(status == "solution"):
            ax.plot(x[a:b], y[a:b], color=POST_COLOR, lw=1.6, zorder=3)
        for r, (m, c) in zip(refs, zip(MARKERS, REF_COLORS)):
            vx, vy = r["values"].get(xn), r["values"].get(yn)
            if vx is not None and vy is not None:
                ax.plot(vx, vy, marker=m, color=c, ms=8 if m == "*" else 5.5, mec="k", mew=0.5, ls="none", zorder=4)
        ax.set_xlim(low[xn], high[xn])
        ax.set_ylim(low[yn], high[yn])
        ax.set_xlabel(lab.get(xn, xn))
        ax.set_ylabel(lab.get(yn, yn))
        others = ", ".join(f"{n}={v:.3g}" for n, v in pc.get("fixed", {}).items())
        ax.set_title(f"{yn} giving {pc['measured_kg_s']:.3g} {meas['unit']}" + (f"; {others}" if others else ""),
                     fontsize=6.5)
    # principal axes panel
    ax = axes.flat[len(profiles)]
    pa = analysis["principal_axes"]
    axs = pa["axes_longest_first"]
    V = np.array([[a["vector"][n] for n in names] for a in axs])  # rows: axes
    im = ax.imshow(V, cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
    for i in range(V.shape[0]):
        for j in range(V.shape[1]):
            ax.text(j, i, f"{V[i, j]:+.2f}", ha="center", va="center", fontsize=6.5,
                    color="white" if abs(V[i, j]) > 0.6 else "k")
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels([lab.get(n, n) for n in names])
    ax.set_yticks(range(len(axs)))
    ax.set_yticklabels([f"axis {a['axis'] + 1}: sd {a['sd_ratio']:.2f}" for a in axs], fontsize=7)
    ax.spines[:].set_visible(False)
    ax.tick_params(length=0)
    title = "principal axes in the unit box (longest first);\nsd as a share of the prior's along the axis"
    for g in pa.get("near_degenerate_axis_groups", []):
        title += f"\naxes {g[0] + 1}-{g[-1] + 1} nearly equal in length: only their span is meaningful"
    ax.set_title(title, fontsize=6.5)
    cb = fig.colorbar(im, ax=ax, fraction=0.05, pad=0.03)
    cb.set_label("component", fontsize=7)
    for k in range(npan, nrow * ncol):
        axes.flat[k].set_visible(False)
    kk = profiles[0]["k_sd"] if profiles else 2.0
    handles = [Line2D([], [], color=POST_COLOR, lw=1.6, label=f"reproduces the measured {meas['label']}"),
               Patch(facecolor=POST_COLOR, alpha=0.22, label=f"|measured - model| ≤ {kk:g} combined sd"),
               Patch(facecolor="0.9", edgecolor="0.7", hatch="\\\\\\", label="no solution in the box")]
    if sub is not None:
        handles.append(Line2D([], [], marker=".", color=PRIOR_COLOR, ls="none", ms=4, label="posterior draws"))
    handles += [Line2D([], [], marker=m, color=c, mec="k", mew=0.5, ls="none", ms=6, label=r["label"])
                for r, (m, c) in zip(refs, zip(MARKERS, REF_COLORS))
                if any(r["values"].get(p["x_name"]) is not None and r["values"].get(p["y_name"]) is not None
                       for p in profiles)]
    fig.suptitle(f"Ridge of the posterior: measured {meas['rate_kg_s']:.3g} ± {meas['sigma_kg_s']:.2g} "
                 f"{meas['unit']}; "
                 f"others at the posterior median", x=0.02, ha="left", fontsize=8.5)
    fig.tight_layout(rect=(0, 0.1 if nrow == 1 else 0.07, 1, 0.97))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 4), frameon=False,
               bbox_to_anchor=(0.5, 0.0))
    return _save(fig, Path(out_dir), stem)


def analysis_figures(analysis: dict, out_dir: str | Path, draws: np.ndarray | None = None) -> list[Path]:
    """The figures of ``bayescal analyse``: effects at the measurement's scale, Sobol' indices, the ridge."""
    return (effect_plot(analysis, out_dir) + sobol_plot(analysis, out_dir)
            + ridge_plot(analysis, out_dir, draws=draws))


def validation_plot(result: dict, experiment: Any, out_dir: str | Path, stem: str = "validation") -> list[Path]:
    """`bayescal validate`: (left) each point's corrected surrogate prediction and simulator rate (+- 2 sd)
    against the measured band, verdict (b); (middle) each point's z-score of the simulator against the
    surrogate with the +- limit and the mean z +- 2 s.e., verdict (a); (right) where the points sit in the
    unit box (parallel coordinates). Posterior members dark, outside points green hexagons, references in
    their colours."""
    plt = _mpl()
    out_dir = Path(out_dir)
    rows = result["rows"]
    m = result["measurement"]
    w = experiment.measurement.words
    sc = result.get("surrogate_check") or {}
    mc = result.get("measurement_check") or {}
    fig, (ax, zx, bx) = plt.subplots(1, 3, figsize=(12.4, 3.7), gridspec_kw={"width_ratios": [1.3, 1.0, 1.0]})
    y, s = m["rate_kg_s"], m["sigma_kg_s"]
    ax.axhspan(y - 2 * s, y + 2 * s, color=POST_COLOR, alpha=0.10, lw=0, label=r"measured $\pm 2\sigma$")
    ax.axhspan(y - s, y + s, color=POST_COLOR, alpha=0.16, lw=0)
    ax.axhline(y, color=POST_COLOR, lw=0.8)
    ref_k = 0
    styles = []
    for r in rows:
        if r["kind"] == "reference":
            styles.append((REF_COLORS[ref_k % len(REF_COLORS)], MARKERS[ref_k % len(MARKERS)]))
            ref_k += 1
        elif r["kind"] == "outside":
            styles.append(("#2ca02c", "h"))
        else:
            styles.append(("#333333", "o"))
    for i, (r, (color, marker)) in enumerate(zip(rows, styles)):
        ax.errorbar(i - 0.12, r["surrogate_mean_kg_s"], yerr=2 * r["surrogate_sd_kg_s"], fmt=marker, mfc="white",
                    mec=color, ecolor=color, ms=5, capsize=2, lw=0.9,
                    label="surrogate" if i == 0 else None)
        if r["dem_rate_kg_s"] is not None:
            ax.errorbar(i + 0.12, r["dem_rate_kg_s"], yerr=2 * r["dem_stderr_kg_s"], fmt=marker, color=color, ms=5,
                        capsize=2, lw=0.9, label="simulator" if i == 0 else None)
    labels = [r["label"] for r in rows]
    ax.set_xticks(range(len(rows)))
    ax.set_xticklabels(labels, rotation=40, ha="right", fontsize=7.5)
    ax.set_ylabel(w.with_unit(f"corrected {w.label}"))
    title = "(b) reproduce the measurement?"
    if mc.get("n_points"):
        title += f"\n{mc['n_inside']} of {mc['n_points']} posterior members in the band"
    ax.set_title(title, fontsize=9)
    ax.legend(loc="best", frameon=False, fontsize=7.5)
    # (a) z-scores
    lim = sc.get("z_limit", 2.0)
    zx.axhspan(-lim, lim, color=PRIOR_COLOR, alpha=0.12, lw=0, label=rf"$|z| \leq {lim:g}$")
    zx.axhline(0.0, color=PRIOR_COLOR, lw=0.8)
    if sc.get("mean_z") is not None:
        mz, se = sc["mean_z"], sc.get("mean_z_se")
        zx.axhline(mz, color="#d62728" if sc.get("offset") else POST_COLOR, lw=1.0, ls="--", label="mean z")
        if se is not None:
            zx.axhspan(mz - sc.get("offset_se_limit", 2.0) * se, mz + sc.get("offset_se_limit", 2.0) * se,
                       color="#d62728" if sc.get("offset") else POST_COLOR, alpha=0.12, lw=0,
                       label=rf"mean $\pm {sc.get('offset_se_limit', 2.0):g}$ s.e.")
    for i, (r, (color, marker)) in enumerate(zip(rows, styles)):
        if r.get("z") is not None:
            zx.plot(i, r["z"], marker, color=color, ms=6)
    zx.set_xticks(range(len(rows)))
    zx.set_xticklabels(labels, rotation=40, ha="right", fontsize=7.5)
    zx.set_xlim(-0.6, len(rows) - 0.4)
    zmax = max([lim] + [abs(r["z"]) for r in rows if r.get("z") is not None])
    zx.set_ylim(-1.25 * zmax, 1.25 * zmax)
    zx.set_ylabel(r"z = (simulator $-$ surrogate) / $\sigma$")
    verdict = sc.get("confirmed")
    zx.set_title("(a) simulator confirms the surrogate?\n"
                 + {True: "confirmed", False: "NOT confirmed", None: "not judged"}[verdict]
                 + (f": {sc['n_within']} of {sc['n_points']} within, mean z {sc['mean_z']:+.2f}"
                    if sc.get("n_points") else ""), fontsize=9, color="#d62728" if verdict is False else "black")
    zx.legend(loc="best", frameon=False, fontsize=7.5)
    names = experiment.names
    xs = np.arange(len(names))
    for r, (color, _) in zip(rows, styles):
        u = experiment.to_unit(np.array([r["params"][n] for n in names]))
        bx.plot(xs, u, marker="o", color=color, ms=3, lw=0.9, alpha=0.9, ls="--" if r["kind"] == "outside" else "-")
    bx.set_xticks(xs)
    bx.set_xticklabels([p.label or p.name for p in experiment.parameters])
    bx.set_ylim(-0.03, 1.03)
    bx.set_ylabel("position in the prior box (0 = low, 1 = high)")
    bx.set_title("the validated parameter sets\n(outside points dashed)", fontsize=9)
    fig.tight_layout()
    return _save(fig, out_dir, stem)


def measurement_figure(measurement: Any, out_dir: str | Path, stem: str = "measurement_repeats") -> list[Path]:
    """Each repeat's record with its fitted line and window (PNG + PDF in ``out_dir``).

    ``measurement`` is a :class:`bayescal.experiment.config.Measurement` made from files (or a
    :class:`bayescal.experiment.measurement_files.FileMeasurement`)."""
    import math

    plt = _mpl()
    fits = getattr(measurement, "repeat_fits", None) or getattr(measurement, "fits", None)
    if not fits:
        raise ValueError("the measurement has no per-repeat fits (it was not made from files)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = len(fits)
    ncol = min(n, 3)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.6 * ncol, 2.2 * nrow), squeeze=False)
    for ax, f in zip(axes.ravel(), fits):
        ax.plot(f.time_s, f.mass_kg, ".", ms=2, color="0.5", label="record")
        tt = np.array([f.t_start_s, f.t_end_s])
        ax.plot(tt, f.intercept_kg + f.slope_kg_s * tt, "-", color="C3", lw=1.5,
                label=f"OLS {f.rate_kg_s:.3f} kg/s")
        ax.axvspan(f.t_start_s, f.t_end_s, color="C3", alpha=0.08, lw=0)
        ax.set_title(Path(f.path).name)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("mass [kg]")
        ax.legend(loc="best", frameon=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    rate = measurement.rate_kg_s
    sem = measurement.sem_kg_s if hasattr(measurement, "sem_kg_s") else measurement.sigma_kg_s  # FileMeasurement / Measurement
    fig.suptitle(f"{n} repeats, fit window {fits[0].window}: {rate:.4f} +- {sem:.4f} kg/s (mean +- s/sqrt(n))",
                 fontsize=9)
    fig.tight_layout()
    return _save(fig, out, stem)
