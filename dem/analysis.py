"""Discharge-rate estimates from a mass-time record.

* Emptying silo (the paper's experiment): rate = minus the slope of an ordinary least-squares line
  through the mass left in the silo, over the samples whose discharged fraction of the initial mass lies
  in a window (default 20-80 %, away from the start-up transient and the final heap), or over a time
  window. Standard error of the slope from the residuals (textbook OLS, n - 2 degrees of freedom). A time
  window includes its edges: a sample within WINDOW_TOLERANCE_S of an edge is in it (a record at 0.15 s must not
  fall out because its time reads 0.15000000000000002).
  Over a discharged-fraction window the fit also records how straight the line is: ``late_over_early``, the
  rate over the window's second half over the rate over its first half (20-50 % and 50-80 % by default), the
  same OLS slope on each half; 1 for a straight line, below 1 when the rate falls as the silo empties.
* Steady (recirculating) silo: the cumulative outflow grows linearly after a transient. Its residuals are
  strongly correlated, so the OLS error would be far too small; the standard error comes from batch means
  instead (the window cut into `n_batches` equal parts, rate in each, std / sqrt(n_batches)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

WINDOW_TOLERANCE_S = 1e-9  # a time window's edges are this much wider: float round-off, far below any record period


@dataclass(frozen=True)
class RateFit:
    rate_kg_s: float
    stderr_kg_s: float
    t_start_s: float
    t_end_s: float
    n_points: int
    method: str
    late_over_early: float | None = None  # emptying over a fraction window: second half's rate / first half's


class RateFitError(ValueError):
    """Too few samples in the fit window."""


def _ols_slope(t: np.ndarray, m: np.ndarray) -> tuple[float, float]:
    t_mean = t.mean()
    sxx = float(((t - t_mean) ** 2).sum())
    slope = float(((t - t_mean) * (m - m.mean())).sum() / sxx)
    resid = m - (m.mean() + slope * (t - t_mean))
    dof = len(t) - 2
    stderr = math.sqrt(float((resid**2).sum()) / dof / sxx) if dof > 0 else math.inf
    return slope, stderr


def emptying_rate(times_s, mass_in_silo_kg, fraction_window=(0.2, 0.8), time_window_s=None,
                  min_points: int = 3, halves: bool = True) -> RateFit:
    """Rate of an emptying silo from mass left in it against time since opening; over a fraction window, with
    `halves`, also `late_over_early` (None if a half is too short)."""
    t = np.asarray(times_s, dtype=float)
    m = np.asarray(mass_in_silo_kg, dtype=float)
    if time_window_s is not None:
        sel = (t >= time_window_s[0] - WINDOW_TOLERANCE_S) & (t <= time_window_s[1] + WINDOW_TOLERANCE_S)
        what = f"time window {time_window_s[0]}-{time_window_s[1]} s"
    else:
        m0 = m[0]
        discharged = (m0 - m) / m0 if m0 > 0 else np.zeros_like(m)
        sel = (discharged >= fraction_window[0]) & (discharged <= fraction_window[1])
        what = f"discharged-fraction window {fraction_window[0]:.0%}-{fraction_window[1]:.0%}"
    if sel.sum() < min_points:
        raise RateFitError(
            f"only {int(sel.sum())} mass samples in the {what} (need {min_points}): "
            "raise discharge.max_time_s or discharge.record_hz")
    slope, stderr = _ols_slope(t[sel], m[sel])
    split = late_over_early(t, m, fraction_window, min_points) if halves and time_window_s is None else None
    return RateFit(-slope, stderr, float(t[sel][0]), float(t[sel][-1]), int(sel.sum()), "ols-emptying",
                   None if split is None else split[2])


def late_over_early(times_s, mass_in_silo_kg, fraction_window=(0.2, 0.8),
                    min_points: int = 3) -> tuple[float, float, float] | None:
    """(rate over the first half of the discharged-fraction window, over its second half, second / first) of
    an emptying silo, each the OLS slope of `emptying_rate`; None when a half has fewer than `min_points`
    samples or a rate that is not positive."""
    lo, hi = fraction_window
    mid = 0.5 * (lo + hi)
    try:
        first = emptying_rate(times_s, mass_in_silo_kg, (lo, mid), min_points=min_points, halves=False).rate_kg_s
        second = emptying_rate(times_s, mass_in_silo_kg, (mid, hi), min_points=min_points, halves=False).rate_kg_s
    except RateFitError:
        return None
    if not (first > 0 and second > 0):
        return None
    return first, second, second / first


def steady_rate(times_s, outflow_kg, transient_s: float, n_batches: int = 5, min_points: int = 10) -> RateFit:
    """Rate of a steady (recirculating) silo from the cumulative outflow after the transient."""
    t = np.asarray(times_s, dtype=float)
    q = np.asarray(outflow_kg, dtype=float)
    sel = t >= transient_s
    if sel.sum() < max(min_points, n_batches + 1):
        raise RateFitError(
            f"only {int(sel.sum())} outflow samples after the {transient_s} s transient: "
            "raise discharge.max_time_s or lower discharge.transient_s")
    t, q = t[sel], q[sel]
    slope, _ = _ols_slope(t, q)
    edges = np.linspace(t[0], t[-1], n_batches + 1)
    batch_rates = np.diff(np.interp(edges, t, q)) / np.diff(edges)
    stderr = float(batch_rates.std(ddof=1) / math.sqrt(n_batches))
    return RateFit(slope, stderr, float(t[0]), float(t[-1]), len(t), f"steady-batch-means-{n_batches}")
