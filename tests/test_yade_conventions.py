"""YADE's conventions as switches, held to YADE's own numbers (issue 31 item 2; docs/physics.md, "Three
conventions YADE computes otherwise").

YADE 2023.02a ran five single contacts in its linear "ball" model as the silo study builds it
(studies/agreement_yade/contacts/yade_contacts.py, `yade -j 1 -n -x yade_contacts.py` in that folder; YADE is not
needed here): its positions, velocities and spins after the listed steps are in contacts.json beside the script.
Each case is rerun here with YADE's three conventions switched on: `contact.wall_stiffness` ("yade_facet" on a
facet, "sphere_radius" on YADE's Wall), `damping_velocity = "yade"`, `shear_geometry = "yade_scgeom"`. The
arithmetic is then YADE's, step for step, so what is left is rounding: TOL = 1e-9 of a quantity's largest value
over the case (measured: at most 5e-12, after 8000 steps and two bounces). Each test's second assertion puts one
of our defaults back and finds the same case off by 1e4 times TOL or more: what that switch is for.
"""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from dem import walls
from dem.config import ConfigError, SiloConfig, config_from_dict, config_to_dict
from dem.materials import pair_law
from dem.simulation import Simulation

CONTACTS = Path(__file__).parent.parent / "studies" / "agreement_yade" / "contacts" / "contacts.json"
TOL = 1e-9
GROUPS = ("position", "velocity", "spin")
FAR = dict(domain_lo_m=(-1.0, -1.0, -1.0), domain_hi_m=(1.0, 1.0, 1.0))


@cache
def yade() -> dict:
    data = json.loads(CONTACTS.read_text())
    # the conventions the switches follow are YADE's defaults; a file from a YADE that changed them is another case
    assert data["yade"] == "2023.02a"
    assert data["functor_defaults"] == {"avoidGranularRatcheting": True, "noRatch": True, "dampGravity": True}
    return data


def case(name: str) -> tuple[dict, np.ndarray]:
    c = yade()["cases"][name]
    return c, np.array(c["rows"])


def yade_switches(name: str) -> dict:
    """YADE's conventions for a case: a facet's spring on a facet, a Wall's (our default) on a Wall."""
    floor = yade()["cases"][name]["floor"]
    return dict(wall_stiffness="yade_facet" if floor == "facet" else "sphere_radius", damping_velocity="yade",
                shear_geometry="yade_scgeom")


@cache
def ours(name: str, wall_stiffness: str, damping_velocity: str, shear_geometry: str) -> np.ndarray:
    """The case in our DEM, rows as YADE's: step, then per sphere x y z, v, w."""
    c, rows = case(name)
    m = yade()["material"]
    e, ratio, rho, r = m["youngs_modulus_pa"], m["stiffness_ratio"], m["density_kg_m3"], m["radius_m"]
    mu = math.tan(math.radians(c["friction_deg"]))
    # restitution 1: unused by the linear model; ks / kn = FrictMat.poisson is the linear model's poisson_ratio
    common = dict(contact_model="linear_cundall_strack", rolling_model="none", shear_geometry=shear_geometry)
    law_pp = pair_law(e, ratio, e, ratio, 1.0, mu, 0.0, **common)
    law_pw = pair_law(e, ratio, e, ratio, 1.0, mu, 0.0, against_wall=True, wall_stiffness=wall_stiffness, **common)
    spheres = c["spheres"]
    floor = [walls.plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))] if c["floor"] else []
    sim = Simulation([s["pos"] for s in spheres], r, rho, law_pp, law_pw, floor, c["dt_s"],
                     gravity_m_s2=(0.0, 0.0, -c["gravity_m_s2"]), velocities_m_s=[s["vel"] for s in spheres],
                     threads=1, local_damping=c["damping"], damping_velocity=damping_velocity, **FAR)
    sim.omega[:] = [s["spin"] for s in spheres]
    out, done = [], 0
    for step in rows[:, 0].astype(int):
        sim.run(step - done)
        done = step
        state = np.stack([sim.pos, sim.vel, sim.omega], axis=1)[np.argsort(sim.ids)]  # (sphere, group, xyz)
        out.append([step, *state.ravel()])
    return np.array(out)


def mismatch(name: str, **switches) -> dict[str, float]:
    """Largest |ours - YADE| over the case per group (position, velocity, spin), over YADE's largest |value|
    of that group (1 where YADE's is zero throughout: spin in a head-on drop)."""
    _, rows = case(name)
    got = ours(name, **{**yade_switches(name), **switches})
    n = (rows.shape[1] - 1) // 9
    diff = np.abs(got[:, 1:] - rows[:, 1:]).reshape(len(rows), n, 3, 3)
    size = np.abs(rows[:, 1:]).reshape(len(rows), n, 3, 3)
    return {g: float(diff[:, :, k].max() / (size[:, :, k].max() or 1.0)) for k, g in enumerate(GROUPS)}


def worst(name: str, **switches) -> float:
    return max(mismatch(name, **switches).values())


def test_damping_is_judged_at_the_step_in_yade():
    """A sphere released at rest 1 mm above a facet, local damping 0.2. YADE's NewtonIntegrator (cundallDamp2nd)
    judges the sign of each acceleration with v + a dt/2, the velocity at the step's time, so the fall from rest is
    damped from the first step: v1 = -(1 - l) g dt, where with the previous half step's velocity (0) the first
    kick is undamped, -g dt. damping_velocity "yade" then follows YADE through the fall and two bounces."""
    c, rows = case("drop_facet")
    g_dt = c["gravity_m_s2"] * c["dt_s"]
    assert rows[0, 6] == pytest.approx(-(1.0 - c["damping"]) * g_dt, rel=1e-12)  # YADE's first step
    assert ours("drop_facet", "yade_facet", "half_step", "yade_scgeom")[0, 6] == pytest.approx(-g_dt, rel=1e-12)
    assert worst("drop_facet") < TOL
    # the previous half step's sign: each turning point brakes one step too many, the first rebound is 1.2 %
    # faster (0.10355 m/s; YADE 0.10228, sqrt((1 - l) / (1 + l)) of the impact speed 0.10225), and the bounces
    # fall out of step
    off = mismatch("drop_facet", damping_velocity="half_step")
    assert off["position"] > 1e4 * TOL and off["velocity"] > 0.1


