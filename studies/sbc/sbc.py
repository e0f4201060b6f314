"""Simulation-based calibration (Talts et al. 2018, arXiv:1804.06788) of the whole calibration pipeline.

Each replication does what a user's calibration does, on a cheap simulator with the same four parameters:

1. a true parameter set theta* drawn from the experiment's prior;
2. a measurement simulated from it as the likelihood assumes it arises:
   y = f g(theta*) (1 + s_f e1) + sigma_meas e2, with g the simulator's noise-free rate and e1, e2 ~ N(0, 1);
3. a fresh design of the campaign's size (Latin hypercube, the first points replicated) run on the simulator
   with its ~1 % run-to-run scatter;
4. the Gaussian-process surrogate fitted to those runs, and emcee sampling the posterior as ``bayescal fit``
   does (PosteriorModel and sample_ensembles, the experiment's ``[fit]`` settings: 4 ensembles);
5. the rank of the truth among L posterior draws, and whether it lies in the central 50 / 90 / 95 % credible
   intervals, for each parameter and for two data-informed quantities (:data:`QUANTITIES`): the pipeline's
   corrected predicted rate f(theta) mu(theta), and its log-likelihood log p(y | theta), each evaluated at the
   draws and at theta*.

If the pipeline is calibrated, every rank is uniform on 0..L and each interval holds the truth at its nominal
rate. A posterior too narrow puts the truth in the tails (U-shaped ranks, coverage below nominal); one too
wide puts it in the middle (a hump, coverage above nominal). The parameters' ranks alone can barely fail
here: one measured rate leaves three of the four posteriors at their prior and rho's width comes from mu0's
box along the ridge, so a pipeline with a wrong correction or a wrong sigma_meas still ranks its parameters
uniformly (issue 27: 8-24 % of studies flag such defects). The data-informed quantities are what the one
measurement constrains (Modrak et al. 2023, Bayesian Analysis, "Simulation-based calibration checking for
Bayesian computation: the choice of test quantities shapes sensitivity"): a biased correction shifts the
truth's predicted rate away from the posterior's, a sigma too small puts it in the tails. Their power is
measured on deliberately wrong pipelines by :mod:`studies.sbc.power`.

``verdict`` (the one rule, also the power study's): for each ranked quantity, the count of covered
replications at each level against the central binomial interval, and the rank histogram against uniform
(chi-square); each of these checks at level FAMILY_ALPHA / (number of checks) (Bonferroni), so a calibrated
pipeline passes the whole verdict in at least 1 - FAMILY_ALPHA of studies.

    python -m studies.sbc run [--layout silo|column] [--reps 100] [--workers 1]   # resumable: done ones kept
    python -m studies.sbc summarise [--layout silo|column]  # table + rank histograms from the committed file
    python -m studies.sbc power run [--pairs K]|summarise   # the power table (studies/sbc/power.py)

Two layouts (``--layout``), each with its own files:

- ``silo`` (replications.jsonl, sbc.md): experiments/proppant_silo.toml, the GP over all four parameters and
  one constant correction factor, one emcee ensemble, on bayescal.testing.beverloo_ridge (the surrogate's own
  form: log W linear in the frictions). Kept as it was run; its replications rank the parameters only;
- ``column`` (replications_column.jsonl, sbc_column.md): the shipped experiments/proppant_column.toml, its
  layout in full: rho carried exactly (the design holds it at 2000 kg/m3 and spreads 24 points over the
  other three), a correction r(theta) x factor whose r is the ratio model fitted to paired runs (over the
  experiment's ``over``, with its length-scale floor; the factor its constant or its ``factor_by`` curve), the
  experiment's [fit] settings. The simulator is :mod:`studies.sbc.simulator` (log-rate saturating in mu0, an
  interaction of the frictions, W proportional to rho) with a fine twin whose ratio is concentrated at low mu0,
  run at the committed pairs' points (its ratio's excess over the floor moving with rho as the pairs measured,
  ``twin_density_exponent``, in studies made from 2026-12-25 on); the measurement is simulated from the fine
  twin: y = factor g(theta*) r(theta*) (1 + s_f e1) + sigma_meas e2, so the ratio model's error, not only its
  band, is inside what is checked. Each replication also records the posterior CDF of the data-informed quantities at the truth
  under the power study's importance sampler (``is_u``) beside emcee's (``emcee_u``): the check that the
  cheaper sampler is faithful.
"""

