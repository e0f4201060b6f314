"""Expected information gain (EIG) of a candidate measurement, by nested Monte Carlo over posterior draws.

Setting. theta ~ p(theta | D) is today's posterior (the draws of a bayescal posterior file); a candidate
measurement y (k values) has a Gaussian predictive given theta, p(y | theta) = N(m(theta), diag v(theta)),
with v the candidate's total variance (its surrogate's GP variance, its measurement's, its correction's).
The information y is expected to give about theta (Lindley 1956, Ann. Math. Statist. 27, 986) is the mutual
information

    EIG = E_{theta ~ p(theta|D), y ~ p(y|theta)} [ log p(y | theta) - log p(y | D) ],
    p(y | D) = E_{theta' ~ p(theta|D)} [ p(y | theta') ],

in nats. Its nested Monte Carlo estimator (Ryan 2003, J. Comput. Graph. Statist. 12, 585, eq. 9; Huan &
Marzouk 2013, J. Comput. Phys. 232, 288, eq. 13):

    EIG_hat = 1/N sum_n [ log p(y_n | theta_n) - log( 1/M sum_m p(y_n | theta'_m) ) ],   y_n ~ p(y | theta_n).

Choices made here, and the biases they leave:

* The outer draws theta_n (N) and the inner draws theta'_m (M) are two disjoint random subsets of the
  posterior draws, so no inner sum holds its own outer draw. (Putting theta_n into its own inner sum gives
  the contrastive lower bound instead, bounded above by log(M + 1); Foster et al. 2020, AISTATS, eq. 11.)
* One inner set serves every outer sample ("reuse", Huan & Marzouk 2013, section 3.2): the candidate's
  surrogate is evaluated at N + M draws, once. The price is that the outer terms are dependent through the
  one inner set, so their sd / sqrt(N) understates the error; the inner set's own share is added below.
* log of an unbiased mean is biased low (Jensen), so the plain EIG_hat is biased high, to first order by
  E[Var_m p(y|theta') / (2 M p(y|D)^2)] (Rainforth et al. 2018, ICML, "On nesting Monte Carlo estimators",
  Theorem 3: bias O(1/M), variance O(1/N + 1/(N M))). That first-order bias is removed by a delete-a-group
  jackknife over B groups of the inner set (Quenouille 1956, Biometrika 43, 353; Efron 1982, ch. 2):
  EIG_J = B EIG_hat - (B - 1) mean_b EIG_hat^(-b), whose leading bias term cancels because EIG_hat^(-b)
  uses M (1 - 1/B) inner draws. The same groups give the inner set's variance,
  (B - 1) / B sum_b (EIG_hat^(-b) - mean)^2, and the reported Monte Carlo standard error is
  sqrt(se_outer^2 + se_inner^2).
* MCMC draws are autocorrelated; the subsets are random draws without replacement from the whole pool,
  which makes neighbouring draws rare in either subset (a pool of tens of thousands, N + M a few thousand).

Expected posterior sd after the candidate: the updated posterior is p(theta | D, y) ~ p(theta | D) p(y |
theta), so the inner draws weighted by w_nm ~ p(y_n | theta'_m) are a sample of it for the simulated y_n
(importance re-weighting of posterior draws; Smith & Gelfand 1992, Am. Statist. 46, 84). Per outer sample
the weighted sd of every parameter, averaged over n: E_y[sd(theta_j | D, y)]. Its effective sample size
1 / sum_m w_nm^2 is reported: a very informative candidate leaves few inner draws with weight, and then
the re-weighted sds are coarse (more inner draws help).

EIG about a derived quantity q(theta) (e.g. rho alone, or rho * mu0): I(q; y) = H(q | D) - E_y H(q | D, y);
for a Gaussian q this is E_y[0.5 log(var(q | D) / var(q | D, y))], computed with the same weights (the
goal-oriented criterion of Attia, Alexanderian & Saibaba 2018, Inverse Problems 34, 095009, in its Gaussian
form). It is exact in the linear-Gaussian case and a second-moment approximation otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.special import logsumexp

JACKKNIFE_GROUPS = 10  # B: groups of the inner set for the jackknife bias correction and its variance
LOW_ESS = 50.0  # a median effective sample size of the re-weighted inner draws below this is flagged
OUTER_CHUNK = 256  # outer samples per block of the (outer x inner) likelihood matrix (bounded memory)


Predictive = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  # theta (n, d) -> mean, variance (n, k)


@dataclass
class EIGResult:
    """One candidate's nested Monte Carlo result (the module doc); every EIG in nats."""

    eig_nats: float  # jackknife bias-corrected estimate
    mc_se_nats: float  # sqrt(se_outer^2 + se_inner^2)
    eig_plain_nats: float  # the plain nested MC estimate (biased high by about bias_nats)
    bias_nats: float  # the jackknife's estimate of the plain estimate's bias
    se_outer_nats: float
    se_inner_nats: float
    n_outer: int
    n_inner: int
    names: list[str]
    sd_now: np.ndarray  # today's posterior sd of each parameter (over the inner draws)
    sd_after: np.ndarray  # expected posterior sd after the candidate, E_y[sd(theta_j | D, y)]
    ess_median: float  # median over outer samples of the re-weighted inner draws' effective sample size
    ess_min: float
    quantity: str | None = None
    eig_quantity_nats: float | None = None  # Gaussian form (module doc)
    quantity_sd_now: float | None = None
    quantity_sd_after: float | None = None
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("eig_nats", "mc_se_nats", "eig_plain_nats", "bias_nats", "se_outer_nats",
                                           "se_inner_nats", "n_outer", "n_inner", "ess_median", "ess_min",
                                           "eig_quantity_nats", "quantity_sd_now", "quantity_sd_after", "notes")}
        d["derived_quantity"] = self.quantity
        d["sd_now"] = {n: float(v) for n, v in zip(self.names, self.sd_now)}
        d["sd_after"] = {n: float(v) for n, v in zip(self.names, self.sd_after)}
        return d


