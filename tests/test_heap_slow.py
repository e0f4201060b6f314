"""The heap's angle as physics (issue 28 item 1): friction and rolling friction raise it, a frictionless heap
slumps, density does not matter at fixed dimensionless stiffness. `pytest -m slow tests/test_heap_slow.py`:
seven heaps of 1500 grains, a few minutes each on one core.

The heap: experiments/design-heap.toml (3 mm grains, 10x lowered stiffness) with 1500 grains in a 45 mm
cylinder (15 d) on a 120 mm base: a heap ~7 diameters high, whose angle's standard error (the sectors'
spread) is ~0.5-1 degree. A difference is "real" beyond 3 combined standard errors (two-sided, ~0.3 % by
chance for independent normal estimates) and at least 3 degrees. Those standard errors are one heap's
azimuthal spread, not the seed-to-seed scatter (docs/physics.md, "The angle"): where two runs should give the
same heap (the density test) they differ by realisation, so that test's tolerance is the measured seed scatter.
"""

from __future__ import annotations

import functools
import math
import tomllib
from pathlib import Path

import pytest

from dem.config import config_from_dict
from dem.heap import run_heap

pytestmark = pytest.mark.slow

DESIGN_HEAP = Path(__file__).resolve().parents[1] / "experiments" / "design-heap.toml"
SEED = 1
# the heap angle's seed-to-seed sd at 1500 grains, the largest measured (studies/agreement_heap/results.md,
# matrix series: 0.15-1.26 deg ours, 0.46-1.09 deg LIGGGHTS over 2-6 seeds)
SEED_SD_DEG = 1.3


@functools.cache
def heap(mu0: float, mu_roll: float, density_kg_m3: float = 2000.0, youngs_factor: float = 1.0,
         settle_time_s: float = 0.35, rest_guard_j: float | None = None):
    """One heap run (cached: the tests share a parameter set's run), its angle printed for the record
    (`pytest -m slow -rP`)."""
    doc = tomllib.loads(DESIGN_HEAP.read_text())
    doc["particles"].update(count=1500, density_kg_m3=density_kg_m3,
                            youngs_modulus_pa=doc["particles"]["youngs_modulus_pa"] * youngs_factor)
    # the wall's too, so the particle-wall E* (1 / E* = (1 - nu_p^2) / E_p + (1 - nu_w^2) / E_w) scales with it
    doc["wall"]["youngs_modulus_pa"] = doc["wall"]["youngs_modulus_pa"] * youngs_factor
    doc["particle_particle"].update(static_friction=mu0, rolling_friction=mu_roll)
    doc["heap"].update(cylinder_diameter_m=0.045, base_diameter_m=0.12, settle_time_s=settle_time_s,
                       rest_max_time_s=3.0, kinetic_energy_per_particle_j=rest_guard_j)
    res = run_heap(config_from_dict(doc), threads=1, seed=SEED)
    print(f"heap mu0 {mu0} mur {mu_roll} rho {density_kg_m3} E x{youngs_factor}: {res.status} {res.reason} "
          f"angle {res.angle_deg} +- {res.angle_stderr_deg} deg, wall {res.wall_s:.0f} s, "
          f"fit {res.summary['angle_fit'] and res.summary['angle_fit']['angle_deg']} deg, "
          f"height {res.summary['angle_fit'] and res.summary['angle_fit']['heap_height_m']} m, lost {res.summary['n_lost']}")
    return res


def apart(a, b) -> float:
    """Difference of two angles in units of their combined standard error."""
    return (b.angle_deg - a.angle_deg) / math.hypot(a.angle_stderr_deg, b.angle_stderr_deg)


def test_a_frictionless_heap_slumps():
    """No sliding or rolling friction: the grains flow off each other and over the base; no heap stands.
    Measured: the bed never quite comes to rest in the standing cylinder (kinetic energy per grain 1.0e-9 J
    after 0.35 s, 5.0e-10 J after 1 s, against the default guard of 8.3e-11 J, 1e-4 m g d), and after the lift
    the grains are still spreading 3 s later (1.7e-8 J per grain), 3 grains high, the surface at 9.7 degrees
    and falling (the base's glued grains trap the bottom layers; frictionless sphere packings keep a
    macroscopic friction near 0.1 too, ~6 degrees: Peyneau & Roux 2008, Phys. Rev. E 78, 011307). So the check
    is on the heap as it nearly stops: the rest guard 2e-8 J per grain, just above the energy measured 3 s after
    the lift (the rest window), so the run comes to rest in it; the angle: under 12 degrees, 0.6 of the least
    frictional heap here (mu0 0.2, mur 0.05: 19.6 degrees). A failed run or a heap with no angle fails the test
    (before, both passed it). Not rerun since the guard was raised from 1.5e-9 J (the angle 9.7 degrees at 3 s
    is the measured one)."""
    res = heap(0.0, 0.0, settle_time_s=0.5, rest_guard_j=2e-8)
    assert res.status == "ok", res.reason
    assert math.isfinite(res.angle_deg) and res.angle_deg < 12.0, res.summary["angle_fit"]["sector_angles_deg"]


def test_the_angle_rises_with_sliding_friction():
    low, high = heap(0.2, 0.05), heap(0.6, 0.05)
    assert low.status == high.status == "ok", (low.reason, high.reason)
    assert high.angle_deg - low.angle_deg > 3.0 and apart(low, high) > 3.0, (low.angle_deg, high.angle_deg)


def test_the_angle_rises_with_rolling_friction():
    low, high = heap(0.4, 0.0), heap(0.4, 0.15)
    assert low.status == high.status == "ok", (low.reason, high.reason)
    assert high.angle_deg - low.angle_deg > 3.0 and apart(low, high) > 3.0, (low.angle_deg, high.angle_deg)


def test_density_does_not_matter_at_fixed_dimensionless_stiffness():
    """rho doubled with both E doubled (the grains' and the wall's, so the particle-particle and particle-wall
    E* both double): E* / (rho g d), the restitution's damping ratio, the time step over the contact time and
    the rest guard over m g d are all unchanged, so the equations of motion are the same up to rounding, which
    the heap's chaotic flow amplifies to a different realisation: the two angles differ as two seeds do, by a
    difference of sd sqrt(2) SEED_SD_DEG, so within 3 of those (5.5 degrees; two-sided: the check fails if
    density mattered either way). Not the angles' own standard errors: those are each heap's azimuthal spread,
    not its seed scatter."""
    base, heavy = heap(0.4, 0.05), heap(0.4, 0.05, density_kg_m3=4000.0, youngs_factor=2.0)
    assert base.status == heavy.status == "ok", (base.reason, heavy.reason)
    tolerance_deg = 3.0 * math.sqrt(2.0) * SEED_SD_DEG
    assert abs(heavy.angle_deg - base.angle_deg) < tolerance_deg, (base.angle_deg, heavy.angle_deg)
