"""Contact laws as pure compiled kernels over scalars (one contact at a time).

Hertz-Mindlin no-slip with tangential history (EDEM "Hertz-Mindlin (no slip)", LIGGGHTS
`model hertz tangential history`), following Tsuji, Tanaka & Ishida (1992) for the damping and
Mindlin & Deresiewicz (1953) for the tangential stiffness, as written out in ``docs/physics.md``:

    kn = 4/3 E* sqrt(R* d),  Sn = 2 E* sqrt(R* d),  St = 8 G* sqrt(R* d)
    gamma_n = -2 sqrt(5/6) beta sqrt(Sn m*),  gamma_t = -2 sqrt(5/6) beta sqrt(St m*)
    Fn = kn d - gamma_n vn                         (no clamp: gives the input restitution exactly)
    Ft = -St xi - gamma_t vt, |Ft| <= mu |Fn|      (xi reset to -Ft/St while sliding)

YADE's linear "ball" model (FrictMat + Law2_ScGeom_FrictPhys_CundallStrack; Cundall & Strack 1979):

    kn, ks constant (dem.materials.series_stiffness_per_radius), Fn = kn d (no dashpot),
    Ft = -ks xi, |Ft| <= mu Fn                      (energy leaves through sliding and the integrator's
                                                     non-viscous damping, dem.engine)

with xi projected onto the new tangent plane each step, or (law[P_SHEAR_SCGEOM], dem.engine) turned as YADE's
ScGeom turns its stored shear force (`scgeom_rotate`), with YADE's lever arms.

`contact_force` picks the law from the pair's parameter vector (law[P_MODEL]).

Rolling resistance: constant directional torque (CDT, EDEM "type A", LIGGGHTS `cdt`; Zhou et al. 1999)
and the elastic-plastic spring-dashpot EPSD (Ai, Chen, Rotter & Ooi 2011, model type C).

Sign convention: n points from the partner to this particle; the relative velocity is this particle's
contact point minus the partner's, so forces returned act on this particle (the partner gets minus).
"""

from __future__ import annotations

import math

from numba import njit

from dem.jit import KERNEL

from dem.materials import (MODEL_LINEAR, P_CAP_SPRING, P_DAMP_N, P_DAMP_T, P_E_EFF, P_G_EFF, P_KN_PER_R,
                           P_KS_PER_R, P_MODEL, P_MU, P_MU_ROLL, P_ROLL_DAMP, P_ROLL_MODEL, ROLL_CDT,
                           ROLL_CDT_FULL_SPIN, ROLL_EPSD, ROLL_NONE)

# Columns of a contact's history row: the tangential spring in hist[k, 0:3], and with the EPSD rolling model
# its rolling spring in hist[k, 3:6]
HISTORY_WIDTH = 3
HISTORY_WIDTH_EPSD = 6


# inline: a call with an array argument costs two atomic reference-count updates per contact
@njit(inline="always", **KERNEL)
def contact_force(delta, nx, ny, nz, vx, vy, vz, sx, sy, sz, r_eff, m_eff, law, dt, project):
    """The pair's contact law (law[P_MODEL]): `hertz_mindlin` or `linear_cundall_strack`, the arguments and
    returns of `hertz_mindlin`. project: the linear law's spring is first projected onto the tangent plane
    (False: `scgeom_rotate` has turned it already, between two spheres as YADE does); the Hertz law's always is."""
    if law[P_MODEL] == MODEL_LINEAR:
        return linear_cundall_strack(delta, nx, ny, nz, vx, vy, vz, sx, sy, sz, r_eff, m_eff, law, dt, project)
    return hertz_mindlin(delta, nx, ny, nz, vx, vy, vz, sx, sy, sz, r_eff, m_eff, law, dt)


@njit(inline="always", **KERNEL)
def hertz_mindlin(delta, nx, ny, nz, vx, vy, vz, sx, sy, sz, r_eff, m_eff, law, dt):
    """Normal and tangential force of one Hertz-Mindlin contact, and the updated tangential spring.

    delta: overlap (m, > 0); n: unit normal; v: relative contact-point velocity; s: tangential spring
    displacement from the previous step (m). Returns (fn, fn_elastic, ftx, fty, ftz, sx, sy, sz) with fn
    the signed normal force magnitude along n (N).
    """
    sqrt_rd = math.sqrt(r_eff * delta)
    kn = 4.0 / 3.0 * law[P_E_EFF] * sqrt_rd
    st = 8.0 * law[P_G_EFF] * sqrt_rd
    root = math.sqrt(sqrt_rd * m_eff)
    gamma_n = law[P_DAMP_N] * root  # = -2 sqrt(5/6) beta sqrt(Sn m*)
    gamma_t = law[P_DAMP_T] * root  # = -2 sqrt(5/6) beta sqrt(St m*)
    vn = vx * nx + vy * ny + vz * nz
    fn_elastic = kn * delta
    fn = fn_elastic - gamma_n * vn
    ftx, fty, ftz, sx, sy, sz = _tangential(nx, ny, nz, vx, vy, vz, vn, sx, sy, sz, st, gamma_t,
                                            law[P_MU] * abs(fn), dt, law[P_CAP_SPRING] != 0.0, True)
    return fn, fn_elastic, ftx, fty, ftz, sx, sy, sz


