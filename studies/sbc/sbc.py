"""Simulation-based calibration (Talts et al. 2018, arXiv:1804.06788) of the whole calibration pipeline.

Each replication does what a user's calibration does, on a cheap simulator with the same four parameters:

1. a true parameter set theta* drawn from the experiment's prior;
2. a measurement simulated from it as the likelihood assumes it arises:
   y = f g(theta*) (1 + s_f e1) + sigma_meas e2, with g the simulator's noise-free rate and e1, e2 ~ N(0, 1);
3. a fresh design of the campaign's size (Latin hypercube, the first points replicated) run on the simulator
   with its ~1 % run-to-run scatter;
4. the Gaussian-process surrogate fitted to those runs, and emcee sampling the posterior as ``bayescal fit``
   does (bayescal.inference.posterior.PosteriorModel and sample_posterior);
5. the rank of theta* among L posterior draws, per parameter, and whether theta* lies in the central
   50 / 90 / 95 % credible intervals.

If the pipeline is calibrated, every rank is uniform on 0..L and each interval holds theta* at its nominal
rate. A posterior too narrow puts the truth in the tails (U-shaped ranks, coverage below nominal); one too
wide puts it in the middle (a hump, coverage above nominal). ``verdict`` checks both sides: the count of
covered replications at each level against the central 99 % interval of Binomial(n, level), and the rank
histogram against uniform with a chi-square test at 1 %.

    python -m studies.sbc run [--layout silo|column] [--reps 200] [--workers 2]   # resumable: done ones kept
    python -m studies.sbc summarise [--layout silo|column]  # table + rank histograms from the committed file

The simulator is bayescal.testing.beverloo_ridge (Beverloo's law times a made-up friction factor, 1 %
scatter): not a physical model, a stand-in with the DEM's structure (rate proportional to rho, friction
trading off against it) that costs nothing to run.

Two layouts (``--layout``), each with its own files:

- ``silo`` (replications.jsonl, sbc.md): experiments/proppant_silo.toml, the GP over all four parameters and
  one constant correction factor;
- ``column`` (replications_column.jsonl, sbc_column.md): the shipped experiments/proppant_column.toml, its
  layout in full: rho carried exactly (the design holds it at 2000 kg/m3 and spreads 24 points over the
  other three), and a correction r(mu0, mur) x factor whose r is the ratio model fitted to paired runs. The
  cheap simulator gets a fine twin, its rate times a made-up ratio (:func:`fine_over_design`, +10 % at the
  lowest friction, fading with mu0, as the study's pairs do), run at the committed pairs' points with
  0.2 % scatter. The measurement is simulated from the fine twin: y = factor g(theta*) r(theta*) (1 + s_f e1)
  + sigma_meas e2, so the ratio model's error, not only its band, is inside what is checked.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "replications.jsonl"
LAYOUTS = ("silo", "column")
# The column layout's fine twin: its scatter, and the made-up ratio's size and decay over mu0
FINE_NOISE = 0.002
RATIO_AMPLITUDE = 0.10
RATIO_MU0_SCALE = 0.15
LEVELS = (0.5, 0.9, 0.95)
# Two-sided acceptance: a coverage count outside this central binomial interval, or a rank histogram
# whose chi-square p-value is below SBC_P_MIN, fails the check.
BINOMIAL_ACCEPT = 0.99
SBC_P_MIN = 0.01


@dataclass(frozen=True)
class SBCSettings:
    """One replication's pipeline at the campaign's size and ``bayescal fit``'s defaults (``layout`` "silo";
    :meth:`column` for the shipped column layout)."""

    layout: str = "silo"
    design_points: int = 32
    replicated_points: int = 4
    replicates: int = 3
    walkers: int = 32
    block_steps: int = 1000
    max_steps: int = 20000
    autocorr_multiple: float = 50.0
    gp_restarts: int = 4
    rank_draws: int = 99  # L: ranks take the values 0..L
    factor: float = 1.365  # correction f and its relative sd s_f, as in experiments/proppant_silo.toml
    factor_sigma: float = 0.024
    sigma_meas_kg_s: float = 0.02

    @classmethod
    def column(cls, **kw) -> "SBCSettings":
        """The shipped layout: experiments/proppant_column.toml's design size and constant factor."""
        return cls(**{"layout": "column", "design_points": 24, "factor": 1.242, "factor_sigma": 0.010, **kw})

    @classmethod
    def fast(cls, layout: str = "silo") -> "SBCSettings":
        """Smaller chains for the test suite (the design keeps the campaign's size)."""
        small = dict(walkers=16, block_steps=500, max_steps=2000, autocorr_multiple=20.0, gp_restarts=1, rank_draws=49)
        return cls.column(**small) if layout == "column" else cls(**small)


