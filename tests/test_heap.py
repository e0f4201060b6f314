"""The lifted-cylinder heap test (dem.heap, issue 28): the angle fit, the rough base, the moving wall, the
config rules and the `dem run` / `dem check` path on a tiny heap. The physics of the angle (friction,
rolling friction, density) is in test_heap_slow.py (`pytest -m slow`).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from dem import walls
from dem.cli import main
from dem.config import ConfigError, HeapConfig, SiloConfig, config_from_dict, config_to_dict, load_config
from dem.heap import fit_heap_angle, glued_base

REPO = Path(__file__).resolve().parents[1]
DESIGN_HEAP = REPO / "experiments" / "design-heap.toml"


def tiny_heap_doc(**heap) -> dict:
    """experiments/design-heap.toml cut down to 150 grains in an 8-diameter cylinder on a 60 mm base, lifted
    fast: a heap a few grains high, for the code paths (its angle is the base's as much as the material's;
    the physics is test_heap_slow.py's)."""
    doc = tomllib.loads(DESIGN_HEAP.read_text())
    doc["particles"]["count"] = 150
    doc["heap"].update({"cylinder_diameter_m": 0.024, "cylinder_height_m": 0.1, "base_diameter_m": 0.06,
                        "settle_time_s": 0.4, "lift_speed_m_s": 0.2, "rest_max_time_s": 1.0,
                        "fill_packing_fraction": 0.2, **heap})
    return doc


def synthetic_cone(angle_deg: float, radius_m: float, heap_radius_m: float, seed: int, tilt_deg: float = 0.0):
    """A cone of `angle_deg` (`tilt_deg` more on the x > 0 half: an asymmetric heap): a surface layer of
    grains whose tops lie up to half a radius under the cone (its roughness), over interior grains at least
    two radii deeper that the fit must ignore, the same number per unit of base area everywhere."""
    rng = np.random.default_rng(seed)

    def layer(n, depth_lo, depth_hi):
        r = heap_radius_m * np.sqrt(rng.random(n))
        phi = 2 * np.pi * rng.random(n)
        x, y = r * np.cos(phi), r * np.sin(phi)
        top = (heap_radius_m - r) * np.tan(np.radians(angle_deg + np.where(x > 0, tilt_deg, 0.0)))
        z = top - radius_m - radius_m * rng.uniform(depth_lo, depth_hi, n)
        keep = z > 0
        return np.column_stack([x, y, z])[keep]

    pos = np.vstack([layer(3000, 0.0, 0.5), layer(3000, 2.5, 6.0)])
    return pos, np.full(pos.shape[0], radius_m)


@pytest.mark.parametrize("angle_deg", [15.0, 27.0, 38.0])
def test_fit_recovers_the_angle_of_a_cone(angle_deg):
    """Within 0.5 degree: the surface grains' tops lie up to half a radius under the cone at random, and the
    highest of each bin is the shallowest, so the fitted points sit a little under the cone by an amount that
    varies from bin to bin (measured: within 0.17 degree at four seeds of each angle)."""
    pos, rad = synthetic_cone(angle_deg, 0.0015, 0.06, seed=3)
    fit = fit_heap_angle(pos, rad, 0.0, bin_m=0.003, sectors=12, height_fraction=(0.2, 0.8))
    assert fit["angle_deg"] == pytest.approx(angle_deg, abs=0.5)
    assert 0 < fit["angle_stderr_deg"] < 0.5
    # the height: the highest kept bin, whose inner edge is 2 bins (6 mm) off the axis (the narrower ones dropped)
    assert fit["heap_height_m"] == pytest.approx((0.06 - 0.006) * math.tan(math.radians(angle_deg)), rel=0.05)


def test_fit_stderr_counts_the_heap_asymmetry():
    """A heap 10 degrees steeper on one side: its angle is the mean around it (30 degrees, half its sectors at
    25 and half at 35, within the 0.5 degree above), and the sectors' spread makes the standard error (about
    5 / sqrt(12) = 1.5 degrees here, under 0.5 for the round cone of the test above)."""
    pos, rad = synthetic_cone(25.0, 0.0015, 0.06, seed=4, tilt_deg=10.0)
    fit = fit_heap_angle(pos, rad, 0.0, bin_m=0.003, sectors=12, height_fraction=(0.2, 0.8))
    assert fit["angle_stderr_deg"] > 1.2
    assert fit["angle_deg"] == pytest.approx(30.0, abs=0.5)


def test_fit_of_a_flat_layer_has_no_flank():
    pos = np.column_stack([np.linspace(0, 0.05, 3), np.zeros(3), np.zeros(3)])
    fit = fit_heap_angle(pos, np.full(3, 0.0015), 0.0, bin_m=0.003, sectors=12, height_fraction=(0.2, 0.8))
    assert math.isnan(fit["angle_deg"])


def test_glued_base_covers_without_touching():
    """The glued grains: the asked cover (to the rounding of the count), none touching another (two infinite
    masses in contact would divide by zero) nor standing under the cylinder's wall."""
    rng = np.random.default_rng(0)
    radii = 0.0015 * (1 + 0.05 * rng.standard_normal(1100))
    r_base, r_cyl = 0.08, 0.0225
    pos = glued_base(radii, r_base, r_cyl, seed=1)
    d = np.linalg.norm(pos[:, None, :2] - pos[None, :, :2], axis=2) - (radii[:, None] + radii[None, :])
    np.fill_diagonal(d, np.inf)
    assert d.min() > 0
    assert np.all(np.abs(np.hypot(pos[:, 0], pos[:, 1]) - r_cyl) >= radii)
    assert np.all(np.hypot(pos[:, 0], pos[:, 1]) + radii <= r_base + 1e-12)
    assert np.allclose(pos[:, 2], radii)
    cover = np.sum(np.pi * radii ** 2) / (np.pi * r_base ** 2)
    assert cover == pytest.approx(0.39, abs=0.02)


def test_glued_base_refuses_a_cover_it_cannot_place():
    with pytest.raises(ValueError, match="base_cover_fraction"):
        glued_base(np.full(3000, 0.0015), 0.08, 0.0225, seed=1)  # 105 % of the disc


def test_lifted_cylinder_contact_and_motion():
    """Inside near the wall: overlap and an inward normal; below the rim: no contact once the sphere is
    a radius under it; the wall moves vz dt per step and reports its velocity to the contact."""
    cyl = walls.lifted_cylinder(0.02, 0.0, 0.1, vz=0.05)
    delta, nx, ny, nz = walls.wall_contact(cyl, 0.019, 0.0, 0.05, 0.0015)
    assert delta == pytest.approx(0.0005)
    assert (nx, ny, nz) == pytest.approx((-1.0, 0.0, 0.0))
    assert walls.wall_contact(cyl, 0.019, 0.0, -0.002, 0.0015)[0] < 0
    assert walls.wall_velocity_z(cyl) == 0.05
    assert walls.wall_velocity_z(walls.frustum(0.0, 0.0, 0.1, 0.0)) == 0.0
    rows = np.vstack([cyl, walls.frustum(0.0, 0.0, 0.1, 0.0)])
    walls.move_walls(rows, 0.01)
    assert rows[0, walls.W_ZBOT] == pytest.approx(0.0005) and rows[0, walls.W_ZTOP] == pytest.approx(0.1005)
    assert np.array_equal(rows[1], walls.frustum(0.0, 0.0, 0.1, 0.0))


def test_a_heap_table_makes_a_heap_config():
    assert isinstance(load_config(DESIGN_HEAP), HeapConfig)
    doc = tiny_heap_doc()
    assert isinstance(config_from_dict(doc), HeapConfig)
    del doc["heap"]
    assert isinstance(config_from_dict(doc), SiloConfig)
    round_trip = config_to_dict(config_from_dict(tiny_heap_doc()))
    assert isinstance(config_from_dict(round_trip), HeapConfig)


@pytest.mark.parametrize("key, value, field", [
    ("cylinder_diameter_m", 0.01, "heap.cylinder_diameter_m"),  # under 4 grain diameters
    ("base_diameter_m", 0.03, "heap.base_diameter_m"),  # no room for the heap to spread
    ("cylinder_height_m", 0.02, "heap.cylinder_height_m"),  # the fill does not fit under its top
    ("base_cover_fraction", 0.7, "heap.base_cover_fraction"),  # beyond random addition's jamming
    ("lift_speed_m_s", -0.1, "heap.lift_speed_m_s"),
    ("settle_max_time_s", 0.3, "heap.settle_max_time_s"),  # below settle_time_s (0.4)
    # accepted before, then a crash, an endless run or a fit that fails after all the compute (review of the heap):
    ("base_diameter_m", 1000.0, "heap.base_diameter_m"),  # 4e10 glued grains (a MemoryError in the build)
    ("base_diameter_m", 0.04, "heap.base_diameter_m"),  # under the 15 deg foot of 150 grains (46.5 mm)
    ("lift_speed_m_s", 1e4, "heap.lift_speed_m_s"),  # a dam break, not a lift
    ("lift_speed_m_s", 1e-9, "heap.lift_speed_m_s"),  # ~1e13 lift steps
    ("check_every_s", 1e-12, "heap.check_every_s"),  # under the time step
    ("azimuth_sectors", 120, "heap.azimuth_sectors"),  # no bin a grain wide on the flank: a NaN angle
    ("azimuth_sectors", 360, "heap.azimuth_sectors"),
    ("surface_bin_m", 1.0, "heap.surface_bin_m"),  # one bin for the whole heap: a NaN angle
    ("surface_bin_m", 1e-5, "heap.surface_bin_m"),  # bins narrower than a grain: biased low
])
def test_bad_heap_values_are_refused_naming_the_field(key, value, field):
    """Each refused by the config (so by `dem check` and before any compute) in one line naming the field."""
    doc = tiny_heap_doc()
    doc["heap"][key] = value
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")) as err:
        config_from_dict(doc)
    assert "\n" not in str(err.value)


def test_dem_check_refuses_a_lift_that_is_a_dam_break(tmp_path, capsys):
    from dem.config import config_to_toml

    doc = tiny_heap_doc()
    cfg_path = tmp_path / "heap.toml"
    cfg_path.write_text(config_to_toml(config_from_dict(doc)).replace("lift_speed_m_s = 0.2", "lift_speed_m_s = 10000"))
    assert main(["check", str(cfg_path)]) != 0
    assert "heap.lift_speed_m_s" in capsys.readouterr().err


def test_the_committed_heap_configs_pass_the_check():
    """The base-foot, glued-count, lift and bin rules admit design-heap, studies/heap_scale/lab_1mm.toml and
    studies/agreement_heap's matrix (1500 grains on a 130 mm base) and design (3000 on 160 mm) series."""
    for path in (DESIGN_HEAP, REPO / "studies" / "heap_scale" / "lab_1mm.toml"):
        assert isinstance(load_config(path), HeapConfig)
    for count, base_m in ((1500, 0.13), (3000, 0.16)):  # the agreement study's matrix and design series
        doc = tomllib.loads(DESIGN_HEAP.read_text())
        doc["particles"]["count"] = count
        doc["heap"]["base_diameter_m"] = base_m
        assert isinstance(config_from_dict(doc), HeapConfig)


def test_dem_run_on_a_tiny_heap(tmp_path, capsys):
    """`dem check` and `dem run` on a config with a [heap] table: a summary with a finite angle, its standard
    error, the phases and the heap's last frame for ParaView; the run at rest, no grain lost off a base
    this much wider than the heap."""
    from dem.config import config_to_toml

    cfg_path = tmp_path / "heap.toml"
    cfg_path.write_text(config_to_toml(config_from_dict(tiny_heap_doc())))
    assert main(["check", str(cfg_path)]) == 0
    assert "heap test" in capsys.readouterr().out
    out = tmp_path / "out"
    assert main(["run", str(cfg_path), "--out", str(out), "--threads", "1"]) == 0
    assert "angle =" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "heap" and summary["status"] == "ok"
    assert math.isfinite(summary["angle_deg"]) and summary["angle_stderr_deg"] > 0
    assert set(summary["phases"]) == {"settle", "lift", "rest"}
    assert summary["phases"]["lift"]["rim_height_m"] > summary["angle_fit"]["heap_height_m"]
    assert summary["phases"]["rest"]["kinetic_energy_per_grain_j"] < summary["phases"]["rest"]["ke_guard_j"]
    assert summary["n_lost"] == 0
    assert (out / "particles.pvd").exists()


def test_a_bed_not_at_rest_after_the_settle_time_settles_on(tmp_path):
    """0.05 s is too short for the fill to land (it falls ~12 mm in that time): the bed settles on, checked
    every heap.check_every_s, and the run goes on once it is at rest; with no time to settle on
    (settle_max_time_s = settle_time_s) the same run fails, naming the field to raise. A bed at rest after
    settle_time_s has no settle_more phase (test_dem_run_on_a_tiny_heap)."""
    from dem.heap import run_heap

    res = run_heap(config_from_dict(tiny_heap_doc(settle_time_s=0.05, settle_max_time_s=0.8)), threads=1)
    assert res.status == "ok", res.reason
    more = res.summary["phases"]["settle_more"]
    assert more["done"] and 0.0 < more["time_s"] < 0.75
    assert more["kinetic_energy_per_grain_j"] < more["ke_guard_j"]
    res = run_heap(config_from_dict(tiny_heap_doc(settle_time_s=0.05, settle_max_time_s=0.05)), threads=1)
    assert res.status == "failed" and "heap.settle_max_time_s = 0.05 s" in res.reason


def test_gravity_the_rest_guard_and_the_provenance_have_one_home():
    """g and the rest guard's 1e-4 m g d live in dem.constants, the summary's provenance block in
    dem.summary.provenance, which the silo's and the heap's summaries both take (they were copies)."""
    from dem import constants, summary

    for path in (REPO / "dem").glob("*.py"):
        if path.name != "constants.py":
            assert "9.81" not in path.read_text(), path.name
    assert constants.rest_ke_guard_j(2.0, 0.5) == pytest.approx(constants.REST_KE_FACTOR * 2.0 * constants.GRAVITY_M_S2)
    assert set(summary.provenance()) == {"versions", "host", "cpu", "date_utc"}


def _wedge(pos, rad, phi_hi_rad):
    """The grains of `pos` whose azimuth lies in (0, phi_hi_rad): a cone seen in a few sectors only."""
    phi = np.arctan2(pos[:, 1], pos[:, 0])
    keep = (phi > 0.0) & (phi < phi_hi_rad)
    return pos[keep], rad[keep]


@pytest.mark.parametrize("phi_hi_rad, used", [(0.4, 1), (math.pi / 3 - 0.01, 2)])
def test_fit_needs_a_line_in_half_the_sectors(phi_hi_rad, used):
    """A cone seen in 1 or 2 of 12 sectors: no angle (before, one sector gave a pooled line with a NaN standard
    error, two a mean of two sides, both unflagged); the full cone uses all 12."""
    from dem.heap import MIN_SECTOR_FRACTION, min_sectors

    pos, rad = synthetic_cone(30.0, 0.0015, 0.06, seed=3)
    fit = fit_heap_angle(pos, rad, 0.0, bin_m=0.003, sectors=12, height_fraction=(0.2, 0.8))
    assert fit["n_sectors_used"] == 12 and math.isfinite(fit["angle_stderr_deg"])
    fit = fit_heap_angle(*_wedge(pos, rad, phi_hi_rad), 0.0, bin_m=0.003, sectors=12, height_fraction=(0.2, 0.8))
    assert fit["n_sectors_used"] == used < min_sectors(12) == math.ceil(MIN_SECTOR_FRACTION * 12)
    assert math.isnan(fit["angle_deg"]) and math.isnan(fit["angle_stderr_deg"])


def test_a_heap_run_cut_mid_lift_resumes_to_the_same_heap(tmp_path, monkeypatch):
    """A tiny heap cut by an interrupt after a checkpoint in its lift, then resumed: the same angle and standard
    error as the uninterrupted run (both with checkpoints), and the same step count for every phase (the
    resumed lift's `steps` is the phase's, this session's under `session_steps`). The rest guard is the one the
    build computed, kept in the checkpoint: the resumed session does not recompute it from the grains then
    moving (with grains lost off the rim a polydisperse fill's mean grain changes), which the stand-in below
    would make 1 J, a heap 'at rest' at once."""
    from dem import checkpoint as ck, heap

    cfg = config_from_dict(tiny_heap_doc())
    full = heap.run_heap(cfg, threads=1, checkpoint=tmp_path / "full" / "ck.npz", checkpoint_every_s=0.01)
    assert full.status == "ok", full.reason

    saver = ck.RunCheckpoint.on_chunk

    def cut_after_a_lift_save(self, sim, phase, wall_s, vtk=None):
        save = saver(self, sim, phase, wall_s, vtk)

        def on_chunk(state):
            written = self.file.written
            save(state)
            if phase == "lift" and self.file.written > written and state["steps"] > 4000:
                raise KeyboardInterrupt
        return on_chunk

    path = tmp_path / "cut" / "ck.npz"
    monkeypatch.setattr(ck.RunCheckpoint, "on_chunk", cut_after_a_lift_save)
    with pytest.raises(KeyboardInterrupt):
        heap.run_heap(cfg, threads=1, checkpoint=path, checkpoint_every_s=0.01)
    monkeypatch.setattr(ck.RunCheckpoint, "on_chunk", saver)
    assert ck.read(path)["phase"] == "lift"
    monkeypatch.setattr(heap, "rest_guard_j", lambda cfg, sim: 1.0)
    resumed = heap.run_heap(cfg, threads=1, checkpoint=path, checkpoint_every_s=0.01)
    assert resumed.status == "ok", resumed.reason
    assert resumed.summary["checkpoint"]["resumed"] == 1
    phases, full_phases = resumed.summary["phases"], full.summary["phases"]
    assert phases["lift"]["steps"] == full_phases["lift"]["steps"]  # the rest guard does not enter the lift
    assert (resumed.angle_deg, resumed.angle_stderr_deg) == (full.angle_deg, full.angle_stderr_deg)
    assert {k: v["steps"] for k, v in phases.items()} == {k: v["steps"] for k, v in full_phases.items()}
    assert phases["lift"]["session_steps"] < phases["lift"]["steps"]
    assert phases["rest"]["ke_guard_j"] == full_phases["rest"]["ke_guard_j"]
