"""Config loading, round trips, overrides and the bad-input rules of dem.config."""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dem.config import (
    ConfigError,
    HeapConfig,
    ParticlesConfig,
    SiloConfig,
    config_from_dict,
    config_to_dict,
    config_to_toml,
    contact_laws,
    fill_z_range_m,
    hopper_height_m,
    load_config,
    mean_particle_volume_m3,
    min_diameter_m,
    particle_count,
    run_time_step_limits,
    validate,
    with_overrides,
)
from dem.materials import time_step_limits

# DEM run configs; calibration experiment configs (with an [experiment] table) are bayescal's
EXPERIMENTS = [p for p in sorted((Path(__file__).resolve().parents[1] / "experiments").glob("*.toml"))
               if "particles" in tomllib.loads(p.read_text())]  # DEM configs (not bayescal's files)


def _error(d: dict) -> str:
    """The message of the ConfigError that config_from_dict(d) raises (fails if none is raised)."""
    with pytest.raises(ConfigError) as info:
        config_from_dict(d)
    message = str(info.value)
    assert "\n" not in message
    return message


# --------------------------------------------------------------------------- defaults and round trips


def test_empty_document_gives_the_defaults():
    assert config_from_dict({}) == SiloConfig()


def test_missing_keys_take_the_section_defaults():
    cfg = config_from_dict({"particle_wall": {"static_friction": 0.3}})
    assert cfg.particle_wall.static_friction == 0.3
    assert cfg.particle_wall.restitution == 0.6  # particle_wall's own default, not InteractionConfig's 0.5
    assert cfg.particles == ParticlesConfig()


def test_integers_are_accepted_for_float_fields():
    cfg = config_from_dict({"particles": {"density_kg_m3": 2000}})
    assert cfg.particles.density_kg_m3 == 2000.0
    assert type(cfg.particles.density_kg_m3) is float


@pytest.mark.parametrize("path", [None, *EXPERIMENTS], ids=lambda p: "defaults" if p is None else p.name)
def test_dict_round_trip_through_json(path):
    cfg = SiloConfig() if path is None else load_config(path)
    d = json.loads(json.dumps(config_to_dict(cfg)))
    assert config_from_dict(d) == cfg


@pytest.mark.parametrize("path", [None, *EXPERIMENTS], ids=lambda p: "defaults" if p is None else p.name)
def test_toml_round_trip(path):
    cfg = SiloConfig() if path is None else load_config(path)
    assert config_from_dict(tomllib.loads(config_to_toml(cfg))) == cfg


def test_config_to_dict_uses_plain_types():
    d = config_to_dict(SiloConfig())
    assert d["discharge"]["fit_fraction"] == [0.2, 0.8]
    assert d["particles"]["total_mass_kg"] is None
    assert set(d) == {
        "particles", "wall", "particle_particle", "particle_wall", "contact",
        "geometry", "fill", "settle", "discharge", "run",
    }


