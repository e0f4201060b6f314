"""Helpers of the calibration tests: small experiment TOMLs that need no DEM."""

from __future__ import annotations

import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

PARAMS_4 = '''
[parameters.mu0]
label = '$\\mu_0$'
dem_field = "particle_particle.static_friction"
low = 0.05
high = 0.8
wall_value = 0.25

[parameters.mur]
dem_field = "particle_particle.rolling_friction"
low = 0.0
high = 0.1
tie_wall = true

[parameters.rho]
dem_field = "particles.density_kg_m3"
low = 1500.0
high = 5500.0
unit = "kg/m³"

[parameters.cr]
dem_field = "particle_particle.restitution"
low = 0.2
high = 0.9
'''

def heap_standin_text(extra: str = "") -> str:
    """A heap-angle experiment of the bayescal.testing stand-in (mu0 and rho; the angle independent of rho,
    rho^0) measured at the stand-in's own angle at mu0 0.4, ± 0.5 deg, no correction; ``extra``: more tables
    (a [design], a [fit])."""
    from bayescal.testing import heap_angle_of

    return f"""
[experiment]
name = "heap"

[simulator]
name = "bayescal.testing:heap_standin"

[parameters.mu0]
low = 0.05
high = 0.8

[parameters.rho]
low = 1500.0
high = 5500.0
unit = "kg/m³"
exact_exponent = 0.0
design_value = 2000.0

[measurement]
quantity = "heap_angle"
value = {float(heap_angle_of(0.4))}
sigma = 0.5
synthetic = true
note = "the stand-in's own angle at mu0 0.4"

[correction]
factor = 1.0
sigma = 0.0
{extra}"""


PARAMS_2 = '''
[parameters.mu0]
dem_field = "particle_particle.static_friction"
low = 0.05
high = 0.8

[parameters.rho]
dem_field = "particles.density_kg_m3"
low = 1500.0
high = 5500.0
unit = "kg/m³"
'''


def experiment_text(params: str = PARAMS_4, n: int = 12, seed: int = 7, extra: str = "", fit: str = "") -> str:
    return f'''
[experiment]
name = "toy"

[dem.overrides.discharge]
mode = "recirculating"
{params}
[measurement]
rate_kg_s = 0.47
sigma_kg_s = 0.02
repeats = 5

[design]
n = {n}
replicates = 2
replicated_points = 2
seed = {seed}
store = "toy_campaign.sqlite"

[fit]
walkers = 16
block_steps = 500
max_steps = 2000
autocorr_multiple = 20
gp_restarts = 1
prior_draws = 500
{fit}
[references.edem_initial]
label = "EDEM initial"
mu0 = 0.3
rho = 3400.0
{extra}
'''


def subprocess_env(**extra: str) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra)
    return env


PY = sys.executable


class FixedRateModel:
    """A surrogate stand-in with a known, constant mean and sd (``predict(X, return_std)``)."""

    def __init__(self, mu, sd):
        self.mu, self.sd = mu, sd

    def predict(self, X, return_std=False):
        import numpy as np

        n = np.atleast_2d(X).shape[0]
        return (np.full(n, self.mu), np.full(n, self.sd)) if return_std else np.full(n, self.mu)


def biased_beverloo(params, seed, threads=1):
    """bayescal.testing.beverloo_ridge with every rate 5 % higher: a simulator that is not the one the
    surrogate was trained on (``--simulator bayescal_helpers:biased_beverloo``; in-process runs only)."""
    from dataclasses import replace

    from bayescal.testing import beverloo_ridge

    out = beverloo_ridge(params, seed)
    return replace(out, rate_kg_s=1.05 * out.rate_kg_s, rate_stderr_kg_s=1.05 * out.rate_stderr_kg_s)


def one_line_error(path, *needles: str) -> str:
    """The ExperimentConfigError of loading the experiment at `path`: one line, starting with the path and
    containing every needle."""
    import pytest

    from bayescal.errors import ExperimentConfigError
    from bayescal.experiment.config import load_experiment

    with pytest.raises(ExperimentConfigError) as e:
        load_experiment(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(path)), msg
    for needle in needles:
        assert needle in msg, msg
    return msg



def small_silo_campaign(tmp_path, monkeypatch, stem: str, text: str):
    """`bayescal design` of a small silo experiment (its TOML text) with one worker in ``tmp_path``, a failed
    run's scratch folder kept there; returns (its done runs, the design's wall seconds, the config path)."""
    import tempfile
    import time

    from bayescal.campaign.store import CampaignStore
    from bayescal.cli import main

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    cfg = tmp_path / f"{stem}.toml"
    cfg.write_text(text)
    t0 = time.perf_counter()
    assert main(["-q", "design", str(cfg), "--workers", "1", "--threads-per-run", "1", "--no-progress"]) == 0
    design_s = time.perf_counter() - t0
    with CampaignStore.open(tmp_path / f"{stem}_campaign.sqlite", read_only=True) as st:
        return st.runs("done"), design_s, cfg


def check_silo_rates_and_fit(runs, cfg, tmp_path, capsys, rate_range: tuple[float, float]):
    """The campaign's rates behave like a silo's and the campaign fits; returns the rates (kg/s)."""
    import numpy as np

    from bayescal.cli import main

    rho = np.array([r.params["density_kg_m3"] for r in runs])
    mu = np.array([r.params["friction"] for r in runs])
    rate = np.array([r.rate_kg_s for r in runs])
    # the rate is close to proportional to the density (Beverloo; W ~ rho) and falls with friction: rate / rho
    # varies far less than the rate itself does, and it is lower at the higher friction
    per_rho = rate / rho
    assert np.all((rate > rate_range[0]) & (rate < rate_range[1])), rate
    assert per_rho.std() / per_rho.mean() < 0.5 * rate.std() / rate.mean()
    assert np.corrcoef(mu, per_rho)[0, 1] < 0
    assert all(0 < r.rate_stderr_kg_s < 0.05 * r.rate_kg_s for r in runs)
    post = tmp_path / "posterior.nc"
    assert main(["fit", str(cfg), "--out", str(post)]) in (0, 1)  # 1: short of the convergence bar, said so
    out = capsys.readouterr().out
    assert post.exists() and "density_kg_m3" in out and "friction" in out
    return rate
