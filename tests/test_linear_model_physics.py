"""YADE's linear "ball" contact (FrictMat + Cundall-Strack) and non-viscous damping against analytic values.

docs/physics.md: kn = 2 Ea Ra Eb Rb / (Ea Ra + Eb Rb), ks = nu kn, no dashpot, Coulomb cap mu Fn; the
integrator's non-viscous damping scales each force component by 1 - lambda sign(F v).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem import walls
from dem.materials import linear_contact_time_s, pair_law
from dem.simulation import Simulation

E_PA, NU, RHO, D_M = 5e6, 0.25, 5100.0, 1e-3  # the paper's YADE proppant with the E its time step implies
E_WALL, NU_WALL = 2.08e9, 0.3
FAR = dict(domain_lo_m=(-1.0, -1.0, -1.0), domain_hi_m=(1.0, 1.0, 1.0))
MASS = RHO * math.pi / 6 * D_M**3


def _laws(mu=0.3, mu_roll=0.0):
    pp = pair_law(E_PA, NU, E_PA, NU, 0.5, mu, mu_roll, contact_model="linear_cundall_strack")
    pw = pair_law(E_PA, NU, E_WALL, NU_WALL, 0.5, mu, mu_roll, contact_model="linear_cundall_strack",
                  against_wall=True)
    return pp, pw


def _collide(*, wall: bool, damping=0.0, speed=0.5, dt=2e-8, damping_velocity="half_step"):
    """Head-on impact without gravity; returns (rebound ratio, contact time s)."""
    law_pp, law_pw = _laws()
    gap = 1e-7
    if wall:
        pos, vel = [[0.0, 0.0, 0.5 * D_M + gap]], [[0.0, 0.0, -speed]]
        rows = [walls.plane((0, 0, 0), (0, 0, 1))]
    else:
        pos = [[0.0, 0.0, 0.0], [0.0, 0.0, D_M + gap]]
        vel = [[0.0, 0.0, 0.5 * speed], [0.0, 0.0, -0.5 * speed]]
        rows = []
    sim = Simulation(pos, 0.5 * D_M, RHO, law_pp, law_pw, rows, dt, gravity_m_s2=(0, 0, 0), velocities_m_s=vel,
                     threads=1, local_damping=damping, damping_velocity=damping_velocity, **FAR)
    steps, touched = 0, False
    for _ in range(400_000):
        sim.run(1)
        overlap = (0.5 * D_M - sim.pos[0, 2]) if wall else (D_M - (sim.pos[1, 2] - sim.pos[0, 2]))
        if overlap > 0:
            touched, steps = True, steps + 1
        elif touched:
            break
    v_after = sim.vel[0, 2] if wall else sim.vel[0, 2] - sim.vel[1, 2]
    return abs(v_after) / speed, steps * dt


def test_series_spring_stiffness():
    law_pp, law_pw = _laws()
    r = 0.5 * D_M
    # two equal spheres: kn = 2 E R R / (E R + E R) = E R, reached as kn_per_radius * R* with R* = R/2
    assert law_pp.kn_per_radius_pa * 0.5 * r == pytest.approx(E_PA * r, rel=1e-12)
    assert law_pp.ks_per_radius_pa == pytest.approx(NU * law_pp.kn_per_radius_pa, rel=1e-12)
    # against a wall both spring lengths are R: kn = 2 Ep Ew R / (Ep + Ew)
    assert law_pw.kn_per_radius_pa * r == pytest.approx(2 * E_PA * E_WALL * r / (E_PA + E_WALL), rel=1e-12)


@pytest.mark.parametrize("wall", [False, True], ids=["particle-particle", "particle-wall"])
def test_undamped_linear_contact_is_elastic_with_half_period(wall):
    # No dashpot: the sphere leaves at its impact speed after half an oscillation, pi sqrt(m*/kn),
    # whatever the speed. Tolerances: 0.1 % on the rebound (symplectic Euler is energy-stable) and 1 % on
    # the time (dt = 20 ns against ~70 us).
    law_pp, law_pw = _laws()
    rebound, t_contact = _collide(wall=wall)
    r = 0.5 * D_M
    t_c = linear_contact_time_s(MASS, law_pw.kn_per_radius_pa * r) if wall else \
        linear_contact_time_s(0.5 * MASS, law_pp.kn_per_radius_pa * 0.5 * r)
    assert rebound == pytest.approx(1.0, rel=1e-3)
    assert t_contact == pytest.approx(t_c, rel=0.01)


@pytest.mark.parametrize("damping_velocity", ["half_step", "yade"])
@pytest.mark.parametrize("damping", [0.1, 0.2, 0.4])
def test_nonviscous_damping_restitution(damping, damping_velocity):
    # With lambda the spring pushes with (1 + lambda) k while it brakes the sphere and (1 - lambda) k while it
    # throws it back: 1/2 m v0^2 = 1/2 (1 + l) k d^2 and 1/2 m v1^2 = 1/2 (1 - l) k d^2, so
    # e = sqrt((1 - l) / (1 + l)) (0.8165 at the paper's 0.2). 0.5 % covers the sign flips at the turning point;
    # at ~3600 steps per contact it holds whichever velocity the sign is judged with (YADE's, at the step's
    # time, or the previous half step's: docs/physics.md, "Three conventions YADE computes otherwise").
    rebound, _ = _collide(wall=True, damping=damping, damping_velocity=damping_velocity)
    assert rebound == pytest.approx(math.sqrt((1 - damping) / (1 + damping)), rel=5e-3)


def test_nonviscous_damping_slows_free_fall():
    # physics.md: the damping acts on the total force, gravity included, so free fall runs at (1 - l) g.
    law_pp, law_pw = _laws()
    sim = Simulation([[0.0, 0.0, 0.5]], 0.5 * D_M, RHO, law_pp, law_pw, [], 1e-5, threads=1, local_damping=0.2,
                     velocities_m_s=[[0.0, 0.0, -0.1]], **FAR)
    sim.run(10_000)  # 0.1 s
    assert sim.vel[0, 2] == pytest.approx(-0.1 - 0.8 * 9.81 * 0.1, rel=1e-9)


def test_linear_sliding_sphere_rolls_at_five_sevenths():
    # The Coulomb cap mu Fn is the same as in Hertz-Mindlin, so the rigid-body result holds: slip ends at
    # t = 2 v0 / (7 mu g), then v = 5/7 v0. Tolerances: 1 % on v (spring oscillation), 5 % on the time.
    v0, mu = 0.14, 0.25
    law_pp, law_pw = _laws(mu=mu)
    r = 0.5 * D_M
    delta0 = MASS * 9.81 / (law_pw.kn_per_radius_pa * r)
    dt = 1e-6
    sim = Simulation([[0.0, 0.0, r - delta0]], r, RHO, law_pp, law_pw, [walls.plane((0, 0, 0), (0, 0, 1))], dt,
                     velocities_m_s=[[v0, 0.0, 0.0]], threads=1, **FAR)
    t, vx, slip = [], [], []
    for _ in range(400):
        sim.run(50)
        t.append(sim.time_s)
        vx.append(sim.vel[0, 0])
        slip.append(sim.vel[0, 0] - r * sim.omega[0, 1])
    t, vx, slip = map(np.asarray, (t, vx, slip))
    t_roll = 2 * v0 / (7 * mu * 9.81)
    t_end = t[np.argmax(np.abs(slip) < 1e-3 * v0)]
    assert t_end == pytest.approx(t_roll, rel=0.05)
    assert vx[-1] == pytest.approx(5 / 7 * v0, rel=0.01)


def test_yade_facet_wall_spring_is_four_thirds_e_r():
    """contact.wall_stiffness = "yade_facet": YADE's sphere-facet geometry takes the facet as a sphere of twice
    the grain's radius, so with one material kn = 2 E R E 2R / (E R + E 2R) = 4/3 E R (against a YADE Wall and
    our default, E R); ks keeps ks / kn = nu. A head-on impact on a plane then lasts pi sqrt(m / (4/3 E R)),
    sqrt(3/4) of the default's (1 %: dt 20 ns against ~60 us)."""
    r = 0.5 * D_M
    facet = pair_law(E_PA, NU, E_PA, NU, 0.5, 0.3, 0.0, contact_model="linear_cundall_strack", against_wall=True,
                     wall_stiffness="yade_facet")
    wall = pair_law(E_PA, NU, E_PA, NU, 0.5, 0.3, 0.0, contact_model="linear_cundall_strack", against_wall=True)
    assert facet.kn_per_radius_pa * r == pytest.approx(4.0 / 3.0 * E_PA * r, rel=1e-12)
    assert wall.kn_per_radius_pa * r == pytest.approx(E_PA * r, rel=1e-12)
    assert facet.ks_per_radius_pa == pytest.approx(NU * facet.kn_per_radius_pa, rel=1e-12)
    law_pp, _ = _laws()
    sim = Simulation([[0.0, 0.0, r + 1e-7]], r, RHO, law_pp, facet, [walls.plane((0, 0, 0), (0, 0, 1))], 2e-8,
                     gravity_m_s2=(0, 0, 0), velocities_m_s=[[0.0, 0.0, -0.5]], threads=1, **FAR)
    steps, touched = 0, False
    for _ in range(400_000):
        sim.run(1)
        if r - sim.pos[0, 2] > 0:
            touched, steps = True, steps + 1
        elif touched:
            break
    assert steps * 2e-8 == pytest.approx(linear_contact_time_s(MASS, 4.0 / 3.0 * E_PA * r), rel=0.01)


def test_wall_stiffness_switch_is_the_linear_models_only():
    from dem.config import ConfigError, SiloConfig, config_from_dict, config_to_dict

    doc = config_to_dict(SiloConfig())
    doc["contact"]["wall_stiffness"] = "yade_facet"
    with pytest.raises(ConfigError, match="contact.wall_stiffness"):
        config_from_dict(doc)
    doc["contact"]["model"] = "linear_cundall_strack"
    assert config_from_dict(doc).contact.wall_stiffness == "yade_facet"
