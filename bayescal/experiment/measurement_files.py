"""The measured rate from load-cell records: ``[measurement] files = ["a.csv", ...]``.

Each CSV is one repeat of the discharge: two columns, time and mass, with a header naming them and their
units (``time_s,mass_kg`` or ``time_ms,mass_g``; the suffixes s/ms and kg/g are recognised; a bare
``time,mass`` header takes the units from the config's ``time_unit`` / ``mass_unit``). Blank lines and lines
starting with ``#`` are skipped. The mass may be the mass left in the silo (falling) or the discharged mass on
a scale (rising): the rate of one repeat is the magnitude of the slope of an ordinary least-squares line of
mass against time (:func:`dem.analysis.emptying_rate`, the fit used for the DEM's emptying silo) over a
window: by default the samples between 20 % and 80 % of the record's mass change (first to last sample,
``fit_fraction = [0.2, 0.8]``), or ``fit_time_s = [t0, t1]``.

The measured rate is the mean over the n >= 2 repeats, its standard uncertainty the standard error of the
mean s / sqrt(n) (``sigma_is = "mean"``); the t-based 95 % half-width t_{0.975, n-1} s / sqrt(n) is kept
alongside. Every problem with a file is one line naming the file.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bayescal.errors import ExperimentConfigError

TIME_UNITS = {"s": 1.0, "ms": 1e-3}
MASS_UNITS = {"kg": 1.0, "g": 1e-3}
_TIME_COL = re.compile(r"^time(?:_(?P<unit>[a-z]+))?$")
_MASS_COL = re.compile(r"^mass(?:_[a-z_]*?)??(?:_(?P<unit>[a-z]+))?$")


@dataclass(frozen=True, eq=False)
class RepeatFit:
    """One repeat's record (SI units) and its OLS fit."""
    path: str
    time_s: np.ndarray
    mass_kg: np.ndarray
    rate_kg_s: float          # |slope|
    slope_kg_s: float         # signed slope of mass against time
    intercept_kg: float       # the fitted line is intercept + slope * t
    stderr_kg_s: float        # OLS standard error of the slope
    t_start_s: float
    t_end_s: float
    n_points: int
    window: str               # the window as documented, e.g. "20%-80% of the mass change"


@dataclass(frozen=True, eq=False)
class FileMeasurement:
    fits: tuple[RepeatFit, ...]
    rate_kg_s: float          # mean over repeats
    sd_kg_s: float            # sd of one repeat (ddof = 1)
    sem_kg_s: float           # s / sqrt(n)
    ci95_halfwidth_kg_s: float  # t_{0.975, n-1} s / sqrt(n)

    @property
    def repeat_rates_kg_s(self) -> tuple[float, ...]:
        return tuple(f.rate_kg_s for f in self.fits)


def _ferr(where: str, path: str, msg: str) -> ExperimentConfigError:
    return ExperimentConfigError(f"{where}: {path}: {msg}")


def _unit(found: str | None, given: str | None, table: dict[str, float], what: str, where: str,
          path: str) -> float:
    if found is not None and found not in table:
        raise _ferr(where, path, f"unknown {what} unit {found!r} in the header (known: {', '.join(table)})")
    if found is not None and given is not None and found != given:
        raise _ferr(where, path, f"header says {what} in {found!r} but {what}_unit = {given!r}")
    u = found or given
    if u is None:
        raise _ferr(where, path, f"no {what} unit: name the column {what}_{'/'.join(table)} or set {what}_unit")
    return table[u]


