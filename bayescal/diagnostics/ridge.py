"""The shape of a posterior: which parameter combinations the measurement fixes and which it leaves open.

A single measured rate constrains one combination of the parameters; the others are left to the prior. In
this problem that shows as a ridge: density and friction trade off along a curve of constant rate. Three
views of it:

* :func:`correlations`: Pearson (and Spearman rank) correlation matrices of the posterior draws;
* :func:`principal_axes`: eigen-decomposition of the covariance of the draws scaled to the unit box,
  ``u = (theta - low) / (high - low)``. The eigenvectors are the principal directions; ``sqrt`` of the
  eigenvalues their posterior standard deviations (in box widths). Each is compared with the prior's sd along
  the same direction (``1 / sqrt(12) = 0.289`` for a uniform box, else from prior draws): a ratio near 1 is a
  direction the measurement leaves open (a long axis), a ratio well below 1 one it determines (a short axis);
* :func:`conditional_spread`: how much of one parameter's posterior width comes from another's: its sd at
  fixed values of the other (binned draws, local linear fit in each bin) against its marginal sd, e.g.
  "rho is determined given mu0 to +-X; its marginal +-Y is mostly the mu0 prior box projected through the
  ridge";
* :func:`interval_at_given`: its median and 90 % interval among the draws nearest two values of the other
  (the partner's 20 and 80 % quantiles), so "determined only given mu0" comes with where it lies at each;
* :func:`profile_curve`: the curve "the y that gives the measured rate, as a function of x" with the other
  parameters held fixed (e.g. at the posterior median), and its band: the y where the measured-minus-model
  residual is within ``k`` combined standard deviations, ``|y_meas - m| <= k sqrt(sigma_meas^2 + s_model^2)``.
  Where no y in the box reaches the measured rate (or its band) the curve says so instead of extrapolating.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bayescal.errors import BayescalError
from bayescal.experiment.observables import RATE

UNIFORM_SD_UNIT = 1.0 / math.sqrt(12.0)  # sd of U(0, 1): the uniform prior's sd along any unit-box direction


def _draws(draws: Any, d: int | None = None) -> np.ndarray:
    X = np.asarray(draws, dtype=float)
    if X.ndim != 2 or X.shape[0] < 3:
        raise BayescalError(f"ridge: draws must be an (n >= 3, d) array, got shape {X.shape}")
    if d is not None and X.shape[1] != d:
        raise BayescalError(f"ridge: draws have {X.shape[1]} columns for {d} parameters")
    if not np.all(np.isfinite(X)):
        raise BayescalError("ridge: draws contain NaN or inf")
    return X


def correlations(draws: Any, names: list[str]) -> dict[str, Any]:
    """Pearson and Spearman correlation matrices of the draws (n, d), as nested lists, plus the pairs ranked
    by |Pearson r|. A parameter that does not vary in the draws gets NaN rows."""
    from scipy.stats import rankdata

    X = _draws(draws, len(names))

    def corr(A: np.ndarray) -> np.ndarray:
        sd = A.std(axis=0)
        Z = np.where(sd > 0, (A - A.mean(axis=0)) / np.where(sd > 0, sd, 1.0), np.nan)
        C = (Z.T @ Z) / A.shape[0]
        np.fill_diagonal(C, np.where(sd > 0, 1.0, np.nan))
        return C

    P = corr(X)
    S = corr(np.column_stack([rankdata(X[:, j]) for j in range(X.shape[1])]))
    d = len(names)
    pairs = [{"x": names[i], "y": names[j], "pearson": float(P[i, j]), "spearman": float(S[i, j])}
             for i in range(d) for j in range(i + 1, d)]
    pairs.sort(key=lambda p: -abs(p["pearson"]) if np.isfinite(p["pearson"]) else 0.0)
    return {"names": list(names), "pearson": P.tolist(), "spearman": S.tolist(), "pairs_by_abs_pearson": pairs}


@dataclass
class PrincipalAxes:
    """Principal directions of the posterior in the unit box, longest first.

    ``vectors[:, k]`` is axis k (unit length, in unit-box coordinates; sign fixed so that its largest
    component is positive); ``sd_unit[k]`` the posterior sd along it (box widths); ``prior_sd_unit[k]`` the
    prior's sd along the same direction; ``ratio[k] = sd_unit[k] / prior_sd_unit[k]``.
    """

    names: list[str]
    eigenvalues: np.ndarray  # posterior variance along each axis, unit box^2, descending
    vectors: np.ndarray  # (d, d), columns are axes
    prior_sd_unit: np.ndarray
    n_draws: int
    cov_unit: np.ndarray  # posterior covariance of u (d, d)
    prior_cov_unit: np.ndarray  # prior covariance of u (I / 12 for a uniform box)

    @property
    def sd_unit(self) -> np.ndarray:
        return np.sqrt(np.clip(self.eigenvalues, 0.0, None))

    @property
    def ratio(self) -> np.ndarray:
        return self.sd_unit / self.prior_sd_unit

    def groups(self, rel_tol: float = 0.15) -> list[list[int]]:
        """Runs of consecutive axes whose sd differ by less than ``rel_tol`` (relative): within such a group
        the posterior is nearly round, so the individual directions are arbitrary and only the subspace
        they span means something."""
        sd = self.sd_unit
        out: list[list[int]] = [[0]]
        for k in range(1, sd.size):
            a, b = sd[out[-1][-1]], sd[k]
            if abs(a - b) <= rel_tol * max(a, b, 1e-300):
                out[-1].append(k)
            else:
                out.append([k])
        return out

    def parameter_constraints(self) -> dict[str, dict[str, float]]:
        """Per parameter, in box widths: posterior marginal sd, the prior's, their ratio; and the conditional
        sd given all the other parameters (``1 / sqrt((C^-1)_ii)``) over the prior's. A small conditional
        but large marginal ratio is a parameter tied to others along a ridge: it would be determined if they
        were known."""
        C = self.cov_unit
        marg = np.sqrt(np.clip(np.diag(C), 0.0, None))
        prior = np.sqrt(np.clip(np.diag(self.prior_cov_unit), 1e-300, None))
        try:
            prec = np.linalg.inv(C)
            cond = 1.0 / np.sqrt(np.clip(np.diag(prec), 1e-300, None))
        except np.linalg.LinAlgError:
            cond = np.full(len(self.names), np.nan)
        return {n: {"marginal_sd_unit": float(marg[i]), "prior_sd_unit": float(prior[i]),
                    "marginal_sd_ratio": float(marg[i] / prior[i]), "conditional_sd_unit": float(cond[i]),
                    "conditional_sd_ratio": float(cond[i] / prior[i])} for i, n in enumerate(self.names)}

    def composition(self, k: int, min_weight: float = 0.1) -> str:
        """Axis k as text, e.g. ``+0.97 rho - 0.24 mu0`` (components with |weight| >= min_weight, largest
        first; weights of unit-box coordinates)."""
        v = self.vectors[:, k]
        idx = [i for i in np.argsort(-np.abs(v)) if abs(v[i]) >= min_weight] or [int(np.argmax(np.abs(v)))]
        parts = []
        for n, i in enumerate(idx):
            w = v[i]
            sign = ("-" if w < 0 else "") if n == 0 else (" - " if w < 0 else " + ")
            parts.append(f"{sign}{abs(w):.2f} {self.names[i]}")
        return "".join(parts)

    def as_dict(self) -> dict[str, Any]:
        axes = []
        for k in range(len(self.names)):
            axes.append({"axis": k, "posterior_sd_unit": float(self.sd_unit[k]),
                         "prior_sd_unit": float(self.prior_sd_unit[k]), "sd_ratio": float(self.ratio[k]),
                         "eigenvalue_unit2": float(self.eigenvalues[k]),
                         "vector": {n: float(self.vectors[i, k]) for i, n in enumerate(self.names)},
                         "composition": self.composition(k)})
        groups = [g for g in self.groups() if len(g) > 1]
        return {"names": list(self.names), "coordinates": "u = (theta - low) / (high - low)", "n_draws": self.n_draws,
                "axes_longest_first": axes, "near_degenerate_axis_groups": groups,
                "parameters": self.parameter_constraints()}


def principal_axes(draws: Any, lows: Any, highs: Any, names: list[str], prior_draws: Any = None) -> PrincipalAxes:
    """Eigen-decomposition of the covariance of ``(draws - lows) / (highs - lows)``.

    ``prior_draws`` (optional, same layout) gives the prior's sd along each axis; without it the prior is
    taken as uniform over the box (sd ``1/sqrt(12)`` along every direction, since its covariance is
    ``I / 12``).
    """
    lows = np.asarray(lows, dtype=float)
    highs = np.asarray(highs, dtype=float)
    X = _draws(draws, len(names))
    if lows.shape != (len(names),) or highs.shape != (len(names),) or np.any(highs <= lows):
        raise BayescalError("ridge: lows / highs must give one box edge per parameter with high > low")
    U = (X - lows) / (highs - lows)
    C = np.atleast_2d(np.cov(U, rowvar=False))
    w, V = np.linalg.eigh(C)
    order = np.argsort(-w, kind="stable")
    w, V = w[order], V[:, order]
    for k in range(V.shape[1]):  # deterministic signs
        if V[np.argmax(np.abs(V[:, k])), k] < 0:
            V[:, k] = -V[:, k]
    if prior_draws is not None:
        Up = (_draws(prior_draws, len(names)) - lows) / (highs - lows)
        Cp = np.atleast_2d(np.cov(Up, rowvar=False))
    else:
        Cp = np.eye(len(names)) * UNIFORM_SD_UNIT ** 2
    prior_sd = np.sqrt(np.clip(np.einsum("ik,ij,jk->k", V, Cp, V), 1e-300, None))
    return PrincipalAxes(names=list(names), eigenvalues=np.clip(w, 0.0, None), vectors=V, prior_sd_unit=prior_sd,
                         n_draws=int(X.shape[0]), cov_unit=C, prior_cov_unit=Cp)


# ---- width at fixed partner --------------------------------------------------------------------------
@dataclass
class ConditionalSpread:
    """The spread of ``name`` at fixed ``given`` from posterior draws (physical units).

    ``conditional_sd = sqrt(E[Var(x | given)])``: the draws are cut into ``n_bins`` equal-count bins of
    ``given``; in each, x is fitted by a straight line in ``given`` and the residual variance taken (so the
    ridge's slope across a bin does not count as spread); the variances are averaged with the bins' counts as
    weights. ``gaussian_sd = marginal_sd sqrt(1 - r^2)`` is the same under a bivariate normal approximation
    (a straight ridge). ``share_from_given = 1 - conditional_sd^2 / marginal_sd^2`` is the share of x's
    posterior variance that comes from where ``given`` lies (``Var(E[x | given]) / Var(x)``); ``mean_range``
    the lowest and highest bin mean of x, i.e. how far the ridge carries x as ``given`` spans its posterior.
    ``prior_sd`` (when given) turns the sds into ratios comparable with the verdict's thresholds.
    """

    name: str
    given: str
    marginal_sd: float
    conditional_sd: float
    gaussian_sd: float
    share_from_given: float
    correlation: float
    mean_range: tuple[float, float]
    n_bins: int
    n_draws: int
    prior_sd: float | None = None

    def as_dict(self) -> dict[str, Any]:
        out = {"name": self.name, "given": self.given, "marginal_sd": self.marginal_sd,
               "conditional_sd": self.conditional_sd, "gaussian_conditional_sd": self.gaussian_sd,
               "share_of_variance_from_given": self.share_from_given, "correlation": self.correlation,
               "conditional_mean_range": list(self.mean_range), "n_bins": self.n_bins, "n_draws": self.n_draws,
               "method": "draws in n_bins equal-count bins of `given`; per bin the residual variance of a straight-"
                         "line fit of `name` on `given`; count-weighted mean; sqrt"}
        if self.prior_sd:
            out |= {"prior_sd": self.prior_sd, "marginal_sd_ratio": self.marginal_sd / self.prior_sd,
                    "conditional_sd_ratio": self.conditional_sd / self.prior_sd}
        return out


def conditional_spread(draws: Any, names: list[str], name: str, given: str, *, n_bins: int = 20,
                       prior_sd: float | None = None) -> ConditionalSpread:
    """:class:`ConditionalSpread` of ``name`` given ``given`` from the draws (n, d)."""
    names = list(names)
    X = _draws(draws, len(names))
    if name not in names or given not in names or name == given:
        raise BayescalError(f"conditional spread: need two different known parameters, got {name!r}, {given!r}")
    x, g = X[:, names.index(name)], X[:, names.index(given)]
    n = x.size
    nb = int(max(1, min(int(n_bins), n // 10)))
    order = np.argsort(g, kind="stable")
    var, w, means = [], [], []
    for idx in np.array_split(order, nb):
        xb, gb = x[idx], g[idx]
        if idx.size < 3:
            continue
        if np.ptp(gb) > 0:
            A = np.column_stack([np.ones(idx.size), gb - gb.mean()])
            coef, *_ = np.linalg.lstsq(A, xb, rcond=None)
            res = xb - A @ coef
            var.append(float(res @ res) / (idx.size - 2))
        else:
            var.append(float(np.var(xb, ddof=1)))
        w.append(idx.size)
        means.append(float(xb.mean()))
    marg = float(np.std(x, ddof=1))
    cond = float(math.sqrt(np.average(var, weights=w))) if var else float("nan")
    sx, sg = np.std(x), np.std(g)
    r = float(np.mean((x - x.mean()) * (g - g.mean())) / (sx * sg)) if sx > 0 and sg > 0 else float("nan")
    gauss = marg * math.sqrt(max(0.0, 1.0 - r * r)) if math.isfinite(r) else float("nan")
    share = 1.0 - (cond / marg) ** 2 if marg > 0 and math.isfinite(cond) else float("nan")
    return ConditionalSpread(name=name, given=given, marginal_sd=marg, conditional_sd=cond, gaussian_sd=gauss,
                             share_from_given=float(share), correlation=r,
                             mean_range=(min(means), max(means)) if means else (float("nan"), float("nan")),
                             n_bins=len(w), n_draws=int(n), prior_sd=None if prior_sd is None else float(prior_sd))


GIVEN_QUANTILES = (0.2, 0.8)  # the two values of the partner at which interval_at_given reads a parameter


def _round2(v: float) -> float:
    """``v`` to two significant digits (the value as it is printed, and selected by)."""
    return float(f"{v:.2g}") if v != 0 and math.isfinite(v) else float(v)


def interval_at_given(draws: Any, names: list[str], name: str, given: str, *,
                      quantiles: tuple[float, ...] = GIVEN_QUANTILES,
                      n_near: int | None = None) -> list[dict[str, Any]]:
    """``name``'s posterior at fixed values of ``given``, from the draws (n, d): for each of ``quantiles`` of
    ``given``'s draws, rounded to two significant digits, the ``n_near`` draws whose ``given`` lies nearest
    (default one twentieth of the draws, :func:`conditional_spread`'s bin) and ``name``'s median and central 90 %
    among them, with the range of ``given`` they span. Where the width of ``name`` is mostly ``given``'s
    spread, the two intervals say where it lies once ``given`` is known (e.g. ρ at μ0 0.2 and at μ0 0.65)."""
    names = list(names)
    X = _draws(draws, len(names))
    if name not in names or given not in names or name == given:
        raise BayescalError(f"interval at given: need two different known parameters, got {name!r}, {given!r}")
    x, g = X[:, names.index(name)], X[:, names.index(given)]
    k = int(min(g.size, max(10, g.size // 20 if n_near is None else int(n_near))))
    out = []
    for q in quantiles:
        value = _round2(float(np.quantile(g, q)))
        near = np.argsort(np.abs(g - value), kind="stable")[:k]
        lo, med, hi = (float(v) for v in np.quantile(x[near], [0.05, 0.5, 0.95]))
        out.append({"given_quantile": float(q), "given_value": value,
                    "given_range": [float(g[near].min()), float(g[near].max())], "n_draws": k,
                    "median": med, "posterior_90": [lo, hi]})
    return out


# ---- profile curves ------------------------------------------------------------------------------
@dataclass
class ProfileCurve:
    """y(x) that reproduces the measured rate, others fixed; NaN where the box holds no such y.

    ``status[i]``: ``"solution"`` (the model reaches the measured rate inside the box), ``"band only"`` (it
    does not, but comes within the band), ``"none"`` (no y in the box is within the band). ``y_lo`` /
    ``y_hi`` are the lowest / highest y inside the band (NaN for "none"); ``lo_at_edge`` / ``hi_at_edge``
    flag a band that is cut by the box, i.e. the data would allow values beyond it. ``band_gaps[i]`` is true
    where the in-band y do not form one interval (then [y_lo, y_hi] is its hull). ``quantity_label`` names
    the measured quantity in :meth:`summary` ("rate"; "heap angle" for a heap experiment, whose ``*_kg_s``
    numbers are in deg: :class:`bayescal.experiment.spec.Measurement`).
    """

    x_name: str
    y_name: str
    x: np.ndarray
    y: np.ndarray  # solution (NaN where none); nearest root to y_ref where several
    y_lo: np.ndarray
    y_hi: np.ndarray
    status: list[str]
    n_roots: np.ndarray
    lo_at_edge: np.ndarray
    hi_at_edge: np.ndarray
    band_gaps: np.ndarray
    y_box: tuple[float, float]
    fixed: dict[str, float]
    measured_kg_s: float
    sigma_meas_kg_s: float
    k: float
    extra: dict = field(default_factory=dict)
    quantity_label: str = RATE

    @property
    def has_solution(self) -> np.ndarray:
        return np.array([s == "solution" for s in self.status])

    @property
    def in_band(self) -> np.ndarray:
        return np.array([s != "none" for s in self.status])

    def x_range_with_solution(self) -> tuple[float, float] | None:
        ok = self.has_solution
        return (float(self.x[ok].min()), float(self.x[ok].max())) if ok.any() else None

    def x_range_in_band(self) -> tuple[float, float] | None:
        ok = self.in_band
        return (float(self.x[ok].min()), float(self.x[ok].max())) if ok.any() else None

    def summary(self) -> str:
        xs = self.x_range_with_solution()
        xb = self.x_range_in_band()
        if xb is None:
            return (f"{self.y_name}({self.x_name}): no solution in the box: no {self.y_name} in "
                    f"[{self.y_box[0]:.4g}, {self.y_box[1]:.4g}] brings the model within {self.k:g} sd of the "
                    f"measured {self.quantity_label} at any {self.x_name} (others fixed at {self._fixed_text()})")
        txt = f"{self.y_name}({self.x_name}): "
        if xs is not None:
            ok = self.has_solution
            where = f"= {xs[0]:.4g}" if xs[0] == xs[1] else f"in [{xs[0]:.4g}, {xs[1]:.4g}]"
            txt += (f"the measured {self.quantity_label} is reached for {self.x_name} {where} "
                    f"({self.y_name} from {np.nanmin(self.y[ok]):.3g} to {np.nanmax(self.y[ok]):.3g})")
        else:
            txt += f"the measured {self.quantity_label} itself is not reached in the box"
        txt += f"; within {self.k:g} sd for {self.x_name} in [{xb[0]:.4g}, {xb[1]:.4g}]"
        full = self.in_band & self.lo_at_edge & self.hi_at_edge
        if full.any():
            txt += (f"; at {int(full.sum())} of {int(self.in_band.sum())} such grid points every {self.y_name} in "
                    f"the box is inside the band")
        if (~self.in_band).any():
            txt += f"; no solution in the box at {int((~self.in_band).sum())} of {self.x.size} grid points"
        return txt

    def _fixed_text(self) -> str:
        return ", ".join(f"{n} = {v:.4g}" for n, v in self.fixed.items()) or "nothing else"

    def as_dict(self) -> dict[str, Any]:
        def f(a: np.ndarray) -> list:
            return [None if not np.isfinite(v) else float(v) for v in a]

        return {"x_name": self.x_name, "y_name": self.y_name, "x": f(self.x), "y": f(self.y), "y_lo": f(self.y_lo),
                "y_hi": f(self.y_hi), "status": list(self.status), "n_roots": [int(n) for n in self.n_roots],
                "lo_at_box_edge": [bool(b) for b in self.lo_at_edge],
                "hi_at_box_edge": [bool(b) for b in self.hi_at_edge],
                "band_has_gaps": [bool(b) for b in self.band_gaps], "y_box": list(self.y_box), "fixed": self.fixed,
                "measured_kg_s": self.measured_kg_s, "sigma_meas_kg_s": self.sigma_meas_kg_s, "k_sd": self.k,
                "band_rule": "|measured - model| <= k * sqrt(sigma_meas^2 + sigma_model^2)",
                "x_range_with_solution": self.x_range_with_solution(), "x_range_in_band": self.x_range_in_band(),
                "summary": self.summary(), **self.extra}


def _crossings(g: np.ndarray) -> np.ndarray:
    """Indices i with a sign change (or an exact zero at i) between g[i] and g[i + 1]."""
    s = np.sign(g)
    return np.flatnonzero((s[:-1] * s[1:] < 0) | ((s[:-1] == 0) & (s[1:] != 0)))


def _refine(fun: Callable[[float], float], a: float, b: float, ga: float, gb: float) -> float:
    from scipy.optimize import brentq

    if ga == 0.0:
        return a
    if gb == 0.0:
        return b
    try:
        return float(brentq(fun, a, b, xtol=1e-12 * max(1.0, abs(a), abs(b)), maxiter=100))
    except ValueError:  # not bracketed after all (noise at rounding level): linear interpolation
        return float(a - ga * (b - a) / (gb - ga))


def profile_curve(rate_fn: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], lows: Any, highs: Any,
                  names: list[str], x_name: str, y_name: str, fixed: Any, measured_kg_s: float,
                  sigma_meas_kg_s: float, *, x: Any = None, n_x: int = 41, n_y: int = 401, k: float = 2.0,
                  y_ref: float | None = None, quantity_label: str = RATE) -> ProfileCurve:
    """Solve ``rate(x, y, others = fixed) = measured`` for y on a grid of x, with the band
    ``|measured - rate| <= k sqrt(sigma_meas^2 + sd^2)``.

    ``rate_fn(theta) -> (mean, sd)`` takes rows of physical parameters (n, d) in ``names`` order and returns
    the model rate and its model sd (kg/s; sd may be zeros); e.g. ``PosteriorModel.rate``. ``fixed`` (d,)
    holds the values of the other parameters (its x / y entries are ignored). ``x`` is the grid of x values
    (default ``n_x`` points over the box). y is scanned on ``n_y`` points over its box and every sign change
    of the residual (root) or of the band criterion (band edge) is refined with Brent's method, so the answer
    is exact to rounding for a smooth model, not to the scan step; several roots are counted, and the one
    nearest ``y_ref`` (default ``fixed[y]``) is reported. ``quantity_label``: what the model gives, for the
    curve's summary (a measured quantity other than the rate works the same, in its own unit).
    """
    names = list(names)
    if x_name not in names or y_name not in names:
        raise BayescalError(f"profile: unknown parameter {x_name if x_name not in names else y_name!r} "
                            f"(known: {', '.join(names)})")
    if x_name == y_name:
        raise BayescalError("profile: x and y must be different parameters")
    lows = np.asarray(lows, dtype=float)
    highs = np.asarray(highs, dtype=float)
    ix, iy = names.index(x_name), names.index(y_name)
    fixed = np.asarray(fixed, dtype=float).copy()
    if fixed.shape != (len(names),):
        raise BayescalError(f"profile: fixed must hold {len(names)} values")
    if not (sigma_meas_kg_s >= 0 and k > 0):
        raise BayescalError("profile: sigma_meas_kg_s must be >= 0 and k > 0")
    xs = np.linspace(lows[ix], highs[ix], int(n_x)) if x is None else np.atleast_1d(np.asarray(x, dtype=float))
    ylo, yhi = float(lows[iy]), float(highs[iy])
    ygrid = np.linspace(ylo, yhi, int(n_y))
    yref = float(fixed[iy] if y_ref is None else y_ref)
    meas, sig2 = float(measured_kg_s), float(sigma_meas_kg_s) ** 2

    def rows(xv: float, yv: np.ndarray) -> np.ndarray:
        T = np.tile(fixed, (np.size(yv), 1))
        T[:, ix] = xv
        T[:, iy] = yv
        return T

    def resid(xv: float, yv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, s = rate_fn(rows(xv, np.atleast_1d(yv)))
        m, s = np.asarray(m, dtype=float), np.asarray(s, dtype=float)
        return meas - m, np.sqrt(sig2 + s * s)

    n = xs.size
    y_sol = np.full(n, np.nan)
    y_lo = np.full(n, np.nan)
    y_hi = np.full(n, np.nan)
    nroots = np.zeros(n, dtype=int)
    lo_edge = np.zeros(n, dtype=bool)
    hi_edge = np.zeros(n, dtype=bool)
    gaps = np.zeros(n, dtype=bool)
    status: list[str] = []
    for i, xv in enumerate(xs):
        r, tot = resid(xv, ygrid)
        # roots of the residual
        roots = []
        if r[0] == 0.0:
            roots.append(ygrid[0])
        def rfun(t: float, xv: float = xv) -> float:
            return float(resid(xv, np.array([t]))[0][0])

        for j in _crossings(r):
            roots.append(_refine(rfun, ygrid[j], ygrid[j + 1], r[j], r[j + 1]))
        if r[-1] == 0.0 and (not roots or roots[-1] != ygrid[-1]):
            roots.append(ygrid[-1])
        roots = sorted(set(roots))
        nroots[i] = len(roots)
        if roots:
            y_sol[i] = min(roots, key=lambda t: abs(t - yref))
        # band: g = k tot - |r| >= 0
        g = k * tot - np.abs(r)
        inside = g >= 0
        if not inside.any():
            status.append("solution" if roots else "none")  # a root is always in the band; guard anyway
            if roots:
                y_lo[i] = y_hi[i] = y_sol[i]
            continue

        def gfun(t: float, xv: float = xv) -> float:
            rr, tt = resid(xv, np.array([t]))
            return float(k * tt[0] - abs(rr[0]))

        edges = [_refine(gfun, ygrid[j], ygrid[j + 1], g[j], g[j + 1]) for j in _crossings(g)]
        first, last = int(np.argmax(inside)), int(len(inside) - 1 - np.argmax(inside[::-1]))
        lo_edge[i] = bool(inside[0])
        hi_edge[i] = bool(inside[-1])
        y_lo[i] = ylo if inside[0] else min([e for e in edges if e <= ygrid[first]], default=ygrid[first])
        y_hi[i] = yhi if inside[-1] else max([e for e in edges if e >= ygrid[last]], default=ygrid[last])
        gaps[i] = bool(np.any(~inside[first : last + 1]))
        status.append("solution" if roots else "band only")
    fixed_others = {names[j]: float(fixed[j]) for j in range(len(names)) if j not in (ix, iy)}
    return ProfileCurve(x_name=x_name, y_name=y_name, x=xs, y=y_sol, y_lo=y_lo, y_hi=y_hi, status=status,
                        n_roots=nroots, lo_at_edge=lo_edge, hi_at_edge=hi_edge, band_gaps=gaps, y_box=(ylo, yhi),
                        fixed=fixed_others, measured_kg_s=meas, sigma_meas_kg_s=float(sigma_meas_kg_s), k=float(k),
                        quantity_label=quantity_label)