from __future__ import annotations

import json
from dataclasses import asdict, astuple, dataclass, replace
from pathlib import Path

import numpy as np

from dem import atomic

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "replications.jsonl"
LAYOUTS = ("silo", "column")
LEVELS = (0.5, 0.9, 0.95)
# The data-informed quantities ranked beside the parameters: the corrected predicted rate f mu (kg/s) and the
# log-likelihood of the measurement, at each draw and at the truth
QUANTITIES = ("rate_at_truth", "loglik_at_truth")
# The one threshold of every SBC verdict here: a calibrated pipeline fails a verdict in at most this share of
# studies, its checks (coverage at each level and the rank histogram, per quantity) split it (Bonferroni)
FAMILY_ALPHA = 0.05
MIN_PER_BIN = 5  # rank histograms get as many bins (at most 10) as keep >= this many expected per bin
SEED = 20261216


@dataclass(frozen=True)
class SBCSettings:
    """One replication's pipeline at the campaign's size and ``bayescal fit``'s defaults (``layout`` "silo";
    :meth:`column` for the shipped column layout, its experiment's [fit] settings)."""

    layout: str = "silo"
    design_points: int = 32
    replicated_points: int = 4
    replicates: int = 3
    walkers: int = 32
    block_steps: int = 1000
    max_steps: int = 20000
    autocorr_multiple: float = 50.0
    gp_restarts: int = 4
    ensembles: int = 1
    rank_draws: int = 99  # L: ranks take the values 0..L
    factor: float | None = 1.365  # correction f and its relative sd s_f, as in experiments/proppant_silo.toml
    factor_sigma: float | None = 0.024
    sigma_meas_kg_s: float = 0.02
    is_draws: int = 20000  # prior draws of the importance sampler (power study, and its check here)
    # the parameters the column layout's ratio model is over (its experiment's [correction] over); none for a
    # constant correction. Studies made before the field existed used ("mu0", "mur") (recorded_settings)
    ratio_over: tuple | None = None
    # the column layout's factor along one parameter ([correction.factor_by]) in place of factor and factor_sigma
    # (then None): (parameter, at, factor, sigma), tuples
    factor_by: tuple | None = None
    # the column layout's fine twin: its ratio's excess over the floor as (rho / 2000)^this (studies.sbc.simulator;
    # 0 in the studies made before it, whose twin's ratio did not move with rho)
    twin_density_exponent: float = 0.0
    # the column layout's ratio model's length-scale floor ([correction] ratio_length_scale_min; None: the
    # optimiser's bound, as in the studies made before it)
    ratio_length_scale_min: float | None = None

    @classmethod
    def column(cls, **kw) -> "SBCSettings":
        """The shipped layout: experiments/proppant_column.toml's design size, constant factor, measurement
        sigma and [fit] settings (walkers, steps, autocorrelation target, GP restarts, 4 ensembles), and the fine
        twin's density exponent as the pairs measured it."""
        from bayescal.emulator.correction import FactorBy
        from studies.sbc import simulator

        exp = _load("column")
        fit, d, c = exp.fit, exp.design, exp.correction
        constant = (dict(factor=float(c.factor), factor_sigma=float(c.sigma)) if c.factor_by is None else
                    dict(factor=None, factor_sigma=None, factor_by=astuple(FactorBy.of(c.factor_by))))
        base = dict(layout="column", design_points=d.n, replicated_points=d.replicated_points, replicates=d.replicates,
                    walkers=fit.walkers, block_steps=fit.block_steps, max_steps=fit.max_steps,
                    autocorr_multiple=float(fit.autocorr_multiple), gp_restarts=fit.gp_restarts,
                    ensembles=fit.ensembles, sigma_meas_kg_s=float(exp.measurement.sigma_eff_kg_s),
                    ratio_over=tuple(c.over), twin_density_exponent=simulator.R_RHO_EXPONENT,
                    ratio_length_scale_min=c.ratio_length_scale_min, **constant)
        return cls(**{**base, **kw})

    @classmethod
    def fast(cls, layout: str = "silo") -> "SBCSettings":
        """Smaller chains for the test suite (the design keeps the campaign's size; one ensemble)."""
        small = dict(walkers=16, block_steps=500, max_steps=2000, autocorr_multiple=20.0, gp_restarts=1, rank_draws=49,
                     ensembles=1, is_draws=5000)
        return cls.column(**small) if layout == "column" else cls(**small)


