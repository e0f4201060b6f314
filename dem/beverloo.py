"""Beverloo's correlation for the mass discharge rate of a silo: the one home of the formula.

W = C rho_b sqrt(g) (D0 - k d)^2.5 (Beverloo, Leniger & van de Velde 1961, Chem. Eng. Sci. 15, 260), with
the bulk density rho_b = bulk_fraction x the grain density. docs/physics.md takes C = 0.58 (0.55-0.65),
k = 1.5 for spheres and rho_b = 0.6 rho for this silo. Used by `bayescal.testing` (the analytic stand-in for
the DEM), the fidelity study's size fit (studies/fidelity/analyse.py) and the physics tests.

Pure functions of numbers or NumPy arrays (they broadcast); no Numba.
"""

from __future__ import annotations

import math

from dem.constants import GRAVITY_M_S2

C_SPHERES = 0.58  # Beverloo's constant (docs/physics.md: 0.55-0.65)
K_SPHERES = 1.5  # the empty-annulus width in grain diameters, for spheres
BULK_FRACTION = 0.6  # rho_b / rho for this silo


def beverloo_rate_kg_s(density_kg_m3, outlet_diameter_m, grain_diameter_m, C: float = C_SPHERES,
                       k: float = K_SPHERES, bulk_fraction: float = BULK_FRACTION, g_m_s2: float = GRAVITY_M_S2):
    """Mass discharge rate W = C rho_b sqrt(g) (D0 - k d)^2.5 in kg/s, rho_b = bulk_fraction x density."""
    # C bulk_fraction rho in this order: the bits bayescal.testing's rates have always had
    return C * bulk_fraction * density_kg_m3 * math.sqrt(g_m_s2) * (outlet_diameter_m - k * grain_diameter_m) ** 2.5


def beverloo_constant(rate_kg_s, density_kg_m3, outlet_diameter_m, grain_diameter_m, k: float = K_SPHERES,
                      bulk_fraction: float = BULK_FRACTION, g_m_s2: float = GRAVITY_M_S2):
    """C of a measured rate: the inverse of `beverloo_rate_kg_s`, W / (rho_b sqrt(g) (D0 - k d)^2.5)."""
    return rate_kg_s / (_bulk_scale(density_kg_m3, bulk_fraction, g_m_s2)
                        * (outlet_diameter_m - k * grain_diameter_m) ** 2.5)


def beverloo_constant_from_slope(slope, density_kg_m3, bulk_fraction: float = BULK_FRACTION,
                                 g_m_s2: float = GRAVITY_M_S2):
    """C from the slope a of the linear form W^0.4 = a (D0 - k d) (a in (kg/s)^0.4 per m): a^2.5 / (rho_b sqrt(g))."""
    return slope ** 2.5 / _bulk_scale(density_kg_m3, bulk_fraction, g_m_s2)


def bulk_density_kg_m3(density_kg_m3, bulk_fraction: float = BULK_FRACTION):
    """The bulk density Beverloo's law takes: rho_b = bulk_fraction x the grain density."""
    return bulk_fraction * density_kg_m3


def _bulk_scale(density_kg_m3, bulk_fraction: float, g_m_s2: float):
    """rho_b sqrt(g)."""
    return bulk_density_kg_m3(density_kg_m3, bulk_fraction) * math.sqrt(g_m_s2)


def beverloo_size_factor(outlet_diameter_m, grain_diameter_m, reference_grain_diameter_m, k: float = K_SPHERES):
    """W(d) / W(d_ref) at one outlet: ((D0 - k d) / (D0 - k d_ref))^2.5; C, rho_b and g cancel."""
    return ((outlet_diameter_m - k * grain_diameter_m) / (outlet_diameter_m - k * reference_grain_diameter_m)) ** 2.5


def beverloo_size_factor_dlog_dk(outlet_diameter_m, grain_diameter_m, reference_grain_diameter_m, k: float = K_SPHERES):
    """d ln(size factor) / dk = 2.5 (d_ref / (D0 - k d_ref) - d / (D0 - k d)), for propagating k's uncertainty."""
    return 2.5 * (reference_grain_diameter_m / (outlet_diameter_m - k * reference_grain_diameter_m)
                  - grain_diameter_m / (outlet_diameter_m - k * grain_diameter_m))
