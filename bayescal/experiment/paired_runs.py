"""The paired runs of a parameter-dependent correction: ``[correction] paired_runs = "pairs.csv"``.

A pair is one parameter set run at both fidelities: the design model (the campaign's) and the fine one (the
paper's procedure, finer grains, the real silo's model). The CSV has a header and one row per pair: a column
per parameter NAME of the experiment (in its unit, inside its box), ``design_rate_kg_s`` and
``fine_rate_kg_s`` (both > 0: their ratio is modelled in log), optionally ``design_rate_stderr_kg_s`` and
``fine_rate_stderr_kg_s`` (both or neither, >= 0: each run's own standard error, a floor under the ratio
model's noise) and ``group`` (pairs of one group, e.g. the replicates of one parameter set, are held out
together in the ratio model's cross-validation).
Blank lines and lines starting with ``#`` are skipped. The same columns can be given inline as
``[correction] pairs = {mu0 = [...], ...}``: that is how :meth:`bayescal.experiment.spec.Experiment.to_dict`
(and so a campaign store) keeps them, with the file's name and the sha256 of its bytes.

This module only reads and checks the rows (every problem is one line naming the file or field and the fix,
raised when the experiment is loaded); the ratio model itself is fitted in the emulator layer
(:func:`bayescal.emulator.correction.correction_for`).
"""

from __future__ import annotations

import csv
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bayescal.errors import ExperimentConfigError
from dem import schema

RATES = ("design_rate_kg_s", "fine_rate_kg_s")
STDERRS = ("design_rate_stderr_kg_s", "fine_rate_stderr_kg_s")
GROUP = "group"
MIN_PAIRS = 3


def min_pairs(n_parameters: int) -> int:
    """Fewest pairs a ratio model over ``n_parameters`` parameters is fitted on: a length scale per
    parameter, an amplitude and a noise level, and never fewer than MIN_PAIRS."""
    return max(MIN_PAIRS, n_parameters + 2)


def min_refit_pairs(n_parameters: int) -> int:
    """Fewest pairs a *held-out refit* of the ratio model is fitted on (the model refitted without the pairs it
    predicts, every hyperparameter again): n_parameters + 1, the fewest points in general position that fix a
    trend along every direction (a plane through them). Its hyperparameters are then weakly determined, which
    is why the model the likelihood uses needs :func:`min_pairs`; a refit one pair below that minimum must
    still be allowed, or a calibration at the minimum could not be held-out-checked at all."""
    return n_parameters + 1