def _suffix(layout: str) -> str:
    """What a layout's files add to the silo layout's names (replications.jsonl, sbc.md, ...)."""
    return "" if layout == "silo" else f"_{layout}"


def results_path(layout: str) -> Path:
    """The replications file of a layout."""
    return HERE / f"replications{_suffix(layout)}.jsonl"


def _load(layout: str):
    from bayescal.experiment.config import load_experiment

    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: use one of {', '.join(LAYOUTS)}")
    name = "proppant_silo.toml" if layout == "silo" else "proppant_column.toml"
    return load_experiment(HERE.parents[1] / "experiments" / name, resolve_dem=False)


def experiment(settings: SBCSettings):
    """The layout's experiment (four parameters and boxes) with the SBC's constant correction; for the
    column layout its pairs are still the committed file's (:func:`simulate` puts the fine twin's in)."""
    from bayescal.experiment.config import Correction
    from bayescal.experiment.tables import FactorCurve

    exp = _load(settings.layout)
    if settings.layout == "silo":
        return replace(exp, correction=Correction(factor=settings.factor, sigma=settings.factor_sigma))
    by = settings.factor_by
    curve = None if by is None else FactorCurve(parameter=by[0], at=list(by[1]), factor=list(by[2]), sigma=list(by[3]))
    return replace(exp, correction=replace(exp.correction, factor=settings.factor, sigma=settings.factor_sigma,
                                           over=list(settings.ratio_over), factor_by=curve,
                                           ratio_length_scale_min=settings.ratio_length_scale_min))


def constant_factor(settings: SBCSettings, exp, theta: np.ndarray) -> tuple[float, float]:
    """The constant part of the correction and its relative sd at one theta: the settings' factor, or their
    factor_by at theta's value of its parameter (linear between its values, as the likelihood's)."""
    if settings.factor_by is None:
        return float(settings.factor), float(settings.factor_sigma)
    name, at, factor, sigma = settings.factor_by
    x = float(np.asarray(theta, dtype=float)[list(exp.names).index(name)])
    return float(np.interp(x, at, factor)), float(np.interp(x, at, sigma))


def design_rates(exp, X, layout: str) -> np.ndarray:
    """The layout's simulator, noise-free, at rows of X: the column layout's :mod:`studies.sbc.simulator`,
    the silo layout's bayescal.testing stand-in."""
    if layout == "column":
        from studies.sbc.simulator import rates

        return rates(exp, X)
    from bayescal.testing import rate_of

    return np.array([rate_of(dict(zip(exp.names, x))) for x in np.atleast_2d(X)])


def design_points(exp, settings: SBCSettings, rng: np.random.Generator) -> np.ndarray:
    """A campaign's parameter sets as `bayescal design` makes them: a Latin hypercube over the parameters
    without an exact power, the first ``replicated_points`` repeated ``replicates`` times in all."""
    from bayescal.campaign.design import initial_design

    free = initial_design(settings.design_points, len(exp.design_dims), seed=int(rng.integers(2**31)))
    X = exp.to_physical(exp.design_unit_points(free))
    return np.vstack([X] + [X[: settings.replicated_points]] * (settings.replicates - 1))