@njit(inline="always", **KERNEL)
def linear_cundall_strack(delta, nx, ny, nz, vx, vy, vz, sx, sy, sz, r_eff, m_eff, law, dt, project):
    """YADE's linear "ball" contact: Fn = kn d, shear spring ks with a Coulomb cap mu Fn, no dashpots.

    Same arguments and returns as `hertz_mindlin` (m_eff unused), and `project`. The shear force is kept as
    the spring displacement s (Ft = -ks s): with a constant ks that is YADE's incremental shear force, rotated
    into the current tangent plane each step (with project False, turned by `scgeom_rotate` already and not
    projected, as YADE does not).
    """
    kn = law[P_KN_PER_R] * r_eff
    ks = law[P_KS_PER_R] * r_eff
    fn = kn * delta
    vn = vx * nx + vy * ny + vz * nz
    # no dashpot: both caps are the same
    ftx, fty, ftz, sx, sy, sz = _tangential(nx, ny, nz, vx, vy, vz, vn, sx, sy, sz, ks, 0.0, law[P_MU] * fn, dt,
                                            False, project)
    return fn, fn, ftx, fty, ftz, sx, sy, sz


@njit(inline="always", **KERNEL)
def _tangential(nx, ny, nz, vx, vy, vz, vn, sx, sy, sz, st, gamma_t, ft_max, dt, cap_spring, project):
    """Tangential spring-dashpot with a Coulomb cap: Ft = -St s - gamma_t vt, |Ft| <= ft_max, the spring
    reset to -Ft/St while sliding (no dashpot then). Returns (ftx, fty, ftz, sx, sy, sz).

    cap_spring (LIGGGHTS 3.8 `tangential history`): the cap tests and scales the spring force -St s alone,
    and the dashpot is added only while it holds, so a sticking contact can carry up to
    ft_max + gamma_t |vt|. project: drop the spring's part along n first (False: it was turned already,
    `scgeom_rotate`)."""
    vtx = vx - vn * nx
    vty = vy - vn * ny
    vtz = vz - vn * nz
    if project:
        # Keep the spring in the current tangent plane (the contact plane turns as the pair rolls):
        # drop its normal part, as docs/physics.md and LIGGGHTS' history model do.
        sdn = sx * nx + sy * ny + sz * nz
        sx -= sdn * nx
        sy -= sdn * ny
        sz -= sdn * nz
    sx += vtx * dt
    sy += vty * dt
    sz += vtz * dt
    if cap_spring:
        ftx = -st * sx
        fty = -st * sy
        ftz = -st * sz
        fs2 = ftx * ftx + fty * fty + ftz * ftz
        if fs2 > ft_max * ft_max:
            scale = ft_max / math.sqrt(fs2)
            return ftx * scale, fty * scale, ftz * scale, sx * scale, sy * scale, sz * scale
        return ftx - gamma_t * vtx, fty - gamma_t * vty, ftz - gamma_t * vtz, sx, sy, sz

    ftx = -st * sx - gamma_t * vtx
    fty = -st * sy - gamma_t * vty
    ftz = -st * sz - gamma_t * vtz
    ft2 = ftx * ftx + fty * fty + ftz * ftz
    if ft2 > ft_max * ft_max:
        scale = ft_max / math.sqrt(ft2)
        ftx *= scale
        fty *= scale
        ftz *= scale
        inv_st = 1.0 / st
        sx = -ftx * inv_st
        sy = -fty * inv_st
        sz = -ftz * inv_st
    return ftx, fty, ftz, sx, sy, sz


