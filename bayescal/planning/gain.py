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
parameter's unit dominates the neighbour search at finite n. MCMC draws are thinned to at most MAX_DRAWS
each (a fixed-seed random subset: neighbouring draws of one chain are nearly copies, which would make rho
small and the estimate too large). Its Monte Carlo error: the sd of the estimate over B_SPLITS disjoint
halves of both sets, over sqrt(2) (halving doubles the variance); the estimator's bias at finite n (of order
n^(-1/d)) is not removed, and is reported as the difference between the full and the half-sample estimates.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

K_NEIGHBOURS = 5
MAX_DRAWS = 4000
B_SPLITS = 8


@dataclass
class GainResult:
    kl_nats: float
    mc_se_nats: float
    half_sample_bias_nats: float  # full-set estimate minus the mean of the half-set estimates
    n_after: int
    n_before: int
    k: int


def _knn_kl(x: np.ndarray, y: np.ndarray, k: int) -> float:
    n, d = x.shape
    m = y.shape[0]
    rho = cKDTree(x).query(x, k=k + 1)[0][:, -1]  # the first neighbour of x_i among x is itself
    nu = cKDTree(y).query(x, k=k)[0]
    nu = nu[:, -1] if nu.ndim == 2 else nu
    ok = (rho > 0) & (nu > 0)  # exact duplicates (a chain that stayed put) carry no distance
    return float(d * np.mean(np.log(nu[ok] / rho[ok])) + math.log(m / (n - 1)))


def realised_gain(after: np.ndarray, before: np.ndarray, *, k: int = K_NEIGHBOURS, seed: int = 0) -> GainResult:
    """KL(after || before) in nats from two sets of draws (n, d) and (m, d) of the same parameters."""
    after, before = np.atleast_2d(np.asarray(after, dtype=float)), np.atleast_2d(np.asarray(before, dtype=float))
    if after.shape[1] != before.shape[1]:
        raise ValueError(f"realised_gain: {after.shape[1]} parameters after, {before.shape[1]} before")
    if min(after.shape[0], before.shape[0]) < 4 * (k + 1):
        raise ValueError(f"realised_gain: too few draws ({after.shape[0]}, {before.shape[0]}) for k = {k}")
    rng = np.random.default_rng(seed)

    def thin(a):
        return a[rng.choice(a.shape[0], size=min(MAX_DRAWS, a.shape[0]), replace=False)]

    after, before = thin(after), thin(before)
    scale = before.std(axis=0, ddof=1)
    scale[scale == 0] = 1.0
    centre = before.mean(axis=0)
    a, b = (after - centre) / scale, (before - centre) / scale
    full = _knn_kl(a, b, k)
    halves = []
    for _ in range(B_SPLITS):
        ia, ib = rng.permutation(a.shape[0]), rng.permutation(b.shape[0])
        for part in (0, 1):
            sa = ia[part::2]
            sb = ib[part::2]
            halves.append(_knn_kl(a[sa], b[sb], k))
    halves = np.asarray(halves)
    return GainResult(full, float(halves.std(ddof=1) / math.sqrt(2.0)), float(full - halves.mean()),
                      int(a.shape[0]), int(b.shape[0]), k)


def posterior_gain(before: str | Path, after: str | Path, *, seed: int = 0) -> dict:
    """KL(after || before) over the calibrated parameters the two posterior files share (their
    ``parameter_names``; every chain and draw), as a JSON-able dict."""
    import arviz as az

    from bayescal.errors import BayescalError

    groups = []
    for path in (before, after):
        try:
            groups.append(az.from_netcdf(path).posterior)
        except (OSError, ValueError) as exc:
            raise BayescalError(f"{path}: cannot read a posterior ({exc})") from None
    # the calibrated parameters (a bayescal posterior's parameter_names), not derived quantities such as the
    # model rate: a deterministic function of them adds a degenerate dimension to the neighbour search
    declared = [json.loads(g.attrs["parameter_names"]) if "parameter_names" in g.attrs else list(g.data_vars)
                for g in groups]
    names = [n for n in declared[0] if n in declared[1] and n in groups[0].data_vars and n in groups[1].data_vars]
    if not names:
        raise BayescalError(f"{before} and {after} share no parameter")
    draws = [np.column_stack([g[n].values.reshape(-1) for n in names]) for g in groups]
    res = realised_gain(draws[1], draws[0], seed=seed)
    return {"before": str(before), "after": str(after), "parameters": names, "kl_nats": res.kl_nats,
            "mc_se_nats": res.mc_se_nats, "half_sample_bias_nats": res.half_sample_bias_nats,
            "n_after": res.n_after, "n_before": res.n_before, "k": res.k,
            "sd_before": dict(zip(names, draws[0].std(axis=0, ddof=1).tolist())),
            "sd_after": dict(zip(names, draws[1].std(axis=0, ddof=1).tolist()))}
