"""Silo run configuration: typed sections, loaded from TOML and validated at the boundary.

Every field carries its unit in its name, and its type, range, default and description in the schema
(`dem.schema`; docs/dem-config.md's tables are generated from it). `load_config(path)` /
`config_from_dict(d)` turn a TOML document into a `SiloConfig`; an unknown key or an out-of-range value,
or a rule that ties fields together broken, raises `ConfigError` naming the dotted field (e.g.
``particle_particle.static_friction``) and the allowed range, before any compute. `with_overrides(cfg, {"table.key": value})` applies dotted-path changes
(the calibration's parameter sets) under the same validation; `config_to_dict` gives a plain,
JSON-able dict that `config_from_dict` turns back into an equal `SiloConfig`.

Derived quantities shared with the physics code: `hopper_height_m` (of a `GeometryConfig`; the silo's
shape formulas live in `dem.geometry`), `particle_count`, `fill_z_range_m` (the insertion region that
validation checks the particles fit into), `contact_laws` and `run_time_step_limits` (the stability limit
that validation checks the time step against); `validated_contact_laws` validates and returns the laws it
built, so a run builds them once.
`check_threads` validates a run's thread count, which is an option of the run, not of the config.
"""

from __future__ import annotations

import math
import numbers
import tomllib
import typing
from dataclasses import field
from pathlib import Path
from typing import Annotated, Literal

from dem import geometry as silo_shape  # `geometry` is also the config section's name
from dem import schema
from dem.constants import GRAVITY_M_S2
from dem.materials import PairLaw, TimeStepLimits, pair_law, time_step_limits
from dem.schema import Field, FractionWindow, Integer, Number, TimeWindow, table

# Largest insertion packing fraction accepted: random sequential insertion of spheres jams near 0.38 in
# bulk, and less in a bounded region (centres keep one radius off its faces; a 400-grain region at a
# nominal 0.35 did not fill), so a region asked to hold more than this cannot be filled without overlaps.
MAX_FILL_PACKING_FRACTION = 0.3

# Largest run.seed: the compiled code seeds Numba's generator (np.random.seed), which keeps only the low
# 32 bits (seeds 2**32 apart would fill and re-insert alike) and overflows from 2**63 on.
MAX_SEED = 2**32 - 1

PoissonRatio = Annotated[Number, Field(gt=-1, lt=0.5)]


@table
class ParticlesConfig:
    """The grains. Give exactly one of `count` and `total_mass_kg` (giving `total_mass_kg` alone clears the
    default count). With a size spread the mean grain volume is (π/6) d³ (1 + spread²), so the inserted mass
    matches `total_mass_kg` on average, not exactly."""

    diameter_m: Annotated[Number, Field(gt=0, description="mean sphere diameter")] = 0.003
    diameter_spread: Annotated[Number, Field(ge=0, lt=0.5, description=(
        "diameters uniform in `diameter_m` × (1 ± spread); 0 = all equal"))] = 0.0
    density_kg_m3: Annotated[Number, Field(gt=0, description="particle (solid) density")] = 2500.0
    youngs_modulus_pa: Annotated[Number, Field(gt=0, description="Young's modulus, E = 2G(1 + ν)")] = 8.95e8
    poisson_ratio: Annotated[PoissonRatio, Field(description="Poisson ratio")] = 0.25
    count: Annotated[Integer | None, Field(ge=1, description="number of grains")] = 8000
    total_mass_kg: Annotated[Number | None, Field(gt=0, description=(
        "mass of the fill instead of `count`: count = mass / mean grain mass, rounded"))] = None


@table
class WallMaterialConfig:
    """The silo wall's material."""

    youngs_modulus_pa: Annotated[Number, Field(gt=0, description=(
        "wall Young's modulus (the paper's steel, G = 8e8 Pa)"))] = 2.08e9
    poisson_ratio: Annotated[PoissonRatio, Field(description="wall Poisson ratio")] = 0.3


@table
class InteractionConfig:
    """The material-pair values, as in EDEM: particle-particle and particle-wall."""

    restitution: Annotated[Number, Field(gt=0, le=1, description=(
        "coefficient of restitution (Hertz–Mindlin dashpots; unused by the linear model)"))] = 0.5
    static_friction: Annotated[Number, Field(ge=0, le=10, description=(
        "Coulomb sliding friction μ0 (for the linear model, tan of YADE's friction angle)"))] = 0.3
    rolling_friction: Annotated[Number, Field(ge=0, le=1, description="rolling friction μr")] = 0.01


