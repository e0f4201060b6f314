# The seed paper's silo (docs/physics.md) as a YADE script template, for bayescal's YADE simulator
# (bayescal.campaign.yade; docs/simulators.md), run headless as `yade -j THREADS -n -x silo.py`. The model is
# YADE's linear "ball" model, the paper's second workflow: FrictMat spheres, Ip2_FrictMat_FrictMat_FrictPhys
# (normal and shear springs in series, ks / kn = FrictMat.poisson), Law2_ScGeom_FrictPhys_CundallStrack
# (Coulomb cap, no dashpot), NewtonIntegrator's non-viscous damping (Yade documentation, Smilauer et al. 2021,
# https://yade-dem.org/doc/yade.wrapper.html). The cylinder and the 60 deg hopper are facets
# (yade.geom.facetCylinder / facetCone, side walls only); the plug over the outlet is a Wall at z = 0.
#
# Every {name} is filled by bayescal before YADE reads the file (Python str.format_map), with numbers only:
# the validated options, the run's parameters, the values bayescal derives from them, the run's seed. The
# script has no other braces.
#
# The run: place 1000 grains at random without overlap in the fill region (with READ_GRAINS = 1, read
# their centres and radii from GRAINS_FILE beside this script instead: another code's insertion), let them settle
# 12800 steps on the plug, remove the plug and discharge 12800 steps. Every
# 800 steps after the opening (the first sample one period after it, as LIGGGHTS' fix print) write
# a line of mass.csv: the time since the opening and the mass of the grains whose centre is above the outlet
# plane z = 0. Grains that fall below FLOOR_Z_M are erased (LIGGGHTS' box floor). Units: SI.
import json
import math
import random

import yade.config
from yade import geom, utils

GRAINS = 1000
RADIUS_M = 0.0015
DENSITY_KG_M3 = 2500.0
YOUNGS_MODULUS_PA = 25000000.0
STIFFNESS_RATIO = 0.25  # FrictMat.poisson: ks / kn, not a Poisson ratio
FRICTION = 0.17632698070846498  # grain-grain tan(friction angle)
WALL_FRICTION = 0.17632698070846498  # grain-wall tan(friction angle)
WALL_YOUNGS_MODULUS_PA = 25000000.0
WALL_STIFFNESS_RATIO = 0.25
DAMPING = 0.2  # NewtonIntegrator.damping
CYLINDER_RADIUS_M = 0.055
OUTLET_RADIUS_M = 0.0175
HOPPER_HEIGHT_M = 0.021650635094610973
FILL_RADIUS_M = 0.052
FILL_BOTTOM_M = 0.023
TOP_M = 0.09
FLOOR_Z_M = -0.03
FACET_SEGMENTS = 128
DT_S = 6.25e-06
SETTLE_STEPS = 12800
DISCHARGE_STEPS = 12800
RECORD_STEPS = 800
SEED = 1
READ_GRAINS = 1  # 1: the grains from GRAINS_FILE; 0: placed at random from SEED
GRAINS_FILE = "grains.csv"  # x_m,y_m,z_m,radius_m after a header line, one grain a line
TRIES_PER_GRAIN = 200


