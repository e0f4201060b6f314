"""Prior-data conflict check (:func:`prior_data_check`, run by :func:`bayescal.inference.posterior.fit_campaign` on every fit; thresholds
:data:`CONFLICT_P`, :data:`EDGE_FRACTION`, :data:`EDGE_MASS`, :data:`REACH_Z` defined once below): the
prior-predictive two-sided tail probability of the measured rate, the posterior mass at the box edges, and
the parameter set whose corrected rate comes closest to the measurement. `bayescal fit` prints a warning
line for each that fires; the numbers go into the posterior's attributes (``prior_data_check``, JSON).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass

import numpy as np

from bayescal.experiment.spec import Experiment
from bayescal.inference.likelihood import PosteriorModel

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
    unit: str = "kg/s"  # of y and closest_rate: the measured quantity's (a heap angle: deg)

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
        lines = [f"prior-data check: prior-predictive tail probability of the measured {self.y:g} {self.unit} p = "
                 f"{self.tail_p:.3g} (conflict below {CONFLICT_P:g}); closest corrected model rate within the prior "
                 f"{self.closest_rate:.4g} {self.unit} ({self.closest_z:+.2f} sd) at {self.closest_text()}; largest "
                 f"posterior mass at a box edge {100 * edge:.0f} % (piling above {100 * EDGE_MASS:.0f} %)"]
        if self.conflict:
            lines.append(f"warning: prior-data conflict: p = {self.tail_p:.2g} < {CONFLICT_P:g}: the prior and model "
                         f"hardly ever give the measured {self.y:g} {self.unit}; the closest they get is "
                         f"{self.closest_rate:.3g} {self.unit}, {abs(self.closest_z):.1f} sd "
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
                         closest_sd=sd, closest_z=z, unit=getattr(model.measurement, "unit", "kg/s"))
