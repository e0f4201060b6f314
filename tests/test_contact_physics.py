"""Single-contact physics of the Hertz-Mindlin law against analytic values (docs/physics.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem import walls
from dem.materials import hertz_contact_time_s, pair_law
from dem.simulation import Simulation

E_PA, NU, RHO, D_M = 8.95e8, 0.25, 2000.0, 1e-3  # the paper's proppant, 1 mm (physics.md check values)
E_WALL, NU_WALL = 2.08e9, 0.3
FAR = dict(domain_lo_m=(-1.0, -1.0, -1.0), domain_hi_m=(1.0, 1.0, 1.0))


def _collide(restitution, *, wall: bool, speed=1.0, dt=2e-9):
    """Head-on impact at `speed` (relative); returns (rebound ratio, contact time s, peak overlap / d)."""
    law_pp = pair_law(E_PA, NU, E_PA, NU, restitution, 0.3, 0.0)
    law_pw = pair_law(E_PA, NU, E_WALL, NU_WALL, restitution, 0.3, 0.0)
    gap = 2e-7
    if wall:
        pos = [[0.0, 0.0, 0.5 * D_M + gap]]
        vel = [[0.0, 0.0, -speed]]
        wall_rows = [walls.plane((0, 0, 0), (0, 0, 1))]
    else:
        pos = [[0.0, 0.0, 0.0], [0.0, 0.0, D_M + gap]]
        vel = [[0.0, 0.0, 0.5 * speed], [0.0, 0.0, -0.5 * speed]]
        wall_rows = []
    sim = Simulation(pos, 0.5 * D_M, RHO, law_pp, law_pw, wall_rows, dt, gravity_m_s2=(0, 0, 0),
                     velocities_m_s=vel, threads=1, **FAR)
    steps_in_contact, peak = 0, 0.0
    touched = False
    for _ in range(200_000):
        sim.run(1)
        overlap = (0.5 * D_M - sim.pos[0, 2]) if wall else (D_M - (sim.pos[1, 2] - sim.pos[0, 2]))
        if overlap > 0:
            touched = True
            steps_in_contact += 1
            peak = max(peak, overlap)
        elif touched:
            break
    v_after = sim.vel[0, 2] if wall else sim.vel[0, 2] - sim.vel[1, 2]
    return abs(v_after) / speed, steps_in_contact * dt, peak / D_M


@pytest.mark.parametrize("restitution", [0.3, 0.5, 0.9])
@pytest.mark.parametrize("wall", [False, True], ids=["particle-particle", "particle-wall"])
def test_head_on_restitution(restitution, wall):
    # The unclamped Tsuji dashpot gives the input restitution exactly for Hertz contacts (physics.md);
    # 0.5 % leaves room for the O(dt) integration error only.
    rebound, _, _ = _collide(restitution, wall=wall)
    assert rebound == pytest.approx(restitution, rel=5e-3)


@pytest.mark.parametrize("wall", [False, True], ids=["particle-particle", "particle-wall"])
def test_elastic_contact_time_is_hertz(wall):
    # e = 1: no dashpot, so the contact lasts Hertz's t_H = 2.868 (m*^2/(R* E*^2 v))^(1/5) (Johnson 1985).
    # The 2 % tolerance covers the step resolution (dt = 2 ns against ~15 us).
    _, t_contact, _ = _collide(1.0, wall=wall)
    m = RHO * math.pi / 6 * D_M**3
    if wall:
        law = pair_law(E_PA, NU, E_WALL, NU_WALL, 1.0, 0.3, 0.0)
        t_h = hertz_contact_time_s(m, 0.5 * D_M, law.e_eff_pa, 1.0)
    else:
        law = pair_law(E_PA, NU, E_PA, NU, 1.0, 0.3, 0.0)
        t_h = hertz_contact_time_s(0.5 * m, 0.25 * D_M, law.e_eff_pa, 1.0)
    assert t_contact == pytest.approx(t_h, rel=0.02)


def test_damped_contact_matches_reference_numbers():
    # physics.md: e = 0.5, 1 m/s, d = 1 mm, rho = 2000: contact time ~17.1 us (t_H is 15.6 us at e = 1).
    rebound, t_contact, _ = _collide(0.5, wall=False)
    assert t_contact == pytest.approx(17.1e-6, rel=0.02)
    assert rebound == pytest.approx(0.5, rel=5e-3)


def test_energy_conserved_elastic_frictionless():
    # e = 1, mu = 0: kinetic + gravitational + Hertz elastic energy (8/15 E* sqrt(R*) d^(5/2)) is constant.
    # A handful of spheres bounce in a box; 1e-4 relative drift is the Verlet error at 20+ steps/contact.
    law_pp = pair_law(E_PA, NU, E_PA, NU, 1.0, 0.0, 0.0, rolling_model="none")
    law_pw = pair_law(E_PA, NU, E_WALL, NU_WALL, 1.0, 0.0, 0.0, rolling_model="none")
    rng = np.random.default_rng(3)
    n = 20
    pos = np.column_stack([rng.uniform(-2e-3, 2e-3, n), rng.uniform(-2e-3, 2e-3, n), np.arange(n) * 1.2e-3 + 1e-3])
    vel = rng.normal(0.0, 0.2, (n, 3))
    box = [walls.plane((0, 0, 0), (0, 0, 1)), walls.frustum(3.5e-3, -0.01, 3.5e-3, 0.1)]
    dt = 2e-8
    sim = Simulation(pos, 0.5 * D_M, RHO, law_pp, law_pw, box, dt, velocities_m_s=vel, threads=1, **FAR)

    def energy():
        m = sim.mass
        # half-step velocities: average the kick to first order by re-evaluating at the same positions
        e = 0.5 * (m[:, None] * sim.vel**2).sum() + 0.2 * (m * sim.radius**2 * (sim.omega**2).sum(1)).sum()
        e += (m * 9.81 * sim.pos[:, 2]).sum()
        e_pp = law_pp.e_eff_pa
        for i in range(n):
            for j in range(i + 1, n):
                delta = D_M - np.linalg.norm(sim.pos[i] - sim.pos[j])
                if delta > 0:
                    e += 8.0 / 15.0 * e_pp * math.sqrt(0.25 * D_M) * delta**2.5
            delta = 0.5 * D_M - sim.pos[i, 2]
            if delta > 0:
                e += 8.0 / 15.0 * law_pw.e_eff_pa * math.sqrt(0.5 * D_M) * delta**2.5
            delta = 0.5 * D_M - (3.5e-3 - math.hypot(sim.pos[i, 0], sim.pos[i, 1]))
            if delta > 0:
                e += 8.0 / 15.0 * law_pw.e_eff_pa * math.sqrt(0.5 * D_M) * delta**2.5
        return e

    e0 = energy()
    sim.run(100_000)  # 2 ms: hundreds of collisions
    assert sim.n_active == n
    assert abs(energy() - e0) / e0 < 1e-4


def _slide(mu_roll, v0=0.14, mu=0.25, t_end=0.2, dt=1e-6):
    law_pw = pair_law(E_PA, NU, E_WALL, NU_WALL, 0.5, mu, mu_roll)
    law_pp = law_pw
    radius = 0.5 * D_M
    # start resting on the floor at the static overlap so no bounce disturbs the slide
    m = RHO * math.pi / 6 * D_M**3
    delta0 = (m * 9.81 / (4.0 / 3.0 * law_pw.e_eff_pa * math.sqrt(radius))) ** (2.0 / 3.0)
    sim = Simulation([[0.0, 0.0, radius - delta0]], radius, RHO, law_pp, law_pw,
                     [walls.plane((0, 0, 0), (0, 0, 1))], dt, velocities_m_s=[[v0, 0.0, 0.0]], threads=1, **FAR)
    times, vx, x = [], [], []
    step = 50
    for _ in range(round(t_end / dt / step)):
        sim.run(step)
        times.append(sim.time_s)
        vx.append(sim.vel[0, 0])
        x.append(sim.pos[0, 0])
    return np.array(times), np.array(vx), np.array(x)


def test_sliding_sphere_rolls_at_five_sevenths():
    # Slip ends at t = 2 v0 / (7 mu g) and then v = 5/7 v0 (no rolling friction): classical rigid-body result.
    v0, mu = 0.14, 0.25
    t, vx, _ = _slide(0.0, v0=v0, mu=mu, t_end=0.05)
    t_slip = 2 * v0 / (7 * mu * 9.81)
    after = t > 1.5 * t_slip
    assert np.allclose(vx[after], 5 / 7 * v0, rtol=5e-3)
    # during slip the sphere decelerates at mu g
    k = np.searchsorted(t, 0.5 * t_slip)
    assert vx[k] == pytest.approx(v0 - mu * 9.81 * t[k], rel=5e-3)


def test_cdt_rolling_friction_stopping_distance():
    # v0 = 0.14 m/s, mu = 0.25, mu_r = 0.01: slip phase then rolling deceleration (5/7) mu_r g.
    # Analytic: slip until v = w R with spin-up (5/2)(mu - mu_r) g / R, then v1^2 / (2 (5/7) mu_r g):
    # 0.07169 m in total (physics.md: 0.0717 m, LIGGGHTS 0.07177 m). 1 % tolerance as the issue states.
    v0, mu, mu_r, g = 0.14, 0.25, 0.01, 9.81
    t1 = v0 / (g * (mu + 2.5 * (mu - mu_r)))
    v1 = v0 - mu * g * t1
    distance = v0 * t1 - 0.5 * mu * g * t1**2 + v1**2 / (2 * 5 / 7 * mu_r * g)
    _, vx, x = _slide(mu_r, v0=v0, mu=mu, t_end=1.6)
    stopped = np.abs(vx) < 1e-3 * v0
    assert stopped.any(), "the sphere never stopped"
    assert x[np.argmax(stopped)] == pytest.approx(distance, rel=0.01)


def _roll_on_incline(alpha_deg, mu, mu_roll, rolling_model, t_end, dt=1e-6):
    """A sphere released at rest on a plane tilted by alpha (gravity tilted instead of the plane)."""
    alpha = math.radians(alpha_deg)
    g = 9.81
    law = pair_law(E_PA, NU, E_WALL, NU_WALL, 0.5, mu, mu_roll, rolling_model=rolling_model)
    radius = 0.5 * D_M
    m = RHO * math.pi / 6 * D_M**3
    delta0 = (m * g * math.cos(alpha) / (4.0 / 3.0 * law.e_eff_pa * math.sqrt(radius))) ** (2.0 / 3.0)
    sim = Simulation([[0.0, 0.0, radius - delta0]], radius, RHO, law, law, [walls.plane((0, 0, 0), (0, 0, 1))], dt,
                     gravity_m_s2=(g * math.sin(alpha), 0.0, -g * math.cos(alpha)), threads=1, **FAR)
    sim.run(round(t_end / dt))
    return sim


def test_incline_rolls_without_slip_at_five_sevenths_g():
    # Rolling without slip: a = (5/7) g (sin a - mu_r cos a) when mu >= (2/7) tan a + (5/7) mu_r (physics.md).
    # 10 deg, mu 0.5, mu_r 0.01: x(t) = a t^2 / 2; 0.5 % covers the start-up of the contact.
    alpha, mu_r, t = 10.0, 0.01, 0.05
    sim = _roll_on_incline(alpha, 0.5, mu_r, "cdt", t)
    a = 5 / 7 * 9.81 * (math.sin(math.radians(alpha)) - mu_r * math.cos(math.radians(alpha)))
    assert sim.pos[0, 0] == pytest.approx(0.5 * a * t**2, rel=5e-3)
    # no slip: contact-point speed ~0 (v = w R)
    assert sim.vel[0, 0] == pytest.approx(sim.omega[0, 1] * 0.5 * D_M, rel=1e-3)


def test_epsd_holds_a_sphere_on_a_gentle_slope_cdt_does_not():
    # On a slope with tan a < mu_r the rolling resistance can hold a sphere (Ai et al. 2011): EPSD's spring
    # torque does; CDT's constant torque only acts against an existing spin, so the sphere creeps
    # (physics.md: "it cannot hold a sphere at rest"). 0.3 deg slope, mu_r = 0.1 (tan 0.3 deg = 0.0052).
    t = 0.05
    held = _roll_on_incline(0.3, 0.5, 0.1, "epsd", t)
    crept = _roll_on_incline(0.3, 0.5, 0.1, "cdt", t)
    free_roll = 0.5 * 5 / 7 * 9.81 * math.sin(math.radians(0.3)) * t**2  # distance with no resistance
    assert abs(held.pos[0, 0]) < 1e-3 * free_roll
    # CDT's chattering torque lets it creep downhill (measured ~5x EPSD's elastic deflection at 0.05 s)
    assert crept.pos[0, 0] > 3 * abs(held.pos[0, 0])


# ---- the two conventions LIGGGHTS 3.8 computes otherwise (docs/physics.md; studies/agreement) -----------

def _roll_and_twist(rolling_model, v0, twist_rad_s, mu_r, t_end, dt=1e-6):
    """A sphere rolling without slip along x on the floor while it spins about the vertical (the contact
    normal); returns (x(t_end), the twist spin at t_end)."""
    law = pair_law(E_PA, NU, E_WALL, NU_WALL, 0.5, 0.5, mu_r, rolling_model=rolling_model)
    radius = 0.5 * D_M
    m = RHO * math.pi / 6 * D_M**3
    delta0 = (m * 9.81 / (4.0 / 3.0 * law.e_eff_pa * math.sqrt(radius))) ** (2.0 / 3.0)
    sim = Simulation([[0.0, 0.0, radius - delta0]], radius, RHO, law, law, [walls.plane((0, 0, 0), (0, 0, 1))], dt,
                     velocities_m_s=[[v0, 0.0, 0.0]], threads=1, **FAR)
    sim.omega[0] = (0.0, v0 / radius, twist_rad_s)  # v = w_y R: no slip at the start
    sim.run(round(t_end / dt))
    return sim.pos[0, 0], sim.omega[0, 2]


def test_cdt_brakes_a_twisting_sphere_like_a_plain_one_liggghts_cdt_does_not():
    # Published CDT (Ai et al. 2011 model A; Zhou et al. 1999): a torque of size mu_r Fn R against the
    # rolling, so a rolling sphere stops after v0^2 / (2 a0), a0 = (5/7) mu_r g, whatever it spins about
    # the contact normal (no torque acts on that spin). LIGGGHTS 3.8's cdt takes the torque along the whole
    # spin and drops its normal part: size mu_r Fn R w_t/|w|, so a0 becomes a0 v / sqrt(v^2 + c^2), c = twist
    # R, and the sphere rolls d = (v0 sqrt(v0^2 + c^2) + c^2 asinh(v0 / c)) / (2 a0) (2.30 d0 at c = v0),
    # approached exponentially with time constant c / a0. 1 %: the start-up of the contact, and (LIGGGHTS
    # form) the 0.3 % still to roll at t_end = 0.6 s (8 time constants).
    v0, mu_r, g = 0.05, 0.1, 9.81
    radius = 0.5 * D_M
    twist = v0 / radius
    a0 = 5 / 7 * mu_r * g
    x_cdt, twist_cdt = _roll_and_twist("cdt", v0, twist, mu_r, t_end=0.2)
    assert x_cdt == pytest.approx(v0**2 / (2 * a0), rel=0.01)
    c = twist * radius
    x_lig, twist_lig = _roll_and_twist("cdt_liggghts", v0, twist, mu_r, t_end=0.6)
    assert x_lig == pytest.approx((v0 * math.hypot(v0, c) + c**2 * math.asinh(v0 / c)) / (2 * a0), rel=0.01)
    # neither model puts a torque on the twist: it is kept (to the contact's tiny tangential coupling)
    assert twist_cdt == pytest.approx(twist, rel=1e-6) and twist_lig == pytest.approx(twist, rel=1e-6)


def test_coulomb_caps_the_whole_tangential_force_the_spring_cap_lets_the_dashpot_exceed_it():
    # Coulomb's law |Ft| <= mu |Fn| for the whole tangential force (Cundall & Strack 1979; EDEM's
    # Hertz-Mindlin no slip): with a spring force of 0.9 mu Fn and a dashpot force of 0.5 mu Fn on top, the
    # default cap returns exactly mu Fn. LIGGGHTS 3.8's history model caps the spring alone and adds the
    # dashpot while the spring is below the cap: 1.4 mu Fn. dt = 1e-15 s keeps the spring's own increment
    # out of the numbers (relative 1e-9).
    from dem.contact import hertz_mindlin
    from dem.materials import P_DAMP_T

    mu = 0.5
    r_eff, m_eff, delta = 0.25 * D_M, 0.5 * RHO * math.pi / 6 * D_M**3, 1e-6
    sqrt_rd = math.sqrt(r_eff * delta)
    for cap, expected in (("total", 1.0), ("spring", 1.4)):
        law = pair_law(E_PA, NU, E_PA, NU, 0.5, mu, 0.0, tangential_cap=cap)
        p = law.as_array()
        fn = 4 / 3 * law.e_eff_pa * sqrt_rd * delta
        st = 8 * law.g_eff_pa * sqrt_rd
        gamma_t = p[P_DAMP_T] * math.sqrt(sqrt_rd * m_eff)  # -2 sqrt(5/6) beta sqrt(St m*)
        spring = 0.9 * mu * fn / st  # spring force +0.9 mu Fn along x: s = -Ft/St
        vt = -0.5 * mu * fn / gamma_t  # dashpot force -gamma_t vt = +0.5 mu Fn along x
        out = hertz_mindlin(delta, 0.0, 0.0, 1.0, vt, 0.0, 0.0, -spring, 0.0, 0.0, r_eff, m_eff, p, 1e-15)
        assert out[0] == pytest.approx(fn, rel=1e-12)  # no normal motion: Fn = kn delta
        assert math.hypot(out[2], out[3], out[4]) == pytest.approx(expected * mu * fn, rel=1e-9)