def _suffix(layout: str) -> str:
    """What a layout's files add to the silo layout's names (replications.jsonl, sbc.md, ...)."""
    return "" if layout == "silo" else f"_{layout}"


def results_path(layout: str) -> Path:
    """The replications file of a layout."""
    return HERE / f"replications{_suffix(layout)}.jsonl"


def fine_over_design(mu0, mur):
    """The column layout's made-up fine/design ratio: +RATIO_AMPLITUDE at mu0 = 0.05, mur = 0.05, decaying
    over RATIO_MU0_SCALE in mu0, and +-RATIO_AMPLITUDE / 10 of that across mur's box."""
    mu0, mur = np.asarray(mu0, dtype=float), np.asarray(mur, dtype=float)
    return 1.0 + RATIO_AMPLITUDE * np.exp(-(mu0 - 0.05) / RATIO_MU0_SCALE) * (1.0 + 2.0 * (mur - 0.05))


def experiment(settings: SBCSettings):
    """The layout's experiment (four parameters and boxes) with the SBC's constant correction; for the
    column layout its pairs are still the committed file's (``replicate`` puts the fine twin's in)."""
    from bayescal.experiment.config import Correction, load_experiment

    if settings.layout not in LAYOUTS:
        raise ValueError(f"layout {settings.layout!r}: use one of {', '.join(LAYOUTS)}")
    name = "proppant_silo.toml" if settings.layout == "silo" else "proppant_column.toml"
    exp = load_experiment(HERE.parents[1] / "experiments" / name, resolve_dem=False)
    if settings.layout == "silo":
        return replace(exp, correction=Correction(factor=settings.factor, sigma=settings.factor_sigma))
    return replace(exp, correction=replace(exp.correction, factor=settings.factor, sigma=settings.factor_sigma))


def twin_pairs(exp, rng: np.random.Generator):
    """Paired runs of the cheap simulator and its fine twin at the experiment's own pair points (the
    committed pairs'), each with its scatter and that scatter as its standard error."""
    from bayescal.testing import NOISE, rate_of

    paired = exp.correction.paired
    i0, ir = exp.names.index("mu0"), exp.names.index("mur")
    g = np.array([rate_of(dict(zip(exp.names, x))) for x in paired.theta])
    fine = g * fine_over_design([x[i0] for x in paired.theta], [x[ir] for x in paired.theta])
    design = g * (1 + NOISE * rng.standard_normal(len(g)))
    fine = fine * (1 + FINE_NOISE * rng.standard_normal(len(g)))
    return replace(paired, design_rate_kg_s=tuple(map(float, design)), fine_rate_kg_s=tuple(map(float, fine)),
                   design_stderr_kg_s=tuple(map(float, NOISE * design)),
                   fine_stderr_kg_s=tuple(map(float, FINE_NOISE * fine)), file=None, sha256=None)


def replicate(rep: int, settings: SBCSettings = SBCSettings(), keep_draws: bool = False) -> dict:
    """One SBC replication (seeded by ``rep``): the truth, its ranks and interval hits per parameter (and,
    with ``keep_draws``, the posterior draws per parameter under "draws")."""
    from bayescal.campaign.design import initial_design
    from bayescal.experiment.config import Measurement
    from bayescal.inference.posterior import PosteriorModel, credible_interval, sample_posterior
    from bayescal.emulator.surrogate import RateSurrogate
    from bayescal.testing import NOISE, rate_of

    exp = experiment(settings)
    rng = np.random.default_rng([20261216, rep])
    truth = exp.sample_prior(1, rng)[0]
    g = rate_of(dict(zip(exp.names, truth)))
    if settings.layout == "column":  # the measurement comes from the fine twin; the pairs are the twin's
        g *= float(fine_over_design(truth[exp.names.index("mu0")], truth[exp.names.index("mur")]))
        exp = replace(exp, correction=replace(exp.correction, paired=twin_pairs(exp, rng)))
    y = settings.factor * g * (1 + settings.factor_sigma * rng.standard_normal()) \
        + settings.sigma_meas_kg_s * rng.standard_normal()

    # the design spreads over the parameters without an exact power, as `bayescal design` does
    free = initial_design(settings.design_points, len(exp.design_dims), seed=int(rng.integers(2**31)))
    X = exp.to_physical(exp.design_unit_points(free))
    X = np.vstack([X] + [X[: settings.replicated_points]] * (settings.replicates - 1))
    rates = np.array([rate_of(dict(zip(exp.names, x))) for x in X]) * (1 + NOISE * rng.standard_normal(len(X)))
    sur = RateSurrogate(exp.lows, exp.highs, exp.names, n_restarts_optimizer=settings.gp_restarts,
                        random_state=rep, exact_powers=exp.exact_powers).fit(X, rates)

    model = PosteriorModel(exp, sur, measurement=Measurement(rate_kg_s=float(y), sigma_kg_s=settings.sigma_meas_kg_s,
                                                             sigma_is="mean"))
    res = sample_posterior(model, walkers=settings.walkers, block_steps=settings.block_steps,
                           max_steps=settings.max_steps, autocorr_multiple=settings.autocorr_multiple, seed=rep)
    draws = res.samples.reshape(-1, exp.ndim)
    pick = np.linspace(0, len(draws) - 1, settings.rank_draws).round().astype(int)  # evenly spaced: thinned
    out = {"rep": rep, "y_kg_s": float(y), "truth": dict(zip(exp.names, map(float, truth))),
           "converged": bool(res.converged), "tau_max": float(np.max(res.tau)), "n_steps": res.n_steps,
           "rank_draws": settings.rank_draws, "ranks": {}, "covered": {}}
    for j, name in enumerate(exp.names):
        out["ranks"][name] = int(np.sum(draws[pick, j] < truth[j]))
        out["covered"][name] = {str(p): bool(lo <= truth[j] <= hi)
                                for p in LEVELS for lo, hi in [credible_interval(draws[:, j], p)]}
    if keep_draws:
        out["draws"] = {name: draws[:, j].copy() for j, name in enumerate(exp.names)}
    return out


