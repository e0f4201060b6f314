"""A small YADE campaign end to end: `bayescal design` -> `bayescal fit` with the YADE preset (issue 31 item 3).
7 runs of 400 grains of 4 mm in a 50 mm silo with a 24 mm outlet (E = 1e6 Pa, 0.15 s settle, 0.25 s discharge,
mass at 100 Hz; about 9000 steps), friction and density calibrated; about 4 s a run on one core. Skipped, saying
why, without `yade` on PATH (`.ci/run` installs Debian's `yade` when it can)."""

from __future__ import annotations

import re
import shutil

import pytest

from bayescal_helpers import check_silo_rates_and_fit, small_silo_campaign


pytestmark = pytest.mark.skipif(shutil.which("yade") is None,
                                reason="yade is not on PATH (Debian / Ubuntu: apt-get install yade)")

EXPERIMENT = '''
[experiment]
name = "yade_small"

[simulator]
name = "yade"
timeout_s = 120

[simulator.options]
grains = 400
diameter_m = 0.004
cylinder_diameter_m = 0.05
outlet_diameter_m = 0.024
youngs_modulus_pa = 1e6
settle_s = 0.15
discharge_s = 0.25
record_hz = 100

[parameters.friction]
low = 0.1
high = 0.6

[parameters.density_kg_m3]
low = 1500.0
high = 3000.0
unit = "kg/m³"

[measurement]
rate_kg_s = 0.05
sigma_kg_s = 0.005

[design]
n = 7
seed = 12

[fit]
walkers = 16
block_steps = 500
max_steps = 2000
ensembles = 2
gp_restarts = 1
prior_draws = 500
'''


def test_a_small_yade_campaign_designs_and_fits(tmp_path, capsys, monkeypatch):
    runs, design_s, cfg = small_silo_campaign(tmp_path, monkeypatch, "yade_small", EXPERIMENT)
    assert len(runs) == 7 and all(re.fullmatch(r"YADE \d{4}\.\d\d\w*", r.dem_version) for r in runs), \
        [r.dem_version for r in runs]
    rate = check_silo_rates_and_fit(runs, cfg, tmp_path, capsys, (0.01, 0.2))
    print(f"YADE campaign: {len(runs)} runs in {design_s:.0f} s; rates "
          + ", ".join(f"{w:.4f}" for w in rate) + " kg/s")
