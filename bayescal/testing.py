"""Cheap analytic stand-ins for the DEM, for tests and what-if studies (``--simulator bayescal.testing:NAME``).

:func:`beverloo_ridge_rate` is Beverloo's law for this silo (:mod:`dem.beverloo`, ``docs/physics.md``:
W = C rho_b sqrt(g) (D0 - k d)^2.5, C = 0.58, k = 1.5, rho_b = 0.6 rho, d = 1 mm, D0 = 35 mm) times a made-up
friction factor ``exp(-0.8 (mu0 - 0.3) - 5 (mur - 0.01)) (1 + 0.05 (cr - 0.5))``. At the paper's EDEM
parameters it gives 0.447 kg/s at rho = 2000 and 0.760 kg/s at rho = 3400; since the rate is proportional to
rho, density and friction trade off along a ridge, as they do in the real silo. It is not a physical model
of friction.

The simulators return a :class:`bayescal.campaign.runner.RunOutcome` with a synthetic 50 Hz mass-time series and a
seeded relative noise (``NOISE`` = 1 %) standing in for the DEM's run-to-run scatter.
"""

from __future__ import annotations

import os
import time

import numpy as np

from dem.beverloo import beverloo_rate_kg_s

NOISE = 0.01
DEFAULTS = {"mu0": 0.3, "mur": 0.01, "rho": 2000.0, "cr": 0.5}


def beverloo_ridge_rate(mu0: float = 0.3, mur: float = 0.01, rho: float = 2000.0, cr: float = 0.5,
                        d: float = 1e-3, outlet: float = 0.035, C: float = 0.58, k: float = 1.5) -> np.ndarray:
    """Noise-free rate (kg/s): :func:`dem.beverloo.beverloo_rate_kg_s` times the friction factor; broadcasts
    over array arguments."""
    mu0, mur, rho, cr = (np.asarray(v, dtype=float) for v in (mu0, mur, rho, cr))
    f = np.exp(-0.8 * (mu0 - 0.3) - 5.0 * (mur - 0.01)) * (1.0 + 0.05 * (cr - 0.5))
    return beverloo_rate_kg_s(rho, outlet, d, C=C, k=k) * f


def rate_of(params: dict[str, float]) -> float:
    p = {**DEFAULTS, **{k: v for k, v in params.items() if k in DEFAULTS}}
    return float(beverloo_ridge_rate(**p))


def _outcome(params: dict[str, float], seed: int, noise: float = NOISE):
    from bayescal.campaign.runner import RunOutcome

    rng = np.random.default_rng(seed)
    rate = rate_of(params) * (1.0 + noise * rng.standard_normal())
    m0 = 1.7
    t = np.arange(0.0, m0 / rate + 0.2, 1.0 / 50.0)
    mass = np.clip(m0 - rate * t, 0.0, None) + 1e-4 * rng.standard_normal(t.size)
    stderr = 0.002 * rate
    return RunOutcome(status="ok", rate_kg_s=float(rate), rate_stderr_kg_s=float(stderr), times_s=t, mass_kg=mass,
                      dem_version="analytic-beverloo-ridge", summary={"simulator": "bayescal.testing", "seed": seed})


def beverloo_ridge(params: dict[str, float], seed: int, threads: int = 1):
    """Instant analytic run with 1 % seeded noise."""
    return _outcome(params, seed)


def _log(params: dict[str, float], seed: int) -> None:
    path = os.environ.get("BAYESCAL_TEST_LOG")
    if path:
        with open(path, "a") as fh:  # one short line, O_APPEND: atomic enough for a test log
            fh.write(f"{os.getpid()} {seed} {time.time():.6f}\n")


def slow_beverloo(params: dict[str, float], seed: int, threads: int = 1):
    """As :func:`beverloo_ridge` but sleeps ``BAYESCAL_TEST_SLEEP_S`` (default 0.5 s) and logs each call to
    ``BAYESCAL_TEST_LOG`` (pid, seed, time) when set: for interruption / resume tests."""
    time.sleep(float(os.environ.get("BAYESCAL_TEST_SLEEP_S", "0.5")))
    out = _outcome(params, seed)
    _log(params, seed)
    return out


def flaky_beverloo(params: dict[str, float], seed: int, threads: int = 1):
    """As :func:`beverloo_ridge`, but a run with mu0 > 0.7 reports ``failed`` (a stand-in for a blown-up DEM
    run) and one with rho > 5000 raises (a crashing simulator)."""
    from bayescal.campaign.runner import RunOutcome

    if params.get("rho", 0.0) > 5000.0:
        raise RuntimeError("simulated crash")
    if params.get("mu0", 0.0) > 0.7:
        return RunOutcome(status="failed", reason="simulated blow-up: overlap above 5 % of a diameter")
    return _outcome(params, seed)


class ExactRateModel:
    """The noise-free analytic rate as a surrogate-like object (``predict(X, return_std)``, std = 0), to test
    the sampler apart from the Gaussian process."""

    def __init__(self, names: list[str]):
        self.names = list(names)

    def predict(self, X: np.ndarray, return_std: bool = False):
        X = np.atleast_2d(np.asarray(X, dtype=float))
        kw = {**DEFAULTS}
        kw = {k: np.full(X.shape[0], v) for k, v in kw.items()}
        for j, n in enumerate(self.names):
            kw[n] = X[:, j]
        mu = beverloo_ridge_rate(**kw)
        return (mu, np.zeros_like(mu)) if return_std else mu


