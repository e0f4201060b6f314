"""[measurement] files = [...]: the rate and its standard error from load-cell CSVs (one per repeat)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import t as student_t

from bayescal_helpers import one_line_error

from bayescal.errors import ExperimentConfigError
from bayescal.experiment.config import load_experiment
from bayescal.reporting.plots import measurement_figure

REPO = Path(__file__).resolve().parents[2]

BASE = """
[experiment]
name = "mf"
[parameters.mu0]
dem_field = "particle_particle.static_friction"
low = 0.1
high = 0.8
[measurement]
{meas}
[design]
n = 4
"""


def _write(tmp: Path, name: str, text: str) -> str:
    (tmp / name).write_text(text)
    return name


def _record(slope: float, m0: float = 1.7, n: int = 101, dt: float = 0.02, header="time_s,mass_kg",
            tscale=1.0, mscale=1.0) -> str:
    t = np.arange(n) * dt
    m = m0 + slope * t
    return header + "\n" + "".join(f"{float(a * tscale)!r},{float(b * mscale)!r}\n" for a, b in zip(t, m))


def _exp(tmp: Path, meas: str) -> Path:
    p = tmp / "exp.toml"
    p.write_text(BASE.format(meas=meas))
    return p


def test_rate_and_standard_error_match_a_hand_computation(tmp_path):
    slopes = [-0.45, -0.48, -0.50]  # exact lines: OLS over any window gives the slope
    names = [_write(tmp_path, f"r{i}.csv", _record(s)) for i, s in enumerate(slopes)]
    # a rising (scale) record in other units counts the same: |slope|
    names.append(_write(tmp_path, "scale.csv", _record(460.0, m0=0.0, header="time_ms,mass_g", tscale=1000.0)))
    # comments and blank lines are skipped
    (tmp_path / "r0.csv").write_text("# a comment\n\n" + (tmp_path / "r0.csv").read_text())
    m = load_experiment(_exp(tmp_path, f"files = {names!r}")).measurement
    rates = np.array([0.45, 0.48, 0.50, 0.46])
    s = rates.std(ddof=1)
    assert m.repeat_rates_kg_s == pytest.approx(rates, rel=1e-9)
    assert m.rate_kg_s == pytest.approx(rates.mean(), rel=1e-9)
    assert m.sigma_kg_s == pytest.approx(s / 2.0, rel=1e-9)
    assert m.ci95_halfwidth_kg_s == pytest.approx(student_t.ppf(0.975, 3) * s / 2.0, rel=1e-9)
    assert m.repeats == 4 and m.sigma_is == "mean" and m.sigma_eff_kg_s == m.sigma_kg_s


def test_fit_window_is_the_documented_one(tmp_path):
    # slope -0.2 before t = 1 s, -0.6 after: the 20-80 % window of the mass change or a time window decides
    t = np.arange(0, 2.0001, 0.01)
    m = 1.0 - np.where(t < 1, 0.2 * t, 0.2 + 0.6 * (t - 1))
    txt = "time_s,mass_kg\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(t, m))
    a = _write(tmp_path, "a.csv", txt)
    b = _write(tmp_path, "b.csv", txt.replace("time_s,mass_kg", "time,mass"))
    meas = f'files = ["{a}", "{b}"]\ntime_unit = "s"\nmass_unit = "kg"\nfit_time_s = [1.2, 1.8]'
    with pytest.raises(ExperimentConfigError, match="same rate"):  # identical repeats: sem = 0
        load_experiment(_exp(tmp_path, meas))
    from bayescal.experiment.measurement_files import fit_repeat, read_record
    tt, mm = read_record(tmp_path / b, "s", "kg")
    f1 = fit_repeat(b, tt, mm, fit_time_s=(1.2, 1.8))
    assert f1.rate_kg_s == pytest.approx(0.6) and f1.t_start_s >= 1.2 and f1.t_end_s <= 1.8
    # default window: 20-80 % of the 0.8 kg change = mass 0.84 .. 0.36, i.e. t in [0.8, 1.73]
    meas2 = f'files = ["{a}", "{a}"]'
    f0 = None
    with pytest.raises(ExperimentConfigError, match="same rate"):
        load_experiment(_exp(tmp_path, meas2))
    tt, mm = read_record(tmp_path / a)
    f0 = fit_repeat(a, tt, mm)
    sel = (tt >= 0.8 - 1e-9) & (tt <= 1.0 + 0.44 / 0.6 + 1e-9)
    assert f0.n_points == int(sel.sum())
    assert f0.rate_kg_s == pytest.approx(-np.polyfit(tt[sel], mm[sel], 1)[0], rel=1e-9)


@pytest.mark.parametrize("bad, needle", [
    (None, "file not found"),
    ("time_s,mass_kg\n0,1.7\n0.1,oops\n0.2,1.6\n0.3,1.5\n", "non-numeric"),
    ("time_s,mass_kg\n0,1.7\n0.1,1.6\n", "need at least 3"),
    ("time_s,mass_kg\n" + "".join(f"{0.01 * i},{1.7 - (0.0 if i < 50 else 0.8)}\n" for i in range(100)),
     "rows in the fit window"),
    ("seconds,kilos\n0,1.7\n0.1,1.6\n0.2,1.5\n", "unknown header"),
    ("time_min,mass_kg\n0,1.7\n0.1,1.6\n0.2,1.5\n", "unknown time unit"),
    ("time_s,mass_lb\n0,1.7\n0.1,1.6\n0.2,1.5\n", "unknown mass unit"),
    ("time,mass_kg\n0,1.7\n0.1,1.6\n0.2,1.5\n", "no time unit"),
    ("time_s,mass_kg\n0,1.7\n0.2,1.6\n0.1,1.5\n0.3,1.4\n", "time not increasing"),
])
def test_a_malformed_file_is_one_line_naming_it(tmp_path, bad, needle):
    good = _write(tmp_path, "good.csv", _record(-0.47))
    if bad is not None:
        _write(tmp_path, "bad.csv", bad)
    p = _exp(tmp_path, f'files = ["{good}", "bad.csv"]')
    one_line_error(p, "measurement.files", "bad.csv", needle)


def test_window_outside_the_data_is_refused(tmp_path):
    a = _write(tmp_path, "a.csv", _record(-0.47))  # 0 .. 2 s
    b = _write(tmp_path, "b.csv", _record(-0.46))
    one_line_error(_exp(tmp_path, f'files = ["{a}", "{b}"]\nfit_time_s = [0.5, 2.5]'), "a.csv", "outside the data")
    one_line_error(_exp(tmp_path, f'files = ["{a}", "{b}"]\nfit_fraction = [0.2, 1.3]'), "fit_fraction")


@pytest.mark.parametrize("meas, field", [
    ('files = ["a.csv", "b.csv"]\nrate_kg_s = 0.47', "measurement.rate_kg_s"),
    ('files = ["a.csv", "b.csv"]\nsigma_kg_s = 0.02', "measurement.sigma_kg_s"),
    ('files = ["a.csv", "b.csv"]\nsigma_is = "repeat"', "measurement.sigma_is"),
    ('files = ["a.csv"]', "at least 2"),
    ('rate_kg_s = 0.47\nsigma_kg_s = 0.02\nfit_fraction = [0.2, 0.8]', "measurement.fit_fraction"),
    ('files = ["a.csv", "b.csv"]\nfit_fraction = [0.2, 0.8]\nfit_time_s = [0, 1]', "measurement.fit_time_s"),
])
def test_inconsistent_measurement_tables_are_refused(tmp_path, meas, field):
    _write(tmp_path, "a.csv", _record(-0.47))
    _write(tmp_path, "b.csv", _record(-0.46))
    one_line_error(_exp(tmp_path, meas), field)


def test_shipped_stand_ins_and_figure(tmp_path):
    p = REPO / "experiments" / "measurements" / "proppant_silo_from_files.toml"
    exp = load_experiment(p)
    m = exp.measurement
    assert m.repeats == 5 and len(m.repeat_rates_kg_s) == 5
    assert m.rate_kg_s == pytest.approx(0.47, abs=0.005) and 0 < m.sigma_kg_s < 0.02
    r = np.array(m.repeat_rates_kg_s)
    assert m.sigma_kg_s == pytest.approx(r.std(ddof=1) / math.sqrt(5))
    # the measurement is not part of the run identity: it reuses the shipped campaign
    assert exp.config_hash() == load_experiment(REPO / "experiments" / "proppant_silo.toml").config_hash()
    for f in m.files:
        assert "DEM-GENERATED STAND-IN" in (p.parent / f).read_text().splitlines()[0]
    paths = measurement_figure(m, tmp_path)
    assert all(q.is_file() and q.stat().st_size > 0 for q in paths)
