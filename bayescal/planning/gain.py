"""The information a measurement gave, after the fact: KL(posterior after || posterior before), from draws.

The expected information gain of a candidate (:mod:`bayescal.planning.eig`) is the mutual information
I(theta; y | D) = E_y[ KL( p(theta | D, y) || p(theta | D) ) ] (Lindley 1956): the mean, over the
measurements the candidate could give, of the Kullback-Leibler divergence from today's posterior to the one
after. Once the measurement is made and fitted, the divergence it actually gave (the *realised* gain, in
nats) is the number to set beside the prediction: one draw of the quantity whose mean was predicted, so
a single realisation may lie well away from the mean (its spread over y is not known from the EIG alone).

Estimator: the k-nearest-neighbour divergence estimator of Wang, Kulkarni & Verdu (2009, IEEE Trans. Inf.
Theory 55, 2392, eq. 17; Perez-Cruz 2008, ISIT), for draws x_1..x_n of P (after) and y_1..y_m of Q (before)
in d dimensions,

    D_hat(P || Q) = d/n sum_i log( nu_k(i) / rho_k(i) ) + log( m / (n - 1) ),

rho_k(i) the distance from x_i to its k-th nearest neighbour among the other x, nu_k(i) to its k-th nearest
among the y. It is consistent for continuous densities and needs no density model; it is invariant to
rescaling each coordinate in the limit, and the coordinates are standardised by Q's sd first so that no
parameter's unit dominates the neighbour search at finite n. At finite n it is accurate where Q covers P,
as the posterior before covers the one after a measurement that narrows it; where P reaches into Q's far
tails, Q's draws are too sparse there and the estimate is low (KL(N(0, I) || N(mu, C)) of the test's
narrowed four-parameter pair, 9.1 nats, comes out ~2.5 from 4000 draws each).

Its derivation takes both samples independent. MCMC draws are not: neighbouring draws of one chain are near
copies, which makes rho_k small while nu_k stays, so the estimate comes out too large (two sets of 4 AR(1)
chains of one N(0, I) in 4 dimensions, autocorrelation time 99, 5000 to 20000 draws a chain: 0.26 to 0.10 nats
where the truth is 0), and an error bar from split halves of such draws (0.01) misses it. So each chain is
first reduced to an ESS-sized subset (:func:`effective_draws`): as many evenly spaced draws as its effective
sample size, the smallest over the parameters of its bulk ESS (Vehtari et al. 2021, Bayesian Analysis 16, 667, as
:func:`bayescal.inference.convergence.cross_ensemble_diagnostics` computes it for a posterior file's chains:
an emcee ensemble's from its walker mean), which leaves neighbouring kept draws about one integrated
autocorrelation time apart. Those are then taken as independent, at most MAX_DRAWS of each set (a fixed-seed
random subset). Two sets that share draws (the same file twice, or one fitted from the other's draws: points at
distance 0 in Q) are refused: their divergence is not what the estimator estimates.

Its Monte Carlo error: the sd of the estimate over B_SPLITS disjoint halves of both (ESS-sized) sets, over
sqrt(2) (halving doubles the variance). The estimator's bias at finite n (of order n^(-1/d) for smooth
densities) is not removed; what is reported, ``full_minus_half_nats``, is the full-set estimate minus the mean
of the half-set ones: how much the estimate still moves between n/2 and n draws. It is not the bias: if the
bias falls as c n^(-a), this is c n^(-a) (1 - 2^a), so the bias at n is minus this over (2^a - 1), about -5
times it for a = 1/4 (d = 4); a is not known, so it is not scaled.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from bayescal.errors import BayescalError

K_NEIGHBOURS = 5
MAX_DRAWS = 4000
B_SPLITS = 8


@dataclass
class GainResult:
    kl_nats: float
    mc_se_nats: float
    full_minus_half_nats: float  # full-set estimate minus the mean of the half-set estimates (module doc)
    n_after: int  # draws the estimate used: ESS-sized subsets of the chains, at most MAX_DRAWS
    n_before: int
    draws_after: int  # all draws given
    draws_before: int
    k: int


def _as_chains(draws: np.ndarray) -> np.ndarray:
    """(chains, steps, walkers, d) from (n, d) independent draws (n chains of one draw), (chains, draws, d)
    ordinary chains (one walker) or (ensembles, kept steps, walkers, d)."""
    x = np.asarray(draws, dtype=float)
    if x.ndim == 2:
        return x[:, None, None, :]
    if x.ndim == 3:
        return x[:, :, None, :]
    if x.ndim == 4:
        return x
    raise ValueError(f"draws must be (n, d), (chains, draws, d) or (ensembles, steps, walkers, d), got {x.shape}")


def effective_draws(chains: np.ndarray) -> np.ndarray:
    """(n, d) about independent draws from MCMC output ``chains`` (see :func:`_as_chains` for the shapes; (n, d)
    is taken as independent already and returned as is): from each chain, as many evenly spaced draws (in
    step order, the walkers of a step one after the other) as its smallest bulk ESS over the parameters."""
    from bayescal.inference.convergence import cross_ensemble_diagnostics

    x = _as_chains(chains)
    E, T, W, d = x.shape
    if T * W == 1:
        return x.reshape(E, d)
    ess = np.nan_to_num(cross_ensemble_diagnostics(x).ensemble_ess_bulk.min(axis=1))  # (E,): NaN keeps none
    kept = []
    for e in range(E):
        n_keep = int(min(T * W, math.floor(ess[e])))
        kept.append(x[e].reshape(T * W, d)[np.linspace(0, T * W - 1, n_keep).round().astype(int)])
    return np.concatenate(kept)


def _shared_draws(a: np.ndarray, b: np.ndarray) -> int:
    """How many rows of ``a`` (n, d) occur exactly in ``b`` (m, d): draws of continuous densities never do by
    chance, so any is a draw both sets hold."""
    row = np.dtype((np.void, a.dtype.itemsize * a.shape[1]))
    return int(np.isin(np.ascontiguousarray(a).view(row).ravel(), np.ascontiguousarray(b).view(row).ravel()).sum())


def _knn_kl(x: np.ndarray, y: np.ndarray, k: int) -> float:
    n, d = x.shape
    m = y.shape[0]
    rho = cKDTree(x).query(x, k=k + 1)[0][:, -1]  # the first neighbour of x_i among x is itself
    nu = cKDTree(y).query(x, k=k)[0]
    nu = nu[:, -1] if nu.ndim == 2 else nu
    ok = rho > 0  # exact duplicates within a set (a walker that stayed put) carry no distance
    return float(d * np.mean(np.log(nu[ok] / rho[ok])) + math.log(m / (n - 1)))


def realised_gain(after: np.ndarray, before: np.ndarray, *, k: int = K_NEIGHBOURS, seed: int = 0) -> GainResult:
    """KL(after || before) in nats from two sets of draws of the same d parameters, each (n, d) independent
    draws, (chains, draws, d) or (ensembles, kept steps, walkers, d) MCMC chains (reduced to ESS-sized subsets,
    module doc). BayescalError when the sets share draws or too few independent ones are left."""
    a_chains, b_chains = _as_chains(after), _as_chains(before)
    if a_chains.shape[-1] != b_chains.shape[-1]:
        raise ValueError(f"realised_gain: {a_chains.shape[-1]} parameters after, {b_chains.shape[-1]} before")
    d = a_chains.shape[-1]
    draws_after, draws_before = a_chains[..., 0].size, b_chains[..., 0].size
    shared = _shared_draws(a_chains.reshape(-1, d), b_chains.reshape(-1, d))
    if shared:
        raise BayescalError(f"the two posteriors share {shared} of the {draws_after} draws after (identical "
                            f"parameter sets: the same file twice, or one made from the other's draws); the kNN "
                            f"estimate needs two independent fits (a posterior's divergence from itself is 0)")
    after, before = effective_draws(a_chains), effective_draws(b_chains)
    if min(after.shape[0], before.shape[0]) < 4 * (k + 1):
        raise BayescalError(f"too few independent draws for the kNN estimate: {after.shape[0]} after, "
                            f"{before.shape[0]} before (ESS-sized subsets of {draws_after} and {draws_before} "
                            f"draws), k = {k} needs >= {4 * (k + 1)} in each; run the fit longer ([fit] max_steps)")
    rng = np.random.default_rng(seed)

    def cap(x):
        return x[rng.choice(x.shape[0], size=min(MAX_DRAWS, x.shape[0]), replace=False)]

    after, before = cap(after), cap(before)
    scale = before.std(axis=0, ddof=1)
    scale[scale == 0] = 1.0
    centre = before.mean(axis=0)
    a, b = (after - centre) / scale, (before - centre) / scale
    full = _knn_kl(a, b, k)
    halves = []
    for _ in range(B_SPLITS):
        ia, ib = rng.permutation(a.shape[0]), rng.permutation(b.shape[0])
        for part in (0, 1):
            halves.append(_knn_kl(a[ia[part::2]], b[ib[part::2]], k))
    halves = np.asarray(halves)
    return GainResult(full, float(halves.std(ddof=1) / math.sqrt(2.0)), float(full - halves.mean()),
                      int(a.shape[0]), int(b.shape[0]), int(draws_after), int(draws_before), k)


def _chains(idata, names: list[str]) -> np.ndarray:
    """The parameters ``names`` of a posterior file as (ensembles, kept steps, walkers, d) where it records its
    ensembles (:func:`bayescal.inference.convergence.draws_by_ensemble`), else its ArviZ chains as ordinary
    chains (chain, draw, 1, d)."""
    from bayescal.inference.convergence import draws_by_ensemble

    per = [draws_by_ensemble(idata, n) for n in names]
    if any(p is None for p in per):
        per = [np.asarray(idata.posterior[n].transpose("chain", "draw").values, dtype=float)[:, :, None]
               for n in names]
    return np.stack(per, axis=-1)


def posterior_gain(before: str | Path, after: str | Path, *, seed: int = 0) -> dict:
    """KL(after || before) over the calibrated parameters the two posterior files share (their
    ``parameter_names``; every chain, reduced to its ESS), as a JSON-able dict; one-line BayescalError naming
    the files for one that is no bayescal posterior, shared draws or too few independent draws."""
    from bayescal.inference.netcdf import read_idata

    groups = [read_idata(path) for path in (before, after)]
    # the calibrated parameters (a bayescal posterior's parameter_names), not derived quantities such as the
    # model rate: a deterministic function of them adds a degenerate dimension to the neighbour search
    declared = [json.loads(g.posterior.attrs["parameter_names"]) for g in groups]
    names = [n for n in declared[0] if n in declared[1] and all(n in g.posterior.data_vars for g in groups)]
    if not names:
        raise BayescalError(f"{before} and {after} share no parameter")
    chains = [_chains(g, names) for g in groups]
    try:
        res = realised_gain(chains[1], chains[0], seed=seed)
    except BayescalError as e:
        raise BayescalError(f"{before} -> {after}: {e}") from None
    sd = [c.reshape(-1, len(names)).std(axis=0, ddof=1).tolist() for c in chains]
    return {"before": str(before), "after": str(after), "parameters": names, "kl_nats": res.kl_nats,
            "mc_se_nats": res.mc_se_nats, "full_minus_half_nats": res.full_minus_half_nats,
            "n_after": res.n_after, "n_before": res.n_before, "draws_after": res.draws_after,
            "draws_before": res.draws_before, "k": res.k,
            "sd_before": dict(zip(names, sd[0])), "sd_after": dict(zip(names, sd[1]))}
