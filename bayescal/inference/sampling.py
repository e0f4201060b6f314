"""Posterior sampling with emcee: one ensemble (:func:`sample_posterior`) and independent ensembles
(:func:`sample_ensembles`) of the model of :mod:`bayescal.inference.likelihood`.

Sampling: ``emcee.EnsembleSampler`` with a vectorised log-probability and differential-evolution moves
(80 % DE, 20 % DE-snooker: good on the long density-friction ridges of this problem). Walkers start inside
the prior, drawn from it and resampled by likelihood so they start near the typical set. The chain grows in
blocks until it is longer than ``autocorr_multiple`` (default 50) integrated autocorrelation times
(``get_autocorr_time(tol=0)``, largest over parameters) or reaches ``max_steps``, reported as not converged.
Burn-in of 2 tau_max is dropped and the chain thinned by tau_min / 2. That is one ensemble
(:func:`sample_posterior`); walkers of an ensemble are not independent, so R-hat / ESS with walkers as chains
are indicative only. ``fit_campaign`` therefore samples ``[fit] ensembles`` (default 4) independent ensembles
and judges convergence across them (split R-hat < 1.01, bulk and tail ESS >= 400 per parameter; how, and why
so, in :mod:`bayescal.inference.convergence`). Each chain of the InferenceData is one ensemble, its draws the
kept steps in order, walkers one after the other within a step (the layout R-hat is computed on).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from bayescal.inference.convergence import EnsembleResult, combine_ensembles, ensemble_seed
from bayescal.inference.likelihood import PosteriorModel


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


def credible_interval(samples: np.ndarray, prob: float = 0.9) -> tuple[float, float]:
    a = (1.0 - prob) / 2.0
    return float(np.quantile(samples, a)), float(np.quantile(samples, 1.0 - a))