@pytest.mark.parametrize("floor, spring, other", [("facet", "yade_facet", "sphere_radius"),
                                                  ("wall", "sphere_radius", "yade_facet")])
def test_facet_and_wall_springs_are_yades(floor, spring, other):
    """YADE's facet takes its spring as a sphere of twice the grain's radius (Ig2_Facet_Sphere_ScGeom, kn =
    4/3 E R: wall_stiffness "yade_facet"), its Wall, the silo study's plug, as long as the grain's radius
    (Ig2_Wall_Sphere_ScGeom, kn = E R: our default "sphere_radius"). The same drop on each, each spring: the
    right one follows YADE, the other bounces out of step (0.25 % of the height, in the velocities wholly)."""
    name = f"drop_{floor}"
    assert worst(name, wall_stiffness=spring) < TOL
    off = mismatch(name, wall_stiffness=other)
    assert off["position"] > 1e4 * TOL and off["velocity"] > 0.1


@pytest.mark.parametrize("shear_geometry", ["projected", "yade_scgeom"])
def test_sliding_on_a_facet_has_our_lever_arm(shear_geometry):
    """Thrown along a facet without spin, damping 0.2: slides, then rolls. YADE's facet contact takes its
    velocity from the contact point (lever arm R - d/2, as ours; avoidGranularRatcheting is for two spheres
    only) and a flat facet's normal does not turn, so both shear geometries are YADE's here. A lever arm of R
    would change the spin by d / 2R = 2.3e-6 of it, 2000 TOL; our default damping sign changes it by 2e-4."""
    assert worst("slide_facet", shear_geometry=shear_geometry) < TOL
    assert mismatch("slide_facet", shear_geometry=shear_geometry, damping_velocity="half_step")["spin"] > 1e4 * TOL


def test_yade_turns_the_shear_force_with_the_twist():
    """Nudged along a facet so slowly that the contact sticks (below 0.15 of its Coulomb limit) and the grain
    rolls, spinning at 100 rad/s about the normal, no damping. YADE's ScGeom::rotate turns the stored shear force about the normal by half the pair's spin
    (the facet's is 0) each step, so the grain is pushed sideways and leaves the x-z plane; with the spring
    only projected, nothing turns it, and by symmetry it never leaves the plane."""
    _, rows = case("twist_facet")
    assert worst("twist_facet") < TOL
    projected = ours("twist_facet", "yade_facet", "yade", "projected")
    assert np.abs(projected[:, 5]).max() == 0.0  # vy
    assert np.abs(rows[:, 5]).max() > 0.1 * np.abs(rows[:, 4]).max()  # YADE's vy: 17 % of the largest vx
    assert mismatch("twist_facet", shear_geometry="projected")["velocity"] > 0.1


def test_oblique_pair_has_yades_lever_arms_and_turn():
    """Two spinning spheres meeting off-centre, friction 15 deg, no gravity or damping: the contact sticks while
    it loads (at 2/3 of its Coulomb limit) and slides as it unloads, its normal turning by 0.014 rad over 68
    steps. Between spheres YADE takes the contact velocity with full radii as lever arms and the translation
    scaled by (Ri + Rj) / distance (Ig2_Sphere_Sphere_ScGeom's default avoidGranularRatcheting), and turns the
    shear force with the normal and the twist; "yade_scgeom" does the same. Projected with lever arms R - d/2,
    the spins leave 2.3e-3 apart (measured with one part of YADE's at a time: 1.9e-3 from the lever arms, 7e-4
    from the turn)."""
    assert worst("oblique_pair") < TOL
    assert mismatch("oblique_pair", shear_geometry="projected")["spin"] > 1e5 * TOL


def test_switches_default_to_ours_and_are_refused_where_they_change_nothing():
    doc = config_to_dict(SiloConfig())
    assert (doc["contact"]["damping_velocity"], doc["contact"]["shear_geometry"]) == ("half_step", "projected")
    for key, value, needs in (("shear_geometry", "yade_scgeom", "contact.model"),
                              ("damping_velocity", "yade", "contact.nonviscous_damping = 0")):
        bad = config_to_dict(SiloConfig())
        bad["contact"][key] = value
        with pytest.raises(ConfigError, match=f"^contact.{key} = \"{value}\" is not allowed with {needs}") as err:
            config_from_dict(bad)
        assert "\n" not in str(err.value)
    good = config_to_dict(SiloConfig())
    good["contact"].update(model="linear_cundall_strack", shear_geometry="yade_scgeom", damping_velocity="yade",
                           nonviscous_damping=0.2)
    assert config_from_dict(good).contact.shear_geometry == "yade_scgeom"
    with pytest.raises(ValueError, match="linear model's only"):
        pair_law(1e7, 0.25, 1e7, 0.25, 0.5, 0.3, 0.0, shear_geometry="yade_scgeom")
    law = pair_law(1e7, 0.25, 1e7, 0.25, 0.5, 0.3, 0.0)
    with pytest.raises(ValueError, match="damping_velocity"):
        Simulation([[0.0, 0.0, 0.0]], 1e-3, 2500.0, law, law, [], 1e-6, damping_velocity="on_step", **FAR)