def binomial_bounds(n: int, level: float, accept: float = BINOMIAL_ACCEPT) -> tuple[int, int]:
    """Central ``accept`` interval of Binomial(n, level): covered counts a calibrated pipeline gives."""
    from scipy.stats import binom

    a = (1 - accept) / 2
    return int(binom.ppf(a, n, level)), int(binom.isf(a, n, level))


def verdict(reps: list[dict], names: list[str] | None = None) -> dict:
    """Two-sided checks per parameter: coverage counts against their binomial band at each level, and the
    rank histogram (10 bins) against uniform. ``ok`` is False when any check fails."""
    from scipy.stats import chisquare

    names = names or list(reps[0]["ranks"])
    n = len(reps)
    L = reps[0]["rank_draws"]
    table: dict = {"n_replications": n, "levels": list(LEVELS), "binomial_accept": BINOMIAL_ACCEPT,
                   "rank_p_min": SBC_P_MIN, "parameters": {}}
    ok = True
    bins = 10
    for name in names:
        row: dict = {"coverage": {}}
        for p in LEVELS:
            k = sum(r["covered"][name][str(p)] for r in reps)
            lo, hi = binomial_bounds(n, p)
            passed = lo <= k <= hi
            ok &= passed
            row["coverage"][str(p)] = {"covered": k, "fraction": k / n, "accept": [lo, hi], "ok": passed,
                                       "side": "ok" if passed else ("too narrow" if k < lo else "too wide")}
        ranks = np.array([r["ranks"][name] for r in reps])
        counts = np.histogram(ranks, bins=bins, range=(-0.5, L + 0.5))[0]
        p_value = float(chisquare(counts).pvalue)
        row["rank_histogram"] = counts.tolist()
        row["rank_chi2_p"] = p_value
        row["rank_ok"] = p_value >= SBC_P_MIN
        ok &= row["rank_ok"]
        table["parameters"][name] = row
    table["ok"] = bool(ok)
    return table


def rescaled(reps: list[dict], draws_fn) -> list[dict]:
    """Replications with coverage and ranks recomputed by ``draws_fn(rep) -> {name: draws}`` (for tests that
    show the check catches a posterior made too narrow or too wide)."""
    from bayescal.inference.posterior import credible_interval

    out = []
    for r in reps:
        d = draws_fn(r)
        L = r["rank_draws"]
        new = {**r, "ranks": {}, "covered": {}}
        for name, x in d.items():
            t = r["truth"][name]
            pick = np.linspace(0, len(x) - 1, L).round().astype(int)
            new["ranks"][name] = int(np.sum(x[pick] < t))
            new["covered"][name] = {str(p): bool(lo <= t <= hi) for p in LEVELS
                                    for lo, hi in [credible_interval(x, p)]}
        out.append(new)
    return out


def load(path: Path = RESULTS) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def settings_for(layout: str) -> SBCSettings:
    """The settings `run` uses for a layout (its defaults)."""
    return SBCSettings.column() if layout == "column" else SBCSettings()