@njit(inline="always", **KERNEL)
def scgeom_rotate(sx, sy, sz, ox, oy, oz, nx, ny, nz, wx, wy, wz, dt):
    """The shear spring s turned from the previous step's unit normal o to the current n as YADE's
    ScGeom::rotate turns its stored shear force (ScGeom::precompute, YADE 2023.02a): first about o x n
    (s -= s x (o x n), the tilt to first order, no renormalising), then about o by half the pair's spin about
    it, w = wi + wj (wi alone against a wall): s -= s x (dt/2 (o . w) o). Both axes are unchanged when o and
    n flip, so YADE's normal (from body 1 to body 2) and ours (to this sphere) give the same turn."""
    ax = oy * nz - oz * ny
    ay = oz * nx - ox * nz
    az = ox * ny - oy * nx
    sx, sy, sz = sx - (sy * az - sz * ay), sy - (sz * ax - sx * az), sz - (sx * ay - sy * ax)
    twist = 0.5 * dt * (ox * wx + oy * wy + oz * wz)
    tx = twist * ox
    ty = twist * oy
    tz = twist * oz
    return sx - (sy * tz - sz * ty), sy - (sz * tx - sx * tz), sz - (sx * ty - sy * tx)


@njit(inline="always", **KERNEL)
def normal_stiffness(delta, r_eff, law):
    """Normal stiffness scale of EPSD's rolling spring: the Hertz secant stiffness Fn/delta = 4/3 E* sqrt(R* d)
    (not the tangent dFn/d(delta) = 2 E* sqrt(R* d); Ai et al. 2011 take kn as the normal contact stiffness)
    or the linear model's constant kn."""
    if law[P_MODEL] == MODEL_LINEAR:
        return law[P_KN_PER_R] * r_eff
    return 4.0 / 3.0 * law[P_E_EFF] * math.sqrt(r_eff * delta)


@njit(inline="always", **KERNEL)
def rolling_torque(wx, wy, wz, nx, ny, nz, fn_elastic, delta, r_eff, inv_inertia_sum, law, hist, k, dt):
    """Rolling-resistance torque on this particle for relative angular velocity w (rad/s).

    CDT: M = -mu_r |Fn,el| R* w_t/|w_t| (w_t: w projected on the tangent plane); it cannot hold a sphere
    at rest, which is the documented behaviour of EDEM type A / LIGGGHTS cdt.
    CDT as LIGGGHTS 3.8 computes it (rolling_model_cdt.h, without its torsionTorque option): the torque is
    taken along the whole relative spin and its part along n dropped, M = -mu_r |Fn,el| R* w_t/|w|, so
    it shrinks by |w_t|/|w| when the pair also twists about n.
    EPSD: spring M_k+1 = M_k - k_r w_t dt, k_r = 2.25 kn mu_r^2 R*^2, capped at mu_r R* |Fn,el|, plus an
    optional dashpot 2 eta sqrt(I* k_r) w_t while not fully mobilised (Ai et al. 2011), with
    1/I* = inv_inertia_sum (1/I_i + 1/I_j; 1/I_i against a wall). Its spring is kept
    in hist[k, 3:6], projected on the tangent plane each step like the tangential spring.
    """
    model = int(law[P_ROLL_MODEL])
    mu_r = law[P_MU_ROLL]
    if mu_r == 0.0 or model == ROLL_NONE:
        return 0.0, 0.0, 0.0
    wn = wx * nx + wy * ny + wz * nz
    wtx = wx - wn * nx
    wty = wy - wn * ny
    wtz = wz - wn * nz
    m_max = mu_r * abs(fn_elastic) * r_eff
    if model == ROLL_CDT or model == ROLL_CDT_FULL_SPIN:
        if model == ROLL_CDT:  # the size m_max against the rolling
            w_len = math.sqrt(wtx * wtx + wty * wty + wtz * wtz)
        else:  # LIGGGHTS: along the whole spin, its twist part dropped
            w_len = math.sqrt(wx * wx + wy * wy + wz * wz)
        if w_len == 0.0:
            return 0.0, 0.0, 0.0
        f = -m_max / w_len
        return f * wtx, f * wty, f * wtz
    if model != ROLL_EPSD:
        return 0.0, 0.0, 0.0
    k_r = 2.25 * normal_stiffness(delta, r_eff, law) * mu_r * mu_r * r_eff * r_eff
    mx = hist[k, 3]
    my = hist[k, 4]
    mz = hist[k, 5]
    mdn = mx * nx + my * ny + mz * nz
    mx -= mdn * nx
    my -= mdn * ny
    mz -= mdn * nz
    mx -= k_r * wtx * dt
    my -= k_r * wty * dt
    mz -= k_r * wtz * dt
    m_len = math.sqrt(mx * mx + my * my + mz * mz)
    damp = 0.0
    if m_len > m_max:
        scale = m_max / m_len
        mx *= scale
        my *= scale
        mz *= scale
    else:
        damp = 2.0 * law[P_ROLL_DAMP] * math.sqrt(k_r / inv_inertia_sum)
    hist[k, 3] = mx
    hist[k, 4] = my
    hist[k, 5] = mz
    return mx - damp * wtx, my - damp * wty, mz - damp * wtz