@table
class ContactConfig:
    """The contact laws."""

    model: Annotated[Literal["hertz_mindlin", "linear_cundall_strack"], Field(description=(
        "Hertz–Mindlin no slip (EDEM, LIGGGHTS `hertz tangential history`, restitution through dashpots), or "
        "YADE's FrictMat \"ball\" law (linear springs in series, ks from ν, no dashpot)"))] = "hertz_mindlin"
    rolling_model: Annotated[Literal["cdt", "cdt_liggghts", "epsd", "none"], Field(description=(
        "constant directional torque (EDEM type A) against the rolling spin; `cdt_liggghts`: LIGGGHTS 3.8's "
        "`cdt`, along the whole relative spin with its twist part dropped (smaller when the pair also "
        "twists); elastic–plastic spring–dashpot; or none"))] = "cdt"
    tangential_cap: Annotated[Literal["total", "spring"], Field(description=(
        "what the Coulomb limit μ|Fn| caps: the whole tangential force, spring + dashpot (EDEM, docs/physics.md), "
        "or the spring force alone, the dashpot added only while the contact sticks (LIGGGHTS 3.8 "
        "`tangential history`)"))] = "total"
    wall_stiffness: Annotated[Literal["sphere_radius", "yade_facet"], Field(description=(
        "linear model only: the wall spring's length in series with the grain's, the grain's radius (YADE's "
        "Wall: kn = E R with one material), or twice it (YADE's facets: kn = 4/3 E R)"))] = "sphere_radius"
    shear_geometry: Annotated[Literal["projected", "yade_scgeom"], Field(description=(
        "linear model only: how the shear spring follows the contact: projected onto the new tangent plane, lever "
        "arms R − δ/2; or as YADE's ScGeom: turned by half the pair's spin about the normal, and between grains "
        "also with the normal, not projected, the contact velocity with full radii as lever arms"))] = "projected"
    epsd_damping_ratio: Annotated[Number, Field(ge=0, le=1, description=(
        "EPSD only: the rolling dashpot as a fraction of critical"))] = 0.0
    nonviscous_damping: Annotated[Number, Field(ge=0, lt=1, description=(
        "YADE's non-viscous damping λ on every force and torque, gravity included (the paper's YADE runs: "
        "0.2); it slows free fall to (1 − λ) g"))] = 0.0
    damping_velocity: Annotated[Literal["half_step", "yade"], Field(description=(
        "with `nonviscous_damping` > 0: the velocity each force's sign is judged against, the previous half step's, "
        "or v + F dt / 2m, the velocity at the step's time, as YADE's NewtonIntegrator judges it (a grain released "
        "at rest is then damped from its first step)"))] = "half_step"


@table
class GeometryConfig:
    """The silo, outlet plane at z = 0. The hopper height follows: (cylinder − outlet diameter) / (2 tan α),
    0.02165 m for the defaults."""

    cylinder_diameter_m: Annotated[Number, Field(gt=0, description="inner diameter of the cylinder")] = 0.110
    cylinder_height_m: Annotated[Number, Field(gt=0, description=(
        "from the outlet plane to the top of the cylinder; more than the hopper height"))] = 0.700
    hopper_half_angle_deg: Annotated[Number, Field(gt=0, lt=90, description=(
        "cone half angle, from the vertical axis"))] = 60.0
    outlet_diameter_m: Annotated[Number, Field(gt=0, description=(
        "outlet diameter: at least 3 of the largest grain diameters, less than the cylinder diameter"))] = 0.035


@table
class FillConfig:
    """The random insertion region, r < R − `radial_margin_m`, `z_min_m` < z < `z_max_m`. Random insertion jams
    well below a dense packing, so a region may be filled to at most 0.3 of its volume: with `z_max_m` given, a
    region too small for the grains is refused with the height they need; with it unset, a fill that would
    reach above the cylinder top is refused."""

    z_min_m: Annotated[Number | None, Field(ge=0, description=(
        "in [hopper height, cylinder height); unset: the top of the hopper cone plus one (largest) grain "
        "diameter"))] = None
    z_max_m: Annotated[Number | None, Field(gt=0, description=(
        "in (z_min, cylinder height]; unset: the height at which the grains fill `packing_fraction` of the "
        "region"))] = None
    radial_margin_m: Annotated[Number, Field(ge=0, description=(
        "gap between the insertion region and the cylinder wall; less than R − one grain diameter"))] = 0.003
    packing_fraction: Annotated[Number, Field(gt=0, le=MAX_FILL_PACKING_FRACTION, description=(
        "solid fraction of the region when `z_max_m` is unset"))] = 0.25


@table
class SettleConfig:
    """Fall and settle before the outlet opens."""

    mode: Annotated[Literal["quasi_static", "fixed_time"], Field(description=(
        "stop on the criterion below, or after `time_s`"))] = "quasi_static"
    time_s: Annotated[Number, Field(gt=0, description=(
        "fixed_time: the duration; quasi_static: the least time before the criterion counts"))] = 0.2
    max_time_s: Annotated[Number, Field(gt=0, description=(
        "quasi_static: give up (the run fails) after this; at least `time_s`"))] = 2.0
    unbalanced_force_ratio: Annotated[Number, Field(gt=0, lt=1, description=(
        "YADE's unbalanced force (mean |net force| per grain over mean |contact force| per contact) must fall "
        "below this"))] = 0.01
    kinetic_energy_per_particle_j: Annotated[Number | None, Field(gt=0, description=(
        "mean kinetic energy per grain must fall below this too; unset: 1e-4 m g d"))] = None
    check_every_s: Annotated[Number, Field(gt=0, description="how often the criterion is evaluated")] = 0.005


@table
class DischargeConfig:
    """Open the outlet and record the discharge."""

    mode: Annotated[Literal["empty", "recirculating"], Field(description=(
        "the paper's emptying silo, or a steady column (exiting grains re-enter on top)"))] = "empty"
    max_time_s: Annotated[Number, Field(gt=0, description=(
        "longest discharge after opening (an emptying silo also stops once empty)"))] = 5.0
    record_hz: Annotated[Number, Field(gt=0, description=(
        "rate of the mass records (the paper's load cells: 50 Hz)"))] = 50.0
    fit_fraction: Annotated[FractionWindow, Field(description=(
        "empty mode: fit where this share of the initial mass has left"))] = (0.2, 0.8)
    fit_time_s: Annotated[TimeWindow | None, Field(description=(
        "fit over this window of time after opening instead; it must end by `max_time_s`"))] = None
    transient_s: Annotated[Number, Field(ge=0, description=(
        "recirculating: discard this long after opening; less than `max_time_s`"))] = 0.3
    exit_z_m: Annotated[Number, Field(lt=0, description=(
        "grains below this height (under the outlet) leave (empty mode), or are re-inserted at the top of the "
        "column (recirculating mode)"))] = -0.05


