"""Physical constants and conventions the scenarios share, each with one home: the silo, the heap, the config's
time-step check, the engine's default gravity and Beverloo's correlation all read them from here."""

from __future__ import annotations

# standard gravity (the silo paper's and the LIGGGHTS decks' value)
GRAVITY_M_S2 = 9.81
# a bed is at rest when its mean kinetic energy per grain is below this many m g d (m, d: the mean grain's mass
# and diameter): a grain moving ~1 % of sqrt(g d), the silo's settle and the heap's rest guard by default
REST_KE_FACTOR = 1e-4


def rest_ke_guard_j(mean_mass_kg: float, mean_radius_m: float) -> float:
    """The default rest guard REST_KE_FACTOR m g d of the mean grain (d = 2 x its radius), in J per grain; the
    product in this order, which the silo and the heap computed before this function existed (same bits)."""
    return REST_KE_FACTOR * mean_mass_kg * GRAVITY_M_S2 * 2.0 * mean_radius_m
