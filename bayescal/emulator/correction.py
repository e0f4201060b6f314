"""Parameter-dependent multi-fidelity correction: f(theta) = W_fine(theta) / W_design(theta).

The constant correction of ``[correction]`` (one factor f +- s_f, measured around one parameter set) assumes
that the fine model (the paper's procedure, or finer grains) and the design model differ by the same factor
everywhere in the box. :class:`RatioCorrection` drops that assumption: it is the autoregressive two-level
model of Kennedy & O'Hagan (2000), W_fine(theta) = f(theta) W_design(theta) + noise, with the scale f(theta)
itself a Gaussian process (on log f, so f stays positive and the error is relative), trained on *paired* runs:
both fidelities at the same theta. Its latent uncertainty is what the likelihood adds at each theta, through
the same :func:`bayescal.inference.posterior.corrected_rate` as the constant factor (``predict`` returns the
factor and its relative sd, the two numbers the constant correction has).

``over`` restricts the GP to the parameters the ratio is expected to depend on; the factor is then constant
along the others. A handful of paired runs cannot learn four length scales: on the synthetic two-fidelity
simulator of the tests (ratio depending on the two frictions), 14 pairs cover the true ratio at 89-100 % of
held-out points with ``over = [mu0, mur]`` but at 49-96 % with all four parameters. Its length scales are
capped (:data:`RATIO_LENGTH_SCALE_MAX`) so that a direction the pairs barely span keeps a band.

From the experiment file: ``[correction] paired_runs = "pairs.csv"`` (and ``over``), read and checked by
:mod:`bayescal.experiment.paired_runs` when the experiment is loaded. :func:`correction_for` is the one place
an experiment's correction becomes the object the likelihood uses (the constant :class:`Correction` itself,
or a :class:`RatioCorrection` fitted on the pairs with fixed restarts and seed, so every command that rebuilds
it from the same pairs gets the same model); :func:`correction_record` is what the outputs record of it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from bayescal.emulator.surrogate import LENGTH_SCALE_BOUNDS, Z95, CVReport, RateSurrogate
from bayescal.errors import SurrogateError
from bayescal.experiment.paired_runs import min_refit_pairs

RATIO_RESTARTS = 4  # optimiser restarts of the ratio GP built from an experiment's paired runs
# Its largest length scale (unit box): a handful of pairs cannot show the ratio flat along a direction they
# barely span, so its band must keep growing there (RateSurrogate, length_scale_max)
RATIO_LENGTH_SCALE_MAX = 2.0
RATIO_SEED = 0  # its random_state: the same pairs give the same model in every command
# The held-out check holds when every pair refitted without it is within this many predictive sd (issue 27):
# wide enough that 4-8 honest pairs pass together (P(|z| > 2.5) = 1.2 % each), narrow enough that a pair the
# model has not learnt fails
HELD_OUT_Z_MAX = 2.5


@dataclass(frozen=True)
class FactorBy:
    """The constant factor along one parameter (``[correction.factor_by]``, hashable): the factor and its
    relative sd at increasing values ``at`` of ``parameter``."""

    parameter: str
    at: tuple
    factor: tuple
    sigma: tuple

    @classmethod
    def of(cls, table: Any) -> "FactorBy":
        return cls(table.parameter, tuple(map(float, table.at)), tuple(map(float, table.factor)),
                   tuple(map(float, table.sigma)))

    def as_dict(self) -> dict[str, Any]:
        """Its JSON form, as an output's correction record keeps it."""
        return {"parameter": self.parameter, "at": list(self.at), "factor": list(self.factor),
                "sigma": list(self.sigma)}