@table
class RunConfig:
    """Seed and time step."""

    seed: Annotated[Integer, Field(ge=0, le=MAX_SEED, description=(
        "seed of the insertion (and of the size draw); same seed and thread count, same result"))] = 1
    dt_s: Annotated[Number | None, Field(gt=0, description=(
        "time step, at most the stability limit; unset: the default rule"))] = None
    dt_fraction_of_rayleigh: Annotated[Number, Field(gt=0, le=1, description=(
        "default step as a fraction of the Rayleigh time (never more than 1/20 of the contact time)"))] = 0.2
    skin_fraction: Annotated[Number, Field(gt=0, le=2, description=(
        "Verlet-list skin as a fraction of the mean diameter"))] = 0.5


@table
class SiloConfig:
    """A silo run: one section per table of the TOML file."""

    particles: ParticlesConfig = field(default_factory=ParticlesConfig)
    wall: WallMaterialConfig = field(default_factory=WallMaterialConfig)
    particle_particle: InteractionConfig = field(default_factory=InteractionConfig)
    particle_wall: InteractionConfig = field(
        default_factory=lambda: InteractionConfig(restitution=0.6, static_friction=0.25)
    )
    contact: ContactConfig = field(default_factory=ContactConfig)
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    fill: FillConfig = field(default_factory=FillConfig)
    settle: SettleConfig = field(default_factory=SettleConfig)
    discharge: DischargeConfig = field(default_factory=DischargeConfig)
    run: RunConfig = field(default_factory=RunConfig)


@table
class HeapTestConfig:
    """The lifted-cylinder (angle-of-repose) test, base plate at z = 0 (`dem.heap`): the grains settle in a
    cylinder standing on a rough base, the cylinder is lifted, the heap's angle is fitted to its free surface.
    The base is a disc covered by glued grains of the fill's size distribution (docs/physics.md, "The heap's
    base")."""

    cylinder_diameter_m: Annotated[Number, Field(gt=0, description=(
        "inner diameter of the lifted cylinder; at least 4 of the largest grain diameters"))] = 0.045
    cylinder_height_m: Annotated[Number, Field(gt=0, description=(
        "height of the cylinder wall; the insertion region must fit below its top"))] = 0.2
    base_diameter_m: Annotated[Number, Field(gt=0, description=(
        "diameter of the rough base disc; grains that roll off its rim fall and leave. At least the foot of a "
        "15 deg cone of the fill's bed (so grains reach the rim only off a flatter heap) and at most 10 glued "
        "grains per fill grain (its cover's cost)"))] = 0.2
    base_cover_fraction: Annotated[Number, Field(ge=0, le=0.5, description=(
        "share of the base's area covered by glued grains placed at random (seeded; random sequential "
        "addition of discs jams near 0.547); 0 = a smooth plate"))] = 0.4
    fill_packing_fraction: Annotated[Number, Field(gt=0, le=MAX_FILL_PACKING_FRACTION, description=(
        "solid fraction of the insertion region inside the cylinder"))] = 0.25
    settle_time_s: Annotated[Number, Field(gt=0, description=(
        "fall and settle in the standing cylinder for at least this long; the bed must then be at rest (the "
        "kinetic-energy guard), or come to rest by heap.settle_max_time_s"))] = 0.4
    settle_max_time_s: Annotated[Number | None, Field(gt=0, description=(
        "a bed not yet at rest after heap.settle_time_s settles on, checked every heap.check_every_s, until this "
        "time; not at rest then, the run fails; unset: 2 x heap.settle_time_s"))] = None
    lift_speed_m_s: Annotated[Number, Field(gt=0, description=(
        "speed at which the cylinder rises; v / sqrt(g d) (d: the mean diameter) must lie in [1e-3, 2]: faster, "
        "the column is released at once (a dam break, not a lift); slower, the lift is quasi-static already "
        "and only costs steps"))] = 0.02
    rest_max_time_s: Annotated[Number, Field(gt=0, description=(
        "after the rim has cleared the heap, give up (the run fails) if the heap is not at rest by then"))] = 2.0
    check_every_s: Annotated[Number, Field(gt=0, description=(
        "how often the lift's end and the rest are checked; at least the time step"))] = 0.01
    kinetic_energy_per_particle_j: Annotated[Number | None, Field(gt=0, description=(
        "rest: the mean kinetic energy per moving grain must fall below this; unset: 1e-4 m g d"))] = None
    fit_height_fraction: Annotated[FractionWindow, Field(description=(
        "the flank: surface grains whose height above the base lies in this share of the heap's height "
        "(excludes the top cap and the toe)"))] = (0.2, 0.8)
    surface_bin_m: Annotated[Number | None, Field(gt=0, description=(
        "radial width of the surface bins (the highest grain per radius-and-azimuth bin); unset: the mean "
        "diameter. From the smallest diameter (a narrower bin may hold no surface grain, biasing the angle low) "
        "to a third of the cylinder's radius (the flank then spans >= 3 bins)"))] = None
    azimuth_sectors: Annotated[Integer, Field(ge=3, le=360, description=(
        "azimuthal bins; the angle's standard error is the spread of the sectors' slopes. At most pi x the "
        "cylinder's radius / the bin: bins whose arc is a bin wide then begin within half the cylinder's "
        "radius, so every sector sees the flank"))] = 12


@table
class HeapConfig:
    """A heap run: the silo's material tables and [run], with [heap] in place of the silo's geometry."""

    particles: ParticlesConfig = field(default_factory=lambda: ParticlesConfig(count=3000))
    wall: WallMaterialConfig = field(default_factory=WallMaterialConfig)
    particle_particle: InteractionConfig = field(default_factory=InteractionConfig)
    particle_wall: InteractionConfig = field(
        default_factory=lambda: InteractionConfig(restitution=0.6, static_friction=0.25)
    )
    contact: ContactConfig = field(default_factory=ContactConfig)
    heap: HeapTestConfig = field(default_factory=HeapTestConfig)
    run: RunConfig = field(default_factory=RunConfig)


