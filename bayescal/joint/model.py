"""The joint likelihood of several experiments over shared parameters.

With theta the shared parameters, experiment i has its own posterior model (its surrogate, correction and
discrepancy: :class:`bayescal.inference.posterior.PosteriorModel`) giving the corrected prediction m_i(theta) and
its own total variance v_i(theta) (measurement, GP, own correction, own discrepancy: the single fit's one
home, ``PosteriorModel.total_variance``). Independent experiments multiply (Gelman et al., Bayesian Data
Analysis, 3rd ed. 2013, ch. 2-3). An error common to a group G of experiments (a shared correction factor F_G
with relative sd s_G, or a shared relative discrepancy s_G; Kennedy & O'Hagan 2001, J. R. Statist. Soc. B 63,
425, with one delta for several outputs) is one random epsilon_G for all of them, y_i = F_G m_i (1 + epsilon_G)
+ own errors, so to first order the measured values of the group are jointly normal:

    y ~ N(m', C),   m'_i = (prod_G F_G) m_i,   C = diag(v_i(m')) + sum_G s_G^2 m'_G m'_G^T

(a rank-one term per shared error, entered once for the group; counting it once per experiment instead,
s_G^2 m'_i^2 on each diagonal only, treats the common error as independent and averages it away).
Each experiment's further observables stay independent terms, as in the single fit. The log-likelihood is
the sum of the independent experiments' own log-likelihoods and one multivariate normal over the grouped ones.
A new measured value of one experiment given all the measured ones and theta is that normal's conditional
(:meth:`JointModel.conditional`, what `bayescal plan` gives a candidate under a shared error).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from bayescal.joint.config import JointConfig


class SharedFactorCorrection:
    """An experiment's own parameter-dependent correction times a shared factor, with the shared relative sd
    added in quadrature: what the single-experiment view of a joint fit uses (its marginal, in which the
    shared error is one more relative error). Everything else is the base correction's."""

    def __init__(self, base: Any, factor: float, rel_sigma: float):
        self.base, self.shared_factor, self.shared_sigma = base, float(factor), float(rel_sigma)

    def predict(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f, s = self.base.predict(theta)
        return f * self.shared_factor, np.sqrt(np.asarray(s) ** 2 + self.shared_sigma ** 2)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.base, name)


def fold_shared(correction: Any, factor: float, rel_sigma: float) -> Any:
    """``correction`` with a shared factor and relative sd folded in (constant stays constant)."""
    if factor == 1.0 and rel_sigma == 0.0:
        return correction
    if hasattr(correction, "predict"):
        return SharedFactorCorrection(correction, factor, rel_sigma)
    by = getattr(correction, "factor_by", None)
    if by is not None:  # a factor along one parameter: the shared factor and sd at each of its values
        return dataclasses.replace(correction, factor_by=dataclasses.replace(
            by, factor=[f * factor for f in by.factor], sigma=[math.hypot(s, rel_sigma) for s in by.sigma]))
    return dataclasses.replace(correction, factor=correction.factor * factor,
                               sigma=math.hypot(correction.sigma, rel_sigma))


def shared_fold(config: JointConfig, key: str) -> tuple[float, float]:
    """(product of the shared factors, root-sum-square of the shared relative sds) of experiment ``key``: its
    shared errors folded into one factor and one relative sd (its marginal in the joint model)."""
    mine = [s for s in config.shared if key in s.members]
    return float(np.prod([s.factor for s in mine])), math.sqrt(sum(s.sigma ** 2 for s in mine))


def member_experiment(config: JointConfig, key: str) -> Any:
    """Experiment ``key`` as its marginal in the joint fit: its own parameter specs and order over the joint
    box, its ``[correction]`` with its shared factors and sds folded in (:func:`shared_fold`; on the constant
    factor and sd, which multiply a paired-run ratio model too), the primary's [fit]. What each experiment's own
    posterior file of a joint fit stores (:mod:`bayescal.joint.fit`)."""
    exp = config.experiments[config.keys.index(key)]
    box = {p.name: p for p in config.experiment.parameters}
    params = tuple(dataclasses.replace(p, low=box[p.name].low, high=box[p.name].high) for p in exp.parameters)
    factor, sigma = shared_fold(config, key)
    return dataclasses.replace(exp, parameters=params, correction=fold_shared(exp.correction, factor, sigma),
                               fit=config.experiment.fit)