# ---- a cheap two-experiment simulator: the silo at two outlet sizes (bayescal.joint's tests) -------------
# Beverloo's k made to rise with friction, k = 1.2 + mu0 (made up, steeper than the DEM's 1.38-1.41 between the
# committed friction sets, so that the two outlets' ratio carries mu0), on 3 mm grains: the rate at either
# outlet is rho times a friction term (a ridge each), their ratio ((D1 - k d) / (D2 - k d))^2.5 depends on
# mu0 only, so the two experiments together cut the ridge. Not a physical model of friction.
TWO_OUTLET_GRAIN_M = 3e-3


def two_outlet_rate(mu0, rho, outlet_m: float) -> np.ndarray:
    """Noise-free rate (kg/s) of the two-outlet stand-in: :func:`dem.beverloo.beverloo_rate_kg_s` with
    k = 1.2 + mu0 and d = 3 mm, times exp(-0.8 (mu0 - 0.3)); broadcasts over array arguments."""
    mu0, rho = np.asarray(mu0, dtype=float), np.asarray(rho, dtype=float)
    return beverloo_rate_kg_s(rho, outlet_m, TWO_OUTLET_GRAIN_M, k=1.2 + mu0) * np.exp(-0.8 * (mu0 - 0.3))


def _two_outlet_outcome(params: dict[str, float], seed: int, outlet_m: float):
    from bayescal.campaign.runner import RunOutcome

    rng = np.random.default_rng(seed)
    p = {**DEFAULTS, **params}
    rate = float(two_outlet_rate(p["mu0"], p["rho"], outlet_m)) * (1.0 + NOISE * rng.standard_normal())
    t = np.arange(0.0, 1.7 / rate + 0.2, 1.0 / 50.0)
    mass = np.clip(1.7 - rate * t, 0.0, None)
    return RunOutcome(status="ok", rate_kg_s=rate, rate_stderr_kg_s=0.002 * rate, times_s=t, mass_kg=mass,
                      dem_version="analytic-two-outlet", summary={"simulator": "bayescal.testing", "seed": seed,
                                                                   "outlet_m": outlet_m})


def outlet_35mm(params: dict[str, float], seed: int, threads: int = 1):
    """The two-outlet stand-in at the paper's 35 mm outlet, 1 % seeded noise."""
    return _two_outlet_outcome(params, seed, 0.035)


def outlet_20mm(params: dict[str, float], seed: int, threads: int = 1):
    """The two-outlet stand-in at a 20 mm outlet, 1 % seeded noise."""
    return _two_outlet_outcome(params, seed, 0.020)


class TwoOutletModel:
    """:func:`two_outlet_rate` at one outlet as a surrogate-like object (``predict(X, return_std)``), with a
    constant relative latent sd ``rel_sd`` standing in for a GP's (0: exact)."""

    def __init__(self, names: list[str], outlet_m: float, rel_sd: float = 0.0):
        self.names, self.outlet_m, self.rel_sd = list(names), float(outlet_m), float(rel_sd)

    def predict(self, X: np.ndarray, return_std: bool = False):
        X = np.atleast_2d(np.asarray(X, dtype=float))
        col = {n: X[:, j] for j, n in enumerate(self.names)}
        mu = two_outlet_rate(col.get("mu0", DEFAULTS["mu0"]), col.get("rho", DEFAULTS["rho"]), self.outlet_m)
        return (mu, self.rel_sd * mu) if return_std else mu


# ---- a cheap heap test (the angle of repose), beside the two-outlet silo (bayescal.joint, bayescal plan) ---------
# The angle rises with the frictions and does not depend on rho, as the DEM heap's does at fixed E / (rho g d)
# (docs/physics.md); the form is made up: tan(angle) = 0.35 + 0.5 mu0 + 3 mur, 20.6-36.9 deg over mu0 in
# [0.05, 0.8] at mur = 0. With the two-outlet silo's ridge of rho against mu0, the angle alone pins mu0.
HEAP_NOISE_DEG = 0.3  # the seeded run-to-run scatter of one heap's angle, deg


def heap_angle_of(mu0, mur=0.0) -> np.ndarray:
    """Noise-free angle (deg) of the heap stand-in; broadcasts."""
    mu0, mur = np.asarray(mu0, dtype=float), np.asarray(mur, dtype=float)
    return np.degrees(np.arctan(0.35 + 0.5 * mu0 + 3.0 * mur))


def heap_standin(params: dict[str, float], seed: int, threads: int = 1):
    """An instant heap run: its angle (deg) as the run's value, with a summary laid out as ``dem.heap``'s
    (``scenario = "heap"``, ``angle_deg``, ``angle_stderr_deg``), so the ``heap_angle`` quantity reads it."""
    from bayescal.campaign.runner import RunOutcome

    rng = np.random.default_rng(seed)
    p = {"mur": 0.0, **params}
    angle = float(heap_angle_of(p.get("mu0", DEFAULTS["mu0"]), p["mur"])) + HEAP_NOISE_DEG * rng.standard_normal()
    stderr = HEAP_NOISE_DEG / 2.0
    return RunOutcome(status="ok", rate_kg_s=angle, rate_stderr_kg_s=stderr, dem_version="analytic-heap",
                      summary={"simulator": "bayescal.testing", "scenario": "heap", "seed": seed, "angle_deg": angle,
                               "angle_stderr_deg": stderr})
