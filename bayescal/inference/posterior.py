"""Posterior of the calibrated parameters given the measured rate: emcee on the surrogate, ArviZ output.

Model (theta = the experiment's parameters, y = measured mean rate):

    log p(theta | y) = log prior(theta) + log N(y | f mu(theta), var(theta)) + const
    var(theta)       = sigma_meas^2 + (f sigma_GP(theta))^2 + (s_f f mu(theta))^2 + (sigma_delta f mu(theta))^2

with mu, sigma_GP the surrogate's mean rate and its latent (GP) standard deviation, f the correction factor
and s_f its relative uncertainty (``[correction]``: constant, or with paired runs f(theta) and s_f(theta) of
the ratio model, :func:`correction_at`), sigma_meas the measurement's standard uncertainty of the
mean (``Measurement.sigma_eff_kg_s``). Because var depends on theta, its log enters the likelihood; where
the design is thin sigma_GP grows and the posterior widens instead of trusting an extrapolation. The one
home of var is :meth:`PosteriorModel.total_variance`; the likelihood, the replicated measurements and the
prior-data check all take it from there.

Model discrepancy (``[discrepancy]``, optional; Kennedy & O'Hagan 2001 style, relative): the measured rate
is taken as y = f mu(theta) (1 + delta) + e with delta ~ N(0, sigma_delta^2) independent of theta, which
adds the last term of var. ``relative_sigma`` fixes sigma_delta (0, the default, is the model above without
it); ``prior = "half_normal"`` with ``scale`` s makes it uncertain, sigma_delta ~ |N(0, s^2)|, and the rate
likelihood becomes the mixture, the integral of N(y | f mu, var(theta; sigma_delta)) over that prior,
computed by quadrature (:data:`DISCREPANCY_NODES` nodes, trapezoid rule in log sigma_delta) rather than
sampled, so sigma_delta is no extra posterior dimension (one number y would barely inform it, see below).
Its variance, for the z-scores of the prior-data check, is var with sigma_delta^2 replaced by its prior
mean s^2.
Why one scalar measurement cannot separate a discrepancy from theta: delta enters exactly as the
correction factor's relative uncertainty s_f does (both multiply f mu), so the data see only
s_f^2 + sigma_delta^2; and with one number y every theta on the ridge f mu(theta) ~ y fits equally, so a
discrepancy cannot be told from a shift along (or off) the ridge. All it can do is widen the posterior,
most along the ridge (a larger var admits more of it), and loosen the prior-data check. Only further
observables or conditions (other outlets, fill heights, a bulk density, a repose angle) that the same
theta must meet at once could tell model error from parameter error.

Prior-data conflict check (:func:`prior_data_check`, run by :func:`fit_campaign` on every fit; thresholds
:data:`CONFLICT_P`, :data:`EDGE_FRACTION`, :data:`EDGE_MASS`, :data:`REACH_Z` defined once below): the
prior-predictive two-sided tail probability of the measured rate, the posterior mass at the box edges, and
the parameter set whose corrected rate comes closest to the measurement. `bayescal fit` prints a warning
line for each that fires; the numbers go into the posterior's attributes (``prior_data_check``, JSON).

Further observables (``[observables.NAME]`` of the experiment, e.g. the settled bulk density) add one
independent Gaussian term each, with their own surrogate (mu_k, sigma_GP,k) and no correction factor:

    log p(theta | y, z) = log prior(theta) + log N(y | ...as above...) + sum_k log N(z_k | mu_k(theta), var_k(theta))
    var_k(theta)        = sigma_k^2 + sigma_GP,k(theta)^2

The measurements are taken as independent, so their likelihoods multiply (Gelman et al., Bayesian Data
Analysis, 3rd ed., 2013, ch. 2-3), and the emulator's variance adds to each measurement's as in Kennedy &
O'Hagan (2001, J. R. Statist. Soc. B 63, 425). The surrogates' errors are treated as independent of each
other too (they are fitted separately on the same runs). Without observables the likelihood is exactly the
rate term above, computed as before.

Sampling: ``emcee.EnsembleSampler`` with a vectorised log-probability and differential-evolution moves
(80 % DE, 20 % DE-snooker: good on the long density-friction ridges of this problem). Walkers start inside
the prior, drawn from it and resampled by likelihood so they start near the typical set. The chain grows in
blocks until it is longer than ``autocorr_multiple`` (default 50) integrated autocorrelation times
(``get_autocorr_time(tol=0)``, largest over parameters) or reaches ``max_steps``, reported as not converged.
Burn-in of 2 tau_max is dropped and the chain thinned by tau_min / 2. That is one ensemble
(:func:`sample_posterior`); walkers of an ensemble are not independent, so R-hat / ESS with walkers as chains
are indicative only. ``fit_campaign`` therefore samples ``[fit] ensembles`` (default 4) independent ensembles
and judges convergence across them (split R-hat < 1.01, bulk and tail ESS >= 400 per parameter; how, and why
so, in :mod:`bayescal.inference.convergence`). Chains of the InferenceData are ensembles x walkers (ensemble-major).
"""

from __future__ import annotations

import json
import logging
import math
import platform
import socket
import sys
import time
import warnings
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bayescal import __version__
from bayescal.experiment.config import Experiment
from bayescal.inference.convergence import EnsembleResult, combine_ensembles, ensemble_seed
from bayescal.campaign.store import utc_now


def _import_arviz():
    from bayescal.inference.convergence import _az

    return _az()


DISCREPANCY_NODES = 256  # quadrature nodes over a half-normal sigma_delta (trapezoid rule in log sigma_delta)


def _chunks(n: int, size: int = 2048):
    """Index slices covering range(n) in pieces of ``size``."""
    for a in range(0, n, size):
        yield slice(a, min(n, a + size))