def test_load_config_reads_toml(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[particle_particle]\nstatic_friction = 0.45\n[settle]\nmode = "fixed_time"\n')
    cfg = load_config(path)
    assert cfg.particle_particle.static_friction == 0.45
    assert cfg.settle.mode == "fixed_time"


def test_load_config_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[particles\ndiameter_m = 0.003\n")
    with pytest.raises(tomllib.TOMLDecodeError):
        load_config(bad)


# --------------------------------------------------------------------------- count or mass


def test_total_mass_alone_clears_the_default_count():
    cfg = config_from_dict({"particles": {"total_mass_kg": 1.7}})
    assert cfg.particles.count is None
    mean_mass = 2500.0 * math.pi / 6 * 0.003**3
    assert particle_count(cfg) == round(1.7 / mean_mass)


def test_count_and_mass_together_are_refused():
    message = _error({"particles": {"count": 100, "total_mass_kg": 1.0}})
    assert "particles.count" in message and "particles.total_mass_kg" in message and "exactly one" in message


def test_neither_count_nor_mass_is_refused():
    assert "exactly one" in _error({"particles": {"count": None}})


def test_mean_particle_volume_of_a_uniform_spread():
    p = ParticlesConfig(diameter_m=0.002, diameter_spread=0.3)
    u = np.linspace(-0.3, 0.3, 200_001)
    numeric = np.mean(math.pi / 6 * (0.002 * (1 + u)) ** 3)
    assert mean_particle_volume_m3(p) == pytest.approx(numeric, rel=1e-6)


def test_hopper_height_of_the_paper_silo():
    # docs/physics.md: (55 - 17.5) / tan 60 deg = 21.65 mm
    assert hopper_height_m(SiloConfig().geometry) == pytest.approx(0.02165, abs=1e-5)


def test_default_fill_z_range():
    cfg = SiloConfig()
    z_min, z_max = fill_z_range_m(cfg)
    assert z_min == pytest.approx(hopper_height_m(cfg.geometry) + 0.003)
    solids = 8000 * math.pi / 6 * 0.003**3
    assert (z_max - z_min) * math.pi * 0.052**2 * 0.25 == pytest.approx(solids)


# --------------------------------------------------------------------------- bad input

BAD = [
    # (document, dotted field named in the message, words the message must contain)
    ({"partcles": {}}, "partcles", "did you mean particles"),
    ({"particles": {"diamter_m": 0.003}}, "particles.diamter_m", "did you mean particles.diameter_m"),
    ({"particles": {"zzz": 1}}, "particles.zzz", "allowed"),
    ({"particles": 3}, "particles", "wrong type"),
    ({"particles": {"density_kg_m3": "heavy"}}, "particles.density_kg_m3", "must be a number"),
    ({"particles": {"count": 10.5}}, "particles.count", "must be an integer"),
    ({"particle_particle": {"static_friction": True}}, "particle_particle.static_friction", "wrong type"),
    ({"particles": {"density_kg_m3": float("nan")}}, "particles.density_kg_m3", "finite"),
    ({"particle_particle": {"static_friction": -0.1}}, "particle_particle.static_friction = -0.1", "[0, 10]"),
    ({"particle_wall": {"static_friction": 10.5}}, "particle_wall.static_friction", "[0, 10]"),
    ({"particle_particle": {"rolling_friction": -0.01}}, "particle_particle.rolling_friction", "[0, 1]"),
    ({"particle_wall": {"rolling_friction": 1.5}}, "particle_wall.rolling_friction", "[0, 1]"),
    ({"particle_particle": {"restitution": 0.0}}, "particle_particle.restitution", "(0, 1]"),
    ({"particle_wall": {"restitution": 1.2}}, "particle_wall.restitution", "(0, 1]"),
    ({"particles": {"density_kg_m3": 0.0}}, "particles.density_kg_m3", "> 0"),
    ({"particles": {"density_kg_m3": -2500}}, "particles.density_kg_m3", "> 0"),
    ({"particles": {"youngs_modulus_pa": 0}}, "particles.youngs_modulus_pa", "> 0"),
    ({"wall": {"youngs_modulus_pa": -1.0}}, "wall.youngs_modulus_pa", "> 0"),
    ({"particles": {"poisson_ratio": 0.5}}, "particles.poisson_ratio", "(-1, 0.5)"),
    ({"wall": {"poisson_ratio": -1.0}}, "wall.poisson_ratio", "(-1, 0.5)"),
    ({"particles": {"diameter_m": 0.0}}, "particles.diameter_m", "> 0"),
    ({"particles": {"diameter_spread": 0.5}}, "particles.diameter_spread", "[0, 0.5)"),
    ({"particles": {"diameter_spread": -0.1}}, "particles.diameter_spread", "[0, 0.5)"),
    ({"particles": {"count": 0}}, "particles.count", ">= 1"),
    ({"particles": {"total_mass_kg": -1.0}}, "particles.total_mass_kg", "> 0"),
    ({"geometry": {"outlet_diameter_m": 0.008}}, "geometry.outlet_diameter_m", "narrower than 3 particle"),
    (
        {"particles": {"diameter_spread": 0.2}, "geometry": {"outlet_diameter_m": 0.010}},
        "geometry.outlet_diameter_m",
        "narrower than 3 particle diameters (must be >= 0.0108 m",
    ),
    ({"geometry": {"outlet_diameter_m": 0.11}}, "geometry.outlet_diameter_m", "cylinder_diameter_m"),
    ({"geometry": {"hopper_half_angle_deg": 0}}, "geometry.hopper_half_angle_deg", "(0, 90)"),
    ({"geometry": {"hopper_half_angle_deg": 90}}, "geometry.hopper_half_angle_deg", "(0, 90)"),
    ({"geometry": {"cylinder_height_m": 0.01}}, "geometry.cylinder_height_m", "hopper height"),
    ({"geometry": {"cylinder_height_m": 0.07}}, "geometry.cylinder_height_m", "too short to hold the fill"),
    ({"contact": {"model": "linear"}}, "contact.model", '"hertz_mindlin"'),
    ({"contact": {"rolling_model": "epsd2"}}, "contact.rolling_model", '"cdt", "cdt_liggghts", "epsd", "none"'),
    ({"contact": {"epsd_damping_ratio": -0.1}}, "contact.epsd_damping_ratio", "[0, 1]"),
    ({"settle": {"mode": "static"}}, "settle.mode", '"quasi_static", "fixed_time"'),
    ({"discharge": {"mode": "steady"}}, "discharge.mode", '"empty", "recirculating"'),
    ({"discharge": {"fit_fraction": [0.8, 0.2]}}, "discharge.fit_fraction", "0 <= lo < hi <= 1"),
    ({"discharge": {"fit_fraction": [0.2, 1.5]}}, "discharge.fit_fraction", "0 <= lo < hi <= 1"),
    ({"discharge": {"fit_fraction": [-0.1, 0.5]}}, "discharge.fit_fraction", "0 <= lo < hi <= 1"),
    ({"discharge": {"fit_fraction": [0.2]}}, "discharge.fit_fraction", "pair of numbers"),
    ({"discharge": {"fit_time_s": [0.3, 0.1]}}, "discharge.fit_time_s", "lo < hi"),
    ({"discharge": {"fit_time_s": [-0.1, 0.1]}}, "discharge.fit_time_s", "0 <= lo"),
    ({"discharge": {"fit_time_s": [0.1, 6.0]}}, "discharge.fit_time_s", "discharge.max_time_s"),
    ({"discharge": {"record_hz": 0}}, "discharge.record_hz", "> 0"),
    ({"discharge": {"max_time_s": 0.0}}, "discharge.max_time_s", "> 0"),
    ({"discharge": {"transient_s": -1.0}}, "discharge.transient_s", ">= 0"),
    (
        {"discharge": {"mode": "recirculating", "max_time_s": 0.2, "transient_s": 0.3}},
        "discharge.transient_s",
        "discharge.max_time_s",
    ),
    ({"discharge": {"exit_z_m": 0.0}}, "discharge.exit_z_m", "< 0"),
    ({"settle": {"time_s": 0.0}}, "settle.time_s", "> 0"),
    ({"settle": {"max_time_s": 0.1}}, "settle.max_time_s", "settle.time_s"),
    ({"settle": {"check_every_s": -0.005}}, "settle.check_every_s", "> 0"),
    ({"settle": {"unbalanced_force_ratio": 0.0}}, "settle.unbalanced_force_ratio", "(0, 1)"),
    ({"settle": {"kinetic_energy_per_particle_j": 0.0}}, "settle.kinetic_energy_per_particle_j", "> 0"),
    ({"run": {"dt_s": 0.0}}, "run.dt_s", "> 0"),
    ({"run": {"dt_s": -2.5e-6}}, "run.dt_s", "> 0"),
    ({"run": {"dt_fraction_of_rayleigh": 0.0}}, "run.dt_fraction_of_rayleigh", "(0, 1]"),
    ({"run": {"dt_fraction_of_rayleigh": 1.5}}, "run.dt_fraction_of_rayleigh", "(0, 1]"),
    ({"run": {"skin_fraction": 0.0}}, "run.skin_fraction", "(0, 2]"),
    ({"run": {"skin_fraction": 2.5}}, "run.skin_fraction", "(0, 2]"),
    ({"run": {"seed": -1}}, "run.seed", "[0, 4294967295]"),
    ({"run": {"seed": 2**32}}, "run.seed", "[0, 4294967295]"),  # Numba's generator keeps 32 bits
    ({"run": {"dt_s": 1e-3}}, "run.dt_s = 0.001", "above the stability limit"),
    ({"fill": {"packing_fraction": 0.5}}, "fill.packing_fraction", "(0, 0.3]"),
    ({"fill": {"packing_fraction": 0.0}}, "fill.packing_fraction", "(0, 0.3]"),
    ({"fill": {"radial_margin_m": -0.001}}, "fill.radial_margin_m", ">= 0"),
    ({"fill": {"radial_margin_m": 0.053}}, "fill.radial_margin_m", "cylinder radius"),
    ({"fill": {"z_min_m": 0.01}}, "fill.z_min_m", "top of the hopper"),
    ({"fill": {"z_min_m": 0.8}}, "fill.z_min_m", "cylinder top"),
    ({"fill": {"z_min_m": 0.05, "z_max_m": 0.04}}, "fill.z_max_m", "above the fill z_min"),
    ({"fill": {"z_max_m": 0.8}}, "fill.z_max_m", "up to the cylinder top"),
    ({"fill": {"z_min_m": 0.023, "z_max_m": 0.04}}, "fill.z_max_m", "cannot fit the fill region"),
]


@pytest.mark.parametrize("document, field, words", BAD, ids=[f"{i}-{b[1]}" for i, b in enumerate(BAD)])
def test_bad_input_names_the_field(document, field, words):
    message = _error(document)
    assert field in message
    assert words in message


def test_overfull_fill_gives_the_needed_height():
    message = _error({"fill": {"z_min_m": 0.023, "z_max_m": 0.04}})
    solids = 8000 * math.pi / 6 * 0.003**3
    needed = 0.023 + solids / (0.3 * math.pi * 0.052**2)
    assert f"must be >= {needed:.4g} m" in message


GOOD_EDGES = [
    {"particle_particle": {"restitution": 1.0, "static_friction": 0.0, "rolling_friction": 0.0}},
    {"particle_wall": {"static_friction": 10.0, "rolling_friction": 1.0}},
    {"particles": {"diameter_spread": 0.0}},
    {"fill": {"packing_fraction": 0.3}},
    {"discharge": {"fit_fraction": [0.0, 1.0], "fit_time_s": [0.0, 5.0]}},
    {"run": {"dt_fraction_of_rayleigh": 1.0, "skin_fraction": 2.0, "seed": 0}},
    {"run": {"seed": 2**32 - 1}},
    {"geometry": {"outlet_diameter_m": 0.009}},  # exactly 3 diameters of 3 mm
    {"contact": {"rolling_model": "none"}, "settle": {"mode": "fixed_time"}},
]


@pytest.mark.parametrize("document", GOOD_EDGES)
def test_values_on_the_allowed_edges_pass(document):
    config_from_dict(document)


def test_validate_checks_a_config_built_in_python():
    with pytest.raises(ConfigError, match="particles.density_kg_m3"):
        validate(replace(SiloConfig(), particles=ParticlesConfig(density_kg_m3=-1.0)))
    cfg = SiloConfig()
    assert validate(cfg) is cfg


# --------------------------------------------------------------------------- time-step stability (issue 13)


def _quoted_limit_s(message: str) -> float:
    """The stability limit a run.dt_s error quotes (4 digits)."""
    return float(message.split("above the stability limit ")[1].split(" s ")[0])


def test_unstable_dt_names_the_field_value_limit_and_fix():
    message = _error({"run": {"dt_s": 1e-3}})
    limits = run_time_step_limits(SiloConfig(), 0.0015, fill_z_range_m(SiloConfig())[1])
    assert message.startswith("run.dt_s = 0.001 is out of range: above the stability limit ")
    assert _quoted_limit_s(message) == pytest.approx(limits.max_dt_s, rel=1e-3)
    assert f"use run.dt_s <= {limits.max_dt_s:.4g}, or leave it unset" in message


def test_dt_limit_is_the_boundary_of_validation():
    cfg = SiloConfig()
    limit = run_time_step_limits(cfg, 0.5 * cfg.particles.diameter_m, fill_z_range_m(cfg)[1]).max_dt_s
    assert with_overrides(cfg, {"run.dt_s": 0.999 * limit}).run.dt_s == 0.999 * limit
    with pytest.raises(ConfigError, match=r"run\.dt_s .* above the stability limit"):
        with_overrides(cfg, {"run.dt_s": 1.001 * limit})


def test_dt_limit_is_that_of_the_pair_the_config_makes_stiffest():
    # time_step_limits with the config's own values in, written out here: it must be what validation uses
    cfg = with_overrides(SiloConfig(), {"particles.density_kg_m3": 1500.0, "wall.youngs_modulus_pa": 2.0e11})
    p = cfg.particles
    z_top = fill_z_range_m(cfg)[1]
    law_pp, law_pw = contact_laws(cfg)
    expected = time_step_limits(0.0015, p.density_kg_m3, p.youngs_modulus_pa, p.poisson_ratio, law_pp, law_pw,
                                math.sqrt(2 * 9.81 * z_top)).max_dt_s
    assert _quoted_limit_s(_error({**config_to_dict(cfg), "run": {"dt_s": 1e-3}})) == pytest.approx(expected, rel=1e-3)


def test_low_density_lowers_the_limit_so_a_design_corner_is_refused():
    # bayescal builds every design point with with_overrides: a step fine at rho = 5500 kg/m3 (a box's upper
    # corner) is unstable at 1500 (its lower corner), Rayleigh ~ sqrt(rho) and Hertz ~ rho^(2/5)
    heavy = with_overrides(SiloConfig(), {"particles.density_kg_m3": 5500.0})
    limit = run_time_step_limits(heavy, 0.0015, fill_z_range_m(heavy)[1]).max_dt_s
    stepped = with_overrides(heavy, {"run.dt_s": 0.99 * limit})
    with pytest.raises(ConfigError, match=r"run\.dt_s = .* above the stability limit"):
        with_overrides(stepped, {"particles.density_kg_m3": 1500.0})


def test_dt_limit_is_checked_at_the_smallest_grain_of_a_size_spread():
    # fill top fixed, so the impact speed is the same: every limit is proportional to the radius
    fixed_top = {"fill": {"z_max_m": 0.3}, "run": {"dt_s": 1.0}}
    mono = _quoted_limit_s(_error(fixed_top))
    spread = _quoted_limit_s(_error({**fixed_top, "particles": {"diameter_spread": 0.3}}))
    assert min_diameter_m(ParticlesConfig(diameter_spread=0.3)) == pytest.approx(0.0021)
    assert spread == pytest.approx(0.7 * mono, rel=1e-3)


def test_dt_fraction_of_rayleigh_is_refused_when_the_step_it_gives_is_unstable():
    # the default step also keeps 20 steps per contact, so only a Hertz contact longer than 8 Rayleigh times
    # lets the fraction decide, and that takes unphysically stiff grains (E = 1e13 Pa)
    stiff = {"particles": {"youngs_modulus_pa": 1e13}, "wall": {"youngs_modulus_pa": 1e13}}
    config_from_dict({**stiff, "run": {"dt_fraction_of_rayleigh": 0.4}})
    message = _error({**stiff, "run": {"dt_fraction_of_rayleigh": 1.0}})
    assert message.startswith("run.dt_fraction_of_rayleigh = 1.0 is out of range: it gives dt = ")
    assert "above the stability limit" in message and "use run.dt_fraction_of_rayleigh <= 0.4" in message


# --------------------------------------------------------------------------- overrides


def test_with_overrides_changes_only_the_named_fields():
    base = SiloConfig()
    cfg = with_overrides(base, {"particle_particle.static_friction": 0.4, "particles.density_kg_m3": 2000.0})
    assert cfg.particle_particle.static_friction == 0.4
    assert cfg.particles.density_kg_m3 == 2000.0
    assert base.particle_particle.static_friction == 0.3
    assert replace(cfg, particle_particle=base.particle_particle, particles=base.particles) == base


def test_with_overrides_accepts_numpy_scalars_as_plain_types():
    overrides = {"particle_wall.restitution": np.float64(0.7), "particles.count": np.int64(500)}
    cfg = with_overrides(SiloConfig(), overrides)
    assert type(cfg.particle_wall.restitution) is float and cfg.particle_wall.restitution == 0.7
    assert type(cfg.particles.count) is int and cfg.particles.count == 500


def test_with_overrides_switches_between_count_and_mass():
    by_mass = with_overrides(SiloConfig(), {"particles.total_mass_kg": 0.5})
    assert by_mass.particles.count is None and by_mass.particles.total_mass_kg == 0.5
    by_count = with_overrides(by_mass, {"particles.count": 1000})
    assert by_count.particles.count == 1000 and by_count.particles.total_mass_kg is None


def test_with_overrides_validates_like_a_file():
    with pytest.raises(ConfigError, match=r"particle_particle\.static_friction = -0\.2 is out of range"):
        with_overrides(SiloConfig(), {"particle_particle.static_friction": -0.2})
    with pytest.raises(ConfigError, match=r"did you mean particle_particle\.static_friction"):
        with_overrides(SiloConfig(), {"particle_particle.static_fricton": 0.2})
    with pytest.raises(ConfigError, match="did you mean particle_wall"):
        with_overrides(SiloConfig(), {"particle_wal.restitution": 0.5})
    with pytest.raises(ConfigError, match="unknown key particles."):
        with_overrides(SiloConfig(), {"particles": 0.5})


# --------------------------------------------------------------------------- shipped configs


def test_all_shipped_configs_are_found():
    assert {p.name for p in EXPERIMENTS} >= {"silo-8k.toml", "paper-silo-edem.toml", "tiny-silo.toml"}


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.name)
def test_shipped_config_validates(path):
    """A shipped config is a silo, or with a [heap] table the lifted-cylinder test (dem.heap)."""
    assert isinstance(load_config(path), HeapConfig if path.name.startswith("design-heap") else SiloConfig)


def _experiment(name: str) -> SiloConfig:
    return load_config(next(p for p in EXPERIMENTS if p.name == name))


def test_silo_8k_is_the_benchmark_case():
    # docs/benchmark.md: 8000 spheres d = 3 mm, rho 2500, r < 0.052, 0.023 < z < 0.09, dt 2.5e-6,
    # 80 000 settle + 60 000 discharge steps
    cfg = _experiment("silo-8k.toml")
    assert particle_count(cfg) == 8000
    assert (cfg.particles.diameter_m, cfg.particles.density_kg_m3) == (0.003, 2500.0)
    assert fill_z_range_m(cfg) == (0.023, 0.09)
    assert 0.055 - cfg.fill.radial_margin_m == pytest.approx(0.052)
    assert round(cfg.settle.time_s / cfg.run.dt_s) == 80_000
    assert round(cfg.discharge.max_time_s / cfg.run.dt_s) == 60_000
    assert cfg.settle.mode == "fixed_time"
    assert cfg.discharge.fit_time_s == (0.035, 0.15)
    assert (cfg.particle_wall.static_friction, cfg.particle_wall.restitution) == (0.25, 0.6)


def test_paper_config_is_the_edem_modified_set():
    cfg = _experiment("paper-silo-edem.toml")
    assert cfg.particles.total_mass_kg == 1.7 and cfg.particles.count is None
    assert cfg.particles.density_kg_m3 == 2000.0
    assert cfg.particle_wall.static_friction == 0.3
    assert particle_count(cfg) == pytest.approx(1.7 / (2000 * math.pi / 6 * 0.001**3), abs=1)


def test_tiny_silo_is_tiny():
    cfg = _experiment("tiny-silo.toml")
    assert 300 <= particle_count(cfg) <= 500
    assert cfg.geometry.outlet_diameter_m == 0.016 and cfg.particles.diameter_m == 0.004
