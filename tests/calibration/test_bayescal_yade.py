"""A small YADE campaign end to end: `bayescal design` -> `bayescal fit` with the YADE preset (issue 31 item 3).
7 runs of 400 grains of 4 mm in a 50 mm silo with a 24 mm outlet (E = 1e6 Pa, 0.15 s settle, 0.25 s discharge,
mass at 100 Hz; about 9000 steps), friction and density calibrated; about 4 s a run on one core. Skipped, saying
why, without `yade` on PATH (`.ci/run` installs Debian's `yade` when it can)."""

from __future__ import annotations

import re
import shutil
import tempfile
import time

import numpy as np
import pytest

from bayescal.campaign.store import CampaignStore
from bayescal.cli import main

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
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # a failed run keeps its scratch folder: here
    cfg = tmp_path / "yade_small.toml"
    cfg.write_text(EXPERIMENT)
    t0 = time.perf_counter()
    assert main(["-q", "design", str(cfg), "--workers", "1", "--threads-per-run", "1", "--no-progress"]) == 0
    design_s = time.perf_counter() - t0
    with CampaignStore.open(tmp_path / "yade_small_campaign.sqlite", read_only=True) as st:
        runs = st.runs("done")
    assert len(runs) == 7 and all(re.fullmatch(r"YADE \d{4}\.\d\d\w*", r.dem_version) for r in runs), \
        [r.dem_version for r in runs]
    rho = np.array([r.params["density_kg_m3"] for r in runs])
    mu = np.array([r.params["friction"] for r in runs])
    rate = np.array([r.rate_kg_s for r in runs])
    # the rate is close to proportional to the density (Beverloo; W ~ rho) and falls with friction: rate / rho
    # varies far less than the rate itself does, and it is lower at the higher friction
    per_rho = rate / rho
    assert np.all((rate > 0.01) & (rate < 0.2)), rate
    assert per_rho.std() / per_rho.mean() < 0.5 * rate.std() / rate.mean()
    assert np.corrcoef(mu, per_rho)[0, 1] < 0
    assert all(0 < r.rate_stderr_kg_s < 0.05 * r.rate_kg_s for r in runs)
    post = tmp_path / "posterior.nc"
    assert main(["fit", str(cfg), "--out", str(post)]) in (0, 1)  # 1: short of the convergence bar, said so
    out = capsys.readouterr().out
    assert post.exists() and "density_kg_m3" in out and "friction" in out
    print(f"YADE campaign: {len(runs)} runs in {design_s:.0f} s; rates "
          + ", ".join(f"{w:.4f}" for w in rate) + " kg/s")
