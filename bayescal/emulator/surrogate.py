"""Gaussian-process surrogate from calibrated parameters to discharge rate.

:class:`RateSurrogate` wraps scikit-learn's ``GaussianProcessRegressor``:

* inputs scaled to the unit box of the experiment;
* kernel ``ConstantKernel * Matern(nu=2.5, one length scale per parameter) + WhiteKernel`` - the white
  term absorbs the DEM's run-to-run scatter, so replicates at a point are fitted, not interpolated;
* ``normalize_y=True``, ``n_restarts_optimizer`` seeded restarts of the marginal-likelihood optimiser;
* by default the GP models ``log(rate)`` (``output="log"``): the rate is close to a product of a density
  term and a friction term, which the log makes additive and smooth. Predictions are then returned as the
  mean and standard deviation of the implied log-normal rate. ``output="linear"`` models the rate itself
  (chosen automatically when a rate is <= 0).
* ``exact_powers={"rho": 1.0}``: parameters whose effect is known exactly as a power law, rate ~ x^a (the
  discharge rate is proportional to the grain density when nothing else changes; Beverloo et al. 1961,
  measured for this DEM in ``studies/fidelity``). The GP then models log(rate) - a log(x) over the other
  parameters only, and x enters the prediction exactly: no design runs are spent on learning it, and the
  GP has one length scale fewer. Needs the log output (all rates > 0, x > 0).

* ``length_scale_max`` (unit box; default 100, i.e. free): the largest length scale the marginal likelihood
  may choose. A handful of runs along one direction cannot show that the target is flat along another, yet
  maximum likelihood then happily picks a huge length scale there and the band stays as narrow as at the
  data; capping it at about the box width keeps the band growing away from the runs in every direction
  (the ratio model of :mod:`bayescal.emulator.correction` uses 2).

* ``fit(..., known_variance=v)``: the variance of each run's target (log rate, or rate in the linear output)
  that is known from the run itself (e.g. the standard error of a fitted rate). It is added to that run's
  diagonal as fixed measurement noise (a heteroscedastic nugget, Rasmussen & Williams 2006, eq. 2.20 with
  a per-point noise), and the white term then only fits the scatter beyond it: with few runs the fitted
  white noise can collapse towards 0 and make the band narrower than the runs' own errors allow.

``predict(X, return_std=True)`` gives the *latent* uncertainty of the mean rate (the GP's own uncertainty,
without the white-noise term), which is what widens the posterior where the design is thin;
``include_noise=True`` adds the run-to-run scatter of the white term (for comparing with single held-out
runs; a new run's own known variance is not part of it).

:meth:`RateSurrogate.cross_validate` is the exact leave-one-out (or leave-one-point-out when replicates are
grouped) predictive of Rasmussen & Williams (2006, section 5.4.2) at the fitted hyperparameters: RMSE, the
share of held-out runs inside their 95 % predictive band and the standardised residuals.
"""

from __future__ import annotations

import hashlib
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.linalg import cho_solve, solve_triangular

from bayescal import __version__
from bayescal.errors import SurrogateError

Z95 = 1.959963984540054


def _one_blas_thread():
    """BLAS limited to one thread: for matrices of a few hundred rows threads only cost (and oversubscribe
    the cores the DEM runs use)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


def training_hash(X: np.ndarray, y: np.ndarray, names: list[str] | None = None) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(np.asarray(X, dtype="<f8")).tobytes())
    h.update(np.ascontiguousarray(np.asarray(y, dtype="<f8")).tobytes())
    h.update(",".join(names or []).encode())
    return h.hexdigest()[:16]


@dataclass
class CVReport:
    """Held-out predictive checks (rates in kg/s)."""

    method: str
    n: int
    rmse_kg_s: float
    coverage95: float
    std_residuals: np.ndarray
    mean: np.ndarray  # held-out predictive mean rate
    lo95: np.ndarray
    hi95: np.ndarray
    sd: np.ndarray  # held-out predictive sd of the rate (incl. run noise)

    def as_dict(self) -> dict[str, Any]:
        return {"method": self.method, "n": self.n, "rmse_kg_s": self.rmse_kg_s, "coverage95": self.coverage95,
                "std_residual_mean": float(np.mean(self.std_residuals)),
                "std_residual_sd": float(np.std(self.std_residuals, ddof=1)) if self.n > 1 else float("nan"),
                "std_residual_max_abs": float(np.max(np.abs(self.std_residuals)))}

    def text(self, unit: str = "kg/s") -> str:
        """One line; ``unit`` is the trained quantity's (the rate's kg/s, a heap angle's deg)."""
        d = self.as_dict()
        return (f"surrogate {self.method} check on {self.n} runs: RMSE {d['rmse_kg_s']:.4g} {unit}, "
                f"{100 * d['coverage95']:.0f} % inside the 95 % band, standardised residuals mean "
                f"{d['std_residual_mean']:+.2f} sd {d['std_residual_sd']:.2f} (ideal 0, 1)")


