"""The likelihood of the calibrated parameters given the measured rate: the one home of its total variance.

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

Further observables (``[observables.NAME]`` of the experiment, e.g. the settled bulk density) add one
independent Gaussian term each, with their own surrogate (mu_k, sigma_GP,k) and no correction factor:

    log p(theta | y, z) = log prior(theta) + log N(y | ...as above...) + sum_k log N(z_k | mu_k(theta), var_k(theta))
    var_k(theta)        = sigma_k^2 + sigma_GP,k(theta)^2

The measurements are taken as independent, so their likelihoods multiply (Gelman et al., Bayesian Data
Analysis, 3rd ed., 2013, ch. 2-3), and the emulator's variance adds to each measurement's as in Kennedy &
O'Hagan (2001, J. R. Statist. Soc. B 63, 425). The surrogates' errors are treated as independent of each
other too (they are fitted separately on the same runs). Without observables the likelihood is exactly the
rate term above, computed as before.

The sampler is :mod:`bayescal.inference.sampling`, the prior-data conflict check
:mod:`bayescal.inference.conflict`, the netCDF output :mod:`bayescal.inference.netcdf`, and
:func:`bayescal.inference.posterior.fit_campaign` puts them together.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bayescal.experiment.spec import Experiment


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


def exact_scaled(rates: np.ndarray | float, run_theta: np.ndarray, theta: np.ndarray, names: list[str],
                 exact_powers: dict[str, float]) -> np.ndarray:
    """A run's rate at ``run_theta`` carried to ``theta`` along the parameters the rate follows exactly as
    x^a (``exact_powers``, the experiment's ``exact_exponent``; the surrogate's exact part):
    rate prod_j (theta_j / run_theta_j)^a_j. Rows of ``run_theta`` / ``theta`` (n, d) in ``names``' order."""
    run_theta, theta = np.atleast_2d(run_theta).astype(float), np.atleast_2d(theta).astype(float)
    out = np.asarray(rates, dtype=float).copy()
    for n, a in exact_powers.items():
        j = list(names).index(n)
        out = out * (theta[:, j] / run_theta[:, j]) ** float(a)
    return out


def design_reach(experiment: Any, correction: Any, run_theta: np.ndarray, rates: np.ndarray) -> dict[str, Any]:
    """What the likelihood compares the measurement with, at the design runs: each run's rate carried along the
    exactly known parameters (:func:`exact_scaled`) to the ends of their boxes, each end corrected as the
    likelihood does (:func:`corrected_rate` with :func:`correction_at` there), so ``[low, high]`` is the span of
    corrected model rates the runs reach without the GP extrapolating over the other parameters. Without exact
    parameters both ends are the run itself, corrected. ``correction``: the experiment's constant
    ``[correction]`` or its ratio model (:func:`bayescal.emulator.correction.correction_for`)."""
    names, powers = list(experiment.names), experiment.exact_powers
    run_theta = np.atleast_2d(np.asarray(run_theta, dtype=float))
    rates = np.asarray(rates, dtype=float)
    ends = []
    for take_low in (True, False):  # the end of each exact box where x^a is smallest / largest
        theta = run_theta.copy()
        for n, a in powers.items():
            j = names.index(n)
            lo_end = (float(a) >= 0) == take_low
            theta[:, j] = experiment.lows[j] if lo_end else experiment.highs[j]
        model, _ = corrected_rate(exact_scaled(rates, run_theta, theta, names, powers), 0.0,
                                  *correction_at(correction, theta))
        ends.append(model)
    low, high = ends
    return {"low": float(low.min()), "high": float(high.max()), "run_low": low, "run_high": high,
            "raw_low": float(rates.min()), "raw_high": float(rates.max()), "exact": dict(powers)}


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