def condition_last(mean: np.ndarray, C: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Gaussian conditional of the last of k + 1 jointly normal values given the first k equal ``y`` (k,):
    mean (n, k + 1), C (n, k + 1, k + 1) -> mean m_c + C_cD C_DD^-1 (y - m_D) and variance
    C_cc - C_cD C_DD^-1 C_Dc, each (n,) (Rasmussen & Williams 2006, Gaussian Processes for Machine Learning,
    eq. A.6). The variance is a Schur complement: for C = diag(v) + a positive semi-definite sum, as
    :meth:`JointModel.covariance` is, it is >= the last own variance v_c > 0 (the Schur complement is monotone
    in the Loewner order; Horn & Johnson 2013, Matrix Analysis, 2nd ed., sec. 7.7)."""
    k = mean.shape[1] - 1
    c = C[:, :k, k]
    sol = np.linalg.solve(C[:, :k, :k], np.stack([np.asarray(y, dtype=float)[None, :] - mean[:, :k], c], axis=2))
    return mean[:, k] + np.einsum("ni,ni->n", c, sol[:, :, 0]), C[:, k, k] - np.einsum("ni,ni->n", c, sol[:, :, 1])


class JointModel:
    """Vectorised joint log prior / likelihood / posterior over rows of theta (n, d) in the joint parameter
    order (``config.experiment.names``); ``members`` maps each experiment's name to its PosteriorModel (over
    its own box and parameter order). Duck-compatible with PosteriorModel for the sampler."""

    def __init__(self, config: JointConfig, members: dict[str, Any]):
        self.config = config
        self.experiment = config.experiment
        self.keys = list(config.keys)
        missing = [k for k in self.keys if k not in members]
        if missing:
            raise ValueError(f"experiment {missing[0]!r} of the joint file has no posterior model")
        self.members = {k: members[k] for k in self.keys}
        names = self.experiment.names
        self.columns = {k: [names.index(n) for n in m.experiment.names] for k, m in self.members.items()}
        self.y = np.array([m.measurement.rate_kg_s for m in self.members.values()])
        folds = [shared_fold(config, k) for k in self.keys]
        self.factor = np.array([f for f, _ in folds])
        self.shared_sigma2 = np.array([s ** 2 for _, s in folds])
        self.grouped = [i for i, k in enumerate(self.keys) if any(k in s.members for s in config.shared)]

    def member_theta(self, key: str, theta: np.ndarray) -> np.ndarray:
        """Rows of theta in the joint order -> the same rows in experiment ``key``'s own order."""
        return np.atleast_2d(theta)[:, self.columns[key]]

    def joint_theta(self, key: str, theta: np.ndarray) -> np.ndarray:
        """Rows of theta in experiment ``key``'s own order (e.g. its own posterior's draws) -> the joint order:
        the inverse of :meth:`member_theta`."""
        return np.atleast_2d(theta)[:, np.argsort(self.columns[key])]

    def shares(self, a: str, b: str) -> bool:
        """Whether experiments ``a`` and ``b`` have a shared error in common (their measured values are then
        correlated given theta)."""
        return any(a in s.members and b in s.members for s in self.config.shared)

    def predictions(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(m', v): each experiment's corrected prediction times its shared factors (n, k), and its own total
        variance there (n, k; the shared errors not included)."""
        theta = np.atleast_2d(theta)
        m = np.empty((theta.shape[0], len(self.keys)))
        v = np.empty_like(m)
        for i, (k, mod) in enumerate(self.members.items()):
            m[:, i], v[:, i] = self._scaled(k, mod, theta)
        return m, v

    def _scaled(self, key: str, mod: Any, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(m', v) of one measured value of experiment ``key`` by ``mod`` (a PosteriorModel of that experiment,
        in its own parameter order) at rows of theta in the joint order: its corrected prediction times the
        experiment's shared factors, and its own total variance there."""
        cols = [self.experiment.names.index(n) for n in mod.experiment.names]
        rate, sd = mod.rate(np.atleast_2d(theta)[:, cols])
        f = self.factor[self.keys.index(key)]
        return f * rate, mod.total_variance(f * rate, f * sd)

    def covariance(self, m: np.ndarray, v: np.ndarray, keys: list[str] | None = None) -> np.ndarray:
        """C (n, k, k) of measured values given their (m', v) (n, k), column j a value of experiment
        ``keys[j]`` (default :attr:`keys`, :meth:`predictions`' columns): own variances on the diagonal, the
        rank-one term of every shared error over the columns of its experiments."""
        keys = self.keys if keys is None else keys
        C = np.zeros(m.shape + (m.shape[1],))
        idx = np.arange(m.shape[1])
        C[:, idx, idx] = v
        for s in self.config.shared:
            sel = np.array([k in s.members for k in keys], dtype=float)
            mg = m * sel
            C += s.sigma ** 2 * mg[:, :, None] * mg[:, None, :]
        return C

    def conditional(self, theta: np.ndarray, key: str, mod: Any) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance (n,) of a new measured value of experiment ``key`` by ``mod`` (that experiment's
        PosteriorModel with the new measurement's own sigma) given theta (n, d; joint order) AND every
        experiment's measured value :attr:`y`: the joint model's Gaussian over (y, y_new) given theta
        (:meth:`covariance` with one more column of ``key``; its own errors independent of the others'),
        conditioned on y (:func:`condition_last`). Without a shared error of ``key`` it is (m', v) itself."""
        m, v = self.predictions(theta)
        mc, vc = self._scaled(key, mod, theta)
        C = self.covariance(np.column_stack([m, mc]), np.column_stack([v, vc]), self.keys + [key])
        return condition_last(np.column_stack([m, mc]), C, self.y)

    def given(self, theta: np.ndarray, key: str, on: str) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance (n,) of experiment ``key``'s measured value given theta (n, d; joint order) AND
        experiment ``on``'s measured value: the joint model's Gaussian over the two (:meth:`covariance`)
        conditioned on the second (:func:`condition_last`). Without a shared error of the two it is
        (m'_key, C_key,key), the marginal."""
        m, v = self.predictions(theta)
        cols = [self.keys.index(on), self.keys.index(key)]
        C = self.covariance(m[:, cols], v[:, cols], [on, key])
        return condition_last(m[:, cols], C, self.y[cols[:1]])

    def _own_loglik(self, key: str, theta: np.ndarray, rate_term: bool) -> np.ndarray:
        """One experiment's log-likelihood (its rate and observables), or its observables only; -inf outside
        its own box (where its log prior is -inf, so log_prob - log_prior alone would be -inf - -inf = NaN)."""
        mod = self.members[key]
        th = self.member_theta(key, theta)
        prior = mod.experiment.log_prior(th)
        inside = np.isfinite(prior)
        ll = np.full(th.shape[0], -np.inf)
        if inside.any():
            t = th[inside]
            ll[inside] = mod.log_prob(t) - prior[inside] - (0.0 if rate_term else mod.rate_loglik(*mod.rate(t)))
        return ll

    def loglik(self, theta: np.ndarray) -> np.ndarray:
        theta = np.atleast_2d(theta)
        ll = np.zeros(theta.shape[0])
        for i, k in enumerate(self.keys):
            ll += self._own_loglik(k, theta, rate_term=i not in self.grouped)
        if self.grouped:
            m, v = self.predictions(theta)
            g = self.grouped
            C = self.covariance(m[:, g], v[:, g], [self.keys[i] for i in g])
            r = self.y[g] - m[:, g]
            sign, logdet = np.linalg.slogdet(C)
            q = np.einsum("ni,ni->n", r, np.linalg.solve(C, r[:, :, None])[:, :, 0])
            ll += -0.5 * q - 0.5 * logdet - 0.5 * len(g) * math.log(2.0 * math.pi)
        return ll

    def log_prob(self, theta: np.ndarray) -> np.ndarray:
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        lp = self.experiment.log_prior(theta)
        ok = np.isfinite(lp)
        if ok.any():
            lp[ok] += self.loglik(theta[ok])
        return lp

    def residuals(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(z, z_given, chi2, C) at rows of theta, r = y - m': each experiment's standardized residual
        z_i = r_i / sqrt(C_ii) (n, k; its marginal); its leave-one-out conditional one, y_i given every other
        measured value through the shared errors, z_given_i = (C^-1 r)_i / sqrt((C^-1)_ii) (n, k; the Gaussian
        conditional's mean y_i - (C^-1 r)_i / (C^-1)_ii and variance 1 / (C^-1)_ii, Rasmussen & Williams 2006,
        Gaussian Processes for Machine Learning, eq. 5.12, from eq. A.6; the same as z_i where experiment i
        shares no error); the joint chi-square r^T C^-1 r over all of them (n,; k degrees of freedom at a fixed
        theta) and C."""
        m, v = self.predictions(theta)
        C = self.covariance(m, v)
        r = self.y - m
        z = r / np.sqrt(np.diagonal(C, axis1=1, axis2=2))
        Pr = np.linalg.solve(C, r[:, :, None])[:, :, 0]
        z_given = Pr / np.sqrt(np.diagonal(np.linalg.inv(C), axis1=1, axis2=2))
        chi2 = np.einsum("ni,ni->n", r, Pr)
        return z, z_given, chi2, C

    def replicate(self, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Replicated measured values (n, k) of every experiment, the shared errors drawn once per row."""
        m, v = self.predictions(theta)
        C = self.covariance(m, v)
        L = np.linalg.cholesky(C)
        return m + np.einsum("nij,nj->ni", L, rng.standard_normal(m.shape))

    def single_view(self, key: str, experiment: Any = None) -> Any:
        """Experiment ``key``'s own PosteriorModel with its shared errors folded in (its marginal in the joint
        model), over ``experiment`` (default its own; the primary's view takes the joint box)."""
        mod = self.members[key]
        i = self.keys.index(key)
        return type(mod)(experiment or mod.experiment, mod.rate_model, measurement=mod.measurement,
                         correction=fold_shared(mod.correction, self.factor[i], math.sqrt(self.shared_sigma2[i])),
                         observable_models=mod.observable_models, discrepancy=mod.discrepancy)

    def likelihood_text(self) -> str:
        parts = [f"{k}: {self.members[k].likelihood_text()}" for k in self.keys]
        if self.config.shared:
            parts.append("shared, once per group (rank-one covariance over its predictions): " + "; ".join(
                f"{s.name} ({s.kind}) x{s.factor:g} +- {100 * s.sigma:g} % over {', '.join(s.members)}"
                for s in self.config.shared))
        return " | ".join(parts)
