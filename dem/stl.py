"""The silo's conical hopper, and the heap test's lifted cylinder, as ASCII STL meshes, for the codes
that take walls as meshes (LIGGGHTS' `fix mesh/surface`); the project's own DEM uses analytic walls
(`dem.walls`) and needs none.

The surface is the frustum of a cone about the z axis, z up, the outlet plane at z = 0 (docs/physics.md):
from the outlet rim, radius D0/2 at z = 0, up to the cylinder, radius D/2 at the hopper height
h = (D - D0) / (2 tan alpha) (:func:`dem.geometry.hopper_height_m`), alpha the half angle from the vertical
axis. For the paper's silo (35 mm outlet, 110 mm cylinder, 60 deg) that is radius 0.0175 m to 0.055 m and
h = 0.02165 m. Around the axis it is cut into `segments` equal sectors; each sector is a flat quadrilateral
between the two rims, written as two triangles. Vertices lie exactly on the rims, so the facets sit inside the
true cone by at most (D/2) (1 - cos(pi/segments)) (17 micrometres at the top rim with 128 sectors). Triangles
are wound so that their right-hand normal points away from the axis, and the facet normal lines carry that
unit normal (the STL convention: the normal points out of the solid, here out of the silo's inside).

The heap test (`dem.heap`) needs one more, its lifted cylinder (`cylinder_triangles`: the frustum with equal
radii, optionally stacked in rings along z), for LIGGGHTS' `fix move/mesh` in studies/agreement_heap.

Standard library only, like `dem.geometry`: `bench/liggghts/make_cone_stl.py` imports it from the system
python3 that runs beside LIGGGHTS, and `bayescal.campaign.liggghts` writes the mesh of every LIGGGHTS run.
"""

from __future__ import annotations

import math

from dem.geometry import hopper_height_m

Point = tuple[float, float, float]
Triangle = tuple[Point, Point, Point]


def frustum_triangles(r_bottom_m: float, r_top_m: float, height_m: float, segments: int) -> list[Triangle]:
    """Triangles (three (x, y, z) vertices each) of the frustum from radius r_bottom_m at z = 0 to r_top_m at
    z = height_m, two per sector, wound so that the right-hand normal points away from the axis."""
    if segments < 3:
        raise ValueError("segments must be at least 3")
    ring = [(math.cos(2.0 * math.pi * k / segments), math.sin(2.0 * math.pi * k / segments))
            for k in range(segments)]
    triangles = []
    for k in range(segments):
        (c0, s0), (c1, s1) = ring[k], ring[(k + 1) % segments]
        low0, low1 = (r_bottom_m * c0, r_bottom_m * s0, 0.0), (r_bottom_m * c1, r_bottom_m * s1, 0.0)
        up0, up1 = (r_top_m * c0, r_top_m * s0, height_m), (r_top_m * c1, r_top_m * s1, height_m)
        # counter-clockwise seen from outside the cone: low0 -> low1 -> up1, then low0 -> up1 -> up0
        triangles.append((low0, low1, up1))
        triangles.append((low0, up1, up0))
    return triangles


def cylinder_triangles(radius_m: float, z_bottom_m: float, z_top_m: float, segments: int,
                       rings: int = 1) -> list[Triangle]:
    """The side of a cylinder about the z axis from z_bottom_m to z_top_m: `rings` frustum bands of equal
    radius stacked along z (each `segments` sectors, two triangles a sector, normals away from the axis)."""
    if rings < 1 or not z_top_m > z_bottom_m:
        raise ValueError("a cylinder needs rings >= 1 and z_top_m > z_bottom_m")
    height = (z_top_m - z_bottom_m) / rings
    triangles = []
    for k in range(rings):
        z0 = z_bottom_m + k * height
        triangles.extend(tuple((x, y, z + z0) for x, y, z in tri)
                         for tri in frustum_triangles(radius_m, radius_m, height, segments))
    return triangles


def hopper_triangles(cylinder_diameter_m: float, outlet_diameter_m: float, hopper_half_angle_deg: float,
                     segments: int = 128) -> list[Triangle]:
    """The hopper of a silo (the arguments of :func:`dem.geometry.hopper_height_m`) as frustum triangles."""
    height_m = hopper_height_m(cylinder_diameter_m, outlet_diameter_m, hopper_half_angle_deg)
    return frustum_triangles(0.5 * outlet_diameter_m, 0.5 * cylinder_diameter_m, height_m, segments)


def unit_normal(a: Point, b: Point, c: Point) -> Point:
    """Right-hand unit normal of the triangle a, b, c."""
    u = [b[i] - a[i] for i in range(3)]
    v = [c[i] - a[i] for i in range(3)]
    n = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
    length = math.sqrt(sum(x * x for x in n))
    return tuple(x / length for x in n)


def stl_text(triangles: list[Triangle], name: str = "hopper") -> str:
    """The triangles as an ASCII STL solid."""
    out = [f"solid {name}"]
    for tri in triangles:
        out.append("  facet normal {:.9e} {:.9e} {:.9e}".format(*unit_normal(*tri)))
        out.append("    outer loop")
        out.extend("      vertex {:.9e} {:.9e} {:.9e}".format(*p) for p in tri)
        out.append("    endloop")
        out.append("  endfacet")
    out.append(f"endsolid {name}")
    return "\n".join(out) + "\n"