def simulate(settings: SBCSettings, rng: np.random.Generator, X: np.ndarray | None = None,
             pairs_theta: np.ndarray | None = None) -> dict:
    """One replication's data: the truth, the measurement, the design runs (at ``X``, or a fresh design) and,
    in the column layout, the experiment with the fine twin's paired runs in place of the committed ones (at
    the committed pairs' points, or at the rows of ``pairs_theta``)."""
    from studies.sbc import simulator

    exp = experiment(settings)
    if pairs_theta is not None:
        points = tuple(tuple(map(float, row)) for row in np.atleast_2d(pairs_theta))
        exp = replace(exp, correction=replace(exp.correction, paired=replace(exp.correction.paired, theta=points,
                                                                             groups=None)))
    truth = exp.sample_prior(1, rng)[0]
    g = float(design_rates(exp, truth, settings.layout)[0])
    if settings.layout == "column":  # the measurement comes from the fine twin; the pairs are the twin's
        g *= float(simulator.ratio(exp, truth, settings.twin_density_exponent)[0])
        exp = replace(exp, correction=replace(exp.correction, paired=simulator.twin_pairs(
            exp, rng, settings.twin_density_exponent)))
    factor, factor_sigma = constant_factor(settings, exp, truth)
    y = factor * g * (1 + factor_sigma * rng.standard_normal()) + settings.sigma_meas_kg_s * rng.standard_normal()
    X = design_points(exp, settings, rng) if X is None else X
    rates = design_rates(exp, X, settings.layout) * (1 + simulator.DESIGN_NOISE * rng.standard_normal(len(X)))
    n = settings.design_points
    groups = np.concatenate([np.arange(n)] + [np.arange(settings.replicated_points)] * (settings.replicates - 1))
    return {"exp": exp, "truth": truth, "y": float(y), "X": X, "rates": rates, "groups": groups}


def measurement(y: float, sigma_kg_s: float):
    from bayescal.experiment.config import Measurement

    return Measurement(rate_kg_s=float(y), sigma_kg_s=float(sigma_kg_s), sigma_is="mean")


def quantities(model, theta: np.ndarray) -> np.ndarray:
    """The data-informed quantities (:data:`QUANTITIES`) at rows of theta: (n, 2)."""
    rate, sd = model.rate(theta)
    return np.column_stack([rate, model.rate_loglik(rate, sd)])


def covered_from_u(u: float) -> dict[str, bool]:
    """Inside the central credible interval at each level, from the posterior CDF u at the truth."""
    return {str(p): bool((1 - p) / 2 <= u <= (1 + p) / 2) for p in LEVELS}


def importance_weights(model, theta: np.ndarray) -> np.ndarray:
    """Normalised likelihood weights of prior draws ``theta``: self-normalised importance sampling of the
    very posterior ``model.log_prob`` defines, the prior as the proposal (Owen 2013, Monte Carlo theory,
    methods and examples, ch. 9)."""
    lp = model.log_prob(theta) - model.experiment.log_prior(theta)
    w = np.exp(lp - np.max(lp))
    return w / w.sum()


def weighted_ranks(values: np.ndarray, weights: np.ndarray, at_truth: np.ndarray, rank_draws: int,
                   rng: np.random.Generator) -> tuple[list[int], list[float]]:
    """Per column: the rank of the truth among ``rank_draws`` draws resampled by weight, and the posterior CDF
    at the truth (the weighted share of draws below it)."""
    pick = rng.choice(len(weights), size=rank_draws, p=weights)
    below = values < at_truth[None, :]
    return [int(v) for v in below[pick].sum(0)], [float(v) for v in weights @ below]


def fit_surrogate(exp, data: dict, settings: SBCSettings, seed: int):
    from bayescal.emulator.surrogate import RateSurrogate

    return RateSurrogate(exp.lows, exp.highs, exp.names, n_restarts_optimizer=settings.gp_restarts,
                         random_state=seed, exact_powers=exp.exact_powers).fit(data["X"], data["rates"],
                                                                               groups=data["groups"])


