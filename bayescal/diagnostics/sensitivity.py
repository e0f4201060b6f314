"""Global (variance-based) sensitivity of the rate to the calibrated parameters: Sobol' indices via SALib.

For a model ``y = f(x)`` with independent inputs spread uniformly over a box, the Sobol' indices split the
output variance ``V = Var(y)`` by input (Sobol' 1993/2001):

* first order ``S1_i = Var(E[y | x_i]) / V``: the share of V that x_i explains alone (what fixing x_i at its
  true value would remove on average);
* total order ``ST_i = E[Var(y | x_~i)] / V``: the share that involves x_i in any way, interactions included
  (what would remain if every input but x_i were fixed). ``ST_i`` near 0 means the output does not depend
  on x_i over the box, so a measurement of y cannot tell anything about x_i; ``ST_i - S1_i`` is the part
  of x_i's influence that comes through interactions.

Estimation (SALib, ``SALib.sample.sobol`` + ``SALib.analyze.sobol``): a scrambled Sobol' sequence of
``n_base * (d + 2)`` points (the A, B and A_B^(i) matrices of Saltelli et al. 2010, Comput. Phys. Commun.
181, 259-270); S1 with the Saltelli (2010) estimator, ST with Jansen's (1999) estimator as SALib implements
them, each normalised by the sample variance; confidence intervals by bootstrap over the base rows
(``num_resamples`` resamples, normal half-width at ``conf_level``). The bootstrap treats the quasi-random
rows as independent, so the intervals are conservative (typically wider than the actual error).

:func:`sobol_indices` works on any vectorised ``f(X) -> y`` over a box; :func:`surrogate_sobol` applies it to
a fitted :class:`bayescal.emulator.surrogate.RateSurrogate`'s mean rate over the experiment's box. The box is read as
uniform: for the shipped experiment (uniform priors) that is the prior; a truncated-normal prior would be
weighted differently (said in :attr:`SobolResult.note`). Everything is seeded: the same seed gives the same
numbers to the last bit.

Indices over the prior box answer "what does the rate depend on over the whole prior", which is dominated
by the widest input (a density spanning x3.7 there). Two views at the measurement's scale complement them:

* :func:`posterior_box` + :func:`surrogate_sobol` with ``lows`` / ``highs``: Sobol' indices over the
  bounding box of the posterior's central 95 % (per parameter the 2.5 and 97.5 % quantiles of the draws),
  inputs uniform and independent there. A Saltelli scheme needs independent inputs over a box, which the
  (correlated, ridge-shaped) posterior itself is not; its bounding box is: the indices say how the rate's
  variance splits over the region the posterior occupies, its corners off the ridge included. (Variance
  shares by conditional means of the rate over the draws themselves would mix the model with the
  posterior's correlations, and on a ridge the rate hardly varies at all: the shares would describe the
  likelihood's width, not the model.)
* :func:`parameter_effects`: each parameter's effect in units of the measurement's sigma: for many posterior
  draws, sweep the parameter over its box with the others held at the draw and take max - min of the
  corrected model rate ``f mu``; the median and 90 % range over draws, divided by sigma_meas. This is the
  number the verdict's *inert* threshold is on (:mod:`bayescal.diagnostics.verdict`).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bayescal.errors import BayescalError
from bayescal.experiment.observables import RATE, RATE_UNIT, quantity_label


def _next_pow2(n: int) -> int:
    return 1 << max(0, int(n) - 1).bit_length()


@dataclass
class SobolResult:
    """First-order (S1) and total (ST) Sobol' indices with ``conf_level`` half-widths, one entry per input."""

    names: list[str]
    S1: np.ndarray
    S1_conf: np.ndarray  # half-width of the conf_level interval
    ST: np.ndarray
    ST_conf: np.ndarray
    lows: np.ndarray
    highs: np.ndarray
    n_base: int  # base sample size N (a power of 2)
    n_evaluations: int  # N (d + 2) model evaluations
    seed: int
    conf_level: float
    num_resamples: int
    output_mean: float
    output_var: float
    output: str = "y"  # what f returns (with units)
    note: str = ""
    estimators: str = ("SALib sobol: S1 Saltelli et al. (2010), ST Jansen (1999), scrambled Sobol' sequence, "
                       "bootstrap confidence intervals")
    extra: dict = field(default_factory=dict)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def order(self) -> list[int]:
        """Inputs by decreasing total index."""
        return [int(i) for i in np.argsort(-self.ST, kind="stable")]

    def as_dict(self) -> dict[str, Any]:
        per = {n: {"S1": float(self.S1[i]), "S1_conf": float(self.S1_conf[i]),
                   "S1_ci": [float(self.S1[i] - self.S1_conf[i]), float(self.S1[i] + self.S1_conf[i])],
                   "ST": float(self.ST[i]), "ST_conf": float(self.ST_conf[i]),
                   "ST_ci": [float(self.ST[i] - self.ST_conf[i]), float(self.ST[i] + self.ST_conf[i])],
                   "low": float(self.lows[i]), "high": float(self.highs[i])}
               for i, n in enumerate(self.names)}
        return {"output": self.output, "indices": per, "ranking_by_ST": [self.names[i] for i in self.order()],
                "sum_S1": float(np.sum(self.S1)), "n_base": self.n_base, "n_evaluations": self.n_evaluations,
                "seed": self.seed, "conf_level": self.conf_level, "num_resamples": self.num_resamples,
                "output_mean": self.output_mean, "output_var": self.output_var, "estimators": self.estimators,
                "note": self.note, **self.extra}

    def table(self) -> str:
        pct = f"{100 * self.conf_level:.0f} %"
        lines = [f"Sobol' indices of {self.output} ({self.n_evaluations} evaluations, +- = {pct} half-width)",
                 f"  {'parameter':<10} {'S1':>16} {'ST':>16}"]
        for i in self.order():
            lines.append(f"  {self.names[i]:<10} {self.S1[i]:>8.4f} +- {self.S1_conf[i]:.4f} "
                         f"{self.ST[i]:>8.4f} +- {self.ST_conf[i]:.4f}")
        return "\n".join(lines)