def corrected_rate(mu: np.ndarray | float, sd: np.ndarray | float, factor: float,
                   rel_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """The one home of the corrected rate: f mu and its model sd sqrt((f sd)^2 + (s_f f mu)^2), with ``sd``
    the surrogate's latent sd (or a simulator run's standard error) and s_f the correction's relative sd."""
    model = factor * np.asarray(mu, dtype=float)
    return model, np.sqrt((factor * np.asarray(sd, dtype=float)) ** 2 + (rel_sigma * model) ** 2)


def total_variance(measurement: Any, discrepancy: Any, model_rate: np.ndarray | float, model_sd: np.ndarray | float,
                   sigma_delta: float | np.ndarray | None = None) -> np.ndarray:
    """The one home of the rate's total variance: the variance of the measured mean rate about the corrected
    model rate ``model_rate`` (= f mu), sigma_meas^2 + model_sd^2 + (sigma_delta model_rate)^2, with
    ``model_sd`` from :func:`corrected_rate` (GP or simulator-run and correction terms). ``sigma_delta``
    None: the fixed ``[discrepancy] relative_sigma``, or, with a half-normal prior on it, its prior mean
    square scale^2 (the mixture's variance; Kennedy & O'Hagan 2001 style relative discrepancy)."""
    if sigma_delta is None:
        sigma_delta = discrepancy.scale if discrepancy.prior == "half_normal" else discrepancy.relative_sigma
    model_rate = np.asarray(model_rate, dtype=float)
    return measurement.sigma_eff_kg_s ** 2 + np.asarray(model_sd, dtype=float) ** 2 \
        + (np.asarray(sigma_delta, dtype=float) * model_rate) ** 2


def correction_at(correction: Any, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The correction factor f and its relative sd at each row of theta: the constant ``[correction]``
    (factor, sigma), or a parameter-dependent model with ``predict(theta) -> (f, s_f)``
    (:class:`bayescal.emulator.correction.RatioCorrection`)."""
    theta = np.atleast_2d(theta)
    if hasattr(correction, "predict"):
        return correction.predict(theta)
    if getattr(correction, "paired", None) is not None:  # an experiment's [correction] with paired runs
        raise ValueError("correction_at: this [correction] has paired runs, so its factor depends on the "
                         "parameters; build its ratio model with bayescal.emulator.correction.correction_for("
                         "experiment) and pass that")
    n = theta.shape[0]
    return np.full(n, float(correction.factor)), np.full(n, float(correction.sigma))


class PosteriorModel:
    """Vectorised log prior / likelihood / posterior over rows of theta (n, d).

    ``observable_models`` maps the name of each of the experiment's ``[observables.NAME]`` to its surrogate
    (anything with ``predict(X, return_std=True)`` giving mean and latent sd in the observable's unit); every
    observable of the experiment needs one, and there are none to give when it has no observables.
    """

    def __init__(self, experiment: Experiment, rate_model: Any, measurement: Any = None, correction: Any = None,
                 observable_models: dict[str, Any] | None = None, discrepancy: Any = None):
        from bayescal.emulator.correction import correction_for

        self.experiment = experiment
        self.rate_model = rate_model
        self.measurement = measurement or experiment.measurement
        # unset: the experiment's own, its paired runs' ratio model where it has them
        self.correction = correction if correction is not None else correction_for(experiment)
        models = dict(observable_models or {})
        specs = {o.name: o for o in experiment.observables}
        unknown = sorted(set(models) - set(specs))
        if unknown:
            raise ValueError(f"surrogate given for {unknown[0]!r}, which is not an observable of the experiment "
                             f"(observables: {', '.join(specs) or 'none'})")
        missing = [n for n in specs if n not in models]
        if missing:
            raise ValueError(f"observable {missing[0]!r} of the experiment has no surrogate")
        self.observables = tuple(experiment.observables)
        self.observable_models = models
        self.discrepancy = discrepancy or experiment.discrepancy

    def observable(self, name: str, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surrogate mean of observable ``name`` and its latent (GP) sd, no measurement uncertainty."""
        theta = np.atleast_2d(theta)
        mu, sd = self.observable_models[name].predict(theta, return_std=True)
        return np.asarray(mu, dtype=float), np.asarray(sd, dtype=float)

    def rate(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Corrected model rate and its total model sd (GP and correction terms, no measurement)."""
        theta = np.atleast_2d(theta)
        mu, sd = self.rate_model.predict(theta, return_std=True)
        return corrected_rate(mu, sd, *correction_at(self.correction, theta))

    def total_variance(self, model_rate: np.ndarray, model_sd: np.ndarray,
                       sigma_delta: float | np.ndarray | None = None) -> np.ndarray:
        """:func:`total_variance` with this model's measurement and discrepancy."""
        return total_variance(self.measurement, self.discrepancy, model_rate, model_sd, sigma_delta)

    def _discrepancy_nodes(self) -> tuple[np.ndarray, np.ndarray]:
        """(sigma_delta values, log weights) over which the rate likelihood is averaged: one node of weight 1
        for a fixed sigma_delta; for the half-normal prior |N(0, scale^2)|, sigma_delta = 0 (the prior mass
        below the grid) and a trapezoid rule in log sigma_delta (DISCREPANCY_NODES in all, weights sum to 1)."""
        d = self.discrepancy
        if d.prior != "half_normal":
            return np.array([d.relative_sigma]), np.zeros(1)
        # trapezoid rule in u = log sigma_delta over [scale e^-14, scale e^2.5]: the integrand decays at both
        # ends, so the rule converges fast, and it stays accurate when the likelihood is much sharper in
        # sigma_delta than the prior (Gauss-Hermite on the prior alone would not)
        u = np.linspace(math.log(d.scale) - 14.0, math.log(d.scale) + 2.5, DISCREPANCY_NODES - 1)
        sig = np.exp(u)
        w = (u[1] - u[0]) * sig * math.sqrt(2.0 / math.pi) / d.scale * np.exp(-0.5 * (sig / d.scale) ** 2)
        w[[0, -1]] *= 0.5  # (the half-normal pdf times dsigma/du)
        # the prior mass below the grid (~7e-7) goes to sigma_delta = 0, where the integrand is flat; above it
        # there is none to speak of (P(sigma_delta > 12 scale) ~ 1e-34)
        w0 = math.erf(sig[0] / (d.scale * math.sqrt(2.0)))
        return np.concatenate([[0.0], sig]), np.log(np.concatenate([[w0], w]))

    def rate_loglik(self, model_rate: np.ndarray, model_sd: np.ndarray) -> np.ndarray:
        """log p(y | theta) of the measured rate given :meth:`rate`'s output (marginalised over sigma_delta)."""
        model_rate, model_sd = np.asarray(model_rate, dtype=float), np.asarray(model_sd, dtype=float)
        r = self.measurement.rate_kg_s - model_rate
        sig, logw = self._discrepancy_nodes()
        if sig.size == 1:
            var = self.total_variance(model_rate, model_sd, sig[0])
            return -0.5 * r * r / var - 0.5 * np.log(2.0 * math.pi * var)
        from scipy.special import logsumexp

        out = np.empty(r.shape)
        for i in _chunks(r.size):  # (nodes, rows) at a time, bounded memory
            var = self.total_variance(model_rate.ravel()[i], model_sd.ravel()[i], sig[:, None])
            t = logw[:, None] - 0.5 * r.ravel()[i] ** 2 / var - 0.5 * np.log(2.0 * math.pi * var)
            out.ravel()[i] = logsumexp(t, axis=0)
        return out

    def rate_cdf(self, y: float, model_rate: np.ndarray, model_sd: np.ndarray) -> np.ndarray:
        """P(y_rep <= y | theta): the replicated measured rate's distribution function at ``y``."""
        from scipy.special import ndtr

        model_rate, model_sd = np.asarray(model_rate, dtype=float), np.asarray(model_sd, dtype=float)
        sig, logw = self._discrepancy_nodes()
        out = np.empty(model_rate.shape)
        for i in _chunks(model_rate.size):
            m = model_rate.ravel()[i]
            var = self.total_variance(m, model_sd.ravel()[i], sig[:, None])
            out.ravel()[i] = np.exp(logw) @ ndtr((y - m) / np.sqrt(var))
        return np.clip(out, 0.0, 1.0)

    def replicate_rate(self, model_rate: np.ndarray, model_sd: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One replicated measured mean rate per row (sigma_delta drawn from its prior when it has one; the
        generator is used exactly as before when there is no half-normal prior)."""
        model_rate = np.asarray(model_rate, dtype=float)
        sd_delta = None
        if self.discrepancy.prior == "half_normal":
            sd_delta = self.discrepancy.scale * np.abs(rng.standard_normal(model_rate.shape))
        var = self.total_variance(model_rate, model_sd, sd_delta)
        return model_rate + np.sqrt(var) * rng.standard_normal(model_rate.shape)

    def likelihood_text(self) -> str:
        """The rate likelihood in one line (for the netCDF attributes and the report)."""
        d = self.discrepancy
        if d.prior == "half_normal":
            return (f"int N(y | f mu, sigma_meas^2 + (f sigma_GP)^2 + (s_f f mu)^2 + (sigma_delta f mu)^2) "
                    f"HalfNormal(sigma_delta | {d.scale:g}) d sigma_delta")
        if d.relative_sigma > 0:
            return (f"N(y | f mu, sigma_meas^2 + (f sigma_GP)^2 + (s_f f mu)^2 + (sigma_delta f mu)^2), "
                    f"sigma_delta = {d.relative_sigma:g}")
        return "N(y | f mu, sigma_meas^2 + (f sigma_GP)^2 + (s_f f mu)^2)"

    def log_prob(self, theta: np.ndarray) -> np.ndarray:
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        lp = self.experiment.log_prior(theta)
        ok = np.isfinite(lp)
        if ok.any():
            lp[ok] += self.rate_loglik(*self.rate(theta[ok]))
            for spec in self.observables:
                mu, sd = self.observable(spec.name, theta[ok])
                var = spec.sigma ** 2 + sd ** 2
                r = spec.value - mu
                lp[ok] += -0.5 * r * r / var - 0.5 * np.log(2.0 * math.pi * var)
        return lp


@dataclass
class PosteriorResult:
    names: list[str]
    chain: np.ndarray  # full chain (steps, walkers, d)
    lp: np.ndarray  # (steps, walkers)
    acceptance_fraction: np.ndarray  # (walkers,)
    tau: np.ndarray  # (d,)
    converged: bool
    n_steps: int
    burn: int
    thin: int
    wall_s: float
    seed: int
    autocorr_multiple: float
    history: list[dict] = field(default_factory=list)

    @property
    def samples(self) -> np.ndarray:
        """Kept draws as (walkers, draws, d)."""
        return np.transpose(self.chain[self.burn :: self.thin], (1, 0, 2))

    @property
    def lp_samples(self) -> np.ndarray:
        return self.lp[self.burn :: self.thin].T

    def status_line(self) -> str:
        state = "converged" if self.converged else "NOT converged (hit max_steps)"
        return (f"emcee: {self.n_steps} steps x {self.chain.shape[1]} walkers, tau max {np.max(self.tau):.1f} "
                f"(chain = {self.n_steps / max(np.max(self.tau), 1e-12):.0f} tau, target {self.autocorr_multiple:g}): "
                f"{state}; acceptance {np.mean(self.acceptance_fraction):.2f}; burn {self.burn}, thin {self.thin}; "
                f"{self.wall_s:.1f} s")


def initial_walkers(model: PosteriorModel, walkers: int, rng: np.random.Generator, pool_factor: int = 40) -> np.ndarray:
    """Walkers drawn from the prior, resampled (without replacement) by likelihood: all inside the prior."""
    exp = model.experiment
    pool = exp.sample_prior(pool_factor * walkers, rng)
    lp = model.log_prob(pool) - exp.log_prior(pool)
    lp = np.where(np.isfinite(lp), lp, -np.inf)
    w = np.exp(lp - np.max(lp))
    w = w + 1e-12 * w.sum()  # keep every draw possible so there are enough distinct walkers
    idx = rng.choice(pool.shape[0], size=walkers, replace=False, p=w / w.sum())
    return pool[idx]


def sample_posterior(model: PosteriorModel, walkers: int = 32, block_steps: int = 1000, max_steps: int = 20000,
                     autocorr_multiple: float = 50.0, seed: int = 1, progress: bool = False,
                     log: Callable[[str], None] | None = None) -> PosteriorResult:
    import emcee

    d = model.experiment.ndim
    rng = np.random.default_rng(seed)
    p0 = initial_walkers(model, walkers, rng)
    moves = [(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)]
    sampler = emcee.EnsembleSampler(walkers, d, model.log_prob, vectorize=True, moves=moves)
    sampler.random_state = np.random.RandomState(seed).get_state()
    t0 = time.perf_counter()
    state: Any = p0
    steps, converged, history = 0, False, []
    tau = np.full(d, np.inf)
    from bayescal.emulator.surrogate import _one_blas_thread

    while steps < max_steps:
        n = min(block_steps, max_steps - steps)
        with _one_blas_thread():
            state = sampler.run_mcmc(state, n, progress=progress)
        steps += n
        tau = np.asarray(sampler.get_autocorr_time(tol=0), dtype=float)
        tau = np.where(np.isfinite(tau) & (tau > 0), tau, float(steps))
        history.append({"steps": steps, "tau_max": float(tau.max())})
        if log:
            log(f"  {steps} steps: tau max {tau.max():.1f} -> chain is {steps / tau.max():.0f} tau long")
        if steps > autocorr_multiple * tau.max():
            converged = True
            break
    chain = sampler.get_chain()
    burn = min(int(math.ceil(2 * tau.max())), steps // 2)
    thin = max(1, int(0.5 * tau.min()))
    return PosteriorResult(names=model.experiment.names, chain=chain, lp=sampler.get_log_prob(),
                           acceptance_fraction=np.asarray(sampler.acceptance_fraction), tau=tau, converged=converged,
                           n_steps=steps, burn=burn, thin=thin, wall_s=time.perf_counter() - t0, seed=seed,
                           autocorr_multiple=autocorr_multiple, history=history)


def sample_ensembles(model: Any, ensembles: int = 4, walkers: int = 32, block_steps: int = 1000,
                     max_steps: int = 20000, autocorr_multiple: float = 50.0, seed: int = 1, progress: bool = False,
                     log: Callable[[str], None] | None = None) -> EnsembleResult:
    """``ensembles`` independent runs of :func:`sample_posterior`, one after the other."""
    if ensembles < 1:
        raise ValueError(f"ensembles must be >= 1 (got {ensembles})")
    t0 = time.perf_counter()
    out = []
    for k in range(ensembles):
        sk = ensemble_seed(seed, k)
        if log:
            log(f"ensemble {k + 1}/{ensembles} (seed {sk}):")
        r = sample_posterior(model, walkers=walkers, block_steps=block_steps, max_steps=max_steps,
                             autocorr_multiple=autocorr_multiple, seed=sk, progress=progress, log=log)
        out.append(r)
    res = combine_ensembles(out, wall_s=time.perf_counter() - t0)
    res.seed = int(seed)
    return res


# ---- into the InferenceData ----------------------------------------------------------------------


def credible_interval(samples: np.ndarray, prob: float = 0.9) -> tuple[float, float]:
    a = (1.0 - prob) / 2.0
    return float(np.quantile(samples, a)), float(np.quantile(samples, 1.0 - a))


# ---- prior-data conflict check -------------------------------------------------------------------
# Thresholds, defined once (the CLI's warnings, the netCDF attributes and the report read them from here).
CONFLICT_P = 0.01  # prior-predictive two-sided tail probability of the measurement below this: a conflict
EDGE_FRACTION = 0.02  # a posterior draw is "at a bound" within this fraction of the box width of it
EDGE_MASS = 0.10  # posterior mass at one bound above this: the posterior piles against the box
REACH_Z = 2.0  # the closest parameter set reproduces the measurement when within this many sd of it
PRIOR_SD_RANGE = 3.0  # the closest set is sought within mean +- this many sd of a normal prior (box if uniform)
CHECK_PRIOR_DRAWS = 20000


def search_box(experiment: Experiment) -> tuple[np.ndarray, np.ndarray]:
    """Where the prior puts its mass, per parameter: the box for a uniform prior, mean +- PRIOR_SD_RANGE sd
    (inside the box) for a normal one; the region the closest parameter set is sought in."""
    lo, hi = experiment.lows.copy(), experiment.highs.copy()
    for j, p in enumerate(experiment.parameters):
        if p.prior == "normal":
            a, b = max(p.low, p.mean - PRIOR_SD_RANGE * p.sd), min(p.high, p.mean + PRIOR_SD_RANGE * p.sd)
            if a < b:
                lo[j], hi[j] = a, b
    return lo, hi


@dataclass
class ConflictCheck:
    """Does the measurement fit what the prior and the model allow? (the rate only; see prior_data_check)"""

    names: list[str]
    y: float  # measured mean rate
    tail_p: float  # prior-predictive p = 2 min(P(y_rep <= y), P(y_rep >= y))
    prob_below: float  # P(y_rep <= y) under the prior predictive
    n_prior: int
    edge_low: np.ndarray  # posterior mass within EDGE_FRACTION of the box width of each low bound
    edge_high: np.ndarray  # ... and of each high bound
    n_posterior: int
    lows: np.ndarray  # the box
    highs: np.ndarray
    search_low: np.ndarray  # the region the closest set was sought in (search_box)
    search_high: np.ndarray
    closest_theta: np.ndarray  # the parameter set whose corrected rate is closest to y (in sd)
    closest_rate: float  # its corrected model rate f mu, kg/s
    closest_sd: float  # sqrt of the total variance there, kg/s
    closest_z: float  # (closest_rate - y) / closest_sd

    @property
    def conflict(self) -> bool:
        return self.tail_p < CONFLICT_P

    @property
    def reproduces(self) -> bool:
        return abs(self.closest_z) <= REACH_Z

    @property
    def piles(self) -> list[tuple[str, str, float, float]]:
        """(parameter, "low" | "high", posterior mass at that bound, the bound) where it exceeds EDGE_MASS."""
        out = []
        for j, n in enumerate(self.names):
            for side, mass, bound in (("low", self.edge_low[j], self.lows[j]),
                                      ("high", self.edge_high[j], self.highs[j])):
                if mass > EDGE_MASS:
                    out.append((n, side, float(mass), float(bound)))
        return out

    def closest_text(self) -> str:
        return ", ".join(f"{n}={v:.4g}" for n, v in zip(self.names, self.closest_theta))

    def log_lines(self) -> list[str]:
        """An info line, then one warning line per check that fires (what `bayescal fit` prints)."""
        edge = max(float(np.max(self.edge_low)), float(np.max(self.edge_high))) if self.names else 0.0
        lines = [f"prior-data check: prior-predictive tail probability of the measured {self.y:g} kg/s p = "
                 f"{self.tail_p:.3g} (conflict below {CONFLICT_P:g}); closest corrected model rate within the prior "
                 f"{self.closest_rate:.4g} kg/s ({self.closest_z:+.2f} sd) at {self.closest_text()}; largest "
                 f"posterior mass at a box edge {100 * edge:.0f} % (piling above {100 * EDGE_MASS:.0f} %)"]
        if self.conflict:
            lines.append(f"warning: prior-data conflict: p = {self.tail_p:.2g} < {CONFLICT_P:g}: the prior and model "
                         f"hardly ever give the measured {self.y:g} kg/s; the closest they get is "
                         f"{self.closest_rate:.3g} kg/s, {abs(self.closest_z):.1f} sd "
                         f"{'above' if self.closest_z > 0 else 'below'} it, at {self.closest_text()}")
        for n, side, mass, bound in self.piles:
            lines.append(f"warning: the posterior piles against the box: {100 * mass:.0f} % of the {n} draws lie "
                         f"within {100 * EDGE_FRACTION:.0f} % of the box width of its {side} bound {bound:g} (more than "
                         f"{100 * EDGE_MASS:.0f} %): the box, not the measurement, stops it")
        return lines

    def as_dict(self) -> dict:
        return {"names": list(self.names), "measurement_rate_kg_s": self.y, "tail_p": self.tail_p,
                "prob_below": self.prob_below, "n_prior": self.n_prior, "conflict": self.conflict,
                "edge_low": [float(v) for v in self.edge_low], "edge_high": [float(v) for v in self.edge_high],
                "n_posterior": self.n_posterior, "piles": [list(p) for p in self.piles],
                "low": self.lows.tolist(), "high": self.highs.tolist(),
                "search_low": self.search_low.tolist(), "search_high": self.search_high.tolist(),
                "closest_theta": [float(v) for v in self.closest_theta], "closest_rate_kg_s": self.closest_rate,
                "closest_sd_kg_s": self.closest_sd, "closest_z": self.closest_z, "reproduces": self.reproduces,
                "thresholds": {"conflict_p": CONFLICT_P, "edge_fraction": EDGE_FRACTION, "edge_mass": EDGE_MASS,
                               "reach_z": REACH_Z, "prior_sd_range": PRIOR_SD_RANGE}}

    def as_attrs(self) -> dict:
        """Attributes of the posterior group: the whole check as JSON plus its headline numbers."""
        return {"prior_data_check": json.dumps(self.as_dict()), "prior_predictive_tail_p": float(self.tail_p),
                "prior_data_conflict": int(self.conflict), "closest_rate_kg_s": float(self.closest_rate),
                "closest_z": float(self.closest_z),
                "posterior_at_box_edge": json.dumps([f"{n} {side}" for n, side, _, _ in self.piles])}


def edge_mass(draws: np.ndarray, lows: np.ndarray, highs: np.ndarray,
              fraction: float = EDGE_FRACTION) -> tuple[np.ndarray, np.ndarray]:
    """Share of the draws (n, d) within ``fraction`` of the box width of each low and each high bound."""
    draws = np.atleast_2d(np.asarray(draws, dtype=float))
    w = np.asarray(highs, dtype=float) - np.asarray(lows, dtype=float)
    return (np.mean(draws <= lows + fraction * w, axis=0), np.mean(draws >= highs - fraction * w, axis=0))


def closest_parameter_set(model: PosteriorModel, candidates: np.ndarray | None = None, n_starts: int = 6,
                          seed: int = 0, n_uniform: int = CHECK_PRIOR_DRAWS) -> tuple[np.ndarray, float, float, float]:
    """The parameter set inside :func:`search_box` whose corrected rate is closest to the measurement in
    sd of the total variance (min |z|, z = (f mu - y) / sqrt(var)): the best of ``candidates`` (e.g. prior
    draws) and of ``n_uniform`` uniform draws of the search box (they reach its corners), then L-BFGS-B from
    the ``n_starts`` best. Returns (theta, corrected rate, sd, z)."""
    from scipy.optimize import minimize

    exp = model.experiment
    y = model.measurement.rate_kg_s
    slo, shi = search_box(exp)
    span = shi - slo
    cand = slo + np.random.default_rng([seed, 13]).uniform(size=(n_uniform, exp.ndim)) * span
    if candidates is not None:
        extra = np.atleast_2d(np.asarray(candidates, dtype=float))
        cand = np.vstack([extra[np.all((extra >= slo) & (extra <= shi), axis=1)], cand])

    def z_of(theta: np.ndarray) -> np.ndarray:
        m, s = model.rate(theta)
        return (m - y) / np.sqrt(model.total_variance(m, s))

    z = z_of(cand)
    starts = cand[np.argsort(np.abs(z))[:n_starts]]
    best_theta, best_z2 = starts[0], float(z_of(starts[:1])[0] ** 2)

    def obj(u: np.ndarray) -> float:
        return float(z_of((slo + np.clip(u, 0.0, 1.0) * span)[None, :])[0] ** 2)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for t0 in starts:
            r = minimize(obj, (t0 - slo) / span, method="L-BFGS-B", bounds=[(0.0, 1.0)] * exp.ndim)
            if float(r.fun) < best_z2:
                best_z2, best_theta = float(r.fun), slo + np.clip(r.x, 0.0, 1.0) * span
    m, s = model.rate(best_theta[None, :])
    sd = float(np.sqrt(model.total_variance(m, s))[0])
    return np.asarray(best_theta, dtype=float), float(m[0]), sd, float((m[0] - y) / sd)


def prior_data_check(model: PosteriorModel, draws: np.ndarray, n_prior: int = CHECK_PRIOR_DRAWS,
                     seed: int = 0) -> ConflictCheck:
    """The prior-data conflict check of a fit (the rate measurement only; observables are not in it).

    (1) Prior-predictive tail probability of the measurement: theta from the prior, y_rep ~ the corrected
    model rate with the total variance (:meth:`PosteriorModel.total_variance`: GP, correction, measurement
    and discrepancy), p = 2 min(P(y_rep <= y), P(y_rep >= y)), with P(y_rep <= y) = the mean over the prior
    draws of :meth:`PosteriorModel.rate_cdf` (exact given the draws, so even tiny p are resolved). A small
    p: the model at the prior's parameters does not give the measured rate (Box 1980, J. R. Statist. Soc. A
    143, 383; Evans & Moshonov 2006, Bayesian Analysis 1, 893). (2) Posterior mass at the box edges: the
    share of ``draws`` (n, d) within EDGE_FRACTION of the box width of each bound. (3) The closest the
    model gets: :func:`closest_parameter_set` within the prior's region, started from the prior draws."""
    exp = model.experiment
    rng = np.random.default_rng([seed, 11])
    P = exp.sample_prior(n_prior, rng)
    m, s = model.rate(P)
    y = model.measurement.rate_kg_s
    below = float(np.mean(model.rate_cdf(y, m, s)))
    tail = float(min(1.0, 2.0 * min(below, 1.0 - below)))
    draws = np.atleast_2d(np.asarray(draws, dtype=float))
    lo_mass, hi_mass = edge_mass(draws, exp.lows, exp.highs)
    theta, rate, sd, z = closest_parameter_set(model, P, seed=seed)
    slo, shi = search_box(exp)
    return ConflictCheck(names=list(exp.names), y=y, tail_p=tail, prob_below=below, n_prior=int(n_prior),
                         edge_low=lo_mass, edge_high=hi_mass, n_posterior=int(draws.shape[0]), lows=exp.lows,
                         highs=exp.highs, search_low=slo, search_high=shi, closest_theta=theta, closest_rate=rate,
                         closest_sd=sd, closest_z=z)


# ---- ArviZ ---------------------------------------------------------------------------------------
def surrogate_maps(model: PosteriorModel, fixed: np.ndarray, n_grid: int = 41):
    """Corrected surrogate mean rate (and total model sd) over each parameter pair on an n_grid^2 grid of the
    box, the other parameters at ``fixed``. Returned as an xarray Dataset (dims pair, u, v)."""
    import xarray as xr

    exp = model.experiment
    pairs = list(combinations(range(exp.ndim), 2))
    u = np.linspace(0.0, 1.0, n_grid)
    mean = np.empty((len(pairs), n_grid, n_grid))
    sd = np.empty_like(mean)
    for k, (i, j) in enumerate(pairs):
        U, V = np.meshgrid(u, u, indexing="ij")
        theta = np.tile(np.asarray(fixed, dtype=float), (U.size, 1))
        theta[:, i] = exp.lows[i] + U.ravel() * (exp.highs[i] - exp.lows[i])
        theta[:, j] = exp.lows[j] + V.ravel() * (exp.highs[j] - exp.lows[j])
        m, s = model.rate(theta)
        mean[k] = m.reshape(U.shape)
        sd[k] = s.reshape(U.shape)
    return xr.Dataset(
        {"rate_mean": (("pair", "u", "v"), mean, {"units": "kg s-1", "long_name": "corrected surrogate mean rate"}),
         "rate_sd": (("pair", "u", "v"), sd, {"units": "kg s-1", "long_name": "surrogate and correction sd"}),
         "pair_x": ("pair", np.array([exp.names[i] for i, _ in pairs])),
         "pair_y": ("pair", np.array([exp.names[j] for _, j in pairs])),
         "fixed": ("parameter", np.asarray(fixed, dtype=float))},
        coords={"u": u, "v": u, "parameter": exp.names},
        attrs={"note": "u (pair_x) and v (pair_y) run over the unit box [low, high] of each parameter; the other "
                       "parameters are held at `fixed` (the posterior median)"})


def to_inference_data(result: PosteriorResult, model: PosteriorModel, *, surrogate: Any = None, cv: Any = None,
                      design: dict | None = None, provenance: dict | None = None, prior_draws: int = 4000,
                      seed: int = 0, observables: dict[str, dict] | None = None):
    """ArviZ InferenceData: posterior (+ rate_model), prior (+ rate_model), posterior_predictive (rate),
    observed_data, sample_stats (lp, acceptance_fraction, tau), constant_data (design runs, LOO), and the
    non-standard group ``surrogate_maps`` (for the solution-band plots).

    With further observables (``model.observables``) each NAME adds ``NAME_model`` (its surrogate mean) to
    posterior and prior, ``NAME`` to posterior_predictive and observed_data, the list to the posterior's
    ``observables`` attribute, and, per NAME in ``observables`` (``{"data": ObservableData, "cv": CVReport,
    "surrogate": RateSurrogate}``, any of them optional), ``design_NAME`` (NaN for runs without it) and its
    leave-one-out check to constant_data and the surrogate's description to the attributes."""
    az = _import_arviz()
    import xarray as xr

    exp = model.experiment
    names = exp.names
    rng = np.random.default_rng([seed, 7])
    from bayescal.inference.convergence import add_to_inference_data, combine_ensembles

    if not hasattr(result, "diagnostics"):  # one PosteriorResult: an EnsembleResult of one (same draws)
        result = combine_ensembles([result])
    S = result.samples  # (chain = ensemble x walker, draw, d)
    nc, nd, d = S.shape
    flat = S.reshape(-1, d)
    model_rate, model_sd = model.rate(flat)
    sig_m = model.measurement.sigma_eff_kg_s
    y_rep = model.replicate_rate(model_rate, model_sd, rng)  # total_variance: GP, correction, meas., discrepancy
    posterior = {n: S[:, :, j] for j, n in enumerate(names)}
    posterior["rate_model"] = model_rate.reshape(nc, nd)
    P = exp.sample_prior(prior_draws, rng)
    prior = {n: P[None, :, j] for j, n in enumerate(names)}
    prior_rate, _ = model.rate(P)
    prior["rate_model"] = prior_rate[None, :]
    predictive = {"rate": y_rep.reshape(nc, nd)}
    observed = {"rate": np.array([model.measurement.rate_kg_s])}
    for spec in model.observables:  # drawn after the prior, so the rate-only draws are as they were
        mu_k, sd_k = model.observable(spec.name, flat)
        posterior[f"{spec.name}_model"] = mu_k.reshape(nc, nd)
        prior[f"{spec.name}_model"] = model.observable(spec.name, P)[0][None, :]
        z_rep = mu_k + np.sqrt(spec.sigma ** 2 + sd_k ** 2) * rng.standard_normal(mu_k.size)
        predictive[spec.name] = z_rep.reshape(nc, nd)
        observed[spec.name] = np.array([spec.value])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        idata = az.from_dict(
            posterior=posterior,
            prior=prior,
            posterior_predictive=predictive,
            observed_data=observed,
            sample_stats={"lp": result.lp_samples},
        )
    ss = idata.sample_stats
    ss["acceptance_fraction"] = xr.DataArray(result.acceptance_fraction, dims=["chain"],
                                             coords={"chain": ss.coords["chain"]})
    ss["tau"] = xr.DataArray(result.tau, dims=["parameter"], coords={"parameter": names},
                             attrs={"long_name": "integrated autocorrelation time (steps)"})
    ss.attrs.update({"converged": int(result.converged), "n_steps": result.n_steps, "burn": result.burn,
                     "thin": result.thin, "walkers": result.walkers, "sampler_seed": result.seed,
                     "autocorr_multiple": result.autocorr_multiple, "sampling_wall_s": result.wall_s,
                     "moves": "emcee DEMove 0.8 + DESnookerMove 0.2",
                     "tau_history": json.dumps(result.history)})
    add_to_inference_data(idata, result)  # per-ensemble diagnostics, cross-ensemble R-hat / ESS, the verdict
    # units / labels
    for grp in (idata.posterior, idata.prior):
        for p in exp.parameters:
            # netCDF attributes cannot be None: a parameter of another simulator than the DEM has no dem_field
            grp[p.name].attrs.update({"units": p.unit or "1", "label": p.label or p.name,
                                      **({"dem_field": p.dem_field} if p.dem_field else {})})
        grp["rate_model"].attrs.update({"units": "kg s-1", "long_name": "corrected model rate f * mu_GP"})
    idata.posterior_predictive["rate"].attrs.update({"units": "kg s-1", "long_name": "replicated measured mean rate"})
    idata.observed_data["rate"].attrs.update({"units": "kg s-1", "sigma_kg_s": sig_m,
                                              "repeats": model.measurement.repeats})
    for spec in model.observables:
        units = spec.unit or "1"
        for grp in (idata.posterior, idata.prior):
            grp[f"{spec.name}_model"].attrs.update({"units": units, "long_name": f"surrogate mean of {spec.name}"})
        idata.posterior_predictive[spec.name].attrs.update({"units": units,
                                                            "long_name": f"replicated {spec.name}"})
        idata.observed_data[spec.name].attrs.update({"units": units, "sigma": spec.sigma, "source": spec.source,
                                                     "label": spec.label or spec.name,
                                                     "synthetic": int(spec.synthetic), "note": spec.note})
    groups: dict[str, Any] = {}
    if design is not None:
        cd = xr.Dataset(
            {"design_theta": (("run", "parameter"), np.asarray(design["X"], dtype=float)),
             "design_rate": ("run", np.asarray(design["y"], dtype=float), {"units": "kg s-1"}),
             "design_point": ("run", np.asarray(design.get("point", np.arange(len(design["y"]))), dtype=int))},
            coords={"run": np.asarray(design.get("run_id", np.arange(len(design["y"]))), dtype=int), "parameter": names})
        if cv is not None:
            cd["loo_mean"] = ("run", cv.mean, {"units": "kg s-1"})
            cd["loo_lo95"] = ("run", cv.lo95, {"units": "kg s-1"})
            cd["loo_hi95"] = ("run", cv.hi95, {"units": "kg s-1"})
            cd["loo_z"] = ("run", cv.std_residuals)
            cd.attrs["cv"] = json.dumps(cv.as_dict())
        run_index = {int(r): i for i, r in enumerate(cd.coords["run"].values)}
        for spec in model.observables:
            extra = (observables or {}).get(spec.name, {})
            od = extra.get("data")
            if od is None:
                continue
            col = np.full(cd.sizes["run"], np.nan)
            for rid, v in zip(od.run_ids, od.y):
                if int(rid) in run_index:
                    col[run_index[int(rid)]] = v
            cd[f"design_{spec.name}"] = ("run", col, {"units": spec.unit or "1", "source": spec.source})
            if extra.get("cv") is not None:
                cd.attrs[f"cv_{spec.name}"] = json.dumps(extra["cv"].as_dict())
        groups["constant_data"] = cd
    med = np.median(flat, axis=0)
    groups["surrogate_maps"] = surrogate_maps(model, med)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        idata.add_groups(groups)
    attrs = {
        "created_at": utc_now(), "bayescal_version": __version__, "host": socket.gethostname(),
        "python": platform.python_version(), "experiment": json.dumps(exp.to_dict()),
        "parameter_names": json.dumps(names), "bounds_low": json.dumps(exp.lows.tolist()),
        "bounds_high": json.dumps(exp.highs.tolist()),
        "labels": json.dumps([p.axis_label for p in exp.parameters]),
        "references": json.dumps([{"key": r.key, "label": r.label, "values": r.values} for r in exp.references]),
        "measurement_rate_kg_s": model.measurement.rate_kg_s, "measurement_sigma_kg_s": sig_m,
        **correction_attrs(model.correction),
        "converged": int(result.converged),
        "likelihood": model.likelihood_text(),
    }
    try:
        import emcee
        import sklearn

        attrs.update({"emcee_version": emcee.__version__, "sklearn_version": sklearn.__version__,
                      "arviz_version": az.__version__})
    except Exception:  # pragma: no cover
        pass
    if surrogate is not None:
        attrs.update({"surrogate": surrogate.describe(), "surrogate_training_hash": surrogate.training_hash_})
    if model.observables:
        attrs["observables"] = json.dumps([{"name": o.name, "value": o.value, "sigma": o.sigma, "unit": o.unit,
                                            "source": o.source, "label": o.label, "synthetic": o.synthetic,
                                            "note": o.note} for o in model.observables])
        attrs["likelihood"] += " + sum over observables k of N(z_k | mu_k, sigma_k^2 + sigma_GP,k^2)"
        for spec in model.observables:
            sur_k = (observables or {}).get(spec.name, {}).get("surrogate")
            if sur_k is not None:
                attrs[f"surrogate_{spec.name}"] = describe_observable_surrogate(sur_k, spec)
                attrs[f"surrogate_{spec.name}_training_hash"] = sur_k.training_hash_
    if provenance:
        attrs.update({k: v if isinstance(v, (int, float, str)) else json.dumps(v, default=str)
                      for k, v in provenance.items()})
    idata.posterior.attrs.update(attrs)
    return idata


def correction_attrs(correction: Any) -> dict[str, Any]:
    """The posterior attributes that say which correction the likelihood used: ``correction_factor`` and
    ``correction_sigma`` for the constant one (as always), ``correction`` (its
    :func:`bayescal.emulator.correction.correction_record`, JSON) for a ratio model."""
    from bayescal.emulator.correction import correction_record

    rec = correction_record(correction)
    if rec.get("kind") != "ratio":
        return {"correction_factor": correction.factor, "correction_sigma": correction.sigma}
    return {"correction": json.dumps(rec)}


def summary_table(idata: Any, names: list[str]) -> Any:
    """arviz.summary of the parameters and rate_model; with ensembles recorded, its r_hat, ess_bulk,
    ess_tail and mcse_mean are the cross-ensemble ones (bayescal.inference.convergence), not walkers-as-chains, and
    mcse_sd (walkers-as-chains only) is dropped."""
    from bayescal.inference.convergence import summary_diagnostics

    az = _import_arviz()
    var_names = list(names) + ["rate_model"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        table = az.summary(idata, var_names=var_names, hdi_prob=0.94)
    across = summary_diagnostics(idata, var_names)
    if across:
        table = table.drop(columns=["mcse_sd"], errors="ignore")
        for v, cols in across.items():
            for col, value in cols.items():
                if col in table.columns and v in table.index:
                    table.loc[v, col] = round(value, 4 if col == "r_hat" else 0 if col.startswith("ess") else 6)
    return table


def write_idata(idata: Any, path: str | Path) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        idata.to_netcdf(str(tmp), engine="h5netcdf")
    tmp.replace(path)


def read_idata(path: str | Path):
    from bayescal.errors import BayescalError

    az = _import_arviz()
    path = Path(path)
    if not path.is_file():
        raise BayescalError(f"posterior file not found: {path}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            idata = az.from_netcdf(str(path), engine="h5netcdf")
    except Exception as e:
        raise BayescalError(f"{path}: not a readable posterior netCDF ({type(e).__name__}: {e})") from None
    if "posterior" not in idata.groups() or "parameter_names" not in idata.posterior.attrs:
        raise BayescalError(f"{path}: not a bayescal posterior (no posterior group with bayescal attributes)")
    return idata


def describe_observable_surrogate(sur: Any, spec: Any) -> str:
    """One line on an observable's GP, in the observable's name and unit."""
    return f"{spec.name}: " + sur.describe(quantity=f"{spec.name} values", unit=f" {spec.unit or '(-)'}")


def observable_surrogate_path(out: str | Path, name: str) -> Path:
    """Where fit_campaign saves the surrogate of observable ``name``: ``<out stem>.surrogate.NAME.json``."""
    return Path(out).with_suffix(f".surrogate.{name}.json")


def fit_observable_surrogates(store: Any, experiment: Experiment, settings: Any = None,
                              log: Callable[[str], None] | None = None) -> dict[str, dict]:
    """A GP surrogate (RateSurrogate, on the log of the positive values) for each of the experiment's
    ``[observables.NAME]``, fitted on the campaign's done runs that give it. Returns
    ``{NAME: {"data": ObservableData, "surrogate": RateSurrogate, "cv": CVReport}}``."""
    from bayescal.errors import SurrogateError
    from bayescal.experiment.observables import observable_training_data
    from bayescal.emulator.surrogate import RateSurrogate

    log = log or (lambda s: None)
    fs = settings or experiment.fit
    out: dict[str, dict] = {}
    for spec in experiment.observables:
        od = observable_training_data(store, experiment.names, spec.source)
        if od.skipped:
            rid, why = od.skipped[0]
            log(f"  note: {len(od.skipped)} done run(s) give no {spec.name} (run {rid}: {why}); left out")
        try:
            sur = RateSurrogate(experiment.lows, experiment.highs, experiment.names,
                                n_restarts_optimizer=fs.gp_restarts, random_state=fs.seed).fit(od.X, od.y,
                                                                                               groups=od.points)
        except SurrogateError as e:
            raise SurrogateError(f"observable {spec.name} (source {spec.source!r}): {e}") from None
        log(describe_observable_surrogate(sur, spec))
        for w in sur.fit_warnings_:
            log(f"  note: {w}")
        cv = sur.cross_validate()
        d = cv.as_dict()
        log(f"{spec.name} surrogate {cv.method} check on {cv.n} runs: RMSE {d['rmse_kg_s']:.4g} {spec.unit}, "
            f"{100 * d['coverage95']:.0f} % inside the 95 % band, standardised residuals mean "
            f"{d['std_residual_mean']:+.2f} sd {d['std_residual_sd']:.2f} (ideal 0, 1)")
        out[spec.name] = {"data": od, "surrogate": sur, "cv": cv}
    return out


@dataclass
class PosteriorBundle:
    """A posterior file with what its analyses need: the experiment it was fitted for, its rate surrogate,
    the flat draws (n, d) and their log posterior (n,)."""

    path: Path
    idata: Any
    experiment: Experiment
    surrogate: Any
    draws: np.ndarray
    lp: np.ndarray
    simulator: str
    training_hash: str | None


def load_posterior(path: str | Path) -> PosteriorBundle:
    """Read a `bayescal fit` output and its surrogate (``<stem>.surrogate.json``), checked against each
    other; a one-line BayescalError otherwise."""
    from bayescal.errors import BayescalError
    from bayescal.experiment.config import experiment_from_dict
    from bayescal.emulator.surrogate import RateSurrogate, SurrogateError

    path = Path(path)
    idata = read_idata(path)
    a = idata.posterior.attrs
    try:
        exp = experiment_from_dict(json.loads(a["experiment"]), base_dir=None, source=f"{path} (stored experiment)")
    except KeyError:
        raise BayescalError(f"{path}: no stored experiment in the posterior attributes") from None
    sur_path = path.with_suffix(".surrogate.json")
    try:
        sur = RateSurrogate.load(sur_path, expected_hash=a.get("surrogate_training_hash"))
    except SurrogateError as e:
        raise BayescalError(f"{e} (written beside the posterior by `bayescal fit`)") from None
    names = exp.names
    if json.loads(a.get("parameter_names", "null")) != names:
        raise BayescalError(f"{path}: parameter_names do not match the stored experiment")
    if list(sur.names) != names:
        raise BayescalError(f"{sur_path}: surrogate parameters {sur.names} are not the posterior's {names}")
    draws = np.column_stack([np.asarray(idata.posterior[n].values, dtype=float).ravel() for n in names])
    lp = np.asarray(idata.sample_stats["lp"].values, dtype=float).ravel()
    return PosteriorBundle(path=path, idata=idata, experiment=exp, surrogate=sur, draws=draws, lp=lp,
                           simulator=str(a.get("campaign_simulator", "dem")),
                           training_hash=a.get("surrogate_training_hash"))


def fit_settings(experiment: Any, *, walkers: int | None = None, max_steps: int | None = None,
                 block_steps: int | None = None, seed: int | None = None, gp_restarts: int | None = None,
                 prior_draws: int | None = None, ensembles: int | None = None) -> Any:
    """The experiment's [fit] settings with the given values replaced (checked as ``bayescal fit`` does)."""
    import dataclasses

    from bayescal.errors import BayescalError

    fs = experiment.fit
    over = {k: v for k, v in (("walkers", walkers), ("max_steps", max_steps), ("block_steps", block_steps),
                              ("seed", seed), ("gp_restarts", gp_restarts), ("prior_draws", prior_draws),
                              ("ensembles", ensembles))
            if v is not None}
    if not over:
        return fs
    fs = dataclasses.replace(fs, **over)
    if fs.walkers < 2 * experiment.ndim + 2 or fs.walkers % 2:
        raise BayescalError(f"--walkers must be even and >= {2 * experiment.ndim + 2} (got {fs.walkers})")
    if fs.max_steps < 1 or fs.block_steps < 1:
        raise BayescalError("--max-steps and --block-steps must be >= 1")
    if fs.ensembles < 1:
        raise BayescalError(f"--ensembles must be >= 1 (got {fs.ensembles})")
    if fs.block_steps > fs.max_steps:
        fs = dataclasses.replace(fs, block_steps=fs.max_steps)
    return fs


def fit_campaign(store: Any, experiment: Experiment, out: str | Path, *, progress: bool = False,
                 log: Callable[[str], None] | None = None, settings: Any = None) -> tuple[Any, Any]:
    """Surrogate + posterior from a campaign's done runs; writes ``out`` (netCDF) and the surrogate
    (``<out stem>.surrogate.json``), and for each ``[observables.NAME]`` its own surrogate
    (``<out stem>.surrogate.NAME.json``). Samples ``[fit] ensembles`` independent emcee ensembles
    (:func:`sample_ensembles`). Returns (InferenceData, EnsembleResult)."""
    from bayescal.emulator.surrogate import RateSurrogate

    log = log or logging.getLogger(__name__).info
    t0 = time.perf_counter()
    fs = settings or experiment.fit
    X, y, run_ids = store.training_data(experiment.names)
    by_id = {r.run_id: r for r in store.runs("done")}
    points = np.array([by_id[i].point_index for i in run_ids], dtype=int)
    counts = store.counts()
    log(f"fitting on {y.size} done run(s) of {store.path} ({counts['failed']} failed, "
        f"{counts['pending'] + counts['running']} not run, excluded)")
    sur = RateSurrogate(experiment.lows, experiment.highs, experiment.names, n_restarts_optimizer=fs.gp_restarts,
                        random_state=fs.seed, exact_powers=experiment.exact_powers).fit(X, y, groups=points)
    log(sur.describe())
    for w in sur.fit_warnings_:
        log(f"  note: {w}")
    cv = sur.cross_validate()
    log(cv.text())
    extra = fit_observable_surrogates(store, experiment, fs, log)
    model = PosteriorModel(experiment, sur, observable_models={k: v["surrogate"] for k, v in extra.items()})
    if hasattr(model.correction, "predict"):  # [correction] with paired runs: say which model the factor is
        from bayescal.emulator.correction import correction_record, correction_text

        log("correction: " + correction_text(correction_record(model.correction)))
    res = sample_ensembles(model, ensembles=fs.ensembles, walkers=fs.walkers, block_steps=fs.block_steps,
                           max_steps=fs.max_steps, autocorr_multiple=fs.autocorr_multiple, seed=fs.seed,
                           progress=progress, log=log)
    meta = store.meta()
    done = list(by_id.values())
    prov = {"campaign": str(store.path), "campaign_config_hash": meta["config_hash"],
            "campaign_simulator": meta.get("simulator", "dem"),
            "dem_versions": sorted({r.dem_version or "?" for r in done}), "n_runs": int(y.size),
            "command": " ".join(sys.argv), "fit_wall_s": time.perf_counter() - t0}
    idata = to_inference_data(res, model, surrogate=sur, cv=cv,
                              design={"X": X, "y": y, "point": points, "run_id": run_ids},
                              provenance=prov, prior_draws=fs.prior_draws, seed=fs.seed, observables=extra)
    check = prior_data_check(model, np.column_stack([np.asarray(idata.posterior[n].values, dtype=float).ravel()
                                                     for n in experiment.names]), seed=fs.seed)
    for line in check.log_lines():  # an info line, then one warning line per check that fires
        log(line)
    idata.posterior.attrs.update(check.as_attrs())
    out = Path(out)
    write_idata(idata, out)
    sur.save(out.with_suffix(".surrogate.json"))
    for name, v in extra.items():
        p = observable_surrogate_path(out, name)
        v["surrogate"].save(p)
        log(f"wrote the {name} surrogate to {p}")
    return idata, res