def replicate(rep: int, settings: SBCSettings = SBCSettings(), keep_draws: bool = False) -> dict:
    """One SBC replication (seeded by ``rep``): the truth, its ranks and interval hits per parameter and, in
    the column layout, per data-informed quantity (their values at the truth under "at_truth"); with
    ``keep_draws``, the posterior draws of every ranked quantity under "draws"."""
    from bayescal.inference.posterior import PosteriorModel, credible_interval, sample_ensembles

    rng = np.random.default_rng([SEED, rep])
    data = simulate(settings, rng)
    exp, truth = data["exp"], data["truth"]
    sur = fit_surrogate(exp, data, settings, rep)
    model = PosteriorModel(exp, sur, measurement=measurement(data["y"], settings.sigma_meas_kg_s))
    res = sample_ensembles(model, ensembles=settings.ensembles, walkers=settings.walkers,
                           block_steps=settings.block_steps, max_steps=settings.max_steps,
                           autocorr_multiple=settings.autocorr_multiple, seed=rep)
    draws = res.samples.reshape(-1, exp.ndim)
    values, at_truth, names = draws, truth, list(exp.names)
    if settings.layout == "column":
        values = np.column_stack([draws, quantities(model, draws)])
        at_truth = np.concatenate([truth, quantities(model, truth)[0]])
        names += list(QUANTITIES)
    pick = np.linspace(0, len(draws) - 1, settings.rank_draws).round().astype(int)  # evenly spaced: thinned
    out = {"rep": rep, "y_kg_s": data["y"], "truth": dict(zip(exp.names, map(float, truth))),
           "converged": bool(res.converged), "tau_max": float(np.max(res.tau)), "n_steps": res.n_steps,
           "rank_draws": settings.rank_draws, "ranks": {}, "covered": {}}
    for j, name in enumerate(names):
        out["ranks"][name] = int(np.sum(values[pick, j] < at_truth[j]))
        out["covered"][name] = {str(p): bool(lo <= at_truth[j] <= hi)
                                for p in LEVELS for lo, hi in [credible_interval(values[:, j], p)]}
    if settings.layout == "column":  # the importance sampler of the power study on the same posterior
        out["at_truth"] = {q: float(v) for q, v in zip(QUANTITIES, at_truth[exp.ndim:])}
        theta = exp.sample_prior(settings.is_draws, rng)
        w = importance_weights(model, theta)
        _, u = weighted_ranks(quantities(model, theta), w, at_truth[exp.ndim:], settings.rank_draws, rng)
        out["is_u"] = dict(zip(QUANTITIES, u))
        out["emcee_u"] = {q: float(np.mean(values[:, exp.ndim + i] < at_truth[exp.ndim + i]))
                          for i, q in enumerate(QUANTITIES)}
        out["is_ess"] = float(1.0 / np.sum(w * w))
    if keep_draws:
        out["draws"] = {name: values[:, j].copy() for j, name in enumerate(names)}
    return out


def binomial_bounds(n: int, level: float, accept: float) -> tuple[int, int]:
    """Central ``accept`` interval of Binomial(n, level): covered counts a calibrated pipeline gives."""
    from scipy.stats import binom

    a = (1 - accept) / 2
    return int(binom.ppf(a, n, level)), int(binom.isf(a, n, level))