def sobol_indices(f: Callable[[np.ndarray], np.ndarray], lows: Any, highs: Any, names: list[str] | None = None, *,
                  n_base: int = 4096, seed: int = 0, conf_level: float = 0.95, num_resamples: int = 200,
                  output: str = "y", batch_rows: int = 65536) -> SobolResult:
    """Sobol' S1 / ST of ``f`` over the box ``[lows, highs]`` (inputs independent and uniform).

    ``f`` takes an ``(n, d)`` array of physical inputs and returns ``n`` outputs; it is called in batches of
    at most ``batch_rows`` rows. ``n_base`` is rounded up to a power of 2 (the balance property of the Sobol'
    sequence needs it); ``n_base * (d + 2)`` evaluations are made. ``seed`` fixes both the scrambling of the
    sequence and the bootstrap.
    """
    from SALib.analyze import sobol as sobol_analyze
    from SALib.sample import sobol as sobol_sample

    lows = np.atleast_1d(np.asarray(lows, dtype=float))
    highs = np.atleast_1d(np.asarray(highs, dtype=float))
    if lows.shape != highs.shape or lows.ndim != 1 or lows.size < 1:
        raise BayescalError("sobol: lows and highs must be 1-D arrays of the same length")
    if not (np.all(np.isfinite(lows)) and np.all(np.isfinite(highs))) or np.any(highs <= lows):
        raise BayescalError("sobol: every high must be finite and exceed its low")
    d = lows.size
    names = list(names) if names is not None else [f"x{i + 1}" for i in range(d)]
    if len(names) != d:
        raise BayescalError(f"sobol: {len(names)} names for {d} inputs")
    if not 0.0 < conf_level < 1.0:
        raise BayescalError(f"sobol: conf_level must be in (0, 1), got {conf_level}")
    if int(n_base) < 64:
        raise BayescalError(f"sobol: n_base must be >= 64 for usable indices (got {n_base})")
    if int(num_resamples) < 10:
        raise BayescalError(f"sobol: num_resamples must be >= 10 (got {num_resamples})")
    N = _next_pow2(int(n_base))
    seed = int(seed)
    problem = {"num_vars": d, "names": names, "bounds": [[float(a), float(b)] for a, b in zip(lows, highs)]}
    # Generators, not ints: SALib's analyze treats seed=0 as "no seed" (`if seed:`); two independent streams
    # derived from the one seed for the sequence scrambling and for the bootstrap.
    ss = np.random.SeedSequence([seed, 20100201])
    rng_sample, rng_boot = (np.random.default_rng(s) for s in ss.spawn(2))
    X = sobol_sample.sample(problem, N, calc_second_order=False, scramble=True, seed=rng_sample)
    y = np.empty(X.shape[0])
    for a in range(0, X.shape[0], batch_rows):
        ya = np.asarray(f(X[a : a + batch_rows]), dtype=float).ravel()
        if ya.size != min(batch_rows, X.shape[0] - a):
            raise BayescalError(f"sobol: f returned {ya.size} values for {min(batch_rows, X.shape[0] - a)} rows")
        y[a : a + batch_rows] = ya
    if not np.all(np.isfinite(y)):
        raise BayescalError(f"sobol: f returned {int(np.sum(~np.isfinite(y)))} non-finite value(s) inside the box")
    var = float(np.var(y))
    if var <= 1e-300 or np.ptp(y) <= 1e-12 * max(1.0, float(np.max(np.abs(y)))):
        raise BayescalError("sobol: the output is constant over the box; its variance cannot be split")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        S = sobol_analyze.analyze(problem, y, calc_second_order=False, num_resamples=int(num_resamples),
                                  conf_level=float(conf_level), print_to_console=False, seed=rng_boot)
    return SobolResult(names=names, S1=np.asarray(S["S1"], dtype=float), S1_conf=np.asarray(S["S1_conf"], dtype=float),
                       ST=np.asarray(S["ST"], dtype=float), ST_conf=np.asarray(S["ST_conf"], dtype=float),
                       lows=lows, highs=highs, n_base=N, n_evaluations=int(X.shape[0]), seed=seed,
                       conf_level=float(conf_level), num_resamples=int(num_resamples), output_mean=float(np.mean(y)),
                       output_var=var, output=output)