LENGTH_SCALE_BOUNDS = (2e-2, 1e2)  # Matern length scales in the unit box: the optimiser's range (upper: free)


class RateSurrogate:
    """GP surrogate of the discharge rate over a box ``[lows, highs]``."""

    def __init__(self, lows: Any, highs: Any, names: list[str] | None = None, n_restarts_optimizer: int = 4,
                 random_state: int = 0, output: str = "log", nu: float = 2.5,
                 exact_powers: dict[str, float] | None = None, length_scale_max: float = LENGTH_SCALE_BOUNDS[1],
                 length_scale_min: float = LENGTH_SCALE_BOUNDS[0]):
        self.lows = np.asarray(lows, dtype=float)
        self.highs = np.asarray(highs, dtype=float)
        if self.lows.shape != self.highs.shape or np.any(self.highs <= self.lows):
            raise SurrogateError("surrogate box: every high must exceed its low")
        self.names = list(names) if names is not None else [f"x{i}" for i in range(self.lows.size)]
        self.n_restarts_optimizer = int(n_restarts_optimizer)
        self.random_state = int(random_state)
        if output not in ("log", "linear"):
            raise SurrogateError(f"surrogate output must be 'log' or 'linear', not {output!r}")
        self.output = output
        self.nu = nu
        if not LENGTH_SCALE_BOUNDS[0] < length_scale_max <= LENGTH_SCALE_BOUNDS[1]:
            raise SurrogateError(f"length_scale_max must be in ({LENGTH_SCALE_BOUNDS[0]:g}, "
                                 f"{LENGTH_SCALE_BOUNDS[1]:g}] (unit box), not {length_scale_max!r}")
        self.length_scale_max = float(length_scale_max)
        if not LENGTH_SCALE_BOUNDS[0] <= length_scale_min < self.length_scale_max:
            raise SurrogateError(f"length_scale_min must be in [{LENGTH_SCALE_BOUNDS[0]:g}, length_scale_max "
                                 f"{self.length_scale_max:g}) (unit box), not {length_scale_min!r}")
        self.length_scale_min = float(length_scale_min)
        self.exact_powers = {str(k): float(v) for k, v in (exact_powers or {}).items()}
        unknown = sorted(set(self.exact_powers) - set(self.names))
        if unknown:
            raise SurrogateError(f"exact_powers names {unknown[0]!r}, which is not a surrogate parameter "
                                 f"({', '.join(self.names)})")
        if self.exact_powers and output != "log":
            raise SurrogateError("exact_powers need the log output (rate ~ x^a is additive in log rate)")
        self._exact_idx = np.array([self.names.index(n) for n in self.exact_powers], dtype=int)
        self._exact_a = np.array(list(self.exact_powers.values()), dtype=float)
        self._gp_idx = np.array([i for i, n in enumerate(self.names) if n not in self.exact_powers], dtype=int)
        if self._gp_idx.size == 0:
            raise SurrogateError("every parameter has an exact power: nothing is left for the GP to learn")
        if np.any(self.lows[self._exact_idx] <= 0):
            raise SurrogateError("a parameter with an exact power needs a box above 0 (its log enters the rate)")
        self.gp_ = None
        self.alpha_ = None

    # ---- fitting ---------------------------------------------------------------------------------
    @property
    def ndim(self) -> int:
        return self.lows.size

    @property
    def gp_names(self) -> list[str]:
        """The parameters the GP itself is over (all but those with an exact power)."""
        return [self.names[i] for i in self._gp_idx]

    def scale(self, X: Any) -> np.ndarray:
        """The GP's inputs: the parameters without an exact power, scaled to the unit box."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return ((X - self.lows) / (self.highs - self.lows))[:, self._gp_idx]

    def _exact_log(self, X: Any) -> np.ndarray:
        """sum_j a_j log x_j, the exactly known part of the log rate (0 without exact powers)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return np.log(X[:, self._exact_idx]) @ self._exact_a

    def _target(self, X: np.ndarray, y: np.ndarray) -> np.ndarray:
        """What the GP is fitted to: log rate minus its exact part, or the rate (linear output)."""
        return np.log(y) - self._exact_log(X) if self.output_ == "log" else y

    def fit(self, X: Any, y: Any, groups: Any = None, known_variance: Any = None,
            min_runs: int | None = None) -> "RateSurrogate":
        """``min_runs``: the fewest runs accepted (default d + 2, one per hyperparameter); a held-out refit
        (:meth:`bayescal.emulator.correction.RatioCorrection.cross_validate`) is allowed fewer."""
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

        X = np.atleast_2d(np.asarray(X, dtype=float))
        y = np.asarray(y, dtype=float).ravel()
        if X.shape[1] != self.ndim:
            raise SurrogateError(f"surrogate expects {self.ndim} parameters per run, got {X.shape[1]}")
        d = self._gp_idx.size
        if X.shape[0] != y.size:
            raise SurrogateError(f"{X.shape[0]} parameter rows but {y.size} rates")
        if not np.all(np.isfinite(X)) or not np.all(np.isfinite(y)):
            raise SurrogateError("surrogate training data contain NaN or inf")
        need = d + 2 if min_runs is None else int(min_runs)
        if y.size < need:
            raise SurrogateError(
                f"only {y.size} completed run(s): a Gaussian process on {d} parameters needs at least {need} "
                f"(one length scale per parameter plus amplitude and noise level must be estimable); run more "
                f"design points")
        if np.ptp(y) == 0:
            raise SurrogateError(f"all {y.size} completed runs have the same rate {y[0]!r}: nothing to fit")
        self.output_ = self.output if (self.output == "linear" or np.all(y > 0)) else "linear"
        if self.exact_powers and self.output_ != "log":
            raise SurrogateError("a rate <= 0 in the training data: exact_powers need every rate > 0")
        known = np.zeros(y.size) if known_variance is None else np.asarray(known_variance, dtype=float).ravel()
        if known.size != y.size or not np.all(np.isfinite(known)) or np.any(known < 0):
            raise SurrogateError(f"known_variance: {y.size} finite values >= 0 needed (one per run), got "
                                 f"{known.size}")
        t = self._target(X, y)
        # sklearn adds alpha to the diagonal in its normalised space (y / std(y)): the known variance is
        # given in that space too
        t_std = float(np.std(t)) or 1.0  # sklearn's own scale (1 for a constant target, as sklearn does)
        kernel = (ConstantKernel(1.0, (1e-3, 1e3))
                  * Matern(length_scale=np.full(d, min(max(0.5, self.length_scale_min), self.length_scale_max)),
                           length_scale_bounds=(self.length_scale_min, self.length_scale_max), nu=self.nu)
                  + WhiteKernel(1e-3, (1e-9, 1.0)))
        gp = GaussianProcessRegressor(kernel=kernel, normalize_y=True, n_restarts_optimizer=self.n_restarts_optimizer,
                                      random_state=self.random_state, alpha=1e-10 + known / t_std**2)
        with warnings.catch_warnings(record=True) as caught, _one_blas_thread():
            warnings.simplefilter("always", ConvergenceWarning)
            gp.fit(self.scale(X), t)
        self.gp_ = gp
        self.X_ = X.copy()
        self.y_ = y.copy()
        self.groups_ = None if groups is None else np.asarray(groups).copy()
        self.known_variance_ = known.copy()
        self.training_hash_ = training_hash(X, y, self.names)
        self._extract()
        self.fit_warnings_ = self._notes(len(caught))
        return self

    def _notes(self, n_warnings: int) -> list[str]:
        """Plain-language notes on hyperparameters that ended at a bound (sklearn's ConvergenceWarnings)."""
        notes = []
        flat = [n for n, l in zip(self.gp_names, self.length_scales_) if l >= 0.99 * self.length_scale_max]
        if flat and self.length_scale_max < LENGTH_SCALE_BOUNDS[1]:
            notes.append(f"length scale of {', '.join(flat)} at its cap {self.length_scale_max:g}: the runs would "
                         f"allow a smoother (flatter) fit along {'it' if len(flat) == 1 else 'them'}; the band there "
                         f"is as wide as the cap keeps it")
        elif flat:
            notes.append(f"length scale of {', '.join(flat)} at its upper bound: the rate varies smoothly (about "
                         f"linearly, or not at all) along {'it' if len(flat) == 1 else 'them'}")
        short = [n for n, l in zip(self.gp_names, self.length_scales_) if l <= 1.01 * self.length_scale_min]
        if short and self.length_scale_min > LENGTH_SCALE_BOUNDS[0]:
            notes.append(f"length scale of {', '.join(short)} at its floor {self.length_scale_min:g}: the runs would "
                         f"allow a faster variation along {'it' if len(short) == 1 else 'them'} than the floor lets "
                         f"the fit take")
        elif short:
            notes.append(f"length scale of {', '.join(short)} at its lower bound: the design is too coarse for "
                         f"how fast the rate varies with {'it' if len(short) == 1 else 'them'}")
        if self.noise_ <= 1.01e-9:
            notes.append("noise level at its lower bound: " + ("no scatter beyond the runs' own known errors"
                                                               if np.any(self.known_variance_ > 0) else
                                                               "the runs look noise-free"))
        if n_warnings and not notes:
            notes.append("the marginal-likelihood optimiser reported a convergence warning")
        return notes

    def _extract(self) -> None:
        k = self.gp_.kernel_
        self.amp_ = float(k.k1.k1.constant_value)
        self.length_scales_ = np.atleast_1d(np.asarray(k.k1.k2.length_scale, dtype=float)) * np.ones(self._gp_idx.size)
        self.noise_ = float(k.k2.noise_level)
        self.ymean_ = float(np.atleast_1d(self.gp_._y_train_mean)[0])
        self.ystd_ = float(np.atleast_1d(self.gp_._y_train_std)[0])
        self._factorise(self.gp_.L_, self.gp_.alpha_)

    def _factorise(self, L: np.ndarray | None = None, alpha: np.ndarray | None = None) -> None:
        """Cholesky factor of the training covariance and the weights alpha = K^-1 t (from the fitted
        sklearn GP, or recomputed from the hyperparameters when a saved surrogate is loaded)."""
        self.U_ = self.scale(self.X_)
        n = self.U_.shape[0]
        if L is None:
            # sklearn's training covariance: kernel (amplitude x Matern + white noise) plus alpha = 1e-10
            # and the known variances (normalised)
            K = self._matern(self.U_, self.U_) + np.diag(self.noise_ + 1e-10 + self.known_variance_ / self.ystd_**2)
            L = np.linalg.cholesky(K)
            t = self._target(self.X_, self.y_)
            alpha = cho_solve((L, True), (t - self.ymean_) / self.ystd_, check_finite=False)
        self.L_, self.alpha_ = L, alpha
        # L^-1 once, so a prediction is two small matrix products (a threaded BLAS triangular solve on
        # tiny matrices can cost milliseconds per call on a busy machine)
        self.Linv_ = solve_triangular(L, np.eye(n), lower=True, check_finite=False)

    def _check(self) -> None:
        if self.alpha_ is None:
            raise SurrogateError("surrogate is not fitted")

    # ---- prediction ------------------------------------------------------------------------------
    def _matern(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        a = A / self.length_scales_
        b = B / self.length_scales_
        d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
        r = np.sqrt(np.clip(d2, 0.0, None))
        if self.nu == 2.5:
            s = np.sqrt(5.0) * r
            return self.amp_ * (1.0 + s + s * s / 3.0) * np.exp(-s)
        if self.nu == 1.5:
            s = np.sqrt(3.0) * r
            return self.amp_ * (1.0 + s) * np.exp(-s)
        return self.amp_ * np.exp(-r)  # nu = 0.5

    def latent_covariance(self, XA: Any, XB: Any) -> np.ndarray:
        """Posterior covariance of the latent GP (its own output space, no white noise) between the rows of XA
        and of XB: k(a, b) - k(a, X) K^-1 k(X, b) (Rasmussen & Williams 2006, eq. 2.24), scaled back by ystd^2;
        its diagonal at XA = XB is predict_transformed's variance (the exact power term is a known mean, no
        variance)."""
        self._check()
        va = self._matern(self.scale(XA), self.U_) @ self.Linv_.T
        vb = self._matern(self.scale(XB), self.U_) @ self.Linv_.T
        return (self._matern(self.scale(XA), self.scale(XB)) - va @ vb.T) * self.ystd_ ** 2

    def predict_transformed(self, X: Any, include_noise: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Mean and sd of the GP in its own output space (log rate or rate)."""
        self._check()
        U = self.scale(X)
        Ks = self._matern(U, self.U_)
        m = Ks @ self.alpha_
        v = Ks @ self.Linv_.T
        var = np.clip(self.amp_ - (v * v).sum(1), 0.0, None)
        if include_noise:
            var = var + self.noise_
        exact = self._exact_log(X) if self.exact_powers else 0.0
        return m * self.ystd_ + self.ymean_ + exact, np.sqrt(var) * self.ystd_

    def _to_rate(self, m: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.output_ == "log":
            mean = np.exp(m + 0.5 * s * s)
            return mean, mean * np.sqrt(np.expm1(s * s))
        return m, s

    def predict(self, X: Any, return_std: bool = False, include_noise: bool = False):
        """Predicted mean rate (kg/s) and, with ``return_std``, its standard deviation."""
        m, s = self.predict_transformed(X, include_noise=include_noise)
        mean, sd = self._to_rate(m, s)
        return (mean, sd) if return_std else mean

    @property
    def noise_sd_kg_s(self) -> float:
        """Run-to-run scatter implied by the white-noise term, at the median training rate."""
        self._check()
        s = np.sqrt(self.noise_) * self.ystd_
        return float(np.median(self.y_) * s) if self.output_ == "log" else float(s)

    # ---- held-out checks -------------------------------------------------------------------------
    def cross_validate(self, groups: Any = None) -> CVReport:
        """Exact leave-one-out predictive at the fitted hyperparameters; with ``groups`` (e.g. the design
        point of each run) whole groups are left out together, so replicates do not predict each other."""
        self._check()
        groups = self.groups_ if groups is None else np.asarray(groups)
        n = self.y_.size
        L = self.L_
        Kinv = cho_solve((L, True), np.eye(n), check_finite=False)
        alpha = self.alpha_
        tn = (self._target(self.X_, self.y_) - self.ymean_) / self.ystd_
        mu = np.empty(n)
        var = np.empty(n)
        if groups is None or len(np.unique(groups)) == n:
            dii = np.diag(Kinv)
            mu = tn - alpha / dii
            var = 1.0 / dii
            method = "leave-one-out"
        else:
            for g in np.unique(groups):
                idx = np.flatnonzero(groups == g)
                A = np.linalg.inv(Kinv[np.ix_(idx, idx)])
                mu[idx] = tn[idx] - A @ alpha[idx]
                var[idx] = np.diag(A)
            method = "leave-one-point-out"
        m = mu * self.ystd_ + self.ymean_ + (self._exact_log(self.X_) if self.output_ == "log" else 0.0)
        s = np.sqrt(var) * self.ystd_
        t = np.log(self.y_) if self.output_ == "log" else self.y_
        z = (t - m) / s
        inside = np.abs(z) <= Z95
        if self.output_ == "log":
            mean, sd = self._to_rate(m, s)
            lo, hi = np.exp(m - Z95 * s), np.exp(m + Z95 * s)
        else:
            mean, sd, lo, hi = m, s, m - Z95 * s, m + Z95 * s
        rmse = float(np.sqrt(np.mean((self.y_ - mean) ** 2)))
        return CVReport(method=method, n=n, rmse_kg_s=rmse, coverage95=float(inside.mean()), std_residuals=z,
                        mean=mean, lo95=lo, hi95=hi, sd=sd)

    def describe(self, samples: str = "runs", quantity: str = "rate", unit: str = " kg/s") -> str:
        """One line on the fitted model; ``samples``, ``quantity`` and ``unit`` name what it was trained on
        (the ratio model of :mod:`bayescal.emulator.correction` is trained on pairs, of a unitless ratio)."""
        self._check()
        ls = ", ".join(f"{n} {l:.3g}" for n, l in zip(self.gp_names, self.length_scales_))
        exact = "".join(f" x {n}^{a:g}" for n, a in self.exact_powers.items())
        return (f"GP on {self.y_.size} {samples} ({self.output_} {quantity}{exact}): amplitude {self.amp_:.3g}, "
                f"length scales (unit box) {ls}; scatter between {samples} ~{self.noise_sd_kg_s:.3g}{unit}")

    # ---- persistence -----------------------------------------------------------------------------
    # A saved surrogate is JSON: the training data, box and fitted hyperparameters, from which loading
    # rebuilds the factorisation. No pickle, so the file does not depend on module paths or on the
    # scikit-learn version that fitted it.
    FORMAT = 1

    def to_dict(self) -> dict[str, Any]:
        self._check()
        return {"kind": "bayescal.RateSurrogate", "format": self.FORMAT, "bayescal_version": __version__,
                "training_hash": self.training_hash_, "names": self.names, "lows": self.lows.tolist(),
                "highs": self.highs.tolist(), "output": self.output, "output_used": self.output_, "nu": self.nu,
                "exact_powers": self.exact_powers, "length_scale_max": self.length_scale_max,
                "length_scale_min": self.length_scale_min,
                "n_restarts_optimizer": self.n_restarts_optimizer, "random_state": self.random_state,
                "X": self.X_.tolist(), "y": self.y_.tolist(),
                "groups": None if self.groups_ is None else self.groups_.tolist(),
                "known_variance": self.known_variance_.tolist(),
                "amplitude": self.amp_, "length_scales": self.length_scales_.tolist(), "noise_level": self.noise_,
                "y_mean": self.ymean_, "y_std": self.ystd_, "fit_warnings": list(self.fit_warnings_)}

    def to_json(self) -> str:
        """The surrogate file's text (:meth:`save`, :meth:`load`)."""
        import json

        return json.dumps(self.to_dict()) + "\n"

    def save(self, path: str | Path) -> None:
        """Write the surrogate file whole or not at all (:mod:`dem.atomic`)."""
        from dem import atomic

        atomic.write_text(path, self.to_json())

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RateSurrogate":
        sur = cls(d["lows"], d["highs"], d["names"], n_restarts_optimizer=d["n_restarts_optimizer"],
                  random_state=d["random_state"], output=d["output"], nu=d["nu"],
                  exact_powers=d.get("exact_powers"),  # absent in files written before exact powers
                  length_scale_max=d.get("length_scale_max", LENGTH_SCALE_BOUNDS[1]),  # and before the cap
                  length_scale_min=d.get("length_scale_min", LENGTH_SCALE_BOUNDS[0]))  # and before the floor
        sur.output_ = d["output_used"]
        sur.X_ = np.asarray(d["X"], dtype=float)
        sur.y_ = np.asarray(d["y"], dtype=float)
        sur.groups_ = None if d["groups"] is None else np.asarray(d["groups"])
        # absent in files written before known variances: none were given then
        sur.known_variance_ = np.asarray(d.get("known_variance") or np.zeros(sur.y_.size), dtype=float)
        sur.amp_, sur.noise_ = float(d["amplitude"]), float(d["noise_level"])
        sur.length_scales_ = np.asarray(d["length_scales"], dtype=float)
        sur.ymean_, sur.ystd_ = float(d["y_mean"]), float(d["y_std"])
        sur.training_hash_ = training_hash(sur.X_, sur.y_, sur.names)
        sur.fit_warnings_ = list(d["fit_warnings"])
        sur._factorise()
        return sur

    @classmethod
    def load(cls, path: str | Path, expected_hash: str | None = None) -> "RateSurrogate":
        import json

        path = Path(path)
        if not path.is_file():
            raise SurrogateError(f"surrogate file not found: {path}")
        try:
            d = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise SurrogateError(f"{path}: not a saved surrogate ({type(e).__name__}: {e}); refit it with "
                                 f"`bayescal fit`") from None
        if not isinstance(d, dict) or d.get("kind") != "bayescal.RateSurrogate":
            raise SurrogateError(f"{path}: not a saved bayescal surrogate")
        if d.get("format") != cls.FORMAT:
            raise SurrogateError(f"{path}: surrogate file format {d.get('format')!r}, this bayescal reads "
                                 f"{cls.FORMAT}; refit it with `bayescal fit`")
        try:
            sur = cls.from_dict(d)
        except (KeyError, TypeError, ValueError, np.linalg.LinAlgError) as e:
            raise SurrogateError(f"{path}: incomplete or inconsistent surrogate ({type(e).__name__}: {e})") from None
        if sur.training_hash_ != d["training_hash"]:
            raise SurrogateError(f"{path}: surrogate training data do not match their recorded hash")
        if expected_hash is not None and d["training_hash"] != expected_hash:
            raise SurrogateError(f"{path}: surrogate was trained on other data (hash {d['training_hash']} != "
                                 f"{expected_hash}); refit it")
        return sur