def rank_bins(n: int, rank_draws: int) -> int:
    """Bins of a rank histogram of n replications: at most 10, at least MIN_PER_BIN expected in each."""
    return int(max(2, min(10, n // MIN_PER_BIN, rank_draws + 1)))


def rank_histogram(ranks: np.ndarray, rank_draws: int, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Counts of ranks 0..L in ``bins`` bins of (nearly) equal width, and the counts a uniform rank gives."""
    b = (np.asarray(ranks) * bins) // (rank_draws + 1)
    width = np.bincount((np.arange(rank_draws + 1) * bins) // (rank_draws + 1), minlength=bins)
    return np.bincount(b, minlength=bins), len(ranks) * width / (rank_draws + 1)


def verdict(reps: list[dict], names: list[str] | None = None) -> dict:
    """The rule (module doc): per quantity, coverage counts against their binomial band at each level and
    the rank histogram against uniform, each at FAMILY_ALPHA / (number of checks); ``ok`` is False when any
    check fails. Parameters go under "parameters", data-informed quantities under "quantities"."""
    from scipy.stats import chisquare

    names = names or list(reps[0]["ranks"])
    n = len(reps)
    L = reps[0]["rank_draws"]
    n_checks = len(names) * (len(LEVELS) + 1)
    alpha = FAMILY_ALPHA / n_checks
    bins = rank_bins(n, L)
    table: dict = {"n_replications": n, "levels": list(LEVELS), "family_alpha": FAMILY_ALPHA, "n_checks": n_checks,
                   "binomial_accept": 1 - alpha, "rank_p_min": alpha, "rank_bins": bins, "parameters": {},
                   "quantities": {}}
    ok = True
    for name in names:
        row: dict = {"coverage": {}}
        for p in LEVELS:
            k = sum(r["covered"][name][str(p)] for r in reps)
            lo, hi = binomial_bounds(n, p, 1 - alpha)
            passed = lo <= k <= hi
            ok &= passed
            row["coverage"][str(p)] = {"covered": k, "fraction": k / n, "accept": [lo, hi], "ok": passed,
                                       "side": "ok" if passed else ("too narrow" if k < lo else "too wide")}
        counts, expected = rank_histogram(np.array([r["ranks"][name] for r in reps]), L, bins)
        p_value = float(chisquare(counts, expected).pvalue)
        row["rank_histogram"] = counts.tolist()
        row["rank_expected"] = expected.tolist()
        row["rank_chi2_p"] = p_value
        row["rank_ok"] = p_value >= alpha
        ok &= row["rank_ok"]
        table["quantities" if name in QUANTITIES else "parameters"][name] = row
    if not table["quantities"]:
        del table["quantities"]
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
            t = r["truth"][name] if name in r["truth"] else r["at_truth"][name]  # a data-informed quantity's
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


# The settings a committed study may differ in from its layout's current ones without being another study: the
# constant correction the fidelity study re-measures (a new factor or sigma in the experiment file). A committed
# study is replayed with the settings it records, and the README says when these have moved on (a rerun is due);
# any other difference means the study is not of this layout at all.
# and the fields the ratio model is over (the fidelity study found the density to matter: issue 27, p10).
# The fine twin's density exponent moved with it (the simulator follows what the pairs measured).
REMEASURED_SETTINGS = ("factor", "factor_sigma", "ratio_over", "factor_by", "twin_density_exponent",
                       "ratio_length_scale_min")
# what a column study recorded before ratio_over was a setting: the ratio model over the two frictions
RATIO_OVER_BEFORE = ("mu0", "mur")


def recorded_settings(recorded: dict) -> SBCSettings:
    """The SBCSettings a committed study records (its JSON's ``settings``, less the descriptive keys; a
    column study without ``ratio_over`` was over RATIO_OVER_BEFORE)."""
    names = SBCSettings.__dataclass_fields__
    kw = {k: v for k, v in recorded.items() if k in names}
    if kw.get("layout") == "column":
        kw["ratio_over"] = tuple(kw.get("ratio_over") or RATIO_OVER_BEFORE)
        if kw.get("factor_by") is not None:  # JSON lists back to the tuples the settings hold
            name, *lists = kw["factor_by"]
            kw["factor_by"] = (name, *(tuple(v) for v in lists))
    return SBCSettings(**kw)


def moved_settings(recorded: dict, layout: str = "column") -> dict:
    """{field: (recorded, current)} where a committed study's settings differ from the layout's current ones."""
    now = asdict(settings_for(layout))
    then = asdict(recorded_settings(recorded))
    return {k: (then[k], now[k]) for k in now if then[k] != now[k]}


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


def sampler_agreement(reps: list[dict]) -> dict | None:
    """How far the power study's importance sampler's posterior CDF at the truth is from emcee's, per
    data-informed quantity, over the replications that recorded both."""
    both = [r for r in reps if "is_u" in r]
    if not both:
        return None
    out = {"n": len(both), "is_ess_min": float(min(r["is_ess"] for r in both))}
    for q in QUANTITIES:
        d = np.array([r["is_u"][q] - r["emcee_u"][q] for r in both])
        out[q] = {"max_abs_diff": float(np.max(np.abs(d))), "rms_diff": float(np.sqrt(np.mean(d * d)))}
    return out


def _rows_md(table: dict, group: str, symbol=lambda name: name) -> list[str]:
    n = table["n_replications"]
    out = []
    for name, row in table.get(group, {}).items():
        cells = [f"{c['covered']} / {n} ({c['accept'][0]}–{c['accept'][1]}) {c['side']}" for c in row["coverage"].values()]
        out.append(f"| {symbol(name)} | " + " | ".join(cells) + f" | {row['rank_chi2_p']:.3g} |")
    return out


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
    agree = sampler_agreement(reps)
    if agree:
        table["importance_sampler_vs_emcee"] = agree
    atomic.write_text((HERE / f"{stem}.json"), json.dumps(table, indent=2) + "\n")
    what = ("the earlier layout (experiments/proppant_silo.toml: the GP over all four parameters, one constant "
            "factor, one emcee ensemble; the simulator has the surrogate's own form)" if layout == "silo" else
            "the shipped layout (experiments/proppant_column.toml: rho exact, the paired runs' ratio model over "
            "(mu0, mur) times a constant, its [fit] settings with "
            f"{table['settings']['ensembles']} emcee ensembles; the simulator is studies/sbc/simulator.py, not the "
            "surrogate's form, and its fine twin gives the pairs and the measurement)")
    lines = [f"# Simulation-based calibration of the pipeline ({table['n_replications']} replications)", "",
             f"Layout: {what}.", "",
             f"Generated by `python -m studies.sbc summarise --layout {layout}` from `{path.name}`. The rule "
             f"(studies/sbc/sbc.py `verdict`): {table['n_checks']} checks, each at {table['rank_p_min']:.2g} "
             f"(FAMILY_ALPHA {FAMILY_ALPHA:g} split over them), so a calibrated pipeline fails at most "
             f"{100 * FAMILY_ALPHA:g} % of such studies: a covered count outside the central "
             f"{100 * table['binomial_accept']:.2f} % binomial interval fails (below: too narrow, above: too wide), "
             f"and so does a rank histogram ({table['rank_bins']} bins) with chi-square p below "
             f"{table['rank_p_min']:.2g}.", "",
             "| quantity | " + " | ".join(f"{100 * p:g} % covered (accept)" for p in LEVELS) + " | rank χ² p |",
             "|---|" + "---|" * (len(LEVELS) + 1)]
    lines += _rows_md(table, "parameters") + _rows_md(table, "quantities", lambda q: f"{q} (data-informed)")
    lines += ["", f"Verdict: {'calibrated' if table['ok'] else 'NOT calibrated'} "
                  f"(chains converged in {100 * table['converged_fraction']:.0f} % of the replications)."]
    if agree:
        lines += ["", f"The power study's importance sampler (studies/sbc/power.py, {table['settings']['is_draws']} "
                      f"prior draws) on the same {agree['n']} posteriors: its posterior CDF at the truth differs "
                      f"from emcee's by at most " + ", ".join(f"{agree[q]['max_abs_diff']:.3f} ({q})" for q in QUANTITIES)
                      + f" (RMS " + ", ".join(f"{agree[q]['rms_diff']:.3f}" for q in QUANTITIES)
                      + f"); its effective sample size was at least {agree['is_ess_min']:.0f}."]
    atomic.write_text((HERE / f"{stem}.md"), "\n".join(lines) + "\n")
    figure(table, stem)
    return table


def figure(table: dict, stem: str = "sbc") -> list[Path]:
    from scipy.stats import binom

    from bayescal.reporting.plots import _mpl, _save

    plt = _mpl()
    rows = {**table["parameters"], **table.get("quantities", {})}
    fig, axes = plt.subplots(1, len(rows), figsize=(2.2 * len(rows), 2.4), sharey=True)
    n = table["n_replications"]
    a = table["rank_p_min"] / 2
    for ax, (name, row) in zip(np.atleast_1d(axes), rows.items()):
        counts, expected = np.asarray(row["rank_histogram"]), np.asarray(row["rank_expected"])
        ax.bar(range(len(counts)), counts, width=0.9, color="#1f4e9c" if name not in QUANTITIES else "#b5531c")
        p = expected / n
        ax.fill_between(np.arange(len(counts) + 1) - 0.5, np.r_[binom.ppf(a, n, p), binom.ppf(a, n, p[-1])],
                        np.r_[binom.isf(a, n, p), binom.isf(a, n, p[-1])], step="post", color="grey", alpha=0.2, lw=0)
        ax.set_title(name, fontsize=8)
        ax.set_xlabel("rank bin")
    np.atleast_1d(axes)[0].set_ylabel("replications")
    fig.suptitle(f"SBC rank histograms, {n} replications (band: a uniform bin's central "
                 f"{100 * (1 - 2 * a):.2f} %)", fontsize=8)
    fig.tight_layout()
    return _save(fig, HERE, f"{stem}_ranks")
