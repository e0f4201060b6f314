"""The column layout's cheap simulator and its fine twin: what an SBC replication's data come from.

A stand-in for the DEM whose form is NOT the surrogate's, so that the SBC can see the surrogate and the
ratio model being wrong (issue 27: the earlier stand-in had log W linear in mu0 and mur and a ratio flat in
mur, the very forms the GP and the ratio cap assume):

    W_design(theta) = W_B(rho) A (1 + B exp(-mu0 / MU0_SCALE)) exp(-k(mu0) mur) (1 + C_CR (cr - 0.5)(1 - mu0))
    k(mu0)          = K_ROLL + K_ROLL_LOW exp(-mu0 / MU0_ROLL_SCALE)

W_B is Beverloo's law for this silo (:func:`dem.beverloo.beverloo_rate_kg_s`, 1 mm grains, 35 mm outlet), so
W is proportional to rho exactly, as the shipped layout assumes and carries. log W saturates in mu0 (most of
the change below mu0 ~ 0.3, flat above, like a Beverloo constant falling to its rough-grain value), rolling
friction matters more where sliding friction is low (k(mu0): an interaction), and restitution interacts with
mu0. A, B, k are set so that at rho = 2000 kg/m3 the rates are those of the shipped design model at its pair
points to within 3 % (0.405, 0.321, 0.302, 0.300 kg/s at the pairs p08, p01, p05, p09 against 0.405, 0.316,
0.308, 0.300 measured: experiments/proppant_column_pairs.csv).

The fine twin (the paper's procedure) is the design rate times :func:`fine_over_design`,

    r(mu0, mur) = R_FLOOR + R_LOW exp(-(mu0 - 0.05) / R_MU0_SCALE) (1 + R_MUR (mur - 0.05)),

concentrated at low mu0 like the real pairs (1.11 at mu0 0.05, mur 0.05; 1.005-1.012 from mu0 0.44 up, the
real pairs 1.00-1.02) and, unlike the ratio model's assumptions, not flat in mur. With a density exponent e
(a study's setting ``twin_density_exponent``; 0 in the studies made before it), the excess over the floor
scales as (rho / R_RHO_PAIRS)^e: the real pair repeated at rho 3000 (p10) has 1.051 against 1.107 at rho 2000,
an excess halved by a bed 2/3 as high, e = ln(0.051 / 0.107) / ln 1.5 = R_RHO_EXPONENT. Neither is a physical
model.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dem.beverloo import beverloo_rate_kg_s

GRAIN_M, OUTLET_M = 1e-3, 0.035
A, B, MU0_SCALE = 0.723, 0.723, 0.15
K_ROLL, K_ROLL_LOW, MU0_ROLL_SCALE = 1.5, 3.0, 0.2
C_CR = 0.04
R_FLOOR, R_LOW, R_MU0_SCALE, R_MUR = 1.005, 0.105, 0.10, 2.0
R_RHO_PAIRS, R_RHO_EXPONENT = 2000.0, -1.83  # the pairs' density; the excess's exponent in rho (module doc)
DESIGN_NOISE = 0.01  # relative run-to-run scatter of a design run (the shipped design model's: ~0.95 %)
FINE_NOISE = 0.002  # and of a fine (paper's procedure) run


def design_rate_kg_s(mu0, mur, rho, cr):
    """Noise-free design-model rate (kg/s) of the stand-in; broadcasts over arrays."""
    mu0, mur, rho, cr = (np.asarray(v, dtype=float) for v in (mu0, mur, rho, cr))
    k = K_ROLL + K_ROLL_LOW * np.exp(-mu0 / MU0_ROLL_SCALE)
    friction = A * (1.0 + B * np.exp(-mu0 / MU0_SCALE)) * np.exp(-k * mur) * (1.0 + C_CR * (cr - 0.5) * (1.0 - mu0))
    return beverloo_rate_kg_s(rho, OUTLET_M, GRAIN_M) * friction


def fine_over_design(mu0, mur, rho=R_RHO_PAIRS, density_exponent: float = 0.0):
    """The twin's fine/design ratio r(mu0, mur) (module doc), its excess over the floor times
    (rho / R_RHO_PAIRS)^density_exponent."""
    mu0, mur, rho = (np.asarray(v, dtype=float) for v in (mu0, mur, rho))
    excess = R_LOW * np.exp(-(mu0 - 0.05) / R_MU0_SCALE) * (1.0 + R_MUR * (mur - 0.05))
    return R_FLOOR + excess * (rho / R_RHO_PAIRS) ** density_exponent


def rates(exp, theta) -> np.ndarray:
    """Design-model rates at rows of theta (the experiment's parameter order)."""
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    return design_rate_kg_s(*(theta[:, exp.names.index(n)] for n in ("mu0", "mur", "rho", "cr")))


def ratio(exp, theta, density_exponent: float = 0.0) -> np.ndarray:
    """The twin's ratio at rows of theta."""
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    return fine_over_design(*(theta[:, exp.names.index(n)] for n in ("mu0", "mur", "rho")),
                            density_exponent=density_exponent)


def twin_pairs(exp, rng: np.random.Generator, density_exponent: float = 0.0):
    """Paired runs of the stand-in and its fine twin at the experiment's own pair points, each with its
    scatter and that scatter as its standard error (as the real pairs carry theirs)."""
    paired = exp.correction.paired
    g = rates(exp, paired.theta)
    fine = g * ratio(exp, paired.theta, density_exponent) * (1 + FINE_NOISE * rng.standard_normal(len(g)))
    design = g * (1 + DESIGN_NOISE * rng.standard_normal(len(g)))
    return replace(paired, design_rate_kg_s=tuple(map(float, design)), fine_rate_kg_s=tuple(map(float, fine)),
                   design_stderr_kg_s=tuple(map(float, DESIGN_NOISE * design)),
                   fine_stderr_kg_s=tuple(map(float, FINE_NOISE * fine)), file=None, sha256=None)