def gaussian_loglik(y: np.ndarray, mean: np.ndarray, var: np.ndarray) -> np.ndarray:
    """log N(y_n | mean_m, diag var_m) for every pair: y (n, k), mean and var (m, k) -> (n, m)."""
    r = y[:, None, :] - mean[None, :, :]
    return -0.5 * np.sum(r * r / var[None, :, :] + np.log(2.0 * math.pi * var)[None, :, :], axis=2)


def _as_2d(a: np.ndarray, n: int) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return a.reshape(n, -1)


def split_draws(n_pool: int, n_outer: int, n_inner: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Disjoint random index sets (outer, inner) of a pool of draws; ValueError when it is too small."""
    if n_outer < 2 or n_inner < 2 * JACKKNIFE_GROUPS:
        raise ValueError(f"need at least 2 outer and {2 * JACKKNIFE_GROUPS} inner draws (got {n_outer}, {n_inner})")
    if n_outer + n_inner > n_pool:
        raise ValueError(f"the posterior has {n_pool} draws, fewer than the {n_outer} outer + {n_inner} inner draws "
                         f"asked for; ask for fewer")
    idx = rng.permutation(n_pool)[: n_outer + n_inner]
    return idx[:n_outer], idx[n_outer:]


def quantity_values(quantity: Callable[[np.ndarray], np.ndarray] | None, theta: np.ndarray) -> np.ndarray | None:
    return None if quantity is None else np.asarray(quantity(theta), dtype=float).reshape(theta.shape[0])


def nested_mc_eig(draws: np.ndarray, predictive: Predictive, *, n_outer: int = 1000, n_inner: int = 4000,
                  seed: int = 0, names: list[str] | None = None, quantity: Callable[[np.ndarray], np.ndarray] | None = None,
                  quantity_name: str | None = None, progress: Callable[[int], None] | None = None,
                  groups: int = JACKKNIFE_GROUPS) -> EIGResult:
    """The EIG of a candidate with Gaussian ``predictive`` (theta (n, d) -> mean, variance, each (n,) or (n, k))
    over posterior ``draws`` (pool, d): the estimator of the module doc. ``quantity`` (theta -> (n,)) adds
    the EIG about it; ``progress(k)`` is called with the number of outer samples done in each block."""
    draws = np.atleast_2d(np.asarray(draws, dtype=float))
    names = list(names or [f"theta{j}" for j in range(draws.shape[1])])
    rng = np.random.default_rng(seed)
    i_out, i_in = split_draws(draws.shape[0], n_outer, n_inner, rng)
    th_out, th_in = draws[i_out], draws[i_in]
    m_out, v_out = predictive(th_out)
    m_out, v_out = _as_2d(m_out, n_outer), _as_2d(v_out, n_outer)
    m_in, v_in = predictive(th_in)
    m_in, v_in = _as_2d(m_in, n_inner), _as_2d(v_in, n_inner)
    if not (np.all(v_out > 0) and np.all(v_in > 0)):
        raise ValueError("the candidate's predictive variance must be > 0 at every draw")
    y = m_out + np.sqrt(v_out) * rng.standard_normal(m_out.shape)
    r = y - m_out
    own = -0.5 * np.sum(r * r / v_out + np.log(2.0 * math.pi * v_out), axis=1)  # log p(y_n | theta_n), exact

    group_of = np.arange(n_inner) % groups  # the inner set is already in random order
    group_size = np.bincount(group_of, minlength=groups).astype(float)
    q_in = quantity_values(quantity, th_in)
    L = np.empty((n_outer, groups))  # log sum over each group of p(y_n | theta'_m)
    mean_w = np.empty((n_outer, th_in.shape[1]))
    var_w = np.empty_like(mean_w)
    q_var = np.empty(n_outer) if q_in is not None else None
    ess = np.empty(n_outer)
    for a in range(0, n_outer, OUTER_CHUNK):
        b = min(n_outer, a + OUTER_CHUNK)
        ll = gaussian_loglik(y[a:b], m_in, v_in)  # (chunk, M)
        for g in range(groups):
            L[a:b, g] = logsumexp(ll[:, group_of == g], axis=1)
        w = np.exp(ll - ll.max(axis=1, keepdims=True))
        w /= w.sum(axis=1, keepdims=True)
        ess[a:b] = 1.0 / np.sum(w * w, axis=1)
        mean_w[a:b] = w @ th_in
        var_w[a:b] = np.maximum(w @ (th_in * th_in) - mean_w[a:b] ** 2, 0.0)
        if q_in is not None:
            qm = w @ q_in
            q_var[a:b] = np.maximum(w @ (q_in * q_in) - qm * qm, 0.0)
        if progress is not None:
            progress(b - a)

    log_evidence = logsumexp(L, axis=1) - math.log(n_inner)
    terms = own - log_evidence
    plain = float(terms.mean())
    se_outer = float(terms.std(ddof=1) / math.sqrt(n_outer))
    loo = np.empty(groups)  # EIG with one inner group left out
    for g in range(groups):
        keep = np.arange(groups) != g
        loo[g] = float(np.mean(own - (logsumexp(L[:, keep], axis=1) - math.log(n_inner - group_size[g]))))
    eig_j = groups * plain - (groups - 1) * float(loo.mean())
    se_inner = math.sqrt((groups - 1) / groups * float(np.sum((loo - loo.mean()) ** 2)))

    res = EIGResult(eig_nats=eig_j, mc_se_nats=math.hypot(se_outer, se_inner), eig_plain_nats=plain,
                    bias_nats=plain - eig_j, se_outer_nats=se_outer, se_inner_nats=se_inner, n_outer=n_outer,
                    n_inner=n_inner, names=names, sd_now=th_in.std(axis=0, ddof=1),
                    sd_after=np.sqrt(var_w).mean(axis=0), ess_median=float(np.median(ess)), ess_min=float(ess.min()))
    if q_in is not None:
        v0 = float(q_in.var(ddof=1))
        res.quantity = quantity_name or "quantity"
        res.quantity_sd_now = math.sqrt(v0)
        res.quantity_sd_after = float(np.sqrt(q_var).mean())
        res.eig_quantity_nats = float(np.mean(0.5 * np.log(v0 / np.maximum(q_var, v0 * 1e-300))))
    if res.ess_median < LOW_ESS:
        res.notes.append(f"the re-weighted inner draws have a median effective sample size of {res.ess_median:.0f} "
                         f"(below {LOW_ESS:g}): the expected posterior sds are coarse; use more inner draws")
    return res


def linear_gaussian_eig(prior_cov: np.ndarray, A: np.ndarray, noise_var: float) -> float:
    """Closed form for y = A theta + e, theta ~ N(mu, Sigma), e ~ N(0, s^2 I):
    EIG = 0.5 log det(I + Sigma A^T A / s^2) (e.g. Chaloner & Verdinelli 1995, Statist. Sci. 10, 273, eq. 4's
    Bayesian D-optimality; the mutual information of two Gaussians, Cover & Thomas 2006, eq. 8.56)."""
    S, A = np.atleast_2d(prior_cov), np.atleast_2d(A)
    sign, logdet = np.linalg.slogdet(np.eye(S.shape[0]) + S @ A.T @ A / noise_var)
    return 0.5 * float(logdet)


def linear_gaussian_posterior_cov(prior_cov: np.ndarray, A: np.ndarray, noise_var: float) -> np.ndarray:
    """(Sigma^-1 + A^T A / s^2)^-1: the posterior covariance of the linear-Gaussian case (independent of y)."""
    S, A = np.atleast_2d(prior_cov), np.atleast_2d(A)
    return np.linalg.inv(np.linalg.inv(S) + A.T @ A / noise_var)