class RatioCorrection:
    """GP model of the fine-to-design rate ratio over the box ``[lows, highs]`` (see module doc)."""

    def __init__(self, lows: Any, highs: Any, names: list[str], over: list[str] | None = None,
                 n_restarts_optimizer: int = 4, random_state: int = 0, factor: float | None = 1.0,
                 factor_sigma: float | None = 0.0, factor_by: Any = None,
                 length_scale_min: float = LENGTH_SCALE_BOUNDS[0]):
        self.names = list(names)
        # a constant factor the ratio is multiplied by (the parts of the correction the pairs do not cover),
        # with its relative sd: f(theta) = factor r(theta), relative sd sqrt(s_r^2 + factor_sigma^2). Or, with
        # factor_by (a FactorBy: [correction.factor_by]), that factor and sd interpolated along one parameter
        self.factor_by = None if factor_by is None else FactorBy.of(factor_by)
        if factor_by is None:
            self.factor, self.factor_sigma = float(factor), float(factor_sigma)
        else:
            if factor_by.parameter not in self.names:
                raise SurrogateError(f"correction factor_by names {factor_by.parameter!r}, which is not a parameter "
                                     f"({', '.join(self.names)})")
            self.factor = self.factor_sigma = None
            self._by = self.names.index(factor_by.parameter)
        self.over = list(over) if over is not None else list(self.names)
        self.pairs = None  # the experiment's PairedRuns when built by correction_for (provenance)
        self._cv = None
        unknown = [n for n in self.over if n not in self.names]
        if unknown:
            raise SurrogateError(f"correction 'over' names {unknown[0]!r}, which is not a parameter "
                                 f"({', '.join(self.names)})")
        self._idx = np.array([self.names.index(n) for n in self.over], dtype=int)
        lows, highs = np.asarray(lows, dtype=float), np.asarray(highs, dtype=float)
        # the ratio is positive and its error relative: a log-output GP on it (RateSurrogate's own model)
        self.gp = RateSurrogate(lows[self._idx], highs[self._idx], self.over,
                                n_restarts_optimizer=n_restarts_optimizer, random_state=random_state, output="log",
                                length_scale_max=RATIO_LENGTH_SCALE_MAX, length_scale_min=length_scale_min)

    def fit(self, X: Any, design_rate_kg_s: Any, fine_rate_kg_s: Any, groups: Any = None,
            design_stderr_kg_s: Any = None, fine_stderr_kg_s: Any = None,
            min_pairs: int | None = None) -> "RatioCorrection":
        """Fit on paired runs: row i of ``X`` (physical units, all parameters) was run at both fidelities.

        With the two rates' standard errors (both or neither), the variance they give the log ratio,
        (se_fine / W_fine)^2 + (se_design / W_design)^2 (first-order propagation), is a fixed floor under
        each pair's noise (``RateSurrogate.fit(known_variance=...)``): with a handful of pairs the fitted
        white noise can otherwise collapse and leave the band narrower than the runs' own errors.
        ``min_pairs``: accept this few (a held-out refit, :func:`min_refit_pairs`; default the GP's own d + 2)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        w_design = np.asarray(design_rate_kg_s, dtype=float).ravel()
        w_fine = np.asarray(fine_rate_kg_s, dtype=float).ravel()
        if X.shape[0] != w_design.size or w_design.size != w_fine.size:
            raise SurrogateError(f"paired runs: {X.shape[0]} parameter rows, {w_design.size} design rates and "
                                 f"{w_fine.size} fine rates; every pair needs all three")
        if np.any(w_design <= 0) or np.any(w_fine <= 0):
            raise SurrogateError("paired runs: every rate must be > 0 (the ratio is modelled in log)")
        if (design_stderr_kg_s is None) != (fine_stderr_kg_s is None):
            raise SurrogateError("paired runs: give the standard errors of both rates, or of neither")
        known = None
        if design_stderr_kg_s is not None:
            se_d = np.asarray(design_stderr_kg_s, dtype=float).ravel()
            se_f = np.asarray(fine_stderr_kg_s, dtype=float).ravel()
            if se_d.size != w_design.size or se_f.size != w_fine.size:
                raise SurrogateError(f"paired runs: {w_design.size} pairs but {se_d.size} design and {se_f.size} "
                                     "fine standard errors; give one of each per pair")
            known = (se_f / w_fine) ** 2 + (se_d / w_design) ** 2
        self.gp.fit(X[:, self._idx], w_fine / w_design, groups=groups, known_variance=known, min_runs=min_pairs)
        self._cv = None
        return self

    def constant_at(self, X: Any) -> tuple[np.ndarray, np.ndarray]:
        """The constant part of f and its relative sd at each row: ``factor`` and ``factor_sigma``, or with
        ``factor_by`` both linear between its values (np.interp: the end values beyond them)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if self.factor_by is None:
            return np.full(X.shape[0], self.factor), np.full(X.shape[0], self.factor_sigma)
        c, x = self.factor_by, X[:, self._by]
        return np.interp(x, c.at, c.factor), np.interp(x, c.at, c.sigma)

    def predict(self, X: Any) -> tuple[np.ndarray, np.ndarray]:
        """The factor f(theta) = factor x r(theta) (r: mean of the log-normal ratio; ``factor`` at theta,
        :meth:`constant_at`) and its relative sd at each row, the ratio's latent sd and the factor's added in
        quadrature."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        mean, sd = self.gp.predict(X[:, self._idx], return_std=True)
        factor, factor_sd = self.constant_at(X)
        return factor * mean, np.hypot(sd / mean, factor_sd)

    def cross_validate(self) -> CVReport:
        """Held-out check of the ratio: each pair (or group of pairs) against the model *refitted without it*,
        every hyperparameter again (same kernel, bounds, restarts, seed and noise floor), so a held-out pair
        tells the model nothing. A leave-one-out at the hyperparameters fitted on all pairs does not hold out:
        with 4 pairs their length scales and amplitude already know where the outlier is (issue 27: p08 inside
        its band that way, z +9.8 refitted). A refit may use :func:`min_refit_pairs` pairs, one below the
        likelihood's model; a group that would leave fewer is not checked (nan). z is of the log ratio over
        the refit's predictive sd, its latent and white-noise parts and the held-out pair's own known
        variance; ``rmse_kg_s`` is of the ratio (no unit)."""
        if self._cv is None:
            self._cv = held_out_refit(self.gp)
        return self._cv

    def describe(self) -> str:
        return "fine/design ratio " + self.gp.describe(samples="pairs", quantity="ratio", unit="")


def held_out_refit(gp: RateSurrogate) -> CVReport:
    """Leave each group (default each run) of a fitted log-output ``gp`` out, refit a GP of its settings on the
    rest and predict the left-out rows (see :meth:`RatioCorrection.cross_validate`)."""
    n = gp.y_.size
    groups = np.arange(n) if gp.groups_ is None else gp.groups_
    need = min_refit_pairs(len(gp.gp_names))
    m, s = np.full(n, np.nan), np.full(n, np.nan)
    for g in np.unique(groups):
        out = groups == g
        if np.count_nonzero(~out) < need:
            continue
        refit = RateSurrogate(gp.lows, gp.highs, gp.names, n_restarts_optimizer=gp.n_restarts_optimizer,
                              random_state=gp.random_state, output="log", length_scale_max=gp.length_scale_max,
                              length_scale_min=gp.length_scale_min)
        refit.fit(gp.X_[~out], gp.y_[~out], known_variance=gp.known_variance_[~out], min_runs=need)
        mg, sg = refit.predict_transformed(gp.X_[out], include_noise=True)
        m[out], s[out] = mg, np.sqrt(sg**2 + gp.known_variance_[out])
    z = (np.log(gp.y_) - m) / s
    checked = np.isfinite(z)
    mean = np.exp(m + 0.5 * s * s)
    rmse = float(np.sqrt(np.mean((gp.y_[checked] - mean[checked]) ** 2))) if checked.any() else float("nan")
    return CVReport(method="held-out refit", n=int(checked.sum()), rmse_kg_s=rmse,
                    coverage95=float(np.mean(np.abs(z[checked]) <= Z95)) if checked.any() else float("nan"),
                    std_residuals=z, mean=mean, lo95=np.exp(m - Z95 * s), hi95=np.exp(m + Z95 * s),
                    sd=mean * np.sqrt(np.expm1(s * s)))


def held_out_holds(z: Any) -> bool:
    """The held-out verdict: every checked pair within |z| <= HELD_OUT_Z_MAX (issue 27's threshold)."""
    z = np.asarray(z, dtype=float)
    z = z[np.isfinite(z)]
    return bool(z.size) and bool(np.all(np.abs(z) <= HELD_OUT_Z_MAX))


def correction_for(experiment: Any) -> Any:
    """The correction the likelihood uses for ``experiment``: its constant ``[correction]`` (factor, sigma)
    as it is, or, with paired runs, the :class:`RatioCorrection` fitted on them (``over`` as configured,
    :data:`RATIO_RESTARTS` restarts, random_state :data:`RATIO_SEED`). Fitted once per distinct set of pairs
    and box (cached): the analyses that rebuild it from a posterior's stored experiment get the very model
    the fit used."""
    c = experiment.correction
    pairs = getattr(c, "paired", None)
    if pairs is None:
        return c
    by = None if getattr(c, "factor_by", None) is None else FactorBy.of(c.factor_by)
    floor = getattr(c, "ratio_length_scale_min", None)
    return _fitted_ratio(tuple(experiment.names), tuple(float(v) for v in experiment.lows),
                         tuple(float(v) for v in experiment.highs), None if c.over is None else tuple(c.over), pairs,
                         None if by is not None else float(c.factor), None if by is not None else float(c.sigma), by,
                         LENGTH_SCALE_BOUNDS[0] if floor is None else float(floor))


@functools.lru_cache(maxsize=16)
def _fitted_ratio(names: tuple, lows: tuple, highs: tuple, over: tuple | None, pairs: Any, factor: float | None,
                  factor_sigma: float | None, factor_by: Any, length_scale_min: float) -> RatioCorrection:
    rc = RatioCorrection(lows, highs, list(names), over=None if over is None else list(over),
                         n_restarts_optimizer=RATIO_RESTARTS, random_state=RATIO_SEED, factor=factor,
                         factor_sigma=factor_sigma, factor_by=factor_by, length_scale_min=length_scale_min)
    X, w_design, w_fine, groups = pairs.arrays()
    se_design, se_fine = pairs.stderr_arrays()
    try:
        rc.fit(X, w_design, w_fine, groups=groups, design_stderr_kg_s=se_design, fine_stderr_kg_s=se_fine)
    except SurrogateError as e:
        where = f"correction.paired_runs {pairs.file}" if pairs.file else "correction.pairs"
        raise SurrogateError(f"{where}: the ratio model cannot be fitted: {e}") from None
    rc.pairs = pairs
    return rc


def correction_record(correction: Any) -> dict[str, Any]:
    """What an output records of the correction it used (JSON-able): ``{"factor", "sigma"}`` for the
    constant one (as the outputs always had), or, for a ratio model, its description, ``over``, the pairs
    (their file and the sha256 of its bytes, when they came from one) and its held-out check."""
    if not hasattr(correction, "predict"):
        return {"factor": float(correction.factor), "sigma": float(correction.sigma)}
    cv = correction.cross_validate()
    d = cv.as_dict()
    pairs = getattr(correction, "pairs", None)
    by = correction.factor_by
    constant = ({"factor": correction.factor, "sigma": correction.factor_sigma} if by is None else
                {"factor_by": by.as_dict()})
    floor = correction.gp.length_scale_min
    constant.update({} if floor == LENGTH_SCALE_BOUNDS[0] else {"length_scale_min": floor})
    return {"kind": "ratio", "model": correction.describe(), "over": list(correction.over), **constant,
            "n_pairs": int(correction.gp.y_.size),
            "pairs_file": None if pairs is None else pairs.file,
            "pairs_sha256": None if pairs is None else pairs.sha256,
            "cross_validation": {"method": cv.method, "n": cv.n, "coverage95": d["coverage95"],
                                 "rmse_ratio": d["rmse_kg_s"], "std_residual_mean": d["std_residual_mean"],
                                 "std_residual_sd": d["std_residual_sd"],
                                 "z": [float(v) for v in cv.std_residuals], "z_max": HELD_OUT_Z_MAX,
                                 "min_refit_pairs": min_refit_pairs(len(correction.over)),
                                 "holds": held_out_holds(cv.std_residuals)}}


def correction_text(record: dict[str, Any]) -> str:
    """One line on a :func:`correction_record` (for logs, Markdown and the report)."""
    if record.get("kind") != "ratio":
        return f"factor {record['factor']:g} ± {100 * record['sigma']:.1f} % (relative)"
    cv = record["cross_validation"]
    src = (f"{record['pairs_file']}, sha256 {str(record['pairs_sha256'])[:12]}" if record.get("pairs_file")
           else "given inline")
    floor = f", its length scales >= {record['length_scale_min']:g} (unit box)" if record.get("length_scale_min") else ""
    const = (f" times {factor_by_text(record['factor_by'])}" if record.get("factor_by") else
             "" if record.get("factor", 1.0) == 1.0 and record.get("sigma", 0.0) == 0.0 else
             f" times factor {record['factor']:g} ± {100 * record['sigma']:.1f} %")
    return (f"parameter-dependent factor f(theta) over {', '.join(record['over'])} from {record['n_pairs']} paired "
            f"runs ({src}){const}: {record['model']}{floor}; {cv['method']} check: {100 * cv['coverage95']:.0f} % of the "
            f"held-out pairs inside the 95 % band, RMSE {cv['rmse_ratio']:.3g} (ratio)"
            + ("" if "holds" not in cv else f"; {'holds' if cv['holds'] else 'FAILS'} (|z| <= {cv['z_max']:g} at "
               f"every pair, largest {max(abs(z) for z in cv['z']):.2f})"))


def factor_by_text(by: dict) -> str:
    """A factor curve (a record's ``factor_by``) in one clause: its values, linear in between."""
    points = ", ".join(f"{f:g} ± {100 * sd:.1f} % at {by['parameter']} {a:g}"
                       for a, f, sd in zip(by["at"], by["factor"], by["sigma"]))
    return f"a factor by {by['parameter']} ({points}; linear between, the end values beyond)"
