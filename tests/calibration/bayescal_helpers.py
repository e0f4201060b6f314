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

