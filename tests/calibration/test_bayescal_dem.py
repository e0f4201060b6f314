"""The DEM simulator adapter against the `dem` contract (a stand-in `dem` package), and a real-DEM smoke test
that runs only where the DEM and its design config exist (marked slow)."""

from __future__ import annotations

import sys
import types
from dataclasses import dataclass

import numpy as np
import pytest

from bayescal.errors import SimulatorError
from bayescal.campaign.runner import DemSimulator, execute_run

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


TINY_DEM = """
[particles]
diameter_m = 0.003
density_kg_m3 = 2500.0
youngs_modulus_pa = 8.95e7
count = 200
[geometry]
cylinder_diameter_m = 0.040
cylinder_height_m = 0.080
outlet_diameter_m = 0.016
[settle]
mode = "fixed_time"
time_s = 0.06
[discharge]
mode = "recirculating"
max_time_s = 0.2
record_hz = 100.0
transient_s = 0.06
exit_z_m = -0.02
"""


def test_real_dem_tiny_campaign_end_to_end(tmp_path):
    """Smoke test of the whole product on the real DEM: a design of a few runs of a 200-grain silo, then fit
    and plot. Checks that every run finished with a positive rate and that the posterior file and the
    figures exist; the physics of the rate is checked in the DEM's own tests."""
    from bayescal.cli import main
    from bayescal.campaign.store import CampaignStore

    (tmp_path / "tiny-dem.toml").write_text(TINY_DEM)
    text = (REPO / "experiments" / "proppant_silo.toml").read_text()
    text = text.replace('config = "design-silo.toml"', 'config = "tiny-dem.toml"')
    text = text.replace('store = "../results/proppant_silo/campaign.sqlite"', 'store = "tiny.sqlite"')
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(text)
    assert main(["design", str(cfg), "--n", "6", "--replicates", "1", "--workers", "1", "--no-progress"]) == 0
    with CampaignStore.open(tmp_path / "tiny.sqlite") as store:
        runs = store.runs()
    assert len(runs) == 6 and all(r.status == "done" for r in runs)
    assert all(r.rate_kg_s > 0 and r.dem_version for r in runs)
    assert main(["fit", str(cfg), "--out", str(tmp_path / "p.nc"), "--walkers", "16", "--max-steps", "500",
                 "--block-steps", "500"]) in (0, 1)  # 1: chain capped before 50 tau, allowed for a smoke test
    assert main(["plot", str(tmp_path / "p.nc"), "--out", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / "corner.png").stat().st_size > 10_000


def _tiny_experiment(tmp_path, dem_lines: str):
    from bayescal.experiment.config import load_experiment

    (tmp_path / "tiny-dem.toml").write_text(TINY_DEM)
    text = (REPO / "experiments" / "proppant_silo.toml").read_text()
    text = text.replace('config = "design-silo.toml"', 'config = "tiny-dem.toml"\n' + dem_lines)
    text = text.replace('store = "../results/proppant_silo/campaign.sqlite"', 'store = "tiny.sqlite"')
    (tmp_path / "tiny.toml").write_text(text)
    return load_experiment(tmp_path / "tiny.toml")


def test_a_campaign_run_killed_mid_run_resumes_from_its_checkpoint_bit_for_bit(tmp_path, monkeypatch):
    # [dem] checkpoint_every_s: the run saves its state beside the store; the same run asked again (a rerun of
    # the campaign's command after a crash) resumes it and gives the numbers an uninterrupted run gives
    from dem import checkpoint

    exp = _tiny_experiment(tmp_path, "checkpoint_every_s = 0.01")
    folder = tmp_path / "tiny.sqlite.checkpoints"
    assert exp.checkpoint_dir() == folder
    sim = DemSimulator(exp)
    sim.check()  # makes the folder and tries a write there, before any run
    theta = {"mu0": 0.3, "mur": 0.01, "rho": 2500.0, "cr": 0.5}
    ref = sim(theta, seed=3, threads=1)
    assert ref.status == "ok" and list(folder.iterdir()) == []  # a finished run leaves no checkpoint

    class Crash(Exception):
        pass

    real, saves = checkpoint.Checkpointer.save, {"n": 0}

    def save(self, *args, **kwargs):
        real(self, *args, **kwargs)
        saves["n"] += 1
        if saves["n"] == 12:  # in the discharge: 6 saves in the settle, then one per 0.01 s
            raise Crash

    with monkeypatch.context() as m:
        m.setattr(checkpoint.Checkpointer, "save", save)
        with pytest.raises(Crash):
            sim(theta, seed=3, threads=1)
    (left,) = folder.iterdir()
    assert checkpoint.read(left)["phase"] == "discharge"
    again = sim(theta, seed=3, threads=1)
    assert again.summary["checkpoint"]["resumed"] == 1
    assert again.rate_kg_s == ref.rate_kg_s  # bit for bit
    np.testing.assert_array_equal(again.mass_kg, ref.mass_kg)
    assert list(folder.iterdir()) == []


def test_checkpoint_settings_are_the_dems_and_not_the_campaigns_identity(tmp_path):
    from bayescal.errors import ExperimentConfigError
    from bayescal.experiment.config import experiment_from_dict

    def in_folder(name, lines):
        (tmp_path / name).mkdir()
        return _tiny_experiment(tmp_path / name, lines)

    plain = in_folder("a", "")
    ckpt = in_folder("b", 'checkpoint_every_s = 0.02\ncheckpoint_dir = "ckpts"')
    assert ckpt.checkpoint_dir() == tmp_path / "b" / "ckpts" and plain.checkpoint_dir() is None
    assert ckpt.config_hash() == plain.config_hash()  # the same runs, with or without checkpoints
    # what a store or a posterior keeps says nothing of where this machine writes
    assert set(ckpt.to_dict()["dem"]) == {"overrides"} and experiment_from_dict(ckpt.to_dict()).checkpoint_dir() is None
    # `design --out OTHER` stores the campaign elsewhere: checkpoints without a folder of their own follow it,
    # one given in the file stays where it is
    beside = in_folder("e", "checkpoint_every_s = 0.02")
    assert beside.checkpoint_dir() == tmp_path / "e" / "tiny.sqlite.checkpoints"
    assert beside.storing_in(tmp_path / "x" / "other.sqlite").checkpoint_dir() == tmp_path / "x" / "other.sqlite.checkpoints"
    assert ckpt.storing_in(tmp_path / "x" / "other.sqlite").checkpoint_dir() == tmp_path / "b" / "ckpts"
    assert plain.storing_in(tmp_path / "x" / "other.sqlite").checkpoint_dir() is None
    with pytest.raises(ExperimentConfigError, match="dem.checkpoint_dir.*needs dem.checkpoint_every_s"):
        in_folder("c", 'checkpoint_dir = "x"')
    with pytest.raises(ExperimentConfigError, match="dem.checkpoint_every_s"):
        in_folder("d", "checkpoint_every_s = 0")