def read_record(path: str | Path, time_unit: str | None = None, mass_unit: str | None = None,
                where: str = "measurement.files", label: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Time [s] and mass [kg] of one load-cell CSV. ``label`` is how the file is named in errors."""
    p = Path(path)
    name = label or str(path)
    if not p.is_file():
        raise _ferr(where, name, f"{p} is a folder, not a CSV file" if p.is_dir() else f"file not found ({p})")
    try:
        text = p.read_text(encoding="utf-8-sig")  # a byte-order mark (spreadsheet exports) is dropped
    except (OSError, UnicodeDecodeError) as e:
        raise _ferr(where, name, f"cannot read: {e}") from None
    rows = [(i + 1, ln.strip()) for i, ln in enumerate(text.splitlines())]
    rows = [(i, ln) for i, ln in rows if ln and not ln.startswith("#")]
    if not rows:
        raise _ferr(where, name, "empty file (a header time_s,mass_kg and data rows are required)")
    hline, header = rows[0]
    cols = [c.strip().lower() for c in header.split(",")]
    mt = _TIME_COL.match(cols[0]) if len(cols) == 2 else None
    mm = _MASS_COL.match(cols[1]) if len(cols) == 2 else None
    if mt is None or mm is None:
        raise _ferr(where, name, f"line {hline}: unknown header {header!r} (expected two columns like "
                    "time_s,mass_kg or time_ms,mass_g)")
    ts = _unit(mt.group("unit"), time_unit, TIME_UNITS, "time", where, name)
    ms = _unit(mm.group("unit"), mass_unit, MASS_UNITS, "mass", where, name)
    data = []
    for i, ln in rows[1:]:
        cells = [c.strip() for c in ln.split(",")]
        if len(cells) != 2:
            raise _ferr(where, name, f"line {i}: {len(cells)} cells (expected 2: time, mass)")
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            raise _ferr(where, name, f"line {i}: non-numeric cell in {ln!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise _ferr(where, name, f"line {i}: non-finite cell in {ln!r}")
        data.append(vals)
    if len(data) < 3:
        raise _ferr(where, name, f"only {len(data)} data rows (need at least 3)")
    a = np.asarray(data, dtype=float)
    t, m = a[:, 0] * ts, a[:, 1] * ms
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        raise _ferr(where, name, f"time not increasing at data row {int(bad[0]) + 2} ({t[bad[0]]:g} s -> "
                    f"{t[bad[0] + 1]:g} s)")
    return t, m


def fit_repeat(path: str | Path, t: np.ndarray, m: np.ndarray, fit_fraction=(0.2, 0.8), fit_time_s=None,
               where: str = "measurement.files", label: str | None = None) -> RepeatFit:
    """OLS rate of one record over the window (reuses :func:`dem.analysis.emptying_rate`)."""
    from dem.analysis import emptying_rate

    name = label or str(path)
    dm = float(m[-1] - m[0])
    if fit_time_s is not None:
        t0, t1 = float(fit_time_s[0]), float(fit_time_s[1])
        if t0 < t[0] or t1 > t[-1]:
            raise _ferr(where, name, f"fit_time_s [{t0:g}, {t1:g}] s is outside the data ({t[0]:g}-{t[-1]:g} s)")
        sel = (t >= t0) & (t <= t1)
        window = f"{t0:g}-{t1:g} s"
    else:
        if dm == 0.0:
            raise _ferr(where, name, "the mass does not change from the first to the last sample")
        frac = (m - m[0]) / dm
        a, b = fit_fraction
        sel = (frac >= a) & (frac <= b)
        window = f"{a:.0%}-{b:.0%} of the mass change"
    n = int(sel.sum())
    if n < 3:
        raise _ferr(where, name, f"only {n} rows in the fit window {window} (need at least 3)")
    # emptying_rate fits a falling mass from a positive start; map the record onto one with the same |slope|
    # and the same window (for fit_fraction: its discharged fraction is the fraction of the mass change)
    sign = 1.0 if dm >= 0 else -1.0
    m_falling = abs(dm) - sign * (m - m[0]) if dm != 0 else m
    if fit_time_s is not None:
        rf = emptying_rate(t, m_falling, time_window_s=(t0, t1))
    else:
        rf = emptying_rate(t, m_falling, fraction_window=tuple(fit_fraction))
    ts, msel = t[sel], m[sel]
    slope = float(np.polyfit(ts, msel, 1)[0])
    intercept = float(msel.mean() - slope * ts.mean())
    return RepeatFit(str(path), t, m, abs(rf.rate_kg_s), slope, intercept, rf.stderr_kg_s, rf.t_start_s,
                     rf.t_end_s, rf.n_points, window)


def measurement_from_files(files: list[str], base_dir: str | Path | None, time_unit: str | None = None,
                           mass_unit: str | None = None, fit_fraction=(0.2, 0.8), fit_time_s=None,
                           where: str = "measurement.files") -> FileMeasurement:
    """Read and fit every repeat; the mean rate, its standard error and the t-based 95 % half-width."""
    from scipy.stats import t as student_t

    if len(files) < 2:
        raise ExperimentConfigError(f"{where}: {len(files)} file(s); at least 2 repeats are needed for a "
                                    "standard error")
    fits = []
    for f in files:
        p = Path(f)
        if not p.is_absolute():
            if base_dir is None:
                raise _ferr(where, f, "relative path but no base directory to resolve it")
            p = Path(base_dir) / p
        t, m = read_record(p, time_unit, mass_unit, where, label=f)
        fits.append(fit_repeat(p, t, m, fit_fraction, fit_time_s, where, label=f))
    r = np.array([x.rate_kg_s for x in fits])
    n = len(r)
    s = float(r.std(ddof=1))
    sem = s / math.sqrt(n)
    if not sem > 0:
        raise ExperimentConfigError(f"{where}: all {n} repeats give the same rate {r[0]:g} kg/s: the standard "
                                    "error of the mean is zero")
    return FileMeasurement(tuple(fits), float(r.mean()), s, sem, float(student_t.ppf(0.975, n - 1) * sem))