class ConfigError(ValueError):
    """A config value is unknown, missing or out of range; the message names the field and the fix."""


# --------------------------------------------------------------------------- derived quantities


def hopper_height_m(geometry: GeometryConfig) -> float:
    """Height of the conical hopper of `geometry` (`dem.geometry.hopper_height_m`): 0.02165 m for the
    paper's silo."""
    return silo_shape.hopper_height_m(geometry.cylinder_diameter_m, geometry.outlet_diameter_m,
                                      geometry.hopper_half_angle_deg)


def longest_settle_s(settle: SettleConfig) -> float:
    """The longest the settle can last: `time_s` when fixed, else `max_time_s` (after which it fails)."""
    return settle.time_s if settle.mode == "fixed_time" else settle.max_time_s


def max_diameter_m(particles: ParticlesConfig) -> float:
    """Largest diameter the size distribution can draw: diameter_m * (1 + diameter_spread)."""
    return particles.diameter_m * (1.0 + particles.diameter_spread)


def min_diameter_m(particles: ParticlesConfig) -> float:
    """Smallest diameter the size distribution can draw: diameter_m * (1 - diameter_spread)."""
    return particles.diameter_m * (1.0 - particles.diameter_spread)


def mean_particle_volume_m3(particles: ParticlesConfig) -> float:
    """Mean sphere volume for diameters uniform in diameter_m * (1 +- s): (pi/6) d^3 (1 + s^2).

    With u uniform in [-s, s], E[(1 + u)^3] = 1 + 3 E[u^2] = 1 + s^2 (odd moments vanish).
    """
    spread = particles.diameter_spread
    return math.pi / 6.0 * particles.diameter_m**3 * (1.0 + spread**2)


def particle_count(cfg: SiloConfig) -> int:
    """Number of grains to insert: `particles.count`, or else `particles.total_mass_kg` divided by the
    mean particle mass (density * `mean_particle_volume_m3`), rounded to the nearest integer, at least 1.

    With a size spread the inserted mass therefore matches total_mass_kg on average, not exactly.
    """
    p = cfg.particles
    if p.count is not None:
        return p.count
    mean_mass_kg = p.density_kg_m3 * mean_particle_volume_m3(p)
    return max(1, round(p.total_mass_kg / mean_mass_kg))


def fill_region_radius_m(cfg: SiloConfig) -> float:
    """Radius of the insertion cylinder: cylinder radius - fill.radial_margin_m."""
    return silo_shape.fill_region_radius_m(cfg.geometry.cylinder_diameter_m, cfg.fill.radial_margin_m)


def _fill_height_m(cfg: SiloConfig, packing_fraction: float) -> float:
    """Height of the insertion cylinder in which the particles occupy `packing_fraction` of the volume."""
    solids_m3 = particle_count(cfg) * mean_particle_volume_m3(cfg.particles)
    area_m2 = silo_shape.disc_area_m2(fill_region_radius_m(cfg))
    return solids_m3 / (packing_fraction * area_m2)


def fill_z_range_m(cfg: SiloConfig) -> tuple[float, float]:
    """(z_min, z_max) of the insertion region, with the defaults resolved.

    z_min default: top of the hopper cone (`hopper_height_m`) plus one (largest) particle diameter.
    z_max default: the height at which the particles fill `fill.packing_fraction` of the region.
    """
    f = cfg.fill
    z_min = f.z_min_m
    if z_min is None:
        z_min = hopper_height_m(cfg.geometry) + max_diameter_m(cfg.particles)
    z_max = f.z_max_m
    if z_max is None:
        z_max = z_min + _fill_height_m(cfg, f.packing_fraction)
    return z_min, z_max


def contact_laws(cfg: SiloConfig) -> tuple[PairLaw, PairLaw]:
    """(particle-particle, particle-wall) `PairLaw`s of the config's materials and contact model."""
    p, w, c = cfg.particles, cfg.wall, cfg.contact
    _check_contact_switches(c)
    common = dict(rolling_model=c.rolling_model, rolling_damping_ratio=c.epsd_damping_ratio, contact_model=c.model,
                  tangential_cap=c.tangential_cap, shear_geometry=c.shear_geometry)
    pp, pw = cfg.particle_particle, cfg.particle_wall
    law_pp = pair_law(p.youngs_modulus_pa, p.poisson_ratio, p.youngs_modulus_pa, p.poisson_ratio,
                      pp.restitution, pp.static_friction, pp.rolling_friction, **common)
    law_pw = pair_law(p.youngs_modulus_pa, p.poisson_ratio, w.youngs_modulus_pa, w.poisson_ratio,
                      pw.restitution, pw.static_friction, pw.rolling_friction, against_wall=True,
                      wall_stiffness=c.wall_stiffness, **common)
    return law_pp, law_pw


def _check_contact_switches(c: ContactConfig) -> None:
    """A YADE switch is refused where it would change nothing: the linear model's with the Hertz law, the
    damping's without damping."""
    for name, value, default, what in (("wall_stiffness", c.wall_stiffness, "sphere_radius", "wall spring"),
                                       ("shear_geometry", c.shear_geometry, "projected", "shear spring")):
        if value != default and c.model != "linear_cundall_strack":
            raise ConfigError(schema.not_allowed(f"contact.{name}", value, (
                f"with contact.model = {schema.fmt(c.model)}: it sets the linear model's {what}; "
                f"use contact.model = \"linear_cundall_strack\" or leave it unset")))
    if c.damping_velocity != "half_step" and c.nonviscous_damping == 0.0:
        raise ConfigError(schema.not_allowed("contact.damping_velocity", c.damping_velocity, (
            "with contact.nonviscous_damping = 0: it sets how that damping judges a force's sign; give the "
            "damping or leave it unset")))