def surrogate_sobol(surrogate: Any, experiment: Any = None, *, lows: Any = None, highs: Any = None,
                    n_base: int = 8192, seed: int = 0, conf_level: float = 0.95,
                    num_resamples: int = 200) -> SobolResult:
    """Sobol' indices of a surrogate's mean rate (kg/s; or of the experiment's measured quantity, in its unit)
    over the experiment's box (``lows`` / ``highs`` default to ``experiment``'s, else to the surrogate's own
    box).

    The indices are of the surrogate *mean* (the GP's best estimate of the rate), not of its uncertainty; a
    constant correction factor would not change them. With priors other than uniform the box-uniform
    weighting differs from the prior; :attr:`SobolResult.note` says so.
    """
    if lows is None:
        lows = experiment.lows if experiment is not None else surrogate.lows
    if highs is None:
        highs = experiment.highs if experiment is not None else surrogate.highs
    names = list(experiment.names) if experiment is not None else list(getattr(surrogate, "names", []) or [])
    names = names or None
    note = "inputs uniform over the box [low, high] of each parameter"
    if experiment is not None:
        non_uniform = [p.name for p in experiment.parameters if p.prior != "uniform"]
        note += (" (the prior: every prior is uniform)" if not non_uniform else
                 f"; NOT the prior for {', '.join(non_uniform)} (truncated normal), whose indices would be "
                 f"weighted towards the prior mean")

    def mean_rate(X: np.ndarray) -> np.ndarray:
        return np.asarray(surrogate.predict(X), dtype=float)

    from bayescal.emulator.surrogate import _one_blas_thread

    with _one_blas_thread():
        res = sobol_indices(mean_rate, lows, highs, names, n_base=n_base, seed=seed, conf_level=conf_level,
                            num_resamples=num_resamples, output="surrogate mean {} ({})".format(*_quantity(experiment)),
                            batch_rows=8192)
    res.note = note
    return res


