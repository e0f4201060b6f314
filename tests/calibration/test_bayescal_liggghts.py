"""A small LIGGGHTS campaign end to end: `bayescal design` -> `bayescal fit` with the LIGGGHTS preset (issue 12
item 2). 7 runs of 1000 grains of 4 mm (stiffness E/10, 0.12 s settle, 0.25 s discharge, mass at 100 Hz),
friction and density calibrated; about 10 s a run on one core. Skipped, saying why, without `liggghts` on PATH
(`.ci/run` installs Debian's `liggghts` when it can)."""

from __future__ import annotations

import shutil

import pytest

from bayescal_helpers import check_silo_rates_and_fit, small_silo_campaign


pytestmark = pytest.mark.skipif(shutil.which("liggghts") is None,
                                reason="liggghts is not on PATH (Debian / Ubuntu: apt-get install liggghts)")

EXPERIMENT = '''
[experiment]
name = "liggghts_small"

[simulator]
name = "liggghts"
timeout_s = 120

[simulator.options]
grains = 1000
diameter_m = 0.004
youngs_modulus_pa = 8.95e7
settle_s = 0.12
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
rate_kg_s = 0.25
sigma_kg_s = 0.01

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


def test_a_small_liggghts_campaign_designs_and_fits(tmp_path, capsys, monkeypatch):
    runs, design_s, cfg = small_silo_campaign(tmp_path, monkeypatch, "liggghts_small", EXPERIMENT)
    assert len(runs) == 7 and all(r.dem_version == "LIGGGHTS-PUBLIC 3.8.0" for r in runs)
    rate = check_silo_rates_and_fit(runs, cfg, tmp_path, capsys, (0.1, 0.6))
    print(f"LIGGGHTS campaign: {len(runs)} runs in {design_s:.0f} s; rates "
          + ", ".join(f"{w:.3f}" for w in rate) + " kg/s")