@dataclass(frozen=True)
class PairedRuns:
    """The checked pairs, in the experiment's parameter order (tuples: hashable and comparable)."""

    theta: tuple[tuple[float, ...], ...]  # per pair, the parameter values (physical units)
    design_rate_kg_s: tuple[float, ...]
    fine_rate_kg_s: tuple[float, ...]
    groups: tuple[str, ...] | None = None
    design_stderr_kg_s: tuple[float, ...] | None = None  # each run's own standard error (None: not given)
    fine_stderr_kg_s: tuple[float, ...] | None = None
    file: str | None = None  # the CSV as written in paired_runs (None: given inline)
    sha256: str | None = None  # of the CSV's bytes

    @property
    def n(self) -> int:
        return len(self.design_rate_kg_s)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """(X (n, d), design rates, fine rates, groups or None) for the ratio model's fit."""
        groups = None if self.groups is None else np.array(self.groups)
        return (np.array(self.theta, dtype=float), np.array(self.design_rate_kg_s, dtype=float),
                np.array(self.fine_rate_kg_s, dtype=float), groups)

    def stderr_arrays(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(design, fine) standard errors of the rates, or (None, None) when the pairs have none."""
        if self.design_stderr_kg_s is None:
            return None, None
        return np.array(self.design_stderr_kg_s, dtype=float), np.array(self.fine_stderr_kg_s, dtype=float)

    def columns(self, names: list[str]) -> dict[str, list]:
        """The pairs as ``[correction] pairs`` columns (what to_dict writes)."""
        out: dict[str, list] = {n: [row[j] for row in self.theta] for j, n in enumerate(names)}
        out[RATES[0]] = list(self.design_rate_kg_s)
        out[RATES[1]] = list(self.fine_rate_kg_s)
        if self.design_stderr_kg_s is not None:
            out[STDERRS[0]] = list(self.design_stderr_kg_s)
            out[STDERRS[1]] = list(self.fine_stderr_kg_s)
        if self.groups is not None:
            out[GROUP] = list(self.groups)
        return out


def _e(loc: str, msg: str) -> ExperimentConfigError:
    return ExperimentConfigError(f"{loc}: {msg}")


def _number(loc: str, label: str, col: str, raw: Any, parse: bool) -> float:
    if parse:
        try:
            v = float(raw)
        except (TypeError, ValueError):
            raise _e(loc, f"{label}: {col} = {schema.fmt(raw)} is not a number") from None
    elif isinstance(raw, (int, float)) and not isinstance(raw, bool):
        v = float(raw)
    else:
        raise _e(loc, f"{label}: {col} = {schema.fmt(raw)} is not a number")
    if not math.isfinite(v):
        raise _e(loc, f"{label}: {col} = {raw} is not a finite number")
    return v


def check_pairs(loc: str, header: list[str], rows: list[tuple[str, dict[str, Any]]], parameters: Any,
                over: list[str] | None, parse: bool, file: str | None = None,
                sha256: str | None = None) -> PairedRuns:
    """The pairs of ``rows`` ((label, {column: value}) in order) checked against the experiment's
    ``parameters`` (ParameterSpecs); ``loc`` starts every message, ``parse``: values are CSV text."""
    names = [p.name for p in parameters]
    known = [*names, *RATES, *STDERRS, GROUP]
    seen: set[str] = set()
    for c in header:
        if c in seen:
            raise _e(loc, f"column {c} appears twice; give each column once")
        seen.add(c)
        if c not in known:
            raise _e(loc, schema.unknown("column", c, known))
    for c in [*names, *RATES]:
        if c not in seen:
            raise _e(loc, f"no column {c}: give one column per parameter ({', '.join(names)}), "
                          f"{RATES[0]} and {RATES[1]} (and optionally {GROUP})")
    given = [c for c in STDERRS if c in seen]
    if len(given) == 1:
        other = STDERRS[1 - STDERRS.index(given[0])]
        raise _e(loc, f"column {given[0]} without {other}: give the standard errors of both rates, or of neither")
    theta, w_design, w_fine, groups, errors = [], [], [], [], []
    for label, values in rows:
        x = []
        for p in parameters:
            v = _number(loc, label, p.name, values[p.name], parse)
            if not p.low <= v <= p.high:
                raise _e(loc, f"{label}: {p.name} = {v:g} is outside the box [{p.low:g}, {p.high:g}] of "
                              f"parameters.{p.name}: drop the pair or widen the box")
            x.append(v)
        rates = []
        for c in RATES:
            v = _number(loc, label, c, values[c], parse)
            if not v > 0:
                raise _e(loc, f"{label}: {c} = {v:g} is out of range: must be > 0 (the ratio is modelled in log)")
            rates.append(v)
        if given:
            se = [_number(loc, label, c, values[c], parse) for c in STDERRS]
            for c, v in zip(STDERRS, se):
                if v < 0:
                    raise _e(loc, f"{label}: {c} = {v:g} is out of range: a standard error must be >= 0")
            errors.append(se)
        if GROUP in seen:
            g = values[GROUP]
            if isinstance(g, float) and g.is_integer():
                g = int(g)  # an inline group = [1, 1, 2] reads as the CSV's "1", "1", "2"
            g = "" if g is None else str(g).strip()
            if not g:
                raise _e(loc, f"{label}: empty {GROUP}: give every pair a group, or drop the column")
            groups.append(g)
        theta.append(tuple(x))
        w_design.append(rates[0])
        w_fine.append(rates[1])
    k = len(names) if over is None else len(over)
    need = min_pairs(k)
    if len(rows) < need:
        raise _e(loc, f"{len(rows)} pair(s): the ratio model over {k} parameter(s) needs at least {need} (a "
                      f"length scale per parameter, an amplitude and a noise level; never fewer than {MIN_PAIRS}); "
                      f"add paired runs" + (" or name fewer parameters in correction.over" if need > MIN_PAIRS
                                            else ""))
    ratio = np.array(w_fine) / np.array(w_design)
    if np.ptp(ratio) == 0:
        raise _e(loc, f"all {len(rows)} pairs have the same ratio fine/design = {ratio[0]:g}: nothing depends on "
                      f"the parameters; use factor = {ratio[0]:g} without paired_runs instead")
    return PairedRuns(theta=tuple(theta), design_rate_kg_s=tuple(w_design), fine_rate_kg_s=tuple(w_fine),
                      groups=tuple(groups) if GROUP in seen else None,
                      design_stderr_kg_s=tuple(e[0] for e in errors) if given else None,
                      fine_stderr_kg_s=tuple(e[1] for e in errors) if given else None, file=file, sha256=sha256)


def read_paired_runs(path: str, base_dir: Path | None, parameters: Any, over: list[str] | None,
                     where: str = "correction.paired_runs") -> PairedRuns:
    """Read and check the CSV ``path`` (relative to ``base_dir``, the experiment file's folder)."""
    loc = f"{where}: {path}"
    p = Path(path)
    if not p.is_absolute():
        if base_dir is None:
            raise _e(loc, "relative path but no base directory to resolve it; give an absolute path")
        p = base_dir / p
    if not p.is_file():
        raise _e(loc, (f"{p} is a folder, not a file" if p.is_dir() else f"file not found ({p})")
                 + "; give the CSV of paired runs, relative to the experiment file")
    try:
        raw = p.read_bytes()
        text = raw.decode("utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise _e(loc, f"cannot read: {e}") from None
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise _e(loc, f"empty file: a header ({', '.join(p.name for p in parameters)}, {RATES[0]}, {RATES[1]}) "
                      "and one row per pair are required")
    header = [c.strip() for c in next(csv.reader([lines[0][1]]))]
    rows = []
    for i, ln in lines[1:]:
        cells = [c.strip() for c in next(csv.reader([ln]))]
        if len(cells) != len(header):
            raise _e(loc, f"line {i}: {len(cells)} cells, the header has {len(header)}")
        rows.append((f"line {i}", dict(zip(header, cells))))
    return check_pairs(loc, header, rows, parameters, over, parse=True, file=path,
                       sha256=hashlib.sha256(raw).hexdigest())


def pairs_from_columns(columns: dict[str, list], parameters: Any, over: list[str] | None,
                       file: str | None = None, sha256: str | None = None,
                       where: str = "correction.pairs") -> PairedRuns:
    """Check the inline ``[correction] pairs`` columns (one list per CSV column, one value per pair)."""
    header = list(columns)
    lengths = {c: len(v) for c, v in columns.items()}
    if len(set(lengths.values())) > 1:
        a, b = min(lengths, key=lengths.get), max(lengths, key=lengths.get)
        raise _e(where, f"column {b} has {lengths[b]} values but {a} has {lengths[a]}: every column needs one "
                        "value per pair")
    n = next(iter(lengths.values()), 0)
    rows = [(f"pair {i + 1}", {c: columns[c][i] for c in header}) for i in range(n)]
    return check_pairs(where, header, rows, parameters, over, parse=False, file=file, sha256=sha256)