def run_time_step_limits(cfg: SiloConfig, radius_min_m: float, z_top_m: float,
                         laws: tuple[PairLaw, PairLaw] | None = None) -> TimeStepLimits:
    """Default and largest stable time step (`dem.materials.time_step_limits`) for grains down to
    `radius_min_m` filled up to `z_top_m`: both pairs of the config's contact laws (particle-particle,
    particle-wall; `laws` when the caller has built them, else `contact_laws(cfg)`) at the fastest impact,
    free fall from the fill top to the outlet plane (at least 1 m/s).

    Every limit is proportional to the radius (Rayleigh time ~ R sqrt(rho/G), Hertz time
    ~ (m*^2 / R*)^(1/5) ~ R, linear pi sqrt(m*/kn) ~ R), so the limit at the smallest radius the size
    distribution can draw, which validation checks, holds for every drawn fill.
    """
    p = cfg.particles
    law_pp, law_pw = contact_laws(cfg) if laws is None else laws
    impact_m_s = max(1.0, math.sqrt(2.0 * GRAVITY_M_S2 * max(z_top_m, 0.0)))
    return time_step_limits(radius_min_m, p.density_kg_m3, p.youngs_modulus_pa, p.poisson_ratio,
                            law_pp, law_pw, impact_m_s, cfg.run.dt_fraction_of_rayleigh)


def max_threads() -> int:
    """The most threads a run may use: Numba's NUMBA_NUM_THREADS, the CPU cores this process may run on
    unless the environment variable of that name says otherwise (numba.set_num_threads refuses more)."""
    import numba  # here, not at the top: loading and checking a config does not need Numba

    return int(numba.config.NUMBA_NUM_THREADS)


def check_threads(threads: int | None, name: str = "threads") -> None:
    """ConfigError naming `name` unless `threads` is None (all cores) or an integer in [1, max_threads()]."""
    if threads is None:
        return
    limit = max_threads()
    if isinstance(threads, bool) or not isinstance(threads, numbers.Integral) or not 1 <= threads <= limit:
        raise ConfigError(
            f"{name} = {schema.fmt(threads)} is out of range: must be an integer in [1, {limit}] (the cores Numba "
            "may use here, NUMBA_NUM_THREADS)"
        )


# --------------------------------------------------------------------------- loading and saving


def load_config(path: str | Path) -> SiloConfig:
    """Read a TOML file into a validated `SiloConfig`; missing tables and keys take the defaults.

    Raises FileNotFoundError, tomllib.TOMLDecodeError or ConfigError (its message starts with the file).
    """
    with open(path, "rb") as fh:
        document = tomllib.load(fh)
    try:
        return config_from_dict(document)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def config_from_dict(d: typing.Mapping[str, typing.Any]) -> SiloConfig:
    """Build a validated `SiloConfig` from nested tables (a parsed TOML document or `config_to_dict`).

    Integers are accepted for float fields and lists for pairs; None means "unset" for optional fields.
    Giving `particles.total_mass_kg` without `particles.count` clears the default count.
    """
    if not isinstance(d, typing.Mapping):
        raise ConfigError(f"a config must be a table of tables, got {schema.fmt(d)}")
    root = HeapConfig if "heap" in d else SiloConfig  # a [heap] table makes it a heap run (dem.heap)
    # a table's missing keys take that section's defaults in SiloConfig() (particle_wall's are not
    # InteractionConfig's), so each table is laid over them before validation
    defaults = config_to_dict(root())
    document = {name: {**defaults[name], **values} if name in defaults and isinstance(values, typing.Mapping)
                else values for name, values in d.items()}
    particles = d.get("particles")
    if isinstance(particles, typing.Mapping) and particles.get("total_mass_kg") is not None and "count" not in particles:
        document["particles"]["count"] = None
    cfg = schema.validate(root, document, ConfigError)
    _check_rules(cfg)
    return cfg


def config_to_dict(cfg: SiloConfig) -> dict[str, dict[str, typing.Any]]:
    """Plain nested dict of every field (pairs as lists, unset as None); JSON-able, and
    `config_from_dict(config_to_dict(cfg)) == cfg`."""
    return {
        name: {key: list(value) if isinstance(value, tuple) else value for key, value in vars(section).items()}
        for name, section in vars(cfg).items()
    }


def config_to_toml(cfg: SiloConfig) -> str:
    """The resolved config as a TOML document (unset optional fields appear as comments);
    `load_config` of it gives `cfg` back."""
    lines = []
    for name, values in config_to_dict(cfg).items():
        lines.append(f"[{name}]")
        for key, value in values.items():
            lines.append(f"# {key} is unset" if value is None else f"{key} = {schema.fmt(value)}")
        lines.append("")
    return "\n".join(lines)


def with_overrides(cfg: SiloConfig, overrides: typing.Mapping[str, typing.Any]) -> SiloConfig:
    """Copy of `cfg` with dotted-path changes, e.g. {"particle_particle.static_friction": 0.4},
    validated like a file. Setting one of particles.count / particles.total_mass_kg clears the other
    unless both are given."""
    d = config_to_dict(cfg)
    for path, value in overrides.items():
        section, _, key = path.partition(".")
        if section not in d:
            raise ConfigError(schema.unknown("table", section, d))
        if key not in d[section]:
            raise ConfigError(schema.unknown("key", key, d[section], prefix=f"{section}."))
        d[section][key] = value
    for given, partner in (("count", "total_mass_kg"), ("total_mass_kg", "count")):
        if overrides.get(f"particles.{given}") is not None and f"particles.{partner}" not in overrides:
            d["particles"][partner] = None
    return config_from_dict(d)


# --------------------------------------------------------------------------- validation