def place_grains():
    """Centres of GRAINS spheres at random without overlap (random sequential addition on a cell grid), each
    sphere wholly inside the fill cylinder: r <= FILL_RADIUS_M - R, FILL_BOTTOM_M + R <= z <= TOP_M - R."""
    rng = random.Random(SEED)
    d = 2.0 * RADIUS_M
    r_max, z_lo, z_hi = FILL_RADIUS_M - RADIUS_M, FILL_BOTTOM_M + RADIUS_M, TOP_M - RADIUS_M
    cells = dict()
    centres = []
    for _ in range(TRIES_PER_GRAIN * GRAINS):
        if len(centres) == GRAINS:
            break
        r, a = r_max * math.sqrt(rng.random()), 2.0 * math.pi * rng.random()
        p = (r * math.cos(a), r * math.sin(a), z_lo + (z_hi - z_lo) * rng.random())
        key = tuple(int(math.floor(c / d)) for c in p)
        near = [q for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                for q in cells.get((key[0] + i, key[1] + j, key[2] + k), ())]
        if all((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 + (p[2] - q[2]) ** 2 >= d * d for q in near):
            cells.setdefault(key, []).append(p)
            centres.append(p)
    if len(centres) < GRAINS:
        raise SystemExit("ERROR: placed only %d of the %d grains in the fill region: lower "
                         "simulator.options.fill_packing_fraction" % (len(centres), GRAINS))
    return centres


def read_grains():
    """(centre, radius) of each grain of GRAINS_FILE; exactly GRAINS of them."""
    with open(GRAINS_FILE) as f:
        rows = [[float(v) for v in line.split(",")] for line in f.read().splitlines()[1:] if line.strip()]
    if len(rows) != GRAINS:
        raise SystemExit("ERROR: %s holds %d grains, not %d" % (GRAINS_FILE, len(rows), GRAINS))
    return [((x, y, z), r) for x, y, z, r in rows]


def grains():
    """(centre, radius) of each grain to insert: read (READ_GRAINS = 1) or placed at random."""
    if READ_GRAINS:
        return read_grains()
    return [(centre, RADIUS_M) for centre in place_grains()]


def is_grain(b):
    return isinstance(b.shape, Sphere)


def mass_above_outlet_kg():
    return sum(b.state.mass for b in O.bodies if is_grain(b) and b.state.pos[2] > 0.0)


grain_mat = O.materials.append(FrictMat(young=YOUNGS_MODULUS_PA, poisson=STIFFNESS_RATIO, density=DENSITY_KG_M3,
                                        frictionAngle=math.atan(FRICTION), label="grains"))
wall_mat = O.materials.append(FrictMat(young=WALL_YOUNGS_MODULUS_PA, poisson=WALL_STIFFNESS_RATIO,
                                       density=DENSITY_KG_M3,  # the walls are fixed: their density plays no part
                                       frictionAngle=math.atan(WALL_FRICTION), label="walls"))
cylinder_height_m = TOP_M - HOPPER_HEIGHT_M
O.bodies.append(geom.facetCylinder((0.0, 0.0, HOPPER_HEIGHT_M + 0.5 * cylinder_height_m), CYLINDER_RADIUS_M,
                                   cylinder_height_m, segmentsNumber=FACET_SEGMENTS, wallMask=4, material=wall_mat))
O.bodies.append(geom.facetCone((0.0, 0.0, 0.5 * HOPPER_HEIGHT_M), CYLINDER_RADIUS_M, OUTLET_RADIUS_M,
                               HOPPER_HEIGHT_M, segmentsNumber=FACET_SEGMENTS, wallMask=4, material=wall_mat))
plug = O.bodies.append(utils.wall((0.0, 0.0, 0.0), axis=2, material=wall_mat))
for centre, radius in grains():
    O.bodies.append(utils.sphere(centre, radius, material=grain_mat))

# the friction of each pair set directly (without the MatchMaker YADE takes the smaller angle of the two materials)
friction_angles = MatchMaker(matches=((grain_mat, grain_mat, math.atan(FRICTION)),
                                      (grain_mat, wall_mat, math.atan(WALL_FRICTION))), algo="min")
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Facet_Aabb(), Bo1_Wall_Aabb()]),
    InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Facet_Sphere_ScGeom(), Ig2_Wall_Sphere_ScGeom()],
                    [Ip2_FrictMat_FrictMat_FrictPhys(frictAngle=friction_angles)],
                    [Law2_ScGeom_FrictPhys_CundallStrack()]),
    NewtonIntegrator(damping=DAMPING, gravity=(0.0, 0.0, -9.81)),
]
O.dt = DT_S

O.run(SETTLE_STEPS, True)
unbalanced_at_opening = utils.unbalancedForce()
O.bodies.erase(plug)
t_open_s = O.time
lost = 0
with open("mass.csv", "w") as out:
    out.write("time_s,mass_kg\n")
    for _ in range(DISCHARGE_STEPS // RECORD_STEPS):
        O.run(RECORD_STEPS, True)
        below = [b.id for b in O.bodies if is_grain(b) and b.state.pos[2] < FLOOR_Z_M]
        for i in below:
            O.bodies.erase(i)
        lost += len(below)
        out.write("%.9g,%.9g\n" % (O.time - t_open_s, mass_above_outlet_kg()))
with open("yade.json", "w") as f:
    json.dump(dict(yade=dict(version=yade.config.version, grains=GRAINS, dt_s=O.dt, steps=O.iter,
                             unbalanced_force_at_opening=unbalanced_at_opening, grains_below_floor=lost)), f)
