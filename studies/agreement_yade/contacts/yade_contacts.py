# Single contacts in YADE 2023.02a, whose numbers tests/test_yade_conventions.py holds our linear model to
# (issue 31 item 2; docs/physics.md, "Three conventions YADE computes otherwise"). Run headless from this folder:
#
#     yade -j 1 -n -x yade_contacts.py        (2 s of CPU after YADE's start; writes contacts.json beside it)
#
# Each case is one sphere on a facet or a Wall, or two spheres, in YADE's linear "ball" model as the silo
# study builds it (bayescal/campaign/decks/yade_silo.py.in): FrictMat, Ip2_FrictMat_FrictMat_FrictPhys,
# Law2_ScGeom_FrictPhys_CundallStrack, NewtonIntegrator with its default options (dampGravity, and the
# geometry functors' defaults: Ig2_Sphere_Sphere_ScGeom.avoidGranularRatcheting and Ig2_Wall_Sphere_ScGeom.noRatch
# are True, which this script records). The state of every sphere (position, velocity, spin) is written after
# the steps each case lists: YADE's velocities after step k are those of the half step after it, as ours.
# Units: SI.
import json
import math

import yade.config
from yade import utils

E_PA = 2.5e7  # the silo study's one material (studies/agreement_yade/study.toml)
STIFFNESS_RATIO = 0.25  # FrictMat.poisson: ks / kn
RHO = 2500.0
R = 1.5e-3  # silo-8k's 3 mm grains
G = 9.81
DT_SILO = 6.25e-6  # the study's step
MASS = RHO * 4.0 / 3.0 * math.pi * R**3
FACET_KN = 4.0 / 3.0 * E_PA * R  # Ig2_Facet_Sphere_ScGeom: the facet as a sphere of radius 2 R in series


def build(dt, damping, gravity, friction_deg):
    O.reset()
    mat = O.materials.append(FrictMat(young=E_PA, poisson=STIFFNESS_RATIO, density=RHO,
                                      frictionAngle=math.radians(friction_deg)))
    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Facet_Aabb(), Bo1_Wall_Aabb()]),
        InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Facet_Sphere_ScGeom(), Ig2_Wall_Sphere_ScGeom()],
                        [Ip2_FrictMat_FrictMat_FrictPhys()], [Law2_ScGeom_FrictPhys_CundallStrack()]),
        NewtonIntegrator(damping=damping, gravity=(0.0, 0.0, -gravity)),
    ]
    O.dt = dt
    return mat


def floor(kind, mat):
    """The surface z = 0: a facet (one triangle far wider than the sphere's path) or a Wall."""
    if kind == "facet":
        O.bodies.append(utils.facet([(-1.0, -1.0, 0.0), (1.0, -1.0, 0.0), (0.0, 1.0, 0.0)], material=mat))
    else:
        O.bodies.append(utils.wall((0.0, 0.0, 0.0), axis=2, material=mat))


def sphere(pos, vel, spin, mat):
    b = utils.sphere(pos, R, material=mat)
    b.state.vel = Vector3(*vel)
    b.state.angVel = Vector3(*spin)
    return O.bodies.append(b)


def trajectory(ids, steps):
    """[[step, per sphere: x, y, z, vx, vy, vz, wx, wy, wz], ...] after each step in `steps` (ascending)."""
    rows = []
    done = 0
    for k in steps:
        O.run(k - done, True)
        done = k
        row = [k]
        for i in ids:
            s = O.bodies[i].state
            row += [*s.pos, *s.vel, *s.angVel]
        rows.append(row)
    return rows


def case(name, *, floor_kind=None, spheres, steps, dt=DT_SILO, damping=0.0, gravity=G, friction_deg=20.0):
    mat = build(dt, damping, gravity, friction_deg)
    if floor_kind:
        floor(floor_kind, mat)
    ids = [sphere(p, v, w, mat) for p, v, w in spheres]
    return name, dict(floor=floor_kind, dt_s=dt, damping=damping, gravity_m_s2=gravity, friction_deg=friction_deg,
                      spheres=[dict(pos=p, vel=v, spin=w) for p, v, w in spheres],
                      rows=trajectory(ids, steps))


resting_facet = R - MASS * G / FACET_KN  # centre height at which the spring carries the weight
cases = dict([
    # dropped from rest 1 mm above the surface, local damping 0.2 (the study's): the damping's sign and the
    # surface's spring. The first steps hold the fall from rest, then every 20th step over two bounces.
    case("drop_facet", floor_kind="facet", spheres=[((0.0, 0.0, R + 1e-3), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))],
         steps=[1, 2, 3, 4, 5] + list(range(20, 8001, 20)), damping=0.2),
    case("drop_wall", floor_kind="wall", spheres=[((0.0, 0.0, R + 1e-3), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))],
         steps=[1, 2, 3, 4, 5] + list(range(20, 8001, 20)), damping=0.2),
    # resting on the facet and thrown along x without spin: slides, then rolls (the lever arm of a facet
    # contact, with the damping on force and torque)
    case("slide_facet", floor_kind="facet", spheres=[((0.0, 0.0, resting_facet), (0.1, 0.0, 0.0), (0.0, 0.0, 0.0))],
         steps=list(range(10, 4001, 10)), damping=0.2),
    # resting on the facet, nudged along x so slowly that the contact sticks (its shear force stays below 0.15 of
    # the Coulomb limit) and the grain rolls, and spinning about the normal: ScGeom turns the stored shear force
    # by half the pair's spin about the normal
    case("twist_facet", floor_kind="facet",
         spheres=[((0.0, 0.0, resting_facet), (5e-5, 0.0, 0.0), (0.0, 0.0, 100.0))], steps=list(range(10, 4001, 10))),
    # two spinning spheres meeting off-centre, no gravity, friction 15 deg: the contact sticks while it loads
    # and slides as it unloads; the shear force turns with the normal, and the contact velocity has full radii
    # as lever arms (avoidGranularRatcheting)
    case("oblique_pair", spheres=[((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 50.0, 30.0)),
                                  ((0.8e-3, 0.0, 2.9e-3), (-1.0, 0.5, -1.0), (20.0, -40.0, 60.0))],
         steps=list(range(1, 121)), dt=1e-6, gravity=0.0, friction_deg=15.0),
])

defaults = dict(avoidGranularRatcheting=bool(Ig2_Sphere_Sphere_ScGeom().avoidGranularRatcheting),
                noRatch=bool(Ig2_Wall_Sphere_ScGeom().noRatch), dampGravity=bool(NewtonIntegrator().dampGravity))
with open("contacts.json", "w") as f:
    json.dump(dict(yade=yade.config.version, material=dict(youngs_modulus_pa=E_PA, stiffness_ratio=STIFFNESS_RATIO,
                                                           density_kg_m3=RHO, radius_m=R),
                   functor_defaults=defaults, row="step, then per sphere x y z vx vy vz wx wy wz", cases=cases),
              f, indent=None, separators=(",", ":"))
    f.write("\n")