def _out_of_range(path: str, value: typing.Any, rule: str) -> ConfigError:
    return ConfigError(schema.out_of_range(path, value, rule))


def validate(cfg: SiloConfig) -> SiloConfig:
    """Check every field of `cfg` (types, ranges, choices, then the rules that tie fields together);
    raise ConfigError naming the first bad field, else return `cfg` unchanged."""
    validated_contact_laws(cfg)
    return cfg


def validated_contact_laws(cfg: SiloConfig) -> tuple[PairLaw, PairLaw]:
    """`validate` `cfg` and return its `contact_laws`, built once for the time-step check and the run
    (`dem.silo.build_simulation`)."""
    schema.validate(type(cfg), cfg, ConfigError)  # a config built or replaced in Python is checked like a file
    return _check_rules(cfg)


def _check_rules(cfg: SiloConfig) -> tuple[PairLaw, PairLaw]:
    """The rules that tie the fields of a schema-valid `cfg` together; returns its `contact_laws`."""
    if isinstance(cfg, HeapConfig):
        return _check_heap_rules(cfg)
    _check_count_or_mass(cfg)
    _check_geometry(cfg)
    _check_windows(cfg)
    _check_fill(cfg)
    laws = contact_laws(cfg)
    _check_time_step(cfg, laws)
    return laws


def _check_count_or_mass(cfg: SiloConfig) -> None:
    """Exactly one of particles.count / particles.total_mass_kg is set."""
    p = cfg.particles
    if (p.count is None) == (p.total_mass_kg is None):
        state = "both are set" if p.count is not None else "neither is set"
        raise ConfigError(
            f"particles.count = {schema.fmt(p.count)} and particles.total_mass_kg = {schema.fmt(p.total_mass_kg)}: "
            f"give exactly one of them ({state})"
        )


def _check_geometry(cfg: SiloConfig) -> None:
    """Outlet between 3 particle diameters and the cylinder diameter; cylinder taller than the hopper."""
    g = cfg.geometry
    if not g.outlet_diameter_m < g.cylinder_diameter_m:
        raise _out_of_range(
            "geometry.outlet_diameter_m",
            g.outlet_diameter_m,
            f"must be < geometry.cylinder_diameter_m = {schema.fmt(g.cylinder_diameter_m)}",
        )
    d_max = max_diameter_m(cfg.particles)
    if g.outlet_diameter_m < 3.0 * d_max * (1.0 - 1e-12):
        raise _out_of_range(
            "geometry.outlet_diameter_m",
            g.outlet_diameter_m,
            f"outlet narrower than 3 particle diameters (must be >= {3.0 * d_max:.4g} m "
            f"for particles up to {d_max:.4g} m)",
        )
    hopper_m = hopper_height_m(g)
    if not g.cylinder_height_m > hopper_m:
        raise _out_of_range(
            "geometry.cylinder_height_m",
            g.cylinder_height_m,
            f"must be > the hopper height {hopper_m:.4g} m",
        )


def _check_windows(cfg: SiloConfig) -> None:
    """Rate windows and durations that must be ordered (each window's own order is the schema's)."""
    d, s = cfg.discharge, cfg.settle
    if d.fit_time_s is not None and not d.fit_time_s[1] <= d.max_time_s:
        raise _out_of_range(
            "discharge.fit_time_s", d.fit_time_s, f"must end by discharge.max_time_s = {schema.fmt(d.max_time_s)}"
        )
    if d.mode == "recirculating" and not d.transient_s < d.max_time_s:
        raise _out_of_range(
            "discharge.transient_s", d.transient_s, f"must be < discharge.max_time_s = {schema.fmt(d.max_time_s)}"
        )
    if s.mode == "quasi_static" and not s.max_time_s >= s.time_s:
        raise _out_of_range(
            "settle.max_time_s", s.max_time_s, f"must be >= settle.time_s = {schema.fmt(s.time_s)}"
        )


def _check_fill(cfg: SiloConfig) -> None:
    """The insertion region lies inside the cylinder above the hopper and can hold the particles."""
    g, f = cfg.geometry, cfg.fill
    room_m = silo_shape.fill_region_radius_m(g.cylinder_diameter_m, max_diameter_m(cfg.particles))
    if not f.radial_margin_m < room_m:
        raise _out_of_range(
            "fill.radial_margin_m",
            f.radial_margin_m,
            f"must be < {room_m:.4g} m (cylinder radius minus one particle diameter)",
        )
    height_m = g.cylinder_height_m
    hopper_m = hopper_height_m(g)
    if f.z_min_m is not None and not hopper_m <= f.z_min_m < height_m:
        raise _out_of_range(
            "fill.z_min_m",
            f.z_min_m,
            f"must be in [{hopper_m:.4g}, {height_m:.4g}) m (top of the hopper to the cylinder top)",
        )
    if f.z_max_m is None:
        _check_fill_height(cfg)
    else:
        _check_fill_capacity(cfg)


def _check_fill_height(cfg: SiloConfig) -> None:
    """With z_max unset, the fill at `fill.packing_fraction` must end below the cylinder top."""
    height_m = cfg.geometry.cylinder_height_m
    _, z_max = fill_z_range_m(cfg)
    if z_max > height_m:
        raise _out_of_range(
            "geometry.cylinder_height_m",
            height_m,
            f"too short to hold the fill: {particle_count(cfg)} particles at fill.packing_fraction = "
            f"{schema.fmt(cfg.fill.packing_fraction)} need it to reach z = {z_max:.4g} m "
            "(raise it, raise fill.packing_fraction, or set fill.z_max_m)",
        )


