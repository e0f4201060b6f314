"""The DEM simulator adapter against the `dem` contract (a stand-in `dem` package), and a real-DEM smoke test
that runs only where the DEM and its design config exist (marked slow)."""

from __future__ import annotations

import sys
import types
from dataclasses import dataclass

import numpy as np
import pytest

from bayescal.errors import SimulatorError
from bayescal.runner import DemSimulator, execute_run

from bayescal_helpers import REPO


@pytest.fixture
def fake_dem(monkeypatch):
    calls = {}

    class ConfigError(ValueError):
        pass

    def config_from_dict(d):
        calls["base"] = d
        return dict(d)

    def with_overrides(cfg, over):
        for k, v in over.items():
            if k == "particle_particle.static_friction" and v > 0.75:
                raise ConfigError("particle_particle.static_friction: 0.8 is out of range [0, 0.75]")
        calls.setdefault("overrides", []).append(dict(over))
        return {"cfg": cfg, "over": over}

    @dataclass
    class Result:
        status: str
        reason: str | None
        rate_kg_s: float
        rate_stderr_kg_s: float
        times_s: np.ndarray
        mass_in_silo_kg: np.ndarray
        wall_s: float
        summary: dict

    def run_silo(cfg, out_dir=None, threads=1, seed=1, progress=False):
        calls["run"] = {"threads": threads, "seed": seed, "out_dir": out_dir, "progress": progress}
        t = np.linspace(0, 1, 51)
        return Result("ok", None, 0.45, 0.003, t, 1.7 - 0.45 * t, 2.5, {"dem_version": "9.9"})

    pkg = types.ModuleType("dem")
    cfgm = types.ModuleType("dem.config")
    cfgm.config_from_dict, cfgm.with_overrides, cfgm.ConfigError = config_from_dict, with_overrides, ConfigError
    silo = types.ModuleType("dem.silo")
    silo.run_silo = run_silo
    monkeypatch.setitem(sys.modules, "dem", pkg)
    monkeypatch.setitem(sys.modules, "dem.config", cfgm)
    monkeypatch.setitem(sys.modules, "dem.silo", silo)
    return calls


def test_dem_simulator_follows_the_contract(fake_dem, toy_experiment):
    sim = DemSimulator(toy_experiment)
    out = execute_run(sim, {"mu0": 0.4, "mur": 0.02, "rho": 2500.0, "cr": 0.6}, seed=77, threads=2)
    assert out.status == "ok" and out.rate_kg_s == 0.45 and out.dem_version == "9.9"
    assert out.mass_kg.shape == (51,) and out.wall_s == 2.5
    assert fake_dem["run"] == {"threads": 2, "seed": 77, "out_dir": None, "progress": False}
    assert fake_dem["base"] == {"discharge": {"mode": "recirculating"}}
    assert fake_dem["overrides"][-1] == {
        "particle_particle.static_friction": 0.4, "particle_wall.static_friction": 0.25,
        "particle_particle.rolling_friction": 0.02, "particle_wall.rolling_friction": 0.02,
        "particles.density_kg_m3": 2500.0, "particle_particle.restitution": 0.6}
    # the box is validated by the DEM before any run, with its one-line message
    with pytest.raises(SimulatorError, match="static_friction: 0.8 is out of range"):
        sim.check()


def test_dem_simulator_needs_a_model(toy_experiment):
    from dataclasses import replace

    with pytest.raises(SimulatorError, match=r"\[dem\]"):
        DemSimulator(replace(toy_experiment, dem_model=None))


@pytest.mark.slow
def test_real_dem_tiny_campaign_end_to_end(tmp_path):
    """A few runs of a small silo on the real DEM, then fit and plot (needs dem.silo and design-silo.toml)."""
    pytest.importorskip("dem.silo")
    design = REPO / "experiments" / "design-silo.toml"
    if not design.exists():
        pytest.skip("experiments/design-silo.toml not shipped yet")
    from bayescal.cli import main

    text = (REPO / "experiments" / "proppant_silo.toml").read_text()
    text = text.replace('config = "design-silo.toml"', f'config = "{design}"')
    text = text.replace('store = "proppant_silo_campaign.sqlite"', 'store = "tiny.sqlite"')
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(text)
    assert main(["design", str(cfg), "--n", "6", "--replicates", "1", "--no-progress"]) == 0
    assert main(["fit", str(cfg), "--out", str(tmp_path / "p.nc"), "--walkers", "16", "--max-steps", "500",
                 "--block-steps", "500"]) in (0, 1)
    assert main(["plot", str(tmp_path / "p.nc"), "--out", str(tmp_path / "figs")]) == 0
