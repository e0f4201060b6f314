"""The compiled time loop: contact forces, wall forces, integration, neighbour upkeep, exits.

One call of `advance` runs many steps without returning to Python. Parallelism is over contiguous
chunks of particles (`numba.prange`), their bounds moved at each list rebuild to balance the work
(`_balance_chunks`): each chunk adds its pair forces into its own force buffer (the half list writes to
both partners), and the buffers are summed in chunk order, so the numbers depend only on the state and
the chunk count, which `Simulation` ties to the thread count: same inputs and thread count give the same
bits.

Integration is velocity Verlet in its kick-drift form, as LIGGGHTS `fix nve/sphere` does it: forces
are evaluated at x(t) with the half-step velocity v(t - dt/2), then v(t + dt/2) = v(t - dt/2) + dt F/m
and x(t + dt) = x(t) + dt v(t + dt/2); the same for the spin with I = 2/5 m R^2.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from dem.contact import contact_force, rolling_torque, scgeom_rotate
from dem.jit import KERNEL, serial_and_parallel, with_kernels
from dem.materials import P_SHEAR_SCGEOM
from dem.neighbors import (bin_spheres, carry_history_permuted_parallel, carry_history_permuted_serial,
                           count_neighbours_parallel, count_neighbours_serial, fill_neighbours_parallel,
                           fill_neighbours_serial, grid_shape, cell_index)
from dem.walls import move_walls, near_walls, wall_contact, wall_velocity_z

# particle activity codes
REMOVED, ACTIVE, EXITED = 0, 1, 2
# status codes returned by advance
OK, GROW_LIST, FAIL_NAN, FAIL_OVERLAP, FAIL_OUTSIDE = 0, 1, 2, 3, 4
STATUS_TEXT = {
    FAIL_NAN: "NaN in particle positions or velocities (numerical blow-up)",
    FAIL_OVERLAP: "overlap above 5 % of a particle diameter (time step too large or stiffness too low)",
    FAIL_OUTSIDE: "a particle left the domain through a wall (time step too large or walls too thin)",
}
# exit handling
EXIT_REMOVE, EXIT_RECIRCULATE = 0, 1
# columns of the per-chunk statistics
(S_MAX_OVERLAP, S_MAX_DISP2, S_NAN, S_OUTSIDE, S_SUM_CONTACT_F, S_N_CONTACTS, S_SUM_NET_F, S_KINETIC, S_EXITS,
 S_EXIT_MASS, S_ACTIVE) = range(11)
N_STATS = 11
# counters carried across calls
(C_REMOVED, C_EXIT_MASS, C_EXITS, C_STEPS, C_PENDING, C_REBUILDS, C_NEED_REBUILD, C_PARTICLE_STEPS,
 C_RECORD_ORIGIN, C_PENDING_SINCE) = range(10)
N_COUNTERS = 10
# columns of the records (see _advance)
R_TIME, R_ABOVE, R_BELOW, R_EXIT_MASS, R_EXITS = range(5)
N_RECORD_COLUMNS = 5
# Recirculation: re-inserting spheres forces a neighbour-list rebuild, and at 1 mm a sphere leaves the
# silo every other step, so re-inserting each at once rebuilt the list nearly every step (60 % of the run
# time). Exited spheres therefore wait, out of the system, for the next rebuild the motion needs anyway,
# or until REINSERT_BATCH of them wait or the first has waited REINSERT_WAIT_STEPS (a few 0.1 ms; a grain
# takes ~0.1 s to cross the column, so the delay does not change the flow).
REINSERT_BATCH = 64
REINSERT_WAIT_STEPS = 200
# Spatial sort: every REORDER_EVERY list rebuilds the spheres are renumbered in cell order, so that
# neighbours sit close in memory (the pair loop's loads of sphere j then mostly hit cache). Small systems
# fit in cache anyway and keep their numbering.
REORDER_EVERY = 10
REORDER_MIN_SPHERES = 1024
# Cost of a sphere's update and of a contact, in units of the first-pass test of one listed pair (measured
# on silo-8k at 1 thread, 2026-12-16: ~23 ns, ~40 ns and ~6 ns): weights of _balance_chunks.
WORK_SPHERE = 4
WORK_CONTACT = 7
MAX_OVERLAP_RATIO = 0.05


def _pair_forces(pos, vel, omega, radius, inv_mass, inv_inertia, active, row_start, nbr, hist, law, dt,
                chunk_bounds, fbuf, tbuf, stats, diag):
    """Contact + rolling forces of every listed pair into the chunk buffers fbuf/tbuf.

    With SCGEOM_PAIRS (a constant of each build: `advance_build`, for laws with law[P_SHEAR_SCGEOM]) the shear
    spring follows the contact as YADE's Ig2_Sphere_Sphere_ScGeom with its default avoidGranularRatcheting:
    the contact velocity (vi - vj) (Ri + Rj) / |xi - xj| - (Ri wi + Rj wj) x n, full radii as lever arms (the
    torques keep R - d/2, as YADE's Law2 does), and the spring turned by `scgeom_rotate` from the previous
    step's normal, that of xi - xj - dt (vi - vj) (the positions a step ago: x(t) = x(t - dt) + dt v(t - dt/2)),
    and not projected.
    """
    n_chunks = chunk_bounds.shape[0] - 1
    for c in prange(n_chunks):
        f = fbuf[c]  # zeroed by update_particles after it has read them
        t = tbuf[c]
        max_ratio = 0.0
        sum_f = 0.0
        n_contacts = 0.0
        longest = 0
        for i in range(chunk_bounds[c], chunk_bounds[c + 1]):
            longest = max(longest, row_start[i + 1] - row_start[i])
        touching = np.empty(longest, dtype=np.uint32)
        for i in range(chunk_bounds[c], chunk_bounds[c + 1]):
            if active[i] != 1:
                continue
            # sphere i's state in locals and its force summed in registers: the compiler cannot know
            # that the stores to sphere j (j > i) leave them untouched
            ri = radius[i]
            xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
            vxi, vyi, vzi = vel[i, 0], vel[i, 1], vel[i, 2]
            wxi, wyi, wzi = omega[i, 0], omega[i, 1], omega[i, 2]
            inv_mi = inv_mass[i]
            inv_ii = inv_inertia[i]
            fxi = fyi = fzi = 0.0
            txi = tyi = tzi = 0.0
            # Pass 1, without branches: which listed pairs touch (about a third, in no predictable order: as
            # a branch this test cost a quarter of the loop in mispredictions). Gaps lose their history.
            n_touch = 0
            for k in range(row_start[i], row_start[i + 1]):
                j = np.uint32(nbr[k])  # unsigned: no negative-index wraparound code
                dx = xi - pos[j, 0]
                dy = yi - pos[j, 1]
                dz = zi - pos[j, 2]
                rs = ri + radius[j]
                touch = (dx * dx + dy * dy + dz * dz < rs * rs) & (active[j] == 1)
                keep = np.float64(touch)  # a multiply, not a conditional store: no branch
                hist[k, 0] *= keep
                hist[k, 1] *= keep
                hist[k, 2] *= keep
                for w in range(3, hist.shape[1]):  # the rolling spring (EPSD)
                    hist[k, w] *= keep
                touching[n_touch] = k
                n_touch += touch
            # Pass 2: the contacts
            for m in range(n_touch):
                k = touching[m]
                j = np.uint32(nbr[k])
                rj = radius[j]
                dx = xi - pos[j, 0]
                dy = yi - pos[j, 1]
                dz = zi - pos[j, 2]
                rs = ri + rj
                r = math.sqrt(dx * dx + dy * dy + dz * dz)
                delta = rs - r
                inv_r = 1.0 / r
                nx = dx * inv_r
                ny = dy * inv_r
                nz = dz * inv_r
                # R* = ri rj / rs and m* = 1 / (1/mi + 1/mj) from one division
                inv_m_sum = inv_mi + inv_mass[j]
                inv_den = 1.0 / (rs * inv_m_sum)
                r_eff = ri * rj * inv_m_sum * inv_den
                m_eff = rs * inv_den
                cri = ri - 0.5 * delta
                crj = rj - 0.5 * delta
                wxj, wyj, wzj = omega[j, 0], omega[j, 1], omega[j, 2]
                dvx = vxi - vel[j, 0]
                dvy = vyi - vel[j, 1]
                dvz = vzi - vel[j, 2]
                sx, sy, sz = hist[k, 0], hist[k, 1], hist[k, 2]
                if SCGEOM_PAIRS:
                    ox = dx - dt * dvx
                    oy = dy - dt * dvy
                    oz = dz - dt * dvz
                    inv_o = 1.0 / math.sqrt(ox * ox + oy * oy + oz * oz)
                    sx, sy, sz = scgeom_rotate(sx, sy, sz, ox * inv_o, oy * inv_o, oz * inv_o, nx, ny, nz,
                                               wxi + wxj, wyi + wyj, wzi + wzj, dt)
                    alpha = rs * inv_r
                    dvx *= alpha
                    dvy *= alpha
                    dvz *= alpha
                    wsx = ri * wxi + rj * wxj
                    wsy = ri * wyi + rj * wyj
                    wsz = ri * wzi + rj * wzj
                else:
                    wsx = cri * wxi + crj * wxj
                    wsy = cri * wyi + crj * wyj
                    wsz = cri * wzi + crj * wzj
                vx = dvx - (wsy * nz - wsz * ny)
                vy = dvy - (wsz * nx - wsx * nz)
                vz = dvz - (wsx * ny - wsy * nx)
                fn, fn_el, ftx, fty, ftz, sx, sy, sz = contact_force(
                    delta, nx, ny, nz, vx, vy, vz, sx, sy, sz, r_eff, m_eff, law, dt, not SCGEOM_PAIRS)
                hist[k, 0] = sx
                hist[k, 1] = sy
                hist[k, 2] = sz
                fx = fn * nx + ftx
                fy = fn * ny + fty
                fz = fn * nz + ftz
                # torque of Ft applied at the contact point: -cr (n x Ft) on both spheres
                qx = ny * ftz - nz * fty
                qy = nz * ftx - nx * ftz
                qz = nx * fty - ny * ftx
                mx, my, mz = rolling_torque(wxi - wxj, wyi - wyj, wzi - wzj, nx, ny, nz, fn_el, delta, r_eff,
                                            inv_ii + inv_inertia[j], law, hist, k, dt)
                fxi += fx
                fyi += fy
                fzi += fz
                txi += mx - cri * qx
                tyi += my - cri * qy
                tzi += mz - cri * qz
                f[j, 0] -= fx
                f[j, 1] -= fy
                f[j, 2] -= fz
                t[j, 0] -= mx + crj * qx
                t[j, 1] -= my + crj * qy
                t[j, 2] -= mz + crj * qz
                ratio = delta / rs
                if ratio > max_ratio:
                    max_ratio = ratio
                if diag:
                    sum_f += math.sqrt(fx * fx + fy * fy + fz * fz)
                    n_contacts += 1.0
            # No contact: fxi..tzi are +0.0, and adding +0.0 changes no sum here (one started at +0.0 is never
            # -0.0), so the stores are skipped: ~30 us a step of silo-8k (8000 spheres) while the grains fall free.
            if n_touch == 0:
                continue
            f[i, 0] += fxi
            f[i, 1] += fyi
            f[i, 2] += fzi
            t[i, 0] += txi
            t[i, 1] += tyi
            t[i, 2] += tzi
        stats[c, S_MAX_OVERLAP] = max_ratio
        stats[c, S_SUM_CONTACT_F] = sum_f
        stats[c, S_N_CONTACTS] = n_contacts


def _update_particles(pos, vel, omega, radius, mass, inv_mass, inv_inertia, active, pos_ref, walls, wall_near,
                     wall_hist, law_wall, gravity, local_damping, damping_on_step, dt, chunk_bounds, chunk_reach, fbuf,
                     tbuf, stats,
                     exit_z, domain_r, domain_z_top, diag):
    """Sum the chunk buffers, add wall contacts and gravity, kick and drift, flag exits and blow-ups.

    chunk_reach[c] (`_chunk_reach`): the highest sphere chunk c's pair forces can write to. A chunk's buffer
    is read (and zeroed) only up to there, so a later chunk reads an earlier chunk's buffer only in the band
    just past that chunk (in silo-8k 15 % of the next chunk while the grains fall, 35-50 % once they are
    packed) instead of over all its spheres. A skipped buffer holds +0.0 there, and adding +0.0 changes no sum
    (one started at +0.0 is never -0.0): the bits do not change.

    Sphere i is tested only against the walls in its bit mask wall_near[i] (`dem.walls.near_walls`).

    local_damping (lambda, 0 = none): Cundall's non-viscous damping as YADE's NewtonIntegrator applies it,
    each component of the total force (gravity included) and torque scaled by 1 - lambda sign(F v) with the
    velocity of the previous half step (Cundall 1987; YADE documentation, "Numerical damping"), or with
    damping_on_step with v + dt F / (2 m), the velocity at the step's own time, as YADE's NewtonIntegrator judges
    it (cundallDamp2nd, YADE 2023.02a).

    With law_wall[P_SHEAR_SCGEOM] a wall contact keeps YADE's facet geometry (Ig2_Facet_Sphere_ScGeom): lever
    arms R - d/2 as here, and the shear spring turned by `scgeom_rotate` about the normal by half the sphere's
    spin about it (a facet does not spin). A flat facet's normal does not turn, so YADE has no tilt to turn
    it by; where ours turns (the cylinder, the cone: smooth surfaces standing for YADE's facets) the spring
    is still projected onto the tangent plane, as the facets' own planes keep it.
    """
    n_chunks = chunk_bounds.shape[0] - 1
    scgeom = law_wall[P_SHEAR_SCGEOM] != 0.0
    n_walls = walls.shape[0]
    hw = wall_hist.shape[1]
    for c in prange(n_chunks):
        max_disp2 = 0.0
        max_ratio = stats[c, S_MAX_OVERLAP]
        bad_nan = 0.0
        outside = 0.0
        sum_wall_f = 0.0
        n_wall = 0.0
        sum_net = 0.0
        kinetic = 0.0
        exits = 0.0
        exit_mass = 0.0
        n_active = 0.0
        for i in range(chunk_bounds[c], chunk_bounds[c + 1]):
            if active[i] != 1:
                continue
            n_active += 1.0
            fx = 0.0
            fy = 0.0
            fz = 0.0
            tx = 0.0
            ty = 0.0
            tz = 0.0
            for cc in range(c + 1):  # only chunks that start at or before i can write to it (j > i)
                if chunk_reach[cc] < i:  # nor one whose list stops short of i: its buffer is zero here
                    continue
                fx += fbuf[cc, i, 0]
                fy += fbuf[cc, i, 1]
                fz += fbuf[cc, i, 2]
                tx += tbuf[cc, i, 0]
                ty += tbuf[cc, i, 1]
                tz += tbuf[cc, i, 2]
                for d in range(3):
                    fbuf[cc, i, d] = 0.0
                    tbuf[cc, i, d] = 0.0
            ri = radius[i]
            mi = mass[i]
            near = wall_near[i]
            # most spheres are near no wall: skipping the loop outright, not wall by wall, saved ~30 us a step
            # of silo-8k while the grains fall free (the wall code in the loop slowed the whole sphere loop)
            for w in range(n_walls if near != 0 else 0):
                if (near >> w) & 1 == 0:  # out of reach since the last rebuild: no contact, history zero
                    continue
                k = i * n_walls + w
                delta, nx, ny, nz = wall_contact(walls[w], pos[i, 0], pos[i, 1], pos[i, 2], ri)
                if delta <= 0.0:
                    wall_hist[k, 0] = 0.0
                    wall_hist[k, 1] = 0.0
                    wall_hist[k, 2] = 0.0
                    for h in range(3, hw):
                        wall_hist[k, h] = 0.0
                    continue
                cr = ri - 0.5 * delta
                vx = vel[i, 0] - cr * (omega[i, 1] * nz - omega[i, 2] * ny)
                vy = vel[i, 1] - cr * (omega[i, 2] * nx - omega[i, 0] * nz)
                vz = vel[i, 2] - wall_velocity_z(walls[w]) - cr * (omega[i, 0] * ny - omega[i, 1] * nx)
                sx, sy, sz = wall_hist[k, 0], wall_hist[k, 1], wall_hist[k, 2]
                if scgeom:  # a flat facet's normal does not turn: the twist alone (old normal = current)
                    sx, sy, sz = scgeom_rotate(sx, sy, sz, nx, ny, nz, nx, ny, nz, omega[i, 0], omega[i, 1],
                                               omega[i, 2], dt)
                fn, fn_el, ftx, fty, ftz, sx, sy, sz = contact_force(
                    delta, nx, ny, nz, vx, vy, vz, sx, sy, sz, ri, mi, law_wall, dt, True)
                wall_hist[k, 0] = sx
                wall_hist[k, 1] = sy
                wall_hist[k, 2] = sz
                wfx = fn * nx + ftx
                wfy = fn * ny + fty
                wfz = fn * nz + ftz
                fx += wfx
                fy += wfy
                fz += wfz
                tx -= cr * (ny * ftz - nz * fty)
                ty -= cr * (nz * ftx - nx * ftz)
                tz -= cr * (nx * fty - ny * ftx)
                mx, my, mz = rolling_torque(omega[i, 0], omega[i, 1], omega[i, 2], nx, ny, nz, fn_el, delta,
                                            ri, inv_inertia[i], law_wall, wall_hist, k, dt)
                tx += mx
                ty += my
                tz += mz
                ratio = 0.5 * delta / ri
                if ratio > max_ratio:
                    max_ratio = ratio
                if diag:
                    sum_wall_f += math.sqrt(wfx * wfx + wfy * wfy + wfz * wfz)
                    n_wall += 1.0
            fx += mi * gravity[0]
            fy += mi * gravity[1]
            fz += mi * gravity[2]
            if diag:
                sum_net += math.sqrt(fx * fx + fy * fy + fz * fz)
            im = inv_mass[i]
            ii = inv_inertia[i]
            if local_damping > 0.0 and damping_on_step:
                hm = 0.5 * dt * im
                hi = 0.5 * dt * ii
                fx *= _damping_factor(fx, vel[i, 0] + hm * fx, local_damping)
                fy *= _damping_factor(fy, vel[i, 1] + hm * fy, local_damping)
                fz *= _damping_factor(fz, vel[i, 2] + hm * fz, local_damping)
                tx *= _damping_factor(tx, omega[i, 0] + hi * tx, local_damping)
                ty *= _damping_factor(ty, omega[i, 1] + hi * ty, local_damping)
                tz *= _damping_factor(tz, omega[i, 2] + hi * tz, local_damping)
            elif local_damping > 0.0:
                fx *= _damping_factor(fx, vel[i, 0], local_damping)
                fy *= _damping_factor(fy, vel[i, 1], local_damping)
                fz *= _damping_factor(fz, vel[i, 2], local_damping)
                tx *= _damping_factor(tx, omega[i, 0], local_damping)
                ty *= _damping_factor(ty, omega[i, 1], local_damping)
                tz *= _damping_factor(tz, omega[i, 2], local_damping)
            vel[i, 0] += dt * fx * im
            vel[i, 1] += dt * fy * im
            vel[i, 2] += dt * fz * im
            omega[i, 0] += dt * tx * ii
            omega[i, 1] += dt * ty * ii
            omega[i, 2] += dt * tz * ii
            pos[i, 0] += dt * vel[i, 0]
            pos[i, 1] += dt * vel[i, 1]
            pos[i, 2] += dt * vel[i, 2]
            if diag:
                kinetic += 0.5 * mi * (vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2) + 0.5 / ii * (
                    omega[i, 0] ** 2 + omega[i, 1] ** 2 + omega[i, 2] ** 2)
            x = pos[i, 0]
            y = pos[i, 1]
            z = pos[i, 2]
            if not (abs(x) + abs(y) + abs(z) + abs(vel[i, 0]) + abs(vel[i, 1]) + abs(vel[i, 2]) < 1e300):
                bad_nan = 1.0
                continue
            if x * x + y * y > domain_r * domain_r or z > domain_z_top:
                outside = 1.0
            if z < exit_z:
                active[i] = EXITED
                exits += 1.0
                exit_mass += mi
                continue
            ddx = x - pos_ref[i, 0]
            ddy = y - pos_ref[i, 1]
            ddz = z - pos_ref[i, 2]
            disp2 = ddx * ddx + ddy * ddy + ddz * ddz
            if disp2 > max_disp2:
                max_disp2 = disp2
        stats[c, S_MAX_OVERLAP] = max_ratio
        stats[c, S_MAX_DISP2] = max_disp2
        stats[c, S_NAN] = bad_nan
        stats[c, S_OUTSIDE] = outside
        stats[c, S_SUM_CONTACT_F] += sum_wall_f
        stats[c, S_N_CONTACTS] += n_wall
        stats[c, S_SUM_NET_F] = sum_net
        stats[c, S_KINETIC] = kinetic
        stats[c, S_EXITS] = exits
        stats[c, S_EXIT_MASS] = exit_mass
        stats[c, S_ACTIVE] = n_active


@njit(inline="always", **KERNEL)
def _damping_factor(force, velocity, damping):
    """1 - lambda sign(F v): less force while it accelerates the sphere, more while it brakes it."""
    p = force * velocity
    if p > 0.0:
        return 1.0 - damping
    if p < 0.0:
        return 1.0 + damping
    return 1.0


# The pair loop's YADE form is a constant of its build, not a test of the law in the loop: tested there, it
# cost the linear model's default 3 % (3000 grains of silo-8k settling, one thread, 2026-12-25)
SCGEOM_PAIRS = False
pair_forces_serial, pair_forces_parallel = serial_and_parallel(_pair_forces)
pair_forces_scgeom_serial, pair_forces_scgeom_parallel = serial_and_parallel(
    with_kernels(_pair_forces, "_scgeom", {"SCGEOM_PAIRS": True}))
update_particles_serial, update_particles_parallel = serial_and_parallel(_update_particles)


@njit(cache=True)
def _free_spot(x, y, z, r, pos, radius, active, lo, dims, cell_size, cell_start, cell_items, placed, n_placed):
    """True if a sphere at (x, y, z) of radius r overlaps none of the binned spheres nor `placed`."""
    cx, cy, cz = cell_index(x, y, z, lo, dims, 1.0 / cell_size)
    for gz in range(max(cz - 1, 0), min(cz + 2, dims[2])):
        for gy in range(max(cy - 1, 0), min(cy + 2, dims[1])):
            for gx in range(max(cx - 1, 0), min(cx + 2, dims[0])):
                c = (gz * dims[1] + gy) * dims[0] + gx
                for s in range(cell_start[c], cell_start[c + 1]):
                    j = cell_items[s]
                    if active[j] != 1:
                        continue
                    gap = r + radius[j]
                    if (x - pos[j, 0]) ** 2 + (y - pos[j, 1]) ** 2 + (z - pos[j, 2]) ** 2 < gap * gap:
                        return False
    for m in range(n_placed):
        j = placed[m]
        gap = r + radius[j]
        if (x - pos[j, 0]) ** 2 + (y - pos[j, 1]) ** 2 + (z - pos[j, 2]) ** 2 < gap * gap:
            return False
    return True


@njit(cache=True)
def _reinsert(pos, vel, omega, radius, active, wall_hist, n_walls, reinsert_box, lo, dims, cell_size,
              cell_start, cell_items):
    """Put every EXITED sphere back at a random free spot of the top band (recirculating silo).

    reinsert_box = (r_max, z_lo, z_hi). Spheres that find no free spot in 100 tries stay EXITED and are
    retried at the next re-insertion. Returns the number re-inserted.
    """
    placed = np.empty(REINSERT_BATCH, dtype=np.int64)
    n_placed = 0
    r_max, z_lo, z_hi = reinsert_box[0], reinsert_box[1], reinsert_box[2]
    for i in range(pos.shape[0]):
        if active[i] != EXITED or n_placed == placed.shape[0]:
            continue
        rad = radius[i]
        for _ in range(100):
            rr = (r_max - rad) * math.sqrt(np.random.random())
            phi = 2.0 * math.pi * np.random.random()
            x = rr * math.cos(phi)
            y = rr * math.sin(phi)
            z = z_lo + rad + (z_hi - z_lo - 2.0 * rad) * np.random.random()
            if _free_spot(x, y, z, rad, pos, radius, active, lo, dims, cell_size, cell_start, cell_items,
                          placed, n_placed):
                pos[i, 0] = x
                pos[i, 1] = y
                pos[i, 2] = z
                for d in range(3):
                    vel[i, d] = 0.0
                    omega[i, d] = 0.0
                for k in range(i * n_walls, (i + 1) * n_walls):
                    wall_hist[k, :] = 0.0
                placed[n_placed] = i
                n_placed += 1
                active[i] = ACTIVE
                break
    return n_placed


@njit(cache=True)
def _renumber(cell_items, pos, vel, omega, radius, mass, inv_mass, inv_inertia, active, wall_hist, ids):
    """Renumber the spheres: binned (active) ones in cell order first, the others after them.

    Returns new_to_old.
    """
    n = pos.shape[0]
    new_to_old = np.empty(n, dtype=np.int64)
    taken = np.zeros(n, dtype=np.bool_)
    n_binned = cell_items.shape[0]
    new_to_old[:n_binned] = cell_items
    for k in range(n_binned):
        taken[cell_items[k]] = True
    m = n_binned
    for i in range(n):
        if not taken[i]:
            new_to_old[m] = i
            m += 1
    pos[:] = pos[new_to_old]
    vel[:] = vel[new_to_old]
    omega[:] = omega[new_to_old]
    radius[:] = radius[new_to_old]
    mass[:] = mass[new_to_old]
    inv_mass[:] = inv_mass[new_to_old]
    inv_inertia[:] = inv_inertia[new_to_old]
    active[:] = active[new_to_old]
    ids[:] = ids[new_to_old]
    per_sphere = wall_hist.reshape((n, wall_hist.shape[0] // n * wall_hist.shape[1]))
    per_sphere[:] = per_sphere[new_to_old]
    return new_to_old


@njit(cache=True)
def _balance_chunks(active, row_start, hist, chunk_bounds):
    """Chunk bounds that give each chunk (thread) the same estimated work, from the list just built.

    Work of an active sphere, in units of one listed pair: WORK_SPHERE + pairs + WORK_CONTACT x contacts
    (contacts: pairs with a tangential spring). Equal sphere counts left the thread with the packed bottom
    of a settling bed with up to 5x the contacts of the other.
    """
    n = active.shape[0]
    n_chunks = chunk_bounds.shape[0] - 1
    work = np.zeros(n, dtype=np.int64)
    for i in range(n):
        if active[i] == 1:
            w = WORK_SPHERE + row_start[i + 1] - row_start[i]
            for k in range(row_start[i], row_start[i + 1]):
                if hist[k, 0] != 0.0 or hist[k, 1] != 0.0 or hist[k, 2] != 0.0:
                    w += WORK_CONTACT
            work[i] = w
    total = work.sum()
    done = 0
    c = 1
    for i in range(n):
        while c < n_chunks and done * n_chunks >= total * c:
            chunk_bounds[c] = i
            c += 1
        done += work[i]
    for cc in range(c, n_chunks):
        chunk_bounds[cc] = n
    chunk_bounds[0] = 0
    chunk_bounds[n_chunks] = n


@njit(cache=True)
def _chunk_reach(row_start, nbr, chunk_bounds, reach):
    """reach[c]: the highest sphere that chunk c's pair forces can write to (its own last sphere at least).

    Rows are sorted, so a row's last entry is its highest partner.
    """
    for c in range(chunk_bounds.shape[0] - 1):
        top = chunk_bounds[c + 1] - 1
        for i in range(chunk_bounds[c], chunk_bounds[c + 1]):
            if row_start[i + 1] > row_start[i]:
                top = max(top, nbr[row_start[i + 1] - 1])
        reach[c] = top


@njit(cache=True)
def seed_rng(seed):
    np.random.seed(seed)


def _advance(n_steps, dt, pos, vel, omega, radius, mass, inv_mass, inv_inertia, active, ids, pos_ref,
            row_start, nbr, hist, spare_nbr, spare_hist, walls, wall_hist, law_pp, law_pw, gravity,
            local_damping, damping_on_step, skin, domain_lo, domain_hi, chunk_bounds, fbuf, tbuf, stats, exit_z,
            exit_mode, reinsert_box, counters, record_every, records, n_records, diag_last):
    """Run up to n_steps steps. Returns (status, steps_done, n_records, list_pairs_needed).

    The kernels it calls (pair_forces, update_particles, count_neighbours, fill_neighbours,
    carry_history_permuted) are bound to their serial or parallel builds in each build of ADVANCE.

    records[k] = (time_s, mass above z = 0, mass below z = 0 still simulated, cumulative mass that left
    below exit_z, cumulative number that left).
    On GROW_LIST the state is untouched since the last full step: enlarge nbr/hist and call again.
    The list in (row_start, nbr, hist) is always the current one on return.
    """
    n = pos.shape[0]
    n_walls = walls.shape[0]
    domain_r = domain_hi[0]
    cell_size = 2.0 * radius.max() + skin
    half_skin2 = (0.5 * skin) ** 2
    old_row_start = row_start.copy()
    # The grid is rebuilt on entry (re-insertion looks up free spots in it); the list only when spheres have
    # moved far enough, so results do not depend on how a run is split into calls.
    lo, dims = grid_shape(pos, active, domain_lo, domain_hi, cell_size)
    cell_start, cell_items = bin_spheres(pos, active, lo, dims, cell_size)
    # Walls within reach (skin/2) of where the spheres were at the last rebuild: from pos_ref, so a run split
    # into calls, or resumed from a checkpoint, tests the same walls; the current walls, so a wall switched on
    # between calls is seen.
    wall_near = np.zeros(n, dtype=np.int64)
    near_walls(pos_ref, radius, active, walls, 0.5 * skin, wall_near)
    chunk_reach = np.empty(chunk_bounds.shape[0] - 1, dtype=np.int64)
    _chunk_reach(row_start, nbr, chunk_bounds, chunk_reach)
    swapped = False
    cur_nbr = nbr
    cur_hist = hist
    alt_nbr = spare_nbr
    alt_hist = spare_hist
    status = OK
    steps_done = 0
    for step in range(n_steps):
        if counters[C_NEED_REBUILD] > 0.0:
            lo, dims = grid_shape(pos, active, domain_lo, domain_hi, cell_size)
            cell_start, cell_items = bin_spheres(pos, active, lo, dims, cell_size)
            old_row_start[:] = row_start
            needed = count_neighbours(pos, radius, active, skin, lo, dims, cell_size, cell_start, cell_items,  # noqa: F821 (bound per build)
                                      row_start)
            if needed > alt_nbr.shape[0]:
                row_start[:] = old_row_start
                status = GROW_LIST
                if swapped:
                    nbr[: cur_nbr.shape[0]] = cur_nbr
                    hist[: cur_hist.shape[0]] = cur_hist
                return status, steps_done, n_records, needed
            renumber = n >= REORDER_MIN_SPHERES and counters[C_REBUILDS] % REORDER_EVERY == 0
            if renumber:
                new_to_old = _renumber(cell_items, pos, vel, omega, radius, mass, inv_mass, inv_inertia, active,
                                       wall_hist, ids)
                cell_items[:] = np.arange(cell_items.shape[0])  # binned spheres are now 0..n_binned-1
                count_neighbours(pos, radius, active, skin, lo, dims, cell_size, cell_start, cell_items, row_start)  # noqa: F821 (bound per build)
                fill_neighbours(pos, radius, active, skin, lo, dims, cell_size, cell_start, cell_items, row_start,  # noqa: F821 (bound per build)
                                alt_nbr, np.zeros_like(row_start), cur_nbr, cur_hist, alt_hist)
                carry_history_permuted(row_start, alt_nbr, alt_hist, old_row_start, cur_nbr, cur_hist, new_to_old)  # noqa: F821 (bound per build)
            else:
                fill_neighbours(pos, radius, active, skin, lo, dims, cell_size, cell_start, cell_items, row_start,  # noqa: F821 (bound per build)
                                alt_nbr, old_row_start, cur_nbr, cur_hist, alt_hist)
            cur_nbr, alt_nbr = alt_nbr, cur_nbr
            cur_hist, alt_hist = alt_hist, cur_hist
            swapped = not swapped
            if chunk_bounds.shape[0] > 2:
                _balance_chunks(active, row_start, cur_hist, chunk_bounds)
            _chunk_reach(row_start, cur_nbr, chunk_bounds, chunk_reach)
            pos_ref[:] = pos
            near_walls(pos_ref, radius, active, walls, 0.5 * skin, wall_near)
            counters[C_NEED_REBUILD] = 0.0
            counters[C_REBUILDS] += 1
        diag = diag_last and step == n_steps - 1
        pair_forces(pos, vel, omega, radius, inv_mass, inv_inertia, active, row_start, cur_nbr, cur_hist, law_pp, dt,  # noqa: F821 (bound per build)
                    chunk_bounds, fbuf, tbuf, stats, diag)
        update_particles(pos, vel, omega, radius, mass, inv_mass, inv_inertia, active, pos_ref, walls, wall_near,  # noqa: F821 (bound per build)
                         wall_hist, law_pw, gravity, local_damping, damping_on_step, dt, chunk_bounds, chunk_reach,
                         fbuf, tbuf, stats,
                         exit_z, domain_r, domain_hi[2], diag)
        move_walls(walls, dt)  # a lifted cylinder (dem.walls.LIFTED_CYLINDER); fixed walls stay
        steps_done += 1
        counters[C_STEPS] += 1
        counters[C_PARTICLE_STEPS] += stats[:, S_ACTIVE].sum()  # spheres in the system this step
        if stats[:, S_NAN].max() > 0.0:
            status = FAIL_NAN
        elif stats[:, S_MAX_OVERLAP].max() > MAX_OVERLAP_RATIO:
            status = FAIL_OVERLAP
        elif stats[:, S_OUTSIDE].max() > 0.0:
            status = FAIL_OUTSIDE
        if status != OK:
            break
        n_exits = stats[:, S_EXITS].sum()
        if n_exits > 0.0:
            counters[C_EXITS] += n_exits
            counters[C_EXIT_MASS] += stats[:, S_EXIT_MASS].sum()
            if exit_mode == EXIT_REMOVE:
                for i in range(n):
                    if active[i] == EXITED:
                        active[i] = REMOVED
                        counters[C_REMOVED] += 1.0
            else:
                if counters[C_PENDING] == 0.0:
                    counters[C_PENDING_SINCE] = counters[C_STEPS]
                counters[C_PENDING] += n_exits
        moved = stats[:, S_MAX_DISP2].max() > half_skin2
        if counters[C_PENDING] > 0.0 and (moved or counters[C_PENDING] >= REINSERT_BATCH
                                          or counters[C_STEPS] - counters[C_PENDING_SINCE] >= REINSERT_WAIT_STEPS):
            placed = _reinsert(pos, vel, omega, radius, active, wall_hist, n_walls, reinsert_box, lo, dims,
                               cell_size, cell_start, cell_items)
            if placed > 0:
                counters[C_PENDING] -= placed
                counters[C_NEED_REBUILD] = 1.0
            counters[C_PENDING_SINCE] = counters[C_STEPS]  # the ones left (no free spot) wait again
        if moved:
            counters[C_NEED_REBUILD] = 1.0
        since_origin = counters[C_STEPS] - counters[C_RECORD_ORIGIN]
        if record_every > 0 and since_origin % record_every == 0 and n_records < records.shape[0]:
            above = 0.0
            below = 0.0
            for i in range(n):
                if active[i] == ACTIVE:
                    if pos[i, 2] > 0.0:
                        above += mass[i]
                    else:
                        below += mass[i]
            records[n_records, R_TIME] = counters[C_STEPS] * dt
            records[n_records, R_ABOVE] = above
            records[n_records, R_BELOW] = below
            records[n_records, R_EXIT_MASS] = counters[C_EXIT_MASS]
            records[n_records, R_EXITS] = counters[C_EXITS]
            n_records += 1
    if swapped:
        nbr[: cur_nbr.shape[0]] = cur_nbr
        hist[: cur_hist.shape[0]] = cur_hist
    return status, steps_done, n_records, 0


# The loop in builds calling the serial kernels (one thread, no threading layer) or the parallel ones, each with
# our pair geometry or YADE's (SCGEOM_PAIRS); Numba compiles a build at its first call. nogil: serial runs in
# threads (e.g. Dask thread workers) overlap.
_KERNELS = {
    "serial": {"update_particles": update_particles_serial, "count_neighbours": count_neighbours_serial,
               "fill_neighbours": fill_neighbours_serial, "carry_history_permuted": carry_history_permuted_serial},
    "parallel": {"update_particles": update_particles_parallel, "count_neighbours": count_neighbours_parallel,
                 "fill_neighbours": fill_neighbours_parallel, "carry_history_permuted": carry_history_permuted_parallel}}
_PAIR_FORCES = {("serial", False): pair_forces_serial, ("parallel", False): pair_forces_parallel,
                ("serial", True): pair_forces_scgeom_serial, ("parallel", True): pair_forces_scgeom_parallel}
ADVANCE = {(kind == "parallel", scgeom): njit(cache=True, nogil=True)(with_kernels(
    _advance, ("_scgeom_" if scgeom else "_") + kind, {**_KERNELS[kind], "pair_forces": pairs}))
    for (kind, scgeom), pairs in _PAIR_FORCES.items()}


def advance_build(parallel: bool, law_pp: np.ndarray):
    """The build of `_advance` for a run: parallel or serial kernels, and the pair geometry law_pp asks for."""
    return ADVANCE[bool(parallel), bool(law_pp[P_SHEAR_SCGEOM] != 0.0)]