def _check_fill_capacity(cfg: SiloConfig) -> None:
    """With z_max given, it must lie in (z_min, cylinder top] and leave room for all the particles."""
    z_max_m, height_m = cfg.fill.z_max_m, cfg.geometry.cylinder_height_m
    z_min, _ = fill_z_range_m(cfg)
    if not z_min < z_max_m <= height_m:
        raise _out_of_range(
            "fill.z_max_m",
            z_max_m,
            f"must be in ({z_min:.4g}, {height_m:.4g}] m (above the fill z_min, up to the cylinder top)",
        )
    fraction = _fill_height_m(cfg, 1.0) / (z_max_m - z_min)
    if fraction > MAX_FILL_PACKING_FRACTION:
        needed_m = z_min + _fill_height_m(cfg, MAX_FILL_PACKING_FRACTION)
        raise _out_of_range(
            "fill.z_max_m",
            z_max_m,
            f"{particle_count(cfg)} particles cannot fit the fill region (packing fraction {fraction:.3f} > "
            f"{MAX_FILL_PACKING_FRACTION}): must be >= {needed_m:.4g} m",
        )


def _check_time_step(cfg: SiloConfig | HeapConfig, laws: tuple[PairLaw, PairLaw], z_top_m: float | None = None) -> float:
    """The time step the run would take (run.dt_s, or the default run.dt_fraction_of_rayleigh gives) is
    under the stability limit for the smallest grain the size distribution can draw (`run_time_step_limits`
    with the config's contact `laws`), for a fill up to `z_top_m` (unset: the silo's `fill_z_range_m`).
    Returns that time step (the run's own default is this or, from the drawn grains, a little longer)."""
    if z_top_m is None:
        _, z_top_m = fill_z_range_m(cfg)
    limits = run_time_step_limits(cfg, 0.5 * min_diameter_m(cfg.particles), z_top_m, laws)
    run = cfg.run
    if run.dt_s is not None and run.dt_s > limits.max_dt_s:
        raise _out_of_range(
            "run.dt_s",
            run.dt_s,
            f"above {limits.describe()}: use run.dt_s <= {limits.max_dt_s:.4g}, or leave it unset for the "
            f"default {limits.default_dt_s:.4g} s",
        )
    if run.dt_s is None and limits.default_dt_s > limits.max_dt_s:
        raise _out_of_range(
            "run.dt_fraction_of_rayleigh",
            run.dt_fraction_of_rayleigh,
            f"it gives dt = {limits.default_dt_s:.4g} s, above {limits.describe()}: use "
            f"run.dt_fraction_of_rayleigh <= {limits.max_dt_s / limits.rayleigh_s:.3g}",
        )
    return limits.default_dt_s if run.dt_s is None else run.dt_s


# --------------------------------------------------------------------------- the heap (dem.heap)


def heap_base_top_m(cfg: HeapConfig) -> float:
    """Top of the glued base layer: one largest grain diameter above the plate (0 for a smooth plate)."""
    return max_diameter_m(cfg.particles) if cfg.heap.base_cover_fraction > 0 else 0.0


def heap_fill_z_range_m(cfg: HeapConfig) -> tuple[float, float]:
    """(z_min, z_max) of the insertion region in the cylinder: from one largest diameter above the base's top
    to the height at which the grains fill `heap.fill_packing_fraction` of the region (radius: the
    cylinder's less one largest diameter)."""
    h = cfg.heap
    d_max = max_diameter_m(cfg.particles)
    z_min = heap_base_top_m(cfg) + d_max
    area_m2 = silo_shape.disc_area_m2(0.5 * h.cylinder_diameter_m - d_max)
    solids_m3 = particle_count(cfg) * mean_particle_volume_m3(cfg.particles)
    return z_min, z_min + solids_m3 / (h.fill_packing_fraction * area_m2)


# the lift's speed over sqrt(g d) (d: the mean diameter; docs/physics.md, "The heap at the lab's size"): above
# 2 the rim rises ~3 d while a grain at the wall falls one d (free fall takes sqrt(2 d / g)), so the column is
# released at once, a dam break, not a lift (the tests' and the smoke series' fast lift reads 1.17); below 1e-3
# the lift is far slower than the heap's flow (the angle no longer depends on it) and takes ~1e8 steps
HEAP_LIFT_FROUDE_RANGE = (1e-3, 2.0)
# glued grains per fill grain at most: the base then costs memory and contact search of the order of the fill's
# (the committed heaps: 0.4-1.1), and a base diameter given in the wrong unit is refused before it is placed
MAX_GLUED_PER_GRAIN = 10.0
# the lowest heap angle the base must hold, for its foot radius (`heap_foot_radius_m`): under the least
# frictional heaps measured here (17 deg at mu 0.1, mu_r 0.005: studies/agreement_heap)
HEAP_FOOT_ANGLE_MIN_DEG = 15.0
# solid fraction of the settled bed and the heap (a random packing of spheres, 0.58-0.64)
HEAP_BED_PACKING_FRACTION = 0.6


def heap_glued_count(cfg: HeapConfig) -> int:
    """Glued grains covering `heap.base_cover_fraction` of the base disc's area (mean grain disc area
    pi d^2 / 4, the size spread neglected)."""
    h = cfg.heap
    return round(h.base_cover_fraction * (h.base_diameter_m / cfg.particles.diameter_m) ** 2)


def heap_foot_radius_m(cfg: HeapConfig) -> float:
    """Foot radius of the heap the fill makes at HEAP_FOOT_ANGLE_MIN_DEG: the cone of the bed's volume V (the
    solids over HEAP_BED_PACKING_FRACTION; V = pi Rc^2 h0 of the settled bed), r = (3 V / (pi tan theta))^(1/3),
    what the base must hold so that grains reach its rim only on a heap flatter than that."""
    solids_m3 = particle_count(cfg) * mean_particle_volume_m3(cfg.particles)
    bed_m3 = solids_m3 / HEAP_BED_PACKING_FRACTION
    return (3.0 * bed_m3 / (math.pi * math.tan(math.radians(HEAP_FOOT_ANGLE_MIN_DEG)))) ** (1.0 / 3.0)