def posterior_box(draws: Any, lows: Any, highs: Any, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box of the posterior's central ``level`` region, per parameter: the ``(1 - level) / 2`` and
    ``(1 + level) / 2`` quantiles of the draws (n, d), clipped to the prior box. A parameter whose draws do
    not vary gets its prior box (a box needs high > low)."""
    X = np.asarray(draws, dtype=float)
    lows, highs = np.asarray(lows, dtype=float), np.asarray(highs, dtype=float)
    if X.ndim != 2 or X.shape[1] != lows.size or X.shape[0] < 10:
        raise BayescalError(f"posterior box: draws must be an (n >= 10, {lows.size}) array, got {X.shape}")
    if not 0.0 < level < 1.0:
        raise BayescalError(f"posterior box: level must be in (0, 1), got {level}")
    lo, hi = np.quantile(X, [(1.0 - level) / 2.0, (1.0 + level) / 2.0], axis=0)
    lo, hi = np.maximum(lo, lows), np.minimum(hi, highs)
    flat = hi - lo <= 1e-12 * (highs - lows)
    return np.where(flat, lows, lo), np.where(flat, highs, hi)


def _quantity(experiment: Any) -> tuple[str, str]:
    """(label, unit) of what an experiment measured (:func:`bayescal.experiment.observables.quantity_label`),
    the rate's without one: the words the indices' and effects' texts use."""
    if experiment is None:
        return RATE, RATE_UNIT
    m = experiment.measurement
    return quantity_label(m.quantity), m.unit


@dataclass
class EffectResult:
    """Per parameter, the range (max - min) of the corrected model rate as that parameter sweeps its box
    with the others held at each of ``n_draws`` posterior draws; ``ranges_kg_s[k, i]`` for draw k, input i
    (in ``unit``: the measured quantity's, kg/s for the rate; ``quantity_label`` names it in the texts)."""

    names: list[str]
    lows: np.ndarray
    highs: np.ndarray
    ranges_kg_s: np.ndarray  # (n_draws, d)
    sigma_meas_kg_s: float
    factor: float
    n_grid: int
    seed: int
    n_draws_available: int
    quantity_label: str = RATE
    unit: str = RATE_UNIT

    @property
    def n_draws(self) -> int:
        return int(self.ranges_kg_s.shape[0])

    def sigma_units(self) -> np.ndarray:
        return self.ranges_kg_s / self.sigma_meas_kg_s

    def median_sigma(self) -> np.ndarray:
        return np.median(self.sigma_units(), axis=0)

    def per_parameter(self) -> dict[str, dict[str, Any]]:
        E = self.sigma_units()
        q05, q50, q95 = np.quantile(E, [0.05, 0.5, 0.95], axis=0)
        r05, r50, r95 = np.quantile(self.ranges_kg_s, [0.05, 0.5, 0.95], axis=0)
        return {n: {"effect_sigma": float(q50[i]), "effect_sigma_90": [float(q05[i]), float(q95[i])],
                    "effect_kg_s": float(r50[i]), "effect_kg_s_90": [float(r05[i]), float(r95[i])],
                    "low": float(self.lows[i]), "high": float(self.highs[i])} for i, n in enumerate(self.names)}

    def as_dict(self) -> dict[str, Any]:
        return {"parameters": self.per_parameter(), "sigma_meas_kg_s": self.sigma_meas_kg_s,
                "correction_factor": self.factor, "n_draws": self.n_draws,
                "n_draws_available": self.n_draws_available, "n_grid": self.n_grid, "seed": self.seed,
                "definition": "for each of n_draws posterior draws (a seeded random subset), the parameter sweeps "
                              "n_grid evenly spaced values over its box [low, high] with the others held at the "
                              f"draw; effect = (max - min) of the corrected model {self.quantity_label} f mu over the "
                              "sweep (f: the correction factor, mu: the surrogate mean), / sigma_meas (the "
                              "likelihood's); effect_sigma is the median over draws, effect_sigma_90 the 5 and 95 % "
                              "quantiles"}

    def table(self) -> str:
        lines = [f"Effect of each parameter over its box at {self.n_draws} posterior draws (corrected "
                 f"{self.quantity_label}, sigma_meas = {self.sigma_meas_kg_s:g} {self.unit})",
                 f"  {'parameter':<10} {'median':>8} {'90 % range':>18}"]
        for n, v in self.per_parameter().items():
            lo, hi = v["effect_sigma_90"]
            lines.append(f"  {n:<10} {v['effect_sigma']:>8.3g} {lo:>8.3g} - {hi:<8.3g} sigma_meas")
        return "\n".join(lines)


def parameter_effects(rate_fn: Callable[[np.ndarray], np.ndarray], draws: Any, lows: Any, highs: Any,
                      names: list[str], sigma_meas_kg_s: float, *, factor: float = 1.0, n_draws: int = 400,
                      n_grid: int = 33, seed: int = 0, batch_rows: int = 65536) -> EffectResult:
    """Each parameter's effect on the corrected model rate at the posterior, in units of sigma_meas.

    ``rate_fn(X) -> mu`` takes rows of physical parameters (n, d) and returns the *uncorrected* model rate
    (e.g. a surrogate's ``predict``); it is multiplied by ``factor`` (the correction). ``draws`` (n, d) are
    posterior draws; ``n_draws`` of them (a seeded random subset, all if fewer) each give, per parameter,
    the max - min of ``factor * rate_fn`` over ``n_grid`` evenly spaced values of that parameter over its box
    ``[low, high]`` with the others held at the draw. The box ends are on the grid, so a monotone response is
    measured exactly; a response with an interior extremum narrower than the grid step is underestimated.
    """
    lows = np.atleast_1d(np.asarray(lows, dtype=float))
    highs = np.atleast_1d(np.asarray(highs, dtype=float))
    X = np.asarray(draws, dtype=float)
    d = lows.size
    names = list(names)
    if X.ndim != 2 or X.shape[1] != d or X.shape[0] < 1 or len(names) != d:
        raise BayescalError(f"effects: draws must be an (n, {d}) array with {d} names, got {X.shape}")
    if not (np.all(np.isfinite(X)) and np.all(highs > lows)):
        raise BayescalError("effects: draws must be finite and every high must exceed its low")
    if not (sigma_meas_kg_s > 0 and math.isfinite(sigma_meas_kg_s)):
        raise BayescalError(f"effects: sigma_meas must be a positive number, got {sigma_meas_kg_s}")
    if int(n_grid) < 2 or int(n_draws) < 1:
        raise BayescalError("effects: n_grid must be >= 2 and n_draws >= 1")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 20240411]))
    m = min(int(n_draws), X.shape[0])
    D = X[np.sort(rng.choice(X.shape[0], m, replace=False))] if m < X.shape[0] else X
    G = int(n_grid)
    ranges = np.empty((m, d))
    per = max(1, batch_rows // G)  # draws per batch
    for i in range(d):
        grid = np.linspace(lows[i], highs[i], G)
        for a in range(0, m, per):
            Da = D[a : a + per]
            T = np.repeat(Da, G, axis=0)
            T[:, i] = np.tile(grid, Da.shape[0])
            y = float(factor) * np.asarray(rate_fn(T), dtype=float).ravel()
            if y.size != T.shape[0] or not np.all(np.isfinite(y)):
                raise BayescalError(f"effects: the model returned {y.size} values (non-finite among them?) for "
                                    f"{T.shape[0]} rows")
            ranges[a : a + Da.shape[0], i] = np.ptp(y.reshape(Da.shape[0], G), axis=1)
    return EffectResult(names=names, lows=lows, highs=highs, ranges_kg_s=ranges,
                        sigma_meas_kg_s=float(sigma_meas_kg_s), factor=float(factor), n_grid=G, seed=int(seed),
                        n_draws_available=int(X.shape[0]))


def surrogate_effects(surrogate: Any, experiment: Any, draws: Any, sigma_meas_kg_s: float, factor: float, *,
                      n_draws: int = 400, n_grid: int = 33, seed: int = 0) -> EffectResult:
    """:func:`parameter_effects` of a surrogate's mean rate (or of the experiment's measured quantity, named so
    in the result's texts) over the experiment's box."""
    from bayescal.emulator.surrogate import _one_blas_thread

    def mean_rate(X: np.ndarray) -> np.ndarray:
        return np.asarray(surrogate.predict(X), dtype=float)

    with _one_blas_thread():
        res = parameter_effects(mean_rate, draws, experiment.lows, experiment.highs, experiment.names,
                                sigma_meas_kg_s, factor=factor, n_draws=n_draws, n_grid=n_grid, seed=seed,
                                batch_rows=8192)
    label, unit = _quantity(experiment)
    return dataclasses.replace(res, quantity_label=label, unit=unit)


def ishigami(X: np.ndarray, a: float = 7.0, b: float = 0.1) -> np.ndarray:
    """Ishigami & Homma (1990) test function on [-pi, pi]^3: sin x1 + a sin^2 x2 + b x3^4 sin x1."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    return np.sin(X[:, 0]) + a * np.sin(X[:, 1]) ** 2 + b * X[:, 2] ** 4 * np.sin(X[:, 0])


def ishigami_indices(a: float = 7.0, b: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Analytic (S1, ST) of :func:`ishigami` with inputs uniform on [-pi, pi]^3 (Ishigami & Homma 1990;
    the partial variances are V1 = (1 + b pi^4 / 5)^2 / 2, V2 = a^2 / 8, V13 = b^2 pi^8 (1/18 - 1/50))."""
    p4 = math.pi ** 4
    v1 = 0.5 * (1.0 + b * p4 / 5.0) ** 2
    v2 = a * a / 8.0
    v13 = b * b * p4 * p4 * (1.0 / 18.0 - 1.0 / 50.0)
    v = v1 + v2 + v13
    return np.array([v1 / v, v2 / v, 0.0]), np.array([(v1 + v13) / v, v2 / v, v13 / v])
