"""Analytic wall primitives: planes, axisymmetric frusta (cylinder, cone, disc) and a cylinder that moves
along its axis, no triangle mesh.

Each wall is one row of a float array, so the compiled loop can hold any list of them:

* PLANE:   [PLANE, active, px, py, pz, nx, ny, nz] -- point and unit normal pointing into the domain.
  A sphere touches it when its centre is within one radius on either side of the plane (a centre
  behind the plane means an overlap over one radius, which the blow-up guard reports).
* FRUSTUM: [FRUSTUM, active, cx, cy, r_a, z_a, r_b, z_b] -- the surface of revolution about the
  vertical axis through (cx, cy) of the meridian segment (r_a, z_a)-(r_b, z_b). r_a = r_b is a
  cylinder, otherwise a cone (the hopper). The contact point is the closest point of the bounded
  segment, so the rims (e.g. the outlet edge) act as circular edges. z_a = z_b is a flat annulus or,
  with r_a = 0, a disc (the heap's base plate, off whose rim grains fall).
* LIFTED_CYLINDER: [LIFTED_CYLINDER, active, cx, cy, r, z_bottom, z_top, vz] -- a finite cylinder of
  radius r about the vertical axis through (cx, cy) that moves along that axis at vz (m/s): the compiled loop
  moves it every step (`move_walls`) and its contacts see the wall's velocity (`wall_velocity_z`), as
  LIGGGHTS `fix move/mesh ... linear` does. Its bottom rim is a circular edge; grains below the rim are
  outside it. The wall Verlet list (`near_walls`) stays valid for a lift: moving along its own surface does
  not change a grain's distance to it, and the rising rim only ends contacts.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dem.jit import KERNEL

PLANE, FRUSTUM, LIFTED_CYLINDER = 0.0, 1.0, 2.0
WALL_ROW = 8
W_TYPE, W_ACTIVE = 0, 1
# the rest of a PLANE row: a point on the plane and its unit normal
W_PX, W_PY, W_PZ, W_NX, W_NY, W_NZ = range(2, WALL_ROW)
# the rest of a FRUSTUM row: the axis (cx, cy) and the meridian segment (r_a, z_a)-(r_b, z_b)
W_CX, W_CY, W_RA, W_ZA, W_RB, W_ZB = range(2, WALL_ROW)
# the rest of a LIFTED_CYLINDER row: the axis (cx, cy) as above, then radius, bottom and top, axial velocity
W_R, W_ZBOT, W_ZTOP, W_VZ = range(4, WALL_ROW)


def plane(point, normal, active=True) -> np.ndarray:
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    return np.array([PLANE, float(active), *np.asarray(point, dtype=float), *n])


def frustum(r_a, z_a, r_b, z_b, center_xy=(0.0, 0.0), active=True) -> np.ndarray:
    if r_a < 0 or r_b < 0 or (r_a == r_b and z_a == z_b):
        raise ValueError("frustum needs non-negative radii and a segment of non-zero length")
    return np.array([FRUSTUM, float(active), center_xy[0], center_xy[1], r_a, z_a, r_b, z_b])


def lifted_cylinder(radius, z_bottom, z_top, vz=0.0, center_xy=(0.0, 0.0), active=True) -> np.ndarray:
    """A LIFTED_CYLINDER row: radius > 0, z_bottom < z_top, moving along its axis at vz (m/s)."""
    if not (radius > 0 and z_top > z_bottom):
        raise ValueError("lifted_cylinder needs radius > 0 and z_top > z_bottom")
    return np.array([LIFTED_CYLINDER, float(active), center_xy[0], center_xy[1], radius, z_bottom, z_top, vz])


@njit(inline="always", **KERNEL)
def wall_contact(wall, x, y, z, radius):
    """Overlap and unit normal (wall -> sphere centre) of a sphere against one wall row.

    Returns (delta, nx, ny, nz); delta <= 0 means no contact.
    """
    if wall[W_ACTIVE] == 0.0:
        return -1.0, 0.0, 0.0, 1.0
    if wall[W_TYPE] == PLANE:
        nx = wall[W_NX]
        ny = wall[W_NY]
        nz = wall[W_NZ]
        dist = (x - wall[W_PX]) * nx + (y - wall[W_PY]) * ny + (z - wall[W_PZ]) * nz
        if dist <= -radius:
            return -1.0, nx, ny, nz
        return radius - dist, nx, ny, nz
    if wall[W_TYPE] == LIFTED_CYLINDER:
        r_c = wall[W_R]
        return _segment_contact(x - wall[W_CX], y - wall[W_CY], z, radius, r_c, wall[W_ZBOT], r_c, wall[W_ZTOP])
    return _segment_contact(x - wall[W_CX], y - wall[W_CY], z, radius, wall[W_RA], wall[W_ZA], wall[W_RB],
                            wall[W_ZB])


@njit(inline="always", **KERNEL)
def _segment_contact(dx, dy, z, radius, r_a, z_a, r_b, z_b):
    """Contact of a sphere at (dx, dy) from the axis, height z, with the surface of revolution of the meridian
    segment (r_a, z_a)-(r_b, z_b): (delta, nx, ny, nz) as `wall_contact`."""
    if z > max(z_a, z_b) + radius or z < min(z_a, z_b) - radius:  # above or below the wall's band
        return -1.0, 0.0, 0.0, 1.0
    r_in = min(r_a, r_b) - radius
    r2 = dx * dx + dy * dy
    if r_in > 0.0 and r2 < r_in * r_in and r_a == r_b:  # well inside a cylinder: no square root
        return -1.0, 0.0, 0.0, 1.0
    r = math.sqrt(r2)
    seg_r = r_b - r_a
    seg_z = z_b - z_a
    t = ((r - r_a) * seg_r + (z - z_a) * seg_z) / (seg_r * seg_r + seg_z * seg_z)
    t = min(max(t, 0.0), 1.0)
    dr = r - (r_a + t * seg_r)
    dz = z - (z_a + t * seg_z)
    dist2 = dr * dr + dz * dz
    if dist2 >= radius * radius:
        return -1.0, 0.0, 0.0, 1.0
    dist = math.sqrt(dist2)
    if dist == 0.0:
        return radius, 0.0, 0.0, 1.0
    inv = 1.0 / dist
    if r == 0.0:  # on the axis, over a disc's centre (dr = 0): the normal is vertical
        return radius - dist, 0.0, 0.0, dz * inv
    return radius - dist, dr * inv * dx / r, dr * inv * dy / r, dz * inv


@njit(inline="always", **KERNEL)
def wall_velocity_z(wall):
    """The wall's velocity along z (m/s): a LIFTED_CYLINDER's vz, 0 for the fixed walls."""
    if wall[W_TYPE] == LIFTED_CYLINDER:
        return wall[W_VZ]
    return 0.0


@njit(**KERNEL)
def move_walls(walls, dt):
    """Advance every moving wall (LIFTED_CYLINDER) by one step of its velocity."""
    for w in range(walls.shape[0]):
        if walls[w, W_TYPE] == LIFTED_CYLINDER and walls[w, W_VZ] != 0.0:
            walls[w, W_ZBOT] += walls[w, W_VZ] * dt
            walls[w, W_ZTOP] += walls[w, W_VZ] * dt


@njit(cache=True)
def near_walls(pos, radius, active, walls, margin, near):
    """near[i]: bit w set when active sphere i, grown by `margin`, touches wall w (at most 63 walls).

    Distance to a wall changes no faster than the sphere moves, so while no sphere has moved more than
    `margin` since these positions, a sphere can only touch the walls of its mask (a Verlet list for walls).
    """
    for i in range(pos.shape[0]):
        mask = 0
        if active[i] == 1:
            for w in range(walls.shape[0]):
                if wall_contact(walls[w], pos[i, 0], pos[i, 1], pos[i, 2], radius[i] + margin)[0] > 0.0:
                    mask |= 1 << w
        near[i] = mask