def run(reps: int, workers: int, layout: str = "silo") -> int:
    """Run the layout's replications not yet in its file (appended one JSON line each as they finish)."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    path, settings = results_path(layout), settings_for(layout)
    done = {r["rep"] for r in load(path)}
    todo = [k for k in range(reps) if k not in done]
    with ProcessPoolExecutor(workers) as pool, open(path, "a") as fh:
        futures = [pool.submit(replicate, k, settings) for k in todo]
        for fut in tqdm(as_completed(futures), total=len(futures), desc="SBC replications"):
            fh.write(json.dumps(fut.result()) + "\n")
            fh.flush()
    return 0


def summarise(layout: str = "silo") -> dict:
    """sbc[_layout].json, .md and the rank-histogram figure from the layout's replications file."""
    path = results_path(layout)
    stem = f"sbc{_suffix(layout)}"
    reps = load(path)
    if not reps:
        raise SystemExit(f"{path}: no replications; run `python -m studies.sbc run --layout {layout}` first")
    table = verdict(reps)
    table["converged_fraction"] = float(np.mean([r["converged"] for r in reps]))
    table["settings"] = asdict(settings_for(layout))  # `run` always uses the layout's defaults
    (HERE / f"{stem}.json").write_text(json.dumps(table, indent=2) + "\n")
    what = ("the earlier layout (experiments/proppant_silo.toml: the GP over all four parameters, one constant "
            "factor)" if layout == "silo" else "the shipped layout (experiments/proppant_column.toml: rho exact, "
            "the paired runs' ratio model over (mu0, mur) times a constant; the cheap simulator's fine twin "
            "gives the pairs and the measurement)")
    lines = [f"# Simulation-based calibration of the pipeline ({table['n_replications']} replications)", "",
             f"Layout: {what}.", "",
             f"Generated by `python -m studies.sbc summarise --layout {layout}` from `{path.name}`. A count outside the central "
             f"{100 * BINOMIAL_ACCEPT:g} % binomial interval fails (below: too narrow, above: too wide); a rank "
             f"histogram with chi-square p < {SBC_P_MIN} fails.", "",
             "| parameter | " + " | ".join(f"{100 * p:g} % covered (accept)" for p in LEVELS) + " | rank χ² p |",
             "|---|" + "---|" * (len(LEVELS) + 1)]
    for name, row in table["parameters"].items():
        cells = [f"{c['covered']} / {table['n_replications']} ({c['accept'][0]}–{c['accept'][1]}) {c['side']}"
                 for c in row["coverage"].values()]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {row['rank_chi2_p']:.3f} |")
    lines += ["", f"Verdict: {'calibrated' if table['ok'] else 'NOT calibrated'} "
                  f"(chains converged in {100 * table['converged_fraction']:.0f} % of the replications)."]
    (HERE / f"{stem}.md").write_text("\n".join(lines) + "\n")
    figure(table, stem)
    return table


def figure(table: dict, stem: str = "sbc") -> list[Path]:
    from bayescal.reporting.plots import _mpl, _save

    plt = _mpl()
    names = list(table["parameters"])
    fig, axes = plt.subplots(1, len(names), figsize=(2.2 * len(names), 2.4), sharey=True)
    n = table["n_replications"]
    for ax, name in zip(np.atleast_1d(axes), names):
        counts = table["parameters"][name]["rank_histogram"]
        bins = len(counts)
        ax.bar(range(bins), counts, width=0.9, color="#1f4e9c")
        from scipy.stats import binom

        lo, hi = binom.ppf(0.005, n, 1 / bins), binom.isf(0.005, n, 1 / bins)
        ax.axhspan(lo, hi, color="grey", alpha=0.2, lw=0)
        ax.set_title(name)
        ax.set_xlabel("rank bin")
    np.atleast_1d(axes)[0].set_ylabel("replications")
    fig.suptitle(f"SBC rank histograms, {n} replications (band: 99 % for a uniform bin)", fontsize=8)
    fig.tight_layout()
    return _save(fig, HERE, f"{stem}_ranks")


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m studies.sbc", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the replications not yet done (resumable)")
    r.add_argument("--reps", type=int, default=200)
    r.add_argument("--workers", type=int, default=1)
    s = sub.add_parser("summarise", help="table, verdict and rank histograms from the layout's replications")
    for q in (r, s):
        q.add_argument("--layout", choices=LAYOUTS, default="silo",
                       help="silo: the earlier experiment (default); column: the shipped one")
    a = ap.parse_args(argv)
    if a.command == "run":
        if a.reps < 1 or a.workers < 1:
            ap.error("--reps and --workers must be >= 1")
        return run(a.reps, a.workers, a.layout)
    t = summarise(a.layout)
    print((HERE / f"sbc{_suffix(a.layout)}.md").read_text())
    return 0 if t["ok"] else 1
