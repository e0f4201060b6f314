"""Effective contact properties and time-step limits for the two contact models.

Hertz-Mindlin formulas follow the EDEM theory reference and LIGGGHTS' `model hertz` (summarised with the
checked numbers in ``docs/physics.md``):

* 1/E* = (1-nu_i^2)/E_i + (1-nu_j^2)/E_j
* 1/G* = 2(2-nu_i)(1+nu_i)/E_i + 2(2-nu_j)(1+nu_j)/E_j
* beta = ln e / sqrt(ln^2 e + pi^2)
* Rayleigh time T_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766)  (Li et al. 2005, EDEM's time-step guide)
* Hertz contact time t_H = 2.868 (m*^2 / (R* E*^2 v))^(1/5)  (Johnson, Contact Mechanics, eq. 11.24)

YADE's linear "ball" model (FrictMat + FrictPhys + Law2_ScGeom_FrictPhys_CundallStrack, Cundall & Strack
1979; YADE documentation, "DEM formulation", Smilauer et al. 2021), docs/physics.md:

* kn = 2 Ea Ra Eb Rb / (Ea Ra + Eb Rb): two springs of stiffness E R in series (Ip2_FrictMat_FrictMat_FrictPhys).
  Against a YADE Wall both lengths are the sphere's radius; against a facet (Ig2_Facet_Sphere_ScGeom) the
  facet's is twice it, so kn = 4/3 E R with one material. ks likewise with E nu in place of E (ks = nu kn for
  one material).
* The stored shear force as YADE's ScGeom keeps it (`shear_geometry = "yade_scgeom"`, SHEAR_GEOMETRY_CODES):
  turned with the normal and with half the pair's spin about it, and between spheres the contact velocity taken
  with full radii as lever arms (Ig2_Sphere_Sphere_ScGeom.avoidGranularRatcheting); dem.engine applies it.
* Undamped linear contact time t_c = pi sqrt(m* / kn).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Parameter vector layout shared by the compiled kernels (dem.contact / dem.engine).
(P_E_EFF, P_G_EFF, P_BETA, P_MU, P_MU_ROLL, P_ROLL_MODEL, P_ROLL_DAMP, P_DAMP_N, P_DAMP_T, P_MODEL,
 P_KN_PER_R, P_KS_PER_R, P_CAP_SPRING, P_SHEAR_SCGEOM) = range(14)
N_PAIR_PARAMS = 14
ROLL_NONE, ROLL_CDT, ROLL_EPSD, ROLL_CDT_FULL_SPIN = 0, 1, 2, 3
ROLLING_MODEL_CODES = {"none": ROLL_NONE, "cdt": ROLL_CDT, "epsd": ROLL_EPSD, "cdt_liggghts": ROLL_CDT_FULL_SPIN}
# where the Coulomb limit applies: to the whole tangential force (spring + dashpot), or to the spring force
# alone with the dashpot added only while the contact sticks (LIGGGHTS 3.8 `tangential history`)
TANGENTIAL_CAP_CODES = {"total": 0.0, "spring": 1.0}
# the linear model's wall spring length in sphere radii: a YADE Wall (and the published "ball" model) takes the
# sphere's radius; YADE's sphere-facet geometry (Ig2_Facet_Sphere_ScGeom, refR1 = 2 R) takes a facet as a sphere
# of twice the grain's radius
WALL_SPRING_RADII = {"sphere_radius": 1.0, "yade_facet": 2.0}
# how the linear model's shear spring follows the contact from step to step: projected onto the new tangent plane
# with lever arms R - d/2 (docs/physics.md), or as YADE's ScGeom does (rotated with the normal and the twist, full
# radii as lever arms between spheres)
SHEAR_GEOMETRY_CODES = {"projected": 0.0, "yade_scgeom": 1.0}
MODEL_HERTZ_MINDLIN, MODEL_LINEAR = 0, 1
CONTACT_MODEL_CODES = {"hertz_mindlin": MODEL_HERTZ_MINDLIN, "linear_cundall_strack": MODEL_LINEAR}


def effective_youngs_modulus(e_i: float, nu_i: float, e_j: float, nu_j: float) -> float:
    """E* of a Hertz contact between materials i and j (Pa)."""
    return 1.0 / ((1.0 - nu_i**2) / e_i + (1.0 - nu_j**2) / e_j)


def effective_shear_modulus(e_i: float, nu_i: float, e_j: float, nu_j: float) -> float:
    """G* of a Mindlin contact between materials i and j (Pa)."""
    return 1.0 / (2.0 * (2.0 - nu_i) * (1.0 + nu_i) / e_i + 2.0 * (2.0 - nu_j) * (1.0 + nu_j) / e_j)


def damping_beta(restitution: float) -> float:
    """beta = ln e / sqrt(ln^2 e + pi^2) (<= 0; 0 for e = 1, i.e. no dashpot)."""
    if restitution >= 1.0:
        return 0.0
    log_e = math.log(restitution)
    return log_e / math.sqrt(log_e**2 + math.pi**2)


def shear_modulus(youngs_modulus_pa: float, poisson_ratio: float) -> float:
    return youngs_modulus_pa / (2.0 * (1.0 + poisson_ratio))


def series_stiffness_per_radius(k_i: float, k_j: float, against_wall: bool,
                                wall_stiffness: str = "sphere_radius") -> float:
    """YADE's two springs in series, kn = 2 ki Ri kj Rj / (ki Ri + kj Rj), divided by the radius the
    kernel multiplies it with: R* = Ri Rj / (Ri + Rj) between two spheres of one material (kn = 2 k R*),
    the sphere's radius R against a wall (i the sphere, j the wall, Rj = a R with a from
    `WALL_SPRING_RADII[wall_stiffness]`: kn = 2 a ki kj / (ki + a kj) R; a = 1, a YADE Wall:
    2 ki kj / (ki + kj) R; a = 2, a YADE facet: 4/3 k R for one material).

    k = E for the normal spring, E nu for the shear spring (YADE's Ip2_FrictMat_FrictMat_FrictPhys).
    """
    if against_wall:
        a = WALL_SPRING_RADII[wall_stiffness]
        return 2.0 * a * k_i * k_j / (k_i + a * k_j)
    if k_i != k_j:
        raise ValueError("the linear model's particle-particle stiffness assumes one particle material")
    return 2.0 * k_i


def linear_contact_time_s(m_eff_kg: float, kn_n_m: float) -> float:
    """Duration of an undamped linear-spring impact, pi sqrt(m* / kn) (independent of speed)."""
    return math.pi * math.sqrt(m_eff_kg / kn_n_m)


def rayleigh_time_s(radius_m: float, density_kg_m3: float, youngs_modulus_pa: float, poisson_ratio: float) -> float:
    """Rayleigh-wave crossing time of a sphere, the usual DEM step scale."""
    g = shear_modulus(youngs_modulus_pa, poisson_ratio)
    return math.pi * radius_m * math.sqrt(density_kg_m3 / g) / (0.1631 * poisson_ratio + 0.8766)


def hertz_contact_time_s(m_eff_kg: float, r_eff_m: float, e_eff_pa: float, impact_speed_m_s: float) -> float:
    """Duration of an elastic Hertz impact at the given normal speed."""
    return 2.868 * (m_eff_kg**2 / (r_eff_m * e_eff_pa**2 * impact_speed_m_s)) ** 0.2


@dataclass(frozen=True)
class PairLaw:
    """Constants of one interaction (particle-particle or particle-wall) for the compiled kernels."""

    e_eff_pa: float
    g_eff_pa: float
    restitution: float
    static_friction: float
    rolling_friction: float
    rolling_model: str = "cdt"
    rolling_damping_ratio: float = 0.0
    contact_model: str = "hertz_mindlin"
    tangential_cap: str = "total"
    shear_geometry: str = "projected"
    # linear model only: kn / R and ks / R (N/m per m of the radius the kernel uses, see
    # series_stiffness_per_radius)
    kn_per_radius_pa: float = 0.0
    ks_per_radius_pa: float = 0.0

    def as_array(self) -> np.ndarray:
        p = np.zeros(N_PAIR_PARAMS)
        p[P_E_EFF] = self.e_eff_pa
        p[P_G_EFF] = self.g_eff_pa
        p[P_BETA] = damping_beta(self.restitution)
        p[P_MU] = self.static_friction
        p[P_MU_ROLL] = self.rolling_friction
        p[P_ROLL_MODEL] = ROLLING_MODEL_CODES[self.rolling_model]
        p[P_ROLL_DAMP] = self.rolling_damping_ratio
        # gamma_n = -2 sqrt(5/6) beta sqrt(Sn m*) with Sn = 2 E* sqrt(R* d): the constant part, so the
        # kernel needs one square root, of sqrt(R* d) m*, for both dashpots
        c = -2.0 * math.sqrt(5.0 / 6.0) * p[P_BETA]
        p[P_DAMP_N] = c * math.sqrt(2.0 * self.e_eff_pa)
        p[P_DAMP_T] = c * math.sqrt(8.0 * self.g_eff_pa)
        p[P_MODEL] = CONTACT_MODEL_CODES[self.contact_model]
        p[P_KN_PER_R] = self.kn_per_radius_pa
        p[P_KS_PER_R] = self.ks_per_radius_pa
        p[P_CAP_SPRING] = TANGENTIAL_CAP_CODES[self.tangential_cap]
        p[P_SHEAR_SCGEOM] = SHEAR_GEOMETRY_CODES[self.shear_geometry]
        return p


def pair_law(e_i, nu_i, e_j, nu_j, restitution, static_friction, rolling_friction,
             rolling_model="cdt", rolling_damping_ratio=0.0, contact_model="hertz_mindlin",
             against_wall=False, tangential_cap="total", wall_stiffness="sphere_radius",
             shear_geometry="projected") -> PairLaw:
    """Constants of an interaction between material i (a sphere) and j (a sphere or, with against_wall, a
    wall). The linear model ignores the restitution (it has no dashpot; energy goes through friction and
    the integrator's non-viscous damping); wall_stiffness is its wall spring length
    (`series_stiffness_per_radius`), shear_geometry how its shear spring follows the contact
    (SHEAR_GEOMETRY_CODES; the Hertz law keeps "projected")."""
    if shear_geometry != "projected" and contact_model != "linear_cundall_strack":
        raise ValueError(f"shear_geometry {shear_geometry!r} is the linear model's only")
    linear = contact_model == "linear_cundall_strack"
    return PairLaw(
        e_eff_pa=effective_youngs_modulus(e_i, nu_i, e_j, nu_j),
        g_eff_pa=effective_shear_modulus(e_i, nu_i, e_j, nu_j),
        restitution=restitution,
        static_friction=static_friction,
        rolling_friction=rolling_friction,
        rolling_model=rolling_model,
        rolling_damping_ratio=rolling_damping_ratio,
        contact_model=contact_model,
        tangential_cap=tangential_cap,
        shear_geometry=shear_geometry,
        kn_per_radius_pa=series_stiffness_per_radius(e_i, e_j, against_wall, wall_stiffness) if linear else 0.0,
        ks_per_radius_pa=(series_stiffness_per_radius(e_i * nu_i, e_j * nu_j, against_wall, wall_stiffness)
                          if linear else 0.0),
    )


@dataclass(frozen=True)
class TimeStepLimits:
    """Why a time step is (or is not) acceptable. All times in seconds."""

    rayleigh_s: float
    contact_time_s: float  # shortest contact time (Hertz: at the reference impact speed)
    impact_speed_m_s: float
    default_dt_s: float
    max_dt_s: float

    def describe(self) -> str:
        """The limit and what sets it (the rule of `time_step_limits`), for messages."""
        return (
            f"the stability limit {self.max_dt_s:.4g} s (min of 0.4 x Rayleigh time {self.rayleigh_s:.4g} s "
            f"and 1/10 of the contact time {self.contact_time_s:.4g} s at {self.impact_speed_m_s:.3g} m/s)"
        )


def time_step_limits(radius_min_m: float, density_kg_m3: float, youngs_modulus_pa: float, poisson_ratio: float,
                     law_pp: PairLaw, law_pw: PairLaw, impact_speed_m_s: float,
                     fraction_of_rayleigh: float = 0.2) -> TimeStepLimits:
    """Default and largest acceptable dt for the smallest sphere of the run.

    Default: `fraction_of_rayleigh` x T_R, but never fewer than 20 steps per contact.
    Limit: 0.4 T_R (upper end of EDEM practice) and at least 10 steps per contact: the Hertz contact at
    the fastest expected impact, or the linear spring's pi sqrt(m*/kn); the shorter of sphere-sphere and
    sphere-wall (two equal spheres: m* = m/2, R* = R/2; a wall: m* = m, R* = R).
    """
    t_r = rayleigh_time_s(radius_min_m, density_kg_m3, youngs_modulus_pa, poisson_ratio)
    mass = density_kg_m3 * 4.0 / 3.0 * math.pi * radius_min_m**3
    times = []
    for law, m_eff, r_eff in ((law_pp, mass / 2.0, radius_min_m / 2.0), (law_pw, mass, radius_min_m)):
        if law.contact_model == "linear_cundall_strack":
            times.append(linear_contact_time_s(m_eff, law.kn_per_radius_pa * r_eff))
        else:
            times.append(hertz_contact_time_s(m_eff, r_eff, law.e_eff_pa, impact_speed_m_s))
    t_c = min(times)
    return TimeStepLimits(
        rayleigh_s=t_r,
        contact_time_s=t_c,
        impact_speed_m_s=impact_speed_m_s,
        default_dt_s=min(fraction_of_rayleigh * t_r, t_c / 20.0),
        max_dt_s=min(0.4 * t_r, t_c / 10.0),
    )