def heap_surface_bin_m(cfg: HeapConfig) -> float:
    """The fit's radial bin width the config asks for: `heap.surface_bin_m`, else the mean diameter (the run
    uses the drawn grains' mean, which the config's approaches)."""
    return cfg.heap.surface_bin_m if cfg.heap.surface_bin_m is not None else cfg.particles.diameter_m


def _check_heap_rules(cfg: HeapConfig) -> tuple[PairLaw, PairLaw]:
    """The heap's rules: one of count / mass, a cylinder of >= 4 grain diameters standing inside the base
    with room around it, a base that holds the heap's foot and whose glued grains are affordable, a lift that is
    one (HEAP_LIFT_FROUDE_RANGE), fit bins that can see the flank, a settle limit not below the settle time, a
    fill that fits under the cylinder's top, a stable time step and checks at least one step apart; each before
    any compute (`dem check` and the run alike)."""
    _check_count_or_mass(cfg)
    h = cfg.heap
    d_max = max_diameter_m(cfg.particles)
    d_mean = cfg.particles.diameter_m
    r_cyl = 0.5 * h.cylinder_diameter_m
    if h.cylinder_diameter_m < 4.0 * d_max:
        raise _out_of_range("heap.cylinder_diameter_m", h.cylinder_diameter_m,
                            f"must be >= 4 of the largest grain diameters ({4.0 * d_max:.4g} m)")
    if not h.base_diameter_m >= h.cylinder_diameter_m + 4.0 * d_max:
        raise _out_of_range("heap.base_diameter_m", h.base_diameter_m,
                            f"must be >= heap.cylinder_diameter_m + 4 grain diameters "
                            f"({h.cylinder_diameter_m + 4.0 * d_max:.4g} m): the heap spreads beyond the cylinder")
    foot_m = heap_foot_radius_m(cfg)
    if 0.5 * h.base_diameter_m < foot_m:
        raise _out_of_range("heap.base_diameter_m", h.base_diameter_m, (
            f"must be >= {2.0 * foot_m:.4g} m, the foot of a {schema.fmt(HEAP_FOOT_ANGLE_MIN_DEG)} deg heap of "
            f"{particle_count(cfg)} grains (grains would roll off its rim): widen it or use fewer grains"))
    n_glued, n_fill = heap_glued_count(cfg), particle_count(cfg)
    if n_glued > MAX_GLUED_PER_GRAIN * n_fill:
        widest_m = d_mean * math.sqrt(MAX_GLUED_PER_GRAIN * n_fill / h.base_cover_fraction)
        raise _out_of_range("heap.base_diameter_m", h.base_diameter_m, (
            f"its cover needs {n_glued:.3g} glued grains, over {schema.fmt(MAX_GLUED_PER_GRAIN)} per fill grain: "
            f"use heap.base_diameter_m <= {widest_m:.4g} m or a lower heap.base_cover_fraction"))
    froude = h.lift_speed_m_s / math.sqrt(GRAVITY_M_S2 * d_mean)
    lo, hi = HEAP_LIFT_FROUDE_RANGE
    if not lo <= froude <= hi:
        sqrt_gd = math.sqrt(GRAVITY_M_S2 * d_mean)
        raise _out_of_range("heap.lift_speed_m_s", h.lift_speed_m_s, (
            f"v / sqrt(g d) = {froude:.3g} must lie in [{schema.fmt(lo)}, {schema.fmt(hi)}]: use "
            f"{lo * sqrt_gd:.3g}-{hi * sqrt_gd:.3g} m/s for {schema.fmt(d_mean)} m grains"))
    bin_m = heap_surface_bin_m(cfg)
    if not min_diameter_m(cfg.particles) <= bin_m <= r_cyl / 3.0:
        raise _out_of_range("heap.surface_bin_m", bin_m, (
            f"must lie in [{min_diameter_m(cfg.particles):.4g}, {r_cyl / 3.0:.4g}] m, from the smallest grain "
            "diameter (a narrower bin may hold no surface grain) to a third of the cylinder's radius (the flank "
            "then spans >= 3 bins, the Theil-Sen line's least)"))
    if h.azimuth_sectors * bin_m / (2.0 * math.pi) > 0.5 * r_cyl:
        raise _out_of_range("heap.azimuth_sectors", h.azimuth_sectors, (
            f"must be <= pi x the cylinder's radius / the bin = {math.floor(math.pi * r_cyl / bin_m)}: the fit keeps "
            "bins whose arc is at least a bin wide, and these must begin within half the cylinder's radius for "
            "every sector to see the flank"))
    if h.settle_max_time_s is not None and h.settle_max_time_s < h.settle_time_s:
        raise _out_of_range("heap.settle_max_time_s", h.settle_max_time_s,
                            f"must be >= heap.settle_time_s ({schema.fmt(h.settle_time_s)} s)")
    _, z_max = heap_fill_z_range_m(cfg)
    if z_max > h.cylinder_height_m:
        raise _out_of_range("heap.cylinder_height_m", h.cylinder_height_m,
                            f"too short to hold the fill: {particle_count(cfg)} grains at heap.fill_packing_fraction = "
                            f"{schema.fmt(h.fill_packing_fraction)} reach z = {z_max:.4g} m (raise it or the "
                            "packing fraction, or widen the cylinder)")
    laws = contact_laws(cfg)
    dt_s = _check_time_step(cfg, laws, z_max)
    if h.check_every_s < dt_s:
        raise _out_of_range("heap.check_every_s", h.check_every_s,
                            f"must be >= the time step ({dt_s:.4g} s): the checks run between steps")
    return laws
